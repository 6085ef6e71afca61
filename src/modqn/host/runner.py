"""Host side of training: compiling the trainer, and the loop over chunks that saves, selects and
reports (`train_run`)."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.loop import make_train, over_seeds, seed_keys
from modqn.config import (
    Config,
    ConfigError,
    EvalConfig,
)
from modqn.constraints import require
from modqn.envs import EnvSpec, is_jax_env
from modqn.envs import make as make_env
from modqn.host import checkpoint as ckpt
from modqn.host.job import Job
from modqn.host.live_log import LiveLog
from modqn.host.loggers import check_backends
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
from modqn.host.modules import initial_modules, with_modules
from modqn.host.progress import TrainProgress
from modqn.host.run_folder import (
    RunFolder,
    check_run_args,
    close_stores,
    mark_failed,
    mark_interrupted,
    open_run_folder,
)
from modqn.host.sharding import compiler_options, member_mesh, over_devices, shard_members
from modqn.host.signals import sigint_ignored, stops_held
from modqn.tree import committed, where_leading

PLOT_EVERY_S = 300.0
"""A running training redraws its curve after a chunk when this long has passed."""


def env_spec(config: Config) -> EnvSpec:
    """The spec of the environment `config.env` names: a JAX one, or a Gymnasium one."""
    if is_jax_env(config.env.id):
        return make_env(config.env).spec
    from modqn.host.gym_loop import gym_spec

    require(
        not config.env.objectives,
        "env.objectives",
        f"selects objectives of JAX environments only, not of {config.env.id!r}",
    )

    return gym_spec(config.env.id, config.env.max_steps)


class MemberTrainer(NamedTuple):
    """A training over a batch of members (the seeds of one or more runs).

    `init(keys)` gives one run's seeds ([S] keys), with its variant and priorities; `place(states)`
    puts a batch of members where `run_chunk(states, t0)` takes it (sharded over the devices
    for a JAX environment)."""

    init: Callable
    run_chunk: Callable
    place: Callable
    devices: int


def shared_config(config: Config) -> Config:
    """`config` without what is an array of the training state (the variant, the priorities) or
    used by the host alone (the run's length, checkpoints kept, the model-selection window, the
    evaluation settings, where initial modules came from): configs with the same shared config
    train in one compiled program, e.g. MODQN-DV and MODQN, or a run and its resumption to
    more steps."""
    shared_train = dataclasses.replace(
        config.train,
        decision_values=True,
        priorities=(),
        total_steps=config.train.chunk_steps,
        keep_checkpoints=1,
        best_window=1,
        init_modules=(),
    )
    return config.replace(train=shared_train, eval=EvalConfig(), preset="custom")


def trainer_for(config: Config, members: int) -> MemberTrainer:
    """The training of `members` members, `init` giving `config`'s: the jitted loop for a JAX
    environment (sharded over the local devices, `modqn.host.sharding`), the host loop for a
    Gymnasium one."""
    if is_jax_env(config.env.id):
        init, run_chunk = compiled_trainer(config, members)
        mesh = member_mesh(members)
        place = functools.partial(shard_members, mesh=mesh)
        return MemberTrainer(init, run_chunk, place, mesh.devices.size)
    from modqn.host.gym_loop import host_trainer

    return MemberTrainer(*host_trainer(config), committed, 1)


def compiled_trainer(config: Config, members: int):
    """Jitted `init(keys)` (one run's seeds, with `config`'s variant and priorities) and
    `run_chunk(states, t0)` for a batch of `members` members over the local devices
    (`train.seed_layout` on each), compiled once per shared config and member count."""
    init, run_chunk = _compiled(shared_config(config), members)
    use_dv = jnp.asarray(config.train.decision_values)
    objectives = make_env(config.env).spec.objectives
    priorities = jnp.asarray(config.train.priorities_for(objectives), jnp.float32)
    return (lambda keys: init(keys, use_dv, priorities)), run_chunk


@functools.lru_cache(maxsize=8)
def _compiled(config: Config, members: int):
    trainer = make_train(config)
    mesh = member_mesh(members)
    init = jax.jit(jax.vmap(trainer.init, in_axes=(0, None, None)))
    platform = mesh.devices.flat[0].platform
    per_device = over_seeds(trainer.run_chunk, config.train.seed_layout, platform)
    run_chunk = jax.jit(
        over_devices(per_device, mesh), donate_argnums=0, compiler_options=compiler_options(mesh)
    )
    return init, run_chunk


@functools.lru_cache(maxsize=8)
def member_losses(config: Config) -> Callable:
    """Jitted `losses(states)` -> [M, 3, O] of a batch of members of `config`, a shared
    config (`Trainer.losses`): the live curves' losses, a program of their own, so that the
    training's is the same with or without them."""
    from modqn.envs import BoundEnv

    env = None if is_jax_env(config.env.id) else BoundEnv(None, None, env_spec(config))
    return jax.jit(jax.vmap(make_train(config, env).losses))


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


