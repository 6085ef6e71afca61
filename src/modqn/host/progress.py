"""The training progress bar (rich): steps per second and the recent returns of each objective."""

from __future__ import annotations

import numpy as np


class TrainProgress:
    """Rich progress bars, one per labelled run, with steps/s and recent per-objective returns
    (or nothing when disabled)."""

    def __init__(
        self, enabled: bool, runs: dict[str, tuple[int, int]], objectives: tuple[str, ...] = ()
    ):
        """`runs`: label -> (total steps, steps already done); `objectives`: the short names
        whose recent returns the bar shows."""
        self.enabled, self.objectives = enabled, objectives
        if not enabled:
            return
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"),
        )
        self.progress.start()
        self.tasks = {
            label: self.progress.add_task(label, total=total, completed=done, info="compiling")
            for label, (total, done) in runs.items()
        }

    def advance(self, label: str, steps: int, steps_per_s: float, rows: list[dict]) -> None:
        if not self.enabled:
            return
        recent = rows[-20:]
        parts = [f"{steps_per_s:,.0f} steps/s"]
        if recent:
            for o in self.objectives:
                parts.append(f"{o} {np.mean([float(r[f'ret_{o}']) for r in recent]):.1f}")
            parts.append(f"episodes {len(rows)}")
        self.progress.update(self.tasks[label], advance=steps, info="  ".join(parts))

    def close(self) -> None:
        if self.enabled:
            self.progress.stop()
