"""The host side of evaluation on hand-made returns: priority sets, summaries, the random count.

Evaluating real run folders through these functions is tested in tests/apps/test_reproduce.py and
tests/test_cli.py.
"""

import numpy as np
import pytest

from modqn.config import Config, ConfigError, EnvConfig
from modqn.envs import make
from modqn.envs.cleaner.cleaner import CLEANER_SPEC
from modqn.evaluation.paper_results import PAPER_PRIORITY_SETS
from modqn.evaluation.results import (
    evaluate_loaded,
    models_beating_random,
    modules_alone,
    modules_alone_lines,
    print_against_random,
    print_summary,
    resolve_priority_sets,
    summarise,
)


def test_priority_sets_are_the_papers_one_vector_or_a_list():
    np.testing.assert_array_equal(resolve_priority_sets(), np.array(PAPER_PRIORITY_SETS))
    np.testing.assert_array_equal(resolve_priority_sets(priority_sets=None), PAPER_PRIORITY_SETS)
    # One vector wins over the named sets.
    np.testing.assert_array_equal(resolve_priority_sets([0, 1, 0], "paper"), [[0.0, 1.0, 0.0]])
    given = resolve_priority_sets(priority_sets=[[1, 0, 0], [0.5, 0.5, 0]])
    np.testing.assert_array_equal(given, [[1.0, 0.0, 0.0], [0.5, 0.5, 0.0]])


def test_bad_priority_sets_are_named():
    unknown = "priority_sets: unknown 'papers', expected default, paper or family"
    with pytest.raises(ConfigError, match=unknown):
        resolve_priority_sets(priority_sets="papers")
    with pytest.raises(ConfigError, match=r"priority_sets\[1\]: must be non-negative"):
        resolve_priority_sets(priority_sets=[[1, 0, 0], [1, -1, 0]])
    with pytest.raises(ConfigError, match=r"priorities: expected 3 weights \(ca, fc, rg\)"):
        resolve_priority_sets([1, 1], spec=CLEANER_SPEC)
    with pytest.raises(ConfigError, match="the paper's sets weigh ca, fc, rg; grid-v0 has tl"):
        resolve_priority_sets(priority_sets="paper", spec=make(EnvConfig(id="grid-v0")).spec)


def test_the_default_priority_family_has_the_centre_corners_and_pairwise_mixes():
    grid = make(EnvConfig(id="grid-v0")).spec  # 3 objectives: 1 + 3 + 3 sets
    family = resolve_priority_sets(spec=grid)
    np.testing.assert_array_equal(
        family,
        [[1, 1, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]],
    )
    corridor = make(EnvConfig(id="corridor-v0")).spec  # 2 objectives: no mix beside the centre
    np.testing.assert_array_equal(resolve_priority_sets(spec=corridor), [[1, 1], [1, 0], [0, 1]])
    np.testing.assert_array_equal(resolve_priority_sets(spec=CLEANER_SPEC), PAPER_PRIORITY_SETS)


def _returns() -> np.ndarray:
    """[M=2, P=2, E=2, O=3] per-episode returns with round means."""
    returns = np.zeros((2, 2, 2, 3))
    returns[0, 0] = [[-2.0, 4.0, 1.0], [0.0, 2.0, 1.0]]  # means -1, 3, 1: total 3
    returns[1, 0] = [[-4.0, 6.0, 0.0], [-2.0, 6.0, 2.0]]  # means -3, 6, 1: total 4
    returns[0, 1] = [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]  # total 3
    returns[1, 1] = [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0]]
    return returns


def test_summarise_means_over_episodes_then_models_and_spreads_over_models():
    rows = summarise(_returns(), np.array([[1.0, 1.0, 1.0], [0.0, 1.0, 0.0]]), ("ca", "fc", "rg"))
    first, second = rows
    assert first["priorities"] == [1.0, 1.0, 1.0]
    assert (first["ca"], first["fc"], first["rg"], first["total"]) == (-2.0, 4.5, 1.0, 3.5)
    assert (first["ca_std"], first["fc_std"], first["rg_std"], first["total_std"]) == (
        1.0,
        1.5,
        0.0,
        0.5,
    )
    assert second["priorities"] == [0.0, 1.0, 0.0]
    assert (second["total"], second["total_std"]) == (3.0, 0.0)


