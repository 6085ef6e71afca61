"""The environment layer: the protocol every learner part reads, and the registered JAX envs.

Cleaner lives in `modqn.envs.cleaner` (its own package, split by concern); the toy environments in
`modqn.envs.toy`. `make(env_config)` builds a registered one.
"""

from modqn.envs.protocol import (
    Environment,
    EnvSpec,
    EnvSpecError,
    check_same_learner_view,
    spec_from_gym,
)
from modqn.envs.registry import BoundEnv, bind, is_jax_env, make, register, registered


def _make_cleaner(env_config):
    from modqn.envs.cleaner import Cleaner, EnvParams

    params = EnvParams()
    if env_config is not None:
        params = EnvParams(
            max_steps=env_config.max_steps or params.max_steps,
            min_chargers=env_config.min_chargers,
            max_chargers=env_config.max_chargers,
        )
    return Cleaner(), params


def _register_builtin() -> None:
    from modqn.envs import toy

    register("cleaner-v0", _make_cleaner)
    register("corridor-v0", toy.make_corridor)
    register("grid-v0", toy.make_grid)
    from modqn.envs import minecart

    register("minecart-jax-v0", minecart.make_minecart)
    register("minecart-deterministic-jax-v0", minecart.make_minecart_deterministic)


_register_builtin()

__all__ = [
    "BoundEnv",
    "EnvSpec",
    "EnvSpecError",
    "Environment",
    "bind",
    "check_same_learner_view",
    "is_jax_env",
    "make",
    "register",
    "registered",
    "spec_from_gym",
]
