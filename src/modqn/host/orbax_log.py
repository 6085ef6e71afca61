"""Orbax's log during a run folder's saves: kept off the terminal, in the folder's orbax.log."""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator
from pathlib import Path

LOG_NAME = "orbax.log"
"""The file in a run folder that holds Orbax's warnings and errors (with their tracebacks)."""


class _QuietFileHandler(logging.FileHandler):
    """A log file that says nothing where it cannot be opened or written (a full disk, a
    folder gone): the failed save's one-line error already says why."""

    def emit(self, record: logging.LogRecord) -> None:
        with contextlib.suppress(OSError):  # opens the file on the first record (delay=True)
            super().emit(record)

    def handleError(self, record: logging.LogRecord) -> None:
        pass


@contextlib.contextmanager
def orbax_log_kept(run_dir: Path) -> Iterator[None]:
    """Orbax's warnings and errors of the block (it logs through absl's logger, four
    tracebacks for one failed write) go to `run_dir`/orbax.log, created only when something is
    logged, instead of the terminal."""
    logger = logging.getLogger("absl")
    handler = _QuietFileHandler(Path(run_dir) / LOG_NAME, delay=True, encoding="utf-8")
    handler.setLevel(logging.WARNING)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    propagate = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate
        handler.close()
