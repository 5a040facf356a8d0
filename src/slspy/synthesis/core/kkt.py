"""Direct solution of equality-constrained least squares through a sparse KKT system.

Solves ``min sum_i w_i ||M_i v - c_i||^2  s.t.  E v = e`` without a conic
solver. The KKT matrix ``[[H, E'], [E, -delta I]]`` with ``H = 2 sum w_i M_i'M_i
+ rho I`` is factorized once (sparse LU); tiny regularizations ``rho`` and
``delta`` make it non-singular even when locality makes some equations
redundant, and iterative refinement on the unregularized system removes their
bias. Every solution's residuals are checked: equations that cannot be met
raise :class:`~slspy.InfeasibleError`, as on the conic path.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy.exceptions import InfeasibleError, ResourceLimitError, SolverError
from slspy.synthesis.core.equations import equilibrate
from slspy.synthesis.core.quadratic import QuadraticObjective

spla = lazy_module("scipy.sparse.linalg")

__all__ = ["solve_equality_qp", "solve_dense_equality_qp", "equations_consistent"]


def _equations_hold(E, e: np.ndarray, v: np.ndarray, *, rel: float, absolute: float) -> tuple[bool, float]:
    """Whether every row of ``E v = e`` holds to ``rel`` of its own terms (plus ``absolute`` of the largest).

    Row-wise, so a badly scaled plant (tiny ``A``) is judged by its own terms
    and not hidden under the identity on the right-hand side.
    """
    if E.shape[0] == 0:
        return True, 0.0
    r = np.abs(E @ v - e)
    scale = abs(E) @ np.abs(v) + np.abs(e)
    big = max(1.0, float(scale.max(initial=0.0)))
    bound = rel * scale + absolute * big
    worst = float(np.max(r / np.maximum(scale, big * 1e-300)))
    return bool(np.all(r <= bound)), worst


def _kkt_solve(H, g, E, e, *, reg: float, refinements: int, diagonal: bool = False):
    n, k = H.shape[0], E.shape[0]
    if diagonal:  # scaled variables: regularize each one relative to its own curvature
        h = np.abs(H.diagonal())
        shift = sp.diags_array(reg * np.maximum(h, max(1e-300, float(h.max(initial=0.0)) * 1e-16)))
    else:
        shift = reg * max(1.0, float(abs(H).max()) if H.nnz else 1.0) * sp.identity(n)
    K_reg = sp.bmat([[H + shift, E.T], [E, -reg * sp.identity(k)]], format="csc")
    K_true = sp.bmat([[H, E.T], [E, None]], format="csr")
    rhs = np.concatenate([g, e])
    try:
        lu = spla.splu(K_reg)
    except RuntimeError as exc:  # exactly singular after regularization
        raise SolverError(f"the KKT system could not be factorized ({exc}).") from None
    except MemoryError as exc:  # SuperLU's fill did not fit
        raise ResourceLimitError(
            f"the sparse LU of the KKT system ({K_reg.shape[0]} rows, {K_reg.nnz} non-zeros) ran out of memory "
            f"({exc or 'MemoryError'}); make the problem smaller (a shorter horizon, fewer states) or sparser "
            "(a locality constraint)."
        ) from None
    sol = lu.solve(rhs)
    for _ in range(refinements):
        r = rhs - K_true @ sol
        if np.linalg.norm(r) <= 1e-15 * (1 + np.linalg.norm(rhs)):
            break
        sol = sol + lu.solve(r)
    return sol[:n], sol[n:]


def solve_dense_equality_qp(H, g: np.ndarray, E, e: np.ndarray, *, tol: float = 1e-9) -> np.ndarray | None:
    """``argmin 1/2 v'Hv - g'v`` s.t. ``E v = e`` by a rank-revealing (SVD) null-space method.

    For small or ill-conditioned problems: directions with singular values of
    ``E`` above ``max(E.shape) * eps * sigma_max`` are constrained, the rest
    are free. Returns ``None`` when the least-squares point leaves some row of
    ``E v = e`` unmet (to ``tol`` of the row's own terms): the equations are
    inconsistent.
    """
    Ed = E.toarray() if sp.issparse(E) else np.asarray(E, dtype=float)
    Hd = H.toarray() if sp.issparse(H) else np.asarray(H, dtype=float)
    n = Hd.shape[0]
    if Ed.shape[0] == 0:
        z, *_ = np.linalg.lstsq(Hd, g, rcond=None)
        return z
    # One SVD: the full V (its trailing rows span the null space) is square already when E has at least as
    # many rows as columns; only a wide E needs full_matrices, and then U is the smaller factor. (Two SVDs,
    # one with the full U of a tall E, took 33 s of a 34 s infeasible solve at 3000 variables.)
    u, sv, vt = np.linalg.svd(Ed, full_matrices=Ed.shape[0] < Ed.shape[1])
    rank = int(np.sum(sv > sv.max(initial=0.0) * max(Ed.shape) * np.finfo(float).eps))
    # v0: the least-squares point restricted to the numerically constrained directions.
    U_r, s_r, V_r = u[:, :rank], sv[:rank], vt[:rank].T
    v0 = V_r @ ((U_r.T @ e) / s_r) if rank else np.zeros(n)
    ok, _ = _equations_hold(sp.csr_array(Ed), e, v0, rel=tol, absolute=1e-12)
    if not ok:
        return None
    N = vt[rank:].T
    if N.shape[1] == 0:
        return v0
    z, *_ = np.linalg.lstsq(N.T @ Hd @ N, N.T @ (g - Hd @ v0), rcond=None)
    return v0 + N @ z


def solve_equality_qp(
    form: QuadraticObjective,
    E: sp.csr_array,
    e: np.ndarray,
    *,
    n: int,
    tol: float = 1e-9,
    max_refinements: int = 20,
    dense_limit: int = 3000,
    start: np.ndarray | None = None,
    infeasibility_check: Callable[[], str | None] | None = None,
) -> tuple[np.ndarray, float]:
    """Return ``(v, objective)``; raise InfeasibleError if ``E v = e`` has no solution.

    Every row of the returned solution satisfies its equation to ``tol`` of
    the row's own terms. When the regularized KKT solve cannot get there (an
    ill-conditioned but consistent system), it is retried with a far smaller
    regularization, then, for up to ``dense_limit`` variables, by a dense
    rank-revealing (SVD) null-space method; only equations that the
    least-squares point cannot meet are declared infeasible.

    Everything is done on balanced data: the equations equilibrated
    (:func:`~slspy.synthesis.core.equations.equilibrate`, from the column
    factors ``start`` when given: the variables' natural sizes), the objective
    normalized; the solution is mapped back exactly (powers of two).

    ``infeasibility_check``, when given, runs before the dense fallback: a
    cheaper structural test of the caller's (SLS: a rank test per column on
    its support) that returns why the equations have no solution, or ``None``;
    a reason raises :class:`~slspy.InfeasibleError` without the dense SVD.
    """
    H, g = form.normal_equations(n)
    H = sp.csr_array(H)
    # Balance the variables first (row/column Ruiz on the equations, powers of two): a plant with
    # B2 = 1e-8 I has input maps of size 1e8, which an unscaled factorization takes for rank
    # deficiency (and declares infeasible). The row-wise feasibility test below is invariant under
    # this scaling, so every judgement is relative to the data; ``v = c * y`` at the end.
    # The rows are balanced too (the multipliers change, not the solution), and the objective is
    # normalized to a largest curvature of about 1 (a positive factor leaves the minimizer alone), so that
    # the regularizations are small against every term of the balanced system.
    balance = equilibrate(E, start=start) if E.shape[0] else None
    c = None
    if balance is not None:
        r, c = balance
        H = sp.csr_array(sp.diags_array(c) @ H @ sp.diags_array(c))
        top = float(abs(H).max()) if H.nnz else 0.0
        sigma = float(np.exp2(-np.round(np.log2(top)))) if top > 0 else 1.0
        H, g = sigma * H, sigma * (c * g)
        E, e = sp.csr_array(sp.diags_array(r) @ E @ sp.diags_array(c)), r * e
    y = _solve_scaled(H, g, E, e, n=n, tol=tol, max_refinements=max_refinements, dense_limit=dense_limit,
                      diagonal_reg=c is not None, infeasibility_check=infeasibility_check)
    v = y if c is None else c * y
    return v, form.value(v)


def _solve_scaled(H, g, E, e, *, n: int, tol: float, max_refinements: int, dense_limit: int, diagonal_reg: bool,
                  infeasibility_check: Callable[[], str | None] | None = None):
    v, lam = _kkt_solve(H, g, E, e, reg=1e-10, refinements=max_refinements, diagonal=diagonal_reg)
    ok, worst = _equations_hold(E, e, v, rel=tol, absolute=1e-13)
    if not ok:
        v, lam = _kkt_solve(H, g, E, e, reg=1e-14, refinements=5 * max_refinements, diagonal=diagonal_reg)
        ok, worst = _equations_hold(E, e, v, rel=tol, absolute=1e-13)
    if not ok and infeasibility_check is not None:
        reason = infeasibility_check()
        if reason is not None:
            raise InfeasibleError(
                f"the achievability/structure equations have no solution ({reason}; worst row-wise relative "
                f"residual {worst:.2e} at the least-squares point): relax the locality, speed up communication or "
                "lengthen the horizon."
            )
    if not ok:
        if n <= dense_limit:
            dense = solve_dense_equality_qp(H, g, E, e, tol=tol)
            if dense is not None:
                return dense
        else:
            ls = spla.lsqr(E, e, atol=1e-15, btol=1e-15, iter_lim=20 * n)[0]
            if _equations_hold(E, e, ls, rel=tol, absolute=1e-12)[0]:
                raise SolverError(
                    "the equations are consistent but too ill-conditioned for the sparse KKT solve "
                    f"(worst row residual {worst:.2e}); use method='cvxpy'."
                )
        raise InfeasibleError(
            f"the achievability/structure equations have no solution (worst row-wise relative residual "
            f"{worst:.2e} at the least-squares point): relax the locality, speed up communication or lengthen "
            "the horizon."
        )
    # stationarity relative to its own terms: a badly scaled plant has huge multipliers, and its
    # residual is judged against them, not against the (possibly zero) linear term alone
    Hv, Elam = H @ v, E.T @ lam
    stat_res = np.linalg.norm(Hv - g + Elam) / (1.0 + np.linalg.norm(g) + np.linalg.norm(Hv) + np.linalg.norm(Elam))
    if stat_res > 1e-6:
        raise SolverError(f"the KKT solve is inaccurate (stationarity residual {stat_res:.2e}).")
    return v


def equations_consistent(E: sp.csr_array, e: np.ndarray, *, tol: float = 1e-9,
                         start: np.ndarray | None = None) -> bool:
    """Whether ``E v = e`` has a solution, judged on the balanced equations (one regularized KKT solve).

    Used to check a conic solver's claim of infeasibility on problems whose
    only constraints are these equations. ``start``: as in :func:`solve_equality_qp`.
    """
    n = E.shape[1]
    balance = equilibrate(E, start=start) if E.shape[0] else None
    if balance is not None:
        E, e = sp.csr_array(sp.diags_array(balance[0]) @ E @ sp.diags_array(balance[1])), balance[0] * e
    try:
        _solve_scaled(sp.identity(n, format="csr"), np.zeros(n), E, e, n=n, tol=tol, max_refinements=20,
                      dense_limit=3000, diagonal_reg=balance is not None)
    except InfeasibleError:
        return False
    except SolverError:
        return True  # consistent but ill-conditioned
    return True
