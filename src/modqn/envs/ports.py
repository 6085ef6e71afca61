"""MO-Gymnasium's benchmarks and their JAX ports, one row each: the table the registrations
(modqn's ids and Gymnasium's), the comparison and `modqn bench` read.

A new port is one `Port` row: its MO-Gymnasium id, its own id, its factory (an `EnvConfig`
to `(env, params)`, by name so that nothing is imported until it is made) and MO-Gymnasium's
episode limit for it.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Port:
    """One JAX port of an MO-Gymnasium environment."""

    gym_id: str
    """MO-Gymnasium's id (`--env` with it trains through the host loop)."""
    jax_id: str
    """The port's id, in modqn's registry (the jitted loop) and in Gymnasium's."""
    factory: str
    """`package.module:function` taking a run's `EnvConfig`, giving `(env, params)`."""
    max_episode_steps: int
    """MO-Gymnasium's TimeLimit, the Gymnasium registration's too (the env truncates there)."""


PORTS: tuple[Port, ...] = (
    Port(
        "deep-sea-treasure-v0",
        "deep-sea-treasure-jax-v0",
        "modqn.envs.deep_sea_treasure:make_convex",
        100,
    ),
    Port(
        "deep-sea-treasure-concave-v0",
        "deep-sea-treasure-concave-jax-v0",
        "modqn.envs.deep_sea_treasure:make_concave",
        100,
    ),
    Port(
        "deep-sea-treasure-mirrored-v0",
        "deep-sea-treasure-mirrored-jax-v0",
        "modqn.envs.deep_sea_treasure:make_mirrored",
        100,
    ),
    Port(
        "mo-mountaincar-v0",
        "mo-mountaincar-jax-v0",
        "modqn.envs.mountain_car:make_mountain_car",
        200,
    ),
    Port(
        "mo-mountaincar-3d-v0",
        "mo-mountaincar-3d-jax-v0",
        "modqn.envs.mountain_car:make_mountain_car_3d",
        200,
    ),
    Port(
        "mo-mountaincar-timemove-v0",
        "mo-mountaincar-timemove-jax-v0",
        "modqn.envs.mountain_car:make_mountain_car_timemove",
        200,
    ),
    Port(
        "mo-mountaincar-timespeed-v0",
        "mo-mountaincar-timespeed-jax-v0",
        "modqn.envs.mountain_car:make_mountain_car_timespeed",
        200,
    ),
    Port("minecart-v0", "minecart-jax-v0", "modqn.envs.minecart:make_minecart", 1000),
    Port(
        "minecart-deterministic-v0",
        "minecart-deterministic-jax-v0",
        "modqn.envs.minecart:make_minecart_deterministic",
        1000,
    ),
)


def port_of(gym_id: str) -> Port | None:
    """The port of MO-Gymnasium's `gym_id`, or None where it has none."""
    return next((p for p in PORTS if p.gym_id == gym_id), None)


def register_gymnasium(port: Port) -> None:
    """Make `port.jax_id` a Gymnasium id: `gymnasium.make` gives one `ProtocolEnv` (a
    TimeLimit of `max_episode_steps`), `gymnasium.make_vec` a `ProtocolVectorEnv` of
    `num_envs` copies in one jitted program. A taken id is left as it is (a module reload)."""
    from gymnasium.envs.registration import register, registry

    if port.jax_id in registry:
        return
    register(
        id=port.jax_id,
        entry_point="modqn.envs.gym_adapter:ProtocolEnv",
        vector_entry_point="modqn.envs.gym_vector_adapter:ProtocolVectorEnv",
        kwargs={"env_id": port.jax_id},
        max_episode_steps=port.max_episode_steps,
        # A vector reward: Gymnasium's passive checker expects a scalar, as in MO-Gymnasium.
        disable_env_checker=True,
    )
