"""Cleaner's speed with observations rendered: batched JAX steps/s and Gymnasium steps/s."""

import argparse

from modqn.apps.bench.env_bench import DEFAULT_BATCH_SIZES, run_env_bench

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=list(DEFAULT_BATCH_SIZES))
    parser.add_argument("--steps", type=int, default=200, help="scan length of one timed rollout")
    parser.add_argument("--gym-steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=3, help="timed rollouts; the best counts")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    run_env_bench(
        args.batch_sizes, args.steps, json=args.json, gym_steps=args.gym_steps, repeats=args.repeats
    )
