"""Speed of one gradient update and of the acting step, per network layout (`modqn bench train`).

FLOPs per update are counted from the layer shapes (`modqn.agent.networks.count_update_flops`, F
per observation and objective): the online forward and backward passes on s, 3F less the
first convolution's input gradient (the observation needs none), plus two forwards on s'
(online network for the double-Q argmax, target network for its value), times batch and
objectives. Optimiser and loss arithmetic are not counted.
"""

from __future__ import annotations

import dataclasses
import json as json_module
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import get_args

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.learner import init_learner, make_update
from modqn.agent.networks import count_flops, count_update_flops, make_network
from modqn.agent.replay import Transition
from modqn.agent.scalarization import select_action
from modqn.config import Config, Conv, Layout, NetworkConfig
from modqn.envs.cleaner.cleaner import CLEANER_SPEC
from modqn.envs.cleaner.constants import NUM_OBJECTIVES, OBS_SIZE

BATCH_SIZE = 32


def _time_ms(fn: Callable[[], object], repeats: int) -> float:
    """Median wall time of `fn()` in ms, after one warm-up (compilation) call."""
    jax.block_until_ready(fn())
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def _batch(key: jax.Array, batch_size: int = BATCH_SIZE) -> Transition:
    keys = jax.random.split(key, 5)
    obs_shape = (batch_size, OBS_SIZE, OBS_SIZE, 1)
    return Transition(
        obs_tm1=jax.random.randint(keys[0], obs_shape, 0, 256).astype(jnp.uint8),
        action=jax.random.randint(keys[1], (batch_size,), 0, 3),
        reward=jax.random.choice(keys[2], jnp.array([-1.0, 0.0, 1.0]), (batch_size, 3)),
        terminated=jax.random.uniform(keys[3], (batch_size,)) < 0.05,
        obs_t=jax.random.randint(keys[4], obs_shape, 0, 256).astype(jnp.uint8),
    )


def matmul_call(size: int = 1024) -> Callable[[], object]:
    """One jitted float32 size x size matrix product, as a call (2 size^3 FLOPs)."""
    a = jax.random.normal(jax.random.key(0), (size, size), jnp.float32)
    matmul = jax.jit(lambda x: x @ x)
    return lambda: matmul(a)


def matmul_rate(ms, size: int = 1024):
    """GFLOP/s of `matmul_call(size)` taking `ms` milliseconds (a number or an array)."""
    return 2.0 * size**3 / (np.asarray(ms) / 1e3) / 1e9


def update_call(config: Config) -> Callable[[], object]:
    """One jitted gradient update of `config`'s networks on a fixed batch, as a call."""
    network = make_network(config.network, CLEANER_SPEC)
    state = init_learner(config, network, jax.random.key(0))
    update = jax.jit(make_update(config, network))
    batch = _batch(jax.random.key(1))
    return lambda: update(state, batch)


def _update_ms(config: Config, repeats: int) -> float:
    return _time_ms(update_call(config), repeats)


def update_in_loop_call(config: Config, updates: int = 4) -> Callable[[], object]:
    """`updates` updates inside a `lax.scan`, as the training loop runs them (one seed, a new
    batch each time, so that nothing can be hoisted out of the loop; no `lax.cond`), as a
    call: XLA's CPU backend compiles loop bodies apart, and autodiff's convolution gradients
    ran several times slower there than in `update_call`."""
    network = make_network(config.network, CLEANER_SPEC)
    state = init_learner(config, network, jax.random.key(0))
    update = make_update(config, network)

    @jax.jit
    def run(state, batches):
        return jax.lax.scan(lambda s, batch: (update(s, batch)[0], None), state, batches)[0]

    batches = jax.vmap(_batch)(jax.random.split(jax.random.key(1), updates))
    return lambda: run(state, batches)


def _acting_ms(config: Config, repeats: int) -> float:
    network = make_network(config.network, CLEANER_SPEC)
    params = network.init(jax.random.key(0))
    priorities = jnp.ones(NUM_OBJECTIVES)

    @jax.jit
    def act(params, obs, key):
        out = network.apply(params, obs)
        return select_action(
            key, out.q[:, 0], out.scaled_decision_value[:, 0], priorities, 0.1, True, 0.01
        )

    obs = jnp.zeros((1, OBS_SIZE, OBS_SIZE, 1), jnp.uint8)
    key = jax.random.key(2)
    return _time_ms(lambda: act(params, obs, key), repeats)


