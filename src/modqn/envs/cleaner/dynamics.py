"""Dynamics of Cleaner (docs/cleaner.md): motion, collisions, energy, rewards, episode end."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from modqn.envs.cleaner.constants import (
    AGENT_RADIUS,
    CONTACT_SKIN,
    DIRT_RADIUS,
    REST_DISTANCE,
)
from modqn.envs.cleaner.layout import RESPAWN_CANDIDATES, sample_free_points
from modqn.envs.cleaner.types import EnvParams, EnvState
from modqn.tree import skip_unless

CONTACT_DISTANCE = AGENT_RADIUS + CONTACT_SKIN
"""Touching a wall, obstacle or charger: centre-to-rectangle distance at most this ("Agent")."""
PICKUP_DISTANCE = AGENT_RADIUS + DIRT_RADIUS
"""A dirt item is collected when its centre is closer than this to the agent's ("Rewards")."""
ENERGY_TOLERANCE = 1e-4
"""Float32 slack on energy thresholds: 1000 float32 subtractions of 0.001 leave 1e-5 of error,
so without it E would still read 0.1000093 at step 900; a tenth of a step keeps docs/cleaner.md's
counts exact (rg = -1 from step 900 on, termination at step 1000)."""
CLIP_PASSES = 2
"""Gauss-Seidel passes over the solids that clip the displacement."""
PROJECTION_PASSES = 3
"""Gauss-Seidel passes of the final positional projection out of any overlap."""


@struct.dataclass
class StepFacts:
    """What one transition produced, besides the next state."""

    reward: jax.Array  # [3] float32: (ca, fc, rg)
    terminated: jax.Array  # [] bool
    truncated: jax.Array  # [] bool
    collected: jax.Array  # [NUM_DIRT] bool, dirt items collected (and respawned) this step


def _signed_distance(x, y, rect):
    """`rect_distance` in components: point (x, y), rectangle columns (cx, cy, hx, hy), all
    broadcasting elementwise -> (distance, normal_x, normal_y).

    Written without reductions over the two axes: on one environment each reduction would be
    a kernel of its own, and the unrolled collision passes would run hundreds of them.
    """
    cx, cy, hx, hy = rect
    offset_x, offset_y = x - cx, y - cy
    excess_x = jnp.abs(offset_x) - hx  # > 0 outside the slab |x - cx| <= hx
    excess_y = jnp.abs(offset_y) - hy
    outside_x, outside_y = jnp.maximum(excess_x, 0.0), jnp.maximum(excess_y, 0.0)
    outside_norm = jnp.sqrt(outside_x * outside_x + outside_y * outside_y)
    deepest = jnp.maximum(excess_x, excess_y)
    is_outside = deepest > 0
    distance = jnp.where(is_outside, outside_norm, deepest)
    x_face = excess_x >= excess_y
    safe_norm = jnp.maximum(outside_norm, 1e-12)
    normal_x = jnp.where(is_outside, outside_x / safe_norm, jnp.where(x_face, 1.0, 0.0))
    normal_y = jnp.where(is_outside, outside_y / safe_norm, jnp.where(x_face, 0.0, 1.0))
    side_x = jnp.where(offset_x >= 0, 1.0, -1.0)
    side_y = jnp.where(offset_y >= 0, 1.0, -1.0)
    return distance, side_x * normal_x, side_y * normal_y


