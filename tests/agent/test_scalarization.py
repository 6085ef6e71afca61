"""Tests for scaling, decision values, q_sigma and action selection."""

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.scalarization import (
    decision_values_used,
    q_sigma,
    scale_q,
    scaled_decision_value,
    select_action,
    tie_breaker,
)


def test_scale_q_maps_min_to_zero_max_to_one():
    np.testing.assert_allclose(scale_q(jnp.array([2.0, -1.0, 0.5])), [1.0, 0.0, 0.5])


def test_scale_q_equal_entries_no_nan():
    out = scale_q(jnp.array([3.0, 3.0, 3.0]))
    np.testing.assert_array_equal(out, [0.0, 0.0, 0.0])
    grad = jax.grad(lambda q: scale_q(q).sum())(jnp.array([3.0, 3.0, 3.0]))
    assert np.all(np.isfinite(grad))


def test_paper_worked_example_selects_middle_action():
    q = jnp.array([[0.0, 0.6, 1.0], [1.0, 0.5, 0.0]])
    scores = q_sigma(q, jnp.ones(2), jnp.ones(2), jnp.zeros(3))
    np.testing.assert_allclose(scores, [1.0, 1.1, 1.0], rtol=1e-6)
    action = select_action(jax.random.key(0), q, jnp.ones(2), jnp.ones(2), 0.0, True, 0.01)
    assert int(action) == 1


def test_q_sigma_scales_each_q_vector_first():
    # The worked example's vectors before scaling: raw sums would pick action 2 (2, 7, 10);
    # scaled to [0, 0.6, 1] and [1, 0.5, 0] they pick the middle one, as in the paper.
    q = jnp.array([[0.0, 6.0, 10.0], [-3.0, -4.0, -5.0]])
    scores = q_sigma(q, jnp.ones(2), jnp.ones(2), jnp.zeros(3))
    np.testing.assert_allclose(scores, [1.0, 1.1, 1.0], rtol=1e-6)
    action = select_action(jax.random.key(0), q, jnp.ones(2), jnp.ones(2), 0.0, True, 0.01)
    assert int(action) == 1
    # A vector with all entries equal casts no vote, whatever its size.
    flat = q_sigma(
        jnp.array([[7.0, 7.0, 7.0], [0.0, 6.0, 10.0]]), jnp.ones(2), jnp.ones(2), 0 * q[0]
    )
    np.testing.assert_allclose(flat, [0.0, 0.6, 1.0], rtol=1e-6)


def test_decision_values_used_and_tie_breaker():
    d = jnp.array([0.2, 0.7, 0.05])
    np.testing.assert_array_equal(decision_values_used(d, jnp.array(True)), d)
    np.testing.assert_array_equal(decision_values_used(d, jnp.array(False)), jnp.ones(3))
    mu = tie_breaker(jax.random.key(3), 5, 0.01)
    assert mu.shape == (5,) and np.all((mu >= 0) & (mu < 0.01))
    np.testing.assert_array_equal(mu, 0.01 * jax.random.uniform(jax.random.key(3), (5,)))


def test_decision_values_weight_objectives():
    q = jnp.array([[0.0, 0.6, 1.0], [1.0, 0.5, 0.0]])
    # Collision avoidance (first) matters most: its preferred action wins.
    scores = q_sigma(q, jnp.array([0.9, 0.1]), jnp.ones(2), jnp.zeros(3))
    np.testing.assert_allclose(scores, [0.1, 0.59, 0.9], rtol=1e-6)


def test_scaled_decision_value_range_and_formula():
    d_raw = jnp.array([-50.0, -1.0, 0.0, 2.0, 50.0])
    d = scaled_decision_value(d_raw, 2.0, 0.5)
    np.testing.assert_allclose(d, jax.nn.sigmoid(2.0 * (d_raw + 0.5)), rtol=1e-6)
    small = scaled_decision_value(jnp.array([-1.0, 0.0, 2.0]), 1.0, 0.0)
    assert np.all((small > 0) & (small < 1))
    # Gradient of D is stopped; w and b do learn.
    assert float(jax.grad(lambda x: scaled_decision_value(x, 1.0, 0.0))(0.3)) == 0.0
    assert float(jax.grad(lambda w: scaled_decision_value(0.3, w, 0.0))(1.0)) != 0.0


