"""Run folders and Orbax checkpoints: atomic periodic saves, the best model, resuming, loading.

A run folder holds:
  run.json            what the folder is (format marker, seeds, variant, progress, and the
                      environment's spec, `modqn.envs.EnvSpec`)
  config.json         the full Config
  checkpoints/<step>  periodic checkpoints (training state, params, host metadata); the last few
  best/<step>         per-seed best params by mean recent total reward (the reference's selection)
  set_aside/          checkpoints a resume stepped back past: damaged ones, and best params
                      newer than the step resumed from (training saves those steps again)
  metrics.csv         one row per finished training episode
  orbax.log           Orbax's warnings and errors of a failed save, if one failed
  .lock               held by the process training the run (`modqn.host.lock`)
  training_curve.png  smoothed total reward over episodes

Orbax writes each checkpoint into a temporary folder and renames it when complete, so an
interrupted save never touches the previous checkpoint; a checkpoint that fails to restore is
reported by path and the previous one is used instead.

Trees are saved packed (`modqn.host.packed`: one flat array per dtype, with checksums that a
restore compares), their largest leaves apart (items large_state and large_params). The
unpacked format (items `state` and `params` instead of `packed_state` and `packed_params`),
and checkpoints without checksums, restore too.
"""

from __future__ import annotations

import contextlib
import functools
import json
import logging
import os
import sys
import warnings
from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import jax
import orbax.checkpoint as ocp

from modqn.config import Config, ConfigError, check_objectives
from modqn.envs import EnvSpec, EnvSpecError, check_same_learner_view
from modqn.host.orbax_log import orbax_log_kept
from modqn.host.packed import (
    LEAF,
    checksums,
    pack_tree,
    packed_like,
    unpack_tree,
    verify_checksums,
)
from modqn.host.signals import stops_held
from modqn.tree import device_of

RUN_FORMAT = "modqn-run"
RUN_VERSION = 1


class RunError(ValueError):
    """A run folder is missing, foreign, incomplete or damaged; the message names the path."""


class RunWarning(UserWarning):
    """A run folder needed a fallback: a damaged checkpoint skipped, best params standing in,
    checkpoints set aside. The message names the path."""


@dataclass(frozen=True)
class Run:
    """A trained run loaded for evaluation: params carry a leading seed axis [S, ...]."""

    path: Path
    config: Config
    seeds: tuple[int, ...]
    params: Any
    which: str
    status: str = "complete"  # run.json's: running, interrupted, diverged or complete
    spec: EnvSpec | None = None  # the environment it was trained on

    @property
    def variant(self) -> str:
        return "dv" if self.config.train.decision_values else "nodv"


def write_atomic(path: Path, data: bytes) -> None:
    """Write `data` to `path` so that a crash at any moment leaves either the old file or the
    new one: a temporary file beside it, flushed to disk (fsync), then renamed over it, and the
    folder synced so that the rename survives a power cut. A failed write leaves no temporary
    file behind."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _sync_folder(path.parent)


def _sync_folder(folder: Path) -> None:
    """fsync a folder (its entries: a rename), where the platform allows it."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:  # some file systems and platforms cannot sync a folder
        pass
    finally:
        os.close(fd)


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON atomically (`write_atomic`)."""
    write_atomic(path, json.dumps(data, indent=2).encode())


def make_folder(path: Path, what: str) -> Path:
    """Create folder `path` (and its parents), or a ConfigError naming `what` and the path."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(
            f"{what}: cannot create the folder {path} ({path} is a file, not a folder)"
        )
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise ConfigError(f"{what}: cannot create the folder {path} ({error.strerror})") from error
    return path


