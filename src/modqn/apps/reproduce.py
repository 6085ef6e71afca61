"""The paper's experiment in one call: train both variants, evaluate, write tables and figures.

Sections "Experiments" and "Results": MODQN-DV and MODQN trained over several seeds with all
priorities 1, then every model evaluated greedily under the ten priority sets on one shared
sequence of layouts; tables of the mean per-episode sums with Delta to the (1, 1, 1) row.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from modqn.config import Config, ConfigError, check_count
from modqn.envs.cleaner.constants import OBJECTIVE_NAMES, OBJECTIVE_SHORT
from modqn.evaluation.paper_results import PAPER_PRIORITY_SETS, paper_priority_sets, paper_sums
from modqn.evaluation.reporting import (
    Table,
    colours,
    comparison_markdown,
    deltas,
    headline_counts,
    headline_markdown,
    make_table,
    to_csv,
    to_latex,
    to_markdown,
)
from modqn.evaluation.results import (
    VARIANTS,
    models_beating_random,
    modules_alone,
    modules_alone_lines,
)
from modqn.host.job import Job
from modqn.host.loggers import check_backends
from modqn.host.parallel import Parallel, choose_core_groups, train_in_processes

GIF_STEPS = 150


def variant_config(config: Config, variant: str) -> Config:
    return config.replace(train=dataclasses.replace(config.train, decision_values=variant == "dv"))


def train_variants(
    config: Config,
    seeds: int,
    out: Path,
    progress: bool,
    parallel: Parallel = "auto",
    log: tuple[str, ...] = (),
) -> tuple[dict[str, Path], list[list[int]] | None]:
    """Train (or resume, or find finished) out/dv and out/nodv: in two processes pinned to
    disjoint cores where `choose_core_groups` says so (on a CPU that JAX sees as one device,
    where that is faster: docs/performance.md, "Variants and seeds over devices"), else both
    variants and all seeds as one program over the local devices. Returns the run folders and
    the core groups used (None: one program)."""
    jobs = [
        Job(
            name=variant,
            config=variant_config(config, variant),
            out=out / variant,
            seeds=seeds,
            resume=(out / variant / "run.json").exists(),
            log=log,
        )
        for variant in VARIANTS
    ]
    pending = [job for job in jobs if not _finished(job)]
    groups = choose_core_groups(len(pending), parallel, config.train.total_steps)
    if groups is not None:
        train_in_processes(pending, groups, logs=out, progress=progress)
    else:
        from modqn.host.runner import train_runs

        train_runs(pending, progress=progress)
    cores = None if groups is None else [sorted(g) for g in groups]
    return {job.name: job.out for job in jobs}, cores


def _finished(job: Job) -> bool:
    """Whether job's run folder holds the finished run of job's config (checked as a resume
    is: a finished run of another config is an error, not a result)."""
    from modqn.host.checkpoint import read_run_info
    from modqn.host.run_folder import prepare_run_dir

    if not job.resume:
        return False
    prepare_run_dir(job.out, job.config, job.seeds, job.seed, resume=True, force=False)
    info = read_run_info(job.out)
    return info["status"] == "complete" and info["steps_done"] >= job.config.train.total_steps


def beats_random(ours: dict[str, Table], random: np.ndarray) -> dict[str, dict[str, bool]]:
    """Per variant and objective: is the (1, 1, 1) row's mean return above the random policy's?"""
    return {
        v: {o: bool(t.sums[0, i] > random[i]) for i, o in enumerate((*OBJECTIVE_SHORT, "total"))}
        for v, t in ours.items()
    }


def seeds_beating_random(per_model: dict[str, np.ndarray], random: np.ndarray) -> dict:
    """Per variant and objective: how many seeds' (1, 1, 1) mean return is above the random
    policy's; per_model[v] [S, P, O], the first priority set (1, 1, 1)."""
    return {
        v: dict(zip(OBJECTIVE_SHORT, map(int, counts[0]), strict=True))
        for v, counts in models_beating_random(per_model, random).items()
    }


