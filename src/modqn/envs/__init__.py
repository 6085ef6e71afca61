"""The environment layer: the protocol every learner part reads, and the registered JAX envs.

Cleaner lives in `modqn.envs.cleaner` (its own package, split by concern); the toy environments in
`modqn.envs.toy`; JAX ports of MO-Gymnasium's benchmarks in `modqn.envs.deep_sea_treasure`,
`modqn.envs.mountain_car` and `modqn.envs.minecart`, listed in `modqn.envs.ports`, with
Gymnasium adapters for any of them (`modqn.envs.gym_adapter`, `modqn.envs.gym_vector_adapter`).
`make(env_config)` builds a registered one.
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
            energy_start_spread=env_config.energy_start_spread,
        )
    return Cleaner(), params


def _register_builtin() -> None:
    from modqn.envs.ports import PORTS
    from modqn.envs.registry import ByName

    register("cleaner-v0", _make_cleaner)
    register("corridor-v0", ByName("modqn.envs.toy:make_corridor"))
    register("grid-v0", ByName("modqn.envs.toy:make_grid"))
    register("battery-v0", ByName("modqn.envs.toy:make_battery"))
    # MO-Gymnasium's benchmarks ported to JAX; their own ids stay MO-Gymnasium's, host loop.
    for port in PORTS:
        register(port.jax_id, ByName(port.factory))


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
