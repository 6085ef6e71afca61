"""Gymnasium / MO-Gymnasium adapter of the JAX Cleaner: one environment stepped from Python."""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Callable
from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from jax import lax

from modqn.envs.cleaner import Cleaner, EnvParams, EnvState, render_observation
from modqn.envs.cleaner.constants import NUM_ACTIONS, NUM_OBJECTIVES, OBS_SIZE
from modqn.envs.cleaner.packing import pack, unpack
from modqn.envs.cleaner.types import check_rules
from modqn.envs.cleaner.viewer import compose_frame

_ENV = Cleaner()
_OBS_BYTES = OBS_SIZE * OBS_SIZE


def _facts(state: EnvState, reward: jax.Array, terminated: jax.Array, truncated: jax.Array):
    """What the host reads after a step, packed into one float32 [7] array:
    reward (3), terminated, truncated, energy, time (exact in float32 far beyond 2000 steps)."""
    flags = jnp.stack([terminated, truncated, state.energy, state.time]).astype(jnp.float32)
    return jnp.concatenate([reward.astype(jnp.float32), flags])


def _output(obs: jax.Array, facts: jax.Array) -> jax.Array:
    """The observation's bytes, then the facts' float32 bytes: uint8 [2500 + 28], one transfer."""
    facts_bytes = lax.bitcast_convert_type(facts, jnp.uint8).reshape(-1)
    return jnp.concatenate([obs.reshape(-1), facts_bytes])


class _Jitted(NamedTuple):
    """The jitted reset and step of one `EnvParams` value, baked in as constants.

    The key and state travel as one packed uint32 vector (`modqn.envs.cleaner.packing`), so a step
    moves two arrays in and two out instead of about thirty (each costs dispatch time).
    """

    reset: Callable[[jax.Array], tuple[jax.Array, jax.Array]]
    step: Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array]]


def _make_jitted(params: EnvParams) -> _Jitted:
    def constants() -> EnvParams:
        # Arrays, not Python numbers: arithmetic on the rules stays float32 / int32 (and weakly
        # typed) as when they were traced arguments, so the results are the same bits.
        return jax.tree.map(jnp.asarray, params)

    @jax.jit
    def reset(key: jax.Array):
        key, subkey = jax.random.split(key)
        obs, state = _ENV.reset(subkey, constants())
        return pack(key, state), _output(
            obs, _facts(state, jnp.zeros(NUM_OBJECTIVES), False, False)
        )

    @jax.jit
    def step(packed: jax.Array, action: jax.Array):
        key, state = unpack(packed)
        key, subkey = jax.random.split(key)
        obs, state, reward, terminated, truncated, _ = _ENV.step(subkey, state, action, constants())
        return pack(key, state), _output(obs, _facts(state, reward, terminated, truncated))

    return _Jitted(reset, step)


def _params_id(params: EnvParams) -> tuple:
    """A hashable form of `params` that tells apart every value and dtype of its leaves."""
    leaves, treedef = jax.tree.flatten(params)
    return (treedef,) + tuple(
        (type(x), np.asarray(x).dtype.str, np.shape(x), np.asarray(x).tobytes()) for x in leaves
    )


_JITTED: dict[tuple, Any] = {}  # least recently used first
_JITTED_MAX = 16


def _jitted_for(params: EnvParams, make: Callable[[EnvParams], Any] = _make_jitted):
    """`make(params)`'s compiled functions, shared by every adapter with the same rules (and
    the same `make`: the single env's or the vector env's); the functions of the
    `_JITTED_MAX` most recently used are kept."""
    key = (make.__module__, make.__qualname__, *_params_id(params))
    jitted = _JITTED.pop(key, None)
    _JITTED[key] = jitted = make(params) if jitted is None else jitted
    while len(_JITTED) > _JITTED_MAX:
        del _JITTED[next(iter(_JITTED))]
    return jitted


