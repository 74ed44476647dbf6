"""Exploration boost, the composite policy and physical moves (SEED 3.2-3.3; spec F.6, I.4).

    (E22)  log w_j = -beta_f (f_j - min f),   z_exp = Z_copies w + z_frontier
    (E23)  a_eff(x|s) = sum_c alphatil_c a_c(x|s),   a_c(x|s) = p(x|s) z_c(x) / G[z_c](s)
    weights form (I.4): log w_s += kappa log( (D~ u)_s / max(D~ u) ),  u = the higher layer's
           desirability over its interior (subtask) states, D~ = row-normalised subtask factor.

Counts are shifted by their minimum, so every weight lies in (0, 1] and nothing overflows; the
frontier (states not yet seen) has desirability ``frontier_optimism`` (spec F.6 "optimistic
frontier").
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "controlled_row",
    "novelty_log_weights",
    "mix_rows",
    "row_normalised",
    "column_normalised",
    "sample_index",
]


def novelty_log_weights(counts: np.ndarray, sharpness: float) -> np.ndarray:
    """log w = -beta (f - min f) (E22 with the novelty sign), shape of ``counts``; all <= 0."""
    counts = np.asarray(counts, dtype=np.float64)
    if counts.size == 0:
        return counts.copy()
    return -sharpness * (counts - counts.min())


def controlled_row(passive_probs: np.ndarray, desirability: np.ndarray) -> np.ndarray:
    """a(x|s) = p(x|s) z(x) / G[z](s) over one row's support (E3); passive where G = 0."""
    weights = passive_probs * desirability
    total = weights.sum()
    if not total > 0 or not np.isfinite(total):
        return passive_probs / passive_probs.sum()
    return weights / total


def mix_rows(rows: list[np.ndarray], mixture_weights: np.ndarray) -> np.ndarray:
    """Eq. 2 as a mixture of normalised components (E23): sum_c alphatil_c a_c."""
    alphas = np.asarray(mixture_weights, dtype=np.float64)
    alphas = alphas / alphas.sum()
    out = np.zeros_like(rows[0])
    for alpha, row in zip(alphas, rows, strict=True):
        if alpha > 0:
            out += alpha * row
    return out


def row_normalised(matrix: np.ndarray) -> np.ndarray:
    """Each row divided by its sum (zero rows stay zero)."""
    sums = matrix.sum(axis=1, keepdims=True)
    return np.divide(matrix, sums, out=np.zeros_like(matrix), where=sums > 0)


def column_normalised(matrix: np.ndarray) -> np.ndarray:
    """Each column divided by its sum (zero columns stay zero)."""
    sums = matrix.sum(axis=0, keepdims=True)
    return np.divide(matrix, sums, out=np.zeros_like(matrix), where=sums > 0)


def sample_index(probabilities: np.ndarray, rng: np.random.Generator) -> int:
    """Draw an index from a probability vector with the caller's generator."""
    cumulative = np.cumsum(probabilities)
    index = int(np.searchsorted(cumulative, rng.random() * cumulative[-1], side="right"))
    return min(index, probabilities.size - 1)
