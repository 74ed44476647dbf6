"""``mlmdp-marl reproduce fig3``: exploring the 200-state corridor (the paper's Fig. 3).

One forager starts at the left end and explores for 1,000 steps (no reward). Conditions per
form of the hierarchy (``mixture``: the paper's Eq. 2; ``weights``: DECISIONS.md): passive (1,0,0),
explore (1/2,1/2,0), hier (1/2,0,1/2), online (1/3,1/3,1/3). Metrics: (a) the furthest state
reached over time, (b) distinct states seen, (c) subtasks per layer over time, (d) the created
subtasks' factor heatmaps over the corridor.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from mlmdp_marl.experiments.cli import (
    UsageError,
    draw_figures,
    figure_formats,
    int_at_least,
    record_sweep,
    resolve_runs,
    single_run_note,
    without_single_sem,
    wrote,
)
from mlmdp_marl.experiments.runner import RunSpec, make_specs, spawn_seeds
from mlmdp_marl.experiments.stats import format_table, summarise

__all__ = ["add_arguments", "corridor_run", "fig3_job", "plot_results", "run"]

GENESIS = (4, 4, 4)
MIXTURES = {"explore": (0.5, 0.5, 0.0), "hier": (0.5, 0.0, 0.5), "online": (1 / 3, 1 / 3, 1 / 3)}


FORMS = ("mixture", "weights")
CONDITIONS = ("passive", "explore", "hier", "online")
MIN_STEPS = 10
"""Rows are written every 10 steps, so a run has at least 10."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--steps",
        type=int_at_least(MIN_STEPS),
        default=None,
        metavar="N",
        help=f"steps per run (default 1000; 300 with --quick; at least {MIN_STEPS})",
    )
    parser.add_argument(
        "--states", type=int_at_least(2), default=200, metavar="N", help="corridor length (200)"
    )
    parser.add_argument(
        "--forms",
        default="mixture,weights",
        help="comma-separated hierarchy forms to run: mixture (the paper's Eq. 2), weights "
        "(default: both)",
    )
    parser.add_argument(
        "--conditions",
        default="passive,explore,hier,online",
        help="comma-separated subset of passive, explore, hier, online (default: all)",
    )


def _chosen(option: str, text: str, allowed: tuple[str, ...]) -> list[str]:
    """The comma-separated names of ``text``, each one of ``allowed`` (UsageError otherwise)."""
    chosen = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in chosen if name not in allowed]
    if unknown or not chosen:
        raise UsageError(
            f"argument {option}: expected a comma-separated subset of {', '.join(allowed)}; got "
            f"{text!r}"
        )
    return list(dict.fromkeys(chosen))


def corridor_run(
    condition: str, form: str, seed: int, steps: int, n_states: int, snapshots: tuple[int, ...] = ()
) -> dict[str, Any]:
    """One corridor run; returns per-step furthest/distinct/subtask counts and D snapshots."""
    from envs import corridor_v0
    from mlmdp_marl.agents import ForagerConfig, HierarchicalForager
    from mlmdp_marl.experiments.episodes import library_for
    from mlmdp_marl.experiments.loop import step_loop
    from mlmdp_marl.online import OnlineConfig

    env = corridor_v0.parallel_env(n_states=n_states, n_agents=1, max_cycles=steps)
    weights = MIXTURES.get(condition, (1.0, 0.0, 0.0))
    config = OnlineConfig(
        genesis_factors=GENESIS,
        mixture_basis=form == "mixture",
        refresh_interval=1,
        nmf_interval=10,
        nmf_interval_max=10,
        state_reward=-0.1,  # our first corridor settings, not the rooms-tuned defaults
        subtask_partition="none",  # the paper's genesis rule on birth blocks, as measured
    )
    behaviour = ForagerConfig(
        hierarchy=form,
        mixture_weights=weights,
        recompose_interval=10,
        # weights form: a passive share of 1/2 for every condition but passive, matched with
        # explore's (1/2, 1/2, 0); the rest is the composed (exploration x hierarchy) task
        passive_weight=1.0 if condition == "passive" else 0.5,
        novelty_sharpness=1.0,
        novelty_form="count",  # the settings it was measured with
        instruction_sharpness=10.0,
        higher_novelty_sharpness=10.0,
    )
    library = library_for(env, config)
    agent = "forager_0"
    forager = HierarchicalForager(agent, n_states, condition=condition, config=behaviour, rng=seed)
    furthest, distinct, subtasks = [], [], []
    seen = np.zeros(n_states, dtype=bool)
    heat = {}

    def measure(step, observations, actions, rewards, observations_next, infos) -> None:
        if step == 1:
            seen[int(observations[agent])] = True
        seen[int(observations_next[agent])] = True
        furthest.append(int(infos[agent]["furthest"]))
        distinct.append(int(seen.sum()))
        subtasks.append([library.n_subtasks(layer) for layer in range(len(GENESIS))])
        if step in snapshots:
            view = library.view()
            if view.factors and view.factors[0].n_subtasks:
                states = view.layers[0].states
                image = np.full((view.factors[0].n_subtasks, n_states), np.nan)
                image[:, states] = view.factors[0].subtask_factor.T
                heat[step] = image

    step_loop(env, {agent: forager}, {agent: library}, seed=seed, steps=steps, after_step=measure)
    return {"furthest": furthest, "distinct": distinct, "subtasks": subtasks, "heat": heat}


