"""The peak memory of a checkpoint's save: leaves of 16 MiB or more saved apart (as modqn saves
them) against every leaf packed into one array per dtype, whose concatenation copies the
replay memory's observations (docs/performance.md, "Checkpoint memory").

python benchmarks/checkpoint_memory.py [--seeds 2] [--replay 100000]
    A tree shaped as the replay memory of `--seeds` seeds of Cleaner (two uint8 observations
    of 50 x 50 per transition, random bytes) plus small leaves, saved once by
    `modqn.host.checkpoint.CheckpointStore` in a fresh process per layout: the peak resident
    memory before and after the save, and the save's seconds.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys

LAYOUTS = ("apart", "packed")


def measure(layout: str, seeds: int, replay: int) -> dict:
    import tempfile
    import time
    from pathlib import Path

    import numpy as np

    import modqn.host.checkpoint as checkpoint

    if layout == "packed":
        checkpoint.LARGE_LEAF_BYTES = None
    # Host arrays, filled a seed at a time, so that making them peaks no higher than holding
    # them (a CPU device's arrays are such host arrays to the save: `np.asarray` of one is a view).
    rng = np.random.default_rng(0)
    state = {
        "obs_tm1": np.empty((seeds, replay, 50, 50, 1), np.uint8),
        "obs_t": np.empty((seeds, replay, 50, 50, 1), np.uint8),
        "reward": np.zeros((seeds, replay, 3), np.float32),
        "step": np.zeros((seeds,), np.int32),
    }
    for name in ("obs_tm1", "obs_t"):
        for seed in range(seeds):
            state[name][seed] = rng.integers(0, 256, state[name].shape[1:], np.uint8)
    params = {"w": np.ones((seeds, 1000), np.float32)}
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    with tempfile.TemporaryDirectory() as folder:
        store = checkpoint.CheckpointStore(Path(folder))
        started = time.perf_counter()
        store.save(1, state, params, params, {"step": 1, "best_score": [0.0], "episodes": [0]})
        seconds = time.perf_counter() - started
        store.close()
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    state_gb = sum(x.nbytes for x in state.values()) / 2**30
    return {
        "layout": layout,
        "state_gib": round(state_gb, 2),
        "peak_before_gib": round(before, 2),
        "peak_after_gib": round(after, 2),
        "seconds": round(seconds, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--replay", type=int, default=100_000)
    parser.add_argument("--layout", choices=LAYOUTS, help=argparse.SUPPRESS)  # one process's
    args = parser.parse_args()
    if args.layout is not None:
        print(json.dumps(measure(args.layout, args.seeds, args.replay)))
        return
    for layout in LAYOUTS:
        command = [sys.executable, __file__, "--layout", layout, "--seeds", str(args.seeds)]
        command += ["--replay", str(args.replay)]
        result = json.loads(subprocess.run(command, check=True, capture_output=True).stdout)
        print(
            f"{layout:>6}: state {result['state_gib']} GiB; peak memory "
            f"{result['peak_before_gib']} GiB before the save, {result['peak_after_gib']} GiB "
            f"after it; the save {result['seconds']} s"
        )


if __name__ == "__main__":
    main()
