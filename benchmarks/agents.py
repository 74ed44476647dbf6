"""Agent-steps per second of the hierarchical forager against the Q-learner (issue 5).

One process times, interleaved in rounds (best round kept):

* ``online`` (HierarchicalForager, ``OnlineConfig()`` defaults: the weights form),
* ``online`` with ``split_settings({"hierarchy": "mixture"})``,
* ``q_count`` (the count-bonus Q-learner),

each a single forager on the 20-room corridor (519 states), ``--steps`` steps (default 50,000)
of ``play_foragers`` timed end to end: library growth, NMF refreshes, env steps and all.
Target: the weights-form run of 50,000 steps takes <= 5 s (>= 10,000 agent-steps/s).

Then a breakdown of the weights form: an instrumented copy of the ``play_foragers`` loop
(public API only: ``library.view/record/commit``, ``forager.act/observe``, ``env.step``) that
accumulates the time of each call, checked against ``play_foragers``' goals, and cProfile
totals of one ``play_foragers`` run.

Finally ``mlmdp-marl reproduce fig4 --jobs 2`` is timed at full size, if and only if
``mlmdp_marl/experiments/fig4.py`` exists.

BLAS is pinned to one thread (``OPENBLAS_NUM_THREADS=1`` before numpy is imported, and
``threadpoolctl.threadpool_limits(1)``): on the shared 2-core machine multi-threaded OpenBLAS
oversubscribes.

Usage (from the repository root)::

    python benchmarks/agents.py                 # ~3-4 min; writes benchmarks/agents.json
    python benchmarks/agents.py --quick         # ~20 s smoke run (5,000 steps, 1 round)
    python benchmarks/agents.py --steps 20000 --rounds 3 --skip-fig4
"""

from __future__ import annotations

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_name] = "1"

import argparse  # noqa: E402
import cProfile  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import pstats  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

_HERE = Path(__file__).resolve().parent
_ROOT = _HERE.parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_ROOT))

import numpy as np  # noqa: E402
from threadpoolctl import threadpool_info, threadpool_limits  # noqa: E402

from mlmdp_marl.agents import split_settings  # noqa: E402
from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers  # noqa: E402

OUT = _HERE / "agents.json"
N_ROOMS = 20
SEED = 0
TARGET_SECONDS = 5.0  # for 50,000 steps
TARGET_RATE = 10_000.0  # agent-steps per second
FIG4 = _ROOT / "mlmdp_marl" / "experiments" / "fig4.py"

CASES = {
    "hierarchical (weights)": ("online", lambda: split_settings({})),
    "hierarchical (mixture)": ("online", lambda: split_settings({"hierarchy": "mixture"})),
    "q_count": ("q_count", lambda: (None, None)),
}

# Functions whose cumulative cProfile time is reported by name (whatever module holds them).
PROFILE_NAMES = (
    "play_foragers",
    "commit",
    "_rebuild",
    "_refine",
    "_build_higher",
    "build_base_layer",
    "build_higher_layer",
    "dense_copy_basis",
    "refine_factors",
    "subtask_basis",
    "view",
    "_make_view",
    "act",
    "_refresh",
    "_higher_desirabilities",
    "layer_desirability",
    "_mixture_choice",
    "observe",
    "record",
    "step",
    "splu",
)


def build(kind: str, configs: tuple, steps: int):
    env = make_env(n_agents=1, max_cycles=steps, n_rooms=N_ROOMS)
    config, behaviour = configs
    foragers, libraries = make_foragers(
        kind, env, SEED, config=config, forager_config=behaviour, library="shared"
    )
    return env, foragers, libraries


def timed_run(kind: str, config: tuple, steps: int) -> dict:
    """One ``play_foragers`` run of ``steps`` steps, construction excluded, growth included."""
    env, foragers, libraries = build(kind, config, steps)
    wall, cpu = time.perf_counter(), time.process_time()
    result = play_foragers(env, foragers, libraries, seed=SEED, steps=steps, checkpoints=[steps])
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    library = next(iter(libraries.values()))
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "goals": int(sum(g[-1] for g in result.goals_at.values())),
        "library": repr(library) if library is not None else None,
    }


