"""The agent's egocentric camera (../specs/cleaner.md, "Observation"), rasterised by rows."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from modqn.env.constants import (
    AGENT_RADIUS,
    DIRT_RING_RADII,
    GRAY_CHARGER,
    GRAY_FLOOR,
    GRAY_MARKER,
    GRAY_SOLID,
    MARKER_AHEAD,
    MARKER_RADIUS,
    OBS_SIZE,
    PIXELS_PER_UNIT,
)
from modqn.env.types import EnvState

WORD_BITS = 25
"""Columns per bitmask word: a row of 50 columns is two uint32 words (no uint64 without x64)."""
NUM_WORDS = OBS_SIZE // WORD_BITS
CENTRE_COLUMN = OBS_SIZE / 2 - 0.5  # column coordinate of the agent's centre (24.5)
_ROW_AHEAD = (OBS_SIZE - 0.5 - jnp.arange(OBS_SIZE, dtype=jnp.float32)) / PIXELS_PER_UNIT
"""v of each row: how far ahead of the agent's centre its pixel centres lie, [H]."""
_AXIS_EPS = 1e-20  # |direction component| below this counts as axis-aligned


def agent_gray(energy: jax.Array) -> jax.Array:
    """Gray level of the agent's body, RGB (1, 1 - E, 1 - E) in 0.299 R + 0.587 G + 0.114 B."""
    level = 0.299 * 255 + (0.587 + 0.114) * 255 * (1.0 - energy)
    return jnp.round(level).astype(jnp.uint8)


def _span_bits(lo: jax.Array, hi: jax.Array) -> jax.Array:
    """Bitmask words of the columns lo..hi (int32, both included; empty when lo > hi).

    [...] -> [..., NUM_WORDS] int32, bit b of word w standing for column w * WORD_BITS + b.
    """
    offsets = jnp.arange(NUM_WORDS, dtype=jnp.int32) * WORD_BITS
    start = jnp.clip(lo[..., None] - offsets, 0, WORD_BITS)
    stop = jnp.clip(hi[..., None] + 1 - offsets, start, WORD_BITS)
    return jnp.left_shift(1, stop) - jnp.left_shift(1, start)


