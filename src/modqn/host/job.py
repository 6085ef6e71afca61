"""A training run asked for: what `modqn.host.runner.train_runs` trains, in this process or in
a worker (`modqn.host.parallel`)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from modqn.config import Config


@dataclasses.dataclass(frozen=True)
class Job:
    """`seeds` seeds of `config` from seed `seed`, trained into the run folder `out`; `name`
    labels its progress bar and its worker's log; `log` names the backends of its live
    curves (`modqn.host.loggers.BACKENDS`)."""

    name: str
    config: Config
    out: Path
    seeds: int
    seed: int = 0
    resume: bool = False
    force: bool = False
    accept_config_changes: bool = False
    log: tuple[str, ...] = ()

    def to_json(self) -> str:
        return json.dumps(
            {field.name: getattr(self, field.name) for field in dataclasses.fields(self)}
            | {"config": self.config.to_dict(), "out": str(self.out)}
        )

    @classmethod
    def from_json(cls, text: str) -> Job:
        data = json.loads(text)
        return cls(
            **data
            | {
                "config": Config.from_dict(data["config"]),
                "out": Path(data["out"]),
                "log": tuple(data.get("log", ())),
            }
        )