def rect_distance(point: jax.Array, rects: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance from a point to each rectangle and the outward normal there.

    point [2], rects [R, 4] as (cx, cy, hx, hy) -> (distance [R], normal [R, 2]). Outside, the
    normal points from the closest point of the rectangle to `point`; inside (distance < 0) it
    is the axis of the nearest face, so a centre inside a solid leaves by the shortest way.
    """
    distance, normal_x, normal_y = _signed_distance(point[0], point[1], rects.T)
    return distance, jnp.stack([normal_x, normal_y], axis=-1)


def _clip_and_slide(displacement, pose, solids, solid_mask, friction):
    """`move`'s clip passes (Gauss-Seidel over the solids) and its friction on one face.

    displacement (dx, dy); pose (x, y, distance [R], normal_x [R], normal_y [R]) at the start.
    """
    x, y, distance, normal_x, normal_y = pose
    num_solids = solids.shape[0]

    def clip(k, carry):  # pass k // num_solids, solid k % num_solids
        dx, dy, removed = carry
        i = k % num_solids
        d_n = dx * normal_x[i] + dy * normal_y[i]
        allowed = REST_DISTANCE - distance[i]
        after, _, _ = _signed_distance(x + dx, y + dy, tuple(solids[i]))
        violated = solid_mask[i] & (after < REST_DISTANCE) & (d_n < allowed)
        cut = jnp.where(violated, allowed - d_n, 0.0)
        return dx + cut * normal_x[i], dy + cut * normal_y[i], removed.at[i].add(cut)

    zeros = jnp.zeros(num_solids, jnp.float32)
    dx, dy = displacement
    dx, dy, removed = jax.lax.fori_loop(0, CLIP_PASSES * num_solids, clip, (dx, dy, zeros))
    # Friction only when exactly one solid was in the way: a slide along one face, whose
    # normal and removed motion are then the only non-zero terms of these sums.
    contact = removed > 0
    single = jnp.sum(contact) == 1
    face_x = jnp.sum(jnp.where(contact, normal_x, 0.0))
    face_y = jnp.sum(jnp.where(contact, normal_y, 0.0))
    d_n = dx * face_x + dy * face_y
    tangent_x, tangent_y = dx - d_n * face_x, dy - d_n * face_y
    speed_t = jnp.sqrt(tangent_x * tangent_x + tangent_y * tangent_y)
    braking = friction * jnp.sum(removed)
    kept = jnp.maximum(speed_t - braking, 0.0) / jnp.maximum(speed_t, 1e-12)
    dx = jnp.where(single, d_n * face_x + kept * tangent_x, dx)
    dy = jnp.where(single, d_n * face_y + kept * tangent_y, dy)
    return dx, dy


def _project(point, solids, solid_mask):
    """`move`'s final positional projection: (x, y) pushed to AGENT_RADIUS from each solid."""
    num_solids = solids.shape[0]

    def push_out(k, point):  # pass k // num_solids, solid k % num_solids
        x, y = point
        i = k % num_solids
        gap, out_x, out_y = _signed_distance(x, y, tuple(solids[i]))
        push = jnp.where(solid_mask[i], jnp.maximum(AGENT_RADIUS - gap, 0.0), 0.0)
        return x + push * out_x, y + push * out_y

    return jax.lax.fori_loop(0, PROJECTION_PASSES * num_solids, push_out, point)


def move(
    pos: jax.Array,
    displacement: jax.Array,
    solids: jax.Array,
    solid_mask: jax.Array,
    friction: jax.Array,
) -> jax.Array:
    """The agent's position after trying to move by `displacement` among the solids.

    "Agent and motion": against each present solid whose gap (centre-to-rectangle distance
    minus REST_DISTANCE) the move would violate, the displacement's component along the
    normal (from the closest point at the start pose) is clipped so the centre stops exactly
    REST_DISTANCE from the face; Gauss-Seidel over the solids, CLIP_PASSES passes. Against a
    single solid the agent then slides with Coulomb friction: the tangential component v_t
    becomes max(0, v_t - friction * removed), `removed` the normal motion taken away. Against
    two or more (a corner) the clips alone stop it, at REST_DISTANCE from both faces; braking
    one face's approach by the other's friction would leave it short of the corner. A start
    closer than REST_DISTANCE (a free point tests the point only, so a start may lie within a
    disc's reach of an obstacle) is pushed out by the clip, and a final positional projection
    (PROJECTION_PASSES passes) moves the centre to at least AGENT_RADIUS from every solid, so
    the disc never overlaps one. Steps of 0.1 against solids at least 2 units thick cannot
    tunnel. pos, displacement [2] -> [2].

    Vectors are carried as (x, y) components (no reductions over the two axes), the passes
    are loops (`fori_loop`) rather than unrolled, and both stages are skipped where they
    would change nothing: on one environment a step then runs a few dozen kernels instead of
    hundreds, and compiles in a fraction of the time.
    """
    x, y = pos[0], pos[1]
    dx, dy = displacement[0], displacement[1]
    columns = solids.T
    distance, normal_x, normal_y = _signed_distance(x, y, columns)  # at the start pose, [R]
    # On open floor no solid clips the move: the first pass would cut nothing, so neither
    # would the second. Skipping the passes there is exact.
    after, _, _ = _signed_distance(x + dx, y + dy, columns)
    d_n = dx * normal_x + dy * normal_y
    blocked = jnp.any(solid_mask & (after < REST_DISTANCE) & (d_n < REST_DISTANCE - distance))

    pose = (x, y, distance, normal_x, normal_y)
    dx, dy = skip_unless(blocked, _clip_and_slide, (dx, dy), pose, solids, solid_mask, friction)
    x, y = x + dx, y + dy
    # The projection moves nothing unless the disc overlaps a solid (rare): skipped then.
    gap, _, _ = _signed_distance(x, y, columns)
    overlapping = jnp.any(solid_mask & (gap < AGENT_RADIUS))
    x, y = skip_unless(overlapping, _project, (x, y), solids, solid_mask)
    return jnp.stack([x, y])


def wrap_angle(angle: jax.Array) -> jax.Array:
    """Wrap an angle to (-pi, pi]."""
    return angle - 2 * jnp.pi * jnp.ceil((angle - jnp.pi) / (2 * jnp.pi))


def touching(point: jax.Array, rects: jax.Array, mask: jax.Array) -> jax.Array:
    """Whether a disc centred at `point` touches any present rectangle ("Contact")."""
    distance, _ = rect_distance(point, rects)
    return jnp.any(mask & (distance <= CONTACT_DISTANCE))


def transition(
    key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
) -> tuple[EnvState, StepFacts]:
    """One step of Cleaner: turn, move, then contacts, energy, rewards and episode end.

    Action 0 turns by -params.turn (clockwise), 1 keeps the heading, 2 turns by +params.turn;
    then the agent moves params.speed along the new heading (`move`). Contacts are evaluated
    at the pose AFTER the move, where the reward belongs (the reference detected them at the
    pose before the move, so its rewards lagged one step behind the motion). Rewards
    ("Rewards"): ca = -1 while touching a wall or obstacle; fc = the number of dirt items
    collected, each respawned at a fresh free point drawn from `key`; rg = -1 when E <= 0.1,
    else the energy charged this step. Energy ("Energy"): on a charger E gains (1 - E) * 0.1
    (capped at 1), then loses 0.001; terminated when it reaches 0 (E is then set to 0),
    truncated when time >= max_steps.
    """
    turn = (jnp.asarray(action, jnp.int32) - 1).astype(jnp.float32) * params.turn
    angle = wrap_angle(state.agent_angle + turn)
    heading = jnp.stack([jnp.cos(angle), jnp.sin(angle)])
    pos = move(
        state.agent_pos, params.speed * heading, state.solids, state.solid_mask, params.friction
    )

    on_charger = touching(pos, state.chargers, state.charger_mask)
    charged = jnp.where(on_charger, (1.0 - state.energy) * params.charge_rate, 0.0)
    energy = jnp.minimum(state.energy + charged, 1.0) - params.energy_step  # E never exceeds 1
    terminated = energy <= ENERGY_TOLERANCE
    energy = jnp.where(terminated, 0.0, energy)
    low = energy <= params.low_energy + ENERGY_TOLERANCE

    collected = jnp.sum((state.dirt - pos) ** 2, axis=-1) < PICKUP_DISTANCE**2
    dirt = sample_free_points(
        key,
        state.solids,
        state.solid_mask,
        state.dirt,
        collected,
        jnp.asarray(params.free_point_half, jnp.float32),
        RESPAWN_CANDIDATES,
    )
    reward = jnp.stack(
        [
            jnp.where(touching(pos, state.solids, state.solid_mask), -1.0, 0.0),
            jnp.sum(collected).astype(jnp.float32),
            jnp.where(low, -1.0, charged),
        ]
    ).astype(jnp.float32)
    time = state.time + 1
    next_state = state.replace(
        dirt=jnp.where(collected[:, None], dirt, state.dirt),
        agent_pos=pos,
        agent_angle=angle,
        energy=energy.astype(jnp.float32),
        time=time,
    )
    facts = StepFacts(
        reward=reward,
        terminated=terminated,
        truncated=time >= params.max_steps,
        collected=collected,
    )
    return next_state, facts
