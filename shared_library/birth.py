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
============== ============================== ======================= ========================

Layers above 0 always use the "library" count (every ``k^l`` subtasks of the layer below); the
library keeps those counters itself.

A new rule is one class implementing :class:`BirthRule` plus one entry in :data:`BIRTH_RULES`
(and its name in ``mlmdp_marl.online.BIRTH_SCOPES``, which ``OnlineConfig`` validates).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from mlmdp_marl.online import FactorPair, LayerModel, OnlineConfig, grow_factors

__all__ = [
    "BIRTH_RULES",
    "BirthRule",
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


# ----------------------------------------------------------------------------- the rules
class LibraryBirth:
    """ "library": every k^0 states new to the library, whoever found them, seeded on those
    states (rows ``[j k^0, (j + 1) k^0)`` of D in discovery order)."""

    name = "library"
    first_visits = False
    refined = True
    visit = staticmethod(_no_visits)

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
    """The rule of ``config.birth_scope``, or :class:`GivenRooms` when ``rooms`` are given."""
    if rooms is not None:
        return GivenRooms(config, n_states, rooms)
    try:
        rule = BIRTH_RULES[config.birth_scope]
    except KeyError:
        raise ValueError(
            f"birth_scope must be one of {sorted(BIRTH_RULES)}; got {config.birth_scope!r}"
        ) from None
    return rule(config, n_states)


def _lists(per_agent: dict[str, list[int]]) -> dict[str, list[int]]:
    return {agent: list(states) for agent, states in per_agent.items()}


def _parse_lists(entry: dict) -> dict[str, list[int]]:
    return {str(agent): [int(x) for x in states] for agent, states in entry.items()}
