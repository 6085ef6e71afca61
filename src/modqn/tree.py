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


def update_rows(pending: jax.Array, make_rows, carry, slots: int):
    """`carry` with its rows where `pending` [B] replaced by fresh ones, `slots` rows at a time.

    `make_rows(index [slots], take [slots] bool)` gives the new rows at `index` (a pytree of
    `carry`'s structure, leaves [slots, ...]); `take` False marks a slot with no pending row,
    whose result is discarded. The passes run inside a `lax.while_loop` only while some row is
    pending, so the work grows with the number of pending rows, not with B.
    """

    def replace_some(loop):
        carry, pending = loop
        index = jnp.argsort(~pending, stable=True)[:slots]  # pending rows first
        take = pending[index]
        current = jax.tree.map(lambda x: x[index], carry)
        chosen = where_leading(take, make_rows(index, take), current)
        carry = jax.tree.map(lambda x, c: x.at[index].set(c), carry, chosen)
        return carry, pending.at[index].set(False)

    carry, _ = jax.lax.while_loop(lambda loop: jnp.any(loop[1]), replace_some, (carry, pending))
    return carry


def default_device() -> jax.Device:
    """The device JAX puts new arrays on: `jax.default_device`'s where one is set (a device or
    a platform name), else the first device."""
    device = jax.config.jax_default_device
    if device is None:
        return jax.devices()[0]
    return jax.devices(device)[0] if isinstance(device, str) else device


def device_of(tree) -> jax.Device | None:
    """The device of the first array leaf of `tree`, or None (no arrays: shape-dtype structs)."""
    for leaf in jax.tree.leaves(tree):
        if isinstance(leaf, jax.Array):
            return next(iter(leaf.devices()))
    return None


def committed(tree):
    """`tree` with every leaf committed to one device: the device of its first array leaf, or
    the default one (`default_device`).

    jit compiles committed and uncommitted inputs separately (their shardings differ), so
    fresh arrays and arrays restored from a checkpoint (committed) share a compiled program
    only once both are committed.
    """
    device = device_of(tree)
    return jax.device_put(tree, default_device() if device is None else device)


def skip_unless(needed: jax.Array, update, carry, *consts):
    """`update(carry, *consts)` where `needed`, else `carry` unchanged (same structure).

    Unbatched this is a real branch, so the work is skipped where it is not needed. Under
    vmap a plain `lax.cond` would run `update` for every element and select; the batching
    rule here runs it (for the whole batch, then selects) only when some element needs it,
    so rare work (an environment's reset, a collision projection) stays rare in batches.
    `update` must take all its inputs as arguments (no closures over traced values).
    """

    @jax.custom_batching.custom_vmap
    def gated(needed, carry, *consts):
        return jax.lax.cond(needed, update, lambda carry, *_: carry, carry, *consts)

    @gated.def_vmap
    def gated_batched(axis_size, in_batched, needed, carry, *consts):
        needed_batched, carry_batched, *consts_batched = in_batched

        def batch(tree, batched):
            return jax.tree.map(
                lambda x, b: x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x)),
                tree,
                batched,
            )

        needed = batch(needed, needed_batched)
        carry = batch(carry, carry_batched)
        consts = [batch(c, b) for c, b in zip(consts, consts_batched, strict=True)]

        def update_where_needed(carry, needed, *consts):
            return where_leading(needed, jax.vmap(update)(carry, *consts), carry)

        # Gated by `skip_unless` itself, not `lax.cond`: under an outer vmap (seeds around
        # environments, say) a cond on a batched predicate would become a select again.
        out = skip_unless(jnp.any(needed), update_where_needed, carry, needed, *consts)
        return out, jax.tree.map(lambda _: True, out)

    return gated(needed, carry, *consts)
