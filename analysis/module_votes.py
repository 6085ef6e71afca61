"""Each module's vote along greedy evaluation episodes: how often the executed action is the
one the module ranks first, how far apart its Q-values are, and its decision value.

python analysis/module_votes.py RUN_DIR [RUN_DIR ...] [--episodes 2] [--priorities 1,1,1]

Scaling each module's Q-vector to [0, 1] (section "Combining Q-values") gives every module a
full vote, however close its Q-values are; the decision values (section "Decision Value")
weigh the votes by state. Per seed of each run (its best checkpoint) and per episode of the
shared evaluation layouts: the share of each action among the executed ones (0 turns
clockwise, 1 keeps the heading, 2 turns anticlockwise; every action moves the agent);
per module, the share of steps where it ranks the executed action first ("agrees"), the share
of its first choices per action, the median of max_a Q - min_a Q over the episode's steps
(the vote's size before scaling) and the median scaled decision value d (MODQN acts with
every d = 1; its d heads are trained but not used).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.networks import make_network
from modqn.agent.scalarization import scale_q
from modqn.config import check_priorities
from modqn.envs.cleaner.constants import NUM_ACTIONS, OBJECTIVE_SHORT
from modqn.evaluation.video import run_trace
from modqn.host.checkpoint import load_run


def _shares(indices: np.ndarray) -> str:
    shares = np.bincount(indices, minlength=NUM_ACTIONS) / len(indices)
    return " / ".join(f"{s:.2f}" for s in shares)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--priorities", default="1,1,1")
    parser.add_argument("--which", choices=("best", "last"), default="best")
    args = parser.parse_args()
    priorities = check_priorities([float(x) for x in args.priorities.split(",")])
    scale = jax.jit(jax.vmap(jax.vmap(scale_q)))  # [O, T, A]
    for path in args.runs:
        run = load_run(path, which=args.which)
        apply = jax.jit(make_network(run.config.network, run.spec).apply)
        d_used = "" if run.config.train.decision_values else " (not used)"
        for index, seed in enumerate(run.seeds):
            params = jax.tree.map(lambda x, i=index: x[i], run.params)
            for episode in range(args.episodes):
                trace = run_trace(run, priorities, seed_index=index, episode=episode)
                out = apply(params, jnp.asarray(trace.observations))
                q = np.asarray(out.q)  # [O, T, A]
                first = np.asarray(scale(out.q)).argmax(-1)  # [O, T]
                d = np.asarray(out.scaled_decision_value)  # [O, T]
                returns = ", ".join(
                    f"{o} {r:.1f}"
                    for o, r in zip(OBJECTIVE_SHORT, trace.rewards.sum(0), strict=True)
                )
                print(
                    f"{path} ({run.variant}), seed {seed}, episode {episode}: {returns}; "
                    f"actions clockwise / straight / anticlockwise {_shares(trace.actions)}"
                )
                for i, name in enumerate(OBJECTIVE_SHORT):
                    span = np.median(q[i].max(-1) - q[i].min(-1))
                    print(
                        f"  {name}: agrees {np.mean(first[i] == trace.actions):.2f}, "
                        f"first choices {_shares(first[i])}, median Q span {span:.3f}, "
                        f"median d {np.median(d[i]):.2f}{d_used}"
                    )


if __name__ == "__main__":
    main()
