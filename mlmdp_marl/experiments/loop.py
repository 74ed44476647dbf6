"""The one step loop: foragers, their libraries and a PettingZoo parallel env, step by step.

Every experiment, test helper and figure drives its foragers through :func:`step_loop`::

    views = library.view() for each library           # read-only snapshots for this step
    recompose every due forager of a shared library in one batch
    actions = {a: forager.act(obs[a], view[a])}       # sorted agent order
    obs', rewards, ... = env.step(actions)
    for a in sorted agents: library.record(a, forager.observe(obs[a], action, reward, obs'[a]))
    library.commit() for each library                  # in the order of their first forager

Agents act, observe and are recorded in sorted ``agent_id`` order, libraries commit in a fixed
order, so a run is a function of its seeds alone, whatever the order of the dicts passed in.
The loop knows the libraries and foragers only by their methods (``view``/``record``/
``commit``/``map_members``, ``act``/``observe``), so :mod:`mlmdp_marl`'s core does not depend
on :mod:`shared_library` or :mod:`envs`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mlmdp_marl.agents.hierarchical import HierarchicalForager, recompose_due

__all__ = ["LoopRecord", "play", "step_loop"]


@dataclass
class LoopRecord:
    """What :func:`step_loop` saw.

    Attributes:
        steps: env steps taken.
        agents: the agents, sorted.
        goal_steps: agent -> the steps (from 1) at which it was paid a positive reward.
        libraries: the distinct libraries, in commit order; ``library_of[a]`` indexes it (-1:
            none).
        coverage_step: library index -> first step after whose commit the library had seen
            every state (None: never).
    """

    steps: int
    agents: list[str]
    goal_steps: dict[str, list[int]]
    libraries: list
    library_of: dict[str, int]
    coverage_step: dict[int, int | None]


def step_loop(
    env: Any,
    foragers: Mapping[str, Any],
    libraries: Mapping[str, Any] | None = None,
    *,
    seed: int | None,
    steps: int | None,
    join_at: Mapping[str, int] | None = None,
    after_step: Callable[..., None] | None = None,
    n_states: int | None = None,
) -> LoopRecord:
    """Reset ``env`` with ``seed`` and run ``foragers`` for ``steps`` steps (None: until done).

    A forager listed in ``join_at`` stays put (action 0) and neither observes nor records until
    after that step. ``after_step(step, observations, actions, rewards, observations_next,
    infos)`` runs after every step's commits. An agent the env drops (terminated or truncated)
    stops acting.

    Raises:
        ValueError: ``join_at`` naming an unknown forager or holding a step that is not an
            int >= 0 (before anything is run).

    Args:
        env: a PettingZoo ``ParallelEnv`` whose agents are the keys of ``foragers``.
        foragers: agent_id -> forager (``act``/``observe``).
        libraries: agent_id -> library (``view``/``record``/``commit``) or None.
        seed: passed to ``env.reset``.
        steps: steps to run, or None.
        join_at: agent_id -> the last step it sits out (default 0).
        after_step: an optional hook (above).
        n_states: the number of states, for ``coverage_step`` (None: not tracked).
    """
    libraries = libraries or {}
    agents = sorted(foragers)
    for agent, step in (join_at or {}).items():
        if agent not in foragers:
            raise ValueError(f"join_at names {agent!r}, which is not in foragers {agents}")
        if (
            isinstance(step, (bool, np.bool_))
            or not isinstance(step, (int, np.integer))
            or step < 0
        ):
            raise ValueError(f"join_at[{agent!r}] must be an int >= 0; got {step!r}")
    join_at = {a: int((join_at or {}).get(a, 0)) for a in agents}
    unique: list = []
    for a in agents:
        lib = libraries.get(a)
        if lib is not None and all(lib is not other for other in unique):
            unique.append(lib)
    index_of = {id(lib): i for i, lib in enumerate(unique)}
    library_of = {a: index_of.get(id(libraries.get(a)), -1) for a in agents}
    # the other libraries a forager's experience teaches the map to (map-only membership)
    feeds = {
        a: [
            lib
            for lib in unique
            if lib is not libraries.get(a) and a in getattr(lib, "map_members", ())
        ]
        for a in agents
    }
    table = [
        (a, foragers[a], libraries.get(a), library_of[a], join_at[a], feeds[a]) for a in agents
    ]
    members: dict[int, list[str]] = {}
    for a, forager, _, index, _, _ in table:
        if index >= 0 and isinstance(forager, HierarchicalForager):
            members.setdefault(index, []).append(a)
    groups = [(index, group) for index, group in members.items() if len(group) >= 2]
    goal_steps: dict[str, list[int]] = {a: [] for a in agents}
    coverage: dict[int, int | None] = dict.fromkeys(range(len(unique)))
    observations, _ = env.reset(seed=seed)
    limit = steps if steps is not None else float("inf")
    step = 0
    while env.agents and step < limit:
        step += 1
        views = [lib.view() for lib in unique]
        for index, group in groups:
            acting = [a for a in group if step > join_at[a] and a in observations]
            recompose_due(
                views[index], [foragers[a] for a in acting], [observations[a] for a in acting]
            )
        actions = {}
        for a, forager, _, index, joins, _ in table:
            if a not in observations:
                continue
            view = views[index] if index >= 0 else None
            actions[a] = 0 if step <= joins else forager.act(observations[a], view)
        observations_next, rewards, terminations, truncations, infos = env.step(actions)
        for a, forager, lib, index, joins, feed in table:
            if step <= joins or a not in actions or a not in observations_next:
                continue
            reward = rewards[a]
            view = views[index] if index >= 0 else None
            experience = forager.observe(
                observations[a], actions[a], reward, observations_next[a], view
            )
            if reward > 0:
                goal_steps[a].append(step)
            if experience is not None:
                if lib is not None:
                    lib.record(a, experience)
                for other in feed:
                    other.record(a, experience)
        for index, lib in enumerate(unique):
            lib.commit()
            if n_states is not None and coverage[index] is None and lib.n_seen == n_states:
                coverage[index] = step
        if after_step is not None:
            after_step(step, observations, actions, rewards, observations_next, infos)
        observations = {
            a: o
            for a, o in observations_next.items()
            if not (terminations.get(a, False) or truncations.get(a, False))
        }
    return LoopRecord(step, agents, goal_steps, unique, library_of, coverage)


def play(
    env: Any,
    agents: Mapping[str, Any],
    *,
    seed: int | None,
    steps: int | None = None,
    libraries: Mapping[str, Any] | None = None,
    after_step: Callable[..., None] | None = None,
    checkpoints: Any = (),
) -> dict[str, Any]:
    """:func:`step_loop` for one experiment's summary: goals, checkpoints and states visited.

    Args:
        env: a PettingZoo ``ParallelEnv`` whose agents are the keys of ``agents``.
        agents: agent_id -> forager (``act``/``observe``, see ``agents.base.Forager``).
        seed: passed to ``env.reset(seed=...)``.
        steps: steps to run (>= 1); None runs until every agent is done.
        libraries: as for :func:`step_loop`.
        after_step: as for :func:`step_loop`.
        checkpoints: steps at which to report cumulative goals (each in 1 .. steps).

    Returns:
        dict with ``steps`` (int), ``agents`` (sorted ids), ``goals`` (agent -> int),
        ``checkpoints`` (int64 array (n_checkpoints,), ascending), ``goals_at`` (agent -> int64
        array of cumulative goals at each checkpoint), ``goal_steps`` (agent -> int64 array of
        the steps of its goals), ``first_goal_step`` (agent -> int or None) and
        ``distinct_states`` (agent -> states occupied, the start included; from
        ``infos[agent]["state"]`` when present, else the observation).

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
    visited: dict[str, set[int]] = {a: set() for a in agent_ids}

    def track(step, observations, actions, rewards, observations_next, infos) -> None:
        if step == 1:
            for a in agent_ids:
                visited[a].add(int(observations[a]))
        for a in actions:
            if a in observations_next:
                info = infos.get(a)
                state = info["state"] if info is not None and "state" in info else None
                visited[a].add(int(observations_next[a] if state is None else state))
        if after_step is not None:
            after_step(step, observations, actions, rewards, observations_next, infos)

    record = step_loop(env, agents, libraries, seed=seed, steps=steps, after_step=track)
    goal_arrays = {a: np.array(record.goal_steps[a], dtype=np.int64) for a in agent_ids}
    return {
        "steps": record.steps,
        "agents": agent_ids,
        "goals": {a: int(goal_arrays[a].size) for a in agent_ids},
        "checkpoints": marks,
        "goals_at": {
            a: np.searchsorted(goal_arrays[a], marks, side="right").astype(np.int64)
            for a in agent_ids
        },
        "goal_steps": goal_arrays,
        "first_goal_step": {
            a: (int(goal_arrays[a][0]) if goal_arrays[a].size else None) for a in agent_ids
        },
        "distinct_states": {a: len(visited[a]) for a in agent_ids},
    }
