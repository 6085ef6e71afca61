"""One training process per run folder: an advisory lock on `<run folder>/.lock`.

Two processes training into one folder would interleave their metrics rows and delete each
other's checkpoints. The lock is an `fcntl.flock`, so the system releases it when its process
ends, however it ends: a killed run leaves no stale lock behind.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

from modqn.host.checkpoint import RunError

try:
    import fcntl
except ImportError:  # not POSIX: runs are not locked
    fcntl = None

LOCK_NAME = ".lock"


def _in_use_error(folder: Path) -> RunError:
    return RunError(
        f"{folder}: another process is training this run (it holds {folder / LOCK_NAME}); "
        "wait for it to finish or stop it first"
    )


def _open_lock(folder: Path):
    path = Path(folder) / LOCK_NAME
    try:
        return open(path, "a")
    except OSError as error:
        raise RunError(f"{path}: cannot open the run's lock file ({error})") from error


def check_not_in_use(folder: Path) -> None:
    """Raise RunError if a process holds `folder`'s lock (before anything would touch it)."""
    if (Path(folder) / LOCK_NAME).is_file():  # (hold_run would create it)
        with hold_run(folder):
            pass


@contextlib.contextmanager
def hold_run(folder: Path) -> Iterator[None]:
    """Hold `folder`'s lock for the block, or raise RunError if another process holds it."""
    if fcntl is None:
        yield
        return
    with _open_lock(folder) as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise _in_use_error(Path(folder)) from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