def instrumented_run(kind: str, config: tuple, steps: int) -> dict:
    """The ``play_foragers`` loop (one forager) with the time of each call accumulated."""
    env, foragers, libraries = build(kind, config, steps)
    (agent,) = sorted(foragers)
    forager, library = foragers[agent], libraries[agent]
    clock = time.perf_counter
    totals = dict.fromkeys(("view", "act", "env.step", "observe", "record", "commit"), 0.0)
    changed_commits, changed_time = 0, 0.0
    goals = 0
    observations, _ = env.reset(seed=SEED)
    start = clock()
    for _ in range(steps):
        t0 = clock()
        view = library.view() if library is not None else None
        t1 = clock()
        action = forager.act(observations[agent], view)
        t2 = clock()
        observations_next, rewards, _, _, _ = env.step({agent: action})
        t3 = clock()
        experience = forager.observe(
            observations[agent], action, rewards[agent], observations_next[agent], view
        )
        t4 = clock()
        if library is not None:
            library.record(agent, experience)
        t5 = clock()
        if library is not None:
            before = library.version
            library.commit()
            if library.version != before:
                changed_commits += 1
                changed_time += clock() - t5
        t6 = clock()
        goals += rewards[agent] > 0
        observations = observations_next
        totals["view"] += t1 - t0
        totals["act"] += t2 - t1
        totals["env.step"] += t3 - t2
        totals["observe"] += t4 - t3
        totals["record"] += t5 - t4
        totals["commit"] += t6 - t5
    total = clock() - start
    return {
        "total_s": total,
        "parts_s": totals,
        "loop_overhead_s": total - sum(totals.values()),
        "model_changing_commits": changed_commits,
        "model_changing_commit_s": changed_time,
        "goals": int(goals),
    }


def profile_run(kind: str, config: tuple, steps: int, top: int = 15) -> dict:
    env, foragers, libraries = build(kind, config, steps)
    profiler = cProfile.Profile()
    profiler.enable()
    play_foragers(env, foragers, libraries, seed=SEED, steps=steps, checkpoints=[steps])
    profiler.disable()
    stats = pstats.Stats(profiler, stream=io.StringIO())
    total = stats.total_tt
    rows = []
    for (filename, line, name), (_, calls, tottime, cumtime, _) in stats.stats.items():
        rows.append(
            {
                "function": f"{Path(filename).name}:{line}({name})",
                "name": name,
                "calls": calls,
                "tottime_s": tottime,
                "cumtime_s": cumtime,
            }
        )
    by_tottime = sorted(rows, key=lambda r: -r["tottime_s"])[:top]
    named = {}
    for name in PROFILE_NAMES:
        matches = [r for r in rows if r["name"] == name]
        if matches:
            best = max(matches, key=lambda r: r["cumtime_s"])
            named[name] = {k: best[k] for k in ("function", "calls", "cumtime_s")}
    return {"profiled_total_s": total, "top_tottime": by_tottime, "named_cumtime": named}


def time_fig4(timeout: float) -> dict:
    if not FIG4.exists():
        return {"ran": False, "reason": f"{FIG4.relative_to(_ROOT)} does not exist"}
    with tempfile.TemporaryDirectory(prefix="fig4-bench-") as out:
        command = [
            sys.executable,
            "-m",
            "mlmdp_marl",
            "reproduce",
            "fig4",
            "--jobs",
            "2",
            "--out",
            out,
            "--no-progress",
        ]
        env = dict(os.environ, PYTHONPATH=str(_ROOT))
        start = time.perf_counter()
        try:
            done = subprocess.run(
                command, cwd=_ROOT, env=env, capture_output=True, text=True, timeout=timeout
            )
        except subprocess.TimeoutExpired:
            return {"ran": True, "timed_out": True, "timeout_s": timeout}
        wall = time.perf_counter() - start
    return {
        "ran": True,
        "command": "mlmdp-marl reproduce fig4 --jobs 2 --out TMP --no-progress",
        "returncode": done.returncode,
        "wall_s": wall,
        "stderr_tail": done.stderr[-2000:],
    }


