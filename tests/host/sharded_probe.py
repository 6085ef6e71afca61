"""Started by tests/host/test_sharding.py with two forced host devices (not a test file): the
smoke preset's MODQN-DV and MODQN, 2 seeds each, trained as one program over both devices, to
half and then resumed to the end. Prints one JSON line of what the test checks."""

import dataclasses
import json
import sys
from pathlib import Path

import jax

from modqn.config import Config
from modqn.host import collector
from modqn.host.runner import Job, train_runs
from modqn.host.sharding import member_mesh

SEEDS = 2


def variant(config: Config, dv: bool, total: int) -> Config:
    return config.replace(
        train=dataclasses.replace(config.train, decision_values=dv, total_steps=total)
    )


def main(out: Path) -> None:
    config = Config.smoke()
    total = config.train.total_steps
    jobs = [
        Job(name, variant(config, dv, total // 2), out / name, SEEDS)
        for name, dv in (("dv", True), ("nodv", False))
    ]
    train_runs(jobs, progress=False)  # half, then resumed: the group trains as one program
    resumed = [
        dataclasses.replace(job, config=variant(job.config, job.name == "dv", total), resume=True)
        for job in jobs
    ]
    train_runs(resumed, progress=False)
    infos = [json.loads((job.out / "run.json").read_text()) for job in jobs]
    probe = {
        "devices": jax.device_count(),
        "mesh": int(member_mesh(2 * SEEDS).devices.size),
        "steps_done": [info["steps_done"] for info in infos],
        "timing": [info["timing"] for info in infos],
    }
    print(json.dumps(probe), flush=True)


if __name__ == "__main__":
    collector.settle()  # as a `modqn` command's process runs
    main(Path(sys.argv[1]))
