"""Deep Sea Treasure in JAX, step for step MO-Gymnasium's `deep-sea-treasure-v0` and variants.

A submarine starts at the top of a grid and moves up, down, left or right; moving into a rock
or off the grid leaves it in place. Reaching a treasure pays its value and ends the episode;
every step costs time -1. The three maps are MO-Gymnasium's (`mo_gymnasium.envs.
deep_sea_treasure`): "convex" (Yang et al. 2019), "concave" (Vamplew et al. 2018) and
"mirrored" (Felten et al. 2022, the concave treasures on a wider, harder map). The arithmetic
is the same float32 rounding of the same values, so observations, rewards and ends are
identical to MO-Gymnasium's (tests/envs/test_deep_sea_treasure.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from modqn.envs.protocol import EnvSpec

ROCK = -10.0

# Each map column by column: (depth of its sea floor, treasure there or None). Rows above the
# floor are sea (0); the floor cell holds the treasure, else rock, like every row below it.
_CONVEX_TREASURES = (0.7, 8.2, 11.5, 14.0, 15.1, 16.1, 19.6, 20.3, 22.4, 23.7)
_CONCAVE_TREASURES = (1.0, 2.0, 3.0, 5.0, 8.0, 16.0, 24.0, 50.0, 74.0, 124.0)
_DEPTHS = (1, 2, 3, 4, 4, 4, 7, 7, 9, 10)
_COLUMNS = {
    "convex": tuple(zip(_DEPTHS, _CONVEX_TREASURES, strict=True)) + ((11, None),),
    "concave": tuple(zip(_DEPTHS, _CONCAVE_TREASURES, strict=True)) + ((11, None),),
    "mirrored": tuple((d, None) for d in (11, 10, 8, 8, 5, 5, 5, 4, 3, 2))
    + tuple(zip(_DEPTHS, _CONCAVE_TREASURES, strict=True)),
}
_STARTS = {"convex": (0, 0), "concave": (0, 0), "mirrored": (0, 10)}
VARIANTS = tuple(_COLUMNS)
ROWS = 11

# (row, column) moves of the actions: up, down, left, right (MO-Gymnasium's `dir`).
_MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))


def sea_map(variant: str) -> np.ndarray:
    """The map of `variant`, float64 [11, W] as MO-Gymnasium's: 0 sea, -10 rock, else a
    treasure's value."""
    if variant not in _COLUMNS:
        raise ValueError(f"deep sea treasure: unknown map {variant!r}; the maps are {VARIANTS}")
    columns = _COLUMNS[variant]
    grid = np.zeros((ROWS, len(columns)))
    for col, (depth, treasure) in enumerate(columns):
        grid[depth:, col] = ROCK
        if treasure is not None:
            grid[depth, col] = treasure
    return grid


def treasures(variant: str) -> list[tuple[int, int, float]]:
    """Every treasure of `variant` as (row, column, value)."""
    grid = sea_map(variant)
    return [(int(r), int(c), float(grid[r, c])) for r, c in zip(*np.nonzero(grid > 0), strict=True)]


def pareto_front(variant: str, gamma: float) -> list[np.ndarray]:
    """The discounted Pareto front, computed as MO-Gymnasium's `DeepSeaTreasure.pareto_front`:
    each treasure reached by a shortest path of n steps gives (value * gamma^(n-1),
    -sum_{i<n} gamma^i)."""
    start = _STARTS[variant]
    points = []
    for row, col, value in treasures(variant):
        n = abs(row - start[0]) + abs(col - start[1])
        points.append((value, -n))
    points.sort()
    return [
        np.array([value * gamma ** (-time - 1), -np.sum([gamma**i for i in range(-time)])])
        for value, time in points
    ]


@struct.dataclass
class DSTParams:
    max_steps: int = 100
    """Steps after which an episode is truncated (MO-Gymnasium registers a TimeLimit of 100)."""


@struct.dataclass
class DSTState:
    position: jax.Array  # int32 [2]: (row, column)
    time: jax.Array  # int32 []


