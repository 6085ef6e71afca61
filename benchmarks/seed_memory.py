"""The memory of mapped seeds: `train.seed_layout` 'map' as modqn runs it (each seed's new state
written back into the batch in place) against a `lax.map` over the seeds, whose stacked output
holds a second copy of every state (docs/performance.md, "Seeds in one program").

python benchmarks/seed_memory.py [--seeds 4] [--chunks 3] [--chunk-steps 200]
    The quick preset with a replay memory of 100,000 and `--seeds` seeds, each layout in a fresh
    process: the peak resident memory after the state's init and after `--chunks` chunks
    (learning from the first), and a digest of the final states and metrics, which must agree.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import resource
import subprocess
import sys

LAYOUTS = ("in place", "lax.map")


def lax_map(run_chunk, seed_layout, backend=None):
    import jax

    return lambda states, t0: jax.lax.map(lambda state: run_chunk(state, t0), states)


def measure(layout: str, seeds: int, chunks: int, chunk_steps: int) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    from modqn.agent import loop
    from modqn.config import Config
    from modqn.host import runner

    if layout == "lax.map":
        runner.over_seeds = lax_map
    config = Config.quick()
    train = dataclasses.replace(
        config.train, replay_size=100_000, chunk_steps=chunk_steps, learning_starts=chunk_steps
    )
    init, run_chunk = runner.compiled_trainer(config.replace(train=train), seeds)
    state = jax.block_until_ready(init(loop.seed_keys(0, seeds)))
    after_init = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    for chunk in range(chunks):
        state, metrics = jax.block_until_ready(run_chunk(state, jnp.int32(chunk * chunk_steps)))
    digest = hashlib.sha256()
    for leaf in jax.tree.leaves((state, metrics)):
        if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            leaf = jax.random.key_data(leaf)
        digest.update(np.asarray(leaf).tobytes())
    return {
        "layout": layout,
        "after_init_mb": round(after_init),
        "peak_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
        "digest": digest.hexdigest()[:16],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--chunks", type=int, default=3)
    parser.add_argument("--chunk-steps", type=int, default=200)
    parser.add_argument("--layout", choices=LAYOUTS, help=argparse.SUPPRESS)  # one process's
    args = parser.parse_args()
    if args.layout is not None:
        print(json.dumps(measure(args.layout, args.seeds, args.chunks, args.chunk_steps)))
        return
    rows = []
    for layout in LAYOUTS:
        command = [sys.executable, __file__, "--layout", layout, "--seeds", str(args.seeds)]
        command += ["--chunks", str(args.chunks), "--chunk-steps", str(args.chunk_steps)]
        done = subprocess.run(command, capture_output=True, text=True, check=True)
        rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
        row = rows[-1]
        print(
            f"{layout:8s}: {row['after_init_mb']} MB after init, {row['peak_mb']} MB at the peak "
            f"({args.seeds} seeds), states and metrics {row['digest']}"
        )
    same = len({row["digest"] for row in rows}) == 1
    print("the same bits" if same else "the layouts DIFFER in their bits")
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
