"""The `modqn` command line: train, evaluate, reproduce, render, play, bench."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import sys
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro

from modqn import early_stop
from modqn.config import (
    Config,
    ConfigError,
    DecisionValueLosses,
    Padding,
    Preset,
    PrioritySets,
    check_priorities,
    module_sources_arg,
)
from modqn.early_stop import reproduce_kept, train_kept

COMMANDS = {
    "train": "train MODQN-DV or MODQN and write a run folder",
    "evaluate": "greedy play of trained runs under priority sets; prints the table",
    "reproduce": "the paper's experiment: train both variants, evaluate, write tables and plots",
    "render": "write an episode video with the map, the agent's view and live decision values",
    "play": "a live window where you change the priorities while the agent runs",
    "bench": "speed benchmarks: `modqn bench env`, `modqn bench train` or `modqn bench ports`",
}


def parse_priorities(text: str | tuple[str, ...] | None) -> tuple[float, ...] | None:
    """`--priorities 0.5 0.3 0.2`, as `--train.priorities` takes them (or '0.5,0.3,0.2') -> a
    validated priority vector."""
    if text is None:
        return None
    if not isinstance(text, str):
        text = " ".join(text)
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        values = [float(p) for p in parts]
    except ValueError as error:
        raise ConfigError(f"--priorities: not a list of numbers: {text!r}") from error
    return check_priorities(values, "--priorities")


@dataclass
class TrainArgs:
    """Train MODQN-DV (`--variant dv`) or MODQN (`--variant nodv`) on any environment
    (`--env ID`: cleaner-v0 by default, a JAX environment, or any Gymnasium id such as
    deep-sea-treasure-v0); any config field can be set."""

    config: Annotated[Config, tyro.conf.arg(name="")]
    variant: Literal["dv", "nodv"] = "dv"
    """dv: decision values on (MODQN-DV); nodv: every d_i = 1, and no decision values learned
    unless train.decision_value_losses is 'always' (MODQN)."""
    seeds: int = 1
    """Number of seeds trained together in one program (train.seed_layout says how)."""
    seed: int = 0
    """First seed; the run trains seeds seed, seed+1, ..., and seed s is the same seed in any
    run (`--seed 4` alone trains the seed 4 of `--seeds 6`)."""
    out: Path | None = None
    """Run folder (default runs/<preset>-<variant>)."""
    resume: Path | None = None
    """Continue the run in this folder from its last complete checkpoint."""
    force: bool = False
    """Replace an existing run folder."""
    accept_config_changes: bool = False
    """With --resume: take settings that differ from the run's (flags given, or an edit of its
    config.json) where they keep the shapes of the training state."""
    progress: bool = True
    """Show a progress bar."""
    log: tuple[str, ...] = ()
    """Live training curves: tensorboard (event files in OUT/logs/tensorboard) and/or wandb
    (Weights & Biases; WANDB_MODE=offline for no network), each from its extra, e.g.
    pip install 'modqn[tensorboard]'. A resumed run keeps its backends unless given."""


@dataclass
class EvaluateArgs:
    """Greedy play of trained runs under priorities, on a shared fixed sequence of layouts."""

    runs: tyro.conf.Positional[tuple[Path, ...]]
    """Run folders (one or many, either variant)."""
    priorities: tuple[str, ...] | None = None
    """One priority vector, e.g. 0.5 0.3 0.2 (or 0.5,0.3,0.2; a zero switches that module
    off)."""
    priority_sets: PrioritySets = "default"
    """Priority sets (unless --priorities is given): paper, the paper's ten for Cleaner; family,
    the simplex's centre, corners and pairwise mixes of the env's objectives; default, paper
    for Cleaner and family for any other environment."""
    episodes: int | None = None
    """Episodes per model and priority set (default: the run's eval.episodes)."""
    which: Literal["best", "last"] = "best"
    """Evaluate the best (model selection) or the last checkpoint."""
    swap: Annotated[dict[str, Path], module_sources_arg(Path)] = field(default_factory=dict)
    """Module swaps OBJECTIVE=RUN_DIR, e.g. fc=runs/other: that run's module (1 seed: for all)."""
    random: bool = False
    """Also play a uniformly random policy on the same layouts, and count the models beating it."""
    plot: Path | None = None
    """Also draw each objective's return under each priority set into this image (.png, .pdf
    or .svg), per variant, with the random policy's line given --random."""
    json: bool = False
    """Print one JSON object instead of tables."""
    epsilon: float | None = None
    """Probability of a random action at each step (default: the runs' eval.epsilon, 0 unless
    set: greedy)."""


@dataclass
class ReproduceArgs:
    """Train both variants over seeds, evaluate under the paper's ten priority sets, report."""

    preset: Preset = "quick"
    """quick: a 2-core CPU run; paper: the full protocol."""
    seeds: int = 6
    """Seeds per variant."""
    out: Path | None = None
    """Output folder (default runs/reproduce-<preset>); an interrupted call resumes."""
    episodes: int | None = None
    """Evaluation episodes per model and priority set (default: the preset's)."""
    progress: bool = True
    """Show progress bars."""
    parallel: Literal["auto", "on", "off"] = "auto"
    """Train the variants side by side, a pinned process each (auto: a CPU seen as one device,
    2+ cores, 20k+ steps); otherwise both as one program over the local devices."""
    steps: int | None = None
    """Environment steps per run in place of the preset's: a shorter first try (more resumes)."""
    decision_value_losses: DecisionValueLosses = "variant"
    """variant: MODQN learns no decision values (the paper); always: MODQN's learn as MODQN-DV's."""
    log: tuple[str, ...] = ()
    """Live training curves of both variants, as `modqn train --log` (tensorboard, wandb)."""


@dataclass
class RenderArgs:
    """Write an episode video: full map, the agent's view, decision values as live bars."""

    run: tyro.conf.Positional[Path]
    """Run folder."""
    priorities: tuple[str, ...] = ("1", "1", "1")
    """Priority vector, e.g. 0.5 0.3 0.2 (or 0.5,0.3,0.2)."""
    out: Path = Path("episode.mp4")
    """Output file, .mp4 or .gif."""
    seed_index: int = 0
    """Which of the run's seeds plays."""
    episode: int = 0
    """Index into the shared evaluation layout sequence."""
    max_steps: int = 1000
    """Most steps to record."""


@dataclass
class PlayArgs:
    """A live window: change priorities with the keyboard while the agent runs."""

    run: tyro.conf.Positional[Path]
    """Run folder."""
    priorities: tuple[str, ...] = ("1", "1", "1")
    """Starting priorities, e.g. 1 0.5 1."""


@dataclass
class BenchArgs:
    """Speed benchmarks (figures are measured on this machine, now)."""

    what: tyro.conf.Positional[Literal["env", "train", "ports"]]
    """env: environment steps per second (Cleaner's and the JAX ports'); train: update, acting
    and whole-loop speed; ports: each JAX port's env and MODQN-DV whole-loop speed beside
    MO-Gymnasium's env and the host loop."""
    ports: tuple[str, ...] = ()
    """MO-Gymnasium ids whose JAX ports `env` and `ports` measure (default: every port)."""
    json: bool = False
    """Print one JSON object."""
    padding: Padding = "VALID"
    """Network padding for `bench train`."""
    border: int = 0
    """Zero pixels around the view for `bench train` (the quick preset: VALID with 1)."""


def env_flag(argv: list[str]) -> list[str]:
    """`--env ID` (or `--env=ID`) is `--env.id ID`: the environment to train on."""
    return [
        "--env.id" if a == "--env" else "--env.id=" + a[6:] if a.startswith("--env=") else a
        for a in argv
    ]


def logged_backends(run: Path) -> tuple[str, ...]:
    """The `--log` backends a run logged to, which its resume keeps."""
    from modqn.host.live_log import LOGGED_STEPS

    path = Path(run) / "logs" / LOGGED_STEPS
    return tuple(json.loads(path.read_text())) if path.is_file() else ()


@contextlib.contextmanager
def _stopped_saying(kept):
    """The command's work, stopped by Ctrl-C, SIGTERM or SIGHUP as one `Interrupted` saying
    `kept()`, what was kept, read once stopped. Until here a stop ended the command at once
    (`modqn.early_stop`)."""
    from modqn.host.signals import stopping_on_signals

    try:
        with stopping_on_signals():
            yield
    except KeyboardInterrupt as stop:
        raise Interrupted(kept(), getattr(stop, "signum", None)) from None


def _train(argv: list[str]) -> None:
    argv = env_flag(argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default=None)
    pre.add_argument("--resume", type=Path, default=None)
    pre.add_argument("--env.id", dest="env_id", default=None)
    known, _ = pre.parse_known_args(argv)
    if known.resume is not None and known.preset is None:
        from modqn.host.checkpoint import read_config, read_run_info

        # Resume with the run's own settings: its config, variant and seeds, unless given.
        info = read_run_info(known.resume)
        default = TrainArgs(
            config=read_config(known.resume),
            variant=info.get("variant", "dv"),
            seeds=len(info["seeds"]),
            seed=info["seed"],
            log=logged_backends(known.resume),
        )
    else:
        # The preset made for the environment (`Config.quick` sets some values per environment).
        default = TrainArgs(config=Config.preset_named(known.preset or "quick", known.env_id))
    args = tyro.cli(TrainArgs, args=argv, default=default, prog="modqn train")
    config = args.config.replace(
        train=dataclasses.replace(args.config.train, decision_values=args.variant == "dv"),
    )
    from modqn.host.runner import train_run

    if args.resume and args.out and args.out.resolve() != args.resume.resolve():
        raise ConfigError(
            f"--out {args.out}: a resumed run stays in its folder; give --resume alone"
        )
    out = args.resume or args.out or Path("runs") / f"{config.preset}-{args.variant}"
    with _stopped_saying(lambda: train_kept(Path(out))):
        path = train_run(
            config,
            out,
            seeds=args.seeds,
            seed=args.seed,
            resume=args.resume is not None,
            force=args.force,
            progress=args.progress,
            accept_config_changes=args.accept_config_changes,
            log=args.log,
        )
    print(f"run written to {path}")


def _evaluate(argv: list[str]) -> None:
    args = tyro.cli(EvaluateArgs, args=argv, prog="modqn evaluate")
    from modqn.evaluation.results import evaluate_runs

    priorities = parse_priorities(args.priorities)
    result = evaluate_runs(
        list(args.runs),
        priorities=priorities,
        priority_sets=None if priorities else args.priority_sets,
        episodes=args.episodes,
        json=args.json,
        which=args.which,
        swaps=args.swap,
        random=args.random,
        plot=args.plot,
        epsilon=args.epsilon,
    )
    if args.json:
        print(json.dumps(result, indent=2))


def _reproduce(argv: list[str]) -> None:
    args = tyro.cli(ReproduceArgs, args=argv, prog="modqn reproduce")
    from modqn.apps.reproduce import reproduce

    out = args.out or Path("runs") / f"reproduce-{args.preset}"
    with _stopped_saying(lambda: reproduce_kept(out)):
        reproduce(
            args.preset,
            seeds=args.seeds,
            out=out,
            episodes=args.episodes,
            progress=args.progress,
            parallel=args.parallel,
            decision_value_losses=args.decision_value_losses,
            steps=args.steps,
            log=args.log,
        )


def _render(argv: list[str]) -> None:
    args = tyro.cli(RenderArgs, args=argv, prog="modqn render")
    from modqn.evaluation.video import render_episode
    from modqn.host.checkpoint import load_run

    path = render_episode(
        load_run(args.run),
        parse_priorities(args.priorities),
        args.out,
        seed_index=args.seed_index,
        episode=args.episode,
        max_steps=args.max_steps,
    )
    print(f"video written to {path}")


def _play(argv: list[str]) -> None:
    args = tyro.cli(PlayArgs, args=argv, prog="modqn play")
    from modqn.apps.play import play
    from modqn.host.checkpoint import load_run

    play(load_run(args.run), priorities=parse_priorities(args.priorities))


def _bench(argv: list[str]) -> None:
    args = tyro.cli(BenchArgs, args=argv, prog="modqn bench")
    if args.what == "env":
        from modqn.apps.bench.env_bench import run_env_bench

        run_env_bench(json=args.json, ports=args.ports)
    elif args.what == "ports":
        from modqn.apps.bench.ports_bench import run_ports_bench

        rows = run_ports_bench(args.ports, say=(lambda *a: None) if args.json else print)
        if args.json:
            print(json.dumps(rows))
    else:
        from modqn.apps.bench.train_bench import run_train_bench

        result = run_train_bench(padding=args.padding, border=args.border, json=args.json)
        if not args.json:
            for name, value in result.items():
                print(f"{name:>32}: {value}")


HANDLERS = {
    "train": _train,
    "evaluate": _evaluate,
    "reproduce": _reproduce,
    "render": _render,
    "play": _play,
    "bench": _bench,
}


class Interrupted(Exception):
    """Ctrl-C (or SIGTERM, SIGHUP) during a command; the message says what was kept and how
    to continue. `signum`: the signal, where it was not SIGINT."""

    def __init__(self, message: str, signum: int | None = None):
        super().__init__(message)
        self.signum = signum


INTERRUPTED_CODES = (130, 129, 143)
"""Exit statuses of a command stopped by SIGINT, SIGHUP or SIGTERM (128 + the signal)."""


def _one_line_warnings(own: type[Warning]):
    """A `warnings.showwarning` that prints warnings of category `own` (modqn's notices about a
    run folder) as one line, without the source line; others as Python does."""
    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        if issubclass(category, own):
            print(f"modqn: warning: {message}", file=sys.stderr if file is None else file)
        else:
            default(message, category, filename, lineno, file, line)

    return show, default


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("modqn")
    except PackageNotFoundError:
        return "unknown (not installed)"


def _usage() -> str:
    lines = [
        "usage: modqn COMMAND [options]   (modqn COMMAND --help for its options; --version)",
        "",
    ]
    lines += [f"  {name:<10} {text}" for name, text in COMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    if argv[0] == "--version":
        print(f"modqn {_version()}")
        return 0
    command, rest = argv[0], argv[1:]
    if command not in HANDLERS:
        print(f"modqn: unknown command {command!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    from modqn.host.parallel import WorkerError, use_one_core_xla_flags

    use_one_core_xla_flags()  # before anything starts JAX's backend
    from modqn.apps.play import PlayError
    from modqn.envs import EnvSpecError
    from modqn.host.checkpoint import RunError, RunWarning

    warnings.showwarning, default_show = _one_line_warnings(RunWarning)
    try:
        HANDLERS[command](rest)
    except (ConfigError, EnvSpecError, RunError, PlayError, WorkerError) as error:
        print(f"modqn {command}: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:  # the file system's (no space left, permission): path and cause
        from modqn.host.checkpoint import describe_error

        print(f"modqn {command}: error: {describe_error(error)}", file=sys.stderr)
        return 2
    except (Interrupted, KeyboardInterrupt) as interrupted:
        import signal

        from modqn.host.signals import sigint_ignored

        said = str(interrupted) if isinstance(interrupted, Interrupted) else None
        signum = getattr(interrupted, "signum", None) or signal.SIGINT
        if early_stop.armed():  # the command's own process, which ends next: one message
            for stop in early_stop.STOP_SIGNALS:
                signal.signal(stop, signal.SIG_IGN)
        with sigint_ignored():  # a second Ctrl-C does not turn the message into a traceback
            print(early_stop.interrupted_line(command, signum, said), file=sys.stderr)
        return 128 + signum
    finally:
        warnings.showwarning = default_show
    return 0


def console() -> None:
    """The `modqn` command: `main`'s exit status. After Ctrl-C (or SIGTERM, SIGHUP), once what
    was kept has been said, the process ends at once (`os._exit`): JAX's threads may still be
    compiling, and Python's interpreter shutdown beside them can crash (SIGSEGV) after a clean
    message. A command's process settles Python's collector first (`modqn.host.collector`)."""
    if sys.argv[1:2] and sys.argv[1] in HANDLERS:  # not for --help or --version
        from modqn.host import collector
        from modqn.host.parallel import use_one_core_xla_flags

        use_one_core_xla_flags()  # before anything could start JAX's backend
        collector.settle()
    code = main()
    if code in INTERRUPTED_CODES:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(OSError):  # a closed pipe has nobody left to read it
                stream.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    console()
