"""Pytree helpers shared by the training loop, evaluation and the host side."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def where_leading(mask: jax.Array, new, old):
    """Select along the leading axis of every leaf: `new[b]` where `mask[b]`, else `old[b]`.

    mask [B] bool; `new` and `old` are pytrees of the same structure whose leaves start with B.
    """

    def pick(a: jax.Array, b: jax.Array) -> jax.Array:
        return jnp.where(jnp.reshape(mask, mask.shape + (1,) * (a.ndim - mask.ndim)), a, b)

    return jax.tree.map(pick, new, old)
