"""Is a new version's behaviour statistically the old one's? Paired by seed, per condition.

Usage::

    python docs/scripts/paired_versions.py BASE_DIR NEW_DIR [CHECKPOINT]

Both folders are results of the same command (``mlmdp-marl reproduce fig4 ...`` or
``mlmdp-marl forage ...``) run with two versions of the package: the same root seed gives the
same seeds, so rows pair up by (condition, seed) and, within a seed, by agent (goals are summed
over a seed's agents of one condition first, so a pair is a run). For each condition it prints
the number of pairs, both means, the mean paired difference (new - base) with its 95%
t-interval, the ratio of means and the Wilcoxon signed-rank p-value; a difference whose
interval lies wholly below 0 is "worse". CHECKPOINT defaults to the last one.
"""

from __future__ import annotations

import csv
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats

from mlmdp_marl.experiments.stats import paired_test


def run_totals(directory: str, checkpoint: int | None) -> tuple[dict, int]:
    """(condition -> seed -> goals summed over the seed's agents, the checkpoint used)."""
    with open(Path(directory) / "results.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    last = checkpoint or max(int(r["checkpoint"]) for r in rows)
    totals: dict = defaultdict(lambda: defaultdict(float))
    for row in rows:
        if int(row["checkpoint"]) == last:
            totals[row["condition"]][row["seed"]] += float(row["goals"])
    return totals, last


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    checkpoint = int(argv[2]) if len(argv) > 2 else None
    base, at = run_totals(argv[0], checkpoint)
    new, _ = run_totals(argv[1], at)
    header = "condition | n | base | new | new - base [95% CI] | ratio | wilcoxon p | verdict"
    print(f"checkpoint {at}\n{header}\n" + "|".join("---" for _ in header.split("|")))
    for condition in sorted(set(base) & set(new)):
        seeds = sorted(set(base[condition]) & set(new[condition]))
        a = np.array([base[condition][s] for s in seeds])
        b = np.array([new[condition][s] for s in seeds])
        difference = b - a
        n = difference.size
        sem = difference.std(ddof=1) / math.sqrt(n) if n > 1 else math.nan
        half = stats.t.ppf(0.975, n - 1) * sem if n > 1 else math.nan
        low, high = difference.mean() - half, difference.mean() + half
        test = paired_test(b, a)
        verdict = "worse" if high < 0 else ("better" if low > 0 else "no difference")
        print(
            f"{condition} | {n} | {a.mean():.1f} | {b.mean():.1f} | "
            f"{difference.mean():+.1f} [{low:+.1f}, {high:+.1f}] | {b.mean() / a.mean():.3f} | "
            f"{test.wilcoxon_pvalue:.3g} | {verdict}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
