"""How good are a library's layer-0 subtasks? One measure without ground truth, one with rooms.

* :func:`region_coherence` (no ground truth): for subtask t, the share of its factor mass
  ``D[:, t]`` that lies in the largest connected piece, on the known graph, of its *region* (the
  states whose main subtask, the argmax of their row of D, is t). A subtask that is one compact
  place scores 1; one whose mass is spread thin over the map (much of it in other subtasks'
  regions) or whose region is scattered into several pieces scores less.
* :func:`room_purity` (rooms known): the share of its factor mass in its dominant room (doors
  belong to no room), as in ``docs/scripts/online_subtask_purity.py``.

:func:`library_quality` gives both for a :class:`shared_library.SharedTaskLibrary`.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

__all__ = ["library_quality", "region_coherence", "room_purity"]


def _columns(D: np.ndarray) -> np.ndarray:
    D = np.asarray(D, dtype=np.float64)
    if D.ndim != 2 or (D.size and D.min() < 0):
        raise ValueError(f"D must be a non-negative 2-D array; got shape {D.shape}")
    return D / np.maximum(D.sum(axis=0, keepdims=True), 1e-300)


def region_coherence(D: np.ndarray, graph: object) -> np.ndarray:
    """Per subtask (column of ``D``, rows = the graph's nodes), the share of its mass in the
    largest connected piece of its region on ``graph`` (shape (n_subtasks,); 0 for a subtask
    that is no state's main subtask).

    Args:
        D: non-negative factor, shape (n, k).
        graph: (n, n) adjacency (any non-zero entry is an edge; direction ignored).
    """
    mass = _columns(D)
    n, k = mass.shape
    adjacency = sp.csr_array(graph)
    if adjacency.shape != (n, n):
        raise ValueError(f"graph must be ({n}, {n}); got {adjacency.shape}")
    labels = np.argmax(np.asarray(D, dtype=np.float64), axis=1) if k else None
    out = np.zeros(k)
    if not k or not n:
        return out
    coo = sp.coo_array(adjacency)
    same = labels[coo.row] == labels[coo.col]  # edges inside a region
    inside = sp.csr_array((np.ones(int(same.sum())), (coo.row[same], coo.col[same])), shape=(n, n))
    _, piece = connected_components(inside, directed=False)
    for t in range(k):
        members = np.flatnonzero(labels == t)
        if not members.size:
            continue
        per_piece = np.bincount(piece[members], weights=mass[members, t])
        out[t] = per_piece.max()
    return out


def room_purity(D: np.ndarray, rooms: np.ndarray) -> np.ndarray:
    """Per subtask, the share of its factor mass in its dominant room (``rooms``: room label
    of each row, -1 for states in no room), shape (n_subtasks,)."""
    mass = _columns(D)
    rooms = np.asarray(rooms, dtype=np.int64)
    if rooms.shape != (mass.shape[0],):
        raise ValueError(f"rooms must have shape ({mass.shape[0]},); got {rooms.shape}")
    if not mass.shape[1]:
        return np.zeros(0)
    n_rooms = int(rooms.max()) + 1 if rooms.size and rooms.max() >= 0 else 0
    if n_rooms == 0:
        return np.zeros(mass.shape[1])
    per_room = np.zeros((n_rooms, mass.shape[1]))
    keep = rooms >= 0
    np.add.at(per_room, rooms[keep], mass[keep])
    return per_room.max(axis=0)


def library_quality(library, passive_dynamics: object, rooms: np.ndarray | None = None) -> dict:
    """Mean region coherence (and room purity, with ``rooms``: a room label per base state,
    -1 for doors) of a library's layer-0 subtasks; NaN when it has none yet.

    Returns:
        {"n_subtasks", "coherence", "coherence_min", "purity", "purity_min"} (purity keys only
        with ``rooms``).
    """
    from shared_library.partition import known_graph

    view = library.view()
    out: dict = {"n_subtasks": 0, "coherence": float("nan"), "coherence_min": float("nan")}
    if rooms is not None:
        out.update(purity=float("nan"), purity_min=float("nan"))
    if not view.factors or not view.factors[0].n_subtasks:
        return out
    D = view.factors[0].subtask_factor
    states = np.asarray(view.layers[0].states)
    coherence = region_coherence(D, known_graph(passive_dynamics, states))
    out.update(
        n_subtasks=int(D.shape[1]),
        coherence=float(coherence.mean()),
        coherence_min=float(coherence.min()),
    )
    if rooms is not None:
        purity = room_purity(D, np.asarray(rooms)[states])
        out.update(purity=float(purity.mean()), purity_min=float(purity.min()))
    return out
