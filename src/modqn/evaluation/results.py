"""Host side of evaluation: load run folders, evaluate them, summarise and print the results."""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import get_args

import numpy as np

from modqn.config import (
    ConfigError,
    PrioritySets,
    check_count,
    check_priorities,
    check_probability,
)
from modqn.envs import EnvSpec, is_jax_env
from modqn.evaluation.paper_results import PAPER_OBJECTIVES, PAPER_PRIORITY_SETS
from modqn.evaluation.rollouts import EvalResult, evaluate, evaluate_gym

VARIANTS = {"dv": "MODQN-DV", "nodv": "MODQN"}
"""The variants' names: dv, decision values on; nodv, every d_i = 1."""

PLOT_SUFFIXES = (".png", ".pdf", ".svg")
"""The image formats `evaluate_runs` draws its figure in."""


def priority_family(num_objectives: int) -> np.ndarray:
    """The default priority sets of O objectives, as the paper's ten are for three: the
    simplex's centre (all 1, the baseline) first, then its corners (one module alone), then
    the pairwise mixes (two modules at 0.5 each; none for O = 2, where that is the centre)."""
    sets = [(1.0,) * num_objectives]
    for i in range(num_objectives):
        sets.append(tuple(float(j == i) for j in range(num_objectives)))
    if num_objectives > 2:
        for i, j in itertools.combinations(range(num_objectives), 2):
            sets.append(tuple(0.5 if k in (i, j) else 0.0 for k in range(num_objectives)))
    return np.array(sets, dtype=np.float64)


def resolve_priority_sets(priorities=None, priority_sets="default", spec=None) -> np.ndarray:
    """One vector (`priorities`), a list of vectors, or a named collection: 'paper' (the
    paper's ten sets for Cleaner), 'family' (`priority_family`), 'default' (the paper's for
    Cleaner's objectives, else the family). Lengths are checked against `spec`'s objectives."""
    objectives = None if spec is None else spec.objectives
    if priorities is not None:
        return np.array([check_priorities(priorities, "priorities", objectives)])
    if priority_sets is None:
        priority_sets = "default"
    if isinstance(priority_sets, str):
        names = get_args(PrioritySets)
        if priority_sets not in names:
            raise ConfigError(
                f"priority_sets: unknown {priority_sets!r}, expected {', '.join(names[:-1])} "
                f"or {names[-1]}"
            )
        paper_env = objectives is None or objectives == PAPER_OBJECTIVES
        if priority_sets == "default":
            priority_sets = "paper" if paper_env else "family"
        if priority_sets == "paper":
            if not paper_env:
                raise ConfigError(
                    f"priority_sets: the paper's sets weigh {', '.join(PAPER_OBJECTIVES)}; "
                    f"{spec.id} has {', '.join(objectives)} (use 'family' or your own)"
                )
            return np.array(PAPER_PRIORITY_SETS, dtype=np.float64)
        if priority_sets == "family":
            if objectives is None:
                raise ConfigError("priority_sets: 'family' needs the environment's spec")
            return priority_family(len(objectives))
    return np.array(
        [
            check_priorities(p, f"priority_sets[{i}]", objectives)
            for i, p in enumerate(priority_sets)
        ]
    )


def evaluate_loaded(
    runs, priority_sets, episodes: int | None = None, epsilon: float | None = None
) -> list[EvalResult]:
    """Evaluate loaded runs, one result (R = 1) each, on the shared layouts of the first run,
    with its eval.epsilon unless `epsilon` is given."""
    if not runs:
        raise ConfigError("runs: give at least one run folder")
    first = runs[0].config.eval
    episodes = episodes or first.episodes
    for run in runs:  # before any work
        if run.config.eval.seed != first.seed or run.config.eval.max_steps != first.max_steps:
            raise ConfigError(
                f"{run.path}: its eval seed/max_steps differ from {runs[0].path}: the runs "
                "would not play the same layouts"
            )
        if epsilon is None and run.config.eval.epsilon != first.epsilon:
            raise ConfigError(
                f"{run.path}: its eval.epsilon {run.config.eval.epsilon} differs from "
                f"{runs[0].path}'s {first.epsilon}: give one (--epsilon)"
            )
        same_spec = getattr(run, "spec", None) == getattr(runs[0], "spec", None)
        if run.config.env != runs[0].config.env or not same_spec:
            raise ConfigError(
                f"{run.path}: its environment ({run.config.env}) differs from {runs[0].path}'s "
                f"({runs[0].config.env}): the runs would not play the same episodes"
            )
    chance = first.epsilon if epsilon is None else epsilon
    results = []
    for run in runs:
        args = (
            [run.params],
            run.config.network,
            priority_sets,
            episodes,
            first.seed,
            first.max_steps,
            [run.config.train.decision_values],
            run.config.train.mu_scale,
        )
        if is_jax_env(run.config.env.id):
            results.append(evaluate(*args, run.config.env, epsilon=chance))
        else:
            results.append(evaluate_gym(*args, run.spec, epsilon=chance))
    return results


