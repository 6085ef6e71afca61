"""The quick preset's update (VALID, batch 32) with 0, 1 and 2 modules frozen, interleaved.

python benchmarks/frozen_modules.py [--rounds 15] [--calls 10]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from modqn.config import Config
from modqn.learner import init_learner, make_update
from modqn.networks import make_network
from modqn.replay import Transition

FROZEN = ((), ("rg",), ("ca", "fc"))


def random_batch(batch_size: int, seed: int = 0) -> Transition:
    rng = np.random.default_rng(seed)
    obs = (batch_size, 50, 50, 1)
    return Transition(
        obs_tm1=jnp.asarray(rng.integers(0, 256, obs, dtype=np.uint8)),
        action=jnp.asarray(rng.integers(0, 3, batch_size), jnp.int32),
        reward=jnp.asarray(rng.choice([-1.0, 0.0, 1.0], (batch_size, 3)), jnp.float32),
        terminated=jnp.asarray(rng.random(batch_size) < 0.1),
        obs_t=jnp.asarray(rng.integers(0, 256, obs, dtype=np.uint8)),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--calls", type=int, default=10)
    args = parser.parse_args()
    base = Config.quick()
    batch = random_batch(base.train.batch_size)
    updates = {}
    for frozen in FROZEN:
        config = base.replace(train=dataclasses.replace(base.train, frozen=frozen))
        network = make_network(config.network)
        state = init_learner(config, network, jax.random.key(0))
        update = jax.jit(make_update(config, network))
        jax.block_until_ready(update(state, batch))  # compiled outside the timing
        updates[frozen] = (update, state)
    times: dict[tuple, list[float]] = {frozen: [] for frozen in FROZEN}
    for _ in range(args.rounds):
        for frozen, (update, state) in updates.items():
            started = time.perf_counter()
            for _ in range(args.calls):
                out = update(state, batch)
            jax.block_until_ready(out)
            times[frozen].append((time.perf_counter() - started) / args.calls * 1e3)
    for frozen, ms in times.items():
        print(f"frozen {frozen or '()'}: min {min(ms):.2f} ms, median {np.median(ms):.2f} ms")


if __name__ == "__main__":
    main()
