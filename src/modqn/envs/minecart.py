"""MO-Gymnasium's Minecart (`minecart-v0`, `minecart-deterministic-v0`) as a jittable JAX env."""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from modqn.envs.protocol import EnvSpec

# MO-Gymnasium's constants (mo_gymnasium/envs/minecart/minecart.py), same names.
EPS_SPEED = 0.001
ROTATION = 10
MAX_SPEED = 1.0
FUEL_MINE = -0.05
FUEL_ACC = -0.025
FUEL_IDLE = -0.005
ACT_MINE, ACT_LEFT, ACT_RIGHT, ACT_ACCEL, ACT_BRAKE, ACT_NONE = range(6)
NUM_ACTIONS = 6
MINE_RADIUS = 0.14
BASE_RADIUS = 0.15
ACCELERATION = 0.0075
DECELERATION = 1.0
START_ANGLE = 45

# mine_config.json: (x, y) and per ore (mean, std) of each mine's normal draw; the deterministic
# config (mine_config_det.json) is the same with every std 0.
MINES = (
    ((0.16, 0.84), ((0.2, 0.05), (0.0, 0.05))),
    ((0.5, 0.84), ((0.15, 0.05), (0.1, 0.05))),
    ((0.84, 0.84), ((0.2, 0.05), (0.2, 0.05))),
    ((0.84, 0.5), ((0.1, 0.05), (0.15, 0.05))),
    ((0.84, 0.16), ((0.0, 0.05), (0.2, 0.05))),
)
CAPACITY = 1.5
MAX_EPISODE_STEPS = 1000
IDS = {False: "minecart-jax-v0", True: "minecart-deterministic-jax-v0"}

# Trigonometry by whole degree, in float64 and with MO-Gymnasium's own expressions (the cart's
# motion uses angle * pi / 180, the observation math.radians): the angle is a whole number of
# degrees (45 plus multiples of 10), so the tables give MO-Gymnasium's very numbers. Only
# rotations wrap the angle to [0, 360) (a wall turns the cart without wrapping), so the tables
# span ANGLE_SPAN from -ANGLE_SPAN[0]; angles beyond it (a cart turned by walls two full turns
# without ever rotating) read the same angle modulo 360.
ANGLE_SPAN = (-720, 1080)
_DEGREES = range(*ANGLE_SPAN)
_MOTION_COS = np.array([math.cos(a * math.pi / 180) for a in _DEGREES])
_MOTION_SIN = np.array([math.sin(a * math.pi / 180) for a in _DEGREES])
_OBS_SIN = np.array([math.sin(math.radians(a)) for a in _DEGREES])
_OBS_COS = np.array([math.cos(math.radians(a)) for a in _DEGREES])


def _lookup(table: np.ndarray, angle: jax.Array, dtype) -> jax.Array:
    span = ANGLE_SPAN[1] - ANGLE_SPAN[0]
    return jnp.asarray(table, dtype)[jnp.mod(angle - ANGLE_SPAN[0], span)]


def _fuel_per_action(frame_skip: int) -> np.ndarray:
    """Fuel reward of each action, computed as MO-Gymnasium's step does into its float32
    reward (idle cost, plus the mining or acceleration cost), so it is the same float."""
    fuel = np.zeros(NUM_ACTIONS, np.float32)
    for action in range(NUM_ACTIONS):
        fuel[action] = FUEL_IDLE * frame_skip
        if action == ACT_ACCEL:
            fuel[action] += FUEL_ACC * frame_skip
        elif action == ACT_MINE:
            fuel[action] += FUEL_MINE * frame_skip
    return fuel


@struct.dataclass
class MinecartParams:
    """The mines and the cart's capacity (MO-Gymnasium's config file) and the episode limit."""

    mine_position: jax.Array
    """[M, 2] float (the physics' dtype): each mine's (x, y) on the unit square; home is (0, 0)."""
    ore_mean: jax.Array
    """[M, K]: mean of each mine's normal draw of each ore, per frame of mining."""
    ore_std: jax.Array
    """[M, K]: its standard deviation (0 in the deterministic variant)."""
    capacity: jax.Array
    """[]: the ore the cart holds at most (draws beyond it are scaled down)."""
    max_steps: jax.Array
    """[] int32: steps after which an episode is truncated (Gymnasium's TimeLimit)."""


@struct.dataclass
class MinecartState:
    """The cart: MO-Gymnasium's `Cart` fields, its env's `end`, and the step count."""

    position: jax.Array  # [2] float, the params' dtype
    speed: jax.Array  # []
    angle: jax.Array  # [] int32, degrees; only rotations wrap it to [0, 360), as in MO-Gymnasium
    content: jax.Array  # [K], ore in the cart
    departed: jax.Array  # [] bool, whether the cart has left the base
    end: jax.Array  # [] bool, whether the cart has come back (the episode has terminated)
    time: jax.Array  # [] int32, steps taken


