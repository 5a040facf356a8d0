"""Linear equations ``E v = e`` of a synthesis problem: collecting, stacking, residuals."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import InfeasibleError

__all__ = ["collect_equalities", "stack_equalities", "equality_residual", "equation_column_scaling", "equilibrate",
           "row_residual", "relative_to_terms"]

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
            "non-zero right-hand side (in SLS, Phi_x[1] = I needs the diagonal; in IOP, a mask on X or Z "
            "must keep the diagonal of X[0] = I + G[0] Y[0] and Z[0] = I + Y[0] G[0]): relax the "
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


def equilibrate(E: Any, *, iterations: int = 12, start: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """Row and column factors ``(r, c)`` (powers of two) with ``diag(r) E diag(c)`` of unit row/column max.

    Ruiz equilibration: ``iterations`` rounds of dividing every row and column
    by the square root of its largest entry, from the column factors ``start``
    (the variables' natural sizes when the caller knows them, see
    :meth:`~slspy.synthesis.core.variables.FIRVariables.unit_scale`; default
    ones). ``None`` when the equations are already balanced (their non-zero
    entries, or the factors found, span less than :data:`SCALING_SPREAD`).
    Structurally empty rows and columns keep their start factor. Both factors
    are powers of two, so scaling and unscaling are exact in floating point,
    and a row-wise relative residual (``|E v - e|_i`` over
    ``sum_j |E_ij v_j| + |e_i|``) is the same before and after: feasibility
    judged on the balanced equations is judged relative to the data.

    Max-norm scaling alone cannot see a variable whose equations are
    homogeneous in one block and scaled in another (the input maps of output
    feedback with ``B2 = 1e-6 I``: entries ``1e-6`` in the first achievability
    equation, ``1`` in the second, which fixes no size): ``start`` gives it.
    """
    E = sp.coo_array(E)
    E.sum_duplicates()
    keep = E.data != 0
    rows, cols, data = E.row[keep], E.col[keep], np.abs(E.data[keep])
    c = np.ones(E.shape[1]) if start is None else _power_of_two(np.asarray(start, dtype=float)[: E.shape[1]])
    if data.size == 0:
        return None
    scaled = data * c[cols]
    if scaled.max() < SCALING_SPREAD * scaled.min() and c.max() < SCALING_SPREAD * c.min():
        return None  # the entries span less than the spread: the balanced factors could not spread more
    r = np.ones(E.shape[0])
    # the largest entry of every row and column by reductions over the sorted entries (no sparse products)
    by_row, by_col = np.argsort(rows, kind="stable"), np.argsort(cols, kind="stable")
    row_ids, row_starts = np.unique(rows[by_row], return_index=True)
    col_ids, col_starts = np.unique(cols[by_col], return_index=True)
    if start is not None:
        # the rows first, in full, against the given sizes: Ruiz's square roots would split the size of a
        # homogeneous block between its rows and its variables, and lose it
        r[row_ids] = 1.0 / np.maximum.reduceat((data * c[cols])[by_row], row_starts)
    for _ in range(iterations):
        scaled = data * r[rows] * c[cols]
        r[row_ids] /= np.sqrt(np.maximum.reduceat(scaled[by_row], row_starts))
        c[col_ids] /= np.sqrt(np.maximum.reduceat(scaled[by_col], col_starts))
    r, c = _power_of_two(r), _power_of_two(c)
    if c.max() / c.min() < SCALING_SPREAD and r.max() / r.min() < SCALING_SPREAD:
        return None
    return r, c


def equation_column_scaling(E: Any, *, iterations: int = 12, start: np.ndarray | None = None) -> np.ndarray | None:
    """Column factors ``c`` (powers of two) that balance ``E diag(c)`` with row/column Ruiz equilibration.

    ``None`` when the equations are already balanced (spread under
    :data:`SCALING_SPREAD`). The variables ``v = diag(c) y`` are then of
    comparable size, which is what a conic solver's feasibility test needs.
    See :func:`equilibrate`, which also returns the row factors.
    """
    out = equilibrate(E, iterations=iterations, start=start)
    if out is None or out[1].max() / out[1].min() < SCALING_SPREAD:
        return None
    return out[1]


#: :func:`row_residual` judges a row against its own terms, or this fraction of the largest row's, if more.
ROW_FLOOR = 1e-3


def row_residual(M: Any, v: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Per column of ``v``: the worst ``|M v - rhs|_i`` over the size of row ``i``'s terms.

    The size of row ``i`` is ``sum_k |M_ik v_k| + |rhs_i|``, at least
    :data:`ROW_FLOOR` times the largest row's (rounding in the large rows
    reaches the tiny ones). Unchanged by scaling the columns of ``M``, and by
    scaling its rows when they stay comparable, as on balanced equations
    (:func:`equilibrate`): the residual is relative to the data. ``v`` and
    ``rhs`` are vectors or ``(size, k)`` arrays (``k`` right-hand sides).
    """
    v = np.asarray(v, dtype=float)
    rhs = np.asarray(rhs, dtype=float)
    v = v.reshape(v.shape[0], -1)
    rhs = rhs.reshape(rhs.shape[0], -1)
    return relative_to_terms(np.abs(M @ v - rhs), abs(M) @ np.abs(v) + np.abs(rhs))


def relative_to_terms(residual: np.ndarray, size: np.ndarray) -> np.ndarray:
    """:func:`row_residual` from the residuals ``|M v - rhs|`` and the sizes of the rows' terms (``(rows, k)``)."""
    size = np.maximum(size, ROW_FLOOR * size.max(axis=0, initial=0.0))
    return np.max(np.where(size > 0, residual / np.where(size > 0, size, 1.0), residual), axis=0, initial=0.0)
