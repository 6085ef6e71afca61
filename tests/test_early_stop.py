"""A `modqn` command's stop signals from its first instant (`modqn.early_stop`): which process
is the command, the message of a stop, and a command stopped in a child process at moments
of its start-up, with SIGINT ignored at start or not."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from modqn import early_stop
from modqn.early_stop import interrupted_line, is_command, kept_step, train_kept, train_out


@pytest.mark.parametrize(
    ("argv", "orig_argv", "expected"),
    [
        (["/venv/bin/modqn", "train"], [], True),  # the console script
        (["modqn.exe"], [], True),
        (["modqn-script.py"], [], True),
        (["-m"], ["python", "-m", "modqn", "train"], True),  # `python -m`, as the package imports
        (["-m"], ["python", "-X", "dev", "-m", "modqn.cli", "train"], True),
        (["/src/modqn/__main__.py", "train"], [], True),  # `python -m modqn`, once found
        (["/src/modqn/cli.py"], [], True),
        (["-m"], ["python", "-m", "pytest", "tests"], False),
        (["-c"], ["python", "-c", "import modqn"], False),
        (["/home/me/train_modqn.py"], [], False),
        (["/home/me/modqn/helper.py"], [], False),
        ([""], [], False),  # the interactive interpreter
        ([], [], False),
    ],
)
def test_only_the_modqn_command_is_armed(argv, orig_argv, expected):
    assert is_command(argv, orig_argv) is expected


def test_the_message_names_the_command_the_signal_and_what_was_kept():
    assert interrupted_line("train", signal.SIGINT, "x") == "modqn train: interrupted; x"
    assert interrupted_line("train", signal.SIGTERM, None) == "modqn train: interrupted (SIGTERM)"
    assert interrupted_line("evaluate", signal.SIGHUP, None) == (
        "modqn evaluate: interrupted (SIGHUP)"
    )
    assert interrupted_line("--bad!", signal.SIGINT, None) == "modqn: interrupted"


def test_the_run_folder_of_a_train_command():
    assert train_out(["--preset", "smoke", "--out", "R"]) == Path("R")
    assert train_out(["--out=R", "--no-progress"]) == Path("R")
    assert train_out(["--resume", "S", "--no-progress"]) == Path("S")
    assert train_out(["--preset", "smoke", "--variant", "nodv"]) == Path("runs/smoke-nodv")
    assert train_out([]) == Path("runs/quick-dv")


def test_the_step_kept_is_the_newest_complete_checkpoint(tmp_path):
    assert kept_step(tmp_path) == 0
    for name in ("100", "200", "300.orbax-checkpoint-tmp-1700000000"):
        (tmp_path / "checkpoints" / name).mkdir(parents=True)
    assert kept_step(tmp_path) == 200
    assert train_kept(tmp_path) == "nothing of the run was saved: the same command starts it"
    (tmp_path / "run.json").write_text("{}")
    assert train_kept(tmp_path) == (
        f"its checkpoint of step 200 is kept: continue with modqn train --resume {tmp_path}"
    )


# The child processes: `python -m modqn train` on the smoke preset, signalled at moments of its
# start-up, counted from when the command's handlers are installed ("armed", read from
# /proc/PID/status; JAX has not begun to import) or from when its run.json appears (the work
# has begun: the training program compiles next). The moments lie within the start-up: on one
# free core the whole smoke run can end 3.5 s after the arming, and a later signal finds it
# complete.
MOMENTS_S = (0.0, 0.2, 0.5, 1.0, 2.0)
WAIT_S = 120.0
"""How long a loaded machine may take to reach a moment's starting point."""


def _caught(pid: int, signum: int) -> bool:
    """Whether process `pid` has a handler for `signum` (its SigCgt mask)."""
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False


def _stopped_at(run: Path, signum: int, since: str, after_s: float, sigint_ignored: bool):
    """(exit status, stderr lines) of `modqn train` sent `signum` `after_s` seconds after
    `since` ("armed" or "run.json"); SIGINT ignored at its start where `sigint_ignored`."""
    command = [sys.executable, "-m", "modqn", "train", "--preset", "smoke", "--no-progress"]
    command += ["--out", str(run)]
    if sigint_ignored:  # as a shell script starts a background job
        command = ["sh", "-c", 'trap "" INT; exec "$0" "$@"', *command]
    # A compilation cache of its own: JAX warns where processes sharing one race on an entry.
    env = dict(os.environ, MODQN_CACHE_DIR=str(run.parent / "xla-cache"))
    proc = subprocess.Popen(
        command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    reached = {
        "armed": lambda: _caught(proc.pid, signal.SIGTERM),
        "run.json": lambda: (run / "run.json").exists(),
    }[since]
    try:
        deadline = time.monotonic() + WAIT_S
        while not reached():
            assert proc.poll() is None and time.monotonic() < deadline, f"never reached {since}"
            time.sleep(0.0005)
        time.sleep(after_s)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, [line for line in err.splitlines() if "cpu_aot_loader" not in line]


def _case(name: str, since: str, after_s: float, ignored: bool = False):
    signum = getattr(signal, name)
    tag = f"{name}-{since}+{after_s}s" + ("-ignored" if ignored else "")
    return pytest.param(signum, since, after_s, ignored, id=tag)


# Where SIGINT starts ignored, only the arming differs: until the work begins the same handler
# is in place either way, so the ignored start is tried at the first moments after the arming
# and once the work has begun (run.json), where the command's own handlers replace it.
CASES = [_case("SIGINT", "armed", s) for s in MOMENTS_S]
CASES += [_case("SIGINT", "armed", s, ignored=True) for s in MOMENTS_S[:2]]
CASES += [_case(name, "armed", s) for name in ("SIGTERM", "SIGHUP") for s in (0.0, 1.0)]
CASES += [_case("SIGINT", "run.json", s, ignored) for s in (0.0, 0.5) for ignored in (False, True)]
CASES += [_case("SIGTERM", "run.json", 0.0)]


@pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="reads /proc/PID/status")
@pytest.mark.parametrize(("signum", "since", "after_s", "sigint_ignored"), CASES)
def test_a_stop_during_start_up_ends_the_command_at_once(
    signum, since, after_s, sigint_ignored, tmp_path
):
    """One line on stderr, the status 128 + signal, and the run folder untouched or, once the
    work has begun, marked interrupted with no checkpoint."""
    run = tmp_path / "run"
    code, err = _stopped_at(run, signum, since, after_s, sigint_ignored)
    by = "" if signum == signal.SIGINT else f" ({signal.Signals(signum).name})"
    if (run / "run.json").exists():
        info = json.loads((run / "run.json").read_text())
        assert info["status"] == "interrupted" and info["steps_done"] == 0, info
        said = f"no checkpoint was complete: continue with modqn train --resume {run}"
    else:
        said = "nothing of the run was saved: the same command starts it"
    assert (code, err) == (128 + signum, [f"modqn train: interrupted{by}; {said}"])


def test_a_library_import_leaves_the_signals_as_they_were():
    """`import modqn` outside the command (a script, a notebook, this test) sets no handler."""
    script = (
        "import signal, modqn, modqn.early_stop as e; "
        "print(e.armed(), signal.getsignal(signal.SIGTERM) is signal.SIG_DFL)"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert out.stdout.split() == ["False", "True"], out.stderr
    assert not early_stop.armed()  # this test process's own import
