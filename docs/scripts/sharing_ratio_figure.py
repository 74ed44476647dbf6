"""Shared / independent goals per forager against steps, one line per `forage` results folder.

Usage (from the repository root)::

    python docs/scripts/sharing_ratio_figure.py OUT.png "20 rooms, K = 8=DIR" "grid, K = 8=DIR" ...

Each DIR is a ``mlmdp-marl forage`` results folder run with ``--library both`` (conditions
``*-shared`` and ``*-independent``). At every checkpoint the ratio is that of the mean goals per
forager over seeds (each seed's goals summed over its foragers first, so a seed is one pair);
the band is the 95% interval of the mean paired ratio over seeds (t, seeds with a positive
independent total). The ratio of cumulative goals, so early differences carry into later points.
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats


def ratios(directory: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(checkpoints, ratio of means, low, high) of shared / independent goals."""
    totals: dict = defaultdict(lambda: defaultdict(float))  # (library, checkpoint) -> seed -> goals
    with open(Path(directory) / "results.csv", newline="") as handle:
        for row in csv.DictReader(handle):
            library = row["condition"].rsplit("-", 1)[-1]
            if library in ("shared", "independent") and not int(row.get("joined_at") or 0):
                totals[(library, int(row["checkpoint"]))][row["seed"]] += float(row["goals"])
    checkpoints = sorted({c for _, c in totals})
    ratio, low, high = [], [], []
    for c in checkpoints:
        shared, alone = totals[("shared", c)], totals[("independent", c)]
        seeds = sorted(s for s in set(shared) & set(alone) if alone[s] > 0)
        a = np.array([shared[s] for s in seeds])
        b = np.array([alone[s] for s in seeds])
        ratio.append(a.mean() / b.mean() if b.mean() > 0 else np.nan)
        per_seed = a / b
        if per_seed.size >= 2:
            half = stats.t.ppf(0.975, per_seed.size - 1) * per_seed.std(ddof=1)
            half /= np.sqrt(per_seed.size)
        else:
            half = np.nan
        low.append(per_seed.mean() - half)
        high.append(per_seed.mean() + half)
    return np.array(checkpoints), np.array(ratio), np.array(low), np.array(high)


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__.split("\n\n")[1], file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6.5, 4))
    for item in argv[1:]:
        label, _, directory = item.rpartition("=")
        steps, ratio, low, high = ratios(directory)
        (line,) = axis.plot(steps, ratio, marker="o", markersize=3, label=label)
        axis.fill_between(steps, low, high, color=line.get_color(), alpha=0.15, linewidth=0)
    axis.axhline(1.0, color="grey", linewidth=1)
    axis.set(xlabel="steps", ylabel="goals per forager, shared / independent", xscale="log")
    axis.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(argv[0], dpi=130)
    print(f"wrote {argv[0]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
