"""The Minecart port against MO-Gymnasium's own env: same actions, same states, same steps.

Tolerances: with float64 physics (`jax.enable_x64`) the port is MO-Gymnasium's arithmetic, and
observations, rewards, terminations and truncations over long rollouts are equal bit for bit,
ore draws included (MO-Gymnasium's standard normal draws fed in). With the default float32
physics, one step from each of MO-Gymnasium's states gives equal rewards, terminations and
truncations, and observations within FLOAT32_ATOL, except where the cart grazes a wall (at
most 1 step in 500, each within a step's reach of a wall): a float32 rollout follows
MO-Gymnasium's until such a step, then drifts apart. The port's own ore draws match
MO-Gymnasium's distribution (two-sample Kolmogorov-Smirnov test, bound below); the streams
differ.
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
    ACCELERATION,
    ACT_ACCEL,
    ACT_BRAKE,
    ACT_LEFT,
    ACT_MINE,
    ACT_NONE,
    ACT_RIGHT,
    CAPACITY,
    MINES,
    Minecart,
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
    each step [T, 4, 2], outputs (obs, reward, terminated, truncated, and the cart's state
    before each step, "starts"), each episode's last step."""
    env = gym_env(deterministic, max_steps)
    recorder = record_draws(env, seed)
    rng = np.random.default_rng(seed)
    actions, draws, out, ends = [], [], {"obs": [], "reward": [], "term": [], "trunc": []}, []
    starts = {"position": [], "speed": [], "angle": [], "content": [], "departed": [], "time": []}
    for episode in range(episodes):
        env.reset(seed=seed + episode)
        controller = Controller(episode % len(MINES), *PLANS[episode % len(PLANS)])
        done, time = False, 0
        while not done:
            cart = env.unwrapped.cart
            start = (cart.pos.copy(), cart.speed, cart.angle, cart.content.copy(), cart.departed)
            for key, value in zip(starts, (*start, time), strict=True):
                starts[key].append(value)
            time += 1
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
    out["starts"] = {key: np.asarray(value) for key, value in starts.items()}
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


def port_states(env: Minecart, params, starts):
    """The port's states [T] of MO-Gymnasium's carts before each step (`gym_rollout`)."""
    return jax.jit(jax.vmap(lambda *fields: env.make_state(*fields, params=params)))(
        starts["position"],
        starts["speed"].astype(np.float64),
        starts["angle"].astype(np.int32),
        starts["content"],
        starts["departed"],
        starts["time"],
    )


def near_wall(position: np.ndarray, speed: np.ndarray, frame_skip: int = 4) -> np.ndarray:
    """[T] whether a cart at `position` [T, 2] with `speed` [T] may reach the unit square's
    border within one step (frame_skip frames, accelerating in each)."""
    reach = frame_skip * (speed + frame_skip * ACCELERATION)
    return np.minimum(position, 1 - position).min(axis=1) <= reach


@pytest.mark.parametrize("deterministic", [True, False])
def test_float32_steps_from_mo_gymnasium_states_agree_within_tolerance(deterministic):
    """Float32 physics, one step from each of MO-Gymnasium's states with its draws: rewards
    equal, flags equal, observations within FLOAT32_ATOL except where the cart grazes a wall
    (it is on the wall in one precision only, so turns there in that one; at most 1 step in
    500, about 1 in 1,400 here)."""
    actions, draws, gym, _ = gym_rollout(deterministic, episodes=40, seed=7, max_steps=300)
    env = Minecart(deterministic)
    params = minecart_params(deterministic, max_steps=300)
    states = port_states(env, params, gym["starts"])
    step = jax.jit(jax.vmap(env.step_with_draws, in_axes=(0, 0, 0, None)))
    obs, _, reward, terminated, truncated, _ = step(
        jnp.asarray(draws, jnp.float32), states, jnp.asarray(actions), params
    )
    obs = np.asarray(obs)
    assert obs.dtype == np.float32 and np.asarray(reward).dtype == np.float32
    np.testing.assert_array_equal(reward, gym["reward"])
    np.testing.assert_array_equal(terminated, gym["term"])
    np.testing.assert_array_equal(truncated, gym["trunc"])
    off = np.abs(obs - gym["obs"]).max(axis=1) > FLOAT32_ATOL
    wall = near_wall(gym["starts"]["position"], gym["starts"]["speed"])
    assert not (off & ~wall).any(), "off the tolerance away from the walls"
    assert off.sum() <= len(off) / 500
    assert len(off) > 3000 and gym["term"].sum() > 20 and gym["trunc"].sum() > 5


