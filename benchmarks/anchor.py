"""The speed anchor of issue 13: a minimal env of the 20-room corridor and a plain Q-learner.

Speed targets are ratios against this file, measured in the same process and run, never
absolute times (the machine is shared and its speed varies):

* :class:`MinimalCorridorEnv` is the floor for any PettingZoo ``ParallelEnv`` with per-agent
  dicts on this task: the layout of ``rooms_foraging_v0`` with its defaults (20 rooms of
  5 x 5 cells, 519 states, the same move table and start state), and a ``step`` that only
  moves the agents and returns the five per-agent dicts: observations are the state
  indices (the Python ints of the positions), rewards 0.0, no termination, no truncation
  (``max_cycles`` is not counted), empty infos; no action checks, no goals. Whatever
  ``rooms_foraging_v0`` does on top (checking actions, paying rewards, redrawing goals,
  numeric infos, truncation, ``np.int64`` observations) is measured against it
  (``benchmarks/env_speed.py``, target <= 2x per agent-step).
* :class:`AnchorQLearner` is the simplest tabular learner one would write for it:
  epsilon-greedy over a Python list of lists, optimistic initial Q, a one-step Q-learning
  update, Python's ``random`` (no numpy anywhere in the loop). :func:`run_anchor` steps the
  minimal env with one learner per agent, calling ``act`` and ``learn`` per agent-step as
  ``mlmdp_marl.experiments.episodes.play_foragers`` calls a forager's ``act`` and
  ``observe``. The minimal env pays no reward, so the learner always learns from 0.0: the
  cost of a step does not depend on the reward. The hierarchical and flat LMDP foragers
  are measured against it (``benchmarks/forager_speed.py``, per agent-step).

Times are process CPU time (``time.process_time``), the best of several rounds, so that
time spent descheduled on a busy machine does not count.

Usage (from the repository root)::

    python benchmarks/anchor.py           # prints both anchors' time per agent-step
"""

from __future__ import annotations

import random
import sys
import time
from pathlib import Path
from typing import Any

_HERE = Path(__file__).resolve().parent
_ROOT = _HERE.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from gymnasium import spaces  # noqa: E402
from pettingzoo import ParallelEnv  # noqa: E402

N_ACTIONS = 5


def corridor_layout(n_rooms: int = 20, room_size: int = 5) -> tuple[list[list[int]], int]:
    """The move table (``[state][action] -> next state``, Python ints) and the start state of
    ``rooms_foraging_v0``'s corridor, taken from the environment itself."""
    from envs import rooms_foraging_v0

    layout = rooms_foraging_v0.parallel_env(n_rooms=n_rooms, room_size=room_size).unwrapped.layout
    return layout.move_table.tolist(), int(layout.start_states[0])


