"""Tuning loop: one forager on the rooms task, its settings given as JSON (docs/RESULTS.md).

Usage::

    python docs/scripts/tune_one_forager.py '{"passive_weight": 0.0}' online 50000 100,101,102

Prints mean +- s.e.m. goals over the seeds, the states seen, and the step the map was complete.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from envs import rooms_foraging_v0
from mlmdp_marl.agents import split_settings
from mlmdp_marl.agents.hierarchical import HierarchicalForager
from mlmdp_marl.experiments.episodes import library_for
from mlmdp_marl.experiments.loop import step_loop


def run(settings: dict, condition: str, seed: int, steps: int, n_rooms: int = 20):
    config, behaviour = split_settings(settings)
    env = rooms_foraging_v0.parallel_env(n_rooms=n_rooms, n_agents=1, max_cycles=steps)
    library = library_for(env, config)
    n_states = env.unwrapped.layout.n_states
    agent = HierarchicalForager(
        "forager_0", n_states, condition=condition, config=behaviour, rng=seed + 1000
    )
    started = time.time()
    record = step_loop(
        env,
        {"forager_0": agent},
        {"forager_0": library},
        seed=seed,
        steps=steps,
        n_states=n_states,
    )
    goals = len(record.goal_steps["forager_0"])
    complete = record.coverage_step[0]
    return goals, library.n_seen, complete, time.time() - started


def main() -> None:
    settings, condition, steps = json.loads(sys.argv[1]), sys.argv[2], int(sys.argv[3])
    seeds = [int(x) for x in sys.argv[4].split(",")]
    n_rooms = int(sys.argv[5]) if len(sys.argv) > 5 else 20
    results = [run(settings, condition, seed, steps, n_rooms) for seed in seeds]
    goals = np.array([r[0] for r in results])
    sem = goals.std(ddof=1) / np.sqrt(goals.size) if goals.size > 1 else 0.0
    print(
        sys.argv[1],
        condition,
        "goals",
        round(goals.mean(), 1),
        "+-",
        round(sem, 1),
        "seen",
        [r[1] for r in results],
        "full@",
        [r[2] for r in results],
        "t",
        round(float(np.mean([r[3] for r in results])), 1),
    )


if __name__ == "__main__":
    main()
