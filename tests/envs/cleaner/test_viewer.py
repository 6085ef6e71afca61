"""Tests of the host-side full-map viewer."""

import numpy as np
import pytest

from modqn.envs.cleaner.types import EnvState, border_walls
from modqn.envs.cleaner.viewer import VIEW_HALF, _bar_geometry, compose_frame, render_map


def make_view_state(
    agent_pos=(0.0, 0.0), angle=0.0, energy=1.0, obstacle=(3.0, 3.0, 1.0, 2.0), dirt=None
):
    """A state built from the contract types alone (the viewer needs no JAX core)."""
    solids = np.zeros((9, 4), np.float32)
    solids[:4] = np.asarray(border_walls())
    solids[4] = obstacle
    solid_mask = np.zeros(9, bool)
    solid_mask[:5] = True
    chargers = np.zeros((3, 4), np.float32)
    chargers[0] = (-4.0, -4.0, 2.0, 1.0)
    charger_mask = np.array([True, False, False])
    if dirt is None:
        dirt = np.tile(np.array([[6.0, -6.0]], np.float32), (20, 1))
    return EnvState(
        solids=solids,
        solid_mask=solid_mask,
        chargers=chargers,
        charger_mask=charger_mask,
        dirt=np.asarray(dirt, np.float32),
        agent_pos=np.asarray(agent_pos, np.float32),
        agent_angle=np.float32(angle),
        energy=np.float32(energy),
        time=np.int32(0),
    )


def pixel(img, x, y):
    """The pixel showing world point (x, y); y up."""
    size = img.shape[0]
    col = int((x + VIEW_HALF) / (2 * VIEW_HALF) * size)
    row = int((VIEW_HALF - y) / (2 * VIEW_HALF) * size)
    return tuple(int(v) for v in img[row, col])


@pytest.mark.parametrize("size", [64, 150, 300, 601])
def test_shape_and_dtype(size):
    img = render_map(make_view_state(), size=size)
    assert img.shape == (size, size, 3)
    assert img.dtype == np.uint8


def test_reference_scale_and_colours():
    img = render_map(make_view_state(agent_pos=(-2.0, 2.0), angle=np.pi))
    # Walls: the left wall spans x in [-8.5, -7.5]; the top wall y in [7.5, 8.5].
    assert pixel(img, -8.0, 0.0) == (0, 0, 0)
    assert pixel(img, 0.0, 8.0) == (0, 0, 0)
    assert pixel(img, 3.0, 4.5) == (0, 0, 0)  # the obstacle (3, 3) +- (1, 2)
    assert pixel(img, 3.0, -1.5) == (255, 255, 255)  # floor below it
    assert pixel(img, -9.5, 0.0) == (255, 255, 255)  # beyond the walls
    assert pixel(img, -4.0, -4.0) == (128, 128, 128)  # the charger
    # 15 px per unit at 300 x 300: the left wall's outer face x = -8.5 is column 22's centre.
    assert tuple(img[150, 21]) == (255, 255, 255) and tuple(img[150, 23]) == (0, 0, 0)


def test_y_up():
    # An obstacle near the top of the world is drawn in the top half of the image.
    img = render_map(make_view_state(obstacle=(0.0, 6.0, 1.0, 1.0)))
    assert pixel(img, 0.0, 6.0) == (0, 0, 0)
    assert tuple(img[300 - 1 - 60, 150]) == (255, 255, 255)  # its mirror image is floor


def test_agent_colour_tracks_energy():
    full = render_map(make_view_state(agent_pos=(-3.0, 2.0), energy=1.0))
    empty = render_map(make_view_state(agent_pos=(-3.0, 2.0), energy=0.0))
    half = render_map(make_view_state(agent_pos=(-3.0, 2.0), energy=0.5))
    # A point inside the body, behind the centre so the heading marker is not there.
    assert pixel(full, -3.3, 2.0) == (255, 0, 0)
    assert pixel(empty, -3.3, 2.0) == (255, 255, 255)
    assert pixel(half, -3.3, 2.0) == (255, 128, 128)


