"""The host loop: MO-Gymnasium environments train, resume and evaluate as JAX ones do."""

import csv
import importlib.util
import json

import numpy as np
import pytest

from modqn.cli import main
from modqn.config import Config, EnvConfig
from modqn.envs.gym_make import FLATTEN
from modqn.evaluation.results import evaluate_runs
from modqn.host.checkpoint import load_run
from modqn.host.gym_loop import HostEnvs, gym_spec

TRAIN = ["train", "--preset", "smoke", "--no-progress", "--train.chunk-steps", "100"]


# breakable-bottles-v0's observation is a Dict: it trains flattened, and run.json says so.
@pytest.mark.parametrize("env_id", ["deep-sea-treasure-v0", "breakable-bottles-v0"])
def test_trains_resumes_and_evaluates(env_id, tmp_path):
    out = tmp_path / "run"
    assert main([*TRAIN, "--env", env_id, "--train.total-steps", "200", "--out", str(out)]) == 0
    assert main(["train", "--resume", str(out), "--train.total-steps", "300", "--no-progress"]) == 0
    run = load_run(out)
    assert run.spec.id == env_id and run.status == "complete"
    wrapper = json.loads((out / "run.json").read_text())["env"].get("observation_wrapper")
    assert wrapper == (FLATTEN if env_id == "breakable-bottles-v0" else None)
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    steps = [int(r["env_step"]) for r in rows]
    assert steps == sorted(steps) and max(steps) <= 300
    result = evaluate_runs([out], episodes=2, json=True, random=True)
    family = len(run.spec.objectives)
    assert np.shape(result["per_model"]["dv"]) == (
        1,
        1 + family + (3 if family == 3 else 0),
        family,
    )
    assert set(result["random_policy"]) == {*run.spec.objectives, "total"}


def test_host_envs_return_the_true_last_observation_and_reset():
    spec = gym_spec("deep-sea-treasure-v0")
    envs = HostEnvs("deep-sea-treasure-v0", 2, spec)
    first = envs.reset(seed=0)
    np.testing.assert_array_equal(first, [[0, 0], [0, 0]])
    last, reward, terminated, truncated, following = envs.step(np.array([1, 3]))  # down, right
    np.testing.assert_array_equal(last[0], [1, 0])  # the first treasure, one row down
    np.testing.assert_allclose(reward[0], [0.7, -1.0])
    assert terminated[0] and not terminated[1]
    np.testing.assert_array_equal(following[0], [0, 0])  # reset for the next step
    np.testing.assert_array_equal(following[1], last[1])
    envs.close()


def test_a_continuous_or_single_objective_env_is_refused_before_any_work(tmp_path, capsys):
    for env_id, message in (
        ("mo-mountaincarcontinuous-v0", "needs a discrete action space"),
        ("CartPole-v1", "needs a vector reward"),
        *(
            [("mo-highway-v0", 'install it with `pip install "mo-gymnasium[highway]"`')]
            if importlib.util.find_spec("highway_env") is None
            else []
        ),
    ):
        out = tmp_path / env_id
        assert main([*TRAIN, "--env", env_id, "--out", str(out)]) == 2
        assert message in capsys.readouterr().err and not out.exists()
    assert Config(env=EnvConfig(id="x")).env.id == "x"
