"""Training members on a CPU's cores: one program sharded over one CPU device per core, against
one process pinned to each core (docs/performance.md, "Variants and seeds over devices").

python benchmarks/sharded_vs_processes.py [--seeds 1] [--chunks 4] [--rounds 3]
    MODQN-DV and MODQN of the quick preset, `--seeds` seeds each, `--chunks` chunks, two ways,
    interleaved (the order swapped every round): `processes`, as `modqn reproduce` trains them
    on CPU (one variant in each of two processes pinned to one half of the cores each, with the
    one-core flags on one core), and `sharded` (one process with one CPU device per core,
    `--xla_force_host_platform_device_count`, both variants' members over them, `train_runs`,
    as `--parallel off` trains them on such a process). Then one seed of one variant alone,
    `one device` against `devices`: whether the forced devices cost a single member anything.
    The whole loop's rate is read from the run folders: the times at which each run.json says
    a chunk is saved, from the end of the first chunk (which holds the compilation) to the end
    of the last. Prints environment steps per second, all members together, per way and round,
    and the median ratios.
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

HERE = Path(__file__).parent
DEVICE_COUNT = "--xla_force_host_platform_device_count"


def _jobs(out: Path, seeds: int, chunks: int, variants=("dv", "nodv")) -> list:
    import dataclasses

    from modqn.apps.reproduce import variant_config
    from modqn.config import Config
    from modqn.host.job import Job

    config = Config.quick()
    total = chunks * config.train.chunk_steps
    config = config.replace(train=dataclasses.replace(config.train, total_steps=total))
    return [Job(v, variant_config(config, v), out / v, seeds) for v in variants]


def train_jobs(args: list[str]) -> None:
    """A child's work: train the JSON jobs args as one program."""
    from modqn.host.job import Job
    from modqn.host.runner import train_runs

    train_runs([Job.from_json(a) for a in args], progress=False)


def _saved_at(outs: list[Path], chunks: int, chunk_steps: int, procs) -> list[float]:
    """When every run in `outs` has saved chunk k, for each k (run.json's steps_done)."""
    reached: dict[int, float] = {}
    while len(reached) < chunks:
        done = []
        for out in outs:
            try:
                done.append(json.loads((out / "run.json").read_text())["steps_done"])
            except (OSError, ValueError, KeyError):
                done.append(0)
        now = time.perf_counter()
        for k in range(1, chunks + 1):
            if min(done) >= k * chunk_steps:
                reached.setdefault(k, now)
        if any(p.poll() not in (None, 0) for p in procs):
            raise SystemExit("a training failed:\n" + "".join(p.stderr.read() for p in procs))
        if all(p.poll() == 0 for p in procs) and len(reached) < chunks:
            raise SystemExit("the trainings ended before every chunk was seen")
        time.sleep(0.05)
    return [reached[k] for k in sorted(reached)]


def run(way: str, seeds: int, chunks: int) -> float:
    from modqn.host.parallel import core_groups, pinned_python

    cores = frozenset(os.sched_getaffinity(0))
    out = Path(tempfile.mkdtemp(prefix="sharded-bench-"))
    alone = way in ("one device", "devices")
    jobs = _jobs(out, 1 if alone else seeds, chunks, ("dv",) if alone else ("dv", "nodv"))
    pipes = {"stdout": subprocess.DEVNULL, "stderr": subprocess.PIPE, "text": True, "cwd": HERE}
    try:
        if way == "processes":
            procs = [
                pinned_python(group, "sharded_vs_processes", "train_jobs", [job.to_json()], **pipes)
                for group, job in zip(core_groups(2, cores), jobs, strict=True)
            ]
        else:
            count = 1 if way == "one device" else len(cores)
            flags = f"{os.environ.get('XLA_FLAGS', '')} {DEVICE_COUNT}={count}"
            env = dict(os.environ, XLA_FLAGS=flags.strip())
            boot = "import sys, sharded_vs_processes as b; b.train_jobs(sys.argv[1:])"
            args = [sys.executable, "-c", boot, *(job.to_json() for job in jobs)]
            procs = [subprocess.Popen(args, env=env, **pipes)]
        chunk_steps = jobs[0].config.train.chunk_steps
        times = _saved_at([job.out for job in jobs], chunks, chunk_steps, procs)
        for p in procs:
            p.wait()
    finally:
        shutil.rmtree(out, ignore_errors=True)
    members = len(jobs) * jobs[0].seeds
    return members * chunk_steps * (len(times) - 1) / (times[-1] - times[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--chunks", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    pairs = (("sharded", "processes"), ("devices", "one device"))
    rates: dict[str, list[float]] = {w: [] for pair in pairs for w in pair}
    for r in range(args.rounds):
        for pair in pairs:
            for way in pair if r % 2 == 0 else reversed(pair):
                rate = run(way, args.seeds, args.chunks)
                rates[way].append(rate)
                print(f"round {r + 1}: {way:10s} {rate:7.1f} env steps/s", flush=True)
    summary = {w: round(float(np.median(v)), 1) for w, v in rates.items()}
    ratios = {
        f"{a} / {b}": round(float(np.median(np.array(rates[a]) / np.array(rates[b]))), 3)
        for a, b in pairs
    }
    print(json.dumps({"seeds": args.seeds, "median_env_steps_per_s": summary, "ratios": ratios}))


if __name__ == "__main__":
    main()
