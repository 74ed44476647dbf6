"""Calibrate the baseline foragers on the rooms foraging task (the paper's Fig. 4).

Measures, for 50,000 steps of one forager:

* the random walker (seeds 0-9, 20 rooms);
* Q-learning with Boltzmann selection, tau in {0.05, 0.1, 0.5}, and with the count bonus,
  tau in {0.05, 0.1} x beta in {0.05, 0.1, 0.5, 1}: tuned on seeds 100-102, the best setting
  of each reported on seeds 0-9;
* the sweeper (``SweeperForager``) on 20, 50 and 100 rooms and on a 2D grid of 4 x 5 rooms,
  seeds 0-9, and, as a check of the environment, a literal re-implementation of our first
  design's corridor sweeper (shuttle along the door row; after a whole round trip without a
  goal, walk to the nearest cell not checked since the last goal).

Run (from the repository root, with the project installed or ``PYTHONPATH=.``):
``python benchmarks/baselines_calibration.py [--quick] [--report-all] [--jobs 2] [--out PATH]``.
Prints a table (mean +- s.e.m. over seeds) and writes JSON (default
``benchmarks/baselines_calibration.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import deque
from multiprocessing import Pool

# benchmarks/envs.py would shadow the envs package: drop this script's folder from the path.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != _HERE]
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from envs import GridLayout, grid_foraging_v0, rooms_foraging_v0  # noqa: E402
from mlmdp_marl.agents.qlearning import QLearningForager  # noqa: E402
from mlmdp_marl.agents.random_walker import RandomWalker  # noqa: E402
from mlmdp_marl.agents.sweeper import SweeperForager  # noqa: E402
from mlmdp_marl.experiments.layouts import rooms_grid_map  # noqa: E402
from mlmdp_marl.experiments.loop import play  # noqa: E402

STEPS = 50_000
TUNING_SEEDS = (100, 101, 102)
REPORT_SEEDS = tuple(range(10))
BOLTZMANN_GRID = [{"temperature": t} for t in (0.05, 0.1, 0.5)]
COUNT_GRID = [
    {"temperature": t, "count_bonus": b} for t in (0.05, 0.1) for b in (0.05, 0.1, 0.5, 1.0)
]
AGENT = "forager_0"


class CorridorShuttle:
    """Our first design's sweeper, literally, for the corridor of rooms only (a cross-check).

    Shuttles along the door row from end to end (starting rightwards); once it has turned at
    both ends since its last goal (a whole round trip of the row), it walks by BFS to the
    nearest cell not checked since the last goal, repeatedly, until it finds a goal.
    """

    def __init__(self, agent_id: str, layout: GridLayout) -> None:
        self.agent_id = agent_id
        self.layout = layout
        self.row = layout.rows // 2
        self.direction = 4  # right
        self.turns = 0
        self.checked = np.zeros(layout.n_states, dtype=bool)
        self.moves = layout.move_table.tolist()

    def act(self, observation, view=None) -> int:
        state = int(observation)
        row, col = self.layout.cell_of(state)
        if self.turns >= 2:
            return self._towards_unchecked(state)
        if row != self.row:
            return 1 if row > self.row else 2
        if self.moves[state][self.direction] == state:
            self.direction = 3 if self.direction == 4 else 4
            self.turns += 1
            if self.turns >= 2:
                return self._towards_unchecked(state)
        return self.direction

    def observe(self, observation, action, reward, observation_next, view=None) -> None:
        if reward > 0:
            self.checked[:] = False
            self.turns = 0
        else:
            self.checked[int(observation_next)] = True

    def _towards_unchecked(self, start: int) -> int:
        parents = {start: None}
        queue = deque([start])
        while queue:
            state = queue.popleft()
            if not self.checked[state] and state != start and self.layout.room_of(state) >= 0:
                while parents[state][0] != start:
                    state = parents[state][0]
                return parents[state][1]
            for action in range(1, 5):
                nxt = self.moves[state][action]
                if nxt not in parents:
                    parents[nxt] = (state, action)
                    queue.append(nxt)
        return 0


def make_env(world: str):
    if world.startswith("grid"):
        n_rows, n_cols = (int(x) for x in world[4:].split("x"))
        return grid_foraging_v0.parallel_env(
            layout=rooms_grid_map(n_rows, n_cols), max_cycles=STEPS
        )
    return rooms_foraging_v0.parallel_env(n_rooms=int(world), room_size=5, max_cycles=STEPS)


def run_one(job: tuple[str, str, dict, int]) -> dict:
    """One run: (agent kind, world, settings, seed) -> goals and timing."""
    kind, world, settings, seed = job
    env = make_env(world)
    layout = env.unwrapped.layout
    rng = np.random.default_rng(np.random.SeedSequence(seed).spawn(1)[0])
    if kind == "random":
        agent = RandomWalker(AGENT, layout.n_states, rng=rng)
    elif kind == "boltzmann" or kind == "count":
        agent = QLearningForager(AGENT, layout.n_states, exploration=kind, rng=rng, **settings)
    elif kind == "sweeper":
        agent = SweeperForager(AGENT, layout, rng=rng)
    elif kind == "shuttle":
        agent = CorridorShuttle(AGENT, layout)
    else:
        raise ValueError(f"unknown agent kind {kind!r}")
    start = time.perf_counter()
    result = play(env, {AGENT: agent}, seed=seed, steps=STEPS, checkpoints=(5_000, STEPS))
    seconds = time.perf_counter() - start
    return {
        "agent": kind,
        "world": world,
        "settings": settings,
        "seed": seed,
        "goals": result["goals"][AGENT],
        "goals_at_5000": int(result["goals_at"][AGENT][0]),
        "first_goal_step": result["first_goal_step"][AGENT],
        "distinct_states": result["distinct_states"][AGENT],
        "seconds": seconds,
    }


def summarise(runs: list[dict]) -> tuple[float, float]:
    goals = np.array([r["goals"] for r in runs], dtype=float)
    sem = goals.std(ddof=1) / np.sqrt(len(goals)) if len(goals) > 1 else 0.0
    return float(goals.mean()), float(sem)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="3 report seeds, 20 rooms only")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--report-all",
        action="store_true",
        help="also report every Q-learning setting on the report seeds (not used for selection)",
    )
    parser.add_argument(
        "--out", default=os.path.join(os.path.dirname(__file__), "baselines_calibration.json")
    )
    args = parser.parse_args()
    report_seeds = REPORT_SEEDS[:3] if args.quick else REPORT_SEEDS
    started = time.perf_counter()
    with Pool(args.jobs) as pool:
        tuning_jobs = [
            ("boltzmann", "20", s, seed) for s in BOLTZMANN_GRID for seed in TUNING_SEEDS
        ]
        tuning_jobs += [("count", "20", s, seed) for s in COUNT_GRID for seed in TUNING_SEEDS]
        tuning = pool.map(run_one, tuning_jobs)
        best = {}
        rows = []
        for kind, grid in (("boltzmann", BOLTZMANN_GRID), ("count", COUNT_GRID)):
            scored = []
            for settings in grid:
                runs = [r for r in tuning if r["agent"] == kind and r["settings"] == settings]
                mean, sem = summarise(runs)
                scored.append((mean, settings))
                rows.append(("tune", kind, "20", json.dumps(settings), mean, sem, len(runs)))
            best[kind] = max(scored, key=lambda item: item[0])[1]
        worlds = ["20"] if args.quick else ["20", "50", "100", "grid4x5"]
        report_jobs = [("random", "20", {}, seed) for seed in report_seeds]
        report_jobs += [(kind, "20", best[kind], seed) for kind in best for seed in report_seeds]
        if args.report_all:
            for kind, grid in (("boltzmann", BOLTZMANN_GRID), ("count", COUNT_GRID)):
                report_jobs += [
                    (kind, "20", settings, seed)
                    for settings in grid
                    if settings != best[kind]
                    for seed in report_seeds
                ]
        report_jobs += [("shuttle", "20", {}, seed) for seed in report_seeds]
        report_jobs += [("sweeper", w, {}, seed) for w in worlds for seed in report_seeds]
        reports = pool.map(run_one, report_jobs)
    groups: dict[tuple, list[dict]] = {}
    for r in reports:
        groups.setdefault((r["agent"], r["world"], json.dumps(r["settings"])), []).append(r)
    for (kind, world, settings), runs in groups.items():
        mean, sem = summarise(runs)
        rows.append(("report", kind, world, settings, mean, sem, len(runs)))
    print(f"{'phase':7} {'agent':10} {'world':8} {'settings':44} {'goals':>16} {'n':>3}")
    for phase, kind, world, settings, mean, sem, n in rows:
        print(f"{phase:7} {kind:10} {world:8} {settings:44} {mean:9.1f} +- {sem:4.1f} {n:3d}")
    seconds_per_run = {
        f"{k[0]}/{k[1]}": float(np.mean([r["seconds"] for r in v])) for k, v in groups.items()
    }
    print("seconds per 50,000-step run:", {k: round(v, 2) for k, v in seconds_per_run.items()})
    print(f"total {time.perf_counter() - started:.0f} s")
    with open(args.out, "w", encoding="utf-8") as handle:
        json.dump(
            {
                "steps": STEPS,
                "tuning_seeds": list(TUNING_SEEDS),
                "report_seeds": list(report_seeds),
                "best": best,
                "table": [
                    dict(
                        zip(
                            ("phase", "agent", "world", "settings", "mean", "sem", "n"),
                            row,
                            strict=True,
                        )
                    )
                    for row in rows
                ],
                "runs": tuning + reports,
                "seconds_per_run": seconds_per_run,
            },
            handle,
            indent=1,
        )


if __name__ == "__main__":
    main()
