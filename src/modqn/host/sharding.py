"""Training members over the local devices: one program, its member axis sharded.

A training's members (its seeds, and in `modqn reproduce` both variants: MODQN-DV and MODQN
differ only in the state's `use_decision_values` array) never read each other's arrays, so
they are one batch along the state's leading axis. `member_mesh` lays that axis over the
local devices of the default backend (one GPU, eight, or the CPU devices that
`--xla_force_host_platform_device_count` makes), and `over_devices` runs a per-batch function
on each device's share with `jax.shard_map`: each device computes its members exactly as one
device computes the same members (with `train.seed_layout` 'map', bit for bit as each member
trains alone), and no collective runs between them.

Several hosts: members do not communicate, so a multi-host machine trains one run per host
(`--seed` giving each host its own seeds); `jax.distributed` is not needed and run folders
are written by the process that trains them.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from modqn.tree import default_device

AXIS = "members"
"""The mesh axis the members are laid over."""

SCHEDULER = "xla_cpu_enable_concurrency_optimized_scheduler"


def compiler_options(mesh: Mesh) -> dict[str, bool] | None:
    """XLA options of a program sharded over several CPU devices: XLA's concurrency-optimised
    scheduler off, as in a process on one core, since each device's share runs beside the
    others' on the same cores (docs/performance.md, "Variants and seeds over devices"); it
    changes the order of the operations, not their arithmetic. None elsewhere, and where
    XLA_FLAGS sets the scheduler (the caller's choice stands)."""
    platform = mesh.devices.flat[0].platform
    if platform != "cpu" or mesh.devices.size < 2 or SCHEDULER in os.environ.get("XLA_FLAGS", ""):
        return None
    return {SCHEDULER: False}


def usable_devices(members: int, devices: Sequence[jax.Device]) -> int:
    """How many of `devices` share `members` evenly: the most that divide it (a mesh's shards
    are equal), at least 1."""
    return max(d for d in range(1, len(devices) + 1) if members % d == 0)


def member_mesh(members: int, devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A one-axis mesh over as many local devices of the default backend as share `members`
    evenly, the default device first."""
    if devices is None:
        first = default_device()
        devices = [first] + [d for d in jax.local_devices(backend=first.platform) if d != first]
    return Mesh(np.array(devices[: usable_devices(members, devices)]), (AXIS,))


def member_sharding(mesh: Mesh) -> NamedSharding:
    """Leading axis over the mesh's devices, the rest whole on each."""
    return NamedSharding(mesh, PartitionSpec(AXIS))


def shard_members(tree, mesh: Mesh):
    """`tree` (leaves with a leading member axis) placed as `member_sharding(mesh)` says."""
    return jax.device_put(tree, member_sharding(mesh))


def over_devices(fn: Callable, mesh: Mesh) -> Callable:
    """`fn(states, t0) -> (states, metrics)`, states and metrics with a leading member axis,
    run on each device's members; `t0` is the same on every device."""
    return jax.shard_map(
        fn,
        mesh=mesh,
        in_specs=(PartitionSpec(AXIS), PartitionSpec()),
        out_specs=PartitionSpec(AXIS),
        check_vma=False,
    )
