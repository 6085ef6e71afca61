"""Figures: metrics.csv reading, the moving average, and what each figure draws."""

import csv

import matplotlib.pyplot as plt
import numpy as np
import pytest

from modqn.evaluation import Trace
from modqn.plots import (
    OBJECTIVE_COLOURS,
    VARIANT_COLOURS,
    decision_values_figure,
    plot_decision_values,
    plot_training_curves,
    read_metrics,
    smooth,
    training_curves_figure,
)
from modqn.runner import METRIC_COLUMNS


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
