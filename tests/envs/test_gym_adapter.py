"""The Gymnasium adapters of the JAX ports (`gymnasium.make` / `make_vec` of their ids)
against MO-Gymnasium's own envs and its sync vector env."""

import warnings

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode
from mo_gymnasium.wrappers.vector import MOSyncVectorEnv

import modqn  # noqa: F401  (registers the ports' Gymnasium ids)
from modqn.envs import registry
from modqn.envs.gym_adapter import ProtocolEnv
from modqn.envs.gym_vector_adapter import ProtocolVectorEnv
from modqn.envs.ports import PORTS, port_of
from modqn.envs.toy import make_corridor

DST, CAR = "deep-sea-treasure-jax-v0", "mo-mountaincar-jax-v0"
B = 3
EPISODE = 6  # short episodes, so that every copy ends and restarts several times
UP, DOWN, RIGHT = 0, 1, 3  # deep-sea-treasure's actions (up, down, left, right)


def test_every_port_is_in_both_registries_and_looked_up_by_its_mo_gymnasium_id():
    for port in PORTS:
        assert port_of(port.gym_id) is port
        assert registry.is_jax_env(port.jax_id)
        spec = gym.spec(port.jax_id)
        assert (
            spec.max_episode_steps
            == port.max_episode_steps
            == gym.spec(port.gym_id).max_episode_steps
        )
        assert spec.kwargs == {"env_id": port.jax_id}
    assert port_of("minecart-rgb-v0") is None


@pytest.mark.parametrize("port", PORTS, ids=lambda p: p.jax_id)
def test_spaces_are_mo_gymnasiums(port):
    ours, theirs = gym.make(port.jax_id), mo_gym.make(port.gym_id)
    assert ours.action_space == theirs.action_space
    assert ours.observation_space.shape == theirs.observation_space.shape
    np.testing.assert_array_equal(ours.observation_space.low, theirs.observation_space.low)
    np.testing.assert_array_equal(ours.observation_space.high, theirs.observation_space.high)
    assert ours.unwrapped.reward_space == theirs.unwrapped.reward_space
    assert ours.unwrapped.reward_dim == theirs.unwrapped.reward_dim


class LinearReward(mo_gym.wrappers.LinearReward):
    """MO-Gymnasium's LinearReward with a fresh copy of its weights in every info (its one
    array in every info is what Gymnasium's check_returned_data_not_reused rejects)."""

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        info["reward_weights"] = np.array(info["reward_weights"])
        return obs, reward, terminated, truncated, info


@pytest.mark.parametrize("env_id", [DST, CAR])
def test_env_checker_through_linear_reward_as_mo_gymnasium_does(env_id):
    env = LinearReward(mo_gym.make(env_id), weight=np.ones(2 if env_id == DST else 3))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    # check_env warns once whenever it is given a wrapped env, by design.
    unexpected = [
        str(w.message) for w in caught if "different from the unwrapped" not in str(w.message)
    ]
    assert unexpected == []


def test_deep_sea_treasure_plays_mo_gymnasiums_episodes_to_the_time_limit():
    """Random actions for 200 steps, reset at each end, then an episode pushing up against
    the surface: the same observations (the port's float32 positions are MO-Gymnasium's
    int32 ones), rewards and ends, the TimeLimit's truncation on step 100 included."""
    ours, theirs = gym.make(DST), mo_gym.make("deep-sea-treasure-v0")
    np.testing.assert_array_equal(ours.reset(seed=0)[0], theirs.reset(seed=0)[0])
    actions = np.random.default_rng(0).integers(0, 4, size=200).tolist()
    ends = []
    for t, action in enumerate(actions + [None] + [UP] * 100):
        if action is None:
            np.testing.assert_array_equal(ours.reset()[0], theirs.reset()[0])
            continue
        a, b = ours.step(action), theirs.step(action)
        assert a[0].dtype == np.float32 and a[1].dtype == np.float32
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
        assert a[2:4] == b[2:4]
        if a[2] or a[3]:
            ends.append((t, a[2], a[3]))
            if t < len(actions):
                np.testing.assert_array_equal(ours.reset()[0], theirs.reset()[0])
    assert len(ends) >= 3 and all(terminated for _, terminated, _ in ends[:-1])
    assert ends[-1] == (len(actions) + 100, False, True)


