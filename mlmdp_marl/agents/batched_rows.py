"""The row-wise arithmetic of a batched recomposition (see :mod:`mlmdp_marl.agents.batched`).

Every function works on K foragers' rows at once, shape (K, n) at a layer of n states, and
repeats ``HierarchicalForager._refresh`` operation by operation: the elementwise steps are the
same ufuncs on the same operands; the products are one GEMM (or one multi-column solve) for
all rows, or, with ``exact``, each row's own GEMV / solve as the forager does it (then the
result is the forager's own to the bit).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mlmdp_marl.agents.hierarchical import (
    FLUSH_NATS,
    LOG_TOP,
    LOW_DESIRABILITY,
    HierarchicalForager,
    layer_positions,
)

__all__ = ["ViewTables", "recompose_batch"]

UNDERFLOW = -708.0
"""Below this, exp(x) is subnormal or 0, which numpy's vector exp computes on a slow path."""
ZERO_EXP = -746.0
"""At or below this, exp(x) is 0.0 (exp(-745.14) is half the smallest subnormal)."""


SMALL_GEMM = 1_000_000
"""OpenBLAS multiplies matrices with M N K up to 100^3 without packing them (its small-matrix
kernels): for K = 8 foragers on 519 states, three such GEMMs take ~130 us, one takes ~175."""
MAX_BLOCKS = 8
DENSE_ROWS = 256
"""Rows of the dense basis a group keeps (at most 256 n floats; 1 MB on 519 states)."""


