"""Goals as a fraction of the map-knowing sweeper, layout by layout (issue 5's chart).

Usage::

    python docs/scripts/sweeper_fractions.py OUT.png "20 rooms=DIR" "50 rooms=DIR" ...

Each DIR is a ``mlmdp-marl reproduce fig4`` results directory (``results.csv``) holding a
``sweeper`` condition; several directories may share one label (``"20 rooms=DIR1,DIR2"``): their
rows are pooled, so the sweeper may come from another run with the same root seed (seeds are
``SeedSequence(--seed).spawn(N)``, so seed i is the same goal sequence in every run). For every
condition and layout the fraction is computed per seed, ``goals / sweeper goals`` on the same
seed (the same goal sequence), and reported as mean +- s.e.m. over the seeds both have. Prints a
Markdown table and writes a grouped bar chart.
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np


def final_goals(directories: list[str]) -> dict[str, dict[str, float]]:
    """condition -> seed -> goals at the last checkpoint, pooled over ``directories``."""
    goals: dict[str, dict[str, float]] = defaultdict(dict)
    for directory in directories:
        with open(Path(directory) / "results.csv", newline="") as handle:
            rows = list(csv.DictReader(handle))
        last = max(int(r["checkpoint"]) for r in rows)
        for r in rows:
            if int(r["checkpoint"]) == last:
                goals[r["condition"]][r["seed"]] = float(r["goals"])
    return goals


def fractions(goals: dict[str, dict[str, float]]) -> dict[str, tuple[float, float, int]]:
    """condition -> (mean, s.e.m., n) of goals / sweeper goals on the same seed."""
    sweeper = goals.get("sweeper")
    if not sweeper:
        raise SystemExit("no sweeper condition in these results")
    out = {}
    for condition, by_seed in goals.items():
        seeds = sorted(set(by_seed) & set(sweeper))
        if not seeds:
            continue
        ratio = np.array([by_seed[s] / sweeper[s] for s in seeds])
        sem = ratio.std(ddof=1) / np.sqrt(ratio.size) if ratio.size > 1 else float("nan")
        out[condition] = (float(ratio.mean()), float(sem), int(ratio.size))
    return out


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    out_path = Path(argv[0])
    layouts = {}
    for item in argv[1:]:
        label, _, dirs = item.partition("=")
        layouts[label] = fractions(final_goals(dirs.split(",")))
    conditions = sorted({c for f in layouts.values() for c in f} - {"sweeper"})
    header = "| condition | " + " | ".join(layouts) + " |"
    print(header)
    print("|---|" + "---:|" * len(layouts))
    for condition in conditions:
        cells = []
        for f in layouts.values():
            if condition in f:
                mean, sem, n = f[condition]
                cells.append(f"{mean:.3f} +- {sem:.3f} (n={n})")
            else:
                cells.append("-")
        print(f"| {condition} | " + " | ".join(cells) + " |")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(layouts), 3.6))
    width = 0.8 / max(len(conditions), 1)
    x = np.arange(len(layouts))
    for i, condition in enumerate(conditions):
        means = [f.get(condition, (np.nan, np.nan, 0))[0] for f in layouts.values()]
        sems = [f.get(condition, (np.nan, np.nan, 0))[1] for f in layouts.values()]
        ax.bar(
            x + (i - (len(conditions) - 1) / 2) * width,
            means,
            width,
            yerr=sems,
            label=condition,
            capsize=2,
        )
    ax.set_xticks(x, list(layouts))
    ax.set_ylabel("goals / sweeper's goals (same seed)")
    ax.set_title("Goals in 50,000 steps as a fraction of the map-knowing sweeper")
    ax.axhline(1.0, color="k", lw=0.5)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=120)
    print(f"wrote {out_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
