"""A run folder: the checks before any work (what a fresh run, `--resume` and `--force` may
find there, the edits of a resumed run's config), and the folder a training opens, holds and
marks (`open_run_folder`, `mark_failed`, `mark_interrupted`)."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import shutil
from pathlib import Path

import jax

from modqn.agent.loop import seed_keys
from modqn.config import (
    SEED_LIMIT,
    Config,
    ConfigError,
    check_count,
)
from modqn.early_stop import kept_step
from modqn.envs import EnvSpec
from modqn.host import checkpoint as ckpt
from modqn.host.job import Job
from modqn.host.lock import LOCK_NAME, check_not_in_use, hold_run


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
            edited = _edits(info, out, old)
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


def config_checksum(config: Config | dict) -> str:
    """SHA-256 of a config's JSON (keys sorted): run.json records it beside a copy of the
    config, so that an edit of config.json is seen on resume. A dict is config.json as read:
    the file an older modqn wrote may hold fields `Config.to_dict` leaves out now (Cleaner's
    options in a run on another environment), and its checksum is that of what it holds."""
    data = config if isinstance(config, dict) else config.to_dict()
    text = json.dumps(data, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()


def _recorded_config(info: dict, fallback: Config) -> Config:
    """The config run.json recorded (runs that recorded none: `fallback`)."""
    try:
        return Config.from_dict(info["config"])
    except (KeyError, TypeError, ValueError, ConfigError):
        return fallback


def _edits(info: dict, out: Path, current: Config) -> list[tuple[str, object, object]]:
    """The fields of `out`'s config.json (`current`) changed since the run wrote it: none when
    its checksum is run.json's, or run.json records none."""
    recorded = info.get("config_sha256")
    if recorded is None or recorded == config_checksum(_written(out)):
        return []
    changed = _differences(_recorded_config(info, current), current)
    return changed or [("config.json", f"checksum {recorded[:12]}", "another")]


def _written(out: Path) -> dict:
    """`out`'s config.json as JSON (`ckpt.read_config` read it as a Config already)."""
    return json.loads((out / "config.json").read_text(encoding="utf-8"))


def _said(differences: list[tuple[str, object, object]]) -> str:
    return ", ".join(f"{name} (the run: {a!r}, now: {b!r})" for name, a, b in differences)


def _check_same_state_shapes(out: Path, old: Config, new: Config, seeds: int) -> None:
    """Changes a resume takes must keep the training state's shapes (the checkpoint's)."""
    from modqn.host.runner import compiled_trainer  # the runner checks folders before it trains

    init_old, init_new = compiled_trainer(old, seeds)[0], compiled_trainer(new, seeds)[0]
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


@dataclasses.dataclass
class RunFolder:
    """One run folder being trained, and where its run stands: its job, run.json's contents,
    whether it resumes, its initial modules, its checkpoint store, and its metrics rows, best
    scores and episode counts."""

    job: Job
    info: dict
    resuming: bool
    modules: dict
    store: ckpt.CheckpointStore | None = None
    step: int = 0
    rows: list = dataclasses.field(default_factory=list)
    best_score: list = dataclasses.field(default_factory=list)
    counts: list = dataclasses.field(default_factory=list)

    @property
    def seed_ids(self) -> list[int]:
        return self.info["seeds"]

    @property
    def metrics_path(self) -> Path:
        return self.job.out / "metrics.csv"


def open_run_folder(job: Job, spec: EnvSpec, modules: dict, holding: contextlib.ExitStack):
    """Check, create and hold `job`'s folder; a fresh run's run.json and config.json are
    written first: from then on the folder is a run that --resume continues."""
    config, out = job.config, job.out
    resuming = prepare_run_dir(
        out, config, job.seeds, job.seed, job.resume, job.force, job.accept_config_changes
    )
    ckpt.make_folder(out, "out")
    info = {
        "format": ckpt.RUN_FORMAT,
        "version": ckpt.RUN_VERSION,
        "seeds": list(range(job.seed, job.seed + job.seeds)),
        "seed": job.seed,
        "variant": "dv" if config.train.decision_values else "nodv",
        "status": "running",
        "steps_done": 0,
        "config_sha256": config_checksum(config),  # of config.json, with this copy of it
        "config": config.to_dict(),
        "env": spec.to_dict(),
    }
    holding.enter_context(hold_run(out))
    if not resuming:
        ckpt.write_json_atomic(out / "run.json", info)
        ckpt.write_json_atomic(out / "config.json", config.to_dict())
    return RunFolder(job, info, resuming, modules)


def mark_failed(out: Path, reason: str) -> None:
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


def mark_interrupted(out: Path) -> None:
    """run.json says `interrupted` at the step of the newest complete checkpoint (the one a
    resume that set damaged ones aside fell back to), for a run stopped before its training
    loop (compiling, resuming) that run.json says is running; a resume stopped before it
    began leaves run.json as it was."""
    try:
        info = ckpt.read_run_info(out, check_seeds=False)
    except ckpt.RunError:
        return
    if info.get("status") != "running":
        return
    with contextlib.suppress(OSError):
        marked = {"status": "interrupted", "steps_done": kept_step(out)}
        ckpt.write_json_atomic(out / "run.json", info | marked)


def close_stores(folders: list[RunFolder]) -> None:
    for folder in folders:
        if folder.store is not None:
            folder.store.close()
            folder.store = None
