"""Pytree helpers: selection along the leading axis, rows replaced a few at a time, work skipped
unless needed, commitment."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np

from modqn.tree import (
    committed,
    default_device,
    device_of,
    skip_unless,
    update_rows,
    where_leading,
)


def _double_and_shift(carry, shift):
    a, b = carry
    return 2.0 * a + shift, b + 1


def test_where_leading_selects_whole_rows_of_every_leaf():
    new = (jnp.ones((3, 2)), jnp.full((3,), 5))
    old = (jnp.zeros((3, 2)), jnp.zeros((3,), jnp.int32))
    picked = where_leading(jnp.array([True, False, True]), new, old)
    np.testing.assert_array_equal(picked[0], [[1, 1], [0, 0], [1, 1]])
    np.testing.assert_array_equal(picked[1], [5, 0, 5])


def test_skip_unless_runs_the_update_only_where_needed():
    carry = (jnp.float32(3.0), jnp.int32(0))
    for jitted in (False, True):
        f = jax.jit(skip_unless, static_argnums=1) if jitted else skip_unless
        assert f(jnp.bool_(True), _double_and_shift, carry, jnp.float32(1.0)) == (7.0, 1)
        assert f(jnp.bool_(False), _double_and_shift, carry, jnp.float32(1.0)) == (3.0, 0)


def test_skip_unless_under_vmap_equals_each_element_alone():
    needed = jnp.array([True, False, True, False])
    carry = (jnp.arange(4.0), jnp.arange(4))
    shifts = jnp.array([10.0, 20.0, 30.0, 40.0])
    batched = jax.jit(
        jax.vmap(lambda n, c, s: skip_unless(n, _double_and_shift, c, s), in_axes=(0, 0, 0))
    )(needed, carry, shifts)
    for i in range(4):
        alone = skip_unless(needed[i], _double_and_shift, (carry[0][i], carry[1][i]), shifts[i])
        assert (float(batched[0][i]), int(batched[1][i])) == (float(alone[0]), int(alone[1]))
    # An unbatched operand is broadcast; a batch that needs nothing is returned unchanged.
    unbatched_shift = jax.vmap(lambda n, c: skip_unless(n, _double_and_shift, c, 1.0))(
        needed, carry
    )
    np.testing.assert_array_equal(unbatched_shift[0], [1.0, 1.0, 5.0, 3.0])
    nothing = jax.vmap(lambda c: skip_unless(jnp.bool_(False), _double_and_shift, c, 1.0))(carry)
    np.testing.assert_array_equal(nothing[0], carry[0])
    np.testing.assert_array_equal(nothing[1], carry[1])


def test_skip_unless_under_nested_vmap():
    needed = jnp.array([[True, False], [False, False]])
    values = jnp.arange(4.0).reshape(2, 2)

    def one(n, v):
        return skip_unless(n, lambda c, s: (c[0] + s,), (v,), 100.0)[0]

    out = jax.jit(jax.vmap(jax.vmap(one)))(needed, values)
    np.testing.assert_array_equal(out, [[100.0, 1.0], [2.0, 3.0]])
    # Still a real branch on "any element of the whole batch", not a select.
    assert "cond[" in str(jax.make_jaxpr(jax.vmap(jax.vmap(one)))(needed, values))


def test_committed_puts_every_leaf_on_one_device_and_keeps_values():
    tree = {"a": jnp.arange(3.0), "b": (np.ones(2, np.int32), jnp.zeros((2, 2), bool))}
    assert not tree["a"].committed  # a fresh result: jit compiles it apart from committed ones
    out = committed(tree)
    leaves = jax.tree.leaves(out)
    assert all(isinstance(x, jax.Array) and x.committed for x in leaves)
    assert {d for x in leaves for d in x.devices()} == {jax.devices()[0]}
    for x, y in zip(leaves, jax.tree.leaves(tree), strict=True):
        np.testing.assert_array_equal(x, y)
        assert x.dtype == y.dtype
    f = jax.jit(lambda t: t["a"] + 1)
    f(out), f(committed(out))
    assert f._cache_size() == 1  # committed twice: one program


def test_device_of_is_the_first_array_leafs():
    assert device_of({"a": 1.0, "b": jax.ShapeDtypeStruct((2,), jnp.float32)}) is None
    assert device_of({"a": 1.0, "b": jnp.zeros(2)}) == jax.devices()[0] == default_device()


def test_default_device_and_commitment_follow_the_chosen_device():
    # On two host devices, so that the default device and the first one differ.
    code = textwrap.dedent(
        """
        import jax, numpy as np
        from modqn.tree import committed, default_device, device_of
        first, second = jax.devices()
        assert default_device() == first
        with jax.default_device("cpu"):  # a platform name
            assert default_device() == first
        with jax.default_device(second):
            assert default_device() == second
            assert committed({"a": np.zeros(2)})["a"].devices() == {second}
        # A tree already on a device stays there, whatever the default.
        on_second = jax.device_put({"a": np.zeros(2), "b": np.ones(3)}, second)
        assert device_of(on_second) == second
        out = committed({"a": on_second["a"], "b": np.ones(3)})
        assert all(x.devices() == {second} and x.committed for x in jax.tree.leaves(out))
        print("ok")
        """
    )
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]


def test_update_rows_replaces_exactly_the_pending_rows_whatever_the_slots():
    carry = (jnp.arange(7.0), jnp.arange(14).reshape(7, 2))
    pending = jnp.array([True, False, True, True, False, False, True])

    def make_rows(index, take):  # new rows carry their index, negated; unused slots are junk
        return -(index + 1.0), jnp.where(take[:, None], -jnp.stack([index, index], 1), 99)

    for slots in (1, 2, 3, 7):
        rows, pairs = jax.jit(update_rows, static_argnums=(1, 3))(pending, make_rows, carry, slots)
        expected = np.where(pending, -(np.arange(7) + 1.0), np.arange(7.0))
        np.testing.assert_array_equal(rows, expected)
        np.testing.assert_array_equal(
            pairs, np.where(pending[:, None], -np.arange(7)[:, None], np.arange(14).reshape(7, 2))
        )
    unchanged = jax.jit(update_rows, static_argnums=(1, 3))(jnp.zeros(7, bool), make_rows, carry, 2)
    np.testing.assert_array_equal(unchanged[0], carry[0])
