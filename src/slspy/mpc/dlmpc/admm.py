"""The ADMM iteration of DLMPC (nominal and robust): the row phase, the column phase, the dual update, the
stopping rule and the penalty updates, on the hooks of a solver.

The solver provides (and :func:`run_admm` calls, in this order, every iteration) ``_row_phase(V, data, rho)``
(the row agents' prox of ``V = Psi_a - Lambda_a``), ``_col_phase(vbar)`` (the column projections of the copies'
average) and, when the residuals pass, ``_accepts(psi, x0)`` (the feasibility part of the stopping rule); and
the attributes ``_copy_entry`` / ``_count_entry`` / ``_unit_counts`` / ``_nnz`` (the copy layout),
``_balance_copies`` (copies whose residuals must also pass on their own, or None), ``relaxation``,
``tolerance``, ``max_iterations``, ``adaptive_rho`` and ``rho0``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from slspy.synthesis.core.blas import single_threaded

__all__ = ["run_admm"]

_RHO_FIRST, _RHO_EVERY, _RHO_GROWTH = 10, 5, 1.2  # penalty updates at iterations 10, 15, 20, 25, 30, 36, ...
_RHO_TRIGGER = 2.0  # update rho when the relative residuals differ by more than this factor
# rho stays within [1e-6, 1e6] (OSQP's range; the iterations run on x0 / scale, so absolute bounds fit every
# plant) or the user's rho0 if outside: on an infeasible step the updates would otherwise double it for ever,
# until it overflows and the warm start becomes NaN
_RHO_MIN, _RHO_MAX = 1e-6, 1e6


def run_admm(solver: Any, psi: np.ndarray, lam: np.ndarray, rho: float, data: Any, x0: np.ndarray) -> tuple:
    """Iterate from ``(psi, lam, rho)`` until the stopping rule holds or ``max_iterations``.

    Returns ``(psi, lam, rho, status, iterations, primal_residual, dual_residual)`` with ``status``
    ``"optimal"`` or ``"max_iterations"``; ``data`` is the solver's ``_step_data(x0)``.
    """
    ce, cnt = solver._copy_entry, solver._count_entry
    alpha = solver.relaxation
    eps = solver.tolerance
    floor = 1e-3 * math.sqrt(ce.size)
    psi_c = psi[ce]
    status = "max_iterations"
    r_norm = s_norm = float("nan")
    it = 0
    next_update = _RHO_FIRST
    next_boost = 0
    unit = solver._unit_counts  # every entry copied once: ce is a permutation
    vbar = np.zeros(solver._nnz)
    work = np.empty(ce.size)
    rho_range = (min(solver.rho0, _RHO_MIN), max(solver.rho0, _RHO_MAX))
    with np.errstate(divide="ignore", invalid="ignore"), single_threaded():
        for it in range(1, solver.max_iterations + 1):
            np.subtract(psi_c, lam, out=work)
            phi = solver._row_phase(work, data, rho)
            # work = phi_hat + lam, phi_hat = alpha phi + (1 - alpha) psi_c (over-relaxation)
            if alpha == 1.0:
                np.add(phi, lam, out=work)
            else:
                np.multiply(phi, alpha, out=work)
                work += (1.0 - alpha) * psi_c
                work += lam
            if unit:
                vbar[ce] = work
            else:
                # entries without a copy (robust DLMPC's free disturbance entries) average to 0: the
                # column projection gives them weight 0
                np.divide(np.bincount(ce, weights=work, minlength=solver._nnz), cnt, out=vbar, where=cnt > 0)
            psi = solver._col_phase(vbar)
            psi_c_new = psi[ce]
            psi_c_old = psi_c
            # lam <- lam + phi_hat - psi_c_new, with work = phi_hat + lam
            np.subtract(work, psi_c_new, out=lam)
            np.subtract(psi_c_new, psi_c, out=work)
            s_norm = rho * float(np.sqrt(work @ work))
            np.subtract(phi, psi_c_new, out=work)
            r_norm = float(np.sqrt(work @ work))
            psi_c = psi_c_new
            eps_pri = eps * (floor + max(np.linalg.norm(phi), np.linalg.norm(psi_c)))
            eps_dual = eps * (floor + rho * np.linalg.norm(lam))
            sel = solver._balance_copies
            if r_norm <= eps_pri and s_norm <= eps_dual and (
                    sel is None or _passes(*_part_residuals(sel, phi, psi_c, psi_c_old, lam, rho, eps, floor))):
                if solver._accepts(psi, x0):
                    status = "optimal"
                    break
                if solver.adaptive_rho and it >= next_boost:
                    # the residuals are small but Psi's prediction still violates a constraint:
                    # weigh primal feasibility more (the scaled dual rescaled as always)
                    next_boost = it + _RHO_EVERY
                    rho = _rescale_rho(rho, 2.0, lam, rho_range)
                    continue
            if solver.adaptive_rho and it >= next_update:
                next_update = max(it + _RHO_EVERY, int(it * _RHO_GROWTH))
                # balance the residuals relative to their stopping thresholds, on the copies where rho
                # matters (robust DLMPC: the x(0) part; its disturbance part is a feasibility problem,
                # whose iterates do not depend on rho)
                if sel is None:
                    rb, sb, pb, db = r_norm, s_norm, eps_pri, eps_dual
                else:
                    rb, sb, pb, db = _part_residuals(sel, phi, psi_c, psi_c_old, lam, rho, eps, floor)
                ratio = math.sqrt((rb / pb) / max(sb / db, 1e-300))
                if not (1.0 / _RHO_TRIGGER <= ratio <= _RHO_TRIGGER):
                    rho = _rescale_rho(rho, min(max(ratio, 1e-3), 1e3), lam, rho_range)
    return psi, lam, rho, status, it, r_norm, s_norm


def _part_residuals(sel: np.ndarray, phi: np.ndarray, psi_c: np.ndarray, psi_c_old: np.ndarray, lam: np.ndarray,
                    rho: float, eps: float, floor: float) -> tuple[float, float, float, float]:
    """The residuals and thresholds of the stopping rule restricted to the copies ``sel``."""
    r = float(np.linalg.norm(phi[sel] - psi_c[sel]))
    s = rho * float(np.linalg.norm(psi_c[sel] - psi_c_old[sel]))
    p = eps * (floor + max(np.linalg.norm(phi[sel]), np.linalg.norm(psi_c[sel])))
    d = eps * (floor + rho * np.linalg.norm(lam[sel]))
    return r, s, p, d


def _passes(r: float, s: float, p: float, d: float) -> bool:
    return r <= p and s <= d


def _rescale_rho(rho: float, factor: float, lam: np.ndarray, rho_range: tuple[float, float]) -> float:
    """``rho * factor`` clipped to ``rho_range``; ``lam`` (the scaled dual) is rescaled in place: ``rho lam`` stays."""
    new = min(max(rho * factor, rho_range[0]), rho_range[1])
    if new != rho:
        lam *= rho / new
    return new


