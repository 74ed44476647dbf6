"""The scaling figure: the hierarchical forager against world size (corridors of rooms).

Usage (from the repository root)::

    python docs/scripts/layout_tables.py "20 rooms=D20,D20V@voronoi" "50 rooms=..." \
        "100 rooms=..." --json tables.json
    python docs/scripts/scaling_figure.py tables.json docs/figures/scaling.png

Reads the rows that ``layout_tables.py`` writes (layouts labelled "N rooms"; other labels are
skipped) and draws, for every hierarchical condition (``hier-weights`` and its ``@TAG``
versions), two panels against the number of rooms: the fraction of the map-knowing sweeper
(per-seed mean +- s.e.m.) and the paired ratio of means to the tuned flat explorer; the stuck
runs are written next to each point.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def series(tables: dict) -> dict[str, list[tuple[int, dict]]]:
    """condition -> [(rooms, row)] over the "N rooms" layouts, by rooms."""
    out: dict[str, list[tuple[int, dict]]] = {}
    for label, rows in tables.items():
        words = label.split()
        if len(words) != 2 or words[1] != "rooms" or not words[0].isdigit():
            continue
        for row in rows:
            condition = row["condition"]
            if condition == "hier-weights" or condition.startswith("hier-weights@"):
                out.setdefault(row["condition"], []).append((int(words[0]), row))
    return {name: sorted(points, key=lambda p: p[0]) for name, points in out.items()}


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: scaling_figure.py TABLES_JSON OUT_PNG", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    lines = series(json.loads(Path(argv[0]).read_text()))
    figure, (left, right) = plt.subplots(1, 2, figsize=(9, 3.6))
    for name, points in lines.items():
        rooms = [r for r, _ in points]
        fraction = [row.get("of_sweeper", float("nan")) for _, row in points]
        error = [row.get("of_sweeper_sem", 0.0) for _, row in points]
        left.errorbar(rooms, fraction, yerr=error, marker="o", capsize=3, label=name)
        for r, f, (_, row) in zip(rooms, fraction, points, strict=True):
            left.annotate(
                f"{row['stuck']} stuck",
                (r, f),
                textcoords="offset points",
                xytext=(4, 4),
                fontsize=7,
            )
        right.plot(
            rooms,
            [row.get("vs_explore", float("nan")) for _, row in points],
            marker="o",
            label=name,
        )
    left.set(xlabel="rooms in the corridor", ylabel="goals / sweeper's (per seed)", ylim=(0, 1))
    right.axhline(2.0, color="grey", linestyle=":", linewidth=1)
    right.set(xlabel="rooms in the corridor", ylabel="goals / flat explorer's", ylim=(0, None))
    for axis in (left, right):
        axis.set_xscale("log")
        axis.set_xticks([20, 50, 100, 200])
        axis.set_xticklabels(["20", "50", "100", "200"])
        axis.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        axis.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(argv[1], dpi=130)
    print(f"wrote {argv[1]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
