"""The forager's rules as pure kernels over arrays batched across foragers (K, ...), K >= 1.

Every rule by which a hierarchical forager turns its visit counts into behaviour lives here,
once, compiled with numba; one forager is a batch of one. Each row of a batch is computed by
the same loops in the same order whatever K is, so a forager's numbers do not depend on which
other foragers were batched with it (tested bit for bit). Equations (the paper, Eq. 1-2, and
``docs/algorithm.md``):

    copy weights (novelty)     log w_j = -beta (f_j - min f)                         (E22)
    composition (weights form) log w_j += kappa log( (M u)_j / max(M u) ),  M = row-normalised D
    desirability of a layer    z = Z_copies w + s z_frontier                          (E9)
    range scaling              w <- w e^shift so that z at the forager is ~1; tiny w flushed
    policy row                 a(x|s) = p(x|s) z(x) / G[z](s),  b = alpha p + (1 - alpha) a  (E3)

A weight is stored as an *offset*: ``log w_j = offset_j - beta f_j`` with the offset fixed at
the last recomposition (:func:`copy_weights`), so a visit between two recompositions changes a
weight by the same formula that made it, never by a separate incremental rule.

Shapes: K foragers, n states of the layer, m states of the layer above, r next states.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numba import njit

__all__ = [
    "LOG_TOP",
    "LOW_DESIRABILITY",
    "FLUSH_NATS",
    "copy_weight",
    "copy_weights",
    "novelty_log_weights",
    "composed_log_factor",
    "range_scaled",
    "layer_desirabilities",
    "row_products",
    "controlled_row",
    "target_desirability",
    "behaviour_index",
    "next_state_index",
    "draw_index",
]

LOG_TOP = 709.0
"""Largest log copy weight after a shift (exp(709) < float64's largest)."""
LOW_DESIRABILITY = 1e-100
"""Below this, the desirability at the forager's own state is brought back to 1."""
FLUSH_NATS = 80.0
"""Copy weights below exp(-80) of the desirability at the forager are set to 0."""
_ZERO_DRIVE = -1e5
"""log factor (times max(kappa, 1)) of a state whose higher-layer drive is exactly 0."""


@njit(cache=True)
def copy_weight(offset: float, count: float, sharpness: float) -> float:
    """w = exp(offset - beta f): the one place a visit count becomes a copy weight."""
    return math.exp(offset - sharpness * count)


@njit(cache=True)
def copy_weights(offsets: np.ndarray, counts: np.ndarray, sharpness: float) -> np.ndarray:
    """:func:`copy_weight` of every entry, (K, n) offsets and counts -> (K, n) weights."""
    k_rows, n = offsets.shape
    out = np.empty((k_rows, n))
    for k in range(k_rows):
        for j in range(n):
            out[k, j] = copy_weight(offsets[k, j], counts[k, j], sharpness)
    return out


@njit(cache=True)
def novelty_log_weights(counts: np.ndarray, sharpness: float) -> np.ndarray:
    """log w = -beta (f - min f) per row (E22 with the novelty sign), (K, n) -> (K, n), <= 0."""
    k_rows, n = counts.shape
    out = np.empty((k_rows, n))
    for k in range(k_rows):
        low = math.inf
        for j in range(n):
            low = min(low, counts[k, j])
        for j in range(n):
            out[k, j] = -sharpness * (counts[k, j] - low)
    return out


@njit(cache=True)
def row_products(rows: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """rows @ matrix, (K, p) @ (p, q) -> (K, q), each entry summed over p in order."""
    k_rows, p = rows.shape
    q = matrix.shape[1]
    out = np.zeros((k_rows, q))
    for k in range(k_rows):
        for i in range(p):
            value = rows[k, i]
            if value != 0.0:
                for j in range(q):
                    out[k, j] += value * matrix[i, j]
    return out


@njit(cache=True)
def composed_log_factor(membership: np.ndarray, upper: np.ndarray, kappa: float) -> np.ndarray:
    """kappa log(M u / max M u) per lower state, (n, m) and (K, m) -> (K, n), all <= 0.

    The weights form of the hierarchy: the higher layer's desirability u, spread over the lower
    states by their soft membership M, multiplies the lower copy weights. Far states keep their
    order (no floor near exp(-700); :func:`range_scaled` brings the part near the forager back
    into range); only a zero drive is floored, at -1e5 nats (divided by max(kappa, 1)). A row
    whose drive is nowhere positive gives zeros.
    """
    n, m = membership.shape
    k_rows = upper.shape[0]
    out = np.zeros((k_rows, n))
    floor = _ZERO_DRIVE / max(kappa, 1.0)
    drive = np.empty(n)
    for k in range(k_rows):
        peak = -math.inf
        for i in range(n):
            total = 0.0
            for j in range(m):
                total += membership[i, j] * upper[k, j]
            drive[i] = total
            peak = max(peak, total)
        if not peak > 0.0:
            continue
        for i in range(n):
            ratio = drive[i] / peak
            log_ratio = math.log(ratio) if ratio > 0.0 else -math.inf
            out[k, i] = kappa * max(log_ratio, floor)
    return out


def range_scaled(
    log_weights: np.ndarray, z_here: Callable[[float], float], near_max: float
) -> tuple[np.ndarray, float]:
    """Copy weights whose desirability is in floating-point range at one forager's state.

    z = Z w + s z_frontier is linear in (w, s), so scaling every weight and the frontier by
    one factor exp(shift) changes no policy (a = p z / G[z]). When z at the forager is below
    ``LOW_DESIRABILITY`` the weights are shifted up to bring it to 1, never past exp(LOG_TOP)
    for the largest weight; if z there is 0, the largest weight is put at exp(LOG_TOP) and z
    computed again; if it is still 0, the weights are shifted by ``-near_max`` (the forager's
    own subtask's largest log weight) and clipped at LOG_TOP. Last, weights below
    exp(-FLUSH_NATS) of z at the forager are set to 0 (they change z near the forager by less
    than that factor and keep products out of the subnormal range).

    Args:
        log_weights: (n,) log copy weights.
        z_here: ``z_here(shift)`` = z at the forager with weights exp(log w + shift) and
            frontier scale exp(min(shift, LOG_TOP)) (called at most twice).
        near_max: the largest log weight of the forager's own subtask.

    Returns:
        (log weights (n,), -inf for flushed copies; the frontier scale exp(shift)).
    """
    value = z_here(0.0)
    shift = 0.0
    log_z_here = math.log(value) if value > 0.0 else 0.0
    if value < LOW_DESIRABILITY:
        finite = log_weights[np.isfinite(log_weights)]
        top = float(finite.max()) if finite.size else 0.0
        if value > 0.0:
            shift = min(-math.log(value), LOG_TOP - top)
            log_z_here += shift
        else:
            shift = LOG_TOP - top
            value = z_here(shift)
            if value > 0.0:
                log_z_here = math.log(value)
            elif math.isfinite(near_max):
                shift = -near_max
                log_z_here = 0.0
    shifted = np.minimum(log_weights + shift, LOG_TOP) if shift != 0.0 else log_weights.copy()
    shifted[shifted < log_z_here - FLUSH_NATS] = -np.inf
    return shifted, math.exp(min(shift, LOG_TOP))


@njit(cache=True)
def layer_desirabilities(
    basis: np.ndarray, frontier: np.ndarray, log_weights: np.ndarray, scales: np.ndarray
) -> np.ndarray:
    """z = Z w + s z_frontier for every row (E9), basis (n, n), (K, n) log weights -> (K, n)."""
    k_rows, n = log_weights.shape
    out = np.empty((k_rows, n))
    weights = np.empty(n)
    for k in range(k_rows):
        for j in range(n):
            weights[j] = math.exp(log_weights[k, j])
        for i in range(n):
            total = 0.0
            for j in range(n):
                total += basis[i, j] * weights[j]
            out[k, i] = total + scales[k] * frontier[i]
    return out


@njit(cache=True)
def draw_index(weights: np.ndarray, uniform: float) -> int:
    """The index whose cumulative weight first exceeds ``uniform`` x the total (uniform in
    [0, 1)); weights >= 0, not all 0."""
    total = 0.0
    for value in weights:
        total += value
    target = uniform * total
    running = 0.0
    last = weights.size - 1
    for i in range(last):
        running += weights[i]
        if running > target:
            return i
    return last


@njit(cache=True)
def controlled_row(probs: np.ndarray, desirability: np.ndarray) -> np.ndarray:
    """a(x|s) = p(x|s) z(x) / G[z](s) over one row's support (E3), (r,) -> (r,); where G[z] is
    0 or not finite, a = p / sum p."""
    r = probs.size
    out = np.empty(r)
    total = 0.0
    for i in range(r):
        out[i] = probs[i] * desirability[i]
        total += out[i]
    if not (total > 0.0 and math.isfinite(total)):
        total = 0.0
        for i in range(r):
            total += probs[i]
        for i in range(r):
            out[i] = probs[i] / total
        return out
    for i in range(r):
        out[i] /= total
    return out


@njit(cache=True)
def target_desirability(
    store: np.ndarray,
    slots: np.ndarray,
    full: np.ndarray,
    local: np.ndarray,
    target_frontier: np.ndarray,
    weights: np.ndarray,
    scale: float,
    target_counts: np.ndarray,
    frontier_optimism: float,
    sharpness: float,
) -> np.ndarray:
    """z at the next states of one forager, (r,).

    A modelled next state has z = Z[i] . w + s z_frontier[i] (E9): from its copy-basis row
    ``store[slots[i]]`` when ``full`` is empty, else ``full[local[i]]``, a whole Z w solved with
    the layer's factorisation (used where the row's entries underflow: the desirable copies are
    far). An unmodelled next state (the frontier) is worth ``frontier_optimism`` x s,
    discounted by the forager's visits to it as its copy weight would be (E22).

    Args:
        store: (rows, n) copy-basis rows of the base layer (:mod:`mlmdp_marl.agents.tables`).
        slots: (r,) the row of each next state in ``store``, -1 where not modelled.
        full: (n,) Z w of the forager, or an empty array to use the rows.
        local: (r,) the next states' local indices, -1 where not modelled.
        target_frontier: (r,) frontier desirability at the next states.
        weights: (n,) the forager's copy weights; scale: its frontier scale s.
        target_counts: (r,) the forager's visits to the next states.
        frontier_optimism, sharpness: kappa_opt and the base layer's beta.
    """
    r = slots.size
    out = np.empty(r)
    for i in range(r):
        slot = slots[i]
        if slot >= 0:
            if full.size:
                z = full[local[i]]
            else:
                z = 0.0
                for j in range(weights.size):
                    z += store[slot, j] * weights[j]
            out[i] = z + scale * target_frontier[i]
        else:
            out[i] = frontier_optimism * scale * math.exp(-sharpness * target_counts[i])
    return out


@njit(cache=True)
def behaviour_index(
    probs: np.ndarray, desirability: np.ndarray, passive_weight: float, uniform: float
) -> int:
    """Draw from b = alpha p + (1 - alpha) a, a = :func:`controlled_row` (weights form)."""
    controlled = controlled_row(probs, desirability)
    if passive_weight == 0.0:
        return draw_index(controlled, uniform)
    for i in range(probs.size):
        controlled[i] = passive_weight * probs[i] + (1.0 - passive_weight) * controlled[i]
    return draw_index(controlled, uniform)


@njit(cache=True)
def next_state_index(
    probs: np.ndarray,
    store: np.ndarray,
    slots: np.ndarray,
    full: np.ndarray,
    local: np.ndarray,
    target_frontier: np.ndarray,
    weights: np.ndarray,
    scale: float,
    target_counts: np.ndarray,
    frontier_optimism: float,
    sharpness: float,
    passive_weight: float,
    uniform: float,
) -> int:
    """:func:`behaviour_index` of :func:`target_desirability` in one call (the hot path)."""
    z = target_desirability(
        store,
        slots,
        full,
        local,
        target_frontier,
        weights,
        scale,
        target_counts,
        frontier_optimism,
        sharpness,
    )
    return behaviour_index(probs, z, passive_weight, uniform)
