"""Gymnasium / MO-Gymnasium vector adapter of the JAX Cleaner: a batch of environments per call.

`gymnasium.make_vec("cleaner-v0", num_envs=1024)` builds a `CleanerVectorEnv`: every copy
steps inside one jitted program, and the host reads two arrays per step (the observations and
the facts). Episode for episode it
is `MOSyncVectorEnv` (or, for `cleaner-sum-v0`, Gymnasium's `SyncVectorEnv`) over the same
number of `CleanerEnv`s with the same seeds: each copy draws its layouts from its own NumPy
generator, seeded `seed + i` as the sync vector env seeds its copies, and steps with the same
JAX keys (`tests/env/test_gym_vector.py` checks it bit for bit, in every autoreset mode).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from modqn.envs.cleaner.cleaner import reset_slots
from modqn.envs.cleaner.constants import NUM_ACTIONS, NUM_OBJECTIVES, OBS_SIZE
from modqn.envs.cleaner.gym_env import (
    _ENV,
    InvalidActionError,
    _facts,
    _jitted_for,
    no_render_mode,
    reward_space,
    rules,
)
from modqn.envs.cleaner.types import EnvParams, check_rules
from modqn.envs.cleaner.viewer import compose_frame
from modqn.envs.gym_vector_adapter import checked_vector_arguments
from modqn.tree import update_rows, where_leading


class _VectorJitted(NamedTuple):
    """The jitted batch functions of one `EnvParams` value (the arrays' shapes give the batch
    size). Rows are (keys, states, obs) of every copy, kept on the device; outputs are what
    the host reads: obs uint8 [B, 50, 50, 1] and facts float32 [B, 7] (`gym_env._facts`:
    reward, terminated, truncated, energy, time)."""

    reset: Any  # seeds [B] -> rows, output
    reset_where: Any  # (rows, mask [B], seeds [B]) -> rows, output
    step: Any  # (rows, actions [B], started [B], seeds [B], same_step) -> rows, output, final


def _make_vector_jitted(params: EnvParams) -> _VectorJitted:
    def constants() -> EnvParams:
        return jax.tree.map(jnp.asarray, params)  # as in `gym_env._make_jitted`

    def fresh(seed: jax.Array):
        """One copy's new episode from its seed, drawn as `CleanerEnv.reset` draws it."""
        key, subkey = jax.random.split(jax.random.PRNGKey(seed))
        obs, state = _ENV.reset(subkey, constants())
        return key, state, obs

    def output(rows, reward, terminated, truncated):
        # Two arrays, not `gym_env._output`'s one: concatenated, XLA fused the camera into the
        # concatenation and the step of 1,024 copies took 15 ms instead of 6.
        return rows[2], jax.vmap(_facts)(rows[1], reward, terminated, truncated)

    def no_step(rows):
        batch = rows[2].shape[0]
        return jnp.zeros((batch, NUM_OBJECTIVES)), jnp.zeros(batch, bool), jnp.zeros(batch, bool)

    def reset_rows(rows, mask, seeds):
        """The copies where `mask` start anew from their `seeds`: a few at a time
        (`update_rows`), so that a step where 2 of 1,024 episodes ended resets 2, not 1,024;
        all at once where many end together (copies reset together reach `max_steps`
        together), which one pass over the batch does faster than hundreds of small ones."""
        slots = reset_slots(mask.shape[0])

        def some(rows):
            return update_rows(mask, lambda index, _: jax.vmap(fresh)(seeds[index]), rows, slots)

        def many(rows):
            return where_leading(mask, jax.vmap(fresh)(seeds), rows)

        # The crossing point, measured at 1,024 copies on a CPU: 64 pending took 3.3 ms a few
        # at a time against 16.8 ms all at once, 128 took 11.9 against 15.9, 1,024 took 78.8
        # against 25.2 (docs/performance.md).
        many_from = max(2 * slots, mask.shape[0] // 8)
        return jax.lax.cond(jnp.sum(mask) > many_from, many, some, rows)

    @jax.jit
    def reset(seeds):
        rows = jax.vmap(fresh)(seeds)
        return rows, output(rows, *no_step(rows))

    @jax.jit
    def reset_where(rows, mask, seeds):
        rows = reset_rows(rows, mask, seeds)
        return rows, output(rows, *no_step(rows))

    @jax.jit
    def step(rows, actions, started, seeds, same_step):
        """Every mode's step: the copies in `started` (NextStep's, which ended last step)
        start anew instead of stepping; with `same_step`, the copies ending now start anew
        after it, and `final` is their last observation and facts (fetched only then)."""
        keys, states, _ = rows
        split = jax.vmap(jax.random.split)(keys)
        obs, states, reward, terminated, truncated, _ = jax.vmap(
            _ENV.step, in_axes=(0, 0, 0, None)
        )(split[:, 1], states, actions, constants())
        stepped = (split[:, 0], states, obs)
        final = output(stepped, reward, terminated, truncated)
        reward = jnp.where(started[:, None], jnp.zeros_like(reward), reward)
        terminated, truncated = terminated & ~started, truncated & ~started
        restart = started | (same_step & (terminated | truncated))
        rows = reset_rows(stepped, restart, seeds)
        return rows, output(rows, reward, terminated, truncated), final

    return _VectorJitted(reset, reset_where, step)


def _validate_actions(actions: Any, num_envs: int) -> np.ndarray:
    """The actions as int32 [num_envs], or an InvalidActionError naming what is wrong."""
    array = np.asarray(actions)
    if array.shape != (num_envs,):
        raise InvalidActionError(
            f"actions: expected one action per environment, shape ({num_envs},), got shape "
            f"{array.shape}"
        )
    if not np.issubdtype(array.dtype, np.integer) or array.dtype == np.bool_:
        raise InvalidActionError(
            f"actions: expected integers 0 (turn clockwise), 1 (straight on) and 2 (turn "
            f"counter-clockwise), got dtype {array.dtype}"
        )
    bad = np.flatnonzero((array < 0) | (array >= NUM_ACTIONS))
    if bad.size:
        raise InvalidActionError(
            f"actions: Cleaner's actions are 0, 1 and 2, got {array[bad[:5]].tolist()} for "
            f"environment(s) {bad[:5].tolist()}"
        )
    return array.astype(np.int32)


class CleanerVectorEnv(VectorEnv):
    """`num_envs` copies of Cleaner (`gym_env.CleanerEnv`) stepped in one program.

    Observations uint8 [num_envs, 50, 50, 1], actions `MultiDiscrete([3] * num_envs)`, rewards
    float32 [num_envs, 3] (ca, fc, rg; `reward_space` is one copy's, as in MO-Gymnasium's
    vector envs), terminations and truncations bool [num_envs], infos `energy` and `time` per
    copy (with Gymnasium's `_energy`, `_time` masks).

    Arguments: `num_envs`; `autoreset_mode` (Gymnasium's `AutoresetMode` or its value:
    "NextStep", the default, "SameStep" or "Disabled"); `render_mode` None or "rgb_array" (a
    tuple of every copy's frame, as `SyncVectorEnv` renders); `render_size`; `params` or single
    `EnvParams` fields as keywords, as for `CleanerEnv`; `max_episode_steps` (passed by
    `gymnasium.make_vec` from the registration) truncates at the smaller of it and
    `params.max_steps`, as the `TimeLimit` of a single `cleaner-v0` does.
    `reset(options={"reset_mask": mask})` resets only the copies where mask [num_envs] is True.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": None}

    def __init__(
        self,
        num_envs: int = 1,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        render_size: int = 300,
        params: EnvParams | None = None,
        max_episode_steps: int | None = None,
        **param_overrides: Any,
    ):
        mode = checked_vector_arguments(num_envs, autoreset_mode)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or 'rgb_array' for the vector env, got {render_mode!r}"
            )
        params = rules(params, param_overrides)
        if max_episode_steps is not None and max_episode_steps != -1:  # -1: no limit, as in make
            if max_episode_steps < 1:
                raise ValueError(
                    f"max_episode_steps: must be positive (or -1 for none), got {max_episode_steps}"
                )
            params = params.replace(max_steps=min(params.max_steps, int(max_episode_steps)))
        check_rules(params)
        self.params = params
        self.num_envs = int(num_envs)
        self.autoreset_mode = mode
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self.single_observation_space = spaces.Box(0, 255, (OBS_SIZE, OBS_SIZE, 1), np.uint8)
        self.single_action_space = spaces.Discrete(NUM_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.reward_space = reward_space(params)
        self._jitted = _jitted_for(params, _make_vector_jitted)
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._rows = None  # (keys, states, obs) of every copy, on the device
        self._next = np.zeros(self.num_envs, np.uint32)  # each copy's next reset seed
        self._autoreset = np.zeros(self.num_envs, bool)  # the copies whose episode ended

    # -- seeding: each copy has its generator, as each CleanerEnv of a sync vector env has

    def _seed_list(self, seed) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        seeds = list(seed)
        if len(seeds) != self.num_envs:
            raise ValueError(
                f"seed: a list of seeds needs one per environment ({self.num_envs}), got "
                f"{len(seeds)}"
            )
        for i, one in enumerate(seeds):  # all checked before any generator changes
            if one is not None and (
                isinstance(one, bool) or not isinstance(one, int | np.integer) or one < 0
            ):
                raise ValueError(
                    f"seed: each must be a non-negative integer or None, got {one!r} for "
                    f"environment {i}"
                )
        return seeds

    def _seeds_for(self, mask: np.ndarray, seeds: list[int | None]) -> np.ndarray:
        """Every copy's JAX seed for its next layout, after `reset`'s seeds for the masked
        copies (Env.reset's rule: a given seed makes a new generator, None keeps the one
        there is). `_next[i]` is always the next draw of copy i's generator, drawn ahead so
        that a SameStep reset needs no trip to the host between its step and its reset."""
        for i in np.flatnonzero(mask):
            if seeds[i] is not None or self._rngs[i] is None:
                self._rngs[i], _ = seeding.np_random(seeds[i])
                self._next[i] = self._rngs[i].integers(0, 2**32, dtype=np.uint32)
        return self._next.copy()

    def _drawn(self, mask: np.ndarray) -> None:
        """The masked copies used their seeds: draw each one's following seed."""
        for i in np.flatnonzero(mask):
            self._next[i] = self._rngs[i].integers(0, 2**32, dtype=np.uint32)

    # -- the Gymnasium API

    def reset(self, *, seed=None, options: dict[str, Any] | None = None):
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if options:
            raise ValueError(
                f"options: the vector env takes only 'reset_mask', got {sorted(options)}"
            )
        seeds = self._seed_list(seed)
        if mask is None:
            super().reset(seed=seed if isinstance(seed, int) else None)
            mask = np.ones(self.num_envs, bool)
            self._rows, out = self._jitted.reset(self._seeds_for(mask, seeds))
        else:
            if self._rows is None:
                raise gym.error.ResetNeeded(
                    "reset(options={'reset_mask': ...}) was called before a first full reset"
                )
            mask = self._check_mask(mask)
            self._rows, out = self._jitted.reset_where(
                self._rows, mask, self._seeds_for(mask, seeds)
            )
        self._drawn(mask)
        self._autoreset[mask] = False
        obs, facts = self._read(out)
        return obs, self._infos(facts, mask)

    def step(self, actions):
        if self._rows is None:
            raise gym.error.ResetNeeded("CleanerVectorEnv.step was called before reset")
        actions = _validate_actions(actions, self.num_envs)
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and self._autoreset.any():
            ended = np.flatnonzero(self._autoreset)[:5].tolist()
            raise gym.error.ResetNeeded(
                f"environment(s) {ended} ended their episode: with autoreset_mode Disabled, "
                "call reset(options={'reset_mask': mask}) for them before stepping"
            )
        # NextStep: the copies that ended last step start anew instead of stepping.
        started = self._autoreset & (mode == AutoresetMode.NEXT_STEP)
        same_step = mode == AutoresetMode.SAME_STEP
        self._rows, out, final = self._jitted.step(
            self._rows, actions, started, self._next.copy(), same_step
        )
        obs, facts = self._read(out)
        reward, terminated, truncated = facts[:, :3].copy(), facts[:, 3] > 0, facts[:, 4] > 0
        done = terminated | truncated
        infos: dict[str, Any] = {}
        if same_step and done.any():
            infos = self._final_infos(*self._read(final), done)
            self._step_infos(infos["final_info"], reward, done)
        restarted = started | (same_step & done)  # as the step's `restart` on the device
        self._drawn(restarted)
        infos.update(self._infos(facts))
        # The others' info is a step's; the restarted copies' is their new episode's.
        self._step_infos(infos, reward, ~restarted)
        self._autoreset = done
        return obs, self._reward(reward), terminated, truncated, infos

    def render(self):
        if self.render_mode is None:
            no_render_mode(self)
            return None
        if self._rows is None:
            raise gym.error.ResetNeeded("CleanerVectorEnv.render was called before reset")
        _, states, obs = jax.device_get(self._rows)
        return tuple(
            compose_frame(jax.tree.map(lambda x, i=i: x[i], states), obs[i], size=self.render_size)
            for i in range(self.num_envs)
        )

    # -- what the host reads

    def _read(self, out: tuple[jax.Array, jax.Array]) -> tuple[np.ndarray, np.ndarray]:
        obs, facts = jax.device_get(out)
        return np.array(obs), np.asarray(facts)  # obs copied: the caller may write to it

    def _infos(self, facts: np.ndarray, mask: np.ndarray | None = None) -> dict[str, Any]:
        """`energy` and `time` as Gymnasium batches a single CleanerEnv's info (float and int
        arrays with their masks), zero where `mask` is False."""
        mask = np.ones(self.num_envs, bool) if mask is None else mask
        energy = np.where(mask, facts[:, 5].astype(np.float64), 0.0)
        time = np.where(mask, facts[:, 6].astype(np.int64), 0)
        return {"energy": energy, "_energy": mask.copy(), "time": time, "_time": mask.copy()}

    def _final_infos(self, obs: np.ndarray, facts: np.ndarray, done: np.ndarray) -> dict:
        """SameStep's `final_obs` (an object array, None where no episode ended) and
        `final_info`, as `SyncVectorEnv` gives them."""
        final_obs = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(done):
            final_obs[i] = obs[i].copy()
        return {
            "final_obs": final_obs,
            "_final_obs": done.copy(),
            "final_info": self._infos(facts, done),
            "_final_info": done.copy(),
        }

    def _reward(self, vector: np.ndarray) -> np.ndarray:
        return vector

    def _step_infos(self, infos: dict[str, Any], reward: np.ndarray, stepped: np.ndarray) -> None:
        """What a step's info holds beyond a reset's, for the copies in `stepped` (none here)."""

    def _check_mask(self, mask: Any) -> np.ndarray:
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_:
            raise TypeError(
                "options['reset_mask'] must be a numpy bool array, got "
                f"{type(mask).__name__} {getattr(mask, 'dtype', '')}".rstrip()
            )
        if mask.shape != (self.num_envs,):
            raise ValueError(
                f"options['reset_mask'] must have shape ({self.num_envs},), got {mask.shape}"
            )
        if not mask.any():
            raise ValueError("options['reset_mask'] must mark at least one environment")
        return mask


class CleanerScalarVectorEnv(CleanerVectorEnv):
    """`CleanerVectorEnv` with one scalar reward per copy, the sum of the three objectives
    (float64 [num_envs], as `SyncVectorEnv` batches `cleaner-sum-v0`), each vector kept in
    `infos["vector_reward"]` where the copy stepped (as `CleanerScalarEnv`'s step info)."""

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        del self.reward_space  # one scalar reward, as CleanerScalarEnv

    def _reward(self, vector: np.ndarray) -> np.ndarray:
        return vector.sum(axis=1, dtype=np.float32).astype(np.float64)

    def _step_infos(self, infos: dict[str, Any], reward: np.ndarray, stepped: np.ndarray) -> None:
        if stepped.any():
            infos["vector_reward"] = np.where(stepped[:, None], reward, np.float32(0))
            infos["_vector_reward"] = stepped.copy()
