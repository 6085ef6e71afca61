"""The training loop's mechanics: schedules, target updates, seeds, vmapping over seeds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.agent.loop import linear_epsilon, make_train, over_seeds, seed_keys
from modqn.config import Config, EnvConfig, NetworkConfig, TrainConfig
from modqn.envs.cleaner import make_state, render_observation
from modqn.envs.cleaner.constants import NUM_DIRT, REST_DISTANCE

CONFIG = Config(
    env=EnvConfig(max_steps=30),
    network=NetworkConfig(padding="VALID", hidden=8),
    train=TrainConfig(
        total_steps=24,
        replay_size=32,
        batch_size=4,
        learning_starts=12,
        train_period=4,
        target_update_period=16,
        epsilon_decay_steps=16,
        chunk_steps=4,
    ),
)
"""Chunks of 4 steps: the first update lands at step 12 (the third chunk), the target copy at
step 16 (the fourth). The schedule and replay tests run this one compiled program."""

SEEDS_CONFIG = CONFIG.replace(env=EnvConfig(id="grid-v0", max_steps=30))
"""CONFIG on the toy grid (3 objectives, vector observations, the MLP torso), for the tests
of seeds mapped and vmapped over: the loop's seed axis does not depend on the environment,
and the grid's programs compile in a fraction of Cleaner's. Cleaner's seeds are mapped in
tests/host/test_runner.py (a seed trains the same beside other seeds) and its networks vmapped
in tests/agent/test_networks.py (values and gradients equal each seed's)."""


@pytest.fixture(scope="module")
def trainer():
    return make_train(CONFIG)


@pytest.fixture(scope="module")
def init(trainer):
    return jax.jit(trainer.init)


@pytest.fixture(scope="module")
def chunk(trainer):
    return jax.jit(trainer.run_chunk)


@pytest.fixture(scope="module")
def seeds_trainer():
    return make_train(SEEDS_CONFIG)


@pytest.fixture(scope="module")
def seeds_init(seeds_trainer):
    return jax.jit(seeds_trainer.init)


@pytest.fixture(scope="module")
def seeds_chunk(seeds_trainer):
    return jax.jit(seeds_trainer.run_chunk)


def _same(a, b) -> bool:
    return all(jax.tree.leaves(jax.tree.map(lambda x, y: bool(jnp.array_equal(x, y)), a, b)))


def test_epsilon_schedule():
    assert float(linear_epsilon(CONFIG, jnp.int32(0))) == pytest.approx(1.0)
    assert float(linear_epsilon(CONFIG, jnp.int32(8))) == pytest.approx(0.55)
    assert float(linear_epsilon(CONFIG, jnp.int32(16))) == pytest.approx(0.1)
    assert float(linear_epsilon(CONFIG, jnp.int32(10_000))) == pytest.approx(0.1)


def test_target_network_changes_only_at_its_period(init, chunk):
    state = init(jax.random.PRNGKey(0))
    initial = state.learner.params
    assert _same(state.learner.target_params, initial)
    for t0 in (0, 4):
        state, _ = chunk(state, jnp.int32(t0))
    state, _ = chunk(state, jnp.int32(8))  # steps 8..11: the first update lands at step 12
    assert not _same(state.learner.params, initial)
    assert _same(state.learner.target_params, initial)
    state, _ = chunk(state, jnp.int32(12))  # the target is copied at step 16
    assert _same(state.learner.target_params, state.learner.params)
    copied = state.learner.params
    state, _ = chunk(state, jnp.int32(16))
    assert _same(state.learner.target_params, copied)
    assert not _same(state.learner.params, copied)


def test_no_update_before_learning_starts(init, chunk):
    state = init(jax.random.PRNGKey(0))
    after = state
    for t0 in (0, 4):  # steps 0..7, learning starts at 12
        after, _ = chunk(after, jnp.int32(t0))
    assert _same(after.learner.params, state.learner.params)
    assert _same(after.learner.opt_state, state.learner.opt_state)
    assert int(after.replay.size) == 8


def test_modqn_learns_no_decision_values(init, chunk):
    start = init(jax.random.PRNGKey(0))
    state = start.replace(use_decision_values=jnp.asarray(False))  # MODQN: the same program
    for t0 in range(0, 20, 4):  # updates at steps 12 and 16
        state, _ = chunk(state, jnp.int32(t0))
    for before, after in zip(start.learner.params, state.learner.params, strict=True):
        assert _same(after["scaling"], before["scaling"])
        assert _same(
            after["network"]["head"]["decision_value"], before["network"]["head"]["decision_value"]
        )
        assert not _same(after["network"]["torso"], before["network"]["torso"])


@pytest.fixture(scope="module")
def vmapped_train(seeds_trainer):
    return jax.jit(jax.vmap(seeds_trainer.train))


def test_same_seed_same_params_different_seeds_differ(seeds_trainer, vmapped_train):
    keys = seed_keys(0, 2)
    final, metrics = vmapped_train(keys)
    again, _ = vmapped_train(keys)
    assert _same(final.learner.params, again.learner.params)
    a, b = (jax.tree.map(lambda x, i=i: x[i], final.learner.params) for i in range(2))
    assert not _same(a, b)
    shape = (2, seeds_trainer.num_chunks, seeds_trainer.iterations_per_chunk, 1)
    assert metrics.done.shape == shape


def test_a_seed_has_one_key_whatever_the_run():
    assert np.array_equal(seed_keys(3, 2), seed_keys(0, 5)[3:])
    assert not np.array_equal(seed_keys(0, 1), seed_keys(1, 1))
    # Seed 0 of any run keeps the key that runs from seed 0 have always had.
    assert np.array_equal(seed_keys(0, 1)[0], jax.random.fold_in(jax.random.PRNGKey(0), 0))


def test_vmapped_seeds_equal_separate_runs(seeds_trainer, seeds_init, seeds_chunk, vmapped_train):
    keys = seed_keys(3, 2)
    both, _ = vmapped_train(keys)
    for i in range(2):
        alone = seeds_init(keys[i])
        for c in range(seeds_trainer.num_chunks):
            alone, _ = seeds_chunk(alone, jnp.int32(c * CONFIG.train.chunk_steps))
        for x, y in zip(
            jax.tree.leaves(alone.learner.params),
            jax.tree.leaves(jax.tree.map(lambda v, i=i: v[i], both.learner.params)),
            strict=True,
        ):
            np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)  # batched kernels


