"""Python's garbage collector in a `modqn` command's process, or in each test process.

    python benchmarks/collector.py [--settled] train --preset smoke --out /tmp/x --force \
        --no-progress
    PYTHONPATH=benchmarks python -m pytest -p collector

The first runs a `modqn` command in this process, with Python's default collector or, with
--settled, as `modqn`'s own process runs it (`modqn.host.collector.settle`), and prints the
wall time, the collections of each generation with their seconds, and the objects tracked at
the end. The second, as a pytest plugin, prints the same for each test process when it ends.
"""

from __future__ import annotations

import atexit
import gc
import os
import sys
import time

_started = time.perf_counter()
_seconds = [0.0, 0.0, 0.0]
_counts = [0, 0, 0]
_began: list[float] = []


def _time_collections(phase: str, info: dict) -> None:
    if phase == "start":
        _began[:] = [time.perf_counter()]
    else:
        _seconds[info["generation"]] += time.perf_counter() - _began[0]
        _counts[info["generation"]] += 1


def _report(name: str) -> str:
    per_generation = ", ".join(
        f"gen {g}: {n} in {s:.2f} s" for g, (n, s) in enumerate(zip(_counts, _seconds, strict=True))
    )
    return (
        f"{name}: wall {time.perf_counter() - _started:.1f} s; collections {per_generation}; "
        f"{len(gc.get_objects())} objects tracked, {gc.get_freeze_count()} frozen"
    )


gc.callbacks.append(_time_collections)


if "pytest" in sys.modules:  # loaded as a pytest plugin (a command's process imports no pytest)
    import pytest

    @pytest.hookimpl(tryfirst=True)  # before tests/conftest.py freezes the heap
    def pytest_sessionfinish(session) -> None:
        name = os.environ.get("PYTEST_XDIST_WORKER", "pytest")
        print(f"\n{_report(name)}", file=sys.__stderr__, flush=True)


def _main() -> None:
    settled = sys.argv[1:2] == ["--settled"]
    argv = sys.argv[2:] if settled else sys.argv[1:]
    atexit.register(lambda: print(_report(f"modqn {argv[0]}"), file=sys.stderr))
    if settled:  # as the `modqn` command runs; it ends the process
        from modqn.cli import console

        sys.argv = ["modqn", *argv]
        console()
    else:
        from modqn.cli import main

        sys.exit(main(argv))


if __name__ == "__main__":
    _main()
