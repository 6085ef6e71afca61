"""Started in a pinned process by tests/host/test_reliability.py and test_parallel.py (not a
test file): a worker that says it is waiting, then waits until it is stopped.

It waits as a training worker does, in short blocking calls with the interpreter between them,
where Python runs a signal's handler. A stand-in blocked in one read that never returns (input()
on a pipe) is not one: a SIGINT that arrives after Python last looked for signals and before
the read begins is only noted by Python's C-level handler, the read is not interrupted, and
the process waits forever with the signal noted."""

import time


def main(args: list[str]) -> None:
    print("waiting", flush=True)
    while True:
        time.sleep(0.05)
