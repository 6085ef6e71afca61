"""Trees packed for checkpoints: every leaf flattened into one array per dtype, with checksums.

Orbax's cost is per array (about 3 ms each) and a training state has some 240 of them, so
checkpoints store a tree as a few flat arrays (`pack_tree`, undone bit for bit by
`unpack_tree`). Given `large_bytes`, a leaf of at least that size is an array of its own, named
`leaf<index>` (its index in the tree's leaves): a flat view of the leaf, where a concatenation
would copy it (the replay memory's observations are most of a training state, and such a copy a
quarter of a save's peak memory: docs/performance.md, "Checkpoint memory").

Orbax checks a checkpoint's structure but not its bytes: `checksums` of the packed arrays are
saved beside them and compared on restore (`verify_checksums`), so a file whose bytes changed on
disk is reported as damaged instead of restoring wrong numbers.
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping
from typing import Any

import jax
import numpy as np

from modqn.tree import default_device


class ChecksumError(ValueError):
    """A packed array's bytes are not the ones that were saved."""


def checksums(packed: Mapping[str, np.ndarray]) -> dict[str, int]:
    """CRC-32 of each packed array's bytes, by array name."""
    return {name: zlib.crc32(np.ascontiguousarray(a).view(np.uint8)) for name, a in packed.items()}


def verify_checksums(packed: Mapping[str, Any], expected: Mapping[str, int], what: str) -> None:
    """Raise ChecksumError naming `what` and the array when `packed` is not what was saved."""
    host = {name: np.asarray(array) for name, array in packed.items()}
    actual = checksums(host)
    for name, value in expected.items():
        if actual.get(name) != value:
            raise ChecksumError(
                f"{what}: the {name} array's bytes differ from those saved (checksum "
                f"{actual.get(name)} against {value}): the file was changed or damaged on disk"
            )


def _is_key(leaf) -> bool:
    return jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key)


def _host_leaves(tree) -> list[np.ndarray]:
    """The leaves as host arrays; typed PRNG keys by their key data."""
    return [np.asarray(jax.random.key_data(x) if _is_key(x) else x) for x in jax.tree.leaves(tree)]


def _leaf_specs(like) -> list[tuple[tuple[int, ...], np.dtype]]:
    """(shape, dtype) of each leaf as `pack_tree` stores it: typed keys as their key data."""
    specs = []
    for leaf in jax.tree.leaves(like):
        stored = jax.eval_shape(jax.random.key_data, leaf) if _is_key(leaf) else leaf
        specs.append((tuple(stored.shape), np.dtype(stored.dtype)))
    return specs


LEAF = "leaf"
"""Prefix of the name of a leaf packed apart: leaf<index>."""


def _apart(shape, dtype, large_bytes: int | None) -> bool:
    """Whether `pack_tree` gives a leaf of this shape and dtype an array of its own."""
    size = int(np.prod(shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    return large_bytes is not None and size >= large_bytes


def pack_tree(tree, large_bytes: int | None = None) -> dict[str, np.ndarray]:
    """Every leaf of `tree`, flattened and concatenated in pytree order, one array per dtype
    (named by the dtype, in order of first appearance); with `large_bytes`, each leaf of at
    least that many bytes apart, as a flat view named leaf<index>. Bit for bit:
    `unpack_tree` with the same `large_bytes` undoes it."""
    groups: dict[str, list[np.ndarray]] = {}
    apart: dict[str, np.ndarray] = {}
    for index, leaf in enumerate(_host_leaves(tree)):
        if _apart(leaf.shape, leaf.dtype, large_bytes):
            apart[f"{LEAF}{index}"] = leaf.reshape(-1)
        else:
            groups.setdefault(leaf.dtype.name, []).append(leaf.reshape(-1))
    return {name: np.concatenate(parts) for name, parts in groups.items()} | apart


def _packed_sizes(specs, large_bytes: int | None = None) -> dict[str, tuple[int, np.dtype]]:
    """{name: (elements, dtype)} of the arrays `pack_tree` makes from leaves `specs`."""
    sizes: dict[str, tuple[int, np.dtype]] = {}
    apart: dict[str, tuple[int, np.dtype]] = {}
    for index, (shape, dtype) in enumerate(specs):
        elements = int(np.prod(shape, dtype=np.int64))
        if _apart(shape, dtype, large_bytes):
            apart[f"{LEAF}{index}"] = (elements, dtype)
            continue
        count, _ = sizes.get(dtype.name, (0, dtype))
        sizes[dtype.name] = (count + elements, dtype)
    return sizes | apart


def packed_like(like, large_bytes: int | None = None) -> dict[str, jax.ShapeDtypeStruct]:
    """Shape-dtype structs of the arrays `pack_tree` makes from a tree like `like`."""
    sizes = _packed_sizes(_leaf_specs(like), large_bytes)
    return {name: jax.ShapeDtypeStruct((n,), dtype) for name, (n, dtype) in sizes.items()}


def unpack_tree(packed: Mapping[str, Any], like, device=None, large_bytes: int | None = None):
    """The tree `pack_tree` packed (with the same `large_bytes`), with the structure, shapes
    and dtypes of `like` (arrays or shape-dtype structs; typed PRNG keys must be arrays, whose
    implementation is reused), on `device` (default: JAX's default device), committed to it."""
    host = {name: np.asarray(array) for name, array in packed.items()}
    specs = _leaf_specs(like)
    expected = {name: n for name, (n, _) in _packed_sizes(specs, large_bytes).items()}
    if _sizes(host) != expected:
        raise ValueError(f"packed arrays of sizes {_sizes(host)}, expected {expected}")
    starts = dict.fromkeys(host, 0)
    leaves, treedef = jax.tree.flatten(like)
    out = []
    for index, (shape, dtype) in enumerate(specs):
        if _apart(shape, dtype, large_bytes):
            out.append(host[f"{LEAF}{index}"].reshape(shape))
            continue
        n, start = int(np.prod(shape, dtype=np.int64)), starts[dtype.name]
        starts[dtype.name] = start + n
        out.append(host[dtype.name][start : start + n].reshape(shape))
    device = default_device() if device is None else device
    out = jax.device_put(out, device)
    out = [
        jax.random.wrap_key_data(x, impl=jax.random.key_impl(leaf)) if _is_key(leaf) else x
        for x, leaf in zip(out, leaves, strict=True)
    ]
    return jax.tree.unflatten(treedef, out)


def _sizes(host: Mapping[str, np.ndarray]) -> dict[str, int]:
    return {name: len(array) for name, array in host.items()}
