"""Detailed balance of the passive dynamics, and the symmetric (Cholesky) form of first-exit solves.

Passive dynamics are *reversible* among interior states when some weights pi > 0 satisfy

    pi_i p(j|i) = pi_j p(i|j)      for every step i -> j between interior states i != j,

as on any grid or graph whose passive dynamics are uniform over each state's moves and whose
moves can all be reversed (pi_i = the number of moves). Then the first-exit system of (E2) is
diagonally similar to a symmetric one: with ``C = diag(pi / m)`` (``m = exp(r / lambda)``),

    C (I - M R_WW) = diag(pi / m) - Pi R_WW       (symmetric: off-diagonals -pi_i p(j|i)),

a symmetric nonsingular M-matrix wherever ``I - M R_WW`` is a nonsingular M-matrix, hence
positive definite. Its LDL^T factorisation (``qdldl``: AMD ordering, no pivoting) took 0.35-0.7x
the time of SuperLU's LU on the benchmark's grid windows, and keeps the LU's exactness argument:
L has non-positive off-diagonals and D > 0, so with a non-negative right-hand side both
triangular solves add non-negative terms only (no cancellation). Two conditions make that hold
in float64 too: the scaled right-hand sides ``C b`` must not lose the inputs the sweep relies on
(down to exp(-450) of the scale), so ``C`` may span at most exp(250) in a window (else the LU is
used); and the diagonal is formed as ``c_i (1 - m_i p(i|i))``, as the LU forms ``1 - m_i p(i|i)``,
not as a difference of two scaled terms (which cancels for sticky states).
"""

from __future__ import annotations

import numpy as np
import qdldl
import scipy.sparse as sp
from scipy.sparse import csgraph

from mlmdp_marl.lmdp import LMDP

__all__ = ["BALANCE_TOLERANCE", "SymmetricFactor", "detailed_balance_log_weights"]

BALANCE_TOLERANCE = 1e-12  # max |log(pi_i p(j|i)) - log(pi_j p(i|j))| accepted as reversible
# Windows whose scaling C spans more than exp(250) use the LU: C b keeps every input the sweep
# needs (>= exp(-450) of its scale) above exp(-700), where float64 is still exact (LOG_TINY).
_SAFE_LOG_RANGE = 250.0


def detailed_balance_log_weights(lmdp: LMDP) -> np.ndarray | None:
    """log pi of the detailed-balance weights over interior states, or ``None`` if not reversible.

    Shape ``(n_states,)``; boundary states get 0 (unused). Each connected component of the
    interior step graph is pinned at log pi = 0 at its lowest-numbered state; the weights follow
    a breadth-first spanning forest (summed by pointer doubling, ``O(n log depth)``), and every
    interior step is then checked against ``BALANCE_TOLERANCE``. ``None`` when some step i -> j
    has no reverse step j -> i, or when a cycle breaks detailed balance (or when rounding in
    the summed weights exceeds the tolerance: very long biased chains, |log pi| of several
    thousand, are then treated as not reversible and solved by LU).
    """
    n = lmdp.n_states
    P = sp.csr_array(lmdp.passive_dynamics)
    interior = np.zeros(n, dtype=bool)
    interior[lmdp.interior_states] = True
    coo = P.tocoo()
    keep = interior[coo.row] & interior[coo.col] & (coo.row != coo.col)
    rows, cols, probs = coo.row[keep], coo.col[keep], coo.data[keep]
    steps = sp.csr_array((np.log(probs), (rows, cols)), shape=(n, n))
    steps.sort_indices()
    back = sp.csr_array(steps.T)
    back.sort_indices()
    if (
        steps.nnz != back.nnz
        or not np.array_equal(steps.indptr, back.indptr)
        or not np.array_equal(steps.indices, back.indices)
    ):
        return None  # some step has no reverse step
    # entry (i, j): log pi_j - log pi_i must equal log p(j|i) - log p(i|j)
    ratio = sp.csr_array((steps.data - back.data, steps.indices, steps.indptr), shape=(n, n))
    log_pi = _spanning_sums(ratio, n)
    row_of = np.repeat(np.arange(n), np.diff(ratio.indptr))
    residual = ratio.data - (log_pi[ratio.indices] - log_pi[row_of])
    if not np.all(np.abs(residual) <= BALANCE_TOLERANCE):  # NaN fails too
        return None
    log_pi[~interior] = 0.0
    return log_pi


