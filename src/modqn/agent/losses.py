"""The three losses of each objective and their sum (section "Learning")."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

from modqn.agent.networks import NetworkOutput
from modqn.config import TrainConfig


def td_penalty(td_error: jax.Array, huber: bool) -> jax.Array:
    """Huber with delta 1 (the reference: 0.5 x^2 inside [-1, 1]) or the paper's x^2."""
    if huber:
        abs_error = jnp.abs(td_error)
        return jnp.where(abs_error <= 1.0, 0.5 * td_error**2, abs_error - 0.5)
    return td_error**2


def coupled_reward(r_t: jax.Array, reward_coupling: float) -> jax.Array:
    """Reward each objective's Q learns from (the reference): r_i + coupling * sum_j r_j.

    r_t [..., O] plain rewards -> [..., O].
    """
    return r_t + reward_coupling * jnp.sum(r_t, axis=-1, keepdims=True)


def decision_reward(r_t: jax.Array) -> jax.Array:
    """Decision reward, section "Acquiring values of decisions": rho_i = |r_i| (plain reward)."""
    return jnp.abs(r_t)


def double_q_td_error(
    q_tm1: jax.Array,
    a_tm1: jax.Array,
    r_t: jax.Array,
    discount_t: jax.Array,
    q_t_value: jax.Array,
    q_t_selector: jax.Array,
) -> jax.Array:
    """TD error of L^Q, section "Learning", with double Q-learning (section "MODQN-DV
    implementation": "Dueling and double q-learning were used").

    target = r_t + discount_t * Q(s', a*; theta^-), a* = argmax_a Q(s', a; theta);
    discount_t = gamma * (1 - terminated). q_tm1, q_t_value, q_t_selector [A] -> scalar.
    """
    chex.assert_rank([q_tm1, a_tm1, r_t, discount_t, q_t_value, q_t_selector], [1, 0, 0, 0, 1, 1])
    a_star = jnp.argmax(q_t_selector)
    target = jax.lax.stop_gradient(r_t + discount_t * q_t_value[a_star])
    return target - q_tm1[a_tm1]


def decision_value_td_error(
    d_tm1: jax.Array, rho_t: jax.Array, discount_t: jax.Array, d_t: jax.Array
) -> jax.Array:
    """TD error of L^D, section "Learning": rho_t + discount_t * D(s'; theta^-) - D(s; theta).

    All scalars; d_tm1 and d_t are raw decision values D (not scaled).
    """
    chex.assert_rank([d_tm1, rho_t, discount_t, d_t], 0)
    return jax.lax.stop_gradient(rho_t + discount_t * d_t) - d_tm1


def scaling_loss(scaled_d_tm1: jax.Array) -> jax.Array:
    """L^d, section "Learning", as the reference computes it over a batch of d = sigma(...):

    (0.5 - mean_batch d)^2 + (1 - (max_batch d - min_batch d))^2. scaled_d_tm1 [B] -> scalar.

    The paper's equation reads (0.5 - sigma(D))^2 + (1 - max_s D - min_s D)^2; the reference
    takes both terms on the scaled d, the second as its spread max - min: it pulls d's batch
    mean to 0.5 and its range towards [0, 1]."""
    chex.assert_rank(scaled_d_tm1, 1)
    spread = jnp.max(scaled_d_tm1) - jnp.min(scaled_d_tm1)
    return (0.5 - jnp.mean(scaled_d_tm1)) ** 2 + (1.0 - spread) ** 2


def modqn_loss(
    online_tm1: NetworkOutput,
    online_t: NetworkOutput,
    target_t: NetworkOutput,
    a_tm1: jax.Array,
    r_t: jax.Array,
    terminated_t: jax.Array,
    config: TrainConfig,
    learn_decision_values: jax.Array | bool = True,
) -> tuple[jax.Array, dict]:
    """L = sum_i (L^Q_i + L^D_i + L^d_i), section "Learning", for one minibatch.

    online_tm1: online network on s (gradients flow); online_t: online network on s'
    (selects a*); target_t: target network on s'. Outputs have q [O, B, A], D and d [O, B].
    a_tm1 [B] the executed combined action; r_t [B, O] plain rewards; terminated_t [B].
    With `learn_decision_values` False (MODQN, whose decision values are disabled during
    training) the loss is sum_i L^Q_i: L^D_i and L^d_i are still computed and reported.
    """
    num_objectives, batch_size, _ = online_tm1.q.shape
    chex.assert_shape(r_t, (batch_size, num_objectives))
    chex.assert_shape([a_tm1, terminated_t], (batch_size,))
    chex.assert_equal_shape([online_tm1.q, online_t.q, target_t.q])
    discount_t = config.discount * (1.0 - terminated_t.astype(jnp.float32))
    q_reward = coupled_reward(r_t, config.reward_coupling).T  # [O, B]
    rho = decision_reward(r_t).T  # [O, B]

    batch_q_td = jax.vmap(double_q_td_error)  # over B
    batch_d_td = jax.vmap(decision_value_td_error)
    q_td = jax.vmap(batch_q_td, in_axes=(0, None, 0, None, 0, 0))(
        online_tm1.q, a_tm1, q_reward, discount_t, target_t.q, online_t.q
    )  # [O, B]
    d_td = jax.vmap(batch_d_td, in_axes=(0, 0, None, 0))(
        online_tm1.decision_value, rho, discount_t, target_t.decision_value
    )  # [O, B]
    loss_q = jnp.mean(td_penalty(q_td, config.huber), axis=1)  # [O]
    loss_d = jnp.mean(td_penalty(d_td, config.huber), axis=1)
    loss_scaling = jax.vmap(scaling_loss)(online_tm1.scaled_decision_value)
    per_objective = loss_q + jnp.asarray(learn_decision_values, jnp.float32) * (
        loss_d + loss_scaling
    )
    metrics = {
        "loss": jnp.sum(per_objective),
        "loss_q": loss_q,
        "loss_decision_value": loss_d,
        "loss_scaling": loss_scaling,
        "mean_scaled_decision_value": jnp.mean(online_tm1.scaled_decision_value, axis=1),
        "mean_decision_value": jnp.mean(online_tm1.decision_value, axis=1),
    }
    return jnp.sum(per_objective), metrics
