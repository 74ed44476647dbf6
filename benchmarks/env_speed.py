"""Steps per second of ``rooms_foraging_v0`` against a minimal reference ParallelEnv.

The reference only moves foragers on the same 519-state grid with the same move table and
returns the five per-agent dicts (index observations, 0.0 rewards, False flags, empty
infos): the floor for any PettingZoo parallel env with per-agent dicts. Ours also checks
the actions, pays rewards, redraws goals and builds numeric infos. Target: ours costs at
most 2x the reference per step.

Both run in the same process, interleaved in short rounds, on the same pre-drawn Python-int
actions. Each figure is the best round, timed by process CPU time (``time.process_time``),
so that time spent descheduled on a busy machine does not count; wall-clock figures are
kept in the JSON too.

Usage (from the repository root)::

    python benchmarks/env_speed.py            # ~30 s; writes benchmarks/env_speed.json
    python benchmarks/env_speed.py --quick    # ~3 s smoke run
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

# This file is called envs.py: keep its folder off sys.path so `import envs` is the package.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]
sys.path.insert(0, str(_HERE.parent))

import numpy as np  # noqa: E402
import pettingzoo  # noqa: E402
from pettingzoo import ParallelEnv  # noqa: E402

from envs import GridLayout, rooms_foraging_v0  # noqa: E402

TARGET_RATIO = 2.0
AGENT_COUNTS = (1, 4, 16)


class ReferenceEnv(ParallelEnv):
    """Moves foragers on a GridLayout and nothing else (no checks, no rewards, no infos)."""

    metadata = {"name": "reference_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, layout: GridLayout, n_agents: int, max_cycles: int) -> None:
        self.possible_agents = [f"forager_{i}" for i in range(n_agents)]
        self.max_cycles = max_cycles
        self.render_mode = None
        self._moves = layout.move_table.tolist()
        self._observations = tuple(np.int64(s) for s in range(layout.n_states))
        self._start = int(layout.start_states[0])

    def reset(self, seed=None, options=None):
        self.agents = self.possible_agents[:]
        self._positions = [self._start] * len(self.agents)
        self._cycle = 0
        observations = {
            a: self._observations[p] for a, p in zip(self.agents, self._positions, strict=True)
        }
        return observations, {a: {} for a in self.agents}

    def step(self, actions):
        agents = self.agents
        moves = self._moves
        positions = [moves[p][actions[a]] for a, p in zip(agents, self._positions, strict=True)]
        self._positions = positions
        self._cycle += 1
        truncated = self._cycle >= self.max_cycles
        observations = {a: self._observations[p] for a, p in zip(agents, positions, strict=True)}
        rewards = dict.fromkeys(agents, 0.0)
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, truncated)
        infos = {a: {} for a in agents}
        if truncated:
            self.agents = []
        return observations, rewards, terminations, truncations, infos


def steps_per_second(env: ParallelEnv, action_dicts: list[dict[str, int]]) -> tuple[float, float]:
    """Steps per second by process CPU time and by wall-clock time."""
    env.reset(seed=0)
    step = env.step
    wall, cpu = time.perf_counter(), time.process_time()
    for actions in action_dicts:
        step(actions)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    return len(action_dicts) / cpu, len(action_dicts) / wall


def measure(n_agents: int, steps: int, rounds: int, seed: int) -> dict[str, float]:
    agents = [f"forager_{i}" for i in range(n_agents)]
    rng = np.random.default_rng(seed)
    action_dicts = [
        dict(zip(agents, row, strict=True))
        for row in rng.integers(5, size=(steps, n_agents)).tolist()
    ]
    cycles = 10 * steps * rounds  # never truncates during a round
    ours = rooms_foraging_v0.parallel_env(n_agents=n_agents, max_cycles=cycles)
    reference = ReferenceEnv(ours.layout, n_agents, cycles)
    best = {name: [0.0, 0.0] for name in ("ours", "reference")}
    for _ in range(rounds):
        for name, env in (("reference", reference), ("ours", ours)):
            rates = steps_per_second(env, action_dicts)
            best[name] = [max(old, new) for old, new in zip(best[name], rates, strict=True)]
    (ours_cpu, ours_wall), (reference_cpu, reference_wall) = best["ours"], best["reference"]
    ratio = reference_cpu / ours_cpu
    return {
        "n_agents": n_agents,
        "ours_steps_per_s": round(ours_cpu, 1),
        "reference_steps_per_s": round(reference_cpu, 1),
        "ours_us_per_step": round(1e6 / ours_cpu, 3),
        "reference_us_per_step": round(1e6 / reference_cpu, 3),
        "ours_forager_steps_per_s": round(ours_cpu * n_agents, 1),
        "cost_ratio": round(ratio, 3),
        "within_target": bool(ratio <= TARGET_RATIO),
        "wall_clock_ours_steps_per_s": round(ours_wall, 1),
        "wall_clock_reference_steps_per_s": round(reference_wall, 1),
        "wall_clock_cost_ratio": round(reference_wall / ours_wall, 3),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=20_000, help="steps per round")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved rounds per env")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pre-drawn actions")
    parser.add_argument("--quick", action="store_true", help="2,000 steps x 3 rounds")
    parser.add_argument("--out", type=Path, default=_HERE / "env_speed.json")
    args = parser.parse_args(argv)
    steps, rounds = (2_000, 3) if args.quick else (args.steps, args.rounds)

    results = [measure(n, steps, rounds, args.seed) for n in AGENT_COUNTS]
    header = (
        f"{'foragers':>8} | {'ours steps/s':>12} | {'reference steps/s':>17} | "
        f"{'ours us/step':>12} | {'ref us/step':>11} | {'cost ratio':>10} | target <= 2x"
    )
    print(
        "rooms_foraging_v0 (519 states, independent goals, index observations) vs reference; "
        f"best of {rounds} rounds of {steps:,} steps, process CPU time"
    )
    print(header)
    print("-" * len(header))
    for row in results:
        print(
            f"{row['n_agents']:>8} | {row['ours_steps_per_s']:>12,.0f} | "
            f"{row['reference_steps_per_s']:>17,.0f} | {row['ours_us_per_step']:>12.2f} | "
            f"{row['reference_us_per_step']:>11.2f} | {row['cost_ratio']:>10.2f} | "
            f"{'yes' if row['within_target'] else 'NO'}"
        )
    record = {
        "benchmark": "benchmarks/env_speed.py",
        "environment": "rooms_foraging_v0(n_rooms=20, room_size=5, goal_mode='independent', "
        "observation='index')",
        "steps_per_round": steps,
        "rounds": rounds,
        "statistic": "best round; steps per second of process CPU time (wall clock alongside)",
        "target_cost_ratio": TARGET_RATIO,
        "results": results,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pettingzoo": pettingzoo.__version__,
        "machine": platform.machine(),
        "platform": platform.platform(),
    }
    args.out.write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")
    return 0 if all(row["within_target"] for row in results) else 1


if __name__ == "__main__":
    raise SystemExit(main())
