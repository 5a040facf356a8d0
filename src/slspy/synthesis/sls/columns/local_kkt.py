"""The banded local KKT solve of the quadratic column subproblems (the executors' unit of work)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy.exceptions import SolverError
from slspy.synthesis.core.equations import SCALING_SPREAD, equilibrate, relative_to_terms, row_residual
from slspy.synthesis.core.kkt import solve_dense_equality_qp
from slspy.synthesis.sls.columns.tausets import free_at

la = lazy_module("scipy.linalg")

__all__ = ["LOCAL_RESIDUAL_RETRY", "LOCAL_OPTIMALITY_RETRY", "solve_local_chunk"]

#: Local problems whose equation residual after refinement (each row against its own terms) exceeds this
#: are re-solved densely.
LOCAL_RESIDUAL_RETRY = 1e-11
#: ... and so are those whose optimality conditions miss by more than this (each row against its own terms).
LOCAL_OPTIMALITY_RETRY = 1e-9


def _balance(er: np.ndarray, ec: np.ndarray, ev: np.ndarray, N: int) -> np.ndarray | None:
    """Diagonal factors ``d`` (powers of two) of a local KKT system whose equations are badly scaled, else ``None``.

    ``d`` holds the row factors of the equations (Ruiz equilibration,
    :func:`~slspy.synthesis.core.equations.equilibrate`) at the multipliers'
    positions and the column factors at the variables': the system
    ``diag(d) K diag(d)`` has equations of unit row and column max, and its
    variables ``y = v / d`` are of comparable size.
    """
    size = np.abs(ev)
    if size.size == 0 or size.max() < SCALING_SPREAD * size.min():
        return None  # balanced (the common case): nothing to build
    out = equilibrate(sp.coo_array((ev, (er, ec)), shape=(N, N)))
    if out is None:
        return None
    r, c = out
    # the equation rows are K's multiplier rows (empty columns there: factor 1), its variable columns are
    # the variables (empty rows there: factor 1), so the two factors do not overlap
    return r * c


def solve_local_chunk(chunk: dict[str, Any]) -> dict[str, np.ndarray]:
    """Solve a chunk of distinct local problems of one shape (the executors' unit of work).

    ``chunk`` holds ``f, u, r, T`` and, per distinct problem, ``A (r, f)``,
    ``B (r, u)``, ``P (f,)`` (positions of the footprint states among the
    equation rows), ``fbits (f, W)``, ``ubits (u, W)`` (bit sets, :mod:`.tausets`), ``Q (f+u, f+u)`` and
    ``rhs_keys``/``rhs_pos`` (which problem and which equation row carries the
    ``1`` of ``x_1 = e_j``). Returns ``X (pairs, T, f)``, ``U (pairs, T, u)``,
    ``cost (pairs,)``, ``eq_residual (pairs,)`` (the worst equation residual
    relative to the equation's own terms) and ``infeasible (pairs,)``
    (proven inconsistent by a rank-revealing solve; the chunk stops at the
    first such problem, leaving the rest unsolved with an infinite residual).

    Badly scaled local data (input matrices of ``1e-8``, say) are balanced
    first (:func:`_balance`) and the objective normalized, so that the
    regularization and every residual test are relative to the data; a
    solution whose equations or optimality conditions miss (row-wise, relative)
    is re-solved by a dense rank-revealing method on the balanced system,
    which alone may declare the equations inconsistent.
    Pure numpy/LAPACK: safe to run in another process.
    """
    f, u, r, T = chunk["f"], chunk["u"], chunk["r"], chunk["T"]
    blk = f + u + r
    N = r + T * blk
    b = blk
    keys, pos = chunk["rhs_keys"], chunk["rhs_pos"]
    X = np.zeros((keys.size, T, f))
    U = np.zeros((keys.size, T, u))
    cost = np.zeros(keys.size)
    eqres = np.zeros(keys.size)
    proven = np.zeros(keys.size, dtype=bool)  # inconsistent by a rank-revealing solve
    starts = r + np.arange(T) * blk
    lam_rows = np.concatenate([np.arange(r), *(s + f + u + np.arange(r) for s in starts)])
    var_rows = np.setdiff1d(np.arange(N), lam_rows)
    for k in range(chunk["A"].shape[0]):
        A, B, P, Q = chunk["A"][k], chunk["B"][k], chunk["P"][k], chunk["Q"][k]
        fb, ub = chunk["fbits"][k], chunk["ubits"][k]
        ax = free_at(fb, T).astype(float)  # (T, f): x_tau free?
        au = free_at(ub, T).astype(float)
        allowed = np.concatenate([ax, au], axis=1)  # (T, f+u)
        k_ = f + u
        # equation rows: tau = t+1: P x_{tau+1} - A x_tau - B u_tau = 0, and x_1 = e_j
        lam = starts + f + u
        er = [np.broadcast_to(lam[:, None, None] + np.arange(r)[None, :, None], (T, r, f)),
              np.broadcast_to(lam[:, None, None] + np.arange(r)[None, :, None], (T, r, u)),
              np.broadcast_to(np.concatenate([[0], lam[:-1]])[:, None] + P[None, :], (T, f))]
        ec = [np.broadcast_to(starts[:, None, None] + np.arange(f)[None, None, :], (T, r, f)),
              np.broadcast_to(starts[:, None, None] + f + np.arange(u)[None, None, :], (T, r, u)),
              np.broadcast_to(starts[:, None] + np.arange(f)[None, :], (T, f))]
        ev = [-A[None] * ax[:, None, :], -B[None] * au[:, None, :], ax]
        er = np.concatenate([a.ravel() for a in er])
        ec = np.concatenate([a.ravel() for a in ec])
        ev = np.concatenate([a.ravel() for a in ev])
        nz = ev != 0
        er, ec, ev = er[nz], ec[nz], ev[nz]
        d = _balance(er, ec, ev, N)
        # Hessian blocks 2 Q on the free entries; a forbidden entry is decoupled (1 on the diagonal)
        hr = (starts[:, None, None] + np.arange(k_)[None, :, None]) + np.zeros((1, 1, k_), dtype=np.int64)
        hc = (starts[:, None, None] + np.arange(k_)[None, None, :]) + np.zeros((1, k_, 1), dtype=np.int64)
        hv = 2.0 * Q[None] * allowed[:, :, None] * allowed[:, None, :]
        hr, hc, hv = hr.ravel(), hc.ravel(), hv.ravel()
        if d is not None:
            # balanced variables, and the objective normalized (which leaves its minimizer alone): the
            # regularizations below are then small against every term of the system
            ev = ev * d[er] * d[ec]
            hv = hv * d[hr] * d[hc]
            top = float(np.abs(hv).max(initial=0.0))
            if top > 0:
                hv = hv * np.exp2(-np.round(np.log2(top)))
        hv = hv + (np.eye(k_)[None] * (1.0 - allowed)[:, :, None]).ravel()
        rows = np.concatenate([hr, er, ec])
        cols = np.concatenate([hc, ec, er])
        vals = np.concatenate([hv, ev, ev])
        nz = vals != 0
        rows, cols, vals = rows[nz], cols[nz], vals[nz]
        K = sp.csr_array((vals, (rows, cols)), shape=(N, N))
        scale = max(1.0, float(np.abs(vals).max()) if vals.size else 1.0)
        rho, delta = 1e-10 * scale, 1e-10 * scale
        # LAPACK's band storage; duplicates add up in input order (as np.add.at would, but faster)
        ab = np.bincount((2 * b + rows - cols) * N + cols, weights=vals, minlength=(3 * b + 1) * N)
        ab = ab.reshape(3 * b + 1, N)
        ab[2 * b] += rho
        ab[2 * b, lam_rows] -= rho + delta
        lu, piv, info = la.lapack.dgbtrf(ab, b, b)
        if info < 0:
            raise SolverError(f"LAPACK dgbtrf failed (info={info}).")
        sel = np.flatnonzero(keys == k)
        rhs = np.zeros((N, sel.size))
        rhs[pos[sel], np.arange(sel.size)] = 1.0 if d is None else d[pos[sel]]
        sol, info = la.lapack.dgbtrs(lu, b, b, rhs, piv)
        res = rhs - K @ sol
        last = np.inf
        for _ in range(30):  # iterative refinement on the unregularized system
            size = float(np.max(np.abs(res))) if res.size else 0.0
            if size <= 1e-15 * (1.0 + float(np.max(np.abs(sol)))) or size > 0.5 * last:
                break
            last = size
            step, info = la.lapack.dgbtrs(lu, b, b, res, piv)
            sol = sol + step
            res = rhs - K @ sol
        # equations and optimality conditions, each row against its own terms
        terms = sp.csr_array((np.abs(K.data), K.indices, K.indptr), shape=K.shape) @ np.abs(sol) + np.abs(rhs)
        eq = relative_to_terms(np.abs(res[lam_rows]), terms[lam_rows])
        opt = relative_to_terms(np.abs(res[var_rows]), terms[var_rows])
        eqres[sel] = eq
        stuck = np.flatnonzero((eq > LOCAL_RESIDUAL_RETRY) | (opt > LOCAL_OPTIMALITY_RETRY))
        if stuck.size:
            # Ill-conditioned local equations (a tiny but non-zero coupling, say): the
            # regularized LU cannot reach them, so decide with a rank-revealing solve.
            Hl = K[var_rows][:, var_rows]
            El = K[lam_rows][:, var_rows]
            for c in stuck:
                v = solve_dense_equality_qp(Hl, np.zeros(var_rows.size), El, rhs[lam_rows, c], tol=1e-9)
                if v is None:
                    # inconsistent: the problem is infeasible, so stop here (the rest is not solved)
                    proven[sel[c]] = True
                    eqres[keys > k] = np.inf
                    return {"X": X, "U": U, "cost": cost, "eq_residual": eqres, "infeasible": proven}
                sol[:, c] = 0.0
                sol[var_rows, c] = v
                eqres[sel[c]] = float(row_residual(El, v, rhs[lam_rows, c])[0])
        if d is not None:
            sol = sol * d[:, None]
        for t in range(T):
            s = starts[t]
            X[sel, t] = sol[s : s + f].T
            U[sel, t] = sol[s + f : s + f + u].T
        z = np.concatenate([X[sel], U[sel]], axis=2)  # (pairs, T, f+u)
        cost[sel] = np.einsum("ptk,kl,ptl->p", z, Q, z)
    return {"X": X, "U": U, "cost": cost, "eq_residual": eqres, "infeasible": proven}
