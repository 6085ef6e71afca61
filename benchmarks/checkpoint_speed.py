"""One checkpoint of a preset's training state: saved as modqn saves it (packed, one array per
dtype) against the state's arrays saved one by one, interleaved; and restored.

python benchmarks/checkpoint_speed.py [--preset smoke] [--seeds 2] [--rounds 5]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from modqn.agent.loop import seed_keys
from modqn.config import Config
from modqn.host.checkpoint import CheckpointStore
from modqn.host.packed import pack_tree
from modqn.host.runner import compiled_trainer


def _per_array_save(manager, step, state, params, meta) -> None:
    """What `CheckpointStore.save` wrote before packing, every leaf an Orbax array of its own:
    the best params (here `params`) apart, then the state and params."""
    best = ocp.args.Composite(params=ocp.args.StandardSave(params), meta=ocp.args.JsonSave(meta))
    manager.save(step + 10_000, args=best, force=True)
    manager.save(
        step,
        args=ocp.args.Composite(
            state=ocp.args.StandardSave(state),
            params=ocp.args.StandardSave(params),
            meta=ocp.args.JsonSave(meta),
        ),
        force=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="smoke")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    config = Config.preset_named(args.preset)
    init, _ = compiled_trainer(config, args.seeds)
    state = jax.block_until_ready(init(seed_keys(0, args.seeds)))
    params = state.learner.params
    meta = {"step": 0, "best_score": [0.0] * args.seeds, "episodes": [0] * args.seeds}
    leaves = jax.tree.leaves(state) + 2 * jax.tree.leaves(params)
    nbytes = lambda tree: sum(a.nbytes for a in pack_tree(tree).values())
    megabytes = (nbytes(state) + 2 * nbytes(params)) / 2**20
    root = Path(tempfile.mkdtemp(prefix="modqn-ckpt-bench-"))
    store = CheckpointStore(root / "packed", keep=2)
    per_array = ocp.CheckpointManager(
        (root / "per_array").absolute(),
        options=ocp.CheckpointManagerOptions(max_to_keep=2, enable_async_checkpointing=False),
    )
    packed_s, per_array_s, restore_s = [], [], []
    for step in range(args.rounds):
        t = time.perf_counter()
        store.save(step, state, params, params, meta)  # the state, and the best params apart
        packed_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        _per_array_save(per_array, step, state, params, meta)
        per_array_s.append(time.perf_counter() - t)
        t = time.perf_counter()
        jax.block_until_ready(store.restore_latest(state, params)[1])
        restore_s.append(time.perf_counter() - t)
    store.close()
    per_array.close()
    print(
        f"{args.preset}, {args.seeds} seeds: {len(leaves)} arrays, {megabytes:.1f} MiB per "
        f"checkpoint (state, params, best params)"
    )
    for name, times in (
        ("save, packed", packed_s),
        ("save, one Orbax array per leaf", per_array_s),
        ("restore, packed (state and best params)", restore_s),
    ):
        print(f"  {name}: median {np.median(times):.3f} s, min {min(times):.3f} s")


if __name__ == "__main__":
    main()
