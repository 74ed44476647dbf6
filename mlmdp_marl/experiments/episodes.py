"""Playing foragers through the PettingZoo environments, with shared or independent libraries.

This is the composition layer: it is the one place (with the experiment modules) where
``mlmdp_marl`` meets ``envs`` and ``shared_library``. Everything here is deterministic given the
seeds: foragers act and are recorded in sorted order, libraries commit in sorted order.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mlmdp_marl.agents import HierarchicalForager, QLearningForager, RandomWalker, SweeperForager
from mlmdp_marl.agents.config import ForagerConfig
from mlmdp_marl.experiments.loop import step_loop
from mlmdp_marl.online import OnlineConfig

__all__ = [
    "AGENT_KINDS",
    "library_for",
    "EpisodeResult",
    "make_env",
    "library_config",
    "make_foragers",
    "play_foragers",
]

LIBRARY_MODES = ("shared", "independent", "newcomer-fresh", "map")
"""The ``library`` values of :func:`make_foragers`."""

AGENT_KINDS = (
    "online",  # HierarchicalForager, condition "online"
    "explore",
    "hier",
    "passive",
    "q_boltzmann",
    "q_count",
    "random",
    "sweeper",
)

# Baseline settings tuned on seeds 100-102 (docs/RESULTS_baselines.md).
Q_SETTINGS = {
    "q_boltzmann": {"exploration": "boltzmann", "temperature": 0.1},
    "q_count": {"exploration": "count", "temperature": 0.05, "count_bonus": 0.1},
}


def make_env(
    *,
    n_agents: int,
    max_cycles: int,
    n_rooms: int = 20,
    room_size: int = 5,
    layout: str | None = None,
    goal_mode: str = "independent",
):
    """A foraging env: the corridor of rooms, or ``grid_foraging_v0`` on ``layout`` (a layout
    name, a map file or a map: :func:`mlmdp_marl.experiments.layouts.resolve_layout`)."""
    from envs import grid_foraging_v0, rooms_foraging_v0
    from mlmdp_marl.experiments.layouts import resolve_layout

    if layout:
        return grid_foraging_v0.parallel_env(
            layout=resolve_layout(layout),
            n_agents=n_agents,
            max_cycles=max_cycles,
            goal_mode=goal_mode,
        )
    return rooms_foraging_v0.parallel_env(
        n_rooms=n_rooms,
        room_size=room_size,
        n_agents=n_agents,
        max_cycles=max_cycles,
        goal_mode=goal_mode,
    )


def library_for(env: Any, config: OnlineConfig | None = None):
    """A :class:`shared_library.SharedTaskLibrary` for a PettingZoo env of :mod:`envs`, with
    every possible agent as a member: the env's passive dynamics and move table (the adapter
    between the two packages; neither imports the other)."""
    from shared_library import SharedTaskLibrary

    base = getattr(env, "unwrapped", env)
    return SharedTaskLibrary(
        base.passive_dynamics(),
        base.layout.move_table,
        config,
        agents=list(base.possible_agents),
    )


def library_config(config: OnlineConfig, library: str, kind: str = "online") -> OnlineConfig:
    """The config the libraries of ``make_foragers(kind, library=...)`` grow with: ``config``,
    but for ``"map"`` with ``birth_scope="visits"`` (from the default "library"), and flat
    (``genesis_factors=()``: no subtasks, factors or higher layers) for the kinds that never
    read the hierarchy, "explore" and "passive".

    Raises:
        ValueError: ``"map"`` with another explicit birth scope.
    """
    if kind in FLAT_KINDS:
        config = dataclasses.replace(config, genesis_factors=())
    if library != "map":
        return config
    if config.birth_scope not in ("library", "visits"):
        raise ValueError(
            "library='map' grows each forager's subtasks from its own first visits "
            f"(birth_scope 'visits'); got birth_scope={config.birth_scope!r}"
        )
    return dataclasses.replace(config, birth_scope="visits")


FLAT_KINDS = ("explore", "passive")
"""Forager kinds that read only the base layer: their libraries build no hierarchy."""


def make_foragers(
    kind: str,
    env: Any,
    seed: int,
    *,
    config: OnlineConfig | None = None,
    forager_config: ForagerConfig | None = None,
    library: str = "shared",
    agent_params: Mapping[str, Any] | None = None,
):
    """Foragers of one kind for every agent of ``env``, and their libraries.

    Args:
        kind: one of :data:`AGENT_KINDS`.
        env: a parallel env from :func:`make_env`.
        seed: root seed; each forager's generator comes from ``SeedSequence(seed).spawn``.
        config: the OnlineConfig of the LMDP foragers' libraries.
        forager_config: the ForagerConfig of every LMDP forager (default: the tuned defaults).
        library: "shared" (one library for all foragers), "independent" (one each),
            "newcomer-fresh" (all but the last forager share one; the last has its own) or
            "map" (one each, grown with ``birth_scope="visits"``, which replaces the default
            "library" scope; any other scope raises; in each library every other forager
            is a map-only member: the map is learned from everyone's experience, each
            forager's subtasks and hierarchy from its own first visits).
        agent_params: extra keyword arguments for the baseline constructors.

    Returns:
        (foragers, libraries): dicts keyed by agent; libraries map to None for baselines.
    """
    from shared_library import SharedTaskLibrary

    if kind not in AGENT_KINDS:
        raise ValueError(f"kind must be one of {AGENT_KINDS}; got {kind!r}")
    if library not in LIBRARY_MODES:
        raise ValueError(
            f"library must be 'shared', 'independent', 'newcomer-fresh' or 'map'; got {library!r}"
        )
    base = env.unwrapped
    agents = sorted(base.possible_agents)
    n_states = base.layout.n_states
    children = np.random.SeedSequence(int(seed)).spawn(len(agents))
    rngs = {a: np.random.default_rng(child) for a, child in zip(agents, children, strict=True)}
    params = dict(agent_params or {})
    foragers: dict[str, Any] = {}
    libraries: dict[str, Any] = {a: None for a in agents}
    if kind in ("online", "explore", "hier", "passive"):
        config = library_config(config or OnlineConfig(), library, kind)
        behaviour = ForagerConfig() if forager_config is None else forager_config
        if behaviour.hierarchy == "mixture" and kind in ("online", "hier"):
            config = dataclasses.replace(config, mixture_basis=True)  # Z_T, which it reads
        one = library in ("shared", "newcomer-fresh")
        shared = library_for(env, config) if one else None
        for a in agents:
            foragers[a] = HierarchicalForager(
                a, n_states, condition=kind, config=behaviour, rng=rngs[a]
            )
            if shared is not None and not (library == "newcomer-fresh" and a == agents[-1]):
                libraries[a] = shared
            else:
                own = SharedTaskLibrary(base.passive_dynamics(), base.layout.move_table, config)
                own.join(a)
                if library == "map":
                    for other in agents:
                        if other != a:
                            own.join(other, map_only=True)
                libraries[a] = own
    elif kind in Q_SETTINGS:
        settings = {**Q_SETTINGS[kind], **params}
        for a in agents:
            foragers[a] = QLearningForager(a, n_states, rng=rngs[a], **settings)
    elif kind == "random":
        for a in agents:
            foragers[a] = RandomWalker(a, n_states, rng=rngs[a])
    else:
        fraction = getattr(base, "reward_fraction", 0.5)
        for a in agents:
            foragers[a] = SweeperForager(a, base.layout, reward_fraction=fraction, rng=rngs[a])
    return foragers, libraries


@dataclass
class EpisodeResult:
    """Per-forager measurements of one run.

    Attributes:
        goals_at: agent -> goals at each checkpoint (same order as ``checkpoints``).
        first_goal: agent -> step of the first goal (None if none).
        distinct_states: agent -> states the forager entered.
        coverage_step: library id -> first step at which the library had seen every state.
        subtasks_created, subtasks_borrowed: agent -> layer-0 subtasks born from its experience,
            and subtasks born from others' experience whose region it entered.
        borrowed_share: agent -> the fraction of its visits (over the run) to states whose main
            layer-0 subtask at the end was born from another forager's experience (0 without a
            library or visits).
        checkpoints: the checkpoint steps.
        joined_at: agent -> step at which it joined (0 for everyone but newcomers).
        quality: agent -> per checkpoint, the layer-0 subtask quality of its library
            (:func:`mlmdp_marl.experiments.subtask_quality.library_quality`: region coherence,
            and room purity where the layout has rooms); empty unless asked for.
    """

    goals_at: dict[str, list[int]]
    first_goal: dict[str, int | None]
    distinct_states: dict[str, int]
    coverage_step: dict[int, int | None]
    subtasks_created: dict[str, int]
    subtasks_borrowed: dict[str, int]
    checkpoints: list[int]
    joined_at: dict[str, int]
    library_of: dict[str, int]
    borrowed_share: dict[str, float] = dataclasses.field(default_factory=dict)
    quality: dict[str, list[dict]] = dataclasses.field(default_factory=dict)


def play_foragers(
    env: Any,
    foragers: Mapping[str, Any],
    libraries: Mapping[str, Any],
    *,
    seed: int,
    steps: int,
    checkpoints: Sequence[int],
    join_at: Mapping[str, int] | None = None,
    subtask_quality: bool = False,
) -> EpisodeResult:
    """Run ``steps`` steps of ``env`` with ``foragers`` (reset with ``seed``).

    A forager listed in ``join_at`` stays put (action 0) and records nothing until that step;
    its goals and first-goal step count from then on (the newcomer experiment).
    ``subtask_quality``: also measure each library's layer-0 subtasks at every checkpoint
    (``EpisodeResult.quality``).

    Raises:
        ValueError: ``steps`` not an int >= 1 or above the env's ``max_cycles`` (the env
            truncates every forager then: make it with ``max_cycles >= steps``; it is not
            raised here), or a checkpoint outside ``1 .. steps``; before anything is run.
    """
    if isinstance(steps, (bool, np.bool_)) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"steps must be an int >= 1; got {steps!r}")
    max_cycles = getattr(getattr(env, "unwrapped", env), "max_cycles", None)
    if max_cycles is not None and steps > max_cycles:
        raise ValueError(
            f"steps must be at most the env's max_cycles ({max_cycles}), after which it "
            f"truncates every forager; got {steps} (make the env with max_cycles >= steps)"
        )
    marks = [int(c) for c in checkpoints]
    outside = [c for c in marks if not 0 < c <= steps]
    if outside:
        raise ValueError(f"checkpoints must lie in 1 .. steps ({steps}); got {sorted(outside)}")
    agents = sorted(foragers)
    join_at = {a: int((join_at or {}).get(a, 0)) for a in agents}
    n_states = env.unwrapped.layout.n_states
    visited = {a: np.zeros(n_states, dtype=bool) for a in agents}

    marks = {int(c) for c in checkpoints}
    quality: dict[str, list[dict]] = {a: [] for a in agents} if subtask_quality else {}
    if subtask_quality:
        from mlmdp_marl.experiments.subtask_quality import library_quality

        base = env.unwrapped
        passive = base.passive_dynamics()
        layout = base.layout
        rooms = np.array([layout.room_of(s) for s in range(n_states)], dtype=np.int64)
        rooms = rooms if layout.n_rooms else None

    def mark(step, observations, actions, rewards, observations_next, infos) -> None:
        for a in agents:
            if step > join_at[a] and a in observations_next:
                visited[a][observations_next[a]] = True
        if subtask_quality and step in marks:
            measured: dict[int, dict] = {}
            for a in agents:
                lib = libraries.get(a)
                if lib is None:
                    quality[a].append({})
                    continue
                if id(lib) not in measured:
                    measured[id(lib)] = library_quality(lib, passive, rooms)
                quality[a].append(measured[id(lib)])

    record = step_loop(
        env,
        foragers,
        libraries,
        seed=int(seed),
        steps=int(steps),
        join_at=join_at,
        after_step=mark,
        n_states=n_states,
    )
    checkpoints = sorted(c for c in marks if c <= record.steps)  # all, unless every agent ended
    goals_at = {
        a: np.searchsorted(record.goal_steps[a], checkpoints, side="right").tolist() for a in agents
    }
    first_goal = {
        a: (record.goal_steps[a][0] - join_at[a] if record.goal_steps[a] else None) for a in agents
    }
    coverage = record.coverage_step
    library_id = record.library_of
    created, borrowed = {}, {}
    share = dict.fromkeys(agents, 0.0)
    for a in agents:
        lib = libraries.get(a)
        if lib is None:
            created[a] = borrowed[a] = 0
            continue
        creators = lib.subtask_creators(0)
        users = lib.subtask_users()
        created[a] = sum(1 for c in creators if c == a)
        borrowed[a] = sum(1 for c, u in zip(creators, users, strict=False) if c != a and a in u)
        counts = getattr(foragers[a], "counts", None)
        visits = float(np.sum(counts)) if counts is not None else 0.0
        if creators and visits > 0:
            others = np.array([c != a for c in creators] + [False])  # [-1]: no subtask
            share[a] = float(np.dot(counts, others[lib.main_subtasks()]) / visits)
    return EpisodeResult(
        goals_at,
        first_goal,
        {a: int(v.sum()) for a, v in visited.items()},
        coverage,
        created,
        borrowed,
        checkpoints,
        join_at,
        library_id,
        share,
        quality,
    )
