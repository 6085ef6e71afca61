"""scripts/paper-on-gpu.sh on the CPU at a tiny size: it names what is missing, and runs the
reproduction to its tables and timings."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).parents[1] / "scripts" / "paper-on-gpu.sh"


def _run(args: list[str], extra_path: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHON=sys.executable)
    if extra_path is not None:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(extra_path), env.get("PYTHONPATH")]))
    return subprocess.run(
        ["bash", str(SCRIPT), *args], env=env, capture_output=True, text=True, timeout=900
    )


def test_missing_packages_are_named_with_how_to_bring_them(tmp_path):
    hidden = tmp_path / "hidden"
    (hidden / "gymnasium").mkdir(parents=True)
    (hidden / "gymnasium" / "__init__.py").write_text("raise ImportError('not on this host')\n")
    done = _run([str(tmp_path / "out"), "--no-check"], extra_path=hidden)
    assert done.returncode == 3
    assert "missing Python packages: gymnasium mo_gymnasium" in done.stderr
    assert "scripts/accelerator-wheels.sh DIR" in done.stderr
    assert not (tmp_path / "out").exists()  # nothing started


def test_an_unknown_argument_is_refused():
    done = _run(["somewhere", "--budjet", "10"])
    assert done.returncode == 2 and "unknown argument --budjet" in done.stderr
    done = _run(["somewhere", "--seeds", "0"])
    assert done.returncode == 2
    assert "paper-on-gpu.sh: --seeds needs a positive whole number, got 0" in done.stderr


def test_the_settings_are_checked_before_the_checks_run(tmp_path):
    # The paper preset's chunk is 10,000 steps: 2,000 is refused as `modqn reproduce` would
    # refuse it, before the jit-against-no-jit checks (not turned off here) start.
    done = _run([str(tmp_path / "out"), "--budget", "2000"])
    assert done.returncode == 2
    assert done.stderr.strip() == (
        "paper-on-gpu.sh: --budget: train.total_steps: 2000 must be a multiple of "
        "train.chunk_steps 10000"
    )
    assert not (tmp_path / "out").exists()  # nothing started


@pytest.mark.skipif(sys.platform != "linux", reason="the script is for Linux hosts")
def test_a_tiny_budget_writes_tables_and_timings(tmp_path, reproduced):
    # The reproduction these settings make, trained and evaluated by tests/conftest.py: the
    # script's `modqn reproduce` finds it finished, with the settings it passes, and resumes it.
    out = tmp_path / "out"
    shutil.copytree(reproduced, out / "reproduce")
    (out / "reproduce" / "tables.md").unlink()  # written again by the evaluation
    args = [str(out), "--preset", "smoke", "--budget", "400", "--seeds", "2", "--episodes", "2"]
    done = _run([*args, "--no-check"])
    assert done.returncode == 0, done.stderr[-3000:]
    assert "backend cpu" in (out / "environment.txt").read_text()
    assert (out / "reproduce" / "tables.md").stat().st_size > 0
    timing = json.loads((out / "timing.json").read_text())
    assert timing["reproduce_exit_status"] == 0 and timing["reproduce_s"] > 0
    for variant in ("dv", "nodv"):  # both variants, 2 seeds each, in one program
        assert timing[variant]["steps_done"] == 400 and timing[variant]["members"] == 4
        assert timing[variant]["steps_per_s"] > 0
    phases = timing["reproduce_phases_s"]  # the finished training resumed: seconds of nothing
    assert phases["train"] >= 0 and phases["evaluate"] > 0 and phases["total"] > 0