def at_mine_state(env: Minecart, mine: int):
    """A cart at rest on mine `mine`, empty, outside the base."""
    return env.make_state(MINES[mine][0], params=env.default_params)


def test_ore_draws_follow_mo_gymnasiums_distribution():
    """One frame of mining at each mine, 2,000 draws each: the port's ore amounts and
    MO-Gymnasium's (`Mine.mine`, max(0, normal)) pass a two-sample KS test per ore; the
    deterministic variant mines each mine's means exactly."""
    env = Minecart(False, frame_skip=1)
    params = env.default_params
    keys = jax.random.split(jax.random.key(0), 2000)
    gym = gym_env(False).unwrapped
    np.random.seed(0)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, None, None, None)))
    for mine in range(len(MINES)):
        _, state, *_ = step(keys, at_mine_state(env, mine), ACT_MINE, params)
        port = np.asarray(state.content)
        theirs = np.array([gym.mines[mine].mine() for _ in range(2000)])
        for ore in range(2):
            assert stats.ks_2samp(port[:, ore], theirs[:, ore]).pvalue > KS_ALPHA, (mine, ore)
        assert (port >= 0).all() and len(np.unique(port)) > 2000  # draws, not one value
    det = Minecart(True, frame_skip=1)
    for mine, (_, ores) in enumerate(MINES):
        _, state, *_ = det.step(keys[0], at_mine_state(det, mine), ACT_MINE, det.default_params)
        np.testing.assert_array_equal(state.content, np.float32([mean for mean, _ in ores]))


def test_mining_stops_at_capacity_and_sells_at_home():
    """Hand-built: a cart holding 1.4 mines the deterministic mine 3 (0.2, 0.2 a frame) and is
    filled to 1.5 in the ratio of the draw; brought home it sells all of it and terminates."""
    env = Minecart(True)
    params = env.default_params
    full = env.make_state(MINES[2][0], content=[0.7, 0.7])
    obs, state, reward, terminated, _, _ = env.step(jax.random.key(0), full, ACT_MINE, params)
    np.testing.assert_allclose(state.content, [0.75, 0.75], rtol=1e-6)
    np.testing.assert_allclose(obs[5:], [0.5, 0.5], rtol=1e-6)
    np.testing.assert_array_equal(env.observe(state), obs)
    half = np.sqrt(np.float32(0.5))
    np.testing.assert_array_equal(env.observe(full)[:5], np.float32([0.84, 0.84, 0, half, half]))
    np.testing.assert_allclose(reward, [0.0, 0.0, 4 * (-0.005 - 0.05)], rtol=1e-6)
    assert not terminated
    # Heading home (225 degrees) at full speed from just outside the base.
    near = env.make_state([0.12, 0.12], speed=0.02, angle=225, content=[0.75, 0.75])
    obs, state, reward, terminated, _, _ = env.step(jax.random.key(0), near, ACT_NONE, params)
    assert terminated and state.end
    np.testing.assert_allclose(reward, [0.75, 0.75, -0.02], rtol=1e-6)
    np.testing.assert_array_equal(state.content, [0.0, 0.0])


def test_spec_and_spaces_are_mo_gymnasiums():
    """Shape, actions, objectives' count and reward bounds as MO-Gymnasium's spaces; the
    observation bounds are its Box; the Pareto front is its `pareto_front`."""
    for deterministic, gym_id in GYM_IDS.items():
        env = Minecart(deterministic)
        params = env.default_params
        spec = env.spec(params)
        gym = gym_env(deterministic)
        theirs = spec_from_gym(gym, gym_id, max_episode_steps=1000)
        assert spec.id == env.env_id == f"{gym_id[:-3]}-jax-v0"
        assert spec.observation_shape == theirs.observation_shape == (7,)
        assert spec.num_actions == theirs.num_actions == 6
        assert spec.num_objectives == theirs.num_objectives == 3
        assert spec.max_episode_steps == theirs.max_episode_steps == 1000
        np.testing.assert_array_equal(spec.reward_low, gym.unwrapped.reward_space.low)
        np.testing.assert_array_equal(spec.reward_high, gym.unwrapped.reward_space.high)
        low, high = env.observation_bounds(params)
        np.testing.assert_array_equal(low, gym.observation_space.low)
        np.testing.assert_array_equal(high, gym.observation_space.high)
        front = env.pareto_front(gamma=0.98)
        expected = gym.unwrapped.pareto_front(gamma=0.98)
        assert len(front) == len(expected) > 10
        np.testing.assert_array_equal(np.array(front), np.array(expected))


