"""Birth rules: which discoveries make a new layer-0 subtask, and how its factor column is seeded.

In "Incremental Hierarchical Reinforcement Learning with Multitask LMDPs" a layer-l subtask is
born every ``k^l`` states new to layer l, and the new column of ``D_l`` starts as the mean of
the others, boosted on the states whose discovery created it. With several foragers sharing
one library, "which k^0 discoveries" has several answers (``OnlineConfig.birth_scope``); each
answer is one class here behind the :class:`BirthRule` protocol:

============== ============================== ======================= ========================
birth_scope    a discovery is                 born when               seeded (boosted) on
============== ============================== ======================= ========================
"library"      a state new to the library     k^0 discoveries (all    those k^0 states (rows
                                              foragers together)      in discovery order)
"creator"      a state new to the library     as "library"            the creator's last k^0
                                                                      discoveries
"creator_block" a state new to the library    as "library"            the creator's
                                                                      discoveries of the block
"forager"      a state new to the library     a forager's own k^0     those k^0 states
                                              discoveries
"visits"       a forager's first visit of a   a forager's own k^0     those k^0 states
               state (new to the library or
               not)
given rooms    as its birth_scope's           a state of a room not   not seeded: D is the room
(subtask_rooms)                               seen before             membership, never refined
community      as its birth_scope's           a build finds a new     on the community
cells                                         community of the known  (``subtask_partition``)
(subtask_                                     map
partition=
"communities")
============== ============================== ======================= ========================

Layers above 0 always use the "library" count (every ``k^l`` subtasks of the layer below); the
library keeps those counters itself.

A new rule is one class implementing :class:`BirthRule` plus one entry in :data:`BIRTH_RULES`
(and its name in ``mlmdp_marl.online.BIRTH_SCOPES``, which ``OnlineConfig`` validates).
:func:`make_birth_rule` is the one place that chooses a library's rule.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp

from mlmdp_marl.online import FactorPair, LayerModel, OnlineConfig, grow_factors
from shared_library import partition

__all__ = [
    "BIRTH_RULES",
    "BirthRule",
    "CommunityCells",
    "CreatorBirth",
    "CreatorBlockBirth",
    "ForagerBirth",
    "GivenRooms",
    "LibraryBirth",
    "VisitsBirth",
    "make_birth_rule",
]

_NO_STATES: tuple[int, ...] = ()


@runtime_checkable
class BirthRule(Protocol):
    """How layer-0 subtasks are born and seeded (one ``birth_scope``).

    Attributes:
        name: the ``birth_scope`` value (``"rooms"`` for given rooms).
        first_visits: True if a discovery is a forager's first visit of a state rather than a
            state new to the library. Then (a) :meth:`visit` reports the discoveries and states
            new to the library are not discoveries themselves, (b) subtasks can be born on
            states the model already has, so the library grows the factors without a base
            rebuild, and (c) map-only members may join (the states they teach become
            discoveries of the foragers that visit them later).
        refined: False if the layer-0 factors are fixed (not refined by the NMF).
        count: discoveries towards the next birth under a library-wide count (checkpointed as
            the first entry of "genesis_counter"); 0 for rules that count per forager.
    """

    name: str
    first_visits: bool
    refined: bool
    count: int

    def visit(self, agent: str, state: int, state_next: int) -> Sequence[int]:
        """The states of one record of ``agent`` that it visits for the first time, in order
        (only called when ``first_visits``); marks them visited."""
        ...

    def discover(self, agent: str, state: int) -> bool:
        """``agent`` discovered ``state``; True if that completes a new layer-0 subtask."""
        ...

    def births_at_build(
        self, known_map: Callable[[], KnownMap], born: int, members: Sequence[str]
    ) -> list[str]:
        """The layer-0 subtasks born at a build of the library's layers, as the member credited
        with each (empty for the rules whose births :meth:`discover` reports).

        Args:
            known_map: returns the known map's graph (CSR, in layer-0 order) and each node's
                state id; called only by rules that read it.
            born: layer-0 subtasks born so far.
            members: the library's full members, sorted.
        """
        ...

    def grow(self, factors: FactorPair | None, model: LayerModel, n_subtasks: int) -> FactorPair:
        """Layer-0 factors grown to ``model``'s interior states (rows of D in ``model.states``
        order) and ``n_subtasks`` columns, the new columns seeded on their birth states."""
        ...

    def to_state(self) -> dict:
        """The rule's checkpoint entries (JSON values, keyed by header field)."""
        ...

    def load_state(self, header: dict) -> None:
        """Restore :meth:`to_state`'s entries from a checkpoint header; raises TypeError or
        ValueError on malformed entries."""
        ...