def random_policy_returns(config, episodes: int, spec: EnvSpec | None = None) -> np.ndarray:
    """Mean per-episode return of each objective, and their total, of a uniformly random
    policy on the shared episodes of `config` (a run's `Config`: its eval seed, episode length
    and environment; `spec` its env's, needed for a Gymnasium one)."""
    from modqn.evaluation.rollouts import random_baseline

    if is_jax_env(config.env.id):
        result = random_baseline(
            config.network, episodes, config.eval.seed, config.eval.max_steps, config.env
        )
    else:
        import jax

        from modqn.agent.networks import make_network

        params = jax.vmap(make_network(config.network, spec).init)(
            jax.random.split(jax.random.key(0), 1)
        )
        result = evaluate_gym(
            [params],
            config.network,
            [(0.0,) * spec.num_objectives],
            episodes,
            config.eval.seed,
            config.eval.max_steps,
            [False],
            1.0,
            spec,
        )
    means = result.returns[0, 0, 0].mean(axis=0)
    return np.append(means, means.sum())


def models_beating_random(per_model: dict[str, np.ndarray], random) -> dict[str, np.ndarray]:
    """Per variant: [P, O] how many models' mean return is above the random policy's, per
    priority set and objective (per_model[v] [M, P, O]; random: one per objective[, total])."""
    return {
        v: (models > np.asarray(random)[: models.shape[-1]]).sum(axis=0)
        for v, models in per_model.items()
    }


def modules_alone(
    per_model: dict[str, np.ndarray],
    sets: np.ndarray,
    random,
    objectives: tuple[str, ...],
    draws: int = 2000,
) -> dict[str, list[dict]]:
    """Each module alone: per variant, for every priority set that switches on one module only
    (one-hot), that module's own objective: the mean over the models, the 5th and 95th
    percentiles of that mean over `draws` redraws of the models with replacement, how many
    models beat the random policy and its return (per_model[v] [M, P, O]; random: one per
    objective[, total]). A module learns its objective when it beats the random policy alone,
    the redraws' 5th percentile included."""
    rng = np.random.default_rng(0)
    alone = [(i, int(np.argmax(p))) for i, p in enumerate(np.asarray(sets)) if np.sum(p > 0) == 1]
    out = {}
    for variant, models in per_model.items():
        picks = rng.integers(len(models), size=(draws, len(models)))
        rows = []
        for i, o in alone:
            returns = models[:, i, o]
            low, high = np.percentile(returns[picks].mean(axis=1), (5, 95))
            rows.append(
                {
                    "priorities": [float(x) for x in sets[i]],
                    "objective": objectives[o],
                    "mean": round(float(returns.mean()), 4),
                    "p5": round(float(low), 4),
                    "p95": round(float(high), 4),
                    "models_beating_random": int((returns > random[o]).sum()),
                    "models": len(models),
                    "random": round(float(random[o]), 4),
                }
            )
        out[variant] = rows
    return out