def make_file_folder(path: Path, what: str, create: bool = True) -> Path:
    """Check that file `path` can be written before the work that makes it: not a folder, its
    folder created (`make_folder`; without `create`, a missing folder is refused), and a file
    there can be opened for writing (one that was not there is removed again). A ConfigError
    names `what` and the path."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{what}: {path} is a folder, not a file name")
    if create:
        make_folder(path.parent, what)
    elif path.parent.exists() and not path.parent.is_dir():
        raise ConfigError(f"{what}: {path.parent} is a file, not a folder")
    elif not path.parent.is_dir():
        raise ConfigError(f"{what}: the folder {path.parent} does not exist")
    existed = path.exists()
    try:
        with open(path, "ab"):  # appends nothing: an existing file is left as it is
            pass
    except OSError as error:
        raise ConfigError(f"{what}: cannot write {path} ({error.strerror})") from error
    if not existed:
        path.unlink()
    return path


def read_run_info(path: Path, check_seeds: bool = True) -> dict:
    """run.json of a run folder, or a RunError saying why the folder is not a run (or, with
    `check_seeds`, why its seeds cannot be read)."""
    path = Path(path)
    if not path.exists():
        raise RunError(f"{path}: no such run folder")
    if not path.is_dir():
        raise RunError(f"{path}: not a folder")
    info_path = path / "run.json"
    if not info_path.exists():
        raise RunError(f"{path}: not a modqn run folder (no run.json)")
    try:
        info = json.loads(info_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as error:  # JSONDecodeError and UnicodeDecodeError among them
        raise RunError(f"{info_path}: unreadable ({describe_error(error)})") from error
    if not isinstance(info, dict):
        raise RunError(f"{info_path}: unreadable (not a JSON object)")
    if info.get("format") != RUN_FORMAT:
        raise RunError(f"{info_path}: not a modqn run (format {info.get('format')!r})")
    seeds = info.get("seeds")
    readable = isinstance(seeds, list) and seeds and all(type(seed) is int for seed in seeds)
    if check_seeds and not readable:
        raise RunError(f"{info_path}: 'seeds' must be a non-empty list of integers, got {seeds!r}")
    if readable:
        info.setdefault("seed", seeds[0])  # the first seed, also for runs that do not say it
    return info


def read_config(path: Path) -> Config:
    config_path = Path(path) / "config.json"
    try:
        return Config.from_dict(json.loads(config_path.read_text(encoding="utf-8")))
    except (OSError, ValueError, ConfigError) as error:
        why = error if isinstance(error, ConfigError) else describe_error(error)
        raise RunError(f"{config_path}: cannot read the run's config ({why})") from error


def describe_error(error: BaseException) -> str:
    """One line for what went wrong reading or writing a file: the operating system's words
    for an OSError anywhere in the chain of causes (No space left on device, Permission
    denied), 'not UTF-8' for undecodable bytes, else the error's type and first line."""
    seen = set()
    cause: BaseException | None = error
    while cause is not None and id(cause) not in seen:
        seen.add(id(cause))
        if isinstance(cause, OSError) and cause.strerror:
            where = f" ({cause.filename})" if cause.filename else ""
            return f"{cause.strerror}{where}"
        if isinstance(cause, UnicodeDecodeError):
            return f"not UTF-8: byte {cause.object[cause.start]:#04x} at position {cause.start}"
        cause = cause.__cause__ or cause.__context__
    text = str(error).strip().splitlines()
    return f"{type(error).__name__}: {text[0]}" if text else type(error).__name__


def _manager(directory: Path, keep: int, read_only: bool = False) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(
        max_to_keep=None if read_only else keep,  # (others would be reset, with a warning)
        save_interval_steps=0 if read_only else 1,
        create=not read_only,
        enable_async_checkpointing=False,
        cleanup_tmp_directories=not read_only,
        read_only=read_only,
    )
    if not read_only:
        return ocp.CheckpointManager(directory.absolute(), options=options)
    absl_logger = logging.getLogger("absl")  # Orbax warns about every read-only manager
    level = absl_logger.level
    absl_logger.setLevel(logging.ERROR)
    try:
        return ocp.CheckpointManager(directory.absolute(), options=options)
    finally:
        absl_logger.setLevel(level)


