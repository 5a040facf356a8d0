"""Disturbance sets for robust SLS-MPC: :class:`DisturbanceSet` and the built-in sets.

Every disturbance set derives from :class:`DisturbanceSet`, the one interface the engines use: the support
function on constraint rows, the Euclidean projection, and the tightening the conic path builds. The
engines never branch on the set's class.
"""

from __future__ import annotations

import abc
import math
import numbers
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_matrix, as_real_array, check_numeric
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError, NotSupportedError, SolverError
from slspy.mpc.constraints import _bounds, _check_order, signed_rows

__all__ = [
    "DisturbanceSet",
    "PolytopicDisturbance",
    "LocallyBoundedDisturbance",
    "EllipsoidalDisturbance",
    "as_disturbance_set",
]


class DisturbanceSet(abc.ABC):
    r"""The per-step disturbance set ``W`` of robust SLS-MPC (``w(t) in W`` at every step).

    The one interface every engine uses (the conic path, DLMPC, the terminal sets, the controller's
    persistence); no engine branches on the class of a set. A subclass overrides the three abstract methods

    * :meth:`support` -- the support function ``h_W(H_r) = max {H_r w : w in W}`` of every row of ``H``
      (terminal-set margins, the robust tightening of a fixed response);
    * :meth:`project` -- the Euclidean projection onto ``W`` (sampling disturbances inside the set);
    * :meth:`conic_tightening` -- the conic path's tightening of ``H z(k) <= h`` over the responses to
      ``w(0..k-1)``: the set calls back the one method of the path's builder that matches it
      (``norm_tightening``, ``ellipsoid_tightening``, ``interval_tightening`` or ``dual_tightening``),

    and may override the structural queries :meth:`intervals`, :meth:`box_radii`, :meth:`halfspaces` and
    :attr:`stacked_bound` (defaults: the set has no such structure), which the engines use to pick an exact
    faster form. :attr:`second_order_cone` says whether the conic tightening has second-order cones. Bad
    sets (non-finite data, wrong shapes, an empty polytope) are refused at construction with typed errors.

    See Also
    --------
    PolytopicDisturbance, LocallyBoundedDisturbance, EllipsoidalDisturbance : the built-in sets.
    SLSMPC : takes a set as its ``disturbance``.

    Examples
    --------
    A per-step 2-norm ball, written as a subclass; its support function agrees with the same ball as a
    built-in ellipsoid, and with the points of the set its projection finds:

    >>> import numpy as np
    >>> from slspy.mpc import DisturbanceSet, EllipsoidalDisturbance
    >>> class Ball(DisturbanceSet):
    ...     # per-step disturbances with ||w(t)||_2 <= radius
    ...     def __init__(self, radius, n):
    ...         self.radius, self.n = float(radius), int(n)
    ...     @property
    ...     def n_states(self):
    ...         return self.n
    ...     def support(self, H):
    ...         return self.radius * np.linalg.norm(np.atleast_2d(H), axis=1)
    ...     def project(self, w):
    ...         w = np.asarray(w, dtype=float)
    ...         norms = np.linalg.norm(w, axis=-1, keepdims=True)
    ...         return w * np.minimum(1.0, self.radius / np.maximum(norms, 1e-300))
    ...     def conic_tightening(self, builder, cons, H, blocks):
    ...         return builder.ellipsoid_tightening(H, blocks, self.radius * np.eye(self.n))
    >>> W, H = Ball(0.1, 3), np.array([[1.0, -2.0, 2.0], [0.0, 1.0, 0.0]])
    >>> bool(np.allclose(W.support(H), EllipsoidalDisturbance(0.1, n_states=3).support(H)))
    True
    >>> far = W.project(10.0 * H)  # the points of W furthest along each row
    >>> bool(np.allclose(np.sum(H * far, axis=1), W.support(H)))
    True
    """

    #: the conic tightening has second-order cones (cvxpy's parametrized data then grow with the network)
    second_order_cone: bool = False
    #: the conic tightening works on localized maps (False: the conic path needs ``locality=None``)
    localized_tightening: bool = True
    #: what the set is called in messages
    label: str = "custom"

    @property
    def n_states(self) -> int | None:
        """The dimension of ``w`` the set is defined in (``None``: any)."""
        return None

    @abc.abstractmethod
    def support(self, H: Any) -> np.ndarray:
        """``max {H_r w : w in W}`` for every row ``H_r`` of ``H`` (shape ``(r, n)``); a vector of length ``r``."""

    @abc.abstractmethod
    def project(self, w: Any) -> np.ndarray:
        """The point of ``W`` nearest (2-norm) to ``w`` (shape ``(n,)``, or one point per row of ``(k, n)``)."""

    @abc.abstractmethod
    def conic_tightening(self, builder: Any, cons: list, H: sp.csr_array, blocks: list) -> Any:
        """The tightening of ``H z(k) <= h`` over the blocks ``Phi^{k,1..k}`` of the conic path's ``builder``."""

    def intervals(self, n: int) -> tuple[np.ndarray, np.ndarray] | None:
        """``(lb, ub)`` when ``W = {lb <= w <= ub}`` entry-wise, else ``None``."""
        return None

    def box_radii(self, n: int) -> np.ndarray | None:
        """``rad`` when ``W = {|w_j| <= rad_j}`` (a finite box centred at 0, given as such), else ``None``."""
        return None

    def halfspaces(self) -> tuple[sp.csr_array, np.ndarray] | None:
        """``(Gbar, gbar)`` with ``W = {Gbar w <= gbar}`` (a polytope), else ``None``."""
        return None

    @property
    def stacked_bound(self) -> float | None:
        """``sigma`` when the set bounds the stacked sequence, ``||(w(0), ..., w(T-2))||_2 <= sigma``."""
        return None

    def fields(self) -> dict[str, Any]:
        """The constructor arguments that rebuild the set (what a saved controller file stores)."""
        raise NotSupportedError(f"{type(self).__name__} cannot be saved: override fields() and from_fields().")

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> DisturbanceSet:
        """The set rebuilt from :meth:`fields` (read back from a file)."""
        return cls(**fields)

    def _rows(self, H: Any) -> np.ndarray:
        H = H.toarray() if sp.issparse(H) else np.atleast_2d(np.asarray(H, dtype=float))
        n = self.n_states
        if H.ndim != 2 or (n is not None and H.shape[1] != n):
            raise DimensionError(f"{type(self).__name__}: the rows must have {n} columns (one per state); got "
                                 f"shape {H.shape}.")
        return H

    def _points(self, w: Any) -> tuple[np.ndarray, bool]:
        check_numeric(w, "w", what="a point or rows of points")
        w = np.asarray(w, dtype=float)
        single = w.ndim == 1
        w = np.atleast_2d(w)
        n = self.n_states
        if w.ndim != 2 or (n is not None and w.shape[1] != n):
            raise DimensionError(f"{type(self).__name__}.project: w must have {n} entries per point; got shape "
                                 f"{w.shape}.")
        if not np.isfinite(w).all():
            raise InvalidValueError(f"{type(self).__name__}.project: w has non-finite entries.")
        return w, single