def train_run(
    config: Config,
    out: Path,
    seeds: int = 1,
    seed: int = 0,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    accept_config_changes: bool = False,
    log: tuple[str, ...] = (),
) -> Path:
    """Train `seeds` seeds of `config` in one program (`train.seed_layout` on each device, the
    seeds spread over the local devices), writing the run folder `out`. A resume refuses a
    config that differs from the run's (an edit of its config.json included) unless
    `accept_config_changes` (`prepare_run_dir`).

    A fresh run starts the modules of `train.init_modules` (online and target networks) from
    the runs named there; a resumed run continues from its own checkpoint (or, stopped before
    its first one, loads them then). `log` names the backends that show its curves live
    (`modqn.host.loggers`): metrics.csv stays the run's record.
    """
    job = Job(
        Path(out).name, config, Path(out), seeds, seed, resume, force, accept_config_changes, log
    )
    return train_runs([job], progress)[0]


def train_runs(jobs: Sequence[Job], progress: bool = True) -> list[Path]:
    """Train several runs as one program, their seeds side by side in one batch of members
    over the local devices; each run writes its own folder as `train_run` writes it, and
    trains exactly as it would alone. The runs must differ only in what the training state
    holds as arrays or the host alone uses (`shared_config`: the variant, the priorities, the
    seeds, the length of a resumed run...), and have the same number of steps to train."""
    if not jobs:
        return []
    prepared = [_check_job(job) for job in jobs]  # every job checked before a folder is touched
    _check_trainable_together(jobs, [spec for spec, _ in prepared])
    folders = []
    with contextlib.ExitStack() as holding:
        try:
            for job, (spec, modules) in zip(jobs, prepared, strict=True):
                with stops_held():  # a folder whose run.json is written is in `folders`
                    folders.append(open_run_folder(job, spec, modules, holding))
            _train_or_mark_failed(folders, prepared[0][0], progress)
        except KeyboardInterrupt:  # the training loop marks its own stops; these came before
            with sigint_ignored():
                close_stores(folders)
                for folder in folders:
                    mark_interrupted(folder.job.out)
            raise
    return [job.out for job in jobs]


def _train_or_mark_failed(folders: list[RunFolder], spec: EnvSpec, progress: bool) -> None:
    """`_train_in_folders`; an error marks every folder failed, with the reason."""
    try:
        _train_in_folders(folders, spec, progress)
    except Exception as error:
        close_stores(folders)
        reason = ckpt.describe_error(error) if isinstance(error, OSError) else str(error)
        for folder in folders:
            mark_failed(folder.job.out, reason)
        if isinstance(error, OSError):
            names = ", ".join(str(f.job.out) for f in folders)
            raise ckpt.RunError(f"{names}: training failed ({reason})") from error
        raise


