"""Do summed visit counts make foragers bunch? (issue 6: why count_scope="shared" hurts.)

Usage::

    python docs/scripts/count_scope_bunching.py [STEPS] [SEEDS] [GOAL_MODE] [K]

For each seed (``SeedSequence(0).spawn(SEEDS)``, as the CLI) and each count scope, K online
foragers share one library on 20 rooms; every step records how many distinct rooms the K
foragers occupy (each door counts as a room of its own) and how many goals the team collected.
Prints the mean number of distinct rooms occupied, the fraction of steps with all K in one
room and the team's goals per scope. The play loop is ``play_foragers``' (public API only).
"""

from __future__ import annotations

import sys

import numpy as np

from mlmdp_marl.agents import split_settings
from mlmdp_marl.experiments.episodes import make_env, make_foragers
from mlmdp_marl.experiments.loop import step_loop
from mlmdp_marl.experiments.runner import spawn_seeds


def run(seed: int, scope: str, steps: int, goal_mode: str, k: int) -> tuple[float, float, int]:
    env = make_env(n_agents=k, max_cycles=steps, n_rooms=20, goal_mode=goal_mode)
    config, behaviour = split_settings({"count_scope": scope})
    foragers, libraries = make_foragers(
        "online", env, seed, config=config, forager_config=behaviour, library="shared"
    )
    agents = sorted(foragers)
    distinct, together = [], 0

    def rooms_apart(step, observations, actions, rewards, observations_next, infos) -> None:
        nonlocal together
        rooms = {
            infos[a]["room"] if infos[a]["room"] >= 0 else ("door", int(observations_next[a]))
            for a in agents
        }
        distinct.append(len(rooms))
        together += len(rooms) == 1

    record = step_loop(env, foragers, libraries, seed=seed, steps=steps, after_step=rooms_apart)
    goals = sum(len(steps_of) for steps_of in record.goal_steps.values())
    return float(np.mean(distinct)), together / max(len(distinct), 1), int(goals)


def main(argv: list[str]) -> int:
    steps = int(argv[0]) if argv else 10_000
    n_seeds = int(argv[1]) if len(argv) > 1 else 4
    goal_mode = argv[2] if len(argv) > 2 else "shared"
    k = int(argv[3]) if len(argv) > 3 else 4
    results = {}
    for seed in spawn_seeds(0, n_seeds):
        for scope in ("agent", "shared"):
            results[(seed, scope)] = run(seed, scope, steps, goal_mode, k)
            d, t, g = results[(seed, scope)]
            print(
                f"seed {seed} scope {scope:6s}: distinct rooms {d:.2f}, all in one room "
                f"{t:.3f}, team goals {g}",
                flush=True,
            )
    for scope in ("agent", "shared"):
        rows = np.array([results[(s, scope)] for s in spawn_seeds(0, n_seeds)])
        print(
            f"{goal_mode} goals, K={k}, scope {scope}: distinct rooms "
            f"{rows[:, 0].mean():.2f} +- {rows[:, 0].std(ddof=1) / np.sqrt(len(rows)):.2f}, "
            f"all in one room {rows[:, 1].mean():.3f}, team goals {rows[:, 2].mean():.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
