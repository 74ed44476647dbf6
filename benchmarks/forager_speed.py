"""Time per agent-step of the LMDP foragers against the anchor Q-learner (issue 13).

The anchor (``benchmarks/anchor.py``) is a plain-Python tabular Q-learner (epsilon-greedy,
optimistic start, Python lists) stepping a minimal ParallelEnv of the same 20-room
corridor. Measured here, in the same run:

1. One forager on ``rooms_foraging_v0`` (20 rooms, ``max_cycles = --steps``), through the
   package's public experiment API only (``make_env``, ``make_foragers``,
   ``play_foragers``), so that this script keeps working while the forager's internals
   change: kind ``"online"`` (the hierarchical forager; target <= 6x the anchor's time per
   agent-step) and kind ``"explore"`` (the flat explore-only forager; target <= 4x). The
   timed part is ``play_foragers`` (env steps included, as the anchor's time includes its
   env); building the foragers and libraries is not timed. Each is also run for its first
   2,000 steps alone (where the map and the hierarchy are learned), which splits the time
   into that growth and the steady-state cost per step of the rest.
2. Sharing (skipped with ``--skip-sharing``): 8 ``online`` foragers sharing one library
   (``library="shared"``, ``n_agents=8``) and one ``online`` forager alone, each run for
   10,000 and for 30,000 steps; the marginal rate is ``K * 20,000`` agent-steps over the
   difference of the two times (the rate once the library's early growth is paid). Targets:
   the 8 sharing foragers' marginal agent-steps/s >= 3x one forager's, and their marginal
   time per agent-step <= 2x the anchor Q-learner's with 8 agents (one learner per agent
   on the minimal env; with 1 agent alongside).

Every time is process CPU time (``time.process_time``), the best of ``--rounds`` rounds
(a difference is taken between the two best times; the cheap anchor runs 5 times per
round), so that time spent descheduled on a busy machine does not count. Short untimed
warm-up runs of each configuration come first (imports, JIT compilation). BLAS is pinned
to one thread. The load average is recorded.

Usage (from the repository root)::

    python benchmarks/forager_speed.py                  # writes benchmarks/forager_speed.json
    python benchmarks/forager_speed.py --quick          # 5,000 steps, 1 round; no JSON
    python benchmarks/forager_speed.py --skip-sharing --rounds 2

Exit status 0 when every target is met, 1 otherwise.
"""

from __future__ import annotations

import os

for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS"):
    os.environ[_name] = "1"

import argparse  # noqa: E402
import contextlib  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

_HERE = Path(__file__).resolve().parent
_ROOT = _HERE.parent
# Only the repository root on the path (the folder holds scripts, not a package).
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_ROOT))

import numpy as np  # noqa: E402

from mlmdp_marl.experiments.episodes import make_env, make_foragers, play_foragers  # noqa: E402

TARGETS = {"online": 6.0, "explore": 4.0}  # max time per agent-step, in anchor units
SHARING_AGENTS = 8
SHARING_STEPS = (10_000, 30_000)
SHARING_SPEEDUP_TARGET = 3.0  # min marginal rate of 8 sharing foragers, in one forager's
SHARING_ANCHOR_TARGET = 2.0  # max marginal time per agent-step, in anchor units
N_ROOMS = 20
GROWTH_STEPS = 2_000  # the map (519 states) and the hierarchy are learned in about this many
ANCHOR_REPEATS = 5  # anchor runs per round: it is cheap, and more tries find a quiet moment


sys.path.append(str(_HERE))  # benchmarks/ (after the packages): for anchor.py
import anchor  # noqa: E402


