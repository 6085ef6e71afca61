"""Signals during a command: SIGTERM and SIGHUP stop it as Ctrl-C does, and a second Ctrl-C is
ignored while the first is handled."""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)


class Stopped(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where the signal arrives: it takes Ctrl-C's path (the last
    complete checkpoint kept, the run marked interrupted)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_stopped(signum, frame) -> None:
    raise Stopped(signum)


@contextlib.contextmanager
def stopping_on_signals() -> Iterator[None]:
    """For the block, SIGTERM and SIGHUP raise `Stopped` and SIGINT raises KeyboardInterrupt,
    also in a process started with SIGINT ignored (a background job of a shell script, which
    `kill -INT` should still stop); the handlers are as they were after. Only the main thread
    can set them: elsewhere the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    for signum in STOP_SIGNALS:
        handler = signal.default_int_handler if signum == signal.SIGINT else _raise_stopped
        previous[signum] = signal.signal(signum, handler)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """Ctrl-C (and SIGTERM, SIGHUP) ignored for the block (the work that follows a first one:
    saying where the run stands, closing the store); as it was after. Only the main thread
    can set it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signum: signal.signal(signum, signal.SIG_IGN) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
