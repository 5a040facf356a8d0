"""The pieces of the centralized formulation: masked blocks of the maps, structural patterns, the result record."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.mpc.formulation import Support, left_map

__all__ = ["Solution"]


@dataclass(frozen=True)
class Solution:
    """What one centralized solve returns (turned into an MPCResult by SLSMPC)."""

    x_pred: np.ndarray
    u_pred: np.ndarray
    status: str
    iterations: int
    max_slack: float
    #: ``elastic`` problems: the slacks ``(state (rows, T-1), input (rows, T-1), terminal (rows,))``
    slacks: tuple | None = None


class _Block:
    """One masked matrix: its entries on ``support`` as a cvxpy expression (``None``: the constant identity)."""

    def __init__(self, cp: Any, support: Support, *, expr: Any = None, identity: bool = False,
                 nonneg: bool = False, affine: tuple | None = None) -> None:
        self.support = support
        self.affine = affine  # (M, z, c): the entries are M z + c for a cvxpy variable z (condensed blocks)
        self.identity = identity
        if identity:
            self.expr = None
        elif expr is not None:
            self.expr = expr
        else:
            self.expr = cp.Variable(support.size, nonneg=nonneg)

    def left(self, cp: Any, M: sp.csr_array) -> Any:
        """``M Phi`` as a ``(q, n)`` cvxpy expression (a constant for the identity)."""
        q, n = M.shape[0], self.support.shape[1]
        if self.identity:
            return M.toarray()
        return cp.reshape(left_map(M, self.support) @ self.expr, (q, n), order="F")



def _seen_columns(H: sp.csr_array, mask: sp.sparray, n: int) -> np.ndarray:
    """Columns ``j`` with ``|H| mask[:, j] != 0``: the disturbance entries some row of ``H`` can see."""
    if H.shape[0] == 0:
        return np.zeros(n, dtype=bool)
    return np.asarray(abs(sp.csr_array(H)).sum(axis=0) @ sp.csr_array(mask)).ravel() > 0


def _product_support(H: sp.csr_array, block: _Block) -> sp.csr_array:
    """The structural support of ``H Phi`` for the block ``Phi`` (ones)."""
    h_abs = sp.csr_array(abs(H))
    reach = h_abs if block.identity else sp.csr_array(h_abs @ _pattern(block.support))
    reach = sp.csr_array(reach, copy=True)
    reach.eliminate_zeros()
    reach.data[:] = 1.0
    return reach


def _pattern(support: Support) -> sp.csr_array:
    return sp.csr_array((np.ones(support.size), (support.rows, support.cols)), shape=support.shape)


def _ones(M: Any) -> sp.csr_array:
    """The structural pattern of ``M`` (ones where ``M`` has a non-zero)."""
    out = sp.csr_array(abs(sp.csr_array(M)))
    out.eliminate_zeros()
    out.data[:] = 1.0
    return out


def _coupling_components(Gbar: sp.csr_array, n: int) -> tuple[sp.csr_array, sp.csr_array]:
    """The coupling components of ``{w : Gbar w <= gbar}``: ``(entry_of, row_of)`` as 0/1 incidence matrices.

    Entries ``j`` and ``j'`` of ``w`` are in one component when a chain of rows
    of ``Gbar`` links them (connected components of ``|Gbar|' |Gbar|``); the set
    is the product of its components' sets. ``entry_of`` is ``(n, components)``,
    ``row_of`` ``(rows of Gbar, components)`` (a zero row belongs to none).
    """
    from scipy.sparse.csgraph import connected_components

    g = _ones(Gbar) if Gbar.shape[0] else sp.csr_array((0, n))
    _, label = connected_components(sp.csr_array(g.T @ g), directed=False)
    count = int(label.max(initial=-1)) + 1
    entry_of = sp.csr_array((np.ones(n), (np.arange(n), label)), shape=(n, count))
    return entry_of, _ones(g @ entry_of)


def _row_used(M: sp.sparray) -> np.ndarray:
    """Rows of ``M`` with a non-zero entry."""
    return np.asarray(abs(sp.csr_array(M)).sum(axis=1)).ravel() > 0


def _negated_rows(H: sp.csr_array) -> np.ndarray:
    """``partner[s] = r`` when row ``H_s = -H_r`` (the other one of a pair; ``-1``: no such row)."""
    H = sp.csr_array(H)
    H.sum_duplicates()
    H.sort_indices()
    seen: dict[tuple, int] = {}
    partner = np.full(H.shape[0], -1, dtype=np.int64)
    for r in range(H.shape[0]):
        idx, val = H.indices[H.indptr[r]:H.indptr[r + 1]], H.data[H.indptr[r]:H.indptr[r + 1]]
        mirror = seen.get((idx.tobytes(), (-val).tobytes()))
        if mirror is not None and partner[mirror] < 0 and idx.size:
            partner[r], partner[mirror] = mirror, r
        else:
            seen.setdefault((idx.tobytes(), val.tobytes()), r)
    return partner


def _sum_of_squares(cp: Any, S: sp.sparray, z: Any, blocks: int) -> Any:
    """``sum_k ||S z_k||^2`` for ``z = (z_1, ..., z_blocks)`` as one quadratic form of the variable ``z``."""
    S = sp.csr_array(S)
    gram = sp.csr_array(S.T @ S)
    gram = (gram + gram.T) / 2.0
    return cp.quad_form(z, sp.kron(sp.identity(blocks), gram, format="csc"), assume_PSD=True)
