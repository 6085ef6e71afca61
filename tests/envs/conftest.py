"""The checks every JAX port's tests make alike."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest


def _vmapped_steps_equal_single_steps(env, params, key, copies):
    """One vmapped, jitted step of `copies` fresh episodes, each with its own key and action
    (cycling through the env's actions), equals each copy's own jitted reset and step, to the
    bit."""
    keys = jax.random.split(key, copies)
    _, states = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    actions = jnp.arange(copies) % env.spec(params).num_actions
    batched = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))(keys, states, actions, params)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    for i in range(copies):
        _, state = reset(keys[i], params)
        single = step(keys[i], state, actions[i], params)
        for a, b in zip(jax.tree.leaves(single), jax.tree.leaves(batched), strict=True):
            np.testing.assert_array_equal(a, b[i])


@pytest.fixture
def vmapped_steps_equal_single_steps():
    return _vmapped_steps_equal_single_steps
