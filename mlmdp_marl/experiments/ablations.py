"""Ablations of the online agent that change what its library knows (issue 5).

``reveal_map`` turns "map learned online" into "map known": before the first step, a
cartographer forager records every state of the layout into the library, in breadth-first order
from the start, ``k^0`` states (one subtask genesis) at a time, and after each batch the library
is committed until it has rebuilt its model and refined its factors once. Revealing the map in
one batch would not do: subtasks born at the same instant start from identical factor columns
(the growth rule of docs/algorithm.md, section 6.3), and the multiplicative updates keep
identical columns identical, so the hierarchy would stay degenerate. The forager's own visit
counts stay empty (the cartographer's counts are its own under ``count_scope="agent"``).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import scipy.sparse as sp

from mlmdp_marl.experience import Experience
from mlmdp_marl.online import FactorPair, LayerModel

__all__ = ["CARTOGRAPHER", "reveal_map", "room_labels", "room_support"]

CARTOGRAPHER = "cartographer"


def reveal_map(library: Any, layout: Any) -> int:
    """Record every state of ``layout`` into ``library`` and commit until it is modelled.

    Args:
        library: a :class:`shared_library.SharedTaskLibrary` with no experience yet.
        layout: the environment's layout (``move_table`` of shape (n_states, n_actions) and
            ``start_states``).

    Returns:
        the library version after the map is modelled.
    """
    moves = np.asarray(layout.move_table)
    if library.n_seen:
        raise ValueError(f"reveal_map needs an empty library; it has seen {library.n_seen} states")
    if moves.shape[0] != library.n_states:
        raise ValueError(
            f"layout has {moves.shape[0]} states; the library models {library.n_states}"
        )
    start = int(layout.start_states[0])
    order, seen, queue = [], {start}, deque([start])
    while queue:
        state = queue.popleft()
        order.append(state)
        for target in moves[state]:
            target = int(target)
            if target not in seen:
                seen.add(target)
                queue.append(target)
    library.join(CARTOGRAPHER)
    config = library.config
    batch = int(config.genesis_factors[0]) if config.genesis_factors else len(order)
    settle = config.refresh_interval + config.nmf_interval  # a rebuild, then a refinement
    version = library.version
    for first in range(0, len(order), batch):
        for state in order[first : first + batch]:
            library.record(CARTOGRAPHER, Experience(state, state))
        for _ in range(settle):
            version = library.commit()
    return version


def room_labels(layout: Any) -> np.ndarray:
    """Room label per state for ``subtask_rooms``, shape (n_states,): doors join a neighbour room.

    Each door takes the room of its left neighbour if that is a room ("each door
    counted in the room on its left"), else of its first neighbour in a room (breadth-first
    for doors next to doors).
    """
    rooms = np.array(layout.room_labels, dtype=np.int64)
    grid = np.asarray(layout.state_grid)
    moves = np.asarray(layout.move_table)
    pending = np.flatnonzero(rooms < 0).tolist()
    while pending:
        left = []
        for state in pending:
            row, col = layout.cell_of(state)
            candidates = [int(grid[row, col - 1])] if col > 0 else []
            candidates += [int(t) for t in moves[state] if int(t) != state]
            labels = [int(rooms[c]) for c in candidates if c >= 0 and rooms[c] >= 0]
            if labels:
                rooms[state] = labels[0]
            else:
                left.append(state)
        if len(left) == len(pending):
            raise ValueError(f"states {left[:5]} are in no room and next to no room")
        pending = left
    return rooms


def given_rooms_library(env: Any, config: Any, agent: str) -> Any:
    """A library of its own for ``agent`` whose layer-0 subtasks are the rooms of ``env``'s
    layout (:func:`room_labels`; the "given rooms" ablation), with library settings ``config``."""
    from shared_library import SharedTaskLibrary

    base = env.unwrapped
    return SharedTaskLibrary(
        base.passive_dynamics(),
        base.layout.move_table,
        config,
        agents=[agent],
        subtask_rooms=room_labels(base.layout),
    )


def room_support(factors: FactorPair, model: LayerModel, rooms: np.ndarray) -> FactorPair:
    """The diagnostic room cut of docs/issue14.md (it reads the env's rooms, which a learner
    does not have): each column of D (n, k) cut to its main room (the room holding most of its
    mass) and the rooms next to it; a row left all 0 keeps its entries.

    Args:
        factors: layer-0 factors of ``model``; model: the base layer model.
        rooms: (n_states,) the room of every global state (:func:`room_labels`).

    Use it as a library's factor filter:
    ``library.add_factor_filter(lambda f, m: room_support(f, m, room_labels(layout)))``.
    """
    D = np.array(factors.subtask_factor, dtype=np.float64)
    n, k = D.shape
    if k == 0 or n == 0:
        return factors
    labels = np.asarray(rooms)[model.states]
    n_rooms = int(labels.max()) + 1
    graph = sp.coo_array(model.interior_dynamics)
    near = np.eye(n_rooms, dtype=bool)
    near[labels[graph.row], labels[graph.col]] = True
    near |= near.T
    onehot = sp.csr_array((np.ones(n), (labels, np.arange(n))), shape=(n_rooms, n))
    mass = onehot @ D
    main = mass.argmax(axis=0)
    keep = near[main][:, labels].T  # (n, k): state's room next to column's main room
    cut = np.where(keep, D, 0.0)
    empty = ~np.any(cut > 0, axis=1)
    cut[empty] = D[empty]
    return FactorPair(cut, factors.mixing_factor)
