"""Issue 15: subtask seeding by a Voronoi partition of the known map vs the birth blocks.

Runs, paired by seed, the shared and independent libraries under ``subtask_partition`` "none"
(today's rule) and "voronoi", and writes one JSON line per run: goals per forager at the
checkpoints and the layer-0 subtask quality (region coherence; room purity) at each checkpoint
(mean over the run's libraries).

Usage::

    python docs/scripts/partition_sharing.py --layout docs/maps/rooms_grid_4x5.txt --agents 4 \
        --steps 10000 --seeds 2000-2005 --out runs.jsonl
    python docs/scripts/partition_sharing.py --summary runs.jsonl

Tuning seeds (2000+) are distinct from the reported ones; keep docs/maps/irregular_world.txt
out of tuning.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np

from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers
from mlmdp_marl.online import OnlineConfig

CHECKPOINTS = (1000, 5000, 10_000, 20_000, 50_000)


def one_run(layout, rooms_n, agents, steps, seed, rule, library, extra):
    env = make_env(n_agents=agents, max_cycles=steps, n_rooms=rooms_n, layout=layout)
    config = dataclasses.replace(OnlineConfig(subtask_partition=rule), **extra)
    foragers, libraries = make_foragers("online", env, seed, config=config, library=library)
    marks = [c for c in CHECKPOINTS if c <= steps]
    result = play_foragers(
        env,
        foragers,
        libraries,
        seed=int(seed),
        steps=int(steps),
        checkpoints=marks,
        subtask_quality=True,
    )
    # every library has as many members here (one shared, or one each), so the mean over the
    # foragers is the mean over the run's libraries
    quality = {
        step: {
            key: float(np.nanmean([result.quality[a][i][key] for a in foragers]))
            for key in result.quality[next(iter(foragers))][i]
        }
        for i, step in enumerate(marks)
    }
    goals = {a: [int(g) for g in result.goals_at[a]] for a in foragers}
    return {"checkpoints": marks, "goals": goals, "quality": quality}


def summary(paths):
    from scipy.stats import wilcoxon

    runs = [json.loads(line) for p in paths for line in open(p) if line.strip()]
    by = {}
    for r in runs:
        key = (r["world"], r["agents"], r["rule"], r["library"], r.get("tag", ""))
        per = np.mean([g for g in r["goals"].values()], axis=0)  # goals per forager
        by.setdefault(key, {})[r["seed"]] = (r["checkpoints"], per, r["quality"])
        for agent, goals in r["goals"].items():  # each forager on its own (lone foragers)
            lone = (*key[:3], key[3] + "/forager", key[4])
            by.setdefault(lone, {})[(r["seed"], agent)] = (r["checkpoints"], goals, r["quality"])
    worlds = sorted({k[:2] for k in by})
    for world, agents in worlds:
        print(f"\n== {world}, K = {agents}")
        keys = sorted(k for k in by if k[:2] == (world, agents) and "/" not in k[3])
        for k in keys:
            seeds = sorted(by[k])
            cps = by[k][seeds[0]][0]
            goals = np.array([by[k][s][1] for s in seeds])
            last = str(cps[-1])
            coh = np.mean([by[k][s][2][last]["coherence"] for s in seeds])
            pur = np.mean([by[k][s][2][last]["purity"] for s in seeds])
            print(
                f"  {k[2]:8s} {k[3]:12s} {k[4]:6s} n={len(seeds)} goals "
                + " / ".join(f"{c}: {m:.1f}" for c, m in zip(cps, goals.mean(0), strict=True))
                + f" | coherence {coh:.2f} purity {pur:.2f}"
            )

        def compare(a, b, label):
            if a not in by or b not in by:
                return
            seeds = sorted(set(by[a]) & set(by[b]))
            if len(seeds) < 2:
                return
            cps = by[a][seeds[0]][0]
            x = np.array([by[a][s][1] for s in seeds])
            y = np.array([by[b][s][1] for s in seeds])
            parts = []
            for i, c in enumerate(cps):
                ratio = x[:, i].mean() / max(y[:, i].mean(), 1e-9)
                d = x[:, i] - y[:, i]
                p = wilcoxon(d).pvalue if np.any(d != 0) else 1.0
                per = x[:, i] / np.maximum(y[:, i], 1e-9)
                parts.append(
                    f"{c}: x{ratio:.2f} (p {p:.3f}; per-seed {per.min():.2f}-{per.max():.2f}; "
                    f"{int((d > 0).sum())}/{len(d)} ahead)"
                )
            print(f"  {label} [n={len(seeds)}]: " + "; ".join(parts))

        tags = sorted({k[4] for k in keys})
        rules = sorted({k[2] for k in keys} - {"none"})
        for tag in tags:
            for rule in ["none", *rules]:
                compare(
                    (world, agents, rule, "shared", tag),
                    (world, agents, rule, "independent", tag),
                    f"{rule} shared/indep {tag}",
                )
            for rule in rules:
                compare(
                    (world, agents, rule, "shared", tag),
                    (world, agents, "none", "shared", tag),
                    f"shared {rule}/none {tag}",
                )
                compare(
                    (world, agents, rule, "independent/forager", tag),
                    (world, agents, "none", "independent/forager", tag),
                    f"lone foragers {rule}/none (pairs = seed x forager) {tag}",
                )
                compare(
                    (world, agents, rule, "shared", tag),
                    (world, agents, "none", "independent", tag),
                    f"{rule} shared / today's indep {tag}",
                )
            if "medoids" in rules and "voronoi" in rules:
                compare(
                    (world, agents, "medoids", "shared", tag),
                    (world, agents, "voronoi", "shared", tag),
                    f"shared medoids/voronoi {tag}",
                )


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--layout", default=None)
    parser.add_argument("--rooms", type=int, default=20)
    parser.add_argument("--agents", type=int, default=4)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--seeds", default="2000-2003")
    parser.add_argument("--rules", default="none,voronoi")
    parser.add_argument("--libraries", default="shared,independent")
    parser.add_argument("--set", default="{}", help="extra OnlineConfig fields (JSON)")
    parser.add_argument("--tag", default="")
    parser.add_argument("--out", default=None)
    parser.add_argument("--summary", nargs="*", default=None)
    args = parser.parse_args()
    if args.summary:
        summary(args.summary)
        return
    lo, _, hi = args.seeds.partition("-")
    seeds = range(int(lo), int(hi or lo) + 1)
    world = args.layout.split("/")[-1].split(".")[0] if args.layout else f"corridor{args.rooms}"
    extra = json.loads(args.set)
    for seed in seeds:
        for rule in args.rules.split(","):
            for library in args.libraries.split(","):
                t = time.time()
                out = one_run(
                    args.layout, args.rooms, args.agents, args.steps, seed, rule, library, extra
                )
                out.update(
                    world=world,
                    agents=args.agents,
                    seed=seed,
                    rule=rule,
                    library=library,
                    tag=args.tag,
                    extra=extra,
                    seconds=round(time.time() - t, 1),
                )
                with open(args.out, "a") as handle:
                    handle.write(json.dumps(out) + "\n")
                print(seed, rule, library, out["seconds"], flush=True)


if __name__ == "__main__":
    main()
