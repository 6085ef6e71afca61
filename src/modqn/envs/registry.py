"""Environment ids: JAX environments registered here run in the jitted loop, any other id is a
Gymnasium / MO-Gymnasium environment for the host loop.

`make(env_config)` builds a registered JAX environment (or one named `package.module:factory`)
with its parameters and spec. A factory takes the run's `EnvConfig` and returns
`(env, params)`.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import Any, NamedTuple

from modqn.envs.protocol import EnvSpec, EnvSpecError

Factory = Callable[[Any], tuple[Any, Any]]
_JAX_ENVS: dict[str, Factory] = {}


class BoundEnv(NamedTuple):
    """A JAX environment with the parameters a run uses, and their spec."""

    env: Any
    params: Any
    spec: EnvSpec


def register(env_id: str, factory: Factory) -> None:
    """Make `env_id` a JAX environment id (`modqn train --env env_id`). An id names one
    environment: registering another factory under a taken id is refused (compiled programs
    and run folders are keyed on the id)."""
    if _JAX_ENVS.get(env_id, factory) != factory:
        raise EnvSpecError(
            f"env.id: {env_id!r} is registered already, to another environment; give yours "
            "an id of its own (its spec's id)"
        )
    _JAX_ENVS[env_id] = factory


@dataclasses.dataclass(frozen=True)
class Fixed:
    """A factory that returns one environment object and its params, whatever the config."""

    env: Any
    params: Any

    def __call__(self, env_config: Any) -> tuple[Any, Any]:
        return self.env, self.params


@dataclasses.dataclass(frozen=True)
class ByName:
    """The factory `package.module:function`, imported on its first call: registering an id
    imports nothing, so `import modqn` (which registers the Gymnasium ids) stays light."""

    target: str

    def __call__(self, env_config: Any) -> tuple[Any, Any]:
        module_name, sep, attribute = self.target.partition(":")
        if not sep:
            raise EnvSpecError(f"factory {self.target!r}: expected 'package.module:function'")
        return getattr(importlib.import_module(module_name), attribute)(env_config)


def registered() -> tuple[str, ...]:
    return tuple(sorted(_JAX_ENVS))


def _factory(env_id: str) -> Factory | None:
    if env_id in _JAX_ENVS:
        return _JAX_ENVS[env_id]
    module_name, sep, attribute = env_id.partition(":")
    if not sep:
        return None
    try:
        return getattr(importlib.import_module(module_name), attribute)
    except (ImportError, AttributeError) as error:
        raise EnvSpecError(f"env.id: cannot load {env_id!r} ({error})") from error


def is_jax_env(env_id: str) -> bool:
    """Whether `env_id` names a JAX environment (registered, or `module:factory`)."""
    return _factory(env_id) is not None


def bind(env: Any, params: Any = None, env_id: str | None = None, check: bool = True) -> BoundEnv:
    """A JAX environment object with its parameters (default its own) and spec, checked
    against the protocol (its outputs traced by `check_outputs` unless `check` is false)."""
    for name in ("reset", "step", "spec", "default_params"):
        if not hasattr(env, name):
            raise EnvSpecError(
                f"environment {env_id or type(env).__name__}: not a modqn JAX environment "
                f"(it has no {name!r}; see modqn.envs.protocol)"
            )
    params = env.default_params if params is None else params
    spec = env.spec(params)
    if env_id is not None and spec.id != env_id:
        spec = EnvSpec(**{**spec.__dict__, "id": env_id})
    if check:
        check_outputs(env, params, spec)
    return BoundEnv(env, params, spec)


def check_outputs(env: Any, params: Any, spec: EnvSpec) -> None:
    """Trace `reset` and `step` abstractly (no computation) and refuse outputs that differ
    from the spec: observation shape and dtype, one reward per objective, scalar flags."""
    import jax
    import jax.numpy as jnp

    key = jax.random.key(0)
    obs, state = jax.eval_shape(env.reset, key, params)
    step = jax.eval_shape(env.step, key, state, jnp.int32(0), params)
    expected = (spec.observation_shape, jnp.dtype(spec.observation_dtype))
    problems = []
    for name, out in (("reset", obs), ("step", step[0])):
        if (tuple(out.shape), out.dtype) != expected:
            problems.append(
                f"{name} gives observations {out.dtype}{list(out.shape)}, the spec says "
                f"{spec.observation_dtype}{list(spec.observation_shape)}"
            )
    if tuple(step[2].shape) != (spec.num_objectives,):
        problems.append(
            f"step gives rewards of shape {tuple(step[2].shape)}, the spec has "
            f"{spec.num_objectives} objectives ({', '.join(spec.objectives)})"
        )
    for name, out in (("terminated", step[3]), ("truncated", step[4])):
        if out.shape != ():
            problems.append(f"step's {name} has shape {out.shape}, expected a scalar")
    if problems:
        raise EnvSpecError(f"environment {spec.id!r}: " + "; ".join(problems))


def make(env_config: Any) -> BoundEnv:
    """The JAX environment a run's `EnvConfig` names, or an EnvSpecError if it names none."""
    factory = _factory(env_config.id)
    if factory is None:
        raise EnvSpecError(
            f"env.id: {env_config.id!r} is not a JAX environment (registered: "
            f"{', '.join(registered())}); Gymnasium ids train through the host loop"
        )
    env, params = factory(env_config)
    objectives = tuple(getattr(env_config, "objectives", ()))
    if objectives:
        from modqn.envs.wrappers import select_objectives

        env = select_objectives(env, params, objectives)
    key = (factory, env_config)
    try:
        checked = key in _CHECKED
    except TypeError:  # an unhashable config: checked every time
        checked, key = False, None
    bound = bind(env, params, env_config.id, check=not checked)
    if key is not None:
        _CHECKED.add(key)
    return bound


_CHECKED: set = set()
"""The (factory, env config) pairs whose environment passed `check_outputs`. A factory gives
the same environment for the same config, so each pair is traced once per process: a run, its
resumption and its evaluation make the same environment many times, and each check traces the
whole reset and step."""
