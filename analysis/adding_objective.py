"""Adding an objective to a trained agent (docs/results.md, "Adding an objective"): evaluate
the experiment's runs on the shared evaluation layouts, print its table as markdown, and
plot its training curves.

python analysis/adding_objective.py ROOT [--joint RUN_DIR] [--figure PATH] [--episodes N]

ROOT holds the runs that docs/results.md's commands train: `ca-fc` (step 1: no recharging
module), `plus-rg-100k` (step 2: a fresh recharging module added to step 1's frozen ones, a
copy of `plus-rg` taken before step 3) and `plus-rg` (step 3: step 2 continued to 200,000
steps). `--joint` adds a run whose three modules were trained together, as a reference.
Every row is the mean over seeds of the mean per-episode return, as in the paper's tables.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from modqn.envs.cleaner.constants import OBJECTIVE_SHORT
from modqn.evaluation.plots import plot_training_curves
from modqn.evaluation.results import evaluate_loaded
from modqn.evaluation.rollouts import random_baseline
from modqn.host.checkpoint import load_run

# (run folder under ROOT or "joint", its row label, the priority sets it plays).
AGENTS = (
    ("joint", "jointly trained", ((1, 1, 1), (1, 1, 0), (0, 0, 1))),
    ("ca-fc", "1. ca and fc only", ((1, 1, 0),)),
    ("plus-rg-100k", "2. rg added, 100,000 steps", ((1, 1, 1), (1, 1, 0), (0, 0, 1))),
    ("plus-rg", "3. rg added, 200,000 steps", ((1, 1, 1), (0, 0, 1), (0.5, 0.3, 0.2))),
)


def _row(label: str, priorities, per_objective: np.ndarray) -> str:
    """A markdown row: per_objective [O] mean per-episode returns."""
    p = "" if priorities is None else "(" + ", ".join(f"{x:g}" for x in priorities) + ")"
    cells = " | ".join(f"{x:.1f}" for x in [*per_objective, per_objective.sum()])
    return f"| {label} | {p} | {cells} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path)
    parser.add_argument("--joint", type=Path, default=None)
    parser.add_argument("--figure", type=Path, default=None)
    parser.add_argument("--episodes", type=int, default=None)
    args = parser.parse_args()

    folders = {name: args.root / name for name, _, _ in AGENTS if name != "joint"}
    if args.joint is not None:
        folders["joint"] = args.joint
    missing = [str(path) for path in folders.values() if not path.is_dir()]
    if missing:
        parser.error(f"no run folder at {', '.join(missing)}")

    header = " | ".join([*OBJECTIVE_SHORT, "total"])
    print(f"| agent | priorities | {header} |")
    print("|---|---|" + "---|" * (len(OBJECTIVE_SHORT) + 1))
    first = None
    for name, label, sets in AGENTS:
        if name not in folders:
            continue
        run = load_run(folders[name])
        first = first or run
        if run.config.eval != first.config.eval:
            parser.error(f"{run.path} and {first.path} differ in their eval settings")
        (result,) = evaluate_loaded([run], np.array(sets, float), args.episodes)
        means = result.mean_returns()[0]  # [S, P, O]
        for i, priorities in enumerate(sets):
            print(_row(label, priorities, means[:, i].mean(axis=0)))
    cfg = first.config
    random = random_baseline(
        cfg.network,
        args.episodes or cfg.eval.episodes,
        cfg.eval.seed,
        cfg.eval.max_steps,
        cfg.env,
    )
    print(_row("uniformly random policy", None, random.mean_returns()[0, 0, 0]))

    if args.figure is not None:
        curves = {
            "1. ca and fc only": [folders["ca-fc"] / "metrics.csv"],
            "2. and 3. rg added": [folders["plus-rg"] / "metrics.csv"],
        }
        print(f"\nwrote {plot_training_curves(curves, args.figure)}")


if __name__ == "__main__":
    main()