def seeds_update_call(config: Config, num_seeds: int) -> Callable[[], object]:
    """One update of `num_seeds` independent learners vmapped in one program, as a call."""
    network = make_network(config.network, CLEANER_SPEC)
    keys = jax.random.split(jax.random.key(0), num_seeds)
    states = jax.vmap(lambda k: init_learner(config, network, k))(keys)
    batches = jax.vmap(_batch)(jax.random.split(jax.random.key(1), num_seeds))
    update = jax.jit(jax.vmap(make_update(config, network)))
    return lambda: update(states, batches)


def best_ms(call: Callable[[], object], calls: int = 3) -> float:
    """The shortest wall time of `calls` calls of `call()` in ms (no warm-up call)."""
    best = float("inf")
    for _ in range(calls):
        start = time.perf_counter()
        jax.block_until_ready(call())
        best = min(best, time.perf_counter() - start)
    return best * 1e3


def _seeds_ms_per_seed(config: Config, counts: Sequence[int], rounds: int) -> dict[str, float]:
    """Per-seed ms of one update of each number of vmapped seeds, and of one seed's update
    not vmapped at all ("unbatched", the single-seed cost they are measured against), in
    interleaved rounds (the minimum of 3 calls per round, the median over rounds): measured one
    count after the other, the machine's drift decided the comparison (55.0, 53.4 and 49.7 ms
    per seed for 1, 2 and 4 SAME seeds in one such run, 46.5, 48.4 and 55.8 interleaved)."""
    calls = {"unbatched": (update_call(config), 1)}
    calls |= {str(n): (seeds_update_call(config, n), n) for n in counts}
    for call, _ in calls.values():
        jax.block_until_ready(call())
        jax.block_until_ready(call())
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(rounds):
        for name, (call, n) in calls.items():
            times[name].append(best_ms(call) / n)
    return {name: float(np.median(t)) for name, t in times.items()}


def efficiency_rounds(
    calls: dict[str, tuple[Callable[[], object], int]],
    gflop_per_update: float,
    rounds: int,
    size: int = 1024,
) -> dict[str, dict[str, float]]:
    """The matmul rate and each of `calls` ({name: (call, updates per call)}) timed in
    interleaved rounds (the minimum of 3 calls each per round): per name, the median ms per
    update and the median over rounds of that round's efficiency (the update's GFLOP/s over
    the same round's matmul rate), and the median matmul rate under "matmul". On a machine
    whose speed drifts from minute to minute (the matmul rate read 100 to 148 GFLOP/s within
    one such run) a rate taken at another moment than the update moves the ratio by a third."""
    matmul = matmul_call(size)
    for call, _ in (*calls.values(), (matmul, 1)):
        jax.block_until_ready(call())
        jax.block_until_ready(call())
    rates, ms = [], {name: [] for name in calls}
    for _ in range(rounds):
        rates.append(float(matmul_rate(best_ms(matmul), size)))
        for name, (call, per_call) in calls.items():
            ms[name].append(best_ms(call) / per_call)
    result = {"matmul": {"gflops": float(np.median(rates))}}
    for name, times in ms.items():
        ratios = [efficiency(gflop_per_update, [t], r) for t, r in zip(times, rates, strict=True)]
        result[name] = {"ms": float(np.median(times)), "efficiency": float(np.median(ratios))}
    return result


def loop_timer(
    config: Config, steps: int = 500, num_seeds: int = 1, replay_size: int | None = None
) -> Callable[[], float]:
    """Compile a training chunk of `num_seeds` seeds (past one, as `modqn train --seeds` runs
    them: `train.seed_layout`) and fill the replay memory (`replay_size`, default `steps`);
    returns a function that times the next chunk, in whole-loop environment steps per second
    per seed (acting, env, replay, updates), past the warm-up so that every `train_period`
    steps include a gradient update. Each call goes on from where the last one ended."""
    from modqn.agent.loop import make_train, over_seeds, seed_keys

    train = dataclasses.replace(
        config.train,
        learning_starts=0,
        chunk_steps=steps,
        total_steps=steps,
        replay_size=replay_size or steps,
    )
    trainer = make_train(config.replace(train=train))
    if num_seeds == 1:
        run_chunk = jax.jit(trainer.run_chunk)
        state = trainer.init(jax.random.PRNGKey(0))
    else:
        run_chunk = jax.jit(over_seeds(trainer.run_chunk, config.train.seed_layout))
        state = jax.vmap(trainer.init)(seed_keys(0, num_seeds))
    state, _ = run_chunk(state, jnp.int32(0))  # compile, fill the memory
    jax.block_until_ready(state)
    t = steps

    def timed() -> float:
        nonlocal state, t
        start = time.perf_counter()
        state, _ = run_chunk(state, jnp.int32(t))
        jax.block_until_ready(state)
        t += steps
        return steps / (time.perf_counter() - start)

    return timed


