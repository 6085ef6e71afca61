"""Any modqn JAX environment as a Gymnasium vector env: `num_envs` copies in one jitted program
(`gymnasium.make_vec("deep-sea-treasure-jax-v0", num_envs=N)`)."""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from modqn.envs.gym_adapter import observation_space, resolve, reward_space, seed_key


def checked_vector_arguments(num_envs: Any, autoreset_mode: AutoresetMode | str) -> AutoresetMode:
    """A vector env's `num_envs` (a positive int, a TypeError or ValueError naming it otherwise)
    and its `autoreset_mode` as Gymnasium's enum (a ValueError listing the modes otherwise)."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer):
        raise TypeError(f"num_envs: expected a positive integer, got {num_envs!r}")
    if num_envs < 1:
        raise ValueError(f"num_envs: must be at least 1, got {num_envs}")
    try:
        return AutoresetMode(autoreset_mode)
    except ValueError:
        raise ValueError(
            f"autoreset_mode: expected one of {[m.value for m in AutoresetMode]}, got "
            f"{autoreset_mode!r}"
        ) from None


class VectorJitted(NamedTuple):
    reset: Any
    reset_where: Any
    step: Any


@functools.lru_cache(maxsize=32)
def vector_jitted(env: Any, same_step: bool) -> VectorJitted:
    """The batched reset and step of `env`. Each copy's key is split once per reset or step,
    as `ProtocolEnv` splits its own, so copy i seeded s + i plays the episodes of a
    `ProtocolEnv` reset with seed s + i and then reset after each end."""

    def reset_one(key, params):
        key, subkey = jax.random.split(key)
        obs, state = env.reset(subkey, params)
        return key, state, obs

    reset_all = jax.vmap(reset_one, in_axes=(0, None))

    def select(mask, new, old):
        return jax.tree.map(
            lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b), new, old
        )

    def reset_where(keys, states, obs, mask, params):
        return select(mask, reset_all(keys, params), (keys, states, obs))

    def step(keys, states, actions, started, params):
        """`started` copies (NextStep's: they ended last step) start anew instead of
        stepping; with SameStep, the copies ending now start anew after it, and `final` is
        their last observation."""
        split = jax.vmap(jax.random.split)(keys)
        obs, stepped, reward, terminated, truncated, _ = jax.vmap(
            env.step, in_axes=(0, 0, 0, None)
        )(split[:, 1], states, actions, params)
        fresh_obs, fresh = jax.vmap(env.reset, in_axes=(0, None))(split[:, 1], params)
        keys, states, obs = select(
            started, (split[:, 0], fresh, fresh_obs), (split[:, 0], stepped, obs)
        )
        reward = jnp.where(started[:, None], 0.0, reward).astype(reward.dtype)
        terminated, truncated = terminated & ~started, truncated & ~started
        final = obs
        if same_step:
            keys, states, obs = reset_where(keys, states, obs, terminated | truncated, params)
        return (keys, states, obs), (obs, reward, terminated, truncated, final)

    return VectorJitted(jax.jit(reset_all), jax.jit(reset_where), jax.jit(step))


class ProtocolVectorEnv(VectorEnv):
    """`num_envs` copies of a modqn JAX environment (`gym_adapter.ProtocolEnv`), one program.

    Observations [num_envs, ...] as the spec's, actions `MultiDiscrete`, rewards float32
    [num_envs, O] (`reward_space` is one copy's, as in MO-Gymnasium's vector envs),
    terminations and truncations bool [num_envs], infos empty (SameStep adds `final_obs`).
    Arguments: `env_id` or `env` and `params` (and params fields as keywords), as
    `ProtocolEnv`; `num_envs`; `autoreset_mode` ("NextStep", the default, "SameStep" or
    "Disabled"); `max_episode_steps` (from `gymnasium.make_vec`'s registration) truncates at
    the smaller of it and `params.max_steps`. `reset(seed=s)` seeds copy i with s + i, as
    `SyncVectorEnv` does; `reset(options={"reset_mask": mask})` resets the masked copies.
    """

    metadata = {"render_modes": [], "autoreset_mode": None}

    def __init__(
        self,
        env_id: str | None = None,
        num_envs: int = 1,
        *,
        env: Any = None,
        params: Any = None,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        max_episode_steps: int | None = None,
        **overrides: Any,
    ):
        mode = checked_vector_arguments(num_envs, autoreset_mode)
        env, params, spec = resolve(env_id, env, params, overrides)
        if max_episode_steps is not None and max_episode_steps != -1:  # -1: none, as in make
            if max_episode_steps < 1:
                raise ValueError(f"max_episode_steps: must be positive, got {max_episode_steps}")
            params = params.replace(max_steps=min(int(params.max_steps), int(max_episode_steps)))
        self.env, self.params, self.modqn_spec = env, params, spec
        self.num_envs = int(num_envs)
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.render_mode = None
        self.single_observation_space = observation_space(env, params, spec)
        self.single_action_space = spaces.Discrete(spec.num_actions)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.reward_space = reward_space(spec)
        self.reward_dim = spec.num_objectives
        self._jitted = vector_jitted(env, mode == AutoresetMode.SAME_STEP)
        self._rows = None  # (keys, states, obs) of every copy, on the device
        self._ended = np.zeros(self.num_envs, bool)

    def _keys(self, seed, mask: np.ndarray, keys: jax.Array | None) -> jax.Array:
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
            if len(seeds) != self.num_envs:
                raise ValueError(
                    f"seed: one per environment ({self.num_envs}) needed, got {len(seeds)}"
                )
        fresh = [
            seed_key(seeding.np_random(s)[0])
            if mask[i] and (s is not None or keys is None)
            else (keys[i] if keys is not None else seed_key(seeding.np_random(None)[0]))
            for i, s in enumerate(seeds)
        ]
        return jnp.stack(fresh)

    def reset(self, *, seed=None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(f"options: the vector env takes only 'reset_mask', got {options}")
        if mask is None:
            mask = np.ones(self.num_envs, bool)
        elif self._rows is None:
            raise gym.error.ResetNeeded("reset with a reset_mask before a first full reset")
        elif not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_) or mask.shape != (
            self.num_envs,
        ):
            raise ValueError(f"options['reset_mask']: a bool array of shape ({self.num_envs},)")
        old = None if self._rows is None else self._rows[0]
        keys = self._keys(seed, mask, old)
        if self._rows is None:
            self._rows = self._jitted.reset(keys, self.params)
        else:
            _, states, obs = self._rows
            self._rows = self._jitted.reset_where(keys, states, obs, mask, self.params)
        self._ended[mask] = False
        return np.array(self._rows[2]), {}

    def step(self, actions):
        if self._rows is None:
            raise gym.error.ResetNeeded("step was called before reset")
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
            raise gym.error.InvalidAction(
                f"actions: expected integers of shape ({self.num_envs},), got {actions.dtype} "
                f"{actions.shape}"
            )
        if np.any((actions < 0) | (actions >= self.modqn_spec.num_actions)):
            raise gym.error.InvalidAction(
                f"actions: {self.modqn_spec.id}'s actions are 0 .. "
                f"{self.modqn_spec.num_actions - 1}, got {actions.tolist()}"
            )
        if self.autoreset_mode == AutoresetMode.DISABLED and self._ended.any():
            raise gym.error.ResetNeeded(
                f"environment(s) {np.flatnonzero(self._ended)[:5].tolist()} ended: with "
                "autoreset_mode Disabled, reset them (options={'reset_mask': mask}) first"
            )
        started = self._ended & (self.autoreset_mode == AutoresetMode.NEXT_STEP)
        keys, states, _ = self._rows
        self._rows, out = self._jitted.step(
            keys, states, actions.astype(np.int32), started, self.params
        )
        obs, reward, terminated, truncated, final = jax.device_get(out)
        done = terminated | truncated
        infos: dict[str, Any] = {}
        if self.autoreset_mode == AutoresetMode.SAME_STEP and done.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = np.array(final[i])
            infos = {
                "final_obs": final_obs,
                "_final_obs": done.copy(),
                "final_info": {},
                "_final_info": done.copy(),
            }
        self._ended = done
        return np.array(obs), np.array(reward), terminated, truncated, infos
