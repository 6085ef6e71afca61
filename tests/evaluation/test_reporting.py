"""The table code on hand-made numbers and on the paper's own rows."""

import numpy as np
import pytest

from modqn.evaluation.paper_results import paper_priority_sets, paper_sums
from modqn.evaluation.reporting import (
    Table,
    colours,
    comparison_markdown,
    deltas,
    headline_counts,
    make_table,
    to_csv,
    to_latex,
    to_markdown,
    top_priority,
)

# The paper's printed Delta_baseline rows (ca, fc, rg, total), rows 2..10, and their colours.
PRINTED_DELTAS = {
    "dv": [
        (41.4, -49.6, -32.0, 2.37),
        (-242.7, 5.1, -15.2, -286.74),
        (-252.6, -56.7, -2.7, -331.32),
        (48.4, -9.9, -12.2, 44.55),
        (22.7, -19.5, -12.9, 8.27),
        (-62.5, 7.9, 4.9, -65.63),
        (-1.7, 5.6, 0.9, 1.93),
        (-59.0, -4.9, 0.6, -71.54),
        (-39.2, -10.9, 3.3, -51.01),
    ],
    "nodv": [
        (-27.2, -37.6, -56.6, -135.26),
        (-749.1, -35.0, -103.4, -1310.52),
        (108.0, -38.7, 3.3, -220.12),
        (41.6, -7.0, -24.1, 38.54),
        (34.0, -11.9, -13.4, 28.08),
        (-287.0, -2.8, -31.5, -482.04),
        (-258.7, -1.8, -34.5, -438.10),
        (-42.1, -18.3, -2.1, -92.71),
        (-32.4, -20.7, -1.3, -79.83),
    ],
}
PRINTED_COLOURS = {
    "dv": ["GRGG", "GGGG", "RRRR", "GRGG", "RRGR", "GGGG", "GGGG", "RGGG", "RGGG"],
    "nodv": ["RGRR", "RRRR", "GGGG", "RGRR", "GGRG", "RRRR", "RRRR", "GRRR", "GRRR"],
}
# The one printed Delta its own inputs contradict: MODQN, p = (0, 0, 1), ca is printed +108.0%
# while (-126.9 - (-61.0)) / 61.0 = -108.0%, a sign slip (its green colour holds either way).
PAPER_SIGN_SLIP = ("nodv", 3, 0)


def paper_table(variant: str) -> Table:
    return Table(variant, paper_priority_sets(), paper_sums(variant))


def delta_range(x: float, base: float, half: float = 0.05) -> tuple[float, float]:
    """Range of (x - base)/|base|*100 over inputs known to +-half (the printed rounding)."""
    inputs = [(a, b) for a in (x - half, x + half) for b in (base - half, base + half)]
    values = [(a - b) / abs(b) * 100 for a, b in inputs]
    return min(values), max(values)


def test_hand_made_deltas():
    table = make_table("t", [(1, 1, 1), (1, 0, 0)], [[-10.0, 20.0, -5.0], [-5.0, 10.0, -10.0]])
    np.testing.assert_allclose(table.sums, [[-10, 20, -5, 5], [-5, 10, -10, -5]])
    d = deltas(table)
    assert np.all(np.isnan(d[0]))
    np.testing.assert_allclose(d[1], [50.0, -50.0, -100.0, -200.0])


def test_colours_and_counts_hand_made():
    sets = [(1, 1, 1), (1, 0, 0), (0, 0, 1)]
    dv = make_table("dv", sets, [[-10, 10, -10], [-5, 5, -10], [-20, 10, -5]])
    nodv = make_table("nodv", sets, [[-10, 10, -10], [-10, 10, -10], [-10, 10, -2]])
    np.testing.assert_array_equal(colours(dv, nodv), [[0] * 4, [1, -1, 0, 0], [-1, 0, -1, -1]])
    np.testing.assert_array_equal(colours(nodv, dv), -colours(dv, nodv))
    counts = headline_counts(dv, nodv)
    assert counts == {
        "total_better_with_dv": 0,
        "changed_cases": 2,
        "top_priority_better_with_dv": 1,
        "single_top_priority_cases": 2,
    }


def test_top_priority_needs_a_single_maximum():
    assert top_priority((0.2, 0.5, 0.3)) == 1
    assert top_priority((1, 1, 1)) is None
    assert top_priority((0.5, 0.5, 0)) is None


@pytest.mark.parametrize("variant", ["dv", "nodv"])
def test_paper_rows_reproduce_printed_deltas(variant):
    sums = paper_sums(variant)
    ours = deltas(paper_table(variant))[1:]
    for i, printed_row in enumerate(PRINTED_DELTAS[variant]):
        for j, printed in enumerate(printed_row):
            lo, hi = delta_range(sums[i + 1, j], sums[0, j])
            assert lo <= ours[i, j] <= hi, (variant, i + 1, j, ours[i, j], lo, hi)  # the code's
            tol = 0.005 if j == 3 else 0.05  # the printed Delta's own rounding
            consistent = lo - tol <= printed <= hi + tol
            if (variant, i + 1, j) == PAPER_SIGN_SLIP:
                assert not consistent and lo - tol <= -printed <= hi + tol
                assert ours[i, j] == pytest.approx(-printed, abs=0.1)
            else:
                assert consistent, (variant, i + 1, j, printed, lo, hi)


def test_paper_colours_follow_the_better_worse_rule():
    dv, nodv = paper_table("dv"), paper_table("nodv")
    code = {1: "G", -1: "R"}
    for mine, other, variant in ((dv, nodv, "dv"), (nodv, dv, "nodv")):
        got = ["".join(code[int(c)] for c in row) for row in colours(mine, other)[1:]]
        assert got == PRINTED_COLOURS[variant]


def test_paper_headline_counts_on_paper_numbers():
    counts = headline_counts(paper_table("dv"), paper_table("nodv"))
    assert counts["total_better_with_dv"] == 7 and counts["changed_cases"] == 9
    # "almost all": 7 of the 9 sets with a single highest priority.
    assert counts["top_priority_better_with_dv"] == 7
    assert counts["single_top_priority_cases"] == 9


def test_outputs_carry_marks():
    dv, nodv = paper_table("dv"), paper_table("nodv")
    tex = to_latex(dv, nodv)
    assert tex.count("\\cellcolor{green!25}") == sum(r.count("G") for r in PRINTED_COLOURS["dv"])
    assert tex.count("\\cellcolor{red!25}") == sum(r.count("R") for r in PRINTED_COLOURS["dv"])
    assert "41.3\\%" in tex  # (-51.9 + 88.4) / 88.4 from the printed inputs
    md = to_markdown(dv, nodv)
    assert "| 1, 0, 0 | sum | -51.9 | 24.0 | -46.2 | -74.1 |" in md
    assert md.count("(better)") == 25 and md.count("(worse)") == 11
    rows = to_csv(dv, nodv).strip().splitlines()
    assert len(rows) == 11 and rows[2].startswith("dv,1,0,0,-51.9000,24.0000")
    assert rows[2].endswith("better,worse,better,better")
    assert "-51.9 / -51.9" in comparison_markdown(dv, dv)


def test_mismatched_priority_sets_are_refused():
    a = make_table("a", [(1, 1, 1), (1, 0, 0)], np.zeros((2, 3)))
    b = make_table("b", [(1, 1, 1), (0, 1, 0)], np.zeros((2, 3)))
    with pytest.raises(ValueError, match="different priority sets"):
        colours(a, b)
    with pytest.raises(ValueError, match="no baseline row"):
        deltas(make_table("c", [(1, 0, 0)], np.zeros((1, 3))))
