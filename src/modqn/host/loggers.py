"""Live training curves: the logger protocol, and its backends (TensorBoard, Weights & Biases)
that `--log NAME` picks."""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import secrets
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Protocol

from modqn.config import ConfigError


class Logger(Protocol):
    """Where a run's curves go live: one series per seed and name, the seed's environment
    step as the x-axis. Several values of a name may share a step (episodes of different
    environments ending together)."""

    def log(self, seed: int, step: int, values: Mapping[str, float]) -> None: ...

    def flush(self) -> None:
        """Hand what was logged to the backend's files (after each chunk)."""

    def close(self) -> None: ...


@dataclasses.dataclass(frozen=True)
class LogTarget:
    """What a backend opens a run's logger from. `resume_step`: on a resumed run, the step from
    which the run logs again (what the backend holds past it is superseded); `logged_step`:
    the step up to which an earlier call logged to this backend (0: none)."""

    folder: Path
    name: str
    seeds: tuple[int, ...]
    config: dict
    resume_step: int | None = None
    logged_step: int = 0


class TensorBoardLogger:
    """TensorBoard event files (tensorboardX, no TensorFlow) in FOLDER/logs/tensorboard, one
    TensorBoard run per seed (seed_<s>). A resumed run writes on from `resume_step`: the events
    an earlier call wrote past it are purged when TensorBoard reads the files (`purge_step`)."""

    def __init__(self, target: LogTarget):
        from tensorboardX import SummaryWriter

        root = target.folder / "logs" / "tensorboard"
        purge = None if target.resume_step is None else target.resume_step + 1
        self.writers = {
            s: SummaryWriter(str(root / f"seed_{s}"), purge_step=purge, flush_secs=60)
            for s in target.seeds
        }

    def log(self, seed: int, step: int, values: Mapping[str, float]) -> None:
        writer = self.writers[seed]
        for name, value in values.items():
            writer.add_scalar(name, value, global_step=step)

    def flush(self) -> None:
        for writer in self.writers.values():
            writer.flush()

    def close(self) -> None:
        for writer in self.writers.values():
            writer.close()


class WandbLogger:
    """A Weights & Biases run per seed, named NAME/seed_<s> and grouped by the run folder's
    name NAME, with `env_step` as every chart's x-axis; its files in FOLDER/logs/wandb. The
    project is $WANDB_PROJECT (default modqn), the group $WANDB_RUN_GROUP where set;
    WANDB_MODE=offline logs with no network (`wandb sync` uploads later).

    A resumed run continues the same W&B runs: FOLDER/logs/wandb_ids.json keeps each seed's
    run id and how many rows it has logged, W&B's own step, which goes on from there (an
    offline call cannot ask the server where a run stands). W&B cannot take values back:
    steps up to `logged_step` are not logged again."""

    def __init__(self, target: LogTarget):
        import wandb

        directory = target.folder / "logs"  # W&B writes into its folder wandb there
        directory.mkdir(parents=True, exist_ok=True)
        self.path = directory / "wandb_ids.json"
        kept = json.loads(self.path.read_text()) if self.path.exists() else {}
        self.ids = kept.get("ids", {})
        self.rows = {int(s): n for s, n in kept.get("rows", {}).items()}
        self.skip_through = target.logged_step
        self.runs = {}
        for s in target.seeds:
            run = wandb.init(
                project=os.environ.get("WANDB_PROJECT") or "modqn",
                dir=str(directory),
                id=self.ids.setdefault(str(s), secrets.token_hex(4)),
                name=f"{target.name}/seed_{s}",
                group=os.environ.get("WANDB_RUN_GROUP") or target.name,
                config=target.config | {"seed": s},
                resume="allow",
                reinit="create_new",
                settings=wandb.Settings(console="off", silent=True),
            )
            run.define_metric("env_step")
            run.define_metric("*", step_metric="env_step")
            self.runs[s] = run
            self.rows.setdefault(s, 0)
        self.flush()

    def log(self, seed: int, step: int, values: Mapping[str, float]) -> None:
        if step > self.skip_through:
            self.runs[seed].log({"env_step": step, **values}, step=self.rows[seed])
            self.rows[seed] += 1

    def flush(self) -> None:
        """W&B's service writes each row as it receives it; the rows' count is kept."""
        rows = {str(s): n for s, n in self.rows.items()}
        self.path.write_text(json.dumps({"ids": self.ids, "rows": rows}))

    def close(self) -> None:
        for run in self.runs.values():
            run.finish()


@dataclasses.dataclass(frozen=True)
class Backend:
    """A `--log` backend: its logger, the module it imports, and the extra installing it."""

    open: Callable[[LogTarget], Logger]
    module: str
    extra: str


BACKENDS: dict[str, Backend] = {
    "tensorboard": Backend(TensorBoardLogger, "tensorboardX", "tensorboard"),
    "wandb": Backend(WandbLogger, "wandb", "wandb"),
}
"""`--log NAME`'s backends; another is a class with `log`, `flush` and `close`, and a line here."""


def check_backends(names: tuple[str, ...]) -> None:
    """Fail before any work on an unknown backend, one named twice, or one whose package is
    not installed (naming the extra that installs it)."""
    for name in names:
        if name not in BACKENDS:
            raise ConfigError(f"--log: unknown backend {name!r} (one of {', '.join(BACKENDS)})")
        backend = BACKENDS[name]
        try:
            importlib.import_module(backend.module)
        except ImportError as error:
            raise ConfigError(
                f"--log {name} needs the {backend.module} package, which is not installed: "
                f"pip install 'modqn[{backend.extra}]'"
            ) from error
    if len(set(names)) < len(names):
        raise ConfigError(f"--log: a backend is named twice in {' '.join(names)}")
