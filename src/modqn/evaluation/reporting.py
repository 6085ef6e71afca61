"""The paper's evaluation tables: sums per priority set, Delta to the baseline, green and red.

Delta_baseline = (x - x_base) / |x_base| * 100 per column, baseline the (1, 1, 1) row. A
Delta cell is "better" (the paper's green) when it is higher than the other variant's Delta
in the same cell, "worse" (red) when lower; higher is better for every column, since each
is a sum of rewards.
"""

from __future__ import annotations

import csv
import io
from typing import NamedTuple

import numpy as np

from modqn.evaluation.paper_results import COLUMNS

BASELINE = (1.0, 1.0, 1.0)


class Table(NamedTuple):
    """One variant's evaluation table: P priority sets, sums (ca, fc, rg, total)."""

    name: str
    priority_sets: np.ndarray  # [P, 3]
    sums: np.ndarray  # [P, 4]


def make_table(name: str, priority_sets, mean_returns) -> Table:
    """Table from mean per-episode returns [P, 3]; the total is their sum."""
    returns = np.asarray(mean_returns, dtype=np.float64)
    sums = np.concatenate([returns, returns.sum(axis=1, keepdims=True)], axis=1)
    return Table(name, np.asarray(priority_sets, dtype=np.float64), sums)


def baseline_index(table: Table) -> int:
    hits = np.flatnonzero(np.all(np.isclose(table.priority_sets, BASELINE), axis=1))
    if hits.size == 0:
        raise ValueError(f"table {table.name!r} has no baseline row {BASELINE}")
    return int(hits[0])


def deltas(table: Table) -> np.ndarray:
    """[P, 4] (x - x_base) / |x_base| * 100; NaN in the baseline row (the paper's '---')."""
    base = table.sums[baseline_index(table)]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = (table.sums - base) / np.abs(base) * 100.0
    out[baseline_index(table)] = np.nan
    return out


def colours(table: Table, other: Table) -> np.ndarray:
    """[P, 4] +1 better (green), -1 worse (red), 0 equal or baseline, vs the other variant."""
    _check_pair(table, other)
    mine, theirs = deltas(table), deltas(other)
    out = np.sign(np.nan_to_num(mine - theirs, nan=0.0)).astype(int)
    return out


def _check_pair(a: Table, b: Table) -> None:
    if a.priority_sets.shape != b.priority_sets.shape or not np.allclose(
        a.priority_sets, b.priority_sets
    ):
        raise ValueError(f"tables {a.name!r} and {b.name!r} have different priority sets")


def top_priority(priorities) -> int | None:
    """Index of the single highest priority, None when the maximum is shared (e.g. 1,1,1)."""
    p = np.asarray(priorities)
    top = np.flatnonzero(p == p.max())
    return int(top[0]) if top.size == 1 else None


def headline_counts(dv: Table, nodv: Table) -> dict:
    """The paper's two counts over the changed-priority rows (paper: 7 of 9; almost all)."""
    _check_pair(dv, nodv)
    d_dv, d_nodv = deltas(dv), deltas(nodv)
    base = baseline_index(dv)
    changed = [i for i in range(len(dv.sums)) if i != base]
    total = sum(bool(d_dv[i, 3] > d_nodv[i, 3]) for i in changed)
    single = [(i, top_priority(dv.priority_sets[i])) for i in changed]
    single = [(i, k) for i, k in single if k is not None]
    top = sum(bool(d_dv[i, k] > d_nodv[i, k]) for i, k in single)
    return {
        "total_better_with_dv": total,
        "changed_cases": len(changed),
        "top_priority_better_with_dv": top,
        "single_top_priority_cases": len(single),
    }


def _p(priorities) -> str:
    return ", ".join(f"{p:g}" for p in priorities)


def _num(x: float) -> str:
    return f"{x:.1f}"


def _pct(x: float) -> str:
    return "---" if np.isnan(x) else f"{x:.1f}%"


_MARK = {1: " (better)", -1: " (worse)", 0: ""}


def _markdown_header(title: str) -> list[str]:
    """A title line and the header of a per-priority-set Markdown table."""
    return [
        title,
        "",
        "| p (ca, fc, rg) | row | " + " | ".join(COLUMNS) + " |",
        "|---|---|" + "---|" * len(COLUMNS),
    ]


