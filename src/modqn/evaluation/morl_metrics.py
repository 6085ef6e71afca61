"""Multi-objective figures beyond the paper's: hypervolume and expected utility.

All objectives are maximised (each return is a sum of rewards). The points are the mean
return vectors (ca, fc, rg) of one agent under each of the evaluated priority sets, as in
MORL work that evaluates a preference-conditioned policy.

Reference point (stated with every reported hypervolume): by default the nadir of all the
points being compared (every variant together, so the figures are comparable) minus 10% of
their range in each objective, at least 1 unit. A point on or below the reference point in
any objective adds nothing.
"""

from __future__ import annotations

import numpy as np


def hypervolume(points, reference) -> float:
    """Exact volume dominated by `points` [N, M] and bounded below by `reference` [M].

    Coordinate compression: the grid of all distinct coordinates cuts space into boxes, each
    either wholly dominated or not; sums the dominated boxes. O(N^M * N), for the small sets
    here (N priority sets, M = 3).
    """
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    reference = np.asarray(reference, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != reference.shape[0]:
        raise ValueError(f"points {points.shape} and reference {reference.shape} do not match")
    if not np.all(np.isfinite(points)) or not np.all(np.isfinite(reference)):
        raise ValueError("hypervolume: points and reference must be finite")
    points = np.maximum(points, reference)  # nothing below the reference counts
    points = points[np.all(points > reference, axis=1)]
    if len(points) == 0:
        return 0.0
    num_obj = points.shape[1]
    edges = [np.unique(np.concatenate([[reference[m]], points[:, m]])) for m in range(num_obj)]
    widths = [np.diff(e) for e in edges]
    # A box [edges[k], edges[k+1]] per axis is dominated iff some point reaches its upper corner.
    uppers = np.meshgrid(*[e[1:] for e in edges], indexing="ij")
    upper = np.stack(uppers, axis=-1)  # [..., M]
    dominated = np.zeros(upper.shape[:-1], dtype=bool)
    for point in points:
        dominated |= np.all(point >= upper, axis=-1)
    volume = np.ones(upper.shape[:-1])
    for m, w in enumerate(widths):
        shape = [1] * num_obj
        shape[m] = len(w)
        volume = volume * w.reshape(shape)
    return float(np.sum(volume * dominated))


def reference_point(*point_sets, margin: float = 0.1, min_margin: float = 1.0) -> np.ndarray:
    """Nadir of all given point sets minus margin * range (at least `min_margin`) per objective."""
    points = np.concatenate([np.atleast_2d(np.asarray(p, dtype=np.float64)) for p in point_sets])
    nadir, ideal = points.min(axis=0), points.max(axis=0)
    return nadir - np.maximum(margin * (ideal - nadir), min_margin)


def normalised_weights(weights) -> np.ndarray:
    """Weights [W, M] scaled to sum 1 (the simplex); (1, 1, 1) becomes (1/3, 1/3, 1/3)."""
    weights = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    sums = weights.sum(axis=1, keepdims=True)
    if np.any(weights < 0) or np.any(sums <= 0):
        raise ValueError("expected utility: weights must be non-negative and not all zero")
    return weights / sums


def expected_utility(returns_by_weight, weights) -> float:
    """Mean over weight sets of w . R(w), w normalised to sum 1, R(w) the return under w.

    The utility a user with preference w gets from the policy conditioned on w.
    """
    returns = np.atleast_2d(np.asarray(returns_by_weight, dtype=np.float64))
    w = normalised_weights(weights)
    if returns.shape != w.shape:
        raise ValueError(f"returns {returns.shape} and weights {w.shape} do not match")
    return float(np.mean(np.sum(w * returns, axis=1)))


def front_expected_utility(points, weights) -> float:
    """Mean over weights of max over points of w . p (MORL's EU of a set of policies)."""
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    w = normalised_weights(weights)
    return float(np.mean(np.max(w @ points.T, axis=1)))


def pareto_front(points) -> np.ndarray:
    """The points not weakly dominated by another distinct point (maximisation)."""
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    keep = []
    for i, p in enumerate(points):
        dominated = np.any(np.all(points >= p, axis=1) & np.any(points > p, axis=1))
        if not dominated and not any(np.array_equal(p, points[j]) for j in keep):
            keep.append(i)
    return points[keep]


def morl_summary(points_by_name: dict[str, np.ndarray], weights) -> dict:
    """Hypervolume (one shared reference point) and expected utilities of each agent."""
    reference = reference_point(*points_by_name.values())
    out = {
        "reference_point": reference.tolist(),
        "reference_rule": (
            "nadir of all compared points minus 10% of their range (at least 1) per objective"
        ),
    }
    for name, points in points_by_name.items():
        out[name] = {
            "hypervolume": hypervolume(points, reference),
            "expected_utility": expected_utility(points, weights),
            "front_expected_utility": front_expected_utility(points, weights),
            "pareto_points": int(len(pareto_front(points))),
        }
    return out
