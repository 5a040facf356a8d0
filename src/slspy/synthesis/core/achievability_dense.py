"""The kernel's dense entry point: ``(E, e)`` of :func:`~slspy.synthesis.core.achievability.build_equations` as
dense arrays, for the small local systems of a column (DLMPC's columns, MPC's nominal subspaces).

The same rows and unknowns as the sparse assembly, without it; a write plan per layout and equation structure is
kept on the layout, so a column solved many times pays for its plan once.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import DimensionError
from slspy.synthesis.core.achievability import Equation, VariableLayout, _check_factors

__all__ = ["dense_equations"]


def _dense_factor(M: Any) -> np.ndarray | None:
    """A term's factor as a dense float array (``None``: the identity)."""
    if M is None or (type(M) is np.ndarray and M.dtype == np.float64):
        return M
    return np.asarray(M.toarray() if sp.issparse(M) else M, dtype=float)


def dense_equations(layout: VariableLayout, equations: list[Equation] | tuple[Equation, ...]
                    ) -> tuple[np.ndarray, np.ndarray]:
    """``(E, e)`` of :func:`build_equations` as a dense array, for small local systems (the per-column entry point).

    The same rows (all of them, C order over ``(tau, i, j)`` per equation) and unknowns as
    :func:`build_equations`, without the sparse assembly: a term's factors are used as given
    (dense ``left`` / ``right``, explicit zeros kept as zeros), so a system of a few dozen unknowns
    costs a few array operations. DLMPC builds each column's equations on its footprint this way
    (the factors are the column's local blocks of ``A`` and ``B2``), and the robust problems' nominal
    subspaces each column's response. Where each term goes depends on the layout and on the
    equations' shapes and shifts only: that plan is made once per layout and structure and kept on
    the layout, so a column of a class already seen costs one write per term.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.synthesis.core.achievability import VariableLayout, state_feedback_equations
    >>> from slspy.synthesis.core.achievability_dense import dense_equations
    >>> masks = {"x": np.ones((3, 1, 1), bool), "u": np.ones((3, 1, 1), bool)}
    >>> masks["x"][0] = masks["u"][0] = False
    >>> E, e = dense_equations(VariableLayout.from_masks(masks), state_feedback_equations(np.array([[2.0]]),
    ...                                                                                   np.array([[1.0]]), 2))
    >>> E.tolist(), e.tolist()
    ([[1.0, 0.0, 0.0, 0.0], [-2.0, 1.0, -1.0, 0.0], [0.0, -2.0, 0.0, -1.0]], [1.0, 0.0, 0.0])
    """
    equations = tuple(equations)
    factors = [[(_dense_factor(t.left), _dense_factor(t.right)) for t in eq.terms] for eq in equations]
    key = tuple((eq.shape, eq.taps, tuple((t.var, t.shift, float(t.scale), None if f[0] is None else f[0].shape,
                                           None if f[1] is None else f[1].shape) for t, f in zip(eq.terms, fs)))
                for eq, fs in zip(equations, factors))
    plans = layout.__dict__.get("_dense_plans")
    if plans is None:
        plans = {}
        object.__setattr__(layout, "_dense_plans", plans)
    plan = plans.get(key)
    if plan is None:
        plan = plans[key] = _dense_plan(layout, equations, factors)
    offsets, ops = plan
    E = np.zeros((offsets[-1], layout.n_unknowns))
    e = np.zeros(offsets[-1])
    for q, t, fresh, where in ops:
        term = equations[q].terms[t]
        L, Rm = factors[q][t]
        scale = float(term.scale)
        if where is not None:  # a strided "diagonal" of dense blocks, one per tap (see _dense_plan)
            start, shape, strides = where
            diag = np.ndarray(shape, dtype=float, buffer=E, offset=start, strides=strides)
            values = L if scale == 1.0 else -L if scale == -1.0 else scale * L
            if fresh:  # nothing written there yet: store the values (no read-modify-write)
                diag[...] = values
            else:
                diag += values
            continue
        eq = equations[q]
        R, C = eq.shape
        block = layout[term.var]
        cuts = np.concatenate([[0], np.flatnonzero(np.diff(block.tau)) + 1, [block.tau.size]])
        for lo, hi in zip(cuts[:-1].tolist(), cuts[1:].tolist()):  # one run of entries per tap
            if hi == lo:
                continue
            out = int(block.tau[lo]) - term.shift
            if out < 0 or out >= eq.taps:
                continue
            base = offsets[q] + out * R * C
            ids, i, j = block.ids[lo:hi], block.row[lo:hi], block.col[lo:hi]
            # entry k adds scale * L[a, i_k] * Rm[j_k, b] at row (a, b) of the tap
            a, lv = (i[None, :], np.ones((1, ids.size))) if L is None else (np.arange(R)[:, None], L[:, i])
            b, rv = (j[None, :], np.ones((1, ids.size))) if Rm is None else (np.arange(C)[:, None], Rm[j, :].T)
            rows = base + a[:, None, :] * C + b[None, :, :]
            if fresh:  # the (row, unknown) pairs of one term are distinct
                E[rows, ids] = scale * lv[:, None, :] * rv[None, :, :]
            else:
                E[rows, ids] += scale * lv[:, None, :] * rv[None, :, :]
    for q, eq in enumerate(equations):
        if eq.rhs is not None:
            rhs = np.asarray(eq.rhs, dtype=float).ravel()
            if rhs.size != eq.n_rows:
                raise DimensionError(f"the right-hand side of equation {eq.name!r} must hold {eq.n_rows} values "
                                     f"({eq.taps} taps of {eq.shape}); got {rhs.size}.")
            e[offsets[q] : offsets[q + 1]] = rhs
    return E, e


