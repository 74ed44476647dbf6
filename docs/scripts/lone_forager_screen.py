"""Lone foragers on tuning seeds under given library and forager settings; one JSON line per run.

Usage (from the repository root)::

    python docs/scripts/lone_forager_screen.py WORLD STEPS SEEDS [LIBRARY_JSON] [FORAGER_JSON] \
        [TAG] [KIND]

WORLD: a number of corridor rooms (``20``) or a layout (``docs/maps/rooms_grid_4x5.txt``);
SEEDS: comma-separated ints (env and forager seed); LIBRARY_JSON: ``OnlineConfig`` fields
(e.g. ``'{"subtask_partition": "voronoi"}'``); FORAGER_JSON: ``ForagerConfig`` fields (e.g.
``'{"novelty_form": "relative", "novelty_sharpness": 30}'``); a TAG containing ``rooms`` gives
each forager a library with the layout's rooms as its subtasks (the given-rooms ablation);
KIND: ``online`` (default) or ``explore``. Prints goals at the end, cumulative goals every
5,000 steps ("g5k") and every 1,000 ("g1k"), the longest stretch without a goal
(:func:`mlmdp_marl.experiments.health.longest_drought`), the late-decline ratio
(:func:`mlmdp_marl.experiments.health.late_rate_ratio`, at 50,000 steps or more) and the CPU
time of the run. Used for the tuning tables of docs/RESULTS.md
(section "Subtasks on the known map's communities").
"""

from __future__ import annotations

import json
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from mlmdp_marl.agents.config import ForagerConfig  # noqa: E402
from mlmdp_marl.experiments.ablations import given_rooms_library  # noqa: E402
from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers  # noqa: E402
from mlmdp_marl.experiments.health import late_rate_ratio, longest_drought  # noqa: E402
from mlmdp_marl.online import OnlineConfig  # noqa: E402


def main(argv: list[str]) -> int:
    world, steps = argv[0], int(argv[1])
    seeds = [int(s) for s in argv[2].split(",")]
    library_settings = json.loads(argv[3]) if len(argv) > 3 else {}
    forager_settings = json.loads(argv[4]) if len(argv) > 4 else {}
    tag = argv[5] if len(argv) > 5 else ""
    kind = argv[6] if len(argv) > 6 else "online"
    config = OnlineConfig(**library_settings)
    behaviour = ForagerConfig(**forager_settings)
    where = {"n_rooms": int(world)} if world.isdigit() else {"layout": world}
    marks = list(range(1000, steps + 1, 1000))
    for seed in seeds:
        env = make_env(n_agents=1, max_cycles=steps, **where)
        foragers, libraries = make_foragers(
            kind, env, seed=seed, config=config, forager_config=behaviour, library="independent"
        )
        if "rooms" in tag:
            for agent in foragers:
                libraries[agent] = given_rooms_library(env, config, agent)
        start = time.process_time()
        result = play_foragers(env, foragers, libraries, seed=seed, steps=steps, checkpoints=marks)
        goals = np.array(result.goals_at[next(iter(foragers))])
        late = late_rate_ratio(np.array(marks), goals) if steps >= 50_000 else None
        row = {
            "tag": tag,
            "world": world,
            "seed": seed,
            "goals": int(goals[-1]),
            "g5k": [int(x) for x in goals[4::5]],
            "g1k": [int(x) for x in goals],
            "late": None if late is None else round(float(late), 3),
            "drought": longest_drought(np.array(marks), goals),
            "cpu": round(time.process_time() - start, 2),
        }
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
