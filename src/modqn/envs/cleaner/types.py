"""State and parameter pytrees of the Cleaner environment."""

from __future__ import annotations

import dataclasses
import math
import numbers

import jax
import jax.numpy as jnp
from flax import struct

from modqn.envs.cleaner.constants import (
    AGENT_RADIUS,
    FLOOR_HALF,
    MAX_CHARGERS,
    MAX_OBSTACLES,
    WALL_THICKNESS,
)


@struct.dataclass
class EnvParams:
    """Rules of Cleaner; defaults follow docs/cleaner.md (the reference where the paper differs)."""

    max_steps: int = 2000
    """Episode truncation length."""
    speed: float = 0.1
    """Forward motion per step (2.0 units/s over a 1/20 s physics step)."""
    turn: float = 0.25
    """Heading change of actions 0 (clockwise) and 2 (counter-clockwise), in radians."""
    friction: float = 0.2
    """Coulomb friction coefficient when sliding along a wall or obstacle."""
    energy_start: float = 1.0
    """Energy at the start of an episode, in (0, 1]; charging fills up to 1 whatever it is."""
    energy_step: float = 0.001
    """Energy spent every step."""
    charge_rate: float = 0.1
    """Fraction of the missing energy (1 - E) recovered per step on a charger."""
    low_energy: float = 0.1
    """The recharging reward is -1 on every step with energy at or below this."""
    min_obstacles: int = 1
    max_obstacles: int = 5
    """Obstacle count drawn uniformly from [min_obstacles, max_obstacles] (<= MAX_OBSTACLES)."""
    min_chargers: int = 1
    max_chargers: int = 2
    """Charger count range: the reference's 1..2 (paper text: 1..3; at most MAX_CHARGERS)."""
    obstacle_centre_max: int = 6
    """Obstacle and charger centres are integers in [-obstacle_centre_max, obstacle_centre_max]."""
    obstacle_half_min: int = 1
    obstacle_half_max: int = 4
    charger_half_min: int = 1
    charger_half_max: int = 2
    free_point_half: float = 7.0
    """Free points (start, dirt) are drawn from [-free_point_half, free_point_half]^2."""


@struct.dataclass
class EnvState:
    """Everything that changes in an episode. Rectangles are (cx, cy, hx, hy) rows.

    `solids` holds the 4 border walls first, then MAX_OBSTACLES obstacle slots; `solid_mask`
    and `charger_mask` say which slots are present in this layout.
    """

    solids: jax.Array  # [NUM_SOLIDS, 4] float32
    solid_mask: jax.Array  # [NUM_SOLIDS] bool
    chargers: jax.Array  # [MAX_CHARGERS, 4] float32
    charger_mask: jax.Array  # [MAX_CHARGERS] bool
    dirt: jax.Array  # [NUM_DIRT, 2] float32
    agent_pos: jax.Array  # [2] float32
    agent_angle: jax.Array  # [] float32, radians, wrapped to (-pi, pi]
    energy: jax.Array  # [] float32 in [0, 1]
    time: jax.Array  # [] int32, steps taken in this episode

    @property
    def obstacles(self) -> jax.Array:
        """The obstacle slots of `solids` (without the border walls)."""
        return self.solids[4:]


def border_walls() -> jax.Array:
    """The four 1-unit-thick walls just outside the floor, as (cx, cy, hx, hy) rows."""
    c = FLOOR_HALF + WALL_THICKNESS / 2
    h = WALL_THICKNESS / 2
    span = FLOOR_HALF + WALL_THICKNESS
    return jnp.array(
        [[-c, 0.0, h, FLOOR_HALF], [c, 0.0, h, FLOOR_HALF], [0.0, c, span, h], [0.0, -c, span, h]],
        dtype=jnp.float32,
    )


def check_rules(params: EnvParams) -> None:
    """Raise a ValueError naming the field if a rule is not one the world can use: a count
    range that cannot be drawn as `EnvParams` says (layouts have MAX_OBSTACLES and
    MAX_CHARGERS slots; a larger maximum would silently pile its excess probability onto the
    largest count), a non-integer count, a non-finite number or one outside its range."""
    for name, cap in (("obstacles", MAX_OBSTACLES), ("chargers", MAX_CHARGERS)):
        low, high = getattr(params, f"min_{name}"), getattr(params, f"max_{name}")
        if not 0 <= low <= high <= cap:
            raise ValueError(
                f"min_{name}/max_{name}: need 0 <= min <= max <= {cap}, got {low}..{high}"
            )
    if params.max_steps <= 0:
        raise ValueError(f"max_steps: must be positive, got {params.max_steps}")
    if not 0 < params.energy_start <= 1:
        raise ValueError(f"energy_start: must be in (0, 1], got {params.energy_start}")
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if f.type == "int" and (isinstance(value, bool) or not isinstance(value, numbers.Integral)):
            raise ValueError(f"{f.name}: must be an integer, got {value!r}")
        if f.type == "float" and not math.isfinite(value):
            raise ValueError(f"{f.name}: must be finite, got {value!r}")
    for name in ("speed", "friction", "energy_step"):
        if getattr(params, name) < 0:
            raise ValueError(f"{name}: must be non-negative, got {getattr(params, name)}")
    for name in ("charge_rate", "low_energy"):
        if not 0 <= getattr(params, name) <= 1:
            raise ValueError(f"{name}: must be in [0, 1], got {getattr(params, name)}")
    if not 0 < params.free_point_half <= FLOOR_HALF - AGENT_RADIUS:
        raise ValueError(
            f"free_point_half: must be in (0, {FLOOR_HALF - AGENT_RADIUS}] (the agent's disc "
            f"inside the floor), got {params.free_point_half}"
        )
