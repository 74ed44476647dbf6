"""Lone hierarchical foragers on the corridor of rooms under one OnlineConfig option's values.

Prints one JSON line per (seed, value): cumulative goals every 5,000 steps and the CPU time.
Used for issue 14's first checks (docs/RESULTS.md): the subtask partition and more layers.

Usage (from the repository root)::

    python docs/scripts/lone_forager_options.py ROOMS STEPS SEEDS subtask_partition none,voronoi
    python docs/scripts/lone_forager_options.py 50 30000 1000,1001 genesis_factors 25-5,25-5-5

SEEDS: comma-separated ints (env and forager seed); values of ``genesis_factors`` are
dash-separated factors.
"""

from __future__ import annotations

import json
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers  # noqa: E402
from mlmdp_marl.online import OnlineConfig  # noqa: E402


def parse_value(option: str, text: str):
    if option == "genesis_factors":
        return tuple(int(x) for x in text.split("-"))
    return text


def main(argv: list[str]) -> int:
    rooms, steps = int(argv[0]), int(argv[1])
    seeds = [int(s) for s in argv[2].split(",")]
    option, values = argv[3], [parse_value(argv[3], v) for v in argv[4].split(",")]
    for seed in seeds:
        for value in values:
            env = make_env(n_agents=1, max_cycles=steps, n_rooms=rooms)
            foragers, libraries = make_foragers(
                "online",
                env,
                seed=seed,
                config=OnlineConfig(**{option: value}),
                library="independent",
            )
            start = time.process_time()
            result = play_foragers(
                env,
                foragers,
                libraries,
                seed=seed,
                steps=steps,
                checkpoints=list(range(5000, steps + 1, 5000)),
            )
            row = {
                "rooms": rooms,
                "seed": seed,
                option: value,
                "goals_at": [int(x) for x in result.goals_at["forager_0"]],
                "layers": len(libraries["forager_0"].view().layers),
                "cpu": round(time.process_time() - start, 1),
            }
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