class PolytopicDisturbance(DisturbanceSet):
    """Disturbances ``w(t)`` with ``lower <= G w(t) <= upper`` at every step (a polytope when bounded).

    Parameters
    ----------
    G : array_like or scipy.sparse, shape (q, n_states)
    lower, upper : float, array_like of length q, or None
        As in :class:`LinearConstraint`; infinite entries drop that side of the row.

    See Also
    --------
    DisturbanceSet : the interface it implements.
    LinearConstraint : the same two-sided rows, for states and inputs.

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
    >>> W = PolytopicDisturbance(np.eye(3), lower=-0.1, upper=0.1)
    >>> W.G.shape, W.support(np.ones((1, 3))).round(3).tolist()
    ((3, 3), [0.3])
    """

    label = "polytopic"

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

    @property
    def n_states(self) -> int:
        return int(self.G.shape[1])

    def fields(self) -> dict[str, Any]:
        return {"G": self.G, "lower": self.lower, "upper": self.upper}

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> PolytopicDisturbance:
        return cls(fields["G"], lower=fields["lower"], upper=fields["upper"])

    def dense_G(self) -> np.ndarray:
        """``G`` as a dense array."""
        return self.G.toarray() if sp.issparse(self.G) else np.asarray(self.G)

    def support(self, H: Any) -> np.ndarray:
        """One LP per non-zero row (HiGHS): ``max {H_r w : lower <= G w <= upper}``.

        Raises :class:`~slspy.InvalidValueError` when the set is unbounded along a row.
        """
        from scipy.optimize import linprog

        H = self._rows(H)
        Gbar, gbar = self.halfspaces()
        out = np.zeros(H.shape[0])
        for i, c in enumerate(H):
            if not np.any(c):
                continue
            res = linprog(-c, A_ub=Gbar, b_ub=gbar, bounds=(None, None), method="highs")
            if res.status == 3:
                raise InvalidValueError("the disturbance set lower <= G w <= upper is unbounded in a direction the "
                                        "constraints see; bound every disturbance entry (G with full column rank "
                                        "and finite bounds).")
            if res.status != 0:
                raise InvalidValueError(f"the support function of the disturbance set failed: {res.message}")
            out[i] = -float(res.fun)
        return out

    def project(self, w: Any) -> np.ndarray:
        """Clipping for a set of intervals, otherwise one QP per point (Clarabel)."""
        w, single = self._points(w)
        box = self.intervals(w.shape[1])
        if box is not None:
            out = np.clip(w, box[0], box[1])
            return out[0] if single else out
        import clarabel

        Gbar, gbar = self.halfspaces()
        A = sp.csc_array(Gbar)
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
        P = sp.csc_array(sp.identity(w.shape[1], format="csc"))
        out = np.empty_like(w)
        for k, point in enumerate(w):  # min ||v - w||^2 / 2 s.t. Gbar v <= gbar
            result = clarabel.DefaultSolver(P, -point, A, gbar, [clarabel.NonnegativeConeT(gbar.size)],
                                            settings).solve()
            if str(result.status) not in ("Solved", "AlmostSolved"):
                raise SolverError(f"Clarabel stopped with status {result.status} projecting onto the polytope.")
            out[k] = np.asarray(result.x)
        return out[0] if single else out

    def conic_tightening(self, builder: Any, cons: list, H: sp.csr_array, blocks: list) -> Any:
        if builder.intervals is not None:  # the multipliers eliminated (a box)
            return builder.interval_tightening(cons, H, blocks, self)
        return builder.dual_tightening(cons, H, blocks, self)

    def intervals(self, n: int) -> tuple[np.ndarray, np.ndarray] | None:
        """``(lb, ub)`` when every row of ``G`` touches one entry; ``None`` when a row touches two or an interval
        is empty (both are left to the general multiplier form)."""
        G = sp.csr_array(self.G)
        G.eliminate_zeros()
        counts = np.diff(G.indptr)
        if np.any(counts > 1):
            return None
        lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
        for r in np.flatnonzero(counts == 1):
            j, g = int(G.indices[G.indptr[r]]), float(G.data[G.indptr[r]])
            lo, up = self.lower[r] / g, self.upper[r] / g
            if g < 0:
                lo, up = up, lo
            lb[j], ub[j] = max(lb[j], lo), min(ub[j], up)
        if np.any(lb > ub):
            return None
        return lb, ub

    def box_radii(self, n: int) -> np.ndarray | None:
        """The radii when ``G`` is square and diagonal (non-zero diagonal) with finite bounds symmetric about 0."""
        G = sp.csr_array(self.G)
        G.eliminate_zeros()
        if G.shape != (n, n) or G.nnz != n:
            return None
        diag = G.diagonal()
        lower, upper = self.lower, self.upper
        if not (np.all(diag != 0) and np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            return None
        lw, uw = np.minimum(lower / diag, upper / diag), np.maximum(lower / diag, upper / diag)
        if np.all(np.abs(lw + uw) <= 1e-14 * (np.abs(lw) + np.abs(uw))):
            return uw
        return None

    def halfspaces(self) -> tuple[sp.csr_array, np.ndarray]:
        """``Gbar w <= gbar`` from ``lower <= G w <= upper`` (finite sides of non-zero rows, :func:`signed_rows`)."""
        G = sp.csr_array(self.G)
        nonzero = np.asarray(abs(G).sum(axis=1)).ravel() > 0
        Gbar, gbar = signed_rows(G, np.where(nonzero, self.lower, -np.inf), np.where(nonzero, self.upper, np.inf))
        return sp.csr_array(Gbar), np.asarray(gbar, dtype=float)

    def __repr__(self) -> str:
        return f"PolytopicDisturbance(G of shape {self.G.shape})"


class LocallyBoundedDisturbance(DisturbanceSet):
    r"""Disturbances bounded in 2-norm by ``sigma``; the tightening is row-wise ``sigma ||H_r \Psi_w||_2``.

    Over the horizon, the tightened row ``r`` holds for every stacked
    disturbance ``(w(0), ..., w(T-2))`` of 2-norm at most ``sigma``; in
    closed loop (only ``w(0)`` is realized before the next re-solve) this
    covers every ``w(t)`` with ``||w(t)||_2 <= sigma``: the per-step set of
    :meth:`support` and :meth:`project` is that ball.

    Parameters
    ----------
    sigma : float
        The bound (finite, ``>= 0``).

    See Also
    --------
    DisturbanceSet : the interface it implements.
    EllipsoidalDisturbance : a bound on each step instead of the stacked sequence.

    Examples
    --------
    >>> from slspy.mpc import LocallyBoundedDisturbance
    >>> LocallyBoundedDisturbance(sigma=0.5).sigma
    0.5
    """

    second_order_cone = True
    label = "locally bounded"

    def __init__(self, *, sigma: Any) -> None:
        if isinstance(sigma, (bool, np.bool_)) or not isinstance(sigma, numbers.Real):
            raise InvalidTypeError(f"sigma must be a finite number >= 0; got {sigma!r} ({type(sigma).__name__}).")
        sigma = float(sigma)
        if not np.isfinite(sigma) or sigma < 0:
            raise InvalidValueError(f"sigma must be a finite number >= 0; got {sigma}.")
        self.sigma = sigma

    def support(self, H: Any) -> np.ndarray:
        """``sigma ||H_r||_2`` for every row."""
        return self.sigma * np.linalg.norm(self._rows(H), axis=1)

    def project(self, w: Any) -> np.ndarray:
        """``w`` scaled onto the ball ``||w||_2 <= sigma`` when outside it."""
        w, single = self._points(w)
        norm = np.linalg.norm(w, axis=1)
        factor = np.where(norm > self.sigma, self.sigma / np.where(norm > 0, norm, 1.0), 1.0)
        out = w * factor[:, None]
        return out[0] if single else out

    def conic_tightening(self, builder: Any, cons: list, H: sp.csr_array, blocks: list) -> Any:
        return builder.norm_tightening(H, blocks, self.sigma)

    def box_radii(self, n: int) -> np.ndarray | None:
        """``sigma = 0`` is the box of radius 0 (no disturbance)."""
        return np.zeros(n) if self.sigma == 0.0 else None

    @property
    def stacked_bound(self) -> float:
        return self.sigma

    def fields(self) -> dict[str, Any]:
        return {"sigma": self.sigma}

    def __repr__(self) -> str:
        return f"LocallyBoundedDisturbance(sigma={self.sigma:g})"


class EllipsoidalDisturbance(DisturbanceSet):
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

    See Also
    --------
    DisturbanceSet : the interface it implements.
    LocallyBoundedDisturbance : a 2-norm bound on the stacked sequence instead of each step.

    Examples
    --------
    >>> from slspy.mpc import EllipsoidalDisturbance
    >>> EllipsoidalDisturbance(0.1, n_states=3).E.shape
    (3, 3)
    """

    second_order_cone = True
    localized_tightening = False  # the per-time norms are not restricted to the reachable entries yet
    label = "ellipsoidal"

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

    @property
    def n_states(self) -> int:
        return int(self.E.shape[0])

    def support(self, C: Any) -> np.ndarray:
        """The support function ``max {c' w : w in W} = ||E' c||_2`` for each row ``c`` of ``C``."""
        if sp.issparse(C) or np.ndim(C) == 2:
            C = self._rows(C)
        else:  # one row
            C = np.atleast_2d(np.asarray(C, dtype=float))
        return np.linalg.norm(C @ self.E, axis=1)

    def project(self, w: Any) -> np.ndarray:
        r"""The nearest point of ``{E e : ||e|| <= 1}``.

        With the thin SVD ``E = U S V'`` the set is ``{U S z : ||z|| <= 1}``; the nearest point to ``w`` has
        ``z = S (S^2 + mu I)^{-1} U' w`` with the smallest ``mu >= 0`` that gives ``||z|| <= 1`` (the
        trust-region condition), found by bisection on the monotone ``||z(mu)||``.
        """
        w, single = self._points(w)
        U, s, _ = np.linalg.svd(self.E, full_matrices=False)
        keep = s > max(self.E.shape) * np.finfo(float).eps * (s[0] if s.size else 0.0)
        U, s = U[:, keep], s[keep]
        b = w @ U  # (k, r)
        out = np.empty_like(w)
        for i, bi in enumerate(b):
            def z_of(mu: float, bi: np.ndarray = bi) -> np.ndarray:
                return s * bi / (s * s + mu)

            if np.linalg.norm(bi / s) <= 1.0:  # inside (mu = 0)
                z = bi / s
            else:
                lo, hi = 0.0, max(1.0, float(np.max(s) * np.linalg.norm(bi)))
                while np.linalg.norm(z_of(hi)) > 1.0:
                    hi *= 2.0
                for _ in range(200):
                    mid = 0.5 * (lo + hi)
                    if np.linalg.norm(z_of(mid)) > 1.0:
                        lo = mid
                    else:
                        hi = mid
                    if hi - lo <= 4.0 * np.finfo(float).eps * hi:
                        break
                z = z_of(hi)
            out[i] = U @ (s * z)
        return out[0] if single else out

    def conic_tightening(self, builder: Any, cons: list, H: sp.csr_array, blocks: list) -> Any:
        return builder.ellipsoid_tightening(H, blocks, self.E)

    def fields(self) -> dict[str, Any]:
        return {"E": self.E}

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> EllipsoidalDisturbance:
        return cls(fields["E"])

    def __repr__(self) -> str:
        return f"EllipsoidalDisturbance(E of shape {self.E.shape})"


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


def as_disturbance_set(disturbance: Any, n: int) -> DisturbanceSet:
    """A :class:`DisturbanceSet` on ``n`` states from a set or a tagged tuple (the DLMPC solvers' input format).

    ``("polytopic", G, lower, upper)`` is :class:`PolytopicDisturbance`, ``("locally_bounded", sigma)``
    :class:`LocallyBoundedDisturbance`; a set is checked for its dimension. Typed errors name the bad part.
    """
    if isinstance(disturbance, DisturbanceSet):
        if disturbance.n_states is not None and disturbance.n_states != n:
            raise DimensionError(f"the disturbance set has {disturbance.n_states} columns (states) but the plant "
                                 f"has {n}; build it on {n} states.")
        return disturbance
    if not isinstance(disturbance, tuple) or not disturbance or not isinstance(disturbance[0], str):
        raise InvalidTypeError("disturbance must be ('polytopic', G, lower, upper), ('locally_bounded', sigma) or a "
                               f"DisturbanceSet (PolytopicDisturbance, LocallyBoundedDisturbance); got "
                               f"{disturbance!r}.")
    kind = disturbance[0]
    if kind == "locally_bounded":
        if len(disturbance) != 2:
            raise InvalidValueError("a locally bounded disturbance is ('locally_bounded', sigma).")
        sigma = disturbance[1]
        check_numeric(sigma, "sigma", what="a number >= 0")
        if np.ndim(sigma) != 0 or not (math.isfinite(float(sigma)) and float(sigma) >= 0):
            raise InvalidValueError(f"sigma must be a finite number >= 0; got {sigma!r}.")
        return LocallyBoundedDisturbance(sigma=float(sigma))
    if kind != "polytopic":
        raise InvalidValueError(f"disturbance kind must be 'polytopic' or 'locally_bounded'; got {kind!r}.")
    if len(disturbance) != 4:
        raise InvalidValueError("a polytopic disturbance is ('polytopic', G, lower, upper).")
    G = sp.csr_array(as_matrix(disturbance[1], "G", allow_sparse=True))
    if G.shape[1] != n:
        raise DimensionError(f"the disturbance's G must have {n} columns (one per state); got shape {G.shape}.")
    q = G.shape[0]
    bounds = []
    for name, value, default in (("lower", disturbance[2], -np.inf), ("upper", disturbance[3], np.inf)):
        if value is None:
            arr = np.full(q, default)
        else:
            check_numeric(value, f"disturbance {name}", what="a vector of numbers (+-inf allowed)")
            arr = np.array(value, dtype=float).reshape(-1) if np.ndim(value) else np.full(q, float(value))
        if arr.shape != (q,):
            raise DimensionError(f"the disturbance's {name} must have {q} entries (one per row of G); got "
                                 f"shape {arr.shape}.")
        if np.isnan(arr).any():
            raise InvalidValueError(f"the disturbance's {name} contains NaN; use +-inf for a missing bound.")
        bounds.append(arr)
    lower, upper = bounds
    if np.any(lower > upper):
        raise InvalidValueError("the disturbance's lower bound exceeds its upper bound.")
    return PolytopicDisturbance(G, lower=lower, upper=upper)


