"""Fig. 4-style tables across layouts: goals, fraction of the sweeper, stuck runs, droughts,
late decline.

Usage (from the repository root)::

    python docs/scripts/layout_tables.py "20 rooms=DIR" "4x5 grid=DIR1,DIR2@voronoi" [--json OUT]

Each DIR is a ``mlmdp-marl reproduce fig4`` results directory (``results.csv``: cumulative
goals per condition, seed and checkpoint); directories sharing a label are pooled (seeds are
``SeedSequence(--seed).spawn(N)``, so a seed is the same goal sequence in every run with the
same root seed). ``DIR@TAG`` names that directory's hierarchical conditions ``NAME@TAG`` (e.g.
the same condition run with ``--subtask-partition voronoi``), so that two versions of one
condition can sit in one table. Per layout and condition it prints, over seeds: goals at the
last checkpoint (mean +- s.e.m.), their fraction of the sweeper's goals on the same seed, the
stuck runs (:func:`mlmdp_marl.experiments.health.stuck_seeds`), the runs with a drought
(:func:`~mlmdp_marl.experiments.health.has_drought`), the late goal-rate ratio
(:func:`~mlmdp_marl.experiments.health.late_rate_ratio`: last 10,000 steps against steps
5,000-15,000; mean and the number of runs below 0.95) and, for every ``hier-weights`` row, the
paired ratio to ``explore-tuned`` with its Wilcoxon p.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from mlmdp_marl.experiments.health import (
    DECLINE_RATIO,
    has_drought,
    late_rate_ratio,
    longest_drought,
    stuck_seeds,
)
from mlmdp_marl.experiments.stats import mean_sem, paired_test


def read_runs(directories: list[str]) -> dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """condition -> seed -> (checkpoints, cumulative goals), pooled over ``directories``
    (each ``DIR`` or ``DIR@TAG``, see the module docstring)."""
    runs: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for item in directories:
        directory, _, tag = item.rpartition("@") if "@" in item else (item, "", "")
        with open(Path(directory) / "results.csv", newline="") as handle:
            for row in csv.DictReader(handle):
                condition = row["condition"]
                if tag and condition.startswith("hier"):
                    condition = f"{condition}@{tag}"
                runs[condition][row["seed"]].append((int(row["checkpoint"]), float(row["goals"])))
    out: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]] = {}
    for condition, by_seed in runs.items():
        out[condition] = {}
        for seed, points in by_seed.items():
            points = sorted(dict(points).items())
            out[condition][seed] = (
                np.array([p[0] for p in points]),
                np.array([p[1] for p in points]),
            )
    return out


def is_hierarchical(condition: str) -> bool:
    """``hier-weights`` or one of its ``@TAG`` versions (not the ablations' other names)."""
    return condition == "hier-weights" or condition.startswith("hier-weights@")


def layout_rows(runs: dict) -> list[dict]:
    """One summary row per condition of one layout."""
    final = {c: {s: g[-1] for s, (_, g) in by_seed.items()} for c, by_seed in runs.items()}
    sweeper = final.get("sweeper", {})
    rows = []
    for condition in sorted(runs):
        goals = final[condition]
        mean, sem = mean_sem(goals.values())
        row = {"condition": condition, "n": len(goals), "goals": mean, "goals_sem": sem}
        shared = sorted(set(goals) & set(sweeper))
        if shared and condition != "sweeper":
            fraction = [goals[s] / sweeper[s] for s in shared]
            row["of_sweeper"], row["of_sweeper_sem"] = mean_sem(fraction)
        stuck = stuck_seeds(goals)
        row["stuck"] = len(stuck)
        row["stuck_seeds"] = stuck
        dry = {s: longest_drought(*runs[condition][s]) for s in goals}
        row["droughts"] = sum(has_drought(*runs[condition][s]) for s in goals)
        row["drought_seeds"] = [s for s in goals if has_drought(*runs[condition][s])]
        row["longest_drought"] = max(dry.values())
        ratios = []
        for steps, cumulative in runs[condition].values():
            if steps[-1] >= 15_000 + 10_000:
                ratios.append(late_rate_ratio(steps, cumulative))
        finite = [r for r in ratios if math.isfinite(r)]
        if finite:
            row["late_ratio"], row["late_ratio_sem"] = mean_sem(finite)
            row["late_declines"] = sum(r < DECLINE_RATIO for r in finite)
        if is_hierarchical(condition) and "explore-tuned" in final:
            explore = final["explore-tuned"]
            seeds = sorted(set(goals) & set(explore))
            if seeds:
                test = paired_test([goals[s] for s in seeds], [explore[s] for s in seeds])
                row["vs_explore"] = test.ratio_of_means
                row["vs_explore_p"] = test.wilcoxon_pvalue
                row["vs_explore_wins"] = sum(goals[s] > explore[s] for s in seeds)
        rows.append(row)
    return rows


def _cell(row: dict, key: str, spec: str = ".1f") -> str:
    if key not in row:
        return "-"
    value = format(row[key], spec)
    if f"{key}_sem" in row and math.isfinite(row[f"{key}_sem"]):
        value += f" +- {format(row[f'{key}_sem'], spec)}"
    return value


def markdown(tables: dict[str, list[dict]]) -> str:
    lines = [
        "| layout | condition | n | goals | of sweeper | stuck | droughts (longest) "
        "| late ratio (declines) | vs explore-tuned |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for layout, rows in tables.items():
        for row in rows:
            late = _cell(row, "late_ratio", ".2f")
            if "late_declines" in row:
                late += f" ({row['late_declines']}/{row['n']})"
            versus = "-"
            if "vs_explore" in row:
                versus = (
                    f"x{row['vs_explore']:.2f} ({row['vs_explore_wins']}/{row['n']}; "
                    f"p {row['vs_explore_p']:.3g})"
                )
            lines.append(
                f"| {layout} | {row['condition']} | {row['n']} | {_cell(row, 'goals')} | "
                f"{_cell(row, 'of_sweeper', '.3f')} | {row['stuck']} | "
                f"{row['droughts']} ({row['longest_drought']:,.0f}) | {late} | {versus} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("layouts", nargs="+", help='"label=DIR[,DIR...]"')
    parser.add_argument("--json", help="also write the rows as JSON here")
    args = parser.parse_args(argv)
    tables = {}
    for item in args.layouts:
        label, _, dirs = item.partition("=")
        if not dirs:
            parser.error(f"expected label=DIR[,DIR...]; got {item!r}")
        tables[label] = layout_rows(read_runs(dirs.split(",")))
    print(markdown(tables))
    if args.json:
        Path(args.json).write_text(json.dumps(tables, indent=1, default=float) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
