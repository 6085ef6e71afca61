"""Independent training runs side by side, in processes pinned to disjoint CPU cores.

XLA's CPU backend spreads each operation of a program over its threads. For the paper's small
networks at batch 32 that gains little: on a 2-core machine one process trains the quick preset
only about 1.1 times faster on both cores than on one, while two processes pinned to one core
each train together about 1.3 times faster than one process on both (the paper preset, whose
larger convolutions use both threads better, about as fast either way; figures in
docs/performance.md). So on CPU, runs that do not depend on each other, such as the
reproduction's two variants, train at the same time in separate processes, each with its own
share of the cores, rather than one after the other. Each run's numbers do not depend on this:
a run trained in a worker gives the same metrics as one trained in the caller's process.

A worker is a new Python process that pins itself to its cores before anything starts JAX (so
XLA sizes its thread pool to them; a worker on one core also turns off XLA's
concurrency-optimised scheduler, `ONE_CORE_XLA_FLAGS`); it trains with
`modqn.host.runner.train_run` and writes its run folder as usual. The caller follows the workers
through their run folders (run.json's `steps_done`, metrics.csv), shows one progress bar per
run, and stops every worker (with SIGINT, so the last complete checkpoint stays the resume
point) when one fails or it is interrupted.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Literal

from modqn.config import ConfigError
from modqn.host.job import Job

POLL_S = 1.0
"""How often the caller looks at the workers' run folders."""

STOP_GRACE_S = 60.0
"""How long a stopped worker may take to finish its checkpoint before it is killed."""

AUTO_MIN_STEPS = 20_000
"""`auto` trains in parallel only runs at least this long: a worker's start and compilation
take about half a minute, which a run as short as the smoke preset's does not win back."""

ONE_CORE_XLA_FLAGS = ("--xla_cpu_enable_concurrency_optimized_scheduler=false",)
"""XLA flags of a process on one core: a worker pinned to one, or `modqn` run on one
(`use_one_core_xla_flags`). The concurrency-optimised scheduler orders a
program's operations so that independent ones can run at the same time on several threads; on
one core nothing runs at the same time, and the larger working set that order keeps live cost
the quick preset's training about 10% of its speed (docs/performance.md). It changes the order
of the operations, not their arithmetic: the runs are the same, number for number. A flag the
caller's XLA_FLAGS already sets is left as the caller set it."""

Parallel = Literal["auto", "on", "off"]


class WorkerError(RuntimeError):
    """A training worker failed; the message names the run and holds the tail of its log."""


def core_groups(n: int, cores: set[int] | frozenset[int]) -> list[frozenset[int]] | None:
    """Split `cores` into `n` disjoint groups as even as possible (the first groups take the
    extra cores), or None when there are fewer cores than groups."""
    if n < 1:
        raise ValueError(f"n: must be positive, got {n}")
    ordered = sorted(cores)
    if len(ordered) < n:
        return None
    size, extra = divmod(len(ordered), n)
    groups, start = [], 0
    for i in range(n):
        end = start + size + (i < extra)
        groups.append(frozenset(ordered[start:end]))
        start = end
    return groups


def choose_core_groups(n: int, parallel: Parallel, total_steps: int) -> list[frozenset[int]] | None:
    """Core groups for `n` parallel runs of `total_steps` steps, or None to train them as one
    program in this process (`modqn.host.runner.train_runs`).

    auto: in processes when JAX's default backend is the CPU seen as one device (forced host
    devices ask for one sharded program), the platform can pin processes, there is at least
    one core per run and the runs have at least AUTO_MIN_STEPS steps. on: in processes
    whatever the length and the devices, and an error where it cannot be done. off: never."""
    if parallel not in ("auto", "on", "off"):
        raise ConfigError(f"parallel: must be auto, on or off, got {parallel!r}")
    if parallel == "off" or n < 2 or (parallel == "auto" and total_steps < AUTO_MIN_STEPS):
        return None
    import jax

    why = None
    if jax.default_backend() != "cpu":
        why = f"the default backend is {jax.default_backend()}, not the CPU"
    elif parallel == "auto" and jax.local_device_count() > 1:
        return None
    elif not hasattr(os, "sched_setaffinity"):
        why = "this platform cannot pin a process to CPU cores"
    groups = None if why else core_groups(n, os.sched_getaffinity(0))
    if groups is None and why is None:
        usable = len(os.sched_getaffinity(0))
        why = f"{n} runs need at least {n} CPU cores, this process may use {usable}"
    if why and parallel == "on":
        raise ConfigError(f"parallel on: {why}")
    return groups


