"""The JAX Deep Sea Treasure against MO-Gymnasium's, step for step and bit for bit."""

import functools

import jax
import jax.numpy as jnp
import mo_gymnasium as mo_gym
import numpy as np
import pytest
from mo_gymnasium.envs.deep_sea_treasure import deep_sea_treasure as reference

from modqn.envs import deep_sea_treasure as dst
from modqn.envs.deep_sea_treasure import DeepSeaTreasure, DSTParams

GYM_IDS = {
    "convex": "deep-sea-treasure-v0",
    "concave": "deep-sea-treasure-concave-v0",
    "mirrored": "deep-sea-treasure-mirrored-v0",
}
MAPS = {
    "convex": reference.DEFAULT_MAP,
    "concave": reference.CONCAVE_MAP,
    "mirrored": reference.MIRRORED_MAP,
}
UP, DOWN, LEFT, RIGHT = range(4)


def jax_rollout(env, params, actions):
    """Obs, rewards, terminated, truncated [T, ...] of `actions` [T] from a reset, no reset
    after an end (the steps past it are not compared); padded to 128 steps, one compile."""
    padded = np.zeros(128, np.int32)
    padded[: len(actions)] = actions
    return [np.asarray(x)[: len(actions)] for x in _rollout(env, params, jnp.asarray(padded))]


@functools.partial(jax.jit, static_argnums=0)
def _rollout(env, params, actions):
    _, state = env.reset(jax.random.key(0), params)

    def body(state, action):
        obs, state, reward, terminated, truncated, _ = env.step(
            jax.random.key(0), state, action, params
        )
        return state, (obs, reward, terminated, truncated)

    return jax.lax.scan(body, state, actions)[1]


def gym_rollout(env, actions, seed=0):
    """MO-Gymnasium's obs, rewards, terminated, truncated up to the episode's end."""
    first, _ = env.reset(seed=seed)
    rows = []
    for action in actions:
        obs, reward, terminated, truncated, _ = env.step(int(action))
        rows.append((obs, reward, terminated, truncated))
        if terminated or truncated:
            break
    return first, [np.array(column) for column in zip(*rows, strict=True)]


def assert_same(variant, actions, max_steps=100):
    """Both envs play `actions`; every step up to MO-Gymnasium's end is equal, bit for bit."""
    gym_env = mo_gym.make(GYM_IDS[variant], max_episode_steps=max_steps)
    first, (obs, reward, terminated, truncated) = gym_rollout(gym_env, actions)
    env = DeepSeaTreasure(variant)
    params = DSTParams(max_steps=max_steps)
    jax_first, _ = env.reset(jax.random.key(0), params)
    np.testing.assert_array_equal(np.asarray(jax_first), first.astype(np.float32))
    steps = len(obs)
    got = [x[:steps] for x in jax_rollout(env, params, actions)]
    np.testing.assert_array_equal(got[0], obs.astype(np.float32))
    assert got[1].dtype == reward.dtype == np.float32
    np.testing.assert_array_equal(got[1].view(np.uint32), reward.view(np.uint32))  # the bits
    np.testing.assert_array_equal(got[2], terminated)
    np.testing.assert_array_equal(got[3], truncated)
    return terminated[-1], truncated[-1], steps


def shortest_path(variant, row, col):
    start = dst._STARTS[variant]
    across = RIGHT if col >= start[1] else LEFT
    return [across] * abs(col - start[1]) + [DOWN] * (row - start[0])


@pytest.mark.parametrize("variant", dst.VARIANTS)
def test_maps_and_spaces_are_mo_gymnasiums(variant):
    np.testing.assert_array_equal(dst.sea_map(variant), MAPS[variant])
    gym_env = mo_gym.make(GYM_IDS[variant]).unwrapped
    env = DeepSeaTreasure(variant)
    spec = env.spec(env.default_params)
    np.testing.assert_array_equal(spec.reward_low, gym_env.reward_space.low)
    np.testing.assert_array_equal(spec.reward_high, gym_env.reward_space.high)
    low, high = env.observation_bounds(env.default_params)
    np.testing.assert_array_equal(low, gym_env.observation_space.low)
    np.testing.assert_array_equal(high, gym_env.observation_space.high)
    assert spec.num_actions == gym_env.action_space.n
    assert spec.max_episode_steps == mo_gym.make(GYM_IDS[variant]).spec.max_episode_steps == 100


