"""No locality: every column shares one KKT matrix, and one Riccati recursion solves them all."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

# scipy.linalg loads with this package, not lazily: the first solve after ``from slspy.sls import SLS`` would
# otherwise pay its import (42 modules, some 50-100 ms); ``import slspy`` alone still does not load it
from scipy.linalg import lapack

from slspy.synthesis.sls.columns.plan import ColumnPlan

__all__ = ["solve_shared_columns"]


def _riccati_columns(A, B, Q, S, R, T: int, X1: np.ndarray):
    """All columns of the terminal-constrained finite-horizon LQR at once.

    ``min sum_{t=1}^T x'Qx + 2x'Su + u'Ru`` s.t. ``x_{t+1} = A x_t + B u_t``,
    ``x_1 = X1[:, j]``, ``x_{T+1} = 0``. The terminal constraint has the
    multiplier ``nu``: the cost-to-go is ``x'P x + 2 x'G nu + nu'H nu`` with
    ``P_{T+1} = 0, G_{T+1} = I, H_{T+1} = 0``, the control ``u = -K x - L nu``
    and ``nu = -H_1^{-1} G_1' x_1``. Returns ``(X, U, residual)`` with
    ``X (T+2, n, k)`` (``X[0] = 0``; ``X[T+1]``, the terminal state, ideally 0),
    ``U (T+1, m, k)`` (``U[0] = 0``) and the KKT residual (stationarity and the
    terminal constraint, each entry against the size of its own terms, so
    relative to the data whatever the scale of ``B``), or ``None`` when a
    factorization fails.
    """
    n, m = B.shape
    k = X1.shape[1]
    Ps = np.zeros((T + 2, n, n))  # P_t (P_{T+1} = 0)
    Gs = np.empty((T + 2, n, n))  # G_t (G_{T+1} = I)
    Gs[T + 1] = np.eye(n)
    KL = np.empty((T + 1, m, 2 * n))  # [K_t, L_t]
    H = np.zeros((n, n))
    At, Bt, St = A.T, B.T, S.T
    rhs = np.empty((m, 2 * n))
    posv = lapack.dposv
    AB = np.concatenate([A, B], axis=1)  # one product P [A B] and one [A B]' (P [A B]) per step
    ABt = np.ascontiguousarray(AB.T)
    for t in range(T, 0, -1):
        P, G = Ps[t + 1], Gs[t + 1]
        W = ABt @ (P @ AB)  # [[A'PA, A'PB], [B'PA, B'PB]]
        rhs[:, :n] = W[n:, :n]
        rhs[:, :n] += St  # B'PA + S'
        BtG = np.matmul(Bt, G, out=rhs[:, n:])
        _, sol, info = posv(R + W[n:, n:], rhs)
        if info != 0:
            return None
        KL[t] = sol
        K, L = sol[:, :n], sol[:, n:]
        H -= BtG.T @ L
        Pn = W[:n, :n]  # A'PA, then Q + A'PA - (S + A'PB) K (rhs[:, :n] is untouched by posv)
        Pn += Q
        Pn -= rhs[:, :n].T @ K
        np.add(Pn, Pn.T, out=Ps[t])
        Ps[t] *= 0.5
        np.matmul((A - B @ K).T, G, out=Gs[t])
    H = 0.5 * (H + H.T)
    _, Nu, info = posv(-H, Gs[1].T @ X1)  # -H_1 is positive definite when x_{T+1} = 0 is reachable
    if info != 0:
        return None
    # the forward pass on Z[t] = [x_t; u_t]: x_{t+1} = [A B] Z[t], u_t = -K_t x_t - L_t nu (the L_t nu of every
    # step in one batched product)
    Z = np.zeros((T + 2, n + m, k))
    X, U = Z[:, :n], Z[: T + 1, n:]
    X[1] = X1
    np.matmul(KL[1:, :, n:], Nu, out=U[1:])
    np.negative(U, out=U)
    for t in range(1, T + 1):
        U[t] -= KL[t, :, :n] @ X[t]
        np.matmul(AB, Z[t], out=X[t + 1])
    # KKT residuals with the multipliers mu_t = P_{t+1} x_{t+1} + G_{t+1} nu of x_{t+1} = A x_t + B u_t,
    # each entry against the size of its own terms (a plant with B2 = 1e-8 I has inputs of 1e8 and
    # multipliers of 1e16: the residual is judged relative to them, not to an absolute unit). Blocks of
    # taps bound the temporaries (a dozen arrays per tap) to some 25 MB whatever the horizon: one pass
    # for the largest sizes (the floor of :func:`_relative`), one for the ratios.
    aA, aB, aQ, aS, aR = (np.abs(M) for M in (A, B, Q, S, R))
    step = max(1, int(2.5e5 // max(1, (n + m) * k)))

    def blocks():
        for lo in range(1, T + 1, step):
            hi = min(T, lo + step - 1)  # t = lo..hi
            a = max(1, lo - 1)  # mu_a..mu_hi
            mu = Ps[a + 1 : hi + 2] @ X[a + 1 : hi + 2] + Gs[a + 1 : hi + 2] @ Nu
            amu = np.abs(mu)
            Xt, Ut = X[lo : hi + 1], U[lo : hi + 1]
            aX, aU = np.abs(Xt), np.abs(Ut)
            now = slice(lo - a, None)  # mu_lo..mu_hi
            ru = R @ Ut + St @ Xt + Bt @ mu[now]
            size_u = aR @ aU + aS.T @ aX + aB.T @ amu[now]
            f = max(lo, 2) - lo  # rx_t for t = max(lo, 2)..hi
            cur, prev = slice(f + lo - a, None), slice(f + lo - a - 1, -1)
            rx = Q @ Xt[f:] + S @ Ut[f:] + At @ mu[cur] - mu[prev]
            size_x = aQ @ aX[f:] + aS @ aU[f:] + aA.T @ amu[cur] + amu[prev]
            yield ru, size_u, rx, size_x

    top_u = top_x = 0.0
    kept = [] if step >= T else None  # one block (small problems): keep it rather than compute it twice
    for block in blocks():
        _, size_u, _, size_x = block
        top_u = max(top_u, float(size_u.max(initial=0.0)))
        top_x = max(top_x, float(size_x.max(initial=0.0)))
        if kept is not None:
            kept.append(block)
    worst = _relative(X[T + 1], aA @ np.abs(X[T]) + aB @ np.abs(U[T]))
    for ru, size_u, rx, size_x in blocks() if kept is None else kept:
        worst = max(worst, _relative(ru, size_u, top=top_u), _relative(rx, size_x, top=top_x))
    return X, U, worst


def _relative(residual: np.ndarray, size: np.ndarray, *, top: float | None = None) -> float:
    """The worst entry of ``|residual|`` over the size of its terms (at least 1e-3 of the largest such size,
    ``top``: of the whole residual when this is a block of it)."""
    size = np.maximum(size, 1e-3 * (float(size.max(initial=0.0)) if top is None else top))
    r = np.abs(residual)
    return float(np.max(np.where(size > 0, r / np.where(size > 0, size, 1.0), r), initial=0.0))


def solve_shared_columns(
    system: Any, horizon: int, plan: ColumnPlan, *, tol: float = 1e-9
) -> tuple[dict[str, Any], float, dict[str, Any]] | None:
    """The decomposed problem without locality: one Riccati recursion for many columns.

    Without locality every column's footprint is the whole network, so all
    columns share one KKT matrix up to the positive factor ``s_j``, which does
    not change the minimizer; only the right-hand side ``x_1 = e_j`` differs.
    Columns whose weight vectors (over the objective terms) are proportional
    share one backward Riccati recursion (:func:`_riccati_columns`, ``O(T (n+m)^3)``)
    and a forward pass with all their right-hand sides at once.

    Returns ``(maps, objective, info)`` with dense maps, or ``None`` when this
    path does not apply or cannot certify its answer (a column with zero weight,
    a singular ``D12' D12 + B' P B``, an ill-conditioned terminal constraint, a
    KKT residual above ``tol`` of its own terms); the caller then uses a general path, which
    also decides infeasibility.
    """
    if plan.restricted or plan.conic:
        return None
    T = horizon
    n, m = system.n_states, system.n_inputs
    scales = plan.scales  # (terms, n)
    c = scales.sum(axis=0)
    if not np.all(c > 0) or not np.all(np.isfinite(c)):
        return None
    A, B = system.dense("A"), system.dense("B2")
    dense = [tuple(g.toarray() if sp.issparse(g) else g for g in gram) for gram in plan.grams]
    if scales.shape[0] == 1:
        groups = [(np.arange(n), np.ones(1))]
    else:
        v = scales / c
        _, first, inverse = np.unique(v.T, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
        groups = [(np.flatnonzero(inverse == g), v[:, j]) for g, j in enumerate(first)]
    X = U = None
    worst = 0.0
    objective = plan.constant
    eye = np.eye(n)
    for cols, weights in groups:
        Q, S, R = (sum(w * g[i] for w, g in zip(weights, dense)) for i in range(3))
        full = cols.size == n
        out = _riccati_columns(A, B, Q, S, R, T, eye if full else eye[:, cols])
        if out is None or not np.isfinite(out[2]) or out[2] > tol:
            return None
        Xg, Ug, res = out
        worst = max(worst, res)
        if full:
            X, U = Xg[: T + 1], Ug
        else:
            if X is None:
                X, U = np.zeros((T + 1, n, n)), np.zeros((T + 1, m, n))
            X[:, :, cols], U[:, :, cols] = Xg[: T + 1], Ug
        Xt, Ut = Xg[1 : T + 1], Ug[1:]
        per_column = np.sum(Xt * (Q @ Xt + 2.0 * (S @ Ut)), axis=(0, 1)) + np.sum(Ut * (R @ Ut), axis=(0, 1))
        objective += float(c[cols] @ per_column)
    info = {
        "decomposition": "columns",
        "n_columns": n,
        "n_shapes": 1,
        "n_distinct_subproblems": len(groups),
        "n_distinct_solutions": n,
        "max_footprint": n,
        "equation_residual": 0.0,
        "kkt_residual": worst,
    }
    return {"x": X, "u": U}, objective, info
