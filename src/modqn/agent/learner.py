"""One gradient update of all objective networks from one minibatch (section "Learning")."""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from modqn.agent.losses import modqn_loss
from modqn.agent.networks import Network, NetworkOutput, Params
from modqn.agent.replay import Transition
from modqn.config import Config, check_objectives


@struct.dataclass
class LearnerState:
    """Online parameters theta, target parameters theta^-, and the optimiser state."""

    params: Params
    target_params: Params
    opt_state: optax.OptState


def clip_by_tensor_norm(max_norm: float) -> optax.GradientTransformation:
    """Each gradient array g scaled to an L2 norm of at most max_norm:
    g * max_norm / max(||g||, max_norm), TensorFlow's `clip_by_norm`, which the reference's
    baselines DQN applies to every variable's gradient apart (an infinite max_norm clips
    nothing)."""

    def update(updates, state, params=None):
        del params

        def clip(g: jax.Array) -> jax.Array:
            if math.isinf(max_norm):  # (inf / inf would make NaN of every gradient)
                return g
            return g * (max_norm / jnp.maximum(jnp.sqrt(jnp.sum(jnp.square(g))), max_norm))

        return jax.tree.map(clip, updates), state

    return optax.GradientTransformation(lambda params: optax.EmptyState(), update)


def frozen_modules(config: Config, objectives: tuple[str, ...]) -> frozenset[int]:
    """Indices of the objective modules that `train.frozen` keeps fixed."""
    return frozenset(
        objectives.index(name)
        for name in check_objectives(config.train.frozen, "train.frozen", objectives)
    )


def make_optimizer(config: Config, objectives: tuple[str, ...]) -> optax.GradientTransformation:
    """Adam (learning_rate, adam_eps) after clipping the gradients (max_grad_norm, per tensor
    or global as grad_clip says; 0 disables, and so does inf). The modules of `train.frozen`
    get no update and no optimiser state (the global clip then measures the learning modules
    only)."""
    train = config.train
    adam = optax.adam(train.learning_rate, eps=train.adam_eps)
    if train.max_grad_norm <= 0:
        learn = adam
    elif train.grad_clip == "global":
        learn = optax.chain(optax.clip_by_global_norm(train.max_grad_norm), adam)
    else:
        learn = optax.chain(clip_by_tensor_norm(train.max_grad_norm), adam)
    frozen = frozen_modules(config, objectives)
    if not frozen:
        return learn

    def labels(params: Params):
        return tuple(
            jax.tree.map(lambda _, i=i: "frozen" if i in frozen else "learn", module)
            for i, module in enumerate(params)
        )

    return optax.multi_transform({"learn": learn, "frozen": optax.set_to_zero()}, labels)


def init_learner(config: Config, network: Network, key: jax.Array) -> LearnerState:
    """Fresh online parameters, a copy as the target, and a fresh optimiser state."""
    params = network.init(key)
    return LearnerState(
        params=params,
        target_params=params,
        opt_state=make_optimizer(config, network.objectives).init(params),
    )


def make_update(
    config: Config, network: Network
) -> Callable[[LearnerState, Transition], tuple[LearnerState, dict]]:
    """update(learner_state, batch, learn_decision_values=True) -> (learner_state, metrics):
    one Adam step on the sum of every objective's L^Q + L^D + L^d, all networks learning from
    the same minibatch; with `learn_decision_values` False (an array, so that MODQN-DV and
    MODQN share a program) on the sum of the L^Q alone, so that the decision-value heads and
    scalings get zero gradients and stay as they are (Adam moves nothing with no gradient).

    Frozen modules (`train.frozen`) stay as they are: their losses are still reported, but no
    gradient flows into them (so their backward pass is not computed) and they get no update.
    This is how a new objective joins a trained agent without retraining the others (the
    paper's conclusions, benefit 3): load the trained modules, freeze them, train the new one.
    """
    optimizer = make_optimizer(config, network.objectives)
    frozen = frozen_modules(config, network.objectives)

    def without_frozen_gradients(params: Params) -> Params:
        if not frozen:
            return params
        return tuple(
            jax.lax.stop_gradient(module) if i in frozen else module
            for i, module in enumerate(params)
        )

    def update(
        state: LearnerState, batch: Transition, learn_decision_values: jax.Array | bool = True
    ) -> tuple[LearnerState, dict]:
        # s' through the online network (for a*) and the target network: no gradients.
        online_t, target_t = jax.lax.stop_gradient(
            network.apply_sets((state.params, state.target_params), batch.obs_t)
        )

        def loss_fn(params: Params):
            return _minibatch_loss(
                config,
                network,
                without_frozen_gradients(params),
                online_t,
                target_t,
                batch,
                learn_decision_values,
            )

        grads, metrics = jax.grad(loss_fn, has_aux=True)(state.params)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        metrics["grad_norm"] = optax.tree.norm(grads)
        return state.replace(params=params, opt_state=opt_state), metrics

    return update


def _minibatch_loss(
    config: Config,
    network: Network,
    params: Params,
    online_t: NetworkOutput,
    target_t: NetworkOutput,
    batch: Transition,
    learn_decision_values: jax.Array | bool,
) -> tuple[jax.Array, dict]:
    """(loss, metrics) of `modqn_loss` on `batch`, s through the networks of `params` and s'
    already through the online and target networks: the update's loss and the live curves'."""
    online_tm1 = network.apply(params, batch.obs_tm1)
    return modqn_loss(
        online_tm1,
        online_t,
        target_t,
        batch.action,
        batch.reward,
        batch.terminated,
        config.train,
        learn_decision_values,
    )


LOSS_NAMES = ("loss_q", "loss_decision_value", "loss_scaling")
"""The per-objective losses of section "Learning" that `make_losses` gives, in its order:
L^Q_i, L^D_i and L^d_i (`modqn.agent.losses.modqn_loss`'s metrics of those names)."""


def make_losses(
    config: Config, network: Network
) -> Callable[[LearnerState, Transition, jax.Array], jax.Array]:
    """losses(learner_state, batch, learn_decision_values) -> [3, O]: LOSS_NAMES of the
    networks as they are on one minibatch, as the update computes them, with no update: what
    a training's live curves show."""

    def losses(state: LearnerState, batch: Transition, learn_decision_values) -> jax.Array:
        online_t, target_t = network.apply_sets((state.params, state.target_params), batch.obs_t)
        _, metrics = _minibatch_loss(
            config, network, state.params, online_t, target_t, batch, learn_decision_values
        )
        return jnp.stack([metrics[name] for name in LOSS_NAMES])

    return losses


def update_target(state: LearnerState) -> LearnerState:
    """Hard target update theta^- <- theta, every K steps (section "Learning": the target
    network "is updated only each K iterations"; K = 1,000 in the table of section
    "MODQN-DV implementation"). K counts environment steps, as the DQN of OpenAI baselines
    that the reference built on counts its `target_network_update_freq` (with a gradient
    update every 4 steps, 250 updates); `train.target_update_period` sets it."""
    return state.replace(target_params=state.params)