def _abstract(tree):
    return jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)


def _ignore_closed_event_loop() -> None:
    """Drop the "Event loop is closed" errors a failed Orbax restore leaves behind: its
    pending reads finish after its event loop has closed, and Python would print each as an
    unraisable exception's traceback after the damage was already reported in one line."""
    previous = sys.unraisablehook
    if getattr(previous, "modqn_quiet", False):
        return

    def hook(unraisable) -> None:
        error = unraisable.exc_value
        if not (isinstance(error, RuntimeError) and str(error) == "Event loop is closed"):
            previous(unraisable)

    hook.modqn_quiet = True
    sys.unraisablehook = hook


CHECKSUMS = "checksums"
"""The meta key of the packed arrays' checksums: {item: {array name: CRC-32}}."""


LARGE_LEAF_BYTES = 1 << 24
"""A leaf of this many bytes or more (the replay memory's observations) is saved apart, as
its own array, without the copy that packing it with the others would make."""


def _as_items(name: str, packed: dict) -> dict[str, dict]:
    """`pack_tree`'s arrays (or `packed_like`'s structs) of a tree as its checkpoint items:
    packed_<name>, the per-dtype arrays, and, where there are any, large_<name>, the leaves
    packed apart."""
    large = {key: array for key, array in packed.items() if key.startswith(LEAF)}
    small = {key: array for key, array in packed.items() if key not in large}
    return {f"packed_{name}": small} | ({f"large_{name}": large} if large else {})


def _items(name: str, tree) -> dict[str, dict]:
    """A tree's checkpoint items, its leaves of LARGE_LEAF_BYTES or more apart."""
    return _as_items(name, pack_tree(tree, LARGE_LEAF_BYTES))


def _save_args(items: dict[str, dict], meta: dict) -> ocp.args.Composite:
    sums = {item: checksums(packed) for item, packed in items.items()}
    saves = {item: ocp.args.StandardSave(packed) for item, packed in items.items()}
    return ocp.args.Composite(**saves, meta=ocp.args.JsonSave({**meta, CHECKSUMS: sums}))


