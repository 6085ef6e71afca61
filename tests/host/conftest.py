"""Run folders that several files of this folder read: trained once per test process.

tests/conftest.py keeps the files that take them in one test process (`SHARED_PROCESS`), so
that the session trains each of them once. A test that changes a run copies it first.
"""

import dataclasses
from pathlib import Path

import pytest

from modqn.config import Config
from modqn.host.runner import train_run

SMOKE = Config.smoke()
"""The smoke preset with 2 seeds: the training program of the CLI and reproduction tests too."""
PART_STEPS = 200


@pytest.fixture(scope="session")
def full_run(tmp_path_factory) -> Path:
    """The smoke preset, 2 seeds, trained to its end."""
    return train_run(SMOKE, tmp_path_factory.mktemp("runs") / "full", seeds=2, progress=False)


@pytest.fixture(scope="session")
def part_run(tmp_path_factory) -> Path:
    """The first `PART_STEPS` steps of `full_run`'s settings, as a resume finds them."""
    train = dataclasses.replace(SMOKE.train, total_steps=PART_STEPS)
    out = tmp_path_factory.mktemp("runs") / "part"
    return train_run(SMOKE.replace(train=train), out, seeds=2, progress=False)