KnownMap = tuple[sp.csr_array, np.ndarray]
"""The known map at a build: its graph (CSR, layer-0 order) and each node's state id."""


# ----------------------------------------------------------------------------- helpers
def _local_rows(model: LayerModel, n_states: int, blocks: list[list[int]]) -> list[np.ndarray]:
    """The birth blocks (global states) as rows of layer 0 (-1 for states not modelled)."""
    local = np.full(n_states, -1, dtype=np.int64)
    local[model.states] = np.arange(model.n_interior)
    return [local[block] for block in blocks]


class _FirstVisits:
    """Per forager, the states it has visited (a bytearray each: the cheapest lookup)."""

    def __init__(self, n_states: int) -> None:
        self.n_states = n_states
        self.visited: dict[str, bytearray] = {}

    def visit(self, agent: str, state: int, state_next: int) -> Sequence[int]:
        visited = self.visited.get(agent)
        if visited is None:
            visited = self.visited[agent] = bytearray(self.n_states)
        if visited[state] and visited[state_next]:
            return _NO_STATES
        found = []
        for s in (state, state_next):
            if not visited[s]:
                visited[s] = 1
                found.append(s)
        return found

    def to_state(self) -> dict:
        return {
            "visited": {
                agent: np.flatnonzero(np.frombuffer(seen, dtype=np.uint8)).tolist()
                for agent, seen in self.visited.items()
            }
        }

    def load_state(self, header: dict) -> None:
        visited = header.get("visited", {})  # validated by the store
        self.visited = {}
        for agent, states in visited.items():
            seen = self.visited[agent] = bytearray(self.n_states)
            for state in states:
                seen[state] = 1


def _no_visits(agent: str, state: int, state_next: int) -> Sequence[int]:
    raise RuntimeError("this birth rule counts states new to the library, not first visits")


def _none_at_build(
    known_map: Callable[[], KnownMap], born: int, members: Sequence[str]
) -> list[str]:
    return []  # births by count: :meth:`BirthRule.discover` reports them


# ----------------------------------------------------------------------------- the rules
class LibraryBirth:
    """ "library": every k^0 states new to the library, whoever found them, seeded on those
    states (rows ``[j k^0, (j + 1) k^0)`` of D in discovery order)."""

    name = "library"
    first_visits = False
    refined = True
    visit = staticmethod(_no_visits)
    births_at_build = staticmethod(_none_at_build)

    def __init__(self, config: OnlineConfig, n_states: int) -> None:
        self.k = config.genesis_factors[0] if config.genesis_factors else 0  # 0: flat library
        self.boost = config.birth_boost
        self.n_states = n_states
        self.count = 0

    def discover(self, agent: str, state: int) -> bool:
        self.count += 1
        return self._completes()

    def _completes(self) -> bool:
        if self.count >= self.k:
            self.count = 0
            return True
        return False

    def grow(self, factors: FactorPair | None, model: LayerModel, n_subtasks: int) -> FactorPair:
        return grow_factors(
            factors, model.n_interior, n_subtasks, birth_block=self.k, boost=self.boost
        )

    def to_state(self) -> dict:
        return {}

    def load_state(self, header: dict) -> None:
        pass


