"""Configuration validation: bad values fail at construction with the field named."""

import dataclasses
import json
from types import UnionType
from typing import Annotated, Literal, Union, get_args, get_origin, get_type_hints

import annotated_types as at
import jax
import numpy as np
import pytest

from modqn.config import (
    PRESETS,
    Config,
    ConfigError,
    EnvConfig,
    EvalConfig,
    NetworkConfig,
    TrainConfig,
    check_count,
    check_priorities,
)
from modqn.constraints import INT32_MAX
from modqn.envs.cleaner import EnvParams
from modqn.envs.cleaner.cleaner import CLEANER_SPEC
from modqn.evaluation.paper_results import PAPER_PRIORITY_SETS

SECTIONS = {"env": EnvConfig, "network": NetworkConfig, "train": TrainConfig, "eval": EvalConfig}


def _violations(hint):
    """Values that break each constraint of the annotated type `hint` (one per bound)."""
    if get_origin(hint) in (Union, UnionType):
        (hint,) = [a for a in get_args(hint) if a is not type(None)]
    if get_origin(hint) is tuple:
        return [(bad,) for bad in _violations(get_args(hint)[0])]
    if get_origin(hint) is Literal:
        return ["no-such-choice"]
    if get_origin(hint) is not Annotated:
        return []
    base, *constraints = get_args(hint)
    bad = []
    for c in constraints:
        for part in c if isinstance(c, at.Interval) else [c]:
            if isinstance(part, at.Gt | at.Lt):
                bad.append(base(next(iter(dataclasses.astuple(part)))))
            elif isinstance(part, at.Ge):
                bad.append(base(part.ge - 1))
            elif isinstance(part, at.Le):
                bad.append(base(part.le * 2 + 1))
            elif isinstance(part, at.Predicate):
                bad.append(float("inf"))
            elif isinstance(part, at.MinLen):
                bad.append("")
    return bad


CASES = [
    pytest.param(section, name, bad, id=f"{section}.{name}={bad!r}")
    for section, cls in SECTIONS.items()
    for name, hint in get_type_hints(cls, include_extras=True).items()
    for bad in _violations(hint)
]


def test_every_section_declares_constraints():
    assert {case.values[0] for case in CASES} == set(SECTIONS)
    assert len(CASES) > 40


