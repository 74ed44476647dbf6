"""Issue 14: run lone hierarchical foragers on seeds and print one JSON line per run.

Usage::

    python docs/scripts/issue14_screen.py ROOMS STEPS SEEDS [SETTINGS_JSON] [LAYOUT|-] [TAG]

ROOMS: corridor rooms (ignored with LAYOUT); SEEDS: comma-separated (env and forager seed, as
fig4 uses one spec seed for both); SETTINGS_JSON: flat settings over fig4's hier-weights; TAG
starting with "rooms": the diagnostic intervention (each subtask cut to its room and the rooms
next to it; it reads the env's rooms). Prints goals, coverage step, stuck windows
(``trace.stuck_windows``), goals per 5,000 steps and, at 50,000 steps, the late-decline ratio.
"""

import json
import sys
import time

import numpy as np

from mlmdp_marl.experiments import trace as T
from mlmdp_marl.experiments.health import late_rate_ratio


def _late_ratio(goal_steps, steps):
    """health.late_rate_ratio of the run, from its goal steps (cumulative at every 1,000)."""
    marks = np.arange(1000, steps + 1, 1000)
    return late_rate_ratio(marks, np.searchsorted(np.sort(goal_steps), marks, side="right"))


def main():
    rooms = int(sys.argv[1])
    steps = int(sys.argv[2])
    seeds = [int(s) for s in sys.argv[3].split(",")]
    settings = json.loads(sys.argv[4]) if len(sys.argv) > 4 else {}
    layout = sys.argv[5] if len(sys.argv) > 5 and sys.argv[5] != "-" else None
    tag = sys.argv[6] if len(sys.argv) > 6 else ""
    configure = None
    if tag.startswith("rooms"):  # the diagnostic intervention: subtasks cut to their room +- 1
        from mlmdp_marl.experiments.ablations import room_labels, room_support

        def configure(env, forager, library):
            rooms = room_labels(env.unwrapped.layout)
            library.add_factor_filter(lambda factors, model: room_support(factors, model, rooms))

    for seed in seeds:
        t = time.time()
        tr = T.trace_run(
            n_rooms=rooms,
            layout=layout,
            seed=seed,
            steps=steps,
            window=steps,
            settings=settings,
            snapshots=False,
            configure=configure,
        )
        sw = tr.stuck_windows()
        allw = tr.stuck_windows(factor=0.0)
        share_max = max([x[1] for x in allw], default=None)
        g = np.array(tr.goal_steps)
        print(
            json.dumps(
                {
                    "tag": tag,
                    "rooms": rooms,
                    "layout": layout,
                    "seed": seed,
                    "steps": steps,
                    "goals": tr.goals,
                    "coverage": tr.coverage_step,
                    "stuck": len(sw),
                    "stuck_windows": sw,
                    "share_max": share_max,
                    "goals_per_5k": np.histogram(g, bins=np.arange(0, steps + 1, 5000))[0].tolist(),
                    "late_ratio": _late_ratio(tr.goal_steps, steps) if steps == 50000 else None,
                    "secs": round(time.time() - t, 1),
                }
            ),
            flush=True,
        )


main()
