"""Multi-objective Mountain Car in JAX, step for step MO-Gymnasium's `mo-mountaincar-v0`.

Gymnasium's Mountain Car (a car in a valley must rock back and forth to reach the flag at
position 0.5) with MO-Gymnasium's vector reward: time -1 per step until the goal, reverse -1
per step pushing left (action 0), forward -1 per step pushing right (action 2). The options
of `MOMountainCar` (a speed objective, a merged or no move penalty) are static fields.

MO-Gymnasium steps the physics in float64 and gives float32 observations; this port steps in
float32 (JAX's default dtype). The same sums in the same order keep a rollout within 1e-5 of
MO-Gymnasium's over a whole 200-step episode, with the same rewards and ends (the tolerances
and rollouts are in tests/envs/test_mountain_car.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from modqn.envs.protocol import EnvSpec


@struct.dataclass
class MountainCarParams:
    """Gymnasium's `MountainCarEnv` constants, and MO-Gymnasium's TimeLimit of 200 steps."""

    max_steps: int = 200
    min_position: float = -1.2
    max_position: float = 0.6
    max_speed: float = 0.07
    goal_position: float = 0.5
    goal_velocity: float = 0.0
    force: float = 0.001
    gravity: float = 0.0025
    reset_low: float = -0.6
    reset_high: float = -0.4
    """The start position is drawn uniformly in [reset_low, reset_high), the velocity is 0."""


@struct.dataclass
class MountainCarState:
    position: jax.Array  # float32 []
    velocity: jax.Array  # float32 []
    time: jax.Array  # int32 []


@struct.dataclass
class MountainCar:
    """Multi-objective Mountain Car (module docstring); the options as `MOMountainCar`'s.

    Observation: float32 [2], (position, velocity). Actions: 0 push left, 1 no push, 2 push
    right. Reward: float32 [O]; by default (time, reverse, forward), each 0 or -1.
    """

    add_speed_objective: bool = struct.field(pytree_node=False, default=False)
    remove_move_penalty: bool = struct.field(pytree_node=False, default=False)
    merge_move_penalty: bool = struct.field(pytree_node=False, default=False)

    @property
    def default_params(self) -> MountainCarParams:
        return MountainCarParams()

    @property
    def objectives(self) -> tuple[tuple[str, str], ...]:
        """(short name, long name) of each reward entry, in MOMountainCar's order."""
        names = [("time", "time penalty")]
        if not self.remove_move_penalty:
            if self.merge_move_penalty:
                names.append(("move", "move penalty"))
            else:
                names += [("reverse", "reverse penalty"), ("forward", "forward penalty")]
        if self.add_speed_objective:
            names.append(("speed", "speed"))
        return tuple(names)

    @property
    def env_id(self) -> str:
        options = (self.add_speed_objective, self.remove_move_penalty, self.merge_move_penalty)
        suffix = {
            (False, False, False): "",
            (True, False, True): "-3d",
            (False, False, True): "-timemove",
            (True, True, False): "-timespeed",
        }.get(options, "-custom")
        return f"mo-mountaincar{suffix}-jax-v0"

    def spec(self, params: MountainCarParams) -> EnvSpec:
        count = len(self.objectives)
        low, high = [-1.0] * count, [0.0] * count
        if self.add_speed_objective:
            low[-1], high[-1] = 0.0, float(np.float32(1.1))
        return EnvSpec(
            id=self.env_id,
            observation_shape=(2,),
            observation_dtype="float32",
            num_actions=3,
            objectives=tuple(short for short, _ in self.objectives),
            objective_names=tuple(long for _, long in self.objectives),
            reward_low=tuple(low),
            reward_high=tuple(high),
            max_episode_steps=int(params.max_steps),
        )

    def observation_bounds(self, params: MountainCarParams) -> tuple[np.ndarray, np.ndarray]:
        """Each observation entry's lowest and highest value (the Gymnasium adapter's Box)."""
        low = np.array([params.min_position, -params.max_speed], np.float32)
        high = np.array([params.max_position, params.max_speed], np.float32)
        return low, high

    def reset(self, key: jax.Array, params: MountainCarParams):
        position = jax.random.uniform(
            key, (), jnp.float32, minval=params.reset_low, maxval=params.reset_high
        )
        return self.reset_to(position, jnp.float32(0.0))

    def reset_to(self, position: jax.Array, velocity: jax.Array):
        """The observation and state of a car at `position` with `velocity` (a given start)."""
        state = MountainCarState(
            jnp.asarray(position, jnp.float32), jnp.asarray(velocity, jnp.float32), jnp.int32(0)
        )
        return _obs(state), state

    def observe(self, state: MountainCarState) -> jax.Array:
        """The observation of `state` (a given start: the Gymnasium adapter's reset option)."""
        return _obs(state)

    def step(self, key: jax.Array, state: MountainCarState, action: jax.Array, params):
        del key
        p = params
        push = (action - 1).astype(jnp.float32) * p.force
        velocity = state.velocity + (push + jnp.cos(3 * state.position) * (-p.gravity))
        velocity = jnp.clip(velocity, -p.max_speed, p.max_speed)
        position = jnp.clip(state.position + velocity, p.min_position, p.max_position)
        velocity = jnp.where((position == p.min_position) & (velocity < 0), 0.0, velocity)
        terminated = (position >= p.goal_position) & (velocity >= p.goal_velocity)
        reward = [jnp.where(terminated, 0.0, -1.0)]
        if not self.remove_move_penalty:
            if self.merge_move_penalty:
                reward.append(jnp.where(action == 1, 0.0, -1.0))
            else:
                reward.append(jnp.where(action == 0, -1.0, 0.0))
                reward.append(jnp.where(action == 2, -1.0, 0.0))
        if self.add_speed_objective:
            reward.append(15 * jnp.abs(velocity))
        time = state.time + 1
        # As Gymnasium's TimeLimit: truncated on the limit's step, whether or not it ended.
        truncated = time >= p.max_steps
        state = MountainCarState(position, velocity.astype(jnp.float32), time)
        reward = jnp.stack(reward).astype(jnp.float32)
        return _obs(state), state, reward, terminated, truncated, {}


def _obs(state: MountainCarState) -> jax.Array:
    return jnp.stack([state.position, state.velocity])


def _make(**options: bool):
    def factory(env_config=None):
        env = MountainCar(**options)
        steps = getattr(env_config, "max_steps", None)
        params = env.default_params
        return env, params if steps is None else params.replace(max_steps=steps)

    return factory


make_mountain_car = _make()
make_mountain_car_3d = _make(add_speed_objective=True, merge_move_penalty=True)
make_mountain_car_timemove = _make(merge_move_penalty=True)
make_mountain_car_timespeed = _make(add_speed_objective=True, remove_move_penalty=True)
