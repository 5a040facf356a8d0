"""Per-entry sets of the ``tau`` at which an entry of a map is free (any horizon).

The supports of ``Phi_x[tau]`` (or ``Phi_u[tau]``), ``tau = 1..T``, are packed
into one :class:`TauSets`: a sparse matrix on the union of the supports whose
entries point into ``words``, an ``(nnz, W)`` int64 array of bit sets
(bit ``t % 62`` of word ``t // 62`` is set when the entry is free at
``tau = t + 1``; ``W = ceil(T / 62)``, so every horizon works).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

__all__ = ["WORD_BITS", "TauSets", "tau_sets", "free_at", "n_words", "as_bool"]

#: Bits used per int64 word (the sign bit and one more are left alone).
WORD_BITS = 62
_MASK = (1 << WORD_BITS) - 1


def n_words(horizon: int) -> int:
    return max(1, -(-int(horizon) // WORD_BITS))


def as_bool(matrix: Any) -> sp.csr_array:
    """A canonical boolean CSR matrix (no explicit zeros, sorted indices)."""
    out = sp.csr_array(matrix, dtype=bool)
    out.eliminate_zeros()
    out.sort_indices()
    return out


@dataclass(frozen=True)
class TauSets:
    """``struct``: CSC on the union support, ``data`` = 1 + the entry's row in ``words``."""

    struct: sp.csc_array
    words: np.ndarray

    @property
    def shape(self) -> tuple[int, int]:
        return self.struct.shape  # type: ignore[return-value]

    @property
    def indptr(self) -> np.ndarray:
        return self.struct.indptr

    def pattern(self) -> sp.csc_array:
        """The union support as a float CSC matrix of ones."""
        s = self.struct
        return sp.csc_array((np.ones(s.nnz), s.indices, s.indptr), shape=s.shape)

    def columns(self, cols: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``(len(cols), k)`` and bit sets ``(len(cols), k, W)`` of columns ``cols`` (``k`` entries each)."""
        idx = self.struct.indptr[cols][:, None] + np.arange(k)[None, :]
        return self.struct.indices[idx].astype(np.int64), self.words[self.struct.data[idx] - 1]


def tau_sets(patterns: list[sp.csr_array], shape: tuple[int, int]) -> TauSets:
    """Pack ``patterns[t]`` (the support at ``tau = t + 1``) into a :class:`TauSets`."""
    T = len(patterns)
    W = n_words(T)
    # consecutive taus often share one pattern object: handle each distinct pattern once
    distinct: dict[int, list[Any]] = {}
    for t, p in enumerate(patterns):
        entry = distinct.setdefault(id(p), [p, 0])
        entry[1] |= 1 << t
    union = sp.csc_array(shape, dtype=np.float64)
    for p, _ in distinct.values():
        union = union + sp.csc_array(p, dtype=np.float64)
    union = sp.csc_array(union)
    union.sum_duplicates()
    union.eliminate_zeros()
    union.sort_indices()
    nnz = union.nnz
    ids = sp.csc_array((np.arange(1, nnz + 1, dtype=np.float64), union.indices, union.indptr), shape=shape)
    words = np.zeros((nnz, W), dtype=np.int64)
    for p, bits in distinct.values():
        pos = sp.csc_array(ids.multiply(sp.csc_array(p, dtype=np.float64)))
        pos.eliminate_zeros()
        k = pos.data.astype(np.int64) - 1
        for w in range(W):
            chunk = (bits >> (WORD_BITS * w)) & _MASK
            if chunk:
                words[k, w] |= np.int64(chunk)
    struct = sp.csc_array((np.arange(1, nnz + 1, dtype=np.int64), union.indices.copy(), union.indptr.copy()),
                          shape=shape)
    return TauSets(struct, words)


def free_at(bits: np.ndarray, T: int) -> np.ndarray:
    """``(..., T, k)`` 0/1 int64: entry ``k`` free at ``tau = t + 1``, from bit sets ``(..., k, W)``."""
    t = np.arange(T)
    out = (bits[..., t // WORD_BITS] >> (t % WORD_BITS)) & 1  # (..., k, T)
    return np.swapaxes(out, -1, -2)
