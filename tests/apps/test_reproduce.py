"""End to end on the smoke preset: train both variants, evaluate, tables, figures, CLI faces."""

import json
import shutil

import numpy as np
import pytest

from modqn.apps.reproduce import print_results, random_lines, reproduce
from modqn.config import ConfigError
from modqn.evaluation.paper_results import PAPER_PRIORITY_SETS
from modqn.evaluation.plots import read_metrics
from modqn.evaluation.reporting import Table, headline_counts
from modqn.evaluation.results import evaluate_loaded, evaluate_runs, summarise
from modqn.host.checkpoint import RunError, RunWarning


def test_reproduce_writes_everything(reproduced):
    for name in (
        "tables.md",
        "table_dv.tex",
        "table_nodv.tex",
        "tables.csv",
        "comparison.md",
        "training_curves.png",
        "priority_sets.png",
        "decision_values.png",
        "episode.gif",
        "results.json",
    ):
        assert (reproduced / name).stat().st_size > 0, name
    results = json.loads((reproduced / "results.json").read_text())
    assert results["episodes"] == 2 and len(results["priority_sets"]) == 10
    per_seed = np.array(results["per_seed_mean_returns"]["dv"])
    assert per_seed.shape == (2, 10, 3)
    sums = np.array(results["tables"]["dv"]["sums"])
    np.testing.assert_allclose(sums[:, :3], per_seed.mean(0), atol=1e-3)
    assert results["headline_counts"]["paper_numbers"]["total_better_with_dv"] == 7
    # Ours: recounted from the written tables (results.json's sums).
    sets = np.array(results["priority_sets"])
    written = [Table(v, sets, np.array(results["tables"][v]["sums"])) for v in ("dv", "nodv")]
    assert results["headline_counts"]["ours"] == headline_counts(*written)
    assert "\\cellcolor" in (reproduced / "table_dv.tex").read_text()
    assert len(read_metrics(reproduced / "dv" / "metrics.csv")) == 2  # one curve per seed
    random = results["random_policy"]
    for variant, counts in results["seeds_beating_random"].items():  # recounted per seed
        seeds = np.array(results["per_seed_mean_returns"][variant])[:, 0]  # at (1, 1, 1)
        assert counts == {
            o: int((seeds[:, i] > random[o]).sum()) for i, o in enumerate(random) if o != "total"
        }
    for variant, rows in results["modules_alone"].items():  # (1, 0, 0), (0, 1, 0), (0, 0, 1)
        seeds = np.array(results["per_seed_mean_returns"][variant])
        assert [r["objective"] for r in rows] == ["ca", "fc", "rg"]
        for i, row in enumerate(rows):
            own = seeds[:, results["priority_sets"].index(row["priorities"]), i]
            assert row["mean"] == pytest.approx(own.mean(), abs=1e-3)
            assert row["models_beating_random"] == int((own > random[row["objective"]]).sum())
    assert "## Each module alone" in (reproduced / "tables.md").read_text()
    for variant, use_dv in (("dv", True), ("nodv", False)):  # each folder trained its variant
        config = json.loads((reproduced / variant / "config.json").read_text())
        assert config["train"]["decision_values"] is use_dv, variant
        assert config["train"]["decision_value_losses"] == "variant", variant


def test_reproduce_resumes_a_finished_folder(reproduced):
    before = (reproduced / "dv" / "metrics.csv").read_text()
    reproduce("smoke", seeds=2, out=reproduced, episodes=2, progress=False)
    assert (reproduced / "dv" / "metrics.csv").read_text() == before


def test_reproduce_refuses_a_finished_folder_of_other_settings(reproduced):
    before = (reproduced / "dv" / "metrics.csv").read_text()
    with pytest.raises(ConfigError, match="the run has seeds \\[0, 1\\]"):
        reproduce("smoke", seeds=3, out=reproduced, episodes=2, progress=False)
    with pytest.raises(ConfigError, match="train.decision_value_losses \\(the run: 'variant'"):
        reproduce(
            "smoke",
            seeds=2,
            out=reproduced,
            episodes=2,
            progress=False,
            decision_value_losses="always",  # MODQN's decision values learning, as before
        )
    assert (reproduced / "dv" / "metrics.csv").read_text() == before


