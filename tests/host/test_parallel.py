"""Runs in pinned worker processes: the same numbers as in-process, pinning, failures, refusals."""

import dataclasses
import json
import os
import subprocess
from pathlib import Path

import pytest

from modqn.compile_cache import cpu_flags, isa_flags
from modqn.config import Config, ConfigError
from modqn.host import parallel
from modqn.host.parallel import (
    Job,
    WorkerError,
    choose_core_groups,
    core_groups,
    train_in_processes,
)
from modqn.host.runner import train_run

CONFIG = Config.smoke()  # 2 seeds: the program the runner and reproduction tests compile


def _variant(dv: bool) -> Config:
    return CONFIG.replace(train=dataclasses.replace(CONFIG.train, decision_values=dv))


def test_core_groups_split_evenly_first_groups_take_the_extra():
    assert core_groups(2, {0, 1}) == [{0}, {1}]
    assert core_groups(2, {4, 0, 2, 1, 3}) == [{0, 1, 2}, {3, 4}]
    assert core_groups(3, {0, 1, 2, 3}) == [{0, 1}, {2}, {3}]
    assert core_groups(1, {0, 1}) == [{0, 1}]
    assert core_groups(3, {0, 1}) is None
    with pytest.raises(ValueError, match="n"):
        core_groups(0, {0})


def test_choose_core_groups(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(os, "sched_setaffinity", lambda pid, cores: None, raising=False)
    long, short = parallel.AUTO_MIN_STEPS, parallel.AUTO_MIN_STEPS - 1
    assert choose_core_groups(2, "auto", long) == [{0}, {1}]
    assert choose_core_groups(2, "auto", short) is None  # not worth a worker's start
    assert choose_core_groups(2, "on", short) == [{0}, {1}]
    assert choose_core_groups(2, "off", long) is None
    assert choose_core_groups(1, "on", long) is None  # one run: nothing to do side by side
    with pytest.raises(ConfigError, match="parallel: must be auto, on or off, got 'yes'"):
        choose_core_groups(2, "yes", long)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0}, raising=False)
    assert choose_core_groups(2, "auto", long) is None
    with pytest.raises(ConfigError, match="parallel on: 2 runs need at least 2 CPU cores"):
        choose_core_groups(2, "on", long)


def test_a_worker_on_one_core_turns_off_the_concurrency_scheduler_unless_told_otherwise():
    flag = "--xla_cpu_enable_concurrency_optimized_scheduler"
    assert parallel._xla_flags("", frozenset({3})) == f"{flag}=false"
    assert parallel._xla_flags("--xla_dump_to=/tmp/x", frozenset({0})) == (
        f"--xla_dump_to=/tmp/x {flag}=false"
    )
    assert parallel._xla_flags(f"{flag}=true", frozenset({0})) == f"{flag}=true"  # the caller's
    assert parallel._xla_flags("", frozenset({0, 1})) == ""  # threads to overlap work on
    assert parallel._xla_flags("--xla_dump_to=/tmp/x", frozenset({0, 1})) == "--xla_dump_to=/tmp/x"


def test_modqn_on_one_core_gets_the_one_core_flags(monkeypatch):
    flag = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    parallel.use_one_core_xla_flags()
    assert "XLA_FLAGS" not in os.environ
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {1}, raising=False)
    parallel.use_one_core_xla_flags()
    assert os.environ["XLA_FLAGS"] == flag
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/x")
    parallel.use_one_core_xla_flags()
    assert os.environ["XLA_FLAGS"] == f"--xla_dump_to=/tmp/x {flag}"


@pytest.fixture
def launched(monkeypatch):
    """Every worker launched: (job name, process, log)."""
    records = []
    launch = parallel._launch

    def recording(job, cores, log):
        proc = launch(job, cores, log)
        records.append((job.name, proc, log))
        return proc

    monkeypatch.setattr(parallel, "_launch", recording)
    return records


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs 2 CPU cores")
def test_workers_train_pinned_and_give_the_same_runs_as_in_process(tmp_path, launched, full_run):
    jobs = [
        Job("dv", _variant(True), tmp_path / "workers" / "dv", seeds=2),
        Job("nodv", _variant(False), tmp_path / "workers" / "nodv", seeds=2),
    ]
    groups = [frozenset({c}) for c in sorted(os.sched_getaffinity(0))[:2]]
    outs = train_in_processes(jobs, groups, logs=tmp_path / "workers", progress=False)
    assert outs == [job.out for job in jobs]
    assert [name for name, _, _ in launched] == ["dv", "nodv"]
    for (_, proc, log), job, cores in zip(launched, jobs, groups, strict=True):
        assert proc.returncode == 0
        said = [line for line in log.read_text().splitlines() if "modqn worker:" in line]
        assert said[0] == f"modqn worker: {job.out} on CPU cores {sorted(cores)}"  # its affinity
        # The caller's XLA_FLAGS (tests/conftest.py sets the scheduler flag), kept as set: the
        # workers load this process's programs from the cache. The one-core flags: below.
        assert said[1] == f"modqn worker: XLA_FLAGS={os.environ['XLA_FLAGS']}"
    # ... and the runs are the same as in this process: MODQN-DV's is full_run's settings
    # (tests/host/conftest.py), MODQN's is trained here.
    assert _variant(True) == CONFIG  # full_run's config
    nodv = train_run(_variant(False), tmp_path / "here" / "nodv", seeds=2, progress=False)
    for job, here in zip(jobs, (full_run, nodv), strict=True):
        assert (job.out / "metrics.csv").read_text() == (here / "metrics.csv").read_text()
        worker, mine = (json.loads((o / "run.json").read_text()) for o in (job.out, here))
        assert worker.pop("timing")["members"] == mine.pop("timing")["members"] == 2
        assert worker == mine  # all but the wall times


