"""Dynamics of Cleaner (../specs/cleaner.md): motion, collisions, energy, rewards, episode end."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from modqn.env.constants import (
    AGENT_RADIUS,
    CONTACT_SKIN,
    DIRT_RADIUS,
    REST_DISTANCE,
)
from modqn.env.layout import RESPAWN_CANDIDATES, sample_free_points
from modqn.env.types import EnvParams, EnvState

CONTACT_DISTANCE = AGENT_RADIUS + CONTACT_SKIN
"""Touching a wall, obstacle or charger: centre-to-rectangle distance at most this ("Agent")."""
PICKUP_DISTANCE = AGENT_RADIUS + DIRT_RADIUS
"""A dirt item is collected when its centre is closer than this to the agent's ("Rewards")."""
ENERGY_TOLERANCE = 1e-4
"""Float32 slack on energy thresholds: 1000 float32 subtractions of 0.001 leave 1e-5 of error,
so without it E would still read 0.1000093 at step 900; a tenth of a step keeps the spec's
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


def rect_distance(point: jax.Array, rects: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance from a point to each rectangle and the outward normal there.

    point [2], rects [R, 4] as (cx, cy, hx, hy) -> (distance [R], normal [R, 2]). Outside, the
    normal points from the closest point of the rectangle to `point`; inside (distance < 0) it
    is the axis of the nearest face, so a centre inside a solid leaves by the shortest way.
    """
    offset = point[None, :] - rects[:, :2]
    side = jnp.where(offset >= 0, 1.0, -1.0)
    excess = jnp.abs(offset) - rects[:, 2:]  # per axis: > 0 outside that slab
    outside = jnp.maximum(excess, 0.0)
    outside_norm = jnp.sqrt(jnp.sum(outside**2, axis=-1))
    deepest = jnp.max(excess, axis=-1)
    is_outside = deepest > 0
    distance = jnp.where(is_outside, outside_norm, deepest)
    face_axis = jnp.where(
        excess[:, :1] >= excess[:, 1:], jnp.array([1.0, 0.0]), jnp.array([0.0, 1.0])
    )
    normal = jnp.where(
        is_outside[:, None], outside / jnp.maximum(outside_norm, 1e-12)[:, None], face_axis
    )
    return distance, side * normal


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
    """
    distance, normal = rect_distance(pos, solids)
    removed = [jnp.float32(0.0)] * solids.shape[0]
    for _ in range(CLIP_PASSES):
        for i in range(solids.shape[0]):
            d_n = jnp.dot(displacement, normal[i])
            allowed = REST_DISTANCE - distance[i]
            after, _ = rect_distance(pos + displacement, solids[i : i + 1])
            violated = solid_mask[i] & (after[0] < REST_DISTANCE) & (d_n < allowed)
            cut = jnp.where(violated, allowed - d_n, 0.0)
            displacement = displacement + cut * normal[i]
            removed[i] = removed[i] + cut
    # Friction only when exactly one solid was in the way: a slide along one face.
    removed = jnp.stack(removed)
    contact = removed > 0
    single = jnp.sum(contact) == 1
    face = jnp.sum(jnp.where(contact[:, None], normal, 0.0), axis=0)
    d_n = jnp.dot(displacement, face)
    tangent = displacement - d_n * face
    speed_t = jnp.sqrt(jnp.sum(tangent**2))
    braking = friction * jnp.sum(removed)
    kept = jnp.maximum(speed_t - braking, 0.0) / jnp.maximum(speed_t, 1e-12)
    displacement = jnp.where(single, d_n * face + kept * tangent, displacement)

    new_pos = pos + displacement
    for _ in range(PROJECTION_PASSES):
        for i in range(solids.shape[0]):
            gap, out = rect_distance(new_pos, solids[i : i + 1])
            push = jnp.where(solid_mask[i], jnp.maximum(AGENT_RADIUS - gap[0], 0.0), 0.0)
            new_pos = new_pos + push * out[0]
    return new_pos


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
    energy = jnp.minimum(state.energy + charged, params.energy_start) - params.energy_step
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