class CheckpointStore:
    """Periodic and best checkpoints of one run folder."""

    def __init__(self, run_dir: Path, keep: int = 3, read_only: bool = False):
        self.run_dir = Path(run_dir)
        self.read_only = read_only
        self.periodic = _manager(self.run_dir / "checkpoints", keep, read_only)
        # One more than the periodic ones: a resume that falls back past a damaged checkpoint
        # needs the best params saved with the one it falls back to, also when the run stopped
        # between the two saves of a step (the best params are saved first).
        self.best = _manager(self.run_dir / "best", keep + 1, read_only)

    def save(self, step: int, state, params, best_params, meta: dict) -> None:
        """Save the training state and the best params at `step` (both atomic), each packed
        array with its checksum in the checkpoint's meta."""
        best = _items("params", best_params)
        periodic = _items("state", state) | _items("params", params)
        for manager, items in ((self.best, best), (self.periodic, periodic)):
            self._save(manager, step, items, meta)

    def _save(self, manager, step: int, items: dict[str, dict], meta: dict) -> None:
        """One of a step's two saves; a failure is one RunError naming the folder and the
        cause, and Orbax's log of it goes to orbax.log in the run folder (`orbax_log_kept`)."""
        try:
            with stops_held(), orbax_log_kept(self.run_dir):  # Orbax's event loop runs to its end
                manager.save(step, args=_save_args(items, meta), force=True)
        except Exception as error:  # noqa: BLE001 - Orbax's, the file system's: one line
            folder = Path(manager.directory) / str(step)
            raise RunError(
                f"{folder}: saving the checkpoint failed ({describe_error(error)}); the "
                "checkpoints before it are kept"
            ) from error

    def _restore(self, manager, step: int, trees: dict[str, Any], meta: bool = False) -> dict:
        """The items `trees` names ({'state' or 'params': a tree like it}) of checkpoint
        `step`, packed or (the unpacked format) not; with `meta`, its meta
        (without the checksums, which are compared here: ChecksumError if they differ)."""
        folder = Path(manager.directory) / str(step)
        unpacked = {name: (folder / name).exists() for name in trees}
        large_bytes = {
            name: LARGE_LEAF_BYTES if (folder / f"large_{name}").exists() else None
            for name in trees
        }  # without a large_<name> item, every leaf is packed (no leaf is that large, or the
        # checkpoint was written before leaves were saved apart)
        args = {}
        for name, like in trees.items():
            if unpacked[name]:
                args[name] = ocp.args.StandardRestore(_abstract(like))
                continue
            for item, structs in _as_items(name, packed_like(like, large_bytes[name])).items():
                args[item] = ocp.args.StandardRestore(structs)
        args["meta"] = ocp.args.JsonRestore()
        with stops_held():  # Orbax's event loop runs to its end
            restored = manager.restore(step, args=ocp.args.Composite(**args))
        saved_meta = dict(restored["meta"])
        sums = saved_meta.pop(CHECKSUMS, {})  # the unchecksummed format has none
        out = {}
        for name, like in trees.items():
            if unpacked[name]:
                out[name] = restored[name]
                continue
            arrays = {}
            for item in (f"packed_{name}", f"large_{name}"):
                if item in args:
                    verify_checksums(restored[item], sums.get(item, {}), str(folder / item))
                    arrays |= dict(restored[item])
            out[name] = unpack_tree(arrays, like, device_of(like), large_bytes[name])
        return out | ({"meta": saved_meta} if meta else {})

    def steps(self) -> list[int]:
        return sorted(self.periodic.all_steps())

    def restore_latest(self, state_like, params_like) -> tuple[int, Any, Any, dict] | None:
        """(step, state, best_params, meta) of the newest checkpoint that restores.

        A damaged checkpoint is reported (with its path) and the one before it is tried; what
        lies past the one resumed from is moved to `set_aside/` (unless read-only). Without
        best params up to that step (runs written by versions that kept only the newest), that
        checkpoint's own params stand in for them and model selection starts again, with a
        warning. Returns None when there is no checkpoint (best params saved by a run stopped
        during its first save are set aside then: training saves that step again); raises
        RunError when every one is damaged (starting afresh would replace the run's metrics).
        """
        steps = self.steps()
        for step in reversed(steps):
            try:
                restored = self._restore(self.periodic, step, {"state": state_like}, meta=True)
                meta = restored["meta"]
                best = self._restore_best(step, params_like)
                stand_in = best is None
                if stand_in:
                    best = self._restore(self.periodic, step, {"params": params_like})["params"]
                    meta["best_score"] = [-float("inf")] * len(meta["best_score"])
            except Exception as error:  # noqa: BLE001 - any failure means this step is unusable
                _ignore_closed_event_loop()
                warnings.warn(
                    f"checkpoint {self.run_dir / 'checkpoints' / str(step)} is damaged "
                    f"({type(error).__name__}: {error}); trying the one before it, if any",
                    RunWarning,
                    stacklevel=2,
                )
                continue
            if not self.read_only:
                self._set_aside_after(step)
                if stand_in and not any(s <= step for s in self.best.all_steps()):
                    # best/ lost: written again, so that a complete run still has best params
                    self._save(self.best, step, _items("params", best), meta)
            return step, restored["state"], best, meta
        if steps:
            raise RunError(
                f"{self.run_dir / 'checkpoints'}: every checkpoint is damaged ({steps}); "
                "--force trains the run again from the start"
            )
        if not self.read_only:  # stopped during its first save: best params, no state
            self._set_aside_after(0)
        return None

    def _set_aside_after(self, step: int) -> None:
        """Move the periodic and best checkpoints newer than `step` into `set_aside/`, kept
        for inspection: training saves those steps again."""
        moved = []
        for name, manager in (("checkpoints", self.periodic), ("best", self.best)):
            for newer in sorted(s for s in manager.all_steps() if s > step):
                target = self.run_dir / "set_aside" / name / str(newer)
                suffix = 1
                while target.exists():  # an earlier resume's: keep both
                    target = target.with_name(f"{newer}.{suffix}")
                    suffix += 1
                target.parent.mkdir(parents=True, exist_ok=True)
                (self.run_dir / name / str(newer)).rename(target)
                moved.append(f"{name}/{newer}")
        if moved:
            warnings.warn(
                f"resuming from step {step}: moved {', '.join(moved)} to "
                f"{self.run_dir / 'set_aside'}",
                RunWarning,
                stacklevel=3,
            )
            self.periodic.reload()
            self.best.reload()

    def _restore_best(self, step: int, params_like):
        """The newest best params saved at or before `step`, or None (said) if there are none
        or they are damaged: the checkpoint's own params then stand in for them."""
        best_steps = [s for s in self.best.all_steps() if s <= step]
        folder = self.run_dir / "best"
        why = f"{folder} has no best params up to step {step}"
        if not self.read_only:  # restore_latest saves the stand-in
            why += f" (written again as {folder / str(step)})"
        if best_steps:
            try:
                return self._restore(self.best, max(best_steps), {"params": params_like})["params"]
            except Exception as error:  # noqa: BLE001 - the periodic checkpoint is still good
                _ignore_closed_event_loop()
                why = (
                    f"best params {folder / str(max(best_steps))} are damaged "
                    f"({type(error).__name__}: {error})"
                )
        warnings.warn(
            f"{why}; the params of checkpoint {step} stand in, and model selection starts again",
            RunWarning,
            stacklevel=3,
        )
        return None

    def restore_params(self, which: Literal["best", "last"], params_like):
        """The best or the newest params, falling back past damaged checkpoints."""
        manager = self.best if which == "best" else self.periodic
        folder = self.run_dir / ("best" if which == "best" else "checkpoints")
        steps = sorted(manager.all_steps())
        if not steps:
            if which == "best" and self.periodic.all_steps():
                raise RunError(
                    f"{folder}: no best params (the folder is missing or empty); the run's "
                    "last checkpoint is there: --which last"
                )
            raise RunError(f"{folder}: no checkpoint yet (has the run saved anything?)")
        for step in reversed(steps):
            try:
                params = self._restore(manager, step, {"params": params_like})["params"]
            except Exception as error:  # noqa: BLE001
                _ignore_closed_event_loop()
                warnings.warn(
                    f"checkpoint {folder / str(step)} is damaged ({type(error).__name__}: "
                    f"{error}); falling back to the previous one",
                    RunWarning,
                    stacklevel=2,
                )
                continue
            return step, params
        raise RunError(f"{folder}: every checkpoint is damaged")

    def close(self) -> None:
        self.periodic.close()
        self.best.close()