def _xla_flags(flags: str, cores: frozenset[int]) -> str:
    """XLA_FLAGS for a worker on `cores`: the caller's `flags`, plus `ONE_CORE_XLA_FLAGS` on one
    core where `flags` does not set them."""
    if len(cores) != 1:
        return flags
    set_already = {flag.split("=")[0] for flag in flags.split()}
    added = [flag for flag in ONE_CORE_XLA_FLAGS if flag.split("=")[0] not in set_already]
    return " ".join([*flags.split(), *added])


def _set_xla_flags(env, cores: frozenset[int]) -> None:
    """Set `env`'s XLA_FLAGS (a dict or `os.environ`) to `_xla_flags` for `cores`; none if empty."""
    flags = _xla_flags(env.get("XLA_FLAGS", ""), cores)
    if flags:
        env["XLA_FLAGS"] = flags
    else:
        env.pop("XLA_FLAGS", None)


def use_one_core_xla_flags() -> None:
    """Give this process `ONE_CORE_XLA_FLAGS`, as a worker gets them, where it may use one core
    only (`taskset -c 0 modqn train ...`). XLA reads XLA_FLAGS when JAX's backend starts, so
    `modqn`'s commands call this first thing (importing modqn does not start the backend)."""
    if hasattr(os, "sched_getaffinity"):
        _set_xla_flags(os.environ, frozenset(os.sched_getaffinity(0)))


def _worker_env(cores: frozenset[int]) -> dict[str, str]:
    """The caller's environment, plus its persistent compilation cache settings (set in code,
    they would not reach a new process otherwise) and the XLA flags for `cores`."""
    import jax

    env = dict(os.environ)
    _set_xla_flags(env, cores)
    cache_dir = jax.config.jax_compilation_cache_dir
    if cache_dir:
        env["JAX_COMPILATION_CACHE_DIR"] = str(cache_dir)
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(
            jax.config.jax_persistent_cache_min_compile_time_secs
        )
        env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = str(
            jax.config.jax_persistent_cache_min_entry_size_bytes
        )
        env["JAX_COMPILATION_CACHE_MAX_SIZE"] = str(jax.config.jax_compilation_cache_max_size)
    return env


# The process pins itself before it imports modqn (JAX's CPU backend, once started, keeps the
# thread pool it sized to the cores the process could use then). It also takes SIGINT
# as KeyboardInterrupt even where the caller ignores SIGINT (a background job of a shell): that
# is how a worker is stopped cleanly. On Linux it asks for SIGINT when its parent ends
# (prctl PR_SET_PDEATHSIG = 1), so that a caller killed outright (kill -9) leaves no worker
# training on, holding its run's lock; a parent gone before that request (its pid, argv[2],
# differs from os.getppid()) stops it at once. prctl is variadic: its arguments are passed as
# unsigned longs, as the kernel reads them (as C ints, a register's upper half is not defined,
# and the kernel can refuse the signal number).
_PINNED_BOOT = (
    "import ctypes, importlib, os, signal, sys; "
    "signal.signal(signal.SIGINT, signal.default_int_handler); "
    "u = ctypes.c_ulong; "
    "sys.platform.startswith('linux') and ctypes.CDLL(None).prctl("
    "1, u(signal.SIGINT), u(0), u(0), u(0)); "
    "os.getppid() != int(sys.argv[2]) and os.kill(os.getpid(), signal.SIGINT); "
    "os.sched_setaffinity(0, {int(c) for c in sys.argv[1].split(',')}); "
    "getattr(importlib.import_module(sys.argv[3]), sys.argv[4])(sys.argv[5:])"
)


def pinned_python(
    cores: frozenset[int], module: str, function: str, args: list[str], **popen
) -> subprocess.Popen:
    """A new Python process, pinned to `cores` before it imports anything of JAX, that calls
    `module.function(args)`; `popen` goes to `subprocess.Popen`. It gets SIGINT when the
    thread that started it ends (Linux), so start it from the thread that waits for it."""
    cores_arg = ",".join(map(str, sorted(cores)))
    return subprocess.Popen(
        [sys.executable, "-c", _PINNED_BOOT, cores_arg, str(os.getpid()), module, function, *args],
        env=_worker_env(cores),
        **popen,
    )


def _launch(job: Job, cores: frozenset[int], log: Path) -> subprocess.Popen:
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "w") as f:
        return pinned_python(
            cores,
            "modqn.host.parallel",
            "_main",
            [job.to_json()],
            stdout=f,
            stderr=subprocess.STDOUT,
        )


def steps_done(out: Path) -> int:
    """The step of a run folder's last complete checkpoint (its run.json); 0 before one."""
    try:
        return int(json.loads((out / "run.json").read_text())["steps_done"])
    except (OSError, ValueError, KeyError, TypeError):  # not written yet
        return 0


