"""Trained runs and the random policy, evaluated with another episode length than their own.

python analysis/evaluation_length.py RUN_DIR [RUN_DIR ...] --max-steps 2000 [--priorities 0,0,1]

Each run's config fixes the length of its evaluation episodes (`eval.max_steps`: the quick
preset's 1,000, the paper's 2,000). This plays every seed of each run (its best checkpoint)
under the given priorities on the same shared layouts, with episodes of at most `--max-steps`
steps, and the uniformly random policy beside them. An agent that never charges is empty at
step 1,000 whatever the limit, so the limit says whether the agents that do charge keep ahead
of the random policy over the paper's longer episodes.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from modqn.config import check_priorities
from modqn.envs.cleaner.constants import OBJECTIVE_SHORT
from modqn.evaluation.results import evaluate_loaded, random_policy_returns
from modqn.host.checkpoint import load_run


def with_max_steps(run, max_steps: int):
    """The loaded run with evaluation episodes of at most `max_steps` steps."""
    evaluation = dataclasses.replace(run.config.eval, max_steps=max_steps)
    return dataclasses.replace(run, config=dataclasses.replace(run.config, eval=evaluation))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--max-steps", type=int, required=True)
    parser.add_argument("--priorities", default="0,0,1")
    parser.add_argument("--episodes", type=int, default=None)
    args = parser.parse_args()
    priorities = check_priorities(
        [float(p) for p in args.priorities.split(",")], "--priorities", OBJECTIVE_SHORT
    )
    runs = [with_max_steps(load_run(path), args.max_steps) for path in args.runs]
    results = evaluate_loaded(runs, np.array([priorities]), args.episodes)
    for run, result in zip(runs, results, strict=True):
        per_seed = result.returns[0, :, 0].mean(axis=1)  # [S, O]
        columns = []
        for j, name in enumerate(OBJECTIVE_SHORT):
            seeds = " / ".join(f"{x:.1f}" for x in per_seed[:, j])
            columns.append(f"{name} {seeds} (mean {per_seed[:, j].mean():.1f})")
        print(f"{run.path} ({run.variant}), seeds {list(run.seeds)}: {'; '.join(columns)}")
    episodes = int(result.returns.shape[3])
    random = random_policy_returns(runs[0].config, episodes)
    names = (*OBJECTIVE_SHORT, "total")
    figures = "; ".join(f"{name} {x:.1f}" for name, x in zip(names, random, strict=True))
    print(f"random policy: {figures} ({episodes} episodes of at most {args.max_steps} steps)")


if __name__ == "__main__":
    main()