def abstract_params(config: Config, num_seeds: int, spec: EnvSpec):
    """Shape-and-dtype tree of a run's params with a leading seed axis, without computing them
    (traced once per network config, environment spec and number of seeds; each call gets its
    own containers)."""
    return jax.tree.map(lambda leaf: leaf, _abstract_params(config.network, num_seeds, spec))


def run_spec(info: dict, config: Config, path: Path) -> EnvSpec:
    """The environment spec run.json records; a run that records none was trained on the
    JAX environment its config names, whose spec is rebuilt."""
    if "env" in info:
        try:
            return EnvSpec.from_dict(info["env"])
        except (EnvSpecError, TypeError) as error:
            raise RunError(f"{path / 'run.json'}: unreadable environment spec ({error})") from error
    from modqn.envs import make

    try:
        return make(config.env).spec
    except EnvSpecError as error:
        raise RunError(f"{path}: no environment spec in run.json ({error})") from error


@functools.lru_cache(maxsize=32)
def _abstract_params(network_config, num_seeds: int, spec: EnvSpec):
    from modqn.agent.networks import make_network

    network = make_network(network_config, spec)
    keys = jax.random.split(jax.random.PRNGKey(0), num_seeds)
    return jax.eval_shape(jax.vmap(network.init), keys)


