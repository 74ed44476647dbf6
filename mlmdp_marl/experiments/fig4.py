"""``mlmdp-marl reproduce fig4``: foraging in the corridor of rooms (the paper's Fig. 4).

One forager, 50,000 steps, goals counted. Conditions (settings tuned on env seeds 100-102; the
reported seeds come from ``SeedSequence(--seed)`` and never include them):

================  ==========================================================================
hier-weights      the online hierarchy composing the lower task's weights (docs/DECISIONS.md), tuned
                  (OnlineConfig's defaults)
hier-weights-first  the same with the first tuning round's weaker room layer (c_h 0.5, beta_h 30)
hier-mixture      the paper's Eq. 2 mixture with activation and instruction (E17, E23)
explore-matched   exploration only, with hier-weights' exploration settings (the ablation)
explore-tuned     exploration only, tuned on its own
q_boltzmann       optimistic Q-learning, Boltzmann (tau 0.1)
q_count           optimistic Q-learning with a count bonus (tau 0.05, beta 0.1)
random            the passive random walk
sweeper           the map-knowing upper reference (docs/RESULTS.md)
================  ==========================================================================
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from mlmdp_marl.agents import split_settings
from mlmdp_marl.experiments.ablations import given_rooms_library, reveal_map
from mlmdp_marl.experiments.cli import (
    UsageError,
    add_partition_argument,
    add_rooms_argument,
    corridor_rooms,
    draw_figures,
    env_refused,
    positive_int,
    record_sweep,
    resolve_runs,
    single_run_note,
    wrote,
)
from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers
from mlmdp_marl.experiments.runner import RunSpec, make_specs, spawn_seeds
from mlmdp_marl.experiments.stats import format_table, paired_comparison, summarise
from mlmdp_marl.online import OnlineConfig

__all__ = ["ABLATIONS", "CONDITIONS", "add_arguments", "fig4_job", "plot_results", "run"]

# Tuned on env seeds 100-102 (docs/RESULTS.md, "Tuning"); the configs' defaults are the first.
TUNED_HIERARCHY = {
    "state_reward": -1.0,
    "passive_weight": 0.0,
    "instruction_sharpness": 20.0,
    "higher_cost": 3.0,
    "higher_novelty_sharpness": 300.0,
}
# The first tuning round's weaker room layer (c_h 0.5, beta_h 30), kept as an ablation; the
# second round (same seeds) chose c_h 3, beta_h 300, now also OnlineConfig's defaults.
TUNED_HIERARCHY_FIRST = {**TUNED_HIERARCHY, "higher_cost": 0.5, "higher_novelty_sharpness": 30.0}
TUNED_EXPLORE = {
    "state_reward": -0.3,
    "passive_weight": 0.0,
    "novelty_sharpness": 100.0,
    "novelty_form": "count",  # tuned so
}
# The paper's Eq. 2 at our first design's defaults (alpha 1/3 each, beta_f 1, r_i -0.1, E16).
MIXTURE = {
    "hierarchy": "mixture",
    "higher_reward": "accumulated",
    "novelty_sharpness": 1.0,
    "novelty_form": "count",
    "state_reward": -0.1,
    "instruction_scale": 10.0,
}

CONDITIONS: dict[str, dict[str, Any]] = {
    "hier-weights": {"kind": "online", "config": TUNED_HIERARCHY},
    "hier-mixture": {"kind": "online", "config": MIXTURE},
    "explore-matched": {"kind": "explore", "config": TUNED_HIERARCHY},
    "explore-tuned": {"kind": "explore", "config": TUNED_EXPLORE},
    "q_boltzmann": {"kind": "q_boltzmann", "config": {}},
    "q_count": {"kind": "q_count", "config": {}},
    "random": {"kind": "random", "config": {}},
    "sweeper": {"kind": "sweeper", "config": {}},
}

ABLATIONS: dict[str, dict[str, Any]] = {
    "hier-weights-first": {"kind": "online", "config": TUNED_HIERARCHY_FIRST},
    "hier-weights-known-map": {"kind": "online", "config": TUNED_HIERARCHY, "map": "known"},
    "explore-tuned-known-map": {"kind": "explore", "config": TUNED_EXPLORE, "map": "known"},
    "hier-weights-no-birth-boost": {
        "kind": "online",
        "config": {**TUNED_HIERARCHY, "birth_boost": 1.0},
    },
    "hier-weights-given-rooms": {"kind": "online", "config": TUNED_HIERARCHY, "rooms": "given"},
    "hier-weights-known-map-given-rooms": {
        "kind": "online",
        "config": TUNED_HIERARCHY,
        "map": "known",
        "rooms": "given",
    },
}
"""Conditions run only when named in ``--conditions`` (issue 5's ablations)."""


LMDP_KINDS = ("online", "explore", "hier", "passive")
"""The conditions' kinds whose foragers read a task library."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--steps",
        type=positive_int,
        default=None,
        metavar="N",
        help="steps per run (default 50000; 2000 with --quick)",
    )
    add_rooms_argument(parser)
    add_partition_argument(parser)
    parser.add_argument(
        "--conditions",
        default=",".join(CONDITIONS),
        help="comma-separated subset of: "
        + ", ".join(CONDITIONS)
        + " (default: all of these); ablations: "
        + ", ".join(ABLATIONS),
    )


def fig4_job(spec: RunSpec) -> list[dict[str, Any]]:
    """One run of one condition: cumulative goals at the checkpoints."""
    p = spec.params
    env = make_env(n_agents=1, max_cycles=p["steps"], n_rooms=p["n_rooms"], layout=p["layout"])
    config, behaviour = split_settings(
        {k: tuple(v) if isinstance(v, list) else v for k, v in p["config"].items()}
    )
    foragers, libraries = make_foragers(
        p["kind"], env, spec.seed, config=config, forager_config=behaviour, library="independent"
    )
    if p.get("rooms") == "given":
        for agent in foragers:
            libraries[agent] = given_rooms_library(env, config, agent)
    if p.get("map") == "known":
        for library in {id(lib): lib for lib in libraries.values() if lib is not None}.values():
            reveal_map(library, env.unwrapped.layout)
    checkpoints = sorted({int(c) for c in np.linspace(0, p["steps"], 51)[1:]} - {0})
    result = play_foragers(
        env, foragers, libraries, seed=spec.seed, steps=p["steps"], checkpoints=checkpoints
    )
    agent = next(iter(foragers))
    return [
        {
            "agent": agent,
            "checkpoint": c,
            "goals": g,
            "first_goal": result.first_goal[agent],
            "distinct_states": result.distinct_states[agent],
        }
        for c, g in zip(result.checkpoints, result.goals_at[agent], strict=True)
    ]


def run(args: argparse.Namespace) -> int:
    runs = resolve_runs(args, default=20, quick=2)
    steps = args.steps if args.steps is not None else (2000 if args.quick else 50_000)
    chosen = [c.strip() for c in args.conditions.split(",") if c.strip()]
    every = {**CONDITIONS, **ABLATIONS}
    unknown = [name for name in chosen if name not in every]
    if unknown or not chosen:
        raise UsageError(
            "argument --conditions: expected a comma-separated subset of "
            f"{', '.join(every)}; got {args.conditions!r}"
        )
    n_rooms = corridor_rooms(args)
    try:  # the env refuses what it cannot be made with, here rather than in every worker
        make_env(n_agents=1, max_cycles=steps, n_rooms=n_rooms, layout=args.layout)
    except (TypeError, ValueError) as error:
        raise UsageError(env_refused(args, error)) from None
    conditions = {name: every[name] for name in dict.fromkeys(chosen)}
    if args.subtask_partition != OnlineConfig().subtask_partition:  # not the default: recorded
        conditions = {
            name: {**c, "config": {**c["config"], "subtask_partition": args.subtask_partition}}
            if c["kind"] in LMDP_KINDS
            else c
            for name, c in conditions.items()
        }
    single = single_run_note(args, runs)
    params = {"steps": steps, "n_rooms": n_rooms, "layout": args.layout}
    specs = make_specs("fig4", conditions, spawn_seeds(args.seed, runs), params=params)
    resolved = {  # every setting, so that the manifest outlives a change of defaults
        name: {
            "library": (pair := split_settings(c["config"]))[0].to_dict(),
            "forager": pair[1].to_dict(),
        }
        for name, c in conditions.items()
        if c["kind"] in LMDP_KINDS
    }
    rows, manifest = record_sweep(
        args,
        fig4_job,
        specs,
        config={"params": params, "conditions": conditions, "resolved_configs": resolved},
    )
    paths = draw_figures(args, plot_results, rows, manifest)
    print(summary_table(rows, paired=not single))
    print(wrote(args.out, paths))
    return 0


def summary_table(rows: list[dict], *, paired: bool = True) -> str:
    """Goals at the last checkpoint per condition, as a fraction of the sweeper, and (with
    ``paired``) paired tests of hier-weights against every other condition."""
    last = max(r["checkpoint"] for r in rows)
    final = [r for r in rows if r["checkpoint"] == last]
    summary = summarise(final, by=["condition"], value="goals", unit="seed")
    sweeper = next((s["mean"] for s in summary if s["condition"] == "sweeper"), None)
    table = []
    for s in summary:
        row = {
            "condition": s["condition"],
            "n": s["n"],
            "goals": f"{s['mean']:.1f} +- {s['sem']:.1f}" if s["n"] >= 2 else f"{s['mean']:.1f}",
        }
        row["of_sweeper"] = f"{s['mean'] / sweeper:.3f}" if sweeper else "-"
        table.append(row)
    text = [
        f"goals in {last} steps (mean +- s.e.m.)",
        format_table(table, ["condition", "n", "goals", "of_sweeper"]),
    ]
    names = {s["condition"] for s in summary}
    tests = []
    if "hier-weights" in names and paired:
        for other in sorted(names - {"hier-weights", "sweeper"}):
            try:
                c = paired_comparison(
                    final, value="goals", baseline=other, treatment="hier-weights"
                )
            except ValueError:
                continue
            tests.append({"versus": other, **c.as_row()})
    if tests:
        text.append("hier-weights against each condition, paired by seed")
        text.append(
            format_table(
                tests,
                [
                    "versus",
                    "n_pairs",
                    "mean_difference",
                    "sem_difference",
                    "ratio_of_means",
                    "wilcoxon_pvalue",
                ],
            )
        )
    return "\n".join(text)


def plot_results(rows, manifest, out_dir, *, formats=("png",)) -> list[Path]:
    from mlmdp_marl.experiments.plots import plot_curves

    return plot_curves(
        rows,
        "checkpoint",
        "goals",
        "condition",
        Path(out_dir) / "fig4_goals",
        unit="seed",
        title="Fig. 4: goals in the corridor of rooms",
        xlabel="step",
        ylabel="goals (cumulative)",
        formats=formats,
    )
