"""Greedy evaluation of trained models under user priorities (section "Experiments").

An evaluation `epsilon` above 0 replaces each step's action by a uniformly random one with
that probability (`EvalConfig.epsilon`); its draws come from keys of their own, so that
epsilon 0 plays exactly the greedy episodes.

Every model plays the same fixed sequence of layouts: episode i draws its reset key and the
keys of its steps (dirt respawn, tie-breaking mu) from `fold_in(eval_key, i)`, whatever the
run, seed or priority set. One jitted program per model runs all seeds, priority sets and
episodes at once (vmapped), stepping them in a `lax.while_loop` until every episode is over.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from modqn.agent.networks import make_network
from modqn.agent.scalarization import (
    decision_values_used,
    epsilon_greedy,
    q_sigma,
    tie_breaker,
)
from modqn.config import (
    ConfigError,
    EnvConfig,
    NetworkConfig,
    check_count,
    check_priorities,
    check_probability,
)
from modqn.envs import BoundEnv, EnvSpec
from modqn.envs import make as make_env
from modqn.tree import committed, where_leading

Params = Any


class EvalResult(NamedTuple):
    """Per-episode outcomes of R runs, S seeds each, P priority sets and E episodes."""

    returns: np.ndarray  # [R, S, P, E, O] sum of each objective's rewards per episode
    lengths: np.ndarray  # [R, S, P, E] steps played
    priority_sets: np.ndarray  # [P, O]

    def mean_returns(self) -> np.ndarray:
        """[R, S, P, O] mean per-episode return of every model."""
        return self.returns.mean(axis=3)


class Trace(NamedTuple):
    """One greedy episode, step by step (T steps; index t is before action t)."""

    states: Any  # the env's state with a leading [T] axis on every leaf
    observations: np.ndarray  # [T, *observation_shape]
    actions: np.ndarray  # [T] int
    decision_values: np.ndarray  # [T, O] scaled d_i (0 for switched-off modules)
    rewards: np.ndarray  # [T, O] rewards of step t
    priorities: np.ndarray  # [O]


class _Carry(NamedTuple):
    """The loop state of a batch of evaluation episodes."""

    state: Any
    obs: jax.Array
    done: jax.Array
    returns: jax.Array
    length: jax.Array
    t: jax.Array


@functools.lru_cache(maxsize=16)
def bound_env(env_config: EnvConfig) -> BoundEnv:
    """The JAX environment that evaluates runs of `env_config` (`EnvConfig.for_evaluation`:
    episodes start as the paper's), made once, so that jitted programs keyed on it are
    compiled once."""
    return make_env(env_config.for_evaluation())


def episode_keys(eval_seed: int, episodes: int, first: int = 0) -> tuple[jax.Array, jax.Array]:
    """Reset keys [E] and step-key roots [E] of the shared layouts `first` to `first + E - 1`:
    both from fold_in(key, i)."""
    eval_key = jax.random.key(eval_seed)
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(eval_key, i)))(
        jnp.arange(first, first + episodes, dtype=jnp.int32)
    )
    return keys[:, 0], keys[:, 1]


def active_objectives(priorities: Sequence[float]) -> tuple[int, ...]:
    """Indices of the modules a priority vector uses: zero weight switches a module off."""
    return tuple(i for i, p in enumerate(check_priorities(priorities)) if p > 0)


def resolve_env(env: BoundEnv | EnvConfig | None) -> BoundEnv:
    """A bound JAX environment from one, from an `EnvConfig`, or the default config's."""
    if isinstance(env, BoundEnv):
        return env
    return bound_env(env or EnvConfig())


def greedy_actions(net, params, obs, priorities, keys, use_dv, mu_scale, objectives, epsilon=0.0):
    """Greedy a = argmax q_sigma, q_sigma = mu + sum_i d_i p_i scale(q_i) (Eq. for q_sigma),
    replaced with probability `epsilon` by a uniformly random action.

    obs [B, *observation_shape], priorities [B, O], keys [B]; `objectives` (static) are the
    modules that run. Returns actions [B] and scaled decision values [B, O] (0 where a module
    is off).
    """
    batch = obs.shape[0]
    mu = jax.vmap(lambda k: tie_breaker(k, net.num_actions, mu_scale))(keys)
    if not objectives:  # every module off: only mu decides
        return jnp.argmax(mu, axis=-1), jnp.zeros((batch, net.num_objectives))
    out = net.apply(params, obs, objectives=objectives)
    q = jnp.moveaxis(out.q, 1, 0)  # [B, O', A]
    d = jnp.moveaxis(out.scaled_decision_value, 1, 0)  # [B, O']
    d = decision_values_used(d, use_dv)
    p = priorities[:, jnp.array(objectives)]
    actions = jnp.argmax(jax.vmap(q_sigma)(q, d, p, mu), axis=-1)
    d_full = jnp.zeros((batch, net.num_objectives)).at[:, jnp.array(objectives)].set(d)
    return _explore(actions, keys, epsilon, net.num_actions), d_full


def _explore(actions, keys, epsilon, num_actions):
    """Each action `epsilon_greedy`, from keys folded apart from the tie-breaker's."""

    def one(action, key):
        coin, pick = jax.random.split(jax.random.fold_in(key, 1))
        return epsilon_greedy(coin, pick, action, epsilon, num_actions)

    return jax.vmap(one)(actions, keys)


def _play_batch(
    net,
    env,
    env_params,
    params,
    priorities,
    reset_keys,
    step_roots,
    use_dv,
    mu_scale,
    max_steps,
    objectives,
    epsilon,
):
    """Play B episodes with one model's params; priorities [B, O]. Returns returns, lengths."""
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(reset_keys, env_params)
    batch = reset_keys.shape[0]
    carry = _Carry(
        state,
        obs,
        jnp.zeros(batch, bool),
        jnp.zeros((batch, net.num_objectives)),
        jnp.zeros(batch, jnp.int32),
        jnp.zeros((), jnp.int32),
    )

    def cond(c: _Carry):
        return (c.t < max_steps) & ~jnp.all(c.done)

    def body(c: _Carry):
        keys = jax.vmap(lambda k: jax.random.split(jax.random.fold_in(k, c.t)))(step_roots)
        actions, _ = greedy_actions(
            net, params, c.obs, priorities, keys[:, 0], use_dv, mu_scale, objectives, epsilon
        )
        obs, state, reward, terminated, truncated, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            keys[:, 1], c.state, actions, env_params
        )
        live = ~c.done
        returns = c.returns + jnp.where(live[:, None], reward, 0.0)
        done = c.done | terminated | truncated | (c.t + 1 >= max_steps)
        return _Carry(
            where_leading(live, state, c.state),
            where_leading(live, obs, c.obs),
            done,
            returns,
            c.length + live.astype(jnp.int32),
            c.t + 1,
        )

    final = lax.while_loop(cond, body, carry)
    return final.returns, final.length


