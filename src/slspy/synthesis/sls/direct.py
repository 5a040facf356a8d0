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

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from slspy.exceptions import InfeasibleError, SolverError
from slspy.synthesis.sls.modules import QuadraticForm

__all__ = ["solve_equality_qp"]


def solve_equality_qp(
    form: QuadraticForm,
    E: sp.csr_array,
    e: np.ndarray,
    *,
    n: int,
    tol: float = 1e-9,
    max_refinements: int = 20,
) -> tuple[np.ndarray, float]:
    """Return ``(v, objective)``; raise InfeasibleError if ``E v = e`` has no solution."""
    H = sp.csr_array((n, n))
    g = np.zeros(n)
    for w, M, c in form.terms:
        H = H + (2.0 * w) * (M.T @ M)
        g = g + (2.0 * w) * (M.T @ c)
    k = E.shape[0]
    scale = max(1.0, float(abs(H).max()) if H.nnz else 1.0)
    rho, delta = 1e-10 * scale, 1e-10
    K_reg = sp.bmat([[H + rho * sp.identity(n), E.T], [E, -delta * sp.identity(k)]], format="csc")
    K_true = sp.bmat([[H, E.T], [E, None]], format="csr")
    rhs = np.concatenate([g, e])
    try:
        lu = spla.splu(K_reg)
    except RuntimeError as exc:  # exactly singular after regularization: should not happen
        raise SolverError(f"the KKT system could not be factorized ({exc}).") from None
    sol = lu.solve(rhs)
    for _ in range(max_refinements):
        r = rhs - K_true @ sol
        if np.linalg.norm(r) <= 1e-14 * (1 + np.linalg.norm(rhs)):
            break
        sol = sol + lu.solve(r)
    v = sol[:n]
    eq_res = np.linalg.norm(E @ v - e) / (1.0 + np.linalg.norm(e))
    if eq_res > tol:
        raise InfeasibleError(
            f"the achievability/structure equations have no solution (relative residual {eq_res:.2e} "
            "at the least-squares point): relax the locality, speed up communication or lengthen the horizon."
        )
    stat_res = np.linalg.norm(H @ v - g + E.T @ sol[n:]) / (1.0 + np.linalg.norm(g))
    if stat_res > 1e-6:
        raise SolverError(f"the KKT solve is inaccurate (stationarity residual {stat_res:.2e}).")
    return v, form.value(v)
