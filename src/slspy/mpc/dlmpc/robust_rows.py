"""Robust DLMPC's row subproblems: the exact prox of a tightened constraint row, batched over agents.

A constraint agent's disturbance part moves only through ``c = h' W`` (the row's response to the disturbance),
which reduces the prox to a scalar ``a = h' Psi_x0 x(0)`` and the vector ``c``: a weighted l1 ball for a box
(:func:`_box_multiplier`), a shrink along ``c`` for a locally bounded set with a uniform metric
(:func:`_ball_shrink`), and one block-diagonal Clarabel QP / SOCP per chunk otherwise (:func:`_general_solve`).
:class:`RobustForm` is how the row agents see the disturbance set, read off its
:class:`~slspy.mpc.constraints.DisturbanceSet` methods.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import InvalidValueError, NotSupportedError, SolverError
from slspy.mpc.dlmpc.agents import _row_chunk

__all__ = ["RobustForm"]


@dataclass(frozen=True)
class RobustForm:
    """The exact form the row agents use for a disturbance set, from its interface methods.

    ``"box"`` (``|w_j| <= rad_j``, :meth:`~slspy.mpc.constraints.DisturbanceSet.box_radii`), ``"ball"``
    (``||(w(0), ..., w(T-2))||_2 <= sigma``, :attr:`~slspy.mpc.constraints.DisturbanceSet.stacked_bound`) or
    ``"polytope"`` (``Gbar w <= gbar``, :meth:`~slspy.mpc.constraints.DisturbanceSet.halfspaces`), tried in
    this order.
    """

    kind: str
    rad: np.ndarray | None = None
    sigma: float = 0.0
    Gbar: sp.csr_array | None = None
    gbar: np.ndarray | None = None

    @classmethod
    def of(cls, disturbance: Any, n: int) -> RobustForm:
        rad = disturbance.box_radii(n)
        if rad is not None:
            return cls("box", rad=np.asarray(rad, dtype=float))
        sigma = disturbance.stacked_bound
        if sigma is not None:
            return cls("ball", sigma=float(sigma))
        halfspaces = disturbance.halfspaces()
        if halfspaces is None:
            raise NotSupportedError(f"robust DLMPC handles polytopic and locally bounded disturbances; got "
                                    f"{disturbance!r}. Use method='centralized' for it.")
        Gbar, gbar = halfspaces
        if Gbar.shape[0] == 0:
            raise InvalidValueError("the polytopic disturbance has no finite bound on a non-zero row of G.")
        return cls("polytope", Gbar=sp.csr_array(Gbar), gbar=np.asarray(gbar, dtype=float))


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




def _coupling_components(Gbar: sp.csr_array) -> tuple[np.ndarray, list[list[int]], list[np.ndarray]]:
    """``(label, rows, entries)``: the component of every entry of ``w``, and each component's rows and entries.

    Two entries are in one component when a chain of rows of ``Gbar`` links them; the set ``Gbar w <= gbar``
    is the product of its components' sets, so a row's exact multipliers are the rows of the components
    its response reaches (as in :func:`slspy.mpc.centralized.blocks._coupling_components`).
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


