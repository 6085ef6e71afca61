"""Tests for the Q, decision-value and scaling losses on hand-made batches."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.agent.losses import (
    coupled_reward,
    decision_reward,
    decision_value_td_error,
    double_q_td_error,
    modqn_loss,
    scaling_loss,
    td_penalty,
)
from modqn.agent.networks import NetworkOutput, make_network
from modqn.config import NetworkConfig, TrainConfig
from modqn.envs.cleaner.cleaner import CLEANER_SPEC


def test_double_q_uses_online_argmax_and_target_value():
    q_tm1 = jnp.array([1.0, 2.0, 3.0])
    selector = jnp.array([0.0, 5.0, 1.0])  # online on s': a* = 1
    value = jnp.array([10.0, 20.0, 30.0])  # target on s': max would be 30
    td = double_q_td_error(q_tm1, jnp.int32(2), jnp.float32(1.0), jnp.float32(0.5), value, selector)
    assert float(td) == pytest.approx(1.0 + 0.5 * 20.0 - 3.0)


def test_decision_value_td_error():
    d_tm1, rho_t, discount_t, d_t = (jnp.float32(x) for x in (2.0, 1.0, 0.9, 3.0))
    td = decision_value_td_error(d_tm1, rho_t, discount_t, d_t)
    assert float(td) == pytest.approx(1.0 + 0.9 * 3.0 - 2.0)


def test_penalties():
    x = jnp.array([0.5, -2.0, 3.0])
    np.testing.assert_allclose(td_penalty(x, True), [0.125, 1.5, 2.5])
    np.testing.assert_allclose(td_penalty(x, False), [0.25, 4.0, 9.0])


def test_rewards():
    r = jnp.array([[-1.0, 1.0, 0.5], [0.0, 0.0, -1.0]])
    np.testing.assert_allclose(coupled_reward(r, 0.1), [[-0.95, 1.05, 0.55], [-0.1, -0.1, -1.1]])
    np.testing.assert_allclose(decision_reward(r), [[1.0, 1.0, 0.5], [0.0, 0.0, 1.0]])


def test_scaling_loss_formula():
    d = jnp.array([0.2, 0.4, 0.9])
    expected = (0.5 - 0.5) ** 2 + (1 - 0.7) ** 2
    assert float(scaling_loss(d)) == pytest.approx(expected)
    assert float(scaling_loss(jnp.array([0.0, 1.0]))) == pytest.approx(0.0)


def _outputs(q, dv, d):
    return NetworkOutput(
        q=jnp.asarray(q), decision_value=jnp.asarray(dv), scaled_decision_value=jnp.asarray(d)
    )


def test_modqn_loss_by_hand():
    # O = 2 objectives, B = 2 transitions, A = 2 actions; squared errors, no coupling.
    config = TrainConfig(discount=0.5, huber=False, reward_coupling=0.0)
    online_tm1 = _outputs(
        [[[1.0, 0.0], [0.0, 2.0]], [[3.0, 1.0], [0.0, 0.0]]],
        [[1.0, 0.0], [2.0, 1.0]],
        [[0.25, 0.75], [0.5, 0.5]],
    )
    online_t = _outputs(
        [[[0.0, 1.0], [1.0, 0.0]], [[1.0, 0.0], [0.0, 1.0]]],
        [[9.0, 9.0], [9.0, 9.0]],
        [[0.5, 0.5], [0.5, 0.5]],
    )
    target_t = _outputs(
        [[[4.0, 2.0], [6.0, 8.0]], [[2.0, 10.0], [4.0, 4.0]]],
        [[2.0, 4.0], [0.0, 6.0]],
        [[0.5, 0.5], [0.5, 0.5]],
    )
    a_tm1 = jnp.array([0, 1])
    r_t = jnp.array([[1.0, -1.0], [0.0, 0.5]])  # [B, O]
    terminated = jnp.array([False, True])
    loss, metrics = modqn_loss(online_tm1, online_t, target_t, a_tm1, r_t, terminated, config)
    # Objective 0: b0 a*=1 -> target 1 + .5 * 2 = 2, q=1, td 1; b1 terminal -> 0 - 2 = -2.
    # Objective 1: b0 a*=0 -> -1 + .5 * 2 = 0, q=3, td -3; b1 terminal -> 0.5 - 0 = 0.5.
    np.testing.assert_allclose(metrics["loss_q"], [(1 + 4) / 2, (9 + 0.25) / 2])
    # D targets: rho=|r|. Obj 0: 1 + .5*2 - 1 = 1; 0 - 0 = 0. Obj 1: 1 + .5*0 - 2 = -1; .5 - 1.
    np.testing.assert_allclose(metrics["loss_decision_value"], [0.5, (1 + 0.25) / 2])
    np.testing.assert_allclose(metrics["loss_scaling"], [0.25, 1.0])
    total = 2.5 + 4.625 + 0.5 + 0.625 + 0.25 + 1.0
    assert float(loss) == pytest.approx(total)
    np.testing.assert_allclose(metrics["mean_scaled_decision_value"], [0.5, 0.5])
    # MODQN, its decision values disabled during training: the Q losses alone, the others
    # still reported.
    args = (online_tm1, online_t, target_t, a_tm1, r_t, terminated, config)
    q_only, same = modqn_loss(*args, learn_decision_values=jnp.asarray(False))
    assert float(q_only) == pytest.approx(2.5 + 4.625)
    for name in ("loss_q", "loss_decision_value", "loss_scaling"):
        np.testing.assert_allclose(same[name], metrics[name])


def test_coupling_enters_q_loss_not_decision_loss():
    config = TrainConfig(discount=0.0, huber=False, reward_coupling=0.1)
    zeros = _outputs(jnp.zeros((2, 1, 2)), jnp.zeros((2, 1)), jnp.full((2, 1), 0.5))
    r_t = jnp.array([[1.0, -3.0]])
    _, metrics = modqn_loss(zeros, zeros, zeros, jnp.array([0]), r_t, jnp.array([False]), config)
    np.testing.assert_allclose(metrics["loss_q"], [0.8**2, 3.2**2], rtol=1e-6)
    np.testing.assert_allclose(metrics["loss_decision_value"], [1.0, 9.0], rtol=1e-6)


def test_scaling_loss_gradient_skips_decision_value_head():
    network = make_network(NetworkConfig(padding="VALID", hidden=8, conv="flax"), CLEANER_SPEC)
    params = jax.jit(network.init)(jax.random.key(0))
    obs = jnp.asarray(np.random.default_rng(0).integers(0, 256, (4, 50, 50, 1), dtype=np.uint8))

    def loss(p):
        return jnp.sum(jax.vmap(scaling_loss)(network.apply(p, obs).scaled_decision_value))

    grads = jax.jit(jax.grad(loss))(params)
    for tree in grads:
        for leaf in jax.tree.leaves(tree["network"]):
            np.testing.assert_array_equal(leaf, 0.0)
        assert float(jnp.abs(tree["scaling"]["w"])) > 0
        assert float(jnp.abs(tree["scaling"]["b"])) > 0
