"""metrics.csv: one row per finished training episode, written atomically on resume, and the
reference's model selection over its recent totals."""

from __future__ import annotations

import csv
import io
import os
import warnings
from pathlib import Path

import numpy as np

from modqn.agent.loop import StepMetrics
from modqn.host import checkpoint as ckpt


def metric_columns(objectives: tuple[str, ...]) -> list[str]:
    """metrics.csv's columns: each objective's return and mean decision value per episode."""
    return (
        ["seed", "episode", "env_step"]
        + [f"ret_{o}" for o in objectives]
        + ["total", "length"]
        + [f"d_{o}" for o in objectives]
    )


def episode_rows(metrics: StepMetrics, t0: int, num_envs: int, seeds: list[int], counts: list[int]):
    """CSV rows of the episodes finished in one chunk ([S, T, N] metrics from the device)."""
    done = np.asarray(metrics.done)
    rets = np.asarray(metrics.episode_return)
    lengths = np.asarray(metrics.episode_length)
    dvs = np.asarray(metrics.mean_decision_value)
    rows = []
    for s, seed in enumerate(seeds):
        for t_index, env_index in zip(*np.nonzero(done[s]), strict=True):
            counts[s] += 1
            ret = rets[s, t_index, env_index]
            rows.append(
                [seed, counts[s], t0 + (t_index + 1) * num_envs]
                + [round(float(r), 4) for r in ret]
                + [round(float(ret.sum()), 4), int(lengths[s, t_index, env_index])]
                + [round(float(d), 4) for d in dvs[s, t_index, env_index]]
            )
    return rows


def read_metrics(path: Path) -> list[dict]:
    if not Path(path).exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _is_complete(row: dict, columns: list[str]) -> bool:
    """Whether a metrics.csv row has every column, each a number."""
    if None in row or set(row) != set(columns):
        return False
    try:
        [float(row[c]) for c in columns]
    except (TypeError, ValueError):
        return False
    return True


def _truncate_metrics(path: Path, step: int, columns: list[str]) -> list[dict]:
    """Drop rows written after the checkpoint being resumed (they will be replayed). A last row
    cut short (the process stopped while writing it: rows are written before the chunk's
    checkpoint) is dropped, and said; a malformed row before it is an error naming its line."""
    if not Path(path).exists():
        if step > 0:
            warnings.warn(
                f"{path} is missing: a new one begins, with the episodes from step {step} on",
                ckpt.RunWarning,
                stacklevel=3,
            )
        rows = []
    else:
        rows = read_metrics(path)
    for index, row in enumerate(rows):
        if not _is_complete(row, columns):
            line = index + 2  # after the header, counted from 1
            if index < len(rows) - 1:
                raise ckpt.RunError(f"{path}: line {line} is malformed; mend or remove it")
            warnings.warn(
                f"{path}: its last line ({line}) is cut short and dropped",
                ckpt.RunWarning,
                stacklevel=3,
            )
            rows = rows[:index]
    rows = [r for r in rows if int(r["env_step"]) <= step]
    text = _metrics_text(rows, columns)
    if Path(path).exists():
        original = Path(path).read_bytes()
        if original != text:  # rows past the checkpoint, or a cut line: kept, not deleted
            aside = _set_aside_path(Path(path).parent, "metrics", ".csv")
            ckpt.write_atomic(aside, original)
            warnings.warn(
                f"resuming from step {step}: {path} as it was (with rows past that step, "
                f"which training writes again, or a line cut short) is moved to {aside}",
                ckpt.RunWarning,
                stacklevel=3,
            )
    ckpt.write_atomic(path, text)
    return rows


def _metrics_text(rows: list[dict], columns: list[str]) -> bytes:
    """metrics.csv's bytes: the header and `rows` (dicts of `columns`)."""
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer)
    writer.writerow(columns)
    writer.writerows([[r[c] for c in columns] for r in rows])
    return buffer.getvalue().encode()


def _set_aside_path(run_dir: Path, stem: str, suffix: str) -> Path:
    """A new path in `run_dir/set_aside` for a file set aside: `stem` + `suffix`, or with
    .1, .2, ... before the suffix when an earlier resume set one aside already."""
    folder = ckpt.make_folder(run_dir / "set_aside", "set_aside")
    target, n = folder / f"{stem}{suffix}", 1
    while target.exists():
        target, n = folder / f"{stem}.{n}{suffix}", n + 1
    return target


def _append_metrics(path: Path, rows: list[list]) -> None:
    """Append rows to metrics.csv, flushed to disk before the chunk's checkpoint is saved. A
    crash while appending can cut the last line short only; a resume drops it (and sets the
    file as it was aside)."""
    with open(path, "a", newline="") as f:
        csv.writer(f).writerows(rows)
        f.flush()
        os.fsync(f.fileno())


def select_best(recent: list[list[float]], best_score: list[float], window: int):
    """The reference's model selection, per seed: keep params whose mean total over the last
    `window` episodes beats the best so far. Until a seed has played `window` episodes its
    latest params stand in. Returns (which seeds take the current params, new best scores)."""
    take, scores = [], []
    for totals, best in zip(recent, best_score, strict=True):
        full = len(totals) >= window
        better = full and float(np.mean(totals)) > best
        take.append(better or not full)
        scores.append(float(np.mean(totals)) if better else best)
    return np.array(take), scores


def _recent_totals(rows: list[dict], seeds: list[int], window: int) -> list[list[float]]:
    return [[float(r["total"]) for r in rows if int(r["seed"]) == s][-window:] for s in seeds]
