"""Constraint rows for SLS-MPC: :class:`LinearConstraint`, its bounds, and the stacked / signed row forms.

The disturbance sets are in :mod:`slspy.mpc.disturbances`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_matrix, as_real_array, readonly
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError

__all__ = ["LinearConstraint", "stack_constraints", "signed_rows"]


def _bounds(value: Any, name: str, rows: int, default: float) -> np.ndarray:
    """A bound vector of length ``rows``: ``None`` (and ``None`` entries) become ``default`` (+-inf)."""
    if value is None:
        return readonly(np.full(rows, default))
    if isinstance(value, (list, tuple)):
        value = [default if v is None else v for v in value]
    arr = as_real_array(value, name, what="a number or a vector of numbers (None or +-inf for no bound)")
    if arr.ndim == 0:
        arr = np.full(rows, float(arr))
    elif arr.ndim == 2 and 1 in arr.shape:
        arr = arr.reshape(-1)
    if arr.ndim != 1 or arr.shape[0] != rows:
        raise DimensionError(f"{name} must be a scalar or a vector of length {rows} (one per row of K); "
                             f"got shape {np.shape(value)}.")
    if np.isnan(arr).any():
        raise InvalidValueError(f"{name} contains NaN at entries {np.flatnonzero(np.isnan(arr))[:5].tolist()}; "
                                "use +-inf (or None) for 'no bound'.")
    return readonly(arr.copy())


def _check_order(lower: np.ndarray, upper: np.ndarray, what: str) -> None:
    bad = np.flatnonzero(lower > upper)
    if bad.size:
        i = int(bad[0])
        raise InvalidValueError(f"{what}: lower > upper at rows {bad[:5].tolist()} (row {i}: lower={lower[i]:g}, "
                                f"upper={upper[i]:g}); every lower bound must be <= its upper bound.")
    wrong = np.flatnonzero(np.isposinf(lower) | np.isneginf(upper))
    if wrong.size:
        raise InvalidValueError(f"{what}: rows {wrong[:5].tolist()} have lower=+inf or upper=-inf, which no value "
                                "satisfies; use -inf for no lower bound and +inf for no upper bound.")


class LinearConstraint:
    """``lower <= K v <= upper`` for a signal ``v`` (a predicted state or input); ``+-inf`` means no bound.

    Parameters
    ----------
    K : array_like or scipy.sparse, shape (r, dim)
        The constraint matrix (finite entries). ``dim`` is the number of states
        (for ``state_constraints``) or inputs (for ``input_constraints``).
    lower, upper : float, array_like of length r, or None, optional
        Bounds per row; a scalar applies to every row; ``None`` (or a ``None``
        entry) is no bound, as is ``-inf`` / ``+inf``. NaN is refused and
        ``lower <= upper`` is checked.

    Attributes
    ----------
    K : ndarray or scipy.sparse.csr_array (read-only)
    lower, upper : ndarray (read-only), shape (r,)

    See Also
    --------
    SLSMPC : takes them as ``state_constraints`` and ``input_constraints``.
    PolytopicDisturbance : the same rows as a disturbance set.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.mpc import LinearConstraint
    >>> box = LinearConstraint(np.eye(2), lower=-1.0, upper=[1.0, None])
    >>> box.upper.tolist()
    [1.0, inf]
    """

    def __init__(self, K: Any, *, lower: Any = None, upper: Any = None) -> None:
        self.K = as_matrix(K, "K", allow_sparse=True)
        rows = self.K.shape[0]
        self.lower = _bounds(lower, "lower", rows, -np.inf)
        self.upper = _bounds(upper, "upper", rows, np.inf)
        _check_order(self.lower, self.upper, "LinearConstraint")

    @property
    def n_rows(self) -> int:
        """Number of rows of ``K``."""
        return int(self.K.shape[0])

    def dense_K(self) -> np.ndarray:
        """``K`` as a dense array."""
        return self.K.toarray() if sp.issparse(self.K) else np.asarray(self.K)

    def __repr__(self) -> str:
        return f"LinearConstraint(K of shape {self.K.shape}, {self.n_rows} rows)"


def signed_rows(K: sp.csr_array, lower: np.ndarray, upper: np.ndarray) -> tuple[sp.csr_array, np.ndarray]:
    """``H v <= h`` from ``lower <= K v <= upper``: finite upper rows as ``K_r``, finite lower rows as ``-K_r``."""
    up = np.flatnonzero(np.isfinite(upper))
    lo = np.flatnonzero(np.isfinite(lower))
    H = sp.csr_array(sp.vstack([K[up], -K[lo]], format="csr")) if up.size + lo.size else sp.csr_array((0, K.shape[1]))
    return H, np.concatenate([upper[up], -lower[lo]])


def stack_constraints(constraints: Any, dim: int, name: str) -> tuple[sp.csr_array, np.ndarray, np.ndarray]:
    """Stack a list of :class:`LinearConstraint` on a signal of length ``dim`` into ``(K, lower, upper)``.

    ``K`` is a CSR array with ``r`` rows (``r = 0`` when the list is empty) and
    ``dim`` columns. Rows without any finite bound are kept (they constrain
    nothing); a wrong column count raises :class:`~slspy.DimensionError`
    naming the list entry.
    """
    if constraints is None:
        constraints = []
    if isinstance(constraints, LinearConstraint):
        constraints = [constraints]
    if not isinstance(constraints, Sequence) or isinstance(constraints, (str, bytes)):
        raise InvalidTypeError(f"{name} must be a list of LinearConstraint; got {type(constraints).__name__}.")
    blocks, lows, ups = [], [], []
    for i, c in enumerate(constraints):
        if not isinstance(c, LinearConstraint):
            raise InvalidTypeError(f"{name}[{i}] must be a LinearConstraint; got {type(c).__name__}. Build it with "
                                   "LinearConstraint(K, lower=..., upper=...).")
        if c.K.shape[1] != dim:
            raise DimensionError(f"{name}[{i}].K has {c.K.shape[1]} columns but the signal has {dim} entries; "
                                 f"K must have shape (rows, {dim}).")
        blocks.append(sp.csr_array(c.K))
        lows.append(c.lower)
        ups.append(c.upper)
    if not blocks:
        return sp.csr_array((0, dim)), readonly(np.zeros(0)), readonly(np.zeros(0))
    K = sp.csr_array(sp.vstack(blocks, format="csr"))
    return K, readonly(np.concatenate(lows)), readonly(np.concatenate(ups))
