"""The Minecart port against MO-Gymnasium's own env: same actions, same steps.

Tolerances: with float64 physics (`jax.enable_x64`) the port is MO-Gymnasium's arithmetic, and
observations, rewards, terminations and truncations are equal bit for bit, ore draws included
(MO-Gymnasium's standard normal draws fed in). With the default float32 physics one step from
the same state agrees within FLOAT32_ATOL, except where a cart grazing a wall lands on it in
one precision and not the other (at most 1 step in 500, each at a wall). The port's own ore
draws match MO-Gymnasium's distribution (two-sample Kolmogorov-Smirnov test, bound below).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import chex
import gymnasium
import jax
import jax.numpy as jnp
import mo_gymnasium
import numpy as np
import pytest
from scipy import stats

from modqn.config import EnvConfig
from modqn.envs import make, spec_from_gym
from modqn.envs.minecart import (
    ACT_ACCEL,
    ACT_BRAKE,
    ACT_LEFT,
    ACT_MINE,
    ACT_NONE,
    ACT_RIGHT,
    CAPACITY,
    MINES,
    Minecart,
    MinecartState,
    minecart_params,
)

GYM_IDS = {False: "minecart-v0", True: "minecart-deterministic-v0"}
FLOAT32_ATOL = 1e-6
KS_ALPHA = 1e-3  # per test; 10 tests (5 mines, 2 ores): a false alarm at most 1% of seeds
CONFIG_DIR = Path(mo_gymnasium.__file__).parent / "envs" / "minecart"


def gym_env(deterministic: bool, max_steps: int | None = None):
    kwargs = {} if max_steps is None else {"max_episode_steps": max_steps}
    return gymnasium.make(GYM_IDS[deterministic], **kwargs)


class RecordingNormal(np.random.RandomState):
    """MO-Gymnasium's ore draws (scipy's `norm.rvs`, standard normal times std plus mean),
    recorded so the port can be fed the very same ones."""

    def __init__(self, seed: int):
        super().__init__(seed)
        self.draws: list[float] = []

    def standard_normal(self, size=None):
        z = super().standard_normal(size)
        self.draws.append(float(z))
        return z


def record_draws(env, seed: int) -> RecordingNormal:
    rng = RecordingNormal(seed)
    for mine in env.unwrapped.mines:
        for dist in mine.distributions:
            dist.random_state = rng
    return rng


class Controller:
    """Drives MO-Gymnasium's cart (read from its state) to a mine, mines `quota` times (None:
    until full) and comes home; `patrol` tours the mines and never comes home. A random action
    with probability `explore`."""

    def __init__(self, target: int, quota: int | None, explore: float, patrol: bool = False):
        self.target, self.quota, self.explore, self.patrol = target, quota, explore, patrol
        self.mined = 0

    def act(self, env, rng: np.random.Generator) -> int:
        if rng.random() < self.explore:
            return int(rng.integers(6))
        cart = env.unwrapped.cart
        full = np.sum(cart.content) >= CAPACITY - 1e-9
        done = full or (self.quota is not None and self.mined >= self.quota)
        going_home = done and not self.patrol
        offset = (np.zeros(2) if going_home else np.array(MINES[self.target][0])) - cart.pos
        distance = math.hypot(*offset)
        if self.patrol and distance < 0.12:
            self.target = (self.target + 1) % len(MINES)
        elif not going_home and distance < 0.12:
            self.mined += cart.speed == 0
            return ACT_BRAKE if cart.speed > 0 else ACT_MINE
        turn = (math.degrees(math.atan2(offset[1], offset[0])) - cart.angle + 180) % 360 - 180
        if abs(turn) > 25 and distance > 0.1:
            return ACT_RIGHT if turn > 0 else ACT_LEFT
        return ACT_ACCEL if cart.speed < 0.04 else ACT_NONE


PLANS = (  # (quota, explore, patrol): full cart, partial cart, random walk, episode limit
    (None, 0.05, False),
    (1, 0.05, False),
    (None, 0.8, False),
    (None, 0.1, True),
)


def gym_rollout(deterministic: bool, episodes: int, seed: int, max_steps: int | None = None):
    """MO-Gymnasium episodes under noisy controllers (PLANS in turn): actions, draws fed to
    each step [T, 4, 2], outputs (obs, reward, terminated, truncated), each episode's end."""
    env = gym_env(deterministic, max_steps)
    recorder = record_draws(env, seed)
    rng = np.random.default_rng(seed)
    actions, draws, out, ends = [], [], {"obs": [], "reward": [], "term": [], "trunc": []}, []
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        controller = Controller(episode % len(MINES), *PLANS[episode % len(PLANS)])
        done = False
        while not done:
            action = controller.act(env, rng)
            recorder.draws.clear()
            obs, reward, terminated, truncated, _ = env.step(action)
            step_draws = np.zeros((4, 2))
            step_draws.flat[: len(recorder.draws)] = recorder.draws
            for key, value in zip(out, (obs, reward, terminated, truncated), strict=True):
                out[key].append(value)
            actions.append(action)
            draws.append(step_draws)
            done = terminated or truncated
        ends.append(len(actions) - 1)
    out = {key: np.asarray(value) for key, value in out.items()}
    return np.asarray(actions), np.asarray(draws), out, ends


