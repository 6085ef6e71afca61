"""Run folders that survive crashes (issue 30): the first save, a lost checkpoints folder, the
metrics rewrite, a full disk, undecodable files, signals, a Ctrl-C before run.json, an edited
config. Each test stands for one failure that a probe of the run folders found."""

import errno
import json
import os
import shutil
import signal
from pathlib import Path

import jax
import numpy as np
import pytest

from modqn.cli import main
from modqn.config import Config
from modqn.host.checkpoint import load_run
from modqn.host.metrics import read_metrics
from modqn.host.runner import train_run

# The smoke preset with 2 seeds of the shared runs `full_run` and `part_run`
# (tests/host/conftest.py), which tests copy before changing them.
CONFIG = Config.smoke()


def _copy(run: Path, tmp_path: Path, name: str = "copy") -> Path:
    target = tmp_path / name
    shutil.copytree(run, target)
    return target


def _assert_same_run(run: Path, reference: Path) -> None:
    assert read_metrics(run / "metrics.csv") == read_metrics(reference / "metrics.csv")
    for which in ("last", "best"):
        a, b = load_run(run, which).params, load_run(reference, which).params
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def _run_info(run: Path) -> dict:
    return json.loads((run / "run.json").read_text())


def test_a_crash_in_the_metrics_rewrite_leaves_the_file_whole(
    part_run, full_run, tmp_path, monkeypatch
):
    """Failure 3: the rewrite of metrics.csv on resume truncated the file before writing it."""
    import modqn.host.metrics as metrics

    run = _copy(part_run, tmp_path)
    before = (run / "metrics.csv").read_bytes()
    writer = metrics.csv.writer

    def killed(*args, **kwargs):  # the process dies as the rewrite begins
        raise KeyboardInterrupt

    monkeypatch.setattr(metrics.csv, "writer", killed)
    with pytest.raises(KeyboardInterrupt):
        train_run(CONFIG, run, seeds=2, resume=True, progress=False)
    assert (run / "metrics.csv").read_bytes() == before
    monkeypatch.setattr(metrics.csv, "writer", writer)
    train_run(CONFIG, run, seeds=2, resume=True, progress=False)
    _assert_same_run(run, full_run)


def _as_if_killed_during_the_first_save(run: Path) -> None:
    """A run killed while Orbax wrote its first periodic checkpoint: best/100 complete, the
    state's checkpoint still in its temporary folder, run.json saying no step is done."""
    step = CONFIG.train.chunk_steps
    for folder in ("checkpoints", "best"):
        for path in (run / folder).iterdir():
            if not (folder == "best" and path.name == str(step)):
                shutil.rmtree(path)
    tmp = run / "checkpoints" / f"{step}.orbax-checkpoint-tmp"
    tmp.mkdir()
    (tmp / "partial").write_bytes(b"half written")
    info = _run_info(run) | {"status": "running", "steps_done": 0}
    (run / "run.json").write_text(json.dumps(info))


def test_a_death_during_the_first_save_does_not_wedge_the_run(part_run, full_run, tmp_path, capsys):
    """Failure 1: resuming kept best/100, saved it again and failed (StepAlreadyExistsError)."""
    run = _copy(part_run, tmp_path)
    _as_if_killed_during_the_first_save(run)
    argv = ["train", "--resume", str(run), "--train.total-steps", "400", "--no-progress"]
    assert main(argv) == 0, capsys.readouterr().err
    err = capsys.readouterr().err
    assert "moved best/100 to" in err and "metrics.csv as it was" in err
    assert (run / "set_aside" / "best" / "100").is_dir()
    assert (run / "set_aside" / "metrics.csv").is_file()
    assert _run_info(run)["status"] == "complete"
    _assert_same_run(run, full_run)


