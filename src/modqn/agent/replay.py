"""Jittable circular replay memory shared by all objectives (section "MODQN-DV implementation").

Each slot holds obs_tm1 and obs_t explicitly, in the environment's observation dtype. That
doubles observation memory (for Cleaner, 10,000 slots x 2 x 2,500 bytes = 50 MB per seed)
but is correct without bookkeeping at episode ends and with several environments writing
interleaved; storing next observations by index would need per-env rings and care at
resets, which is not worth 25 MB per seed.
Rewards are stored plain, one per objective: the coupled reward of the Q losses and the
decision reward |r_i| are derived in `modqn.agent.losses`, so both views stay available.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One transition (or, with a leading axis, several from parallel environments)."""

    obs_tm1: jax.Array  # [..., *observation_shape] in the env's observation dtype
    action: jax.Array  # int32 [...] the executed combined action
    reward: jax.Array  # float32 [..., O] plain per-objective rewards
    terminated: jax.Array  # bool [...] true termination (not truncation): no bootstrap
    obs_t: jax.Array  # [..., *observation_shape]


@struct.dataclass
class ReplayBuffer:
    """Fixed-capacity ring of transitions; `position` is the next slot to write."""

    data: Transition  # every leaf has leading axis N (capacity)
    position: jax.Array  # int32 ()
    size: jax.Array  # int32 () filled slots, at most N

    @property
    def capacity(self) -> int:
        return self.data.action.shape[0]


def init(
    capacity: int, obs_shape: tuple[int, ...], num_objectives: int, obs_dtype="uint8"
) -> ReplayBuffer:
    """An empty memory of `capacity` transitions of observations `obs_shape` in `obs_dtype`."""
    data = Transition(
        obs_tm1=jnp.zeros((capacity, *obs_shape), obs_dtype),
        action=jnp.zeros((capacity,), jnp.int32),
        reward=jnp.zeros((capacity, num_objectives), jnp.float32),
        terminated=jnp.zeros((capacity,), jnp.bool_),
        obs_t=jnp.zeros((capacity, *obs_shape), obs_dtype),
    )
    return ReplayBuffer(data=data, position=jnp.int32(0), size=jnp.int32(0))


def add(buffer: ReplayBuffer, transition: Transition) -> ReplayBuffer:
    """Write one transition, or a batch [E, ...] of them (one per environment), overwriting
    the oldest slots once full. A batch must not be larger than the capacity."""
    batched = transition.obs_tm1.ndim == buffer.data.obs_tm1.ndim
    if not batched:
        transition = jax.tree.map(lambda x: x[None], transition)
    count = transition.action.shape[0]
    if transition.reward.shape[1:] != buffer.data.reward.shape[1:]:
        raise ValueError(
            f"rewards of shape {transition.reward.shape[1:]} for a memory of "
            f"{buffer.data.reward.shape[1]} objectives"
        )
    if count > buffer.capacity:
        raise ValueError(f"batch of {count} transitions exceeds capacity {buffer.capacity}")
    index = (buffer.position + jnp.arange(count)) % buffer.capacity
    data = jax.tree.map(
        lambda store, new: store.at[index].set(new.astype(store.dtype)), buffer.data, transition
    )
    return ReplayBuffer(
        data=data,
        position=(buffer.position + count) % buffer.capacity,
        size=jnp.minimum(buffer.size + count, buffer.capacity),
    )


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """A minibatch drawn uniformly, with replacement, from the filled slots."""
    index = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree.map(lambda store: store[index], buffer.data)
