"""The environment protocol: specs, binding checks, the toy environments, refusals by name."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.config import EnvConfig
from modqn.envs import (
    EnvSpec,
    EnvSpecError,
    bind,
    check_same_learner_view,
    is_jax_env,
    make,
    spec_from_gym,
)
from modqn.envs.cleaner.cleaner import CLEANER_SPEC
from modqn.envs.toy import Battery, Corridor, Grid
from modqn.envs.wrappers import select_objectives


def test_cleaner_implements_the_protocol_with_its_spec():
    bound = make(EnvConfig())
    assert bound.spec == CLEANER_SPEC
    assert bound.spec.observation_shape == (50, 50, 1) and bound.spec.num_actions == 3
    assert bound.spec.objectives == ("ca", "fc", "rg") and bound.spec.max_episode_steps == 2000
    assert make(EnvConfig(max_steps=77)).spec.max_episode_steps == 77


def test_spec_round_trips_and_refuses_what_the_learner_cannot_use():
    assert EnvSpec.from_dict(CLEANER_SPEC.to_dict()) == CLEANER_SPEC
    bad = {
        "objectives": ("a", "a", "b"),
        "observation_dtype": "int64",
        "observation_shape": (4, 4),
        "num_actions": 1,
        "reward_low": (0.0,),
    }
    for field, value in bad.items():
        with pytest.raises(EnvSpecError, match="environment 'cleaner-v0'"):
            dataclasses.replace(CLEANER_SPEC, **{field: value})


def test_corridor_rewards_each_end_and_ends_there():
    env = Corridor(length=5)
    params = env.default_params
    obs, state = env.reset(jax.random.key(0), params)
    np.testing.assert_array_equal(obs, [0, 0, 1, 0, 0])
    step = jax.jit(env.step)
    rewards = []
    for _ in range(2):  # left twice: reaches cell 0
        obs, state, reward, terminated, truncated, _ = step(None, state, 0, params)
        rewards.append(np.asarray(reward))
    np.testing.assert_array_equal(rewards, [[0, 0], [1, 0]])
    assert bool(terminated) and not bool(truncated)
    _, state = env.reset(jax.random.key(0), params)
    for _ in range(2):
        _, state, reward, terminated, _, _ = env.step(None, state, 1, params)
    np.testing.assert_array_equal(reward, [0, 1])


def test_grid_pays_the_corner_reached_less_the_step_cost_jit_or_not():
    env = Grid()
    params = env.default_params
    _, state = env.reset(jax.random.key(0), params)
    moves = [0, 0, 2, 2]  # up, up, left, left: the top-left corner from the centre (2, 2)
    for jitted in (False, True):
        step = jax.jit(env.step) if jitted else env.step
        _, s = env.reset(jax.random.key(0), params)
        for action in moves:
            obs, s, reward, terminated, _, _ = step(None, s, jnp.int32(action), params)
        np.testing.assert_allclose(reward, [0.99, -0.01, -0.01], rtol=1e-6)
        assert bool(terminated) and obs[0] == 1.0
    assert make(EnvConfig(id="grid-v0")).spec.num_actions == 4


def test_battery_charges_at_the_left_end_and_penalises_its_last_steps_jit_or_not():
    env = Battery(length=4, capacity=6, low=2)
    params = env.default_params
    for step in (env.step, jax.jit(env.step)):
        obs, state = env.reset(jax.random.key(0), params)
        np.testing.assert_array_equal(obs, [0, 0, 1, 0, 1.0])  # cell 2, a full battery
        rewards, ends = [], []
        for action in (1, 1, 0, 0, 0, 1, 1, 1):  # right end twice, charger, right end again
            obs, state, reward, terminated, truncated, _ = step(None, state, action, params)
            rewards.append(np.asarray(reward))
            ends.append(bool(terminated))
        np.testing.assert_array_equal(
            rewards,
            [[1, 0], [0, 0], [0, 0], [0, -1], [0, 0], [0, 0], [0, 0], [1, 0]],
        )
        np.testing.assert_allclose(obs, [0, 0, 0, 1, 3 / 6])
        assert not any(ends)
    _, state = env.reset(jax.random.key(0), params)
    rewards = []
    for _ in range(6):  # stays at the right end until the battery is empty
        _, state, reward, terminated, _, _ = env.step(None, state, 1, params)
        rewards.append(float(reward[1]))
    assert rewards == [0, 0, 0, -1, -1, -1] and bool(terminated)


def test_battery_exploring_starts_leave_a_battery_of_at_least_one_step():
    env = Battery(capacity=10, start_spread=0.95)
    keys = jax.random.split(jax.random.key(0), 400)
    _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, env.default_params)
    assert set(np.asarray(states.energy).tolist()) == set(range(1, 11))
    from modqn.evaluation.rollouts import bound_env

    own = EnvConfig(id="modqn.envs.toy:make_battery", energy_start_spread=0.5)
    assert make(own).env.start_spread == 0.5
    assert bound_env(own).env == Battery()


def test_selected_objectives_cut_the_reward_and_the_spec_in_the_order_given():
    grid = Grid()
    params = grid.default_params
    env = select_objectives(grid, params, ("bl", "tl"))
    spec = env.spec(params)
    assert spec.objectives == ("bl", "tl") and spec.reward_low == (-0.01, -0.01)
    _, state = env.reset(jax.random.key(0), params)
    for action in (0, 0, 2, 2):
        _, state, reward, *_ = env.step(None, state, jnp.int32(action), params)
    np.testing.assert_allclose(reward, [-0.01, 0.99], rtol=1e-6)
    bound = make(EnvConfig(id="grid-v0", objectives=("tr",)))
    assert bound.spec.objectives == ("tr",)
    for wrong in (("o9",), ("tr", "tr")):
        with pytest.raises(EnvSpecError, match=r"not a set of distinct objectives of grid-v0 \(tl"):
            make(EnvConfig(id="grid-v0", objectives=wrong))


class _WrongReward(Corridor):
    def step(self, key, state, action, params):
        obs, state, reward, terminated, truncated, info = super().step(key, state, action, params)
        return obs, state, reward[:1], terminated, truncated, info


class _WrongObs(Corridor):
    def reset(self, key, params):
        obs, state = super().reset(key, params)
        return obs.astype(jnp.uint8), state


def test_bind_refuses_outputs_that_differ_from_the_spec_before_any_work():
    with pytest.raises(EnvSpecError, match=r"rewards of shape \(1,\), the spec has 2"):
        bind(_WrongReward())
    with pytest.raises(EnvSpecError, match="reset gives observations uint8"):
        bind(_WrongObs())
    with pytest.raises(EnvSpecError, match="not a modqn JAX environment .*no 'reset'"):
        bind(object())


def test_ids_name_jax_envs_or_gymnasium_ones():
    assert is_jax_env("cleaner-v0") and is_jax_env("grid-v0")
    assert is_jax_env("modqn.envs.toy:make_corridor")
    assert not is_jax_env("deep-sea-treasure-v0")
    with pytest.raises(EnvSpecError, match="cannot load 'modqn.envs.toy:nothing'"):
        is_jax_env("modqn.envs.toy:nothing")


def test_modules_of_other_environments_are_refused_by_name():
    grid = make(EnvConfig(id="grid-v0")).spec
    with pytest.raises(EnvSpecError, match="--swap fc: environment grid-v0 .* does not match"):
        check_same_learner_view(CLEANER_SPEC, grid, "--swap fc")
    check_same_learner_view(
        CLEANER_SPEC, dataclasses.replace(CLEANER_SPEC, reward_high=(0, 1, 1)), "x"
    )


def test_gymnasium_specs_and_refusals():
    import gymnasium
    import mo_gymnasium  # noqa: F401

    spec = spec_from_gym(gymnasium.make("deep-sea-treasure-v0"), "deep-sea-treasure-v0")
    assert spec.objectives == ("treasure", "time") and spec.num_actions == 4
    assert spec.observation_shape == (2,) and spec.observation_dtype == "float32"
    with pytest.raises(EnvSpecError, match="needs a discrete action space"):
        spec_from_gym(gymnasium.make("mo-mountaincarcontinuous-v0"), "mo-mountaincarcontinuous-v0")
    with pytest.raises(EnvSpecError, match="needs a vector reward"):
        spec_from_gym(gymnasium.make("CartPole-v1"), "CartPole-v1")


def test_toy_envs_trace_once_under_vmap():
    env = Grid()
    params = env.default_params

    traces = []

    @jax.jit
    def rollout(keys):
        traces.append(1)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
        actions = jnp.zeros(keys.shape[0], jnp.int32)
        return jax.vmap(env.step, in_axes=(0, 0, 0, None))(keys, state, actions, params)[2]

    for seed in range(2):
        rollout(jax.random.split(jax.random.key(seed), 8))
    assert len(traces) == 1
