"""Protocol wrappers: an environment seen through a change that leaves its dynamics alone."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from modqn.envs.protocol import EnvSpec, EnvSpecError


@struct.dataclass
class SelectObjectives:
    """`env` with the reward vector cut to some of its objectives, in the order given: with one
    objective, the single-objective problem of that reward (the anchor a module alone is
    measured against). Observations, actions, episodes and randomness are `env`'s own."""

    env: Any = struct.field(pytree_node=False)
    indices: tuple[int, ...] = struct.field(pytree_node=False)

    @property
    def default_params(self) -> Any:
        return self.env.default_params

    def spec(self, params: Any) -> EnvSpec:
        spec = self.env.spec(params)

        def cut(values: tuple) -> tuple:
            return tuple(values[i] for i in self.indices)

        return dataclasses.replace(
            spec,
            objectives=cut(spec.objectives),
            objective_names=cut(spec.objective_names),
            reward_low=cut(spec.reward_low),
            reward_high=cut(spec.reward_high),
        )

    def reset(self, key: jax.Array, params: Any) -> tuple[jax.Array, Any]:
        return self.env.reset(key, params)

    def step(self, key: jax.Array, state: Any, action: jax.Array, params: Any):
        obs, state, reward, terminated, truncated, info = self.env.step(key, state, action, params)
        return obs, state, reward[jnp.asarray(self.indices)], terminated, truncated, info


def select_objectives(env: Any, params: Any, objectives: tuple[str, ...]) -> SelectObjectives:
    """`env` learning only `objectives` (short names of its spec); an unknown or repeated name
    is an EnvSpecError that lists the environment's objectives."""
    spec = env.spec(params)
    unknown = [name for name in objectives if name not in spec.objectives]
    if unknown or len(set(objectives)) != len(objectives) or not objectives:
        raise EnvSpecError(
            f"env.objectives: {' '.join(objectives) or '(none)'} is not a set of distinct "
            f"objectives of {spec.id} ({', '.join(spec.objectives)})"
        )
    return SelectObjectives(env, tuple(spec.objectives.index(name) for name in objectives))
