"""The comparison with MORL-Baselines: its plumbing on a tiny budget, the Cleaner wrapper."""

import json
import sys

import gymnasium
import mo_gymnasium  # noqa: F401  (registers minecart-v0, deep-sea-treasure-v0)
import numpy as np
import pytest

from modqn.apps import compare


def test_missing_extra_names_the_install_command(monkeypatch):
    monkeypatch.setitem(sys.modules, "morl_baselines", None)  # import fails
    with pytest.raises(ImportError, match=r"pip install -e \"\.\[compare\]\""):
        compare.require_extra()
    assert "download.pytorch.org/whl/cpu" in compare.INSTALL


def test_main_says_how_to_install_when_the_extra_is_missing(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "torch", None)
    assert compare.main(["--preset", "tiny"]) == 2
    assert "compare" in capsys.readouterr().err


def test_channels_first_gives_cleaner_as_one_channel_images():
    env = compare.channels_first(gymnasium.make("cleaner-v0"))
    obs, _ = env.reset(seed=0)
    assert env.observation_space.shape == (1, 50, 50)
    assert env.observation_space.dtype == np.uint8
    assert obs.shape == (1, 50, 50) and obs.dtype == np.uint8
    assert env.observation_space.contains(obs)
    raw, _ = gymnasium.make("cleaner-v0").reset(seed=0)
    np.testing.assert_array_equal(obs[0], raw[..., 0])
    env.close()


def test_cleaner_buffer_size_fits_the_memory_given():
    assert compare.cleaner_buffer_size(2e9) == 100_000
    assert compare.BUFFER_BYTES_PER_TRANSITION * 1_000_000 == 20e9  # their default's 20 GB


def test_figure_labels_name_each_environments_objectives():
    assert compare.objective_names("cleaner-v0", 3) == ["ca", "fc", "rg"]
    assert compare.objective_names("minecart-v0", 3) == ["ore1", "ore2", "fuel"]


def test_modqn_trains_on_the_jax_port_where_one_exists_and_the_baselines_do_not():
    from modqn.envs.ports import PORTS

    assert compare.modqn_env_id("deep-sea-treasure-v0") == "deep-sea-treasure-jax-v0"
    assert compare.modqn_env_id("cleaner-v0") == "cleaner-v0"  # a JAX env already
    for port in PORTS:
        assert compare.modqn_env_id(port.gym_id) == port.jax_id
    unported = [
        e.id
        for p in compare.PRESETS.values()
        for e in p.envs
        if e.id not in {port.gym_id for port in PORTS}
    ]
    assert all(compare.modqn_env_id(i) == i for i in unported)
    preset = compare.PRESETS["small"]
    setup = preset.envs[0]
    config = compare.modqn_config(setup, preset, 5_000, decision_values=True)
    assert (setup.id, config.env.id) == ("deep-sea-treasure-v0", "deep-sea-treasure-jax-v0")
    assert config.train.chunk_steps == 500  # ten chunks on a port, 100 steps elsewhere
    cleaner = compare.PRESETS["cleaner-small"]
    own = compare.modqn_config(cleaner.envs[0], cleaner, 5_000, decision_values=True)
    assert (own.env.id, own.train.chunk_steps) == ("cleaner-v0", 100)
    # Minecart's quick preset evaluates with epsilon 0.05; the comparison plays every side
    # greedily, at its own discount.
    mine = next((p, e) for p in compare.PRESETS.values() for e in p.envs if e.id == "minecart-v0")
    cart = compare.modqn_config(mine[1], mine[0], 5_000, decision_values=True)
    assert (cart.eval.epsilon, cart.train.discount) == (0.0, mine[0].gamma)
    assert compare.make_env(setup).unwrapped.spec.id == "deep-sea-treasure-v0"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    pytest.importorskip("morl_baselines", reason="the optional extra: " + compare.INSTALL)
    out = tmp_path_factory.mktemp("compare")
    results = compare.run_comparison(compare.PRESETS["tiny"], out, log=lambda _: None)
    return out, results


