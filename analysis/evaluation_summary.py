"""The reproduction's summary (headline counts, MORL figures, the check against a random
policy) from the JSON of `modqn evaluate`, for runs that several `modqn train` calls trained.

modqn evaluate DV_RUN [DV_RUN ...] NODV_RUN [NODV_RUN ...] --random --json > evaluation.json
python analysis/evaluation_summary.py evaluation.json [more.json[:dv|:nodv] ...] [--out DIR]
    [--bootstrap N] [--plot FILE]

`modqn reproduce` trains all seeds of a variant in one run folder; this pools the models of
every run folder of a variant instead (the JSON's per_model), with the same arithmetic. Several
JSON files pool their models too, if they were evaluated alike (episodes, evaluation seed and
episode length, checkpoint, priority sets, and so the same layouts and random policy): each
model's returns depend on the model and those settings alone. A file named with `:dv` or
`:nodv` gives only that variant's models (a variant trained again replaces the other's). With
`--out DIR`, the pooled models' tables are written there as `modqn reproduce` writes its own
(tables.md with the headline counts, comparison.md beside the paper's numbers, tables.csv,
table_*.tex). With
`--bootstrap N`, the counts' spread over the seeds: each variant's models drawn again with
replacement, N times, and the counts' 5th, 50th and 95th percentiles printed. With the random
policy's returns, each module alone (the one-hot priority sets) against it, with its mean's
5th and 95th percentiles over N redraws of the seeds (2,000 without `--bootstrap`). With `--plot
FILE`, the pooled models' returns under each priority set are drawn as `modqn evaluate --plot`
draws them (with the random policy's line where the files hold it). A reproduction's
results.json is read as the evaluation of its models.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from modqn.apps.reproduce import random_lines, seeds_beating_random, write_reports
from modqn.envs.cleaner.constants import OBJECTIVE_SHORT
from modqn.evaluation.morl_metrics import morl_summary
from modqn.evaluation.paper_results import paper_priority_sets, paper_sums
from modqn.evaluation.plots import plot_priority_sets
from modqn.evaluation.reporting import Table, headline_counts, make_table
from modqn.evaluation.results import PLOT_SUFFIXES, VARIANTS, modules_alone, modules_alone_lines

SAME = ("episodes", "eval_seed", "max_steps", "which", "random_policy")


def pooled(results: list[dict], names: list[str]) -> dict:
    """One `modqn evaluate --json` result with the models of all `results`, per variant, in
    order; a SystemExit naming the file and setting where they were not evaluated alike."""
    first = results[0]
    sets = [row["priorities"] for row in next(iter(first["variants"].values()))]
    out = {**first, "per_model": {}, "runs": []}
    for name, result in zip(names, results, strict=True):
        for key in SAME:
            if result.get(key) != first.get(key):
                raise SystemExit(
                    f"{name}: {key} {result.get(key)!r}, {names[0]}: {first.get(key)!r}"
                )
        for variant, rows in result["variants"].items():
            if [row["priorities"] for row in rows] != sets:
                raise SystemExit(f"{name}: the priority sets of {variant} differ from {names[0]}'s")
        for variant, models in result["per_model"].items():
            out["per_model"].setdefault(variant, []).extend(models)
        out["runs"] += result["runs"]
    return out


def from_reproduction(summary: dict) -> dict:
    """A reproduction's results.json as `modqn evaluate --json` gives its models: its runs
    were evaluated with the best checkpoints, under `priority_sets`."""
    rows = [{"priorities": p} for p in summary["priority_sets"]]
    return {
        "episodes": summary["episodes"],
        "eval_seed": summary["eval_seed"],
        "max_steps": summary["eval_max_steps"],
        "which": "best",
        "random_policy": summary["random_policy"],
        "variants": {v: rows for v in summary["per_seed_mean_returns"]},
        "per_model": summary["per_seed_mean_returns"],
        "runs": [{"path": path, "variant": v} for v, path in summary["runs"].items()],
    }


def read_json(path: str) -> dict:
    result = json.loads(Path(path).read_text())
    return from_reproduction(result) if "per_seed_mean_returns" in result else result


def read_evaluation(name: str) -> dict:
    """A `modqn evaluate --json` file or a reproduction's results.json; FILE:VARIANT keeps
    that variant's models only."""
    path, _, variant = name.rpartition(":")
    if variant not in VARIANTS:
        return read_json(name)
    result = read_json(path)
    if variant not in result["per_model"]:
        raise SystemExit(f"{name}: {path} has no {variant} models")
    return {
        **result,
        "variants": {variant: result["variants"][variant]},
        "per_model": {variant: result["per_model"][variant]},
        "runs": [run for run in result["runs"] if run["variant"] == variant],
    }


def sets_where_dv_total_is_higher(tables: dict[str, Table]) -> int:
    return int(np.sum(tables["dv"].sums[:, 3] > tables["nodv"].sums[:, 3]))


