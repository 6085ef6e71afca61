"""Initial modules: a fresh run's objective networks loaded from other runs
(`train.init_modules`), checked against the run's shapes, and put into its training state."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp

from modqn.config import Config, ConfigError, parse_module_sources
from modqn.host import checkpoint as ckpt


def initial_modules(config: Config, seeds: int, replacing: Path | None = None) -> dict:
    """The modules `train.init_modules` names ({objective index: params [seeds, ...]}), from
    their runs' best checkpoints, checked against this run's shapes. `replacing`: the folder
    that `--force` will delete, which cannot be a source. A MODQN module frozen in a MODQN-DV
    agent keeps its untrained decision value: that is allowed, and said."""
    from modqn.agent.networks import swap_modules
    from modqn.host.runner import env_spec  # the runner's: a JAX or a Gymnasium environment

    spec = env_spec(config)
    sources = parse_module_sources(config.train.init_modules, "train.init_modules", spec.objectives)
    for objective, source in sources.items():
        if replacing is not None and Path(source).resolve() == Path(replacing).resolve():
            raise ConfigError(
                f"train.init_modules {objective}: {source} is the run folder that --force would "
                "replace; train into another folder"
            )
    modules = ckpt.load_modules(
        sources,
        seeds,
        spec,
        flag="train.init_modules",
        view=config.network.view,
        acting_on_decision_values=config.train.frozen if config.train.decision_values else (),
    )
    try:
        swap_modules(ckpt.abstract_params(config, seeds, spec), modules)
    except ConfigError as error:
        raise ConfigError(f"train.init_modules: {error}") from error
    return modules


def with_modules(state, modules: dict):
    """A fresh training state whose online and target networks of the given objectives are
    `modules` ({objective index: params [S, ...]}); the optimiser state does not depend on
    the parameters' values (Adam's moments start at zero)."""
    from modqn.agent.networks import swap_modules

    params = swap_modules(state.learner.params, modules)
    learner = state.learner.replace(params=params, target_params=jax.tree.map(jnp.copy, params))
    return state.replace(learner=learner)
