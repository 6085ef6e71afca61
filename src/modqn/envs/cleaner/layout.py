"""Layout generation of Cleaner (docs/cleaner.md, "World"): obstacles, chargers, free points."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from modqn.envs.cleaner.constants import MAX_CHARGERS, MAX_OBSTACLES, NUM_DIRT, NUM_WALLS
from modqn.envs.cleaner.types import EnvParams, EnvState, border_walls

RESET_CANDIDATES = 64
"""Candidate points drawn at once for the agent start and the 20 dirt items of a reset."""
RESPAWN_CANDIDATES = 16
"""Candidate points drawn at once per step, shared by the dirt items collected in that step."""
MAX_EXTRA_BATCHES = 64
"""Further candidate batches tried for points still unplaced; bounds the loop, never hangs."""


def inside_any(points: jax.Array, rects: jax.Array, mask: jax.Array) -> jax.Array:
    """Whether each point lies inside (boundary included) any present rectangle.

    points [N, 2], rects [R, 4] as (cx, cy, hx, hy), mask [R] -> [N] bool.
    """
    offset = jnp.abs(points[:, None, :] - rects[None, :, :2])
    inside = jnp.all(offset <= rects[None, :, 2:], axis=-1) & mask[None, :]
    return jnp.any(inside, axis=-1)


def uniform_from_bits(bits: jax.Array) -> jax.Array:
    """Uniform floats in [0, 1) from uint32 random bits, 24 bits each (exact in float32)."""
    return (bits >> 8).astype(jnp.float32) * (1.0 / (1 << 24))


def _draw(key: jax.Array, count: int) -> tuple[jax.Array, jax.Array]:
    """`count` uniform floats in [0, 1) and a fresh key, from one random-bits call.

    One threefry call per draw keeps both compile time and run time down; the next key is
    taken from the same call's output.
    """
    words = jax.random.bits(key, (count + 2,))
    return uniform_from_bits(words[:count]), jax.random.wrap_key_data(words[count:])


def _candidates(key: jax.Array, count: int, half: jax.Array) -> tuple[jax.Array, jax.Array]:
    """`count` points uniform in [-half, half)^2 -> ([count, 2], next key)."""
    unit, key = _draw(key, 2 * count)
    return (2.0 * unit.reshape(count, 2) - 1.0) * half, key


def _assign(
    points: jax.Array, todo: jax.Array, candidates: jax.Array, free: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Give the k-th point still to do the k-th free candidate; returns (points, still todo).

    Scatter- and gather-free (both are slow on CPU under vmap): each point's rank among the
    points to do is matched against each free candidate's rank among the free, one candidate
    at a time (elementwise over the points; a reduction over candidates would be
    materialised on XLA's CPU backend).
    """
    point_rank = jnp.where(todo, jnp.cumsum(todo) - 1, -1)  # [N]
    free_rank = jnp.where(free, jnp.cumsum(free) - 1, -2)  # [K]
    placed = jnp.zeros_like(todo)
    for k in range(candidates.shape[0]):
        match = point_rank == free_rank[k]
        points = jnp.where(match[:, None], candidates[k], points)
        placed = placed | match
    return points, todo & ~placed


def sample_free_points(
    key: jax.Array,
    solids: jax.Array,
    solid_mask: jax.Array,
    points: jax.Array,
    todo: jax.Array,
    half: jax.Array,
    num_candidates: int,
) -> jax.Array:
    """Redraw the points marked `todo` as free points ("World": uniform in [-half, half]^2,
    redrawn while inside a wall or obstacle; only the point is tested).

    Rejection sampling shared across points: one batch of `num_candidates` candidates, the
    k-th point to do taking the k-th free candidate; a bounded `lax.while_loop` draws further
    batches only while some point is still to do (rare). If a layout leaves no free point at
    all (obstacles may cover the whole floor), after MAX_EXTRA_BATCHES batches the point keeps
    its last candidate, inside a solid; the dynamics then push the agent out on its first step
    as far as the layout allows. points [N, 2], todo [N] bool -> [N, 2].
    """
    candidates, key = _candidates(key, num_candidates, half)
    free = ~inside_any(candidates, solids, solid_mask)
    points, todo_left = _assign(points, todo, candidates, free)
    # Until placed, a point holds some candidate, so a hopeless layout still yields a point.
    points = jnp.where(
        todo_left[:, None], candidates[jnp.arange(points.shape[0]) % num_candidates], points
    )

    def cond(carry):
        tries, _, todo_left, _ = carry
        return (tries < MAX_EXTRA_BATCHES) & jnp.any(todo_left)

    def body(carry):
        tries, points, todo_left, key = carry
        candidates, key = _candidates(key, num_candidates, half)
        free = ~inside_any(candidates, solids, solid_mask)
        points, todo_left = _assign(points, todo_left, candidates, free)
        return tries + 1, points, todo_left, key

    _, points, _, _ = jax.lax.while_loop(cond, body, (jnp.int32(0), points, todo_left, key))
    return points