def bootstrap_counts(per_model: dict[str, np.ndarray], sets: np.ndarray, n: int) -> dict:
    """{count: (5th, 50th, 95th percentile)} of the headline counts and of the sets where
    MODQN-DV's total is higher, over `n` draws of each variant's models with replacement."""
    rng = np.random.default_rng(0)
    draws: dict[str, list[int]] = {}
    for _ in range(n):
        tables = {
            v: make_table(VARIANTS[v], sets, m[rng.integers(len(m), size=len(m))].mean(axis=0))
            for v, m in per_model.items()
        }
        counts = headline_counts(tables["dv"], tables["nodv"])
        counts["sets_where_dv_total_is_higher"] = sets_where_dv_total_is_higher(tables)
        for key, value in counts.items():
            if not key.endswith("cases"):  # the same in every draw
                draws.setdefault(key, []).append(value)
    return {k: tuple(np.percentile(v, (5, 50, 95)).tolist()) for k, v in draws.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("evaluation", nargs="+")
    parser.add_argument("--out", type=Path, help="write the paper's tables of the pooled models")
    parser.add_argument("--bootstrap", type=int, default=0, help="draws of the seeds (0: none)")
    parser.add_argument("--plot", type=Path, help="draw the returns under each priority set")
    args = parser.parse_args()
    results = [read_evaluation(name) for name in args.evaluation]
    result = pooled(results, args.evaluation)
    sets = np.array([row["priorities"] for row in next(iter(result["variants"].values()))])
    per_model = {v: np.array(m) for v, m in result["per_model"].items()}  # [M, P, O]
    if args.bootstrap < 0:
        raise SystemExit(f"--bootstrap: must be 0 or more, got {args.bootstrap}")
    if args.out is not None and (
        set(per_model) != {"dv", "nodv"} or not np.array_equal(sets, paper_priority_sets())
    ):
        raise SystemExit("--out: the tables need both variants and the paper's ten priority sets")
    if args.plot is not None and args.plot.suffix.lower() not in PLOT_SUFFIXES:
        raise SystemExit(f"--plot: {args.plot} is not a {', '.join(PLOT_SUFFIXES)} file name")
    tables = {v: make_table(VARIANTS[v], sets, m.mean(axis=0)) for v, m in per_model.items()}
    if args.plot is not None:
        random = result.get("random_policy")
        plot_priority_sets(
            {VARIANTS[v]: m for v, m in per_model.items()},
            sets,
            args.plot,
            random=None if random is None else [random[o] for o in (*OBJECTIVE_SHORT, "total")],
            objectives=OBJECTIVE_SHORT,
        )
        print(f"drawn to {args.plot}")
    print(f"{result['episodes']} episodes per model and priority set")
    for v, m in per_model.items():
        cells = zip((*OBJECTIVE_SHORT, "total"), tables[v].sums[0], strict=True)
        sums = ", ".join(f"{o} {x:.1f}" for o, x in cells)
        print(f"{VARIANTS[v]}: {len(m)} models; at {sets[0].tolist()}: {sums}")
    if set(tables) == {"dv", "nodv"} and len(sets) > 1:
        print("headline counts:", headline_counts(tables["dv"], tables["nodv"]))
        higher = sets_where_dv_total_is_higher(tables)
        print(f"sets where MODQN-DV's total is higher: {higher} of {len(sets)}")
        if args.bootstrap > 0:
            spread = bootstrap_counts(per_model, sets, args.bootstrap)
            print(f"over {args.bootstrap} draws of the seeds, 5th / 50th / 95th percentiles:")
            for key, (low, mid, high) in spread.items():
                print(f"  {key}: {low:g} / {mid:g} / {high:g}")
        morl = morl_summary({v: t.sums[:, :3] for v, t in tables.items()}, sets)
        print("MORL figures:", json.dumps(morl))
        if args.out is not None:
            args.out.mkdir(parents=True, exist_ok=True)
            paper = {
                v: Table(f"paper {VARIANTS[v]}", paper_priority_sets(), paper_sums(v))
                for v in VARIANTS
            }
            write_reports(args.out, tables, paper)
            print(f"tables written to {args.out}")
    if "random_policy" in result:
        random = result["random_policy"]
        better = seeds_beating_random(per_model, np.array([random[o] for o in OBJECTIVE_SHORT]))
        baseline = {v: t.sums[0] for v, t in tables.items()}
        models = {v: len(m) for v, m in per_model.items()}
        print("\n".join(random_lines(baseline, random, better, models, sets[0])))
        values = [random[o] for o in OBJECTIVE_SHORT]
        draws = args.bootstrap or 2000
        alone = modules_alone(per_model, sets, values, OBJECTIVE_SHORT, draws)
        print("\n".join(modules_alone_lines(alone)))


if __name__ == "__main__":
    main()
