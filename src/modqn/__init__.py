"""Modular multi-objective deep RL with decision values, and the Cleaner benchmark.

`modqn.train(config, env=..., out=...)` trains a run folder and returns the run;
`modqn.load(run_dir)` returns its policy (`modqn.api`).
"""

from modqn import early_stop

early_stop.arm()  # a `modqn` command's process: a stop is honoured while JAX imports, below

from modqn import compile_cache  # noqa: E402

__all__ = ["load", "train"]


def __getattr__(name: str):
    """`modqn.train` and `modqn.load`, imported on first use (so that `import modqn`, which
    registers cleaner-v0, stays light)."""
    if name in __all__:
        from modqn import api

        return getattr(api, name)
    raise AttributeError(f"module 'modqn' has no attribute {name!r}")


def _register_envs() -> None:
    """Register cleaner-v0, cleaner-sum-v0 and the JAX ports of MO-Gymnasium's benchmarks
    (`modqn.envs.ports`) with Gymnasium (entry points load lazily)."""
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # Gymnasium is a dependency; stay importable without it all the same
        return
    from modqn.envs.ports import PORTS, register_gymnasium

    for port in PORTS:
        register_gymnasium(port)
    specs = (
        # A vector reward: Gymnasium's passive checker expects a scalar, as in MO-Gymnasium.
        ("cleaner-v0", "CleanerEnv", "CleanerVectorEnv", True),
        ("cleaner-sum-v0", "CleanerScalarEnv", "CleanerScalarVectorEnv", False),
    )
    for env_id, single, vector, disable_checker in specs:
        if env_id in registry:  # a reload of this module: keep the first registration
            continue
        register(
            id=env_id,
            entry_point=f"modqn.envs.cleaner.gym_env:{single}",
            # gymnasium.make_vec(env_id, num_envs=N): N copies stepped in one jitted program.
            vector_entry_point=f"modqn.envs.cleaner.gym_vector:{vector}",
            max_episode_steps=2000,
            disable_env_checker=disable_checker,
        )


_register_envs()
compile_cache.enable()