def _evaluate_model(
    net,
    env,
    env_params,
    params,
    priority_sets,
    reset_keys,
    step_roots,
    use_dv,
    mu_scale,
    max_steps,
    objectives,
    epsilon,
):
    """params with a leading [S] axis; every seed x priority set x episode in one batch."""
    num_sets, episodes = priority_sets.shape[0], reset_keys.shape[0]
    flat_p = jnp.repeat(priority_sets, episodes, axis=0)  # [P*E, O]
    flat_reset = jnp.tile(reset_keys, num_sets)
    flat_roots = jnp.tile(step_roots, num_sets)

    def one_seed(seed_params):
        return _play_batch(
            net,
            env,
            env_params,
            seed_params,
            flat_p,
            flat_reset,
            flat_roots,
            use_dv,
            mu_scale,
            max_steps,
            objectives,
            epsilon,
        )

    returns, lengths = jax.vmap(one_seed)(params)
    num_seeds = returns.shape[0]
    return (
        returns.reshape(num_seeds, num_sets, episodes, net.num_objectives),
        lengths.reshape(num_seeds, num_sets, episodes),
    )


_evaluate_jit = jax.jit(_evaluate_model, static_argnames=("net", "env", "max_steps", "objectives"))


def check_priority_sets(priority_sets, objectives: tuple[str, ...] | None = None) -> np.ndarray:
    """Validate priority sets: [P, O] non-negative (O the env's `objectives`, when given), or
    one vector (P = 1)."""
    try:
        array = np.asarray(priority_sets, dtype=np.float64)
    except ValueError as error:
        raise ConfigError(f"priority_sets: expected priority vectors ({error})") from error
    if array.ndim == 1:
        array = array[None]
    if array.ndim != 2 or array.shape[0] == 0:
        raise ConfigError(f"priority_sets: expected a list of priority vectors, got {array.shape}")
    return np.array(
        [check_priorities(p, f"priority_sets[{i}]", objectives) for i, p in enumerate(array)]
    )


