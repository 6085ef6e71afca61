"""Started in a pinned process by tests/host/test_parallel.py (not a test file): one learner update
of the smoke preset, 2 seeds vmapped as the runner trains them, summarised as a digest, so that
a process on one core with the one-core XLA flags can be compared with the calling process."""

import functools
import hashlib
import os

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.learner import init_learner, make_update
from modqn.agent.networks import make_network
from modqn.agent.replay import Transition
from modqn.config import Config
from modqn.envs.cleaner.cleaner import CLEANER_SPEC

SEEDS = 2


def update_digest() -> str:
    """sha256 of every parameter and metric after one update, to the last bit."""
    config = Config.smoke()
    network = make_network(config.network, CLEANER_SPEC)
    init = jax.vmap(functools.partial(init_learner, config, network))
    state = jax.jit(init)(jax.random.split(jax.random.key(0), SEEDS))
    rng = np.random.default_rng(0)
    shape = (SEEDS, config.train.batch_size)
    batch = Transition(
        obs_tm1=jnp.asarray(rng.integers(0, 256, (*shape, 50, 50, 1), dtype=np.uint8)),
        action=jnp.asarray(rng.integers(0, 3, shape), jnp.int32),
        reward=jnp.asarray(rng.choice([-1.0, 0.0, 1.0], (*shape, 3)), jnp.float32),
        terminated=jnp.asarray(rng.random(shape) < 0.3),
        obs_t=jnp.asarray(rng.integers(0, 256, (*shape, 50, 50, 1), dtype=np.uint8)),
    )
    state, metrics = jax.jit(jax.vmap(make_update(config, network)))(state, batch)
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves((state.params, state.opt_state, metrics)):
        digest.update(np.asarray(leaf).tobytes())
    return digest.hexdigest()


def main(argv: list[str]) -> None:
    print(f"XLA_FLAGS={os.environ.get('XLA_FLAGS', '')}", flush=True)
    print(f"digest={update_digest()}", flush=True)
