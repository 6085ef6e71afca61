"""Tests for one gradient update and the target update."""

import dataclasses
import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from modqn.agent.learner import (
    clip_by_tensor_norm,
    init_learner,
    make_optimizer,
    make_update,
    update_target,
)
from modqn.agent.networks import make_network
from modqn.agent.replay import Transition
from modqn.config import Config, NetworkConfig, TrainConfig
from modqn.envs.cleaner.cleaner import CLEANER_SPEC

CONFIG = Config(
    network=NetworkConfig(padding="VALID", hidden=16),
    train=TrainConfig(batch_size=8, replay_size=100, learning_rate=1e-3, max_grad_norm=1.0),
)
"""Each tensor's gradient clipped at norm 1, where clipping bites. Most tests run CONFIG's
update: one compiled program, loaded from the session's cache after its first compile."""


def _batch(seed, batch=CONFIG.train.batch_size):
    rng = np.random.default_rng(seed)
    return Transition(
        obs_tm1=jnp.asarray(rng.integers(0, 256, (batch, 50, 50, 1), dtype=np.uint8)),
        action=jnp.asarray(rng.integers(0, 3, batch), jnp.int32),
        reward=jnp.asarray(rng.choice([-1.0, 0.0, 1.0], (batch, 3)), jnp.float32),
        terminated=jnp.asarray(rng.random(batch) < 0.3),
        obs_t=jnp.asarray(rng.integers(0, 256, (batch, 50, 50, 1), dtype=np.uint8)),
    )


@functools.cache  # one update function, and so one trace and compile, per config
def _setup(config=CONFIG):
    network = make_network(config.network, CLEANER_SPEC)
    state = jax.jit(functools.partial(init_learner, config, network))(jax.random.key(0))
    return network, state, make_update(config, network)


def _assert_same_adam_step(a, b):
    """Params after one Adam step from the same start, computed by two programs. Adam's first
    step is about lr * sign(g): where |g| is near Adam's eps, a rounding difference in g moves
    an entry by up to lr. Elsewhere the two agree to 1e-4."""
    lr = CONFIG.train.learning_rate
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        off = np.abs(np.asarray(x) - np.asarray(y)) > 1e-4 + 1e-4 * np.abs(np.asarray(y))
        assert np.mean(off) < 1e-3, f"{off.sum()} of {off.size} entries differ"
        np.testing.assert_allclose(x, y, atol=2 * lr)


