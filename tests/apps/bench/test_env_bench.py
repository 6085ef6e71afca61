"""The environment benchmark measures what it says: each observation counted, figures consistent."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.apps.bench.env_bench import bench_batched, bench_gymnasium_vector, make_batched_rollout
from modqn.apps.bench.train_bench import best_ms, matmul_call, matmul_rate
from modqn.envs.cleaner import Cleaner
from modqn.envs.cleaner.constants import NUM_ACTIONS

ENV = Cleaner()
PARAMS = ENV.default_params


# 12 environments: the batch of tests/envs/cleaner/test_cleaner.py, whose vmapped reset and
# step programs the reference rollout below loads from the session's cache, and 4 steps: the
# rollout program that bench_batched loads.
NUM_ENVS, STEPS = 12, 4


def test_the_rollout_sums_every_observation_of_its_steps():
    num_envs, steps = NUM_ENVS, STEPS
    checksum, dones = make_batched_rollout(ENV, PARAMS, num_envs, steps)(jax.random.key(5))
    # The same rollout step by step, with vmap(step_auto_reset) (the same numbers).
    key, reset_key, energy_key = jax.random.split(jax.random.key(5), 3)
    _, state = jax.jit(jax.vmap(ENV.reset, in_axes=(0, None)))(
        jax.random.split(reset_key, num_envs), PARAMS
    )
    energy = jax.random.uniform(energy_key, (num_envs,), minval=1e-3, maxval=1.0)
    state = state.replace(energy=energy.astype(state.energy.dtype))
    step = jax.jit(jax.vmap(ENV.step_auto_reset, in_axes=(0, 0, 0, None)))
    expected, ended = 0, 0
    for _ in range(steps):
        key, action_key, step_key = jax.random.split(key, 3)
        action = jax.random.randint(action_key, (num_envs,), 0, NUM_ACTIONS)
        obs, state, _, terminated, truncated, _ = step(
            jax.random.split(step_key, num_envs), state, action, PARAMS
        )
        expected += int(np.asarray(obs, np.int64).sum())
        ended += int(jnp.sum(terminated | truncated))
    assert int(checksum) == expected and expected > 0
    assert int(dones) == ended


def test_bench_batched_figures_are_consistent_and_stop_early():
    result = bench_batched(num_envs=NUM_ENVS, steps=STEPS, repeats=3, max_seconds=0.0)
    assert len(result["all_steps_per_s"]) == 1  # the time budget was spent after one run
    assert result["steps_per_s"] == NUM_ENVS * STEPS / result["seconds"] > 0
    assert result["steps_per_s"] == max(result["all_steps_per_s"])
    assert result["compile_s"] > 0 and result["episodes_ended"] >= 0


def test_matmul_rate_is_a_positive_finite_figure():
    rate = matmul_rate(best_ms(matmul_call(size=64)), size=64)
    assert np.isfinite(rate) and rate > 0
    assert matmul_rate(10.0, size=1000) == pytest.approx(200.0)  # 2 GFLOP in 10 ms


def test_bench_gymnasium_vector_counts_every_copy_of_every_call():
    result = bench_gymnasium_vector(num_envs=3, steps=4, warmup=1, repeats=2)
    assert len(result["all_steps_per_s"]) == 2
    assert result["steps_per_s"] == max(result["all_steps_per_s"]) > 0
    assert result["seconds"] == 3 * 4 / result["steps_per_s"]
    assert result["episodes_ended"] == 0  # 9 calls: no episode of 1,000 steps or more ends
