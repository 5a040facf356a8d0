"""Labelled achievability equations on given supports, built by the kernel (:mod:`slspy.synthesis.core.achievability`).

:class:`Equations` holds ``E v = e`` of the SLS achievability equations
(state feedback, or any of the four output-feedback equations) on per-tap
supports, restricted to the rows an unknown or the right-hand side touches,
with the label ``(equation, tau, i, j)`` of every row and the ``(map, tau,
row, col)`` of every unknown; the helpers here read supports column by column
and transpose the row equations of output feedback into column equations.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.synthesis.core.achievability import (
    VariableLayout,
    build_equations,
    column_equations,
    output_feedback_equations,
    state_feedback_equations,
)

__all__ = ["Equations", "column_equations", "by_column", "column_supports", "transposed", "transpose_system",
           "dense"]


def dense(M: Any) -> np.ndarray:
    """``M`` as a dense float array."""
    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)


class Equations:
    """``E v = e`` of the achievability equations on given supports, with labels.

    Unknowns: the free entries of each map at each tap, numbered map by map,
    tap by tap, row-major within a tap (the layout of
    :meth:`~slspy.synthesis.core.achievability.VariableLayout.from_taps`: within one column they are
    ordered by ``(map, tau, row)``, the same for translated columns). Equations: rows
    ``(eq, tau, i, j)`` of the equation ``eq`` (``0..3``; state feedback: ``0``) at tap ``tau``, only those
    that an unknown or the right-hand side touches.
    """

    def __init__(self, system: Any, supports: dict[str, list[Any] | None], T: int, *, equations: tuple[int, ...]):
        sf = system.state_feedback
        n, m, p = system.n_states, system.n_inputs, system.n_outputs
        shapes = {"x": (n, n), "u": (m, n)} if sf else {"xx": (n, n), "ux": (m, n), "xy": (n, p), "uy": (m, p)}
        self.shapes = shapes
        layout = VariableLayout.from_taps(shapes, supports, taps=T + 1)
        self.n_unknowns = layout.n_unknowns
        blocks = [layout[name] for name in shapes]
        cat = (lambda parts: np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64))
        self.var_map = cat([np.full(b.size, k) for k, b in enumerate(blocks)])
        self.var_tau, self.var_row, self.var_col = (cat([getattr(b, a) for b in blocks]) for a in ("tau", "row", "col"))
        all_eqs = (state_feedback_equations(system.A, system.B2, T) if sf
                   else output_feedback_equations(system.A, system.B2, system.C2, T))
        self.equation_ids = tuple(equations)
        built = build_equations(layout, [all_eqs[q] for q in equations])
        self.E, self.e, self.row_global = built.compressed()
        self._built = built
        self.eq_offset = {q: int(built.offsets[k]) for k, q in enumerate(equations)}
        self.eq_shape = {q: all_eqs[q].shape for q in equations}
        self.T = T

    def row_tau(self) -> np.ndarray:
        """``tau`` of every equation row."""
        return self._built.labels(self.row_global)[:, 1]

    def label(self, k: int) -> tuple[int, int, int, int]:
        """``(eq, tau, i, j)`` of equation row ``k``."""
        q, tau, i, j = self._built.label(int(self.row_global[k]))
        return self.equation_ids[q], tau, i, j


def by_column(taps: list[Any] | None) -> list[Any] | None:
    """The taps as CSC arrays (converted once per distinct tap) for fast column reads."""
    if taps is None:
        return None
    seen: dict[int, Any] = {}
    out = []
    for tap in taps:
        if tap is not None and id(tap) not in seen:
            csc = sp.csc_array(tap, dtype=bool)
            csc.eliminate_zeros()
            csc.sort_indices()
            seen[id(tap)] = csc
        out.append(None if tap is None else seen[id(tap)])
    return out


def column_supports(taps: list[Any] | None, j: int, rows: int, T: int) -> list[np.ndarray]:
    """Allowed rows of column ``j`` of a map at ``tau = 0..T`` (all rows when the map is unrestricted)."""
    if taps is None:
        return [np.arange(rows)] * (T + 1)
    return [np.arange(rows) if tap is None else tap.indices[tap.indptr[j] : tap.indptr[j + 1]].astype(np.int64)
            for tap in taps]


def transposed(taps: list[Any] | None) -> list[Any] | None:
    """Every tap transposed (CSR; ``None`` taps stay ``None``; equal taps stay one object)."""
    if taps is None:
        return None
    cache: dict[int, Any] = {}
    out = []
    for t in taps:
        if t is not None and id(t) not in cache:
            cache[id(t)] = sp.csr_array(sp.csr_array(t).T)
        out.append(None if t is None else cache[id(t)])
    return out


def transpose_system(system: Any):
    """The row equations of output feedback as column equations: ``(A', C2')`` with ``Phi_xx'``, ``Phi_xy'``."""
    from slspy.systems.lti import LTISystem

    return LTISystem(A=sp.csr_array(system.A).T.tocsr(), B2=sp.csr_array(system.C2).T.tocsr())
