"""Two small JAX environments of the protocol, for tests, examples and quick checks.

- `Corridor` (``corridor-v0``): 2 objectives, 2 actions, vector observations. The agent starts
  in the middle of a corridor of `length` cells; reaching the left end pays objective ``left``
  1, the right end pays ``right`` 1, and either ends the episode. Priorities (1, 0) and (0, 1)
  ask for opposite walks, so a policy that follows its priorities is easy to see.
- `Grid` (``grid-v0``): 3 objectives, 4 actions (up, down, left, right), vector observations
  (the agent's one-hot cell). Objective k pays 1 when the agent reaches corner k (the bottom
  right corner is a goal of nobody), and a step costs each objective `step_cost`.
- `Battery` (``battery-v0``): Cleaner's recharging problem with a known answer. 2 objectives,
  2 actions (left, right), vector observations (the one-hot cell and the energy left). A
  charger fills the battery at the corridor's left end; `collect` pays 1 on each entry into
  the right end; `recharge` pays -1 on every step with at most `low` energy left, and an
  empty battery ends the episode. Its penalty starts `capacity - low` steps after a full
  battery, as Cleaner's starts 900 steps after one; since the charger is at most
  `length - 1 < low` steps away, the recharge module alone can always keep its return at 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from modqn.envs.protocol import EnvSpec


@struct.dataclass
class ToyParams:
    max_steps: int = 50
    """Steps after which an episode is truncated."""


@struct.dataclass
class ToyState:
    position: jax.Array  # int32 [] (Corridor) or [2] (Grid)
    time: jax.Array  # int32 []


def _one_hot(index: jax.Array, size: int) -> jax.Array:
    return jax.nn.one_hot(index, size, dtype=jnp.float32)


@struct.dataclass
class Corridor:
    """The module docstring's `Battery`; `length` fixes the observation shape and so is
    static."""

    length: int = struct.field(pytree_node=False, default=7)

    @property
    def default_params(self) -> ToyParams:
        return ToyParams(max_steps=4 * self.length)

    def spec(self, params: ToyParams) -> EnvSpec:
        return EnvSpec(
            id="corridor-v0",
            observation_shape=(self.length,),
            observation_dtype="float32",
            num_actions=2,
            objectives=("left", "right"),
            objective_names=("reach the left end", "reach the right end"),
            reward_low=(0.0, 0.0),
            reward_high=(1.0, 1.0),
            max_episode_steps=int(params.max_steps),
        )

    def reset(self, key: jax.Array, params: ToyParams) -> tuple[jax.Array, ToyState]:
        del key
        state = ToyState(jnp.int32(self.length // 2), jnp.int32(0))
        return _one_hot(state.position, self.length), state

    def step(self, key, state: ToyState, action, params: ToyParams):
        del key
        position = jnp.clip(state.position + 2 * action - 1, 0, self.length - 1)
        reward = jnp.stack([position == 0, position == self.length - 1]).astype(jnp.float32)
        time = state.time + 1
        terminated = (position == 0) | (position == self.length - 1)
        truncated = ~terminated & (time >= params.max_steps)
        state = ToyState(position.astype(jnp.int32), time)
        return _one_hot(state.position, self.length), state, reward, terminated, truncated, {}


_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))  # up, down, left, right (no array at import)


@struct.dataclass
class Grid:
    """Module docstring; `size` fixes the observation shape and so is static."""

    size: int = struct.field(pytree_node=False, default=5)
    step_cost: float = struct.field(pytree_node=False, default=0.01)

    @property
    def default_params(self) -> ToyParams:
        return ToyParams(max_steps=6 * self.size)

    def spec(self, params: ToyParams) -> EnvSpec:
        return EnvSpec(
            id="grid-v0",
            observation_shape=(self.size * self.size,),
            observation_dtype="float32",
            num_actions=4,
            objectives=("tl", "tr", "bl"),
            objective_names=("top-left corner", "top-right corner", "bottom-left corner"),
            reward_low=(-self.step_cost,) * 3,
            reward_high=(1.0 - self.step_cost,) * 3,
            max_episode_steps=int(params.max_steps),
        )

    def _corners(self) -> jax.Array:
        last = self.size - 1
        return jnp.array([[0, 0], [0, last], [last, 0]], jnp.int32)

    def _obs(self, position: jax.Array) -> jax.Array:
        return _one_hot(position[0] * self.size + position[1], self.size * self.size)

    def reset(self, key: jax.Array, params: ToyParams) -> tuple[jax.Array, ToyState]:
        del key
        state = ToyState(jnp.full((2,), self.size // 2, jnp.int32), jnp.int32(0))
        return self._obs(state.position), state

    def step(self, key, state: ToyState, action, params: ToyParams):
        del key
        moves = jnp.array(_MOVES, jnp.int32)
        position = jnp.clip(state.position + moves[action], 0, self.size - 1)
        reached = jnp.all(position[None] == self._corners(), axis=-1)
        reward = reached.astype(jnp.float32) - self.step_cost
        time = state.time + 1
        terminated = jnp.any(reached)
        truncated = ~terminated & (time >= params.max_steps)
        state = ToyState(position, time)
        return self._obs(position), state, reward, terminated, truncated, {}


@struct.dataclass
class BatteryState:
    position: jax.Array  # int32 []
    energy: jax.Array  # int32 [], steps of energy left
    time: jax.Array  # int32 []


@struct.dataclass
class Battery:
    """The module docstring's `Battery`; `length` fixes the observation shape and so is
    static."""

    length: int = struct.field(pytree_node=False, default=8)
    capacity: int = struct.field(pytree_node=False, default=40)
    low: int = struct.field(pytree_node=False, default=10)
    start_spread: float = struct.field(pytree_node=False, default=0.0)
    """Exploring starts: the first battery holds capacity - floor(start_spread * capacity * u),
    u ~ U[0, 1), steps (0: full)."""

    @property
    def default_params(self) -> ToyParams:
        return ToyParams(max_steps=200)

    def spec(self, params: ToyParams) -> EnvSpec:
        return EnvSpec(
            id="battery-v0",
            observation_shape=(self.length + 1,),
            observation_dtype="float32",
            num_actions=2,
            objectives=("collect", "recharge"),
            objective_names=("enter the right end", "keep the battery above low"),
            reward_low=(0.0, -1.0),
            reward_high=(1.0, 0.0),
            max_episode_steps=int(params.max_steps),
        )

    def _obs(self, state: BatteryState) -> jax.Array:
        energy = (state.energy / self.capacity).astype(jnp.float32)
        return jnp.concatenate([_one_hot(state.position, self.length), energy[None]])

    def reset(self, key: jax.Array, params: ToyParams) -> tuple[jax.Array, BatteryState]:
        missing = jnp.floor(self.start_spread * self.capacity * jax.random.uniform(key))
        energy = jnp.int32(self.capacity) - missing.astype(jnp.int32)
        state = BatteryState(jnp.int32(self.length // 2), energy, jnp.int32(0))
        return self._obs(state), state

    def step(self, key, state: BatteryState, action, params: ToyParams):
        del key
        last = self.length - 1
        position = jnp.clip(state.position + 2 * action - 1, 0, last).astype(jnp.int32)
        energy = jnp.where(position == 0, self.capacity, state.energy - 1).astype(jnp.int32)
        collect = (position == last) & (state.position != last)
        recharge = -(energy <= self.low).astype(jnp.float32)
        reward = jnp.stack([collect, recharge]).astype(jnp.float32)
        time = state.time + 1
        terminated = energy <= 0
        truncated = ~terminated & (time >= params.max_steps)
        state = BatteryState(position, energy, time)
        return self._obs(state), state, reward, terminated, truncated, {}


def _toy_params(env, env_config) -> ToyParams:
    steps = getattr(env_config, "max_steps", None)
    return env.default_params if steps is None else ToyParams(max_steps=steps)


def make_corridor(env_config=None):
    env = Corridor()
    return env, _toy_params(env, env_config)


def make_grid(env_config=None):
    env = Grid()
    return env, _toy_params(env, env_config)


def make_battery(env_config=None):
    """`Battery`; as `modqn.envs.toy:make_battery`, a factory of one's own, it takes
    `env.energy_start_spread` as its exploring starts (training only)."""
    env = Battery(start_spread=getattr(env_config, "energy_start_spread", 0.0))
    return env, _toy_params(env, env_config)
