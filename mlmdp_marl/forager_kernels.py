"""The forager's rules as pure kernels over arrays batched across foragers (K, ...), K >= 1.

Every rule by which a hierarchical forager turns its visit counts into behaviour lives here,
once, compiled with numba; one forager is a batch of one. Each row of a batch is computed by
the same row function whatever K is, so a forager's numbers do not depend on which other
foragers were batched with it (tested bit for bit). Equations (the paper, Eq. 1-2, and
``docs/DECISIONS.md``):

    copy weights (novelty)     log w_j = -beta (f_j - min f)                         (E22)
                               f in units of max(mean f, 1) in the "relative" form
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
    "count_units",
    "composed_log_factor",
    "range_scaled",
    "range_scaled_row",
    "range_shift",
    "range_retry",
    "flushed",
    "row_z",
    "desirability_row",
    "layer_desirabilities",
    "higher_layers",
    "most_likely",
    "near_max",
    "base_tasks",
    "task_weights",
    "novelty_row",
    "composed_row",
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
def novelty_row(counts: np.ndarray, sharpness: float) -> np.ndarray:
    """log w = -beta (f - min f) (E22 with the novelty sign), (n,) -> (n,), all <= 0."""
    low = math.inf
    for value in counts:
        low = min(low, value)
    out = np.empty(counts.size)
    for j in range(counts.size):
        out[j] = -sharpness * (counts[j] - low)
    return out


@njit(cache=True)
def count_units(counts: np.ndarray) -> np.ndarray:
    """The unit of each row's counts for the "relative" novelty form, max(mean f, 1):
    (K, n) -> (K,) (``ForagerConfig.novelty_form``; 1 for an empty row)."""
    out = np.ones(counts.shape[0])
    for k in range(counts.shape[0]):
        if counts.shape[1]:
            out[k] = max(np.mean(counts[k]), 1.0)
    return out


@njit(cache=True)
def novelty_log_weights(counts: np.ndarray, sharpness: float) -> np.ndarray:
    """:func:`novelty_row` of every row, (K, n) -> (K, n)."""
    out = np.empty(counts.shape)
    for k in range(counts.shape[0]):
        out[k] = novelty_row(counts[k], sharpness)
    return out


@njit(cache=True)
def composed_row(membership: np.ndarray, upper: np.ndarray, kappa: float) -> np.ndarray:
    """kappa log(M u / max M u) per lower state, (n, m) and (m,) -> (n,), all <= 0.

    The weights form of the hierarchy: the higher layer's desirability u, spread over the lower
    states by their soft membership M, multiplies the lower copy weights. Far states keep their
    order (no floor near exp(-700): range scaling brings the part near the forager back into
    range); only a zero drive is floored, at -1e5 nats (divided by max(kappa, 1)). Where the
    drive is nowhere positive the factor is 0.
    """
    n = membership.shape[0]
    out = np.zeros(n)
    drive = np.dot(membership, np.ascontiguousarray(upper))
    peak = -math.inf
    for i in range(n):
        peak = max(peak, drive[i])
    if not peak > 0.0:
        return out
    floor = _ZERO_DRIVE / max(kappa, 1.0)
    for i in range(n):
        ratio = drive[i] / peak
        log_ratio = math.log(ratio) if ratio > 0.0 else -math.inf
        out[i] = kappa * max(log_ratio, floor)
    return out


@njit(cache=True)
def composed_log_factor(membership: np.ndarray, upper: np.ndarray, kappa: float) -> np.ndarray:
    """:func:`composed_row` of every row of ``upper``, (n, m) and (K, m) -> (K, n)."""
    out = np.empty((upper.shape[0], membership.shape[0]))
    for k in range(upper.shape[0]):
        out[k] = composed_row(membership, upper[k], kappa)
    return out


@njit(cache=True)
def range_shift(value: float, log_weights: np.ndarray):
    """The first decision of range scaling from z at the forager (``value``, at shift 0).

    Returns (shift, log z at the forager after it, retry): with ``retry`` z there was 0, the
    largest weight is put at exp(LOG_TOP) and z must be evaluated again at ``shift``
    (:func:`range_retry`).
    """
    shift = 0.0
    log_z = math.log(value) if value > 0.0 else 0.0
    if not value < LOW_DESIRABILITY:
        return shift, log_z, False
    top = -math.inf
    for entry in log_weights:
        if math.isfinite(entry):
            top = max(top, entry)
    if top == -math.inf:
        top = 0.0
    if value > 0.0:
        shift = min(-math.log(value), LOG_TOP - top)
        return shift, log_z + shift, False
    return LOG_TOP - top, log_z, True


@njit(cache=True)
def range_retry(value: float, shift: float, near_max: float):
    """The second decision, from z at the forager re-evaluated at ``shift``: keep the shift
    if z is now positive, else shift by ``-near_max`` (the forager's own subtask's best copy at
    weight 1). Returns (shift, log z at the forager)."""
    if value > 0.0:
        return shift, math.log(value)
    if math.isfinite(near_max):
        return -near_max, 0.0
    return shift, 0.0


@njit(cache=True)
def flushed(log_weights: np.ndarray, shift: float, log_z: float):
    """Shifted log weights (clipped at LOG_TOP), -inf where more than FLUSH_NATS below log z at
    the forager; and the frontier scale exp(min(shift, LOG_TOP)). (n,) -> ((n,), float)."""
    out = np.empty(log_weights.size)
    floor = log_z - FLUSH_NATS
    for j in range(log_weights.size):
        entry = min(log_weights[j] + shift, LOG_TOP) if shift != 0.0 else log_weights[j]
        out[j] = entry if entry >= floor else -math.inf
    return out, math.exp(min(shift, LOG_TOP))


@njit(cache=True)
def row_z(row: np.ndarray, log_weights: np.ndarray, shift: float, frontier: float) -> float:
    """z at a state from its copy-basis row: row . exp(log w + shift) + exp(shift) z_frontier."""
    weights = np.empty(row.size)
    for j in range(row.size):
        weights[j] = math.exp(log_weights[j] + shift) if row[j] != 0.0 else 0.0
    return np.dot(row, weights) + math.exp(min(shift, LOG_TOP)) * frontier


@njit(cache=True)
def range_scaled_row(log_weights: np.ndarray, row: np.ndarray, frontier: float, near_max: float):
    """:func:`range_scaled` with z at the forager from its copy-basis row (:func:`row_z`)."""
    value = row_z(row, log_weights, 0.0, frontier)
    shift, log_z, retry = range_shift(value, log_weights)
    if retry:
        shift, log_z = range_retry(row_z(row, log_weights, shift, frontier), shift, near_max)
    return flushed(log_weights, shift, log_z)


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
    than that factor and keep products out of the subnormal range). The decisions are
    :func:`range_shift`, :func:`range_retry` and :func:`flushed`; this form takes any way of
    evaluating z at the forager (:func:`range_scaled_row` is the one from a basis row).

    Args:
        log_weights: (n,) log copy weights.
        z_here: ``z_here(shift)`` = z at the forager with weights exp(log w + shift) and
            frontier scale exp(min(shift, LOG_TOP)) (called at most twice).
        near_max: the largest log weight of the forager's own subtask.

    Returns:
        (log weights (n,), -inf for flushed copies; the frontier scale exp(shift)).
    """
    shift, log_z, retry = range_shift(z_here(0.0), log_weights)
    if retry:
        shift, log_z = range_retry(z_here(shift), shift, near_max)
    return flushed(log_weights, shift, log_z)