@struct.dataclass
class DeepSeaTreasure:
    """Deep Sea Treasure (module docstring). `variant` picks the map; `float_state` gives the
    position scaled by 0.1, as MO-Gymnasium's `float_state=True`. Both are static.

    Observation: float32 [2], the submarine's (row, column) (MO-Gymnasium gives them as int32;
    the values are the same). Actions: 0 up, 1 down, 2 left, 3 right. Reward: float32 [2],
    (treasure value or 0, time -1).
    """

    variant: str = struct.field(pytree_node=False, default="convex")
    float_state: bool = struct.field(pytree_node=False, default=False)

    @property
    def default_params(self) -> DSTParams:
        return DSTParams()

    @property
    def env_id(self) -> str:
        name = "" if self.variant == "convex" else f"-{self.variant}"
        return f"deep-sea-treasure{name}-jax-v0"

    def spec(self, params: DSTParams) -> EnvSpec:
        high = float(np.float32(sea_map(self.variant).max()))
        return EnvSpec(
            id=self.env_id,
            observation_shape=(2,),
            observation_dtype="float32",
            num_actions=4,
            objectives=("treasure", "time"),
            objective_names=("treasure value", "time penalty"),
            reward_low=(0.0, -1.0),
            reward_high=(high, -1.0),
            max_episode_steps=int(params.max_steps),
        )

    def observation_bounds(self, params: DSTParams) -> tuple[np.ndarray, np.ndarray]:
        """Each observation entry's lowest and highest value (the Gymnasium adapter's Box)."""
        if self.float_state:
            return np.zeros(2, np.float32), np.ones(2, np.float32)
        width = sea_map(self.variant).shape[1]
        return np.zeros(2, np.float32), np.full(2, width, np.float32)

    def pareto_front(self, gamma: float) -> list[np.ndarray]:
        return pareto_front(self.variant, gamma)

    def _obs(self, position: jax.Array) -> jax.Array:
        obs = position.astype(jnp.float32)
        return obs * 0.1 if self.float_state else obs

    def observe(self, state: DSTState) -> jax.Array:
        """The observation of `state` (a given start: the Gymnasium adapter's reset option)."""
        return self._obs(state.position)

    def make_state(self, position, time=0) -> DSTState:
        """The state of a submarine at (row, column) `position` after `time` steps."""
        return DSTState(jnp.asarray(position, jnp.int32), jnp.asarray(time, jnp.int32))

    def reset(self, key: jax.Array, params: DSTParams) -> tuple[jax.Array, DSTState]:
        del key
        state = DSTState(jnp.array(_STARTS[self.variant], jnp.int32), jnp.int32(0))
        return self._obs(state.position), state

    def step(self, key: jax.Array, state: DSTState, action: jax.Array, params: DSTParams):
        del key
        grid = jnp.asarray(sea_map(self.variant), jnp.float32)
        rows, cols = grid.shape
        target = state.position + jnp.array(_MOVES, jnp.int32)[action]
        inside = (target[0] >= 0) & (target[0] < rows) & (target[1] >= 0) & (target[1] < cols)
        safe = jnp.clip(target, 0, jnp.array([rows - 1, cols - 1]))
        valid = inside & (grid[safe[0], safe[1]] != ROCK)
        position = jnp.where(valid, target, state.position)
        value = grid[position[0], position[1]]
        terminated = value > 0  # a treasure; sea is 0 and the submarine is never on a rock
        reward = jnp.stack([jnp.where(terminated, value, 0.0), jnp.float32(-1.0)])
        time = state.time + 1
        # As Gymnasium's TimeLimit: truncated on the limit's step, whether or not it ended.
        truncated = time >= params.max_steps
        state = DSTState(position, time)
        return self._obs(position), state, reward, terminated, truncated, {}


def _make(variant: str):
    def factory(env_config=None):
        env = DeepSeaTreasure(variant)
        steps = getattr(env_config, "max_steps", None)
        return env, env.default_params if steps is None else DSTParams(max_steps=steps)

    factory.__qualname__ = f"make_{variant}"
    return factory


make_convex = _make("convex")
make_concave = _make("concave")
make_mirrored = _make("mirrored")
