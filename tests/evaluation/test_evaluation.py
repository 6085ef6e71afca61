"""Greedy evaluation: shared layouts, priorities switching modules off, one compile per shape."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.agent.networks import make_network, swap_modules
from modqn.config import Config, ConfigError, EnvConfig
from modqn.envs import make as make_env
from modqn.envs.cleaner import Cleaner
from modqn.envs.cleaner.cleaner import CLEANER_SPEC
from modqn.evaluation.paper_results import PAPER_PRIORITY_SETS
from modqn.evaluation.rollouts import (
    _evaluate_jit,
    episode_keys,
    evaluate,
    trace_episode,
)

CONFIG = Config.smoke()
NET = make_network(CONFIG.network, CLEANER_SPEC)
# The reproduction test's programs: the smoke preset's evaluation length, its episodes and
# the paper's priority sets, (1, 1, 1) first and (1, 0, 0) second. The batched evaluation,
# the (1, 0, 0) one, the random baseline and the (1, 1, 1) trace compile once for both files.
EPISODES, STEPS, SEED = 2, CONFIG.eval.max_steps, 7
SETS = PAPER_PRIORITY_SETS


def seeds_params(key: int, seeds: int = 2):
    return jax.jit(jax.vmap(NET.init))(jax.random.split(jax.random.key(key), seeds))


@pytest.fixture(scope="module")
def models():
    return seeds_params(0), seeds_params(1)


@pytest.fixture(scope="module")
def two_sets(models):
    a, b = models
    return evaluate([a, b], CONFIG.network, SETS, EPISODES, SEED, STEPS, [True, False])


def test_shapes_and_bounds(two_sets):
    assert two_sets.returns.shape == (2, 2, len(SETS), EPISODES, 3)
    assert two_sets.lengths.shape == (2, 2, len(SETS), EPISODES)
    assert np.all(two_sets.lengths == STEPS)  # energy lasts 1000 steps: no episode ends early
    ca = two_sets.returns[..., 0]
    assert np.all((ca <= 0) & (ca >= -STEPS))
    assert np.any(two_sets.returns != 0)


def test_layouts_are_shared_by_runs_and_priority_sets(models):
    a, b = models
    reset_keys, step_roots = episode_keys(SEED, EPISODES)
    base = jax.random.key(SEED)
    for i in range(EPISODES):
        expected = jax.random.split(jax.random.fold_in(base, i))
        assert jnp.array_equal(jax.random.key_data(reset_keys[i]), jax.random.key_data(expected[0]))
        assert jnp.array_equal(jax.random.key_data(step_roots[i]), jax.random.key_data(expected[1]))
        # Episode i alone (as a trace or video draws it) has the same keys.
        alone = episode_keys(SEED, 1, first=i)
        assert jnp.array_equal(jax.random.key_data(alone[0][0]), jax.random.key_data(expected[0]))
        assert jnp.array_equal(jax.random.key_data(alone[1][0]), jax.random.key_data(expected[1]))
    env = Cleaner()
    _, first_state = jax.jit(env.reset)(reset_keys[1], env.default_params)
    single = lambda p, prio: trace_episode(
        jax.tree.map(lambda x: x[0], p),
        CONFIG.network,
        prio,
        episode=1,
        eval_seed=SEED,
        max_steps=STEPS,
    )
    traces = [single(a, SETS[0]), single(b, SETS[0])]
    assert not np.array_equal(traces[0].actions, traces[1].actions)  # different play...
    for trace in traces:
        for name in ("solids", "chargers", "dirt", "agent_pos"):
            np.testing.assert_array_equal(
                getattr(trace.states, name)[0], np.asarray(getattr(first_state, name))
            )  # same map


def test_trace_matches_the_batched_evaluation(models, two_sets):
    a, _ = models
    trace = trace_episode(
        jax.tree.map(lambda x: x[1], a),
        CONFIG.network,
        SETS[0],
        episode=1,
        eval_seed=SEED,
        max_steps=STEPS,
    )
    assert trace.observations.shape == (STEPS, 50, 50, 1)
    np.testing.assert_allclose(trace.rewards.sum(0), two_sets.returns[0, 1, 0, 1], atol=1e-5)


def test_priority_set_order_and_run_order_do_not_matter(models, two_sets):
    a, b = models
    swapped = evaluate([b, a], CONFIG.network, SETS[::-1], EPISODES, SEED, STEPS, [False, True])
    np.testing.assert_array_equal(swapped.returns[::-1, :, ::-1], two_sets.returns)
    other_seed = evaluate([a, b], CONFIG.network, SETS, EPISODES, SEED + 1, STEPS, [True, False])
    assert not np.array_equal(other_seed.returns, two_sets.returns)


def test_zero_priority_switches_a_module_off(models, two_sets):
    a, b = models
    # A single (static) set runs only the modules with positive weight: modules 1 and 2 are
    # not even computed, so NaN parameters in them change nothing.
    static = evaluate([a], CONFIG.network, [SETS[1]], EPISODES, SEED, STEPS, [True])
    # Vmapped among other sets, the zero weight contributes exactly zero: same outcomes.
    np.testing.assert_array_equal(static.returns[0, :, 0], two_sets.returns[0, :, 1])
    nan = lambda module: jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), module)
    broken = swap_modules(a, {1: nan(a[1]), 2: nan(a[2])})
    again = evaluate([broken], CONFIG.network, [SETS[1]], EPISODES, SEED, STEPS, [True])
    np.testing.assert_array_equal(again.returns, static.returns)
    # ...and the module's own parameters do matter when its weight is positive.
    mixed = swap_modules(a, {1: b[1]})
    with_b = evaluate([mixed], CONFIG.network, SETS, EPISODES, SEED, STEPS, [True])
    assert not np.array_equal(with_b.returns[0, :, 0], two_sets.returns[0, :, 0])
    np.testing.assert_array_equal(with_b.returns[0, :, 1], two_sets.returns[0, :, 1])


def test_compiled_once_per_shape(models):
    a, b = models
    evaluate([a], CONFIG.network, SETS, EPISODES, SEED, STEPS, [True])
    size = _evaluate_jit._cache_size()
    evaluate(
        [b, a], CONFIG.network, SETS[::-1], EPISODES, SEED + 3, STEPS, [False, True], mu_scale=0.02
    )
    assert _evaluate_jit._cache_size() == size
    # Params committed to their device, as loaded runs' are, share the fresh params' program.
    evaluate(
        [jax.device_put(a, jax.devices()[0])], CONFIG.network, SETS, EPISODES, SEED, STEPS, [True]
    )
    assert _evaluate_jit._cache_size() == size


def test_bad_inputs_are_named(models):
    a, _ = models
    with pytest.raises(ConfigError, match="expected 3 weights"):
        evaluate([a], CONFIG.network, [(1.0, 1.0)], 1, SEED, 5, [True])
    with pytest.raises(ConfigError, match="non-negative"):
        evaluate([a], CONFIG.network, [(1.0, -1.0, 0.0)], 1, SEED, 5, [True])
    with pytest.raises(ConfigError, match="one flag per run"):
        evaluate([a], CONFIG.network, SETS, 1, SEED, 5, [True, False])
    with pytest.raises(ConfigError, match="index 3"):
        swap_modules(a, {3: a[0]})
    with pytest.raises(ConfigError, match="shared trunk"):
        swap_modules({"trunk": {}, "heads": ()}, {0: a[0]})
    with pytest.raises(ConfigError, match="shapes differ"):
        swap_modules(a, {0: jax.tree.map(lambda x: x[0], a[0])})


def test_random_baseline_plays_uniform_actions_on_the_shared_layouts():
    from modqn.evaluation.rollouts import random_baseline

    result = random_baseline(CONFIG.network, EPISODES, SEED, STEPS)
    assert result.returns.shape == (1, 1, 1, EPISODES, 3)
    assert np.all(result.lengths == STEPS)
    again = random_baseline(CONFIG.network, EPISODES, SEED, STEPS)
    np.testing.assert_array_equal(result.returns, again.returns)
    single = jax.tree.map(lambda x: x[0], seeds_params(0))
    traces = [
        trace_episode(single, CONFIG.network, (0.0, 0.0, 0.0), i, SEED, 300, False, 1.0)
        for i in range(EPISODES)
    ]
    # Its returns are those of mu alone (priorities 0, mu_scale 1) on each shared layout: the
    # first STEPS rewards of that episode's trace (one 300-step program serves every episode).
    for i, trace in enumerate(traces):
        np.testing.assert_allclose(
            result.returns[0, 0, 0, i], trace.rewards[:STEPS].sum(axis=0), atol=1e-5
        )
    trace = traces[0]
    counts = np.bincount(np.asarray(trace.actions), minlength=3) / len(trace.actions)
    assert np.all(np.abs(counts - 1 / 3) < 0.1), counts


def test_an_evaluation_epsilon_plays_random_actions_from_keys_of_its_own():
    env = EnvConfig(id="deep-sea-treasure-jax-v0")
    net = make_network(CONFIG.network, make_env(env).spec)
    a, b = (jax.vmap(net.init)(jax.random.split(jax.random.key(k), 1)) for k in (0, 1))
    play = lambda params, epsilon: evaluate(
        [params], CONFIG.network, [(1.0, 1.0)], 4, SEED, 30, [True], env=env, epsilon=epsilon
    )
    # At epsilon 1 the model does not matter: both play the same random episodes.
    np.testing.assert_array_equal(play(a, 1.0).returns, play(b, 1.0).returns)
    assert not np.array_equal(play(a, 1.0).returns, play(a, 0.0).returns)
    # An episode traced alone draws the same random actions as the batched evaluation.
    halfway = play(a, 0.5)
    for episode in range(4):
        trace = trace_episode(
            jax.tree.map(lambda x: x[0], a),
            CONFIG.network,
            (1.0, 1.0),
            episode=episode,
            eval_seed=SEED,
            max_steps=30,
            env=env,
            epsilon=0.5,
        )
        np.testing.assert_allclose(trace.rewards.sum(0), halfway.returns[0, 0, 0, episode])
        assert len(trace.actions) == halfway.lengths[0, 0, 0, episode]
    with pytest.raises(ConfigError, match="epsilon"):
        play(a, 1.5)
