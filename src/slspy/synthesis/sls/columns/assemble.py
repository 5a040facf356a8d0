"""The maps, tap by tap, gathered straight from the distinct column solutions."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from slspy.fir import SparseFIRMap
from slspy.synthesis.sls.columns.tausets import WORD_BITS, TauSets

__all__ = ["assemble"]


def assemble(bits: TauSets, values: np.ndarray, pair_of_col: np.ndarray, nrows: int, T: int, dense: bool):
    """The map with ``tap[tau][i, j] = values[tau - 1, pair_of_col[j], k]`` on the entries of ``bits`` free at ``tau``.

    ``values`` is ``(T, pairs, kmax)`` (tap-major, so that one tap's values are one contiguous block), ``k`` the
    position of row ``i`` among column ``j``'s entries. The
    entries are put in row-major (CSR) order once, and the taus at which the
    support changes are found in one pass over the bit sets; each support's
    column indices and row pointers are built once (int32 when they fit) and
    shared, read-only, by its taps, whose values are one ``take`` each from
    the distinct solutions (no ``(T, nnz)`` intermediate, no COO copy, no
    per-tap format conversion), as a dense ``(T+1, nrows, n)`` array or a
    :class:`~slspy.fir.SparseFIRMap`.
    """
    bits_mat = bits.struct
    n = bits_mat.shape[1]
    nnz = bits_mat.nnz
    counts = np.diff(bits_mat.indptr)
    kmax = values.shape[2]
    small = max(nnz, nrows + 1, n + 1, values.shape[1] * kmax) < 2**31 - 1
    itype = np.int32 if small else np.int64
    # entry e (in bits_mat's column order) -> its value's index in values[t].ravel()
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
    if dense:
        out = np.zeros((T + 1, nrows, n))
    else:
        taps = [sp.csr_array((nrows, n))]
    flat = values.reshape(T, -1)  # flat[t] is values[t].ravel(): a view
    changes = np.flatnonzero(_support_changes(words, T))
    for t, stop in zip(changes, [*changes[1:], T]):
        # a new support (once the locality's reach saturates, the taps share one): its entries, their
        # values' indices, and (sparse) its column indices and row pointers, shared by the taps until the next
        sel = np.flatnonzero((words[:, t // WORD_BITS] >> (t % WORD_BITS)) & 1)
        where = local[sel].astype(np.intp)  # take() would convert int32 indices on every tap
        if dense:
            rows_sel, cols_sel = rows_csr[sel], cols_csr[sel]
            for tau in range(t, stop):
                out[tau + 1, rows_sel, cols_sel] = flat[tau][where]
            continue
        cols_sel = cols_csr[sel]
        indptr = np.zeros(nrows + 1, dtype=itype)
        np.cumsum(np.bincount(rows_csr[sel], minlength=nrows), out=indptr[1:])
        del sel
        # read-only: the taps of one support share these arrays
        cols_sel.flags.writeable = False
        indptr.flags.writeable = False
        for tau in range(t, stop):
            taps.append(sp.csr_array((np.take(flat[tau], where), cols_sel, indptr), shape=(nrows, n)))
    return out if dense else SparseFIRMap(taps)


def _support_changes(words: np.ndarray, T: int) -> np.ndarray:
    """``(T,)`` bool: the entries free at ``tau = t + 1`` differ from those at ``t`` (always true at ``t = 0``)."""
    change = np.zeros(T, dtype=bool)
    change[0] = True
    nw = words.shape[1]
    for w in range(nw):
        x = words[:, w]
        # bit b of x ^ (x >> 1) is set when bits b and b + 1 differ: one pass for all the taus of the word
        within = int(np.bitwise_or.reduce(x ^ (x >> 1))) if x.size else 0
        for b in range(min(WORD_BITS - 1, T - 1 - w * WORD_BITS)):
            change[w * WORD_BITS + b + 1] = bool((within >> b) & 1)
        t = (w + 1) * WORD_BITS
        if t < T and x.size:
            change[t] = bool(np.any(((x >> (WORD_BITS - 1)) & 1) != (words[:, w + 1] & 1)))
    return change
