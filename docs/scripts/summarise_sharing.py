"""Summarise `mlmdp-marl forage` result folders: goals per forager at checkpoints, paired
shared / independent (or shared / newcomer-fresh) ratios, and library coverage steps.

Usage: ``python docs/scripts/summarise_sharing.py RESULTS_DIR [RESULTS_DIR ...] [--with DIR]``

``--with DIR``: pair every folder with the runs of DIR (the same root seed gives the same
seeds), whose conditions get the suffix ``-before``: e.g. a ``--library shared`` run of a new
option against the shared and independent runs of an earlier folder.
"""

from __future__ import annotations

import sys

import numpy as np

from mlmdp_marl.experiments.results import read_results
from mlmdp_marl.experiments.stats import paired_comparison, summarise


def describe(folder: str, earlier: str | None = None) -> None:
    rows, manifest = read_results(folder)
    config = manifest["config"]
    own = sorted({r["condition"] for r in rows if r["condition"] != "sweeper"})
    if earlier is not None:
        before, _ = read_results(earlier)
        rows = rows + [{**r, "condition": r["condition"] + "-before"} for r in before]
    conditions = sorted({r["condition"] for r in rows if r["condition"] != "sweeper"})
    if not own:
        raise SystemExit(f"{folder}: no forager condition to summarise (only a sweeper?)")
    # the treatment: this folder's shared condition, else its map-only one, else its first
    shared = next((c for suffix in ("-shared", "-map") for c in own if c.endswith(suffix)), own[0])
    baselines = [c for c in conditions if c != shared]
    newcomer = config.get("newcomer_at")
    scope = config.get("forager_config", config["config"])["count_scope"]
    print(
        f"== {folder}: K = {config['n_agents']}, goal mode {config['goal_mode']}, count scope "
        f"{scope}, {config['steps']} steps, "
        f"{len({r['seed'] for r in rows})} seeds"
    )
    if newcomer:
        marks = [newcomer + 1000, newcomer + 5000]
        rows = [r for r in rows if r["joined_at"] == newcomer]
        print(f"   newcomer joining at step {newcomer}; goals since joining")
    else:
        marks = [c for c in (1000, 5000, 10_000, 25_000, 50_000) if c <= config["steps"]]
    for mark in marks:
        chosen = [r for r in rows if r["checkpoint"] == mark]
        summary = {
            s["condition"]: s
            for s in summarise(chosen, by=["condition"], value="goals", unit="seed")
        }
        line = f"   step {mark:>6}: " + ", ".join(
            f"{c} {summary[c]['mean']:.1f} +- {summary[c]['sem']:.1f}"
            for c in conditions
            if c in summary
        )
        for baseline in baselines:
            if baseline not in summary:  # an earlier folder with fewer steps
                continue
            c = paired_comparison(chosen, value="goals", baseline=baseline, treatment=shared)
            line += (
                f"; paired {shared}/{baseline} x{c.ratio_of_means:.2f} "
                f"({c.mean_difference:+.1f} +- {c.sem_difference:.1f}, "
                f"Wilcoxon p {c.wilcoxon_pvalue:.2g})"
            )
        print(line)
    last = max(r["checkpoint"] for r in rows)
    for condition in conditions:
        final = [r for r in rows if r["condition"] == condition and r["checkpoint"] == last]
        if not final:
            continue
        coverage = [r["coverage_step"] for r in final if r["coverage_step"] is not None]
        borrowed = np.mean([r["subtasks_borrowed"] for r in final])
        created = np.mean([r["subtasks_created"] for r in final])
        shares = [r["borrowed_share"] for r in final if r.get("borrowed_share") is not None]
        share = f"; visits in others' subtasks {np.mean(shares):.2f}" if shares else ""
        text = (
            f"{np.mean(coverage):.0f} +- {np.std(coverage, ddof=1) / np.sqrt(len(coverage)):.0f}"
            if len(coverage) > 1
            else "-"
        )
        print(
            f"   {condition}: library covers the map at step {text}; subtasks created "
            f"{created:.1f}, borrowed {borrowed:.1f} per forager{share}"
        )


if __name__ == "__main__":
    arguments = sys.argv[1:]
    earlier = None
    if "--with" in arguments:
        at = arguments.index("--with")
        earlier = arguments[at + 1]
        del arguments[at : at + 2]
    for folder in arguments:
        describe(folder, earlier)
