"""Environment speed, observations rendered: the batched JAX env and the Gymnasium adapter."""

from __future__ import annotations

import datetime
import json as json_lib
import os
import platform
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from modqn.envs.cleaner import Cleaner, EnvParams
from modqn.envs.cleaner.constants import NUM_ACTIONS

DEFAULT_BATCH_SIZES = (1, 64, 1024, 4096, 16384)
GROWTH = 1.1  # beyond 1024 envs, stop once a doubling-or-more of the batch gains less than 10%


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def make_batched_rollout(env: Cleaner, params: EnvParams, num_envs: int, steps: int):
    """A jitted `rollout(key) -> (checksum, dones)`: `steps` auto-reset steps of `num_envs` envs.

    Random actions; every observation is summed into a checksum so none can be optimised away.
    The starting energies are spread over (0, 1] so that episodes end (and envs reset) at the
    rate of a long run, about once per 1000 steps per env, from the first step on.
    """
    reset = jax.vmap(env.reset, in_axes=(0, None))
    step = env.step_batch_auto_reset  # resets only the environments that ended

    def rollout(key: jax.Array):
        key, reset_key, energy_key = jax.random.split(key, 3)
        _, state = reset(jax.random.split(reset_key, num_envs), params)
        energy = jax.random.uniform(energy_key, (num_envs,), minval=1e-3, maxval=1.0)
        state = state.replace(energy=energy.astype(state.energy.dtype))

        def body(carry, _):
            key, state, checksum, dones = carry
            key, action_key, step_key = jax.random.split(key, 3)
            action = jax.random.randint(action_key, (num_envs,), 0, NUM_ACTIONS)
            obs, state, _, terminated, truncated, _ = step(
                jax.random.split(step_key, num_envs), state, action, params
            )
            checksum = checksum + jnp.sum(obs, dtype=jnp.int32)
            dones = dones + jnp.sum(terminated | truncated, dtype=jnp.int32)
            return (key, state, checksum, dones), None

        init = (key, state, jnp.int32(0), jnp.int32(0))
        (_, _, checksum, dones), _ = jax.lax.scan(body, init, None, length=steps)
        return checksum, dones

    return jax.jit(rollout)


def bench_batched(
    num_envs: int, steps: int, repeats: int = 3, seed: int = 0, max_seconds: float = 60.0
) -> dict:
    """Best-of-`repeats` steps per second of the jitted, vmapped, scanned env (compile excluded).

    Repeats stop early once the timed runs have taken `max_seconds` in all.
    """
    env = Cleaner()
    rollout = make_batched_rollout(env, env.default_params, num_envs, steps)
    key = jax.random.key(seed)
    t0 = time.perf_counter()
    jax.block_until_ready(rollout(key))  # compile and warm up
    compile_s = time.perf_counter() - t0
    times, dones = [], 0
    for i in range(repeats):
        key_i = jax.random.fold_in(key, i + 1)
        t0 = time.perf_counter()
        _, d = jax.block_until_ready(rollout(key_i))
        times.append(time.perf_counter() - t0)
        dones = int(d)
        if sum(times) >= max_seconds:
            break
    best = min(times)
    # The rollout's own reset of the batch is included in the timed run: a small overhead.
    return {
        "num_envs": num_envs,
        "steps_per_s": num_envs * steps / best,
        "steps": steps,
        "seconds": best,
        "all_steps_per_s": [num_envs * steps / t for t in times],
        "episodes_ended": dones,
        "compile_s": compile_s,
    }


