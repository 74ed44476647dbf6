"""Provenance: who created each subtask and who used it (analytics, not learning state).

Nothing here feeds back into the model: the factors, layers and versions of a library are the
same with or without it. The library tells it three things: a subtask was born (:meth:`born`),
a forager visited a state (:meth:`visit`), and the layer-0 factors were rebuilt
(:meth:`set_main`, which decides each state's main subtask for the visits that follow).
"""

from __future__ import annotations

import numpy as np

from mlmdp_marl.online import FactorPair, LayerModel
from mlmdp_marl.readonly import read_only

__all__ = ["Provenance"]


class Provenance:
    """Creators per layer, users per layer-0 subtask, and each state's main layer-0 subtask.

    Args:
        n_states: n, the environment's states.
        n_genesis_layers: layers that have subtasks (``config.n_layers - 1``).
    """

    def __init__(self, n_states: int, n_genesis_layers: int) -> None:
        self.n_states = n_states
        self.creators: list[list[str]] = [[] for _ in range(n_genesis_layers)]
        self.users: list[set[str]] = []  # per layer-0 subtask
        # per global state, the layer-0 subtask of its largest D entry (-1: none or unmodelled)
        self._main: list[int] | None = None

    # ----------------------------------------------------------------- updates
    def born(self, layer: int, agent: str) -> None:
        """A subtask of ``layer`` was born from ``agent``'s experience (its first user)."""
        self.creators[layer].append(agent)
        if layer == 0:
            self.users.append({agent})

    def visit(self, agent: str, state: int) -> None:
        """``agent`` visited ``state``: it uses the state's main subtask, if any."""
        main = self._main
        if main is not None:
            subtask = main[state]
            if subtask >= 0:
                self.users[subtask].add(agent)

    def set_main(self, model: LayerModel, factors: FactorPair | None) -> None:
        """After a build: each modelled state's main subtask is the argmax of its row of D
        (shape (n_0, k_0), rows in ``model.states`` order); -1 where the row is all zero."""
        self._main = None
        if factors is not None and factors.n_subtasks:
            D = factors.subtask_factor
            local = np.argmax(D, axis=1)
            local[~(D.max(axis=1) > 0)] = -1
            main = np.full(self.n_states, -1, dtype=np.int64)
            main[model.states] = local
            self._main = main.tolist()

    # ----------------------------------------------------------------- reads
    def subtask_creators(self, layer: int = 0) -> tuple[str, ...]:
        """The forager whose experience triggered each subtask's genesis, in birth order (none
        at a layer without subtasks)."""
        return tuple(self.creators[layer]) if layer < len(self.creators) else ()

    def subtask_users(self) -> tuple[frozenset[str], ...]:
        """For each layer-0 subtask, the foragers that have been inside its region."""
        return tuple(frozenset(u) for u in self.users)

    def main_subtasks(self) -> np.ndarray:
        """Per state, the layer-0 subtask of its largest membership (D) entry, shape
        (n_states,), int64; -1 where no subtask holds it (or the state is not modelled)."""
        if self._main is None:
            return read_only(np.full(self.n_states, -1, dtype=np.int64))
        return read_only(np.array(self._main, dtype=np.int64))

    # ----------------------------------------------------------------- persistence
    def to_state(self) -> dict:
        """The header entries of a checkpoint ("creators", "users"); the main subtasks are
        derived from the factors and rebuilt on load."""
        return {"creators": self.creators, "users": [sorted(u) for u in self.users]}

    def load_state(self, header: dict) -> None:
        """Restore :meth:`to_state`'s entries (from ``header``)."""
        self.creators = [list(c) for c in header["creators"]]
        self.users = [set(u) for u in header["users"]]