def modules_alone_lines(alone: dict[str, list[dict]]) -> list[str]:
    """`modules_alone` as one line per variant and module."""
    lines = []
    for variant, rows in alone.items():
        for r in rows:
            word = "better" if r["p5"] > r["random"] else "NOT better"
            lines.append(
                f"{VARIANTS.get(variant, variant)}, the {r['objective']} module alone "
                f"({', '.join(f'{x:g}' for x in r['priorities'])}): {r['objective']} "
                f"{r['mean']:.1f} (5th to 95th percentile over the seeds {r['p5']:.1f} to "
                f"{r['p95']:.1f}) against the random policy's {r['random']:.1f} ({word}; "
                f"{r['models_beating_random']} of {r['models']} models above it)"
            )
    return lines


def print_against_random(
    per_model: dict[str, np.ndarray], sets: np.ndarray, random, objectives: tuple[str, ...]
) -> None:
    """`models_beating_random` as a terminal table (random: one per objective, then total)."""
    from rich.console import Console
    from rich.table import Table

    cells = ", ".join(f"{o} {x:.1f}" for o, x in zip((*objectives, "total"), random, strict=True))
    table = Table(title=f"Models better than a uniformly random policy ({cells})")
    table.add_column("variant")
    table.add_column(f"p ({', '.join(objectives)})")
    for name in objectives:
        table.add_column(name, justify="right")
    for variant, counts in models_beating_random(per_model, random).items():
        models = len(per_model[variant])
        for p, row in zip(sets, counts, strict=True):
            cells = [f"{k} of {models}" for k in row]
            table.add_row(VARIANTS[variant], ", ".join(f"{x:g}" for x in p), *cells)
    Console().print(table)


def summarise(
    model_returns: np.ndarray, priority_sets: np.ndarray, objectives: tuple[str, ...]
) -> list[dict]:
    """Per priority set: mean per-episode return of each objective and the total, and the
    spread (std over models) of each; `model_returns` [M, P, E, O] (M = runs x seeds)."""
    per_model = model_returns.mean(axis=2)  # [M, P, O]
    totals = per_model.sum(axis=-1, keepdims=True)
    values = np.concatenate([per_model, totals], axis=-1)  # [M, P, O + 1]
    names = [*objectives, "total"]
    rows = []
    for i, p in enumerate(priority_sets):
        row = {"priorities": [float(x) for x in p]}
        for j, name in enumerate(names):
            row[name] = float(values[:, i, j].mean())
            row[f"{name}_std"] = float(values[:, i, j].std())
        rows.append(row)
    return rows