def _rates(run, env_steps: int, repeats: int) -> list[float]:
    """Environment steps per second of `repeats` timed calls of `run`, each `env_steps` steps."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        rates.append(env_steps / (time.perf_counter() - t0))
    return rates


def bench_gymnasium(steps: int = 3000, warmup: int = 200, seed: int = 0, repeats: int = 3) -> dict:
    """Steps per second of `gymnasium.make("cleaner-v0")` from Python, reset on episode end.

    The best of `repeats` timed runs of `steps` steps (each run lasts about a second, so a
    moment of load on a shared machine would otherwise decide the figure); all are reported.
    """
    import gymnasium

    import modqn  # noqa: F401  (registers cleaner-v0)

    env = gymnasium.make("cleaner-v0")
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)

    def play(count: int) -> int:  # steps with random actions; returns the resets done
        resets = 0
        for a in rng.integers(0, NUM_ACTIONS, size=count):
            _, _, terminated, truncated, _ = env.step(int(a))
            if terminated or truncated:
                env.reset()
                resets += 1
        return resets

    play(warmup)
    resets: list[int] = []  # per timed run
    rates = _rates(lambda: resets.append(play(steps)), steps, repeats)
    env.close()
    best = max(rates)
    return {
        "steps_per_s": best,
        "steps": steps,
        "seconds": steps / best,
        "all_steps_per_s": rates,
        "resets": sum(resets),
    }


def bench_gymnasium_vector(
    num_envs: int = 1024, steps: int = 100, warmup: int = 5, seed: int = 0, repeats: int = 3
) -> dict:
    """Steps per second (environment steps: `num_envs` per call) of
    `gymnasium.make_vec("cleaner-v0", num_envs)` from Python, random NumPy actions, the
    default NextStep autoreset; the best of `repeats` runs of `steps` calls, all reported."""
    import gymnasium

    import modqn  # noqa: F401  (registers cleaner-v0)

    env = gymnasium.make_vec("cleaner-v0", num_envs=num_envs)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    ended = 0

    def play(count: int) -> None:
        nonlocal ended
        for _ in range(count):
            _, _, terminated, truncated, _ = env.step(rng.integers(0, NUM_ACTIONS, num_envs))
            ended += int(np.sum(terminated | truncated))

    play(warmup)
    rates = _rates(lambda: play(steps), num_envs * steps, repeats)
    env.close()
    best = max(rates)
    return {
        "num_envs": num_envs,
        "steps_per_s": best,
        "calls": steps,
        "seconds": num_envs * steps / best,
        "all_steps_per_s": rates,
        "episodes_ended": ended,
    }


def run_env_bench(
    batch_sizes: Sequence[int] = DEFAULT_BATCH_SIZES,
    steps: int = 200,
    json: bool = False,
    gym_steps: int = 3000,
    gym_vector_envs: int = 1024,
    repeats: int = 3,
    max_seconds: float = 60.0,
    ports: Sequence[str] = (),
) -> dict:
    """Measure Cleaner's speed with observations rendered; return (and print) the figures.

    Batched: `jit(step_batch_auto_reset)` (equal to `vmap(step_auto_reset)`) inside a
    `lax.scan` of `steps` steps with random
    actions and resets, for each of `batch_sizes` in increasing order; past 1024 envs it stops
    once a larger batch gains less than 10%, and skips a batch whose one rollout would take
    over `max_seconds` at the best rate so far. The JAX ports of `ports` (MO-Gymnasium ids,
    default all): batched at 1 and 1,024 copies beside one MO-Gymnasium env
    (`modqn.apps.bench.ports_bench`). Gymnasium: one `cleaner-v0` from Python, and
    `gymnasium.make_vec("cleaner-v0", num_envs=gym_vector_envs)` (`modqn.envs.cleaner.gym_vector`).
    Returns `{"batched": [{"num_envs": N, "steps_per_s": X, ...}, ...], "gymnasium":
    {"steps_per_s": Y, ...}, ...}` with the machine's details. With `json=True` it prints that
    one JSON object; otherwise a line per measurement as it goes.
    """
    say = (lambda *a: None) if json else print
    batched, skipped = [], []
    for n in sorted(batch_sizes):
        best_rate = max((r["steps_per_s"] for r in batched), default=None)
        if best_rate is not None and n * steps / best_rate > max_seconds:
            skipped.append(n)
            say(f"batched  num_envs={n:>6}  skipped (one rollout would exceed {max_seconds:.0f} s)")
            continue
        r = bench_batched(n, steps, repeats=repeats, max_seconds=max_seconds)
        batched.append(r)
        say(f"batched  num_envs={n:>6}  {r['steps_per_s']:>12,.0f} steps/s")
        if (
            len(batched) >= 2
            and n > 1024
            and r["steps_per_s"] < GROWTH * batched[-2]["steps_per_s"]
        ):
            break
    gym = bench_gymnasium(gym_steps)
    say(f"gymnasium one env      {gym['steps_per_s']:>12,.0f} steps/s")
    vector = bench_gymnasium_vector(gym_vector_envs)
    say(f"gymnasium make_vec({gym_vector_envs}) {vector['steps_per_s']:>10,.0f} steps/s")
    from modqn.apps.bench.ports_bench import run_ports_bench

    port_rows = run_ports_bench(ports, loops=False, say=say)
    result = {
        "batched": batched,
        "ports": port_rows,
        "gymnasium": gym,
        "gymnasium_vector": vector,
        "skipped_num_envs": skipped,
        "jax_version": jax.__version__,
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0].device_kind),
        "cpu_count": os.cpu_count(),
        "cpu_model": _cpu_model(),
        "date": datetime.date.today().isoformat(),
    }
    if json:
        print(json_lib.dumps(result))
    return result