def _check_job(job: Job) -> tuple[EnvSpec, dict]:
    """The checks of one run that touch no folder: its arguments, its environment (an unknown
    or unusable one fails before any work), its config against the environment's spec; and
    its initial modules, loaded now, so that a bad source never costs an existing run."""
    check_run_args(job.seeds, job.seed, job.resume, job.force)
    check_backends(job.log)
    config, tc = job.config, job.config.train
    spec = env_spec(config)
    config.check_for(spec)
    if tc.learning_starts >= tc.total_steps and len(tc.frozen) < spec.num_objectives:
        raise ConfigError(
            f"train.learning_starts: {tc.learning_starts} is not below train.total_steps "
            f"{tc.total_steps}, so no module would learn"
        )
    modules = {}
    if tc.init_modules and not job.resume:
        modules = initial_modules(config, job.seeds, replacing=job.out if job.force else None)
    return spec, modules


def _check_trainable_together(jobs: Sequence[Job], specs: Sequence[EnvSpec]) -> None:
    first = jobs[0]
    outs = [job.out.resolve() for job in jobs]
    if len(set(outs)) < len(outs):
        raise ConfigError("runs trained together need a run folder each")
    for job, spec in zip(jobs[1:], specs[1:], strict=True):
        if spec != specs[0] or shared_config(job.config) != shared_config(first.config):
            raise ConfigError(
                f"{job.out} and {first.out} cannot train as one program: their configs differ "
                "in more than the variant, the priorities and what the host alone uses"
            )
        if job.config.train.total_steps != first.config.train.total_steps:
            raise ConfigError(
                f"{job.out} and {first.out} cannot train as one program: train.total_steps "
                f"{job.config.train.total_steps} against {first.config.train.total_steps}"
            )
    if len(jobs) > 1 and not is_jax_env(first.config.env.id):
        raise ConfigError(
            f"{first.config.env.id} runs in the host loop, which trains one run at a time"
        )


def _start(folder: RunFolder, trainer: MemberTrainer, columns: list[str]):
    """`folder`'s training state and best params: restored from its newest checkpoint, or
    fresh (with its initial modules); its metrics.csv and run.json agree with that step."""
    tc = folder.job.config.train
    seeds = len(folder.seed_ids)
    # Committed to its device, as restored checkpoints are: fresh and resumed runs then call
    # the same compiled program.
    state = committed(trainer.init(seed_keys(folder.info["seed"], seeds)))
    if folder.store is None:
        folder.store = ckpt.CheckpointStore(folder.job.out, keep=tc.keep_checkpoints)
    # A stop waits for the restore, its fallbacks and run.json: the newest checkpoint left in
    # checkpoints/ is then the one the run stands at, which the message names.
    with stops_held():
        return _restore_or_begin(folder, state, columns)


def _restore_or_begin(folder: RunFolder, state, columns: list[str]):
    """`_start`'s part after the fresh state: the restore, or the fresh run's folder."""
    config, tc = folder.job.config, folder.job.config.train
    seeds = len(folder.seed_ids)
    restored = folder.store.restore_latest(state, state.learner.params) if folder.resuming else None
    if restored is None:  # a fresh run, or one stopped before its first checkpoint
        if tc.init_modules:
            modules = folder.modules or initial_modules(config, seeds)
            state = committed(with_modules(state, modules))
        folder.step, folder.rows = 0, []
        folder.best_score, folder.counts = [-np.inf] * seeds, [0] * seeds
        if folder.resuming:  # rows of the steps trained again are set aside, not deleted
            _truncate_metrics(folder.metrics_path, 0, columns)
        best_params = _copy(state.learner.params)  # run_chunk donates `state`
    else:
        folder.step, state, best_params, meta = restored
        folder.best_score = [float(x) for x in meta["best_score"]]
        folder.counts = [int(x) for x in meta["episodes"]]
        folder.rows = _truncate_metrics(folder.metrics_path, folder.step, columns)
    # Written once the checkpoint is restored: a resume that fails leaves the run as it was.
    ckpt.write_json_atomic(folder.job.out / "config.json", config.to_dict())
    if not folder.rows and folder.step == 0:
        ckpt.write_atomic(folder.metrics_path, _metrics_text([], columns))
    folder.info["steps_done"] = folder.step
    ckpt.write_json_atomic(folder.job.out / "run.json", folder.info)
    return state, best_params


def _members(tree, start: int, stop: int, total: int):
    """The members [start, stop) of a batch of `total` members."""
    return tree if (start, stop) == (0, total) else _take(tree, start, stop - start)


