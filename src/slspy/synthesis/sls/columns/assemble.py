"""The maps, tap by tap, gathered straight from the distinct column solutions."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from slspy.fir import SparseFIRMap
from slspy.synthesis.sls.columns.tausets import WORD_BITS, TauSets

__all__ = ["assemble"]


def assemble(bits: TauSets, values: np.ndarray, pair_of_col: np.ndarray, nrows: int, T: int, dense: bool):
    """The map with ``tap[tau][i, j] = values[pair_of_col[j], tau - 1, k]`` on the entries of ``bits`` free at ``tau``.

    ``k`` is the position of row ``i`` among column ``j``'s entries. The
    entries are put in row-major (CSR) order once; each tap is then gathered
    straight into its final CSR arrays (int32 indices when they fit; no
    ``(T, nnz)`` intermediate, no per-tap format conversion), as a dense
    ``(T+1, nrows, n)`` array or a :class:`~slspy.fir.SparseFIRMap`.
    """
    bits_mat = bits.struct
    n = bits_mat.shape[1]
    nnz = bits_mat.nnz
    counts = np.diff(bits_mat.indptr)
    kmax = values.shape[2]
    small = max(nnz, nrows + 1, n + 1, values.shape[0] * kmax) < 2**31 - 1
    itype = np.int32 if small else np.int64
    # entry e (in bits_mat's column order) -> its value's index in values[:, t, :].ravel()
    within = np.arange(nnz, dtype=itype) - np.repeat(bits_mat.indptr[:-1].astype(itype), counts)
    local = pair_of_col.astype(itype)[np.repeat(np.arange(n, dtype=itype), counts)] * kmax + within
    del within
    # the CSR order of the entries: transpose a matrix whose values are the entry numbers (linear time)
    order = sp.csc_array((np.arange(nnz, dtype=itype), bits_mat.indices, bits_mat.indptr), shape=(nrows, n)).tocsr()
    perm = order.data
    cols_csr = order.indices.astype(itype, copy=False)
    rows_csr = np.repeat(np.arange(nrows, dtype=itype), np.diff(order.indptr))
    words = bits.words[bits_mat.data[perm] - 1]  # (nnz, W) in CSR order
    local = local[perm]
    del order, perm
    buf = np.empty(nnz, dtype=np.int64)
    previous = np.empty(nnz, dtype=np.int64)
    if dense:
        out = np.zeros((T + 1, nrows, n))
    else:
        taps = [sp.csr_array((nrows, n))]
    for t in range(T):
        np.right_shift(words[:, t // WORD_BITS], t % WORD_BITS, out=buf)
        np.bitwise_and(buf, 1, out=buf)
        if t == 0 or not np.array_equal(buf, previous):
            # a new support (once the locality's reach saturates, the taps share one): its entries, their
            # values' indices, and (sparse) its column indices and row pointers
            sel = np.flatnonzero(buf)
            where = local[sel]
            if dense:
                rows_sel, cols_sel = rows_csr[sel], cols_csr[sel]
            else:
                cols_sel = cols_csr[sel]
                indptr = np.zeros(nrows + 1, dtype=itype)
                np.cumsum(np.bincount(rows_csr[sel], minlength=nrows), out=indptr[1:])
            del sel
            buf, previous = previous, buf
        data = np.ascontiguousarray(values[:, t, :]).reshape(-1)[where]
        if dense:
            out[t + 1, rows_sel, cols_sel] = data
            continue
        taps.append(sp.csr_array((data, cols_sel.copy(), indptr.copy()), shape=(nrows, n)))
        del data
    return out if dense else SparseFIRMap(taps)
