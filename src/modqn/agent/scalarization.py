"""Scaling of Q-vectors, scaled decision values, q_sigma and action selection (section 3)."""

from __future__ import annotations

from typing import Literal

import chex
import jax
import jax.numpy as jnp


def scale_q(q: jax.Array) -> jax.Array:
    """Eq. scale, section "Combining Q-values": scale(x) = (x - min x) / max(x - min x).

    q [A] -> [A] in [0, 1]. When all entries are equal the denominator is 0 and the
    vector casts no vote: zeros, never NaN (the double `where` also keeps gradients finite).
    """
    chex.assert_rank(q, 1)
    shifted = q - jnp.min(q)
    denominator = jnp.max(shifted)
    positive = denominator > 0
    return jnp.where(positive, shifted / jnp.where(positive, denominator, 1.0), 0.0)


def scaled_decision_value(decision_value: jax.Array, w: jax.Array, b: jax.Array) -> jax.Array:
    """Eq. for d_i, section "Acquiring values of decisions": d = sigmoid((D - alpha) / beta).

    Parametrised as the reference does: d = sigmoid(w * (stop_gradient(D) + b)), i.e.
    alpha = -b and beta = 1 / w; w starts at 1 and b at 0. D's gradient is stopped so the
    scaling loss trains only w and b, never the network's decision-value head.
    Broadcasts elementwise (callers pass matching shapes).
    """
    return jax.nn.sigmoid(w * (jax.lax.stop_gradient(decision_value) + b))


def decision_values_used(d: jax.Array, use_decision_values: jax.Array | bool) -> jax.Array:
    """The decision values that weigh the modules: d itself for MODQN-DV, ones for MODQN
    (section "Experiments", case (b): decision values "forcefully set to 1").

    `use_decision_values` is a bool array (sweepable without recompiling); broadcasts with d.
    """
    return jnp.where(jnp.asarray(use_decision_values), d, jnp.ones_like(d))


def tie_breaker(key: jax.Array, num_actions: int, mu_scale: jax.Array | float) -> jax.Array:
    """mu of Eq. q_sigma, section "Decision Value": "a vector containing very small random
    values", here mu_scale * u with u ~ U[0, 1)^A, so that a random action is chosen when
    every weighted vote is 0. key -> [A]."""
    return mu_scale * jax.random.uniform(key, (num_actions,))


def q_sigma(q: jax.Array, d: jax.Array, priorities: jax.Array, mu: jax.Array) -> jax.Array:
    """Eq. q_sigma, section "Decision Value": q_sigma = mu + sum_i d_i p_i scale(q_i).

    q [O, A], d [O], priorities [O], mu [A] -> [A].
    """
    chex.assert_rank(q, 2)
    num_objectives, num_actions = q.shape
    chex.assert_shape(d, (num_objectives,))
    chex.assert_shape(priorities, (num_objectives,))
    chex.assert_shape(mu, (num_actions,))
    scaled = jax.vmap(scale_q)(q)
    return mu + jnp.sum((d * priorities)[:, None] * scaled, axis=0)


def select_action(
    key: jax.Array,
    q: jax.Array,
    d: jax.Array,
    priorities: jax.Array,
    epsilon: jax.Array | float,
    use_decision_values: jax.Array | bool,
    mu_scale: jax.Array | float,
    exploration: Literal["per_objective", "epsilon_greedy"] = "per_objective",
) -> jax.Array:
    """The executed (combined) action for one state: argmax of q_sigma with exploration.

    q [O, A], d [O] scaled decision values, priorities [O] -> int32 action.
    mu (`tie_breaker`) breaks ties; `use_decision_values` False is MODQN
    (`decision_values_used`: every d_i = 1).
    exploration (static):
      "per_objective" (the reference): with probability epsilon, independently for each
        objective, q_i is replaced by U[-1, 1]^A before scaling;
      "epsilon_greedy": with probability epsilon a uniformly random action.
    """
    chex.assert_rank(q, 2)
    num_objectives, num_actions = q.shape
    chex.assert_shape(d, (num_objectives,))
    chex.assert_shape(priorities, (num_objectives,))
    key_explore, key_random, key_mu = jax.random.split(key, 3)
    d = decision_values_used(d, use_decision_values)
    mu = tie_breaker(key_mu, num_actions, mu_scale)
    if exploration == "per_objective":
        explore = jax.random.uniform(key_explore, (num_objectives,)) < epsilon
        random_q = jax.random.uniform(key_random, q.shape, minval=-1.0, maxval=1.0)
        q = jnp.where(explore[:, None], random_q, q)
        return jnp.argmax(q_sigma(q, d, priorities, mu)).astype(jnp.int32)
    if exploration == "epsilon_greedy":
        greedy = jnp.argmax(q_sigma(q, d, priorities, mu)).astype(jnp.int32)
        return epsilon_greedy(key_explore, key_random, greedy, epsilon, num_actions)
    raise ValueError(f"exploration: unknown {exploration!r}")


def epsilon_greedy(
    key_explore: jax.Array,
    key_random: jax.Array,
    greedy: jax.Array,
    epsilon: jax.Array | float,
    num_actions: int,
) -> jax.Array:
    """`greedy` (an int32 action), replaced with probability epsilon (drawn by `key_explore`)
    by a uniformly random action (drawn by `key_random`)."""
    random_action = jax.random.randint(key_random, (), 0, num_actions, dtype=jnp.int32)
    return jnp.where(jax.random.uniform(key_explore) < epsilon, random_action, greedy)
