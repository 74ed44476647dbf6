"""Issue 14: pair two conditions of issue14_screen.py output by seed.

Usage: ``python docs/scripts/issue14_pair.py FILE_A TAG_A FILE_B TAG_B``: goals (mean +- s.e.m.,
paired difference with its 95% t-interval, Wilcoxon), stuck runs (window test and goals below a
third of the median) and the late-decline ratio when the runs have 50,000 steps.
"""

import json
import sys

import numpy as np
from scipy import stats


def load(path, tag, rooms=None, layout=None):
    out = {}
    for line in open(path):
        line = line.strip()
        if not line.startswith("{"):
            continue
        d = json.loads(line)
        if d["tag"] != tag:
            continue
        if rooms is not None and d["rooms"] != rooms:
            continue
        if layout is not None and d["layout"] != layout:
            continue
        out[d["seed"]] = d
    return out


def summary(a, b, key):
    seeds = sorted(set(a) & set(b))
    x = np.array([a[s][key] for s in seeds], float)
    y = np.array([b[s][key] for s in seeds], float)
    d = y - x
    n = len(d)
    ci = stats.t.ppf(0.975, n - 1) * d.std(ddof=1) / np.sqrt(n) if n > 1 else np.nan
    try:
        p = stats.wilcoxon(y, x).pvalue if np.any(d != 0) else 1.0
    except ValueError:
        p = float("nan")
    return seeds, x, y, d, ci, p


if __name__ == "__main__":
    pa, ta, pb, tb = sys.argv[1:5]
    a, b = load(pa, ta), load(pb, tb)
    seeds, x, y, d, ci, p = summary(a, b, "goals")
    print(f"n={len(seeds)} seeds {seeds[0]}..{seeds[-1]}")
    print(
        f"goals {ta}: {x.mean():.1f} +- {x.std(ddof=1) / np.sqrt(len(x)):.1f}  "
        f"{tb}: {y.mean():.1f} +- {y.std(ddof=1) / np.sqrt(len(y)):.1f}"
    )
    print(
        f"diff {d.mean():+.1f} [{d.mean() - ci:+.1f}, {d.mean() + ci:+.1f}]  "
        f"ratio {y.mean() / x.mean():.3f}  wins {int((d > 0).sum())}/{len(d)}  Wilcoxon p {p:.3g}"
    )
    for tag, dd in ((ta, a), (tb, b)):
        stuck = [s for s in seeds if dd[s]["stuck"]]
        med = np.median([dd[s]["goals"] for s in seeds])
        low = [s for s in seeds if dd[s]["goals"] < med / 3]
        print(
            f"{tag}: stuck (window test) {len(stuck)} {stuck}; "
            f"goals < median/3 ({med:.0f}/3): {len(low)} {low}"
        )
    if all(a[s].get("late_ratio") is not None for s in seeds):
        for tag, dd in ((ta, a), (tb, b)):
            r = np.array([dd[s]["late_ratio"] for s in seeds])
            print(
                f"{tag}: late ratio mean {r.mean():.3f} +- "
                f"{r.std(ddof=1) / np.sqrt(len(r)):.3f}; seeds < 0.95: "
                f"{int((r < 0.95).sum())}/{len(r)}; min {r.min():.2f}"
            )
        seeds, x, y, d, ci, p = summary(a, b, "late_ratio")
        print(
            f"late ratio diff {d.mean():+.3f} [{d.mean() - ci:+.3f}, {d.mean() + ci:+.3f}] "
            f"Wilcoxon p {p:.3g}"
        )
    print("per seed:", " ".join(f"{s}:{int(a[s]['goals'])}->{int(b[s]['goals'])}" for s in seeds))
