"""The Cleaner env class: API, jit vs no jit, vmap vs loop, determinism, retracing, auto-reset."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.envs.cleaner import Cleaner, make_state, render_observation
from modqn.envs.cleaner.cleaner import reset_slots
from modqn.envs.cleaner.constants import NUM_DIRT

ENV = Cleaner()
PARAMS = ENV.default_params
T = 10
_reset = jax.jit(ENV.reset)
_step = jax.jit(ENV.step)
_render = jax.jit(render_observation)
# Every auto-reset step of this file goes through one compiled program: traced once.
_auto = jax.jit(chex.assert_max_traces(ENV.step_auto_reset, n=1))


def rollout(key, params, num_steps=T):
    """T steps with auto-reset from a reset: (obs [T, 50, 50, 1], reward [T, 3], states)."""
    key_reset, key_run = jax.random.split(key)
    obs, state = ENV.reset(key_reset, params)

    def body(state, key):
        key_action, key_step = jax.random.split(key)
        action = jax.random.randint(key_action, (), 0, 3)
        obs, state, reward, terminated, truncated, _ = ENV.step_auto_reset(
            key_step, state, action, params
        )
        return state, (obs, reward, state.agent_pos, terminated | truncated)

    _, out = jax.lax.scan(body, state, jax.random.split(key_run, num_steps))
    return out


_rollout = jax.jit(rollout)


def test_api_shapes_and_dtypes():
    assert (ENV.num_actions, ENV.num_objectives, ENV.observation_shape) == (3, 3, (50, 50, 1))
    obs, state = _reset(jax.random.key(0), PARAMS)
    assert obs.shape == (50, 50, 1) and obs.dtype == jnp.uint8
    assert (
        state.agent_pos.shape == (2,) and state.agent_angle.shape == () and state.energy.shape == ()
    )
    obs, state, reward, terminated, truncated, info = _step(
        jax.random.key(1), state, jnp.int32(1), PARAMS
    )
    assert obs.shape == (50, 50, 1) and obs.dtype == jnp.uint8
    assert reward.shape == (3,) and reward.dtype == jnp.float32
    assert terminated.shape == () and terminated.dtype == jnp.bool_
    assert truncated.shape == () and truncated.dtype == jnp.bool_
    assert info["collected"].shape == (NUM_DIRT,)
    np.testing.assert_array_equal(obs, _render(state))


@pytest.mark.production_flags
def test_jit_and_no_jit_agree(production_jit):
    _, state = production_jit(ENV.reset)(jax.random.key(3), PARAMS)
    jitted = production_jit(ENV.step_auto_reset)(jax.random.key(4), state, jnp.int32(2), PARAMS)
    with jax.disable_jit():
        plain_reset = ENV.reset(jax.random.key(3), PARAMS)
        plain = ENV.step_auto_reset(jax.random.key(4), plain_reset[1], jnp.int32(2), PARAMS)
    np.testing.assert_array_equal(plain_reset[1].dirt, state.dirt)
    np.testing.assert_array_equal(jitted[0], plain[0])
    # Every output: the state's leaves, the reward, terminated, truncated and info's leaves.
    paths = jax.tree_util.tree_flatten_with_path(jitted[1:])[0]
    for (path, a), b in zip(paths, jax.tree.leaves(plain[1:]), strict=True):
        name = jax.tree_util.keystr(path)
        assert a.shape == b.shape and a.dtype == b.dtype, name
        if jnp.issubdtype(a.dtype, jnp.floating):
            np.testing.assert_allclose(a, b, atol=1e-6, err_msg=name)
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_vmap_equals_a_python_loop_and_keys_matter():
    keys = jax.random.split(jax.random.key(4), 8)
    batched = jax.jit(jax.vmap(rollout, in_axes=(0, None)))(keys, PARAMS)
    for i in range(8):
        single = _rollout(keys[i], PARAMS)
        np.testing.assert_array_equal(batched[0][i], single[0])
        np.testing.assert_allclose(batched[2][i], single[2], atol=1e-6)
    again = _rollout(keys[0], PARAMS)
    np.testing.assert_array_equal(again[0], batched[0][0])
    assert not np.array_equal(batched[0][0], batched[0][1])
    starts = [_reset(k, PARAMS)[1] for k in keys[:2]]
    assert not np.array_equal(starts[0].solids, starts[1].solids) or not np.array_equal(
        starts[0].dirt, starts[1].dirt
    )


def test_no_retracing_across_calls_and_params():
    _, state = _reset(jax.random.key(0), PARAMS)
    for i in range(3):
        params = PARAMS.replace(max_steps=100 + i, turn=0.25 + 0.01 * i)
        _, state, *_ = _auto(jax.random.key(i), state, jnp.int32(i % 3), params)
    _, state, *_ = _auto(
        jax.random.key(5), make_state([], [], np.zeros((NUM_DIRT, 2)), [1, 1]), jnp.int32(0), PARAMS
    )


def test_auto_reset_starts_a_fresh_episode_and_keeps_the_terminal_facts():
    dirt = np.full((NUM_DIRT, 2), -6.5)
    state = make_state([], [], dirt, [0.0, 0.0], time=4)
    params = PARAMS.replace(max_steps=5)
    obs, new, reward, terminated, truncated, info = _auto(
        jax.random.key(9), state, jnp.int32(1), params
    )
    assert bool(truncated) and not bool(terminated) and bool(info["done"])
    assert int(new.time) == 0 and float(new.energy) == 1.0 and float(new.agent_angle) == 0.0
    assert int(info["final_state"].time) == 5
    np.testing.assert_allclose(info["final_state"].agent_pos, [0.1, 0.0], atol=1e-6)
    np.testing.assert_array_equal(obs, _render(new))
    assert not np.array_equal(new.dirt, dirt)
    # Not done: identical to step.
    state = make_state([], [], dirt, [0.0, 0.0], time=1)
    plain = _step(jax.random.key(9), state, jnp.int32(1), params)
    auto = _auto(jax.random.key(9), state, jnp.int32(1), params)
    np.testing.assert_array_equal(plain[0], auto[0])
    np.testing.assert_array_equal(plain[1].agent_pos, auto[1].agent_pos)
    np.testing.assert_array_equal(plain[2], auto[2])


def test_step_does_not_reset():
    dirt = np.full((NUM_DIRT, 2), -6.5)
    state = make_state([], [], dirt, [0.0, 0.0], time=4)
    _, new, _, _, truncated, _ = _step(
        jax.random.key(0), state, jnp.int32(1), PARAMS.replace(max_steps=5)
    )
    assert bool(truncated) and int(new.time) == 5


def test_batch_auto_reset_equals_vmapped_auto_reset():
    """Many episodes ending in the same step (more than one pass of reset slots)."""
    batch = 12  # one reset slot per pass (reset_slots), three episodes ending at once
    keys = jax.random.split(jax.random.key(3), batch)
    _, states = jax.jit(jax.vmap(ENV.reset, in_axes=(0, None)))(keys, PARAMS)
    energy = jnp.tile(jnp.array([0.001, 0.003, 0.005, 0.008], jnp.float32), 3)
    states = states.replace(energy=energy)
    assert reset_slots(batch) == 1
    per_env = jax.jit(jax.vmap(ENV.step_auto_reset, in_axes=(0, 0, 0, None)))
    batched = jax.jit(ENV.step_batch_auto_reset)
    a, b = states, states
    ended, together = 0, 0
    for t in range(12):
        step_keys = jax.random.split(jax.random.key(100 + t), batch)
        actions = jnp.full((batch,), t % 3, jnp.int32)
        out_a = per_env(step_keys, a, actions, PARAMS)
        out_b = batched(step_keys, b, actions, PARAMS)
        a, b = out_a[1], out_b[1]
        ended += int(out_a[3].sum())
        together = max(together, int(out_a[3].sum()))
        for x, y in zip(jax.tree.leaves(out_a), jax.tree.leaves(out_b), strict=True):
            np.testing.assert_array_equal(x, y)
    assert ended >= batch // 2 and together >= 2
