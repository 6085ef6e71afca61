"""Crash injection: kill -9 short smoke trainings at random moments, stop others with a signal
during their start-up, continue each, and compare with an uninterrupted run.

Every try starts `modqn train --preset smoke` in a new process and kills it with SIGKILL:
one try in three as soon as its first periodic save begins (an Orbax temporary folder, or
best params without a periodic checkpoint), the others after a random delay up to the
uninterrupted run's own duration. Each killed run is then resumed with `modqn train --resume`
and compared with the uninterrupted one: metrics.csv byte for byte, and the last and best
params by checksum. Prints the tries and how many resumed identical.

The start-up tries (`--startup-tries`) send SIGINT (also to a process started with SIGINT
ignored, as a shell script's background job is), SIGTERM or SIGHUP at a random moment of the
command's start-up: half of them between the instant its handlers are installed
(`modqn.early_stop`, read from /proc/PID/status) and as long after as the uninterrupted run
took to write its run.json (the imports, the checks), the others after its run.json is
written and before the uninterrupted run's first checkpoint would be (the compile). Each must
end with the one-line message and the status 128 + signal, run.json (where written) must say
`interrupted`, and the command the message names (the same one, or `--resume`) must train
the run to the same numbers.

    PYTHONPATH=src python benchmarks/crash_injection.py --tries 12 --startup-tries 12

The processes share one persistent XLA compilation cache (in the work folder), so each one
loads the training program instead of compiling it again.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _env(cache: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["JAX_COMPILATION_CACHE_DIR"] = str(cache)
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    return env


def _train(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """`modqn train` in a new process, its output into `log` (a pipe nobody reads while the
    process runs would fill and stop it)."""
    command = [sys.executable, "-m", "modqn.cli", "train", "--no-progress", *args]
    with open(log, "w") as f:
        return subprocess.Popen(command, env=env, stdout=f, stderr=subprocess.STDOUT)


def _armed(pid: int) -> bool:
    """Whether process `pid` has installed a handler for SIGTERM (its SigCgt mask): a `modqn`
    command's first module has run."""
    try:
        with open(f"/proc/{pid}/status") as status:
            for line in status:
                if line.startswith("SigCgt:"):
                    return bool(int(line.split()[1], 16) >> (signal.SIGTERM - 1) & 1)
    except OSError:
        pass
    return False


STARTUP_SIGNALS = (
    ("SIGINT", signal.SIGINT, False),
    ("SIGINT, ignored at start", signal.SIGINT, True),
    ("SIGTERM", signal.SIGTERM, False),
    ("SIGHUP", signal.SIGHUP, False),
)