def minecart_params(
    deterministic: bool = False, max_steps: int = MAX_EPISODE_STEPS, dtype: Any = jnp.float32
) -> MinecartParams:
    """The params of `minecart-v0` (ore draws with std 0.05) or `minecart-deterministic-v0`.

    The physics run in `dtype`: float32 by default; float64 (under `jax.enable_x64`) is
    MO-Gymnasium's own arithmetic, step for step (tests/envs/test_minecart.py)."""
    if isinstance(max_steps, bool) or not isinstance(max_steps, int | np.integer) or max_steps < 1:
        raise ValueError(
            f"minecart_params: max_steps must be an int of at least 1, got {max_steps!r}"
        )
    stds = [[0.0 if deterministic else s for _, s in ores] for _, ores in MINES]
    return MinecartParams(
        mine_position=jnp.array([pos for pos, _ in MINES], dtype),
        ore_mean=jnp.array([[m for m, _ in ores] for _, ores in MINES], dtype),
        ore_std=jnp.array(stds, dtype),
        capacity=jnp.asarray(CAPACITY, dtype),
        max_steps=jnp.int32(max_steps),
    )


@struct.dataclass
class Minecart:
    """Minecart (Abels et al. 2019, MO-Gymnasium's port of it), stateless and jittable.

    ## Description
    A cart drives from home to five mines, mines two ores and brings them home to sell,
    spending fuel on the way. `deterministic` picks `minecart-deterministic-v0` (each mine
    gives its mean); `frame_skip` (default 4) repeats each action frame by frame, as
    MO-Gymnasium's default incremental frame skip.

    ## Observation Space
    float32 [7], in [-1, 1] as MO-Gymnasium's Box: x, y (home is the corner (0, 0)), speed,
    sin and cos of the heading, each ore's content / capacity.

    ## Action Space
    0 mine, 1 left (-10 degrees a frame), 2 right, 3 accelerate, 4 brake, 5 none. Mining at rest
    within MINE_RADIUS of the closest mine draws max(0, normal(mean, std)) of each ore a frame
    (`key` draws them), scaled down to the room left in the cart.

    ## Reward Space
    float32 [3]:
    - ore 1 sold: the cart's ore 1 when it comes home (sparse)
    - ore 2 sold: the same for ore 2
    - fuel: -0.02 a step, -0.12 accelerating, -0.22 mining (dense)

    ## Starting State
    At home, at rest, heading 45 degrees, empty; the mines are the params'.

    ## Episode Termination
    Terminated when the cart re-enters the base (radius BASE_RADIUS) after leaving it;
    truncated after `params.max_steps` steps (1000, MO-Gymnasium's TimeLimit).

    Float64 physics (`minecart_params(dtype=jnp.float64)` under `jax.enable_x64`) are
    MO-Gymnasium's arithmetic bit for bit; the default float32 ones agree within 1e-6 a step
    except where the cart grazes a wall (tests/envs/test_minecart.py).
    """

    deterministic: bool = struct.field(pytree_node=False, default=False)
    frame_skip: int = struct.field(pytree_node=False, default=4)

    def __post_init__(self) -> None:
        if isinstance(self.frame_skip, bool) or not isinstance(self.frame_skip, int):
            raise TypeError(f"Minecart: frame_skip must be an int, got {self.frame_skip!r}")
        if self.frame_skip < 1:
            raise ValueError(f"Minecart: frame_skip must be at least 1, got {self.frame_skip}")

    @property
    def default_params(self) -> MinecartParams:
        return minecart_params(self.deterministic)

    @property
    def env_id(self) -> str:
        return IDS[self.deterministic]

    def spec(self, params: MinecartParams) -> EnvSpec:
        ores = int(np.shape(params.ore_mean)[1])
        capacity = float(params.capacity)
        return EnvSpec(
            id=self.env_id,
            observation_shape=(5 + ores,),
            observation_dtype="float32",
            num_actions=NUM_ACTIONS,
            objectives=(*(f"ore{k + 1}" for k in range(ores)), "fuel"),
            objective_names=(*(f"ore {k + 1} brought home" for k in range(ores)), "fuel spent"),
            reward_low=(0.0,) * ores + (-1.0,),
            reward_high=(capacity,) * ores + (0.0,),
            max_episode_steps=int(params.max_steps),
        )

    def observation_bounds(self, params: MinecartParams) -> tuple[np.ndarray, np.ndarray]:
        """MO-Gymnasium's observation Box, -1 to 1 in each entry (the Gymnasium adapter's)."""
        size = 5 + int(np.shape(params.ore_mean)[1])
        return -np.ones(size, np.float32), np.ones(size, np.float32)

    def observe(self, state: MinecartState, params: MinecartParams | None = None) -> jax.Array:
        """The observation of `state` (a given start: the Gymnasium adapter's reset option);
        `params` default to this variant's own (only their capacity is read)."""
        return observation(state, self.default_params if params is None else params)

    def make_state(
        self,
        position,
        speed=0.0,
        angle=START_ANGLE,
        content=None,
        departed=None,
        time=0,
        params: MinecartParams | None = None,
    ) -> MinecartState:
        """The state of a cart at `position` with `speed`, heading `angle` (whole degrees),
        holding `content` (default none), after `time` steps, in the params' dtype.
        `departed` (whether it has left the base) defaults to whether it is outside it."""
        params = self.default_params if params is None else params
        dtype = params.ore_mean.dtype
        position = jnp.asarray(position, dtype)
        if content is None:
            content = jnp.zeros(params.ore_mean.shape[1], dtype)
        if departed is None:
            departed = _norm(position) >= BASE_RADIUS
        return MinecartState(
            position=position,
            speed=jnp.asarray(speed, dtype),
            angle=jnp.asarray(angle, jnp.int32),
            content=jnp.asarray(content, dtype),
            departed=jnp.asarray(departed, jnp.bool_),
            end=jnp.bool_(False),
            time=jnp.asarray(time, jnp.int32),
        )

    def reset(self, key: jax.Array, params: MinecartParams) -> tuple[jax.Array, MinecartState]:
        del key  # the start is fixed; the mines are the params'
        state = self.make_state(jnp.zeros(2), departed=False, params=params)
        return observation(state, params), state

    def step(
        self, key: jax.Array, state: MinecartState, action: jax.Array, params: MinecartParams
    ) -> tuple[jax.Array, MinecartState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """One step of `frame_skip` frames, without reset: (obs [7], state, reward [3],
        terminated, truncated, info); `key` draws the ore (`step_with_draws`)."""
        shape = (self.frame_skip, *params.ore_mean.shape[1:])
        draws = jax.random.normal(key, shape, params.ore_mean.dtype)
        return self.step_with_draws(draws, state, action, params)

    def step_with_draws(
        self, draws: jax.Array, state: MinecartState, action: jax.Array, params: MinecartParams
    ) -> tuple[jax.Array, MinecartState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """`step` with its standard normal draws given, [frame_skip, K]: a frame that mines
        takes max(0, mean + std * draw) of each ore, as scipy's `norm(mean, std).rvs()` in
        MO-Gymnasium. As there, the frame after the one that brings the cart home still
        applies the action (turn, speed, mining), then the step stops."""
        action = jnp.asarray(action, jnp.int32)
        sold = jnp.zeros_like(state.content)
        stopped = jnp.bool_(False)
        for frame in range(self.frame_skip):
            moved = _act(state, action, draws[frame], params)
            state = _select(stopped, state, moved)
            stopped = stopped | state.end
            moved, sale = _move_and_arrive(state)
            state = _select(stopped, state, moved)
            sold = sold + jnp.where(stopped, 0.0, sale)
        fuel = jnp.asarray(_fuel_per_action(self.frame_skip))[action]
        reward = jnp.concatenate([sold.astype(jnp.float32), fuel[None]])
        state = state.replace(time=state.time + 1)
        truncated = state.time >= params.max_steps
        return observation(state, params), state, reward, state.end, truncated, {}

    def pareto_front(self, gamma: float, symmetric: bool = True) -> list[np.ndarray]:
        """MO-Gymnasium's approximate Pareto front of discounted returns for this variant
        (`Minecart.pareto_front`, host-side, computed by MO-Gymnasium on its own env)."""
        import gymnasium
        import mo_gymnasium  # noqa: F401  (registers its ids)

        gym_id = "minecart-deterministic-v0" if self.deterministic else "minecart-v0"
        env = gymnasium.make(gym_id, frame_skip=self.frame_skip)
        return env.unwrapped.pareto_front(gamma=gamma, symmetric=symmetric)


def _select(keep_old: jax.Array, old: MinecartState, new: MinecartState) -> MinecartState:
    return jax.tree.map(lambda a, b: jnp.where(keep_old, a, b), old, new)


def _act(
    state: MinecartState, action: jax.Array, draw: jax.Array, params: MinecartParams
) -> MinecartState:
    """One frame of the action (MO-Gymnasium's rotate, accelerate, or `mine`)."""
    rotation = jnp.where(action == ACT_LEFT, -ROTATION, ROTATION)
    angle = jnp.where(
        (action == ACT_LEFT) | (action == ACT_RIGHT),
        jnp.mod(state.angle + rotation, 360),
        state.angle,
    )
    change = jnp.where(action == ACT_ACCEL, ACCELERATION, -DECELERATION)
    speed = jnp.where(
        (action == ACT_ACCEL) | (action == ACT_BRAKE),
        jnp.clip(state.speed + change, 0.0, MAX_SPEED),
        state.speed,
    )
    content = jnp.where(action == ACT_MINE, _mine(state, draw, params), state.content)
    return state.replace(angle=angle, speed=speed, content=content)


def _mine(state: MinecartState, draw: jax.Array, params: MinecartParams) -> jax.Array:
    """The content after one frame of mining: at rest, within reach of the closest mine (the
    first of equally close ones), its draws scaled down to the room left in the cart."""
    distance = _norm(params.mine_position - state.position)
    closest = jnp.argmin(distance)
    mineable = (state.speed < EPS_SPEED) & (distance[closest] <= MINE_RADIUS)
    mined = jnp.maximum(0.0, draw * params.ore_std[closest] + params.ore_mean[closest])
    free = params.capacity - jnp.sum(state.content)
    total = jnp.sum(mined)
    mined = jnp.where(total > free, mined * (free / total), mined)
    return jnp.where(mineable, state.content + mined, state.content)


def _move_and_arrive(state: MinecartState) -> tuple[MinecartState, jax.Array]:
    """One frame of motion (MO-Gymnasium's `Cart.step`: a cart pushing into a wall at a slant
    turns along it), then the base check: the state and the ore sold in this frame."""
    x_velocity = state.speed * _lookup(_MOTION_COS, state.angle, state.speed.dtype)
    y_velocity = state.speed * _lookup(_MOTION_SIN, state.angle, state.speed.dtype)
    x, y = state.position[0], state.position[1]
    turn = jnp.int32(0)
    sliding_y = (y != 0) & (y != 1) & (jnp.abs(y_velocity) > EPS_SPEED)
    y_sign = jnp.where(y_velocity < 0, -ROTATION, ROTATION)
    turn += jnp.where(sliding_y & (x == 1) & (x_velocity > 0), y_sign, 0)
    turn -= jnp.where(sliding_y & (x == 0) & (x_velocity < 0), y_sign, 0)
    sliding_x = (x != 0) & (x != 1) & (jnp.abs(x_velocity) > EPS_SPEED)
    x_sign = jnp.where(x_velocity < 0, -ROTATION, ROTATION)
    turn -= jnp.where(sliding_x & (y == 1) & (y_velocity > 0), x_sign, 0)
    turn += jnp.where(sliding_x & (y == 0) & (y_velocity < 0), x_sign, 0)
    position = jnp.clip(state.position + jnp.stack([x_velocity, y_velocity]), 0.0, 1.0)
    moving = state.speed >= EPS_SPEED
    moved = state.replace(
        position=jnp.where(moving, position, state.position),
        speed=jnp.where(moving, _norm(state.position - position), state.speed),
        angle=jnp.where(moving, state.angle + turn, state.angle),
    )
    home = _norm(moved.position) < BASE_RADIUS
    arrived = home & moved.departed
    sale = jnp.where(arrived, moved.content, 0.0)
    arrived_state = moved.replace(
        content=jnp.where(arrived, 0.0, moved.content),
        departed=moved.departed | ~home,
        end=moved.end | arrived,
    )
    return arrived_state, sale


def _norm(vector: jax.Array) -> jax.Array:
    """MO-Gymnasium's `mag`, over the last axis."""
    return jnp.sqrt(jnp.sum(vector * vector, axis=-1))


def observation(state: MinecartState, params: MinecartParams) -> jax.Array:
    """MO-Gymnasium's vector observation: x, y, speed, sin, cos, content / capacity."""
    dtype = state.speed.dtype
    sin, cos = _lookup(_OBS_SIN, state.angle, dtype), _lookup(_OBS_COS, state.angle, dtype)
    content = state.content / params.capacity
    parts = [state.position, state.speed[None], sin[None], cos[None], content]
    return jnp.concatenate([part.astype(jnp.float32) for part in parts])


def make_minecart(env_config=None):
    """The registry's factory of `minecart-jax-v0` (EnvConfig.max_steps overrides 1000)."""
    return _make(False, env_config)


def make_minecart_deterministic(env_config=None):
    """The registry's factory of `minecart-deterministic-jax-v0`."""
    return _make(True, env_config)


def _make(deterministic: bool, env_config) -> tuple[Minecart, MinecartParams]:
    steps = getattr(env_config, "max_steps", None) or MAX_EPISODE_STEPS
    return Minecart(deterministic), minecart_params(deterministic, steps)