def test_mountain_car_from_a_given_state_matches_mo_gymnasium():
    """`reset(options={"state": ...})` starts where MO-Gymnasium's env was put; pushing with
    the car's motion reaches the flag, every step within the port's 1e-5."""
    ours, theirs = gym.make(CAR), mo_gym.make("mo-mountaincar-v0")
    theirs.reset(seed=0)
    theirs.unwrapped.state = np.array([float(np.float32(-0.5)), 0.0])
    car = ours.unwrapped.env
    obs, _ = ours.reset(seed=0, options={"state": car.reset_to(np.float32(-0.5), 0.0)[1]})
    np.testing.assert_array_equal(obs, [-0.5, 0.0])
    for step in range(200):  # noqa: B007  (read after the loop)
        action = 2 if obs[1] >= 0 else 0
        obs, reward, terminated, truncated, _ = ours.step(action)
        b = theirs.step(action)
        np.testing.assert_allclose(obs, b[0], atol=1e-5)
        np.testing.assert_array_equal(reward, b[1])
        assert (terminated, truncated) == b[2:4]
        if terminated:
            break
    assert terminated and 50 < step < 199


def test_next_step_batches_are_mo_gymnasiums_sync_env_of_single_envs():
    """`make_vec` against `MOSyncVectorEnv` of `gymnasium.make` singles, bit for bit: the
    random starts (copy i seeded s + i), the steps, the ends and NextStep's restarts."""
    for env_id in (DST, CAR):
        ours = gym.make_vec(env_id, num_envs=B, max_episode_steps=EPISODE)
        assert isinstance(ours, ProtocolVectorEnv)
        assert ours.action_space == gym.spaces.MultiDiscrete([ours.single_action_space.n] * B)
        theirs = MOSyncVectorEnv(
            [lambda i=env_id: gym.make(i, max_episode_steps=EPISODE) for _ in range(B)]
        )
        assert ours.reward_space == theirs.reward_space
        for a, b in zip(ours.reset(seed=5)[0], theirs.reset(seed=5)[0], strict=True):
            np.testing.assert_array_equal(a, b)
        rng = np.random.default_rng(1)
        ended = 0
        for _ in range(3 * EPISODE):
            actions = rng.integers(0, ours.single_action_space.n, B)
            a, b = ours.step(actions), theirs.step(actions)
            for x, y in zip(a[:4], b[:4], strict=True):
                assert np.asarray(x).dtype == np.asarray(y).dtype
                np.testing.assert_array_equal(x, y)
            ended += int(np.sum(a[2] | a[3]))
        assert ended >= 2 * B


def test_same_step_returns_the_final_observation_and_the_next_start():
    env = gym.make_vec(DST, num_envs=2, autoreset_mode="SameStep")
    env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(np.array([DOWN, RIGHT]))
    # Copy 0 found the first treasure (0.7 in one step) and starts anew at once; copy 1 moved.
    np.testing.assert_array_equal(obs, [[0.0, 0.0], [0.0, 1.0]])
    np.testing.assert_array_equal(reward, np.float32([[0.7, -1.0], [0.0, -1.0]]))
    np.testing.assert_array_equal(terminated, [True, False])
    np.testing.assert_array_equal(info["_final_obs"], [True, False])
    np.testing.assert_array_equal(info["final_obs"][0], [1.0, 0.0])
    assert info["final_obs"][1] is None


