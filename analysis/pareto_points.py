"""How many points of deep-sea-treasure's known Pareto front a trained run reaches.

python analysis/pareto_points.py RUN [--weights 21] [--episodes 1]

Each run's models play under the weights (1 - a, a) for a on a grid in [0, 1] (the treasure's
and the time's priorities); a model reaches a front point when its undiscounted return
vector equals one of `pareto_front(gamma=1)` (the treasure found, and the steps it took).
"""

from __future__ import annotations

import argparse

import numpy as np

from modqn.evaluation.results import evaluate_runs


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("run")
    parser.add_argument("--weights", type=int, default=21)
    parser.add_argument("--episodes", type=int, default=1)
    args = parser.parse_args()
    import gymnasium
    import mo_gymnasium  # noqa: F401

    front = np.asarray(gymnasium.make("deep-sea-treasure-v0").unwrapped.pareto_front(gamma=1.0))
    a = np.linspace(0.0, 1.0, args.weights)
    sets = np.stack([1.0 - a, a], axis=1)
    result = evaluate_runs([args.run], priority_sets=sets, episodes=args.episodes, json=True)
    per_model = np.asarray(result["per_model"]["dv" if "dv" in result["per_model"] else "nodv"])
    for m, returns in enumerate(per_model):  # [P, 2]
        reached = {
            tuple(point) for point in front for r in returns if np.allclose(r, point, atol=1e-3)
        }
        print(f"model {m}: {len(reached)} of {len(front)} front points reached")
        for (w_t, w_s), r in zip(sets, returns, strict=True):
            print(f"  w = ({w_t:.2f}, {w_s:.2f}): treasure {r[0]:.1f}, time {r[1]:.1f}")


if __name__ == "__main__":
    main()
