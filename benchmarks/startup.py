"""Start-up times in a fresh process: the first environment step, or the first policy action.

    python benchmarks/startup.py env             # import, make, reset, first step of cleaner-v0
    python benchmarks/startup.py policy RUN      # load a trained run, the first MODQNPolicy action

Prints one line of seconds per phase, and the programs XLA compiled (name, seconds) with
--compiles. Cold or warm is the cache folder's business: MODQN_CACHE_DIR (docs/startup.md).
"""

import sys
import time

t0 = time.perf_counter()
compiles: list[tuple[str, float]] = []


def _main() -> None:
    import jax

    def listen(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            compiles.append((kw.get("fun_name", "?"), duration))

    jax.monitoring.register_event_duration_secs_listener(listen)
    times = {}
    if sys.argv[1] == "env":
        import mo_gymnasium

        import modqn  # noqa: F401

        times["import"] = time.perf_counter() - t0
        t = time.perf_counter()
        env = mo_gymnasium.make("cleaner-v0")
        times["make"] = time.perf_counter() - t
        t = time.perf_counter()
        env.reset(seed=0)
        times["reset"] = time.perf_counter() - t
        t = time.perf_counter()
        env.step(1)
        times["step"] = time.perf_counter() - t
    else:
        import numpy as np

        from modqn.host.checkpoint import load_run
        from modqn.policy import MODQNPolicy

        times["import"] = time.perf_counter() - t0
        t = time.perf_counter()
        policy = MODQNPolicy(load_run(sys.argv[2], "best"))
        times["load"] = time.perf_counter() - t
        t = time.perf_counter()
        policy.eval(np.zeros((50, 50, 1), np.uint8), [1.0, 1.0, 1.0])
        times["action"] = time.perf_counter() - t
    times["total"] = time.perf_counter() - t0
    print("  ".join(f"{k} {v:.2f}" for k, v in times.items()))
    if "--compiles" in sys.argv:
        for name, seconds in compiles:
            print(f"  compiled {name} {seconds:.3f}")
        print(f"  {len(compiles)} compiled, {sum(s for _, s in compiles):.2f} s")


_main()