@jax.jit
def _observe(key: jax.Array, state: EnvState):
    return pack(key, state), _output(
        render_observation(state), _facts(state, jnp.zeros(NUM_OBJECTIVES), False, False)
    )


_unpack = jax.jit(unpack)


def reward_space(params: EnvParams) -> spaces.Box:
    """One step's reward vector (ca, fc, rg), with the bounds of `Cleaner.spec`."""
    spec = Cleaner().spec(params)
    return spaces.Box(np.array(spec.reward_low, np.float32), np.array(spec.reward_high, np.float32))


class InvalidActionError(gym.error.InvalidAction, ValueError):
    """An action outside Cleaner's Discrete(3) action space."""


def _validate_action(action: Any) -> int:
    """The action as a Python int in {0, 1, 2}, or an InvalidActionError naming it."""
    value = action
    if isinstance(action, np.ndarray | jax.Array) and action.shape == ():
        value = action.item() if np.issubdtype(action.dtype, np.integer) else action
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise InvalidActionError(
            f"invalid action {action!r} ({type(action).__name__}): Cleaner's actions are the "
            "integers 0 (turn clockwise), 1 (straight on) and 2 (turn counter-clockwise)"
        )
    if not 0 <= value < NUM_ACTIONS:
        raise InvalidActionError(
            f"invalid action {action!r}: Cleaner's actions are 0 (turn clockwise), "
            "1 (straight on) and 2 (turn counter-clockwise)"
        )
    return int(value)


def _check_display() -> None:
    """Fail early and clearly where a pygame window cannot be shown."""
    if os.environ.get("SDL_VIDEODRIVER"):
        return  # a driver was chosen explicitly (e.g. "dummy" for headless tests)
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise RuntimeError(
            "render_mode='human' needs a display, but neither DISPLAY nor WAYLAND_DISPLAY is "
            "set. Use render_mode='rgb_array' (e.g. to write a video), or set "
            "SDL_VIDEODRIVER=dummy to run the window code headless."
        )