def _spanning_sums(ratio: sp.csr_array, n: int) -> np.ndarray:
    """Sum ``ratio`` along a breadth-first spanning forest from each component's first state."""
    # one breadth-first search from a virtual state n joined to each component's first state
    pattern = sp.csr_array((np.ones(ratio.nnz), ratio.indices, ratio.indptr), shape=(n, n))
    n_components, labels = csgraph.connected_components(pattern, directed=False)
    roots = np.full(n_components, n, dtype=np.int64)
    np.minimum.at(roots, labels, np.arange(n))
    indptr = np.concatenate([ratio.indptr, [ratio.nnz + n_components]])
    joined = sp.csr_array(
        (np.ones(indptr[-1]), np.concatenate([ratio.indices, roots]), indptr), shape=(n + 1, n + 1)
    )
    parent = csgraph.breadth_first_order(joined, n, directed=True, return_predecessors=True)[1][:n]
    parent[roots] = -1
    parent = parent.astype(np.int64)
    is_root = parent < 0
    parent[is_root] = np.flatnonzero(is_root)
    up = np.zeros(n)
    child = np.flatnonzero(~is_root)
    up[child] = np.asarray(ratio[parent[child], child]).ravel()
    while True:  # pointer doubling: up[j] = sum of ratio over the path from j's root to j
        grand = parent[parent]
        if np.array_equal(grand, parent):
            return up
        up = up + up[parent]
        parent = grand


class SymmetricFactor:
    """LDL^T of ``C (I - M R_WW)`` for a window of a reversible LMDP; solves like SuperLU's LU.

    Built from the window's steps: ``slot``/``target_local`` (row and column in the window of
    each in-window step), ``p`` (their probabilities), ``log_pi`` and ``log_m`` over the window
    (shape ``(size,)``). ``solve(B)`` returns ``(I - M R_WW)^-1 B`` for ``B`` of shape
    ``(size, k)``. :meth:`build` returns ``None`` when the scaling would span more than
    ``exp(250)`` or qdldl meets a zero pivot (the caller then uses the LU).
    """

    def __init__(self, solver: qdldl.Solver, row_scale: np.ndarray):
        self._solver = solver
        self._row_scale = row_scale

    @classmethod
    def build(
        cls,
        slot: np.ndarray,
        target_local: np.ndarray,
        p: np.ndarray,
        log_pi: np.ndarray,
        log_m: np.ndarray,
    ) -> SymmetricFactor | None:
        size = log_pi.size
        log_scale = log_pi - log_m  # C = diag(pi / m), scaled so that its largest entry is 1
        shift = float(log_scale.max())
        if shift - float(log_scale.min()) > _SAFE_LOG_RANGE:
            return None
        row_scale = np.exp(log_scale - shift)
        weight = np.exp(log_pi[slot] - shift) * p  # pi_i p(j|i), the same for j -> i
        stay = slot == target_local
        stay_mass = np.bincount(slot[stay], weights=p[stay], minlength=size)
        diagonal = row_scale * (1.0 - np.exp(log_m) * stay_mass)  # c_i (1 - m_i p(i|i))
        upper = slot < target_local  # the matrix is symmetric: keep i < j
        row = slot[upper]
        matrix = sp.csc_array(
            (
                np.concatenate([diagonal, -weight[upper]]),
                (
                    np.concatenate([np.arange(size), row]),
                    np.concatenate([np.arange(size), target_local[upper]]),
                ),
            ),
            shape=(size, size),
        )
        try:
            solver = qdldl.Solver(matrix, upper=True)
        except RuntimeError:  # a zero pivot: singular in float64; let the LU decide
            return None
        return cls(solver, row_scale)

    def solve(self, right_hand_sides: np.ndarray) -> np.ndarray:
        scaled = right_hand_sides * self._row_scale[:, None]
        return np.column_stack([self._solver.solve(column) for column in scaled.T])
