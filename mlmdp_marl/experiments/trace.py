"""Tracing one lone hierarchical forager, window by window (issue 14), and a test of "stuck".

:func:`trace_run` drives one forager through the package's own loop
(:func:`~mlmdp_marl.experiments.episodes.make_env`, ``make_foragers``,
:func:`~mlmdp_marl.experiments.loop.step_loop` with an ``after_step`` hook) and, at the end of
every ``window`` steps, records what the forager's next act reads:

* where it is: its state, room, the layer-1 state (subtask) it most likely occupies, its goal
  room and the goals collected in the window; visits per room (its own counts);
* the room layer: ``u^1`` (layer-1 desirability) and the drive on each room,
  ``kappa log(M_0 u^1 / max)`` averaged over the room's states (the composed factor);
* the composition: the forager's copy weights (``forager.weights``, after range scaling) as
  their largest log per room and the number flushed (exactly 0) per room, the offsets'
  largest value per room, ``forager.frontier_scale``;
* the composed ``z = Z w + s z_frontier`` solved whole, as its largest log per room (the
  "z along the corridor");
* the higher layer's estimated dynamics at the forager's layer-1 state: the row of
  ``layers[1].interior_dynamics`` (largest entries, with the rooms of their subtasks) and its
  frontier mass;
* the policy: the next states of the forager's state, their passive probabilities, ``z``
  there (``forager.desirability_at``, the same numbers ``act`` reads) and the controlled
  probabilities ``p z / sum p z``, with their rooms.

Only public-ish reads are used (``view.layers``, ``view.membership``, ``view.occupancy``,
``view.local_index``, ``view.neighbours``/``neighbour_probs``, ``forager.weights``,
``forager.offsets``, ``forager.frontier_scale``, ``forager.counts``,
``forager.desirability_at``, :func:`~mlmdp_marl.agents.hierarchical.higher_desirabilities`
and :func:`~mlmdp_marl.agents.hierarchical.solved_desirability`). ``desirability_at``
recomposes only when ``act`` would, with the same view and state, so tracing does not change
the run (tested: the goal steps are those of an untraced run).

:func:`stuck_windows` / :func:`is_stuck` are the definition of "stuck" a test can apply.

Usage::

    python -m mlmdp_marl.experiments.trace --rooms 50 --seed 1003 --steps 20000 --out DIR
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "STUCK_WINDOW",
    "STUCK_FACTOR",
    "STUCK_TOP_FRACTION",
    "Trace",
    "trace_run",
    "stuck_windows",
    "is_stuck",
    "write_trace",
    "plot_trace",
    "main",
]

STUCK_WINDOW = 5_000
"""Steps per window of the stuck test."""
STUCK_FACTOR = 3.0
"""A window is stuck when its share of steps in the most-visited rooms exceeds this multiple of
their share of the states."""
STUCK_TOP_FRACTION = 0.1
"""The most-visited rooms: this fraction of the rooms (at least one), by visits before it."""

_DEFAULT_SETTINGS = {  # fig4's hier-weights (TUNED_HIERARCHY)
    "state_reward": -1.0,
    "passive_weight": 0.0,
    "instruction_sharpness": 20.0,
    "higher_cost": 3.0,
    "higher_novelty_sharpness": 300.0,
}


@dataclass
class Trace:
    """What :func:`trace_run` recorded.

    Attributes:
        meta: the run's settings (rooms, layout, seed, steps, window, settings).
        rooms_of_state: (n_states,) the room of every state (doors joined to a room).
        n_rooms: the number of rooms.
        room_per_step: (steps,) the forager's room after each step.
        state_per_step: (steps,) its state after each step.
        goal_steps: the steps (from 1) at which it was paid.
        coverage_step: the first step after which the library had seen every state (None).
        windows: one dict per window (keys in the module docstring; arrays as lists).
    """

    meta: dict
    rooms_of_state: np.ndarray
    n_rooms: int
    room_per_step: np.ndarray
    state_per_step: np.ndarray
    goal_steps: list[int]
    coverage_step: int | None
    windows: list[dict] = field(default_factory=list)

    @property
    def goals(self) -> int:
        return len(self.goal_steps)

    @property
    def room_sizes(self) -> np.ndarray:
        return np.bincount(self.rooms_of_state, minlength=self.n_rooms).astype(float)

    def stuck_windows(self, **kwargs: Any) -> list[tuple[int, float]]:
        """:func:`stuck_windows` of this run (its rooms' sizes)."""
        return stuck_windows(
            self.room_per_step,
            self.n_rooms,
            self.coverage_step,
            room_sizes=self.room_sizes,
            **kwargs,
        )


def _room_max(values: np.ndarray, rooms: np.ndarray, n_rooms: int) -> np.ndarray:
    out = np.full(n_rooms, -np.inf)
    np.maximum.at(out, rooms, values)
    return out


def _room_mean(values: np.ndarray, rooms: np.ndarray, n_rooms: int) -> np.ndarray:
    total = np.bincount(rooms, weights=values, minlength=n_rooms)
    size = np.bincount(rooms, minlength=n_rooms)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(size > 0, total / np.maximum(size, 1), np.nan)


def _finite_list(values: np.ndarray, digits: int = 3) -> list:
    """JSON-safe: -inf as None."""
    return [None if not np.isfinite(v) else round(float(v), digits) for v in values]


def _snapshot(env, forager, library, step: int, state: int, rooms: np.ndarray, n_rooms: int):
    """One window's record of what the forager reads at ``state`` (its next act)."""
    from mlmdp_marl.agents.hierarchical import higher_desirabilities, solved_desirability

    view = library.view()
    record: dict[str, Any] = {
        "step": step,
        "state": int(state),
        "room": int(rooms[state]),
        "layers": len(view.layers),
        "subtasks": [view.n_subtasks(layer) for layer in range(len(view.factors))],
    }
    room_visits = np.bincount(rooms, weights=forager.counts, minlength=n_rooms)
    record["room_visits"] = room_visits.round(1).tolist()
    if not view.layers:
        return record
    base = view.layers[0]
    local = np.asarray(view.local_index)
    here = int(local[state])
    base_states = np.asarray(base.states)
    base_rooms = rooms[base_states]
    # the policy at the forager (this may recompose, exactly as the next act would)
    z_next = np.asarray(forager.desirability_at(view, state), dtype=float)
    targets = np.asarray(view.neighbours[state])
    probs = np.asarray(view.neighbour_probs[state], dtype=float)
    product = probs * z_next
    total = product.sum()
    controlled = product / total if total > 0 and np.isfinite(total) else probs / probs.sum()
    record["policy"] = {
        "next_states": targets.tolist(),
        "next_rooms": rooms[targets].tolist(),
        "passive": probs.round(4).tolist(),
        "log_z": _finite_list(np.log(np.maximum(z_next, 0.0) + 0.0)),
        "controlled": controlled.round(4).tolist(),
        "next_counts": forager.counts[targets].tolist(),
    }
    # the composition
    weights = np.asarray(forager.weights, dtype=float)
    if weights.size != base_states.size:  # not composed on this view (flat or passive)
        return record
    with np.errstate(divide="ignore"):
        log_w = np.log(weights)
    record["frontier_scale_log"] = float(np.log(forager.frontier_scale))
    record["log_weight_room_max"] = _finite_list(_room_max(log_w, base_rooms, n_rooms))
    record["flushed_per_room"] = np.bincount(
        base_rooms, weights=(weights == 0.0).astype(float), minlength=n_rooms
    ).tolist()
    record["offset_room_max"] = _finite_list(
        _room_max(np.asarray(forager.offsets, dtype=float), base_rooms, n_rooms)
    )
    z = solved_desirability(base, weights, forager.frontier_scale)
    with np.errstate(divide="ignore"):
        log_z = np.log(np.maximum(z, 0.0))
    record["log_z_room_max"] = _finite_list(_room_max(log_z, base_rooms, n_rooms))
    record["log_z_here"] = None if here < 0 else float(log_z[here])
    # the room layer (higher layers), as the forager's composition reads it
    if len(view.layers) >= 2 and view.n_subtasks(0) >= 2:
        counts = np.asarray(forager.counts)[base_states][None]
        factor, u_one, scale_one = higher_desirabilities(
            view, counts, np.array([here]), forager.config
        )
        record["drive_room_mean"] = _finite_list(_room_mean(factor[0], base_rooms, n_rooms))
        membership = np.asarray(view.membership[0])  # (n_0, k_0)
        main_room = [  # each layer-1 state (a layer-0 subtask): the room holding most of it
            int(np.bincount(base_rooms, weights=membership[:, j], minlength=n_rooms).argmax())
            for j in range(membership.shape[1])
        ]
        record["subtask_room"] = main_room
        # how coherent each subtask is: the share of its D mass in its main room, and the
        # rooms holding >= 5% of it (an incoherent subtask links distant rooms at layer 1)
        factor_d = np.asarray(view.factors[0].subtask_factor)
        spread = []
        for j in range(factor_d.shape[1]):
            mass = np.bincount(base_rooms, weights=factor_d[:, j], minlength=n_rooms)
            mass = mass / mass.sum() if mass.sum() > 0 else mass
            spread.append(
                {
                    "main_share": round(float(mass.max()), 3),
                    "rooms": [int(r) for r in np.flatnonzero(mass >= 0.05)],
                }
            )
        record["subtask_spread"] = spread
        with np.errstate(divide="ignore"):
            record["log_u1"] = _finite_list(np.log(np.maximum(u_one[0], 0.0)))
        record["u1_scale_log"] = float(np.log(scale_one[0]))
        occupancy = np.asarray(view.occupancy[0])
        position = int(np.argmax(occupancy[here])) if here >= 0 else -1
        record["layer1_state"] = position
        higher = view.layers[1]
        if position >= 0:
            row = np.asarray(higher.interior_dynamics)[position]
            order = np.argsort(row)[::-1][:6]
            record["layer1_row"] = {
                "to": order.tolist(),
                "to_rooms": [main_room[j] for j in order],
                "prob": row[order].round(5).tolist(),
                "self": round(float(row[position]), 5),
                "frontier": round(float(higher.frontier_mass[position]), 5),
                # mass into subtasks whose main room is more than one room away in room
                # index (the corridor's order; on grids a rough proxy)
                "far_mass": round(
                    float(
                        sum(
                            row[j]
                            for j in range(row.size)
                            if abs(main_room[j] - main_room[position]) > 1
                        )
                    ),
                    5,
                ),
            }
    return record


def trace_run(
    *,
    n_rooms: int = 50,
    layout: str | None = None,
    seed: int = 1000,
    steps: int = 20_000,
    window: int = 500,
    settings: Mapping[str, Any] | None = None,
    snapshots: bool = True,
    configure: Callable[[Any, Any, Any], None] | None = None,
) -> Trace:
    """Run one lone hierarchical forager (fig4's hier-weights by default) and trace it.

    Args:
        n_rooms: rooms of the corridor (ignored with ``layout``).
        layout: a text map or its path (``grid_foraging_v0``), or None for the corridor.
        seed: the env's and the forager's root seed (as fig4 uses one spec seed for both).
        steps: steps to run.
        window: steps per window; a snapshot is taken at the end of every window.
        settings: flat settings (``split_settings``) replacing fig4's hier-weights ones key by
            key.
        snapshots: False records only rooms, states and goals (cheap; for stuck counts).
        configure: ``configure(env, forager, library)`` called before the run (interventions).
    """
    from mlmdp_marl.agents.config import split_settings
    from mlmdp_marl.experiments.ablations import room_labels
    from mlmdp_marl.experiments.episodes import make_env, make_foragers
    from mlmdp_marl.experiments.loop import step_loop

    merged = {**_DEFAULT_SETTINGS, **dict(settings or {})}
    config, behaviour = split_settings(merged)
    env = make_env(n_agents=1, max_cycles=steps, n_rooms=n_rooms, layout=layout)
    foragers, libraries = make_foragers(
        "online", env, seed, config=config, forager_config=behaviour, library="independent"
    )
    (agent,) = foragers
    forager, library = foragers[agent], libraries[agent]
    if configure is not None:
        configure(env, forager, library)
    layout_obj = env.unwrapped.layout
    rooms = room_labels(layout_obj)
    n_room = int(rooms.max()) + 1
    room_per_step = np.zeros(steps, dtype=np.int32)
    state_per_step = np.zeros(steps, dtype=np.int32)
    windows: list[dict] = []
    goals_in_window = [0]
    goal_rooms: list[int] = []

    def hook(step, observations, actions, rewards, observations_next, infos) -> None:
        if agent not in observations_next:
            return
        state = int(observations_next[agent])
        state_per_step[step - 1] = state
        room_per_step[step - 1] = rooms[state]
        if rewards.get(agent, 0.0) > 0:
            goals_in_window[0] += 1
        if step % window == 0:
            record = {"goals": goals_in_window[0]}
            goals_in_window[0] = 0
            info = infos.get(agent) or {}
            record["goal_room"] = int(info["goal_room"]) if "goal_room" in info else None
            if snapshots:
                record.update(_snapshot(env, forager, library, step, state, rooms, n_room))
            else:
                record.update({"step": step, "state": state, "room": int(rooms[state])})
            windows.append(record)

    result = step_loop(
        env,
        foragers,
        libraries,
        seed=int(seed),
        steps=int(steps),
        after_step=hook,
        n_states=layout_obj.n_states,
    )
    del goal_rooms
    meta = {
        "n_rooms": n_rooms if layout is None else None,
        "layout": layout,
        "seed": int(seed),
        "steps": int(steps),
        "window": int(window),
        "settings": merged,
    }
    return Trace(
        meta,
        rooms,
        n_room,
        room_per_step[: result.steps],
        state_per_step[: result.steps],
        list(result.goal_steps[agent]),
        result.coverage_step.get(0),
        windows,
    )


def stuck_windows(
    room_per_step: Sequence[int],
    n_rooms: int,
    coverage_step: int | None,
    *,
    room_sizes: Sequence[float] | None = None,
    window: int = STUCK_WINDOW,
    factor: float = STUCK_FACTOR,
    top_fraction: float = STUCK_TOP_FRACTION,
) -> list[tuple[int, float]]:
    """The stuck windows of one run: (first step of the window, share of its steps spent in
    the most-visited rooms) for every window that starts after the map is covered and spends
    more than ``factor`` x their share of the map's states in the ``top_fraction`` of rooms
    (at least one) with the most visits per state before the window began.

    A forager driven by novelty spends *less* than its share of time in the rooms it has
    visited most; spending ``factor`` (3) times their share of the states there for a whole
    window is the anti-novelty of issue 14's stuck runs (0.33-0.75 of a window in 10% of the
    rooms on the 50- and 100-room corridors, against at most 0.13 in runs that are not stuck).
    The issue's 2x (20% of a window in 10% of the rooms) flags every run on a small maze whose
    rooms on the paths between dead ends carry 2.1-2.9x their share (docs/issue14.md).
    Windows are disjoint and aligned to ``coverage_step`` (the first starts at the first step
    after it); a partial last window is not tested. ``room_sizes``: states per room (default
    equal rooms).
    """
    rooms = np.asarray(room_per_step, dtype=np.int64)
    if coverage_step is None:
        return []
    sizes = np.ones(n_rooms) if room_sizes is None else np.asarray(room_sizes, dtype=float)
    top = max(1, int(round(top_fraction * n_rooms)))
    out = []
    start = int(coverage_step)
    while start + window <= rooms.size:
        before = np.bincount(rooms[:start], minlength=n_rooms) / np.maximum(sizes, 1e-12)
        most = np.argsort(-before, kind="stable")[:top]
        expected = sizes[most].sum() / sizes.sum()
        inside = np.isin(rooms[start : start + window], most).mean()
        if inside > factor * expected:
            out.append((start + 1, float(inside)))
        start += window
    return out


def is_stuck(
    room_per_step: Sequence[int],
    n_rooms: int,
    coverage_step: int | None,
    **kwargs: Any,
) -> bool:
    """True if the run has at least one stuck window (:func:`stuck_windows`)."""
    return bool(stuck_windows(room_per_step, n_rooms, coverage_step, **kwargs))


def write_trace(trace: Trace, out_dir: str) -> dict[str, str]:
    """Write ``trace.json`` (everything), ``windows.csv`` (one row per window, scalars and the
    forager's neighbourhood) and ``steps.csv`` (room and state per step); returns the paths."""
    os.makedirs(out_dir, exist_ok=True)
    paths = {
        "json": os.path.join(out_dir, "trace.json"),
        "windows": os.path.join(out_dir, "windows.csv"),
        "steps": os.path.join(out_dir, "steps.csv"),
    }
    payload = {
        "meta": trace.meta,
        "n_rooms": trace.n_rooms,
        "goals": trace.goals,
        "goal_steps": trace.goal_steps,
        "coverage_step": trace.coverage_step,
        "stuck_windows": trace.stuck_windows(),
        "windows": trace.windows,
    }
    with open(paths["json"], "w", encoding="utf-8") as handle:
        json.dump(payload, handle)
    fields = [
        "step",
        "room",
        "goals",
        "goal_room",
        "log_z_here",
        "frontier_scale_log",
        "layer1_state",
        "layer1_self",
        "layer1_frontier",
        "layer1_far_mass",
        "layer1_main_share",
        "p_lower_room",
        "p_same_room",
        "p_higher_room",
        "visits_here_room",
        "visits_median_room",
        "drive_here",
        "drive_best_room",
    ]
    with open(paths["windows"], "w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        for w in trace.windows:
            row = {k: w.get(k) for k in fields if k in w}
            policy = w.get("policy")
            if policy:
                nr = np.array(policy["next_rooms"])
                c = np.array(policy["controlled"])
                row["p_lower_room"] = round(float(c[nr < w["room"]].sum()), 4)
                row["p_same_room"] = round(float(c[nr == w["room"]].sum()), 4)
                row["p_higher_room"] = round(float(c[nr > w["room"]].sum()), 4)
            if "layer1_row" in w:
                row["layer1_self"] = w["layer1_row"]["self"]
                row["layer1_frontier"] = w["layer1_row"]["frontier"]
                row["layer1_far_mass"] = w["layer1_row"]["far_mass"]
                row["layer1_main_share"] = w["subtask_spread"][w["layer1_state"]]["main_share"]
            visits = np.array(w.get("room_visits", []))
            if visits.size:
                row["visits_here_room"] = visits[w["room"]]
                row["visits_median_room"] = float(np.median(visits))
            drive = w.get("drive_room_mean")
            if drive:
                row["drive_here"] = drive[w["room"]]
                finite = [(v, i) for i, v in enumerate(drive) if v is not None]
                row["drive_best_room"] = max(finite)[1] if finite else None
            writer.writerow(row)
    with open(paths["steps"], "w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(["step", "state", "room"])
        for i, (s, r) in enumerate(zip(trace.state_per_step, trace.room_per_step, strict=True)):
            writer.writerow([i + 1, int(s), int(r)])
    return paths


def plot_trace(trace: Trace, path: str) -> str:
    """A four-panel figure: the forager's room per step (goals marked), visits per room,
    the room drive (kappa log M u / max) and the composed log z per room, both by window."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    windows = [w for w in trace.windows if "log_z_room_max" in w]
    fig, axes = plt.subplots(4, 1, figsize=(10, 12), sharex=True)
    steps = np.arange(1, trace.room_per_step.size + 1)
    axes[0].plot(steps, trace.room_per_step, lw=0.3, color="k")
    goals = np.asarray(trace.goal_steps, dtype=int)
    if goals.size:
        axes[0].plot(goals, trace.room_per_step[goals - 1], "r.", ms=3, label="goal")
        axes[0].legend(loc="upper right")
    for start, _ in trace.stuck_windows():
        axes[0].axvspan(start, start + STUCK_WINDOW, color="orange", alpha=0.2)
    axes[0].set_ylabel("room")
    axes[0].set_title(f"seed {trace.meta['seed']}: {trace.goals} goals; stuck windows shaded")

    def panel(ax, key, label, clip=None):
        if not windows:
            return
        data = np.array(
            [[np.nan if v is None else v for v in w[key]] for w in windows], dtype=float
        )
        if clip is not None:
            data = np.maximum(data, clip)
        x = [w["step"] for w in windows]
        extent = (x[0] - trace.meta["window"], x[-1], -0.5, data.shape[1] - 0.5)
        image = ax.imshow(data.T, aspect="auto", origin="lower", extent=extent, cmap="viridis")
        ax.plot(x, [w["room"] for w in windows], "w.", ms=3)
        fig.colorbar(image, ax=ax, label=label)
        ax.set_ylabel("room")

    if windows:
        data = np.array([w["room_visits"] for w in windows], dtype=float)
        x = [w["step"] for w in windows]
        extent = (x[0] - trace.meta["window"], x[-1], -0.5, data.shape[1] - 0.5)
        image = axes[1].imshow(
            np.log10(1 + data.T), aspect="auto", origin="lower", extent=extent, cmap="magma"
        )
        axes[1].plot(x, [w["room"] for w in windows], "c.", ms=3)
        fig.colorbar(image, ax=axes[1], label="log10(1 + visits)")
        axes[1].set_ylabel("room")
        if "drive_room_mean" in windows[0]:
            panel(axes[2], "drive_room_mean", "room drive (nats)", clip=-2000.0)
        panel(axes[3], "log_z_room_max", "max log z per room", clip=-200.0)
    axes[3].set_xlabel("step")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: Sequence[str] | None = None, prog: str | None = None) -> int:
    """``mlmdp-marl trace`` (or ``python -m mlmdp_marl.experiments.trace``): trace one run,
    write CSV/JSON and a figure into ``--out``; print goals, coverage and stuck windows."""
    from mlmdp_marl.experiments.cli import nonnegative_int, positive_int

    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("--rooms", type=positive_int, default=50, help="corridor rooms (50)")
    parser.add_argument("--layout", default=None, help="a text-map file instead of --rooms")
    parser.add_argument("--seed", type=nonnegative_int, default=1000, help="env and forager seed")
    parser.add_argument("--steps", type=positive_int, default=20_000, help="steps (20000)")
    parser.add_argument("--window", type=positive_int, default=500, help="steps per window (500)")
    parser.add_argument("--settings", default="{}", help="JSON of flat settings")
    parser.add_argument("--out", required=True, help="the output directory")
    args = parser.parse_args(argv)
    if args.layout is not None and not os.path.isfile(args.layout):
        parser.error(f"argument --layout: expected a map file; got {args.layout!r} (no such file)")
    if os.path.isfile(args.out):
        parser.error(f"argument --out: expected a directory; got {args.out!r}, an existing file")
    try:
        json.loads(args.settings)
    except ValueError as error:
        parser.error(f"argument --settings: expected JSON; got {args.settings!r} ({error})")
    trace = trace_run(
        n_rooms=args.rooms,
        layout=args.layout,
        seed=args.seed,
        steps=args.steps,
        window=args.window,
        settings=json.loads(args.settings),
    )
    paths = write_trace(trace, args.out)
    paths["figure"] = plot_trace(trace, os.path.join(args.out, "trace.png"))
    stuck = trace.stuck_windows()
    print(
        json.dumps(
            {
                "goals": trace.goals,
                "coverage_step": trace.coverage_step,
                "stuck_windows": stuck,
                "paths": paths,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
