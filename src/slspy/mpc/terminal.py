r"""Terminal ingredients for SLS-MPC: a (robust) positively invariant terminal set and its gauge.

For a terminal controller ``u = K x`` (any gain: a localized one, or the LQR
gain by default) the closed loop ``x+ = A_K x + w``, ``A_K = A + B2 K``, and
the constraints ``H_x x <= h_x`` (states) and ``H_u K x <= h_u`` (inputs), the
**maximal (robust) positively invariant set** is

.. math::

    \mathcal O_\infty = \{x :\ H A_K^k x \le h - \textstyle\sum_{j<k} h_W(H A_K^j)\ \ \forall k \ge 0\},

with ``h_W`` the support function of the disturbance set (zero for the
nominal set). :meth:`TerminalSet.maximal` computes it by the algorithm of
Gilbert & Tan (1991) (and Kolmanovsky & Gilbert 1998 for the robust set):
rows for ``k = 0, 1, 2, ...`` are added until every row of step ``k + 1`` is
implied by the rows so far (one linear program per row, HiGHS); then the set
is invariant, since the rows of step ``k + 1`` are exactly those that make
``A_K O + W`` lie inside ``O``. Implied rows are dropped as they are found, so
the description stays small.

:meth:`TerminalSet.invariance_margin` checks the property directly, by LP and
independently of how the set was built: for every row ``i``,
``max {F_i A_K x : F x <= f} + h_W(F_i) <= f_i``. The SLS-MATLAB toolbox's
``terminal_set.m`` keeps only the rows of steps 0 and 1 (one precursor step);
that set is not invariant in general, which this check shows
(``tests/mpc/test_mpc_terminal.py``).

The **gauge** ``V_f(x) = min {lambda >= 0 : x in lambda O} = max(0, max_i F_i x / f_i)``
(defined when ``0`` is in the interior, ``f > 0``) is ``<= 1`` exactly on the
set; it is the terminal cost the set provides.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from slspy._validation import as_count, as_flag, as_matrix, as_positive_float, as_vector, check_memory, check_numeric
from slspy.exceptions import DimensionError, InfeasibleError, InvalidTypeError, InvalidValueError, SolverError
from slspy.mpc.constraints import LinearConstraint
from slspy.mpc.disturbances import DisturbanceSet

__all__ = ["TerminalSet", "lqr_gain"]


def lqr_gain(A: Any, B2: Any, Q_sqrt: Any = None, R_sqrt: Any = None) -> np.ndarray:
    """The infinite-horizon LQR gain ``K`` (``u = K x``) of ``x+ = A x + B2 u``, cost ``|Q_sqrt x|^2 + |R_sqrt u|^2``.

    Raises
    ------
    InvalidValueError
        The Riccati equation has no stabilizing solution (e.g. an uncontrollable unstable mode).
    """
    import scipy.linalg as sla

    A = _dense(A, "A")
    n = A.shape[0]
    if A.shape != (n, n) or n == 0:
        raise DimensionError(f"A must be a nonempty square matrix; got shape {A.shape}.")
    B2 = _dense(B2, "B2")
    if B2.shape[0] != n or B2.shape[1] == 0:
        raise DimensionError(f"B2 must have {n} rows and at least one column; got shape {B2.shape}.")
    m = B2.shape[1]
    Qs = np.eye(n) if Q_sqrt is None else _dense(Q_sqrt, "Q_sqrt")
    Rs = np.eye(m) if R_sqrt is None else _dense(R_sqrt, "R_sqrt")
    if Qs.shape[1] != n or Rs.shape[1] != m:
        raise DimensionError(f"Q_sqrt must have {n} columns and R_sqrt {m}; got {Qs.shape} and {Rs.shape}.")
    with np.errstate(over="ignore", invalid="ignore"):  # huge weights overflow: refused below
        Q, R = Qs.T @ Qs, Rs.T @ Rs
        if not (np.isfinite(Q).all() and np.isfinite(R).all()):
            raise InvalidValueError("Q_sqrt' Q_sqrt or R_sqrt' R_sqrt overflows the float range; rescale the weights.")
        try:
            P = sla.solve_discrete_are(A, B2, Q, R)
            K = -np.linalg.solve(R + B2.T @ P @ B2, B2.T @ P @ A)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise InvalidValueError(f"the LQR Riccati equation has no stabilizing solution ({exc}); pass a "
                                    "stabilizing terminal gain K instead (or a positive definite R_sqrt' R_sqrt).") \
                from None
        A_cl = A + B2 @ K
    if not (np.isfinite(K).all() and np.isfinite(A_cl).all()) or np.max(np.abs(np.linalg.eigvals(A_cl))) >= 1.0:
        raise InvalidValueError("the LQR gain does not stabilize (A, B2); pass a stabilizing terminal gain K instead.")
    return K


def _dense(value: Any, name: str) -> np.ndarray:
    out = as_matrix(value, name, allow_sparse=True)
    # the construction is dense (one LP per row and step): refuse a huge plant before allocating its dense copy
    check_memory(8.0 * out.shape[0] * out.shape[1], f"a dense {out.shape[0]} x {out.shape[1]} copy of {name} for the "
                 "terminal set", advice="TerminalSet.maximal is a dense construction for plants of up to a few tens "
                 "of states; build the terminal set of a small subsystem, or do without a terminal set.")
    out = out.toarray() if hasattr(out, "toarray") else np.asarray(out, dtype=float)
    check_numeric(out, name)
    return out


def _linprog(c: np.ndarray, F: np.ndarray, f: np.ndarray) -> tuple[str, float]:
    """``max c x  s.t.  F x <= f``: ("optimal", value), ("unbounded", inf) or ("infeasible", nan)."""
    from scipy.optimize import linprog

    res = linprog(-c, A_ub=F, b_ub=f, bounds=(None, None), method="highs")
    if res.status == 0:
        return "optimal", float(-res.fun)
    if res.status == 3:
        return "unbounded", np.inf
    if res.status == 2:
        return "infeasible", np.nan
    raise SolverError(f"HiGHS failed on a terminal-set linear program: {res.message}")


def _support(disturbance: Any, C: np.ndarray) -> np.ndarray:
    """Support function ``h_W(c) = max {c w : w in W}`` for each row ``c`` of ``C`` (:meth:`DisturbanceSet.support`)."""
    if disturbance is None or C.shape[0] == 0:
        return np.zeros(C.shape[0])
    return disturbance.support(C)


def _rows(constraints: Any, dim: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    """``H v <= h`` from a list of LinearConstraint (finite bounds only)."""
    if constraints is None:
        constraints = []
    if isinstance(constraints, LinearConstraint):
        constraints = [constraints]
    if not isinstance(constraints, (list, tuple)):
        raise InvalidTypeError(f"{name} must be a LinearConstraint or a list of them; "
                               f"got {type(constraints).__name__}.")
    H, h = [np.zeros((0, dim))], [np.zeros(0)]
    for i, con in enumerate(constraints):
        if not isinstance(con, LinearConstraint):
            raise InvalidTypeError(f"{name}[{i}] must be a LinearConstraint; got {type(con).__name__}.")
        K = con.dense_K()
        if K.shape[1] != dim:
            raise DimensionError(f"{name}[{i}].K has {K.shape[1]} columns; it must have {dim}.")
        up, lo = np.isfinite(con.upper), np.isfinite(con.lower)
        H += [K[up], -K[lo]]
        h += [con.upper[up], -con.lower[lo]]
    return np.vstack(H), np.concatenate(h)


@dataclass(frozen=True)
class TerminalSet:
    """A polyhedron ``{x : F x <= f}`` with the closed loop and disturbance it was built for.

    Build it with :meth:`maximal`; ``F`` and ``f`` are read-only.

    Attributes
    ----------
    F, f : ndarray
        The rows (``(r, n)`` and ``(r,)``).
    A_cl : ndarray
        The terminal closed loop ``A + B2 K``.
    K : ndarray
        The terminal gain.
    disturbance : PolytopicDisturbance, LocallyBoundedDisturbance or None
    steps : int
        Steps ``k`` of the construction until the rows were implied (``k*`` of Gilbert & Tan).

    See Also
    --------
    SLSMPC : uses a terminal set as its terminal constraint.
    LinearConstraint : the constraints it is built inside.

    Examples
    --------
    For ``x+ = 0.5 x`` (``K = 0``) inside ``|x| <= 1`` the maximal invariant set is the constraint itself:

    >>> import numpy as np
    >>> from slspy.mpc import LinearConstraint, TerminalSet
    >>> box = LinearConstraint([[1.0]], lower=-1, upper=1)
    >>> X = TerminalSet.maximal([[0.5]], [[1.0]], [[0.0]], state_constraints=box)
    >>> sorted((X.f / np.abs(X.F[:, 0])).tolist())
    [1.0, 1.0]
    """

    F: np.ndarray
    f: np.ndarray
    A_cl: np.ndarray
    K: np.ndarray
    disturbance: Any = None
    steps: int = 0

    def __post_init__(self) -> None:
        for name in ("F", "A_cl", "K"):
            object.__setattr__(self, name, np.array(as_matrix(getattr(self, name), name)))
        object.__setattr__(self, "f", np.array(as_vector(self.f, "f", size=self.F.shape[0])))
        n = self.A_cl.shape[0]
        if self.A_cl.shape != (n, n) or self.F.shape[1] != n or self.K.shape[1] != n:
            raise DimensionError(f"TerminalSet needs A_cl (n, n), F (r, n) and K (m, n) with one n; got A_cl "
                                 f"{self.A_cl.shape}, F {self.F.shape}, K {self.K.shape}.")
        if self.disturbance is not None and not isinstance(self.disturbance, DisturbanceSet):
            raise InvalidTypeError("disturbance must be a PolytopicDisturbance, a LocallyBoundedDisturbance, an "
                                   "EllipsoidalDisturbance or None; "
                                   f"got {type(self.disturbance).__name__}.")
        object.__setattr__(self, "steps", as_count(self.steps, "steps"))
        for name in ("F", "f", "A_cl", "K"):
            getattr(self, name).setflags(write=False)

    @property
    def n_states(self) -> int:
        return self.A_cl.shape[0]

    @classmethod
    def maximal(cls, A: Any, B2: Any, K: Any = None, *, state_constraints: Any = None, input_constraints: Any = None,
                disturbance: Any = None, Q_sqrt: Any = None, R_sqrt: Any = None, max_steps: int = 200,
                max_rows: int = 20000, prune: bool = True, tol: float = 1e-9) -> TerminalSet:
        """The maximal (robust) positively invariant set of ``x+ = (A + B2 K) x + w`` inside the constraints.

        Parameters
        ----------
        A, B2 : array_like or scipy.sparse
            The plant ``x+ = A x + B2 u + w``.
        K : array_like, shape (m, n), optional
            The terminal gain ``u = K x``; default the LQR gain of ``Q_sqrt``, ``R_sqrt`` (:func:`lqr_gain`).
        state_constraints, input_constraints : LinearConstraint or list of them
            ``lower <= K_x x <= upper`` and ``lower <= K_u u <= upper`` (infinite bounds: none).
        disturbance : PolytopicDisturbance or LocallyBoundedDisturbance, optional
            ``w`` in this set at every step (robust invariance); ``None``: ``w = 0``.
        max_steps : int, default 200
            Limit on the steps ``k`` of the construction.
        max_rows : int, default 20000
            Limit on the rows of the description (each step costs one LP per candidate row).
        prune : bool, default True
            Drop the rows implied by the others once the set is found (one LP per row); the set is the
            same either way.
        tol : float, default 1e-9
            A row counts as implied when its LP maximum exceeds its bound by at most ``tol (1 + |bound|)``.

        Raises
        ------
        InvalidValueError
            ``A + B2 K`` is not stable, or no constraint is given.
        InfeasibleError
            The set is empty: the disturbance cannot be kept inside the constraints by ``K``.
        NotSupportedError
            The construction did not finish within ``max_steps`` (the constraints do not bound the states the
            closed loop reaches: constrain more states, or raise ``max_steps``), or the description
            exceeds ``max_rows``.
        """
        from slspy.exceptions import NotSupportedError

        A = _dense(A, "A")
        n = A.shape[0]
        if A.shape != (n, n) or n == 0:
            raise DimensionError(f"A must be a nonempty square matrix; got shape {A.shape}.")
        B2 = _dense(B2, "B2")
        if B2.shape[0] != n or B2.shape[1] == 0:
            raise DimensionError(f"B2 must have {n} rows and at least one column; got shape {B2.shape}.")
        m = B2.shape[1]
        K = lqr_gain(A, B2, Q_sqrt, R_sqrt) if K is None else _dense(K, "K")
        if K.shape != (m, n):
            raise DimensionError(f"K must have shape ({m}, {n}) (u = K x); got {K.shape}.")
        if disturbance is not None and not isinstance(disturbance, DisturbanceSet):
            raise InvalidTypeError("disturbance must be a PolytopicDisturbance, a LocallyBoundedDisturbance, an "
                                   "EllipsoidalDisturbance or None; "
                                   f"got {type(disturbance).__name__}.")
        if disturbance is not None and disturbance.n_states not in (None, n):
            raise DimensionError(f"the disturbance set is defined on {disturbance.n_states} states but the system has "
                                 f"{n}; its G (or E) must have {n} state columns (w enters every state).")
        max_steps = as_count(max_steps, "max_steps", minimum=1)
        max_rows = as_count(max_rows, "max_rows", minimum=1)
        prune = as_flag(prune, "prune")
        tol = as_positive_float(tol, "tol")
        with np.errstate(over="ignore", invalid="ignore"):
            A_cl = A + B2 @ K
        if not np.isfinite(A_cl).all():
            raise InvalidValueError("A + B2 K overflows the float range (entries too large); rescale the plant or K.")
        radius = float(np.max(np.abs(np.linalg.eigvals(A_cl))))
        if radius >= 1.0:
            raise InvalidValueError(f"A + B2 K has spectral radius {radius:.4g} >= 1; the terminal gain must stabilize "
                                    "the plant.")
        Hx, hx = _rows(state_constraints, n, "state_constraints")
        Hu, hu = _rows(input_constraints, m, "input_constraints")
        H = np.vstack([Hx, Hu @ K])
        h = np.concatenate([hx, hu])
        if H.shape[0] == 0:
            raise InvalidValueError("no finite constraint bound given: the invariant set would be all of R^n; pass "
                                    "state_constraints and/or input_constraints.")
        F, f = H, h
        power = np.eye(n)  # A_cl^k
        margin = np.zeros(H.shape[0])  # sum_{j<k} h_W(H A_cl^j)
        for k in range(1, max_steps + 1):
            margin = margin + _support(disturbance, H @ power)
            power = A_cl @ power
            cand, bound = H @ power, h - margin
            new = [i for i in range(cand.shape[0]) if not _implied(cand[i], bound[i], F, f, tol)]
            if not new:
                if _is_empty(F, f):
                    raise InfeasibleError("the terminal set is empty; loosen the constraints or change K.")
                if prune:
                    F, f = _prune(F, f, tol)
                return cls(F=F, f=f, A_cl=A_cl, K=K, disturbance=disturbance, steps=k - 1)
            F, f = np.vstack([F, cand[new]]), np.concatenate([f, bound[new]])
            if _is_empty(F, f):
                raise InfeasibleError(
                    f"the terminal set is empty (step {k}): K cannot keep the closed loop inside the constraints "
                    "against this disturbance set. Use a smaller disturbance set, looser constraints or another K.")
            if F.shape[0] > max_rows:
                raise NotSupportedError(
                    f"the invariant set needs more than max_rows={max_rows} rows after {k} steps (one LP per row "
                    "and step); raise max_rows, or constrain fewer directions.")
        raise NotSupportedError(
            f"the invariant-set construction did not finish in {max_steps} steps: the constraints do not bound the "
            "states the closed loop reaches (constrain every state, directly or through K), or raise max_steps.")

    # -- queries -----------------------------------------------------------------
    def contains(self, x: Any, *, tol: float = 1e-9) -> bool:
        """Whether ``F x <= f`` holds (to ``tol (1 + |f|)``)."""
        x = self._state(x)
        tol = as_positive_float(tol, "tol", allow_zero=True)
        return bool(np.all(self.F @ x <= self.f + tol * (1.0 + np.abs(self.f))))

    def gauge(self, x: Any) -> float:
        """``min {lambda >= 0 : x in lambda O} = max(0, max_i F_i x / f_i)``; ``<= 1`` exactly on the set.

        Raises
        ------
        InvalidValueError
            Some ``f_i <= 0``: ``0`` is not in the interior and the gauge is not finite everywhere.
        """
        if np.any(self.f <= 0):
            raise InvalidValueError("the gauge needs 0 in the interior of the set (every f_i > 0); this set has "
                                    f"{int(np.sum(self.f <= 0))} rows with f_i <= 0.")
        x = self._state(x)
        return float(max(0.0, np.max(self.F @ x / self.f))) if self.f.size else 0.0

    def invariance_margin(self) -> float:
        """``max_i [max {F_i A_K x : F x <= f} + h_W(F_i) - f_i]``, by LP; ``<= 0`` means (robustly) invariant."""
        images = self.F @ self.A_cl
        support = _support(self.disturbance, self.F)
        worst = -np.inf
        for i in range(self.F.shape[0]):
            status, value = _linprog(images[i], self.F, self.f)
            if status == "infeasible":
                return -np.inf  # the empty set is invariant
            worst = max(worst, value + support[i] - self.f[i])
        return float(worst)

    def is_invariant(self, *, tol: float = 1e-7) -> bool:
        """Whether :meth:`invariance_margin` is at most ``tol (1 + max |f|)``."""
        tol = as_positive_float(tol, "tol", allow_zero=True)
        return self.invariance_margin() <= tol * (1.0 + float(np.max(np.abs(self.f), initial=0.0)))

    def _state(self, x: Any) -> np.ndarray:
        return as_vector(x, "x", size=self.n_states)

    def __repr__(self) -> str:
        kind = "nominal" if self.disturbance is None else type(self.disturbance).__name__
        return f"TerminalSet(n={self.n_states}, rows={self.F.shape[0]}, steps={self.steps}, {kind})"


def _implied(a: np.ndarray, b: float, F: np.ndarray, f: np.ndarray, tol: float) -> bool:
    """Whether ``a x <= b`` holds on ``{F x <= f}``."""
    if not np.any(a):
        return b >= -tol
    status, value = _linprog(a, F, f)
    return status == "infeasible" or (status == "optimal" and value <= b + tol * (1.0 + abs(b)))


def _is_empty(F: np.ndarray, f: np.ndarray) -> bool:
    status, _ = _linprog(np.zeros(F.shape[1]), F, f)
    return status == "infeasible"


def _prune(F: np.ndarray, f: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Drop the rows implied by the others (and zero rows that hold)."""
    keep = np.ones(F.shape[0], dtype=bool)
    for i in range(F.shape[0]):
        if not np.any(F[i]):
            keep[i] = f[i] < -tol  # 0 <= f_i holds everywhere; 0 <= f_i < 0 makes the set empty
            continue
        others = keep.copy()
        others[i] = False
        if others.any() and _implied(F[i], f[i], F[others], f[others], tol):
            keep[i] = False
    return F[keep], f[keep]
