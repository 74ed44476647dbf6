"""The first-exit linearly-solvable MDP as a frozen record.

Row convention (the column forms of Saxe et al. transposed): ``passive_dynamics[s, s_next]``
is p(s_next | s); rows of interior states sum to one. Boundary states are absorbing: their rows are
ignored by every solve and may be empty or any distribution.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from mlmdp_marl._validation import (
    as_csr,
    as_index_array,
    as_positive_float,
)
from mlmdp_marl.readonly import read_only, read_only_csr

__all__ = ["LMDP", "ROW_SUM_TOLERANCE", "row_normalise"]

ROW_SUM_TOLERANCE = 1e-9


def row_normalise(matrix: sp.csr_array) -> sp.csr_array:
    """Divide every row of a non-negative sparse matrix by its sum (zero rows stay zero).

    Args:
        matrix: sparse array of shape (n_rows, n_cols), non-negative.

    Returns:
        CSR array of the same shape whose non-zero rows sum to one (E12/E15, row form).
    """
    matrix = sp.csr_array(matrix, dtype=np.float64)
    sums = np.asarray(matrix.sum(axis=1)).ravel()
    scale = np.divide(1.0, sums, out=np.zeros_like(sums), where=sums > 0)
    return sp.csr_array(sp.diags_array(scale) @ matrix)


@dataclass(frozen=True, eq=False)
class LMDP:
    """A first-exit LMDP ``<S, P, R>`` (Todorov 2006; Saxe et al. 2017, section 2).

    Attributes:
        passive_dynamics: CSR array of shape (n_states, n_states); row s is p(.|s). Interior rows
            sum to one; all entries finite and non-negative.
        state_reward: array of shape (n_states,). At an interior state the per-step reward r_i(s);
            at a boundary state the exit reward r_b(b), which may be ``-inf`` (desirability 0).
        boundary_states: sorted int64 array of absorbing states (non-empty).
        temperature: lambda > 0; only ``state_reward / temperature`` matters (Todorov).

    Raises:
        TypeError, ValueError: on a non-square or non-numeric matrix, rows that do not sum to one,
            negative or non-finite entries, empty or out-of-range boundary sets, non-finite interior
            rewards, temperature <= 0, or an interior state that cannot reach any boundary state
            (the first-exit system would be singular or meaningless there).
    """

    passive_dynamics: sp.csr_array
    state_reward: np.ndarray
    boundary_states: np.ndarray
    temperature: float = 1.0
    interior_states: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        matrix = as_csr(self.passive_dynamics, "passive_dynamics")
        n_rows, n_cols = matrix.shape
        if n_rows != n_cols:
            raise ValueError(f"passive_dynamics must be square; got shape {matrix.shape}")
        if n_rows == 0:
            raise ValueError("passive_dynamics must have at least one state; got 0")
        if not np.all(np.isfinite(matrix.data)):
            raise ValueError("passive_dynamics entries must be finite; found NaN or inf")
        if np.any(matrix.data < 0):
            raise ValueError(
                f"passive_dynamics entries must be non-negative; found {matrix.data.min():.3g}"
            )
        temperature = as_positive_float(self.temperature, "temperature")
        boundary = as_index_array(self.boundary_states, "boundary_states", n_states=n_rows)
        try:
            reward = np.array(self.state_reward, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise TypeError(
                f"state_reward must be a numeric array of shape ({n_rows},); got "
                f"{type(self.state_reward).__name__}"
            ) from error
        if reward.shape != (n_rows,):
            raise ValueError(
                f"state_reward must have shape ({n_rows},); got {np.shape(self.state_reward)}"
            )
        is_boundary = np.zeros(n_rows, dtype=bool)
        is_boundary[boundary] = True
        interior = np.flatnonzero(~is_boundary)
        if np.any(~np.isfinite(reward[interior])):
            bad = interior[~np.isfinite(reward[interior])][0]
            raise ValueError(
                f"state_reward must be finite at interior states; state {bad} is {reward[bad]}"
            )
        if np.any(np.isnan(reward[boundary])) or np.any(reward[boundary] == np.inf):
            raise ValueError("state_reward at boundary states must be finite or -inf; got NaN/+inf")
        sums = np.asarray(matrix.sum(axis=1)).ravel()
        off = np.abs(sums[interior] - 1.0) > ROW_SUM_TOLERANCE
        if np.any(off):
            bad = interior[off][0]
            raise ValueError(
                f"passive_dynamics rows of interior states must sum to 1; row {bad} sums to "
                f"{sums[bad]:.12g}"
            )
        _check_reaches_boundary(matrix, boundary, interior)
        object.__setattr__(self, "passive_dynamics", read_only_csr(matrix))
        object.__setattr__(self, "state_reward", read_only(reward))
        object.__setattr__(self, "boundary_states", read_only(boundary))
        object.__setattr__(self, "interior_states", read_only(interior))
        object.__setattr__(self, "temperature", temperature)

    @property
    def n_states(self) -> int:
        return int(self.passive_dynamics.shape[0])

    @property
    def n_interior(self) -> int:
        return int(self.interior_states.size)

    @property
    def n_boundary(self) -> int:
        return int(self.boundary_states.size)

    @cached_property
    def interior_interior(self) -> sp.csr_array:
        """R_II: passive mass between interior states, shape (n_interior, n_interior)."""
        rows = self.passive_dynamics[self.interior_states]
        return read_only_csr(sp.csr_array(rows[:, self.interior_states]))

    @cached_property
    def interior_boundary(self) -> sp.csr_array:
        """R_IB: passive mass from interior into boundary states, shape (n_interior, n_boundary)."""
        rows = self.passive_dynamics[self.interior_states]
        return read_only_csr(sp.csr_array(rows[:, self.boundary_states]))

    @cached_property
    def exponentiated_interior_reward(self) -> np.ndarray:
        """m_i = exp(r_i / lambda) at interior states, shape (n_interior,) (M_i of Saxe et al.)."""
        scaled = np.clip(self.state_reward[self.interior_states] / self.temperature, -700, 700)
        return read_only(np.exp(scaled))

    @cached_property
    def boundary_desirability(self) -> np.ndarray:
        """q_b = exp(r_b / lambda) at boundary states, shape (n_boundary,)."""
        scaled = self.state_reward[self.boundary_states] / self.temperature
        return read_only(np.exp(np.clip(scaled, -np.inf, 700)))

    def with_boundary_reward(self, boundary_reward: np.ndarray) -> LMDP:
        """A new LMDP with the same dynamics and interior rewards but other exit rewards."""
        reward = np.array(self.state_reward)
        values = np.asarray(boundary_reward, dtype=np.float64)
        if values.shape != (self.n_boundary,):
            raise ValueError(
                f"boundary_reward must have shape ({self.n_boundary},); got {values.shape}"
            )
        reward[self.boundary_states] = values
        return LMDP(self.passive_dynamics, reward, self.boundary_states, self.temperature)

    def __repr__(self) -> str:
        return (
            f"LMDP(n_states={self.n_states}, n_interior={self.n_interior}, "
            f"n_boundary={self.n_boundary}, temperature={self.temperature:g})"
        )


def _check_reaches_boundary(
    matrix: sp.csr_array, boundary: np.ndarray, interior: np.ndarray
) -> None:
    """Raise if some interior state has no passive path to any boundary state."""
    if interior.size == 0:
        return
    n = matrix.shape[0]
    # Reverse graph with a super-source (index n) pointing at every boundary state.
    rows_interior = sp.csr_array(matrix[interior])
    coo = rows_interior.tocoo()
    src = np.concatenate([coo.col, np.full(boundary.size, n)])
    dst = np.concatenate([interior[coo.row], boundary])
    reverse = sp.csr_array((np.ones(src.size), (src, dst)), shape=(n + 1, n + 1))
    reached = csgraph.breadth_first_order(reverse, n, directed=True, return_predecessors=False)
    seen = np.zeros(n + 1, dtype=bool)
    seen[reached] = True
    stuck = interior[~seen[interior]]
    if stuck.size:
        raise ValueError(
            f"every interior state must reach a boundary state under passive_dynamics; "
            f"{stuck.size} cannot (first: state {stuck[0]}); the first-exit system is singular "
            "there"
        )
