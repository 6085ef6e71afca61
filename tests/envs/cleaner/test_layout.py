"""Layout generation: counts and ranges, free points, make_state validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.envs.cleaner import EnvParams, make_state, reset_state
from modqn.envs.cleaner.constants import MAX_CHARGERS, MAX_OBSTACLES, NUM_DIRT, NUM_SOLIDS
from modqn.envs.cleaner.layout import inside_any, sample_free_points
from modqn.envs.cleaner.types import border_walls

_resets = jax.jit(jax.vmap(reset_state, in_axes=(0, None)))
_reset = jax.jit(reset_state)
FAR_DIRT = np.full((NUM_DIRT, 2), -6.5)
SOME = 500
"""The batch of the tests that need no statistics: one compiled program for all of them (the
parameters are inputs of the program, not constants)."""


def _many(n, params=None, seed=0):
    return _resets(jax.random.split(jax.random.key(seed), n), params or EnvParams())


def test_reset_draws_layouts_within_the_spec_ranges():
    states = _many(2000)
    obstacle_count = np.asarray(states.solid_mask[:, 4:].sum(axis=1))
    charger_count = np.asarray(states.charger_mask.sum(axis=1))
    assert set(np.unique(obstacle_count)) == {1, 2, 3, 4, 5}
    assert set(np.unique(charger_count)) == {1, 2}
    # Uniform counts: each of 5 values near 400 of 2000.
    assert np.all(np.bincount(obstacle_count)[1:] > 300)
    obstacles = np.asarray(states.solids[:, 4:])[np.asarray(states.solid_mask[:, 4:])]
    chargers = np.asarray(states.chargers)[np.asarray(states.charger_mask)]
    for rects, half_max in ((obstacles, 4), (chargers, 2)):
        assert np.all(rects == np.round(rects))
        assert set(np.unique(rects[:, :2])) == set(range(-6, 7))
        assert set(np.unique(rects[:, 2:])) == set(range(1, half_max + 1))
    np.testing.assert_array_equal(
        states.solids[:, :4], np.broadcast_to(border_walls(), (2000, 4, 4))
    )
    # Charger counts uniform too: each of 1, 2 near 1000 of 2000.
    assert np.all(np.bincount(charger_count)[1:] > 850)
    assert states.solids.shape == (2000, NUM_SOLIDS, 4)
    assert states.chargers.shape == (2000, MAX_CHARGERS, 4)


def test_border_walls_are_the_spec_rectangles():
    # (cx, cy, hx, hy): left/right cover x in [-8.5, -7.5] / [7.5, 8.5] for y in [-7.5, 7.5];
    # bottom/top cover y in [-8.5, -7.5] / [7.5, 8.5] for x in [-8.5, 8.5].
    walls = np.asarray(border_walls())
    lo, hi = walls[:, :2] - walls[:, 2:], walls[:, :2] + walls[:, 2:]
    expected = {
        ((-8.5, -7.5), (-7.5, 7.5)),
        ((7.5, -7.5), (8.5, 7.5)),
        ((-8.5, -8.5), (8.5, -7.5)),
        ((-8.5, 7.5), (8.5, 8.5)),
    }
    assert {(tuple(a), tuple(b)) for a, b in zip(lo.tolist(), hi.tolist(), strict=True)} == expected


def test_reset_start_and_dirt_are_free_points():
    states = _many(SOME, seed=1)
    points = jnp.concatenate([states.agent_pos[:, None], states.dirt], axis=1)
    inside = jax.vmap(inside_any)(points, states.solids, states.solid_mask)
    assert not np.any(inside)
    assert np.all(np.abs(points) <= 7.0)
    np.testing.assert_array_equal(states.agent_angle, 0.0)
    np.testing.assert_array_equal(states.energy, 1.0)
    np.testing.assert_array_equal(states.time, 0)


def test_same_key_same_layout_and_different_keys_differ():
    a = _reset(jax.random.key(7), EnvParams())
    b = _reset(jax.random.key(7), EnvParams())
    c = _reset(jax.random.key(8), EnvParams())
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.dirt, c.dirt)


def test_charger_count_range_is_a_parameter():
    states = _many(SOME, EnvParams(min_chargers=3, max_chargers=3))
    assert np.all(np.asarray(states.charger_mask))


def test_a_floor_covered_by_obstacles_does_not_hang():
    params = EnvParams(obstacle_centre_max=0, obstacle_half_min=8, obstacle_half_max=8)
    states = _many(SOME, params)
    assert np.all(np.isfinite(np.asarray(states.dirt)))


def test_free_points_only_replace_the_points_to_do():
    solids = jnp.concatenate([border_walls(), jnp.array([[0.0, 0.0, 6.0, 6.0]])])
    mask = jnp.ones(5, bool)
    old = jnp.zeros((NUM_DIRT, 2))
    todo = jnp.arange(NUM_DIRT) % 3 == 0
    sample = jax.jit(sample_free_points, static_argnums=6)
    new = sample(jax.random.key(0), solids, mask, old, todo, jnp.float32(7.0), 16)
    np.testing.assert_array_equal(new[~todo], old[~todo])
    assert not np.any(inside_any(new[todo], solids, mask))
    assert len({tuple(p) for p in np.asarray(new[todo])}) == int(todo.sum())


def test_make_state_pads_and_masks():
    state = make_state([[1, 2, 1, 1]], [], FAR_DIRT, [0.5, 0.5], agent_angle=2 * np.pi, energy=0.5)
    np.testing.assert_array_equal(state.solid_mask, [True] * 5 + [False] * 4)
    np.testing.assert_array_equal(state.charger_mask, [False] * 3)
    np.testing.assert_array_equal(state.obstacles[0], [1, 2, 1, 1])
    assert abs(float(state.agent_angle)) < 1e-6
    assert float(state.energy) == 0.5


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"obstacles": [[0, 0, 1]]}, "obstacles: expected"),
        ({"obstacles": [[0, 0, 1, 1]] * (MAX_OBSTACLES + 1)}, "obstacles: at most"),
        ({"chargers": [[0, 0, -1, 1]]}, "chargers: half-extents must be non-negative"),
        ({"chargers": [[0, np.nan, 1, 1]]}, "chargers: every number must be finite"),
        ({"dirt": np.zeros((19, 2))}, "dirt: expected 20"),
        ({"agent_pos": [0.0, 0.0, 0.0]}, "agent_pos: expected shape"),
        ({"agent_pos": [np.inf, 0.0]}, "agent_pos: every number must be finite"),
        ({"agent_angle": "north"}, "agent_angle: expected numbers"),
        ({"energy": 1.5}, "energy: expected a scalar in"),
        ({"energy": -0.1}, "energy: expected a scalar in"),
    ],
)
def test_make_state_rejects_malformed_input(kwargs, message):
    args = {"obstacles": [], "chargers": [], "dirt": FAR_DIRT, "agent_pos": [0.0, 0.0]}
    with pytest.raises(ValueError, match=message):
        make_state(**{**args, **kwargs})


def test_exploring_starts_spread_the_energy_and_leave_the_layout_alone():
    full = _many(SOME)
    spread = _many(SOME, EnvParams(energy_start_spread=0.9))
    np.testing.assert_array_equal(np.asarray(full.energy), 1.0)
    energy = np.asarray(spread.energy)
    assert energy.min() > 0.1 - 1e-6 and energy.max() <= 1.0
    # uniform on [0.1, 1]: every tenth of the range is drawn, about SOME / 9 times each
    counts = np.histogram(energy, bins=9, range=(0.1, 1.0))[0]
    assert counts.min() > SOME / 9 / 2
    for name in ("dirt", "agent_pos", "chargers", "charger_mask", "solids", "solid_mask"):
        np.testing.assert_array_equal(getattr(full, name), getattr(spread, name))


def test_a_spread_that_empties_the_battery_is_refused_by_name():
    from modqn.constraints import ConfigError
    from modqn.envs.cleaner.types import check_rules

    with pytest.raises(ConfigError, match="energy_start_spread: 0.5 would start episodes with"):
        check_rules(EnvParams(energy_start=0.5, energy_start_spread=0.5))