def test_heading_marker_follows_the_angle():
    for angle, ahead in ((0.0, (0.25, 0.0)), (np.pi / 2, (0.0, 0.25)), (np.pi, (-0.25, 0.0))):
        img = render_map(make_view_state(agent_pos=(-3.0, 2.0), angle=angle))
        assert pixel(img, -3.0 + ahead[0], 2.0 + ahead[1]) == (0, 255, 0)
        assert pixel(img, -3.0 - ahead[0], 2.0 - ahead[1]) == (255, 0, 0)


def test_dirt_bullseye():
    dirt = np.tile(np.array([[-5.0, 5.0]], np.float32), (20, 1))
    img = render_map(make_view_state(dirt=dirt), size=600)  # 30 px per unit
    assert pixel(img, -5.0, 5.0) == (0, 0, 0)  # the dot, r < 0.12
    assert pixel(img, -5.0 + 0.16, 5.0) == (255, 255, 255)  # the white ring
    assert pixel(img, -5.0 + 0.25, 5.0) == (0, 0, 0)  # the black ring
    assert pixel(img, -5.0 + 0.4, 5.0) == (255, 255, 255)  # outside


def bar_lengths(img):
    """Length in pixels of the red, green and blue bars, one per row band."""
    margin, height, gap, _ = _bar_geometry(img.shape[0])
    colours = ((255, 0, 0), (0, 160, 0), (0, 0, 255))
    lengths = []
    for i, rgb in enumerate(colours):
        row = img[margin + i * (height + gap) + height // 2]
        lengths.append(int(np.all(row == rgb, axis=-1).sum()))
    return lengths


def test_decision_value_bars_absent_by_default():
    img = render_map(make_view_state())
    assert bar_lengths(img) == [0, 0, 0]
    assert np.all(img[:15, :100] == 255)  # the corner beyond the walls is plain floor


@pytest.mark.parametrize("size", [150, 300])
def test_decision_value_bars_track_the_values(size):
    _, _, _, length = _bar_geometry(size)
    img = render_map(make_view_state(), size=size, decision_values=[0.25, 1.0, 0.0])
    assert bar_lengths(img) == [round(0.25 * length), length, 0]
    longer = render_map(make_view_state(), size=size, decision_values=[0.75, 0.5, 0.5])
    red, green, blue = bar_lengths(longer)
    assert red > bar_lengths(img)[0]
    assert green == blue == round(0.5 * length)


def test_priority_ticks():
    margin, height, gap, length = _bar_geometry(300)
    img = render_map(make_view_state(), decision_values=[0.0, 0.0, 0.0], priorities=[0.5, 0, 0])
    row = img[margin + height // 2]
    assert tuple(row[margin + round(0.5 * length)]) == (0, 0, 0)
    plain = render_map(make_view_state(), decision_values=[0.0, 0.0, 0.0])
    assert tuple(plain[margin + height // 2, margin + round(0.5 * length)]) != (0, 0, 0)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="decision_values"):
        render_map(make_view_state(), decision_values=[0.5, 0.5])
    batched = make_view_state()
    batched = batched.replace(agent_pos=np.zeros((4, 2), np.float32))
    with pytest.raises(ValueError, match="one state"):
        render_map(batched)


@pytest.mark.parametrize("size", [100, 300])
def test_compose_frame(size):
    obs = np.zeros((50, 50, 1), np.uint8)
    obs[:25] = 200  # far half light, near half black
    frame = compose_frame(make_view_state(), obs, decision_values=[1, 1, 1], size=size)
    assert frame.shape == (size, 2 * size, 3) and frame.dtype == np.uint8
    np.testing.assert_array_equal(frame[:, :size], render_map(make_view_state(), size, [1, 1, 1]))
    view = frame[:, size:]
    assert np.all(view[: size // 2 - 2] == 200) and np.all(view[size // 2 + 2 :] == 0)
