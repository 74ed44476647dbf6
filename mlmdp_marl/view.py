"""LibraryView: the read-only snapshot of a task library that a forager acts on for one step.

The library (``shared_library.SharedTaskLibrary``) builds one view per model version and hands
the same object to every forager that reads it in that step; foragers never write to it. All
arrays are read-only. Shapes use ``n`` for the environment's states, ``n_l`` for the interior
states of layer ``l`` (``n_0`` modelled base states; subtasks of layer ``l - 1`` above) and
``k_l`` for the subtasks of layer ``l``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import numpy as np

    from mlmdp_marl.online import FactorPair, LayerModel, OnlineConfig

__all__ = ["LibraryView"]


@dataclass(frozen=True, eq=False)
class LibraryView:
    """A read-only snapshot of the library, consistent for one step (the agent-facing interface).

    Views compare by identity (``eq=False``): a forager can tell that the model changed by the
    view (or ``layers[0]``) being another object.

    Attributes:
        version: increases whenever the model changes.
        config: the OnlineConfig the library grows with.
        layers: the layer models, base first (``layers[l]`` has ``n_l`` interior states).
        factors: NMF factors ``Z_l ~ D_l W_l`` of each layer that has subtasks: ``D_l`` of
            shape (n_l, k_l), one row per layer-l interior state and one column per subtask,
            ``W_l`` of shape (k_l, n_l).
        membership: row-normalised ``D_l`` per layer, (n_l, k_l): the soft subtask membership
            of each state.
        occupancy: column-normalised ``D_l`` per layer, (n_l, k_l): the soft occupancy of each
            subtask.
        access: ``alpha D_l / max D_l`` per layer, (n_l, k_l), row form: the passive access
            from each state to each subtask's state at the layer above (``P_t`` of
            "Incremental Hierarchical Reinforcement Learning with Multitask LMDPs").
        subtask_basis: ``Z_T`` of layer 0, shape (n_0, k_0), for the mixture form; None
            otherwise.
        local_index: shape (n,), int64: global base state -> row of layer 0, -1 where the state
            is not modelled.
        neighbours, neighbour_probs, neighbour_actions: per base state ``s`` (tuples of length
            n), the passive support of ``s`` (int64 next states), its probabilities (float64,
            summing to 1) and an action reaching each next state (int64).
        shared_counts: shape (n,), float64: visits of each state summed over the library's
            foragers, for count scope "shared".
        n_states: n.
    """

    version: int
    config: OnlineConfig
    layers: tuple[LayerModel, ...]
    factors: tuple[FactorPair, ...]
    membership: tuple[np.ndarray, ...]
    occupancy: tuple[np.ndarray, ...]
    access: tuple[np.ndarray, ...]
    subtask_basis: np.ndarray | None
    local_index: np.ndarray
    neighbours: tuple[np.ndarray, ...]
    neighbour_probs: tuple[np.ndarray, ...]
    neighbour_actions: tuple[np.ndarray, ...]
    shared_counts: np.ndarray
    n_states: int = field(default=0)

    @property
    def n_layers(self) -> int:
        """The number of layer models (0 before the first build)."""
        return len(self.layers)

    def n_subtasks(self, layer: int) -> int:
        """``k_layer``: the subtasks of ``layer`` in this view (0 above the factored layers)."""
        return self.factors[layer].n_subtasks if layer < len(self.factors) else 0