def _to_columns(u_lo: jax.Array, u_hi: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Column range [c_lo, c_hi] of pixel centres with u in [u_lo, u_hi] (in column units)."""
    lo = jnp.ceil(jnp.clip(u_lo + CENTRE_COLUMN, -1.0, OBS_SIZE))
    hi = jnp.floor(jnp.clip(u_hi + CENTRE_COLUMN, -1.0, OBS_SIZE))
    return lo.astype(jnp.int32), hi.astype(jnp.int32)


def _slab(edge_lo, edge_hi, origin, step):
    """Parameter interval (in columns) where origin + t * step lies in [edge_lo, edge_hi].

    edge_lo, edge_hi [R]; origin [H] (one per row); step a scalar (world units per column).
    An axis-aligned step (|step| ~ 0) gives all or nothing, without dividing by zero.
    """
    flat = jnp.abs(step) < _AXIS_EPS
    inv = 1.0 / jnp.where(flat, 1.0, step)
    t0 = (edge_lo[None, :] - origin[:, None]) * inv
    t1 = (edge_hi[None, :] - origin[:, None]) * inv
    inside = (edge_lo[None, :] <= origin[:, None]) & (origin[:, None] <= edge_hi[None, :])
    big = jnp.float32(1e9)
    lo = jnp.where(flat, jnp.where(inside, -big, big), jnp.minimum(t0, t1))
    hi = jnp.where(flat, jnp.where(inside, big, -big), jnp.maximum(t0, t1))
    return lo, hi


def _rect_bits(rects: jax.Array, mask: jax.Array, base: jax.Array, right: jax.Array) -> jax.Array:
    """Union over present rectangles of their pixels, per row: [R, 4], [R] -> [H, NUM_WORDS].

    Row r's pixel centres are base_r + t * right (t in columns from the centre column), so a
    rectangle covers the slab intersection of t on that row.
    """
    x_lo, x_hi = _slab(rects[:, 0] - rects[:, 2], rects[:, 0] + rects[:, 2], base[:, 0], right[0])
    y_lo, y_hi = _slab(rects[:, 1] - rects[:, 3], rects[:, 1] + rects[:, 3], base[:, 1], right[1])
    lo, hi = _to_columns(jnp.maximum(x_lo, y_lo), jnp.minimum(x_hi, y_hi))
    hi = jnp.where(mask[None, :], hi, -1)
    return jnp.bitwise_or.reduce(_span_bits(lo, hi), axis=1)


def _disc_columns(
    centres: jax.Array, radii: tuple[float, ...], pos: jax.Array, ahead: jax.Array, right: jax.Array
) -> list[tuple[jax.Array, jax.Array]]:
    """Per row, the column range each disc covers: centres [N, 2] -> per radius ([H, N], [H, N]).

    With pos - centre = beta * right + gamma * ahead, row v's pixel centres at u to the right
    lie inside a disc of radius rho iff (beta + u)^2 + (gamma + v)^2 <= rho^2.
    """
    offset = pos[None, :] - centres
    beta = offset @ right
    gamma = offset @ ahead
    g2 = (gamma[None, :] + _ROW_AHEAD[:, None]) ** 2
    middle = -beta[None, :] * PIXELS_PER_UNIT
    spans = []
    for rho in radii:
        h2 = rho**2 - g2
        half = jnp.where(h2 >= 0, jnp.sqrt(jnp.maximum(h2, 0.0)) * PIXELS_PER_UNIT, -1.0)
        spans.append(_to_columns(middle - half, middle + half))
    return spans


def render_observation(state: EnvState) -> jax.Array:
    """The agent's 50 x 50 x 1 uint8 view of `state` ("Observation: what the agent sees").

    Pixel (r, c) shows pos + u * (sin t, -cos t) + v * (cos t, sin t), u = (c + 0.5 - 25) / 10,
    v = (49.5 - r) / 10, coloured by the topmost shape containing it, drawn in order: chargers
    (128), dirt (black r 0.3, white r 0.2, black r 0.12; later items on top), walls and
    obstacles (0), the agent's body (`agent_gray`), the marker (150); else the floor (255).
    Every shape in view is drawn. Each row's pixel centres lie on one world-space line, so
    each shape's column span on each row is found analytically, turned into two 25-bit
    words per row, and combined per layer with bit operations; only the final layers are
    expanded to pixels.
    """
    angle = state.agent_angle
    ahead = jnp.stack([jnp.cos(angle), jnp.sin(angle)])
    right = jnp.stack([jnp.sin(angle), -jnp.cos(angle)])
    pos = state.agent_pos
    # World point of each row's column-coordinate origin (the centre column): [H, 2].
    base = pos[None, :] + _ROW_AHEAD[:, None] * ahead[None, :]
    right_per_column = right / PIXELS_PER_UNIT

    chargers = _rect_bits(state.chargers, state.charger_mask, base, right_per_column)
    solids = _rect_bits(state.solids, state.solid_mask, base, right_per_column)

    rings = _disc_columns(state.dirt, DIRT_RING_RADII, pos, ahead, right)
    outer, middle, inner = (_span_bits(lo, hi) for lo, hi in rings)  # [H, N, W] each
    dirt = jnp.zeros((OBS_SIZE, NUM_WORDS), jnp.int32)
    dirt_white = jnp.zeros((OBS_SIZE, NUM_WORDS), jnp.int32)
    for i in range(state.dirt.shape[0]):
        dirt = dirt | outer[:, i]
        dirt_white = (dirt_white & ~outer[:, i]) | (middle[:, i] & ~inner[:, i])

    ((body_lo, body_hi),) = _disc_columns(pos[None, :], (AGENT_RADIUS,), pos, ahead, right)
    marker_centre = pos + MARKER_AHEAD * ahead
    ((mark_lo, mark_hi),) = _disc_columns(
        marker_centre[None, :], (MARKER_RADIUS,), pos, ahead, right
    )
    body = _span_bits(body_lo[:, 0], body_hi[:, 0])
    marker = _span_bits(mark_lo[:, 0], mark_hi[:, 0])

    # Exclusive layers, topmost first; dirt shows white where its white ring is on top.
    black = (solids | (dirt & ~dirt_white)) & ~body & ~marker
    gray = chargers & ~dirt & ~solids & ~body & ~marker
    agent = body & ~marker
    return _compose(
        (marker, agent, black, gray),
        (
            jnp.uint8(GRAY_MARKER),
            agent_gray(state.energy),
            jnp.uint8(GRAY_SOLID),
            jnp.uint8(GRAY_CHARGER),
        ),
    )


def _compose(layers: tuple[jax.Array, ...], levels: tuple[jax.Array, ...]) -> jax.Array:
    """Expand exclusive per-row layer words [H, W] into the image [H, W * 25, 1] uint8."""
    column = jnp.arange(OBS_SIZE, dtype=jnp.int32)
    bit = column % WORD_BITS
    image = jnp.full((OBS_SIZE, OBS_SIZE), GRAY_FLOOR, jnp.uint8)
    for words, level in zip(layers, levels, strict=True):
        per_pixel = jnp.repeat(words, WORD_BITS, axis=-1)
        image = jnp.where(((per_pixel >> bit) & 1) == 1, level, image)
    return image[:, :, None]
