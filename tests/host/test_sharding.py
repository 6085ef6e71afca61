"""Members over devices: a sharded training equals its members trained alone, resumes, and
evaluates on another device count; runs that cannot share a program are refused up front."""

import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from modqn.config import Config, ConfigError
from modqn.evaluation.results import evaluate_loaded
from modqn.host.checkpoint import load_run
from modqn.host.metrics import read_metrics
from modqn.host.runner import Job, train_run, train_runs
from modqn.host.sharding import usable_devices

HERE = Path(__file__).parent


@pytest.mark.parametrize(
    ("members", "devices", "used"), [(12, 8, 6), (12, 2, 2), (3, 2, 1), (1, 8, 1), (16, 8, 8)]
)
def test_the_mesh_takes_the_most_devices_that_share_the_members_evenly(members, devices, used):
    assert usable_devices(members, list(range(devices))) == used


def test_two_forced_host_devices_train_resume_and_evaluate_as_one_device_would(tmp_path, full_run):
    env = dict(os.environ)
    flags = re.sub(r"--xla_force_host_platform_device_count=\d+", "", env.get("XLA_FLAGS", ""))
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count=2".strip()
    env["PYTHONPATH"] = os.pathsep.join(
        [str(HERE.parents[1] / "src"), *filter(None, [env.get("PYTHONPATH")])]
    )
    group = tmp_path / "group"
    done = subprocess.run(
        [sys.executable, str(HERE / "sharded_probe.py"), str(group)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    probe = json.loads(done.stdout.strip().splitlines()[-1])
    assert probe["devices"] == 2 and probe["mesh"] == 2  # 4 members, 2 on each device
    assert probe["steps_done"] == [Config.smoke().train.total_steps] * 2
    assert [t["devices"] for t in probe["timing"]] == [2, 2]
    # Here, on one device: MODQN-DV's two seeds, the first device's share, are full_run's
    # (the same settings, tests/host/conftest.py); MODQN's seed 1, second on the other device,
    # is trained alone. Bit for bit the sharded runs', and evaluated to the same returns.
    assert jax.device_count() == 1
    config = Config.smoke()
    nodv = config.replace(train=dataclasses.replace(config.train, decision_values=False))
    alone = train_run(nodv, tmp_path / "alone", 1, 1, progress=False)
    for name, one, seeds in (("dv", full_run, slice(0, 2)), ("nodv", alone, slice(1, 2))):
        mine = [str(s) for s in range(seeds.start, seeds.stop)]
        rows = [r for r in read_metrics(group / name / "metrics.csv") if r["seed"] in mine]
        assert rows and read_metrics(one / "metrics.csv") == rows
        sharded, theirs = load_run(group / name, "best"), load_run(one, "best")
        assert sharded.variant == theirs.variant == name
        params = jax.tree.map(lambda x, s=seeds: x[s], sharded.params)
        for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(theirs.params), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        a, b = evaluate_loaded([sharded, theirs], np.ones((1, 3)), episodes=2)
        np.testing.assert_array_equal(a.returns[0, seeds], b.returns[0])


def _job(tmp_path, name: str, **train) -> Job:
    config = Config.smoke()
    config = config.replace(train=dataclasses.replace(config.train, **train))
    return Job(name, config, tmp_path / name, seeds=1)


@pytest.mark.parametrize(
    ("other", "said"),
    [
        ({"learning_rate": 1e-3}, "differ in more than the variant"),
        ({"total_steps": 800}, "train.total_steps 800 against 400"),
    ],
)
def test_runs_that_cannot_share_a_program_are_refused_before_any_folder(tmp_path, other, said):
    jobs = [_job(tmp_path, "a"), _job(tmp_path, "b", decision_values=False, **other)]
    with pytest.raises(ConfigError, match=said):
        train_runs(jobs, progress=False)
    assert not any(job.out.exists() for job in jobs)


def test_two_runs_into_one_folder_are_refused(tmp_path):
    job = _job(tmp_path, "a")
    with pytest.raises(ConfigError, match="a run folder each"):
        train_runs([job, dataclasses.replace(job, name="b")], progress=False)
    assert not job.out.exists()


def test_runs_stopped_between_their_saves_resume_as_if_never_stopped(tmp_path, monkeypatch):
    import modqn.host.checkpoint as ckpt

    if jax.default_backend() != "cpu":
        pytest.skip("train.seed_layout 'auto' maps the members on CPU only")
    jobs = [_job(tmp_path / "whole", "dv"), _job(tmp_path / "whole", "nodv", decision_values=False)]
    train_runs(jobs, progress=False)
    save = ckpt.CheckpointStore.save

    def stopped(self, step, *args):  # the second folder's save of step 300 never happens
        if self.run_dir.name == "nodv" and step == 300:
            raise KeyboardInterrupt
        return save(self, step, *args)

    monkeypatch.setattr(ckpt.CheckpointStore, "save", stopped)
    cut = [dataclasses.replace(job, out=tmp_path / "cut" / job.name) for job in jobs]
    with pytest.raises(KeyboardInterrupt):
        train_runs(cut, progress=False)
    assert [json.loads((j.out / "run.json").read_text())["steps_done"] for j in cut] == [300, 200]
    monkeypatch.setattr(ckpt.CheckpointStore, "save", save)
    train_runs([dataclasses.replace(job, resume=True) for job in cut], progress=False)
    for whole, resumed in zip(jobs, cut, strict=True):  # nodv caught up alone, then both
        a, b = load_run(whole.out, "last"), load_run(resumed.out, "last")
        for x, y in zip(jax.tree.leaves(a.params), jax.tree.leaves(b.params), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert (whole.out / "metrics.csv").read_text() == (resumed.out / "metrics.csv").read_text()
