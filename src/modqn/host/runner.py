"""Host side of training: compiling the trainer, and the loop over chunks that saves, selects and
reports (`train_run`)."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.loop import make_train, over_seeds, seed_keys
from modqn.config import (
    Config,
    ConfigError,
    EvalConfig,
    parse_module_sources,
)
from modqn.envs import EnvSpec, is_jax_env
from modqn.envs import make as make_env
from modqn.host import checkpoint as ckpt
from modqn.host.lock import hold_run
from modqn.host.metrics import (
    _append_metrics,
    _metrics_text,
    _recent_totals,
    _truncate_metrics,
    episode_rows,
    metric_columns,
    read_metrics,
    select_best,
)
from modqn.host.progress import TrainProgress
from modqn.host.run_folder import check_run_args, config_checksum, prepare_run_dir
from modqn.host.signals import sigint_ignored
from modqn.tree import committed, where_leading

PLOT_EVERY_S = 300.0
"""A running training redraws its curve after a chunk when this long has passed."""


def env_spec(config: Config) -> EnvSpec:
    """The spec of the environment `config.env` names: a JAX one, or a Gymnasium one."""
    if is_jax_env(config.env.id):
        return make_env(config.env).spec
    from modqn.host.gym_loop import gym_spec

    return gym_spec(config.env.id, config.env.max_steps)


def trainer_for(config: Config):
    """`init(keys)` and `run_chunk(states, t0)` over a leading seed axis: the jitted loop for
    a JAX environment, the host loop for a Gymnasium one."""
    if is_jax_env(config.env.id):
        return compiled_trainer(config)
    from modqn.host.gym_loop import host_trainer

    return host_trainer(config)


def compiled_trainer(config: Config):
    """Jitted `init(keys)` and `run_chunk(states, t0)` for `config`, over a leading seed axis
    (`train.seed_layout`).

    The variant and the priorities are array inputs, so configs that differ only in them
    (MODQN-DV and MODQN, say) share one compilation; so do configs that differ only in what
    the host alone uses (the run's length, checkpoints kept, the model-selection window and
    the evaluation settings, where the initial modules came from), e.g. a run and its
    resumption to more steps.
    """
    shared_train = dataclasses.replace(
        config.train,
        decision_values=True,
        priorities=(),
        total_steps=config.train.chunk_steps,
        keep_checkpoints=1,
        best_window=1,
        init_modules=(),
    )
    init, run_chunk = _compiled(
        config.replace(train=shared_train, eval=EvalConfig(), preset="custom")
    )
    use_dv = jnp.asarray(config.train.decision_values)
    objectives = make_env(config.env).spec.objectives
    priorities = jnp.asarray(config.train.priorities_for(objectives), jnp.float32)
    return (lambda keys: init(keys, use_dv, priorities)), run_chunk


@functools.lru_cache(maxsize=8)
def _compiled(config: Config):
    trainer = make_train(config)
    init = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))
    run_chunk = jax.jit(over_seeds(trainer.run_chunk, config.train.seed_layout), donate_argnums=0)
    return init, run_chunk


# One program each, stored in the compilation cache, instead of one small program per leaf.
_select_seeds = jax.jit(where_leading)
_copy = jax.jit(lambda tree: jax.tree.map(jnp.copy, tree))


@jax.jit
def finite_seeds(params) -> jax.Array:
    """[S] bool: whether every parameter of each seed is finite (params [S, ...])."""
    flags = [
        jnp.all(jnp.isfinite(x).reshape(x.shape[0], -1), axis=1) for x in jax.tree.leaves(params)
    ]
    return jnp.all(jnp.stack(flags), axis=0)


def initial_modules(config: Config, seeds: int, replacing: Path | None = None) -> dict:
    """The modules `train.init_modules` names ({objective index: params [seeds, ...]}), from
    their runs' best checkpoints, checked against this run's shapes. `replacing`: the folder
    that `--force` will delete, which cannot be a source. A MODQN module frozen in a MODQN-DV
    agent keeps its untrained decision value: that is allowed, and said."""
    from modqn.agent.networks import swap_modules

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


def train_run(
    config: Config,
    out: Path,
    seeds: int = 1,
    seed: int = 0,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    accept_config_changes: bool = False,
) -> Path:
    """Train `seeds` seeds of `config` in one program (`train.seed_layout`), writing the run
    folder `out`. A resume refuses a config that differs from the run's (an edit of its
    config.json included) unless `accept_config_changes` (`prepare_run_dir`).

    A fresh run starts the modules of `train.init_modules` (online and target networks) from
    the runs named there; a resumed run continues from its own checkpoint (or, stopped before
    its first one, loads them then).
    """
    out = Path(out)
    check_run_args(seeds, seed, resume, force)
    tc = config.train
    spec = env_spec(config)  # an unknown or unusable environment fails before any work
    config.check_for(spec)
    if tc.learning_starts >= tc.total_steps and len(tc.frozen) < spec.num_objectives:
        raise ConfigError(
            f"train.learning_starts: {tc.learning_starts} is not below train.total_steps "
            f"{tc.total_steps}, so no module would learn"
        )
    modules = {}
    if config.train.init_modules and not resume:
        # Loaded before the folder is touched: a bad source never costs an existing run.
        modules = initial_modules(config, seeds, replacing=out if force else None)
    resuming = prepare_run_dir(out, config, seeds, seed, resume, force, accept_config_changes)
    ckpt.make_folder(out, "out")
    info = {
        "format": ckpt.RUN_FORMAT,
        "version": ckpt.RUN_VERSION,
        "seeds": list(range(seed, seed + seeds)),
        "seed": seed,
        "variant": "dv" if config.train.decision_values else "nodv",
        "status": "running",
        "steps_done": 0,
        "config_sha256": config_checksum(config),  # of config.json, with this copy of it
        "config": config.to_dict(),
        "env": spec.to_dict(),
    }
    with hold_run(out):
        try:
            if not resuming:  # first: from now on the folder is a run that --resume continues
                ckpt.write_json_atomic(out / "run.json", info)
                ckpt.write_json_atomic(out / "config.json", config.to_dict())
            return _train_in_folder(config, spec, out, info, resuming, modules, progress)
        except Exception as error:
            reason = ckpt.describe_error(error) if isinstance(error, OSError) else str(error)
            _mark_failed(out, reason)
            if isinstance(error, OSError):
                raise ckpt.RunError(f"{out}: training failed ({reason})") from error
            raise


def _mark_failed(out: Path, reason: str) -> None:
    """run.json says `failed`, and why, when the run it says is running died of an error (a
    resume refused before it began leaves run.json as it was). Where even that cannot be
    written (a full disk), the error itself is what the user sees."""
    try:
        info = ckpt.read_run_info(out, check_seeds=False)
    except ckpt.RunError:
        return
    if info.get("status") != "running":  # diverged (said already), or never restarted
        return
    with contextlib.suppress(OSError):
        ckpt.write_json_atomic(out / "run.json", info | {"status": "failed", "error": reason})


def _train_in_folder(
    config: Config,
    spec: EnvSpec,
    out: Path,
    info: dict,
    resuming: bool,
    modules: dict,
    progress: bool,
) -> Path:
    """`train_run` once its folder is checked and held: train, save, select, report."""
    tc = config.train
    seed_ids = info["seeds"]
    seeds, seed = len(seed_ids), info["seed"]
    columns = metric_columns(spec.objectives)
    init, run_chunk = trainer_for(config)
    # Committed to its device, as restored checkpoints are: fresh and resumed runs then call
    # the same compiled program.
    state = committed(init(seed_keys(seed, seeds)))
    store = ckpt.CheckpointStore(out, keep=tc.keep_checkpoints)
    metrics_path = out / "metrics.csv"
    restored = store.restore_latest(state, state.learner.params) if resuming else None
    if restored is None:  # a fresh run, or one stopped before its first checkpoint
        if tc.init_modules:
            state = committed(with_modules(state, modules or initial_modules(config, seeds)))
        step, rows, best_score, counts = 0, [], [-np.inf] * seeds, [0] * seeds
        if resuming:  # rows of the steps trained again are set aside, not deleted
            _truncate_metrics(metrics_path, 0, columns)
        best_params = _copy(state.learner.params)  # run_chunk donates `state`
    else:
        step, state, best_params, meta = restored
        best_score = [float(x) for x in meta["best_score"]]
        counts = [int(x) for x in meta["episodes"]]
        rows = _truncate_metrics(metrics_path, step, columns)
    # Written once the checkpoint is restored: a resume that fails leaves the run as it was.
    ckpt.write_json_atomic(out / "config.json", config.to_dict())
    if not rows and step == 0:
        ckpt.write_atomic(metrics_path, _metrics_text([], columns))
    info["steps_done"] = step
    ckpt.write_json_atomic(out / "run.json", info)

    bar = TrainProgress(progress, {"train": (tc.total_steps, step)}, spec.objectives)
    interrupted = False
    last_plot, plotted_step = time.perf_counter(), None
    try:
        while step < tc.total_steps:
            started = time.perf_counter()
            state, metrics = run_chunk(state, jnp.int32(step))
            finite = np.asarray(finite_seeds(state.learner.params))
            if not finite.all():  # nothing of this chunk is kept: the checkpoints stay good
                info["status"] = "diverged"
                ckpt.write_json_atomic(out / "run.json", info)
                bad = [seed_ids[i] for i in np.flatnonzero(~finite)]
                kept = f"the checkpoints up to step {step} are kept" if step else "nothing saved"
                raise ckpt.RunError(
                    f"{out}: training diverged: seed(s) {bad} have non-finite parameters after "
                    f"step {step + tc.chunk_steps}; {kept} (a smaller train.learning_rate may help)"
                )
            new_rows = episode_rows(metrics, step, tc.num_envs, seed_ids, counts)
            step += tc.chunk_steps
            _append_metrics(metrics_path, new_rows)
            rows += [dict(zip(columns, map(str, r), strict=True)) for r in new_rows]
            take, best_score = select_best(
                _recent_totals(rows, seed_ids, tc.best_window), best_score, tc.best_window
            )
            best_params = _select_seeds(jnp.asarray(take), state.learner.params, best_params)
            meta = {"step": step, "best_score": best_score, "episodes": counts}
            store.save(step, state, state.learner.params, best_params, meta)
            info["steps_done"] = step
            ckpt.write_json_atomic(out / "run.json", info)
            steps_per_s = tc.chunk_steps / (time.perf_counter() - started)
            bar.advance("train", tc.chunk_steps, steps_per_s, rows)
            if time.perf_counter() - last_plot > PLOT_EVERY_S:  # a live curve for long runs
                _plot_curve(out, metrics_path)
                last_plot, plotted_step = time.perf_counter(), step
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        # After a Ctrl-C a second one does not cut short the saving of where the run stands.
        with sigint_ignored() if interrupted else contextlib.nullcontext():
            if interrupted:  # at the last complete checkpoint, info["steps_done"]
                info["status"] = "interrupted"
                ckpt.write_json_atomic(out / "run.json", info)
            bar.close()
            store.close()
    info["status"] = "complete"
    ckpt.write_json_atomic(out / "run.json", info)
    if plotted_step != step:  # not drawn after the last chunk already
        _plot_curve(out, metrics_path)
    return out


"""The signals that stop a command as Ctrl-C does (those the platform has)."""


def _plot_curve(out: Path, metrics_path: Path) -> None:
    from modqn.evaluation.plots import plot_training_curves

    if not read_metrics(metrics_path):  # metrics.csv lost (said on resume): nothing to draw
        warnings.warn(
            f"{metrics_path} holds no episodes: {out / 'training_curve.png'} is not drawn",
            ckpt.RunWarning,
            stacklevel=2,
        )
        return
    plot_training_curves({out.name or "run": [metrics_path]}, out / "training_curve.png")