@pytest.mark.parametrize("variant", dst.VARIANTS)
def test_random_rollouts_are_identical(variant):
    """40 episodes of random actions: half of them uniform (they reach a treasure), half
    up-heavy (most run into walls and rocks until the time limit)."""
    rng = np.random.default_rng(len(variant))
    ends = set()
    for episode in range(40):
        p = (0.45, 0.05, 0.25, 0.25) if episode % 2 else (0.25, 0.25, 0.25, 0.25)
        actions = rng.choice(4, size=100, p=p)
        terminated, truncated, _ = assert_same(variant, actions)
        ends.add((bool(terminated), bool(truncated)))
    assert ends == {(True, False), (False, True)}


@pytest.mark.parametrize("variant", dst.VARIANTS)
def test_every_treasure_ends_the_episode_with_its_value(variant):
    for row, col, value in dst.treasures(variant):
        path = shortest_path(variant, row, col)
        # Bumping into the top wall first: the submarine stays in place.
        actions = [UP, UP] + path + [UP] * 10
        terminated, truncated, steps = assert_same(variant, actions)
        assert (terminated, truncated, steps) == (True, False, len(path) + 2)
        rewards = jax_rollout(DeepSeaTreasure(variant), DSTParams(), actions)[1]
        np.testing.assert_array_equal(rewards[steps - 1], np.float32([value, -1]))
        assert not rewards[: steps - 1, 0].any()


def test_the_time_limit_truncates_and_may_coincide_with_a_treasure():
    terminated, truncated, steps = assert_same("convex", [LEFT, UP] * 60)
    assert (terminated, truncated, steps) == (False, True, 100)
    path = shortest_path("convex", 10, 9)  # 19 steps to the last treasure
    terminated, truncated, steps = assert_same("convex", path, max_steps=19)
    assert (terminated, truncated, steps) == (True, True, 19)


@pytest.mark.parametrize("variant", dst.VARIANTS)
def test_pareto_front_is_mo_gymnasiums_and_what_the_port_pays(variant):
    """The front equals MO-Gymnasium's `pareto_front(gamma)` exactly, and each of its points
    is the discounted return of the port's own episode along a shortest path."""
    gamma = 0.99
    front = dst.pareto_front(variant, gamma)
    expected = mo_gym.make(GYM_IDS[variant]).unwrapped.pareto_front(gamma)
    assert len(front) == len(expected) == 10
    for mine, theirs in zip(front, expected, strict=True):
        np.testing.assert_array_equal(mine, theirs)
    env = DeepSeaTreasure(variant)
    for point, (row, col, _) in zip(
        front, sorted(dst.treasures(variant), key=lambda t: t[2]), strict=True
    ):
        path = shortest_path(variant, row, col)
        _, rewards, terminated, _ = jax_rollout(env, env.default_params, path)
        assert terminated[-1] and not np.any(terminated[:-1])
        discounted = np.sum(gamma ** np.arange(len(path))[:, None] * rewards, 0)
        np.testing.assert_allclose(discounted, point, rtol=1e-6)


def test_float_state_is_mo_gymnasiums():
    gym_env = mo_gym.make("deep-sea-treasure-v0", float_state=True)
    env = DeepSeaTreasure("convex", float_state=True)
    actions = [RIGHT, DOWN, RIGHT, DOWN, DOWN, RIGHT, RIGHT, DOWN, DOWN, DOWN, DOWN]
    _, (obs, *_) = gym_rollout(gym_env, actions)
    got = jax_rollout(env, env.default_params, actions)[0]
    np.testing.assert_array_equal(got[: len(obs)], obs)


def test_vmapped_steps_equal_single_steps(vmapped_steps_equal_single_steps):
    env = DeepSeaTreasure("mirrored")
    vmapped_steps_equal_single_steps(env, env.default_params, jax.random.key(1), 8)


def test_unknown_map_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown map 'wavy'"):
        dst.sea_map("wavy")