class _BlockBirth(LibraryBirth):
    """A rule that seeds each subtask on a recorded block of states (``birth_states``)."""

    def __init__(self, config: OnlineConfig, n_states: int) -> None:
        super().__init__(config, n_states)
        self.birth_states: list[list[int]] = []  # per layer-0 subtask, its birth states

    def grow(self, factors: FactorPair | None, model: LayerModel, n_subtasks: int) -> FactorPair:
        return grow_factors(
            factors,
            model.n_interior,
            n_subtasks,
            boost=self.boost,
            birth_rows=_local_rows(model, self.n_states, self.birth_states),
        )

    def to_state(self) -> dict:
        return {"birth_states": [list(block) for block in self.birth_states]}

    def load_state(self, header: dict) -> None:
        self.birth_states = [[int(x) for x in block] for block in header.get("birth_states", [])]


class CreatorBirth(_BlockBirth):
    """ "creator": born as with "library", seeded on the last k^0 discoveries of its creator
    (the forager whose discovery completed the k^0)."""

    name = "creator"

    def __init__(self, config: OnlineConfig, n_states: int) -> None:
        super().__init__(config, n_states)
        self.recent: dict[str, list[int]] = {}  # per forager, its last k^0 discoveries

    def discover(self, agent: str, state: int) -> bool:
        recent = self.recent.setdefault(agent, [])
        recent.append(state)
        del recent[: -self.k]
        self.count += 1
        born = self._completes()
        if born:
            self.birth_states.append(list(recent))
        return born

    def to_state(self) -> dict:
        return {**super().to_state(), "forager_new": _lists(self.recent)}

    def load_state(self, header: dict) -> None:
        super().load_state(header)
        self.recent = _parse_lists(header.get("forager_new", {}))


class CreatorBlockBirth(_BlockBirth):
    """ "creator_block": born as with "library", seeded on its creator's discoveries among the
    k^0 of the block."""

    name = "creator_block"

    def __init__(self, config: OnlineConfig, n_states: int) -> None:
        super().__init__(config, n_states)
        self.block: list[tuple[int, str]] = []  # the block so far: (state, forager)

    def discover(self, agent: str, state: int) -> bool:
        self.block.append((state, agent))
        self.count += 1
        born = self._completes()
        if born:
            self.birth_states.append([s for s, a in self.block if a == agent])
            self.block = []
        return born

    def to_state(self) -> dict:
        return {**super().to_state(), "block_found": [[s, a] for s, a in self.block]}

    def load_state(self, header: dict) -> None:
        super().load_state(header)
        self.block = [(int(x), str(a)) for x, a in header.get("block_found", [])]


class ForagerBirth(_BlockBirth):
    """ "forager": every k^0 discoveries of one forager (states new to the library) make its
    subtask, seeded on them."""

    name = "forager"

    def __init__(self, config: OnlineConfig, n_states: int) -> None:
        super().__init__(config, n_states)
        self.found: dict[str, list[int]] = {}  # per forager, its discoveries since its last birth

    def discover(self, agent: str, state: int) -> bool:
        found = self.found.setdefault(agent, [])
        found.append(state)
        if len(found) < self.k:
            return False
        self.birth_states.append(found)
        self.found[agent] = []
        return True

    def to_state(self) -> dict:
        return {**super().to_state(), "forager_new": _lists(self.found)}

    def load_state(self, header: dict) -> None:
        super().load_state(header)
        self.found = _parse_lists(header.get("forager_new", {}))


class VisitsBirth(ForagerBirth):
    """ "visits": as "forager", but a discovery is a forager's first visit of a state, known to
    the library or not (each forager grows subtasks of the places it has been)."""

    name = "visits"
    first_visits = True

    def __init__(self, config: OnlineConfig, n_states: int) -> None:
        super().__init__(config, n_states)
        self._visits = _FirstVisits(n_states)
        self.visit = self._visits.visit

    def to_state(self) -> dict:
        return {**super().to_state(), **self._visits.to_state()}

    def load_state(self, header: dict) -> None:
        super().load_state(header)
        self._visits.load_state(header)