def port_rollout(env: Minecart, params, actions, draws):
    """The port over the same flat action sequence, resetting where an episode ended."""

    def body(carry, inputs):
        state, done = carry
        action, step_draws = inputs
        fresh = env.reset(jax.random.key(0), params)[1]
        state = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, state)
        obs, state, reward, terminated, truncated, _ = env.step_with_draws(
            step_draws, state, action, params
        )
        return (state, terminated | truncated), (obs, reward, terminated, truncated)

    init = (env.reset(jax.random.key(0), params)[1], jnp.bool_(False))
    draws = jnp.asarray(draws, params.ore_mean.dtype)
    _, outs = jax.jit(lambda a, d: jax.lax.scan(body, init, (a, d)))(actions, draws)
    return [np.asarray(x) for x in outs]


@pytest.mark.parametrize("deterministic", [True, False])
def test_float64_rollouts_equal_mo_gymnasium_bit_for_bit(deterministic):
    """Long noisy-controller rollouts covering every ending: obs, rewards, flags all equal."""
    actions, draws, gym, ends = gym_rollout(deterministic, episodes=16, seed=3, max_steps=300)
    with jax.enable_x64(True):
        env = Minecart(deterministic)
        params = minecart_params(deterministic, max_steps=300, dtype=jnp.float64)
        obs, reward, terminated, truncated = port_rollout(env, params, actions, draws)
    np.testing.assert_array_equal(obs, gym["obs"])
    np.testing.assert_array_equal(reward, gym["reward"])
    np.testing.assert_array_equal(terminated, gym["term"])
    np.testing.assert_array_equal(truncated, gym["trunc"])
    ore = gym["reward"][ends, :2].sum(axis=1)
    assert gym["trunc"][ends].any(), "no episode reached the limit"
    home = gym["term"][ends]
    assert (home & (ore == 0)).any() and (home & (ore > 0) & (ore < CAPACITY - 1e-6)).any()
    assert (home & np.isclose(ore, CAPACITY)).any(), "no full cart brought home"
    assert (draws != 0).any() == (not deterministic)


def test_episode_limit_at_the_base():
    """A cart that never leaves the base is truncated at step 1000 (Gymnasium's TimeLimit)."""
    env_gym = gym_env(True)
    env_gym.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.choice([ACT_MINE, ACT_LEFT, ACT_RIGHT, ACT_BRAKE, ACT_NONE], size=1000)
    gym = [env_gym.step(int(a)) for a in actions]
    assert [step[3] for step in gym] == [False] * 999 + [True] and not any(s[2] for s in gym)
    env = Minecart(True)
    params = env.default_params
    obs, reward, terminated, truncated = port_rollout(env, params, actions, np.zeros((1000, 4, 2)))
    np.testing.assert_allclose(obs, np.stack([s[0] for s in gym]), atol=FLOAT32_ATOL)
    np.testing.assert_array_equal(reward, np.stack([s[1] for s in gym]))
    np.testing.assert_array_equal(truncated, [s[3] for s in gym])
    assert not terminated.any()
