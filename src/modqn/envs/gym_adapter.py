"""Any modqn JAX environment (the protocol) as one Gymnasium / MO-Gymnasium env, stepped from
Python: the adapter of the registered ports (`deep-sea-treasure-jax-v0`, ...)."""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from modqn.envs import registry
from modqn.envs.protocol import EnvSpec


def resolve(env_id: str | None, env: Any, params: Any, overrides: dict[str, Any]):
    """(env, params, spec): the registered JAX environment `env_id`, or `env` itself, with
    `params` (default the registered or the env's own) and single fields overridden by
    keyword; a TypeError names keywords that are no field of the params."""
    if (env_id is None) == (env is None):
        raise TypeError("give either env_id (a registered JAX environment) or env, not both")
    if env is None:
        from modqn.config import EnvConfig

        bound = registry.make(EnvConfig(id=env_id))
        env, params = bound.env, bound.params if params is None else params
    params = env.default_params if params is None else params
    fields = {f.name for f in dataclasses.fields(params)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise TypeError(
            f"unknown parameter(s) {unknown} of {type(env).__name__}; its params have "
            f"{sorted(fields)}"
        )
    params = params.replace(**overrides) if overrides else params
    bound = registry.bind(env, params, env_id)
    return bound.env, bound.params, bound.spec


def observation_space(env: Any, params: Any, spec: EnvSpec, count: int | None = None):
    """One observation's Box (or `count` stacked): the env's `observation_bounds(params)`
    where it has them, else 0..255 for images and unbounded floats."""
    dtype = np.dtype(spec.observation_dtype)
    if hasattr(env, "observation_bounds"):
        low, high = env.observation_bounds(params)
    elif dtype == np.uint8:
        low, high = 0, 255
    else:
        low, high = -np.inf, np.inf
    shape = spec.observation_shape if count is None else (count, *spec.observation_shape)
    low = np.broadcast_to(np.asarray(low, dtype), shape)
    high = np.broadcast_to(np.asarray(high, dtype), shape)
    return spaces.Box(low, high, shape, dtype)


def reward_space(spec: EnvSpec) -> spaces.Box:
    """One step's reward vector, with the spec's bounds (MO-Gymnasium's `reward_space`)."""
    return spaces.Box(np.array(spec.reward_low, np.float32), np.array(spec.reward_high, np.float32))


class Jitted(NamedTuple):
    """The env's reset and step, jitted once per environment object (params are arguments).
    The PRNG key travels with the state: each reset and step splits it first."""

    reset: Any
    step: Any


@functools.lru_cache(maxsize=32)
def jitted(env: Any) -> Jitted:
    def reset(key, params):
        key, subkey = jax.random.split(key)
        obs, state = env.reset(subkey, params)
        return key, state, obs

    def step(key, state, action, params):
        key, subkey = jax.random.split(key)
        obs, state, reward, terminated, truncated, _ = env.step(subkey, state, action, params)
        return key, state, (obs, reward, terminated, truncated)

    return Jitted(jax.jit(reset), jax.jit(step))


def seed_key(rng: np.random.Generator) -> jax.Array:
    """A JAX key drawn from a Gymnasium generator (`np_random`), as Cleaner's adapter draws."""
    return jax.random.key(rng.integers(0, 2**32, dtype=np.uint32))


def check_action(action: Any, num_actions: int, env_id: str) -> int:
    """The action as a Python int in 0 .. num_actions - 1, or gym's InvalidAction naming it."""
    value = action
    if isinstance(action, np.ndarray | jax.Array) and action.shape == ():
        value = action.item() if np.issubdtype(action.dtype, np.integer) else action
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise gym.error.InvalidAction(
            f"invalid action {action!r} ({type(action).__name__}): {env_id}'s actions are the "
            f"integers 0 .. {num_actions - 1}"
        )
    if not 0 <= value < num_actions:
        raise gym.error.InvalidAction(
            f"invalid action {action!r}: {env_id}'s actions are 0 .. {num_actions - 1}"
        )
    return int(value)


class ProtocolEnv(gym.Env):
    """A modqn JAX environment stepped one transition at a time from Python.

    `ProtocolEnv("deep-sea-treasure-jax-v0")` takes a registered JAX environment, and
    `ProtocolEnv(env=obj, params=p)` any object of the protocol (`modqn.envs.protocol`);
    keyword arguments named like its params' fields override single ones (`max_steps=50`).
    Observations, actions and the reward vector (`reward_space`, `reward_dim`) come from the
    env's spec; `pareto_front(gamma)` is the env's where it has one. Terminated and truncated
    are the env's own (it truncates at `params.max_steps`; the registered Gymnasium ids add a
    TimeLimit of the same length). `reset(options={"state": state})` starts from a given
    state of the env. No rendering.
    """

    metadata = {"render_modes": []}

    def __init__(
        self, env_id: str | None = None, *, env: Any = None, params: Any = None, **overrides
    ):
        self.env, self.params, self.modqn_spec = resolve(env_id, env, params, overrides)
        self.env_id = self.modqn_spec.id
        self._jitted = jitted(self.env)
        self.observation_space = observation_space(self.env, self.params, self.modqn_spec)
        self.action_space = spaces.Discrete(self.modqn_spec.num_actions)
        self.reward_space = reward_space(self.modqn_spec)
        self.reward_dim = self.modqn_spec.num_objectives
        if hasattr(self.env, "pareto_front"):
            self.pareto_front = self.env.pareto_front
        self._key: jax.Array | None = None
        self.state: Any = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if seed is not None or self._key is None:
            self._key = seed_key(self.np_random)
        options = dict(options or {})
        given = options.pop("state", None)
        if options:
            raise ValueError(f"options: {self.env_id} takes only 'state', got {sorted(options)}")
        self._key, self.state, obs = self._jitted.reset(self._key, self.params)
        if given is not None:
            self.state = jax.tree.map(jnp.asarray, given)
            obs = self.env.observe(self.state) if hasattr(self.env, "observe") else None
            if obs is None:
                raise ValueError(f"options['state']: {self.env_id} has no `observe(state)`")
        return np.asarray(obs).copy(), {}

    def step(self, action):
        if self.state is None:
            raise gym.error.ResetNeeded(f"{self.env_id}: step was called before reset")
        a = check_action(action, self.modqn_spec.num_actions, self.env_id)
        self._key, self.state, out = self._jitted.step(
            self._key, self.state, np.int32(a), self.params
        )
        obs, reward, terminated, truncated = jax.device_get(out)
        return np.array(obs), np.array(reward), bool(terminated), bool(truncated), {}