def evaluate(
    params_by_run: Sequence[Params],
    network_config: NetworkConfig,
    priority_sets,
    episodes: int,
    eval_seed: int,
    max_steps: int,
    use_decision_values: Sequence[bool],
    mu_scale: float = 0.01,
    env: BoundEnv | EnvConfig | None = None,
    epsilon: float = 0.0,
) -> EvalResult:
    """Greedy play (an action at random with probability `epsilon`) of R models (each params
    tree with a leading [S] seed axis) on shared episodes of the JAX environment `env` (a bound
    env or an `EnvConfig`; default Cleaner).

    One priority set runs statically: its zero-weight modules' networks do not run. Several
    sets are vmapped: a zero weight then contributes exactly 0 to q_sigma. The params are
    committed to their device first, so that fresh and loaded models share a compiled program.
    """
    env, env_params, spec = resolve_env(env)
    sets = check_priority_sets(priority_sets, spec.objectives)
    if len(use_decision_values) != len(params_by_run):
        raise ConfigError(
            f"use_decision_values: one flag per run, got {len(use_decision_values)} "
            f"for {len(params_by_run)} runs"
        )
    check_count(episodes, "episodes")
    check_count(max_steps, "max_steps")
    net = make_network(network_config, spec)
    objectives = active_objectives(sets[0]) if len(sets) == 1 else tuple(range(spec.num_objectives))
    reset_keys, step_roots = episode_keys(eval_seed, episodes)
    returns, lengths = [], []
    for params, use_dv in zip(params_by_run, use_decision_values, strict=True):
        r, n = _evaluate_jit(
            net,
            env,
            env_params,
            committed(params),
            jnp.asarray(sets, jnp.float32),
            reset_keys,
            step_roots,
            jnp.asarray(bool(use_dv)),
            jnp.float32(mu_scale),
            max_steps,
            objectives,
            jnp.float32(check_probability(epsilon, "epsilon")),
        )
        returns.append(np.asarray(r))
        lengths.append(np.asarray(n))
    return EvalResult(np.stack(returns), np.stack(lengths), sets)


@functools.partial(jax.jit, static_argnames=("net", "objectives"))
def _greedy_jit(net, params, obs, priorities, keys, use_dv, mu_scale, objectives, epsilon):
    return greedy_actions(net, params, obs, priorities, keys, use_dv, mu_scale, objectives, epsilon)


def evaluate_gym(
    params_by_run: Sequence[Params],
    network_config: NetworkConfig,
    priority_sets,
    episodes: int,
    eval_seed: int,
    max_steps: int | None,
    use_decision_values: Sequence[bool],
    mu_scale: float,
    spec: EnvSpec,
    epsilon: float = 0.0,
) -> EvalResult:
    """`evaluate`, with the same arguments, for the Gymnasium environment `spec.id` (in place of
    `evaluate`'s JAX env), stepped on the host: episode i of
    every model, seed and priority set is reset with seed `eval_seed + i`, and its mu keys
    come from `episode_keys` as in `evaluate`. Every episode of one model and seed is one
    batch for the networks; `max_steps` (default the env's limit) ends episodes early."""
    from modqn.host.gym_loop import HostEnvs

    sets = check_priority_sets(priority_sets, spec.objectives)
    check_count(episodes, "episodes")
    limit = check_count(max_steps, "max_steps") if max_steps else spec.max_episode_steps
    epsilon = jnp.float32(check_probability(epsilon, "epsilon"))
    net = make_network(network_config, spec)
    _, step_roots = episode_keys(eval_seed, episodes)
    batch = len(sets) * episodes
    flat_p = jnp.asarray(np.repeat(sets, episodes, axis=0), jnp.float32)
    flat_roots = jnp.tile(step_roots, len(sets))
    envs = HostEnvs(spec.id, batch, spec)
    all_returns, all_lengths = [], []
    try:
        for params, use_dv in zip(params_by_run, use_decision_values, strict=True):
            run_returns, run_lengths = [], []
            for seed_params in _seeds_of(committed(params)):
                obs = np.stack(
                    [
                        envs._obs(env.reset(seed=(eval_seed + i % episodes) % 2**31)[0])
                        for i, env in enumerate(envs.envs)
                    ]
                )
                returns = np.zeros((batch, spec.num_objectives))
                lengths = np.zeros(batch, np.int64)
                live = np.ones(batch, bool)
                for t in range(limit):
                    keys = jax.vmap(lambda k, t=t: jax.random.fold_in(k, t))(flat_roots)
                    actions, _ = _greedy_jit(
                        net,
                        seed_params,
                        jnp.asarray(obs),
                        flat_p,
                        keys,
                        jnp.asarray(bool(use_dv)),
                        jnp.float32(mu_scale),
                        tuple(range(spec.num_objectives)),
                        epsilon,
                    )
                    for b in np.flatnonzero(live):
                        o, r, term, trunc, _ = envs.envs[b].step(int(actions[b]) + envs._start)
                        obs[b] = envs._obs(o)
                        returns[b] += np.asarray(r, np.float64).reshape(-1)
                        lengths[b] += 1
                        live[b] = not (term or trunc)
                    if not live.any():
                        break
                run_returns.append(returns.reshape(len(sets), episodes, -1))
                run_lengths.append(lengths.reshape(len(sets), episodes))
            all_returns.append(np.stack(run_returns))
            all_lengths.append(np.stack(run_lengths))
    finally:
        envs.close()
    return EvalResult(np.stack(all_returns), np.stack(all_lengths), sets)


