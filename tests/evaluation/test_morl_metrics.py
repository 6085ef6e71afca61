"""Hypervolume and expected utility on hand-made sets with known values."""

import numpy as np
import pytest

from modqn.evaluation.morl_metrics import (
    expected_utility,
    front_expected_utility,
    hypervolume,
    morl_summary,
    pareto_front,
    reference_point,
)


def test_single_box():
    assert hypervolume([[2.0, 3.0, 4.0]], [0.0, 0.0, 0.0]) == 24.0
    assert hypervolume([[-1.0, 5.0, -2.0]], [-3.0, 1.0, -4.0]) == 2 * 4 * 2


def test_union_of_two_boxes_by_inclusion_exclusion():
    a, b = [2.0, 1.0, 1.0], [1.0, 2.0, 1.0]
    # |A| + |B| - |A and B| = 2 + 2 - 1
    assert hypervolume([a, b], [0, 0, 0]) == 3.0


def test_three_staircase_points():
    pts = [[3, 1, 1], [1, 3, 1], [1, 1, 3]]
    # Each box 3; pairwise intersections 1 (the unit cube), triple 1: 9 - 3 + 1.
    assert hypervolume(pts, [0, 0, 0]) == 7.0


def test_dominated_and_clipped_points_add_nothing():
    base = hypervolume([[2, 2, 2]], [0, 0, 0])
    assert hypervolume([[2, 2, 2], [1, 1, 1], [2, 2, 0]], [0, 0, 0]) == base
    assert hypervolume([[5, -1, 5]], [0, 0, 0]) == 0.0


def test_random_sets_agree_with_monte_carlo():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 1, size=(6, 3))
    samples = rng.uniform(0, 1, size=(200_000, 3))
    covered = np.any(np.all(samples[:, None, :] <= pts[None], axis=-1), axis=1)
    assert hypervolume(pts, [0, 0, 0]) == pytest.approx(covered.mean(), abs=0.005)


def test_reference_point_rule():
    ref = reference_point([[0, 10, -5]], [[-20, 30, -5]])
    np.testing.assert_allclose(ref, [-22.0, 8.0, -6.0])


def test_expected_utility():
    returns = [[-10.0, 20.0, -5.0], [-4.0, 0.0, 0.0]]
    weights = [[1, 1, 1], [1, 0, 0]]
    assert expected_utility(returns, weights) == pytest.approx((5.0 / 3 + -4.0) / 2)
    assert front_expected_utility(returns, weights) == pytest.approx((5.0 / 3 + -4.0) / 2)
    with pytest.raises(ValueError, match="non-negative"):
        expected_utility(returns, [[1, -1, 1], [1, 0, 0]])
    # The front's EU takes each weight's best point, not its own: (2, 0, 0) -> (1, 0, 0) prefers
    # (3, 0, 0) (utility 3) to its own (-4, 6, 0) (utility -4); (1, 1, 1) keeps its own (1).
    returns = [[3.0, 0.0, 0.0], [-4.0, 6.0, 0.0]]
    weights = [[1, 1, 1], [2, 0, 0]]
    assert expected_utility(returns, weights) == pytest.approx((1.0 + -4.0) / 2)
    assert front_expected_utility(returns, weights) == pytest.approx((1.0 + 3.0) / 2)


def test_pareto_front_and_summary():
    pts = np.array([[1, 1, 1], [2, 2, 2], [3, 0, 0]], float)
    np.testing.assert_array_equal(pareto_front(pts), [[2, 2, 2], [3, 0, 0]])
    out = morl_summary({"a": pts, "b": pts - 1}, [[1, 1, 1]] * 3)
    # One reference for both: nadir (0, -1, -1) minus max(10% of the range 3, 1) = 1.
    np.testing.assert_allclose(out["reference_point"], [-1.0, -2.0, -2.0])
    # a: boxes of (2, 2, 2) and (3, 0, 0) from the reference, 48 + 16, less their overlap 12.
    assert out["a"]["hypervolume"] == pytest.approx(52.0)
    # b: (1, 1, 1) and (2, -1, -1), 18 + 3 - 2; (0, 0, 0) is dominated.
    assert out["b"]["hypervolume"] == pytest.approx(19.0)
    # Weight (1/3, 1/3, 1/3) for every row: the utilities of a's rows are 1, 2, 1.
    assert out["a"]["expected_utility"] == pytest.approx(4 / 3)
    assert out["a"]["front_expected_utility"] == pytest.approx(2.0)
    assert out["b"]["expected_utility"] == pytest.approx(1 / 3)
    assert out["b"]["front_expected_utility"] == pytest.approx(1.0)
    assert (out["a"]["pareto_points"], out["b"]["pareto_points"]) == (2, 2)