def random_lines(
    baseline: dict[str, list[float]],
    random: dict[str, float],
    beating: dict[str, dict[str, int]] | None = None,
    seeds: dict[str, int] | None = None,
    priorities=(1.0, 1.0, 1.0),
) -> list[str]:
    """One line per variant: its returns at `priorities` (baseline[v]: ca, fc, rg, ...) against
    the random policy's, per objective, with how many of its `seeds[v]` beat it (`beating`, as
    `seeds_beating_random`; without, for a results.json that has no such count)."""
    at = ", ".join(f"{x:g}" for x in priorities)
    lines = []
    for v, returns in baseline.items():
        cells = []
        for o, ours in zip(OBJECTIVE_SHORT, returns, strict=False):
            word = "better" if ours > random[o] else "NOT better"
            count = f", {beating[v][o]} of {seeds[v]} seeds" if beating else ""
            cells.append(f"{o} {ours:.1f} against {random[o]:.1f} ({word}{count})")
        lines.append(
            f"{VARIANTS[v]} against a uniformly random policy at ({at}): " + "; ".join(cells)
        )
    return lines


def random_markdown(ours: dict[str, Table], random: np.ndarray, verdict: dict) -> str:
    header = "| policy (p = 1, 1, 1) | ca | fc | rg | total |\n|---|---|---|---|---|\n"
    rows = ["| uniformly random | " + " | ".join(f"{x:.1f}" for x in random) + " |"]
    for v, t in ours.items():
        cells = [
            f"{x:.1f}{'' if verdict[v][o] else ' (not better)'}"
            for x, o in zip(t.sums[0], (*OBJECTIVE_SHORT, "total"), strict=True)
        ]
        rows.append(f"| {VARIANTS[v]} | " + " | ".join(cells) + " |")
    return (
        "## Against a uniformly random policy (same layouts)\n\n" + header + "\n".join(rows) + "\n"
    )


def _jsonable(table: Table, other: Table) -> dict:
    return {
        "sums": table.sums.round(4).tolist(),
        "deltas": [
            [None if np.isnan(x) else round(float(x), 4) for x in row] for row in deltas(table)
        ],
        "marks": colours(table, other).tolist(),
    }


def write_reports(out: Path, ours: dict[str, Table], paper: dict[str, Table]) -> dict:
    """Tables (md, tex, csv), the comparison with the paper and the headline counts."""
    dv, nodv = ours["dv"], ours["nodv"]
    (out / "table_dv.tex").write_text(to_latex(dv, nodv))
    (out / "table_nodv.tex").write_text(to_latex(nodv, dv))
    csv_text = to_csv(dv, nodv) + to_csv(nodv, dv).split("\n", 1)[1]
    (out / "tables.csv").write_text(csv_text)
    counts = headline_counts(dv, nodv)
    paper_counts = headline_counts(paper["dv"], paper["nodv"])
    md = [
        "# Evaluation tables (ours)",
        "",
        "Mean per-episode sums over all seeds and episodes; Delta = (x - x_base) / |x_base| "
        "* 100 against the (1, 1, 1) row, marked better/worse than the other variant's.",
        "",
        to_markdown(dv, nodv),
        to_markdown(nodv, dv),
        "## Headline counts",
        "",
        headline_markdown(counts, paper_counts),
    ]
    (out / "tables.md").write_text("\n".join(md))
    comparison = [
        "# Ours beside the paper's published numbers (ours / paper)",
        "",
        comparison_markdown(dv, paper["dv"]),
        comparison_markdown(nodv, paper["nodv"]),
    ]
    (out / "comparison.md").write_text("\n".join(comparison))
    return {"ours": counts, "paper_numbers": paper_counts}


def check_reproduction_folder(out: Path) -> None:
    """A reproduction writes into a new or empty folder, or continues one of its own (one that
    holds a variant's run folder or log); any other folder with files in it is refused."""
    if not out.is_dir() or not any(out.iterdir()):
        return
    own = [name for v in VARIANTS for name in (v, f"{v}.log")]
    if not any((out / name).exists() for name in own):
        raise ConfigError(
            f"out: {out} is not empty and holds no reproduction (no {', '.join(own)}); "
            "give a new folder"
        )