@functools.partial(jax.jit, static_argnums=(1, 2))
def _take(tree, start: int, size: int):
    return jax.tree.map(lambda x: jax.lax.slice_in_dim(x, start, start + size), tree)


def _concatenated(trees: list):
    return trees[0] if len(trees) == 1 else jax.tree.map(lambda *xs: jnp.concatenate(xs), *trees)


def _train_in_folders(
    folders: list[RunFolder], spec: EnvSpec, progress: bool, until: int | None = None
) -> None:
    """Train the held, checked folders as one batch of members to `until` steps (default:
    the end), saving, selecting and reporting each after every chunk."""
    tc = folders[0].job.config.train
    until = tc.total_steps if until is None else until
    columns = metric_columns(spec.objectives)
    bounds = np.cumsum([0] + [len(f.seed_ids) for f in folders])
    members = int(bounds[-1])
    trainers = [trainer_for(folder.job.config, members) for folder in folders]
    trainer = trainers[0]  # the same program for every folder; their init differ
    started = [_start(f, t, columns) for f, t in zip(folders, trainers, strict=True)]
    steps = {folder.step for folder in folders}
    if len(steps) > 1:  # stopped between the folders' saves: the ones behind catch up alone
        close_stores(folders)
        for folder in folders:
            if folder.step < max(steps):
                _train_in_folders([folder], spec, progress, until=max(steps))
        for folder in folders:
            folder.resuming = True
        return _train_in_folders(folders, spec, progress, until)
    step = steps.pop()
    state = trainer.place(_concatenated([s for s, _ in started]))
    best_params = trainer.place(_concatenated([b for _, b in started]))
    del started

    bar = TrainProgress(
        progress, {f.job.name: (tc.total_steps, step) for f in folders}, spec.objectives
    )
    live = []  # opened one by one: an open that fails closes those before it
    logging = any(folder.job.log for folder in folders)
    shared = shared_config(folders[0].job.config)
    interrupted = False
    last_plot, plotted_step = time.perf_counter(), None
    first_chunk_s, timed_s, timed_chunks = None, 0.0, 0
    try:
        for folder in folders:
            live.append(LiveLog(folder, folder.job.log, spec.objectives))
        while step < until:
            chunk_started = time.perf_counter()
            state, metrics = _run_chunk_checked(
                trainer, state, step, folders, bounds, tc.chunk_steps
            )
            host_metrics = jax.tree.map(np.asarray, metrics)
            # Before the state is saved (and donated to the next chunk).
            losses = np.asarray(member_losses(shared)(state)) if logging else None
            take, chunk_rows = [], []
            for folder, a, b in zip(folders, bounds[:-1], bounds[1:], strict=True):
                mine = jax.tree.map(lambda x, a=a, b=b: x[a:b], host_metrics)
                new_rows = episode_rows(mine, step, tc.num_envs, folder.seed_ids, folder.counts)
                _append_metrics(folder.metrics_path, new_rows)
                chunk_rows.append([dict(zip(columns, map(str, r), strict=True)) for r in new_rows])
                folder.rows += chunk_rows[-1]
                window = folder.job.config.train.best_window
                chosen, folder.best_score = select_best(
                    _recent_totals(folder.rows, folder.seed_ids, window), folder.best_score, window
                )
                take += list(chosen)
            step += tc.chunk_steps
            best_params = _select_seeds(jnp.asarray(take), state.learner.params, best_params)
            timing = _timing(trainer, members, tc.chunk_steps, first_chunk_s, timed_s, timed_chunks)
            with stops_held():  # a stop waits for the step's saves and run.json
                for folder, a, b in zip(folders, bounds[:-1], bounds[1:], strict=True):
                    score, counts = folder.best_score, folder.counts
                    meta = {"step": step, "best_score": score, "episodes": counts}
                    mine = _members(state, int(a), int(b), members)  # its params are part of it
                    best = _members(best_params, int(a), int(b), members)
                    folder.store.save(step, mine, mine.learner.params, best, meta)
                    folder.step = folder.info["steps_done"] = step
                    folder.info["timing"] = timing
                    ckpt.write_json_atomic(folder.job.out / "run.json", folder.info)
            elapsed = time.perf_counter() - chunk_started
            if first_chunk_s is None:
                first_chunk_s = elapsed
            else:
                timed_s, timed_chunks = timed_s + elapsed, timed_chunks + 1
            steps_per_s = tc.chunk_steps / elapsed
            for log, rows, a, b in zip(live, chunk_rows, bounds[:-1], bounds[1:], strict=True):
                log.log_chunk(step, rows, None if losses is None else losses[a:b], steps_per_s)
            for folder in folders:
                bar.advance(folder.job.name, tc.chunk_steps, steps_per_s, folder.rows)
            if time.perf_counter() - last_plot > PLOT_EVERY_S:  # a live curve for long runs
                for folder in folders:
                    _plot_curve(folder.job.out, folder.metrics_path)
                last_plot, plotted_step = time.perf_counter(), step
    except KeyboardInterrupt:
        interrupted = True
        raise
    finally:
        # After a Ctrl-C a second one does not cut short the saving of where the run stands.
        with sigint_ignored() if interrupted else contextlib.nullcontext():
            if interrupted:  # at the last complete checkpoint, info["steps_done"]
                for folder in folders:
                    folder.info["status"] = "interrupted"
                    ckpt.write_json_atomic(folder.job.out / "run.json", folder.info)
            close_stores(folders)
            for log in live:
                log.close()
            bar.close()
    timing = _timing(trainer, members, tc.chunk_steps, first_chunk_s, timed_s, timed_chunks)
    for folder in folders:
        if first_chunk_s is not None:  # a chunk trained: the last one's time counts too
            folder.info["timing"] = timing
        if step >= tc.total_steps:
            folder.info["status"] = "complete"
        ckpt.write_json_atomic(folder.job.out / "run.json", folder.info)
    if step < tc.total_steps:
        return None
    for folder in folders:
        if plotted_step != step:  # not drawn after the last chunk already
            _plot_curve(folder.job.out, folder.metrics_path)
    return None