@njit(cache=True)
def desirability_row(
    basis: np.ndarray, frontier: np.ndarray, log_weights: np.ndarray, scale: float
) -> np.ndarray:
    """z = Z w + s z_frontier (E9), basis (n, n), (n,) log weights -> (n,)."""
    weights = np.empty(log_weights.size)
    for j in range(log_weights.size):
        weights[j] = math.exp(log_weights[j])
    return np.dot(basis, weights) + scale * frontier


@njit(cache=True)
def layer_desirabilities(
    basis: np.ndarray, frontier: np.ndarray, log_weights: np.ndarray, scales: np.ndarray
) -> np.ndarray:
    """:func:`desirability_row` of every row, (K, n) log weights and (K,) scales -> (K, n)."""
    out = np.empty((log_weights.shape[0], basis.shape[0]))
    for k in range(log_weights.shape[0]):
        out[k] = desirability_row(basis, frontier, log_weights[k], scales[k])
    return out


@njit(cache=True)
def _vector_matrix(vector: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    return np.dot(np.ascontiguousarray(vector), matrix)


@njit(cache=True)
def most_likely(p: np.ndarray) -> int:
    """The index of the largest entry of ``p`` > 0 (the first on a tie), -1 if none: a
    forager's most likely state of a layer from its soft occupancy."""
    best, peak = -1, 0.0
    for j in range(p.size):
        if p[j] > peak:
            best, peak = j, p[j]
    return best


@njit(cache=True)
def higher_layers(
    counts: np.ndarray,
    here: np.ndarray,
    occupancies,
    memberships,
    bases,
    frontiers,
    higher_sharpness: float,
    kappa: float,
):
    """The higher layers' desirabilities, top-down, and their factor on the base copy weights.

    For each forager (row of ``counts``): layer l's occupancy counts ``f_l = f_{l-1} O_{l-1}``
    (O = column-normalised D), its most likely state there (argmax of the soft occupancy
    ``p_l = p_{l-1} O_{l-1}``, ``p_1`` = the O_0 row of its base state, or O_0's column sums
    when that is not modelled; none where p_l is all 0); from the top down, log w_l =
    novelty (beta_h) + kappa log(M_l u_{l+1} / max) when layer l has >= 2 subtasks above it,
    range-scaled at the forager's state of layer l, and u_l = Z_l w_l + s z_frontier (E9).
    The base factor is kappa log(M_0 u_1 / max).

    Args:
        counts: (K, n_0) visit counts of the base states; here: (K,) local base states (-1:
            not modelled).
        occupancies: L - 1 arrays O_l (n_l, n_{l+1}); memberships: L - 1 arrays M_l
            (n_l, n_{l+1}) (row-normalised D); bases: L - 1 copy bases Z_l (n_l, n_l), l >= 1;
            frontiers: L - 1 vectors z_frontier of layers l >= 1.
        higher_sharpness: beta_h; kappa: the instruction sharpness.

    Returns:
        (base factor (K, n_0), u_1 (K, n_1), layer 1's frontier scale (K,)).
    """
    k_rows, n0 = counts.shape
    n_higher = len(occupancies)
    factor = np.zeros((k_rows, n0))
    u_one = np.zeros((k_rows, bases[0].shape[0]))
    scale_one = np.ones(k_rows)
    for k in range(k_rows):
        occupancy = [counts[k]]
        for layer in range(n_higher):
            occupancy.append(_vector_matrix(occupancy[layer], occupancies[layer]))
        positions = np.full(n_higher + 1, -1)
        first = occupancies[0]
        if here[k] >= 0:
            p = first[here[k]].copy()
        else:
            p = np.zeros(first.shape[1])
            for i in range(first.shape[0]):
                for j in range(first.shape[1]):
                    p[j] += first[i, j]
        positions[1] = most_likely(p)
        for layer in range(2, n_higher + 1):
            p = _vector_matrix(p, occupancies[layer - 1])
            positions[layer] = most_likely(p)
        upper = np.zeros(0)
        for layer in range(n_higher, 0, -1):
            log_w = novelty_row(occupancy[layer], higher_sharpness)
            if layer < n_higher and memberships[layer].shape[1] >= 2:
                log_w = log_w + composed_row(memberships[layer], upper, kappa)
            basis, frontier = bases[layer - 1], frontiers[layer - 1]
            scale = 1.0
            position = positions[layer]
            if position >= 0:
                log_w, scale = range_scaled_row(
                    log_w, basis[position], frontier[position], log_w[position]
                )
            upper = desirability_row(basis, frontier, log_w, scale)
            if layer == 1:
                scale_one[k] = scale
                u_one[k] = upper
        factor[k] = composed_row(memberships[0], upper, kappa)
    return factor, u_one, scale_one


@njit(cache=True)
def task_weights(log_weights: np.ndarray, counts: np.ndarray, sharpness: float):
    """A composed task's offsets and copy weights from its log weights, (K, n) -> ((K, n),
    (K, n)): offset = log w + beta f, and w = :func:`copy_weight` of (offset, f)."""
    offsets = log_weights + sharpness * counts
    return offsets, copy_weights(offsets, counts, sharpness)


@njit(cache=True)
def base_tasks(
    counts: np.ndarray,
    factor: np.ndarray,
    here: np.ndarray,
    store: np.ndarray,
    slots: np.ndarray,
    frontier: np.ndarray,
    membership: np.ndarray,
    sharpness: float,
):
    """The base layer's composed tasks for K foragers: novelty (E22), the higher layers'
    factor, range scaling at each forager's state from its copy-basis row, then
    :func:`task_weights`.

    Args:
        counts: (K, n) visit counts of the base states; factor: (K, n) the higher layers' log
            factor (:func:`higher_layers`), or shape (0, 0) for none; here: (K,) the
            foragers' local states (-1: not modelled, left unscaled); store, slots: the copy
            basis' rows (:mod:`mlmdp_marl.agents.tables`) and each forager's row there;
            frontier: (n,) z_frontier; membership: (n, m) the base layer's subtask
            membership (m may be 0); sharpness: beta.

    Returns:
        (log weights (K, n), offsets (K, n), weights (K, n), scales (K,), far (K,) bool): a
        far row's z at the forager from its row is below ``LOW_DESIRABILITY`` at shift 0, so
        its desirable copies may be beyond the row's range; it is returned unscaled for the
        caller to scale with a whole solve (:func:`range_scaled`, then :func:`task_weights`);
        ``near_max`` of each row is :func:`near_max`.
    """
    k_rows = counts.shape[0]
    log_weights = novelty_log_weights(counts, sharpness)
    if factor.shape[0]:
        log_weights += factor
    scales = np.ones(k_rows)
    far = np.zeros(k_rows, dtype=np.bool_)
    for k in range(k_rows):
        spot = here[k]
        if spot < 0:
            continue
        row = store[slots[k]]
        if row_z(row, log_weights[k], 0.0, frontier[spot]) < LOW_DESIRABILITY:
            far[k] = True
            continue
        best = near_max(membership, log_weights[k], spot)
        log_weights[k], scales[k] = range_scaled_row(log_weights[k], row, frontier[spot], best)
    offsets, weights = task_weights(log_weights, counts, sharpness)
    return log_weights, offsets, weights, scales, far


@njit(cache=True)
def near_max(membership: np.ndarray, log_weights: np.ndarray, here: int) -> float:
    """The largest finite log copy weight of the subtask the state ``here`` belongs to most
    (its membership column >= half its peak); ``log_weights[here]`` without subtasks or when
    no weight there is finite. membership (n, m), log_weights (n,)."""
    n, m = membership.shape
    if m == 0 or n != log_weights.size:
        return log_weights[here]
    column = 0
    for j in range(1, m):
        if membership[here, j] > membership[here, column]:
            column = j
    peak = -math.inf
    for i in range(n):
        peak = max(peak, membership[i, column])
    best = -math.inf
    for i in range(n):
        if membership[i, column] >= 0.5 * peak and math.isfinite(log_weights[i]):
            best = max(best, log_weights[i])
    return best if best > -math.inf else log_weights[here]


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
    # the last index, or (when uniform x total rounded up to the total, as with subnormal
    # weights) the last one with a positive weight
    for i in range(last, 0, -1):
        if weights[i] > 0.0:
            return i
    return 0


@njit(cache=True)
def controlled_row(probs: np.ndarray, desirability: np.ndarray) -> np.ndarray:
    """``a(x|s) = p(x|s) z(x) / G[z](s)`` over one row's support (E3), (r,) -> (r,); where G[z] is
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
    counts: np.ndarray,
    targets: np.ndarray,
    frontier_optimism: float,
    sharpness: float,
    count_scale: float,
) -> np.ndarray:
    """z at the next states of one forager, (r,).

    A modelled next state has z = Z[i] . w + s z_frontier[i] (E9): from its copy-basis row
    ``store[slots[i]]`` when ``full`` is empty, else ``full[local[i]]``, the whole z = Z w +
    s z_frontier solved with the layer's factorisation (used where the row's entries underflow:
    the desirable copies are far). An unmodelled next state (the frontier) is worth
    ``frontier_optimism`` x s, discounted by the forager's visits to it as its copy weight
    would be (E22), in the counts' units (``count_scale``).

    Args:
        store: (rows, n) copy-basis rows of the base layer (:mod:`mlmdp_marl.agents.tables`).
        slots: (r,) the row of each next state in ``store``, -1 where not modelled.
        full: (n,) the forager's whole z = Z w + s z_frontier, or an empty array (the rows).
        local: (r,) the next states' local indices, -1 where not modelled.
        target_frontier: (r,) frontier desirability at the next states.
        weights: (n,) the forager's copy weights; scale: its frontier scale s.
        counts: (n_states,) the forager's visit counts; targets: (r,) the next states.
        frontier_optimism: kappa_opt.
        sharpness: the base layer's beta; count_scale: the unit of the counts its novelty
            reads (1: raw counts; see ``ForagerConfig.novelty_form``).
    """
    r = slots.size
    out = np.empty(r)
    for i in range(r):
        slot = slots[i]
        if slot >= 0:
            if full.size:  # Z w + s z_frontier, solved whole
                out[i] = full[local[i]]
            else:
                out[i] = np.dot(store[slot], weights) + scale * target_frontier[i]
        else:
            count = counts[targets[i]] / count_scale
            out[i] = frontier_optimism * scale * math.exp(-sharpness * count)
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
def next_state_index(probs: np.ndarray, passive_weight: float, uniform: float, *at_targets):
    """:func:`behaviour_index` of :func:`target_desirability` in one call (the hot path):
    ``at_targets`` are :func:`target_desirability`'s arguments, in its order."""
    return behaviour_index(probs, target_desirability(*at_targets), passive_weight, uniform)