def to_markdown(table: Table, other: Table | None = None) -> str:
    """Markdown: a sums row and a Delta row per priority set; Delta cells marked vs `other`."""
    d = deltas(table)
    marks = colours(table, other) if other is not None else np.zeros_like(d, dtype=int)
    lines = _markdown_header(f"**{table.name}**")
    for i, p in enumerate(table.priority_sets):
        lines.append(f"| {_p(p)} | sum | " + " | ".join(_num(x) for x in table.sums[i]) + " |")
        cells = [_pct(x) + _MARK[int(m)] for x, m in zip(d[i], marks[i], strict=True)]
        lines.append("|  | Delta | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_CELL = {1: "\\cellcolor{green!25}", -1: "\\cellcolor{red!25}", 0: ""}


def to_latex(table: Table, other: Table | None = None) -> str:
    """LaTeX tabular like the paper's: Delta cells in \\cellcolor{green!25} / {red!25}."""
    d = deltas(table)
    marks = colours(table, other) if other is not None else np.zeros_like(d, dtype=int)
    head = "$p_{ca}$ & $p_{fc}$ & $p_{rg}$ & $\\Sigma r_{ca}$ & $\\Sigma r_{fc}$ & "
    head += "$\\Sigma r_{rg}$ & $\\Sigma\\Sigma r_i$ \\\\"
    lines = [f"% {table.name}", "\\begin{tabular}{lll llll}", "\\toprule", head, "\\midrule"]
    for i, p in enumerate(table.priority_sets):
        sums = " & ".join(_num(x) for x in table.sums[i])
        lines.append(" & ".join(f"{x:g}" for x in p) + f" & {sums} \\\\")
        cells = [
            _CELL[int(m)] + _pct(x).replace("%", "\\%") for x, m in zip(d[i], marks[i], strict=True)
        ]
        lines.append("$\\Delta_{baseline}$ & & & " + " & ".join(cells) + " \\\\")
        lines.append("\\midrule" if i < len(table.sums) - 1 else "\\bottomrule")
    lines.append("\\end{tabular}")
    return "\n".join(lines) + "\n"


def to_csv(table: Table, other: Table | None = None) -> str:
    """CSV, one row per priority set: sums, deltas and the better/worse marks."""
    d = deltas(table)
    marks = colours(table, other) if other is not None else np.zeros_like(d, dtype=int)
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(
        [
            "variant",
            "p_ca",
            "p_fc",
            "p_rg",
            *COLUMNS,
            *(f"delta_{c}" for c in COLUMNS),
            *(f"mark_{c}" for c in COLUMNS),
        ]
    )
    for i, p in enumerate(table.priority_sets):
        writer.writerow(
            [
                table.name,
                *(f"{x:g}" for x in p),
                *(f"{x:.4f}" for x in table.sums[i]),
                *("" if np.isnan(x) else f"{x:.4f}" for x in d[i]),
                *({1: "better", -1: "worse", 0: ""}[int(m)] for m in marks[i]),
            ]
        )
    return buffer.getvalue()


def comparison_markdown(ours: Table, paper: Table) -> str:
    """Our sums and Deltas beside the paper's, cell by cell ('ours / paper')."""
    _check_pair(ours, paper)
    d_ours, d_paper = deltas(ours), deltas(paper)
    lines = _markdown_header(f"**{ours.name} (ours) / {paper.name}**")
    for i, p in enumerate(ours.priority_sets):
        sums = [f"{_num(a)} / {_num(b)}" for a, b in zip(ours.sums[i], paper.sums[i], strict=True)]
        lines.append(f"| {_p(p)} | sum | " + " | ".join(sums) + " |")
        ds = [f"{_pct(a)} / {_pct(b)}" for a, b in zip(d_ours[i], d_paper[i], strict=True)]
        lines.append("|  | Delta | " + " | ".join(ds) + " |")
    return "\n".join(lines) + "\n"


def headline_markdown(ours: dict, paper: dict) -> str:
    """The two counts on our runs next to the same counts on the paper's own numbers."""
    return (
        "| claim | ours | paper's numbers | paper's text |\n|---|---|---|---|\n"
        f"| MODQN-DV's Delta of the total better than MODQN's | "
        f"{ours['total_better_with_dv']} of {ours['changed_cases']} | "
        f"{paper['total_better_with_dv']} of {paper['changed_cases']} | 7 of 9 |\n"
        f"| highest-priority objective's Delta better with decision values | "
        f"{ours['top_priority_better_with_dv']} of {ours['single_top_priority_cases']} | "
        f"{paper['top_priority_better_with_dv']} of {paper['single_top_priority_cases']} | "
        "almost all |\n"
    )