@pytest.mark.parametrize(("section", "name", "bad"), CASES)
def test_a_value_breaking_a_declared_constraint_names_the_field_and_the_value(section, name, bad):
    cls = SECTIONS[section]
    with pytest.raises(ConfigError) as error:
        cls(**{name: bad})
    item = "[0]" if name == "mlp" else ""  # priorities are checked as one vector
    got = repr(bad[0] if isinstance(bad, tuple) else bad)
    assert str(error.value).startswith(f"{section}.{name}{item}: must ")
    assert str(error.value).endswith(f", got {got}")


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: TrainConfig(learning_rate=0.0), "train.learning_rate: must be positive, got 0.0"),
        (lambda: TrainConfig(adam_eps=-1.0), "train.adam_eps: must be positive, got -1.0"),
        (lambda: TrainConfig(epsilon_end=-0.1), "train.epsilon_end: must lie in [0, 1], got -0.1"),
        (lambda: TrainConfig(mu_scale=float("inf")), "train.mu_scale: must be finite, got inf"),
        (lambda: TrainConfig(max_grad_norm=float("nan")), "train.max_grad_norm: must be non-"),
        (lambda: TrainConfig(reward_coupling=float("nan")), "train.reward_coupling: must be fin"),
        (lambda: TrainConfig(total_steps=0), "train.total_steps: must be positive, got 0"),
        (lambda: TrainConfig(learning_starts=-1), "train.learning_starts: must be non-negative"),
        (lambda: TrainConfig(priorities=(1.0, -1.0, 1.0)), "train.priorities: must be non-neg"),
        (
            lambda: TrainConfig(target_update_period=2**31),
            "train.target_update_period: must be at most 2147483647 (an int32 in the compiled "
            "program), got 2147483648",
        ),
        (
            lambda: TrainConfig(seed_layout="pmap"),
            "train.seed_layout: must be auto, vmap or map, got 'pmap'",
        ),
        (lambda: TrainConfig(huber=1), "train.huber: must be true or false, got 1"),
        (lambda: EnvConfig(max_steps=3_000_000_000), "env.max_steps: must be at most 2147483647"),
        (lambda: EnvConfig(id=""), "env.id: must not be empty, got ''"),
        (lambda: EnvConfig(max_chargers=4), "env.max_chargers: must lie in [0, 3], got 4"),
        (lambda: NetworkConfig(border=1.5), "network.border: must be an integer, got 1.5"),
        (lambda: NetworkConfig(mlp=(64, 0)), "network.mlp[1]: must be positive, got 0"),
        (lambda: NetworkConfig(hidden=2**40), "network.hidden: must be at most 2147483647"),
        (lambda: EvalConfig(seed=-1), "eval.seed: must lie in [0, 2**32) (a key's seed is a"),
        (lambda: EvalConfig(seed=2**32), "eval.seed: must lie in [0, 2**32) (a key's seed is a"),
        # Between fields.
        (
            lambda: TrainConfig(batch_size=64, replay_size=32),
            "train.batch_size: 64 is larger than train.replay_size 32",
        ),
        (
            lambda: TrainConfig(total_steps=15_000, chunk_steps=10_000),
            "train.total_steps: 15000 must be a multiple of train.chunk_steps 10000",
        ),
        (
            lambda: TrainConfig(num_envs=3),
            "train.num_envs: 3 must divide or be a multiple of train_period 4",
        ),
        (
            lambda: TrainConfig(num_envs=2, train_period=2, chunk_steps=5),
            "train.chunk_steps: 5 must be a multiple of train.num_envs 2",
        ),
        (
            lambda: EnvConfig(min_chargers=2, max_chargers=1),
            "env.min_chargers/max_chargers: need min <= max, got 2..1",
        ),
        # Objectives and module sources.
        (lambda: TrainConfig(frozen=("fc", "fc")), "train.frozen: an objective is repeated"),
        (lambda: TrainConfig(frozen="ca"), "train.frozen: must be a list, got 'ca'"),
        (
            lambda: TrainConfig(init_modules="ca=runs/a"),
            "train.init_modules: expected OBJECTIVE=RUN_DIR items, got 'ca=runs/a'",
        ),
        (
            lambda: TrainConfig(init_modules=("fc",)),
            "train.init_modules: expected OBJECTIVE=RUN_DIR, got 'fc'",
        ),
        (
            lambda: TrainConfig(init_modules=("fc=",)),
            "train.init_modules: expected OBJECTIVE=RUN_DIR, got 'fc='",
        ),
        (
            lambda: TrainConfig(init_modules=("fc=runs/a", "fc=runs/b")),
            "train.init_modules: an objective is repeated",
        ),
    ],
)
def test_refusals_say_what_is_asked(make, message):
    with pytest.raises(ConfigError) as error:
        make()
    assert str(error.value).startswith(message)


def test_values_at_the_bounds_are_taken():
    assert TrainConfig(target_update_period=INT32_MAX).target_update_period == INT32_MAX
    assert EvalConfig(seed=2**32 - 1).seed == 2**32 - 1 and EvalConfig(seed=0).seed == 0
    assert TrainConfig(epsilon_start=0.0, epsilon_end=1.0, discount=1.0).discount == 1.0
    assert EnvConfig(min_chargers=0, max_chargers=3).max_chargers == 3
    assert NetworkConfig(layout="fused", conv="mixed", mlp=[8]).mlp == (8,)  # lists: tuples
    assert TrainConfig(init_modules={"ca": "runs/a"}).init_modules == {"ca": "runs/a"}
    assert TrainConfig(init_modules=("ca = runs/a",)).init_modules == {"ca": "runs/a"}
    assert check_count(0, "episode", 0) == 0 and check_count(INT32_MAX, "episodes") == INT32_MAX
    with pytest.raises(ConfigError, match="episodes: must be positive, got 0"):
        check_count(0, "episodes")
    with pytest.raises(ConfigError, match="episode: must be non-negative, got -1"):
        check_count(-1, "episode", 0)
    with pytest.raises(ConfigError, match="episode: must be at most 2147483647"):
        check_count(99_999_999_999, "episode", 0)


