"""The jitted MODQN(-DV) training loop: `make_train(config, env) -> train(key)`, over seeds.

The loop is the paper's algorithm (section "Learning"): act with the scalarised, decision-value
and priority-weighted Q-vector, store the transition with every objective's reward, and every
`train_period` steps update all objective networks from one shared minibatch; hard-copy the
target networks every `target_update_period` steps.

Schedules are driven by the global environment step `t`, which is passed in from outside the
per-seed computation (never carried per seed), so that vmapping over seeds keeps `lax.cond`
a real branch instead of computing both sides. `over_seeds` runs several seeds in one program,
vmapped or one after another (`train.seed_layout`).

The loop knows the environment protocol only (`modqn.envs.protocol`): any JAX environment
with a spec runs in it; Gymnasium environments run in the host loop (`modqn.host.gym_loop`)
with the same pieces.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from modqn.agent import replay as replay_lib
from modqn.agent.learner import (
    LearnerState,
    init_learner,
    make_losses,
    make_update,
    update_target,
)
from modqn.agent.networks import make_network
from modqn.agent.scalarization import select_action
from modqn.config import Config, learns_decision_values
from modqn.envs import BoundEnv
from modqn.envs import make as make_env
from modqn.tree import skip_unless, where_leading


@struct.dataclass
class TrainState:
    """Everything one seed carries through training."""

    learner: LearnerState
    replay: replay_lib.ReplayBuffer
    env_state: Any  # [N] environment states
    obs: jax.Array  # [N, *observation_shape]
    key: jax.Array
    episode_return: jax.Array  # [N, O] running per-objective return
    episode_length: jax.Array  # [N]
    episode_d_sum: jax.Array  # [N, O] running sum of scaled decision values
    use_decision_values: jax.Array  # [] bool: MODQN-DV (True) or MODQN (False)
    priorities: jax.Array  # [O] priorities p_i used when acting


class StepMetrics(NamedTuple):
    """Per-iteration output; rows with `done` describe a finished episode."""

    done: jax.Array  # [N] bool
    episode_return: jax.Array  # [N, O]
    episode_length: jax.Array  # [N]
    mean_decision_value: jax.Array  # [N, O]


LOSSES_KEY = 0x1055
"""Folded into a state's key for the minibatch of `Trainer.losses`."""


def linear_epsilon(config: Config, t: jax.Array) -> jax.Array:
    """Linear exploration schedule from epsilon_start to epsilon_end over epsilon_decay_steps
    (the table of section "MODQN-DV implementation": 1 to 0.1 by step 100,000)."""
    c = config.train
    fraction = jnp.clip(t / c.epsilon_decay_steps, 0.0, 1.0)
    return c.epsilon_start + fraction * (c.epsilon_end - c.epsilon_start)


class Trainer(NamedTuple):
    """The jittable pieces of a training run (all per seed; vmap them over seeds)."""

    init: Callable[..., TrainState]
    run_chunk: Callable[[TrainState, jax.Array], tuple[TrainState, StepMetrics]]
    train: Callable[[jax.Array], tuple[TrainState, StepMetrics]]
    iterations_per_chunk: int
    num_chunks: int
    # The algorithm box's pieces, for loops that step their environments elsewhere (the host
    # loop): act(state, key, t) -> (actions [N], d [N, O]); record(state, actions, d, reward,
    # terminated, truncated, next_obs) -> (state, metrics, done); learn_and_update_target(state,
    # key, t) -> state.
    act: Callable[..., tuple[jax.Array, jax.Array]]
    record: Callable[..., tuple[TrainState, StepMetrics, jax.Array]]
    learn_and_update_target: Callable[[TrainState, jax.Array, jax.Array], TrainState]
    # losses(state) -> [3, O]: `modqn.agent.learner.LOSS_NAMES` on a minibatch of the state's
    # replay memory (its own key; the state is left as it is), for the live curves.
    losses: Callable[[TrainState], jax.Array]


