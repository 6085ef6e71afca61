"""Gymnasium environments as modqn makes them: flattened observations, Gymnasium's benign
warnings for MO envs dropped (and no other), missing optional dependencies named."""

import copy
import importlib.util
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces

from modqn.envs import EnvSpec, EnvSpecError
from modqn.envs.gym_make import FLATTEN, make_gym_env, missing, observation_wrapper
from modqn.host.gym_loop import gym_spec


def _warnings_of(make, steps: int = 1) -> list[str]:
    """The warnings shown while `make()`'s env is made, reset and stepped `steps` times."""
    with warnings.catch_warnings(record=True) as shown:
        warnings.simplefilter("always")
        env = make()
        env.reset(seed=0)
        for _ in range(steps):
            env.step(0)
        env.close()
    return [str(w.message) for w in shown]


def test_the_benign_warnings_of_an_mo_env_are_dropped():
    raw = _warnings_of(lambda: gymnasium.make("resource-gathering-v0"))
    assert any("precision lowered" in m for m in raw)  # what Gymnasium shows by itself
    assert any("The reward returned by `step()` must be a float" in m for m in raw)
    assert _warnings_of(lambda: make_gym_env("resource-gathering-v0"), steps=3) == []


class _Warns(gymnasium.Env):
    """An MO env whose creation and steps warn of something benign and of something else."""

    observation_space = spaces.Box(0.0, 1.0, (2,), np.float32)
    action_space = spaces.Discrete(2)
    reward_space = spaces.Box(0.0, 1.0, (2,), np.float32)

    def __init__(self):
        spaces.Box(np.zeros(2), np.ones(2), dtype=np.float32)  # "precision lowered": benign
        warnings.warn("the env's own warning at creation", UserWarning, stacklevel=1)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(2, np.float32), {}

    def step(self, action):
        warnings.warn("the env's own warning at a step", UserWarning, stacklevel=1)
        return np.zeros(2, np.float32), np.ones(2, np.float32), False, False, {}


def test_every_other_warning_still_shows():
    gymnasium.register("modqn-test-warns-v0", entry_point=_Warns, max_episode_steps=5)
    try:
        raw = _warnings_of(lambda: gymnasium.make("modqn-test-warns-v0"), steps=2)
        shown = _warnings_of(lambda: make_gym_env("modqn-test-warns-v0"), steps=2)
    finally:
        del gymnasium.registry["modqn-test-warns-v0"]
    assert any("precision lowered" in m for m in raw)
    assert any("The reward returned by `step()` must be a float" in m for m in raw)
    assert shown == [
        "the env's own warning at creation",
        "the env's own warning at a step",
        "the env's own warning at a step",
    ]


@pytest.mark.filterwarnings("ignore::UserWarning")  # the env made as Gymnasium makes it
def test_a_dict_observation_is_flattened_and_the_wrapper_named():
    raw = gymnasium.make("breakable-bottles-v0")
    env = make_gym_env("breakable-bottles-v0")
    assert isinstance(raw.observation_space, spaces.Dict)
    assert observation_wrapper(env) == FLATTEN and env.observation_space.shape == (14,)
    raw_obs, _ = raw.reset(seed=3)
    obs, _ = env.reset(seed=3)
    # location 4 of 5, no bottle carried or delivered, none dropped: one-hot entries in
    # alphabetical order of the keys, then the MultiBinary's three bits.
    assert raw_obs["location"] == 4
    np.testing.assert_array_equal(obs, [1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(obs, spaces.flatten(raw.observation_space, raw_obs))
    spec = gym_spec("breakable-bottles-v0")
    assert spec.observation_shape == (14,) and spec.observation_wrapper == FLATTEN
    assert spec.to_dict()["observation_wrapper"] == FLATTEN
    # A Box observation is the env's own: no wrapper, and none in the spec's JSON.
    box = gym_spec("deep-sea-treasure-v0")
    assert box.observation_wrapper is None and "observation_wrapper" not in box.to_dict()
    assert EnvSpec.from_dict(spec.to_dict()) == spec and EnvSpec.from_dict(box.to_dict()) == box
    raw.close()
    env.close()


class _Shaped(gymnasium.Env):
    """An MO env whose observation space and only observation are given."""

    action_space = spaces.Discrete(2)
    reward_space = spaces.Box(0.0, 1.0, (1,), np.float32)

    def __init__(self, space, obs):
        self.observation_space, self.obs = space, obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return copy.deepcopy(self.obs), {}

    def step(self, action):
        return copy.deepcopy(self.obs), np.zeros(1, np.float32), True, False, {}


@pytest.mark.parametrize(
    ("space", "obs", "flat"),
    [
        (spaces.Discrete(4), 2, [0, 0, 1, 0]),
        (spaces.Discrete(3, start=1), 1, [1, 0, 0]),
        (spaces.MultiDiscrete([2, 3]), np.array([1, 2]), [0, 1, 0, 0, 1]),
        (spaces.MultiBinary(3), np.array([1, 0, 1], np.int8), [1, 0, 1]),
        (
            spaces.Tuple((spaces.Discrete(2), spaces.Box(0.0, 1.0, (2,), np.float32))),
            (1, np.array([0.5, 0.25], np.float32)),
            [0, 1, 0.5, 0.25],
        ),
    ],
)
def test_discrete_multidiscrete_and_tuple_observations_are_flattened(space, obs, flat):
    gymnasium.register(
        "modqn-test-shaped-v0", entry_point=_Shaped, kwargs={"space": space, "obs": obs}
    )
    try:
        env = make_gym_env("modqn-test-shaped-v0")
        spec = gym_spec("modqn-test-shaped-v0")
    finally:
        del gymnasium.registry["modqn-test-shaped-v0"]
    assert observation_wrapper(env) == FLATTEN and spec.observation_shape == (len(flat),)
    np.testing.assert_array_equal(env.reset(seed=0)[0], flat)
    np.testing.assert_array_equal(env.step(0)[0], flat)
    env.close()


def _no_module(name: str):
    def make(**kwargs):
        raise ModuleNotFoundError(f"No module named {name!r}", name=name)

    return make


@pytest.mark.parametrize(
    ("module", "message"),
    [
        (
            "highway_env",
            'highway-env is not installed, you can install it with `pip install "mo-gymnasium'
            '[highway]"`',
        ),
        (
            "nes_py._rom",
            'nes-py is not installed, you can install it with `pip install "mo-gymnasium[mario]"`',
        ),
        (
            "no_such_module",
            "the module 'no_such_module' is not installed: install the package that provides it",
        ),
    ],
)
def test_a_missing_optional_dependency_is_named_with_what_installs_it(module, message):
    assert missing(ModuleNotFoundError("No module", name=module)) == message
    gymnasium.register("modqn-test-missing-v0", entry_point=_no_module(module))
    try:
        with pytest.raises(EnvSpecError) as error:
            make_gym_env("modqn-test-missing-v0")
    finally:
        del gymnasium.registry["modqn-test-missing-v0"]
    assert str(error.value) == f"env.id: cannot make 'modqn-test-missing-v0' ({message})"


@pytest.mark.skipif(
    importlib.util.find_spec("highway_env") is not None, reason="highway-env is installed"
)
def test_mo_highway_without_highway_env_names_the_package():
    with pytest.raises(EnvSpecError, match=r'pip install "mo-gymnasium\[highway\]"'):
        make_gym_env("mo-highway-v0")