def test_mapped_seeds_equal_separate_runs_bit_for_bit(seeds_trainer, seeds_init, seeds_chunk):
    keys = seed_keys(3, 2)
    mapped = jax.jit(over_seeds(seeds_trainer.run_chunk, "map"))
    both = jax.jit(jax.vmap(seeds_trainer.init))(keys)
    alone = [seeds_init(k) for k in keys]
    for c in range(seeds_trainer.num_chunks):
        t0 = jnp.int32(c * CONFIG.train.chunk_steps)
        both, metrics = mapped(both, t0)
        alone = [seeds_chunk(a, t0)[0] for a in alone]
    assert metrics.done.shape == (2, seeds_trainer.iterations_per_chunk, 1)
    for i, a in enumerate(alone):
        assert _same(a, jax.tree.map(lambda v, i=i: v[i], both))


@pytest.mark.parametrize("backend", ["cpu", "gpu"])
def test_auto_seed_layout_maps_on_cpu_and_vmaps_elsewhere(seeds_trainer, backend):
    trainer = seeds_trainer
    assert trainer.iterations_per_chunk != 3  # else the two loops below could not be told apart
    states = jax.eval_shape(jax.vmap(trainer.init), seed_keys(0, 3))
    run = over_seeds(trainer.run_chunk, "auto", backend=backend)
    eqns = jax.make_jaxpr(run)(states, jnp.int32(0)).eqns
    loops = [e.params["length"] for e in eqns if e.primitive.name == "scan"]
    # map: one loop over the 3 seeds; vmap: the chunk's own loop over its steps, batched.
    assert loops == ([3] if backend == "cpu" else [trainer.iterations_per_chunk])


def test_replay_keeps_every_objective_reward(init, chunk):
    # Facing the right wall (every action keeps the contact) on a charger, energy 0.5: the
    # first transition's rewards are (ca, fc, rg) = (-1, 0, (1 - 0.5) * 0.1).
    far_dirt = np.full((NUM_DIRT, 2), -6.5)
    env_state = make_state([], [[6, 0, 1, 1]], far_dirt, [7.5 - REST_DISTANCE, 0.0], 0.0, 0.5)
    state = init(jax.random.PRNGKey(1))
    state = state.replace(
        env_state=jax.tree.map(lambda x: x[None], env_state),
        obs=jax.jit(render_observation)(env_state)[None],
    )
    state, first = chunk(state, jnp.int32(0))
    state, second = chunk(state, jnp.int32(4))
    metrics = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), first, second)
    assert state.replay.data.reward.shape == (32, 3)
    assert int(state.replay.size) == 8
    assert metrics.episode_return.shape == (8, 1, 3)
    stored = np.asarray(state.replay.data.reward[:8])
    np.testing.assert_allclose(stored[0], [-1.0, 0.0, 0.05], atol=1e-6)
    # Stored plain (uncoupled) and in order: they add up to the episode's running returns.
    assert not np.any(metrics.done)
    np.testing.assert_allclose(np.cumsum(stored, axis=0), metrics.episode_return[:, 0], atol=1e-5)


def test_losses_are_the_next_updates_on_their_own_minibatch_and_change_nothing(
    seeds_trainer, seeds_init, seeds_chunk
):
    from modqn.agent import replay as replay_lib
    from modqn.agent.learner import LOSS_NAMES, make_update
    from modqn.agent.loop import LOSSES_KEY
    from modqn.agent.networks import make_network
    from modqn.envs import make as make_env

    state = seeds_init(jax.random.PRNGKey(1))
    for c in range(4):  # past learning_starts: the networks have learned
        state, _ = seeds_chunk(state, jnp.int32(c * SEEDS_CONFIG.train.chunk_steps))
    before = jax.tree.map(jnp.copy, state)
    losses = jax.jit(seeds_trainer.losses)(state)
    assert _same(state, before)
    network = make_network(SEEDS_CONFIG.network, make_env(SEEDS_CONFIG.env).spec)
    batch = replay_lib.sample(
        state.replay, jax.random.fold_in(state.key, LOSSES_KEY), SEEDS_CONFIG.train.batch_size
    )
    _, metrics = jax.jit(make_update(SEEDS_CONFIG, network))(state.learner, batch, True)
    assert losses.shape == (3, 3)
    np.testing.assert_allclose(
        losses, np.stack([metrics[name] for name in LOSS_NAMES]), rtol=1e-6, atol=1e-7
    )
    assert np.all(np.asarray(losses[0]) > 0)  # L^Q of networks still learning
