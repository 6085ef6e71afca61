"""The modqn command line end to end on the smoke preset, and its refusals.

Training runs use 2 seeds, as the runner and reproduction tests do: one compiled program.
"""

import json
import subprocess
import sys

import numpy as np
import pytest

from modqn.cli import main, parse_priorities
from modqn.config import ConfigError
from modqn.evaluation.paper_results import PAPER_PRIORITY_SETS


def test_importing_modqn_leaves_jax_to_be_configured():
    # No module starts JAX's backend when imported: `modqn` sets XLA_FLAGS before it starts
    # (`use_one_core_xla_flags`), and a user can still configure JAX after importing modqn.
    code = (
        "import jax, modqn, modqn.cli, modqn.envs.cleaner.gym_env, modqn.host.runner, "
        "modqn.apps.reproduce, modqn.evaluation.rollouts, modqn.apps.play, "
        "modqn.evaluation.video, modqn.apps.bench.train_bench, modqn.host.gym_loop; "
        "jax.config.update('jax_num_cpu_devices', 2); "
        "assert len(jax.devices('cpu')) == 2, jax.devices()"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_parse_priorities():
    assert parse_priorities("0.5,0.3,0.2") == (0.5, 0.3, 0.2)
    assert parse_priorities("1 0 0") == (1.0, 0.0, 0.0)
    assert parse_priorities(None) is None
    with pytest.raises(ConfigError, match="non-negative"):
        parse_priorities("1,-1,1")
    with pytest.raises(ConfigError, match="numbers"):
        parse_priorities("a,b,c")


TRAIN_SMOKE = ["train", "--preset", "smoke", "--seeds", "2", "--no-progress"]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    assert main([*TRAIN_SMOKE, "--out", str(out)]) == 0
    return out


def test_train_smoke_then_refuse_to_overwrite(trained, capsys):
    out = trained
    argv = [*TRAIN_SMOKE, "--out", str(out)]
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "complete" and info["variant"] == "dv"
    config = json.loads((out / "config.json").read_text())
    assert config["preset"] == "smoke" and config["train"]["total_steps"] == 400
    before = (out / "metrics.csv").read_text()
    assert main(argv) == 2
    assert "already exists" in capsys.readouterr().err
    assert (out / "metrics.csv").read_text() == before


def test_evaluate_and_render_a_trained_run(trained, tmp_path, capsys):
    capsys.readouterr()
    # The reproduction's evaluation shapes (the paper's ten sets, 2 episodes): one program.
    figure = tmp_path / "figures" / "sets.png"
    argv = [
        "evaluate",
        str(trained),
        "--episodes",
        "2",
        "--random",
        "--json",
        "--plot",
        str(figure),
    ]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # A figure file of another kind is refused before any run is loaded.
    assert main(["evaluate", str(tmp_path / "no-run"), "--plot", str(tmp_path / "sets.txt")]) == 2
    assert "plot: " in (err := capsys.readouterr().err) and "is not a .png, .pdf, .svg" in err
    assert not (tmp_path / "sets.txt").exists()
    assert result["episodes"] == 2 and result["runs"][0]["seeds"] == [0, 1]
    assert set(result["random_policy"]) == {"ca", "fc", "rg", "total"}
    assert np.shape(result["per_model"]["dv"]) == (2, len(PAPER_PRIORITY_SETS), 3)
    rows = result["variants"]["dv"]
    assert [row["priorities"] for row in rows] == [list(p) for p in PAPER_PRIORITY_SETS]
    for row in rows:  # the total is the sum of the objectives' means
        assert row["total"] == pytest.approx(row["ca"] + row["fc"] + row["rg"], abs=1e-4)
    video = tmp_path / "episode.gif"
    argv = ["render", str(trained), "--out", str(video), "--seed-index", "1", "--episode", "1"]
    assert main([*argv, "--max-steps", "50"]) == 0
    assert f"video written to {video}" in capsys.readouterr().out
    from PIL import Image

    with Image.open(video) as gif:
        assert gif.n_frames == 50
    # A bad priority vector or seed index is named, and nothing is written.
    assert (
        main(["render", str(trained), "--out", str(tmp_path / "x.gif"), "--priorities", "1,1"]) == 2
    )
    assert (
        main(["render", str(trained), "--out", str(tmp_path / "y.gif"), "--seed-index", "2"]) == 2
    )
    err = capsys.readouterr().err
    assert "expected 3" in err and "seed_index" in err
    assert not (tmp_path / "x.gif").exists() and not (tmp_path / "y.gif").exists()


def test_ctrl_c_says_how_to_continue_and_warnings_are_one_line(trained, monkeypatch, capsys):
    import warnings

    import modqn.host.runner as runner
    from modqn.host.checkpoint import RunWarning

    def interrupted(*args, **kwargs):
        warnings.warn("checkpoint x is damaged", RunWarning, stacklevel=1)
        raise KeyboardInterrupt

    monkeypatch.setattr(runner, "train_run", interrupted)
    assert main(["train", "--resume", str(trained), "--no-progress"]) == 130
    err = capsys.readouterr().err
    done = json.loads((trained / "run.json").read_text())["steps_done"]
    assert done > 0
    hint = f"its checkpoint of step {done} is kept: continue with modqn train --resume {trained}"
    assert f"modqn train: interrupted; {hint}" in err and "Traceback" not in err
    assert "modqn: warning: checkpoint x is damaged\n" in err and "warnings.warn" not in err


def test_version_and_resume_with_another_out(trained, tmp_path, capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.startswith("modqn ")
    other = tmp_path / "other"
    assert main(["train", "--resume", str(trained), "--out", str(other), "--no-progress"]) == 2
    assert "a resumed run stays in its folder" in capsys.readouterr().err
    assert not other.exists()


def test_bad_flag_fails_before_any_work(tmp_path):
    out = tmp_path / "bad"
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--preset", "smoke", "--out", str(out), "--train.learning-rate", "-1"])
    assert exit_info.value.code != 0
    assert not out.exists()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "runs/x", "--swap", "fc"], "--swap: expected OBJECTIVE=RUN_DIR, got 'fc'"),
        (
            ["train", "--train.init-modules", "ca=a", "ca=b"],
            "--train.init-modules: an objective is repeated",
        ),
        (["train", "--env.max-chargers", "4"], "env.max_chargers: must lie in [0, 3], got 4"),
    ],
)
def test_flags_are_refused_by_the_parser_naming_them(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    assert message in " ".join(capsys.readouterr().err.replace("│", " ").split())


def test_a_negative_seed_is_named_and_nothing_is_written(tmp_path, capsys):
    out = tmp_path / "bad"
    assert main(["train", "--preset", "smoke", "--out", str(out), "--seed", "-1"]) == 2
    assert "seed: the seeds must lie in [0, 2**32), got -1 to -1" in capsys.readouterr().err
    assert not out.exists()


def test_unknown_command_and_help(capsys):
    assert main(["fly"]) == 2
    assert "unknown command" in capsys.readouterr().err
    assert main(["--help"]) == 0
    assert "reproduce" in capsys.readouterr().out


def test_resume_continues_with_the_runs_own_settings(tmp_path, capsys):
    out = tmp_path / "run"
    common = ["--preset", "smoke", "--seeds", "2", "--no-progress", "--train.total-steps", "200"]
    assert main(["train", *common, "--out", str(out)]) == 0
    assert json.loads((out / "run.json").read_text())["steps_done"] == 200
    before = (out / "metrics.csv").read_text()
    assert main(["train", "--resume", str(out), "--seeds", "1", "--no-progress"]) == 2
    assert "the run has seeds [0, 1]" in capsys.readouterr().err
    assert (out / "metrics.csv").read_text() == before
    # Without flags the run's own config, variant and seeds are taken.
    assert main(["train", "--resume", str(out), "--train.total-steps", "400", "--no-progress"]) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["steps_done"] == 400 and info["status"] == "complete" and info["seeds"] == [0, 1]


def test_the_default_preset_gives_each_environment_its_own_settings(monkeypatch, tmp_path, capsys):
    import modqn.host.runner as runner

    trained = []

    def recorded(config, *args, **kwargs):
        trained.append(config)
        raise ConfigError("recorded")  # nothing trains

    monkeypatch.setattr(runner, "train_run", recorded)
    envs = ([], ["--env", "corridor-v0"], ["--env.id=deep-sea-treasure-jax-v0"])
    for env in (*envs, ["--env.id", "minecart-jax-v0"]):
        assert main(["train", *env, "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    settings = [
        (c.env.id, c.env.energy_start_spread, c.train.reward_coupling, c.train.discount)
        for c in trained
    ]
    assert settings == [
        ("cleaner-v0", 0.9, 0.3, 0.99),
        ("corridor-v0", 0.0, 0.1, 0.99),
        ("deep-sea-treasure-jax-v0", 0.0, 0.1, 0.95),
        ("minecart-jax-v0", 0.0, 0.1, 0.99),
    ]
    budgets = [
        (c.train.total_steps, c.train.replay_size, c.train.epsilon_end, c.eval.epsilon)
        for c in trained
    ]
    assert budgets == [(100_000, 100_000, 0.3, 0.0)] * 3 + [(1_000_000, 1_000_000, 0.3, 0.05)]
    capsys.readouterr()
    argv = ["train", "--env", "corridor-v0", "--env.energy-start-spread", "0.5"]
    with pytest.raises(SystemExit) as exit_info:  # asked for: refused by the parser, by name
        main([*argv, "--out", str(tmp_path / "run")])
    assert exit_info.value.code == 2 and len(trained) == 4
    err = " ".join(capsys.readouterr().err.replace("│", " ").split())
    assert "env.energy_start_spread: a Cleaner option, which corridor-v0 does not take" in err


def test_module_flags_reach_the_config_and_a_missing_source_is_named(tmp_path, capsys):
    out, nowhere = tmp_path / "added", tmp_path / "nowhere"
    argv = ["train", "--preset", "smoke", "--out", str(out), "--no-progress"]
    modules = ["--train.init-modules", f"ca={nowhere}", "--train.frozen", "ca", "fc"]
    assert main([*argv, *modules]) == 2
    err = capsys.readouterr().err
    assert "train.init_modules ca:" in err and str(nowhere) in err
    assert not out.exists()
    assert main([*argv, "--train.frozen", "ca", "xx"]) == 2  # the env's objectives, before work
    assert "train.frozen: unknown objective 'xx', use ca, fc, rg" in capsys.readouterr().err
    assert not out.exists()


def test_the_command_ends_at_once_after_ctrl_c(monkeypatch):
    import modqn.cli as cli

    class Ended(Exception):
        pass

    def fake_exit(code):  # os._exit would end the test process too
        raise Ended(code)

    monkeypatch.setattr(cli.os, "_exit", fake_exit)
    monkeypatch.setattr(cli, "main", lambda: 130)
    with pytest.raises(Ended) as ended:
        cli.console()
    assert ended.value.args == (130,)

    class ClosedPipe:  # `modqn train ... | head`, the reader gone
        def flush(self):
            raise BrokenPipeError

    monkeypatch.setattr(cli.sys, "stdout", ClosedPipe())
    with pytest.raises(Ended) as ended:
        cli.console()
    assert ended.value.args == (130,)
    monkeypatch.undo()
    monkeypatch.setattr(cli, "main", lambda: 2)
    with pytest.raises(SystemExit) as exited:  # other codes leave through Python's exit
        cli.console()
    assert exited.value.code == 2