class MinimalCorridorEnv(ParallelEnv):
    """The 20-room corridor that only moves agents: the floor of a per-agent-dict ParallelEnv.

    Same move table and start state as ``rooms_foraging_v0`` (defaults: 519 states). ``step``
    takes ``{agent: action}`` and returns observations ``{agent: state index}`` (Python
    ints), rewards 0.0, terminations and truncations False (it never ends), and a fresh
    empty info dict per agent. No checks of any kind: an invalid action raises whatever the
    list lookup raises, or moves somewhere wrong.
    """

    metadata = {"name": "minimal_corridor_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, n_agents: int = 1, n_rooms: int = 20, room_size: int = 5) -> None:
        self._moves, self._start = corridor_layout(n_rooms, room_size)
        self.n_states = len(self._moves)
        self.possible_agents = [f"forager_{index}" for index in range(n_agents)]
        self.agents = self.possible_agents[:]
        self.render_mode = None
        self._positions = [self._start] * n_agents
        self._observation_space = spaces.Discrete(self.n_states)
        self._action_space = spaces.Discrete(N_ACTIONS)

    def observation_space(self, agent: str) -> spaces.Discrete:
        return self._observation_space

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_space

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        self.agents = self.possible_agents[:]
        self._positions = [self._start] * len(self.agents)
        return dict(zip(self.agents, self._positions, strict=False)), {a: {} for a in self.agents}

    def step(self, actions):
        agents = self.agents
        moves = self._moves
        positions = [
            moves[state][actions[a]] for a, state in zip(agents, self._positions, strict=False)
        ]
        self._positions = positions
        return (
            dict(zip(agents, positions, strict=False)),
            dict.fromkeys(agents, 0.0),
            dict.fromkeys(agents, False),
            dict.fromkeys(agents, False),
            {a: {} for a in agents},
        )


class AnchorQLearner:
    """Tabular Q-learning in plain Python: epsilon-greedy, optimistic start, Python lists.

    ``act(state)``: with probability ``epsilon`` a uniform action, else the first action of
    highest Q. ``learn(state, action, reward, state_next)``: ``Q[s][a] += alpha * (reward +
    gamma * max Q[s'] - Q[s][a])``. Q starts at ``q_init`` everywhere (optimistic: above
    any value the 0-reward task can give), so untried actions are tried first.
    """

    def __init__(
        self,
        n_states: int,
        *,
        seed: int = 0,
        alpha: float = 0.1,
        gamma: float = 0.95,
        epsilon: float = 0.1,
        q_init: float = 1.0,
    ) -> None:
        self.q = [[q_init] * N_ACTIONS for _ in range(n_states)]
        self.alpha = alpha
        self.gamma = gamma
        self.epsilon = epsilon
        self._random = random.Random(seed).random

    def act(self, state: int) -> int:
        if self._random() < self.epsilon:
            return int(self._random() * N_ACTIONS)
        row = self.q[state]
        return row.index(max(row))

    def learn(self, state: int, action: int, reward: float, state_next: int) -> None:
        row = self.q[state]
        row[action] += self.alpha * (reward + self.gamma * max(self.q[state_next]) - row[action])


def run_anchor(env: ParallelEnv, learners: list[AnchorQLearner], steps: int) -> None:
    """``steps`` steps of ``env`` with one learner per agent (act, step, learn, as
    ``play_foragers`` does with foragers)."""
    observations, _ = env.reset(seed=0)
    pairs = list(zip(env.agents, learners, strict=True))
    step = env.step
    for _ in range(steps):
        actions = {a: learner.act(observations[a]) for a, learner in pairs}
        observations_next, rewards, _, _, _ = step(actions)
        for a, learner in pairs:
            learner.learn(observations[a], actions[a], rewards[a], observations_next[a])
        observations = observations_next


def anchor_round_seconds(n_agents: int, steps: int, seed: int) -> float:
    """Process CPU seconds of one round: fresh env and learners, ``steps`` steps."""
    env = MinimalCorridorEnv(n_agents)
    learners = [AnchorQLearner(env.n_states, seed=seed + index) for index in range(n_agents)]
    start = time.process_time()
    run_anchor(env, learners, steps)
    return time.process_time() - start


def anchor_seconds_per_agent_step(
    n_agents: int = 1, steps: int = 50_000, seed: int = 0, rounds: int = 5
) -> float:
    """CPU seconds per agent-step of :class:`AnchorQLearner` stepping
    :class:`MinimalCorridorEnv` (best of ``rounds``)."""
    best = min(anchor_round_seconds(n_agents, steps, seed) for _ in range(rounds))
    return best / (steps * n_agents)


def random_action_dicts(agents: list[str], steps: int, seed: int) -> list[dict[str, int]]:
    """``steps`` pre-drawn dicts of uniform Python-int actions (Python's ``random``)."""
    rng = random.Random(seed)
    return [{a: int(rng.random() * N_ACTIONS) for a in agents} for _ in range(steps)]


def env_round_seconds(env: ParallelEnv, action_dicts: list[dict[str, int]]) -> float:
    """Process CPU seconds of ``env.step`` over ``action_dicts`` after a ``reset(seed=0)``."""
    env.reset(seed=0)
    step = env.step
    start = time.process_time()
    for actions in action_dicts:
        step(actions)
    return time.process_time() - start


def minimal_env_seconds_per_agent_step(
    n_agents: int = 1, steps: int = 20_000, seed: int = 0, rounds: int = 5
) -> float:
    """CPU seconds per agent-step of :class:`MinimalCorridorEnv` on pre-drawn random actions
    (best of ``rounds``)."""
    env = MinimalCorridorEnv(n_agents)
    action_dicts = random_action_dicts(env.possible_agents, steps, seed)
    best = min(env_round_seconds(env, action_dicts) for _ in range(rounds))
    return best / (steps * n_agents)


def main() -> int:
    for n_agents in (1, 4):
        env = minimal_env_seconds_per_agent_step(n_agents)
        learner = anchor_seconds_per_agent_step(n_agents)
        print(
            f"{n_agents} agent(s): minimal env {env * 1e6:.3f} us/agent-step, "
            f"anchor Q-learner {learner * 1e6:.3f} us/agent-step"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())


def git_commit(*paths: str) -> str | None:
    """The checkout's commit, with ``+dirty`` when the tracked files (only ``paths``, if
    given) have changes; None outside a git checkout. For the benchmarks' JSON records."""
    import subprocess
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    status = ["git", "status", "--porcelain", "--untracked-files=no", "--", *paths]
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            status, cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit + ("+dirty" if dirty else "")
