"""The environment protocol every part of the learner reads: gymnax-style functions and a spec.

An environment is any object with

- ``spec(params) -> EnvSpec``: observation shape and dtype, action count, objective names,
  reward bounds and episode limit; every shape, count and name in modqn comes from it;
- ``default_params``: its parameter pytree (static sizes live in the env object, not here);
- ``reset(key, params) -> (obs, state)``;
- ``step(key, state, action, params) -> (obs, state, reward[O], terminated, truncated, info)``,
  without reset (the loops reset ended episodes themselves).

Environments written in JAX (Cleaner, the toy environments) run inside the jitted training
loop; any Gymnasium / MO-Gymnasium environment runs through the host loop
(`modqn.host.gym_loop`), with its spec read from its spaces (`spec_from_gym`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import jax
import numpy as np

OBSERVATION_DTYPES = ("uint8", "float32")


class EnvSpecError(ValueError):
    """An environment modqn cannot learn on, or a mismatch between two specs; names both."""


@dataclass(frozen=True)
class EnvSpec:
    """What the learner needs to know of an environment, and all it may assume."""

    id: str
    """The environment's id (`modqn train --env ID`); a run folder records it."""
    observation_shape: tuple[int, ...]
    """One observation's shape: (H, W, C) for images, (F,) for vectors."""
    observation_dtype: str
    """'uint8' (images in 0..255, scaled to [0, 1] by the networks) or 'float32'."""
    num_actions: int
    """Discrete actions 0 .. num_actions - 1."""
    objectives: tuple[str, ...]
    """Short objective names, one per reward entry (priorities and flags use them)."""
    objective_names: tuple[str, ...]
    """Long objective names, for tables and plots."""
    reward_low: tuple[float, ...]
    """Lowest reward of one step, per objective (-inf where unbounded)."""
    reward_high: tuple[float, ...]
    """Highest reward of one step, per objective (inf where unbounded)."""
    max_episode_steps: int
    """Steps after which an episode is truncated."""
    observation_wrapper: str | None = None
    """The Gymnasium wrapper that made the observations a vector, where the environment's own
    are not a Box (`gymnasium.wrappers.FlattenObservation`, `modqn.envs.gym_make`), or None."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "observation_shape", tuple(int(n) for n in self.observation_shape))
        for name in ("objectives", "objective_names"):
            object.__setattr__(self, name, tuple(str(n) for n in getattr(self, name)))
        for name in ("reward_low", "reward_high"):
            object.__setattr__(self, name, tuple(float(x) for x in getattr(self, name)))
        count = len(self.objectives)
        problems = []
        if count < 1:
            problems.append("no objectives")
        if len(set(self.objectives)) != count:
            problems.append(f"repeated objective names {self.objectives}")
        for name in ("objective_names", "reward_low", "reward_high"):
            if len(getattr(self, name)) != count:
                problems.append(f"{name} has {len(getattr(self, name))} entries for {count}")
        if self.observation_dtype not in OBSERVATION_DTYPES:
            problems.append(
                f"observation dtype {self.observation_dtype!r} is not one of {OBSERVATION_DTYPES}"
            )
        if len(self.observation_shape) not in (1, 3) or min(self.observation_shape) < 1:
            problems.append(
                f"observation shape {self.observation_shape} is neither (F,) nor (H, W, C)"
            )
        if self.observation_dtype == "uint8" and len(self.observation_shape) != 3:
            problems.append("uint8 observations must be images (H, W, C)")
        if self.num_actions < 2:
            problems.append(f"{self.num_actions} actions (need at least 2)")
        if self.max_episode_steps < 1:
            problems.append(f"episode limit {self.max_episode_steps}")
        if problems:
            raise EnvSpecError(f"environment {self.id!r}: " + "; ".join(problems))

    @property
    def num_objectives(self) -> int:
        return len(self.objectives)

    @property
    def is_image(self) -> bool:
        """Whether observations are images (H, W, C): the convolutional torso reads them."""
        return len(self.observation_shape) == 3

    def learner_view(self) -> tuple:
        """What a trained module's weights depend on: two runs whose views differ cannot share
        modules (swaps, `train.init_modules`)."""
        return (self.observation_shape, self.observation_dtype, self.num_actions)

    def to_dict(self) -> dict:
        """The spec as JSON (run.json's "env"); `observation_wrapper` only where there is one."""
        return {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in dataclasses.asdict(self).items()
            if not (k == "observation_wrapper" and v is None)
        }

    @staticmethod
    def from_dict(data: dict) -> EnvSpec:
        fields = {f.name for f in dataclasses.fields(EnvSpec)}
        missing = sorted(fields - set(data) - {"observation_wrapper"})  # older runs: none
        if missing:
            raise EnvSpecError(f"environment spec: missing fields {missing}")
        return EnvSpec(**{k: data[k] for k in fields if k in data})

    def objective_index(self, name: str, field_name: str) -> int:
        """The index of objective `name`, or an error naming the field and this env's objectives."""
        if name not in self.objectives:
            raise EnvSpecError(
                f"{field_name}: unknown objective {name!r}; {self.id} has "
                f"{', '.join(self.objectives)}"
            )
        return self.objectives.index(name)


def check_same_learner_view(a: EnvSpec, b: EnvSpec, what: str) -> None:
    """Refuse combining modules of two environments whose networks differ in shape or meaning."""
    if a.learner_view() != b.learner_view() or a.objectives != b.objectives:
        raise EnvSpecError(
            f"{what}: environment {b.id} (observations {b.observation_shape} {b.observation_dtype}"
            f", {b.num_actions} actions, objectives {', '.join(b.objectives)}) does not match "
            f"{a.id} (observations {a.observation_shape} {a.observation_dtype}, "
            f"{a.num_actions} actions, objectives {', '.join(a.objectives)})"
        )


@runtime_checkable
class Environment(Protocol):
    """A functional multi-objective environment written in JAX (module docstring)."""

    @property
    def default_params(self) -> Any: ...

    def spec(self, params: Any) -> EnvSpec: ...

    def reset(self, key: jax.Array, params: Any) -> tuple[jax.Array, Any]: ...

    def step(
        self, key: jax.Array, state: Any, action: jax.Array, params: Any
    ) -> tuple[jax.Array, Any, jax.Array, jax.Array, jax.Array, dict]: ...


# Objective names of MO-Gymnasium environments, which name none themselves (their docs do).
KNOWN_OBJECTIVES = {
    "deep-sea-treasure": ("treasure", "time"),
    "minecart": ("ore1", "ore2", "fuel"),
    "four-room": ("blue", "green", "red"),
    "resource-gathering": ("death", "gold", "gem"),
    "mo-mountaincar": ("time", "reverse", "forward"),
}


def default_objective_names(env_id: str, count: int) -> tuple[str, ...]:
    """The names in KNOWN_OBJECTIVES for this family of ids, else r0, r1, ..."""
    family = env_id.split("/")[-1].rsplit("-v", 1)[0]
    known = KNOWN_OBJECTIVES.get(family, ())
    return known if len(known) == count else tuple(f"r{i}" for i in range(count))


def spec_from_gym(env: Any, env_id: str, max_episode_steps: int | None = None) -> EnvSpec:
    """The spec of a Gymnasium / MO-Gymnasium environment (or the single env of a vector env),
    read from its spaces; an env with a non-discrete action space or no reward vector is
    refused by name."""
    from gymnasium import spaces

    single_obs = getattr(env, "single_observation_space", env.observation_space)
    single_action = getattr(env, "single_action_space", env.action_space)
    reward_space = getattr(env, "single_reward_space", None) or getattr(
        env.unwrapped, "reward_space", None
    )
    if not isinstance(single_action, spaces.Discrete):
        raise EnvSpecError(
            f"environment {env_id!r}: modqn needs a discrete action space, it has {single_action}"
        )
    if not isinstance(reward_space, spaces.Box) or len(reward_space.shape) != 1:
        raise EnvSpecError(
            f"environment {env_id!r}: modqn needs a vector reward (an MO-Gymnasium "
            f"`reward_space` Box of shape (O,)), it has {reward_space!r}"
        )
    if not isinstance(single_obs, spaces.Box):
        raise EnvSpecError(
            f"environment {env_id!r}: modqn needs a Box observation space (Dict, Tuple, "
            f"Discrete, MultiDiscrete and MultiBinary ones are flattened), it has {single_obs}"
        )
    image = len(single_obs.shape) == 3 and single_obs.dtype == np.uint8
    count = int(reward_space.shape[0])
    names = tuple(
        getattr(env.unwrapped, "reward_names", ()) or default_objective_names(env_id, count)
    )
    if max_episode_steps is None:
        max_episode_steps = getattr(getattr(env, "spec", None), "max_episode_steps", None)
    return EnvSpec(
        id=env_id,
        observation_shape=tuple(single_obs.shape) if image else (math.prod(single_obs.shape),),
        observation_dtype="uint8" if image else "float32",
        num_actions=int(single_action.n),
        objectives=names,
        objective_names=names,
        reward_low=tuple(np.broadcast_to(reward_space.low, (count,)).tolist()),
        reward_high=tuple(np.broadcast_to(reward_space.high, (count,)).tolist()),
        max_episode_steps=int(max_episode_steps or 10_000),
    )