def test_a_run_whose_checkpoints_are_gone_is_refused_and_kept(part_run, tmp_path, capsys):
    """Failure 2: without checkpoints/ a resume started again from step 0, rewrote metrics.csv
    and run.json and deleted best/."""
    run = _copy(part_run, tmp_path)
    shutil.rmtree(run / "checkpoints")
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    assert main(["train", "--resume", str(run), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "run.json says 200 steps were done" in err and "checkpoints is missing" in err
    assert f"--force --out {run}" in err
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before


TRAIN_SMOKE = ["train", "--preset", "smoke", "--seeds", "2", "--no-progress"]


def _error_line(err: str) -> str:
    """The CLI's message: one line, no traceback."""
    lines = [line for line in err.splitlines() if not line.startswith("modqn: warning:")]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_a_full_disk_is_one_line_and_the_run_can_go_on(part_run, tmp_path, monkeypatch, capsys):
    """Failure 4: a full disk during a save gave Orbax's tracebacks and left run.json
    `running`; at the start, a raw OSError and a half-made folder that every rerun refused.
    The runs here train `part_run`'s 200 steps."""
    import orbax.checkpoint as ocp

    import modqn.host.checkpoint as checkpoint

    save = ocp.CheckpointManager.save

    def full(self, step, *args, **kwargs):
        if step == 200:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(self.directory / "200"))
        return save(self, step, *args, **kwargs)

    train = [*TRAIN_SMOKE, "--train.total-steps", "200"]
    run = tmp_path / "full_disk"
    with monkeypatch.context() as patch:
        patch.setattr(ocp.CheckpointManager, "save", full)
        assert main([*train, "--out", str(run)]) == 2
    line = _error_line(capsys.readouterr().err)
    assert "No space left on device" in line and str(run) in line
    info = _run_info(run)
    assert info["status"] == "failed" and "No space left" in info["error"]
    assert info["steps_done"] == 100
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0  # space freed
    _assert_same_run(run, part_run)

    write = checkpoint.write_json_atomic

    def nothing_written(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    start = tmp_path / "full_at_start"
    for again in ([], ["--force"]):
        with monkeypatch.context() as patch:
            patch.setattr(checkpoint, "write_json_atomic", nothing_written)
            assert main([*train, "--out", str(start), *again]) == 2
        line = _error_line(capsys.readouterr().err)
        assert "No space left on device" in line and str(start) in line
    assert checkpoint.write_json_atomic is write
    assert main([*train, "--out", str(start)]) == 0, capsys.readouterr().err
    _assert_same_run(start, part_run)


def test_undecodable_run_files_are_named_in_one_line(part_run, tmp_path, capsys):
    """Failure 5: a byte that is not UTF-8 in run.json or config.json gave a raw
    UnicodeDecodeError traceback."""
    for name in ("run.json", "config.json"):
        run = _copy(part_run, tmp_path, name)
        text = (run / name).read_bytes()
        (run / name).write_bytes(text.replace(b'"', b'"\xff', 1))
        for argv in (["train", "--resume", str(run), "--no-progress"], ["evaluate", str(run)]):
            assert main(argv) == 2
            line = _error_line(capsys.readouterr().err)
            assert str(run / name) in line and "not UTF-8: byte 0xff" in line, line


def _signalled_in_chunk(monkeypatch, signum: int, at: int) -> None:
    """The signal `signum` arrives while the chunk starting at step `at` trains."""
    import modqn.host.runner as runner

    compiled = runner.compiled_trainer

    def signalled(config, members):
        init, run_chunk = compiled(config, members)

        def chunk(state, t0):
            if int(t0) == at:
                os.kill(os.getpid(), signum)
            return run_chunk(state, t0)

        return init, chunk

    monkeypatch.setattr(runner, "compiled_trainer", signalled)


@pytest.mark.parametrize("name", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_sigterm_sighup_and_an_ignored_sigint_stop_as_ctrl_c_does(
    name, full_run, tmp_path, monkeypatch, capsys
):
    """Failure 6: SIGTERM and SIGHUP ended a training with no message and run.json left
    `running`; SIGINT to a run started with SIGINT ignored (a script's background job) was
    ignored. Before the call the signal is ignored (SIGINT) or only noted (the others, which
    would end the test process otherwise): the command sets its own handlers."""
    signum = getattr(signal, name)
    noted = []
    before = signal.signal(
        signum, signal.SIG_IGN if name == "SIGINT" else lambda *args: noted.append(args)
    )
    run = tmp_path / "stopped"
    try:
        with monkeypatch.context() as patch:
            _signalled_in_chunk(patch, signum, at=200)
            code = main([*TRAIN_SMOKE, "--out", str(run)])
        assert signal.getsignal(signum) is not signal.default_int_handler  # restored
    finally:
        signal.signal(signum, before)
    err = capsys.readouterr().err
    assert code == 128 + signum, err
    said = "interrupted" + ("" if name == "SIGINT" else f" ({name})")
    hint = f"its checkpoint of step 200 is kept: continue with modqn train --resume {run}"
    assert f"modqn train: {said}; {hint}" in err and "Traceback" not in err
    assert not noted
    info = _run_info(run)
    assert info["status"] == "interrupted" and info["steps_done"] == 200
    if name == "SIGTERM":
        assert main(["train", "--resume", str(run), "--no-progress"]) == 0
        _assert_same_run(run, full_run)


def test_a_stop_during_a_fallback_names_the_step_kept(full_run, tmp_path, monkeypatch, capsys):
    """With the newest checkpoint damaged, a SIGTERM during the resume's start named that
    checkpoint as kept, after the warning that it was set aside. The signal arrives here as
    the resume sets it aside; the stop waits for the start's end."""
    from modqn.host.checkpoint import CheckpointStore

    run = _copy(full_run, tmp_path)
    steps = sorted(int(p.name) for p in (run / "checkpoints").iterdir())
    newest, before = steps[-1], steps[-2]
    for f in (run / "checkpoints" / str(newest) / "packed_state").rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    set_aside = CheckpointStore._set_aside_after

    def signalled(self, step):
        os.kill(os.getpid(), signal.SIGTERM)
        return set_aside(self, step)

    noted = []
    previous = signal.signal(signal.SIGTERM, lambda *args: noted.append(args))
    try:
        with monkeypatch.context() as patch:
            patch.setattr(CheckpointStore, "_set_aside_after", signalled)
            code = main(["train", "--resume", str(run), "--no-progress"])
    finally:
        signal.signal(signal.SIGTERM, previous)
    err = capsys.readouterr().err
    assert code == 143 and not noted, err
    assert f"moved checkpoints/{newest}" in err
    hint = f"its checkpoint of step {before} is kept: continue with modqn train --resume {run}"
    assert err.strip().splitlines()[-1] == f"modqn train: interrupted (SIGTERM); {hint}"
    info = _run_info(run)
    assert info["status"] == "interrupted" and info["steps_done"] == before


_PARENT = """
import os, subprocess, sys
from modqn.host import parallel
cores = frozenset(os.sched_getaffinity(0))
worker = parallel.pinned_python(cores, "waiting_worker", "main", [], cwd=sys.argv[1])
print(worker.pid, flush=True)
worker.wait()
"""


def _ended(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return True
    return state in ("Z", "X")  # a zombie has ended; init reaps it when it will


def _signal_state(pid: int) -> str:
    """A live process's state, parent and signal masks (pending, blocked, ignored, caught)."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError as error:
        return str(error)
    keys = ("State", "PPid", "ShdPnd", "SigPnd", "SigBlk", "SigIgn", "SigCgt")
    return ", ".join(line for line in lines if line.split(":")[0] in keys)


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="PR_SET_PDEATHSIG is Linux's")
def test_a_worker_ends_with_its_parent():
    """Failure 6: `modqn reproduce --parallel on` stopped outright left its workers training
    on, holding their runs' locks. The worker here waits until it is stopped
    (tests/host/waiting_worker.py)."""
    import subprocess
    import sys
    import time

    parent = subprocess.Popen(
        [sys.executable, "-c", _PARENT, str(Path(__file__).parent)],
        stdout=subprocess.PIPE,
        text=True,
    )
    pid = None
    try:
        pid = int(parent.stdout.readline())
        assert parent.stdout.readline() == "waiting\n"  # the worker's own line
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 15
        while not _ended(pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _ended(pid), f"the worker outlived its parent: {_signal_state(pid)}"
    finally:
        parent.kill()
        if pid is not None and not _ended(pid):
            os.kill(pid, signal.SIGKILL)


def test_ctrl_c_before_run_json_does_not_advise_resume(tmp_path, monkeypatch, capsys):
    """Failure 7: a Ctrl-C in the first seconds, before run.json existed, advised
    `modqn train --resume R`, which then failed with "not a modqn run folder"."""
    import modqn.host.runner as runner

    def early(config, out, **kwargs):  # compiling, say: the folder made, nothing written yet
        Path(out).mkdir(parents=True)
        (Path(out) / ".lock").touch()
        raise KeyboardInterrupt

    run = tmp_path / "early"
    with monkeypatch.context() as patch:
        patch.setattr(runner, "train_run", early)
        assert main([*TRAIN_SMOKE, "--out", str(run)]) == 130
    err = capsys.readouterr().err
    assert "--resume" not in err and "the same command starts it" in err, err
    assert main([*TRAIN_SMOKE, "--out", str(run), "--train.total-steps", "200"]) == 0


def test_an_edited_config_is_named_and_taken_only_when_accepted(part_run, tmp_path, capsys):
    """A valid edit of the run's config.json was taken silently. The edit here, the
    model-selection window, is one the compiled training program does not read: the resume
    that takes it runs the program the run was trained with."""
    from modqn.host.run_folder import config_checksum

    run = _copy(part_run, tmp_path)
    config = json.loads((run / "config.json").read_text())
    window = config["train"]["best_window"]
    config["train"]["best_window"] = window + 2
    (run / "config.json").write_text(json.dumps(config))
    before = {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}
    resume = ["train", "--resume", str(run), "--no-progress"]
    assert main(resume) == 2
    line = _error_line(capsys.readouterr().err)
    assert f"train.best_window (the run: {window!r}, now: {window + 2!r})" in line
    assert "config.json was edited" in line and "--accept-config-changes" in line
    assert {p: p.read_bytes() for p in run.rglob("*") if p.is_file()} == before
    # A change of the training state's shapes cannot be taken, even when accepted.
    assert main([*resume, "--accept-config-changes", "--network.hidden", "32"]) == 2
    assert "change the shapes of the training state" in _error_line(capsys.readouterr().err)
    assert main([*resume, "--accept-config-changes"]) == 0
    info = _run_info(run)
    assert info["status"] == "complete" and info["config"]["train"]["best_window"] == window + 2
    assert info["config_sha256"] == config_checksum(Config.from_dict(config))
    assert main(resume) == 0  # taken: the run's config now


def test_damaged_best_params_a_lost_best_folder_and_lost_metrics(full_run, tmp_path, capsys):
    """Minor failures: a damaged best/N also discarded the intact checkpoints/N, naming the
    wrong folder; without best/ `evaluate` said "no checkpoint yet" where --which last works,
    and a resume did not write best/ again; a deleted metrics.csv on a complete run ended in a
    plot ValueError."""
    run = _copy(full_run, tmp_path)
    last = CONFIG.train.total_steps
    for f in (run / "best" / str(last) / "packed_params").rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert f"best params {run / 'best' / str(last)} are damaged" in err
    assert f"the params of checkpoint {last} stand in" in err and "checkpoints/" not in err
    assert not (run / "set_aside" / "checkpoints").exists()

    shutil.rmtree(run / "best")
    evaluate = ["evaluate", str(run), "--episodes", "1", "--priorities", "1,1,1"]
    assert main(evaluate) == 2
    assert "--which last" in _error_line(capsys.readouterr().err)
    # A resume writes best/ again from the last checkpoint, so that evaluate finds it.
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert f"(written again as {run / 'best' / str(last)})" in capsys.readouterr().err
    assert sorted(p.name for p in (run / "best").iterdir()) == [str(last)]
    assert main(evaluate) == 0
    capsys.readouterr()

    (run / "metrics.csv").unlink()
    assert main(["train", "--resume", str(run), "--no-progress"]) == 0
    assert "holds no episodes" in capsys.readouterr().err