def test_evaluate_runs(reproduced, capsys):
    runs = [reproduced / "dv", reproduced / "nodv"]
    # (1, 0, 0): the program of tests/evaluation/test_evaluation.py's single set with zero weights.
    out = evaluate_runs(runs, priorities=(1.0, 0.0, 0.0), episodes=2, json=True)
    assert set(out["variants"]) == {"dv", "nodv"} and out["episodes"] == 2
    row = out["variants"]["dv"][0]
    assert row["priorities"] == [1.0, 0.0, 0.0]
    assert row["total"] == pytest.approx(row["ca"] + row["fc"] + row["rg"])
    assert capsys.readouterr().out == ""
    evaluate_runs(runs[:1], priorities=(1.0, 0.0, 0.0), episodes=2)  # same program: no compile
    assert "MODQN-DV" in capsys.readouterr().out
    paper_sets = evaluate_runs(runs, episodes=2, json=True)  # as in reproduce: no compile
    results = json.loads((reproduced / "results.json").read_text())
    assert paper_sets["variants"]["nodv"] == results["summary"]["nodv"]
    assert len(paper_sets["variants"]["nodv"]) == 10


def test_evaluate_runs_against_the_random_policy(reproduced, capsys):
    runs = [reproduced / "dv", reproduced / "nodv"]
    out = evaluate_runs(runs, episodes=2, random=True)
    results = json.loads((reproduced / "results.json").read_text())
    # The same layouts and episodes as the reproduction's: the same models' and random figures.
    assert out["random_policy"] == pytest.approx(results["random_policy"])
    for variant in ("dv", "nodv"):
        np.testing.assert_allclose(
            out["per_model"][variant], results["per_seed_mean_returns"][variant], atol=1e-4
        )
    printed = capsys.readouterr().out
    ca = results["random_policy"]["ca"]
    assert f"Models better than a uniformly random policy (ca {ca:.1f}," in printed
    # Row (1, 1, 1) of each variant, its counts recomputed from the per-model returns.
    rows = [line for line in printed.splitlines() if "│ 1, 1, 1 " in line and " of 2 " in line]
    assert len(rows) == 2
    for variant, row in zip(("dv", "nodv"), rows, strict=True):
        seeds = np.array(out["per_model"][variant])[:, 0]
        random = [results["random_policy"][o] for o in ("ca", "fc", "rg")]
        counts = [f"{int(k)} of 2" for k in (seeds > random).sum(axis=0)]
        assert [c.strip() for c in row.split("│")[3:6]] == counts


def test_evaluate_runs_bad_inputs(reproduced, tmp_path):
    run = [reproduced / "dv"]
    with pytest.raises(ConfigError, match="expected 3 weights"):
        evaluate_runs(run, priorities=(1, 1))
    with pytest.raises(ConfigError, match="non-negative"):
        evaluate_runs(run, priorities=(1, -1, 1))
    with pytest.raises(RunError, match="no such run folder"):
        evaluate_runs([tmp_path / "missing"])
    (tmp_path / "foreign").mkdir()
    with pytest.raises(RunError, match="not a modqn run folder"):
        evaluate_runs([tmp_path / "foreign"])
    with pytest.raises(ConfigError, match="unknown 'tables'"):
        evaluate_runs(run, priority_sets="tables")
    with pytest.raises(ConfigError, match=r"runs: .*dv is given twice"):
        evaluate_runs([reproduced / "dv", reproduced / "nodv", reproduced / "dv"])
    # A run that has not finished is evaluated, and said.
    unfinished = tmp_path / "unfinished"
    shutil.copytree(reproduced / "dv", unfinished)
    info = json.loads((unfinished / "run.json").read_text())
    (unfinished / "run.json").write_text(json.dumps(info | {"status": "interrupted"}))
    with pytest.warns(RunWarning, match=r"unfinished: the run is not finished .*'interrupted'"):
        evaluate_runs([unfinished], episodes=2, json=True)
    # A plot that could not be written is named before the evaluation, not after it.
    (tmp_path / "sets.png").mkdir()
    with pytest.raises(ConfigError, match=r"plot: .*sets\.png is a folder, not a file name"):
        evaluate_runs(run, plot=tmp_path / "sets.png")
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ConfigError, match=r"plot: cannot create the folder .*afile"):
        evaluate_runs(run, plot=tmp_path / "afile" / "sets.png")


