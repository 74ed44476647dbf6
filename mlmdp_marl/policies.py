"""Normalising non-negative matrices by rows or columns (soft membership and occupancy).

The forager's policy rules (the exploration boost E22, the controlled row E3, the composite
behaviour of Eq. 2) live in :mod:`mlmdp_marl.forager_kernels`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["row_normalised", "column_normalised"]


def row_normalised(matrix: np.ndarray) -> np.ndarray:
    """Each row divided by its sum (zero rows stay zero), shape of ``matrix``."""
    sums = matrix.sum(axis=1, keepdims=True)
    return np.divide(matrix, sums, out=np.zeros_like(matrix), where=sums > 0)


def column_normalised(matrix: np.ndarray) -> np.ndarray:
    """Each column divided by its sum (zero columns stay zero), shape of ``matrix``."""
    sums = matrix.sum(axis=0, keepdims=True)
    return np.divide(matrix, sums, out=np.zeros_like(matrix), where=sums > 0)
