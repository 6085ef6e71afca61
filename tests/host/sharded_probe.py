"""Started by tests/host/test_sharding.py with two forced host devices (not a test file): the
smoke preset's MODQN-DV and MODQN, 2 seeds each, trained as one program over both devices, to
half and then resumed to the end; the same seeds trained one at a time on one device; both
evaluated. Prints one JSON line of what the test compares."""

import dataclasses
import json
import sys
from pathlib import Path

import jax
import numpy as np

from modqn.config import Config
from modqn.evaluation.results import evaluate_loaded
from modqn.host.checkpoint import load_run
from modqn.host.metrics import read_metrics
from modqn.host.runner import Job, train_run, train_runs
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
        Job(name, variant(config, dv, total // 2), out / "group" / name, SEEDS)
        for name, dv in (("dv", True), ("nodv", False))
    ]
    train_runs(jobs, progress=False)  # half, then resumed: the group trains as one program
    resumed = [
        dataclasses.replace(job, config=variant(job.config, job.name == "dv", total), resume=True)
        for job in jobs
    ]
    train_runs(resumed, progress=False)
    same_params, same_metrics = True, True
    # One seed of each variant, each at another place of its device's share, trained alone.
    for job, seed in zip(resumed, (0, 1), strict=True):
        alone_out = train_run(job.config, out / "alone" / job.name, 1, seed, progress=False)
        alone, group = load_run(alone_out, "last"), load_run(job.out, "last")
        mine = jax.tree.map(lambda x, s=seed: np.asarray(x[s : s + 1]), group.params)
        same_params &= all(
            np.array_equal(a, np.asarray(b))
            for a, b in zip(jax.tree.leaves(mine), jax.tree.leaves(alone.params), strict=True)
        )
        rows = [r for r in read_metrics(job.out / "metrics.csv") if r["seed"] == str(seed)]
        same_metrics &= bool(rows) and read_metrics(alone_out / "metrics.csv") == rows
    runs = [load_run(job.out, "best") for job in resumed]
    returns = [r.returns.tolist() for r in evaluate_loaded(runs, np.ones((1, 3)), episodes=2)]
    print(
        json.dumps(
            {
                "devices": jax.device_count(),
                "mesh": int(member_mesh(2 * SEEDS).devices.size),
                "same_params": bool(same_params),
                "same_metrics": bool(same_metrics),
                "steps_done": [
                    json.loads((j.out / "run.json").read_text())["steps_done"] for j in jobs
                ],
                "returns": returns,
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main(Path(sys.argv[1]))
