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
from mlmdp_marl.experiments.cli import (
    UsageError,
    add_partition_argument,
    add_rooms_argument,
    corridor_rooms,
    draw_figures,
    env_refused,
    note,
    positive_int,
    record_sweep,
    resolve_runs,
    single_run_note,
    wrote,
)
from mlmdp_marl.experiments.episodes import (
    AGENT_KINDS,
    library_config,
    make_env,
    make_foragers,
    play_foragers,
)
from mlmdp_marl.experiments.runner import RunSpec, make_specs, spawn_seeds
from mlmdp_marl.experiments.stats import format_table, paired_comparison, summarise
from mlmdp_marl.online import BIRTH_SCOPES, OnlineConfig

__all__ = ["add_arguments", "forage_job", "plot_results", "run"]


NEWCOMER_WINDOW = 5000
"""Steps over which a newcomer's goals are counted (``--newcomer``)."""

KIND_HELP = (
    "the LMDP foragers' condition (default online): passive (the passive dynamics: a random "
    "walk), explore (seeks states it has visited least: novelty on the base layer), hier (follows "
    "the hierarchy's instruction, no novelty), online (novelty and the hierarchy together)"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--agents", type=positive_int, default=4, metavar="K", help="foragers K (default 4)"
    )
    parser.add_argument(
        "--steps",
        type=positive_int,
        default=None,
        metavar="N",
        help="steps per run (default 5000; 1000 with --quick; with --newcomer at least "
        f"STEP + {NEWCOMER_WINDOW})",
    )
    add_rooms_argument(parser)
    parser.add_argument("--kind", default="online", choices=AGENT_KINDS[:4], help=KIND_HELP)
    parser.add_argument(
        "--library",
        default=None,
        choices=("both", "shared", "independent", "map"),
        help="both (shared and independent, paired; the default), one of them, or map: a "
        "library per forager whose map is learned from everyone, its subtasks from its own "
        "first visits",
    )
    parser.add_argument(
        "--goal-mode",
        default="independent",
        choices=("independent", "shared"),
        help="independent: each forager has its own goal room, seen only by it (the default); "
        "shared: one goal for all, paid to every forager on a rewarded cell, then redrawn",
    )
    parser.add_argument(
        "--count-scope",
        default="agent",
        choices=("agent", "shared"),
        help="the visit counts a forager's novelty reads: its own (agent, the default) or its "
        "library's, summed over the foragers that share it (shared)",
    )
    parser.add_argument(
        "--hierarchy",
        default="weights",
        choices=("weights", "mixture", "none"),
        help="how the higher layers steer a forager: weights (their desirability weights the "
        "base layer's tasks; the default), mixture (the paper's Eq. 2: a third, hierarchical "
        "component of the behaviour mixture) or none (the base layer alone)",
    )
    parser.add_argument(
        "--birth-scope",
        default="library",
        choices=BIRTH_SCOPES,
        help="whose discoveries make a new subtask, every k^0 of them (default library): "
        "library (states new to the library, whoever found them), creator (as library, seeded "
        "on its creator's last k^0 discoveries), creator_block (as library, seeded on the "
        "creator's share of the block), forager (each forager's own k^0 discoveries), visits "
        "(each forager's own first visits, known to the library or not)",
    )
    add_partition_argument(parser)
    parser.add_argument("--no-sweeper", action="store_true", help="skip the sweeper reference")
    parser.add_argument(
        "--newcomer",
        type=positive_int,
        default=None,
        metavar="STEP",
        help="the last forager joins after step STEP (>= 1): its goals in the next "
        f"{NEWCOMER_WINDOW} steps with the matured shared library against a fresh library of "
        "its own (the runs last STEP + 5000 steps unless --steps says more)",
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
    window = [newcomer + 1000, newcomer + NEWCOMER_WINDOW] if newcomer else []
    marks = [m for m in _checkpoints(p["steps"]) + window if m <= p["steps"]]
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
    steps = args.steps if args.steps is not None else (1000 if args.quick else 5000)
    library = args.library or "both"
    n_rooms = corridor_rooms(args)
    if args.newcomer is not None:
        needed = args.newcomer + NEWCOMER_WINDOW
        if args.library not in (None, "both"):
            raise UsageError(
                "argument --library: expected both with --newcomer (it compares the shared "
                "library with a fresh one of the newcomer's own); got --library "
                f"{args.library}"
            )
        if args.steps is not None and args.steps < needed:
            raise UsageError(
                f"argument --steps: with --newcomer {args.newcomer} expected at least {needed} "
                f"(the join step + the newcomer's {NEWCOMER_WINDOW} steps); got {args.steps}"
            )
        if steps < needed:
            note(args, f"--newcomer {args.newcomer}: the runs last {needed} steps")
            steps = needed
    config, behaviour = split_settings(
        {
            "count_scope": args.count_scope,
            "hierarchy": args.hierarchy,
            "birth_scope": args.birth_scope,
            "subtask_partition": args.subtask_partition,
        }
    )
    try:  # record the scope the libraries grow with ("visits" for --library map)
        config = library_config(config, library, args.kind)
    except ValueError:
        raise UsageError(
            "argument --birth-scope: expected birth_scope 'visits' (or the default 'library') "
            "with --library map, where each forager's subtasks grow from its own first visits; "
            f"got {args.birth_scope!r}"
        ) from None
    try:  # the env refuses what it cannot be made with, here rather than in every worker
        make_env(
            n_agents=args.agents,
            max_cycles=steps,
            n_rooms=n_rooms,
            layout=args.layout,
            goal_mode=args.goal_mode,
        )
    except (TypeError, ValueError) as error:
        raise UsageError(env_refused(args, error)) from None
    params = {
        "n_agents": args.agents,
        "steps": steps,
        "n_rooms": n_rooms,
        "layout": args.layout,
        "goal_mode": args.goal_mode,
        "kind": args.kind,
        "config": config.to_dict(),
        "forager_config": behaviour.to_dict(),
    }
    modes = ("shared", "independent") if library == "both" else (library,)
    if args.newcomer is not None:
        params["newcomer_at"] = args.newcomer
        modes = ("shared", "newcomer-fresh")
    conditions = {f"{args.kind}-{mode}": {"library": mode} for mode in modes}
    if not args.no_sweeper:
        conditions["sweeper"] = {"kind": "sweeper", "library": "independent"}
    single = single_run_note(args, runs)
    specs = make_specs("forage", conditions, spawn_seeds(args.seed, runs), params=params)
    rows, manifest = record_sweep(args, forage_job, specs, config=params)
    paths = draw_figures(args, plot_results, rows, manifest)
    _print_summary(rows, args.kind, modes, steps, paired=not single)
    print(wrote(args.out, paths))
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


def _print_summary(rows: list[dict], kind: str, modes, steps: int, *, paired: bool = True) -> None:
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
            if not summary:
                row[column] = "-"
            elif summary[0]["n"] < 2:  # one run: no s.e.m. (a note says so)
                row[column] = f"{summary[0]['mean']:.{digits}f}"
            else:
                row[column] = f"{summary[0]['mean']:.{digits}f} +- {summary[0]['sem']:.{digits}f}"
        if sweeper_mean:
            row["of_sweeper"] = f"{np.mean([r['goals'] for r in chosen]) / sweeper_mean:.2f}"
        table.append(row)
    spread = "mean +- s.e.m. over seeds" if paired else "mean over the foragers of one run"
    print(f"forage: goals per forager in {steps} steps ({spread})")
    columns = ["condition", *SUMMARY_COLUMNS]
    print(format_table(table, columns + (["of_sweeper"] if sweeper_mean else [])))
    if len(modes) == 2 and paired:
        per_seed = [dict(r, goals=r["goals"]) for r in final if r["condition"] != "sweeper"]
        if modes[1] == "newcomer-fresh":
            joined = max(r["joined_at"] for r in rows)
            per_seed = [
                r
                for r in rows
                if r["joined_at"] == joined
                and r["joined_at"] > 0
                and r["checkpoint"] == joined + NEWCOMER_WINDOW
            ]
            print(f"newcomer (joined at step {joined}): goals in its first {NEWCOMER_WINDOW} steps")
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
