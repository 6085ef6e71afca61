"""The egocentric camera: hand-built views, gray levels, orientation, drawing order."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from modqn.envs.cleaner import EnvParams, make_state, render_observation, reset_state
from modqn.envs.cleaner.constants import NUM_DIRT
from modqn.envs.cleaner.observation import _ROW_AHEAD, agent_gray

FAR_DIRT = np.full((NUM_DIRT, 2), -6.5)
_render = jax.jit(render_observation)
_render_many = jax.jit(jax.vmap(render_observation))


def _view(pos=(0.0, 0.0), angle=0.0, obstacles=(), chargers=(), dirt=FAR_DIRT, energy=1.0):
    state = make_state(list(obstacles), list(chargers), dirt, list(pos), angle, energy)
    image = np.asarray(_render(state))
    assert image.shape == (50, 50, 1) and image.dtype == np.uint8
    return image[:, :, 0]


def test_row_distances_are_jaxs_to_the_bit():
    # A NumPy constant (importing the renderer starts no backend), as a jitted program computes
    # it (XLA's CPU backend divides by the constant 10 as a multiplication by its reciprocal,
    # which differs from NumPy's division in 10 of the 50 rows; jax 0.9's eager division did
    # not, so only the jitted value is the same on every release the pin admits).
    expected = jax.jit(lambda: (50 - 0.5 - jnp.arange(50, dtype=jnp.float32)) / 10.0)()
    assert _ROW_AHEAD.dtype == np.float32
    np.testing.assert_array_equal(_ROW_AHEAD, np.asarray(expected))


def reference_view(state):
    """Every pixel against every shape in float64, and where a pixel lies within 1e-4 of an
    edge (a float32 rounding there may flip it either way) -> (image [50, 50], knife_edge)."""
    pos = np.asarray(state.agent_pos, np.float64)
    t = float(state.agent_angle)
    energy = float(state.energy)
    rows, cols = np.meshgrid(np.arange(50), np.arange(50), indexing="ij")
    u = (cols + 0.5 - 25) / 10
    v = (49.5 - rows) / 10
    x = pos[0] + u * math.sin(t) + v * math.cos(t)
    y = pos[1] - u * math.cos(t) + v * math.sin(t)
    image = np.full((50, 50), 255, np.int64)
    edge = np.zeros((50, 50), bool)

    def rect(cx, cy, hx, hy, level):
        nonlocal edge
        dx, dy = np.abs(x - cx) - hx, np.abs(y - cy) - hy
        image[(dx <= 0) & (dy <= 0)] = level
        edge |= (np.abs(dx) < 1e-4) & (dy <= 1e-4) | (np.abs(dy) < 1e-4) & (dx <= 1e-4)

    def disc(cx, cy, radius, level):
        nonlocal edge
        d = np.hypot(x - cx, y - cy) - radius
        image[d <= 0] = level
        edge |= np.abs(d) < 1e-4

    for row, present in zip(
        np.asarray(state.chargers), np.asarray(state.charger_mask), strict=True
    ):
        if present:
            rect(*row, 128)
    for cx, cy in np.asarray(state.dirt):
        for radius, level in ((0.3, 0), (0.2, 255), (0.12, 0)):
            disc(cx, cy, radius, level)
    for row, present in zip(np.asarray(state.solids), np.asarray(state.solid_mask), strict=True):
        if present:
            rect(*row, 0)
    disc(pos[0], pos[1], 0.5, round(0.299 * 255 + 0.701 * 255 * (1 - energy)))
    disc(pos[0] + 0.25 * math.cos(t), pos[1] + 0.25 * math.sin(t), 1 / 12, 150)
    return image, edge


def test_agent_half_disc_and_marker_at_the_bottom_centre():
    image = _view()
    marker = np.argwhere(image == 150)
    np.testing.assert_array_equal(marker, [[47, 24], [47, 25]])
    body = np.argwhere(image == 76)
    assert body[:, 0].min() == 45 and body[:, 0].max() == 49
    assert body[:, 1].min() == 20 and body[:, 1].max() == 29
    np.testing.assert_array_equal(image[45], [255] * 23 + [76] * 4 + [255] * 23)
    assert np.all(image[:45] == 255)  # open floor ahead (no obstacle within 5 units)


def test_agent_gray_tells_the_energy():
    assert int(agent_gray(np.float32(1.0))) == 76
    assert int(agent_gray(np.float32(0.0))) == 255
    assert int(agent_gray(np.float32(0.5))) == round(76.245 + 0.5 * 178.755)
    image = _view(energy=0.5)
    assert image[49, 24] == 166 and image[47, 24] == 150


def test_gray_levels_of_every_object():
    dirt = FAR_DIRT.copy()
    dirt[0] = [2.0, 0.0]  # 2 units ahead: its centre on row 29.5, columns 24.5
    image = _view(obstacles=[[3.5, 0, 0.5, 0.5]], chargers=[[1.0, 1.5, 0.5, 0.5]], dirt=dirt)
    # Obstacle x in [3, 4], y in [-0.5, 0.5]: rows 10..19, columns 20..29.
    assert np.all(image[10:20, 20:30] == 0) and image[9, 25] == 255 and image[20, 25] == 255
    # Charger x in [0.5, 1.5], y in [1, 2] (left): rows 35..44, columns 5..14.
    assert np.all(image[35:45, 5:15] == 128) and image[35, 15] == 255
    # Dirt 0.05 off its centre row: floor, black ring, white ring, black dot, and back.
    ring = image[29, 20:30]
    np.testing.assert_array_equal(ring, [255, 255, 0, 255, 0, 0, 255, 0, 255, 255])
    levels = set(np.unique(image))
    assert levels == {0, 76, 128, 150, 255}


def test_dirt_ring_pattern():
    dirt = FAR_DIRT.copy()
    dirt[0] = [2.0, 0.05]  # centre on column 24, between rows 29 and 30
    image = _view(dirt=dirt)
    # Column 24 at 0.35, 0.25, 0.15, 0.05 from the centre on either side.
    np.testing.assert_array_equal(image[26:34, 24], [255, 0, 255, 0, 0, 255, 0, 255])


def test_orientation_left_and_ahead():
    # Facing +y: the agent's left is -x, ahead is +y.
    image = _view(angle=math.pi / 2, obstacles=[[-2.0, 2.0, 0.5, 0.5]])
    black = np.argwhere(image == 0)
    assert black[:, 1].min() == 0 and black[:, 1].max() == 9
    assert black[:, 0].min() == 25 and black[:, 0].max() == 34
    image = _view(angle=math.pi / 2, obstacles=[[0.0, 3.0, 0.5, 0.5]])
    rows = np.argwhere(image == 0)[:, 0]
    assert rows.min() == 15 and rows.max() == 24


def test_drawing_order():
    # Obstacle over charger over floor.
    image = _view(obstacles=[[3.0, 0, 0.5, 2]], chargers=[[2.5, 0, 1.5, 1]])
    assert image[20, 25] == 0 and image[20, 5] == 0 and image[30, 25] == 128
    assert image[20, 2] == 255
    # Later dirt on top: at pixel (29, 24) item 0's centre dot, item 1's white ring.
    dirt = FAR_DIRT.copy()
    dirt[0] = [2.0, 0.0]
    dirt[1] = [2.0, 0.2]
    assert _view(dirt=dirt)[29, 24] == 255
    assert _view(dirt=dirt[[1, 0, *range(2, NUM_DIRT)]])[29, 24] == 0
    # Dirt over charger, obstacle over dirt.
    assert _view(dirt=dirt, chargers=[[2.0, 0.0, 1.0, 1.0]])[29, 24] == 255
    assert _view(dirt=dirt, obstacles=[[2.0, 0.0, 1.0, 1.0]])[29, 24] == 0
    # Agent over obstacle, marker over agent.
    image = _view(obstacles=[[0.9, 0, 0.5, 0.5]])
    np.testing.assert_array_equal(image[45], [255] * 20 + [0] * 3 + [76] * 4 + [0] * 3 + [255] * 20)
    assert image[47, 24] == 150


def test_the_border_wall_and_beyond_it():
    image = _view(pos=(5.0, 0.0))
    # Wall x in [7.5, 8.5]: v 2.5..3.5 -> rows 15..24; beyond it, floor white.
    assert np.all(image[15:25] == 0) and np.all(image[:15] == 255)
    assert np.all(image[25:45] == 255)


def test_shapes_at_the_far_edge_and_sides_are_drawn():
    dirt = FAR_DIRT.copy()
    dirt[0] = [5.0, 2.4]  # top-left corner of the view
    dirt[1] = [0.5, -2.45]  # right edge
    image = _view(dirt=dirt)
    assert image[0, 0] == 0 or image[0, 1] == 0
    assert np.any(image[40:49, 49] == 0)


@functools.partial(jax.jit, static_argnums=1)  # one compile, not one per eager operation
def _random_states(seed, n):
    keys = jax.random.split(jax.random.key(seed), n)
    states = jax.vmap(reset_state, in_axes=(0, None))(keys, EnvParams())
    shift = jax.random.uniform(jax.random.key(seed + 1), (n, 2), minval=-1.0, maxval=1.0)
    angle = jax.random.uniform(jax.random.key(seed + 2), (n,), minval=-math.pi, maxval=math.pi)
    energy = jax.random.uniform(jax.random.key(seed + 3), (n,))
    # Dirt gathered around the agent so that views hold many items.
    near = states.agent_pos[:, None, :] + 3.0 * jax.random.uniform(
        jax.random.key(seed + 4), (n, NUM_DIRT, 2), minval=-1.0, maxval=1.0
    )
    return states.replace(
        dirt=near, agent_pos=states.agent_pos + shift, agent_angle=angle, energy=energy
    )


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**30))
@example(seed=468329)  # view 2 faces 4e-4 off +y: two edges along pixel rows, 10 knife-edge pixels
def test_matches_a_per_pixel_reference(seed):
    states = _random_states(seed, 16)
    images = np.asarray(_render_many(states))[..., 0]
    for i in range(16):
        state = jax.tree.map(lambda leaf, i=i: leaf[i], states)
        reference, edge = reference_view(state)
        np.testing.assert_array_equal(images[i][~edge], reference[~edge])
        # Almost every pixel is compared. A view a hair off an axis can lay a shape's edge
        # along a row or column of pixel centres, each such edge up to 50 knife-edge pixels.
        assert edge.sum() <= 2 * 50


def test_axis_aligned_views_match_the_reference():
    for angle in (0.0, math.pi / 2, math.pi, -math.pi / 2):
        state = make_state(
            [[2, 1, 1, 2], [-1, -3, 2, 1]], [[0, 2, 1, 1]], FAR_DIRT, [0.37, 0.21], angle
        )
        reference, edge = reference_view(state)
        image = np.asarray(_render(state))[..., 0]
        np.testing.assert_array_equal(image[~edge], reference[~edge])