def loop_steps_per_s(config: Config, steps: int = 500) -> float:
    """Whole-loop environment steps per second of one seed in this process."""
    return loop_timer(config, steps)()


def _worker_config(argv: list[str]) -> Config:
    """The config of a pinned worker from its arguments: padding, border."""
    return Config(network=NetworkConfig(padding=argv[0], border=int(argv[1])))


def _loop_worker(argv: list[str]) -> None:
    """One of `pinned_all_at_once`'s processes: one seed's whole loop, in steps per second."""
    _ready_then_time(loop_timer(_worker_config(argv)))


def _update_worker(argv: list[str]) -> None:
    """One of `pinned_all_at_once`'s processes: the default update timed in 6 rounds
    interleaved with the matmul on this process's core (`efficiency_rounds`), as
    {"ms": ms per update, "matmul_gflops": this core's matmul rate}."""
    config = _worker_config(argv)
    call = update_call(config)
    gflop_per_update = count_update_flops(config.network, BATCH_SIZE, NUM_OBJECTIVES) / 1e9
    jax.block_until_ready(call())  # compiled before "ready"

    def timed() -> dict[str, float]:
        measured = efficiency_rounds({"update": (call, 1)}, gflop_per_update, rounds=6)
        return {"ms": measured["update"]["ms"], "matmul_gflops": measured["matmul"]["gflops"]}

    _ready_then_time(timed)


def _seeds_loop_worker(argv: list[str]) -> None:
    """A pinned process of benchmarks/seed_layout.py: the quick preset's loop of `argv[1]`
    seeds laid out as `argv[0]` (vmap or map), median steps per second per seed of `argv[2]`
    chunks of 400 steps."""
    layout, num_seeds, chunks = argv[0], int(argv[1]), int(argv[2])
    config = Config.quick()
    config = config.replace(train=dataclasses.replace(config.train, seed_layout=layout))
    timed = loop_timer(config, steps=400, num_seeds=num_seeds, replay_size=10_000)
    _ready_then_time(lambda: float(np.median([timed() for _ in range(chunks)])))


def _ready_then_time(timed: Callable[[], object]) -> None:
    """Say "ready" (compiled and set up), wait for a line on stdin, print `timed()` as JSON."""
    print("ready", flush=True)
    sys.stdin.readline()
    print(json_module.dumps(timed()), flush=True)


def pinned_all_at_once(worker: str, padding: str, border: int = 0) -> list | None:
    """`worker`'s figure (`_loop_worker` or `_update_worker`) in one process per core, each
    pinned to its core as `modqn.host.parallel` pins its workers, all timed at the same moment once
    every one is set up; None with fewer than 2 cores to pin to."""
    import os

    if not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2:
        return None
    cores = len(os.sched_getaffinity(0))
    return pinned_at_once(worker, [[padding, str(border)]] * cores)


def pinned_at_once(worker: str, args: list[list[str]]) -> list:
    """`worker(args[i])`'s figure (read back from JSON) in process i, the processes pinned to
    this process's cores split into `len(args)` groups, all timed at the same moment once
    every one is set up."""
    import os

    from modqn.host.parallel import core_groups, pinned_python, wait_or_kill

    groups = core_groups(len(args), os.sched_getaffinity(0))
    if groups is None:
        raise RuntimeError(f"{len(args)} pinned processes need as many cores")
    pipes = {"stdin": subprocess.PIPE, "stdout": subprocess.PIPE, "text": True}
    procs = [
        pinned_python(g, "modqn.apps.bench.train_bench", worker, a, **pipes)
        for g, a in zip(groups, args, strict=True)
    ]
    try:
        for p in procs:
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError(f"a pinned {worker} process failed (exit code {p.wait()})")
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        return [json_module.loads(p.stdout.readline()) for p in procs]
    finally:
        for p in procs:  # a closed stdin lets a waiting process go on and exit
            p.stdin.close()
        wait_or_kill(procs, 60.0)
        for p in procs:
            p.stdout.close()