def fig3_job(spec: RunSpec) -> list[dict[str, Any]]:
    p = spec.params
    out = corridor_run(p["condition"], p["form"], spec.seed, p["steps"], p["n_states"])
    rows = []
    for t in range(9, p["steps"], 10):
        row = {
            "form": p["form"],
            "base_condition": p["condition"],
            "checkpoint": t + 1,
            "furthest": out["furthest"][t],
            "distinct": out["distinct"][t],
        }
        for layer, count in enumerate(out["subtasks"][t]):
            row[f"subtasks_layer{layer}"] = count
        rows.append(row)
    return rows


def run(args: argparse.Namespace) -> int:
    runs = resolve_runs(args, default=100, quick=3)
    steps = args.steps if args.steps is not None else (300 if args.quick else 1000)
    if args.layout is not None:
        raise UsageError(
            "argument --layout: expected none (fig3 runs on the 1D corridor, of --states "
            f"states); got --layout {args.layout}"
        )
    forms = _chosen("--forms", args.forms, FORMS)
    chosen = _chosen("--conditions", args.conditions, CONDITIONS)
    conditions = {}
    for form in forms:
        for condition in chosen:
            if condition == "passive" and form != forms[0]:
                continue
            conditions[f"{condition}-{form}"] = {"condition": condition, "form": form}
    params = {"steps": steps, "n_states": args.states}
    single_run_note(args, runs)
    specs = make_specs("fig3", conditions, spawn_seeds(args.seed, runs), params=params)
    rows, manifest = record_sweep(
        args, fig3_job, specs, config={"params": params, "conditions": conditions}
    )
    paths = draw_figures(args, plot_results, rows, manifest)
    if paths:
        paths += _heatmaps(args, steps, forms)
    last = max(r["checkpoint"] for r in rows)
    final = [r for r in rows if r["checkpoint"] == last]
    table = summarise(final, by=["condition"], value="furthest", unit="seed")
    print(f"furthest state reached by step {last} (mean +- s.e.m.)")
    print(format_table(without_single_sem(table), ["condition", "n", "mean", "sem"]))
    print(wrote(args.out, paths))
    return 0


def _heatmaps(args, steps: int, forms) -> list[Path]:
    """Panel d: the factor columns of the created subtasks at three times, for one run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    marks = tuple(sorted({max(1, steps // 4), max(1, steps // 2), steps}))
    out = corridor_run("online", forms[0], int(args.seed), steps, args.states, snapshots=marks)
    figure, axes = plt.subplots(len(marks), 1, figsize=(8, 2.2 * len(marks)), squeeze=False)
    for axis, mark in zip(axes[:, 0], marks, strict=True):
        image = out["heat"].get(mark)
        if image is not None:
            axis.imshow(
                np.log10(np.maximum(image, 1e-12)),
                aspect="auto",
                cmap="viridis",
                interpolation="nearest",
            )
        axis.set_title(f"subtask factors at step {mark} (log10 D; blank = unseen)")
        axis.set_ylabel("subtask")
    axes[-1, 0].set_xlabel("corridor state")
    figure.tight_layout()
    paths = []
    for fmt in figure_formats(args):
        path = Path(args.out) / f"fig3d_subtasks.{fmt}"
        figure.savefig(path, dpi=120)
        paths.append(path)
    plt.close(figure)
    return paths


def plot_results(rows, manifest, out_dir, *, formats=("png",)) -> list[Path]:
    from mlmdp_marl.experiments.plots import plot_curves

    out_dir = Path(out_dir)
    paths = plot_curves(
        rows,
        "checkpoint",
        "furthest",
        "condition",
        out_dir / "fig3a_furthest",
        unit="seed",
        title="Fig. 3a: furthest state reached",
        xlabel="step",
        ylabel="state index",
        formats=formats,
    )
    paths += plot_curves(
        rows,
        "checkpoint",
        "distinct",
        "condition",
        out_dir / "fig3b_distinct",
        unit="seed",
        title="Fig. 3b: distinct states seen",
        xlabel="step",
        ylabel="states",
        formats=formats,
    )
    paths += plot_curves(
        rows,
        "checkpoint",
        "subtasks_layer0",
        "condition",
        out_dir / "fig3c_subtasks",
        unit="seed",
        title="Fig. 3c: subtasks (layer 0)",
        xlabel="step",
        ylabel="subtasks",
        formats=formats,
    )
    return paths