def print_summary(title: str, rows: list[dict], objectives: tuple[str, ...]) -> None:
    """The summary as a terminal table (rich)."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column(f"p ({', '.join(objectives)})")
    names = [*objectives, "total"]
    for name in names:
        table.add_column(name, justify="right")
    for row in rows:
        cells = [f"{row[n]:.1f} ± {row[n + '_std']:.1f}" for n in names]
        table.add_row(", ".join(f"{x:g}" for x in row["priorities"]), *cells)
    Console().print(table)


def with_swapped_modules(run, swaps: dict[str, Path | str], which: str = "best"):
    """`run` with some objective modules taken from other runs: {"fc": other_run_dir, ...}.
    A module whose run learned no decision values (MODQN) brings its untrained decision value
    into an agent that acts on them (MODQN-DV): that is allowed, and said."""
    import dataclasses

    from modqn.agent.networks import swap_modules
    from modqn.host.checkpoint import load_modules

    replacements = load_modules(
        swaps,
        len(run.seeds),
        run.spec,
        which,
        view=run.config.network.view,
        acting_on_decision_values=tuple(swaps) if run.config.train.decision_values else (),
    )
    return dataclasses.replace(run, params=swap_modules(run.params, replacements))


def evaluate_runs(
    run_dirs: Sequence[Path | str],
    priorities: Sequence[float] | None = None,
    priority_sets: str | Sequence[Sequence[float]] | None = "default",
    episodes: int | None = None,
    json: bool = False,
    which: str = "best",
    swaps: dict[str, Path | str] | None = None,
    random: bool = False,
    plot: Path | str | None = None,
    epsilon: float | None = None,
) -> dict:
    """Evaluate run folders; prints tables per variant (unless `json`) and returns them all.

    The models act greedily, or at random with probability `epsilon` (default: the runs'
    eval.epsilon); the random policy is the same at any epsilon.

    `swaps` maps an objective (by short name) to another run folder whose module for that
    objective replaces every evaluated run's own (modules are independent networks). With
    `random`, a uniformly random policy plays the same layouts too, and each variant's models
    are counted against it. With `plot`, an image file, each variant's returns under each
    priority set are drawn there (`modqn.evaluation.plots.priority_sets_figure`).

    The dict: {"episodes", "eval_seed", "max_steps", "epsilon", "which",
    "swaps": {objective: folder}, "runs": [{path, variant, seeds}],
    "variants": {variant: [rows]}, "per_model": {variant: [M, P, O] mean returns}} with rows as
    in `summarise` (spread = std over the runs' seeds of that variant), and with `random`
    "random_policy": {objective: mean, ..., total}; "objectives": the env's short names.
    """
    from modqn.host.checkpoint import RunWarning, load_run, make_file_folder

    if episodes is not None:
        check_count(episodes, "episodes")
    if epsilon is not None:
        check_probability(epsilon, "epsilon")
    if plot is not None and Path(plot).suffix.lower() not in PLOT_SUFFIXES:
        raise ConfigError(f"plot: {plot} is not a {', '.join(PLOT_SUFFIXES)} file name")
    if plot is not None:
        make_file_folder(plot, "plot")  # before the evaluation, not after it
    if not run_dirs:
        raise ConfigError("runs: give at least one run folder")
    folders = [Path(d).resolve() for d in run_dirs]
    for i, folder in enumerate(folders):
        if folder in folders[:i]:
            raise ConfigError(f"runs: {run_dirs[i]} is given twice (its models would count twice)")
    runs = [load_run(Path(d), which=which) for d in run_dirs]
    for run in runs:
        if run.status != "complete":
            warnings.warn(
                f"{run.path}: the run is not finished (status {run.status!r}); its {which} "
                "params so far are evaluated",
                RunWarning,
                stacklevel=2,
            )
    spec = runs[0].spec
    sets = resolve_priority_sets(priorities, priority_sets, spec)
    objectives = spec.objectives
    if swaps:
        runs = [with_swapped_modules(run, swaps, which) for run in runs]
    results = evaluate_loaded(runs, sets, episodes, epsilon)
    by_variant: dict[str, list[np.ndarray]] = {}
    for run, result in zip(runs, results, strict=True):
        by_variant.setdefault(run.variant, []).append(result.returns[0])
    variants = {v: np.concatenate(rs) for v, rs in by_variant.items()}  # [M, P, E, O]
    out = {
        "episodes": int(results[0].returns.shape[3]),
        "eval_seed": runs[0].config.eval.seed,
        "max_steps": runs[0].config.eval.max_steps,
        "epsilon": runs[0].config.eval.epsilon if epsilon is None else epsilon,
        "which": which,
        "swaps": {objective: str(folder) for objective, folder in (swaps or {}).items()},
        "runs": [{"path": str(r.path), "variant": r.variant, "seeds": list(r.seeds)} for r in runs],
        "variants": {v: summarise(returns, sets, objectives) for v, returns in variants.items()},
        "env": spec.id,
        "objectives": list(objectives),
    }
    per_model = {v: returns.mean(axis=2) for v, returns in variants.items()}  # [M, P, O]
    out["per_model"] = {v: m.round(4).tolist() for v, m in per_model.items()}
    if random:
        means = random_policy_returns(runs[0].config, out["episodes"], spec)
        out["random_policy"] = dict(zip((*objectives, "total"), means.tolist(), strict=True))
    if plot is not None:
        from modqn.evaluation.plots import plot_priority_sets

        plot_priority_sets(
            {VARIANTS[v]: m for v, m in per_model.items()},
            sets,
            Path(plot),
            random=means if random else None,
            objectives=objectives,
        )
    if not json:
        for variant, rows in out["variants"].items():
            models = len(variants[variant])
            print_summary(
                f"{VARIANTS[variant]}: mean per-episode return ± std over {models} "
                f"model{'s' if models != 1 else ''}, {out['episodes']} episodes each"
                + (f", epsilon {out['epsilon']}" if out["epsilon"] else ""),
                rows,
                objectives,
            )
        if random:
            print_against_random(per_model, sets, means, objectives)
    return out