def _dense_plan(layout: VariableLayout, equations: tuple[Equation, ...], factors: list) -> tuple[list, list]:
    """``(offsets, ops)`` for :func:`dense_equations`: per term ``(q, t, fresh, where)``, checked once.

    ``where = (byte offset, shape, strides)`` of the term's blocks in ``E`` when its map is a full column map
    on consecutive taps (tap ``tau`` of the map goes to the ``R x rows`` block at row tap ``tau - shift`` and
    the tap's unknowns: the blocks lie on one strided diagonal of ``E``), else ``None`` (entry by entry).
    ``fresh``: no earlier term of the equation reaches the same cells (two terms do only on the same map
    with the same shift).
    """
    offsets = [0]
    for eq in equations:
        offsets.append(offsets[-1] + eq.taps * eq.shape[0] * eq.shape[1])
    p, size = layout.n_unknowns, np.dtype(float).itemsize
    ops = []
    for q, eq in enumerate(equations):
        R, C = eq.shape
        written: set[tuple[str, int]] = set()
        for t, term in enumerate(eq.terms):
            block = layout[term.var]
            L, Rm = factors[q][t]
            _check_factors(block, term, eq, L, Rm)
            fresh = (term.var, term.shift) not in written
            written.add((term.var, term.shift))
            taus = block._dense_taps() if (C == 1 and Rm is None and L is not None) else None
            where = None
            if taus is not None and taus[-1] - taus[0] == len(taus) - 1:
                s0, first = block.shape[0], int(block.ids[0])
                k0 = max(0, term.shift - taus[0])
                k1 = min(len(taus), term.shift + eq.taps - taus[0])
                if k1 <= k0:
                    continue  # no tap of the map reaches the equation
                start = (offsets[q] + (taus[k0] - term.shift) * R) * p + first + k0 * s0
                where = (start * size, (k1 - k0, R, s0), ((R * p + s0) * size, p * size, size))
            ops.append((q, t, fresh, where))
    return offsets, ops


# -- the equations of the package's parametrizations ---------------------------------------------------------