def load_run(run_dir: Path | str, which: Literal["best", "last"] = "best") -> Run:
    """Load a trained run's config and params (leading seed axis) for evaluation or play."""
    if which not in ("best", "last"):
        raise RunError(f"which: expected 'best' or 'last', got {which!r}")
    run_dir = Path(run_dir)
    info = read_run_info(run_dir)
    config = read_config(run_dir)
    seeds = tuple(int(s) for s in info["seeds"])
    spec = run_spec(info, config, run_dir)
    store = CheckpointStore(run_dir, read_only=True)
    try:
        _, params = store.restore_params(which, abstract_params(config, len(seeds), spec))
    finally:
        store.close()
    status = str(info.get("status", "complete"))
    return Run(
        path=run_dir,
        config=config,
        seeds=seeds,
        params=params,
        which=which,
        status=status,
        spec=spec,
    )


def load_modules(
    sources: dict[str, Path | str],
    num_seeds: int,
    spec: EnvSpec,
    which: Literal["best", "last"] = "best",
    flag: str = "--swap",
    view: tuple[str, int] | None = None,
    acting_on_decision_values: Collection[str] = (),
) -> dict[int, Any]:
    """{objective: run folder} -> {objective index: that run's module params [num_seeds, ...]}.
    Seed i gets the module of the other run's seed i; a run of one seed lends its module to
    every seed. The other run's environment must match `spec` (observations, actions and
    objectives: `check_same_learner_view`). `flag` names the option in error messages. `view`
    (`NetworkConfig.view`), when given, must be the other run's: a module reads the view as it
    was trained to, and two borders can give the same parameter shapes.
    `acting_on_decision_values` names the objectives whose module goes into a MODQN-DV agent to
    act as loaded (swapped in, or frozen): such a module from a run that learned no decision
    values (MODQN) is allowed, and said, since its decision value comes from an untrained head."""
    import jax.numpy as jnp

    check_objectives(sources, flag, spec.objectives)
    modules, loaded = {}, {}
    for objective, run_dir in sources.items():
        folder = Path(run_dir).resolve()
        try:
            if folder not in loaded:  # ca=R fc=R restores R once
                loaded[folder] = load_run(Path(run_dir), which=which)
        except RunError as error:
            raise ConfigError(f"{flag} {objective}: {error}") from error
        other = loaded[folder]
        try:
            check_same_learner_view(spec, other.spec, f"{flag} {objective}={run_dir}")
        except EnvSpecError as error:
            raise ConfigError(str(error)) from error
        other_view = other.config.network.view
        if view is not None and other_view != view:
            raise ConfigError(
                f"{flag} {objective}: {run_dir} sees the view with padding, border {other_view}, "
                f"not {view}"
            )
        if not isinstance(other.params, tuple):
            raise ConfigError(f"{flag} {objective}: {run_dir} uses a shared trunk (no modules)")
        if len(other.seeds) not in (1, num_seeds):
            raise ConfigError(
                f"{flag} {objective}: {run_dir} has {len(other.seeds)} seeds, not {num_seeds} "
                "(or 1, lent to every seed)"
            )
        if objective in acting_on_decision_values and not other.config.train.learns_decision_values:
            warnings.warn(
                f"{flag} {objective}={run_dir}: that run (MODQN) learned no decision values, "
                f"so d_{objective} in this MODQN-DV agent comes from an untrained head",
                RunWarning,
                stacklevel=3,
            )
        index = spec.objectives.index(objective)
        module = other.params[index]
        if len(other.seeds) == 1 and num_seeds > 1:
            module = jax.tree.map(lambda x: jnp.repeat(x, num_seeds, axis=0), module)
        modules[index] = module
    return modules
