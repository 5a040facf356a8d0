"""Rank tests of achievability equations: small dense SVDs, a sparse least-squares test, the sweep over ``tau``.

Every test judges a row against its own terms (:data:`EQUATION_TOL`, the
equality tolerance of the solve paths), so that its answer agrees with a
solve. The equations come from the kernel
(:mod:`slspy.synthesis.core.achievability`), through
:mod:`.equations`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy.exceptions import SolverError
from slspy.synthesis.core.achievability import state_feedback_equations
from slspy.synthesis.core.equations import equilibrate
from slspy.synthesis.sls.diagnostics.equations import Equations, by_column, column_equations, column_supports

spla = lazy_module("scipy.sparse.linalg")
la = lazy_module("scipy.linalg")

__all__ = ["achievability_consistent", "first_failing_column", "EQUATION_TOL"]



#: row-wise relative tolerance of the equations (the one of :func:`slspy.synthesis.core.kkt.solve_equality_qp`)
EQUATION_TOL = 1e-9

#: below this many unknowns a system is tested densely (an SVD)
_DENSE_COUPLED = 600

#: the coupled output-feedback test sweeps over tau with dense factorizations of one tap up to this many unknowns
#: per tap; beyond, the sparse least-squares test of :func:`achievability_consistent` decides
SWEEP_MAX_TAP_UNKNOWNS = 3000

#: a column's equations get a dense rank test up to this many unknowns (a regularized sparse KKT solve beyond)
_DENSE_COLUMN = 600


def _holds(E: sp.csr_array, e: np.ndarray, v: np.ndarray) -> tuple[bool, int]:
    """Whether each row of ``E v = e`` holds to :data:`EQUATION_TOL` of its own terms; else the worst row.

    Row-wise as in :func:`slspy.synthesis.core.kkt.solve_equality_qp`; the
    absolute floor is relative to the data (``E``, ``e``), not to ``v``, so
    that a huge ``v`` cannot pass for a solution.
    """
    r = np.abs(E @ v - e)
    scale = abs(E) @ np.abs(v) + np.abs(e)
    floor = 1e-12 * max(1.0, float(np.abs(e).max(initial=0.0)), float(abs(E).max()) if E.nnz else 0.0)
    ok = r <= EQUATION_TOL * scale + floor
    if np.all(ok):
        return True, -1
    return False, int(np.argmax(r / (scale + floor)))

#: singular values below this fraction of the largest are treated as zero (directions that would need
#: coefficients ``1e10`` times the data: no solver returns them as a solution)
RANK_RTOL = 1e-10

#: a right-hand side is in the range when its component outside is at most this fraction of the data
RANGE_TOL = EQUATION_TOL

def _dense_consistent(E: np.ndarray, e: np.ndarray) -> tuple[bool, int]:
    """Rank-revealing (SVD) test of ``E v = e`` on a small dense system: ``(True, -1)`` or ``(False, worst row)``."""
    if E.shape[1] == 0:
        bad = np.flatnonzero(np.abs(e) > 0)
        return (True, -1) if bad.size == 0 else (False, int(bad[0]))
    u, s, _ = np.linalg.svd(E, full_matrices=False)
    rank = int(np.sum(s > RANK_RTOL * max(float(s.max(initial=0.0)), 1e-300)))
    Q = u[:, :rank]
    leftover = e - Q @ (Q.T @ e)
    if float(np.abs(leftover).max(initial=0.0)) <= RANGE_TOL * max(1.0, float(np.abs(e).max(initial=0.0))):
        return True, -1
    return False, int(np.argmax(np.abs(leftover)))

def achievability_consistent(E: Any, e: np.ndarray) -> tuple[bool, int]:
    """Whether the sparse system ``E v = e`` has a solution; else also the worst row at the least-squares point.

    Returns ``(True, -1)`` or ``(False, row)``. Small systems (up to 600
    unknowns): an SVD rank test on the balanced equations (Ruiz, rows and
    columns).
    Larger ones: the least-squares residual ``r`` from the regularized
    augmented system ``[[I, E], [E', -delta I]] [r; v] = [e; 0]`` (sparse LU,
    iterative refinement on the unregularized system); consistent when every
    row holds to ``1e-9`` of its own terms, inconsistent when ``r`` is a
    certificate (``||E' r||`` at most ``1e-9`` of ``|E|' |r|``, so that no
    solution exists by the Fredholm alternative). A case that is neither
    raises :class:`~slspy.SolverError`.
    """
    from slspy.synthesis.core.equations import equilibrate

    E = sp.csr_array(E, dtype=float)
    e = np.asarray(e, dtype=float)
    k = E.shape[1]
    if E.shape[0] == 0:
        return True, -1
    if k == 0:
        bad = np.flatnonzero(e != 0)
        return (True, -1) if bad.size == 0 else (False, int(bad[0]))
    # judged on the balanced equations (rows and columns, powers of two): relative to the data
    balance = equilibrate(E)
    Es = E
    if balance is not None:
        Es, e = sp.csr_array(sp.diags_array(balance[0]) @ E @ sp.diags_array(balance[1])), balance[0] * e
    if k <= _DENSE_COUPLED:
        return _dense_consistent(Es.toarray(), e)
    rows = Es.shape[0]
    scale = max(1.0, float(abs(Es).max()))
    delta = 1e-10 * scale
    eye = sp.identity(rows, format="csc")
    K_true = sp.csr_array(sp.bmat([[eye, Es], [Es.T, None]], format="csr"))
    K_reg = sp.bmat([[eye, Es], [Es.T, -delta * sp.identity(k)]], format="csc")
    rhs = np.concatenate([e, np.zeros(k)])
    try:
        lu = spla.splu(K_reg, permc_spec="MMD_AT_PLUS_A")
    except RuntimeError as exc:
        raise SolverError(f"the feasibility test could not factorize its augmented system ({exc}).") from None
    sol = lu.solve(rhs)
    for _ in range(30):
        res = rhs - K_true @ sol
        if np.linalg.norm(res) <= 1e-15 * (1.0 + np.linalg.norm(rhs)):
            break
        sol = sol + lu.solve(res)
    r, y = sol[:rows], sol[rows:]
    ok, worst = _holds(Es, e, y)
    if ok:
        return True, -1
    # the residual of the least-squares point: a certificate when E' r = 0 (to the tolerance) and r != 0
    r = e - Es @ y
    Etr = np.abs(Es.T @ r)
    size = abs(Es).T @ np.abs(r)
    if np.all(Etr <= EQUATION_TOL * (size + 1e-300)) or float(np.abs(Etr).max()) <= 1e-13 * float(r @ r):
        return False, worst
    raise SolverError(
        f"the feasibility test is inconclusive on {rows} equations in {k} unknowns (neither a solution nor "
        "a certificate of infeasibility to 1e-9): the equations are too ill-conditioned. Rescale the plant (the "
        "units of its states and inputs, so that A and B2 have entries of similar size), or test one locality "
        "by solving with it: (SLS(horizon=T, method='cvxpy') + H2() + Locality(d=d)).solve(system)."
    )

def _pivoted_rank(R: np.ndarray, tol: float) -> int:
    """Numerical rank from the diagonal of a column-pivoted QR factor (non-increasing in magnitude)."""
    diag = np.abs(np.diagonal(R)) if R.size else np.zeros(0)
    return int(np.sum(diag > tol))

def _range_of(M: np.ndarray, tol: float, svd: bool) -> tuple[np.ndarray, Any]:
    """An orthonormal basis of ``range(M)`` and a solver ``rhs -> z`` with ``M z = rhs`` on that range."""
    rows, cols = M.shape
    if M.size == 0:
        return np.zeros((rows, 0)), lambda rhs: np.zeros(cols)
    if svd:
        u, sv, vt = np.linalg.svd(M, full_matrices=False)
        rank = int(np.sum(sv > tol))
        U, V, S = u[:, :rank], vt[:rank].T, sv[:rank]
        return U, lambda rhs: V @ ((U.T @ rhs) / S)
    Q, R, piv = la.qr(M, mode="economic", pivoting=True, check_finite=False)
    rank = _pivoted_rank(R, tol)
    U, R11 = Q[:, :rank], R[:rank, :rank]

    def solve(rhs: np.ndarray) -> np.ndarray:
        z = np.zeros(cols)
        if rank:
            z[piv[:rank]] = la.solve_triangular(R11, U.T @ rhs, check_finite=False)
        return z

    return U, solve

def _affine_factor(M: np.ndarray, tol: float, svd: bool):
    """``(N, solve)`` for ``M v = rhs``: ``N`` orthonormal, spanning ``null(M)``; ``solve(rhs) = (x, leftover, rows)``.

    ``x`` is the solution in the row space when ``rhs`` is in the range;
    ``leftover`` the part of ``rhs`` that no ``v`` meets and ``rows`` the
    equation each of its entries belongs to.
    """
    rows, cols = M.shape
    if rows == 0:
        empty = (np.zeros(0), np.zeros(0, dtype=np.int64))
        return np.eye(cols), lambda rhs: (np.zeros(cols), *empty)
    if svd:
        u, sv, vt = np.linalg.svd(M, full_matrices=True)
        rank = int(np.sum(sv > tol))
        U, V, S = u[:, :rank], vt[:rank].T, sv[:rank]
        every = np.arange(rows)
        return vt[rank:].T, lambda rhs: (V @ ((U.T @ rhs) / S), rhs - U @ (U.T @ rhs), every)
    # M' Pi = Q R, so M = Pi R' Q' and M v = rhs  <=>  R11' w = c[:rank], R12' w = c[rank:] (c = Pi' rhs, w = Q_r' v)
    Q, R, piv = la.qr(M.T, mode="full", pivoting=True, check_finite=False)
    rank = _pivoted_rank(R, tol)
    Qr, R11t, R12t = Q[:, :rank], R[:rank, :rank].T, R[:rank, rank:].T

    def solve(rhs: np.ndarray):
        c = rhs[piv]
        w = la.solve_triangular(R11t, c[:rank], lower=True, check_finite=False) if rank else np.zeros(0)
        return Qr @ w, c[rank:] - R12t @ w, piv[rank:]

    return Q[:, rank:], solve

def _sweep_consistent(eqs: Equations, *, svd: bool = False) -> tuple[bool | None, int]:
    """Consistency of the time-banded equations by a forward sweep over ``tau``; ``None`` when undecided.

    Equation block ``tau`` couples the unknowns of taps ``tau`` and ``tau + 1``
    only: ``F_tau v_tau + G_tau v_{tau+1} = e_tau``. The sweep keeps the
    affine set ``S_tau = x_tau + range(N_tau)`` (``N_tau`` orthonormal) of the
    ``v_tau`` that satisfy blocks ``0..tau-1`` and passes it on by orthogonal
    projections: ``S_{tau+1} = {v : P G_tau v = P (e_tau - F_tau x_tau)}`` with
    ``P`` the projector onto the complement of ``range(F_tau N_tau)``. Ranks
    come from column-pivoted QR factorizations of one tap's blocks (or SVDs,
    ``svd=True``; pivots or singular values under ``1e-10`` of the data's
    scale count as zero); a block whose projected right-hand side cannot be
    met to ``1e-9`` of the data is inconsistent. When every block is
    consistent a solution is built backwards, refined (up to three times, with
    the same factorizations) and checked row by row against ``E v = e``
    (``None`` if that check fails).
    """
    E, e, T = eqs.E, eqs.e, eqs.T
    row_tau = eqs.row_tau()
    Ec = sp.csr_array(E)
    rows_at = [np.flatnonzero(row_tau == t) for t in range(T + 1)]
    vars_at = [np.flatnonzero(eqs.var_tau == t) for t in range(T + 2)]
    scale = max(1.0, float(abs(E).max()) if E.nnz else 1.0)
    tol = RANK_RTOL * scale
    blocks, factors, points = [], [], []
    N = np.eye(vars_at[0].size)
    x = np.zeros(vars_at[0].size)
    for t in range(T + 1):  # factorize tap by tap and sweep e at once: an inconsistent block stops it early
        sub = sp.csc_array(Ec[rows_at[t]]) if rows_at[t].size else sp.csc_array((0, E.shape[1]))
        F = sub[:, vars_at[t]].toarray()
        G = sub[:, vars_at[t + 1]].toarray() if t < T else np.zeros((rows_at[t].size, 0))
        U1, solve1 = _range_of(F @ N, tol, svd)
        N_next, solve2 = _affine_factor(G - U1 @ (U1.T @ G), tol, svd)
        blocks.append((F, G))
        factors.append((N, U1, solve1, solve2))
        N = N_next
        points.append(x)
        b = e[rows_at[t]] - F @ x
        x, leftover, where = solve2(b - U1 @ (U1.T @ b))
        if leftover.size:
            size = max(1.0, float(np.abs(e[rows_at[t]]).max(initial=0.0)),
                       scale * float(np.abs(points[-1]).max(initial=0.0)))
            if float(np.abs(leftover).max()) > RANGE_TOL * size:
                return False, int(rows_at[t][where[int(np.argmax(np.abs(leftover)))]])

    def forward(rhs: np.ndarray) -> list[np.ndarray]:
        """The particular points ``x_tau`` for another right-hand side (the same factorizations)."""
        x = np.zeros(vars_at[0].size)
        out = []
        for t in range(T + 1):
            (F, _), (_, U1, _, solve2) = blocks[t], factors[t]
            out.append(x)
            b = rhs[rows_at[t]] - F @ x
            x = solve2(b - U1 @ (U1.T @ b))[0]
        return out

    def backward(points: list[np.ndarray], rhs: np.ndarray) -> np.ndarray:
        """A solution: ``v_T`` in ``S_T``, then ``v_tau`` in ``S_tau`` with ``F v_tau = rhs_tau - G v_{tau+1}``."""
        v = np.zeros(E.shape[1])
        following = np.zeros(0)
        for t in range(T, -1, -1):
            (F, G), (N, _, solve1, _) = blocks[t], factors[t]
            x = points[t]
            here = x + N @ solve1(rhs[rows_at[t]] - F @ x - (G @ following if following.size else 0.0))
            v[vars_at[t]] = here
            following = here
        return v

    v = backward(points, e)
    ok, worst = _holds(E, e, v)
    for _ in range(3):
        if ok:
            break
        residual = e - E @ v
        v = v + backward(forward(residual), residual)
        ok, worst = _holds(E, e, v)
    return (True, -1) if ok else (None, worst)

def _column_blocks(eqs: Equations) -> tuple[dict[bytes, list[int]], dict[int, tuple[Any, Any, Any]]]:
    """State-feedback-like equations split by column: ``(columns grouped by their local equations, local systems)``.

    ``local[j] = (E_j, e_j, rows_j)`` for the first column ``j`` of each group,
    with ``rows_j`` the positions of its equations in ``eqs.E``.
    """
    E, e = eqs.E, eqs.e
    n_cols = next(iter(eqs.eq_shape.values()))[1]
    row_col = (eqs.row_global - next(iter(eqs.eq_offset.values()))) % n_cols
    var_col = eqs.var_col
    row_order = np.argsort(row_col, kind="stable")  # within a column: (tau, node) order
    var_order = np.argsort(var_col, kind="stable")  # within a column: (map, tau, node) order
    row_ptr = np.searchsorted(row_col[row_order], np.arange(n_cols + 1))
    var_ptr = np.searchsorted(var_col[var_order], np.arange(n_cols + 1))
    Ep = sp.csr_array(E[row_order][:, var_order])
    ep = e[row_order]
    groups: dict[bytes, list[int]] = {}
    local: dict[int, tuple[Any, Any]] = {}
    for j in range(n_cols):
        r0, r1, v0, v1 = row_ptr[j], row_ptr[j + 1], var_ptr[j], var_ptr[j + 1]
        a, b = Ep.indptr[r0], Ep.indptr[r1]
        indptr = Ep.indptr[r0 : r1 + 1] - a
        indices = Ep.indices[a:b] - v0
        data = Ep.data[a:b]
        rhs = ep[r0:r1]
        key = b"".join([np.int64(v1 - v0).tobytes(), indptr.astype(np.int64).tobytes(),
                        indices.astype(np.int64).tobytes(), data.tobytes(), rhs.tobytes()])
        if key not in groups:
            groups[key] = []
            local[j] = (sp.csr_array((data, indices, indptr), shape=(r1 - r0, v1 - v0)), rhs,
                        row_order[r0:r1])
        groups[key].append(j)
    return groups, local

def _first_failing_column(eqs: Equations) -> tuple[int, int] | None:
    """The first column whose local equations are inconsistent and its worst (global) equation row, else ``None``."""
    groups, local = _column_blocks(eqs)
    for members in groups.values():  # in the order of their first column: the first failure is the lowest column
        E, e, rows = local[members[0]]
        ok, worst = achievability_consistent(E, e)
        if not ok:
            return members[0], int(rows[worst])
    return None


def _worst_row(E: sp.csr_array, e: np.ndarray, *, tol: float = 1e-9) -> int | None:
    """Index of the worst-violated row at the least-squares point, or ``None`` if ``E v = e`` is solvable."""
    if E.shape[1] == 0:
        bad = np.flatnonzero(np.abs(e) > 0)
        return int(bad[0]) if bad.size else None
    # judged on the balanced equations (rows and columns, powers of two): relative to the data
    balance = equilibrate(E)
    Es = E
    if balance is not None:
        Es, e = sp.csr_array(sp.diags_array(balance[0]) @ E @ sp.diags_array(balance[1])), balance[0] * e
    if Es.shape[1] <= _DENSE_COLUMN:
        # an SVD rank test (the one of smallest_feasible_locality): a pivoted-QR least-squares point can be
        # huge on nearly dependent equations and then pass the row-wise test below
        ok, worst = _dense_consistent(Es.toarray(), e)
        return None if ok else worst
    else:  # a regularized sparse KKT solve (banded in tau): exact when it succeeds, a least-squares point if not
        from slspy.synthesis.core.kkt import _kkt_solve

        k = Es.shape[1]
        y, _ = _kkt_solve(sp.identity(k, format="csr"), np.zeros(k), Es, e, reg=1e-10, refinements=30)
    r = np.abs(Es @ y - e)
    scale = abs(Es) @ np.abs(y) + np.abs(e)
    big = max(1.0, float(scale.max(initial=0.0)))
    if np.all(r <= tol * (scale + big)):
        return None
    return int(np.argmax(r / (scale + big)))

def _first_failing_equation(E: sp.csr_array, e: np.ndarray, labels: list[tuple[int, int]],
                            fallback: int) -> list[int]:
    """The rows of an inconsistent ``E v = e`` that name the cause: the first equations in time that cannot hold.

    The worst row at the least-squares point is a poor name: least squares spreads the residual over every
    equation, and often the largest share lands on ``Phi_x[1] = I`` at the disturbed node, which holds on
    any support (its unknown is free). Instead: the smallest ``k`` such that the equations of taps
    ``0..k`` are already inconsistent (bisection), then a minimal set of equations of tap ``k`` that cannot
    hold together with those of taps ``0..k-1``. ``[fallback]`` (the worst row) when that search does not end.
    """
    taus = np.array([tau for tau, _ in labels])
    if taus.size == 0:
        return [fallback]

    def inconsistent(mask: np.ndarray) -> bool:
        return _worst_row(sp.csr_array(E[np.flatnonzero(mask)]), e[mask]) is not None

    lo, hi = -1, int(taus.max())  # taps 0..hi are inconsistent; 0..lo are consistent
    if not inconsistent(taus <= hi):
        return [fallback]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if inconsistent(taus <= mid):
            hi = mid
        else:
            lo = mid
    before = taus < hi
    rows = list(np.flatnonzero(taus == hi))
    if len(rows) > 64:  # bounded work in an error message
        return [fallback]
    # a deletion filter: drop each equation of tap ``hi`` that is not needed for the contradiction, leaving a
    # minimal set that cannot hold together (often several nodes: the actuators can cancel each alone)
    keep = list(rows)
    for k in rows:
        trial = [r for r in keep if r != k]
        mask = before.copy()
        mask[trial] = True
        if trial and inconsistent(mask):
            keep = trial
    return [int(k) for k in keep]

def first_failing_column(A: Any, B: Any, supp_x: Any, supp_u: Any, *, T: int, rhs: bool = True,
                         order: Any = None, refine: bool = False) -> tuple[int, tuple[int, int]] | None:
    """The first column ``j`` (in ``order``, default ``0..n-1``) without a solution, and its failing ``(tau, node)``.

    ``supp_x``/``supp_u`` are per-tap supports (lists of sparse boolean
    matrices, or ``None`` for unrestricted maps). The ``(tau, node)`` is the
    worst row at the least-squares point, or with ``refine`` the first
    equation in time that cannot hold (:func:`_first_failing_equation`,
    a few more rank tests: for an error message).
    """
    n = sp.csc_array(A).shape[0]
    m = sp.csc_array(B).shape[1]
    columns = range(n) if order is None else order
    supp_x, supp_u = by_column(supp_x), by_column(supp_u)
    terms = state_feedback_equations(A, B, T)[0].terms  # converted once, not once per column
    for j in columns:
        sx = column_supports(supp_x, j, n, T)
        su = column_supports(supp_u, j, m, T)
        E, e, labels = column_equations(A, B, sx, su, j if rhs else None, T, terms=terms)
        bad = _worst_row(E, e)
        if bad is not None:
            if refine:
                rows = _first_failing_equation(E, e, labels, bad)
                if len(rows) > 1:
                    return j, (labels[rows[0]][0], tuple(labels[r][1] for r in rows))
                bad = rows[0]
            return j, labels[bad]
    return None
