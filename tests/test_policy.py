"""The weight-conditioned policy face: eval(obs, w) drives the Gymnasium env."""

from pathlib import Path

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import modqn  # noqa: F401  (registers cleaner-v0)
from modqn.agent.networks import make_network
from modqn.agent.scalarization import q_sigma
from modqn.config import Config, ConfigError
from modqn.envs.cleaner.cleaner import CLEANER_SPEC
from modqn.host.checkpoint import Run
from modqn.policy import MODQNPolicy

CONFIG = Config.smoke()
NET = make_network(CONFIG.network, CLEANER_SPEC)
PARAMS = jax.jit(jax.vmap(NET.init))(jax.random.split(jax.random.key(3), 2))  # [S = 2, ...]
_apply = jax.jit(NET.apply)


def reference_action(params, obs, w, use_dv=True):
    out = _apply(params, jnp.asarray(obs)[None])
    d = out.scaled_decision_value[:, 0] if use_dv else jnp.ones(3)
    return int(jnp.argmax(q_sigma(out.q[:, 0], d, jnp.asarray(w, jnp.float32), jnp.zeros(3))))


def test_drives_the_gymnasium_env():
    env = gymnasium.make("cleaner-v0")
    obs, _ = env.reset(seed=0)
    run = Run(Path("x"), CONFIG, (0, 1), PARAMS, "best", spec=CLEANER_SPEC)
    policy = MODQNPolicy(run, seed_index=1, mu_scale=0.0)
    seed1 = jax.tree.map(lambda x: x[1], PARAMS)
    for _ in range(5):
        w = np.array([0.5, 0.3, 0.2])
        action = policy.eval(obs, w)
        assert isinstance(action, int) and action == reference_action(seed1, obs, w)
        obs, reward, terminated, truncated, _ = env.step(action)
        assert reward.shape == (3,)  # the vector reward, one entry per objective
        assert not (terminated or truncated)
    assert policy.last_decision_values.shape == (1, 3)
    env.close()


def test_batched_act_and_variants():
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 256, size=(4, 50, 50, 1), dtype=np.uint8)
    weights = np.array([[1, 1, 1], [1, 0, 0], [0, 1, 0], [0.2, 0.3, 0.5]])
    # Decisive decision values: b = +-20 puts d near 1 for ca and near 0 for fc and rg, so the
    # variants disagree (at init every d is ~0.5 and both would pick the same actions).
    single = tuple(
        {**head, "scaling": {"w": jnp.float32(1.0), "b": jnp.float32(b)}}
        for head, b in zip(jax.tree.map(lambda x: x[0], PARAMS), (20.0, -20.0, -20.0), strict=True)
    )
    picked = {}
    for use_dv in (True, False):
        policy = MODQNPolicy(
            single, CONFIG.network, use_decision_values=use_dv, mu_scale=0.0, spec=CLEANER_SPEC
        )
        picked[use_dv] = policy.act(obs, weights)
        pairs = zip(obs, weights, strict=True)
        expected = [reference_action(single, o, w, use_dv) for o, w in pairs]
        np.testing.assert_array_equal(picked[use_dv], expected)
    assert np.any(picked[True] != picked[False])
    np.testing.assert_array_equal(policy.last_decision_values, np.ones((4, 3)))
    assert policy.act(obs, [1, 1, 1]).shape == (4,)


def test_bad_inputs():
    policy = MODQNPolicy(PARAMS, CONFIG.network, spec=CLEANER_SPEC)
    obs = np.zeros((50, 50, 1), np.uint8)
    with pytest.raises(ConfigError, match="expected 3 weights"):
        policy.eval(obs, [1, 1])
    with pytest.raises(ConfigError, match="non-negative"):
        policy.eval(obs, [1, -1, 0])
    with pytest.raises(ValueError, match="obs"):
        policy.act(obs, [1, 1, 1])
    # A float image (say scaled to [0, 1]) is not cast to an almost black one.
    for bad in (obs[None] / 255.0, np.full((1, 50, 50, 1), 256, np.int32)):
        with pytest.raises(ValueError, match="obs: expected cleaner-v0's uint8 images"):
            policy.act(bad, [1, 1, 1])
    in_range = np.full((1, 50, 50, 1), 200, np.int64)
    np.testing.assert_array_equal(
        policy.act(in_range, [1, 1, 1]), policy.act(in_range.astype(np.uint8), [1, 1, 1])
    )
    two = np.zeros((2, 50, 50, 1), np.uint8)
    with pytest.raises(ValueError, match=r"keys: expected \[2\] keys, got \(3,\)"):
        policy.act(two, [1, 1, 1], keys=jax.random.split(jax.random.key(0), 3))
    with pytest.raises(ConfigError, match="must be at most 1e"):
        policy.eval(obs, [1e39, 0, 0])  # inf in float32, and inf * 0 a NaN in q_sigma
    with pytest.raises(ConfigError, match="seed_index"):
        MODQNPolicy(PARAMS, CONFIG.network, seed_index=2, spec=CLEANER_SPEC)
    with pytest.raises(ConfigError, match="network_config"):
        MODQNPolicy(PARAMS)