class GivenRooms:
    """Given rooms (``subtask_rooms``): a layer-0 subtask is born when a state of a room not
    seen before is discovered (a discovery as under ``config.birth_scope``); D is the room
    membership of the modelled states and W = D^T, never refined by the NMF (the "NMF versus
    given rooms" ablation).

    Args:
        rooms: int64 array (n_states,) of room labels >= 0 (validated by the library).
        config: its ``birth_scope`` says what a discovery is ("visits": first visits).
    """

    name = "rooms"
    refined = False
    births_at_build = staticmethod(_none_at_build)

    def __init__(self, config: OnlineConfig, n_states: int, rooms: np.ndarray) -> None:
        self.rooms = rooms
        self.order: list[int] = []  # room labels in birth order
        self._born: set[int] = set()  # the same, for the per-state lookup
        self.count = 0
        self.first_visits = config.birth_scope == "visits"
        self._visits = _FirstVisits(n_states) if self.first_visits else None
        self.visit = self._visits.visit if self._visits is not None else _no_visits

    def discover(self, agent: str, state: int) -> bool:
        label = int(self.rooms[state])
        if label in self._born:
            return False
        self._born.add(label)
        self.order.append(label)
        return True

    def grow(self, factors: FactorPair | None, model: LayerModel, n_subtasks: int) -> FactorPair:
        column = np.full(int(self.rooms.max()) + 1, -1, dtype=np.int64)
        column[np.array(self.order, dtype=np.int64)] = np.arange(len(self.order))
        D = np.zeros((model.n_interior, len(self.order)))
        D[np.arange(model.n_interior), column[self.rooms[model.states]]] = 1.0
        return FactorPair(D, D.T.copy())

    def to_state(self) -> dict:
        visits = self._visits.to_state() if self._visits is not None else {}
        return {"room_order": list(self.order), **visits}

    def load_state(self, header: dict) -> None:
        self.order = [int(label) for label in header.get("room_order", [])]
        self._born = set(self.order)
        if self._visits is not None:
            self._visits.load_state(header)


