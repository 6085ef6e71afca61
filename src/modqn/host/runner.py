"""Host side of training: run folders, chunked jitted training, progress, metrics, checkpoints."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
import hashlib
import io
import json
import os
import shutil
import signal
import threading
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.loop import StepMetrics, make_train, over_seeds, seed_keys
from modqn.config import (
    SEED_LIMIT,
    Config,
    ConfigError,
    EvalConfig,
    check_count,
    parse_module_sources,
)
from modqn.envs import EnvSpec, is_jax_env
from modqn.envs import make as make_env
from modqn.host import checkpoint as ckpt
from modqn.host.lock import LOCK_NAME, check_not_in_use, hold_run
from modqn.tree import committed, where_leading

PLOT_EVERY_S = 300.0
"""A running training redraws its curve after a chunk when this long has passed."""


def metric_columns(objectives: tuple[str, ...]) -> list[str]:
    """metrics.csv's columns: each objective's return and mean decision value per episode."""
    return (
        ["seed", "episode", "env_step"]
        + [f"ret_{o}" for o in objectives]
        + ["total", "length"]
        + [f"d_{o}" for o in objectives]
    )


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


def check_run_args(seeds: int, seed: int, resume: bool, force: bool) -> None:
    """The checks of a training call that need no files."""
    check_count(seeds, "seeds")
    if seed < 0 or seed + seeds > SEED_LIMIT:
        raise ConfigError(
            f"seed: the seeds must lie in [0, 2**32), got {seed} to {seed + seeds - 1}"
        )
    if resume and force:
        raise ConfigError("--resume and --force: choose one")


def prepare_run_dir(
    out: Path,
    config: Config,
    seeds: int,
    seed: int,
    resume: bool,
    force: bool,
    accept_config_changes: bool = False,
):
    """Check the run folder before any work; returns whether an existing run is resumed.

    A folder that exists is never overwritten unless `force`; `resume` requires a run whose
    config matches in everything but the total number of steps, and whose config.json is as
    the run wrote it (its checksum in run.json), unless `accept_config_changes`: then any
    change that keeps the shapes of the training state is taken.
    """
    out = Path(out)
    check_run_args(seeds, seed, resume, force)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {out} is a file, not a run folder")
    check_not_in_use(out)
    if out.exists() and not _only_leftovers(out):
        if resume:
            info = ckpt.read_run_info(out)
            old = ckpt.read_config(out)
            # The run's config with this call's length: everything else must match.
            same_length = old.replace(
                train=dataclasses.replace(old.train, total_steps=config.train.total_steps)
            )
            edited = _edits(info, old)
            if edited and not accept_config_changes:
                raise ConfigError(
                    f"resuming {out}: {out / 'config.json'} was edited since the run wrote it: "
                    f"{_said(edited)}; pass --accept-config-changes to resume with the edit, "
                    "or undo it"
                )
            if same_length != config and not accept_config_changes:
                raise ConfigError(
                    f"resuming {out}: the run was made with a different config: "
                    f"{_said(_differences(same_length, config))}; resume with the same settings "
                    "(only train.total_steps may grow), or pass --accept-config-changes"
                )
            if accept_config_changes and (edited or same_length != config):
                _check_same_state_shapes(out, _recorded_config(info, old), config, seeds)
            if len(info["seeds"]) != seeds or info["seed"] != seed:
                raise ConfigError(
                    f"resuming {out}: the run has seeds {info['seeds']} (base {info['seed']}), "
                    f"not {seeds} seeds from base {seed}"
                )
            done = int(info.get("steps_done", 0))
            if config.train.total_steps < done:
                raise ConfigError(
                    f"resuming {out}: train.total_steps {config.train.total_steps} is below the "
                    f"{done} steps the run has done (it may only grow)"
                )
            _check_checkpoints_kept(out, done)
            return True
        if not force:
            raise ConfigError(
                f"out: {out} already exists and is not empty; pass --resume to continue it "
                "or --force to replace it"
            )
        if not (out / "run.json").exists():
            raise ConfigError(
                f"--force {out}: the folder is not a modqn run; refusing to delete it"
            )
        ckpt.read_run_info(out, check_seeds=False)  # a run, even one whose seeds are damaged
        with hold_run(out):  # emptied under its lock, which stays: no one trains there meanwhile
            for path in out.iterdir():
                if path.name == LOCK_NAME:
                    continue
                if path.is_dir() and not path.is_symlink():
                    shutil.rmtree(path)
                else:
                    path.unlink()
    elif resume:
        if out.exists():
            raise ConfigError(
                f"--resume {out}: nothing of a run was saved there (a start that failed); "
                "start it again without --resume"
            )
        raise ConfigError(f"--resume {out}: no run there to resume")
    for above in out.absolute().parents:  # the folder is created by the caller, when it starts
        if above.exists():
            if not above.is_dir():
                raise ConfigError(f"out: cannot create the folder {out} ({above} is a file)")
            break
    return False


def config_checksum(config: Config) -> str:
    """SHA-256 of a config's JSON (keys sorted): run.json records it beside a copy of the
    config, so that an edit of config.json is seen on resume."""
    text = json.dumps(config.to_dict(), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _recorded_config(info: dict, fallback: Config) -> Config:
    """The config run.json recorded (runs that recorded none: `fallback`)."""
    try:
        return Config.from_dict(info["config"])
    except (KeyError, TypeError, ValueError, ConfigError):
        return fallback


def _edits(info: dict, current: Config) -> list[tuple[str, object, object]]:
    """The fields of config.json (`current`) changed since the run wrote it: none when its
    checksum is run.json's, or run.json records none."""
    recorded = info.get("config_sha256")
    if recorded is None or recorded == config_checksum(current):
        return []
    changed = _differences(_recorded_config(info, current), current)
    return changed or [("config.json", f"checksum {recorded[:12]}", "another")]


