"""Which convolution, and which JAX release, trains fastest here (docs/performance.md,
"The convolution of a view with a border" and "JAX versions").

python benchmarks/conv_choice.py updates [--rounds 4]
    The quick preset's update (VALID, border 1) with each convolution, called alone and inside
    a `lax.scan` of 4 updates, the paper preset's (SAME, lax) inside the scan, and 2 seeds
    vmapped, interleaved in rounds (minimum of 3 calls per round; min and median over rounds,
    in ms per update and per seed). Run it with each JAX release's interpreter to compare them.

taskset -c 0 python benchmarks/conv_choice.py loop lax & taskset -c 1 python ... loop mixed
    The quick preset's training loop with that convolution, 3 seeds vmapped, past the warm-up:
    environment steps per second per seed for each of `--chunks` 400-step chunks. Set
    XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false to run as the
    reproduction's one-core workers do, and swap the cores between rounds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import jax
import numpy as np

from modqn.agent.networks import count_update_flops
from modqn.apps.bench.train_bench import (
    BATCH_SIZE,
    best_ms,
    loop_timer,
    matmul_call,
    matmul_rate,
    seeds_update_call,
    update_call,
    update_in_loop_call,
)
from modqn.config import Config, NetworkConfig

CONVS = ("mixed", "lax", "im2col", "flax")


def _network(padding: str, border: int, conv: str) -> Config:
    return Config(network=NetworkConfig(padding=padding, border=border, conv=conv))


def updates(rounds: int) -> dict:
    cases = {"matmul": (matmul_call(), 1, None)}  # (call, updates per call, config)
    for conv in CONVS:
        config = _network("VALID", 1, conv)
        cases[f"border 1, {conv}, alone"] = (update_call(config), 1, config)
        cases[f"border 1, {conv}, in a scan"] = (update_in_loop_call(config, 4), 4, config)
    same = _network("SAME", 0, "lax")
    cases["SAME, lax, in a scan"] = (update_in_loop_call(same, 4), 4, same)
    two = _network("VALID", 1, "mixed")
    cases["border 1, mixed, 2 seeds, per seed"] = (seeds_update_call(two, 2), 2, two)
    for call, _, _ in cases.values():
        jax.block_until_ready(call())  # compile
    times = {name: [] for name in cases}
    for _ in range(rounds):
        for name, (call, per_call, _) in cases.items():
            times[name].append(best_ms(call) / per_call)
    rate = float(np.median(matmul_rate(times.pop("matmul"))))
    result = {"jax": jax.__version__, "matmul_gflops": round(rate, 1)}
    for name, ms in times.items():
        gflop = count_update_flops(cases[name][2].network, BATCH_SIZE, 3) / 1e9
        median = float(np.median(ms))
        result[name] = {
            "min_ms": round(min(ms), 2),
            "median_ms": round(median, 2),
            "efficiency": round(gflop / (median / 1e3) / rate, 3),
        }
    return result


def loop(conv: str, chunks: int) -> dict:
    config = Config.quick()
    config = config.replace(network=dataclasses.replace(config.network, conv=conv))
    timed = loop_timer(config, steps=400, num_seeds=3, replay_size=5_000)
    rates = [timed() for _ in range(chunks)]
    return {
        "conv": conv,
        "env_steps_per_s_per_seed": [round(r, 1) for r in rates],
        "median": round(float(np.median(rates)), 1),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    sub.add_parser("updates").add_argument("--rounds", type=int, default=4)
    loop_args = sub.add_parser("loop")
    loop_args.add_argument("conv", choices=CONVS)
    loop_args.add_argument("--chunks", type=int, default=6)
    args = parser.parse_args()
    out = updates(args.rounds) if args.what == "updates" else loop(args.conv, args.chunks)
    print(json.dumps(out))
