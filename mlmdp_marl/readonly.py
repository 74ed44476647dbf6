"""Read-only arrays for the frozen records (models are data: nobody mutates them in place)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["read_only", "read_only_csr"]


def read_only(array: np.ndarray) -> np.ndarray:
    """Clear ``array``'s writeable flag and return it (no copy)."""
    array.flags.writeable = False
    return array


def read_only_csr(matrix: sp.csr_array) -> sp.csr_array:
    """Clear the writeable flag of a CSR array's data, indices and indptr; return it."""
    for part in (matrix.data, matrix.indices, matrix.indptr):
        part.flags.writeable = False
    return matrix
