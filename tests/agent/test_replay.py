"""Tests for the circular replay memory."""

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent import replay


def _transition(value, batch=None):
    lead = () if batch is None else (batch,)
    values = jnp.asarray(value) if batch is None else jnp.arange(value, value + batch)
    return replay.Transition(
        obs_tm1=jnp.broadcast_to(
            values.astype(jnp.uint8).reshape(*lead, 1, 1, 1), (*lead, 2, 2, 1)
        ),
        action=(values % 3).astype(jnp.int32),
        reward=jnp.broadcast_to(values.astype(jnp.float32)[..., None], (*lead, 3)),
        terminated=values % 2 == 0,
        obs_t=jnp.broadcast_to(
            (values + 1).astype(jnp.uint8).reshape(*lead, 1, 1, 1), (*lead, 2, 2, 1)
        ),
    )


def test_init_shapes():
    buffer = replay.init(10, (50, 50, 1), 3)
    assert buffer.data.obs_tm1.shape == (10, 50, 50, 1) and buffer.data.obs_tm1.dtype == jnp.uint8
    assert buffer.data.obs_t.shape == (10, 50, 50, 1)
    assert buffer.data.reward.shape == (10, 3)
    assert buffer.data.action.shape == (10,) and buffer.data.terminated.shape == (10,)
    assert int(buffer.size) == 0 and buffer.capacity == 10


def test_circular_overwrite():
    buffer = replay.init(4, (2, 2, 1), 3)
    add = jax.jit(replay.add)
    for value in range(6):
        buffer = add(buffer, _transition(value))
    assert int(buffer.size) == 4 and int(buffer.position) == 2
    np.testing.assert_array_equal(buffer.data.reward[:, 0], [4, 5, 2, 3])
    np.testing.assert_array_equal(buffer.data.obs_t[:, 0, 0, 0], [5, 6, 3, 4])


def test_add_batch_wraps():
    buffer = replay.init(5, (2, 2, 1), 3)
    buffer = replay.add(buffer, _transition(0, batch=3))
    buffer = replay.add(buffer, _transition(10, batch=3))
    assert int(buffer.size) == 5 and int(buffer.position) == 1
    np.testing.assert_array_equal(buffer.data.reward[:, 0], [12, 1, 2, 10, 11])


def test_sample_only_filled_slots():
    buffer = replay.init(100, (2, 2, 1), 3)
    for value in (7, 8, 9):
        buffer = replay.add(buffer, _transition(value))
    batch = jax.jit(replay.sample, static_argnums=2)(buffer, jax.random.key(0), 300)
    assert batch.obs_tm1.shape == (300, 2, 2, 1) and batch.reward.shape == (300, 3)
    assert set(np.asarray(batch.reward[:, 0]).tolist()) == {7.0, 8.0, 9.0}
    # Each slot keeps its fields together.
    np.testing.assert_array_equal(batch.obs_t[:, 0, 0, 0], batch.obs_tm1[:, 0, 0, 0] + 1)
    np.testing.assert_array_equal(batch.action, batch.reward[:, 0].astype(int) % 3)
