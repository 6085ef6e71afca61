"""Configuration validation: bad values fail at construction with the field named."""

import dataclasses
import json

import jax
import numpy as np
import pytest

from modqn.config import (
    INT32_MAX,
    Config,
    ConfigError,
    EnvConfig,
    EvalConfig,
    NetworkConfig,
    TrainConfig,
    check_count,
    check_priorities,
)
from modqn.envs.cleaner.cleaner import CLEANER_SPEC
from modqn.evaluation.paper_results import PAPER_PRIORITY_SETS


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"learning_rate": 0.0}, "train.learning_rate"),
        ({"learning_rate": -1e-3}, "train.learning_rate"),
        ({"total_steps": 0}, "train.total_steps"),
        ({"batch_size": 64, "replay_size": 32}, "train.batch_size"),
        ({"epsilon_start": 1.5}, "train.epsilon_start"),
        ({"epsilon_end": -0.1}, "train.epsilon_end"),
        ({"priorities": (1.0, -1.0, 1.0)}, "train.priorities"),
        ({"total_steps": 15_000, "chunk_steps": 10_000}, "train.total_steps"),
        ({"num_envs": 3}, "train.num_envs"),
        ({"grad_clip": "per_layer"}, "train.grad_clip"),
        ({"decision_value_losses": "never"}, "train.decision_value_losses"),
        ({"seed_layout": "pmap"}, "train.seed_layout"),
        ({"frozen": ("fc", "fc")}, "train.frozen"),
        ({"frozen": "ca"}, "train.frozen"),
        ({"init_modules": "ca=runs/a"}, "train.init_modules"),
        ({"init_modules": ("fc",)}, "train.init_modules"),
        ({"init_modules": ("fc=",)}, "train.init_modules"),
        ({"init_modules": ("fc=runs/a", "fc=runs/b")}, "train.init_modules"),
        ({"adam_eps": 0.0}, "train.adam_eps"),
        ({"adam_eps": -1.0}, "train.adam_eps"),
        ({"reward_coupling": float("nan")}, "train.reward_coupling"),
        ({"max_grad_norm": float("nan")}, "train.max_grad_norm"),
        ({"max_grad_norm": -1.0}, "train.max_grad_norm"),
        ({"mu_scale": float("inf")}, "train.mu_scale"),
        ({"target_update_period": 2**31}, "train.target_update_period"),
        ({"epsilon_decay_steps": 3_000_000_000}, "train.epsilon_decay_steps"),
    ],
)
def test_bad_train_values_name_the_field(overrides, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        TrainConfig(**overrides)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"layout": "grouped"}, "network.layout"),
        ({"conv": "winograd"}, "network.conv"),
        ({"trunk": "tied"}, "network.trunk"),
        ({"border": -1}, "network.border"),
        ({"border": 1.5}, "network.border"),
    ],
)
def test_bad_network_values_name_the_field(overrides, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        NetworkConfig(**overrides)
    assert NetworkConfig(layout="fused", conv="mixed").layout == "fused"


def test_counts_beyond_int32_and_eval_seeds_beyond_uint32_are_named():
    # Step counts reach the compiled program as int32: a larger one would not fit.
    assert TrainConfig(target_update_period=INT32_MAX).target_update_period == INT32_MAX
    with pytest.raises(ConfigError, match=r"env\.max_steps: must be at most 2147483647"):
        EnvConfig(max_steps=3_000_000_000)
    with pytest.raises(ConfigError, match=r"eval\.max_steps: must be at most"):
        EvalConfig(max_steps=2**31)
    # A seed is a key's uint32: all of [0, 2**32), and nothing outside it.
    assert EvalConfig(seed=2**32 - 1).seed == 2**32 - 1
    for seed in (-1, 2**32):
        with pytest.raises(
            ConfigError, match=rf"eval\.seed: must lie in \[0, 2\*\*32\), got {seed}"
        ):
            EvalConfig(seed=seed)
    with pytest.raises(ConfigError, match=r"network\.hidden: must be at most"):
        NetworkConfig(hidden=2**40)
    assert check_count(0, "episode", 0) == 0 and check_count(INT32_MAX, "episodes") == INT32_MAX
    with pytest.raises(ConfigError, match="episodes: must be positive, got 0"):
        check_count(0, "episodes")
    with pytest.raises(ConfigError, match="episode: must be non-negative, got -1"):
        check_count(-1, "episode", 0)
    with pytest.raises(ConfigError, match="episode: must be at most 2147483647"):
        check_count(99_999_999_999, "episode", 0)


def test_presets_are_valid_and_differ():
    paper, quick, smoke = Config.paper(), Config.quick(), Config.smoke()
    assert paper.train.total_steps == 1_000_000
    assert paper.train.replay_size == 10_000
    assert paper.train.target_update_period == 1_000
    assert paper.train.epsilon_decay_steps == 100_000
    assert paper.train.batch_size == 32
    assert paper.network.padding == "SAME" and paper.network.border == 0
    assert quick.network.padding == "VALID" and quick.network.border == 1  # sees its energy
    assert quick.train.total_steps < paper.train.total_steps
    assert smoke.train.total_steps < quick.train.total_steps
    with pytest.raises(ConfigError, match="preset"):
        Config.preset_named("huge")


def test_config_round_trips_through_dict():
    config = Config.smoke().replace(
        train=dataclasses.replace(Config.smoke().train, priorities=(0.5, 0.3, 0.2))
    )
    assert Config.from_dict(config.to_dict()) == config


@pytest.mark.parametrize(
    ("overrides", "field", "message"),
    [
        ({"priorities": (1.0, 1.0)}, "train.priorities", r"expected 3 weights \(ca, fc, rg\)"),
        ({"frozen": ("ca", "xx")}, "train.frozen", "unknown objective 'xx', use ca, fc, rg"),
        ({"frozen": ("ca", "fc", "rg")}, "train.frozen", "every module of cleaner-v0 is frozen"),
        ({"init_modules": ("xx=runs/a",)}, "train.init_modules", "unknown objective 'xx'"),
    ],
)
def test_what_a_config_says_of_objectives_is_checked_against_the_env(overrides, field, message):
    config = Config(train=dataclasses.replace(TrainConfig(), **overrides))
    with pytest.raises(ConfigError, match=f"{field}: {message}"):
        config.check_for(CLEANER_SPEC)


def test_check_priorities():
    assert check_priorities([1, 0, 0.5]) == (1.0, 0.0, 0.5)
    assert len(PAPER_PRIORITY_SETS) == 10 and PAPER_PRIORITY_SETS[0] == (1.0, 1.0, 1.0)
    with pytest.raises(ConfigError, match=r"expected 3 weights \(ca, fc, rg\)"):
        check_priorities([1, 1], objectives=CLEANER_SPEC.objectives)
    for bad, message in [([1, -1, 0], "non-negative"), (["a"], "numbers"), ([], "none")]:
        with pytest.raises(ConfigError, match=message):
            check_priorities(bad)
    # Finite as a Python float, 1e39 is inf in float32 (inf * 0 = NaN in q_sigma).
    assert check_priorities([1e30, 0, 0]) == (1e30, 0.0, 0.0)
    with pytest.raises(
        ConfigError, match=r"must be at most 1e\+30 \(q_sigma is summed in float32\)"
    ):
        check_priorities([1e39, 0, 0])


def test_modules_are_frozen_or_loaded_only_with_separate_trunks():
    for name, value in (("frozen", ("ca",)), ("init_modules", ("ca=runs/a",))):
        train = dataclasses.replace(TrainConfig(), **{name: value})
        with pytest.raises(ConfigError, match=f"train.{name}: .*trunk='separate'"):
            Config(network=NetworkConfig(trunk="shared"), train=train)
        assert Config(train=train).train == train


def test_module_fields_round_trip():
    train = dataclasses.replace(TrainConfig(), frozen=("ca", "fc"), init_modules=("ca=runs/a",))
    config = Config(train=train, network=NetworkConfig(mlp=(32, 16)))
    assert Config.from_dict(json.loads(config.to_json())) == config


def test_a_format_1_config_is_migrated_to_what_its_run_trained_with():
    old = Config.quick().to_dict()
    assert old.pop("version") == 2
    for name in ("grad_clip", "decision_value_losses", "seed_layout", "frozen", "init_modules"):
        del old["train"][name]
    old["eval"]["seed"] = -1  # a negative int32 was taken: JAX made its key from 2**32 - 1
    loaded = Config.from_dict(json.loads(json.dumps(old)))
    train = loaded.train
    assert (train.grad_clip, train.decision_value_losses, train.seed_layout) == (
        "global",
        "always",
        "vmap",
    )
    assert train.frozen == () and train.init_modules == ()
    np.testing.assert_array_equal(
        jax.random.key_data(jax.random.key(-1)),
        jax.random.key_data(jax.random.key(loaded.eval.seed)),
    )
    with pytest.raises(ConfigError, match="format version 7 is not one modqn reads"):
        Config.from_dict({**Config().to_dict(), "version": 7})


def test_an_infinite_gradient_clip_is_taken_as_no_clip():
    # Written as "Infinity" in the config of a run that trained with it.
    train = TrainConfig(max_grad_norm=float("inf"))
    data = Config(train=train).to_dict()
    assert Config.from_dict(json.loads(json.dumps(data))).train.max_grad_norm == float("inf")