def efficiency(gflop_per_update: float, ms_per_update: Sequence[float], peak: float) -> float:
    """Achieved GFLOP/s of updates running at the same time, one per entry of
    `ms_per_update` (one process each), summed and divided by the matmul rate `peak`."""
    return sum(gflop_per_update / (ms / 1e3) for ms in ms_per_update) / peak


def run_train_bench(
    padding: str = "VALID",
    border: int = 0,
    seeds: tuple[int, ...] = (1, 2, 4),
    repeats: int = 20,
    rounds: int = 8,
    json: bool = False,
) -> dict:
    """Measure update and acting costs; returns (and with `json=True` prints) a flat dict.

    `ms_per_update` and `efficiency` are for the default ("auto") layout and convolution on
    this backend (`..._in_loop`: the same update inside a `lax.scan`, as training runs it),
    timed in `rounds` rounds interleaved with the matmul (`efficiency_rounds`);
    `layouts` has every combination, `seeds_ms_per_seed` the vmapped-seed cost beside one
    seed's unbatched update,
    `loop_env_steps_per_s` one seed's whole training loop in this process and
    `pinned_processes_...` the update and the loop in one process per core, all at once
    (`pinned_processes_efficiency`: their updates' GFLOP/s together over their cores' matmul
    rates together, each process timing its own core's matmul interleaved with its updates).
    """
    base = Config(network=NetworkConfig(padding=padding, border=border))
    default = make_network(base.network, CLEANER_SPEC)
    flops = count_flops(base.network)
    gflop_per_update = count_update_flops(base.network, BATCH_SIZE, NUM_OBJECTIVES) / 1e9

    def with_network(**changes) -> Config:
        return base.replace(network=dataclasses.replace(base.network, **changes))

    layouts = {}
    for conv in get_args(Conv)[1:]:  # each but "auto"
        for layout in get_args(Layout)[1:]:
            layouts[f"{layout}/{conv}"] = _update_ms(
                with_network(layout=layout, conv=conv), repeats
            )
        layouts[f"shared/{conv}"] = _update_ms(with_network(trunk="shared", conv=conv), repeats)
    default_name = f"{default.layout}/{default.conv}"
    updates_in_loop = 4
    measured = efficiency_rounds(
        {
            "alone": (update_call(base), 1),
            "in_loop": (update_in_loop_call(base, updates_in_loop), updates_in_loop),
        },
        gflop_per_update,
        rounds=rounds,
    )
    peak = measured["matmul"]["gflops"]
    ms_per_update = measured["alone"]["ms"]
    per_seed = _seeds_ms_per_seed(base, seeds, rounds=4)
    result = {
        "padding": padding,
        "border": border,
        "backend": jax.default_backend(),
        "default_layout": default_name,
        "ms_per_update": ms_per_update,
        "gflop_per_update": gflop_per_update,
        "mflop_forward_per_observation": flops / 1e6,
        "matmul_gflops": peak,
        "achieved_gflops": gflop_per_update / (ms_per_update / 1e3),
        "efficiency": measured["alone"]["efficiency"],
        "ms_per_update_in_loop": measured["in_loop"]["ms"],
        "efficiency_in_loop": measured["in_loop"]["efficiency"],
        "efficiency_rounds": rounds,
        "layouts_ms_per_update": layouts,
        "acting_ms": _acting_ms(base, repeats),
        "seeds_ms_per_seed": per_seed,
        "loop_env_steps_per_s": loop_steps_per_s(base),
    }
    # One process per core, all at once (as the reproduction trains its two variants).
    pinned = pinned_all_at_once("_update_worker", padding, border) or []
    pinned_loops = pinned_all_at_once("_loop_worker", padding, border)
    pinned_ms = [p["ms"] for p in pinned]
    pinned_rates = [p["matmul_gflops"] for p in pinned]
    result["pinned_processes_ms_per_update"] = pinned_ms or None
    result["pinned_processes_matmul_gflops"] = pinned_rates or None
    result["pinned_processes_efficiency"] = (
        efficiency(gflop_per_update, pinned_ms, sum(pinned_rates)) if pinned else None
    )
    result["pinned_processes_loop_env_steps_per_s"] = pinned_loops
    result["pinned_processes_total_env_steps_per_s"] = (
        None if pinned_loops is None else sum(pinned_loops)
    )
    if json:
        print(json_module.dumps(result))
    return result


if __name__ == "__main__":
    run_train_bench(json=True)