def _differs(a, b):
    return any(
        not np.array_equal(x, y)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def test_update_changes_params_not_target_and_copy():
    _, state, update = _setup()
    new, metrics = jax.jit(update)(state, _batch(0))
    assert _differs(new.params, state.params)
    jax.tree.map(np.testing.assert_array_equal, new.target_params, state.target_params)
    # Every objective's network and scaling parameters learn.
    for old_tree, new_tree in zip(state.params, new.params, strict=True):
        assert _differs(old_tree["network"], new_tree["network"])
        assert _differs(old_tree["scaling"], new_tree["scaling"])
    assert np.isfinite(float(metrics["loss"])) and metrics["loss_q"].shape == (3,)
    copied = update_target(new)
    jax.tree.map(np.testing.assert_array_equal, copied.target_params, new.params)


def test_modqn_learns_no_decision_values():
    _, state, update = _setup()
    new, metrics = jax.jit(update)(state, _batch(0), jnp.asarray(False))
    for old_tree, new_tree in zip(state.params, new.params, strict=True):
        # The decision-value head and the scaling get no gradient: exactly as they were.
        jax.tree.map(np.testing.assert_array_equal, new_tree["scaling"], old_tree["scaling"])
        old_head, new_head = old_tree["network"]["head"], new_tree["network"]["head"]
        jax.tree.map(
            np.testing.assert_array_equal, new_head["decision_value"], old_head["decision_value"]
        )
        for layer in ("value", "advantage", "value_hidden"):  # the Q-function learns
            assert _differs(new_head[layer], old_head[layer])
        assert _differs(old_tree["network"]["torso"], new_tree["network"]["torso"])
    assert float(metrics["loss"]) == pytest.approx(float(jnp.sum(metrics["loss_q"])), rel=1e-6)
    assert float(jnp.min(metrics["loss_decision_value"])) > 0  # computed, and reported


@pytest.mark.production_flags
def test_jit_matches_no_jit(production_jit):
    _, state, update = _setup()
    batch = _batch(1)
    jitted, jitted_metrics = production_jit(update)(state, batch)
    with jax.disable_jit():
        eager, eager_metrics = update(state, batch)
    np.testing.assert_allclose(jitted_metrics["grad_norm"], eager_metrics["grad_norm"], rtol=1e-4)
    _assert_same_adam_step(jitted, eager)
    np.testing.assert_allclose(jitted_metrics["loss"], eager_metrics["loss"], rtol=1e-5)


@pytest.mark.parametrize(
    ("layout", "conv"), [("stacked", "flax"), ("unrolled", "flax"), ("fused", "mixed")]
)
def test_layouts_same_update(layout, conv):
    other = Config(
        network=NetworkConfig(padding="VALID", hidden=16, layout=layout, conv=conv),
        train=CONFIG.train,
    )
    # The reference is pinned to what CONFIG's "auto" is on CPU (unrolled/mixed, the program
    # the other tests compile): it differs from every compared case in layout or conv, so no
    # case compares a program with itself.
    reference = Config(
        network=NetworkConfig(padding="VALID", hidden=16, layout="unrolled", conv="mixed"),
        train=CONFIG.train,
    )
    _, state, update = _setup(reference)
    _, _, update_other = _setup(other)
    batch = _batch(2)
    a, metrics_a = jax.jit(update)(state, batch)
    b, metrics_b = jax.jit(update_other)(state, batch)
    np.testing.assert_allclose(metrics_a["grad_norm"], metrics_b["grad_norm"], rtol=1e-4)
    np.testing.assert_allclose(metrics_a["loss"], metrics_b["loss"], rtol=1e-5)
    _assert_same_adam_step(a.params, b.params)


def test_no_retracing():
    _, state, update = _setup()

    step = jax.jit(chex.assert_max_traces(update, n=1))  # keeps update's name: the same program
    for seed in range(3):
        state, _ = step(state, _batch(seed))
    chex.clear_trace_counter()


def test_clipping_disabled_and_shared_trunk():
    config = Config(
        network=NetworkConfig(padding="VALID", hidden=16, trunk="shared"),
        train=TrainConfig(batch_size=8, replay_size=100, max_grad_norm=0.0),
    )
    _, state, update = _setup(config)
    new, metrics = jax.jit(update)(state, _batch(3))
    assert _differs(new.params["trunk"], state.params["trunk"])
    assert float(metrics["grad_norm"]) > 0


def test_tensor_norm_clipping_scales_only_the_tensors_above_the_norm():
    # The reference's baselines DQN clips each variable's gradient apart (tf.clip_by_norm).
    grads = {"big": jnp.array([12.0, 16.0]), "small": jnp.array([3.0, 4.0])}  # norms 20, 5
    clipped, _ = clip_by_tensor_norm(10.0).update(grads, optax.EmptyState())
    np.testing.assert_allclose(clipped["big"], [6.0, 8.0], rtol=1e-6)
    np.testing.assert_array_equal(clipped["small"], grads["small"])
    zero, _ = clip_by_tensor_norm(10.0).update({"z": jnp.zeros(3)}, optax.EmptyState())
    np.testing.assert_array_equal(zero["z"], 0.0)
    # An infinite norm clips nothing (inf / inf would make NaN of every gradient).
    unclipped, _ = clip_by_tensor_norm(float("inf")).update(grads, optax.EmptyState())
    np.testing.assert_array_equal(unclipped["big"], grads["big"])


@pytest.mark.parametrize("grad_clip", ["per_tensor", "global"])
def test_optimizer_clips_as_configured(grad_clip):
    # Adam's first step is -lr * g / (|g| + eps): with eps far above |g|, it is -lr * g / eps,
    # so the update shows the clipped gradient itself.
    lr, eps = 1e-3, 1e6
    train = dataclasses.replace(
        CONFIG.train, learning_rate=lr, adam_eps=eps, max_grad_norm=10.0, grad_clip=grad_clip
    )
    optimizer = make_optimizer(CONFIG.replace(train=train), CLEANER_SPEC.objectives)
    params = {"big": jnp.zeros(2), "small": jnp.zeros(2)}
    grads = {"big": jnp.array([12.0, 16.0]), "small": jnp.array([3.0, 4.0])}  # norms 20, 5
    updates, _ = optimizer.update(grads, optimizer.init(params), params)
    if grad_clip == "per_tensor":
        expected = {"big": grads["big"] / 2, "small": grads["small"]}
    else:
        expected = jax.tree.map(lambda g: g * 10.0 / np.sqrt(20.0**2 + 5.0**2), grads)
    for name in grads:
        np.testing.assert_allclose(updates[name], -lr * expected[name] / eps, rtol=1e-4)


@pytest.mark.parametrize("grad_clip", ["per_tensor", "global"])
def test_frozen_modules_stay_and_the_others_learn_as_without_freezing(grad_clip):
    free = CONFIG.replace(train=dataclasses.replace(CONFIG.train, grad_clip=grad_clip))
    frozen = free.replace(train=dataclasses.replace(free.train, frozen=("ca", "rg")))
    _, state, update = _setup(free)
    _, frozen_state, frozen_update = _setup(frozen)
    assert jax.tree.structure(frozen_state.params) == jax.tree.structure(state.params)
    b, _ = jax.jit(frozen_update)(frozen_state, _batch(4))
    for i in (0, 2):  # ca and rg: exactly as they were
        jax.tree.map(np.testing.assert_array_equal, b.params[i], state.params[i])
    if grad_clip == "per_tensor":  # CONFIG's own update, with each tensor clipped apart
        a, _ = jax.jit(update)(state, _batch(4))
        # The learning module's update does not depend on the frozen ones.
        for x, y in zip(jax.tree.leaves(b.params[1]), jax.tree.leaves(a.params[1]), strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7)
    assert _differs(b.params[1]["network"], state.params[1]["network"])
    assert _differs(b.params[1]["scaling"], state.params[1]["scaling"])
    # Frozen modules have no optimiser state: Adam's moments cover the learning module only.
    moments = sum(x.size for x in jax.tree.leaves(b.opt_state))
    assert moments < sum(x.size for x in jax.tree.leaves(state.opt_state)) / 2