def _integers(unit: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Integers uniform in [lo, hi] (both included) from uniform floats in [0, 1)."""
    span = jnp.asarray(hi - lo + 1, jnp.float32)
    return jnp.minimum(lo + jnp.floor(unit * span).astype(jnp.int32), hi)


def _rectangles(
    unit: jax.Array,
    count_range: tuple[jax.Array, jax.Array],
    centre_max: jax.Array,
    half_range: tuple[jax.Array, jax.Array],
) -> tuple[jax.Array, jax.Array]:
    """Up to S axis-aligned rectangles ("World"): a count uniform in `count_range`, integer
    centres uniform in [-centre_max, centre_max], integer half-extents uniform in
    `half_range` (both ends included), from uniform floats unit [1 + 4 S].
    Returns rects [S, 4] float32, mask [S] bool.
    """
    slots = (unit.shape[0] - 1) // 4
    count = _integers(unit[0], count_range[0], count_range[1])
    shape = unit[1:].reshape(slots, 4)
    centres = _integers(shape[:, :2], -centre_max, centre_max)
    halves = _integers(shape[:, 2:], half_range[0], half_range[1])
    rects = jnp.concatenate([centres, halves], axis=-1).astype(jnp.float32)
    return rects, jnp.arange(slots) < count


def reset_layout(key: jax.Array, params: EnvParams, needed: jax.Array | bool = True) -> EnvState:
    """A fresh episode's state on a new random layout ("World", "Agent and motion").

    `needed` False lets the free-point sampler skip its fallback loop for a state that will be
    discarded (a vmapped `Cleaner.step_auto_reset`'s environments that did not end, a reset
    slot of `Cleaner.step_batch_auto_reset` with no environment pending);
    the layout is drawn all the same, so the result for `needed` True does not depend on it.
    """
    unit, key_points = _draw(key, 2 + 4 * (MAX_OBSTACLES + MAX_CHARGERS))
    split = 1 + 4 * MAX_OBSTACLES
    obstacles, obstacle_mask = _rectangles(
        unit[:split],
        (params.min_obstacles, params.max_obstacles),
        params.obstacle_centre_max,
        (params.obstacle_half_min, params.obstacle_half_max),
    )
    chargers, charger_mask = _rectangles(
        unit[split:],
        (params.min_chargers, params.max_chargers),
        params.obstacle_centre_max,
        (params.charger_half_min, params.charger_half_max),
    )
    solids = jnp.concatenate([border_walls(), obstacles])
    solid_mask = jnp.concatenate([jnp.ones(NUM_WALLS, bool), obstacle_mask])
    # Point 0 is the agent's start, points 1..20 the dirt.
    todo = jnp.broadcast_to(jnp.asarray(needed, bool), (NUM_DIRT + 1,))
    points = sample_free_points(
        key_points,
        solids,
        solid_mask,
        jnp.zeros((NUM_DIRT + 1, 2), jnp.float32),
        todo,
        jnp.asarray(params.free_point_half, jnp.float32),
        RESET_CANDIDATES,
    )
    return EnvState(
        solids=solids,
        solid_mask=solid_mask,
        chargers=chargers,
        charger_mask=charger_mask,
        dirt=points[1:],
        agent_pos=points[0],
        agent_angle=jnp.float32(0.0),
        energy=_start_energy(key, params),
        time=jnp.int32(0),
    )


def _start_energy(key: jax.Array, params: EnvParams) -> jax.Array:
    """energy_start, less energy_start_spread times u ~ U[0, 1) (exploring starts). Its key is
    folded off the layout's, so the layout does not depend on the spread; without a spread
    (a static field) the program holds no draw at all."""
    start = jnp.asarray(params.energy_start, jnp.float32)
    if not params.energy_start_spread:
        return start
    u = jax.random.uniform(jax.random.fold_in(key, 1))
    return start - jnp.float32(params.energy_start_spread) * u


def reset_state(key: jax.Array, params: EnvParams) -> EnvState:
    """A fresh episode's state on a new random layout (drawn at every reset, "World")."""
    return reset_layout(key, params, True)


def _rect_rows(rows, name: str, max_rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Validate (cx, cy, hx, hy) rows and pad them to `max_rows` -> ([max_rows, 4], [max_rows])."""
    array = _finite_array(rows, name)
    if array.size == 0:
        array = array.reshape(0, 4)
    if array.ndim != 2 or array.shape[1] != 4:
        raise ValueError(
            f"{name}: expected (cx, cy, hx, hy) rows of shape [n, 4], got {array.shape}"
        )
    if array.shape[0] > max_rows:
        raise ValueError(f"{name}: at most {max_rows} rows, got {array.shape[0]}")
    if np.any(array[:, 2:] < 0):
        raise ValueError(f"{name}: half-extents must be non-negative, got {array[:, 2:].tolist()}")
    padded = np.zeros((max_rows, 4), np.float32)
    padded[: array.shape[0]] = array
    return padded, np.arange(max_rows) < array.shape[0]


def _finite_array(value, name: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name}: expected numbers, got {value!r}") from error
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name}: every number must be finite, got {array.tolist()}")
    return array


def make_state(
    obstacles,
    chargers,
    dirt,
    agent_pos,
    agent_angle: float = 0.0,
    energy: float = 1.0,
    time: int = 0,
) -> EnvState:
    """An EnvState from explicit numbers, for tests and scripted scenarios.

    obstacles [n <= MAX_OBSTACLES, 4] and chargers [m <= MAX_CHARGERS, 4] as (cx, cy, hx, hy)
    rows (the border walls are always added), dirt [NUM_DIRT, 2], agent_pos [2], agent_angle in
    radians (wrapped to (-pi, pi]), energy in [0, 1], time the steps already taken. Malformed
    input raises ValueError naming the argument.
    """
    obstacle_rows, obstacle_mask = _rect_rows(obstacles, "obstacles", MAX_OBSTACLES)
    charger_rows, charger_mask = _rect_rows(chargers, "chargers", MAX_CHARGERS)
    dirt_array = _finite_array(dirt, "dirt")
    if dirt_array.shape != (NUM_DIRT, 2):
        raise ValueError(
            f"dirt: expected {NUM_DIRT} (x, y) rows, shape [{NUM_DIRT}, 2], got {dirt_array.shape}"
        )
    pos = _finite_array(agent_pos, "agent_pos")
    if pos.shape != (2,):
        raise ValueError(f"agent_pos: expected shape [2], got {pos.shape}")
    angle = _finite_array(agent_angle, "agent_angle")
    if angle.shape != ():
        raise ValueError(f"agent_angle: expected a scalar, got shape {angle.shape}")
    energy_value = _finite_array(energy, "energy")
    if energy_value.shape != () or not 0.0 <= float(energy_value) <= 1.0:
        raise ValueError(f"energy: expected a scalar in [0, 1], got {energy!r}")
    if int(time) != time or time < 0:
        raise ValueError(f"time: expected a non-negative integer, got {time!r}")
    wrapped = float(angle) - 2 * math.pi * math.ceil((float(angle) - math.pi) / (2 * math.pi))
    return EnvState(
        solids=jnp.concatenate([border_walls(), jnp.asarray(obstacle_rows)]),
        solid_mask=jnp.asarray(np.concatenate([np.ones(NUM_WALLS, bool), obstacle_mask])),
        chargers=jnp.asarray(charger_rows),
        charger_mask=jnp.asarray(charger_mask),
        dirt=jnp.asarray(dirt_array, jnp.float32),
        agent_pos=jnp.asarray(pos, jnp.float32),
        agent_angle=jnp.float32(wrapped),
        energy=jnp.float32(energy_value),
        time=jnp.int32(time),
    )
