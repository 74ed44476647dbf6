"""Tuning loop: one forager on the rooms task with an OnlineConfig given as JSON.

Usage: python docs/scripts/tune_one_forager.py CONFIG_JSON CONDITION STEPS SEEDS [N_ROOMS]
e.g.   python docs/scripts/tune_one_forager.py '{"passive_weight": 0.0}' online 50000 100,101,102
"""

import json
import sys
import time

import numpy as np

from envs import rooms_foraging_v0
from mlmdp_marl.agents.hierarchical import HierarchicalForager
from mlmdp_marl.online import OnlineConfig
from shared_library import SharedTaskLibrary


def run(cfg, cond, seed, steps, n_rooms=20):
    env = rooms_foraging_v0.parallel_env(n_rooms=n_rooms, n_agents=1, max_cycles=steps)
    lib = SharedTaskLibrary.from_env(env, cfg)
    ag = HierarchicalForager(
        "forager_0", env.unwrapped.layout.n_states, condition=cond, rng=seed + 1000
    )
    obs, info = env.reset(seed=seed)
    goals = 0
    t = time.time()
    first_full = None
    for step in range(steps):
        v = lib.view()
        a = ag.act(obs["forager_0"], v)
        obs2, r, te, tr, inf = env.step({"forager_0": a})
        goals += r["forager_0"]
        lib.record(
            "forager_0", ag.observe(obs["forager_0"], a, r["forager_0"], obs2["forager_0"], v)
        )
        lib.commit()
        obs = obs2
        if first_full is None and lib.n_seen == env.unwrapped.layout.n_states:
            first_full = step
    return goals, lib.n_seen, first_full, time.time() - t


if __name__ == "__main__":
    kw = json.loads(sys.argv[1])
    cond = sys.argv[2]
    steps = int(sys.argv[3])
    seeds = [int(x) for x in sys.argv[4].split(",")]
    n_rooms = int(sys.argv[5]) if len(sys.argv) > 5 else 20
    cfg = OnlineConfig(**kw)
    res = [run(cfg, cond, s, steps, n_rooms) for s in seeds]
    g = np.array([r[0] for r in res])
    print(
        sys.argv[1],
        cond,
        "goals",
        g.mean().round(1),
        "+-",
        (g.std(ddof=1) / np.sqrt(len(g))).round(1) if len(g) > 1 else 0,
        "seen",
        [r[1] for r in res],
        "full@",
        [r[2] for r in res],
        "t",
        round(np.mean([r[3] for r in res]), 1),
    )
