"""Offline hierarchy benchmarks: prints a table and writes benchmarks/hierarchy.json.

1. Building a three-layer hierarchy of the 519-state corridor of rooms (target <= 2 s): NMF at
   both layers ([20, 4]), and rooms given at the base ([rooms, 4]).
2. scikit-learn's NMF against the plain numpy multiplicative-update loop (E21) on the same full
   basis, the same start and the same number of iterations: time and final KL divergence.
3. The instruction scale beta_r (E17) on the four-rooms rollout task (k = 4, goal in one room).

Run: ``python benchmarks/hierarchy.py [--threads 1]``. BLAS is limited to ``--threads`` threads
(default 1): on a shared 2-core machine multi-threaded OpenBLAS oversubscribes and runs the
small matrix products of NMF 10-30x slower.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np
import scipy
import sklearn
from threadpoolctl import threadpool_limits

from mlmdp_marl.execution import hierarchical_rollout
from mlmdp_marl.gridworld import (
    FOUR_ROOMS_MAP,
    corridor_of_rooms_map,
    grid_lmdp,
    room_labels,
)
from mlmdp_marl.hierarchy import build_hierarchy, membership_access
from mlmdp_marl.nmf import NMFOptions, discover_subtasks, full_basis_block

OUT = Path(__file__).with_name("hierarchy.json")


def timed(function, repeats: int) -> tuple[float, float, object]:
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return min(times), float(np.median(times)), result


def corridor() -> tuple[object, np.ndarray]:
    text_map = corridor_of_rooms_map(20, 5)
    lmdp, _ = grid_lmdp(text_map, goal_cells=[(2, 116)])
    return lmdp, room_labels(text_map)[lmdp.interior_states]


def bench_build(repeats: int) -> list[dict]:
    lmdp, labels = corridor()
    rows = []
    cases = {
        "NMF [20, 4], default options": lambda: build_hierarchy(lmdp, [20, 4]),
        "NMF [20, 4], 1 restart x 300 it": lambda: build_hierarchy(
            lmdp, [20, 4], nmf_options=NMFOptions(n_restarts=1, max_iter=300)
        ),
        "rooms given, NMF 4 above": lambda: build_hierarchy(
            lmdp, [membership_access(labels, alpha=0.05), 4]
        ),
    }
    for name, function in cases.items():
        best, median, hierarchy = timed(function, repeats)
        rows.append(
            {
                "case": name,
                "best_s": best,
                "median_s": median,
                "layers": [layer.lmdp.n_states for layer in hierarchy.layers],
            }
        )
    return rows


def room_check(D: np.ndarray, labels: np.ndarray, n_rooms: int) -> tuple[float, int]:
    per_room = np.stack([D[labels == r].sum(axis=0) for r in range(n_rooms)], axis=1)
    masses = per_room / D.sum(axis=0)[:, None]
    return float(masses.max(axis=1).min()), len(set(masses.argmax(axis=1)))


def bench_nmf(repeats: int) -> list[dict]:
    lmdp, labels = corridor()
    Z = full_basis_block(lmdp)
    rows = []
    settings = [
        (
            "columns, 1 start, 300 it, tol 0",
            dict(init="columns", n_restarts=1, max_iter=300, tol=0.0),
        ),
        ("columns, 3 starts, tol 1e-6 (default)", dict()),
        (
            "random, 3 starts, 300 it, tol 0",
            dict(init="random", n_restarts=3, max_iter=300, tol=0.0),
        ),
    ]
    for label, kwargs in settings:
        for solver in ("sklearn", "numpy"):
            options = NMFOptions(solver=solver, **kwargs)
            best, median, factors = timed(
                lambda o=options: discover_subtasks(Z, 20, options=o), repeats
            )
            worst_mass, rooms = room_check(factors.subtask_desirability, labels, 20)
            rows.append(
                {
                    "setting": label,
                    "solver": solver,
                    "best_s": best,
                    "median_s": median,
                    "divergence": factors.divergence,
                    "n_iter": factors.n_iter,
                    "min_room_mass": worst_mass,
                    "rooms_covered": rooms,
                }
            )
    options = NMFOptions(init="nndsvda")
    best, median, factors = timed(lambda: discover_subtasks(Z, 20, options=options), repeats)
    worst_mass, rooms = room_check(factors.subtask_desirability, labels, 20)
    rows.append(
        {
            "setting": "nndsvda, tol 1e-6",
            "solver": "sklearn",
            "best_s": best,
            "median_s": median,
            "divergence": factors.divergence,
            "n_iter": factors.n_iter,
            "min_room_mass": worst_mass,
            "rooms_covered": rooms,
        }
    )
    return rows


def bench_instruction_scale(n_rollouts: int) -> list[dict]:
    lmdp, _ = grid_lmdp(FOUR_ROOMS_MAP, goal_cells=[(11, 11)])
    labels = room_labels(FOUR_ROOMS_MAP)
    hierarchy = build_hierarchy(lmdp, [4])
    flat = build_hierarchy(lmdp, [])
    rows = []
    for name, stack, scale in [("flat optimal", flat, 1.0)] + [
        (f"beta_r = {b:g}", hierarchy, b) for b in (3.0, 10.0, 30.0, 100.0)
    ]:
        rng = np.random.default_rng(5)
        steps = []
        for room in (0, 1, 2):
            cells = np.intersect1d(np.flatnonzero(labels == room), lmdp.interior_states)
            for _ in range(n_rollouts):
                result = hierarchical_rollout(
                    stack, np.zeros(1), int(rng.choice(cells)), rng, 3000, instruction_scale=scale
                )
                steps.append(result.n_steps)
        steps = np.array(steps)
        rows.append(
            {
                "policy": name,
                "mean_steps": float(steps.mean()),
                "p99_steps": float(np.percentile(steps, 99)),
                "max_steps": int(steps.max()),
                "share_over_500": float(np.mean(steps > 500)),
            }
        )
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rollouts", type=int, default=150)
    args = parser.parse_args()
    with threadpool_limits(limits=args.threads):
        build = bench_build(args.repeats)
        nmf = bench_nmf(args.repeats)
        scale = bench_instruction_scale(args.rollouts)
    print("\n1. Three-layer hierarchy of the 519-state corridor of rooms (target <= 2 s)")
    print(f"{'case':40s} {'best s':>8s} {'median s':>9s}  layers")
    for row in build:
        print(f"{row['case']:40s} {row['best_s']:8.3f} {row['median_s']:9.3f}  {row['layers']}")
    print("\n2. NMF of the corridor full basis (518 x 518, k = 20): sklearn vs numpy (E21)")
    print(
        f"{'setting':40s} {'solver':8s} {'best s':>7s} {'iter':>5s} {'KL':>10s} "
        f"{'min mass':>8s} {'rooms':>5s}"
    )
    for row in nmf:
        print(
            f"{row['setting']:40s} {row['solver']:8s} {row['best_s']:7.2f} {row['n_iter']:5d} "
            f"{row['divergence']:10.4f} {row['min_room_mass']:8.3f} {row['rooms_covered']:5d}"
        )
    print(
        f"\n3. Instruction scale on 4-rooms (k = 4, goal (11, 11)), {args.rollouts} rollouts "
        "from each of the three other rooms"
    )
    print(f"{'policy':16s} {'mean':>7s} {'p99':>7s} {'max':>6s} {'> 500':>6s}")
    for row in scale:
        print(
            f"{row['policy']:16s} {row['mean_steps']:7.1f} {row['p99_steps']:7.1f} "
            f"{row['max_steps']:6d} {row['share_over_500']:6.3f}"
        )
    record = {
        "command": f"python benchmarks/hierarchy.py --threads {args.threads} "
        f"--repeats {args.repeats} --rollouts {args.rollouts}",
        "versions": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "sklearn": sklearn.__version__,
        },
        "machine": platform.machine(),
        "blas_threads": args.threads,
        "build_three_layers": build,
        "nmf_sklearn_vs_numpy": nmf,
        "instruction_scale": scale,
    }
    OUT.write_text(json.dumps(record, indent=2) + "\n")
    print(f"\nwrote {OUT}")


if __name__ == "__main__":
    main()
