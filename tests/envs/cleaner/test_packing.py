"""Tests of the packed key-and-state vector: a bit-exact round trip."""

import jax
import jax.numpy as jnp
import numpy as np

from modqn.envs.cleaner import Cleaner
from modqn.envs.cleaner.packing import PACKED_SIZE, pack, unpack


def test_round_trip_is_bit_exact_jitted_or_not():
    key = jax.random.PRNGKey(3)
    _, state = Cleaner().reset(key, Cleaner().default_params)
    # Bits a float conversion could lose: NaN payloads, -0.0, a time beyond float32's 2^24.
    odd = (
        jnp.array([np.nan, -0.0], jnp.float32)
        .at[0]
        .set(jax.lax.bitcast_convert_type(jnp.uint32(0x7FC00123), jnp.float32))
    )
    state = state.replace(agent_pos=odd, time=jnp.int32(2**24 + 1))
    for packed in (pack(key, state), jax.jit(pack)(key, state)):
        assert packed.shape == (PACKED_SIZE,) and packed.dtype == jnp.uint32
        for got_key, got in (unpack(packed), jax.jit(unpack)(packed)):
            np.testing.assert_array_equal(got_key, key)
            for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(state), strict=True):
                assert a.dtype == b.dtype and a.shape == b.shape
                np.testing.assert_array_equal(
                    np.asarray(a).reshape(-1).view(np.uint8),
                    np.asarray(b).reshape(-1).view(np.uint8),
                )