def test_module_swap_takes_the_other_runs_module(reproduced):
    import jax

    from modqn.evaluation.results import with_swapped_modules
    from modqn.host.checkpoint import load_run

    dv, nodv = load_run(reproduced / "dv"), load_run(reproduced / "nodv")
    with pytest.warns(RunWarning, match=r"--swap fc=.*nodv: that run \(MODQN\) learned no"):
        swapped = with_swapped_modules(dv, {"fc": reproduced / "nodv"})
    same = lambda a, b: all(
        np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )
    assert same(swapped.params[1], nodv.params[1]) and not same(swapped.params[1], dv.params[1])
    assert same(swapped.params[0], dv.params[0]) and same(swapped.params[2], dv.params[2])
    with pytest.raises(ConfigError, match="unknown objective"):
        with_swapped_modules(dv, {"xx": reproduced / "nodv"})
    # The paper's priority sets, (1, 1, 1) first: the reproduction's own program.
    with pytest.warns(RunWarning, match="learned no decision values"):
        out = evaluate_runs(
            [reproduced / "dv"], episodes=2, json=True, swaps={"fc": reproduced / "nodv"}
        )
    assert out["variants"]["dv"][0]["priorities"] == [1.0, 1.0, 1.0]
    assert out["swaps"] == {"fc": str(reproduced / "nodv")}  # the output says what played
    # The numbers are the explicitly swapped run's, not the run's own.
    sets = np.array(PAPER_PRIORITY_SETS)
    explicit = summarise(
        evaluate_loaded([swapped], sets, episodes=2)[0].returns[0], sets, ("ca", "fc", "rg")
    )
    assert out["variants"]["dv"] == explicit
    own = evaluate_runs([reproduced / "dv"], episodes=2, json=True)
    assert own["variants"]["dv"][0] != explicit[0]  # fc's module plays at (1, 1, 1)
    assert own["swaps"] == {}


def test_reproduce_refuses_bad_settings_before_any_work(tmp_path):
    with pytest.raises(ConfigError, match="episodes: must be positive, got 0"):
        reproduce("smoke", seeds=2, out=tmp_path / "r", episodes=0, progress=False)
    assert not (tmp_path / "r").exists()
    with pytest.raises(ConfigError, match="seeds: must be positive, got 0"):
        reproduce("smoke", seeds=0, out=tmp_path / "r", progress=False)
    assert not (tmp_path / "r").exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(ConfigError, match="is a file, not a folder"):
        reproduce("smoke", seeds=2, out=tmp_path / "file", progress=False)
    # A folder with other files in it (a training run, a home folder) is not written into.
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("keep")
    with pytest.raises(ConfigError, match=r"other is not empty and holds no reproduction"):
        reproduce("smoke", seeds=2, out=tmp_path / "other", progress=False)
    assert [p.name for p in (tmp_path / "other").iterdir()] == ["notes.txt"]


def test_random_lines_name_each_objective_that_is_not_better_and_count_seeds():
    random = {"ca": -600.0, "fc": 8.0, "rg": -44.0, "total": -636.0}
    baseline = {"dv": [-50.0, 30.0, -30.0, -50.0], "nodv": [-80.0, 15.0, -49.4, -114.4]}
    beating = {"dv": {"ca": 3, "fc": 3, "rg": 3}, "nodv": {"ca": 3, "fc": 3, "rg": 2}}
    seeds = {"dv": 3, "nodv": 3}
    dv, nodv = random_lines(baseline, random, beating, seeds)
    assert dv == (
        "MODQN-DV against a uniformly random policy at (1, 1, 1): ca -50.0 against -600.0 "
        "(better, 3 of 3 seeds); fc 30.0 against 8.0 (better, 3 of 3 seeds); rg -30.0 against "
        "-44.0 (better, 3 of 3 seeds)"
    )
    assert nodv.endswith("rg -49.4 against -44.0 (NOT better, 2 of 3 seeds)")
    # A results.json written before the per-seed counts: the lines without them.
    assert random_lines(baseline, random)[1].endswith("rg -49.4 against -44.0 (NOT better)")


def test_the_terminal_summary_ends_with_the_random_policy_check_and_each_module_alone(
    reproduced, capsys
):
    print_results(reproduced)
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-8].startswith("MODQN-DV against a uniformly random policy at (1, 1, 1): ca ")
    assert lines[-7].startswith("MODQN against a uniformly random policy at (1, 1, 1): ca ")
    assert "of 2 seeds)" in lines[-7]
    modules = [(v, o) for v in ("MODQN-DV", "MODQN") for o in ("ca", "fc", "rg")]
    for line, (variant, objective) in zip(lines[-6:], modules, strict=True):
        assert line.startswith(f"{variant}, the {objective} module alone"), line
        assert line.endswith("of 2 models above it)"), line
