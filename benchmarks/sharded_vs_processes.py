"""The reproduction's two variants on CPU: one program sharded over forced host devices against
one process per core (docs/performance.md, "Variants and seeds over devices").

python benchmarks/sharded_vs_processes.py [--seeds 1] [--chunks 4] [--rounds 2]
    Trains MODQN-DV and MODQN of the quick preset, `--seeds` seeds each, for `--chunks` chunks,
    three ways, interleaved in each round: `processes` (two processes, each pinned to half of
    the cores, as `modqn reproduce --parallel on` trains them), `sharded` (one process, one
    program, `--xla_force_host_platform_device_count` set to the core count, the members laid
    over those devices) and `sharded-1core-flags` (the same, with the flags of a process on one
    core, `ONE_CORE_XLA_FLAGS`). The whole loop's rate is read from the run folders: the times
    at which each run's run.json says a chunk is saved, from the end of the first chunk (which
    holds the compilation) to the end of the last. Prints environment steps per second, all
    members together, per way and round, and the median ratio sharded / processes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CHILD = """
import dataclasses, sys
from pathlib import Path
from modqn.config import Config
out, seeds, chunks, way = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
config = Config.quick()
config = config.replace(train=dataclasses.replace(
    config.train, total_steps=chunks * config.train.chunk_steps))
if way == "processes":
    from modqn.apps.reproduce import train_variants
    train_variants(config, seeds, out, progress=False, parallel="on")
else:
    from modqn.apps.reproduce import variant_config
    from modqn.host.runner import Job, train_runs
    train_runs([Job(v, variant_config(config, v), out / v, seeds) for v in ("dv", "nodv")],
               progress=False)
"""


def saved_at(out: Path, chunks: int, chunk_steps: int, proc: subprocess.Popen) -> list[float]:
    """Poll both runs' run.json; returns when all members' steps reach each chunk's end."""
    reached: dict[int, float] = {}
    while proc.poll() is None or len(reached) < chunks:
        done = []
        for variant in ("dv", "nodv"):
            try:
                done.append(json.loads((out / variant / "run.json").read_text())["steps_done"])
            except (OSError, ValueError, KeyError):
                done.append(0)
        now = time.perf_counter()
        for k in range(1, chunks + 1):
            if min(done) >= k * chunk_steps and k not in reached:
                reached[k] = now
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    if proc.returncode:
        raise SystemExit(f"the training failed:\n{proc.stderr.read()[-3000:]}")
    return [reached[k] for k in sorted(reached)]


def run(way: str, seeds: int, chunks: int, chunk_steps: int) -> float:
    env = dict(os.environ)
    cores = len(os.sched_getaffinity(0))
    flags = env.get("XLA_FLAGS", "")
    if way.startswith("sharded"):
        flags += f" --xla_force_host_platform_device_count={cores}"
    if way == "sharded-1core-flags":
        from modqn.host.parallel import ONE_CORE_XLA_FLAGS

        flags += " " + " ".join(ONE_CORE_XLA_FLAGS)
    env["XLA_FLAGS"] = flags.strip()
    out = Path(tempfile.mkdtemp(prefix="sharded-bench-"))
    try:
        mode = "processes" if way == "processes" else "sharded"
        proc = subprocess.Popen(
            [sys.executable, "-c", CHILD, str(out), str(seeds), str(chunks), mode],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        times = saved_at(out, chunks, chunk_steps, proc)
        proc.wait()
    finally:
        shutil.rmtree(out, ignore_errors=True)
    members = 2 * seeds
    return members * chunk_steps * (len(times) - 1) / (times[-1] - times[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--chunks", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    from modqn.config import Config

    chunk_steps = Config.quick().train.chunk_steps
    ways = ("processes", "sharded", "sharded-1core-flags")
    rates: dict[str, list[float]] = {w: [] for w in ways}
    for r in range(args.rounds):
        for way in ways if r % 2 == 0 else reversed(ways):
            rate = run(way, args.seeds, args.chunks, chunk_steps)
            rates[way].append(rate)
            print(f"round {r + 1}: {way:20s} {rate:7.1f} env steps/s (all members)", flush=True)
    summary = {w: round(float(np.median(v)), 1) for w, v in rates.items()}
    ratios = {
        w: round(float(np.median(np.array(rates[w]) / np.array(rates["processes"]))), 3)
        for w in ways[1:]
    }
    print(
        json.dumps(
            {"seeds": args.seeds, "median_env_steps_per_s": summary, "ratio_to_processes": ratios}
        )
    )


if __name__ == "__main__":
    main()