def test_models_beating_random_count_strictly_above_per_set_and_objective():
    per_model = {"dv": _returns().mean(axis=2)}  # [M, P, O]
    # Random: ca -3 (model 1's ca in set 0 equals it: not above), fc 3, rg 1; the total is
    # ignored.
    counts = models_beating_random(per_model, (-3.0, 3.0, 1.0, 99.0))
    np.testing.assert_array_equal(counts["dv"], [[1, 1, 0], [2, 0, 0]])


def test_modules_alone_reads_each_one_hot_sets_own_objective():
    sets = np.array([[1, 1, 1], [0, 0, 1], [0, 2, 0], [1, 0, 1]], dtype=float)
    models = np.zeros((3, 4, 3))
    models[:, 1, 2] = [-10.0, -20.0, -60.0]  # rg alone: mean -30, two of three above -44
    models[:, 2, 1] = 5.0  # fc alone, a priority of 2: every model the same
    models[:, 1, 0] = models[:, 3, :] = 99.0  # not a module's own objective alone: ignored
    alone = modules_alone({"dv": models}, sets, (-1.0, 4.0, -44.0, 0.0), ("ca", "fc", "rg"))
    rg, fc = alone["dv"]
    assert (rg["objective"], rg["priorities"], fc["objective"]) == ("rg", [0, 0, 1], "fc")
    assert (rg["mean"], rg["models_beating_random"], rg["models"], rg["random"]) == (
        -30.0,
        2,
        3,
        -44.0,
    )
    assert -60.0 <= rg["p5"] < -30.0 < rg["p95"] <= -10.0  # redraws of the three models
    assert fc["mean"] == fc["p5"] == fc["p95"] == 5.0 and fc["models_beating_random"] == 3
    lines = modules_alone_lines(alone)
    assert "the rg module alone (0, 0, 1): rg -30.0" in lines[0] and "NOT better" in lines[0]
    assert "better; 3 of 3 models above it" in lines[1]


def test_the_tables_print_each_cell(capsys):
    rows = summarise(_returns(), np.array([[1.0, 1.0, 1.0], [0.0, 1.0, 0.0]]), ("ca", "fc", "rg"))
    print_summary("MODQN-DV", rows, ("ca", "fc", "rg"))
    out = capsys.readouterr().out
    assert "MODQN-DV" in out
    for cell in ("-2.0 ± 1.0", "4.5 ± 1.5", "1.0 ± 0.0", "3.5 ± 0.5", "0, 1, 0"):
        assert cell in out, cell
    per_model = {"dv": _returns().mean(axis=2)}
    print_against_random(
        per_model, np.array([[1.0, 1.0, 1.0], [0.0, 1.0, 0.0]]), (-3, 3, 1, 1), ("ca", "fc", "rg")
    )
    out = capsys.readouterr().out
    assert "ca -3.0, fc 3.0, rg 1.0, total 1.0" in " ".join(out.split())
    assert out.count("2 of 2") == 1 and out.count("1 of 2") == 2 and out.count("0 of 2") == 3


def test_runs_of_other_environments_are_refused_before_any_evaluation():
    # Each run plays in its own environment: pooled, they would not share the layouts.
    class Unplayable:  # evaluating these params would fail: the check comes first
        def __init__(self, path, config):
            self.path, self.config, self.params = path, config, None

    two_chargers = Config.smoke().replace(env=EnvConfig(min_chargers=2, max_chargers=2))
    runs = [Unplayable("runs/a", Config.smoke()), Unplayable("runs/b", two_chargers)]
    with pytest.raises(ConfigError, match=r"runs/b: its environment .* differs from runs/a's"):
        evaluate_loaded(runs, [(1.0, 1.0, 1.0)])
