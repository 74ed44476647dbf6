"""What a forager reads of the base layer at one state: copy-basis rows and next-state tables.

A forager's policy at state s needs z only at s's next states (and, when it recomposes, at s
itself), so the base layer's copy basis Z (n x n) is never formed: its rows are solved on
demand from the layer's factorisation and kept on the layer model, shared by every forager
that reads it (a model never changes, so neither do its rows). Row s of
``Z = (I - M R / (1 + eps))^{-1} diag(m eps / (1 + eps))`` is one transposed solve,

    Z[s, :] = ( A^{-T} e_s ) * b,     A = I - diag(m / (1 + eps)) R,   b = m eps / (1 + eps),

with entries below ``ROW_FLOOR`` stored as 0 (they only ever meet weights >= exp(-80) of the
forager's own desirability, so dropping them changes z by less than 1e-170 of it, and keeps
the products out of the slow subnormal range). Layers with a dense copy basis (the higher
layers) give their rows directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ROW_FLOOR", "BasisRows", "StateTable", "basis_rows", "state_table"]

ROW_FLOOR = 1e-170
"""Copy-basis entries below this are stored as 0."""


class BasisRows:
    """The copy-basis rows of one layer model solved so far: ``store[slot(s)] = Z[s, :]``.

    ``store`` has shape (capacity, n) and grows by doubling; ``slots`` maps a local state to
    its row. Only :meth:`slots_of` writes, and only rows never seen before. With
    ``columns=True`` the same for the columns, ``store[slot(j)] = Z[:, j]`` (column j of
    ``A^{-1} diag(b)`` is ``A^{-1} e_j b_j``: one solve).
    """

    def __init__(self, model: object, *, columns: bool = False) -> None:
        self.model = model
        self.columns = columns
        n = model.n_interior
        self.store = np.zeros((max(8, min(n, 64)), n))
        self._slot = np.full(n, -1, dtype=np.int64)
        self._used = 0

    def slots_of(self, local_states: np.ndarray) -> np.ndarray:
        """The store rows of ``local_states`` (all >= 0), solving the missing ones in one go."""
        local_states = np.asarray(local_states, dtype=np.int64)
        slots = self._slot[local_states]
        if (slots >= 0).all():
            return slots
        missing = np.unique(local_states[slots < 0])
        rows = self._solve(missing)
        need = self._used + missing.size
        if need > self.store.shape[0]:
            grown = np.zeros((max(need, 2 * self.store.shape[0]), self.store.shape[1]))
            grown[: self._used] = self.store[: self._used]
            self.store = grown
        self.store[self._used : need] = rows
        self._slot[missing] = np.arange(self._used, need)
        self._used = need
        return self._slot[local_states]

    def _solve(self, local_states: np.ndarray) -> np.ndarray:
        model = self.model
        if model.copy_basis is not None:
            basis = np.asarray(model.copy_basis)
            return basis[:, local_states].T if self.columns else basis[local_states]
        n = model.n_interior
        unit = np.zeros((n, local_states.size))
        unit[local_states, np.arange(local_states.size)] = 1.0
        eps = model.boundary_mass
        b = model.exponentiated_reward * (eps / (1.0 + eps))
        if self.columns:
            rows = model.lu.solve(unit).T * b[local_states, None]
        else:
            rows = model.lu.solve(unit, trans="T").T * b[None, :]
        return np.where(rows < ROW_FLOOR, 0.0, np.maximum(rows, 0.0))

    def rows(self, local_states: np.ndarray) -> np.ndarray:
        """Z[local_states, :], shape (len(local_states), n) (a copy)."""
        slots = self.slots_of(local_states)  # first: it may grow (replace) the store
        return self.store[slots]


def basis_rows(model: object, *, columns: bool = False) -> BasisRows:
    """The :class:`BasisRows` of ``model`` (its columns with ``columns``), created on first use
    and kept on the model."""
    key = "basis_columns" if columns else "basis_rows"
    rows = model._cache.get(key)
    if rows is None:
        rows = model._cache[key] = BasisRows(model, columns=columns)
    return rows


@dataclass(frozen=True)
class StateTable:
    """The next states of one base state under one base model.

    Attributes:
        targets: (r,) global next states; probs: (r,) their passive probabilities;
        actions: an action reaching each (Python ints).
        slots: (r,) rows of the modelled next states in the model's :class:`BasisRows`
            store, -1 for the frontier; local: (r,) their local indices (-1 likewise);
        frontier: (r,) z_frontier at the next states (0 for the frontier itself).
        here: the state's own local index (-1: not modelled).
        slot: the state's own row in the :class:`BasisRows` store (-1: not modelled).
    """

    targets: np.ndarray
    probs: np.ndarray
    actions: tuple
    slots: np.ndarray
    local: np.ndarray
    frontier: np.ndarray
    here: int
    slot: int


def state_table(view: object, state: int) -> StateTable:
    """The :class:`StateTable` of ``state`` at ``view`` (cached on the base model)."""
    layers = view.layers
    cache = layers[0]._cache.setdefault("state_tables", {}) if layers else None
    table = cache.get(state) if cache is not None else None
    if table is None:
        targets = view.neighbours[state]
        local = np.asarray(view.local_index[targets])
        here = int(view.local_index[state])
        slots = np.full(targets.size, -1, dtype=np.int64)
        frontier = np.zeros(targets.size)
        slot = -1
        modelled = local >= 0
        if layers and (here >= 0 or modelled.any()):
            # the next states' rows and the state's own (read when recomposing) in one solve
            wanted = np.append(local[modelled], here) if here >= 0 else local[modelled]
            found = basis_rows(layers[0]).slots_of(wanted)
            slots[modelled] = found[: int(modelled.sum())]
            slot = int(found[-1]) if here >= 0 else -1
            frontier[modelled] = layers[0].frontier_desirability[local[modelled]]
        table = StateTable(
            targets,
            np.ascontiguousarray(view.neighbour_probs[state], dtype=np.float64),
            tuple(int(a) for a in view.neighbour_actions[state]),
            slots,
            np.ascontiguousarray(local, dtype=np.int64),
            frontier,
            here,
            slot,
        )
        if cache is not None:
            cache[state] = table
    return table
