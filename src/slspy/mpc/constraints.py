"""Constraint and disturbance descriptions for SLS-MPC: :class:`LinearConstraint` and the two disturbance sets."""

from __future__ import annotations

import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_matrix, as_real_array, readonly
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError

__all__ = [
    "LinearConstraint",
    "PolytopicDisturbance",
    "LocallyBoundedDisturbance",
    "EllipsoidalDisturbance",
    "stack_constraints",
]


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


def _check_nonempty(G: Any, lower: np.ndarray, upper: np.ndarray) -> None:
    """Raise InvalidValueError when no ``w`` has ``lower <= G w <= upper``.

    Robust to an empty set means no tightening at all (LP duality gives ``-inf``), so every constraint would
    silently become vacuous. Rows of ``G`` on one entry each (a box) are checked by intersecting intervals;
    otherwise one feasibility LP (HiGHS) decides.
    """
    G = sp.csr_array(G)
    G.eliminate_zeros()
    counts = np.diff(G.indptr)
    zero = np.flatnonzero((counts == 0) & ((lower > 0) | (upper < 0)))
    if zero.size:
        raise InvalidValueError(f"PolytopicDisturbance: rows {zero[:5].tolist()} of G are zero but their bounds "
                                "exclude 0, so no disturbance satisfies them (the set is empty); fix the bounds or "
                                "drop the rows.")
    if np.all(counts <= 1):
        single = np.flatnonzero(counts == 1)
        cols, g = G.indices[G.indptr[single]], G.data[G.indptr[single]]
        with np.errstate(invalid="ignore", over="ignore"):  # +-inf / g is +-inf, never NaN (g != 0); tiny g: +-inf
            lo = np.where(g > 0, lower[single] / g, upper[single] / g)
            up = np.where(g > 0, upper[single] / g, lower[single] / g)
        lb = np.full(G.shape[1], -np.inf)
        ub = np.full(G.shape[1], np.inf)
        np.maximum.at(lb, cols, lo)
        np.minimum.at(ub, cols, up)
        bad = np.flatnonzero(lb > ub)
        if bad.size:
            j = int(bad[0])
            raise InvalidValueError(f"PolytopicDisturbance is empty: its rows on w[{j}] give {lb[j]:g} <= w[{j}] <= "
                                    f"{ub[j]:g} (entries {bad[:5].tolist()} have no value); fix the bounds.")
        return
    from scipy.optimize import linprog

    finite_up, finite_lo = np.isfinite(upper), np.isfinite(lower)
    A_ub = sp.vstack([G[finite_up], -G[finite_lo]], format="csr")
    b_ub = np.concatenate([upper[finite_up], -lower[finite_lo]])
    res = linprog(np.zeros(G.shape[1]), A_ub=A_ub, b_ub=b_ub, bounds=(None, None), method="highs")
    if res.status == 2:  # HiGHS proved infeasibility
        raise InvalidValueError("PolytopicDisturbance is empty: no w satisfies lower <= G w <= upper (a feasibility "
                                "LP proves it); fix the bounds or the rows of G.")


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


class PolytopicDisturbance:
    """Disturbances ``w(t)`` with ``lower <= G w(t) <= upper`` at every step (a polytope when bounded).

    Parameters
    ----------
    G : array_like or scipy.sparse, shape (q, n_states)
    lower, upper : float, array_like of length q, or None
        As in :class:`LinearConstraint`; infinite entries drop that side of the row.

    Notes
    -----
    The constraint tightening is exact (LP duality) for the set, with the
    multipliers restricted as described in :mod:`slspy.mpc`: a multiplier of
    row ``l`` of ``G`` may be non-zero for a constraint row only when every
    disturbance entry that row ``l`` touches can reach the constrained signal
    through the localized maps. For a box (``G`` diagonal) this is no restriction.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.mpc import PolytopicDisturbance
    >>> PolytopicDisturbance(np.eye(3), lower=-0.1, upper=0.1).G.shape
    (3, 3)
    """

    def __init__(self, G: Any, *, lower: Any = None, upper: Any = None) -> None:
        self.G = as_matrix(G, "G", allow_sparse=True)
        rows = self.G.shape[0]
        self.lower = _bounds(lower, "lower", rows, -np.inf)
        self.upper = _bounds(upper, "upper", rows, np.inf)
        _check_order(self.lower, self.upper, "PolytopicDisturbance")
        if not (np.isfinite(self.lower).any() or np.isfinite(self.upper).any()):
            raise InvalidValueError("PolytopicDisturbance has no finite bound: the disturbance set is unbounded and "
                                    "no constraint can be made robust to it; give finite lower/upper bounds.")
        _check_nonempty(self.G, self.lower, self.upper)

    def dense_G(self) -> np.ndarray:
        """``G`` as a dense array."""
        return self.G.toarray() if sp.issparse(self.G) else np.asarray(self.G)

    def __repr__(self) -> str:
        return f"PolytopicDisturbance(G of shape {self.G.shape})"