def _log_tail(log: Path, lines: int = 15) -> str:
    try:
        return "\n".join(log.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return "(no log)"


def _stop(procs: list[subprocess.Popen], interrupted: bool) -> None:
    """Stop every running worker cleanly: SIGINT (a worker stops between or after checkpoints,
    so its last complete checkpoint stays the resume point), then a kill for what still runs
    after STOP_GRACE_S. After a Ctrl-C the workers, in the same process group, have had the
    SIGINT already: they get a few seconds to stop on it before a second one."""
    if interrupted:
        deadline = time.monotonic() + 5.0
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.0, deadline - time.monotonic()))
    running = [p for p in procs if p.poll() is None]
    for p in running:
        p.send_signal(signal.SIGINT)
    wait_or_kill(running, STOP_GRACE_S)


def wait_or_kill(procs: list[subprocess.Popen], timeout_s: float) -> None:
    """Wait for every process, killing those still running `timeout_s` from now."""
    deadline = time.monotonic() + timeout_s
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def train_in_processes(
    jobs: list[Job], groups: list[frozenset[int]], logs: Path, progress: bool = True
) -> list[Path]:
    """Train every job at once, job i in a worker pinned to `groups[i]`; each worker's output
    goes to `logs / f"{job.name}.log"`. Returns the run folders once all have finished.

    Every run folder, and every fresh run's `train.init_modules` sources, is checked before
    any worker starts (`prepare_run_dir`, `initial_modules`), so a bad folder or source fails
    here, not in a worker. Raises WorkerError if a worker fails: the others are stopped and
    keep their last complete checkpoint."""
    from modqn.host.metrics import read_metrics
    from modqn.host.modules import initial_modules
    from modqn.host.progress import TrainProgress
    from modqn.host.run_folder import prepare_run_dir
    from modqn.host.signals import Stopped

    if len(groups) != len(jobs):
        raise ValueError(f"{len(jobs)} jobs need {len(jobs)} core groups, got {len(groups)}")
    for job in jobs:  # as `train_run` checks them, before the folder is looked at
        if job.config.train.init_modules and not job.resume:
            initial_modules(job.config, job.seeds)
        prepare_run_dir(job.out, job.config, job.seeds, job.seed, job.resume, force=False)
    done = {job.name: steps_done(job.out) if job.resume else 0 for job in jobs}
    bar = TrainProgress(
        progress, {job.name: (job.config.train.total_steps, done[job.name]) for job in jobs}
    )
    seen = {job.name: (done[job.name], time.perf_counter()) for job in jobs}
    procs: list[subprocess.Popen] = []
    interrupted = False
    try:
        for job, cores in zip(jobs, groups, strict=True):
            procs.append(_launch(job, cores, logs / f"{job.name}.log"))
        while True:
            finished = all(p.poll() == 0 for p in procs)  # then one last look at the folders
            for job, proc in zip(jobs, procs, strict=True):
                code = proc.poll()
                if code not in (None, 0):
                    log = logs / f"{job.name}.log"
                    raise WorkerError(
                        f"training {job.name} ({job.out}) failed with exit code {code}; "
                        f"its log, {log}, ends with:\n{_log_tail(log)}"
                    )
                steps = steps_done(job.out)
                last_steps, last_time = seen[job.name]
                if steps > last_steps:
                    now = time.perf_counter()
                    rate = (steps - last_steps) / (now - last_time)
                    # (a line the worker is writing at this moment has missing fields)
                    rows = [
                        r for r in read_metrics(job.out / "metrics.csv") if None not in r.values()
                    ]
                    bar.advance(job.name, steps - last_steps, rate, rows)
                    seen[job.name] = (steps, now)
            if finished:
                break
            time.sleep(POLL_S)
    except KeyboardInterrupt as stop:
        # Ctrl-C reached the workers too (one process group); SIGTERM or SIGHUP sent to this
        # process alone did not: _stop sends them SIGINT at once.
        interrupted = not isinstance(stop, Stopped)
        raise
    finally:
        _stop(procs, interrupted)
        bar.close()
    return [job.out for job in jobs]


def _main(argv: list[str]) -> None:
    """A worker (started by `_launch`, pinned already): train the run of the JSON job argv[0]."""
    from modqn.host import collector

    collector.settle()
    job = Job.from_json(argv[0])
    print(f"modqn worker: {job.out} on CPU cores {sorted(os.sched_getaffinity(0))}", flush=True)
    if os.environ.get("XLA_FLAGS"):
        print(f"modqn worker: XLA_FLAGS={os.environ['XLA_FLAGS']}", flush=True)
    from modqn.host.runner import train_runs
    from modqn.host.signals import stopping_on_signals

    with stopping_on_signals():  # SIGTERM and SIGHUP stop it as SIGINT does
        train_runs([job], progress=False)