def rules(params: EnvParams | None, overrides: dict[str, Any]) -> EnvParams:
    """`params` (default: docs/cleaner.md's) with single fields overridden by keyword, or a
    TypeError naming the keywords that are not `EnvParams` fields."""
    params = _ENV.default_params if params is None else params
    fields = {f.name for f in dataclasses.fields(params)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise TypeError(f"unknown Cleaner parameter(s) {unknown}; EnvParams has {sorted(fields)}")
    return params.replace(**overrides) if overrides else params


def no_render_mode(env: object) -> None:
    """`render()` without a render mode: Gymnasium's warning, naming the modes there are."""
    modes = " or ".join(repr(m) for m in env.metadata["render_modes"])
    gym.logger.warn(
        f"{type(env).__name__}.render was called without a render_mode; pass "
        f"render_mode={modes} to the constructor"
    )


class CleanerEnv(gym.Env):
    """Cleaner, the multi-objective robot-cleaning benchmark of MODQN-DV.

    ## Description
    A round robot cleans a 15 x 15 room with 1 to 5 rectangular obstacles, 1 to 2 chargers and
    20 dirt items, all placed at random at every reset. It sees the room through a small
    egocentric camera, turns and moves forward at every step, and must at once avoid
    collisions, collect dirt and keep its battery charged. Every rule is in
    `docs/cleaner.md`; the physics, rewards and observation come from the jittable JAX
    core (`modqn.envs.cleaner.Cleaner`), which this class steps one environment at a time.
    Contacts are evaluated at the pose after the move (the reference implementation
    evaluated them before it, so its rewards lagged one step).

    ## Observation Space
    `Box(0, 255, (50, 50, 1), uint8)`: a grayscale image 10 pixels per unit, 5 units ahead
    and 2.5 to each side; row 0 is the farthest, column 0 the agent's left. Floor 255,
    walls and obstacles 0, chargers 128, dirt a black ring with a black dot, the agent's
    front half-disc from about 76 (full energy) to 255 (empty), its heading marker 150.

    ## Action Space
    `Discrete(3)`: 0 turns by -0.25 rad (clockwise), 1 keeps the heading, 2 turns by +0.25 rad;
    then the agent moves 0.1 units forward (sliding with friction along what it hits).

    ## Reward Space
    A float32 vector of 3 objectives (`reward_space`, `reward_dim = 3`):
    - 0, collision avoidance: -1 on every step the agent touches a wall or obstacle, else 0.
    - 1, cleaning: +1 per dirt item touched in the step (each reappears elsewhere), in [0, 20].
    - 2, recharging: the energy gained on a charger (at most 0.1), -1 while energy <= 0.1.

    ## Starting State
    A new random layout; the agent at a random free point facing +x with energy 1.
    `reset(options={"state": state})` starts from a given `EnvState` instead
    (e.g. one built with `modqn.envs.cleaner.make_state`).

    ## Episode Termination
    Terminated when the energy reaches 0 (1000 steps without charging). Truncated after
    `params.max_steps` steps (2000); the registered `cleaner-v0` adds a `TimeLimit` of the
    same 2000 steps, so both fire on the same step. A different `max_episode_steps` passed to
    `gymnasium.make` truncates earlier through the `TimeLimit`; raise `max_steps` too for
    longer episodes.

    ## Arguments
    - render_mode: None, "rgb_array" (the map beside the agent's view, uint8 [S, 2S, 3]) or
      "human" (a pygame window; needs a display).
    - render_size: S, the side of the map in pixels (default 300, 15 pixels per unit).
    - params: an `EnvParams`; keyword arguments named like its fields override single rules,
      e.g. `gymnasium.make("cleaner-v0", max_chargers=3)` for the paper text's 1..3 chargers.

    Set `decision_values` and `priorities` (3 values each, in [0, 1]) on the unwrapped env to
    draw them as bars on the rendered map.

    ## Credits
    Reimplemented in JAX from the paper's description and its reference implementation.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 20}
    reward_dim = NUM_OBJECTIVES

    def __init__(
        self,
        render_mode: str | None = None,
        render_size: int = 300,
        params: EnvParams | None = None,
        **param_overrides: Any,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        if render_mode == "human":
            _check_display()
        self.params = rules(params, param_overrides)
        check_rules(self.params)
        self._jitted = _jitted_for(self.params)
        self.render_mode = render_mode
        self.render_size = int(render_size)
        self.observation_space = spaces.Box(0, 255, (OBS_SIZE, OBS_SIZE, 1), np.uint8)
        self.action_space = spaces.Discrete(NUM_ACTIONS)
        self.reward_space = reward_space(self.params)
        self.decision_values: np.ndarray | None = None
        self.priorities: np.ndarray | None = None
        self._packed: jax.Array | None = None  # uint32: the PRNG key and the EnvState
        self._state: EnvState | None = None  # unpacked from _packed on demand
        self._obs: np.ndarray | None = None
        self._energy, self._time = 0.0, 0
        self._window = None
        self._clock = None

    @property
    def state(self) -> EnvState | None:
        """The current `EnvState` (None before the first reset)."""
        if self._state is None and self._packed is not None:
            self._state = _unpack(self._packed)[1]
        return self._state

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        key = jax.random.PRNGKey(self.np_random.integers(0, 2**32, dtype=np.uint32))
        given = (options or {}).get("state")
        if given is None:
            self._packed, out = self._jitted.reset(key)
        else:
            if not isinstance(given, EnvState):
                raise TypeError(f"options['state'] must be an EnvState, got {type(given).__name__}")
            self._packed, out = _observe(key, jax.tree.map(jnp.asarray, given))
        self._state = None
        self._read(out)
        if self.render_mode == "human":
            self._render_human()
        return self._obs.copy(), self._info()

    def step(self, action):
        if self._packed is None:
            raise gym.error.ResetNeeded(
                "CleanerEnv.step was called before reset: call env.reset(seed=...) first"
            )
        a = _validate_action(action)
        self._packed, out = self._jitted.step(self._packed, np.int32(a))
        self._state = None
        facts = self._read(out)
        if self.render_mode == "human":
            self._render_human()
        reward, info = self._reward_info(facts[:NUM_OBJECTIVES].copy())
        return self._obs.copy(), reward, bool(facts[3]), bool(facts[4]), info

    def _read(self, out: jax.Array) -> np.ndarray:
        out = np.asarray(jax.device_get(out))
        self._obs = out[:_OBS_BYTES].reshape(OBS_SIZE, OBS_SIZE, 1).copy()
        facts = out[_OBS_BYTES:].view(np.float32)
        self._energy, self._time = float(facts[5]), int(facts[6])
        return facts

    def _reward_info(self, vector: np.ndarray) -> tuple[Any, dict[str, Any]]:
        return vector, self._info()

    def _info(self) -> dict[str, Any]:
        return {"energy": self._energy, "time": self._time}

    def render(self):
        if self.render_mode is None:
            no_render_mode(self)
            return None
        if self._packed is None:
            raise gym.error.ResetNeeded("CleanerEnv.render was called before reset")
        if self.render_mode == "rgb_array":
            return self._frame()
        return None  # "human" draws in reset and step

    def _frame(self) -> np.ndarray:
        return compose_frame(
            jax.device_get(self.state),
            self._obs,
            self.decision_values,
            self.priorities,
            size=self.render_size,
        )

    def _render_human(self) -> None:
        try:
            import pygame
        except ImportError as e:
            raise gym.error.DependencyNotInstalled(
                "render_mode='human' needs pygame: pip install pygame"
            ) from e
        frame = self._frame()
        if self._window is None:
            try:
                pygame.display.init()
                self._window = pygame.display.set_mode((frame.shape[1], frame.shape[0]))
            except pygame.error as e:
                raise RuntimeError(
                    f"render_mode='human' could not open a window ({e}); "
                    "use render_mode='rgb_array' where no display is available"
                ) from e
            pygame.display.set_caption("Cleaner")
            self._clock = pygame.time.Clock()
        pygame.event.pump()
        surface = pygame.surfarray.make_surface(np.ascontiguousarray(frame.transpose(1, 0, 2)))
        self._window.blit(surface, (0, 0))
        pygame.display.flip()
        self._clock.tick(self.metadata["render_fps"])

    def close(self) -> None:
        if self._window is not None:
            import pygame

            pygame.display.quit()
            self._window = None
            self._clock = None

    # Pickling: the packed key and state travel as numpy; a pygame window does not travel
    # (it reopens on render).
    def __getstate__(self) -> dict[str, Any]:
        d = self.__dict__.copy()
        d["_jitted"] = None
        d["_window"] = None
        d["_clock"] = None
        d["_packed"] = None if self._packed is None else np.asarray(jax.device_get(self._packed))
        d["_state"] = None
        return d

    def __setstate__(self, d: dict[str, Any]) -> None:
        self.__dict__.update(d)
        self._jitted = _jitted_for(self.params)
        if self._packed is not None:
            self._packed = jnp.asarray(self._packed)


class CleanerScalarEnv(CleanerEnv):
    """Cleaner with one scalar reward: the sum of the three objectives (the reference's option).

    Everything else is as in `CleanerEnv`; the reward vector is kept in `info["vector_reward"]`.
    """

    reward_dim = 1

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        del self.reward_space  # a single-objective env: Gymnasium's scalar reward, no reward_space

    def _reward_info(self, vector: np.ndarray) -> tuple[float, dict[str, Any]]:
        info = self._info()
        info["vector_reward"] = vector
        return float(vector.sum()), info