def reproduction_config(
    preset: str,
    seeds: int,
    out: Path,
    episodes: int | None,
    decision_value_losses: str = "variant",
    steps: int | None = None,
) -> Config:
    """The config `reproduce` trains with these arguments, after every check that needs no
    work (a ConfigError naming the field): a budget that is not a multiple of the preset's
    chunk, a count below 1, a folder that holds something else."""
    config = Config.preset_named(preset)
    train = dataclasses.replace(config.train, decision_value_losses=decision_value_losses)
    if steps is not None:
        train = dataclasses.replace(train, total_steps=steps)
    config = config.replace(train=train)
    check_count(seeds, "seeds")
    if episodes is not None:
        check_count(episodes, "episodes")
    check_reproduction_folder(Path(out))
    return config


def reproduce(
    preset: str = "quick",
    seeds: int = 6,
    out: Path = Path("runs/reproduce-quick"),
    episodes: int | None = None,
    progress: bool = True,
    parallel: Parallel = "auto",
    decision_value_losses: str = "variant",
    steps: int | None = None,
    log: tuple[str, ...] = (),
) -> Path:
    """Train MODQN-DV and MODQN over `seeds` seeds, evaluate under the paper's ten priority
    sets, and write tables, comparison, headline counts, MORL metrics and figures into out.
    `decision_value_losses` is the config field of that name (MODQN learns no decision values
    unless it is 'always'). `steps`: environment steps per run in place of the preset's (a
    first, shorter try of a long preset; a later call with more resumes). `log`: the backends
    of both variants' live curves (`modqn.host.loggers`)."""
    from modqn.evaluation.morl_metrics import morl_summary
    from modqn.evaluation.plots import (
        plot_decision_values,
        plot_priority_sets,
        plot_training_curves,
    )
    from modqn.evaluation.results import evaluate_loaded, random_policy_returns, summarise
    from modqn.evaluation.video import run_trace, trace_frames, truncate_trace, write_video
    from modqn.host.checkpoint import load_run, make_folder

    config = reproduction_config(preset, seeds, out, episodes, decision_value_losses, steps)
    check_backends(log)
    out = make_folder(Path(out), "out")
    started = time.perf_counter()
    paths, cores = train_variants(config, seeds, out, progress, parallel, log)
    trained = time.perf_counter()
    runs = {v: load_run(p, which="best") for v, p in paths.items()}
    sets = np.array(PAPER_PRIORITY_SETS, dtype=np.float64)
    results = dict(zip(runs, evaluate_loaded(list(runs.values()), sets, episodes), strict=True))
    random = random_policy_returns(config, int(results["dv"].returns.shape[3]))
    evaluated = time.perf_counter()
    per_model = {v: r.returns[0].mean(axis=2) for v, r in results.items()}  # [S, P, O]
    ours = {v: make_table(VARIANTS[v], sets, m.mean(axis=0)) for v, m in per_model.items()}
    paper = {
        v: Table(f"paper {VARIANTS[v]}", paper_priority_sets(), paper_sums(v)) for v in VARIANTS
    }
    counts = write_reports(out, ours, paper)
    versus_random = beats_random(ours, random)
    alone = modules_alone(per_model, sets, random, OBJECTIVE_SHORT)
    with open(out / "tables.md", "a") as f:
        f.write("\n" + random_markdown(ours, random, versus_random))
        f.write("\n## Each module alone\n\n")
        f.write("".join(f"- {line}\n" for line in modules_alone_lines(alone)))
    morl = {
        "ours": morl_summary({v: t.sums[:, :3] for v, t in ours.items()}, sets),
        "paper_numbers": morl_summary({v: t.sums[:, :3] for v, t in paper.items()}, sets),
    }
    plot_training_curves(
        {VARIANTS[v]: [p / "metrics.csv"] for v, p in paths.items()}, out / "training_curves.png"
    )
    plot_priority_sets(
        {VARIANTS[v]: m for v, m in per_model.items()},
        sets,
        out / "priority_sets.png",
        paper={VARIANTS[v]: paper[v].sums for v in VARIANTS},
        random=random,
        objectives=OBJECTIVE_SHORT,
    )
    trace = run_trace(runs["dv"], (1.0, 1.0, 1.0), seed_index=0, episode=0)
    plot_decision_values(trace, out / "decision_values.png", names=OBJECTIVE_NAMES)
    short = truncate_trace(trace, GIF_STEPS)
    write_video(trace_frames(short, size=200), out / "episode.gif", fps=20)
    summary = {
        "preset": preset,
        "seeds": seeds,
        "priority_sets": sets.tolist(),
        "episodes": int(results["dv"].returns.shape[3]),
        "eval_seed": config.eval.seed,
        "eval_max_steps": config.eval.max_steps,
        "runs": {v: str(p) for v, p in paths.items()},
        "train_processes_cores": cores,
        "tables": {v: _jsonable(ours[v], ours[o]) for v, o in (("dv", "nodv"), ("nodv", "dv"))},
        "per_seed_mean_returns": {v: m.round(4).tolist() for v, m in per_model.items()},
        "summary": {v: summarise(r.returns[0], sets, OBJECTIVE_SHORT) for v, r in results.items()},
        "paper": {v: _jsonable(paper[v], paper[o]) for v, o in (("dv", "nodv"), ("nodv", "dv"))},
        "headline_counts": counts,
        "random_policy": dict(zip((*OBJECTIVE_SHORT, "total"), random.tolist(), strict=True)),
        "beats_random_at_baseline_priorities": versus_random,
        "seeds_beating_random": seeds_beating_random(per_model, random),
        "modules_alone": alone,
        "morl": morl,
        "seconds": {
            "train": round(trained - started, 1),
            "evaluate": round(evaluated - trained, 1),
            "total": round(time.perf_counter() - started, 1),
        },
    }
    (out / "results.json").write_text(json.dumps(summary, indent=2))
    print_reproduction(summary)
    print(
        f"written to {out}: tables.md, comparison.md, tables.csv, table_dv.tex, table_nodv.tex, "
        "results.json, training_curves.png, priority_sets.png, decision_values.png, "
        "episode.gif; runs in "
        f"{', '.join(str(p) for p in paths.values())}"
    )
    return out


