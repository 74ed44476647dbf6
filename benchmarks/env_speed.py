"""Time per agent-step of ``rooms_foraging_v0`` against the minimal env of the anchor (issue 13).

The minimal env (``benchmarks/anchor.py``, ``MinimalCorridorEnv``) has the same 519-state
corridor (20 rooms of 5 x 5, the same move table and start state) and only moves the
agents: per-agent dicts in and out, the positions as index observations, 0.0 rewards,
False flags, empty infos, no checks, no goals, no truncation. ``rooms_foraging_v0``
(``goal_mode="independent"``, ``observation="index"``) also checks the actions, pays
rewards, redraws goals, builds numeric infos, counts towards ``max_cycles`` and returns
0-d int64 array observations. Target: it costs at most 2x the minimal env per agent-step, for
1 and 4 agents (16 is reported too).

Both envs run in the same process, interleaved in short rounds, on the same pre-drawn
Python-int actions (uniform over the five), after a ``reset(seed=0)`` per round; the
measured env never truncates within a round. Each figure is the best round by process CPU
time (``time.process_time``), so that time spent descheduled on a busy machine does not
count; wall-clock figures and the load average are kept in the JSON too.

Usage (from the repository root)::

    python benchmarks/env_speed.py            # ~20 s; writes benchmarks/env_speed.json
    python benchmarks/env_speed.py --quick    # ~2 s smoke run; writes only with --out

Exit status 0 when every ratio is within the target, 1 otherwise.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time
from pathlib import Path

_HERE = Path(__file__).resolve().parent
_ROOT = _HERE.parent
# Only the repository root on the path (the folder holds scripts, not a package).
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_ROOT))

import numpy as np  # noqa: E402
import pettingzoo  # noqa: E402

from envs import rooms_foraging_v0  # noqa: E402

sys.path.append(str(_HERE))  # benchmarks/ (after the packages): for anchor.py
import anchor  # noqa: E402

TARGET_RATIO = 2.0
AGENT_COUNTS = (1, 4, 16)
TARGETED = (1, 4)  # the agent counts the target is stated for


def _wall_and_cpu(env, action_dicts) -> tuple[float, float]:
    """(wall, CPU) seconds of stepping ``env`` through ``action_dicts`` after a reset."""
    env.reset(seed=0)
    step = env.step
    wall, cpu = time.perf_counter(), time.process_time()
    for actions in action_dicts:
        step(actions)
    return time.perf_counter() - wall, time.process_time() - cpu


def measure(n_agents: int, steps: int, rounds: int, seed: int) -> dict[str, object]:
    """Best-round times of both envs for ``n_agents``, and their ratio."""
    minimal = anchor.MinimalCorridorEnv(n_agents)
    ours = rooms_foraging_v0.parallel_env(n_agents=n_agents, max_cycles=steps + 1)
    action_dicts = anchor.random_action_dicts(minimal.possible_agents, steps, seed)
    best = {name: [float("inf"), float("inf")] for name in ("minimal", "ours")}
    for _ in range(rounds):
        for name, env in (("minimal", minimal), ("ours", ours)):
            times = _wall_and_cpu(env, action_dicts)
            best[name] = [min(old, new) for old, new in zip(best[name], times, strict=True)]
    agent_steps = steps * n_agents
    (ours_wall, ours_cpu), (minimal_wall, minimal_cpu) = best["ours"], best["minimal"]
    ratio = ours_cpu / minimal_cpu
    return {
        "n_agents": n_agents,
        "ours_us_per_agent_step": round(1e6 * ours_cpu / agent_steps, 4),
        "minimal_us_per_agent_step": round(1e6 * minimal_cpu / agent_steps, 4),
        "ours_us_per_step": round(1e6 * ours_cpu / steps, 4),
        "minimal_us_per_step": round(1e6 * minimal_cpu / steps, 4),
        "ours_agent_steps_per_s": round(agent_steps / ours_cpu, 1),
        "minimal_agent_steps_per_s": round(agent_steps / minimal_cpu, 1),
        "cost_ratio": round(ratio, 3),
        "targeted": n_agents in TARGETED,
        "within_target": bool(ratio <= TARGET_RATIO),
        "wall_clock_cost_ratio": round(ours_wall / minimal_wall, 3),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=5_000, help="steps per round")
    parser.add_argument("--rounds", type=int, default=25, help="interleaved rounds per env")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pre-drawn actions")
    parser.add_argument("--quick", action="store_true", help="1,000 steps x 3 rounds")
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="JSON path (default: benchmarks/env_speed.json, none with --quick)",
    )
    args = parser.parse_args(argv)
    steps, rounds = (1_000, 3) if args.quick else (args.steps, args.rounds)
    out = args.out if args.out is not None or args.quick else _HERE / "env_speed.json"

    load_before = os.getloadavg()
    results = [measure(n, steps, rounds, args.seed) for n in AGENT_COUNTS]
    load_after = os.getloadavg()
    print(
        "rooms_foraging_v0 (519 states, independent goals, index observations) vs the minimal "
        f"env of benchmarks/anchor.py; best of {rounds} rounds of {steps:,} steps, process CPU "
        f"time; load average {load_before[0]:.2f} -> {load_after[0]:.2f}"
    )
    header = (
        f"{'agents':>6} | {'ours us/agent-step':>18} | {'minimal us/agent-step':>21} | "
        f"{'ours agent-steps/s':>18} | {'ratio':>6} | target <= {TARGET_RATIO:g}x"
    )
    print(header)
    print("-" * len(header))
    for row in results:
        verdict = "pass" if row["within_target"] else "FAIL"
        if not row["targeted"]:
            verdict += " (not targeted)"
        print(
            f"{row['n_agents']:>6} | {row['ours_us_per_agent_step']:>18.3f} | "
            f"{row['minimal_us_per_agent_step']:>21.3f} | "
            f"{row['ours_agent_steps_per_s']:>18,.0f} | {row['cost_ratio']:>6.2f} | {verdict}"
        )
    if out is not None:
        record = {
            "benchmark": "benchmarks/env_speed.py",
            "environment": "rooms_foraging_v0(n_rooms=20, room_size=5, goal_mode='independent', "
            "observation='index')",
            "anchor": "benchmarks/anchor.py MinimalCorridorEnv (moves agents only)",
            "steps_per_round": steps,
            "rounds": rounds,
            "statistic": "best round by process CPU time; ratio = ours / minimal per agent-step "
            "(wall clock ratio alongside)",
            "target_cost_ratio": TARGET_RATIO,
            "targeted_agent_counts": list(TARGETED),
            "results": results,
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "git_commit": anchor.git_commit(
                "envs", "benchmarks/env_speed.py", "benchmarks/anchor.py"
            ),
            "load_average_before": [round(x, 2) for x in load_before],
            "load_average_after": [round(x, 2) for x in load_after],
            "cpu_count": os.cpu_count(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "pettingzoo": pettingzoo.__version__,
            "machine": platform.machine(),
            "platform": platform.platform(),
        }
        out.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {out}")
    targeted = [row for row in results if row["targeted"]]
    return 0 if all(row["within_target"] for row in targeted) else 1


if __name__ == "__main__":
    raise SystemExit(main())
