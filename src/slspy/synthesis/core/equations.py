"""Linear equations ``E v = e`` of a synthesis problem: collecting, stacking, residuals."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import InfeasibleError

__all__ = ["collect_equalities", "stack_equalities", "equality_residual", "equation_column_scaling"]

#: Scalings whose largest/smallest factor ratio stays below this are not applied (the data is
#: already balanced, and results stay bit-identical to the unscaled solve).
SCALING_SPREAD = 2.0**10


def collect_equalities(phi: Any, constraints: list[Any]) -> list[tuple[sp.csr_array, np.ndarray]] | None:
    """All constraints' equalities, or ``None`` if some constraint is not an equality."""
    out = []
    for module in constraints:
        eqs = module.equalities(phi)
        if eqs is None:
            return None
        out.extend(eqs)
    return out


def stack_equalities(equalities: list[tuple[Any, np.ndarray]], n: int) -> tuple[sp.csr_array, np.ndarray]:
    """Stack ``E v = e`` and drop structurally empty rows (proving infeasibility if one has e != 0)."""
    if not equalities:
        return sp.csr_array((0, n)), np.zeros(0)
    E = sp.csr_array(sp.vstack([E for E, _ in equalities], format="csr"))
    e = np.concatenate([np.asarray(rhs, dtype=float) for _, rhs in equalities])
    E.eliminate_zeros()
    empty = np.diff(E.indptr) == 0
    if np.any(empty & (np.abs(e) > 0)):
        raise InfeasibleError(
            "the support constraints remove every variable from an achievability equation with a "
            "non-zero right-hand side (for example Phi_x[1] = I needs the diagonal): relax the "
            "locality/support."
        )
    keep = ~empty
    return sp.csr_array(E[keep]), e[keep]


def equality_residual(E: Any, e: np.ndarray, v: np.ndarray) -> float:
    """Residual of ``E v = e``: ``max_i |E v - e|_i`` over the size of the largest term (at least 1).

    The size is ``max(1, max_i (sum_j |E_ij v_j| + |e_i|))``: relative for
    large problems, absolute when every term is small (the achievability
    equations' natural unit is the identity on their right-hand side), and
    comparable to a solver's feasibility tolerance.
    """
    if E.shape[0] == 0:
        return 0.0
    r = np.abs(E @ v - e)
    scale = max(1.0, float((abs(E) @ np.abs(v) + np.abs(e)).max(initial=0.0)))
    return float(r.max(initial=0.0) / scale)


def _power_of_two(x: np.ndarray) -> np.ndarray:
    """Round positive factors to powers of two, so that scaling and unscaling are exact in floating point."""
    return np.exp2(np.round(np.log2(x)))


def _max_along(A: sp.csr_array, axis: int) -> np.ndarray:
    """Largest entry of each row (``axis=1``) or column (``axis=0``) of a non-negative sparse array."""
    return np.asarray(A.max(axis=axis).toarray(), dtype=float).ravel()


def equation_column_scaling(E: Any, *, iterations: int = 12) -> np.ndarray | None:
    """Column factors ``c`` (powers of two) that balance ``E diag(c)`` with row/column Ruiz equilibration.

    ``None`` when the equations are already balanced (spread under
    :data:`SCALING_SPREAD`). The variables ``v = diag(c) y`` are then of
    comparable size, which is what a conic solver's feasibility test needs.
    """
    E = abs(sp.csr_array(E))
    if E.shape[0] == 0 or E.nnz == 0:
        return None
    data = E.data[E.data > 0]
    if data.size == 0 or data.max() < SCALING_SPREAD * data.min():
        return None  # the entries span less than the spread: the balanced factors could not spread more
    r, c = np.ones(E.shape[0]), np.ones(E.shape[1])
    for _ in range(iterations):
        scaled = sp.csr_array(sp.diags_array(r) @ E @ sp.diags_array(c))
        rows, cols = _max_along(scaled, 1), _max_along(scaled, 0)
        rows[rows == 0] = 1.0
        cols[cols == 0] = 1.0
        r, c = r / np.sqrt(rows), c / np.sqrt(cols)
    c = _power_of_two(c)
    if c.max() / c.min() < SCALING_SPREAD:
        return None
    return c
