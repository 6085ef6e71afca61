"""A PRNG key and an `EnvState` as one flat uint32 vector, bit for bit (one array per call)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from modqn.envs.cleaner.layout import reset_state
from modqn.envs.cleaner.types import EnvParams, EnvState

# Shapes and dtypes of the state's leaves, from a layout traced once (nothing is computed).
_TEMPLATE = jax.eval_shape(lambda: reset_state(jax.random.PRNGKey(0), EnvParams()))
_LEAVES, _TREEDEF = jax.tree.flatten(_TEMPLATE)
_KEY_SIZE = 2  # a raw jax.random.PRNGKey: uint32 [2]
_SIZES = [int(np.prod(leaf.shape)) for leaf in _LEAVES]
PACKED_SIZE = _KEY_SIZE + sum(_SIZES)
"""Length of the packed vector: the key's 2 words, then every state leaf flattened."""


def _to_bits(x: jax.Array, dtype: np.dtype) -> jax.Array:
    x = jnp.asarray(x).astype(dtype)
    if dtype == np.bool_:
        return x.astype(jnp.uint32)
    return lax.bitcast_convert_type(x, jnp.uint32)  # float32 and int32 exactly, NaNs included


def _from_bits(bits: jax.Array, dtype: np.dtype) -> jax.Array:
    if dtype == np.bool_:
        return bits != 0
    return lax.bitcast_convert_type(bits, dtype)


def pack(key: jax.Array, state: EnvState) -> jax.Array:
    """uint32 [PACKED_SIZE]: the key's words, then the state's leaves in pytree order, each
    cast to its usual dtype (float32, int32 or bool) and stored by its bits."""
    leaves = _TREEDEF.flatten_up_to(state)
    parts = [_to_bits(key, np.dtype(np.uint32)).reshape(_KEY_SIZE)]
    parts += [
        _to_bits(x, t.dtype).reshape(n) for x, t, n in zip(leaves, _LEAVES, _SIZES, strict=True)
    ]
    return jnp.concatenate(parts)


def unpack(packed: jax.Array) -> tuple[jax.Array, EnvState]:
    """The (key, state) that `pack` stored in `packed`, bit for bit."""
    key = packed[:_KEY_SIZE]
    leaves, start = [], _KEY_SIZE
    for t, n in zip(_LEAVES, _SIZES, strict=True):
        leaves.append(_from_bits(packed[start : start + n], t.dtype).reshape(t.shape))
        start += n
    return key, jax.tree.unflatten(_TREEDEF, leaves)