def _startup_try(
    args: list[str],
    env: dict[str, str],
    run: Path,
    signum: int,
    ignored: bool,
    since: str,
    after_s: float,
) -> tuple[int, list[str], float]:
    """`modqn train ARGS --out RUN` sent `signum` `after_s` seconds after `since`: its handlers
    installed ("armed") or its run.json written ("run.json"). (exit status, stderr lines,
    seconds from the start to the handlers)."""
    command = [sys.executable, "-m", "modqn.cli", "train", "--no-progress", *args]
    command += ["--out", str(run)]
    if ignored:  # as a shell script starts a background job
        command = ["sh", "-c", 'trap "" INT; exec "$0" "$@"', *command]
    started = time.perf_counter()
    proc = subprocess.Popen(
        command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    while not _armed(proc.pid) and proc.poll() is None:
        time.sleep(0.0005)
    armed_s = time.perf_counter() - started
    while since == "run.json" and not (run / "run.json").exists() and proc.poll() is None:
        time.sleep(0.0005)
    time.sleep(after_s)
    proc.send_signal(signum)
    _, err = proc.communicate()
    return proc.returncode, [x for x in err.splitlines() if "cpu_aot_loader" not in x], armed_s


def _expected_line(run: Path, signum: int) -> str:
    """The one line a `modqn train` stopped by `signum` must print, from its run folder."""
    by = "" if signum == signal.SIGINT else f" ({signal.Signals(signum).name})"
    if not (run / "run.json").exists():
        said = "nothing of the run was saved: the same command starts it"
        return f"modqn train: interrupted{by}; {said}"
    info = json.loads((run / "run.json").read_text())
    step = info["steps_done"] if info["status"] == "interrupted" else "(run.json not interrupted)"
    kept = f"its checkpoint of step {step} is kept" if step else "no checkpoint was complete"
    return f"modqn train: interrupted{by}; {kept}: continue with modqn train --resume {run}"


def _startup_tries(tries, common, env, work, rng, windows, expected) -> list[str]:
    """The start-up tries, half from the handlers' installation and half from run.json's
    writing (`windows`: the longest delay from each), each stopped, checked, continued and
    compared; the failures."""
    failures = []
    identical = 0
    for i in range(tries):
        name, signum, ignored = STARTUP_SIGNALS[i % len(STARTUP_SIGNALS)]
        since = ("armed", "run.json")[i // len(STARTUP_SIGNALS) % 2]
        run = work / f"startup-{i}"
        shutil.rmtree(run, ignore_errors=True)
        after_s = rng.uniform(0, windows[since])
        code, err, armed_s = _startup_try(common, env, run, signum, ignored, since, after_s)
        began = (run / "run.json").exists()
        clean = (code, err) == (128 + signum, [_expected_line(run, signum)])
        again = ["--resume", str(run)] if began else [*common, "--out", str(run)]
        command = [sys.executable, "-m", "modqn.cli", "train", "--no-progress", *again]
        resumed = subprocess.run(command, env=env, capture_output=True, text=True)
        same = resumed.returncode == 0 and _fingerprint(run) == expected
        identical += clean and same
        moment = f"{after_s:.2f} s after its {'handlers' if since == 'armed' else since}"
        phase = "its work had begun" if began else "before its work"
        result = "one line, continued identical" if clean and same else "FAILED"
        print(
            f"startup try {i}: {name} {moment} (handlers {armed_s:.2f} s after its start), "
            f"{phase}: status {code}; {result}",
            flush=True,
        )
        if not (clean and same):
            failures.append(
                f"startup try {i}: stderr {err[-5:]}; continued {resumed.stderr[-1000:]}"
            )
    print(f"start-up tries {tries}: stopped cleanly and continued identical {identical}")
    return failures


def _in_first_save(run: Path) -> bool:
    """Whether the run's first periodic save has begun and not finished."""
    periodic, best = run / "checkpoints", run / "best"
    try:
        names = [p.name for p in periodic.iterdir()] if periodic.is_dir() else []
        best_names = [p.name for p in best.iterdir()] if best.is_dir() else []
    except OSError:
        return False
    if any(n.isdigit() for n in names):
        return False
    return any("tmp" in n for n in names + best_names) or any(n.isdigit() for n in best_names)


def _fingerprint(run: Path) -> str:
    import numpy as np

    from modqn.host.checkpoint import load_run

    digest = hashlib.sha256((run / "metrics.csv").read_bytes())
    for which in ("last", "best"):
        for leaf in __import__("jax").tree.leaves(load_run(run, which).params):
            digest.update(np.ascontiguousarray(np.asarray(leaf)).tobytes())
    return digest.hexdigest()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tries", type=int, default=12)
    parser.add_argument("--startup-tries", type=int, default=0, help="start-up signals")
    parser.add_argument("--steps", type=int, default=400, help="train.total-steps of each run")
    parser.add_argument("--seed", type=int, default=0, help="of the kill moments")
    parser.add_argument("--work", type=Path, default=None, help="folder (default: a temporary one)")
    parser.add_argument("--keep", action="store_true", help="keep the work folder")
    args = parser.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="modqn-crash-"))
    work.mkdir(parents=True, exist_ok=True)
    env = _env(work / "xla-cache")
    rng = random.Random(args.seed)
    common = ["--preset", "smoke", "--train.total-steps", str(args.steps)]

    reference = work / "reference"
    shutil.rmtree(reference, ignore_errors=True)
    logs = work / "logs"
    logs.mkdir(exist_ok=True)
    _train([*common, "--out", str(reference)], env, logs / "warm-up.log").wait()  # the cache
    shutil.rmtree(reference)
    started = time.perf_counter()
    proc = _train([*common, "--out", str(reference)], env, logs / "reference.log")
    while proc.poll() is None and not (reference / "run.json").exists():
        time.sleep(0.005)
    began_s = time.perf_counter() - started  # the start-up: until the run folder is a run
    while proc.poll() is None and not any((reference / "checkpoints").glob("[0-9]*")):
        time.sleep(0.005)
    saved_s = time.perf_counter() - started  # and its first checkpoint (the compile before)
    if proc.wait() != 0:
        print(f"the uninterrupted run failed: see {logs / 'reference.log'}")
        return 1
    duration = time.perf_counter() - started
    expected = _fingerprint(reference)
    print(
        f"uninterrupted run: {duration:.1f} s, run.json after {began_s:.1f} s, its first "
        f"checkpoint after {saved_s:.1f} s; fingerprint {expected[:16]}",
        flush=True,
    )
    windows = {"armed": began_s, "run.json": saved_s - began_s}
    startup_failures = _startup_tries(args.startup_tries, common, env, work, rng, windows, expected)

    counts = {"tries": 0, "identical": 0, "first_save": 0, "finished_before_kill": 0}
    failures = []
    for i in range(args.tries):
        run = work / f"try-{i}"
        shutil.rmtree(run, ignore_errors=True)
        targeted = i % 3 == 0
        proc = _train([*common, "--out", str(run)], env, logs / f"try-{i}.log")
        deadline = time.perf_counter() + (duration * 1.5 if targeted else rng.uniform(0, duration))
        while proc.poll() is None and time.perf_counter() < deadline:
            if targeted and _in_first_save(run):
                break
            time.sleep(0.0005 if targeted else 0.01)
        in_first_save = _in_first_save(run)
        if proc.poll() is None:
            proc.kill()
            moment = "during the first save" if in_first_save else "mid-run"
        else:
            moment = "after it finished"
            counts["finished_before_kill"] += 1
        proc.wait()
        counts["tries"] += 1
        counts["first_save"] += in_first_save
        resumed = subprocess.run(
            [sys.executable, "-m", "modqn.cli", "train", "--resume", str(run), "--no-progress"],
            env=env,
            capture_output=True,
            text=True,
        )
        if not (run / "run.json").exists() and resumed.returncode != 0:
            # killed before run.json: the same command starts the run again
            resumed = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "modqn.cli",
                    "train",
                    "--no-progress",
                    *common,
                    "--out",
                    str(run),
                ],
                env=env,
                capture_output=True,
                text=True,
            )
        same = resumed.returncode == 0 and _fingerprint(run) == expected
        counts["identical"] += same
        result = "identical" if same else f"DIFFERENT (rc {resumed.returncode})"
        print(f"try {i}: killed {moment}; resumed {result}", flush=True)
        if not same:
            failures.append((i, resumed.stderr[-2000:]))
    print(
        f"tries {counts['tries']}, identical resumes {counts['identical']} "
        f"(killed during the first save: {counts['first_save']}, finished before the kill: "
        f"{counts['finished_before_kill']})"
    )
    for i, err in failures:
        print(f"--- try {i} ---\n{err}")
    for failure in startup_failures:
        print(f"--- {failure}")
    if not args.keep and args.work is None:
        shutil.rmtree(work, ignore_errors=True)
    return 0 if not (failures or startup_failures) else 1


if __name__ == "__main__":
    sys.exit(main())