def _timing(trainer, members, chunk_steps, first_chunk_s, timed_s, timed_chunks) -> dict:
    """run.json's `timing`, for this call of the training up to the chunk before the one just
    saved: the first chunk's wall seconds (it holds the compilation) and the environment steps
    per second of all members together over the chunks after it (saving included)."""
    rate = members * chunk_steps * timed_chunks / timed_s if timed_chunks else None
    return {
        "devices": trainer.devices,
        "members": members,
        "first_chunk_s": None if first_chunk_s is None else round(first_chunk_s, 2),
        "steps_per_s": None if rate is None else round(rate, 1),
    }


def _run_chunk_checked(trainer, state, step: int, folders, bounds, chunk_steps: int):
    """One chunk from `step`; a member whose parameters are not all finite stops the
    training before anything of the chunk is kept (the checkpoints stay good), and marks its
    folder diverged. `bounds`: where each folder's members start, and the end."""
    state, metrics = trainer.run_chunk(state, jnp.int32(step))
    finite = np.asarray(finite_seeds(state.learner.params))
    if not finite.all():
        diverged = [
            f
            for f, a, b in zip(folders, bounds[:-1], bounds[1:], strict=True)
            if not finite[a:b].all()
        ]
        for folder in diverged:
            folder.info["status"] = "diverged"
            ckpt.write_json_atomic(folder.job.out / "run.json", folder.info)
        seed_ids = [s for folder in folders for s in folder.seed_ids]
        bad = [seed_ids[i] for i in np.flatnonzero(~finite)]
        kept = f"the checkpoints up to step {step} are kept" if step else "nothing saved"
        raise ckpt.RunError(
            f"{', '.join(str(f.job.out) for f in diverged)}: training diverged: seed(s) {bad} "
            f"have non-finite parameters after step {step + chunk_steps}; {kept} (a smaller "
            "train.learning_rate may help)"
        )
    return state, metrics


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
