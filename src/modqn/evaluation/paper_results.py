"""The paper's published evaluation tables (its Table "Evaluation results"), as printed.

These are the paper's numbers, not ours: means over 6 runs x 100 episodes of the per-episode
sums of rewards (ca, fc, rg) and their total, for each of the ten priority sets.
"""

from __future__ import annotations

import numpy as np

PAPER_OBJECTIVES = ("ca", "fc", "rg")
"""Cleaner's objectives, which the paper's priority sets weigh."""

# The paper's ten evaluation priority sets (p_ca, p_fc, p_rg); the first is the baseline.
PAPER_PRIORITY_SETS: tuple[tuple[float, float, float], ...] = (
    (1.0, 1.0, 1.0),
    (1.0, 0.0, 0.0),
    (0.0, 1.0, 0.0),
    (0.0, 0.0, 1.0),
    (0.5, 0.3, 0.2),
    (0.5, 0.2, 0.3),
    (0.2, 0.5, 0.3),
    (0.3, 0.5, 0.2),
    (0.2, 0.3, 0.5),
    (0.3, 0.2, 0.5),
)

COLUMNS = ("ca", "fc", "rg", "total")

# Rows in the order of PAPER_PRIORITY_SETS: (sum r_ca, sum r_fc, sum r_rg, sum sum r_i).
PAPER_DV: tuple[tuple[float, float, float, float], ...] = (
    (-88.4, 47.6, -35.0, -75.9),
    (-51.9, 24.0, -46.2, -74.1),
    (-303.0, 50.0, -40.3, -293.3),
    (-311.8, 20.6, -35.9, -327.2),
    (-45.7, 42.9, -39.2, -42.1),
    (-68.4, 38.3, -39.5, -69.6),
    (-143.7, 51.3, -33.2, -125.6),
    (-90.0, 50.2, -34.7, -74.4),
    (-140.6, 45.2, -34.7, -130.1),
    (-123.1, 42.4, -33.8, -114.5),
)
"""The paper's table (a): MODQN-DV, decision values enabled."""

PAPER_NODV: tuple[tuple[float, float, float, float], ...] = (
    (-61.0, 51.3, -28.8, -38.5),
    (-77.6, 32.0, -45.0, -90.6),
    (-518.2, 33.3, -58.5, -543.4),
    (-126.9, 31.4, -27.8, -123.3),
    (-35.7, 47.7, -35.7, -23.7),
    (-40.3, 45.2, -32.6, -27.7),
    (-236.2, 49.8, -37.8, -224.2),
    (-218.9, 50.3, -38.7, -207.3),
    (-86.7, 41.9, -29.4, -74.2),
    (-80.8, 40.7, -29.1, -69.3),
)
"""The paper's table (b): MODQN, decision values disabled (every d_i = 1)."""

PAPER_HEADLINES = {
    "total_better_with_dv": "7 of 9",
    "top_priority_better_with_dv": "almost all",
}
"""The paper's two claims in section "Results", in its words."""

PRINT_DECIMALS = 1
"""The paper prints its sums with one decimal: each is known to +-0.05."""


def paper_sums(variant: str) -> np.ndarray:
    """[10, 4] the paper's sums for 'dv' (MODQN-DV) or 'nodv' (MODQN)."""
    tables = {"dv": PAPER_DV, "nodv": PAPER_NODV}
    if variant not in tables:
        raise ValueError(f"variant: expected 'dv' or 'nodv', got {variant!r}")
    return np.array(tables[variant], dtype=np.float64)


def paper_priority_sets() -> np.ndarray:
    """[10, 3] the priority sets of the paper's rows."""
    return np.array(PAPER_PRIORITY_SETS, dtype=np.float64)