def test_the_cleaner_fields_of_env_config_are_env_params_own():
    hints = get_type_hints(EnvConfig, include_extras=True)
    params = get_type_hints(EnvParams, include_extras=True)
    for name in ("min_chargers", "max_chargers"):
        assert hints[name] == params[name]
        assert getattr(EnvConfig(), name) == getattr(EnvParams(), name)
    assert get_args(get_args(hints["max_steps"])[0]) == get_args(params["max_steps"])


def test_choices_are_read_from_the_literal():
    assert PRESETS == ("paper", "quick", "smoke")
    with pytest.raises(ConfigError, match="preset: unknown 'huge', choose one of paper, quick"):
        Config.preset_named("huge")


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
    assert [Config.preset_named(name) for name in PRESETS] == [paper, quick, smoke]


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
        ConfigError, match=r"must be at most 1e\+30 \(q_sigma is summed in float32\), got 1e\+39"
    ):
        check_priorities([1e39, 0, 0])


def test_modules_are_frozen_or_loaded_only_with_separate_trunks():
    for name, value in (("frozen", ("ca",)), ("init_modules", ("ca=runs/a",))):
        train = dataclasses.replace(TrainConfig(), **{name: value})
        with pytest.raises(ConfigError, match=f"train.{name}: .*trunk='separate'"):
            Config(network=NetworkConfig(trunk="shared"), train=train)
        assert Config(train=train).train == train


def test_module_fields_round_trip():
    train = dataclasses.replace(TrainConfig(), frozen=("ca", "fc"), init_modules={"ca": "runs/a"})
    config = Config(train=train, network=NetworkConfig(mlp=(32, 16)))
    assert Config.from_dict(json.loads(config.to_json())) == config
    assert json.loads(config.to_json())["train"]["init_modules"] == ["ca=runs/a"]  # as on the CLI
    assert hash(config) == hash(config.replace(train=dataclasses.replace(train, init_modules={})))


def test_a_format_1_config_is_migrated_to_what_its_run_trained_with():
    old = Config.quick().to_dict()
    assert old.pop("version") == 2
    for name in ("grad_clip", "decision_value_losses", "seed_layout", "frozen", "init_modules"):
        del old["train"][name]
    old["eval"]["seed"] = -1  # JAX made its key from 2**32 - 1
    loaded = Config.from_dict(json.loads(json.dumps(old)))
    train = loaded.train
    assert (train.grad_clip, train.decision_value_losses, train.seed_layout) == (
        "global",
        "always",
        "vmap",
    )
    assert train.frozen == () and train.init_modules == {}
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


def test_config_json_holds_only_the_options_of_its_env():
    cleaner = Config(env=EnvConfig(max_chargers=3))
    assert cleaner.to_dict()["env"] == {
        "id": "cleaner-v0",
        "max_steps": None,
        "min_chargers": 1,
        "max_chargers": 3,
        "objectives": (),
        "energy_start_spread": 0.0,
    }
    gym = Config(env=EnvConfig(id="minecart-rgb-v0", max_steps=50))
    assert gym.to_dict()["env"] == {"id": "minecart-rgb-v0", "max_steps": 50, "objectives": ()}
    factory = EnvConfig(id="modqn.envs.toy:make_battery", energy_start_spread=0.5).to_dict()
    assert factory["energy_start_spread"] == 0.5
    with pytest.raises(ConfigError, match="env.energy_start_spread: a Cleaner option, which ba"):
        EnvConfig(id="battery-v0", energy_start_spread=0.5)
    assert Config.from_dict(gym.to_dict()) == gym
    # The config.json of an older run on another env holds Cleaner's defaults: still read.
    older = {**gym.to_dict(), "env": {**gym.to_dict()["env"], "min_chargers": 1, "max_chargers": 2}}
    assert Config.from_dict(older) == gym
    # A factory of one's own gets the whole EnvConfig, Cleaner's options included.
    factory = EnvConfig(id="my_pkg.envs:make", min_chargers=2, max_chargers=3)
    assert factory.to_dict()["min_chargers"] == 2 and factory.to_dict()["max_chargers"] == 3
    with pytest.raises(
        ConfigError, match=r"env.max_chargers: a Cleaner option, which grid-v0 does not take"
    ):
        EnvConfig(id="grid-v0", max_chargers=3)