class CommunityCells:
    """Community cells (``subtask_partition="communities"``): one layer-0 subtask for each
    community of the known map (:func:`partition.community_labels`, a constant Potts model),
    born at the build that finds it. How many subtasks there are is a function of the known
    map, not of who found which state first. ``scope`` (the rule of ``birth_scope``) still says
    what a discovery is (first visits or states new to the library); its own counts are not
    kept.

    Credit (analytics only: ``subtask_creators``, borrowed shares): each state's first finder
    is recorded; the subtasks born at a build are the communities discovered last (ordered by
    their first-found state), each credited to the member who found most of its states (ties:
    the first in sorted order; the first member where no member found any).

    Subtasks are never unborn: when communities merge as the map grows, the partition of
    the factors cuts the largest cells to keep one cell per subtask
    (:func:`partition.community_partition`, which reads :attr:`labels`).
    """

    refined = True

    def __init__(self, scope: BirthRule, resolution: float, n_states: int) -> None:
        self.scope = scope
        self.name = scope.name
        self.first_visits = scope.first_visits
        self.visit = scope.visit
        self.resolution = resolution
        self.count = 0  # births come from the map, not from a count
        self.n_states = n_states
        self.finders: list[str] = []  # the finders' names, in order of their first discovery
        self._rank = np.full(n_states, -1, dtype=np.int64)  # per state, its discovery rank
        self._finder = np.full(n_states, -1, dtype=np.int64)  # per state, index in finders
        self._found = 0
        self._cache: tuple[tuple, np.ndarray] | None = None  # (graph key, communities)

    @property
    def labels(self) -> np.ndarray | None:
        """The communities of the last build's known map, (n_0,) in layer-0 order, or None."""
        return self._cache[1] if self._cache is not None else None

    def discover(self, agent: str, state: int) -> bool:
        if self._rank[state] < 0:  # first finder only (first visits may repeat a state)
            if agent not in self.finders:
                self.finders.append(agent)
            self._rank[state] = self._found
            self._finder[state] = self.finders.index(agent)
            self._found += 1
        return False

    def births_at_build(
        self, known_map: Callable[[], KnownMap], born: int, members: Sequence[str]
    ) -> list[str]:
        graph, ids = known_map()
        key = (ids.tobytes(), graph.indptr.tobytes(), graph.indices.tobytes())
        if self._cache is None or self._cache[0] != key:
            self._cache = (key, partition.community_labels(graph, ids, self.resolution))
        labels = self._cache[1]
        count = int(labels.max()) + 1 if labels.size else 0
        if count <= born or not members:
            return []  # no new community, or only map-only members (whose records make none)
        rank = self._rank[ids]
        first = np.full(count, np.iinfo(np.int64).max, dtype=np.int64)
        np.minimum.at(first, labels[rank >= 0], rank[rank >= 0])
        order = np.lexsort((np.arange(count), first))  # by first discovery, then label
        finder = self._finder[ids]
        index = {name: i for i, name in enumerate(self.finders)}
        credits = []
        for community in order[born:]:
            found = finder[(labels == community) & (finder >= 0)]
            tally = np.bincount(found, minlength=len(self.finders))
            scores = [tally[index[m]] if m in index else 0 for m in members]
            best = int(np.argmax(scores))  # the first of the sorted members on a tie
            credits.append(members[best])
        return credits

    def grow(self, factors: FactorPair | None, model: LayerModel, n_subtasks: int) -> FactorPair:
        raise RuntimeError("community cells are seeded by the library's partition of the map")

    def to_state(self) -> dict:
        found = np.flatnonzero(self._rank >= 0)
        found = found[np.argsort(self._rank[found])]
        pairs = [[int(state), self.finders[self._finder[state]]] for state in found]
        return {**self.scope.to_state(), "cell_found": pairs}

    def load_state(self, header: dict) -> None:
        self.scope.load_state(header)
        self.finders = []
        self._rank[:] = -1
        self._finder[:] = -1
        self._found = 0
        for state, agent in header.get("cell_found", []):  # validated by the store
            self.discover(agent, int(state))


# ----------------------------------------------------------------------------- registry
BIRTH_RULES: dict[str, type] = {
    "library": LibraryBirth,
    "creator": CreatorBirth,
    "creator_block": CreatorBlockBirth,
    "forager": ForagerBirth,
    "visits": VisitsBirth,
}
"""birth_scope -> rule class (constructed as ``cls(config, n_states)``)."""


def make_birth_rule(
    config: OnlineConfig, n_states: int, rooms: np.ndarray | None = None
) -> BirthRule:
    """A library's layer-0 birth rule: :class:`GivenRooms` when ``rooms`` are given, else
    :class:`CommunityCells` over the rule of ``config.birth_scope`` when
    ``config.subtask_partition`` is "communities", else the rule of ``config.birth_scope``."""
    if rooms is not None:
        return GivenRooms(config, n_states, rooms)
    try:
        rule = BIRTH_RULES[config.birth_scope]
    except KeyError:
        raise ValueError(
            f"birth_scope must be one of {sorted(BIRTH_RULES)}; got {config.birth_scope!r}"
        ) from None
    scope = rule(config, n_states)
    if config.subtask_partition == "communities":
        return CommunityCells(scope, config.partition_resolution, n_states)
    return scope


def _lists(per_agent: dict[str, list[int]]) -> dict[str, list[int]]:
    return {agent: list(states) for agent, states in per_agent.items()}


def _parse_lists(entry: dict) -> dict[str, list[int]]:
    return {str(agent): [int(x) for x in states] for agent, states in entry.items()}
