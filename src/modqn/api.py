"""The Python API: `modqn.train` a run folder on any environment, `modqn.load` its policy."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from modqn.config import Config
from modqn.envs import bind, register
from modqn.envs.registry import Fixed
from modqn.host.checkpoint import Run, load_run
from modqn.policy import MODQNPolicy


def train(
    config: Config | None = None,
    env: Any = None,
    out: Path | str = "runs/api",
    seeds: int = 1,
    seed: int = 0,
    resume: bool = False,
    force: bool = False,
    progress: bool = False,
    log: tuple[str, ...] = (),
) -> Run:
    """Train MODQN-DV (or MODQN, `config.train.decision_values=False`) into the run folder
    `out` and return the run, loaded at its best checkpoint.

    `env`: None (the environment `config.env.id` names), an id (a JAX environment, or any
    Gymnasium / MO-Gymnasium id, which trains through the host loop), or a JAX environment
    object of the protocol (`modqn.envs.protocol`), registered under its spec's id, which must
    be its own, so that the run can be loaded in this process (in another, register it again:
    `modqn.envs.register(id, modqn.envs.registry.Fixed(env, params))`). `log`: the backends
    of its live training curves, as `modqn train --log` (tensorboard, wandb).
    """
    env_id = env if isinstance(env, str) or env is None else None
    if env is not None and env_id is None:
        bound = bind(env)
        register(bound.spec.id, Fixed(bound.env, bound.params))
        env_id = bound.spec.id
    if config is None:
        config = Config.quick(env_id or "cleaner-v0")
    elif env_id is not None:
        config = config.replace(env=dataclasses.replace(config.env, id=env_id))
    from modqn.host.runner import train_run

    path = train_run(
        config,
        Path(out),
        seeds=seeds,
        seed=seed,
        resume=resume,
        force=force,
        progress=progress,
        log=tuple(log),
    )
    return load_run(path)


def load(run_dir: Path | str | Run, which: str = "best", seed_index: int = 0) -> MODQNPolicy:
    """The greedy policy of one seed of a trained run: `eval(obs, w)`, `act(obs[B], w)`,
    `last_decision_values` and `gamma`, as MORL-Baselines' `eval_mo` expects."""
    run = run_dir if isinstance(run_dir, Run) else load_run(Path(run_dir), which=which)
    return MODQNPolicy(run, seed_index=seed_index)
