"""Tests of the Gymnasium / MO-Gymnasium adapter, including MO-Gymnasium's own per-env checks."""

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # "human" rendering without a display

import pickle
import re
import warnings

import gymnasium
import jax
import mo_gymnasium
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env, data_equivalence

import modqn  # noqa: F401  (registers the envs)
from modqn.envs.cleaner import Cleaner, make_state, render_observation
from modqn.envs.cleaner.gym_env import CleanerEnv, CleanerScalarEnv, InvalidActionError

# check_env warns once, by design, whenever it is given a wrapped env; MO-Gymnasium's own tests
# check every env through the LinearReward wrapper and so always see this one warning.
WRAPPED_ENV_WARNING = "is different from the unwrapped version"


class LinearReward(mo_gymnasium.wrappers.LinearReward):
    """MO-Gymnasium's LinearReward, with a fresh copy of the weights in every info.

    MO-Gymnasium 1.3.2's wrapper puts its one weight array into every info, which Gymnasium
    1.4's check_returned_data_not_reused rejects for any env (deep-sea-treasure-v0 included).
    """

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        info["reward_weights"] = np.array(info["reward_weights"])
        return obs, reward, terminated, truncated, info


def rollout(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(int(a))
        out.append((obs, reward, terminated, truncated, info))
        if terminated or truncated:
            env.reset()
    return out


def charger_state(time=0):
    """The agent circling on a large charger, where it neither collides nor runs out."""
    state = make_state(
        obstacles=np.array([[5.0, 5.0, 1.0, 1.0]], np.float32),
        chargers=np.array([[-3.0, -3.0, 2.0, 2.0]], np.float32),
        dirt=np.tile(np.array([[6.0, -6.0]], np.float32), (20, 1)),
        agent_pos=np.array([-3.0, -3.0], np.float32),
    )
    return state.replace(time=state.time + time)


def test_env_checker_through_linear_reward_as_mo_gymnasium_does():
    env = LinearReward(mo_gymnasium.make("cleaner-v0"), weight=np.ones(3))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    unexpected = [str(w.message) for w in caught if WRAPPED_ENV_WARNING not in str(w.message)]
    assert unexpected == []
    assert len(caught) <= 1


def test_env_checker_without_any_warning_including_render_modes():
    # The unwrapped scalar env goes through every check, render modes included, warning-free.
    env = gymnasium.make("cleaner-sum-v0").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
    env.close()


def test_passive_env_checker_of_gymnasium_make():
    for env_id in ("cleaner-v0", "cleaner-sum-v0"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            env = gymnasium.make(env_id)
            env.reset(seed=1)
            env.step(env.action_space.sample())
            env.close()


def test_spaces_and_reward_bounds():
    env = mo_gymnasium.make("cleaner-v0")
    inner = env.unwrapped
    assert isinstance(inner, CleanerEnv)
    assert inner.reward_dim == 3
    assert inner.reward_space.shape == (3,) and inner.reward_space.dtype == np.float32
    np.testing.assert_array_equal(inner.reward_space.low, [-1.0, 0.0, -1.0])
    np.testing.assert_array_equal(inner.reward_space.high, np.float32([0.0, 20.0, 0.1]))
    assert env.observation_space == gymnasium.spaces.Box(0, 255, (50, 50, 1), np.uint8)
    assert env.action_space == gymnasium.spaces.Discrete(3)
    assert env.spec.max_episode_steps == 2000
    assert inner.metadata["render_fps"] == 20
    # rg's bound is the charge of one step: (1 - E) * charge_rate with E > 0.
    faster = mo_gymnasium.make("cleaner-v0", charge_rate=1.0).unwrapped
    np.testing.assert_array_equal(faster.reward_space.high, np.float32([0.0, 20.0, 1.0]))
    env.action_space.seed(0)
    env.reset(seed=0)
    for _ in range(50):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        assert isinstance(reward, np.ndarray) and reward.dtype == np.float32
        assert inner.reward_space.contains(reward)
        assert env.observation_space.contains(obs)
        assert not terminated and not truncated


def test_determinism_rollout_as_mo_gymnasium_does():
    env_1 = mo_gymnasium.wrappers.LinearReward(mo_gymnasium.make("cleaner-v0"))
    env_2 = mo_gymnasium.wrappers.LinearReward(mo_gymnasium.make("cleaner-v0"))
    env_1.action_space.seed(0)
    actions = [env_1.action_space.sample() for _ in range(50)]
    for a, b in zip(rollout(env_1, 0, actions), rollout(env_2, 0, actions), strict=True):
        assert data_equivalence(a, b, exact=True)


def test_same_seed_same_trajectory_different_seed_different_layout():
    actions = np.random.default_rng(0).integers(0, 3, 40)
    a = rollout(gymnasium.make("cleaner-v0"), 7, actions)
    b = rollout(gymnasium.make("cleaner-v0"), 7, actions)
    c = rollout(gymnasium.make("cleaner-v0"), 8, actions)
    assert data_equivalence(a, b, exact=True)
    assert not np.array_equal(a[0], c[0])
    # Unseeded resets continue the seeded stream: a new layout, reproducibly.
    env = gymnasium.make("cleaner-v0")
    first, _ = env.reset(seed=3)
    second, _ = env.reset()
    env_b = gymnasium.make("cleaner-v0")
    env_b.reset(seed=3)
    assert not np.array_equal(first, second)
    np.testing.assert_array_equal(second, env_b.reset()[0])


def test_pickle_gives_equal_trajectories():
    env = mo_gymnasium.wrappers.LinearReward(mo_gymnasium.make("cleaner-v0"))
    env.reset(seed=5)
    for a in (0, 1, 2, 2):
        env.step(a)
    clone = pickle.loads(pickle.dumps(env))
    for a in (1, 0, 0, 2, 1):  # continuing mid-episode
        assert data_equivalence(env.step(a), clone.step(a), exact=True)
    assert data_equivalence(env.reset(), clone.reset(), exact=True)
    action = env.action_space.sample()
    assert data_equivalence(env.step(action), clone.step(action), exact=True)
    env.close()
    clone.close()


def test_mo_gymnasium_wrappers():
    env = mo_gymnasium.wrappers.MORecordEpisodeStatistics(
        mo_gymnasium.make("cleaner-v0", max_episode_steps=10), gamma=0.99
    )
    env.reset(seed=0)
    total = np.zeros(3, np.float32)
    for t in range(10):
        _, reward, terminated, truncated, info = env.step(t % 3)
        total += reward
    assert truncated and not terminated
    np.testing.assert_allclose(info["episode"]["r"], total, rtol=1e-6)
    assert info["episode"]["l"] == 10
    # Facing the right wall: the step's reward is (-1, 0, 0), and clipping ca to [-0.5, 0.5]
    # changes it in place (the env hands out a writable copy) to (-0.5, 0, 0).
    state = make_state([], [], np.full((20, 2), -6.5), [7.5 - 0.505, 0.0])
    for clip, ca in ((False, -1.0), (True, -0.5)):
        env = mo_gymnasium.make("cleaner-v0")
        env = mo_gymnasium.wrappers.MOClipReward(env, 0, -0.5, 0.5) if clip else env
        env.reset(seed=0, options={"state": state})
        reward = env.step(1)[1]
        assert reward.dtype == np.float32 and reward.tolist() == [ca, 0.0, 0.0]


@pytest.mark.parametrize("action", [3, -1, 1.5, "a", None, True, np.array([1])])
def test_invalid_actions_raise_naming_the_action(action):
    env = gymnasium.make("cleaner-v0")
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match=re.escape(f"invalid action {action!r}")):
        env.step(action)
    with pytest.raises(ValueError):  # also a ValueError, for generic callers
        env.step(action)


def test_numpy_and_integer_like_actions_are_accepted():
    env = CleanerEnv()
    env.reset(seed=0)
    for a in (np.int64(2), np.array(0), np.uint8(1), 1):
        env.step(a)
    assert env.state.time == 4


def test_step_before_reset_raises():
    with pytest.raises(gymnasium.error.ResetNeeded, match="before reset"):
        CleanerEnv().step(1)
    with pytest.raises(gymnasium.error.ResetNeeded):
        gymnasium.make("cleaner-v0").step(1)


def test_rgb_array_render():
    env = gymnasium.make("cleaner-v0", render_mode="rgb_array", render_size=120)
    obs, _ = env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (120, 240, 3) and frame.dtype == np.uint8
    # The right half is the agent's own view, upscaled.
    idx = (np.arange(120) * 50) // 120  # nearest-neighbour upscaling
    np.testing.assert_array_equal(frame[:, 120:, 0], obs[idx][:, idx, 0])
    env.unwrapped.decision_values = np.array([1.0, 0.0, 0.0])
    assert np.any(np.all(env.render()[:6, :40] == (255, 0, 0), axis=-1))


def test_human_render_with_dummy_driver(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    env = gymnasium.make("cleaner-v0", render_mode="human")
    env.reset(seed=0)
    env.step(1)
    assert env.render() is None
    env.close()
    env.close()


def test_human_render_without_display_fails_clearly(monkeypatch):
    for var in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(RuntimeError, match="needs a display"):
        CleanerEnv(render_mode="human")


def test_scalar_variant_reward_is_the_vector_sum():
    vector_env = gymnasium.make("cleaner-v0")
    sum_env = gymnasium.make("cleaner-sum-v0")
    assert isinstance(sum_env.unwrapped, CleanerScalarEnv)
    assert not hasattr(sum_env.unwrapped, "reward_space")
    vector_env.reset(seed=2)
    sum_env.reset(seed=2)
    nonzero = 0
    for t in range(300):
        a = (t // 7) % 3
        obs_v, r_v, *_ = vector_env.step(a)
        obs_s, r_s, _, _, info = sum_env.step(a)
        np.testing.assert_array_equal(obs_v, obs_s)
        assert isinstance(r_s, float) and r_s == float(np.sum(r_v))
        np.testing.assert_array_equal(info["vector_reward"], r_v)
        nonzero += r_s != 0
    assert nonzero > 0


def test_truncation_at_max_episode_steps():
    env = gymnasium.make("cleaner-v0", max_episode_steps=20)
    env.reset(seed=0, options={"state": charger_state()})
    for t in range(1, 21):
        _, _, terminated, truncated, _ = env.step(0)
        assert not terminated
        assert truncated == (t == 20)


def test_natural_and_time_limit_truncation_fire_together():
    # Registered TimeLimit (2000) and the env's own max_steps (2000) agree: one truncation.
    env = gymnasium.make("cleaner-v0")
    env.reset(seed=0, options={"state": charger_state()})
    for t in range(1, 2001):
        _, reward, terminated, truncated, info = env.step(0)
        assert not terminated and truncated == (t == 2000), t
    assert info["time"] == 2000 and info["energy"] > 0.9
    assert reward[0] == 0.0 and reward[2] > 0.0  # on the charger, touching nothing solid
    # Without the TimeLimit the env truncates at the same step by itself.
    raw = CleanerEnv()
    raw.reset(seed=0, options={"state": charger_state(time=1995)})
    assert [raw.step(0)[3] for _ in range(5)] == [False] * 4 + [True]


def test_parameter_overrides():
    env = gymnasium.make("cleaner-v0", max_chargers=3, max_steps=10)
    assert env.unwrapped.params.max_chargers == 3 and env.unwrapped.params.max_steps == 10
    with pytest.raises(TypeError, match="unknown Cleaner parameter"):
        CleanerEnv(max_charger=3)


@pytest.mark.parametrize(
    ("overrides", "field"),
    [
        ({"max_obstacles": 6}, "max_obstacles"),  # 5 slots: 6 would skew the count
        ({"min_chargers": 3, "max_chargers": 2}, "max_chargers"),
        ({"max_chargers": 4}, "max_chargers"),
        ({"min_obstacles": -1}, "min_obstacles"),
        ({"max_steps": 0}, "max_steps"),
        ({"energy_start": 1.5}, "energy_start"),  # E never exceeds 1
        ({"energy_start": 0.0}, "energy_start"),
        ({"max_steps": 1.5}, "max_steps: must be an integer"),
        ({"energy_step": float("nan")}, "energy_step: must be finite"),
        ({"turn": float("inf")}, "turn: must be finite"),
        ({"speed": -1.0}, "speed: must be non-negative"),
        ({"charge_rate": 2.0}, r"charge_rate: must lie in \[0, 1\], got 2.0"),
        ({"free_point_half": 100.0}, "free_point_half"),  # the agent would start outside
    ],
)
def test_impossible_rules_name_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        CleanerEnv(**overrides)


def test_same_numbers_as_the_jax_core_driven_with_the_same_keys():
    # The adapter's key stream: one key per reset from np_random, split once per reset and step.
    core = Cleaner()
    reset, step = jax.jit(core.reset), jax.jit(core.step)

    def assert_same_state(env_state, core_state):
        for got, want in zip(jax.tree.leaves(env_state), jax.tree.leaves(core_state), strict=True):
            assert np.asarray(got).dtype == np.asarray(want).dtype
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))

    for overrides in ({}, {"max_steps": 25, "max_chargers": 3, "speed": 0.3}):
        env = CleanerEnv(**overrides)
        rng, _ = seeding.np_random(11)
        actions = np.random.default_rng(1).integers(0, 3, 120)
        ended, episodes = True, 0
        for t, a in enumerate(actions):
            if ended or t == 60:  # a new episode: a random layout, or a given state at t = 60
                key = jax.random.PRNGKey(rng.integers(0, 2**32, dtype=np.uint32))
                if t == 60:
                    obs, _ = env.reset(options={"state": charger_state()})
                    state = charger_state()
                    obs_ref = jax.jit(render_observation)(state)
                else:
                    obs, _ = env.reset(seed=11) if t == 0 else env.reset()
                    key, subkey = jax.random.split(key)
                    obs_ref, state = reset(subkey, env.params)
                np.testing.assert_array_equal(obs, obs_ref)
                assert_same_state(env.state, state)
                episodes += 1
            key, subkey = jax.random.split(key)
            obs_ref, state, reward_ref, terminated_ref, truncated_ref, _ = step(
                subkey, state, np.int32(a), env.params
            )
            obs, reward, terminated, truncated, info = env.step(int(a))
            np.testing.assert_array_equal(obs, obs_ref)
            assert reward.dtype == np.float32
            np.testing.assert_array_equal(reward, np.asarray(reward_ref))
            assert (terminated, truncated) == (bool(terminated_ref), bool(truncated_ref))
            assert info == {"energy": float(state.energy), "time": int(state.time)}
            assert_same_state(env.state, state)
            ended = terminated or truncated
        assert episodes == (2 if not overrides else 6)  # max_steps=25: ends at 25, 50, 85, 110


def test_compiled_rules_are_shared_and_the_cache_keeps_the_most_recently_used(monkeypatch):
    from modqn.envs.cleaner import gym_env
    from modqn.envs.cleaner.types import EnvParams

    monkeypatch.setattr(gym_env, "_JITTED", {})
    size = gym_env._JITTED_MAX
    first = gym_env._jitted_for(EnvParams(max_steps=1))
    assert gym_env._jitted_for(EnvParams(max_steps=1)) is first
    second = gym_env._jitted_for(EnvParams(max_steps=2))
    for k in range(3, size + 1):
        gym_env._jitted_for(EnvParams(max_steps=k))
    assert gym_env._jitted_for(EnvParams(max_steps=1)) is first  # used again: now the newest
    gym_env._jitted_for(EnvParams(max_steps=size + 1))  # one too many: the oldest goes
    assert len(gym_env._JITTED) == size
    assert gym_env._jitted_for(EnvParams(max_steps=1)) is first
    assert gym_env._jitted_for(EnvParams(max_steps=2)) is not second