def _said(differences: list[tuple[str, object, object]]) -> str:
    return ", ".join(f"{name} (the run: {a!r}, now: {b!r})" for name, a, b in differences)


def _check_same_state_shapes(out: Path, old: Config, new: Config, seeds: int) -> None:
    """Changes a resume takes must keep the training state's shapes (the checkpoint's)."""
    init_old, init_new = compiled_trainer(old)[0], compiled_trainer(new)[0]
    keys = jax.eval_shape(lambda: seed_keys(0, seeds))
    a, b = jax.eval_shape(init_old, keys), jax.eval_shape(init_new, keys)
    if jax.tree.structure(a) != jax.tree.structure(b) or any(
        (x.shape, x.dtype) != (y.shape, y.dtype)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    ):
        raise ConfigError(
            f"resuming {out}: the changes {_said(_differences(old, new))} change the shapes of "
            "the training state, so its checkpoints cannot be resumed with them; train a new "
            "run instead"
        )


def _only_leftovers(folder: Path) -> bool:
    """Whether `folder` holds nothing but what a start that failed before writing run.json
    leaves: the lock, temporary files of atomic writes (.NAME.tmp) and empty folders. Such a
    folder is started in as if it were empty."""
    for path in folder.iterdir():
        if path.name == LOCK_NAME or (path.name.startswith(".") and path.name.endswith(".tmp")):
            continue
        if path.is_dir() and not path.is_symlink() and _only_leftovers(path):
            continue
        return False
    return True


def _check_checkpoints_kept(out: Path, done: int) -> None:
    """A run whose run.json says steps were done must still have a periodic checkpoint:
    resuming without one would start again from step 0 over the run's metrics and best
    params. (A damaged checkpoint is there: the restore falls back past it, or says so.)"""
    folder = out / "checkpoints"
    if done == 0:
        return
    if folder.is_dir() and any(p.name.isdigit() for p in folder.iterdir()):
        return
    missing = f"{folder} is missing" if not folder.exists() else f"{folder} holds no checkpoint"
    raise ckpt.RunError(
        f"resuming {out}: run.json says {done} steps were done, but {missing}; nothing was "
        f"changed. Put the checkpoints back to resume, or train again from step 0 with "
        f"--force --out {out} (which replaces the run; move the folder away first to keep it)"
    )


