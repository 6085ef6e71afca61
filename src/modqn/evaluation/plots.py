"""Figures: training curves (sum of rewards per episode), decision values in an episode, and
each objective's return under the priority sets (ours beside the paper's)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

VARIANT_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown")
OBJECTIVE_COLOURS = ("red", "green", "blue", "orange", "purple", "brown")  # Cleaner's first three
"""Objective i's colour (cycled): Cleaner's ca, fc, rg as the video's bars."""


def _objective_names(count: int, names) -> tuple[str, ...]:
    return tuple(names) if names is not None else tuple(f"r{i}" for i in range(count))


def _colour(i: int) -> str:
    return OBJECTIVE_COLOURS[i % len(OBJECTIVE_COLOURS)]


def read_metrics(path: Path) -> dict[int, np.ndarray]:
    """metrics.csv -> {seed: total reward per episode, in episode order}."""
    by_seed: dict[int, list[tuple[int, float]]] = {}
    with open(path, newline="") as handle:
        for row in csv.DictReader(handle):
            by_seed.setdefault(int(row["seed"]), []).append(
                (int(row["episode"]), float(row["total"]))
            )
    return {s: np.array([v for _, v in sorted(rows)]) for s, rows in sorted(by_seed.items())}


def smooth(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average; the first points average what there is so far."""
    values = np.asarray(values, dtype=np.float64)
    if len(values) == 0:
        return values
    window = max(1, int(window))
    cumsum = np.concatenate([[0.0], np.cumsum(values)])
    stop = np.arange(1, len(values) + 1)
    begin = np.maximum(0, stop - window)
    return (cumsum[stop] - cumsum[begin]) / (stop - begin)


def plot_training_curves(runs: dict[str, list[Path]], out: Path, smoothing: int = 100) -> Path:
    """`training_curves_figure`, written to `out`."""
    return _save(training_curves_figure(runs, smoothing), out)


def training_curves_figure(runs: dict[str, list[Path]], smoothing: int = 100):
    """Smoothed sum of rewards per episode, one line per run and seed, one colour per label
    (runs: label -> metrics.csv paths)."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    plotted = 0
    for k, (label, paths) in enumerate(runs.items()):
        colour = VARIANT_COLOURS[k % len(VARIANT_COLOURS)]
        first = True
        for path in paths:
            for _, totals in read_metrics(Path(path)).items():
                if len(totals) == 0:
                    continue
                ax.plot(
                    np.arange(1, len(totals) + 1),
                    smooth(totals, smoothing),
                    color=colour,
                    alpha=0.7,
                    lw=1,
                    label=label if first else None,
                )
                first, plotted = False, plotted + 1
    if plotted == 0:
        plt.close(fig)
        raise ValueError("plot_training_curves: no episodes in the given metrics files")
    ax.set_xlabel("episode")
    ax.set_ylabel(f"sum of rewards (moving average over {smoothing} episodes)")
    ax.set_title("Training: sum of rewards of all objectives per episode")
    ax.grid(alpha=0.3)
    ax.legend()
    return fig


def plot_decision_values(trace, out: Path, title: str | None = None, names=None) -> Path:
    """`decision_values_figure`, written to `out`."""
    return _save(decision_values_figure(trace, title, names), out)


def decision_values_figure(trace, title: str | None = None, names=None):
    """Each objective's scaled decision value d_i along an episode (trace: an
    `evaluation.Trace`), one panel per objective (`names`: the env's objective names);
    markers where r_i != 0."""
    d = np.asarray(trace.decision_values)
    rewards = np.asarray(trace.rewards)
    steps = np.arange(len(d))
    names = _objective_names(d.shape[1], names)
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2 * len(names)), sharex=True)
    axes = np.atleast_1d(axes)
    for i, (ax, name) in enumerate(zip(axes, names, strict=True)):
        colour = _colour(i)
        ax.plot(steps, d[:, i], color=colour, lw=1, label=f"d ({name})")
        hits = np.flatnonzero(rewards[:, i] != 0)
        ax.scatter(
            hits,
            d[hits, i],
            s=10,
            color="black",
            zorder=3,
            label=f"reward != 0 ({len(hits)} steps)",
        )
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel("d")
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("step")
    p = ", ".join(f"{x:g}" for x in np.asarray(trace.priorities))
    fig.suptitle(title or f"Scaled decision values along one evaluation episode (p = {p})")
    return fig


def plot_priority_sets(
    per_model: dict[str, np.ndarray],
    priority_sets: np.ndarray,
    out: Path,
    paper: dict[str, np.ndarray] | None = None,
    random=None,
    objectives=None,
) -> Path:
    """`priority_sets_figure`, written to `out`."""
    return _save(priority_sets_figure(per_model, priority_sets, paper, random, objectives), out)


def priority_sets_figure(
    per_model: dict[str, np.ndarray],
    priority_sets: np.ndarray,
    paper: dict[str, np.ndarray] | None = None,
    random=None,
    objectives=None,
):
    """One panel per objective (`objectives`: the env's short names) and one for the total: each
    variant's mean per-episode return under each priority set as a bar (per_model: label -> [M,
    P, O] per-model means; the bar is the mean over models, its error bar their standard
    deviation), the paper's figure for the same label as a diamond on the bar (paper: label ->
    [P, 4] with the total), and a uniformly random policy's return as a dashed line (random: one
    per objective[, total])."""
    sets = np.asarray(priority_sets)
    objectives = _objective_names(sets.shape[1], objectives)
    names = [*objectives, "total"]
    fig, axes = plt.subplots(len(names), 1, figsize=(12, 10), sharex=True)
    x = np.arange(len(sets))
    width = 0.8 / max(1, len(per_model))
    for k, (label, models) in enumerate(per_model.items()):
        models = np.asarray(models)
        values = np.concatenate([models, models.sum(axis=-1, keepdims=True)], axis=-1)
        offset = (k - (len(per_model) - 1) / 2) * width
        colour = VARIANT_COLOURS[k % len(VARIANT_COLOURS)]
        for j, ax in enumerate(axes):
            ax.bar(
                x + offset,
                values[:, :, j].mean(axis=0),
                width,
                yerr=values[:, :, j].std(axis=0),
                color=colour,
                alpha=0.8,
                capsize=2,
                ecolor="0.35",
                label=f"{label} ({len(models)} models)",
            )
            if paper is not None and label in paper:
                ax.scatter(
                    x + offset,
                    np.asarray(paper[label])[:, j],
                    marker="D",
                    s=22,
                    facecolor="white",
                    edgecolor="black",
                    zorder=3,
                    label="the paper's figure" if k == 0 else None,
                )
    for j, (ax, name) in enumerate(zip(axes, names, strict=True)):
        if random is not None and j < len(random):
            ax.axhline(random[j], color="grey", ls="--", lw=1, label="uniformly random policy")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    axes[-1].set_xticks(x, [", ".join(f"{v:g}" for v in p) for p in sets], rotation=30)
    axes[-1].set_xlabel(f"priorities ({', '.join(objectives)})")
    fig.suptitle("Mean per-episode return of each objective under each priority set")
    return fig


def _save(fig, out: Path) -> Path:
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # Drawn into memory and written atomically: a crash never leaves half an image.
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=120, format=out.suffix.lstrip(".").lower() or None)
    plt.close(fig)
    from modqn.host.checkpoint import write_atomic

    write_atomic(out, buffer.getvalue())
    return out