def print_reproduction(summary: dict) -> None:
    """The reproduction's tables and headline counts in the terminal (rich)."""
    from rich.console import Console
    from rich.table import Table as RichTable

    console = Console()
    for variant, name in VARIANTS.items():
        table = RichTable(title=f"{name} (ours; paper in brackets)")
        for col in ("p (ca, fc, rg)", *OBJECTIVE_SHORT, "total", "Delta total"):
            table.add_column(col, justify="right")
        ours, paper = summary["tables"][variant], summary["paper"][variant]
        for i, p in enumerate(summary["priority_sets"]):
            cells = [
                f"{a:.1f} [{b:.1f}]" for a, b in zip(ours["sums"][i], paper["sums"][i], strict=True)
            ]
            d, mark, paper_d = ours["deltas"][i][3], ours["marks"][i][3], paper["deltas"][i][3]
            style = {1: "green", -1: "red"}.get(mark, "")
            delta = "---" if d is None else f"[{style}]{d:.1f}%[/{style}]" if style else f"{d:.1f}%"
            delta += "" if paper_d is None else f" [{paper_d:.1f}%]"
            table.add_row(", ".join(f"{x:g}" for x in p), *cells, delta)
        console.print(table)
    c, pc = summary["headline_counts"]["ours"], summary["headline_counts"]["paper_numbers"]
    console.print(
        f"MODQN-DV's Delta of the total better than MODQN's: {c['total_better_with_dv']} of "
        f"{c['changed_cases']} (paper: {pc['total_better_with_dv']} of {pc['changed_cases']})\n"
        f"Highest-priority objective better with decision values: "
        f"{c['top_priority_better_with_dv']} of {c['single_top_priority_cases']} "
        f"(paper: {pc['top_priority_better_with_dv']} of {pc['single_top_priority_cases']})"
    )
    if "random_policy" in summary:
        lines = random_lines(
            {v: summary["tables"][v]["sums"][0] for v in VARIANTS},
            summary["random_policy"],
            summary.get("seeds_beating_random"),
            {v: summary["seeds"] for v in VARIANTS},
        )
        console.print("\n".join(lines), highlight=False, soft_wrap=True)
    if "modules_alone" in summary:
        lines = modules_alone_lines(summary["modules_alone"])
        console.print("\n".join(lines), highlight=False, soft_wrap=True)


def print_results(out: Path) -> None:
    """Print the summary of a finished reproduction folder (its results.json)."""
    print_reproduction(json.loads((Path(out) / "results.json").read_text()))
