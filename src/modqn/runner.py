"""Host side of training: run folders, chunked jitted training, progress, metrics, checkpoints."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import functools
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

from modqn import checkpoint as ckpt
from modqn.config import (
    SEED_LIMIT,
    Config,
    ConfigError,
    EvalConfig,
    check_count,
    parse_module_sources,
)
from modqn.env.constants import OBJECTIVE_SHORT
from modqn.lock import LOCK_NAME, check_not_in_use, hold_run
from modqn.train import StepMetrics, make_train, over_seeds, seed_keys
from modqn.tree import committed, where_leading

PLOT_EVERY_S = 300.0
"""A running training redraws its curve after a chunk when this long has passed."""

METRIC_COLUMNS = (
    ["seed", "episode", "env_step"]
    + [f"ret_{o}" for o in OBJECTIVE_SHORT]
    + ["total", "length"]
    + [f"d_{o}" for o in OBJECTIVE_SHORT]
)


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
        priorities=(1, 1, 1),
        total_steps=config.train.chunk_steps,
        keep_checkpoints=1,
        best_window=1,
        init_modules=(),
    )
    init, run_chunk = _compiled(
        config.replace(train=shared_train, eval=EvalConfig(), preset="custom")
    )
    use_dv = jnp.asarray(config.train.decision_values)
    priorities = jnp.asarray(config.train.priorities, jnp.float32)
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


def prepare_run_dir(out: Path, config: Config, seeds: int, seed: int, resume: bool, force: bool):
    """Check the run folder before any work; returns whether an existing run is resumed.

    A folder that exists is never overwritten unless `force`; `resume` requires a run whose
    config matches in everything but the total number of steps.
    """
    out = Path(out)
    check_run_args(seeds, seed, resume, force)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {out} is a file, not a run folder")
    check_not_in_use(out)
    if out.exists() and any(p.name != LOCK_NAME for p in out.iterdir()):
        if resume:
            info = ckpt.read_run_info(out)
            old = ckpt.read_config(out)
            # The run's config with this call's length: everything else must match.
            same_length = old.replace(
                train=dataclasses.replace(old.train, total_steps=config.train.total_steps)
            )
            if same_length != config:
                changed = ", ".join(
                    f"{name} (the run: {a!r}, now: {b!r})"
                    for name, a, b in _differences(same_length, config)
                )
                raise ConfigError(
                    f"resuming {out}: the run was made with a different config: {changed}; "
                    "resume with the same settings (only train.total_steps may grow)"
                )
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
        raise ConfigError(f"--resume {out}: no run there to resume")
    for above in out.absolute().parents:  # the folder is created by the caller, when it starts
        if above.exists():
            if not above.is_dir():
                raise ConfigError(f"out: cannot create the folder {out} ({above} is a file)")
            break
    return False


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
    from modqn.evaluation import swap_modules

    sources = parse_module_sources(config.train.init_modules, "train.init_modules")
    for objective, source in sources.items():
        if replacing is not None and Path(source).resolve() == Path(replacing).resolve():
            raise ConfigError(
                f"train.init_modules {objective}: {source} is the run folder that --force would "
                "replace; train into another folder"
            )
    modules = ckpt.load_modules(
        sources,
        seeds,
        flag="train.init_modules",
        view=config.network.view,
        acting_on_decision_values=config.train.frozen if config.train.decision_values else (),
    )
    try:
        swap_modules(ckpt.abstract_params(config, seeds), modules)
    except ConfigError as error:
        raise ConfigError(f"train.init_modules: {error}") from error
    return modules


def with_modules(state, modules: dict):
    """A fresh training state whose online and target networks of the given objectives are
    `modules` ({objective index: params [S, ...]}); the optimiser state does not depend on
    the parameters' values (Adam's moments start at zero)."""
    from modqn.evaluation import swap_modules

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


def _is_complete(row: dict) -> bool:
    """Whether a metrics.csv row has every column, each a number."""
    if None in row or set(row) != set(METRIC_COLUMNS):
        return False
    try:
        [float(row[c]) for c in METRIC_COLUMNS]
    except (TypeError, ValueError):
        return False
    return True


def _truncate_metrics(path: Path, step: int) -> list[dict]:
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
        if not _is_complete(row):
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
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(METRIC_COLUMNS)
        writer.writerows([[r[c] for c in METRIC_COLUMNS] for r in rows])
    return rows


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
) -> Path:
    """Train `seeds` seeds of `config` in one program (`train.seed_layout`), writing the run
    folder `out`.

    A fresh run starts the modules of `train.init_modules` (online and target networks) from
    the runs named there; a resumed run continues from its own checkpoint (or, stopped before
    its first one, loads them then).
    """
    out = Path(out)
    check_run_args(seeds, seed, resume, force)
    tc = config.train
    if tc.learning_starts >= tc.total_steps and len(tc.frozen) < len(OBJECTIVE_SHORT):
        raise ConfigError(
            f"train.learning_starts: {tc.learning_starts} is not below train.total_steps "
            f"{tc.total_steps}, so no module would learn"
        )
    modules = {}
    if config.train.init_modules and not resume:
        # Loaded before the folder is touched: a bad source never costs an existing run.
        modules = initial_modules(config, seeds, replacing=out if force else None)
    resuming = prepare_run_dir(out, config, seeds, seed, resume, force)
    ckpt.make_folder(out, "out")
    with hold_run(out):
        return _train_in_folder(config, out, seeds, seed, resuming, modules, progress)


def _train_in_folder(
    config: Config,
    out: Path,
    seeds: int,
    seed: int,
    resuming: bool,
    modules: dict,
    progress: bool,
) -> Path:
    """`train_run` once its folder is checked and held: train, save, select, report."""
    tc = config.train
    seed_ids = list(range(seed, seed + seeds))
    info = {
        "format": ckpt.RUN_FORMAT,
        "version": ckpt.RUN_VERSION,
        "seeds": seed_ids,
        "seed": seed,
        "variant": "dv" if config.train.decision_values else "nodv",
        "status": "running",
        "steps_done": 0,
    }
    init, run_chunk = compiled_trainer(config)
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
        best_params = _copy(state.learner.params)  # run_chunk donates `state`
    else:
        step, state, best_params, meta = restored
        best_score = [float(x) for x in meta["best_score"]]
        counts = [int(x) for x in meta["episodes"]]
        rows = _truncate_metrics(metrics_path, step)
    # Written once the checkpoint is restored: a resume that fails leaves the run as it was.
    ckpt.write_json_atomic(out / "config.json", config.to_dict())
    if not rows and step == 0:
        with open(metrics_path, "w", newline="") as f:
            csv.writer(f).writerow(METRIC_COLUMNS)
    info["steps_done"] = step
    ckpt.write_json_atomic(out / "run.json", info)

    bar = TrainProgress(progress, {"train": (tc.total_steps, step)})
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
            with open(metrics_path, "a", newline="") as f:
                csv.writer(f).writerows(new_rows)
            rows += [dict(zip(METRIC_COLUMNS, map(str, r), strict=True)) for r in new_rows]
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


@contextlib.contextmanager
def sigint_ignored() -> Iterator[None]:
    """Ctrl-C ignored for the block (the work that follows a first one: saying where the run
    stands, closing the store); as it was after. Only the main thread can set it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _plot_curve(out: Path, metrics_path: Path) -> None:
    from modqn.plots import plot_training_curves

    plot_training_curves({out.name or "run": [metrics_path]}, out / "training_curve.png")


class TrainProgress:
    """Rich progress bars, one per labelled run, with steps/s and recent per-objective returns
    (or nothing when disabled)."""

    def __init__(self, enabled: bool, runs: dict[str, tuple[int, int]]):
        """`runs`: label -> (total steps, steps already done)."""
        self.enabled = enabled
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
            for o in OBJECTIVE_SHORT:
                parts.append(f"{o} {np.mean([float(r[f'ret_{o}']) for r in recent]):.1f}")
            parts.append(f"episodes {len(rows)}")
        self.progress.update(self.tasks[label], advance=steps, info="  ".join(parts))

    def close(self) -> None:
        if self.enabled:
            self.progress.stop()
