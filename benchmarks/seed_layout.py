"""Several seeds in one program, vmapped or one after another (`train.seed_layout`), on CPU
(docs/performance.md, "Seeds in one program").

python benchmarks/seed_layout.py [--seeds 3] [--rounds 2] [--chunks 4]
    The quick preset's training loop past the warm-up (replay memory of 10,000), in two
    processes at once, one pinned to each half of the cores, as the reproduction trains its two
    variants: each round runs vmap on the first half and map on the second, then the other way
    round, then one seed alone in both. Prints environment steps per second per seed (median of
    `--chunks` 400-step chunks) for every process, and per layout the median over rounds.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from modqn.apps.bench.train_bench import pinned_at_once


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--chunks", type=int, default=4)
    args = parser.parse_args()
    seeds, chunks = str(args.seeds), str(args.chunks)
    pairs = ((("vmap", seeds), ("map", seeds)), (("map", seeds), ("vmap", seeds)))
    pairs += ((("vmap", "1"), ("vmap", "1")),)
    rates: dict[str, list[float]] = {"vmap": [], "map": [], "one seed": []}
    for r in range(args.rounds):
        for pair in pairs:
            figures = pinned_at_once("_seeds_loop_worker", [[*p, chunks] for p in pair])
            for (layout, n), rate in zip(pair, figures, strict=True):
                name = "one seed" if n == "1" else layout
                rates[name].append(rate)
                print(f"round {r + 1}: {name:8s} {rate:6.1f} env steps/s per seed", flush=True)
    summary = {name: round(float(np.median(v)), 1) for name, v in rates.items()}
    print(json.dumps({"seeds": args.seeds, "median_env_steps_per_s_per_seed": summary}))


if __name__ == "__main__":
    main()
