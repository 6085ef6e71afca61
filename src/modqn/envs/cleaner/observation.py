"""The agent's egocentric camera (docs/cleaner.md, "Observation"): rectangles rasterised
by rows, dirt by patches, the agent's own body fixed in its view."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from modqn.envs.cleaner.constants import (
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
from modqn.envs.cleaner.types import EnvState

WORD_BITS = 25
"""Columns per bitmask word: a row of 50 columns is two uint32 words (no uint64 without x64)."""
NUM_WORDS = OBS_SIZE // WORD_BITS
CENTRE_COLUMN = OBS_SIZE / 2 - 0.5  # column coordinate of the agent's centre (24.5)
_ROW_AHEAD = (OBS_SIZE - 0.5 - np.arange(OBS_SIZE, dtype=np.float32)) * np.float32(
    1.0 / PIXELS_PER_UNIT
)
"""v of each row: how far ahead of the agent's centre its pixel centres lie, [H]. NumPy, so that
importing the module does not start JAX's backend; times the float32 reciprocal, as XLA
computes a division by a constant (the same values to the bit as `jnp`'s, in the tests)."""
_AXIS_EPS = 1e-20  # |direction component| below this counts as axis-aligned
DIRT_REACH = 7
"""Rows (and columns) of pixels one dirt item can cover: a disc of radius 3 pixels."""
DIRT_PATCH = 8  # each item's patch, one row and column wider: 64 codes vectorise better
_CANVAS_MARGIN = DIRT_REACH - 1  # before the view: a visible patch starts at row -6 or later
_CANVAS_SIZE = _CANVAS_MARGIN + OBS_SIZE + DIRT_PATCH - 1  # and ends at row 56 or earlier
GRAY_DIRT = GRAY_SOLID  # the dirt's black discs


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


def _rect_bits(
    rects: jax.Array, mask: jax.Array, pos: jax.Array, ahead: jax.Array, right: jax.Array
) -> jax.Array:
    """Union over present rectangles of their pixels, per row: [R, 4], [R] -> [H, NUM_WORDS].

    Row r's pixel centres are pos + v_r ahead + t right / 10, t in columns from the centre
    column. Along each axis the line crosses the rectangle's slab edges at
    t = (edge - pos - v_r ahead) * 10 / right, linear in v_r; the rectangle covers the t
    between the later entry and the earlier exit. An axis-aligned line (right ~ 0 on that
    axis) gets a tiny step, which moves its crossings off to +-infinity on the right sides.
    """
    step = right / PIXELS_PER_UNIT  # world units per column, [2]
    step = jnp.where(jnp.abs(step) < _AXIS_EPS, _AXIS_EPS, step)
    inv = 1.0 / step
    low, high = rects[:, :2] - rects[:, 2:], rects[:, :2] + rects[:, 2:]  # [R, 2]
    forward = inv > 0  # entering through the low edge
    # Crossings at row v: (edge - pos) * inv - v * ahead * inv, shifted to column numbers.
    enter = (jnp.where(forward, low, high) - pos) * inv + CENTRE_COLUMN
    leave = (jnp.where(forward, high, low) - pos) * inv + CENTRE_COLUMN
    leave = jnp.where(mask[:, None], leave, -jnp.inf)  # absent slots cover nothing
    slope = -ahead * inv  # [2]
    v = _ROW_AHEAD

    def draw(words, crossings):
        enter, leave = crossings  # [2] each
        first = jnp.maximum(enter[0] + v * slope[0], enter[1] + v * slope[1])  # [H]
        last = jnp.minimum(leave[0] + v * slope[0], leave[1] + v * slope[1])
        lo = jnp.ceil(jnp.clip(first, 0.0, OBS_SIZE)).astype(jnp.int32)
        hi = jnp.floor(jnp.clip(last, -1.0, OBS_SIZE - 1)).astype(jnp.int32)
        return words | _span_bits(lo, hi), None

    # A loop over the rectangles keeps the row words materialised: fused into the per-pixel
    # expansion, XLA's CPU backend would recompute them for every pixel.
    words = jnp.zeros((OBS_SIZE, NUM_WORDS), jnp.int32)
    return lax.scan(draw, words, (enter, leave))[0]


def _dirt_codes(dirt: jax.Array, pos: jax.Array, ahead: jax.Array, right: jax.Array) -> jax.Array:
    """Per pixel, the topmost dirt item there and whether its white ring shows: [H, W] uint8.

    Pixels inside item i's outer disc get the code 2 (i + 1) + (1 if in its white ring), all
    others 0, so the maximum over items is the topmost one (later items on top). Each item
    writes only the 7 x 7 pixels its disc can cover (radius 3 pixels; in an 8 x 8 patch), by one
    scatter-max into a canvas with a margin; an item whose patch misses the view writes
    nothing. Squared pixel distances are compared to the squared radii in pixels.
    """
    offset = dirt - pos[None, :]
    centre_col = offset @ right * PIXELS_PER_UNIT + CENTRE_COLUMN  # [N]
    centre_row = (OBS_SIZE - 0.5) - offset @ ahead * PIXELS_PER_UNIT
    reach = DIRT_RING_RADII[0] * PIXELS_PER_UNIT
    first_row = jnp.floor(centre_row - reach)
    first_col = jnp.floor(centre_col - reach)
    steps = jnp.arange(DIRT_PATCH, dtype=jnp.float32)
    dr2 = (first_row[:, None] + steps - centre_row[:, None]) ** 2  # [N, P]
    dc2 = (first_col[:, None] + steps - centre_col[:, None]) ** 2
    n = dirt.shape[0]
    d2 = (dr2[:, :, None] + dc2[:, None, :]).reshape(n, DIRT_PATCH**2)  # flat: one vector loop
    outer, middle, inner = ((rho * PIXELS_PER_UNIT) ** 2 for rho in DIRT_RING_RADII)
    number = jnp.arange(1, n + 1, dtype=jnp.int32)[:, None]
    white = (d2 <= middle) & (d2 > inner)
    code = jnp.where(d2 <= outer, 2 * number + white, 0).astype(jnp.uint8)
    code = code.reshape(n, DIRT_PATCH, DIRT_PATCH)

    visible = (
        (first_row > -DIRT_REACH)
        & (first_row < OBS_SIZE)
        & (first_col > -DIRT_REACH)
        & (first_col < OBS_SIZE)
    )
    corner = jnp.stack([first_row, first_col], axis=-1).astype(jnp.int32) + _CANVAS_MARGIN
    corner = jnp.where(visible[:, None], corner, _CANVAS_SIZE)  # out of bounds: dropped
    numbers = lax.ScatterDimensionNumbers(
        update_window_dims=(1, 2), inserted_window_dims=(), scatter_dims_to_operand_dims=(0, 1)
    )
    canvas = jnp.zeros((_CANVAS_SIZE, _CANVAS_SIZE), jnp.uint8)
    canvas = lax.scatter_max(canvas, corner, code, numbers, mode="drop")
    view = slice(_CANVAS_MARGIN, _CANVAS_MARGIN + OBS_SIZE)
    return canvas[view, view]


def _fixed_disc(ahead: float, radius: float) -> np.ndarray:
    """Pixels of a disc at a fixed place in the view, `ahead` units in front of the agent's
    centre: the agent's body and its marker never move in its own view. [H, W] bool."""
    u = (np.arange(OBS_SIZE) - CENTRE_COLUMN) / PIXELS_PER_UNIT
    v = np.asarray(_ROW_AHEAD) - ahead
    return u[None, :] ** 2 + v[:, None] ** 2 <= radius**2


_MARKER_PIXELS = _fixed_disc(MARKER_AHEAD, MARKER_RADIUS)
_BODY_PIXELS = _fixed_disc(0.0, AGENT_RADIUS) & ~_MARKER_PIXELS


def _word_pixels(words: jax.Array) -> jax.Array:
    """Row bitmask words [H, NUM_WORDS] -> [H, W] int32 bits (0 or 1).

    Each column picks its word with a select rather than `jnp.repeat`: on XLA's CPU backend
    that, and staying in int32, lets the whole per-pixel composition vectorise.
    """
    column = jnp.arange(OBS_SIZE, dtype=jnp.int32)
    word = words[:, 0:1]
    for w in range(1, NUM_WORDS):
        word = jnp.where(column // WORD_BITS == w, words[:, w : w + 1], word)
    return (word >> (column % WORD_BITS)) & 1


def render_observation(state: EnvState) -> jax.Array:
    """The agent's 50 x 50 x 1 uint8 view of `state` ("Observation: what the agent sees").

    Pixel (r, c) shows pos + u * (sin t, -cos t) + v * (cos t, sin t), u = (c + 0.5 - 25) / 10,
    v = (49.5 - r) / 10, coloured by the topmost shape containing it, drawn in order: chargers
    (128), dirt (black r 0.3, white r 0.2, black r 0.12; later items on top), walls and
    obstacles (0), the agent's body (`agent_gray`), the marker (150); else the floor (255).
    Every shape in view is drawn. Rectangles: each row's pixel centres lie on one world-space
    line, so each rectangle's column span on each row is found analytically and kept as two
    25-bit words per row. Dirt: each item's code is written into the 7 x 7 pixels around it
    (`_dirt_codes`). The agent's body and marker are fixed pixels of its own view.
    """
    angle = state.agent_angle
    ahead = jnp.stack([jnp.cos(angle), jnp.sin(angle)])
    right = jnp.stack([jnp.sin(angle), -jnp.cos(angle)])
    pos = state.agent_pos
    chargers = _word_pixels(_rect_bits(state.chargers, state.charger_mask, pos, ahead, right))
    solids = _word_pixels(_rect_bits(state.solids, state.solid_mask, pos, ahead, right))
    dirt = _dirt_codes(state.dirt, pos, ahead, right).astype(jnp.int32)

    # Drawing order, later on top; gray levels in int32 until the end (see `_word_pixels`).
    image = jnp.where(chargers == 1, GRAY_CHARGER, GRAY_FLOOR)
    image = jnp.where(dirt > 0, jnp.where((dirt & 1) == 1, GRAY_FLOOR, GRAY_DIRT), image)
    image = jnp.where(solids == 1, GRAY_SOLID, image)
    image = jnp.where(_BODY_PIXELS, agent_gray(state.energy).astype(jnp.int32), image)
    image = jnp.where(_MARKER_PIXELS, GRAY_MARKER, image).astype(jnp.uint8)
    return image[:, :, None]
