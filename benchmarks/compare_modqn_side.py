"""MODQN(-DV)'s side of the comparison alone: its training on the JAX port against the host
loop on MO-Gymnasium's env, at a preset's settings and budget, in one sitting.

python benchmarks/compare_modqn_side.py [--preset small] [--env deep-sea-treasure-v0]
    [--steps 5000] [--out /tmp/compare-modqn-side]

Trains as `benchmarks/compare.py` does (`modqn.apps.compare.train_modqn`, seed 0), without
MORL-Baselines: MODQN-DV then MODQN on the port, then both on MO-Gymnasium's env; prints each
run's wall seconds (compilation and run-folder writes included) and env steps per second.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from unittest import mock

from modqn.apps import compare


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--preset", default="small", choices=sorted(compare.PRESETS))
    parser.add_argument("--env", default="deep-sea-treasure-v0")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--out", type=Path, default=Path("/tmp/compare-modqn-side"))
    args = parser.parse_args()
    preset = compare.PRESETS[args.preset]
    setups = {s.id: s for s in preset.envs}
    if args.env not in setups:
        parser.error(f"--env: {args.env} is not in preset {args.preset} ({', '.join(setups)})")
    setup = setups[args.env]
    port = compare.modqn_env_id(setup.id)
    if port == setup.id:
        parser.error(f"--env: {setup.id} has no JAX port (modqn.envs.ports)")
    start = time.perf_counter()
    for trained_on in (port, setup.id):
        for name in ("MODQN-DV", "MODQN"):
            # The host-loop side: the comparison's lookup answers with MO-Gymnasium's own id.
            with mock.patch.object(compare, "modqn_env_id", lambda env_id, on=trained_on: on):
                out = args.out / trained_on
                _, _, wall, steps = compare.train_modqn(name, setup, preset, args.steps, 0, out)
            print(f"{trained_on} {name}: {wall:.1f} s, {steps / wall:.0f} env steps/s", flush=True)
    print(f"{time.perf_counter() - start:.0f} s in all")


if __name__ == "__main__":
    main()
