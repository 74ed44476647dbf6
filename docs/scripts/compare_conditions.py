"""Paired comparisons of conditions pooled from several ``reproduce fig4`` results folders.

Usage::

    python docs/scripts/compare_conditions.py DIR[,DIR...] TREATMENT:BASELINE [...]

Rows at the last checkpoint are pooled over the folders (the same root seed gives the same
seeds, so runs of one seed in different folders pair up); for each ``TREATMENT:BASELINE`` pair
it prints the number of pairs, the mean difference +- s.e.m., the ratio of means, how many seeds
the treatment wins, and the Wilcoxon signed-rank p-value (``mlmdp_marl.experiments.stats``).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

from mlmdp_marl.experiments.stats import paired_comparison


def last_rows(directories: list[str]) -> list[dict]:
    rows: list[dict] = []
    for directory in directories:
        with open(Path(directory) / "results.csv", newline="") as handle:
            found = list(csv.DictReader(handle))
        last = max(int(r["checkpoint"]) for r in found)
        rows += [
            {"condition": r["condition"], "seed": r["seed"], "goals": float(r["goals"])}
            for r in found
            if int(r["checkpoint"]) == last
        ]
    return rows


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    rows = last_rows(argv[0].split(","))
    by = {(r["condition"], r["seed"]): r["goals"] for r in rows}
    print("| treatment | baseline | pairs | difference | ratio | wins | Wilcoxon p |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for pair in argv[1:]:
        treatment, baseline = pair.split(":")
        result = paired_comparison(rows, value="goals", baseline=baseline, treatment=treatment)
        seeds = {s for c, s in by if c == treatment} & {s for c, s in by if c == baseline}
        wins = sum(by[(treatment, s)] > by[(baseline, s)] for s in seeds)
        row = result.as_row()
        print(
            f"| {treatment} | {baseline} | {row['n_pairs']} | {row['mean_difference']:+.1f} +- "
            f"{row['sem_difference']:.1f} | x{row['ratio_of_means']:.2f} | {wins}/{len(seeds)} | "
            f"{row['wilcoxon_pvalue']:.2g} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