def blas_one_thread():
    """A context limiting BLAS/OpenMP pools to one thread (threadpoolctl, if installed)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(1)


def forager_run(kind: str, n_agents: int, steps: int, seed: int, library: str):
    """(CPU seconds of ``play_foragers``, goals per forager) of one fresh run."""
    env = make_env(n_agents=n_agents, max_cycles=steps, n_rooms=N_ROOMS)
    foragers, libraries = make_foragers(kind, env, seed=seed, library=library)
    start = time.process_time()
    result = play_foragers(env, foragers, libraries, seed=seed, steps=steps, checkpoints=[steps])
    seconds = time.process_time() - start
    goals = {agent: counts[-1] if counts else 0 for agent, counts in result.goals_at.items()}
    return seconds, goals


def warm_up(*, include_sharing: bool, seed: int, steps: int = 500) -> None:
    """Short untimed runs of every measured configuration first, so that one-off costs
    (imports, JIT compilation, caches) are not charged to the first timed round."""
    anchor.anchor_round_seconds(1, steps, seed)
    for kind in ("online", "explore"):
        forager_run(kind, 1, steps, seed, "independent")
    if include_sharing:
        forager_run("online", SHARING_AGENTS, steps, seed, "shared")


def single_foragers(steps: int, rounds: int, seed: int) -> dict[str, object]:
    """Best-of-rounds time per agent-step of one online and one explore forager and of the
    anchor (1 agent, same steps), interleaved round by round; and each forager's time for the
    first ``GROWTH_STEPS`` steps alone (the same run cut short: the map and the hierarchy are
    learned there), so that the rest is the steady-state cost."""
    best = {"anchor": float("inf"), "online": float("inf"), "explore": float("inf")}
    growth = {"online": float("inf"), "explore": float("inf")}
    goals: dict[str, object] = {}
    for _ in range(rounds):
        for _ in range(ANCHOR_REPEATS):
            best["anchor"] = min(best["anchor"], anchor.anchor_round_seconds(1, steps, seed))
        for kind in ("online", "explore"):
            seconds, goals[kind] = forager_run(kind, 1, steps, seed, "independent")
            best[kind] = min(best[kind], seconds)
            if steps >= 10 * GROWTH_STEPS:  # (a split of a short run is all noise)
                seconds = forager_run(kind, 1, GROWTH_STEPS, seed, "independent")[0]
                growth[kind] = min(growth[kind], seconds)
    anchor_s = best["anchor"] / steps
    rows = []
    for kind in ("online", "explore"):
        per_step = best[kind] / steps
        ratio = per_step / anchor_s
        rows.append(
            {
                "kind": kind,
                "n_agents": 1,
                "library": "independent",
                "steps": steps,
                "us_per_agent_step": round(per_step * 1e6, 3),
                "agent_steps_per_s": round(1 / per_step, 1),
                "ratio_to_anchor": round(ratio, 3),
                "target_ratio": TARGETS[kind],
                "within_target": bool(ratio <= TARGETS[kind]),
                "goals": goals[kind],
                "growth_steps": GROWTH_STEPS,
                "growth_seconds": round(growth[kind], 4) if growth[kind] < math.inf else None,
                "steady_us_per_agent_step": (
                    round(1e6 * (best[kind] - growth[kind]) / (steps - GROWTH_STEPS), 3)
                    if growth[kind] < math.inf
                    else None
                ),
            }
        )
    return {
        "anchor_us_per_agent_step": round(anchor_s * 1e6, 4),
        "anchor_agent_steps_per_s": round(1 / anchor_s, 1),
        "foragers": rows,
    }


def sharing(rounds: int, seed: int, steps: tuple[int, int]) -> dict[str, object]:
    """Marginal rates between ``steps[0]`` and ``steps[1]`` of 8 sharing foragers and of one,
    and the anchor with 8 and with 1 agent."""
    short, long = steps
    span = long - short
    best: dict[tuple[int, int], float] = {}
    anchor_best = {1: float("inf"), SHARING_AGENTS: float("inf")}
    goals: dict[int, object] = {}
    for _ in range(rounds):
        for n_agents in (1, SHARING_AGENTS):
            for _ in range(ANCHOR_REPEATS):
                anchor_best[n_agents] = min(
                    anchor_best[n_agents], anchor.anchor_round_seconds(n_agents, span, seed)
                )
            library = "shared" if n_agents > 1 else "independent"
            for n_steps in steps:
                seconds, run_goals = forager_run("online", n_agents, n_steps, seed, library)
                key = (n_agents, n_steps)
                best[key] = min(best.get(key, float("inf")), seconds)
                if n_steps == long:
                    goals[n_agents] = run_goals
    anchor_per_step = {n: anchor_best[n] / (span * n) for n in anchor_best}
    marginal = {}
    for n_agents in (1, SHARING_AGENTS):
        difference = best[(n_agents, long)] - best[(n_agents, short)]
        marginal[n_agents] = {
            "n_agents": n_agents,
            "library": "shared" if n_agents > 1 else "independent",
            "seconds_at": {str(n): round(best[(n_agents, n)], 4) for n in steps},
            "marginal_seconds": round(difference, 4),
            # None when noise swallowed the difference (the longer run was not slower)
            "marginal_agent_steps_per_s": (
                round(n_agents * span / difference, 1) if difference > 0 else None
            ),
            "marginal_us_per_agent_step": (
                round(1e6 * difference / (n_agents * span), 3) if difference > 0 else None
            ),
            "end_to_end_agent_steps_per_s_at_long": round(
                n_agents * long / best[(n_agents, long)], 1
            ),
            "goals_at_long": goals[n_agents],
        }
    one, many = marginal[1], marginal[SHARING_AGENTS]
    speedup = ratio = None
    if one["marginal_agent_steps_per_s"] and many["marginal_agent_steps_per_s"]:
        speedup = many["marginal_agent_steps_per_s"] / one["marginal_agent_steps_per_s"]
        ratio = (many["marginal_us_per_agent_step"] * 1e-6) / anchor_per_step[SHARING_AGENTS]
    ratio_1 = None
    if many["marginal_us_per_agent_step"]:
        ratio_1 = (many["marginal_us_per_agent_step"] * 1e-6) / anchor_per_step[1]
    return {
        "kind": "online",
        "steps": list(steps),
        "marginal": [one, many],
        "anchor_us_per_agent_step": {
            str(n): round(anchor_per_step[n] * 1e6, 4) for n in anchor_per_step
        },
        "speedup_vs_one_forager": None if speedup is None else round(speedup, 3),
        "speedup_target": SHARING_SPEEDUP_TARGET,
        "speedup_within_target": speedup is not None and speedup >= SHARING_SPEEDUP_TARGET,
        "ratio_to_anchor": None if ratio is None else round(ratio, 3),
        "ratio_to_anchor_of_1_agent": None if ratio_1 is None else round(ratio_1, 3),
        "ratio_target": SHARING_ANCHOR_TARGET,
        "ratio_within_target": ratio is not None and ratio <= SHARING_ANCHOR_TARGET,
    }


def _fmt(value, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=50_000, help="steps of the single runs")
    parser.add_argument("--rounds", type=int, default=3, help="rounds (best is kept)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--quick",
        action="store_true",
        help="5,000 steps, 1 round; sharing at 1,000 and 3,000 steps",
    )
    parser.add_argument("--skip-sharing", action="store_true", help="only the single runs")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="JSON path (default: benchmarks/forager_speed.json, none with --quick)",
    )
    args = parser.parse_args(argv)
    steps, rounds = (5_000, 1) if args.quick else (args.steps, args.rounds)
    sharing_steps = (1_000, 3_000) if args.quick else SHARING_STEPS
    out = args.out if args.out is not None or args.quick else _HERE / "forager_speed.json"

    load_before = os.getloadavg()
    with blas_one_thread():
        warm_up(include_sharing=not args.skip_sharing, seed=args.seed)
        single = single_foragers(steps, rounds, args.seed)
        shared = None if args.skip_sharing else sharing(rounds, args.seed, sharing_steps)
    load_after = os.getloadavg()

    print(
        f"One forager on rooms_foraging_v0 ({N_ROOMS} rooms), {steps:,} steps, best of "
        f"{rounds} round(s), process CPU time; load average {load_before[0]:.2f} -> "
        f"{load_after[0]:.2f}"
    )
    header = (
        f"{'forager':>22} | {'us/agent-step':>13} | {'agent-steps/s':>13} | "
        f"{'x anchor':>8} | {'target':>7} | verdict"
    )
    print(header)
    print("-" * len(header))
    print(
        f"{'anchor Q-learner':>22} | {single['anchor_us_per_agent_step']:>13.3f} | "
        f"{single['anchor_agent_steps_per_s']:>13,.0f} | {1:>8.2f} | {'':>7} |"
    )
    passed = True
    for row in single["foragers"]:
        name = {"online": "online (hierarchical)", "explore": "explore (flat)"}[row["kind"]]
        passed &= row["within_target"]
        print(
            f"{name:>22} | {row['us_per_agent_step']:>13.3f} | "
            f"{row['agent_steps_per_s']:>13,.0f} | "
            f"{row['ratio_to_anchor']:>8.2f} | {'<= ' + format(row['target_ratio'], 'g') + 'x':>7} "
            f"| {'pass' if row['within_target'] else 'FAIL'}"
        )
        if row["steady_us_per_agent_step"] is not None:
            print(
                f"{'':>22}   first {GROWTH_STEPS:,} steps {row['growth_seconds']:.3f} s; the rest "
                f"{row['steady_us_per_agent_step']:.3f} us/step "
                f"({row['steady_us_per_agent_step'] / single['anchor_us_per_agent_step']:.2f}x)"
            )
    if shared is not None:
        one, many = shared["marginal"]
        short, long = shared["steps"]
        print(
            f"\nSharing: {SHARING_AGENTS} online foragers, one library, marginal rate between "
            f"{short:,} and {long:,} steps (vs one forager alone, and vs the anchor with "
            f"{SHARING_AGENTS} agents)"
        )
        for row in (one, many):
            print(
                f"  {row['n_agents']} forager(s): "
                f"{_fmt(row['marginal_agent_steps_per_s'], ',.0f')} agent-steps/s marginal, "
                f"{_fmt(row['marginal_us_per_agent_step'], '.3f')} "
                f"us/agent-step"
            )
        anchor_many = shared["anchor_us_per_agent_step"][str(SHARING_AGENTS)]
        print(f"  anchor Q-learner with {SHARING_AGENTS} agents: {anchor_many:.3f} us/agent-step")
        print(
            f"  {SHARING_AGENTS} sharing / 1 forager marginal rate: "
            f"{_fmt(shared['speedup_vs_one_forager'], '.2f')}x (target >= "
            f"{SHARING_SPEEDUP_TARGET:g}x) {'pass' if shared['speedup_within_target'] else 'FAIL'}"
        )
        print(
            f"  {SHARING_AGENTS} sharing, time per agent-step / anchor's: "
            f"{_fmt(shared['ratio_to_anchor'], '.2f')}x (target <= {SHARING_ANCHOR_TARGET:g}x) "
            f"{'pass' if shared['ratio_within_target'] else 'FAIL'}"
        )
        passed &= shared["speedup_within_target"] and shared["ratio_within_target"]
    if out is not None:
        record = {
            "benchmark": "benchmarks/forager_speed.py",
            "environment": f"rooms_foraging_v0(n_rooms={N_ROOMS}, room_size=5, "
            "goal_mode='independent', observation='index')",
            "anchor": "benchmarks/anchor.py AnchorQLearner on MinimalCorridorEnv",
            "api": "make_env, make_foragers(kind, env, seed, library), play_foragers",
            "steps": steps,
            "rounds": rounds,
            "seed": args.seed,
            "statistic": "best round by process CPU time (play_foragers only; building the "
            "foragers is not timed); marginal = difference of the best times",
            "single": single,
            "sharing": shared,
            "all_within_target": bool(passed),
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "git_commit": anchor.git_commit(),
            "load_average_before": [round(x, 2) for x in load_before],
            "load_average_after": [round(x, 2) for x in load_after],
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "machine": platform.machine(),
            "platform": platform.platform(),
        }
        out.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {out}")
    return 0 if passed else 1


if __name__ == "__main__":
    raise SystemExit(main())