def load() -> str:
    """The 1, 5 and 15 minute load averages (the machine is shared)."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "unknown"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=50_000, help="steps per run (50,000)")
    parser.add_argument("--rounds", type=int, default=2, help="timed rounds of every case")
    parser.add_argument("--quick", action="store_true", help="5,000 steps, 1 round, no fig4")
    parser.add_argument("--skip-fig4", action="store_true", help="do not time reproduce fig4")
    parser.add_argument("--fig4-timeout", type=float, default=3600.0)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    steps, rounds = args.steps, args.rounds
    if args.quick:
        steps, rounds = min(steps, 5_000), 1

    with threadpool_limits(limits=1):
        blas = [
            {k: info.get(k) for k in ("internal_api", "num_threads", "version")}
            for info in threadpool_info()
        ]
        print(f"BLAS pinned to 1 thread (OPENBLAS_NUM_THREADS=1 + threadpool_limits(1)): {blas}")
        print(f"load average at start: {load()}")
        print(f"{steps:,} steps per run, 1 forager, {N_ROOMS} rooms, best of {rounds} round(s)")

        runs: dict[str, list[dict]] = {name: [] for name in CASES}
        for index in range(rounds):
            for name, (kind, make_config) in CASES.items():
                repeats = 3 if kind == "q_count" else 1  # cheap: more repeats
                for _ in range(repeats):
                    runs[name].append(timed_run(kind, make_config(), steps))
                best = min(r["wall_s"] for r in runs[name][-repeats:])
                print(f"  round {index + 1}: {name:<24} {best:7.2f} s")

        table = []
        for name, (kind, _) in CASES.items():
            best = min(runs[name], key=lambda r: r["wall_s"])
            table.append(
                {
                    "case": name,
                    "kind": kind,
                    "best_wall_s": best["wall_s"],
                    "cpu_s_of_best": best["cpu_s"],
                    "best_cpu_s": min(r["cpu_s"] for r in runs[name]),
                    "agent_steps_per_cpu_s": steps / min(r["cpu_s"] for r in runs[name]),
                    "median_wall_s": float(np.median([r["wall_s"] for r in runs[name]])),
                    "agent_steps_per_s": steps / best["wall_s"],
                    "us_per_step": 1e6 * best["wall_s"] / steps,
                    "goals": best["goals"],
                    "library": best["library"],
                }
            )
        q_cost = next(r for r in table if r["kind"] == "q_count")["us_per_step"]
        for row in table:
            row["cost_ratio_to_q"] = row["us_per_step"] / q_cost
            if row["kind"] == "online":
                row["seconds_for_50k"] = row["us_per_step"] * 50_000 / 1e6
                row["target_met"] = row["agent_steps_per_s"] >= TARGET_RATE

        print()
        header = (
            f"| case | best wall s ({steps:,} steps) | best CPU s | agent-steps/s (wall) "
            "| agent-steps/s (CPU) | µs/step (wall) | × Q cost | goals | target ≥ 10,000/s |"
        )
        print(header)
        print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
        for row in table:
            met = {True: "met", False: "missed"}.get(row.get("target_met"), "–")
            print(
                f"| {row['case']} | {row['best_wall_s']:.2f} | {row['best_cpu_s']:.2f} | "
                f"{row['agent_steps_per_s']:,.0f} | {row['agent_steps_per_cpu_s']:,.0f} | "
                f"{row['us_per_step']:.1f} | {row['cost_ratio_to_q']:.1f} | {row['goals']} | "
                f"{met} |"
            )
        for row in table:
            if row["kind"] == "online":
                print(
                    f"{row['case']}: 50,000 steps would take {row['seconds_for_50k']:.1f} s "
                    f"(target <= {TARGET_SECONDS:.0f} s): "
                    f"{'met' if row['target_met'] else 'missed'}"
                )

        print("\nbreakdown (instrumented play_foragers loop, one run of each form):")
        breakdown = {}
        for name in ("hierarchical (weights)", "hierarchical (mixture)"):
            kind, make_config = CASES[name]
            parts = instrumented_run(kind, make_config(), steps)
            reference = next(r for r in table if r["case"] == name)["goals"]
            parts["goals_match_play_foragers"] = parts["goals"] == reference
            breakdown[name] = parts
            total = parts["total_s"]
            print(
                f"  {name}: {total:.2f} s; goals match play_foragers: "
                f"{parts['goals_match_play_foragers']}"
            )
            print("  | part | s | % | µs/step |")
            print("  |---|---:|---:|---:|")
            for part, seconds in parts["parts_s"].items():
                print(
                    f"  | {part} | {seconds:.2f} | {100 * seconds / total:.1f} | "
                    f"{1e6 * seconds / steps:.1f} |"
                )
            print(
                f"  commits that changed the model: {parts['model_changing_commits']} "
                f"({parts['model_changing_commit_s']:.2f} s of {parts['parts_s']['commit']:.2f} "
                "s in commit)"
            )

        kind, make_config = CASES["hierarchical (weights)"]
        profile = profile_run(kind, make_config(), steps)
        print(f"\ncProfile, weights form ({profile['profiled_total_s']:.2f} s profiled):")
        print("  cumulative by name:")
        for name, row in profile["named_cumtime"].items():
            print(
                f"    {name:<24} {row['cumtime_s']:7.2f} s  {row['calls']:>8} calls  "
                f"{row['function']}"
            )
        print("  top by own time:")
        for row in profile["top_tottime"]:
            print(f"    {row['tottime_s']:7.2f} s  {row['calls']:>8}  {row['function']}")

    fig4 = {"ran": False, "reason": "--quick or --skip-fig4"}
    if not (args.quick or args.skip_fig4):
        fig4 = time_fig4(args.fig4_timeout)
    elif not FIG4.exists():
        fig4 = {"ran": False, "reason": f"{FIG4.relative_to(_ROOT)} does not exist"}
    print(f"\nreproduce fig4 --jobs 2: {fig4}")
    print(f"load average at end: {load()}")

    record = {
        "benchmark": "agents",
        "steps": steps,
        "rounds": rounds,
        "n_rooms": N_ROOMS,
        "seed": SEED,
        "blas_threads": 1,
        "blas": blas,
        "targets": {"seconds_for_50k_steps": TARGET_SECONDS, "agent_steps_per_s": TARGET_RATE},
        "table": table,
        "runs": runs,
        "breakdown": breakdown,
        "profile": profile,
        "fig4": fig4,
        "load_average_end": load(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "machine": platform.machine(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
    }
    args.out.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
