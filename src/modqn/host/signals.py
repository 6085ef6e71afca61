"""Signals during a command: SIGTERM and SIGHUP stop it as Ctrl-C does, never inside Orbax's
saving or a garbage collector's callback, and a second Ctrl-C is ignored while the first is
handled."""

from __future__ import annotations

import contextlib
import gc
import os
import signal
import threading
from collections.abc import Iterator

from modqn.early_stop import STOP_SIGNALS

RETRY_S = 0.01
"""A stop that arrives in a garbage collector's callback is sent again after this long."""


class Stopped(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where the signal arrives: it takes Ctrl-C's path (the last
    complete checkpoint kept, the run marked interrupted)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


class _Held:
    """Stops held back by `stops_held` (its depth) and the one that arrived meanwhile."""

    depth = 0
    pending: int | None = None


def _in_gc_callback(frame) -> bool:
    """Whether `frame` runs inside one of `gc.callbacks` (JAX's `_xla_gc_callback`): Python
    prints an exception raised there as "Exception ignored" and carries on."""
    codes = {getattr(callback, "__code__", None) for callback in gc.callbacks}
    while frame is not None:
        if frame.f_code in codes:
            return True
        frame = frame.f_back
    return False


def _stop(signum: int, frame) -> None:
    if _Held.depth:
        _Held.pending = _Held.pending or signum
        return
    if _in_gc_callback(frame):
        threading.Timer(RETRY_S, os.kill, (os.getpid(), signum)).start()
        return
    raise KeyboardInterrupt if signum == signal.SIGINT else Stopped(signum)


@contextlib.contextmanager
def stopping_on_signals() -> Iterator[None]:
    """For the block, SIGTERM and SIGHUP raise `Stopped` and SIGINT raises KeyboardInterrupt,
    also in a process started with SIGINT ignored (a background job of a shell script, which
    `kill -INT` should still stop); the handlers are as they were after. Only the main thread
    can set them: elsewhere the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signum: signal.signal(signum, _stop) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def stops_held() -> Iterator[None]:
    """A stop that arrives during the block (an Orbax save or restore, whose asyncio event
    loop a KeyboardInterrupt would leave half closed, to print tracebacks later) is raised
    when the block ends; blocks nest. Only the main thread gets signals: elsewhere the block
    runs as it is. Outside `stopping_on_signals` it changes nothing."""
    if threading.current_thread() is not threading.main_thread():  # signals reach main alone
        yield
        return
    _Held.depth += 1
    signum = None
    try:
        yield
    finally:  # where the block failed, its error is what ends the command
        _Held.depth -= 1
        if _Held.depth == 0:
            signum, _Held.pending = _Held.pending, None
    if signum is not None:
        raise KeyboardInterrupt if signum == signal.SIGINT else Stopped(signum)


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
