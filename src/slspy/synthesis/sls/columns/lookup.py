"""Vectorized sparse indexing for the column paths: lookups, positions, distinct rows."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

__all__ = ["Lookup", "csr", "column_entries", "positions", "unique_rows", "row_translates"]


def csr(matrix: Any) -> sp.csr_array:
    """A canonical float CSR matrix (duplicates summed, indices sorted)."""
    out = sp.csr_array(matrix, dtype=float)
    out.sum_duplicates()
    out.sort_indices()
    return out


class Lookup:
    """Vectorized ``M[rows, cols]`` for a sparse ``M`` (zero off its support).

    Rows with few entries (networks) are scanned directly: each query reads
    its row's window of at most ``width`` entries, which is contiguous in
    memory; otherwise a binary search over the sorted ``row * ncols + col`` keys.
    """

    _MAX_WIDTH = 8

    def __init__(self, matrix: Any) -> None:
        c = csr(matrix)
        self.ncols = c.shape[1]
        counts = np.diff(c.indptr)
        self.width = int(counts.max()) if counts.size else 0
        if self.width <= self._MAX_WIDTH:
            # pad the column indices with -1 so that every window of `width` entries is in range
            self.indptr = c.indptr.astype(np.int64)
            self.indices = np.concatenate([c.indices.astype(np.int64), np.full(self.width, -1)])
            self.data = np.concatenate([c.data, np.zeros(self.width)])
            self.keys = None
            return
        rows = np.repeat(np.arange(c.shape[0], dtype=np.int64), counts)
        self.keys = rows * self.ncols + c.indices.astype(np.int64)
        self.data = c.data

    def __call__(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        rows, cols = np.broadcast_arrays(rows, cols)
        if self.keys is None:
            out = np.zeros(rows.shape)
            if self.width == 0:
                return out
            start = self.indptr[rows]
            end = self.indptr[rows + 1]
            for k in range(self.width):  # the windows may overrun a row: check the position too
                pos = start + k
                hit = (self.indices[pos] == cols) & (pos < end)
                out += np.where(hit, self.data[pos], 0.0)
            return out
        q = rows.astype(np.int64) * self.ncols + cols
        if self.keys.size == 0:
            return np.zeros(q.shape)
        pos = np.minimum(np.searchsorted(self.keys, q), self.keys.size - 1)
        return np.where(self.keys[pos] == q, self.data[pos], 0.0)


def column_entries(mat: sp.csc_array, cols: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices and data of columns ``cols`` (each with ``k`` entries) as ``(len(cols), k)``."""
    idx = mat.indptr[cols][:, None] + np.arange(k)[None, :]
    return mat.indices[idx].astype(np.int64), mat.data[idx]


def positions(haystack: np.ndarray, needles: np.ndarray, n: int) -> np.ndarray:
    """Row-wise ``searchsorted`` of sorted rows (``needles[g]`` inside ``haystack[g]``)."""
    g, r = haystack.shape
    if r * needles.shape[1] <= 1024:  # short rows: count the smaller entries directly
        return np.sum(haystack[:, None, :] < needles[:, :, None], axis=2)
    off = (np.arange(g, dtype=np.int64) * (n + 1))[:, None]
    flat = (haystack + off).ravel()
    pos = np.searchsorted(flat, (needles + off).ravel()).reshape(needles.shape)
    return pos - (np.arange(g) * haystack.shape[1])[:, None]


def unique_rows(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(first, inverse)`` of the distinct rows (bitwise), hashing rows before the exact check.

    ``data[first]`` are the distinct rows and ``data[first][inverse]`` is ``data``. When every row is distinct,
    ``first`` and ``inverse`` are both ``arange(len(data))`` (the rows keep their order: a caller may use
    ``data`` itself instead of the copy ``data[first]``).
    """
    data = np.ascontiguousarray(data)
    rows = data.shape[0]
    if rows <= 1:
        return np.arange(rows), np.zeros(rows, dtype=np.int64)
    if data.dtype.itemsize == 8 and _all_rows_equal(data):
        # one class (identity matrices, the interior of a homogeneous network): no sort
        return np.zeros(1, dtype=np.int64), np.zeros(rows, dtype=np.int64)
    words = data.view(np.uint64).reshape(rows, -1) if data.dtype.itemsize == 8 else None
    if words is not None:
        mult = np.random.default_rng(12345).integers(1, 2**63, size=words.shape[1], dtype=np.uint64) | np.uint64(1)
        # sum_k w_k m_k ^ sum_k w_(K-1-k) m_k (mod 2^64), as products of the matrix and the two multiplier vectors:
        # no (rows, K) temporaries (the same numbers: integer sums wrap in any order)
        h = (words @ mult) ^ (words @ mult[::-1])
        _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
        if first.size == rows:  # distinct hashes: distinct rows (equal rows hash alike), nothing to check
            return np.arange(rows), np.arange(rows)
        inverse = inverse.ravel()
        if np.array_equal(words, words[first[inverse]]):  # no collision: the hash classes are exact
            return first, inverse
    view = data.view(np.dtype((np.void, data.dtype.itemsize * data.shape[1]))).ravel()
    _, first, inverse = np.unique(view, return_index=True, return_inverse=True)
    if first.size == rows:
        return np.arange(rows), np.arange(rows)
    return first, inverse.ravel()


def _all_rows_equal(data: np.ndarray) -> bool:
    """Every row of ``data`` equals its first, bit for bit (compared as integers, so NaNs and -0.0 count as bits)."""
    if data.size == 0:
        return True
    words = data.view(np.int64).reshape(data.shape[0], -1)
    return bool((words == words[0]).all())


#: :func:`row_translates` gives up on rows with more entries (dense rows: no translation structure to find)
TRANSLATE_MAX_WIDTH = 64


def row_translates(matrix: Any) -> np.ndarray | None:
    """Class ids of the rows of ``matrix`` up to translation, or ``None`` for rows wider than
    :data:`TRANSLATE_MAX_WIDTH`.

    Rows ``i`` and ``k`` share a class when they hold the same values (bit for bit) at the same offsets
    from the diagonal: ``M[i, i + d] == M[k, k + d]`` for every ``d`` (absent entries included, in the
    canonical form of :func:`csr`, which is what :class:`Lookup` reads). Then ``M[j + a, j + b]`` is the
    same for columns ``j`` whose rows ``j + a`` fall in one class: the local data of two columns whose
    footprints are translates of each other and touch rows of the same classes are identical.
    """
    c = csr(matrix)
    nrows = c.shape[0]
    counts = np.diff(c.indptr)
    width = int(counts.max()) if counts.size else 0
    if width > TRANSLATE_MAX_WIDTH:
        return None
    rows = np.repeat(np.arange(nrows, dtype=np.int64), counts)
    within = np.arange(c.nnz, dtype=np.int64) - np.repeat(c.indptr[:-1].astype(np.int64), counts)
    offsets = np.zeros((nrows, width), dtype=np.int64)
    offsets[rows, within] = c.indices.astype(np.int64) - rows
    values = np.zeros((nrows, width))
    values[rows, within] = c.data
    key = np.concatenate([counts.astype(np.int64)[:, None], offsets, values.view(np.int64)], axis=1)
    return unique_rows(key)[1]