def test_zero_priority_removes_objective():
    q = jnp.array([[0.0, 0.6, 1.0], [5.0, -3.0, 2.0]])
    mu = jnp.array([0.001, 0.002, 0.0])
    base = q_sigma(q[:1], jnp.ones(1), jnp.ones(1), mu)
    with_zero = q_sigma(q, jnp.ones(2), jnp.array([1.0, 0.0]), mu)
    np.testing.assert_allclose(with_zero, base, rtol=1e-6)


def _per_key(select):
    """`select(key)` for each key, jitted (eagerly, each operation would compile on its own)."""
    return lambda keys: jax.jit(jax.vmap(select))(keys)


def test_use_decision_values_false_equals_unit_d():
    q = jnp.array([[0.0, 0.6, 1.0], [1.0, 0.5, 0.0], [0.2, 0.3, 0.1]])
    d = jnp.array([0.9, 0.05, 0.3])
    p = jnp.ones(3)
    keys = jax.random.split(jax.random.key(0), 200)
    off = _per_key(lambda k: select_action(k, q, d, p, 0.3, jnp.array(False), 0.01))(keys)
    unit = _per_key(lambda k: select_action(k, q, jnp.ones(3), p, 0.3, jnp.array(True), 0.01))(keys)
    np.testing.assert_array_equal(off, unit)
    # And decision values do matter when enabled.
    on = _per_key(lambda k: select_action(k, q, d, p, 0.0, jnp.array(True), 0.01))(keys)
    off0 = _per_key(lambda k: select_action(k, q, d, p, 0.0, jnp.array(False), 0.01))(keys)
    assert np.all(np.asarray(on) == 2) and np.all(np.asarray(off0) == 1)


def _actions(q, d, epsilon, exploration, n=4000):
    keys = jax.random.split(jax.random.key(42), n)
    p = jnp.ones(q.shape[0])
    fn = jax.jit(jax.vmap(lambda k: select_action(k, q, d, p, epsilon, True, 0.01, exploration)))
    return np.bincount(np.asarray(fn(keys)), minlength=3) / n


def test_epsilon_greedy_statistics():
    q = jnp.array([[0.0, 1.0, 0.0]])
    freq = _actions(q, jnp.ones(1), 0.3, "epsilon_greedy")
    # Greedy action 1 with 0.7 + 0.3/3; the others 0.1 each.
    np.testing.assert_allclose(freq, [0.1, 0.8, 0.1], atol=0.03)
    assert _actions(q, jnp.ones(1), 0.0, "epsilon_greedy")[1] == 1.0


def test_per_objective_exploration_statistics():
    q = jnp.array([[0.0, 1.0, 0.0]])
    # One objective: random Q-vector with prob. eps, then its argmax is uniform.
    freq = _actions(q, jnp.ones(1), 0.6, "per_objective")
    np.testing.assert_allclose(freq, [0.2, 0.6, 0.2], atol=0.03)
    assert _actions(q, jnp.ones(1), 0.0, "per_objective")[1] == 1.0
    # Two objectives that agree: action 1 is lost only if both are randomised... or one
    # random vector outvotes the other; at eps = 1 every action is uniform.
    q2 = jnp.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_allclose(
        _actions(q2, jnp.ones(2), 1.0, "per_objective"), [1 / 3] * 3, atol=0.03
    )


def test_mu_breaks_ties_randomly():
    q = jnp.zeros((2, 3))
    freq = _actions(q, jnp.ones(2), 0.0, "per_objective")
    np.testing.assert_allclose(freq, [1 / 3] * 3, atol=0.03)
