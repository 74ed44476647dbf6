"""Argument checks shared by the public entry points.

Every check raises ``TypeError`` or ``ValueError`` naming the argument, what was expected and what
came, before any state changes.
"""

from __future__ import annotations

import numbers

import numpy as np
import scipy.sparse as sp

__all__ = [
    "as_csr",
    "as_finite_array",
    "as_index_array",
    "as_positive_float",
    "as_nonnegative_array",
    "check_positive_number",
]


def as_csr(value: object, name: str) -> sp.csr_array:
    """Return ``value`` as a float64 CSR array with sorted indices and no explicit zeros."""
    if isinstance(value, (sp.sparray, sp.spmatrix)):
        matrix = sp.csr_array(value, dtype=np.float64)
    elif isinstance(value, np.ndarray) or isinstance(value, (list, tuple)):
        array = np.asarray(value)
        if array.dtype == object or not np.issubdtype(array.dtype, np.number):
            raise TypeError(f"{name} must be a numeric matrix; got dtype {array.dtype}")
        if array.ndim != 2:
            raise ValueError(f"{name} must be 2-D; got shape {array.shape}")
        matrix = sp.csr_array(array.astype(np.float64))
    else:
        raise TypeError(
            f"{name} must be a scipy sparse matrix or a 2-D array; got {type(value).__name__}"
        )
    matrix = matrix.copy()
    matrix.sum_duplicates()
    matrix.eliminate_zeros()
    matrix.sort_indices()
    return matrix


def as_finite_array(
    value: object, name: str, *, shape: tuple[int, ...] | None = None
) -> np.ndarray:
    """Return a float64 copy of ``value``; reject NaN and +-inf and a wrong shape."""
    array = _as_float_array(value, name)
    if shape is not None and array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}; got {array.shape}")
    if not np.all(np.isfinite(array)):
        bad = np.flatnonzero(~np.isfinite(array.ravel()))[0]
        raise ValueError(f"{name} must be finite; entry {bad} is {array.ravel()[bad]}")
    return array


def as_nonnegative_array(
    value: object, name: str, *, shape: tuple[int, ...] | None = None
) -> np.ndarray:
    """Return a finite, non-negative float64 copy of ``value``."""
    array = as_finite_array(value, name, shape=shape)
    if np.any(array < 0):
        bad = np.flatnonzero(array.ravel() < 0)[0]
        raise ValueError(f"{name} must be non-negative; entry {bad} is {array.ravel()[bad]}")
    return array


def _as_float_array(value: object, name: str) -> np.ndarray:
    if isinstance(value, (sp.sparray, sp.spmatrix)):
        value = value.toarray()
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be a numeric array; got {type(value).__name__}") from error
    return array


def as_index_array(value: object, name: str, *, n_states: int) -> np.ndarray:
    """Return sorted, unique int64 state indices in ``[0, n_states)``; reject empty sets."""
    array = np.asarray(value)
    if array.dtype == bool or not (array.size == 0 or np.issubdtype(array.dtype, np.integer)):
        raise TypeError(f"{name} must hold integer state indices; got dtype {array.dtype}")
    array = array.astype(np.int64).ravel()
    if array.size == 0:
        raise ValueError(f"{name} must not be empty")
    if array.min() < 0 or array.max() >= n_states:
        bad = array[(array < 0) | (array >= n_states)][0]
        raise ValueError(f"{name} must lie in [0, {n_states}); got {bad}")
    unique = np.unique(array)
    if unique.size != array.size:
        raise ValueError(f"{name} must not repeat a state; got {array.size - unique.size} repeats")
    return unique


def check_positive_number(value: object, name: str) -> None:
    """A ``ValueError`` unless ``value`` is a finite real number > 0 (bools refused): the
    check of positive settings (configs report every bad value as a ValueError)."""
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float, np.number))
        or not np.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"{name} must be a finite number > 0; got {value!r}")


def as_positive_float(value: object, name: str) -> float:
    """Return ``value`` as a finite float > 0."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number; got {type(value).__name__}")
    number = float(value)
    if not np.isfinite(number) or number <= 0:
        raise ValueError(f"{name} must be finite and > 0; got {number}")
    return number
