"""``mlmdp-marl forage``: K foragers sharing one task library, against one library each.

Every run plays ``--agents`` foragers of ``--kind`` on the corridor of rooms (or ``--layout
MAP``) for ``--steps`` steps, once with one shared library and once with independent libraries,
on the same seeds (paired); ``--library map`` gives each forager a library of its own whose map
(not its subtasks) is learned from every forager's experience. A map-knowing sweeper on the
same layout and seeds is the upper reference; every goal count is also reported as a fraction
of it.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from mlmdp_marl.agents import ForagerConfig, split_settings
from mlmdp_marl.experiments.cli import figure_formats, record_sweep, resolve_runs
from mlmdp_marl.experiments.episodes import (
    AGENT_KINDS,
    library_config,
    make_env,
    make_foragers,
    play_foragers,
)
from mlmdp_marl.experiments.runner import RunSpec, make_specs, spawn_seeds
from mlmdp_marl.experiments.stats import format_table, paired_comparison, summarise
from mlmdp_marl.online import BIRTH_SCOPES, SUBTASK_PARTITIONS, OnlineConfig

__all__ = ["add_arguments", "forage_job", "plot_results", "run"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--agents", type=int, default=4, help="foragers K (default 4)")
    parser.add_argument("--steps", type=int, default=None, help="steps per run (default 5000)")
    parser.add_argument("--rooms", type=int, default=20, help="rooms in the corridor (20)")
    parser.add_argument(
        "--kind",
        default="online",
        choices=AGENT_KINDS[:4],
        help="LMDP forager condition (default online)",
    )
    parser.add_argument(
        "--library",
        default="both",
        choices=("both", "shared", "independent", "map"),
        help="both (shared and independent, paired), one of them, or map: a library per "
        "forager whose map is learned from everyone, its subtasks from its own first visits",
    )
    parser.add_argument("--goal-mode", default="independent", choices=("independent", "shared"))
    parser.add_argument("--count-scope", default="agent", choices=("agent", "shared"))
    parser.add_argument("--hierarchy", default="weights", choices=("weights", "mixture", "none"))
    parser.add_argument(
        "--birth-scope",
        default="library",
        choices=BIRTH_SCOPES,
        help="whose k^0 discoveries make and seed a subtask (OnlineConfig.birth_scope; library)",
    )
    parser.add_argument(
        "--subtask-partition",
        default="none",
        choices=SUBTASK_PARTITIONS,
        help="seed the subtask factors on a partition of the known map (OnlineConfig."
        "subtask_partition; none)",
    )
    parser.add_argument("--no-sweeper", action="store_true", help="skip the sweeper reference")
    parser.add_argument(
        "--newcomer",
        type=int,
        default=None,
        metavar="STEP",
        help="the last forager joins at STEP: its goals in the next 5000 steps "
        "with the matured shared library against a fresh library of its own",
    )


def _checkpoints(steps: int) -> list[int]:
    marks = {c for c in (1000, 5000, 10_000, 25_000, 50_000, 100_000) if c <= steps}
    marks.update(int(x) for x in np.linspace(0, steps, 11)[1:])
    return sorted(marks)


def forage_job(spec: RunSpec) -> list[dict[str, Any]]:
    """One run: rows per forager x checkpoint (goals so far) with the run's sharing figures."""
    p = spec.params
    env = make_env(
        n_agents=p["n_agents"],
        max_cycles=p["steps"],
        n_rooms=p["n_rooms"],
        layout=p["layout"],
        goal_mode=p["goal_mode"],
    )
    config = OnlineConfig.from_dict(p["config"])
    behaviour = ForagerConfig.from_dict(p["forager_config"])
    foragers, libraries = make_foragers(
        p["kind"], env, spec.seed, config=config, forager_config=behaviour, library=p["library"]
    )
    newcomer = p.get("newcomer_at")
    join_at = {sorted(foragers)[-1]: newcomer} if newcomer else None
    marks = _checkpoints(p["steps"]) + ([newcomer + 1000, newcomer + 5000] if newcomer else [])
    result = play_foragers(
        env,
        foragers,
        libraries,
        seed=spec.seed,
        steps=p["steps"],
        checkpoints=sorted(set(marks)),
        join_at=join_at,
        subtask_quality=p["kind"] in ("online", "hier"),
    )
    rows = []
    for agent in sorted(foragers):
        coverage = result.coverage_step.get(result.library_of[agent])
        quality = result.quality.get(agent) or [{}] * len(result.checkpoints)
        for checkpoint, goals, measured in zip(
            result.checkpoints, result.goals_at[agent], quality, strict=True
        ):
            rows.append(
                {
                    "agent": agent,
                    "kind": p["kind"],
                    "library": p["library"],
                    "n_agents": p["n_agents"],
                    "checkpoint": checkpoint,
                    "goals": goals,
                    "first_goal": result.first_goal[agent],
                    "distinct_states": result.distinct_states[agent],
                    "coverage_step": coverage,
                    "subtasks_created": result.subtasks_created[agent],
                    "subtasks_borrowed": result.subtasks_borrowed[agent],
                    "borrowed_share": round(result.borrowed_share.get(agent, 0.0), 6),
                    "joined_at": result.joined_at[agent],
                    "coherence": _rounded(measured.get("coherence")),
                    "purity": _rounded(measured.get("purity")),
                }
            )
    return rows


