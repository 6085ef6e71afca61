"""A run folder's live curves: each finished episode's and each chunk's values, sent to the
`--log` backends (`modqn.host.loggers`), and the step each backend's log has reached, so that
a resumed run continues the same logs without logging a step twice."""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np

from modqn.agent.learner import LOSS_NAMES
from modqn.agent.loop import linear_epsilon
from modqn.host import checkpoint as ckpt
from modqn.host.loggers import BACKENDS, LogTarget
from modqn.host.run_folder import RunFolder

ALGORITHMS = {"dv": "MODQN-DV", "nodv": "MODQN"}
"""Each variant's name in a W&B run's config (`algorithm`), beside the comparison's baselines."""

LOGGED_STEPS = "logged_steps.json"
"""In FOLDER/logs: backend name -> the environment step up to which it holds the run's values."""


def episode_values(row: dict, objectives: Sequence[str]) -> dict[str, float]:
    """A metrics.csv row's values, as logged at its `env_step`: each objective's return, the
    total, the length and each mean decision value."""
    values = {f"episode/ret_{o}": float(row[f"ret_{o}"]) for o in objectives}
    values["episode/total"] = float(row["total"])
    values["episode/length"] = float(row["length"])
    values |= {f"episode/d_{o}": float(row[f"d_{o}"]) for o in objectives}
    return values


def loss_values(
    losses: np.ndarray, objectives: Sequence[str], learns_decision_values: bool
) -> dict[str, float]:
    """One seed's losses at a chunk's end ([3, O], `Trainer.losses`): each objective's L^Q,
    L^D and L^d, and `train/loss`, the loss that training minimises (section "Learning"):
    the sum of them all, or of the L^Q alone for a variant that learns no decision values."""
    values = {
        f"train/{name}_{o}": float(losses[i, j])
        for i, name in enumerate(LOSS_NAMES)
        for j, o in enumerate(objectives)
    }
    values["train/loss"] = float(losses.sum() if learns_decision_values else losses[0].sum())
    return values


class LiveLog:
    """The `--log` backends of one run folder being trained. Opening it on a resumed run logs
    the episodes of metrics.csv that a backend does not hold yet (a stop between a chunk's
    checkpoint and its logging, or a backend new to the run)."""

    def __init__(self, folder: RunFolder, names: Sequence[str], objectives: Sequence[str]):
        out = folder.job.out
        self.folder, self.objectives = folder, tuple(objectives)
        self.path = out / "logs" / LOGGED_STEPS
        logged = json.loads(self.path.read_text()) if self.path.exists() else {}
        self.loggers, starts = {}, {}
        variant = "dv" if folder.job.config.train.decision_values else "nodv"
        for name in names:
            held = int(logged.get(name, 0))
            start = min(held, folder.step) if folder.resuming else 0
            target = LogTarget(
                out,
                folder.job.name,
                tuple(folder.seed_ids),
                folder.job.config.to_dict()
                | {"variant": variant, "algorithm": ALGORITHMS[variant]},
                resume_step=start if folder.resuming else None,
                logged_step=held if folder.resuming else 0,
            )
            self.loggers[name], starts[name] = BACKENDS[name].open(target), start
        for name, logger in self.loggers.items():
            for row in folder.rows:
                if int(row["env_step"]) > starts[name]:
                    logger.log(int(row["seed"]), int(row["env_step"]), self._episode(row))
        self._flushed(folder.step)

    def _episode(self, row: dict) -> dict[str, float]:
        return episode_values(row, self.objectives)

    def log_chunk(
        self, step: int, rows: list[dict], losses: np.ndarray | None, steps_per_s: float
    ) -> None:
        """A chunk ending at `step`: its episodes (metrics.csv's `rows`), then per seed its
        losses at the end ([S, 3, O]), epsilon, steps per second, and model selection's score
        of the recent episodes and best score so far."""
        config = self.folder.job.config
        window = config.train.best_window
        epsilon = float(linear_epsilon(config, step))
        for logger in self.loggers.values():
            for row in rows:
                logger.log(int(row["seed"]), int(row["env_step"]), self._episode(row))
            for i, seed in enumerate(self.folder.seed_ids):
                values = {"train/epsilon": epsilon, "train/steps_per_s": steps_per_s}
                if losses is not None:
                    values |= loss_values(
                        losses[i], self.objectives, config.train.learns_decision_values
                    )
                totals = [float(r["total"]) for r in self.folder.rows if int(r["seed"]) == seed]
                if len(totals) >= window:
                    values["selection/recent_total"] = float(np.mean(totals[-window:]))
                if np.isfinite(self.folder.best_score[i]):
                    values["selection/best_total"] = float(self.folder.best_score[i])
                logger.log(seed, step, values)
        self._flushed(step)

    def _flushed(self, step: int) -> None:
        """Flush every backend, then say that each holds the run's values up to `step`."""
        for logger in self.loggers.values():
            logger.flush()
        if self.loggers:
            logged = json.loads(self.path.read_text()) if self.path.exists() else {}
            ckpt.write_json_atomic(self.path, logged | dict.fromkeys(self.loggers, step))

    def close(self) -> None:
        for logger in self.loggers.values():
            logger.close()
