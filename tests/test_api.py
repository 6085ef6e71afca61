"""Any environment end to end: toy JAX envs through the CLI, the Python API, and refusals."""

import dataclasses
import json

import numpy as np
import pytest

import modqn
from modqn.cli import main
from modqn.config import Config, ConfigError
from modqn.envs import EnvSpecError
from modqn.envs.toy import Corridor
from modqn.host.checkpoint import load_run

SMOKE = ["train", "--preset", "smoke", "--no-progress", "--train.total-steps", "200"]


@pytest.fixture(scope="module")
def corridor_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "corridor"
    assert main([*SMOKE, "--env", "corridor-v0", "--out", str(out)]) == 0
    return out


def test_a_two_objective_env_trains_through_the_cli_and_is_evaluated(corridor_run, capsys):
    run = load_run(corridor_run)
    assert run.spec.id == "corridor-v0" and run.spec.objectives == ("left", "right")
    header = (corridor_run / "metrics.csv").read_text().splitlines()[0]
    assert header.split(",")[3:5] == ["ret_left", "ret_right"]
    capsys.readouterr()
    assert main(["evaluate", str(corridor_run), "--json", "--episodes", "2"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["objectives"] == ["left", "right"]
    assert [row["priorities"] for row in result["variants"]["dv"]] == [[1, 1], [1, 0], [0, 1]]
    assert np.shape(result["per_model"]["dv"]) == (1, 3, 2)


def test_priorities_of_the_wrong_length_name_the_envs_objectives(corridor_run, capsys):
    assert main(["evaluate", str(corridor_run), "--priorities", "1,1,1"]) == 2
    assert "expected 2 weights (left, right)" in capsys.readouterr().err
    with pytest.raises(ConfigError, match=r"train.priorities: expected 2 weights \(left, right\)"):
        modqn.train(
            Config.smoke().replace(train=Config.smoke().train.__class__(priorities=(1, 1, 1))),
            env="corridor-v0",
            out=corridor_run.parent / "never",
        )
    assert not (corridor_run.parent / "never").exists()


def test_a_swap_from_another_environment_is_refused_by_name(corridor_run, tmp_path, capsys):
    grid = tmp_path / "grid"
    assert main([*SMOKE, "--env", "grid-v0", "--out", str(grid)]) == 0  # 4 actions, 3 objectives
    assert load_run(grid).spec.num_actions == 4
    capsys.readouterr()
    assert main(["evaluate", str(grid), "--swap", f"tl={corridor_run}"]) == 2
    err = capsys.readouterr().err  # tl is one of grid's objectives: the environments differ
    assert f"--swap tl={corridor_run}: environment corridor-v0" in err
    assert "does not match grid-v0" in err
    assert main(["evaluate", str(corridor_run), "--swap", f"left={grid}"]) == 2
    assert "does not match" in capsys.readouterr().err


def test_the_python_api_trains_and_loads_a_policy_that_checks_its_inputs(tmp_path):
    run = modqn.train(Config.smoke(), env="corridor-v0", out=tmp_path / "api")
    policy = modqn.load(run.path)
    assert policy.gamma == Config.smoke().train.discount
    obs = np.eye(7, dtype=np.float32)[3]
    assert policy.eval(obs, [1.0, 0.0]) in (0, 1)
    actions = policy.act(np.stack([obs, obs]), [0.0, 1.0])
    assert actions.shape == (2,) and policy.last_decision_values.shape == (2, 2)
    with pytest.raises(ValueError, match=r"corridor-v0 observations are \[7\]"):
        policy.act(np.zeros((2, 5), np.float32), [1.0, 1.0])
    with pytest.raises(ValueError, match=r"w: expected \[2\] or \[B, 2\] \(left, right\)"):
        policy.act(np.stack([obs]), [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])


class ShortCorridor(Corridor):
    def spec(self, params):
        return dataclasses.replace(super().spec(params), id="short-corridor-v0")


def test_a_protocol_env_object_trains_through_the_api(tmp_path):
    with pytest.raises(EnvSpecError, match="'corridor-v0' is registered already"):
        modqn.train(Config.smoke(), env=Corridor(length=5), out=tmp_path / "taken")
    run = modqn.train(Config.smoke(), env=ShortCorridor(length=5), out=tmp_path / "five")
    assert run.spec.observation_shape == (5,) and run.spec.id == "short-corridor-v0"
    assert modqn.load(run.path).eval(np.eye(5, dtype=np.float32)[2], [1, 0]) in (0, 1)