def test_disabled_autoreset_refuses_a_step_until_the_ended_copies_are_reset():
    env = gym.make_vec(DST, num_envs=2, autoreset_mode=AutoresetMode.DISABLED)
    env.reset(seed=0)
    env.step(np.array([DOWN, RIGHT]))
    with pytest.raises(gym.error.ResetNeeded, match=r"environment\(s\) \[0\] ended"):
        env.step(np.array([DOWN, DOWN]))
    obs, _ = env.reset(options={"reset_mask": np.array([True, False])})
    np.testing.assert_array_equal(obs, [[0.0, 0.0], [0.0, 1.0]])
    obs, reward, *_ = env.step(np.array([RIGHT, DOWN]))
    np.testing.assert_array_equal(obs, [[0.0, 1.0], [1.0, 1.0]])
    np.testing.assert_array_equal(reward, [[0.0, -1.0], [0.0, -1.0]])


def test_max_episode_steps_of_make_vec_truncates_every_copy():
    env = gym.make_vec(CAR, num_envs=2, max_episode_steps=3)
    env.reset(seed=0)
    for expected in (False, False, True):
        _, _, terminated, truncated, _ = env.step(np.array([1, 1]))
        np.testing.assert_array_equal(truncated, [expected, expected])
        assert not terminated.any()


def test_any_protocol_env_object_is_adapted_and_compiled_once():
    bound = registry.bind(*make_corridor(None))
    one = ProtocolEnv(env=bound.env, params=bound.params)
    two = ProtocolEnv(env=bound.env, params=bound.params)
    assert one._jitted is two._jitted
    one.reset(seed=0), two.reset(seed=0)
    assert one.action_space.n == bound.spec.num_actions
    assert one.reward_dim == bound.spec.num_objectives
    for _ in range(3):
        a, b = one.step(0), two.step(0)
        np.testing.assert_array_equal(a[1], b[1])
    assert one._jitted.step._cache_size() == 1


def test_bad_input_is_refused_with_what_was_wrong():
    with pytest.raises(TypeError, match=r"unknown parameter\(s\) \['speed'\]"):
        gym.make(DST, speed=2)
    with pytest.raises(TypeError, match="either env_id"):
        ProtocolEnv()
    env = gym.make(DST).unwrapped
    with pytest.raises(gym.error.ResetNeeded, match="before reset"):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(gym.error.InvalidAction, match=r"actions are 0 \.\. 3"):
        env.step(4)
    with pytest.raises(gym.error.InvalidAction, match="integers"):
        env.step(1.0)
    with pytest.raises(ValueError, match="takes only 'state'"):
        env.reset(options={"start": 1})
    with pytest.raises(ValueError, match="num_envs: must be at least 1"):
        gym.make_vec(DST, num_envs=0)
    with pytest.raises(ValueError, match="autoreset_mode: expected one of"):
        gym.make_vec(DST, num_envs=2, autoreset_mode="Sometimes")
    vec = gym.make_vec(DST, num_envs=2)
    with pytest.raises(gym.error.ResetNeeded, match="before reset"):
        vec.step(np.array([0, 0]))
    vec.reset(seed=0)
    with pytest.raises(gym.error.InvalidAction, match=r"shape \(2,\)"):
        vec.step(np.array([0, 0, 0]))
    with pytest.raises(gym.error.InvalidAction, match=r"got \[0, 7\]"):
        vec.step(np.array([0, 7]))
    with pytest.raises(ValueError, match=r"reset_mask'\]: a bool array of shape \(2,\)"):
        vec.reset(options={"reset_mask": np.array([1, 0])})
    with pytest.raises(ValueError, match=r"one per environment \(2\)"):
        vec.reset(seed=[1, 2, 3])


def test_jitted_steps_follow_the_key_so_seeds_give_their_own_starts():
    env = gym.make(CAR)
    starts = {float(env.reset(seed=s)[0][0]) for s in range(4)}
    assert len(starts) == 4
    assert float(env.reset(seed=2)[0][0]) in starts
