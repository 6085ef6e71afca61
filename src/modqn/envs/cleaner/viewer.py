"""Host-side full-map RGB view of a Cleaner state, for people (videos, the live window)."""

from __future__ import annotations

from typing import Any

import numpy as np

from modqn.envs.cleaner.constants import (
    AGENT_RADIUS,
    DIRT_RING_RADII,
    MARKER_AHEAD,
    MARKER_RADIUS,
    NUM_OBJECTIVES,
    OBS_SIZE,
)

VIEW_HALF = 10.0
"""The map shows x, y in [-VIEW_HALF, VIEW_HALF] (15 px per unit at 300 x 300, as the reference)."""

FLOOR_RGB = (255, 255, 255)
SOLID_RGB = (0, 0, 0)
CHARGER_RGB = (128, 128, 128)  # RGB (0.5, 0.5, 0.5)
MARKER_RGB = (0, 255, 0)
BAR_RGB = ((255, 0, 0), (0, 160, 0), (0, 0, 255))  # collision avoidance, cleaning, recharging
BAR_TRACK_RGB = (215, 215, 215)
TICK_RGB = (0, 0, 0)


def _np(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


class _Canvas:
    """An RGB image of [-VIEW_HALF, VIEW_HALF]^2, y up; each pixel shows its centre point."""

    def __init__(self, size: int):
        self.size = size
        self.img = np.empty((size, size, 3), np.uint8)
        self.img[:] = FLOOR_RGB
        centres = (np.arange(size) + 0.5) * (2 * VIEW_HALF / size)
        self.xs = centres - VIEW_HALF  # column centres, left to right
        self.ys = VIEW_HALF - centres  # row centres, top to bottom

    def rect(self, cx: float, cy: float, hx: float, hy: float, rgb) -> None:
        cols = (self.xs >= cx - hx) & (self.xs <= cx + hx)
        rows = (self.ys >= cy - hy) & (self.ys <= cy + hy)
        self.img[np.ix_(rows, cols)] = rgb

    def disc(self, cx: float, cy: float, r: float, rgb) -> None:
        c0, c1 = np.searchsorted(self.xs, [cx - r, cx + r])
        # ys decreases along rows: search the reversed array and map back.
        n = self.size
        r1, r0 = n - np.searchsorted(self.ys[::-1], [cy - r, cy + r])
        if c0 >= c1 or r0 >= r1:
            return
        dx = self.xs[c0:c1][None, :] - cx
        dy = self.ys[r0:r1][:, None] - cy
        inside = dx * dx + dy * dy <= r * r
        self.img[r0:r1, c0:c1][inside] = rgb


def _bar_geometry(size: int) -> tuple[int, int, int, int]:
    margin = max(1, round(size * 0.01))
    height = max(2, round(size * 0.02))
    gap = max(1, round(size * 0.008))
    length = max(10, round(size * 0.3))
    return margin, height, gap, length


def _draw_bars(img: np.ndarray, decision_values, priorities) -> None:
    """Decision-value bars (length = scaled decision value in [0, 1]) and priority ticks."""
    size = img.shape[0]
    margin, height, gap, length = _bar_geometry(size)
    values = None if decision_values is None else _np(decision_values).reshape(-1)
    prios = None if priorities is None else _np(priorities).reshape(-1)
    for arr, name in ((values, "decision_values"), (prios, "priorities")):
        if arr is not None and arr.shape != (NUM_OBJECTIVES,):
            raise ValueError(f"{name} must have {NUM_OBJECTIVES} entries, got shape {arr.shape}")
    tick_w = max(1, size // 150)
    for i in range(NUM_OBJECTIVES):
        top = margin + i * (height + gap)
        img[top : top + height, margin : margin + length] = BAR_TRACK_RGB
        if values is not None:
            v = float(np.clip(np.nan_to_num(values[i], nan=0.0), 0.0, 1.0))
            img[top : top + height, margin : margin + round(v * length)] = BAR_RGB[i]
        if prios is not None:
            p = float(np.clip(np.nan_to_num(prios[i], nan=0.0), 0.0, 1.0))
            x = margin + min(round(p * length), length - tick_w)
            img[max(0, top - 1) : top + height + 1, x : x + tick_w] = TICK_RGB


def render_map(state, size: int = 300, decision_values=None, priorities=None) -> np.ndarray:
    """The whole arena from above as uint8 RGB [size, size, 3]; world +y is the image top.

    Drawing order (later on top) follows the agent's view: floor, chargers, dirt, walls and
    obstacles, the agent (RGB (1, 1 - E, 1 - E)), its heading marker. `decision_values` (3 scaled
    decision values in [0, 1]) adds bars in the top-left corner: red collision avoidance, green
    cleaning, blue recharging; `priorities` (3 values in [0, 1]) adds a black tick on each bar.
    `state` is one (unbatched) EnvState; its arrays may be JAX or numpy.
    """
    size = int(size)
    if size < 8:
        raise ValueError(f"size must be at least 8 pixels, got {size}")
    pos = _np(state.agent_pos)
    if pos.shape != (2,):
        raise ValueError(f"render_map draws one state; agent_pos has shape {pos.shape}, not (2,)")
    canvas = _Canvas(size)
    px = 2 * VIEW_HALF / size  # world units per pixel

    for rect, on in zip(_np(state.chargers), np.asarray(state.charger_mask), strict=True):
        if on:
            canvas.rect(*rect, CHARGER_RGB)
    ring_colours = (SOLID_RGB, FLOOR_RGB, SOLID_RGB)
    for x, y in _np(state.dirt):
        for r, rgb in zip(DIRT_RING_RADII, ring_colours, strict=True):
            canvas.disc(x, y, r, rgb)
    for rect, on in zip(_np(state.solids), np.asarray(state.solid_mask), strict=True):
        if on:
            canvas.rect(*rect, SOLID_RGB)

    energy = float(np.clip(_np(state.energy), 0.0, 1.0))
    fade = round(255 * (1.0 - energy))
    canvas.disc(pos[0], pos[1], AGENT_RADIUS, (255, fade, fade))
    angle = float(_np(state.agent_angle))
    heading = np.array([np.cos(angle), np.sin(angle)])
    mx, my = pos + MARKER_AHEAD * heading
    # At the reference's 15 px/unit the marker is barely 2.5 px wide: keep it visible.
    canvas.disc(mx, my, max(MARKER_RADIUS, 1.5 * px), MARKER_RGB)

    img = canvas.img
    if decision_values is not None or priorities is not None:
        _draw_bars(img, decision_values, priorities)
    return img


def upscale_observation(observation, size: int) -> np.ndarray:
    """The agent's gray [50, 50, 1] (or [50, 50]) view as uint8 RGB [size, size, 3], nearest."""
    obs = np.asarray(observation)
    if obs.ndim == 3:
        obs = obs[..., 0]
    if obs.shape != (OBS_SIZE, OBS_SIZE):
        raise ValueError(f"observation must be [{OBS_SIZE}, {OBS_SIZE}, 1], got {obs.shape}")
    idx = (np.arange(size) * OBS_SIZE) // size
    gray = obs.astype(np.uint8)[np.ix_(idx, idx)]
    return np.repeat(gray[..., None], 3, axis=-1)


def compose_frame(
    state, observation=None, decision_values=None, priorities=None, size: int = 300
) -> np.ndarray:
    """The map (left) beside the agent's view (right, upscaled): uint8 RGB [size, 2 * size, 3].

    With `observation=None` the view is rendered from `state` (this imports the JAX renderer).
    """
    if observation is None:
        from modqn.envs.cleaner import render_observation

        observation = render_observation(state)
    left = render_map(state, size, decision_values, priorities)
    right = upscale_observation(observation, size)
    return np.concatenate([left, right], axis=1)