def _rounded(value) -> float | None:
    """A quality figure for the results table (None when not measured or not defined)."""
    if value is None or not np.isfinite(value):
        return None
    return round(float(value), 4)


def run(args: argparse.Namespace) -> int:
    runs = resolve_runs(args, default=4, quick=2)
    steps = args.steps or (1000 if args.quick else 5000)
    config, behaviour = split_settings(
        {
            "count_scope": args.count_scope,
            "hierarchy": args.hierarchy,
            "birth_scope": args.birth_scope,
            "subtask_partition": args.subtask_partition,
        }
    )
    try:  # record the scope the libraries grow with ("visits" for --library map)
        config = library_config(config, args.library, args.kind)
    except ValueError as error:
        raise SystemExit(f"forage: {error}") from error
    params = {
        "n_agents": args.agents,
        "steps": steps,
        "n_rooms": args.rooms,
        "layout": args.layout,
        "goal_mode": args.goal_mode,
        "kind": args.kind,
        "config": config.to_dict(),
        "forager_config": behaviour.to_dict(),
    }
    modes = ("shared", "independent") if args.library == "both" else (args.library,)
    if args.newcomer:
        params["newcomer_at"] = args.newcomer
        steps = max(steps, args.newcomer + 5000)
        params["steps"] = steps
        modes = ("shared", "newcomer-fresh")
    conditions = {f"{args.kind}-{mode}": {"library": mode} for mode in modes}
    if not args.no_sweeper:
        conditions["sweeper"] = {"kind": "sweeper", "library": "independent"}
    specs = make_specs("forage", conditions, spawn_seeds(args.seed, runs), params=params)
    rows, manifest = record_sweep(args, forage_job, specs, config=params)
    paths = plot_results(rows, manifest, args.out, formats=figure_formats(args))
    _print_summary(rows, args.kind, modes, steps)
    print(
        f"wrote {Path(args.out) / 'results.csv'}, {Path(args.out) / 'manifest.json'}, "
        + ", ".join(str(path) for path in paths)
    )
    return 0


SUMMARY_COLUMNS = (
    "goals",
    "first_goal",
    "subtasks_created",
    "subtasks_borrowed",
    "borrowed_share",
    "coherence",
    "purity",
)
"""Per-forager columns of the printed table (``borrowed_share``: see ``EpisodeResult``;
``coherence`` and ``purity``: the layer-0 subtask quality of its library at the end,
:mod:`mlmdp_marl.experiments.subtask_quality`)."""


def _final_rows(rows: list[dict]) -> list[dict]:
    last = max(row["checkpoint"] for row in rows)
    return [row for row in rows if row["checkpoint"] == last]


def _print_summary(rows: list[dict], kind: str, modes, steps: int) -> None:
    final = _final_rows(rows)
    sweeper = [r["goals"] for r in final if r["condition"] == "sweeper"]
    sweeper_mean = float(np.mean(sweeper)) if sweeper else None
    table = []
    for condition in [f"{kind}-{m}" for m in modes] + (["sweeper"] if sweeper else []):
        chosen = [r for r in final if r["condition"] == condition]
        if not chosen:
            continue
        row = {"condition": condition}
        for column in SUMMARY_COLUMNS:
            usable = [r for r in chosen if r.get(column) is not None and r.get(column) != ""]
            summary = summarise(usable, by=["condition"], value=column, unit="seed")
            digits = 2 if column in ("borrowed_share", "coherence", "purity") else 1
            row[column] = (
                f"{summary[0]['mean']:.{digits}f} +- {summary[0]['sem']:.{digits}f}"
                if summary
                else "-"
            )
        if sweeper_mean:
            row["of_sweeper"] = f"{np.mean([r['goals'] for r in chosen]) / sweeper_mean:.2f}"
        table.append(row)
    print(f"forage: goals per forager in {steps} steps (mean +- s.e.m. over seeds)")
    columns = ["condition", *SUMMARY_COLUMNS]
    print(format_table(table, columns + (["of_sweeper"] if sweeper_mean else [])))
    if len(modes) == 2:
        per_seed = [dict(r, goals=r["goals"]) for r in final if r["condition"] != "sweeper"]
        if modes[1] == "newcomer-fresh":
            joined = max(r["joined_at"] for r in rows)
            per_seed = [
                r
                for r in rows
                if r["joined_at"] == joined
                and r["joined_at"] > 0
                and r["checkpoint"] == joined + 5000
            ]
            print(f"newcomer (joined at step {joined}): goals in its first 5000 steps")
        comparison = paired_comparison(
            per_seed, value="goals", baseline=f"{kind}-{modes[1]}", treatment=f"{kind}-shared"
        )
        print(
            format_table(
                [comparison.as_row()],
                [
                    "n_pairs",
                    "mean_difference",
                    "sem_difference",
                    "ratio_of_means",
                    "wilcoxon_pvalue",
                ],
            )
        )


def plot_results(rows, manifest, out_dir, *, formats=("png",)) -> list[Path]:
    from mlmdp_marl.experiments.plots import plot_curves

    out_dir = Path(out_dir)
    return plot_curves(
        rows,
        "checkpoint",
        "goals",
        "condition",
        out_dir / "forage_goals",
        unit="seed",
        title="goals per forager",
        xlabel="step",
        ylabel="goals (cumulative)",
        formats=formats,
    )