def _seeds_of(params: Params) -> list[Params]:
    count = jax.tree.leaves(params)[0].shape[0]
    return [jax.tree.map(lambda x, i=i: x[i], params) for i in range(count)]


def random_baseline(
    network_config: NetworkConfig,
    episodes: int,
    eval_seed: int,
    max_steps: int,
    env: BoundEnv | EnvConfig | None = None,
) -> EvalResult:
    """A uniformly random policy on the same shared episodes: every priority 0 switches every
    module off, so only the random tie-breaker mu chooses (no network runs)."""
    env = resolve_env(env)
    net = make_network(network_config, env.spec)
    params = jax.vmap(net.init)(jax.random.split(jax.random.key(0), 1))
    return evaluate(
        [params],
        network_config,
        [(0.0,) * env.spec.num_objectives],
        episodes,
        eval_seed,
        max_steps,
        [False],
        1.0,
        env,
    )


def _trace_episode(
    net,
    env,
    env_params,
    params,
    priorities,
    reset_key,
    step_root,
    use_dv,
    mu_scale,
    max_steps,
    objectives,
    epsilon,
):
    obs, state = env.reset(reset_key, env_params)

    def body(carry, t):
        state, obs, done = carry
        keys = jax.random.split(jax.random.fold_in(step_root, t))
        actions, d = greedy_actions(
            net,
            params,
            obs[None],
            priorities[None],
            keys[:1],
            use_dv,
            mu_scale,
            objectives,
            epsilon,
        )
        next_obs, next_state, reward, terminated, truncated, _ = env.step(
            keys[1], state, actions[0], env_params
        )
        record = (state, obs, actions[0], d[0], reward, done)
        done = done | terminated | truncated
        return (next_state, next_obs, done), record

    _, records = lax.scan(body, (state, obs, jnp.zeros((), bool)), jnp.arange(max_steps))
    return records


_trace_jit = jax.jit(_trace_episode, static_argnames=("net", "env", "max_steps", "objectives"))


def trace_episode(
    params: Params,
    network_config: NetworkConfig,
    priorities,
    episode: int = 0,
    eval_seed: int = 12345,
    max_steps: int = 2000,
    use_decision_values: bool = True,
    mu_scale: float = 0.01,
    env: BoundEnv | EnvConfig | None = None,
    epsilon: float = 0.0,
) -> Trace:
    """Step-by-step record of evaluation episode `episode` of one model (params without [S])."""
    env, env_params, spec = resolve_env(env)
    p = np.array(check_priorities(priorities, "priorities", spec.objectives))
    reset_keys, step_roots = episode_keys(eval_seed, 1, first=check_count(episode, "episode", 0))
    states, obs, actions, d, rewards, done = _trace_jit(
        make_network(network_config, spec),
        env,
        env_params,
        committed(params),
        jnp.asarray(p, jnp.float32),
        reset_keys[0],
        step_roots[0],
        jnp.asarray(bool(use_decision_values)),
        jnp.float32(mu_scale),
        max_steps,
        active_objectives(p),
        jnp.float32(check_probability(epsilon, "epsilon")),
    )
    steps = int(np.sum(~np.asarray(done)))
    states = jax.tree.map(lambda x: np.asarray(x)[:steps], states)
    return Trace(
        states,
        np.asarray(obs)[:steps],
        np.asarray(actions)[:steps],
        np.asarray(d)[:steps],
        np.asarray(rewards)[:steps],
        p,
    )
