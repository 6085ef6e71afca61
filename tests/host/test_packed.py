"""Packed trees: one array per dtype, bit-exact round trips, and checksums."""

import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.host.packed import ChecksumError, checksums, pack_tree, unpack_tree, verify_checksums


def _tree():
    return {
        "w": [jnp.arange(6, dtype=jnp.float32).reshape(2, 3), jnp.array([np.nan, -0.0, np.inf])],
        "count": jnp.array([3, -1], jnp.int32),
        "done": jnp.array([[True, False]]),
        "obs": jnp.arange(10, dtype=jnp.uint8),
        "key": jax.random.split(jax.random.key(7), 2),
        "scalar": jnp.float32(2.5),
    }


def _assert_bits_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            x, y = jax.random.key_data(x), jax.random.key_data(y)
        bits = [np.asarray(v).reshape(-1).view(np.uint8) for v in (x, y)]
        np.testing.assert_array_equal(*bits)  # NaNs and signed zeros too


def test_pack_is_one_array_per_dtype_and_unpack_is_bit_exact():
    tree = _tree()
    packed = pack_tree(tree)
    # In pytree order (dict keys sorted), each dtype named where it first appears.
    assert list(packed) == ["int32", "bool", "uint32", "uint8", "float32"]
    np.testing.assert_array_equal(packed["float32"][:7], [2.5, 0, 1, 2, 3, 4, 5])
    assert len(packed["float32"]) == 1 + 6 + 3 and len(packed["uint32"]) == 4  # keys: 2 words
    back = unpack_tree(packed, tree)
    _assert_bits_equal(back, tree)
    assert jax.random.key_impl(back["key"]) == jax.random.key_impl(tree["key"])
    assert all(leaf.committed for leaf in jax.tree.leaves(back))  # as restored arrays are
    like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), tree["w"])
    _assert_bits_equal(unpack_tree(pack_tree(tree["w"]), like), tree["w"])


def test_large_leaves_are_flat_views_of_their_own_and_unpack_bit_exact():
    tree = _tree()
    packed = pack_tree(tree, large_bytes=20)  # w's 2x3 float32 (24 bytes), leaf 5 of 7
    assert list(packed) == ["int32", "bool", "uint32", "uint8", "float32", "leaf5"]
    assert np.shares_memory(packed["leaf5"], np.asarray(tree["w"][0]))  # no copy
    np.testing.assert_array_equal(packed["leaf5"], np.arange(6))
    assert len(packed["float32"]) == 1 + 3
    _assert_bits_equal(unpack_tree(packed, tree, large_bytes=20), tree)
    with pytest.raises(ValueError, match="packed arrays"):  # another layout: refused
        unpack_tree(packed, tree)


def test_unpack_into_shapes_alone_honours_jax_default_device():
    # Two CPU devices need a process of their own (the number is fixed when JAX starts).
    code = """
import jax, jax.numpy as jnp
jax.config.update("jax_num_cpu_devices", 2)
from modqn.host.packed import pack_tree, unpack_tree
tree = {"w": jnp.arange(4.0), "n": jnp.int32(3)}
like = jax.eval_shape(lambda: tree)
second = jax.devices()[1]
with jax.default_device(second):
    back = unpack_tree(pack_tree(tree), like)
assert all(x.devices() == {second} and x.committed for x in jax.tree.leaves(back)), back
assert unpack_tree(pack_tree(tree), like)["w"].devices() == {jax.devices()[0]}
"""
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_unpack_refuses_arrays_of_another_tree():
    tree = _tree()
    packed = pack_tree(tree)
    packed["float32"] = packed["float32"][:-1]
    with pytest.raises(ValueError, match="packed arrays"):
        unpack_tree(packed, tree)


def test_checksums_catch_a_single_flipped_bit():
    packed = pack_tree(_tree())
    sums = checksums(packed)
    assert set(sums) == set(packed) and all(isinstance(v, int) for v in sums.values())
    verify_checksums(packed, sums, "here")  # unchanged: no error
    changed = dict(packed)
    bits = changed["float32"].copy().view(np.uint8)
    bits[5] ^= 0b100
    changed["float32"] = bits.view(np.float32)
    assert checksums(changed)["float32"] != sums["float32"]
    assert checksums(changed)["int32"] == sums["int32"]
    with pytest.raises(ChecksumError, match="ckpt/7: the float32 array's bytes differ"):
        verify_checksums(changed, sums, "ckpt/7")