def _gemm_blocks(weights: np.ndarray, basis_t: np.ndarray) -> np.ndarray:
    """``weights @ basis_t``, (K, n) @ (n, m) -> (K, m), as at most MAX_BLOCKS GEMMs over
    column blocks of ``basis_t`` small enough for SMALL_GEMM (one GEMM when that needs more)."""
    k, n = weights.shape
    m = basis_t.shape[1]
    width = max(1, SMALL_GEMM // max(1, k * n))
    blocks = -(-m // width)
    if blocks <= 1 or blocks > MAX_BLOCKS:
        return weights @ basis_t
    out = np.empty((k, m))
    edges = np.linspace(0, m, blocks + 1).astype(np.int64).tolist()
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        np.matmul(weights, basis_t[:, a:b], out=out[:, a:b])
    return out


def _exp(x: np.ndarray) -> np.ndarray:
    """``np.exp(x)`` of a C-contiguous array, bit for bit, but fast on many entries far below
    exp's range: they go in as -inf (exp = 0), and only those with a subnormal result are
    exponentiated again, by the same ``np.exp``. Same shape as ``x``."""
    if x.size < 1024:  # the slow path costs less than the detour
        return np.exp(x)
    low = x < UNDERFLOW
    if not low.any():
        return np.exp(x)
    out = np.exp(np.where(low, -np.inf, x))
    flat = x.ravel()
    tiny = np.flatnonzero(low.ravel() & (flat > ZERO_EXP))
    if tiny.size:
        out.ravel()[tiny] = np.exp(flat[tiny])
    return out


def recompose_batch(
    view: object,
    base: object,
    batch: Sequence[tuple[HierarchicalForager, int]],
    exact: bool,
    tables: ViewTables,
) -> None:
    """The tail of ``HierarchicalForager._refresh`` for K foragers of one condition, batched.

    Their log copy weights form one (K, n) array: novelty (E22) and, in the weights form, the
    higher layers' instruction factor (:func:`_instruction_log_factors`). _in_range's shift
    and flush are then decided row by row from z at each forager's own state, and
    z = W Z^T + s z_frontier, shape (K, n), is one GEMM with the shared dense basis Z (or,
    before the foragers take it, one multi-column solve with the base layer's factorisation).
    With ``exact``, every product is instead the forager's own GEMV (or solve), with the
    operands of ``HierarchicalForager._refresh``: the run is then the unbatched run, to the bit.
    """
    frontier = base.frontier_desirability
    foragers = [forager for forager, _ in batch]
    dense = foragers[0]._dense
    cfg = view.config
    condition = foragers[0].condition
    counts = np.array([f._counts(view) for f in foragers]).take(base.states, axis=1)  # (K, n)
    sharpness = 0.0 if condition == "hier" else cfg.novelty_sharpness
    log_w = -sharpness * (counts - counts.min(axis=1, keepdims=True))
    if cfg.hierarchy == "weights" and condition in ("hier", "online"):
        log_w += _instruction_log_factors(view, foragers, counts, exact, tables)
    local = view.local_index[np.array([state for _, state in batch])]
    here = np.maximum(local, 0)

    first: list[np.ndarray] = []  # exact: the first full product (_in_range's first solve)
    if dense is not None and not exact:

        def product(weights: np.ndarray, scales: np.ndarray) -> np.ndarray:
            z = _gemm_blocks(weights, dense.T)  # (K, n): one GEMM, in column blocks
            z += scales[:, None] * frontier
            return z

        def z_here(rows: np.ndarray, weights: np.ndarray, scales: np.ndarray) -> np.ndarray:
            products = np.einsum("ij,ij->i", tables.dense_rows(dense, here[rows]), weights)
            return products + scales * frontier[here[rows]]

    else:
        if dense is not None:  # exact: _base_desirability's GEMV, row by row

            def product(weights: np.ndarray, scales: np.ndarray) -> np.ndarray:
                return np.stack(
                    [
                        dense @ w + s * frontier
                        for w, s in zip(weights, scales.tolist(), strict=True)
                    ]
                )

        else:

            def product(weights: np.ndarray, scales: np.ndarray) -> np.ndarray:
                return _layer_rows(base, weights, scales, exact)  # one solve for all rows

        def z_here(rows: np.ndarray, weights: np.ndarray, scales: np.ndarray) -> np.ndarray:
            z = product(weights, scales)
            first.append(z)
            return z[np.arange(rows.size), here[rows]]

    same = False
    if (local >= 0).any():
        near_max = tables.near_max(log_w, here)
        log_w, weights, scales, same = _in_range_rows(log_w, z_here, here, near_max, local >= 0)
    else:
        weights, scales = _exp(log_w), np.ones(len(foragers))
    desirability = first[0] if same and first else product(weights, scales)
    for k, forager in enumerate(foragers):
        forager._weights = weights[k]
        forager._frontier_scale = float(scales[k])
        forager._desirability = desirability[k]
        forager._composed()


def _in_range_rows(
    log_w: np.ndarray,
    z_here: object,
    here: np.ndarray,
    near_max: np.ndarray,
    active: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """:func:`~mlmdp_marl.agents.hierarchical._in_range` for K rows at once.

    Args:
        log_w: log copy weights, shape (K, n).
        z_here: ``z_here(rows, weights, scales)`` -> z at each row's own state, shape (len(rows),),
            for the (len(rows), n) weights and frontier scales of the rows ``rows``.
        here: each row's own state (local index), shape (K,).
        near_max: the largest log weight of each row's own subtask, shape (K,).
        active: rows to bring in range (False: left as they are, scale 1), shape (K,).

    Returns:
        (log weights (K, n), weights = exp(log weights) (K, n), frontier scales (K,),
        unchanged): the shift, the clip at exp(LOG_TOP) and the flush below exp(-FLUSH_NATS)
        of z at the own state, row by row as in _in_range; ``unchanged`` is True when no row
        moved (then the first call of ``z_here`` already saw the final weights). Rows with z
        in range at their state are only flushed; the few far below it (:func:`_lift_rows`)
        are shifted on their own.
    """
    k = log_w.shape[0]
    ones = np.ones(k)
    weights = _exp(log_w)
    value = z_here(np.arange(k), weights, ones)
    low = active & (value < LOW_DESIRABILITY)
    calm = active & ~low  # z at the own state >= LOW_DESIRABILITY > 0: no shift, only the flush
    every = calm.all()
    floor = np.log(value if every else np.where(calm, value, 1.0))
    floor -= FLUSH_NATS
    flush = log_w < floor[:, None]
    if not every:
        flush &= calm[:, None]
    unchanged = not flush.any()
    if not unchanged:  # exp(-inf) = 0: the flushed weights without a second exp
        log_w = log_w.copy()
        np.copyto(log_w, -np.inf, where=flush)
        np.copyto(weights, 0.0, where=flush)
    if not low.any():
        return log_w, weights, ones, unchanged
    rows = low.nonzero()[0]
    lifted, scales_low = _lift_rows(log_w[rows], value[rows], near_max[rows], rows, z_here)
    if unchanged:
        log_w = log_w.copy()
    log_w[rows] = lifted
    weights[rows] = _exp(lifted)
    scales = ones.copy()
    scales[rows] = scales_low
    return log_w, weights, scales, False


def _lift_rows(
    log_w: np.ndarray, value: np.ndarray, near_max: np.ndarray, rows: np.ndarray, z_here: object
) -> tuple[np.ndarray, np.ndarray]:
    """_in_range's shift for m rows whose z at the own state ``value`` (m,) is below
    LOW_DESIRABILITY: log weights (m, n) -> (shifted, clipped and flushed log weights (m, n),
    frontier scales (m,)). ``rows``: their indices for ``z_here``."""
    positive = value > 0
    log_z_here = np.where(positive, np.log(np.where(positive, value, 1.0)), 0.0)
    finite = np.isfinite(log_w)
    top = np.where(finite, log_w, -np.inf).max(axis=1)
    top = np.where(finite.any(axis=1), top, 0.0)
    shift = np.where(positive, np.minimum(-log_z_here, LOG_TOP - top), 0.0)
    log_z_here = np.where(positive, log_z_here + shift, log_z_here)
    zero = (~positive).nonzero()[0]
    if zero.size:  # z = 0 at the own state: put the largest weight at exp(LOG_TOP), solve again
        shift[zero] = LOG_TOP - top[zero]
        again = z_here(
            rows[zero],
            np.exp(log_w[zero] + shift[zero, None]),
            np.exp(np.minimum(shift[zero], LOG_TOP)),
        )
        for i, v in zip(zero.tolist(), again.tolist(), strict=True):
            if v > 0:
                log_z_here[i] = float(np.log(v))
            elif np.isfinite(near_max[i]):
                shift[i] = -float(near_max[i])  # the forager's best own copy at weight 1
                log_z_here[i] = 0.0
    floor = log_z_here - FLUSH_NATS
    shifted = np.minimum(log_w + shift[:, None], LOG_TOP)
    shifted = np.where((shift != 0)[:, None], shifted, log_w)
    shifted[shifted < floor[:, None]] = -np.inf
    return shifted, np.exp(np.minimum(shift, LOG_TOP))


class ViewTables:
    """Per-view lookups of the batch that depend on a forager's state only, built lazily with
    the per-forager code's own expressions (so they are exact in both modes).

    * ``positions(local)``: ``HierarchicalForager._higher_positions`` of a forager at local
      state ``local`` (-1 for None), one int per layer.
    * ``near_max(log_w, here)``: ``HierarchicalForager._near_max`` of K rows, from the pool of
      states (a boolean row per subtask) whose membership is at least half the subtask's peak.
    * ``rows``: the members' ``_rows`` (act's per-state rows), one dict for all of them.

    ``previous``: the tables of the group's last view. Most new views change only the higher
    layers' models (about 5 in 6 on the 20-room corridor), so what is a function of the base
    layer's local index and the subtask matrices alone is carried over when those are equal
    (compared by value): the rows when the local index and the neighbour tables are, the
    positions when the layers and occupancies are, the pools when layer 0's membership is.
    The carried entries are the ones the new view would compute: only the time changes.
    """

    def __init__(self, view: object, previous: ViewTables | None = None) -> None:
        self.view = view
        self.rows: dict[int, tuple] = {}  # HierarchicalForager._rows, shared by the group
        self._positions: dict[int, list[int]] = {}
        self._subtask: dict[int, int] = {}  # local state -> its main layer-0 subtask
        self._pools: dict[int, np.ndarray] = {}  # subtask -> (n,) bool
        membership = view.membership[0] if view.membership else None
        self._membership = (
            membership if membership is not None and membership.shape[1] > 0 else None
        )
        self._dense: np.ndarray | None = None  # the dense basis whose rows are in _rows_of
        self._rows_of: dict[int, np.ndarray] = {}  # local state -> its row of the dense basis
        if previous is not None:
            self._carry(previous)

    def _carry(self, previous: ViewTables) -> None:
        old, new = previous.view, self.view
        if (
            old.neighbours is new.neighbours
            and old.neighbour_probs is new.neighbour_probs
            and old.neighbour_actions is new.neighbour_actions
            and _equal(old.local_index, new.local_index)
        ):
            self.rows = previous.rows
        if (
            len(old.layers) == len(new.layers)
            and len(old.occupancy) == len(new.occupancy)
            and all(_equal(a, b) for a, b in zip(old.occupancy, new.occupancy, strict=True))
        ):
            self._positions = previous._positions
        if (self._membership is None) == (previous._membership is None) and (
            self._membership is None or _equal(self._membership, previous._membership)
        ):
            self._subtask, self._pools = previous._subtask, previous._pools
        self._dense, self._rows_of = previous._dense, previous._rows_of

    def dense_rows(self, dense: np.ndarray, states: np.ndarray) -> np.ndarray:
        """``dense[states]``, shape (len(states), n), from rows kept per dense basis (a row of
        the Fortran-ordered basis is a strided gather; the foragers stay near their rows)."""
        if dense is not self._dense:
            self._dense, self._rows_of = dense, {}
        rows_of = self._rows_of
        rows = []
        for state in states.tolist():
            row = rows_of.get(state)
            if row is None:
                if len(rows_of) >= DENSE_ROWS:
                    rows_of.clear()  # bounded: at most DENSE_ROWS rows of the basis
                row = rows_of[state] = dense[state].copy()
            rows.append(row)
        return np.array(rows)

    def positions(self, local: int) -> list[int]:
        row = self._positions.get(local)
        if row is None:
            row = [-1 if at is None else at for at in layer_positions(self.view, local)]
            self._positions[local] = row
        return row

    def near_max(self, log_w: np.ndarray, here: np.ndarray) -> np.ndarray:
        """Shape (K,) for (K, n) ``log_w`` and own states ``here`` (K,)."""
        k = log_w.shape[0]
        own = log_w[np.arange(k), here]
        membership = self._membership
        if membership is None or membership.shape[0] != log_w.shape[1]:
            return own
        pools = []
        for state in here.tolist():
            subtask = self._subtask.get(state)
            if subtask is None:
                subtask = self._subtask[state] = int(np.argmax(membership[state]))
            pool = self._pools.get(subtask)
            if pool is None:
                column = membership[:, subtask]
                pool = self._pools[subtask] = column >= 0.5 * column.max()
            pools.append(pool)
        pool = np.array(pools)  # (K, n) bool, a copy
        best = np.where(pool, log_w, -np.inf).max(axis=1)
        if np.isfinite(best).all():  # the pooled max is finite: no NaN or +inf pooled, and
            return best  # leaving out the -inf entries (not finite) does not change the max
        # a row's pooled max is -inf (nothing finite pooled: its own weight), +inf or NaN: the
        # finite entries of the pool, as _near_max takes them
        pool &= np.isfinite(log_w)
        best = np.where(pool, log_w, -np.inf).max(axis=1)
        return np.where(pool.any(axis=1), best, own)


def _equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Same shape and the same values (one object is equal to itself without a look)."""
    return a is b or (a.shape == b.shape and bool((a == b).all()))


def _instruction_log_factors(
    view: object,
    foragers: Sequence[HierarchicalForager],
    counts: np.ndarray,
    exact: bool,
    tables: ViewTables,
) -> np.ndarray:
    """``_instruction_log_factor`` of K foragers, shape (K, n_0), from their (K, n_0) counts.

    The higher layers (spec I.4) for all K at once: occupancies (K, n_l), positions (K,),
    then top-down each layer's log copy weights, _in_range at the forager's own state there,
    and u^l = Z_l w + s z_frontier as one (K, n_l) product; the top row of u^1 is stored as
    the forager's ``_higher_scale``. ``exact``: every product row by row, as the forager's own.
    """
    layers = view.layers
    k = counts.shape[0]
    if len(layers) < 2 or view.n_subtasks(0) < 2:
        return np.zeros(counts.shape)
    cfg = view.config
    occupancy = [counts]
    for layer in range(1, len(layers)):
        if exact:
            occ = view.occupancy[layer - 1].T
            occupancy.append(np.stack([occ @ row for row in occupancy[layer - 1]]))
        else:
            occupancy.append(occupancy[layer - 1] @ view.occupancy[layer - 1])
    local = view.local_index[np.array([f._here for f in foragers])].tolist()
    positions = np.array([tables.positions(state) for state in local]).T  # (n_layers, K)
    every = np.arange(k)
    u: list[np.ndarray | None] = [None] * len(layers)
    for layer in range(len(layers) - 1, 0, -1):
        model = layers[layer]
        occ = occupancy[layer]
        log_w = occ - occ.min(axis=1, keepdims=True)  # novelty_log_weights, in place
        np.multiply(-cfg.higher_novelty_sharpness, log_w, out=log_w)
        if layer + 1 < len(layers) and u[layer + 1] is not None and view.n_subtasks(layer) >= 2:
            np.add(
                log_w,
                _composed_log_factors(
                    view.membership[layer], u[layer + 1], cfg.instruction_sharpness, exact
                ),
                out=log_w,
            )
        here = positions[layer]
        active = here >= 0
        if not active.any():
            u[layer] = _layer_rows(model, np.exp(log_w), None, exact)
            scales = np.ones(k)
        else:
            here = np.maximum(here, 0)
            first: list[np.ndarray] = []

            def z_here(rows, weights, scales, model=model, here=here, first=first):
                z = _layer_rows(model, weights, scales, exact)
                first.append(z)
                if rows.size == k:  # rows ascending in range(k): all of them
                    return z[every, here]
                return z[np.arange(rows.size), here[rows]]

            near_max = log_w[every, here]
            log_w, weights, scales, same = _in_range_rows(log_w, z_here, here, near_max, active)
            u[layer] = first[0] if same else _layer_rows(model, weights, scales, exact)
        if layer == 1:
            for forager, scale in zip(foragers, scales.tolist(), strict=True):
                forager._higher_scale = scale
    return _composed_log_factors(view.membership[0], u[1], cfg.instruction_sharpness, exact)


def _layer_rows(
    model: object, weights: np.ndarray, scales: np.ndarray | None, exact: bool
) -> np.ndarray:
    """``layer_desirability`` of K weight rows, (K, n) -> (K, n), plus (s - 1) z_frontier for
    the rows whose frontier scale s (shape (K,)) is not 1. One product (or one multi-column
    solve) for all rows; ``exact``: one per row, as ``layer_desirability`` does it."""
    if model.copy_basis is not None:
        if exact:
            z = np.stack([model.copy_basis @ w for w in weights])
        else:
            z = weights @ model.copy_basis.T
    else:
        eps = model.boundary_mass
        rhs = model.exponentiated_reward * (eps / (1.0 + eps)) * weights
        if exact:
            z = np.stack([np.maximum(model.lu.solve(row), 0.0) for row in rhs])
        else:
            z = np.maximum(model.lu.solve(np.asfortranarray(rhs.T)), 0.0).T
    z += model.frontier_desirability
    if scales is not None:
        moved = scales != 1.0
        if moved.any():
            z[moved] += (scales[moved] - 1.0)[:, None] * model.frontier_desirability
    return z


def _composed_log_factors(
    membership: np.ndarray, upper: np.ndarray, kappa: float, exact: bool
) -> np.ndarray:
    """``_composed_log_factor`` of K rows of ``upper`` (K, m): kappa log(D u / max D u), (K, n),
    0 for a row whose drive has no positive peak. The same ufuncs in place (the caller ignores
    divide-by-zero: log 0 = -inf). ``exact``: D u row by row."""
    drive = np.stack([membership @ u for u in upper]) if exact else upper @ membership.T
    if drive.shape[1] == 0:
        return np.zeros(drive.shape)
    peak = drive.max(axis=1, keepdims=True)
    ok = peak > 0
    every = ok.all()
    np.divide(drive, peak if every else np.where(ok, peak, 1.0), out=drive)
    np.log(drive, out=drive)
    np.maximum(drive, -1e5 / max(kappa, 1.0), out=drive)
    np.multiply(kappa, drive, out=drive)
    if not every:
        drive[~ok[:, 0]] = 0.0
    return drive