@pytest.mark.parametrize(
    ("deterministic", "config"), [(False, "mine_config.json"), (True, "mine_config_det.json")]
)
def test_params_are_mo_gymnasiums_config_files(deterministic, config):
    data = json.loads((CONFIG_DIR / config).read_text())
    params = minecart_params(deterministic)
    np.testing.assert_array_equal(params.capacity, np.float32(data["capacity"]))
    mines = data["mines"]
    positions = np.float32([[m["x"], m["y"]] for m in mines])
    np.testing.assert_array_equal(params.mine_position, positions)
    draws = np.float32([m["distributions"] for m in mines])  # [M, K, (mean, std)]
    np.testing.assert_array_equal(params.ore_mean, draws[..., 0])
    np.testing.assert_array_equal(params.ore_std, draws[..., 1])


def test_registered_ids_make_both_variants_with_the_run_episode_limit():
    for deterministic, env_id in (
        (False, "minecart-jax-v0"),
        (True, "minecart-deterministic-jax-v0"),
    ):
        bound = make(EnvConfig(id=env_id, max_steps=250))
        assert bound.env == Minecart(deterministic)
        assert int(bound.params.max_steps) == 250 and bound.spec.max_episode_steps == 250
        np.testing.assert_array_equal(bound.params.ore_std > 0, not deterministic)
        assert int(make(EnvConfig(id=env_id)).params.max_steps) == 1000


def random_rollout(env: Minecart, params, key, steps: int):
    """`steps` random actions from a reset, resetting after each end: obs, rewards, dones."""
    _, state = env.reset(key, params)

    def body(state, key):
        action_key, step_key = jax.random.split(key)
        action = jax.random.randint(action_key, (), 0, 6)
        obs, state, reward, terminated, truncated, _ = env.step(step_key, state, action, params)
        done = terminated | truncated
        fresh = env.reset(step_key, params)[1]
        state = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, state)
        return state, (obs, reward, done)

    return jax.lax.scan(body, state, jax.random.split(key, steps))[1]


def test_jit_vmap_same_key_same_rollout_compiled_once():
    """Vmapped over 8 keys and jitted: the same keys give the same rollouts, row by row the
    rows of the unbatched, unjitted rollout; new keys and params do not retrace."""
    env = Minecart(False)
    params = minecart_params(False, max_steps=40)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def batched(keys, params):
        return jax.vmap(random_rollout, in_axes=(None, None, 0, None))(env, params, keys, 120)

    keys = jax.random.split(jax.random.key(1), 8)
    first = batched(keys, params)
    again = batched(keys, params)
    other = batched(jax.random.split(jax.random.key(2), 8), params.replace(max_steps=jnp.int32(60)))
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0], other[0])
    assert first[2].sum() >= 8 * 2  # every env ended at least twice (the 40-step limit)
    single = random_rollout(env, params, keys[3], 120)
    for batch, one in zip(first, single, strict=True):
        np.testing.assert_allclose(batch[3], one, rtol=0, atol=1e-7)


def test_the_same_mining_step_draws_by_key():
    """Mining at a stochastic mine: one key, one draw; another key, another; the
    deterministic variant ignores the key."""
    for deterministic in (False, True):
        env = Minecart(deterministic)
        state = at_mine_state(env, 1)
        draws = [
            np.asarray(env.step(jax.random.key(k), state, ACT_MINE, env.default_params)[1].content)
            for k in (0, 0, 1)
        ]
        np.testing.assert_array_equal(draws[0], draws[1])
        assert np.array_equal(draws[0], draws[2]) == deterministic


def test_bad_frame_skip_and_episode_limit_are_refused_by_name():
    with pytest.raises(ValueError, match="frame_skip must be at least 1, got 0"):
        Minecart(frame_skip=0)
    with pytest.raises(TypeError, match="frame_skip must be an int, got 2.0"):
        Minecart(frame_skip=2.0)
    with pytest.raises(ValueError, match="max_steps must be an int of at least 1, got 0"):
        minecart_params(max_steps=0)
