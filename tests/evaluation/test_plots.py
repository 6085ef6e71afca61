"""Figures: metrics.csv reading, the moving average, and what each figure draws."""

import csv

import matplotlib.pyplot as plt
import numpy as np
import pytest

from modqn.evaluation.plots import (
    OBJECTIVE_COLOURS,
    VARIANT_COLOURS,
    decision_values_figure,
    plot_decision_values,
    plot_priority_sets,
    plot_training_curves,
    priority_sets_figure,
    read_metrics,
    smooth,
    training_curves_figure,
)
from modqn.evaluation.rollouts import Trace
from modqn.host.metrics import metric_columns

METRIC_COLUMNS = metric_columns(("ca", "fc", "rg"))


def _write_metrics(path, rows):
    """rows: (seed, episode, total); the other columns are filler."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
        writer.writeheader()
        for seed, episode, total in rows:
            row = dict.fromkeys(METRIC_COLUMNS, 0)
            row.update(seed=seed, episode=episode, total=total)
            writer.writerow(row)
    return path


def test_read_metrics_groups_by_seed_in_episode_order(tmp_path):
    # Rows as a resumed run may leave them: seeds interleaved, episodes out of order.
    path = _write_metrics(
        tmp_path / "metrics.csv",
        [(1, 1, -5.0), (0, 1, 2.0), (0, 0, 1.0), (1, 0, -4.0), (0, 2, 3.0)],
    )
    metrics = read_metrics(path)
    assert list(metrics) == [0, 1]
    np.testing.assert_array_equal(metrics[0], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(metrics[1], [-4.0, -5.0])


def test_smooth_is_a_trailing_mean_over_what_there_is_so_far():
    np.testing.assert_allclose(smooth([1, 3, 5, 7], 2), [1, 2, 4, 6])
    np.testing.assert_allclose(smooth([1, 3, 5, 7], 100), [1, 2, 3, 4])
    np.testing.assert_allclose(smooth([4, 8], 1), [4, 8])
    assert smooth([], 5).shape == (0,)


def test_training_curves_draw_one_smoothed_line_per_seed_coloured_by_run(tmp_path):
    a = _write_metrics(tmp_path / "a.csv", [(0, 0, 1.0), (0, 1, 3.0), (1, 0, 10.0), (1, 1, 20.0)])
    b = _write_metrics(tmp_path / "b.csv", [(0, 0, -2.0), (0, 1, -4.0), (0, 2, -6.0)])
    fig = training_curves_figure({"dv": [a], "nodv": [b]}, smoothing=2)
    (ax,) = fig.axes
    lines = ax.get_lines()
    assert len(lines) == 3
    drawn = [
        (line.get_color(), line.get_xdata().tolist(), line.get_ydata().tolist()) for line in lines
    ]
    assert drawn == [
        (VARIANT_COLOURS[0], [1, 2], [1.0, 2.0]),
        (VARIANT_COLOURS[0], [1, 2], [10.0, 15.0]),
        (VARIANT_COLOURS[1], [1, 2, 3], [-2.0, -3.0, -5.0]),
    ]
    # One legend entry per run, not per seed.
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["dv", "nodv"]
    assert "2 episodes" in ax.get_ylabel()
    plt.close(fig)


def test_training_curves_refuse_files_without_episodes(tmp_path):
    empty = _write_metrics(tmp_path / "empty.csv", [])
    with pytest.raises(ValueError, match="no episodes"):
        plot_training_curves({"run": [empty]}, tmp_path / "curve.png")
    assert not (tmp_path / "curve.png").exists()


def test_plot_training_curves_writes_a_png(tmp_path):
    a = _write_metrics(tmp_path / "a.csv", [(0, 0, 1.0), (0, 1, 3.0)])
    out = plot_training_curves({"run": [a]}, tmp_path / "sub" / "curve.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _trace():
    d = np.array([[0.1, 0.5, 0.9], [0.2, 0.6, 1.0], [0.3, 0.7, 0.0], [0.4, 0.8, 0.5]])
    rewards = np.array([[0, 1, 0], [-1, 0, 0], [-1, 2, 0], [0, 0, 0.05]])
    return Trace(
        states=None,
        observations=np.zeros((4, 50, 50, 1), np.uint8),
        actions=np.zeros(4, int),
        decision_values=d,
        rewards=rewards,
        priorities=np.array([0.5, 0.3, 0.2]),
    )


def test_decision_values_figure_draws_each_d_and_marks_the_rewarded_steps():
    trace = _trace()
    fig = decision_values_figure(trace)
    assert len(fig.axes) == 3
    for i, ax in enumerate(fig.axes):
        (line,) = ax.get_lines()
        assert line.get_color() == OBJECTIVE_COLOURS[i]
        np.testing.assert_array_equal(line.get_xdata(), [0, 1, 2, 3])
        np.testing.assert_array_equal(line.get_ydata(), trace.decision_values[:, i])
        (markers,) = ax.collections
        hits = np.flatnonzero(trace.rewards[:, i] != 0)
        np.testing.assert_array_equal(
            markers.get_offsets(), np.stack([hits, trace.decision_values[hits, i]], axis=1)
        )
        assert f"({len(hits)} steps)" in ax.get_legend().get_texts()[1].get_text()
    assert fig._suptitle.get_text().endswith("(p = 0.5, 0.3, 0.2)")
    plt.close(fig)


def test_a_given_title_replaces_the_default_one():
    fig = decision_values_figure(_trace(), title="custom")
    assert fig._suptitle.get_text() == "custom"
    plt.close(fig)


def test_plot_decision_values_writes_a_png(tmp_path):
    out = plot_decision_values(_trace(), tmp_path / "d.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _per_model():
    """[M=2, P=2, O=3] per-model means of two variants."""
    dv = np.array([[[-1.0, 3.0, 1.0], [0.0, 2.0, 0.0]], [[-3.0, 5.0, 1.0], [0.0, 4.0, 2.0]]])
    return {"MODQN-DV": dv, "MODQN": dv - 1.0}


def test_priority_sets_figure_draws_each_variants_mean_spread_paper_and_random():
    sets = np.array([[1.0, 1.0, 1.0], [0.0, 1.0, 0.0]])
    paper = {"MODQN-DV": np.array([[-5.0, 6.0, 7.0, 8.0], [1.0, 2.0, 3.0, 6.0]])}
    fig = priority_sets_figure(
        _per_model(), sets, paper, random=(-9.0, 1.0, -2.0, -10.0), objectives=("ca", "fc", "rg")
    )
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes] == ["ca", "fc", "rg", "total"]
    # Means over the models; the total is each model's sum, then averaged: DV set 0 is
    # (3 + 3) / 2 = 3, set 1 (2 + 6) / 2 = 4.
    means = {
        "MODQN-DV": [[-2.0, 4.0, 1.0, 3.0], [0.0, 3.0, 1.0, 4.0]],
        "MODQN": [[-3.0, 3.0, 0.0, 0.0], [-1.0, 2.0, 0.0, 1.0]],
    }
    spread = [[1.0, 1.0, 0.0, 0.0], [0.0, 1.0, 1.0, 2.0]]  # the same for both variants
    for j, ax in enumerate(axes):
        bars = ax.patches
        assert len(bars) == 4  # 2 variants x 2 sets, one variant after the other
        heights = [b.get_height() for b in bars]
        assert heights == [means["MODQN-DV"][0][j], means["MODQN-DV"][1][j]] + [
            means["MODQN"][0][j],
            means["MODQN"][1][j],
        ]
        assert [b.get_facecolor()[:3] for b in bars[:1] + bars[2:3]] == [
            plt.matplotlib.colors.to_rgb(VARIANT_COLOURS[0]),
            plt.matplotlib.colors.to_rgb(VARIANT_COLOURS[1]),
        ]
        # The error bars: one vertical segment per bar, mean -+ std.
        segments = [
            seg for c in ax.collections if hasattr(c, "get_segments") for seg in c.get_segments()
        ]
        lengths = sorted(round(float(s[1][1] - s[0][1]), 6) for s in segments)
        assert lengths == sorted(2 * x for x in [spread[0][j], spread[1][j]] * 2)
        # The paper's markers sit on the MODQN-DV bars' centres; MODQN has none given.
        (markers,) = [c for c in ax.collections if not hasattr(c, "get_segments")]
        centres = [b.get_x() + b.get_width() / 2 for b in bars[:2]]
        np.testing.assert_allclose(
            markers.get_offsets(), np.stack([centres, paper["MODQN-DV"][:, j]], 1)
        )
        (random_line,) = [line for line in ax.get_lines() if line.get_linestyle() == "--"]
        assert random_line.get_ydata()[0] == (-9.0, 1.0, -2.0, -10.0)[j]
    labels = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert "MODQN-DV (2 models)" in labels and "MODQN (2 models)" in labels
    assert "the paper's figure" in labels and "uniformly random policy" in labels
    assert [t.get_text() for t in axes[-1].get_xticklabels()] == ["1, 1, 1", "0, 1, 0"]
    plt.close(fig)


def test_priority_sets_figure_without_paper_or_random_draws_bars_only(tmp_path):
    sets = np.array([[1.0, 1.0, 1.0], [0.0, 1.0, 0.0]])
    out = plot_priority_sets({"MODQN": _per_model()["MODQN"]}, sets, tmp_path / "p.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fig = priority_sets_figure({"MODQN": _per_model()["MODQN"]}, sets)
    for ax in fig.axes:
        assert len(ax.patches) == 2
        assert not [line for line in ax.get_lines() if line.get_linestyle() == "--"]
    plt.close(fig)
