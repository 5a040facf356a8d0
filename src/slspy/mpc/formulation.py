"""Locality masks and the sparse linear maps of masked matrices used by the SLS-MPC formulations (private).

A masked matrix ``Phi`` (shape ``(p, n)``, support ``mask``) is stored as the
vector ``v`` of its entries on the support, in column-major order (the order
of a CSC matrix's stored entries). The maps here turn ``v`` into
``vec(M Phi)`` (column-major ``vec``), into ``Phi x`` for a vector ``x`` and
back, so that every constraint of the problem is a sparse matrix times ``v``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count, as_matrix, readonly
from slspy.exceptions import DimensionError
from slspy.synthesis.core.locality import actuator_support, locality_support, same_pattern
from slspy.synthesis.core.locality import boolean_power as _kernel_power

__all__ = ["Support", "locality_masks", "left_map", "boolean_power", "same_pattern"]


def boolean_power(adjacency: sp.csr_array, power: int) -> sp.csr_array:
    """``(adjacency)^power`` with boolean arithmetic, as a float CSR array of ones (``power = 0``: the identity).

    A forward to the one boolean matrix power,
    :func:`slspy.synthesis.core.locality.boolean_power` (kept for the MPC builders).
    """
    return sp.csr_array(_kernel_power(adjacency, power), dtype=float)


def locality_masks(A: sp.csr_array, B2: sp.csr_array, locality: int | None) -> tuple[sp.csc_array, sp.csc_array]:
    """Supports ``(mask_x, mask_u)`` of every block ``Phi_x[k]`` (n x n) and ``Phi_u[k]`` (m x n).

    The d-hop special case of the locality kernel
    (:func:`slspy.synthesis.core.locality.locality_support` with ``self_loops=True``):
    ``mask_x = (|A| > 0 or I)^(d-1)`` as a boolean power (the toolbox's
    ``(|A| > 0)^(d-1)``; the identity is added so that ``Phi_x[1] = I`` is always
    in the support, which changes nothing when ``A`` has a non-zero diagonal)
    and ``mask_u = |B2|' mask_x``. ``locality=None`` gives full supports.

    See Also
    --------
    slspy.sls.locality_patterns : the same kernel for SLS synthesis.
    SLSMPC : localizes DLMPC with these masks.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.mpc import locality_masks
    >>> A = np.diag([1.0, 1.0, 1.0]) + np.diag([0.5, 0.5], 1)
    >>> mask_x, mask_u = locality_masks(A, np.eye(3)[:, :1], 2)
    >>> mask_x.toarray().astype(int).tolist()
    [[1, 1, 0], [0, 1, 1], [0, 0, 1]]
    >>> mask_u.toarray().astype(int).tolist()
    [[1, 1, 0]]
    """
    A = sp.csr_array(as_matrix(A, "A", allow_sparse=True))
    B2 = sp.csr_array(as_matrix(B2, "B2", allow_sparse=True))
    n, m = A.shape[0], B2.shape[1]
    if A.shape != (n, n) or B2.shape[0] != n:
        raise DimensionError(f"A must be square and B2 must have as many rows; got {A.shape} and {B2.shape}.")
    if locality is not None:
        locality = as_count(locality, "locality", minimum=1)
    if locality is None:
        return sp.csc_array(np.ones((n, n))), sp.csc_array(np.ones((m, n)))
    # the kernel's d-hop pattern on |A| + I (the toolbox's L = C^(d-1) with every self-loop)
    mask_x = locality_support(A, locality, self_loops=True)
    mask_u = actuator_support(B2, mask_x)
    return sp.csc_array(mask_x, dtype=float), sp.csc_array(mask_u, dtype=float)


@dataclass(frozen=True)
class Support:
    """The support of a masked ``(p, n)`` matrix: entry ``e`` sits at ``(rows[e], cols[e])`` (column-major)."""

    shape: tuple[int, int]
    rows: np.ndarray
    cols: np.ndarray

    @classmethod
    def of(cls, mask: sp.sparray) -> Support:
        m = sp.csc_array(mask)
        m.sum_duplicates()
        m.eliminate_zeros()
        m.sort_indices()
        cols = np.repeat(np.arange(m.shape[1]), np.diff(m.indptr))
        return cls(shape=(int(m.shape[0]), int(m.shape[1])), rows=readonly(m.indices.astype(np.int64)),
                   cols=readonly(cols.astype(np.int64)))

    @property
    def size(self) -> int:
        return int(self.rows.size)

    def dense(self, values: np.ndarray) -> np.ndarray:
        """The matrix with ``values`` on the support."""
        out = np.zeros(self.shape)
        out[self.rows, self.cols] = values
        return out

    def row_selector(self) -> sp.csr_array:
        """``S`` with ``Phi x = S (x[cols] * v)``: sums the entries of each row."""
        return sp.csr_array((np.ones(self.size), (self.rows, np.arange(self.size))), shape=(self.shape[0], self.size))

    def identity_values(self) -> np.ndarray:
        """``v`` of the identity restricted to the support (the diagonal entries it holds)."""
        return (self.rows == self.cols).astype(float)


def left_map(M: sp.sparray | np.ndarray, support: Support) -> sp.csr_array:
    """The sparse matrix ``L`` with ``L v = vec(M Phi(v))`` (column-major ``vec``, ``M Phi`` of shape ``(q, n)``).

    Column ``e`` of ``L`` holds column ``rows[e]`` of ``M`` at the rows of block ``cols[e]``.
    """
    Mc = sp.csc_array(M)
    Mc.sum_duplicates()
    q = Mc.shape[0]
    starts = Mc.indptr[support.rows]
    counts = Mc.indptr[support.rows + 1] - starts
    total = int(counts.sum())
    entry = np.repeat(np.arange(support.size), counts)
    offsets = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    src = np.repeat(starts, counts) + offsets
    rows = Mc.indices[src] + q * np.repeat(support.cols, counts)
    return sp.csr_array((Mc.data[src].astype(float), (rows, entry)), shape=(q * support.shape[1], support.size))