def test_a_worker_on_one_core_gets_the_one_core_flags_and_the_same_numbers(monkeypatch):
    # A learner update of 2 seeds vmapped (where the scheduler interleaves the seeds' work) in
    # a pinned process with the one-core flags, against one pinned to the same core with the
    # scheduler on. (Against this process on all its cores the bits may differ: on some CPUs
    # XLA splits a reduction by the number of threads, docs/performance.md.)
    # Both compile with the suite's quicker code generation (tests/conftest.py, FAST_COMPILE):
    # the scheduler is one of XLA's own passes, and the code generation is the same on both.
    core = frozenset({min(os.sched_getaffinity(0))})
    fast = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
    fast = isa_flags(fast, cpu_flags())  # as `import modqn` sets them (AVX-512 processors)
    scheduler_on = "--xla_cpu_enable_concurrency_optimized_scheduler=true"
    outputs = {}
    for name, flags in (("one-core flags", fast), ("scheduler on", f"{fast} {scheduler_on}")):
        with monkeypatch.context() as patch:
            patch.setenv("XLA_FLAGS", flags)  # a flag the caller sets is kept as set
            proc = parallel.pinned_python(
                core,
                "one_core_probe",
                "main",
                [],
                cwd=Path(__file__).parent,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        try:
            out, err = proc.communicate(timeout=300)
        finally:
            proc.kill()
        assert proc.returncode == 0, err
        outputs[name] = out.splitlines()
    one_core = " ".join(parallel.ONE_CORE_XLA_FLAGS)
    assert outputs["one-core flags"][0] == f"XLA_FLAGS={fast} {one_core}"
    assert outputs["scheduler on"][0] == f"XLA_FLAGS={fast} {scheduler_on}"
    digests = {name: lines[1] for name, lines in outputs.items()}
    assert digests["one-core flags"] == digests["scheduler on"], digests  # order, not arithmetic


def test_a_failing_worker_names_its_run_and_log_and_stops_the_others(
    tmp_path, launched, monkeypatch
):
    jobs = [
        Job("dv", _variant(True), tmp_path / "dv", seeds=2),
        Job("broken", _variant(False), tmp_path / "broken", seeds=2),
    ]
    to_json = Job.to_json
    monkeypatch.setattr(
        Job, "to_json", lambda job: "{not json" if job.name == "broken" else to_json(job)
    )
    monkeypatch.setattr(parallel, "STOP_GRACE_S", 30.0)
    groups = [frozenset(os.sched_getaffinity(0))] * 2
    with pytest.raises(WorkerError) as error:
        train_in_processes(jobs, groups, logs=tmp_path, progress=False)
    message = str(error.value)
    assert f"training broken ({tmp_path / 'broken'}) failed with exit code 1" in message
    assert str(tmp_path / "broken.log") in message and "JSONDecodeError" in message
    assert [name for name, _, _ in launched] == ["dv", "broken"]
    assert all(proc.poll() is not None for _, proc, _ in launched)  # nothing left running


def test_a_bad_run_folder_fails_before_any_worker_starts(tmp_path, launched):
    taken = tmp_path / "nodv"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine")
    jobs = [
        Job("dv", _variant(True), tmp_path / "dv", seeds=2),
        Job("nodv", _variant(False), taken, seeds=2),
    ]
    with pytest.raises(ConfigError, match="already exists and is not empty"):
        train_in_processes(jobs, [frozenset({0})] * 2, logs=tmp_path, progress=False)
    assert launched == [] and (taken / "notes.txt").read_text() == "mine"
    assert not (tmp_path / "dv").exists()


def test_a_pinned_process_stops_on_sigint_even_when_its_caller_ignores_it():
    import signal

    ignored = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as in a shell's background job
    try:
        proc = parallel.pinned_python(  # waits until stopped (tests/host/waiting_worker.py)
            frozenset(os.sched_getaffinity(0)),
            "waiting_worker",
            "main",
            [],
            cwd=Path(__file__).parent,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
    finally:
        signal.signal(signal.SIGINT, ignored)
    assert proc.stdout.readline() == b"waiting\n"
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
    assert proc.returncode != 0 and b"KeyboardInterrupt" in err


def test_a_bad_module_source_fails_before_any_worker_starts(tmp_path, launched):
    config = _variant(True)
    config = config.replace(
        train=dataclasses.replace(config.train, init_modules=(f"fc={tmp_path / 'nowhere'}",))
    )
    jobs = [
        Job("dv", _variant(True), tmp_path / "dv", seeds=2),
        Job("plus", config, tmp_path / "plus", seeds=2),
    ]
    with pytest.raises(ConfigError, match=r"train\.init_modules"):
        train_in_processes(jobs, [frozenset({0})] * 2, logs=tmp_path, progress=False)
    assert launched == [] and not (tmp_path / "dv").exists() and not (tmp_path / "plus").exists()
