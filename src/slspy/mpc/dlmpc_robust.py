"""Robust DLMPC: the distributed ADMM of :mod:`slspy.mpc.dlmpc` for polytopic and locally bounded disturbances.

The problem is the centralized robust SLS-MPC problem of ``docs/mpc.md``
(the SLS-MATLAB toolbox's ``rmpc_distributed``): the maps ``Psi`` are the
block-lower-triangular response from ``[x(0); w(0); ...; w(T-2)]`` to the
trajectory, every block localized, and every constraint row ``H_r z <= h_r``
of the nominal prediction is tightened over the disturbance set,

    H_r Psi_x0 x(0) + tau_r(H_r Psi_w) <= h_r,

with ``tau`` the support function of the set (``sigma ||.||_2`` for a locally
bounded disturbance, ``min {xi' g : xi >= 0, xi' Gbar = .}`` for a polytope, exact: as in the
centralized solver, ``xi`` lives on every row of ``Gbar`` in the coupling
components the row reaches, see :func:`_coupling_components`). The cost is that of
the nominal prediction (``x(0)`` columns only).

ADMM splits it as the nominal solver does:

* **column agents** ``(i, j)``: column ``j`` of block column ``i`` (``i = 0``:
  ``x(0)``, ``i >= 1``: ``w(i-1)``) obeys the nominal achievability with the
  horizon ``T - i`` (``Phi_x^{i,i} = I``, ``Phi_x^{k+1,i} = A Phi_x^{k,i} +
  B2 Phi_u^{k,i}``): its update is the nominal column projection (the same
  null-space bases, :func:`slspy.mpc.dlmpc._column_classes`). Disturbance
  columns no constraint row can see are left out (they are free).
* **row agents**: the nominal agents (each constraint row of ``K_x``/``K_u``
  in an agent of its own, which also takes the cost rows inside its support,
  or in a cost agent whose support contains it) at every time; a constraint
  agent also holds the copies of its rows of every disturbance block it can
  reach. Its update is the exact prox
  ``argmin f_a + rho/2 ||Phi_a - V_a||^2`` over the tightened row: the
  ``x(0)`` part moves along ``x(0)|L_i`` only, the disturbance part only
  through ``c = h' W`` (the row's response to the disturbance, with the metric
  ``1 / sum_i h_i^2`` per entry), which reduces it to a scalar ``a = h' Psi_x0
  x(0)`` and the vector ``c``:

  - a box (diagonal ``G``, ``lower = -upper``): ``|a - mid| + sum_j rad_j |c_j|
    <= half-width`` (or ``a + ... <= upper`` one-sided) is a weighted l1 ball;
    its projection is a common soft threshold, found exactly from the sorted
    breakpoints of a piecewise-linear function;
  - locally bounded with a uniform metric (one state or input per row):
    ``c`` shrinks along itself; one monotone scalar equation (safeguarded
    Newton to machine precision);
  - anything else (a general ``G`` with its multipliers, coupled rows with a
    locally bounded set): all such agents of a chunk form one block-diagonal
    Clarabel QP / SOCP per iteration (exact, one solve per chunk).

Both phases are batched numpy over the agents of a chunk and run on slspy's
executors with identical results. The row agents enforce the rows backed off
by ``tolerance * (1 + |h_r|)`` so that, once the stopping rule holds, the
returned ``Psi`` (which satisfies the dynamics exactly) satisfies the
tightened rows with the original bounds: a step reported ``"optimal"`` is
robustly feasible.
"""

from __future__ import annotations

import math
from types import MappingProxyType
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_matrix, check_memory, check_numeric
from slspy.exceptions import DimensionError, InfeasibleError, InvalidTypeError, InvalidValueError, SolverError
from slspy.mpc.dlmpc import (
    DLMPCSolver,
    _AgentSet,
    _bool_power,
    _column_classes,
    _nullspace,
    _row_chunk,
    _row_static,
    _segment_sum,
    column_system,
)

__all__ = ["RobustDLMPCSolver"]

_NEWTON_STEPS = 80  # safeguarded Newton on a monotone scalar equation: converges in far fewer
#: Clarabel's settings for the row subproblems (read-only: shared by every solve and thread)
_CLARABEL = MappingProxyType(dict(tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11, max_iter=200))


def _clarabel_settings() -> Any:
    """Fresh Clarabel settings with :data:`_CLARABEL` applied, quiet."""
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    for key, value in _CLARABEL.items():
        setattr(settings, key, value)
    return settings


# --------------------------------------------------------------------------- the disturbance set


def _parse(disturbance: Any, n: int) -> dict:
    """``("polytopic", G, lower, upper)``, ``("locally_bounded", sigma)`` or the slspy.mpc objects -> a dict."""
    from slspy.mpc.constraints import LocallyBoundedDisturbance, PolytopicDisturbance

    if isinstance(disturbance, PolytopicDisturbance):
        disturbance = ("polytopic", disturbance.G, disturbance.lower, disturbance.upper)
    elif isinstance(disturbance, LocallyBoundedDisturbance):
        disturbance = ("locally_bounded", disturbance.sigma)
    if not isinstance(disturbance, tuple) or not disturbance or not isinstance(disturbance[0], str):
        raise InvalidTypeError("disturbance must be ('polytopic', G, lower, upper), ('locally_bounded', sigma), a "
                               f"PolytopicDisturbance or a LocallyBoundedDisturbance; got {disturbance!r}.")
    kind = disturbance[0]
    if kind == "locally_bounded":
        if len(disturbance) != 2:
            raise InvalidValueError("a locally bounded disturbance is ('locally_bounded', sigma).")
        sigma = disturbance[1]
        check_numeric(sigma, "sigma", what="a number >= 0")
        if np.ndim(sigma) != 0 or not (math.isfinite(float(sigma)) and float(sigma) >= 0):
            raise InvalidValueError(f"sigma must be a finite number >= 0; got {sigma!r}.")
        sigma = float(sigma)
        if sigma == 0.0:  # no disturbance: the nominal rows (a box of radius 0)
            return {"kind": "box", "rad": np.zeros(n)}
        return {"kind": "ball", "sigma": sigma}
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
    G.eliminate_zeros()
    diag = G.diagonal() if q == n else None
    if diag is not None and G.nnz == n and np.all(diag != 0) and np.all(np.isfinite(lower)) \
            and np.all(np.isfinite(upper)):
        lw, uw = np.minimum(lower / diag, upper / diag), np.maximum(lower / diag, upper / diag)
        if np.all(np.abs(lw + uw) <= 1e-14 * (np.abs(lw) + np.abs(uw))):
            return {"kind": "box", "rad": uw}  # |w_j| <= rad_j: the support function is a weighted l1 norm
    from slspy.mpc.centralized import signed_rows  # the centralized solver's signed polytope, to agree with it

    nonzero = np.asarray(abs(G).sum(axis=1)).ravel() > 0
    Gbar, gbar = signed_rows(G, np.where(nonzero, lower, -np.inf), np.where(nonzero, upper, np.inf))
    if Gbar.shape[0] == 0:
        raise InvalidValueError("the polytopic disturbance has no finite bound on a non-zero row of G.")
    return {"kind": "polytope", "Gbar": sp.csr_array(Gbar), "gbar": np.asarray(gbar, dtype=float)}


# --------------------------------------------------------------------------- the row subproblems


def _coupling_components(Gbar: sp.csr_array) -> tuple[np.ndarray, list[list[int]], list[np.ndarray]]:
    """``(label, rows, entries)``: the component of every entry of ``w``, and each component's rows and entries.

    Two entries are in one component when a chain of rows of ``Gbar`` links them; the set ``Gbar w <= gbar``
    is the product of its components' sets, so a row's exact multipliers are the rows of the components
    its response reaches (as in :func:`slspy.mpc.centralized._coupling_components`).
    """
    from scipy.sparse.csgraph import connected_components

    g = sp.csr_array(abs(Gbar) > 0, dtype=float)
    count, label = connected_components(sp.csr_array(g.T @ g), directed=False)
    rows: list[list[int]] = [[] for _ in range(count)]
    for l_ in range(g.shape[0]):
        if g.indptr[l_ + 1] > g.indptr[l_]:
            rows[int(label[g.indices[g.indptr[l_]]])].append(l_)
    entries = [np.flatnonzero(label == c) for c in range(count)]
    return label, rows, entries