class LocallyBoundedDisturbance:
    r"""Disturbances bounded in 2-norm by ``sigma``; the tightening is row-wise ``sigma ||H_r \Psi_w||_2``.

    Over the horizon, the tightened row ``r`` holds for every stacked
    disturbance ``(w(0), ..., w(T-2))`` of 2-norm at most ``sigma``; in
    closed loop (only ``w(0)`` is realized before the next re-solve) this
    covers every ``w(t)`` with ``||w(t)||_2 <= sigma``.

    Parameters
    ----------
    sigma : float
        The bound (finite, ``>= 0``).

    Examples
    --------
    >>> from slspy.mpc import LocallyBoundedDisturbance
    >>> LocallyBoundedDisturbance(sigma=0.5).sigma
    0.5
    """

    def __init__(self, *, sigma: Any) -> None:
        if isinstance(sigma, (bool, np.bool_)) or not isinstance(sigma, numbers.Real):
            raise InvalidTypeError(f"sigma must be a finite number >= 0; got {sigma!r} ({type(sigma).__name__}).")
        sigma = float(sigma)
        if not np.isfinite(sigma) or sigma < 0:
            raise InvalidValueError(f"sigma must be a finite number >= 0; got {sigma}.")
        self.sigma = sigma

    def __repr__(self) -> str:
        return f"LocallyBoundedDisturbance(sigma={self.sigma:g})"


class EllipsoidalDisturbance:
    r"""Disturbances ``w(t) = E e(t)`` with ``||e(t)||_2 <= 1`` at every step (an ellipsoid, possibly degenerate).

    Over the horizon each constraint row ``r`` at prediction step ``k`` is
    tightened by the support function of the per-step sets,
    ``sum_j ||H_r Phi^{k,j} E||_2`` (one 2-norm per disturbance time ``j``; a
    second-order cone constraint), so the constraints hold for every sequence
    of such disturbances. This is the set of the fast-SLS benchmark (Leeman et
    al., 2024: ``||w(t)||_2 <= 0.1`` is ``E = 0.1 I``).

    Parameters
    ----------
    E : array_like, shape (n_states, n_e)
        The shape matrix; it may be rectangular or singular (a flat ellipsoid).
        A scalar ``s`` with ``n_states=n`` gives ``E = s I``.
    n_states : int, optional
        Only with a scalar ``E``.

    Examples
    --------
    >>> from slspy.mpc import EllipsoidalDisturbance
    >>> EllipsoidalDisturbance(0.1, n_states=3).E.shape
    (3, 3)
    """

    def __init__(self, E: Any, *, n_states: Any = None) -> None:
        if n_states is not None:
            if isinstance(n_states, (bool, np.bool_)) or not isinstance(n_states, numbers.Integral) or n_states < 1:
                raise InvalidTypeError(f"n_states must be a positive integer; got {n_states!r}.")
            if np.ndim(E) != 0:
                raise InvalidValueError("n_states is only for a scalar E (E = s I); pass the matrix E alone.")
            scale = as_real_array(E, "E")
            E = float(scale) * np.eye(int(n_states))
        if sp.issparse(E):
            E = E.toarray()
        E = np.array(as_matrix(E, "E"), dtype=float)
        if E.ndim != 2 or E.shape[0] == 0 or E.shape[1] == 0:
            raise DimensionError(f"E must be a nonempty (n_states, n_e) matrix; got shape {E.shape}.")
        if not np.isfinite(E).all():
            raise InvalidValueError("E has non-finite entries; the ellipsoid {E e : ||e|| <= 1} needs a finite E.")
        E.flags.writeable = False
        self.E = E

    def support(self, C: Any) -> np.ndarray:
        """The support function ``max {c' w : w in W} = ||E' c||_2`` for each row ``c`` of ``C``."""
        C = np.atleast_2d(np.asarray(C, dtype=float))
        return np.linalg.norm(C @ self.E, axis=1)

    def __repr__(self) -> str:
        return f"EllipsoidalDisturbance(E of shape {self.E.shape})"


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