def _differences(a: Config, b: Config) -> list[tuple[str, object, object]]:
    """(dotted field name, value in a, value in b) for every field where two configs differ."""
    flat_a, flat_b = _flatten(a.to_dict()), _flatten(b.to_dict())
    return [
        (k, flat_a.get(k), flat_b.get(k)) for k in flat_a | flat_b if flat_a.get(k) != flat_b.get(k)
    ]


def _flatten(data: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in data.items():
        if isinstance(value, dict):
            flat |= _flatten(value, f"{prefix}{key}.")
        else:
            flat[f"{prefix}{key}"] = value
    return flat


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


def episode_rows(metrics: StepMetrics, t0: int, num_envs: int, seeds: list[int], counts: list[int]):
    """CSV rows of the episodes finished in one chunk ([S, T, N] metrics from the device)."""
    done = np.asarray(metrics.done)
    rets = np.asarray(metrics.episode_return)
    lengths = np.asarray(metrics.episode_length)
    dvs = np.asarray(metrics.mean_decision_value)
    rows = []
    for s, seed in enumerate(seeds):
        for t_index, env_index in zip(*np.nonzero(done[s]), strict=True):
            counts[s] += 1
            ret = rets[s, t_index, env_index]
            rows.append(
                [seed, counts[s], t0 + (t_index + 1) * num_envs]
                + [round(float(r), 4) for r in ret]
                + [round(float(ret.sum()), 4), int(lengths[s, t_index, env_index])]
                + [round(float(d), 4) for d in dvs[s, t_index, env_index]]
            )
    return rows


def read_metrics(path: Path) -> list[dict]:
    if not Path(path).exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _is_complete(row: dict, columns: list[str]) -> bool:
    """Whether a metrics.csv row has every column, each a number."""
    if None in row or set(row) != set(columns):
        return False
    try:
        [float(row[c]) for c in columns]
    except (TypeError, ValueError):
        return False
    return True


def _truncate_metrics(path: Path, step: int, columns: list[str]) -> list[dict]:
    """Drop rows written after the checkpoint being resumed (they will be replayed). A last row
    cut short (the process stopped while writing it: rows are written before the chunk's
    checkpoint) is dropped, and said; a malformed row before it is an error naming its line."""
    if not Path(path).exists():
        if step > 0:
            warnings.warn(
                f"{path} is missing: a new one begins, with the episodes from step {step} on",
                ckpt.RunWarning,
                stacklevel=3,
            )
        rows = []
    else:
        rows = read_metrics(path)
    for index, row in enumerate(rows):
        if not _is_complete(row, columns):
            line = index + 2  # after the header, counted from 1
            if index < len(rows) - 1:
                raise ckpt.RunError(f"{path}: line {line} is malformed; mend or remove it")
            warnings.warn(
                f"{path}: its last line ({line}) is cut short and dropped",
                ckpt.RunWarning,
                stacklevel=3,
            )
            rows = rows[:index]
    rows = [r for r in rows if int(r["env_step"]) <= step]
    text = _metrics_text(rows, columns)
    if Path(path).exists():
        original = Path(path).read_bytes()
        if original != text:  # rows past the checkpoint, or a cut line: kept, not deleted
            aside = _set_aside_path(Path(path).parent, "metrics", ".csv")
            ckpt.write_atomic(aside, original)
            warnings.warn(
                f"resuming from step {step}: {path} as it was (with rows past that step, "
                f"which training writes again, or a line cut short) is moved to {aside}",
                ckpt.RunWarning,
                stacklevel=3,
            )
    ckpt.write_atomic(path, text)
    return rows


def _metrics_text(rows: list[dict], columns: list[str]) -> bytes:
    """metrics.csv's bytes: the header and `rows` (dicts of `columns`)."""
    buffer = io.StringIO(newline="")
    writer = csv.writer(buffer)
    writer.writerow(columns)
    writer.writerows([[r[c] for c in columns] for r in rows])
    return buffer.getvalue().encode()


def _set_aside_path(run_dir: Path, stem: str, suffix: str) -> Path:
    """A new path in `run_dir/set_aside` for a file set aside: `stem` + `suffix`, or with
    .1, .2, ... before the suffix when an earlier resume set one aside already."""
    folder = ckpt.make_folder(run_dir / "set_aside", "set_aside")
    target, n = folder / f"{stem}{suffix}", 1
    while target.exists():
        target, n = folder / f"{stem}.{n}{suffix}", n + 1
    return target


def _append_metrics(path: Path, rows: list[list]) -> None:
    """Append rows to metrics.csv, flushed to disk before the chunk's checkpoint is saved. A
    crash while appending can cut the last line short only; a resume drops it (and sets the
    file as it was aside)."""
    with open(path, "a", newline="") as f:
        csv.writer(f).writerows(rows)
        f.flush()
        os.fsync(f.fileno())


def select_best(recent: list[list[float]], best_score: list[float], window: int):
    """The reference's model selection, per seed: keep params whose mean total over the last
    `window` episodes beats the best so far. Until a seed has played `window` episodes its
    latest params stand in. Returns (which seeds take the current params, new best scores)."""
    take, scores = [], []
    for totals, best in zip(recent, best_score, strict=True):
        full = len(totals) >= window
        better = full and float(np.mean(totals)) > best
        take.append(better or not full)
        scores.append(float(np.mean(totals)) if better else best)
    return np.array(take), scores


def _recent_totals(rows: list[dict], seeds: list[int], window: int) -> list[list[float]]:
    return [[float(r["total"]) for r in rows if int(r["seed"]) == s][-window:] for s in seeds]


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


STOP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)
"""The signals that stop a command as Ctrl-C does (those the platform has)."""


