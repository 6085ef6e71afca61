"""A `modqn` command's stop signals from its first instant, before JAX and Flax import."""

from __future__ import annotations

import os
import re
import signal
import sys
from pathlib import Path

STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)

_COMMAND_MODULES = ("modqn", "modqn.__main__", "modqn.cli")

_armed = False


def is_command(argv: list[str] | None = None, orig_argv: list[str] | None = None) -> bool:
    """Whether this process is the `modqn` command: its console script, or `python -m modqn`
    (or `-m modqn.cli`), whose `sys.argv[0]` is '-m' while the package imports. A library's
    import (a script, a notebook, pytest) is not."""
    argv = sys.argv if argv is None else argv
    orig_argv = sys.orig_argv if orig_argv is None else orig_argv
    if not argv:
        return False
    if argv[0] == "-m":
        tail = orig_argv[orig_argv.index("-m") + 1 :] if "-m" in orig_argv else []
        return bool(tail) and tail[0] in _COMMAND_MODULES
    if Path(argv[0]).parts[-2:] in (("modqn", "__main__.py"), ("modqn", "cli.py")):
        return True  # `python -m modqn.cli` once found, or the file run as a script
    return re.sub(r"(-script\.pyw?|\.exe)$", "", Path(argv[0]).name) == "modqn"


def arm() -> None:
    """In a `modqn` command's process, SIGINT, SIGTERM and SIGHUP end the command at once
    (`stop_at_once`), SIGINT also where it started ignored (a background job of a shell
    script, which `kill -INT` should still stop). The command replaces these handlers where
    its work begins (`modqn.host.signals.stopping_on_signals`)."""
    global _armed
    if _armed or not is_command():
        return
    for signum in STOP_SIGNALS:
        signal.signal(signum, stop_at_once)
    _armed = True


def armed() -> bool:
    """Whether this process is a `modqn` command whose stop handlers `arm` set."""
    return _armed


def stop_at_once(signum: int, frame) -> None:
    """Say what was kept, as the command would after its work began, and end the process:
    nothing was written yet. No exception is raised, so none can be lost in a callback of
    the imports (Python ignores one raised in a garbage collector's callback) or reach C++
    code that aborts on it."""
    command = sys.argv[1] if len(sys.argv) > 1 else ""
    try:
        said = what_was_kept(command, sys.argv[2:])
    except BaseException:  # noqa: BLE001 - arguments argparse refuses: say less, end all the same
        said = None
    os.write(2, (interrupted_line(command, signum, said) + "\n").encode())
    os._exit(128 + signum)


def interrupted_line(command: str, signum: int, said: str | None) -> str:
    """`modqn train: interrupted (SIGTERM); ...`: the one line of a stopped command."""
    by = "" if signum == signal.SIGINT else f" ({signal.Signals(signum).name})"
    name = f"modqn {command}" if re.fullmatch(r"[a-z]+", command) else "modqn"
    return f"{name}: interrupted{by}" + (f"; {said}" if said else "")


def what_was_kept(command: str, argv: list[str]) -> str | None:
    """The message's second half for a stopped `train` or `reproduce`: what is kept, and the
    command that continues; None for the commands that write no run."""
    if command == "train":
        return train_kept(train_out(argv))
    if command == "reproduce":
        return reproduce_kept(reproduce_out(argv))
    return None


def _options(argv: list[str], *names: str) -> dict[str, str | None]:
    import argparse

    parser = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    for name in names:
        parser.add_argument(name, default=None)
    known, _ = parser.parse_known_args(argv)
    return vars(known)


def train_out(argv: list[str]) -> Path:
    """The run folder of `modqn train ARGV`: --resume's, --out's, or runs/<preset>-<variant>."""
    got = _options(argv, "--resume", "--out", "--preset", "--variant")
    if got["resume"] or got["out"]:
        return Path(got["resume"] or got["out"])
    return Path("runs") / f"{got['preset'] or 'quick'}-{got['variant'] or 'dv'}"


def kept_step(out: Path) -> int:
    """The step of the run folder's newest complete checkpoint (a resume moves those it will
    not use to set_aside/), or 0 when none is complete."""
    try:
        names = os.listdir(Path(out) / "checkpoints")
    except OSError:
        return 0
    return max((int(name) for name in names if name.isdigit()), default=0)


def train_kept(out: Path) -> str:
    """What a stopped `modqn train` kept of the run folder `out`, and how to continue."""
    if not (Path(out) / "run.json").is_file():  # stopped before the folder became a run
        return "nothing of the run was saved: the same command starts it"
    step = kept_step(out)
    kept = f"its checkpoint of step {step} is kept" if step else "no checkpoint was complete"
    return f"{kept}: continue with modqn train --resume {out}"


def reproduce_out(argv: list[str]) -> Path:
    """The output folder of `modqn reproduce ARGV`: --out's, or runs/reproduce-<preset>."""
    got = _options(argv, "--out", "--preset")
    if got["out"]:
        return Path(got["out"])
    return Path("runs") / f"reproduce-{got['preset'] or 'quick'}"


def reproduce_kept(out: Path) -> str:
    """What a stopped `modqn reproduce` kept, and how to continue."""
    return f"the runs' last complete checkpoints are kept: the same command continues ({out})"
