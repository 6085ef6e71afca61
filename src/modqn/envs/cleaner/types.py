"""State and parameter pytrees of the Cleaner environment."""

from __future__ import annotations

from typing import Annotated

import annotated_types as at
import jax
import jax.numpy as jnp
from flax import struct

from modqn.constraints import (
    Count,
    FiniteFloat,
    Index,
    NonNegativeFloat,
    Probability,
    check_fields,
    require,
)
from modqn.envs.cleaner.constants import (
    AGENT_RADIUS,
    FLOOR_HALF,
    MAX_CHARGERS,
    MAX_OBSTACLES,
    WALL_THICKNESS,
)

ObstacleCount = Annotated[int, at.Interval(ge=0, le=MAX_OBSTACLES)]
"""Obstacles of a layout: a larger count than its slots would pile its probability onto the
largest count."""
ChargerCount = Annotated[int, at.Interval(ge=0, le=MAX_CHARGERS)]
"""Chargers of a layout (MAX_CHARGERS slots)."""


@struct.dataclass
class EnvParams:
    """Rules of Cleaner; defaults follow docs/cleaner.md (the reference where the paper differs).
    Each field's type bounds it (`check_rules`)."""

    max_steps: Count = 2000
    """Episode truncation length."""
    speed: NonNegativeFloat = 0.1
    """Forward motion per step (2.0 units/s over a 1/20 s physics step)."""
    turn: FiniteFloat = 0.25
    """Heading change of actions 0 (clockwise) and 2 (counter-clockwise), in radians."""
    friction: NonNegativeFloat = 0.2
    """Coulomb friction coefficient when sliding along a wall or obstacle."""
    energy_start: Annotated[float, at.Interval(gt=0, le=1)] = 1.0
    """Energy at the start of an episode, in (0, 1]; charging fills up to 1 whatever it is."""
    energy_start_spread: Annotated[float, at.Interval(ge=0, lt=1)] = struct.field(
        pytree_node=False, default=0.0
    )
    """Exploring starts: an episode starts with energy uniform in
    [energy_start - energy_start_spread, energy_start] (0: always energy_start). Static, so that
    without a spread the program holds no draw and is the one compiled without the option."""
    energy_step: NonNegativeFloat = 0.001
    """Energy spent every step."""
    charge_rate: Probability = 0.1
    """Fraction of the missing energy (1 - E) recovered per step on a charger."""
    low_energy: Probability = 0.1
    """The recharging reward is -1 on every step with energy at or below this."""
    min_obstacles: ObstacleCount = 1
    max_obstacles: ObstacleCount = 5
    """Obstacle count drawn uniformly from [min_obstacles, max_obstacles]."""
    min_chargers: ChargerCount = 1
    max_chargers: ChargerCount = 2
    """Charger count range: the reference's 1..2 (paper text: 1..3)."""
    obstacle_centre_max: Index = 6
    """Obstacle and charger centres are integers in [-obstacle_centre_max, obstacle_centre_max]."""
    obstacle_half_min: Index = 1
    obstacle_half_max: Index = 4
    charger_half_min: Index = 1
    charger_half_max: Index = 2
    free_point_half: Annotated[float, at.Interval(gt=0, le=FLOOR_HALF - AGENT_RADIUS)] = 7.0
    """Free points (start, dirt) are drawn from [-free_point_half, free_point_half]^2: the
    agent's disc inside the floor."""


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
    """Raise a ValueError (a `ConfigError`) naming the field if a rule is not one the world can
    use: a value outside the bounds its type declares, or a count range whose minimum exceeds
    its maximum."""
    check_fields(params)
    require(
        params.energy_start - params.energy_start_spread > 0,
        "energy_start_spread",
        f"{params.energy_start_spread} would start episodes with no energy (energy_start "
        f"{params.energy_start})",
    )
    for name in ("obstacles", "chargers"):
        check_count_range(params, name)


def check_count_range(rules, name: str, prefix: str = "") -> None:
    """`rules.min_<name>` <= `rules.max_<name>` (of `EnvParams` or a config holding them), or a
    ConfigError naming the pair."""
    low, high = getattr(rules, f"min_{name}"), getattr(rules, f"max_{name}")
    require(low <= high, f"{prefix}min_{name}/max_{name}", f"need min <= max, got {low}..{high}")
