"""Boundary validation shared by every component (private)."""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import DimensionError, InvalidValueError


def readonly(array: np.ndarray) -> np.ndarray:
    """Return ``array`` marked read-only (no copy)."""
    array.flags.writeable = False
    return array


def as_matrix(
    value: Any,
    name: str,
    *,
    shape: tuple[int | None, int | None] | None = None,
    allow_sparse: bool = False,
) -> np.ndarray | sp.csr_array:
    """Convert ``value`` to a finite 2-D float matrix, naming it in errors.

    Scalars become 1x1 matrices and 1-D arrays become columns, as in
    python-control. Sparse input stays sparse (CSR) when ``allow_sparse``.
    """
    if value is None:
        raise InvalidValueError(f"{name} is required; got None.")
    if np.iscomplexobj(value) if not sp.issparse(value) else np.iscomplexobj(value.data):
        raise InvalidValueError(f"{name} must be real; got complex entries.")
    if allow_sparse and sp.issparse(value):
        matrix = sp.csr_array(value, dtype=float)
        data = matrix.data
    else:
        if sp.issparse(value):
            value = value.toarray()
        try:
            matrix = np.array(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidValueError(
                f"{name} must be a numeric matrix; got {type(value).__name__} "
                f"that cannot be converted to float ({exc})."
            ) from None
        if matrix.ndim == 0:
            matrix = matrix.reshape(1, 1)
        elif matrix.ndim == 1:
            matrix = matrix.reshape(-1, 1)
        elif matrix.ndim != 2:
            raise DimensionError(
                f"{name} must be a 2-D matrix; got an array with {matrix.ndim} dimensions "
                f"and shape {matrix.shape}."
            )
        data = matrix
    if not np.all(np.isfinite(data)):
        raise InvalidValueError(
            f"{name} contains NaN or infinite entries; every entry must be finite."
        )
    if shape is not None:
        rows, cols = shape
        if (rows is not None and matrix.shape[0] != rows) or (
            cols is not None and matrix.shape[1] != cols
        ):
            want = f"({'any' if rows is None else rows}, {'any' if cols is None else cols})"
            raise DimensionError(f"{name} must have shape {want}; got {matrix.shape}.")
    if isinstance(matrix, np.ndarray):
        readonly(matrix)
    return matrix


def as_vector(value: Any, name: str, *, size: int) -> np.ndarray:
    """Convert ``value`` to a finite 1-D float vector of length ``size``."""
    if np.iscomplexobj(value):
        raise InvalidValueError(f"{name} must be real; got complex entries.")
    try:
        vector = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidValueError(
            f"{name} must be a numeric vector of length {size}; got {type(value).__name__}."
        ) from None
    if vector.ndim == 2 and 1 in vector.shape:
        vector = vector.reshape(-1)
    if vector.ndim == 0 and size == 1:
        vector = vector.reshape(1)
    if vector.ndim != 1 or vector.shape[0] != size:
        raise DimensionError(
            f"{name} must be a vector of length {size}; got shape {np.shape(value)}."
        )
    if not np.all(np.isfinite(vector)):
        raise InvalidValueError(f"{name} contains NaN or infinite entries.")
    return vector


def as_count(value: Any, name: str, *, minimum: int = 0) -> int:
    """Check that ``value`` is an integer >= ``minimum`` and return it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise InvalidValueError(
            f"{name} must be an integer >= {minimum}; got {value!r} ({type(value).__name__})."
        )
    if value < minimum:
        raise InvalidValueError(f"{name} must be an integer >= {minimum}; got {value}.")
    return int(value)


def as_positive_float(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Check that ``value`` is a finite real number > 0 (or >= 0) and return it."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InvalidValueError(f"{name} must be a real number; got {value!r}.")
    value = float(value)
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidValueError(f"{name} must be finite and {bound}; got {value}.")
    return value


def to_dense(matrix: Any) -> np.ndarray:
    """Dense ndarray view of a dense or sparse matrix."""
    return matrix.toarray() if sp.issparse(matrix) else np.asarray(matrix)


def as_fir(array: Any, name: str, *, min_taps: int = 1) -> np.ndarray:
    """Forward to :func:`slspy.fir.as_fir`, where the FIR check lives now.

    Kept so that old imports work; new code imports from :mod:`slspy.fir`.
    The import is deferred because :mod:`slspy.fir` itself imports this module.
    """
    from slspy.fir import as_fir as _as_fir

    return _as_fir(array, name, min_taps=min_taps)
