"""The small local conic problems of column-separable, non-quadratic objectives (element-wise l1)."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import InaccurateSolutionWarning, InfeasibleError, InvalidValueError, SolverError, UnboundedError
from slspy.synthesis.core.cvxpy_backend import solver_options
from slspy.synthesis.core.equations import equilibrate
from slspy.synthesis.sls.columns.tausets import free_at

__all__ = ["solve_conic_chunk", "check_conic"]


def _local_equations(A, B, P, allowed, T: int):
    """The local achievability equations on the free entries: ``(E (rows, free), free index, kept rows)``.

    Unknowns ``y = (x_1, u_1, ..., x_T, u_T)`` restricted to their footprints;
    equation block 0 is ``P x_1 = e_j`` (the ``1`` is set later), block
    ``t = 1..T`` is ``P x_{t+1} - A x_t - B u_t = 0`` with ``x_{T+1} = 0``.
    Structurally empty rows are dropped (``kept`` says which remain).
    """
    r, f = A.shape
    u = B.shape[1]
    k = f + u
    rows, cols, vals = [], [], []
    for t in range(T):
        base = t * k
        rows.append(t * r + P)  # x_{t+1} in block t
        cols.append(base + np.arange(f))
        vals.append(np.ones(f))
        ii, aa = np.nonzero(A)  # -A x_{t+1} - B u_{t+1} in block t+1
        rows.append((t + 1) * r + ii)
        cols.append(base + aa)
        vals.append(-A[ii, aa])
        ii, bb = np.nonzero(B)
        rows.append((t + 1) * r + ii)
        cols.append(base + f + bb)
        vals.append(-B[ii, bb])
    rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    free = np.flatnonzero(allowed.ravel())
    where = np.full(T * k, -1)
    where[free] = np.arange(free.size)
    keep = where[cols] >= 0
    E = sp.csr_array((vals[keep], (rows[keep], where[cols[keep]])), shape=((T + 1) * r, free.size))
    kept = np.flatnonzero(np.diff(E.indptr) > 0)
    return sp.csr_array(E[kept]), free, kept


def _conic_problem(A, B, P, Q, W, fb, ub, T: int):
    """The parametrized cvxpy problem of one local structure (right-hand side and l1 weights are parameters).

    The solver sees balanced data: the variables ``y = z / c`` and the
    equations ``diag(r) E diag(c) y = diag(r) b`` with Ruiz factors ``(r, c)``
    (:func:`~slspy.synthesis.core.equations.equilibrate`, powers of two; ones
    when the equations are already balanced), and, on balanced equations, the
    objective normalized to a size of about 1 by ``sigma`` (the largest
    curvature, or without a quadratic term the largest l1 weight), which
    leaves the minimizer alone. A plant with ``B2 = 1e-8 I`` would otherwise
    show the solver inputs of ``1e8`` and weights of ``1e16``, and be called
    infeasible. Returns ``(problem, y, b, w, Es, H, free, kept, on, r, c, sigma)`` (``Es``: the balanced
    equations).
    """
    import cvxpy as cp

    allowed = np.concatenate([free_at(fb, T), free_at(ub, T)], axis=1) != 0
    E, free, kept = _local_equations(A, B, P, allowed, T)
    # Q on the free entries of each tau, block-diagonal over tau
    H = sp.csc_array(sp.block_diag([Q[np.ix_(allowed[t], allowed[t])] for t in range(T)], format="csc"))
    H.eliminate_zeros()
    on = np.flatnonzero(W.ravel()[free] != 0)
    balance = equilibrate(E) if E.shape[0] else None
    r, c = (np.ones(E.shape[0]), np.ones(free.size)) if balance is None else balance
    sigma = 1.0
    if balance is not None:
        top = (float(np.abs(H.diagonal() * c**2).max(initial=0.0)) if H.nnz
               else float((W.ravel()[free] * c).max(initial=0.0)))
        if top > 0 and not 2.0**-10 <= top <= 2.0**10:
            sigma = float(np.exp2(-np.round(np.log2(top))))
    Es = sp.csr_array(sp.diags_array(r) @ E @ sp.diags_array(c))
    if free.size == 0:  # nothing is free: x_1[j] = 1 cannot hold (the caller reports it)
        return None, None, None, None, Es, H, free, kept, on, r, c, sigma
    Hs = sp.csc_array(sigma * (sp.diags_array(c) @ H @ sp.diags_array(c)))
    y = cp.Variable(free.size)
    b = cp.Parameter(E.shape[0])
    wpar = cp.Parameter(on.size, nonneg=True) if on.size else None
    terms = []
    if H.nnz:
        terms.append(cp.quad_form(y, Hs, assume_PSD=True))
    if wpar is not None:
        terms.append(cp.sum(cp.multiply(wpar, cp.abs(y[on]))))
    problem = cp.Problem(cp.Minimize(sum(terms[1:], terms[0]) if terms else 0), [Es @ y == b])
    return problem, y, b, wpar, Es, H, free, kept, on, r, c, sigma


def solve_conic_chunk(chunk: dict[str, Any]) -> dict[str, Any]:
    r"""Solve a chunk of distinct local conic problems of one shape (the executors' unit of work).

    Each local problem is

    .. math::

        \min_y \sum_{\tau=1}^{T} y_\tau' Q y_\tau + \sum_{\tau, k} W_{\tau k} |y_{\tau k}|
        \quad\text{s.t. the local achievability equations (see :func:`_local_equations`)},

    ``y_tau = (x_tau, u_tau)`` on the free entries. It is built once per local
    structure as a cvxpy problem whose right-hand side and l1 weights are
    :class:`cvxpy.Parameter` objects, so that the columns sharing it (``e_j``
    at different positions, other weights) pay the canonicalization once. ``chunk`` holds what :func:`solve_local_chunk`
    reads, plus ``W (problems, T, f+u)``, ``solver`` and ``options``. Returns
    ``X``, ``U``, ``cost`` and ``eq_residual`` (per right-hand side, as there),
    ``status`` (cvxpy's status, ``"infeasible"`` for an equation without a free
    entry, or ``"error"``) and ``message``. It never raises for a solver's
    failure and never warns: the caller decides (the same in any process).
    """
    import cvxpy as cp

    f, u, T = chunk["f"], chunk["u"], chunk["T"]
    keys, pos = chunk["rhs_keys"], chunk["rhs_pos"]
    solver = chunk["solver"] or cp.CLARABEL
    options = solver_options(solver, chunk["options"])
    X = np.zeros((keys.size, T, f))
    U = np.zeros((keys.size, T, u))
    cost = np.zeros(keys.size)
    eqres = np.zeros(keys.size)
    status = np.array(["optimal"] * keys.size, dtype=object)
    message = np.array([""] * keys.size, dtype=object)
    built: dict[bytes, tuple[Any, ...]] = {}  # structure -> what _conic_problem returns
    for k in range(chunk["A"].shape[0]):
        A, B, P, Q, W = chunk["A"][k], chunk["B"][k], chunk["P"][k], chunk["Q"][k], chunk["W"][k]
        fb, ub = chunk["fbits"][k], chunk["ubits"][k]
        # local problems that differ only in their l1 weights share one parametrized cvxpy problem (whose
        # normalization a problem without quadratic term takes from the first weights it sees)
        structure = b"".join(np.ascontiguousarray(a).tobytes() for a in (A, B, P, Q, fb, ub, W != 0))
        if structure not in built:
            built[structure] = _conic_problem(A, B, P, Q, W, fb, ub, T)
        problem, z, b, wpar, Es, H, free, kept, on, rr, cc, sigma = built[structure]
        w = W.ravel()[free]
        if wpar is not None:
            wpar.value = sigma * w[on] * cc[on]  # the weights of |y| = |z| / c
        for p in np.flatnonzero(keys == k):
            rhs = np.zeros(Es.shape[0])
            row = np.searchsorted(kept, pos[p])
            if row >= kept.size or kept[row] != pos[p]:  # x_1[j] = 1 has no free entry
                status[p], message[p] = "infeasible", "the equation x_1[j] = 1 has no free entry"
                continue
            rhs[row] = 1.0
            b.value = rr * rhs
            try:
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
                    problem.solve(solver=solver, **options)
            except cp.error.SolverError as exc:
                status[p], message[p] = "solver_error", str(exc)
                continue
            except (TypeError, ValueError) as exc:
                status[p], message[p] = "bad_options", str(exc)
                continue
            status[p] = problem.status
            if z.value is None:
                continue
            zv = cc * z.value
            y = np.zeros(T * (f + u))
            y[free] = zv
            y = y.reshape(T, f + u)
            X[p], U[p] = y[:, :f], y[:, f:]
            cost[p] = float(zv @ (H @ zv) + w @ np.abs(zv))
            # judged on the balanced equations (relative to the data), in the unit of their largest row
            ys, bs = z.value, rr * rhs
            scale = max(1.0, float((abs(Es) @ np.abs(ys) + np.abs(bs)).max(initial=0.0)))
            eqres[p] = float(np.abs(Es @ ys - bs).max(initial=0.0)) / scale
    return {"X": X, "U": U, "cost": cost, "eq_residual": eqres, "status": status, "message": message}


def check_conic(results: list[dict[str, Any]], solver: str | None, tolerance: float) -> str:
    """The conic subproblems' overall status; raise or warn as the centralized cvxpy path does."""
    import cvxpy as cp

    name = solver or cp.CLARABEL
    status = np.concatenate([res["status"] for res in results]) if results else np.zeros(0, dtype=object)
    message = np.concatenate([res["message"] for res in results]) if results else np.zeros(0, dtype=object)
    residual = max((float(res["eq_residual"].max(initial=0.0)) for res in results), default=0.0)

    def first(*kinds: str) -> tuple[int, str] | None:
        hit = np.flatnonzero(np.isin(status, kinds))
        return (hit.size, f"{status[hit[0]]}{': ' + message[hit[0]] if message[hit[0]] else ''}") if hit.size else None

    if hit := first("bad_options"):
        raise InvalidValueError(f"bad solver or solver options for {name}: {hit[1].split(': ', 1)[-1]}")
    if hit := first(cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, "infeasible"):
        raise InfeasibleError(
            f"the synthesis problem is infeasible ({hit[0]} column subproblem(s), {hit[1]} from {name}): relax "
            "the constraints (larger locality d, faster comm_speed, smaller act_delay, longer horizon)."
        )
    if hit := first(cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        raise UnboundedError(f"the synthesis problem is unbounded ({hit[1]} from {name} in a column subproblem).")
    if hit := first("solver_error"):
        raise SolverError(f"solver {name} failed on a column subproblem: {hit[1].split(': ', 1)[-1]}")
    bad = np.flatnonzero(~np.isin(status, [cp.OPTIMAL, cp.OPTIMAL_INACCURATE]))
    if bad.size:
        raise SolverError(
            f"{name} stopped with status {status[bad[0]]!r} on {bad.size} column subproblem(s) (for example an "
            "iteration or time limit); the result is not optimal. Raise the solver's limits or try another solver."
        )
    if np.any(status == cp.OPTIMAL_INACCURATE):
        warnings.warn(
            f"{name} returned an inaccurate solution (optimal_inaccurate) on some column subproblems; check the "
            "result or tighten the solver tolerances.",
            InaccurateSolutionWarning,
            stacklevel=3,
        )
        return "optimal_inaccurate"
    if residual > tolerance:
        warnings.warn(
            f"{name} reported optimal, but the achievability/structure equations of some column hold only to a "
            f"relative residual of {residual:.2e}; the problem may be nearly infeasible (try tighter solver "
            "tolerances or relaxed constraints).",
            InaccurateSolutionWarning,
            stacklevel=3,
        )
        return "optimal_inaccurate"
    return "optimal"