def _affine_chunk(item: tuple) -> np.ndarray:
    """Column phase on one chunk: its projections as one block-diagonal affine map ``y = Op v + off``."""
    static, vbar = item
    return static["op"] @ vbar + static["off"]


def _class_operators(cls: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """The dense affine map ``(Op, off)`` of every column of one class of :func:`_column_classes`."""
    count = cls["cols"].size
    out = []
    for c in range(count):
        if "Pi" in cls:
            Pi = cls["Pi"] if cls["Pi"].ndim == 2 else cls["Pi"][c]
            off = cls["off"] if cls["off"].ndim == 1 else cls["off"][c]
            out.append((Pi, off))
            continue
        N = cls["N"] if cls["N"].ndim == 2 else cls["N"][c]
        yb = cls["yb"] if cls["yb"].ndim == 1 else cls["yb"][c]
        w = cls["sqrtw"]
        if w is None:
            out.append((N @ N.T, yb))
        else:
            w = w if w.ndim == 1 else w[c]
            out.append(((N @ N.T) * (w[None, :] / w[:, None]), yb / w))
    return out


def _x0_reduction(P: np.ndarray, h: np.ndarray, sv: np.ndarray, cc: np.ndarray, rho: float,
                  no_cost: bool = False) -> tuple:
    """Reduce the ``x(0)`` part of a batch of agents to the scalar ``a = h's``.

    With ``s = sv + D beta`` (``D = diag(sqrt(cc))``, ``beta_i = alpha_i sqrt(cc_i)``), the part is
    ``1/2 beta' H beta + g' beta``, ``H = 2 D P D + rho I``, ``g = 2 D P sv``; its minimum subject to
    ``h's = a`` is ``1/2 (a - a_star)^2 / m`` plus a constant. Returns ``beta_star, H^-1 D h, a_star, m``.
    """
    D = np.sqrt(cc)
    p = P.shape[1]
    Dh = D * h
    if no_cost:  # H = rho I
        hinv_dh = Dh / rho
        return np.zeros_like(Dh), hinv_dh, np.sum(h * sv, axis=1), np.sum(Dh * hinv_dh, axis=1)
    H = 2.0 * D[:, :, None] * P * D[:, None, :] + rho * np.eye(p)
    rhs = np.stack([-2.0 * D * np.einsum("aij,aj->ai", P, sv), Dh], axis=2)
    sol = np.linalg.solve(H, rhs)
    beta_star, hinv_dh = sol[..., 0], sol[..., 1]
    a_star = np.sum(h * sv, axis=1) + np.sum(Dh * beta_star, axis=1)
    m = np.sum(Dh * hinv_dh, axis=1)
    return beta_star, hinv_dh, a_star, m


def _box_multiplier(lin0: np.ndarray, slope: np.ndarray, cabs: np.ndarray, nrad: np.ndarray, rad: np.ndarray,
                    B: np.ndarray) -> np.ndarray:
    """The root ``mu >= 0`` of ``g(mu) = lin0 - mu slope + sum_q rad_q max(cabs_q - mu nrad_q, 0) - B``.

    ``g`` is continuous, piecewise linear and non-increasing; it is evaluated at its sorted breakpoints
    ``cabs_q / nrad_q`` (suffix sums) and interpolated on the piece where it changes sign, which is exact.
    ``mu = 0`` when ``g(0) <= 0``; when no root exists (the row cannot be met) the largest breakpoint.
    """
    na, K = cabs.shape
    rc, rn = rad * cabs, rad * nrad
    g0 = lin0 + np.sum(rc, axis=1) - B
    with np.errstate(divide="ignore", invalid="ignore"):
        bp = np.where(nrad > 0, cabs / nrad, 0.0)
    flat = np.argsort(bp, axis=1, kind="stable") + K * np.arange(na)[:, None]
    bps, r1, r2 = bp.ravel()[flat], rc.ravel()[flat], rn.ravel()[flat]
    s1 = np.sum(r1, axis=1, keepdims=True) - np.cumsum(r1, axis=1)  # the slots after q (sorted)
    s2 = np.sum(r2, axis=1, keepdims=True) - np.cumsum(r2, axis=1)
    gq = lin0[:, None] - bps * slope[:, None] + s1 - bps * s2 - B[:, None]
    below = gq <= 0
    has = below.any(axis=1)
    q = np.argmax(below, axis=1)
    rows = np.arange(na)
    right, g_right = bps[rows, q], gq[rows, q]
    left = np.where(q > 0, bps[rows, np.maximum(q - 1, 0)], 0.0)
    g_left = np.where(q > 0, gq[rows, np.maximum(q - 1, 0)], g0)
    with np.errstate(divide="ignore", invalid="ignore"):
        inside = np.where(g_left > g_right, left + g_left * (right - left) / (g_left - g_right), right)
        last = bps[:, -1] if bps.shape[1] else np.zeros(na)
        beyond = np.where(slope > 0, (lin0 - B) / slope, last)
    mu = np.where(has, inside, np.maximum(beyond, last))
    return np.where(g0 <= 0, 0.0, mu)


def _ball_shrink(at: np.ndarray, wa: np.ndarray, r: np.ndarray, nu: np.ndarray, sigma: float,
                 kappa2: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project ``(at, c)`` onto ``a + sigma sqrt(||c||^2 + kappa^2) <= B`` (metric ``1/wa``, ``1/nu``).

    ``c`` shrinks along itself, ``c = beta cv`` (``r = ||cv||``); returns ``(a, beta)``. At the active
    constraint ``E(beta) = at - B + rho(beta) (sigma - k (1/beta - 1)) = 0`` with ``rho = sqrt(beta^2 r^2 +
    kappa^2)`` and ``k = wa / (nu sigma)``; ``E`` increases with ``beta`` (so the root is unique), and is
    solved by Newton's method in ``1 / beta``, safeguarded by bisection, to machine precision.
    """
    kappa = np.sqrt(kappa2)
    feasible = at + sigma * np.sqrt(r * r + kappa2) <= B
    a = at.copy()
    beta = np.ones_like(at)
    todo = ~feasible
    if not todo.any():
        return a, beta
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.where(nu > 0, wa / (nu * sigma), 0.0)
        # no copy of the disturbance part (r = 0): only a moves
        flat = todo & (r <= 0)
        a = np.where(flat & (wa > 0), B - sigma * kappa, a)
        beta = np.where(flat, 0.0, beta)
        # a cannot move (wa = 0): c alone meets the row, if it can
        fixed = todo & (r > 0) & (wa <= 0)
        rho_f = (B - at) / sigma
        beta = np.where(fixed, np.where(rho_f >= kappa, np.sqrt(np.maximum(rho_f ** 2 - kappa2, 0.0)) / r, 0.0),
                        beta)
        beta = np.minimum(beta, 1.0)
        # kappa = 0: E is linear in beta (zero below the threshold at which c vanishes)
        cone = todo & (r > 0) & (wa > 0) & (kappa2 <= 0)
        e0 = at - B - k * r
        beta = np.where(cone, np.where(e0 >= 0, 0.0, (B - at + k * r) / (r * (sigma + k))), beta)
        a = np.where(cone, np.where(e0 >= 0, B, B - sigma * beta * r), a)
        # the general case: Newton on E in y = 1/beta >= 1, where E is asymptotically linear
        # (E ~ at - B + kappa (sigma + k - k y)), with a bisection bracket [1, y_hi]: E(1) > 0 >= E(y_hi)
        gen = todo & (r > 0) & (wa > 0) & (kappa2 > 0)
        if gen.any():
            idx = np.flatnonzero(gen)
            at_g, B_g, r_g, k_g, kap2 = at[idx], B[idx], r[idx], k[idx], kappa2[idx]
            kap_g = np.sqrt(kap2)
            lo = np.ones(idx.size)
            hi = np.maximum(np.maximum(1.0, (at_g - B_g + kap_g * (sigma + k_g)) / (kap_g * k_g)),
                            (sigma + k_g) / k_g) * (1.0 + 1e-9) + 1e-9
            y = np.ones(idx.size)
            for _ in range(_NEWTON_STEPS):
                rho = np.sqrt(r_g * r_g / (y * y) + kap2)
                lin = sigma + k_g - k_g * y
                E = at_g - B_g + rho * lin
                lo = np.where(E > 0, y, lo)
                hi = np.where(E <= 0, y, hi)
                dE = (-r_g * r_g / (y ** 3 * rho)) * lin - k_g * rho
                step = y - E / dE
                y_new = np.where((step >= lo) & (step <= hi) & np.isfinite(step), step, np.sqrt(lo * hi))
                done = np.all(np.abs(y_new - y) <= 8.0 * np.finfo(float).eps * y)
                y = y_new
                if done:
                    break
            beta[idx] = 1.0 / y
            a[idx] = B_g - sigma * np.sqrt(r_g * r_g / (y * y) + kap2)
    return a, beta


def _general_solve(conic: dict, beta_star: np.ndarray, P: np.ndarray, D: np.ndarray, sv_rows: np.ndarray,
                   cv: np.ndarray, nslot: np.ndarray, rho: float, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """One block-diagonal Clarabel QP / SOCP for every general agent of a chunk; returns ``(beta, c)``."""
    import clarabel

    na, p = D.shape
    nvar = conic["n_var"]
    # objective: 1/2 beta' (2 D P D + rho I) beta + (2 D P sv)' beta + rho/2 sum (c - cv)^2 / n
    ia, ii, jj = conic["P_agent"], conic["P_i"], conic["P_j"]
    pv = 2.0 * P[ia, ii, jj] * D[ia, ii] * D[ia, jj] + np.where(ii == jj, rho, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        cw = np.where(nslot > 0, rho / nslot, rho)
    Pm = sp.csc_array((np.concatenate([pv, cw.ravel()]),
                       (np.concatenate([conic["P_row"], conic["c_var"].ravel()]),
                        np.concatenate([conic["P_col"], conic["c_var"].ravel()]))), shape=(nvar, nvar))
    qv = np.zeros(nvar)
    qv[conic["beta_var"].ravel()] = (2.0 * D * np.einsum("aij,aj->ai", P, sv_rows)).ravel()
    qv[conic["c_var"].ravel()] = (-cw * cv).ravel()
    # constraints: the beta columns scale with D, the multipliers' costs with 1 / scale
    data = conic["A_val"].copy()
    dsel = conic["A_drow"] >= 0
    data[dsel] *= D.ravel()[conic["A_drow"][dsel]]
    data[conic["A_gscale"]] /= scale
    A = sp.csc_array((data, (conic["A_row"], conic["A_col"])), shape=(conic["n_con"], nvar))
    b = conic["b_const"] + conic["b_bound"] / scale - conic["b_sv"] @ sv_rows.ravel() + conic["b_sigma"] / scale
    cones = [clarabel.ZeroConeT(conic["n_eq"]), clarabel.NonnegativeConeT(conic["n_ineq"])]
    cones += [clarabel.SecondOrderConeT(int(d)) for d in conic["soc"]]
    settings = _clarabel_settings()
    try:
        result = clarabel.DefaultSolver(Pm, qv, A, b, cones, settings).solve()
    except Exception as exc:  # Clarabel raises plain exceptions on bad data
        raise SolverError(f"Clarabel failed on a robust DLMPC row subproblem ({exc}).") from None
    status = str(result.status)
    if status not in ("Solved", "AlmostSolved"):
        if "Infeasible" in status:  # the row cannot be met by any copy: keep the copies (the step will say so)
            return beta_star, cv.copy()
        raise SolverError(f"Clarabel stopped with status {status} on a robust DLMPC row subproblem.")
    z = np.asarray(result.x)
    return z[conic["beta_var"]], z[conic["c_var"]]


def _robust_row_chunk(item: tuple) -> np.ndarray:
    """Row phase on one chunk: the new copies from ``V = Psi_a - Lambda_a`` (cost agents, then constraint agents)."""
    static, V, xc, cdata, rho, scale = item
    c_cost, cc = cdata
    out = np.empty_like(V)
    n0, n1 = static["n_cost"], static["n_cost"] + static["n_cx"]
    if static["cost"] is not None:
        out[:n0] = _row_chunk((static["cost"], V[:n0], xc[:n0], c_cost, rho, scale))
    if not static["batches"]:
        return out
    Vx, xx, Vw = V[n0:n1], xc[n0:n1], V[n1:]
    sv = np.append(np.bincount(static["cseg"], weights=Vx * xx, minlength=static["n_crows"]), 0.0)
    cc_pad = np.append(cc, 0.0)
    alpha = np.zeros(static["n_crows"] + 1)
    Wout = Vw.copy()
    for bt in static["batches"]:
        rows = bt["rows"]
        svb, ccb = sv[rows], cc_pad[rows]
        na, K = bt["nslot"].shape
        cv = np.bincount(bt["slot"], weights=bt["coef"] * Vw[bt["wq"]], minlength=na * K).reshape(na, K)
        beta_star, hinv_dh, a_star, m = _x0_reduction(bt["P"], bt["h"], svb, ccb, rho, bt["no_cost"])
        wa = rho * m
        side = bt["side"]
        bu, bl = bt["bu"] / scale, bt["bl"] / scale
        if bt["type"] == "general":
            beta, c = _general_solve(bt["conic"], beta_star, bt["P"], np.sqrt(ccb), svb, cv, bt["nslot"], rho,
                                     scale)
        else:
            two = side == 0
            mid = np.where(two, 0.5 * (bu + bl), 0.0)
            at = np.where(two, a_star - mid, np.where(side > 0, a_star, -a_star))
            if bt["type"] == "box":
                rad = bt["rad"] / scale
                tfix = bt["tfix"] / scale
                B = np.where(two, 0.5 * (bu - bl), np.where(side > 0, bu, -bl)) - tfix
                cabs = np.concatenate([np.abs(cv), np.where(two, np.abs(at), 0.0)[:, None]], axis=1)
                nr = np.concatenate([bt["nslot"] * rad, np.where(two, wa, 0.0)[:, None]], axis=1)
                rr = np.concatenate([rad, np.where(two, 1.0, 0.0)[:, None]], axis=1)
                lin0 = np.where(two, 0.0, at)
                mu = _box_multiplier(lin0, np.where(two, 0.0, wa), cabs, nr, rr, B)
                c = np.sign(cv) * np.maximum(np.abs(cv) - mu[:, None] * bt["nslot"] * rad, 0.0)
                shrunk = np.where(two, np.sign(at) * np.maximum(np.abs(at) - mu * wa, 0.0), at - mu * wa)
            else:  # a ball with a uniform metric
                sigma = bt["sigma"] / scale
                B = np.where(two, 0.5 * (bu - bl), np.where(side > 0, bu, -bl))
                r = np.sqrt(np.sum(cv * cv, axis=1))
                mag, beta_c = _ball_shrink(np.where(two, np.abs(at), at), wa, r, bt["nu"], sigma, bt["kappa2"], B)
                # two-sided: when |a - mid| would cross zero, a = mid and c is the ball's projection
                cross = two & (mag < 0)
                radius = np.sqrt(np.maximum((B / sigma) ** 2 - bt["kappa2"], 0.0))
                with np.errstate(divide="ignore", invalid="ignore"):
                    beta_c = np.where(cross, np.where(r > radius, radius / r, 1.0), beta_c)
                mag = np.where(cross, 0.0, mag)
                shrunk = np.where(two, np.sign(at) * mag, mag)
                c = beta_c[:, None] * cv
            a = np.where(two, mid + shrunk, np.where(side > 0, shrunk, -shrunk))
            with np.errstate(divide="ignore", invalid="ignore"):
                move = np.where(m > 0, (a_star - a) / m, 0.0)
            beta = beta_star - move[:, None] * hinv_dh
        with np.errstate(divide="ignore", invalid="ignore"):
            alpha[rows] = np.where(ccb > 0, beta / np.sqrt(ccb), 0.0)
            dc = np.where(bt["nslot"] > 0, (c - cv) / bt["nslot"], 0.0).ravel()
        Wout[bt["wq"]] += bt["coef"] * dc[bt["slot"]]
    alpha[-1] = 0.0
    out[n0:n1] = Vx + alpha[static["cseg"]] * xx
    out[n1:] = Wout
    return out


# --------------------------------------------------------------------------- the solver


class RobustDLMPCSolver(DLMPCSolver):
    """Robust DLMPC: localized SLS-MPC for a polytopic or locally bounded disturbance, by distributed ADMM.

    Built by ``DLMPCSolver(..., disturbance=...)`` (or directly, with the same
    parameters); the problem is the centralized robust problem of
    ``docs/mpc.md`` and :mod:`slspy.mpc.dlmpc_robust` describes the algorithm.

    Parameters
    ----------
    disturbance : tuple or PolytopicDisturbance or LocallyBoundedDisturbance
        ``("polytopic", G, lower, upper)`` (``lower <= G w(t) <= upper``) or
        ``("locally_bounded", sigma)`` (``||(w(0), ..., w(T-2))||_2 <= sigma``).
    **others
        As :class:`~slspy.mpc.dlmpc.DLMPCSolver` (``rho``, ``adaptive_rho``,
        ``tolerance``, ``max_iterations``, ``executor``, ``chunk_size``,
        ``relaxation``).

    Notes
    -----
    Stopping rule: the nominal solver's residual tests (``||r|| <= eps (1e-3
    sqrt(p) + max(||Phi||, ||Psi||))``, ``||s|| <= eps (1e-3 sqrt(p) + ||rho
    Lambda||)``, over all copies and over the ``x(0)`` copies alone) and the
    returned ``Psi`` satisfies every tightened row with the original bounds
    (the row agents enforce the rows backed off by ``eps (1 + |h_r|)``).
    ``DLMPCStep.constraint_violation`` is the largest violation of a
    tightened row by ``Psi`` (0 when ``"optimal"``).

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.mpc.dlmpc import DLMPCSolver
    >>> from slspy.mpc.plants import pendulum_chain
    >>> plant = pendulum_chain(3)
    >>> n, m = plant.B2.shape
    >>> solver = DLMPCSolver(plant.A, plant.B2, np.eye(n), np.eye(m), horizon=4, locality=3,
    ...                      state_K=np.eye(n), state_lower=-np.ones(n), state_upper=np.ones(n),
    ...                      input_K=None, input_lower=None, input_upper=None,
    ...                      disturbance=("polytopic", np.eye(n), -0.05, 0.05))
    >>> step = solver.solve(np.full(n, 0.3))
    >>> type(solver).__name__, step.status, step.constraint_violation
    ('RobustDLMPCSolver', 'optimal', 0.0)
    """

    #: the robust maps have ``T (T - 1) / 2`` disturbance blocks besides the nominal ones (measured peak: about
    #: 700 bytes per entry on the pendulum chains, with a margin)
    _bytes_per_entry = 1200.0

    #: bytes per multiplier of a general polytope (its template entries, equations and Clarabel data; about
    #: 2300 measured on pendulum chains of 5 and 10 pendula with a G linking the chain)
    _bytes_per_multiplier = 3000.0

    def _map_blocks(self) -> int:
        T = self.horizon
        return (T - 1) + T * (T - 1) // 2

    def _check_memory(self, M: sp.csr_array, Mu: sp.csr_array) -> None:
        """The maps' estimate, and a general polytope's multipliers: a G that links the whole network gives
        every constraint row multipliers on all of it (quadratic in the network), refused up front."""
        super()._check_memory(M, Mu)
        dist = self.disturbance
        if dist["kind"] != "polytope":
            return
        n = self.n_states
        label, rows, _ = _coupling_components(dist["Gbar"])
        per_component = np.array([len(r) for r in rows], dtype=float)
        component = sp.csr_array((np.ones(n), (np.arange(n), label)), shape=(n, per_component.size))
        count = 0.0
        for K, mask in ((self._Kx, M), (self._Ku, Mu)):
            if K.shape[0]:
                reach = sp.csr_array(abs(sp.csr_array(K)) @ mask)
                touched = sp.csr_array(reach @ component)
                touched.data[:] = 1.0
                count += float(np.asarray(touched.sum(axis=0)).ravel() @ per_component)
        T = self.horizon
        multipliers = 2.0 * (T * (T - 1) // 2) * count  # both sides of a row, every disturbance block
        check_memory(self._bytes_per_multiplier * multipliers,
                     f"robust DLMPC's multipliers of the polytope ({multipliers:.3g}: every row of G in the "
                     "coupling components a constraint row reaches)",
                     advice="Use a G whose rows couple few states (a box is one component per state), or "
                            "method='centralized' on a smaller network.")

    def _parse_disturbance(self, disturbance: Any, n: int) -> Any:
        if disturbance is None:
            raise InvalidValueError("RobustDLMPCSolver needs a disturbance; use DLMPCSolver for the nominal problem.")
        return _parse(disturbance, n)

    # ------------------------------------------------------------------ setup

    def _build(self) -> None:
        n, m, T, d = self.n_states, self.n_inputs, self.horizon, self.locality
        A, B2 = self._A, self._B2
        lx, ux, lu, uu = self._bounds
        Ab = sp.csr_array((abs(A) + sp.identity(n)) > 0, dtype=float)
        M = _bool_power(Ab, d - 1)
        Mu = sp.csr_array(abs(B2).T @ M)
        Mu.eliminate_zeros()
        Mu.data[:] = 1.0
        Mu.sort_indices()
        self._check_memory(M, Mu)
        xs = _AgentSet(n, self._Qs, self._Kx, lx, ux, "state", max_constraints=1)
        us = _AgentSet(m, self._Rs, self._Ku, lu, uu, "input", max_constraints=1)
        self._agents = (xs, us)
        masks = (sp.csr_array(M), sp.csr_array(Mu))
        dims = (n, m)
        # ---- rows with a constraint, and the disturbance columns they can see
        cons_count = [np.zeros(n, dtype=np.int64), np.zeros(m, dtype=np.int64)]
        seen = np.zeros(n, dtype=bool)
        for kind, aset in enumerate((xs, us)):
            for a, s in enumerate(aset.supports):
                if aset.G[a].shape[0]:
                    cons_count[kind][list(s)] += 1
                    for i in s:
                        row = masks[kind]
                        seen[row.indices[row.indptr[i]:row.indptr[i + 1]]] = True
        seen_cols = np.flatnonzero(seen)
        count_w = cons_count  # a disturbance entry no constraint agent holds has no copy (weight 0)
        groups = [0] + list(range(1, T - 1)) if seen_cols.size else [0]
        # ---- column agents (group g, column j), chunked; psi ordered by chunk, class, member
        Mc, Muc = sp.csc_array(M), sp.csc_array(Mu)
        Mc.sort_indices()
        Muc.sort_indices()
        nx, nu = np.diff(Mc.indptr), np.diff(Muc.indptr)
        col_agents = [(0, j) for j in range(n)] + [(g, int(j)) for g in groups[1:] for j in seen_cols]
        Acsc, Bcsc = sp.csc_array(A), sp.csc_array(B2)
        Acsc.sort_indices()
        Bcsc.sort_indices()
        cache: dict = {}
        cbounds = list(range(0, len(col_agents), self.chunk_size)) + [len(col_agents)]
        ptr = np.full((T - 1, n), -1, dtype=np.int64)
        self._col_chunks = []
        offset = 0
        for q in range(len(cbounds) - 1):
            members = col_agents[cbounds[q]:cbounds[q + 1]]
            classes = []
            for g in sorted({g for g, _ in members}):
                cols = [j for gg, j in members if gg == g]
                counts = (xs.count, us.count) if g == 0 else count_w
                for cls in _column_classes(cols, T - g, Mc, Muc, Acsc, Bcsc, counts[0], counts[1], cache, d):
                    cls["group"] = g
                    classes.append(cls)
            base = offset
            blocks, offs = [], []
            for cls in classes:
                ptr[cls["group"], cls["cols"]] = offset + np.arange(cls["cols"].size) * cls["p"]
                offset += cls["cols"].size * cls["p"]
                for op, off in _class_operators(cls):
                    blocks.append(op)
                    offs.append(off)
            self._col_chunks.append({"op": sp.csr_array(sp.block_diag(blocks, format="csr")),
                                     "off": np.concatenate(offs), "entries": (base, offset)})
        nnz = offset
        self._nnz = nnz
        self._layout = (ptr, nx, nu, Mc, Muc, seen)
        # position of (i, j) inside column j's mask list, per row i (CSR order)
        pos = []
        for Mk, Mck in ((M, Mc), (Mu, Muc)):
            counts = np.diff(Mck.indptr)
            P_ = sp.csc_array((1.0 + np.arange(Mck.nnz) - np.repeat(Mck.indptr[:-1], counts), Mck.indices,
                               Mck.indptr), shape=Mk.shape).tocsr()
            P_.sort_indices()
            pos.append(P_)

        def entries(g: int, kind: int, t: int, i: int, cols: np.ndarray, where: np.ndarray) -> np.ndarray:
            """psi positions of row ``i`` of block (g, kind, time t), columns ``cols`` at mask positions ``where``."""
            if kind == 0:  # Phi_x^{t,g} = X_{t-g+1}: local index t - g - 1 among X_2..
                return ptr[g, cols] + (t - g - 1) * nx[cols] + where
            return ptr[g, cols] + (T - g - 1) * nx[cols] + (t - g) * nu[cols] + where

        def row_cols(kind: int, i: int) -> tuple[np.ndarray, np.ndarray]:
            P_ = pos[kind]
            sl = slice(P_.indptr[i], P_.indptr[i + 1])
            return P_.indices[sl], P_.data[sl].astype(np.int64) - 1

        # ---- the nominal prediction (group 0) and the entry weights
        traj_e, traj_i, traj_c = [], [], []
        for kind in (0, 1):
            for i in range(dims[kind]):
                cols, where = row_cols(kind, i)
                for t in (range(1, T) if kind == 0 else range(T - 1)):
                    traj_e.append(entries(0, kind, t, i, cols, where))
                    idx = (t - 1) * n + i if kind == 0 else (T - 1) * n + t * m + i
                    traj_i.append(np.full(cols.size, idx))
                    traj_c.append(cols)
        self._traj_e = np.concatenate(traj_e)
        self._traj = np.concatenate(traj_i)
        self._ecol = np.concatenate(traj_c)
        count_entry = np.zeros(nnz)
        for kind in (0, 1):
            for i in range(dims[kind]):
                cols, where = row_cols(kind, i)
                for g in groups:
                    keep = seen[cols] if g else np.ones(cols.size, dtype=bool)
                    times = range(g + 1, T) if kind == 0 else range(g, T - 1)
                    for t in times:
                        e = entries(g, kind, t, i, cols[keep], where[keep])
                        count_entry[e] = (self._agents[kind].count[i] if g == 0 else count_w[kind][i])
        # ---- row agents at every time; constraint agents also copy their rows' disturbance blocks
        agent_list = []
        for kind, aset in ((0, xs), (1, us)):
            for a in sorted(range(len(aset.supports)), key=lambda a: aset.supports[a][0]):
                for kk in range(T - 1):
                    agent_list.append((kind, a, kk))
        n_chunks = len(self._col_chunks)
        bounds = np.linspace(0, len(agent_list), n_chunks + 1).round().astype(np.int64)
        copy_entry, copy_col = [], []
        self._row_chunks = []
        self._checks = []  # per constraint agent: what the stopping rule evaluates on Psi
        start = 0
        for q in range(n_chunks):
            chunk = agent_list[bounds[q]:bounds[q + 1]]
            static, ce, cc_col, checks = self._row_chunk_static(chunk, row_cols, entries, seen, groups, start)
            self._row_chunks.append(static)
            copy_entry.extend(ce)
            copy_col.extend(cc_col)
            self._checks.extend(checks)
            start += sum(x.size for x in ce)
        self._copy_entry = np.concatenate(copy_entry).astype(np.int64)
        self._copy_col = np.concatenate(copy_col).astype(np.int64)
        got = np.bincount(self._copy_entry, minlength=nnz)
        if not np.array_equal(got, count_entry):  # the layout's own invariant: every entry has its copies
            raise SolverError("robust DLMPC layout error: copies and weights disagree (please report).")
        self._count_entry = count_entry
        self._unit_counts = bool(np.all(count_entry == 1.0))
        self._check_data()
        is_x0 = np.zeros(self._copy_entry.size, dtype=bool)
        for st in self._row_chunks:
            lo = st["copies"][0]
            is_x0[lo:lo + st["n_cost"] + st["n_cx"]] = True
        self._balance_copies = np.flatnonzero(is_x0)
        self._w_start = self._disturbance_start(col_agents[n:], ptr, Mc, Muc, Acsc, Bcsc)

    def _disturbance_start(self, columns, ptr, Mc, Muc, Acsc, Bcsc) -> tuple[np.ndarray, np.ndarray]:
        """Cold-start disturbance responses: per column, the achievable one with the least ``sum ||c||^2``.

        ``c = h' W`` is what the tightened rows see; the per-entry minimum norm (the nominal cold start)
        ignores that rows of one constraint can cancel each other (an actuated state cancelling an
        unactuated one) and starts far from robust feasibility. Column-local: each column uses only the
        constraint rows in its footprint. A tiny ridge picks the smallest such response.
        """
        if not columns or not self._n_checks:
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        chk = self._chk
        Cmap = sp.csc_array((chk["w_coef"], (chk["w_slot"], chk["w_e"])),
                            shape=(self._n_checks * chk["K"], self._nnz))
        idx, vals = [], []
        for g, j in columns:
            E, b, _, _ = column_system(j, self.horizon - g, Mc, Muc, Acsc, Bcsc)
            e = ptr[g, j] + np.arange(E.shape[1])
            # the rows of Cmap[:, e] that are not empty, dense; from the CSC slice's own entries (O(its nnz):
            # going through CSR would cost a pass over every check row per column, quadratic in the network)
            C_cols = Cmap[:, e]
            used, row_of = np.unique(C_cols.indices, return_inverse=True)
            C = np.zeros((used.size, e.size))
            np.add.at(C, (row_of, np.repeat(np.arange(e.size), np.diff(C_cols.indptr))), C_cols.data)
            N, yb = _nullspace(E, b, j, self.locality)
            if C.shape[0] and N.shape[1]:
                CN = C @ N
                ridge = 1e-9 * (1.0 + float(np.sum(CN * CN)))
                z = -np.linalg.solve(CN.T @ CN + ridge * np.eye(N.shape[1]), CN.T @ (C @ yb))
                yb = yb + N @ z
            idx.append(e)
            vals.append(yb)
        return np.concatenate(idx), np.concatenate(vals)

    def _cold_start(self) -> np.ndarray:
        psi = self._col_phase(np.zeros(self._nnz))
        psi[self._w_start[0]] = self._w_start[1]
        return psi

    def _row_chunk_static(self, chunk, row_cols, entries, seen, groups, start):
        """Static data of one row chunk: cost agents (the nominal prox), then constraint agents by solver type."""
        tol = self.tolerance
        sets = self._agents
        cost = [ag for ag in chunk if sets[ag[0]].G[ag[1]].shape[0] == 0]
        cons = [ag for ag in chunk if sets[ag[0]].G[ag[1]].shape[0] == 1]
        ce_cost, col_cost, seg_cost = [], [], []
        r = 0
        for kind, a, kk in cost:
            for i in sets[kind].supports[a]:
                cols, where = row_cols(kind, i)
                t = kk + 1 if kind == 0 else kk
                ce_cost.append(entries(0, kind, t, i, cols, where))
                col_cost.append(cols)
                seg_cost.append(np.full(cols.size, r))
                r += 1
        n_cost = int(sum(x.size for x in ce_cost))
        static_cost = None
        if cost:
            local = np.concatenate(seg_cost)
            static_cost = _row_static(sets, cost, local, r, (0, n_cost))
        # constraint agents
        ce_x, col_x, seg_x = [], [], []
        ce_w = []
        per_agent = []
        crow = 0
        wpos = 0
        n_cx_so_far = 0
        for kind, a, kk in cons:
            aset = sets[kind]
            s = aset.supports[a]
            h = aset.G[a][0]
            t = kk + 1 if kind == 0 else kk
            rows_idx, x_local = [], []
            for i in s:
                cols, where = row_cols(kind, i)
                x_local.append(n_cx_so_far + np.arange(cols.size))
                n_cx_so_far += cols.size
                ce_x.append(entries(0, kind, t, i, cols, where))
                col_x.append(cols)
                seg_x.append(np.full(cols.size, crow))
                rows_idx.append(crow)
                crow += 1
            slots: dict[tuple[int, int], int] = {}
            wq, wslot, wcoef, went = [], [], [], []
            blocks = [g for g in groups[1:] if (g <= t - 1 if kind == 0 else g <= t)]
            for g in blocks:
                for hi_, i in zip(h, s):
                    cols, where = row_cols(kind, i)
                    keep = seen[cols]
                    e = entries(g, kind, t, i, cols[keep], where[keep])
                    for j, ee in zip(cols[keep], e):
                        q = slots.setdefault((g, int(j)), len(slots))
                        wq.append(wpos)
                        wpos += 1
                        wslot.append(q)
                        wcoef.append(hi_)
                        went.append(ee)
            ce_w.append(np.array(went, dtype=np.int64))
            lo, hi = float(aset.lo[a][0]), float(aset.hi[a][0])
            side = 0 if (np.isfinite(lo) and np.isfinite(hi)) else (1 if np.isfinite(hi) else -1)
            bu = hi - tol * (1.0 + abs(hi)) if np.isfinite(hi) else np.inf
            bl = lo + tol * (1.0 + abs(lo)) if np.isfinite(lo) else -np.inf
            if side == 0 and bl > bu:  # a band narrower than the back-off: its middle
                bu = bl = 0.5 * (lo + hi)
            fixed = list(s) if kind == 0 else []  # w(t-1) enters x(t) through Phi_x^{t,t} = I
            nslot = np.zeros(len(slots))
            np.add.at(nslot, np.array(wslot, dtype=np.int64), np.array(wcoef) ** 2)
            info = dict(kind=kind, s=s, h=h, t=t, rows=rows_idx, slots=slots, wq=np.array(wq, dtype=np.int64),
                        wslot=np.array(wslot, dtype=np.int64), wcoef=np.array(wcoef, dtype=float), side=side,
                        lo=lo, hi=hi, bu=bu, bl=bl, fixed=fixed, nslot=nslot, P=aset.P[a], x_local=x_local)
            info["type"] = self._solver_type(info)
            self._structural_check(info)
            per_agent.append(info)
        n_cx = int(sum(x.size for x in ce_x))
        batches = []
        for typ in ("box", "ball", "general"):
            members = [info for info in per_agent if info["type"] == typ]
            if members:
                batches.append(self._batch(typ, members, crow))
        static = {"n_cost": n_cost, "n_cx": n_cx, "cost": static_cost,
                  "cseg": np.concatenate(seg_x) if seg_x else np.zeros(0, dtype=np.int64),
                  "n_crows": crow, "batches": batches, "copies": (start, start + n_cost + n_cx + wpos)}
        # what the stopping rule evaluates per constraint agent: positions in this chunk's copies
        checks = []
        for info in per_agent:
            checks.append(dict(info, x_off=start + n_cost, w_off=start + n_cost + n_cx))
        ce = ce_cost + ce_x + ce_w
        cols = col_cost + col_x + [np.zeros(x.size, dtype=np.int64) for x in ce_w]
        return static, ce, cols, checks

    def _solver_type(self, info: dict) -> str:
        kind = self.disturbance["kind"]
        if kind == "box":
            return "box"
        if kind == "ball":
            ns = info["nslot"]
            if ns.size == 0 or np.all(np.abs(ns - ns[0]) <= 1e-12 * ns[0]):
                return "ball"
        return "general"

    def _structural_check(self, info: dict) -> None:
        """A row that w(t-1) alone (through Phi_x^{t,t} = I, which no control changes) already violates."""
        if not info["fixed"]:
            return
        dist = self.disturbance
        h = info["h"]
        if dist["kind"] == "box":
            t_fix = float(np.sum(dist["rad"][list(info["s"])] * np.abs(h)))
        elif dist["kind"] == "ball":
            t_fix = dist["sigma"] * float(np.linalg.norm(h))
        else:
            return  # the general polytope's multipliers decide; an infeasible step then says so
        width = (info["hi"] - info["lo"]) if info["side"] == 0 else np.inf
        if 2.0 * t_fix > width:
            raise InfeasibleError(
                f"the {'state' if info['kind'] == 0 else 'input'} constraint on rows {list(info['s'])} has width "
                f"{width:g}, but the disturbance w(k-1) alone moves x(k) over {2 * t_fix:g} along it: no "
                "controller keeps it for every disturbance in the set. Shrink the set or widen the constraint.")

    def _batch(self, typ: str, members: list, n_crows: int) -> dict:
        na = len(members)
        p = max(len(info["s"]) for info in members)
        K = max(1, max(len(info["slots"]) for info in members))
        rows = np.full((na, p), n_crows, dtype=np.int64)
        P = np.zeros((na, p, p))
        h = np.zeros((na, p))
        nslot = np.zeros((na, K))
        wq, slot, coef = [], [], []
        for b, info in enumerate(members):
            k = len(info["s"])
            rows[b, :k] = info["rows"]
            P[b, :k, :k] = info["P"]
            h[b, :k] = info["h"]
            nslot[b, :info["nslot"].size] = info["nslot"]
            wq.append(info["wq"])
            slot.append(info["wslot"] + b * K)
            coef.append(info["wcoef"])
        bt = {"type": typ, "rows": rows, "P": P, "h": h, "nslot": nslot, "no_cost": not np.any(P),
              "wq": np.concatenate(wq), "slot": np.concatenate(slot), "coef": np.concatenate(coef),
              "side": np.array([info["side"] for info in members]),
              "bu": np.array([info["bu"] for info in members]), "bl": np.array([info["bl"] for info in members])}
        dist = self.disturbance
        if typ == "box":
            rad = np.zeros((na, K))
            tfix = np.zeros(na)
            for b, info in enumerate(members):
                for (_g, j), q in info["slots"].items():
                    rad[b, q] = dist["rad"][j]
                tfix[b] = float(np.sum(dist["rad"][info["fixed"]] * np.abs(info["h"]))) if info["fixed"] else 0.0
            bt.update(rad=rad, tfix=tfix)
        elif typ == "ball":
            bt.update(sigma=dist["sigma"], nu=np.array([info["nslot"][0] if info["nslot"].size else 1.0
                                                        for info in members]),
                      kappa2=np.array([float(np.sum(info["h"] ** 2)) if info["fixed"] else 0.0
                                       for info in members]))
        else:
            bt["conic"] = self._conic_template(members, p, K)
        return bt

    def _conic_template(self, members: list, p: int, K: int) -> dict:
        """The sparsity and constant data of the general agents' block-diagonal QP / SOCP (one per chunk).

        Variables per agent: ``beta`` (p), ``c`` (K), then for a polytope the multipliers ``xi`` of every
        usable row of ``Gbar`` per sign and block, for a ball one epigraph variable ``t``.
        """
        dist = self.disturbance
        poly = dist["kind"] == "polytope"
        if poly:
            Gbar = sp.csr_array(dist["Gbar"])
            gbar = dist["gbar"]
            Gcsc = sp.csc_array(Gbar)
            # the exact multipliers of a row: every row of Gbar in a coupling component it reaches, with the
            # equations on those components' entries (zero where the row's response vanishes)
            label, comp_rows, comp_entries = _coupling_components(Gbar)
        na = len(members)
        beta_var = np.zeros((na, p), dtype=np.int64)
        c_var = np.zeros((na, K), dtype=np.int64)
        nvar = 0
        eq, ineq, soc_rows = [], [], []  # rows as (cols, vals, drow, gscale, b_const, b_bound, b_sv, b_sigma)
        soc_dims = []
        sides, nonneg = [], []  # (row among the inequalities, agent, sign); the rows xi >= 0
        P_agent, P_i, P_j, P_row, P_col = [], [], [], [], []
        for b, info in enumerate(members):
            k = len(info["s"])
            beta_var[b] = nvar + np.arange(p)
            nvar += p
            c_var[b] = nvar + np.arange(K)
            nvar += K
            for i in range(p):
                for j in range(i, p):
                    if i == j or (i < k and j < k and info["P"][i, j] != 0):
                        P_agent.append(b)
                        P_i.append(i)
                        P_j.append(j)
                        P_row.append(beta_var[b, i])
                        P_col.append(beta_var[b, j])
            signs = ([1.0] if info["side"] >= 0 else []) + ([-1.0] if info["side"] <= 0 else [])
            bounds = {1.0: info["bu"], -1.0: -info["bl"]}
            # a = h' sv + (D h)' beta: the beta coefficients are h_i, scaled by D_i each step (drow = agent row)
            arow = [(beta_var[b, i], info["h"][i], b * p + i) for i in range(k)]
            blocks: dict[Any, list[tuple[int, int]]] = {}
            for (g, j), q in info["slots"].items():
                blocks.setdefault(g, []).append((j, q))
            if poly:
                fixed_block = [(j, hv) for j, hv in zip(info["fixed"], info["h"])] if info["fixed"] else []
                for sgn in signs:
                    cols_, vals_, drow_, gs_ = [], [], [], []
                    for var, hv, dr in arow:
                        cols_.append(var)
                        vals_.append(sgn * hv)
                        drow_.append(dr)
                        gs_.append(False)
                    for key in list(blocks) + (["fixed"] if fixed_block else []):
                        reach = ({j for j, _ in blocks[key]} if key != "fixed" else {j for j, _ in fixed_block})
                        comps = sorted({int(label[j]) for j in reach})
                        usable = sorted(l_ for cmp in comps for l_ in comp_rows[cmp])
                        xi = {l_: nvar + t_ for t_, l_ in enumerate(usable)}
                        nvar += len(usable)
                        for l_, var in xi.items():  # xi >= 0
                            nonneg.append(len(ineq))
                            ineq.append(([var], [-1.0], [-1], [False], 0.0, 0.0, None, 0.0))
                            cols_.append(var)
                            vals_.append(gbar[l_])
                            drow_.append(-1)
                            gs_.append(True)
                        entries_ = list(blocks[key] if key != "fixed" else fixed_block)
                        # the other entries of the reached components: sum_l xi_l Gbar_lj = 0 there
                        extra = [(int(j), None) for cmp in comps for j in comp_entries[cmp] if int(j) not in reach]
                        for j, qv in entries_ + extra:
                            rows_l = Gcsc.indices[Gcsc.indptr[j]:Gcsc.indptr[j + 1]]
                            vals_l = Gcsc.data[Gcsc.indptr[j]:Gcsc.indptr[j + 1]]
                            ecols = [xi[l_] for l_ in rows_l if l_ in xi]
                            evals = [v for l_, v in zip(rows_l, vals_l) if l_ in xi]
                            if qv is None:  # an entry the row does not reach
                                eq.append((ecols, evals, [-1] * len(ecols), [False] * len(ecols), 0.0, 0.0, None,
                                           0.0))
                            elif key != "fixed":  # sum_l xi_l Gbar_lj - sgn c_q = 0
                                ecols.append(c_var[b, qv])
                                evals.append(-sgn)
                                eq.append((ecols, evals, [-1] * len(ecols), [False] * len(ecols), 0.0, 0.0, None,
                                           0.0))
                            else:  # sum_l xi_l Gbar_lj = sgn h_j
                                eq.append((ecols, evals, [-1] * len(ecols), [False] * len(ecols), sgn * qv, 0.0,
                                           None, 0.0))
                    sides.append((len(ineq), b, sgn))
                    ineq.append((cols_, vals_, drow_, gs_, 0.0, bounds[sgn], (b, sgn), 0.0))
            else:
                tvar = nvar
                nvar += 1
                for sgn in signs:
                    cols_ = [var for var, _, _ in arow] + [tvar]
                    vals_ = [sgn * hv for _, hv, _ in arow] + [1.0]
                    drow_ = [dr for _, _, dr in arow] + [-1]
                    ineq.append((cols_, vals_, drow_, [False] * len(cols_), 0.0, bounds[sgn], (b, sgn), 0.0))
                # (t, sigma c, sigma h_fixed) in the second-order cone; sigma / scale at each step
                cone = [([tvar], [-1.0], [-1], [False], 0.0, 0.0, None, 0.0)]
                for q in range(len(info["slots"])):
                    cone.append(([c_var[b, q]], [-dist["sigma"]], [-1], [True], 0.0, 0.0, None, 0.0))
                for hv in (info["h"] if info["fixed"] else []):
                    cone.append(([], [], [], [], 0.0, 0.0, None, dist["sigma"] * hv))
                soc_rows.extend(cone)
                soc_dims.append(len(cone))
        all_rows = eq + ineq + soc_rows
        A_row, A_col, A_val, A_drow, A_gs = [], [], [], [], []
        b_const = np.zeros(len(all_rows))
        b_bound = np.zeros(len(all_rows))
        b_sigma = np.zeros(len(all_rows))
        sv_r, sv_c, sv_v = [], [], []
        for r_, (cols_, vals_, drow_, gs_, bc, bb, svinfo, bs) in enumerate(all_rows):
            A_row.extend([r_] * len(cols_))
            A_col.extend(cols_)
            A_val.extend(vals_)
            A_drow.extend(drow_)
            A_gs.extend(gs_)
            b_const[r_], b_bound[r_], b_sigma[r_] = bc, bb, bs
            if svinfo is not None:  # b = bound - sgn h' sv
                b, sgn = svinfo
                info = members[b]
                for i in range(len(info["s"])):
                    sv_r.append(r_)
                    sv_c.append(b * p + i)
                    sv_v.append(sgn * info["h"][i])
        return {"n_var": nvar, "n_con": len(all_rows), "n_eq": len(eq), "n_ineq": len(ineq), "soc": soc_dims,
                "beta_var": beta_var, "c_var": c_var, "P_agent": np.array(P_agent, dtype=np.int64),
                "P_i": np.array(P_i, dtype=np.int64), "P_j": np.array(P_j, dtype=np.int64),
                "P_row": np.array(P_row, dtype=np.int64), "P_col": np.array(P_col, dtype=np.int64),
                "A_row": np.array(A_row, dtype=np.int64), "A_col": np.array(A_col, dtype=np.int64),
                "A_val": np.array(A_val, dtype=float), "A_drow": np.array(A_drow, dtype=np.int64),
                "A_gscale": np.flatnonzero(np.array(A_gs, dtype=bool)), "b_const": b_const, "b_bound": b_bound,
                "b_sigma": b_sigma, "sides": np.array(sides, dtype=float).reshape(-1, 3),
                "nonneg": np.array(nonneg, dtype=np.int64),
                "b_sv": sp.csr_array((sv_v, (sv_r, sv_c)), shape=(len(all_rows), na * p))}

    def _check_data(self) -> None:
        """Index arrays to evaluate every tightened row on ``Psi`` (the stopping rule and the reported violation)."""
        checks = self._checks
        self._n_checks = len(checks)
        if not checks:
            return
        ce = self._copy_entry
        x_e, x_col, x_coef, x_agent, w_e, w_coef, w_slot = [], [], [], [], [], [], []
        kmax = max(1, max(len(c["slots"]) for c in checks))
        rad = np.zeros((len(checks), kmax))
        for b, c in enumerate(checks):
            for local, hv in zip(c["x_local"], c["h"]):  # the x(0) part: this agent's copies, row by row
                where = c["x_off"] + local
                x_e.append(ce[where])
                x_col.append(self._copy_col[where])
                x_coef.append(np.full(where.size, hv))
                x_agent.append(np.full(where.size, b))
            w_e.append(ce[c["w_off"] + c["wq"]])
            w_coef.append(c["wcoef"])
            w_slot.append(c["wslot"] + b * kmax)
            if self.disturbance["kind"] == "box":
                for (_g, j), q in c["slots"].items():
                    rad[b, q] = self.disturbance["rad"][j]
        self._chk = {
            "x_e": np.concatenate(x_e), "x_col": np.concatenate(x_col), "x_coef": np.concatenate(x_coef),
            "x_agent": np.concatenate(x_agent), "w_e": np.concatenate(w_e), "w_coef": np.concatenate(w_coef),
            "w_slot": np.concatenate(w_slot), "K": kmax, "rad": rad,
            "hi": np.array([c["hi"] for c in checks]), "lo": np.array([c["lo"] for c in checks]),
            "fixed_box": np.array([float(np.sum(self.disturbance["rad"][c["fixed"]] * np.abs(c["h"])))
                                   if (c["fixed"] and self.disturbance["kind"] == "box") else 0.0 for c in checks]),
            "kappa2": np.array([float(np.sum(c["h"] ** 2)) if c["fixed"] else 0.0 for c in checks]),
        }
        if self.disturbance["kind"] == "polytope":
            self._lp = self._conic_template(checks, max(len(c["s"]) for c in checks), kmax)

    # ------------------------------------------------------------------ the ADMM hooks

    def _step_data(self, x0: np.ndarray) -> tuple:
        xc = x0[self._copy_col]
        c_cost, c_cons, total, count = [], [], 0.0, 0
        for st in self._row_chunks:
            lo = st["copies"][0]
            n0, n1 = lo + st["n_cost"], lo + st["n_cost"] + st["n_cx"]
            cq = _segment_sum(st["cost"], xc[lo:n0] ** 2) if st["cost"] is not None else np.zeros(0)
            cc = np.bincount(st["cseg"], weights=xc[n0:n1] ** 2, minlength=st["n_crows"])
            c_cost.append(cq)
            c_cons.append(cc)
            total += float(cq.sum() + cc.sum())
            count += cq.size + cc.size
        scale = math.sqrt(total / max(1, count))
        if not scale > 0:
            scale = 1.0
        xc = xc / scale
        s2 = scale * scale
        return xc, [(cq / s2, cc / s2) for cq, cc in zip(c_cost, c_cons)], scale

    def _col_phase(self, vbar: np.ndarray) -> np.ndarray:
        items = [(st, vbar[st["entries"][0]:st["entries"][1]]) for st in self._col_chunks]
        return np.concatenate(self._executor.map(_affine_chunk, items))

    def _row_phase(self, V: np.ndarray, data: tuple, rho: float) -> np.ndarray:
        xc, c, scale = data
        items = [(st, V[st["copies"][0]:st["copies"][1]], xc[st["copies"][0]:st["copies"][1]], cq, rho, scale)
                 for st, cq in zip(self._row_chunks, c)]
        return np.concatenate(self._executor.map(_robust_row_chunk, items))

    def _trajectory(self, psi: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, m, T = self.n_states, self.n_inputs, self.horizon
        flat = np.bincount(self._traj, weights=psi[self._traj_e] * x0[self._ecol], minlength=(T - 1) * (n + m))
        x_pred = np.vstack([x0[None, :], flat[:(T - 1) * n].reshape(T - 1, n)])
        u_pred = flat[(T - 1) * n:].reshape(T - 1, m).copy()
        return x_pred, u_pred

    def block(self, i: int, k: int, *, inputs: bool = False, psi: np.ndarray | None = None) -> np.ndarray:
        """The block ``Phi_x^{k,i}`` (``inputs``: ``Phi_u^{k,i}``) of ``Psi`` (default: the last solve's), dense.

        Block column ``i = 0`` is the response to ``x(0)``, ``i >= 1`` to ``w(i-1)``; ``Phi_x^{i,i} = I``. The
        disturbance columns no constraint row can see are not part of the problem and are returned as 0.
        """
        psi = self._psi if psi is None else np.asarray(psi, dtype=float)
        if psi is None:
            raise InvalidValueError("no solve yet: call solve(x0) first or pass psi.")
        T, n = self.horizon, self.n_states
        rows = self.n_inputs if inputs else n
        last = T - 2 if inputs else T - 1
        if not (0 <= i <= T - 1 and i <= k <= last):
            raise InvalidValueError(f"no block ({k}, {i}): need 0 <= i <= k <= {last}.")
        if not inputs and k == i:
            return np.eye(n)
        ptr, nx, nu, Mc, Muc, _seen = self._layout
        out = np.zeros((rows, n))
        if i > T - 2:
            return out
        for j in np.flatnonzero(ptr[i] >= 0):
            if inputs:
                start = ptr[i, j] + (T - i - 1) * nx[j] + (k - i) * nu[j]
                out[Muc.indices[Muc.indptr[j]:Muc.indptr[j + 1]], j] = psi[start:start + nu[j]]
            else:
                start = ptr[i, j] + (k - i - 1) * nx[j]
                out[Mc.indices[Mc.indptr[j]:Mc.indptr[j + 1]], j] = psi[start:start + nx[j]]
        return out

    def tightened_rows(self, psi: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every constraint row at every time, evaluated on ``psi`` (one entry per constraint agent).

        Returns ``(a, tau_up, tau_low)``: the nominal value ``a = h' Psi_x0 x(0)`` and the tightenings of
        the upper and lower sides; the row holds for every disturbance in the set when
        ``lower + tau_low <= a <= upper - tau_up``.
        """
        chk = self._chk
        na = self._n_checks
        a = np.bincount(chk["x_agent"], weights=chk["x_coef"] * psi[chk["x_e"]] * x0[chk["x_col"]], minlength=na)
        c = np.bincount(chk["w_slot"], weights=chk["w_coef"] * psi[chk["w_e"]], minlength=na * chk["K"])
        c = c.reshape(na, chk["K"])
        kind = self.disturbance["kind"]
        if kind == "box":
            tau = np.sum(chk["rad"] * np.abs(c), axis=1) + chk["fixed_box"]
            return a, tau, tau
        if kind == "ball":
            tau = self.disturbance["sigma"] * np.sqrt(np.sum(c * c, axis=1) + chk["kappa2"])
            return a, tau, tau
        return (a, *self._polytope_tightening(c))

    def _polytope_tightening(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``min xi' gbar`` for every row and side at the given ``c`` (one Clarabel LP; ``inf``: not representable)."""
        import clarabel

        lp = self._lp
        na, nvar = c.shape[0], lp["n_var"]
        A = sp.csr_array((lp["A_val"], (lp["A_row"], lp["A_col"])), shape=(lp["n_con"], nvar))
        fixed = np.concatenate([lp["beta_var"].ravel(), lp["c_var"].ravel()])
        A_fix = sp.csr_array((np.ones(fixed.size), (np.arange(fixed.size), fixed)), shape=(fixed.size, nvar))
        b_fix = np.concatenate([np.zeros(lp["beta_var"].size), c.ravel()])
        eq = np.arange(lp["n_eq"])
        nonneg = lp["n_eq"] + lp["nonneg"]
        side_rows = lp["n_eq"] + lp["sides"][:, 0].astype(np.int64)
        gmask = np.zeros(lp["A_val"].size, dtype=bool)
        gmask[lp["A_gscale"]] = True
        q = np.zeros(nvar)
        np.add.at(q, lp["A_col"][gmask], lp["A_val"][gmask])  # each multiplier's cost gbar_l
        A_all = sp.vstack([A_fix, A[eq], A[nonneg]], format="csc")
        b_all = np.concatenate([b_fix, lp["b_const"][eq], np.zeros(nonneg.size)])
        settings = _clarabel_settings()
        cones = [clarabel.ZeroConeT(fixed.size + eq.size), clarabel.NonnegativeConeT(nonneg.size)]
        result = clarabel.DefaultSolver(sp.csc_array((nvar, nvar)), q, A_all, b_all, cones, settings).solve()
        if str(result.status) not in ("Solved", "AlmostSolved"):
            return np.full(na, np.inf), np.full(na, np.inf)
        z = np.asarray(result.x)
        cost = sp.csr_array((np.where(gmask, lp["A_val"], 0.0) * z[lp["A_col"]], (lp["A_row"], lp["A_col"])),
                            shape=(lp["n_con"], nvar))
        per_row = np.asarray(cost.sum(axis=1)).ravel()[side_rows]
        up, low = np.zeros(na), np.zeros(na)
        agent, sign = lp["sides"][:, 1].astype(np.int64), lp["sides"][:, 2]
        up[agent[sign > 0]] = per_row[sign > 0]
        low[agent[sign < 0]] = per_row[sign < 0]
        return up, low

    def _robust_violation(self, psi: np.ndarray, x0: np.ndarray, *, relative: bool) -> float:
        if not self._n_checks:
            return 0.0
        a, tau_up, tau_low = self.tightened_rows(psi, x0)
        hi, lo = self._chk["hi"], self._chk["lo"]
        with np.errstate(invalid="ignore"):
            above = a + tau_up - hi
            below = lo + tau_low - a
            if relative:
                above = above / (1.0 + np.abs(hi))
                below = below / (1.0 + np.abs(lo))
            worst = np.fmax(np.where(np.isfinite(hi), above, -np.inf), np.where(np.isfinite(lo), below, -np.inf))
        return float(np.max(worst, initial=-np.inf))

    def _accepts(self, psi: np.ndarray, x0: np.ndarray) -> bool:
        return self._robust_violation(psi, x0, relative=True) <= 0.0

    def _final_violation(self, psi: np.ndarray, x0: np.ndarray, x_pred: np.ndarray, u_pred: np.ndarray) -> float:
        return max(0.0, self._robust_violation(psi, x0, relative=False))