def test_every_algorithm_trains_and_is_evaluated_alike(tiny):
    out, results = tiny
    entry = results["envs"]["deep-sea-treasure-v0"]
    preset = compare.PRESETS["tiny"]
    assert {r["algorithm"] for r in entry["runs"]} == set(compare.ALGORITHMS)
    for run in entry["runs"]:
        assert run["env_steps"] == entry["steps"] == 400
        assert np.shape(run["discounted_returns"]) == (preset.eval_weights, 2)
        assert np.isfinite(run["hypervolume"]) and run["hypervolume"] >= 0
        assert np.isfinite(run["expected_utility"]) and np.isfinite(run["igd"])
        assert run["steps_per_second"] > 0
        assert run["curve"], f"{run['algorithm']}: no training episodes recorded"
        assert max(step for step, *_ in run["curve"]) <= 400
    saved = json.loads((out / "results.json").read_text())
    assert len(saved["table"]) == len(compare.ALGORITHMS)
    table = (out / "table.md").read_text()
    assert all(f"| {name} |" in table for name in compare.ALGORITHMS)
    compare.plot(results, out / "compare.png")
    assert (out / "compare.png").stat().st_size > 0


def test_indicators_are_morl_baselines_own(tiny):
    from morl_baselines.common.performance_indicators import hypervolume

    _, results = tiny
    entry = results["envs"]["deep-sea-treasure-v0"]
    run = entry["runs"][0]
    from morl_baselines.common.pareto import filter_pareto_dominated

    front = filter_pareto_dominated(np.asarray(run["discounted_returns"]))
    assert run["hypervolume"] == pytest.approx(
        hypervolume(np.asarray(entry["ref_point"]), list(front))
    )


def test_evaluation_plays_the_same_episodes_for_every_policy():
    env = gymnasium.make("minecart-v0")
    weights = np.array([[1.0, 0.0, 0.0], [0.0, 0.5, 0.5]])
    first = compare.evaluate_policy(lambda obs, w: 0, env, weights, 2, 7, 0.99)
    again = compare.evaluate_policy(lambda obs, w: 0, env, weights, 2, 7, 0.99)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1], again[1])


def test_modqn_policy_passes_morl_baselines_eval_mo_unchanged(tiny):
    from morl_baselines.common.evaluation import eval_mo, policy_evaluation_mo

    import modqn

    out, _ = tiny
    policy = modqn.load(out / "runs" / "deep-sea-treasure-v0-MODQN-DV-seed0")
    env = gymnasium.make("deep-sea-treasure-v0")
    env.reset(seed=0)
    w = np.array([0.5, 0.5])
    scalar, disc_scalar, vec, disc_vec = eval_mo(policy, env, w)
    assert vec.shape == disc_vec.shape == (2,)
    assert scalar == pytest.approx(float(w @ vec))
    assert policy.last_decision_values.shape == (1, 2)
    averaged = policy_evaluation_mo(policy, env, w, rep=2)
    assert np.shape(averaged[2]) == (2,) and np.isfinite(averaged[1])


def test_envelope_trains_on_cleaner_through_the_wrapper():
    pytest.importorskip("morl_baselines", reason="the optional extra: " + compare.INSTALL)
    from morl_baselines.multi_policy.envelope.envelope import Envelope

    env = compare.channels_first(gymnasium.make("cleaner-v0", max_episode_steps=30))
    agent = Envelope(
        env, buffer_size=64, batch_size=8, learning_starts=16, net_arch=[16], log=False, seed=0
    )
    agent.train(total_timesteps=40, eval_env=None, ref_point=np.zeros(3))
    obs, _ = env.reset(seed=1)
    assert 0 <= agent.eval(obs, np.array([1 / 3, 1 / 3, 1 / 3], np.float32)) < 3
