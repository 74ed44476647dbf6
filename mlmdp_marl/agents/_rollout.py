"""Run foragers in a PettingZoo parallel environment and count their goals.

``play`` is the small loop of ARCHITECTURE section 2 without the library's commit: the lead's
training loop extends it through the hooks. Agents act and observe in sorted ``agent_id``
order, so a run does not depend on the order of the ``agents`` dict.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

__all__ = ["play"]


def play(
    env: Any,
    agents: Mapping[str, Any],
    *,
    seed: int | None,
    steps: int | None = None,
    view_fn: Callable[[], Any] | None = None,
    record_fn: Callable[[str, Any], None] | None = None,
    before_step: Callable[[int], None] | None = None,
    after_step: Callable[..., None] | None = None,
    checkpoints: Iterable[int] = (),
) -> dict[str, Any]:
    """Reset ``env`` with ``seed`` and run ``agents`` for ``steps`` steps or until it ends.

    Each step: ``view = view_fn()`` (None without it); every live agent, in sorted order, gets
    ``action = agent.act(obs, view)``; the env steps; every agent, in sorted order, gets
    ``experience = agent.observe(obs, action, reward, obs_next, view)``, and a non-None
    experience is passed to ``record_fn(agent_id, experience)``. ``before_step(step)`` runs
    before the actions and ``after_step(step, observations, actions, rewards,
    observations_next, infos)`` after the observes (``step`` counts from 1).

    A goal is a positive reward. The agents are used as they are (pass fresh ones for a fresh run).

    Args:
        env: a PettingZoo ``ParallelEnv`` whose agents are the keys of ``agents``.
        agents: agent_id -> forager (``act``/``observe``, see ``agents.base.Forager``).
        seed: passed to ``env.reset(seed=...)``.
        steps: steps to run (>= 1); None runs until every agent is done.
        view_fn, record_fn, before_step, after_step: optional hooks (above).
        checkpoints: steps at which to report cumulative goals (each in 1 .. steps).

    Returns:
        dict with
        ``steps`` (int, steps run), ``agents`` (sorted agent ids),
        ``goals`` (agent -> int, total), ``checkpoints`` (int64 array of shape
        (n_checkpoints,), ascending), ``goals_at`` (agent -> int64 array of shape
        (n_checkpoints,), cumulative goals at each checkpoint; a checkpoint after the last
        step reports the total), ``goal_steps`` (agent -> int64 array of the steps at which
        each goal was collected, so cumulative goals at ``t`` is
        ``np.searchsorted(goal_steps, t, side="right")``), ``first_goal_step`` (agent -> int
        or None) and ``distinct_states`` (agent -> int, states occupied including the start;
        from ``infos[agent]["state"]`` when present, else the observation).

    Raises:
        ValueError: agents that do not match ``env.possible_agents``, or bad ``steps`` /
            ``checkpoints``.
    """
    if steps is not None and (
        isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1
    ):
        raise ValueError(f"steps must be a positive int or None; got {steps!r}")
    if not isinstance(agents, Mapping):
        raise ValueError(
            f"agents must be a dict of agent_id -> forager; got {type(agents).__name__}"
        )
    agent_ids = sorted(agents)
    expected = sorted(env.possible_agents)
    if agent_ids != expected:
        raise ValueError(
            f"agents must have one forager per env agent {expected}; got keys {agent_ids}"
        )
    marks = np.array(sorted(int(c) for c in checkpoints), dtype=np.int64)
    if marks.size and (marks[0] < 1 or (steps is not None and marks[-1] > steps)):
        raise ValueError(f"checkpoints must lie in 1 .. steps ({steps}); got {marks.tolist()}")

    observations, infos = env.reset(seed=seed)
    goal_steps: dict[str, list[int]] = {a: [] for a in agent_ids}
    visited = {a: {_state(observations[a], infos.get(a))} for a in agent_ids}
    limit = steps if steps is not None else float("inf")
    step = 0
    while env.agents and step < limit:
        step += 1
        if before_step is not None:
            before_step(step)
        view = view_fn() if view_fn is not None else None
        live = [a for a in agent_ids if a in observations]
        actions = {a: agents[a].act(observations[a], view) for a in live}
        observations_next, rewards, terminations, truncations, infos = env.step(actions)
        for a in live:
            if a not in observations_next:
                continue
            reward = rewards[a]
            experience = agents[a].observe(
                observations[a], actions[a], reward, observations_next[a], view
            )
            if experience is not None and record_fn is not None:
                record_fn(a, experience)
            if reward > 0:
                goal_steps[a].append(step)
            visited[a].add(_state(observations_next[a], infos.get(a)))
        if after_step is not None:
            after_step(step, observations, actions, rewards, observations_next, infos)
        observations = {
            a: o
            for a, o in observations_next.items()
            if not (terminations.get(a, False) or truncations.get(a, False))
        }

    goal_arrays = {a: np.array(goal_steps[a], dtype=np.int64) for a in agent_ids}
    return {
        "steps": step,
        "agents": agent_ids,
        "goals": {a: len(goal_steps[a]) for a in agent_ids},
        "checkpoints": marks,
        "goals_at": {
            a: np.searchsorted(goal_arrays[a], marks, side="right").astype(np.int64)
            for a in agent_ids
        },
        "goal_steps": goal_arrays,
        "first_goal_step": {a: (goal_steps[a][0] if goal_steps[a] else None) for a in agent_ids},
        "distinct_states": {a: len(visited[a]) for a in agent_ids},
    }


def _state(observation: Any, info: Mapping[str, Any] | None) -> int:
    if info is not None and "state" in info:
        return int(info["state"])
    return int(observation)