def make_train(config: Config, env: BoundEnv | None = None) -> Trainer:
    """Build `init`, `run_chunk(state, t0)` and `train(key)` for one seed, on `env` (a JAX
    environment bound to its params, `modqn.envs.bind`; default the one `config.env` names).
    A `BoundEnv` without an env (`BoundEnv(None, None, spec)`) gives the pieces the host loop
    uses (`init`, `act`, `record`, `learn_and_update_target`), whose observations it fills in.

    `run_chunk` advances `config.train.chunk_steps` environment steps starting at global step
    `t0` (pass `t0` unbatched when vmapping over seeds). `train(key)` runs every chunk.
    """
    tc = config.train
    env, env_params, spec = make_env(config.env) if env is None else env
    config.check_for(spec)
    network = make_network(config.network, spec)
    update = make_update(config, network)
    minibatch_losses = make_losses(config, network)
    n = tc.num_envs
    updates_per_iteration = max(1, n // tc.train_period)
    iterations_per_chunk = tc.chunk_steps // n  # TrainConfig checks both divide exactly
    num_chunks = tc.total_steps // tc.chunk_steps

    def init(key: jax.Array, use_decision_values=None, priorities=None) -> TrainState:
        """A fresh state. The variant and the priorities are arrays in the state (defaults from
        the config), so both variants and any priorities share one compiled program."""
        if use_decision_values is None:
            use_decision_values = tc.decision_values
        if priorities is None:
            priorities = tc.priorities_for(spec.objectives)
        key, net_key, env_key = jax.random.split(key, 3)
        if env is None:  # the host loop steps the environments and fills obs in
            obs = jnp.zeros((n, *spec.observation_shape), spec.observation_dtype)
            env_state = jnp.zeros((n,), jnp.int32)
        else:
            obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
                jax.random.split(env_key, n), env_params
            )
        return TrainState(
            learner=init_learner(config, network, net_key),
            replay=replay_lib.init(
                tc.replay_size, obs.shape[1:], network.num_objectives, obs.dtype
            ),
            env_state=env_state,
            obs=obs,
            key=key,
            episode_return=jnp.zeros((n, network.num_objectives), jnp.float32),
            episode_length=jnp.zeros((n,), jnp.int32),
            episode_d_sum=jnp.zeros((n, network.num_objectives), jnp.float32),
            use_decision_values=jnp.asarray(use_decision_values, jnp.bool_),
            priorities=jnp.asarray(priorities, jnp.float32),
        )

    def act(state: TrainState, key: jax.Array, t: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Scalarised action of every environment (section "Decision Value", q_sigma)."""
        out = network.apply(state.learner.params, state.obs)  # q [O, N, A], d [O, N]
        keys = jax.random.split(key, n)
        actions = jax.vmap(select_action, in_axes=(0, 1, 1, None, None, None, None, None))(
            keys,
            out.q,
            out.scaled_decision_value,
            state.priorities,
            linear_epsilon(config, t),
            state.use_decision_values,
            tc.mu_scale,
            tc.exploration,
        )
        return actions, out.scaled_decision_value.T  # [N], [N, O]

    def reset_finished(current, done, keys):
        """A fresh episode for the environments whose episode ended (computed only when one
        did: a reset per step would cost more than the step)."""
        fresh_obs, fresh_state = jax.vmap(env.reset, in_axes=(0, None))(keys, env_params)
        return where_leading(done, (fresh_state, fresh_obs), current)

    def record(state: TrainState, actions, d, reward, terminated, truncated, next_obs):
        """Store the transitions, advance the episode statistics; returns the state with the
        statistics of ended episodes zeroed, this step's metrics, and which episodes ended."""
        replay = replay_lib.add(
            state.replay,
            replay_lib.Transition(
                obs_tm1=state.obs,
                action=actions,
                reward=reward,
                terminated=terminated,
                obs_t=next_obs,
            ),
        )
        done = terminated | truncated
        episode_return = state.episode_return + reward
        episode_length = state.episode_length + 1
        episode_d_sum = state.episode_d_sum + d
        metrics = StepMetrics(
            done=done,
            episode_return=episode_return,
            episode_length=episode_length,
            mean_decision_value=episode_d_sum / episode_length[:, None],
        )
        keep = ~done
        state = state.replace(
            replay=replay,
            episode_return=episode_return * keep[:, None],
            episode_length=episode_length * keep,
            episode_d_sum=episode_d_sum * keep[:, None],
        )
        return state, metrics, done

    def env_step(state: TrainState, key: jax.Array, actions: jax.Array, d: jax.Array):
        """Step every environment, store the transitions, reset finished episodes."""
        step_key, reset_key = jax.random.split(key)
        next_obs, env_state, reward, terminated, truncated, _ = jax.vmap(
            env.step, in_axes=(0, 0, 0, None)
        )(jax.random.split(step_key, n), state.env_state, actions, env_params)
        state, metrics, done = record(state, actions, d, reward, terminated, truncated, next_obs)
        env_state, obs = skip_unless(
            jnp.any(done),
            reset_finished,
            (env_state, next_obs),
            done,
            jax.random.split(reset_key, n),
        )
        return state.replace(env_state=env_state, obs=obs), metrics

    def learn(state: TrainState, key: jax.Array) -> TrainState:
        """`updates_per_iteration` gradient steps, each on one shared minibatch. MODQN learns
        no decision values, unless `decision_value_losses` is 'always'."""
        learn_dv = learns_decision_values(state.use_decision_values, tc.decision_value_losses)

        def one_update(i, learner_state):
            batch = replay_lib.sample(state.replay, jax.random.fold_in(key, i), tc.batch_size)
            learner_state, _ = update(learner_state, batch, learn_dv)
            return learner_state

        learner_state = jax.lax.fori_loop(0, updates_per_iteration, one_update, state.learner)
        return state.replace(learner=learner_state)

    def learn_and_update_target(state: TrainState, key: jax.Array, t: jax.Array) -> TrainState:
        """After the step from global step t: learn every train_period steps once warm, and
        copy the target networks every target_update_period steps."""
        t_next = t + n
        learn_now = (t_next >= tc.learning_starts) & (
            t_next // tc.train_period > t // tc.train_period
        )
        state = jax.lax.cond(learn_now, learn, lambda s, _: s, state, key)
        target_now = t_next // tc.target_update_period > t // tc.target_update_period
        return jax.lax.cond(
            target_now, lambda s: s.replace(learner=update_target(s.learner)), lambda s: s, state
        )

    def iteration(state: TrainState, t: jax.Array) -> tuple[TrainState, StepMetrics]:
        """One step of the algorithm box, for `num_envs` environments at global step t."""
        key, act_key, step_key, learn_key = jax.random.split(state.key, 4)
        state = state.replace(key=key)
        actions, d = act(state, act_key, t)
        state, metrics = env_step(state, step_key, actions, d)
        state = learn_and_update_target(state, learn_key, t)
        return state, metrics

    def run_chunk(state: TrainState, t0: jax.Array) -> tuple[TrainState, StepMetrics]:
        steps = t0 + n * jnp.arange(iterations_per_chunk, dtype=jnp.int32)
        return jax.lax.scan(iteration, state, steps)

    def losses(state: TrainState) -> jax.Array:
        """The losses the next update would minimise, on a minibatch drawn from a key of its
        own: taking no key from the state, they change nothing of the training."""
        key = jax.random.fold_in(state.key, LOSSES_KEY)
        batch = replay_lib.sample(state.replay, key, tc.batch_size)
        learn_dv = learns_decision_values(state.use_decision_values, tc.decision_value_losses)
        return minibatch_losses(state.learner, batch, learn_dv)

    def train(key: jax.Array) -> tuple[TrainState, StepMetrics]:
        starts = tc.chunk_steps * jnp.arange(num_chunks, dtype=jnp.int32)
        return jax.lax.scan(run_chunk, init(key), starts)

    return Trainer(
        init,
        run_chunk,
        train,
        iterations_per_chunk,
        num_chunks,
        act,
        record,
        learn_and_update_target,
        losses,
    )


def over_seeds(
    run_chunk: Callable[[TrainState, jax.Array], tuple[TrainState, StepMetrics]],
    seed_layout: str,
    backend: str | None = None,
) -> Callable[[TrainState, jax.Array], tuple[TrainState, StepMetrics]]:
    """`run_chunk(states, t0)` for states with a leading seed axis, as `train.seed_layout`
    says: `vmap` (one batched program) or `map` (one seed after another, each computing
    exactly what it computes alone); 'auto' is map on CPU and vmap elsewhere.

    The map is a `fori_loop` that writes each seed's new state back into the batch in place,
    not a `lax.map`: the map's stacked output would hold a second copy of every seed's state,
    replay memory included (docs/performance.md, "Seeds in one program")."""
    if seed_layout == "auto":
        seed_layout = "map" if (backend or jax.default_backend()) == "cpu" else "vmap"
    if seed_layout == "vmap":
        return jax.vmap(run_chunk, in_axes=(0, None))

    def mapped(states: TrainState, t0: jax.Array) -> tuple[TrainState, StepMetrics]:
        seeds = jax.tree.leaves(states)[0].shape[0]
        _, shapes = jax.eval_shape(run_chunk, jax.tree.map(lambda x: x[0], states), t0)
        metrics = jax.tree.map(lambda s: jnp.zeros((seeds, *s.shape), s.dtype), shapes)

        def one_seed(i, carry):
            states, metrics = carry
            state = jax.tree.map(lambda x: jax.lax.dynamic_index_in_dim(x, i, 0, False), states)
            state, out = run_chunk(state, t0)
            put = functools.partial(_put, index=i)
            return jax.tree.map(put, states, state), jax.tree.map(put, metrics, out)

        return jax.lax.fori_loop(0, seeds, one_seed, (states, metrics))

    return mapped


def _put(batch: jax.Array, item: jax.Array, index: jax.Array) -> jax.Array:
    return jax.lax.dynamic_update_index_in_dim(batch, item, index, 0)


def seed_keys(first_seed: int, num_seeds: int) -> jax.Array:
    """The keys of seeds first_seed, first_seed + 1, ... ([S, 2] uint32): seed s's key is
    fold_in(PRNGKey(0), s) whatever run it trains in, so that `--seed 4 --seeds 1` trains seed
    4 of `--seed 3 --seeds 2` or of `--seeds 9` (bit for bit where the seeds are mapped)."""
    return jax.vmap(lambda s: jax.random.fold_in(jax.random.PRNGKey(0), s))(
        jnp.arange(first_seed, first_seed + num_seeds, dtype=jnp.uint32)
    )