class Stopped(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where the signal arrives: it takes Ctrl-C's path (the last
    complete checkpoint kept, the run marked interrupted)."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_stopped(signum, frame) -> None:
    raise Stopped(signum)


@contextlib.contextmanager
def stopping_on_signals() -> Iterator[None]:
    """For the block, SIGTERM and SIGHUP raise `Stopped` and SIGINT raises KeyboardInterrupt,
    also in a process started with SIGINT ignored (a background job of a shell script, which
    `kill -INT` should still stop); the handlers are as they were after. Only the main thread
    can set them: elsewhere the block runs as it is."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    for signum in STOP_SIGNALS:
        handler = signal.default_int_handler if signum == signal.SIGINT else _raise_stopped
        previous[signum] = signal.signal(signum, handler)
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """Ctrl-C (and SIGTERM, SIGHUP) ignored for the block (the work that follows a first one:
    saying where the run stands, closing the store); as it was after. Only the main thread
    can set it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {signum: signal.signal(signum, signal.SIG_IGN) for signum in STOP_SIGNALS}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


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


class TrainProgress:
    """Rich progress bars, one per labelled run, with steps/s and recent per-objective returns
    (or nothing when disabled)."""

    def __init__(
        self, enabled: bool, runs: dict[str, tuple[int, int]], objectives: tuple[str, ...] = ()
    ):
        """`runs`: label -> (total steps, steps already done); `objectives`: the short names
        whose recent returns the bar shows."""
        self.enabled, self.objectives = enabled, objectives
        if not enabled:
            return
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeRemainingColumn(),
            TextColumn("{task.fields[info]}"),
        )
        self.progress.start()
        self.tasks = {
            label: self.progress.add_task(label, total=total, completed=done, info="compiling")
            for label, (total, done) in runs.items()
        }

    def advance(self, label: str, steps: int, steps_per_s: float, rows: list[dict]) -> None:
        if not self.enabled:
            return
        recent = rows[-20:]
        parts = [f"{steps_per_s:,.0f} steps/s"]
        if recent:
            for o in self.objectives:
                parts.append(f"{o} {np.mean([float(r[f'ret_{o}']) for r in recent]):.1f}")
            parts.append(f"episodes {len(rows)}")
        self.progress.update(self.tasks[label], advance=steps, info="  ".join(parts))

    def close(self) -> None:
        if self.enabled:
            self.progress.stop()
