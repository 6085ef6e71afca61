"""The quick preset's update (VALID, batch 32) with 0, 1 and 2 modules frozen, interleaved.

python benchmarks/frozen_modules.py [--rounds 15] [--calls 10]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from modqn.apps.bench.train_bench import update_call
from modqn.config import Config

FROZEN = ((), ("rg",), ("ca", "fc"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--calls", type=int, default=10)
    args = parser.parse_args()
    base = Config.quick()
    updates = {}
    for frozen in FROZEN:
        update = update_call(base.replace(train=dataclasses.replace(base.train, frozen=frozen)))
        jax.block_until_ready(update())  # compiled outside the timing
        updates[frozen] = update
    times: dict[tuple, list[float]] = {frozen: [] for frozen in FROZEN}
    for _ in range(args.rounds):
        for frozen, update in updates.items():
            started = time.perf_counter()
            for _ in range(args.calls):
                out = update()
            jax.block_until_ready(out)
            times[frozen].append((time.perf_counter() - started) / args.calls * 1e3)
    for frozen, ms in times.items():
        print(f"frozen {frozen or '()'}: min {min(ms):.2f} ms, median {np.median(ms):.2f} ms")


if __name__ == "__main__":
    main()
