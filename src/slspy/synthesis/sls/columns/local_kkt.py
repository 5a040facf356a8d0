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

__all__ = ["LOCAL_RESIDUAL_RETRY", "LOCAL_OPTIMALITY_RETRY", "LOCAL_BATCH", "LOCAL_BATCH_BYTES", "solve_local_chunk"]

#: Local problems whose equation residual after refinement (each row against its own terms) exceeds this
#: are re-solved densely.
LOCAL_RESIDUAL_RETRY = 1e-11
#: ... and so are those whose optimality conditions miss by more than this (each row against its own terms).
LOCAL_OPTIMALITY_RETRY = 1e-9
#: Problems assembled and checked together (their arrays, a few MB, stay in cache) ...
LOCAL_BATCH = 16
#: ... as long as their arrays take at most about this many bytes (long horizons: fewer at a time).
LOCAL_BATCH_BYTES = 6e6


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

    The chunk's problems are assembled, refined and checked together, :data:`LOCAL_BATCH` at a time (fewer
    when their arrays would exceed :data:`LOCAL_BATCH_BYTES`; one
    block-diagonal sparse matrix, one band array); only the banded LU and its solves run problem by
    problem, on exactly the arrays a problem alone would give them, so the result does not depend on how
    problems are grouped into chunks. Pure numpy/LAPACK: safe to run in another process.
    """
    G, keys = chunk["A"].shape[0], chunk["rhs_keys"]
    out = {"X": np.zeros((keys.size, chunk["T"], chunk["f"])), "U": np.zeros((keys.size, chunk["T"], chunk["u"])),
           "cost": np.zeros(keys.size), "eq_residual": np.zeros(keys.size), "infeasible": np.zeros(keys.size, bool)}
    f, u, r, T = chunk["f"], chunk["u"], chunk["r"], chunk["T"]
    b = f + u + r
    # a problem's band array and its assembly triplets (about 40 bytes per entry): long horizons batch fewer
    per_problem = 8.0 * (r + T * b) * (3 * b + 1) + 40.0 * T * ((f + u) ** 2 + 2 * r * (f + u) + f)
    batch = int(max(1, min(LOCAL_BATCH, LOCAL_BATCH_BYTES // per_problem)))
    for lo in range(0, G, batch):
        hi = min(lo + batch, G)
        mine = np.flatnonzero((keys >= lo) & (keys < hi))
        part = {**chunk, **{name: chunk[name][lo:hi] for name in ("A", "B", "P", "fbits", "ubits", "Q")},
                "rhs_keys": keys[mine] - lo, "rhs_pos": chunk["rhs_pos"][mine]}
        res = _solve_batch(part)
        for name, value in res.items():
            out[name][mine] = value
        if res["infeasible"].any():  # the rest is not solved
            out["eq_residual"][keys >= hi] = np.inf
            break
    return out


def _solve_batch(chunk: dict[str, Any]) -> dict[str, np.ndarray]:
    """:func:`solve_local_chunk` on a few problems at once (small enough for their arrays to stay in cache)."""
    f, u, r, T = chunk["f"], chunk["u"], chunk["r"], chunk["T"]
    k_ = f + u
    b = blk = k_ + r
    N = r + T * blk
    G = chunk["A"].shape[0]
    keys, pos = chunk["rhs_keys"], chunk["rhs_pos"]
    starts = r + np.arange(T) * blk
    lam_rows = np.concatenate([np.arange(r), *(s + f + u + np.arange(r) for s in starts)])
    is_var = np.ones(N, dtype=bool)
    is_var[lam_rows] = False
    var_rows = np.flatnonzero(is_var)
    A, B, P, Q = chunk["A"], chunk["B"], chunk["P"], chunk["Q"]
    ax = free_at(chunk["fbits"], T).astype(float)  # (G, T, f): x_tau free?
    au = free_at(chunk["ubits"], T).astype(float)
    allowed = np.concatenate([ax, au], axis=2)  # (G, T, f+u)
    # equation rows: tau = t+1: P x_{tau+1} - A x_tau - B u_tau = 0, and x_1 = e_j
    lam = starts + f + u
    eq_rows = lam[:, None, None] + np.arange(r)[None, :, None]
    er = np.concatenate([np.broadcast_to(eq_rows, (T, r, f)).ravel(), np.broadcast_to(eq_rows, (T, r, u)).ravel()])
    er = np.concatenate([np.broadcast_to(er, (G, er.size)),
                         (np.concatenate([[0], lam[:-1]])[None, :, None] + P[:, None, :]).reshape(G, -1)], axis=1)
    ec = np.concatenate([np.broadcast_to(starts[:, None, None] + np.arange(f)[None, None, :], (T, r, f)).ravel(),
                         np.broadcast_to(starts[:, None, None] + f + np.arange(u)[None, None, :], (T, r, u)).ravel(),
                         (starts[:, None] + np.arange(f)[None, :]).ravel()])
    ev = np.concatenate([(-A[:, None] * ax[:, :, None, :]).reshape(G, -1),
                         (-B[:, None] * au[:, :, None, :]).reshape(G, -1), ax.reshape(G, -1)], axis=1)
    # Hessian blocks 2 Q on the free entries; a forbidden entry is decoupled (1 on the diagonal)
    hr = ((starts[:, None, None] + np.arange(k_)[None, :, None]) + np.zeros((1, 1, k_), dtype=np.int64)).ravel()
    hc = ((starts[:, None, None] + np.arange(k_)[None, None, :]) + np.zeros((1, k_, 1), dtype=np.int64)).ravel()
    hv = (2.0 * Q[:, None] * allowed[:, :, :, None] * allowed[:, :, None, :]).reshape(G, -1)
    d_all = np.ones((G, N))
    size = np.abs(ev)
    big = size.max(axis=1, initial=0.0)
    small = np.where(size > 0, size, np.inf).min(axis=1, initial=np.inf)
    for g in np.flatnonzero((big > 0) & ~(big < SCALING_SPREAD * small)):  # badly scaled (rare): balance
        nz = ev[g] != 0
        d = _balance(er[g, nz], ec[nz], ev[g, nz], N)
        if d is None:
            continue
        # balanced variables, and the objective normalized (which leaves its minimizer alone): the
        # regularizations below are then small against every term of the system
        d_all[g] = d
        ev[g] = ev[g] * d[er[g]] * d[ec]
        hv[g] = hv[g] * d[hr] * d[hc]
        top = float(np.abs(hv[g]).max(initial=0.0))
        if top > 0:
            hv[g] = hv[g] * np.exp2(-np.round(np.log2(top)))
    hv = hv + (np.eye(k_)[None, None] * (1.0 - allowed)[:, :, :, None]).reshape(G, -1)
    rows = np.concatenate([np.broadcast_to(hr, (G, hr.size)), er, np.broadcast_to(ec, (G, ec.size))], axis=1)
    cols = np.concatenate([np.broadcast_to(hc, (G, hc.size)), np.broadcast_to(ec, (G, ec.size)), er], axis=1)
    vals = np.concatenate([hv, ev, ev], axis=1)
    del er, ev, hv
    nz = vals != 0
    scale = np.maximum(1.0, np.abs(vals).max(axis=1, initial=0.0))
    rho, delta = 1e-10 * scale, 1e-10 * scale
    offset = np.arange(G, dtype=np.int64)[:, None]
    vals, band, rows, cols = vals[nz], (2 * b + rows - cols)[nz], (rows + offset * N)[nz], (cols + offset * N)[nz]
    # block-diagonal: each problem's rows hold exactly the entries (in the same order) it would hold alone
    K = sp.csr_array((vals, (rows, cols)), shape=(G * N, G * N))
    # LAPACK's band storage; duplicates add up in input order (as np.add.at would, but faster)
    # problem g's band is ab[g].T, in Fortran order: LAPACK factorizes it in place
    ab = np.bincount(rows // N * (N * (3 * b + 1)) + cols % N * (3 * b + 1) + band, weights=vals,
                     minlength=G * (3 * b + 1) * N).reshape(G, N, 3 * b + 1)
    del vals, band, rows, cols, nz
    ab[:, :, 2 * b] += rho[:, None]
    ab[:, lam_rows, 2 * b] -= (rho + delta)[:, None]
    # the right-hand sides: pair p is column slot[p] of problem keys[p]
    order = np.argsort(keys, kind="stable")
    count = np.bincount(keys, minlength=G)
    first = np.concatenate([[0], np.cumsum(count)[:-1]])
    slot = np.empty(keys.size, dtype=np.int64)
    slot[order] = np.arange(keys.size) - np.repeat(first, count)
    ncol = int(count.max(initial=0))
    rhs = np.zeros((G, N, ncol))
    rhs[keys, pos, slot] = d_all[keys, pos]
    sol = np.zeros((G, N, ncol))
    factors = []
    for g in range(G):
        lu, piv, info = la.lapack.dgbtrf(ab[g].T, b, b, overwrite_ab=True)
        if info < 0:
            raise SolverError(f"LAPACK dgbtrf failed (info={info}).")
        factors.append((lu, piv))
        sol[g, :, : count[g]] = la.lapack.dgbtrs(lu, b, b, rhs[g, :, : count[g]], piv)[0]
    del ab
    res = rhs - (K @ sol.reshape(G * N, ncol)).reshape(G, N, ncol)
    last = np.full(G, np.inf)
    active = np.ones(G, dtype=bool)
    for _ in range(30):  # iterative refinement on the unregularized system
        size = np.abs(res).max(axis=(1, 2), initial=0.0)
        active &= ~((size <= 1e-15 * (1.0 + np.abs(sol).max(axis=(1, 2), initial=0.0))) | (size > 0.5 * last))
        if not active.any():
            break
        last[active] = size[active]
        for g in np.flatnonzero(active):
            lu, piv = factors[g]
            sol[g, :, : count[g]] = sol[g, :, : count[g]] + la.lapack.dgbtrs(lu, b, b, res[g, :, : count[g]], piv)[0]
        res = rhs - (K @ sol.reshape(G * N, ncol)).reshape(G, N, ncol)
    del factors
    # equations and optimality conditions, each row against its own terms
    absK = sp.csr_array((np.abs(K.data), K.indices, K.indptr), shape=K.shape)
    terms = (absK @ np.abs(sol).reshape(G * N, ncol)).reshape(G, N, ncol) + np.abs(rhs)
    del absK

    def relative(rows_: np.ndarray) -> np.ndarray:  # (G, ncol): rows_ of every problem's columns
        return relative_to_terms(np.abs(res[:, rows_]).transpose(1, 0, 2).reshape(rows_.size, -1),
                                 terms[:, rows_].transpose(1, 0, 2).reshape(rows_.size, -1)).reshape(G, ncol)

    eq = relative(lam_rows)
    opt = relative(var_rows)
    eqres = eq[keys, slot]
    proven = np.zeros(keys.size, dtype=bool)  # inconsistent by a rank-revealing solve
    bad = (eq > LOCAL_RESIDUAL_RETRY) | (opt > LOCAL_OPTIMALITY_RETRY)
    stop = G
    for g in np.flatnonzero(bad.any(axis=1)):
        # Ill-conditioned local equations (a tiny but non-zero coupling, say): the
        # regularized LU cannot reach them, so decide with a rank-revealing solve.
        Kg = K[g * N : (g + 1) * N][:, g * N : (g + 1) * N]
        Hl = Kg[var_rows][:, var_rows]
        El = Kg[lam_rows][:, var_rows]
        for c in np.flatnonzero(bad[g, : count[g]]):
            pair = order[first[g] + c]
            v = solve_dense_equality_qp(Hl, np.zeros(var_rows.size), El, rhs[g, lam_rows, c], tol=1e-9)
            if v is None:
                # inconsistent: the problem is infeasible, so stop here (the rest is not solved)
                proven[pair] = True
                eqres[keys > g] = np.inf
                stop = g
                break
            sol[g, :, c] = 0.0
            sol[g, var_rows, c] = v
            eqres[pair] = float(row_residual(El, v, rhs[g, lam_rows, c])[0])
        if stop < G:
            break
    sol = sol * d_all[:, :, None]
    xi = (starts[:, None] + np.arange(f)[None, :]).ravel()
    ui = (starts[:, None] + f + np.arange(u)[None, :]).ravel()
    solved = keys < stop if stop < G else slice(None)
    X = np.zeros((keys.size, T, f))
    U = np.zeros((keys.size, T, u))
    cost = np.zeros(keys.size)
    X[solved] = sol[keys, :, slot][:, xi].reshape(-1, T, f)[solved]
    U[solved] = sol[keys, :, slot][:, ui].reshape(-1, T, u)[solved]
    z = np.concatenate([X, U], axis=2)  # (pairs, T, f+u)
    cost[solved] = np.einsum("ptk,pkl,ptl->p", z, Q[keys], z)[solved]
    return {"X": X, "U": U, "cost": cost, "eq_residual": eqres, "infeasible": proven}
