"""The JAX Mountain Car against MO-Gymnasium's: float32 against float64 physics, within 1e-5.

MO-Gymnasium steps in float64 and rounds observations to float32; the port steps in float32.
Over whole 200-step episodes the observations stay within `ATOL` (the largest difference
measured is about 5e-7), and the rewards, terminations and truncations are identical (the
speed objective, 15 |velocity|, within `ATOL` too).
"""

import functools

import jax
import mo_gymnasium as mo_gym
import numpy as np
import pytest

from modqn.envs.mountain_car import MountainCar

ATOL = 1e-5
VARIANTS = {
    "mo-mountaincar-v0": {},
    "mo-mountaincar-3d-v0": {"add_speed_objective": True, "merge_move_penalty": True},
    "mo-mountaincar-timemove-v0": {"merge_move_penalty": True},
    "mo-mountaincar-timespeed-v0": {"add_speed_objective": True, "remove_move_penalty": True},
}
LEFT, NONE, RIGHT = range(3)


@functools.partial(jax.jit, static_argnums=0)
def _rollout(env, params, position, actions):
    _, state = env.reset_to(position, 0.0)

    def body(state, action):
        obs, state, reward, terminated, truncated, _ = env.step(
            jax.random.key(0), state, action, params
        )
        return state, (obs, reward, terminated, truncated)

    return jax.lax.scan(body, state, actions)[1]


def pump(obs):
    """Push the way the car moves: reaches the flag in about 120 steps."""
    return RIGHT if obs[1] >= 0 else LEFT


def assert_same(gym_id, policy, seed, max_steps=200):
    """MO-Gymnasium's env plays `policy` (a function of its observation) from its reset; the
    port, started at the same position (the float32 value put into both), plays the same
    actions. Every step up to the end is compared. Returns (terminated, truncated, steps)."""
    gym_env = mo_gym.make(gym_id, max_episode_steps=max_steps)
    obs, _ = gym_env.reset(seed=seed)
    start = np.float32(obs[0])
    gym_env.unwrapped.state = np.array([float(start), 0.0])
    rows, actions = [], []
    for _ in range(max_steps):
        actions.append(policy(obs))
        obs, reward, terminated, truncated, _ = gym_env.step(actions[-1])
        rows.append((obs, reward, terminated, truncated))
        if terminated or truncated:
            break
    obs, reward, terminated, truncated = (np.array(c) for c in zip(*rows, strict=True))
    env = MountainCar(**VARIANTS[gym_id])
    params = env.default_params.replace(max_steps=max_steps)
    padded = np.zeros(200, np.int32)
    padded[: len(actions)] = actions
    got = [np.asarray(x)[: len(actions)] for x in _rollout(env, params, start, padded)]
    np.testing.assert_allclose(got[0], obs, rtol=0, atol=ATOL)
    speed = env.add_speed_objective
    exact = slice(None, -1 if speed else None)
    np.testing.assert_array_equal(got[1][:, exact], reward[:, exact])
    if speed:
        np.testing.assert_allclose(got[1][:, -1], reward[:, -1], rtol=0, atol=ATOL)
    np.testing.assert_array_equal(got[2], terminated)
    np.testing.assert_array_equal(got[3], truncated)
    return bool(terminated[-1]), bool(truncated[-1]), len(actions)


@pytest.mark.parametrize("gym_id", VARIANTS)
def test_spec_is_mo_gymnasiums(gym_id):
    gym_env = mo_gym.make(gym_id)
    env = MountainCar(**VARIANTS[gym_id])
    spec = env.spec(env.default_params)
    assert spec.id == gym_id.replace("-v0", "-jax-v0")
    np.testing.assert_array_equal(spec.reward_low, gym_env.unwrapped.reward_space.low)
    np.testing.assert_array_equal(spec.reward_high, gym_env.unwrapped.reward_space.high)
    low, high = env.observation_bounds(env.default_params)
    np.testing.assert_array_equal(low, gym_env.observation_space.low)
    np.testing.assert_array_equal(high, gym_env.observation_space.high)
    assert spec.num_actions == gym_env.action_space.n == 3
    assert spec.max_episode_steps == gym_env.spec.max_episode_steps == 200


@pytest.mark.parametrize("gym_id", VARIANTS)
def test_random_rollouts_match_to_the_time_limit(gym_id):
    rng = np.random.default_rng(0)
    for seed in range(6):
        ends = assert_same(gym_id, lambda obs: int(rng.integers(3)), seed)
        assert ends == (False, True, 200)


def test_the_goal_terminates_and_may_coincide_with_the_time_limit():
    steps = []
    for seed in range(8):
        terminated, truncated, count = assert_same("mo-mountaincar-v0", pump, seed)
        assert terminated and not truncated and count < 200
        steps.append(count)
    # Reached on the limit's own step: both flags, as Gymnasium's TimeLimit sets them.
    assert assert_same("mo-mountaincar-v0", pump, 0, max_steps=steps[0]) == (True, True, steps[0])


def test_the_left_wall_stops_the_car():
    """The pumping car reaches the wall at -1.2 on its way, where its velocity is zeroed (and
    MO-Gymnasium's run from the same start is the same, `assert_same`)."""
    env = MountainCar()
    params = env.default_params
    step = jax.jit(env.step)
    obs, state = env.reset_to(np.float32(-0.55), 0.0)
    at_wall = []
    for _ in range(120):
        obs, state, *_ = step(jax.random.key(0), state, pump(np.asarray(obs)), params)
        if obs[0] == np.float32(-1.2):
            at_wall.append(float(obs[1]))
    assert at_wall == [0.0]
    assert assert_same("mo-mountaincar-v0", pump, 3)[0]


def test_reset_draws_mo_gymnasiums_start_distribution():
    """Start positions uniform in [-0.6, -0.4) and velocity 0, as Gymnasium's reset draws
    them (the stream differs): 4096 draws, the empirical CDF within 0.03 of the uniform's
    (Kolmogorov-Smirnov's 1% critical value for 4096 draws is 0.025)."""
    env = MountainCar()
    keys = jax.random.split(jax.random.key(0), 4096)
    obs, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, env.default_params)
    position = np.sort(np.asarray(obs[:, 0]))
    assert position.min() >= -0.6 and position.max() < -0.4
    assert np.all(np.asarray(obs[:, 1]) == 0) and np.all(np.asarray(state.time) == 0)
    cdf = (position + 0.6) / 0.2
    ranks = np.arange(1, len(position) + 1) / len(position)
    assert np.max(np.abs(cdf - ranks)) < 0.03
    assert len(np.unique(position)) > 4000


def test_vmapped_steps_equal_single_steps(vmapped_steps_equal_single_steps):
    env = MountainCar(add_speed_objective=True)
    vmapped_steps_equal_single_steps(env, env.default_params, jax.random.key(2), 6)
