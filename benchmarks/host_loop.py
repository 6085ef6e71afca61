"""The host loop's cost beside its environment's own step time, in one run.

python benchmarks/host_loop.py [--env deep-sea-treasure-v0] [--steps 2000]

Prints the bare environment's steps per second (random actions, stepped and reset from
Python, as the host loop steps it) and the host loop's training steps per second (acting,
storing and learning after warm-up, `num_envs` 1), timed after one chunk of compilation.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from modqn.agent.loop import seed_keys
from modqn.config import Config
from modqn.host.gym_loop import HostEnvs, gym_spec, host_trainer


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--env", default="deep-sea-treasure-v0")
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args()
    spec = gym_spec(args.env)
    envs = HostEnvs(args.env, 1, spec)
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    started = time.perf_counter()
    for _ in range(args.steps):
        envs.step(rng.integers(spec.num_actions, size=1))
    bare = args.steps / (time.perf_counter() - started)
    envs.close()

    base = Config.quick(args.env)
    config = base.replace(
        train=dataclasses.replace(
            base.train,
            total_steps=3 * args.steps,
            chunk_steps=args.steps,
            learning_starts=args.steps // 2,
        ),
    )
    init, run_chunk = host_trainer(config)
    state = init(seed_keys(0, 1))
    state, _ = run_chunk(state, 0)  # compiles
    jax.block_until_ready(state)
    started = time.perf_counter()
    state, _ = run_chunk(state, args.steps)
    jax.block_until_ready(state)
    loop = args.steps / (time.perf_counter() - started)
    print(
        f"{args.env}: bare env {bare:,.0f} steps/s, host loop {loop:,.0f} steps/s "
        f"(the loop's share of a step: {1 - loop / bare:.0%})"
    )


if __name__ == "__main__":
    main()
