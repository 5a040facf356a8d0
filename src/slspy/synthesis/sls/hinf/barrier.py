r"""The concave block Toeplitz dual of the reduced H-infinity problem and its derivatives (:class:`DualBarrier`).

Shared by the dual barrier and the primal-dual paths; :class:`ReducedBarrier` is the reduced problem with its
dual blocks (one, or two with the mirror symmetry).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.synthesis.sls.hinf.certificate import orientation
from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks
from slspy.synthesis.sls.hinf.reduction import ReducedHInf

__all__ = ["DualBarrier", "ReducedBarrier", "barrier_bytes", "least_squares"]

#: the shifted copies of ``Z^{-1}`` that :meth:`DualBarrier.logdet_hessian` multiplies are built in chunks of
#: at most this many bytes each
_CHUNK_BYTES = 64e6

#: blocks whose shifted copies and Hessian have at most this many entries use precomputed gathers instead
_GATHER_ENTRIES = 2_000_000


def barrier_bytes(taps: int, r: int, s: int, p: int) -> float:
    """Peak bytes of one Newton step of :class:`DualBarrier` (``m`` dual parameters, ``p`` reduced variables)."""
    m = s * (s + 1) / 2 + (taps - 1) * s * s
    n = taps * s * s
    K = taps * s
    # logdet_hessian's shifted copies (three at a time) hold `lags` lags each, at most _CHUNK_BYTES but at least
    # one lag; their products are (lags s^2) x (lags s^2)
    one_lag = 8.0 * taps * taps * s * s
    lags = max(1, min(taps, int(_CHUNK_BYTES // one_lag)))
    chunks = 4.0 * lags * one_lag + 8.0 * 3 * (lags * s * s) ** 2
    return 8.0 * (2 * n * n + 3 * m * m + 3 * m * p + 2 * p * p + 3 * r * taps * K + 4 * K * K) + chunks


def least_squares(parts: list[tuple[np.ndarray, np.ndarray, float]]) -> tuple[np.ndarray, float, Any]:
    """Minimize ``sum_b (y^T G_b y + 2 b_b^T y + c_b)``: ``(y, value, Cholesky factor of sum_b G_b)``."""
    import scipy.linalg as sla

    gram = sum(part[0] for part in parts)
    lin = sum(part[1] for part in parts)
    const = float(sum(part[2] for part in parts))
    factor = sla.cho_factor(gram)
    y = -sla.cho_solve(factor, lin)
    y -= sla.cho_solve(factor, gram @ y + lin)  # one refinement step
    return y, float(const + 2.0 * lin @ y + y @ gram @ y), factor



class DualBarrier:
    r"""The concave dual :math:`d(R) = \min_y \operatorname{tr}(H_y Z(R) H_y^\top)` over block Toeplitz ``Z(R)``.

    ``H_y`` is ``r x K`` (``K = (T+1) s``, the map or its transpose, columns
    ``(tau, j)``); the parameters ``theta`` are the upper triangle of ``R_0`` and
    every entry of ``R_1 .. R_T``, with ``Z = sum_a theta_a (U_a + U_a^T)``,
    ``U_a = S_l \otimes e_j e_k^T`` (``S_l`` the ``l``-th block shift).
    """

    def __init__(self, J: sp.csr_array, g0: np.ndarray, shape: tuple[int, int, int]) -> None:
        taps, rows, cols = shape
        order, r, s = orientation(taps, rows, cols)
        self.order, self.r, self.s, self.taps, self.shape = order, r, s, taps, shape
        self.K = taps * s
        self.p = J.shape[1]
        self.Jo = sp.csr_array(sp.csr_array(J)[order])  # rows (i, tau, j)
        self.blocks = [sp.csr_array(self.Jo[i * self.K:(i + 1) * self.K]) for i in range(r)]
        # rows of input j, in (i, tau) order: Jo[(i, tau, j)]
        idx = np.arange(r * self.K).reshape(r, taps, s)
        self.by_input_t = [sp.csr_array(self.Jo[idx[:, :, j].ravel()].T) for j in range(s)]
        # a dense J (the symmetry-adapted maps, or an SVD-reduced one) is multiplied as dense arrays
        self.dense = self.Jo.nnz > 0.25 * max(self.Jo.shape[0] * self.p, 1)
        if self.dense:
            self.J3 = self.Jo.toarray().reshape(r, self.K, self.p)
            self.by_input_t = [np.ascontiguousarray(self.J3[:, :, :].reshape(r, taps, s, self.p)[:, :, j].reshape(
                r * taps, self.p).T) for j in range(s)]
        self.H0 = np.asarray(g0, dtype=float)[order].reshape(r, self.K)
        lag, row, col = np.meshgrid(np.arange(taps), np.arange(s), np.arange(s), indexing="ij")
        self.keep = ((lag > 0) | (row <= col)).ravel()
        self.m = int(self.keep.sum())
        start = np.zeros((taps, s, s))
        start[0] = 2.0 * np.eye(s)  # d(tr R_0) / d theta: the diagonal of R_0 is 2 theta
        self.trace_row = start.ravel()[self.keep]
        self._gathers: tuple[np.ndarray, ...] | None = None  # logdet_hessian's gathers, built on first use

    def start(self) -> np.ndarray:
        full = np.zeros((self.taps, self.s, self.s))
        full[0] = np.eye(self.s) / (2.0 * self.s)  # R_0 = I / s: tr R_0 = 1
        return full.ravel()[self.keep]

    def toeplitz(self, theta: np.ndarray) -> np.ndarray:
        taps, s = self.taps, self.s
        full = np.zeros(taps * s * s)
        full[self.keep] = theta
        R = full.reshape(taps, s, s)
        R[0] = R[0] + R[0].T
        Z = np.zeros((taps, s, taps, s))
        for a in range(taps):
            for b in range(a, taps):
                Z[a, :, b, :] = R[b - a]
                if b > a:
                    Z[b, :, a, :] = R[b - a].T
        return Z.reshape(self.K, self.K)

    def lag_sums(self, F: np.ndarray) -> np.ndarray:
        """``tr(F (U_a + U_a^T)) = 2 sum_tau F[(tau, j), (tau + l, k)]`` for symmetric ``F``."""
        taps, s = self.taps, self.s
        Fb = F.reshape(taps, s, taps, s)
        out = np.zeros((taps, s, s))
        for lag in range(taps):
            a = np.arange(taps - lag)
            out[lag] = 2.0 * Fb[a, :, a + lag, :].sum(axis=0)
        return out.ravel()[self.keep]

    def quadratic(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """``(G, b, c)`` with ``tr(H_y Z H_y^T) = y^T G y + 2 b^T y + c``."""
        p = self.p
        if self.dense:
            ZJ = np.matmul(Z, self.J3)  # (r, K, p): Z J_i for every row i
            flat = self.J3.reshape(-1, p)
            gram = flat.T @ ZJ.reshape(-1, p)
        else:
            gram = np.zeros((p, p))
            for block in self.blocks:  # sum_i J_i' Z J_i, J_i sparse
                if block.nnz:
                    zj = np.asarray(block.T @ Z)  # (Z J_i)' (Z is symmetric)
                    gram += np.asarray(block.T @ zj.T)
        HZ = self.H0 @ Z
        return gram, np.asarray(self.Jo.T @ HZ.ravel()), float(np.sum(HZ * self.H0))

    def response(self, y: np.ndarray) -> np.ndarray:
        """``H_y`` (``r x K``)."""
        return np.asarray(self.Jo @ y).reshape(self.r, self.K) + self.H0

    def inner(self, Z: np.ndarray) -> tuple[np.ndarray, float, Any, np.ndarray]:
        """``(y, d, factor, H)``: the weighted least-squares minimizer, its value, the factor of its Gram, ``H_y``."""
        y, value, factor = least_squares([self.quadratic(Z)])
        return y, value, factor, self.response(y)

    def mixed(self, H: np.ndarray) -> np.ndarray:
        """``D[:, a] = d/d theta_a`` of the least-squares gradient ``2 sum_i J_i^T Z h_i`` (``p x m``).

        ``d/d theta_a (Z h_i) = (U_a + U_a^T) h_i``: with ``U_a = S_l (x) e_j e_k^T`` the ``(tau, j)``
        entry gets ``h_i[tau + l, k]`` and the ``(tau + l, k)`` entry ``h_i[tau, j]``; all lags at once
        are two Hankel-type gathers of ``H``, then one sparse product per input ``j``.
        """
        r, taps, s = self.r, self.taps, self.s
        hb = H.reshape(r, taps, s)
        pad = np.zeros((r, 3 * taps, s))
        pad[:, taps:2 * taps] = hb
        tau, lag = np.arange(taps)[:, None], np.arange(taps)[None, :]
        ahead = pad[:, taps + tau + lag].reshape(r * taps, taps * s)  # [(i, tau), (lag, k)] = h[i, tau + lag, k]
        behind = pad[:, taps + tau - lag].reshape(r * taps, taps * s)  # h[i, tau - lag, k]
        D = np.zeros((taps, s, s, self.p))
        for j in range(s):
            rows_j = self.by_input_t[j]  # p x (i, tau): J[(i, tau, j), :]^T
            if self.dense or rows_j.nnz:
                D[:, j, :, :] += np.asarray(rows_j @ ahead).reshape(self.p, taps, s).transpose(1, 2, 0)
                D[:, :, j, :] += np.asarray(rows_j @ behind).reshape(self.p, taps, s).transpose(1, 2, 0)
        D *= 2.0
        return D.reshape(taps * s * s, self.p)[self.keep].T

    def logdet_hessian(self, Y: np.ndarray) -> np.ndarray:
        r"""``tr(Y E_a Y E_b)`` for ``Y = Z^{-1}`` (minus the Hessian of ``log det Z``), by matrix products.

        With ``E_a = U_a + U_a^T`` and ``Y`` symmetric, ``tr(Y E_a Y E_b) = 2 tr(Y U_a Y U_b) + 2 tr(Y U_a Y U_b^T)``
        and, for ``a = (l, j, k)``, ``b = (l', j', k')``,
        ``tr(Y U_a Y U_b) = sum_{tau, tau'} S[l, tau, tau', k, j'] S[l', tau', tau, k', j]`` and
        ``tr(Y U_a Y U_b^T) = sum_{tau, sigma} S[l, tau, sigma, k, k'] S^-[l', sigma, tau, j', j]`` with the
        shifted blocks ``S[l, tau, tau'] = Y[tau + l, tau']`` and ``S^-[l, tau, tau'] = Y[tau - l, tau']`` (zero
        outside the horizon): products of ``(T+1) s^2 x (T+1)^2`` matrices, built a few lags at a time so that
        the shifted copies stay within :data:`_CHUNK_BYTES`.
        """
        taps, s = self.taps, self.s
        n = taps * s * s
        width = taps * taps
        if n * width <= _GATHER_ENTRIES and self.m * self.m <= _GATHER_ENTRIES:
            # small blocks: the shifted copies and the reordering of the products as precomputed gathers
            if self._gathers is None:
                self._gathers = self._gather_indices()
            left, right1, right2, out1, out2 = self._gathers
            padded = np.append(Y.ravel(), 0.0)  # index K^2: the zero outside the horizon
            a = padded[left]
            one, two = a @ padded[right1].T, a @ padded[right2].T
            out = one.ravel()[out1]
            out += two.ravel()[out2]
            out *= 2.0
            return out.reshape(self.m, self.m)
        return self._logdet_hessian_chunked(Y)

    def _gather_indices(self) -> tuple[np.ndarray, ...]:
        """The flat indices behind :meth:`_logdet_hessian_chunked` with one chunk, found by running it on labels."""
        K, n = self.K, self.taps * self.s * self.s
        labels = np.arange(1.0, K * K + 1.0).reshape(K, K)  # Y[i, j] -> i K + j + 1; 0 marks the padding
        parts = self._logdet_hessian_chunked(labels, labels_only=True)
        left, right1, right2 = ((part.astype(np.int64) - 1) % (K * K + 1) for part in parts)
        # the products' entries, labelled the same way, through the reordering and the kept parameters
        one = np.arange(n * n, dtype=np.int64).reshape(self.taps, self.s, self.s, self.taps, self.s, self.s)
        full1 = one.transpose(0, 5, 1, 3, 2, 4).reshape(n, n)[np.ix_(self.keep, self.keep)]
        full2 = one.transpose(0, 5, 1, 3, 4, 2).reshape(n, n)[np.ix_(self.keep, self.keep)]
        return left, right1, right2, full1.ravel(), full2.ravel()

    def _logdet_hessian_chunked(self, Y: np.ndarray, *, labels_only: bool = False) -> Any:
        """:meth:`logdet_hessian` by shifted copies built a few lags at a time (``labels_only``: the three
        shifted copies of a single chunk, for :meth:`_gather_indices`)."""
        taps, s = self.taps, self.s
        blocks = Y.reshape(taps, s, taps, s).transpose(0, 2, 1, 3)  # [tau, tau', a, b]
        n = taps * s * s
        width = taps * taps
        step = max(1, min(taps, int(_CHUNK_BYTES // (8.0 * width * s * s))))
        if labels_only:
            step = taps
        chunks = [np.arange(start, min(start + step, taps)) for start in range(0, taps, step)]

        def shifted(lags: np.ndarray, sign: int, swap: bool) -> np.ndarray:
            out = np.zeros((lags.size, taps, taps, s, s))
            for row, lag in enumerate(lags):
                if sign > 0:
                    out[row, :taps - lag] = blocks[lag:]
                else:
                    out[row, lag:] = blocks[:taps - lag]
            axes = (0, 3, 4, 2, 1) if swap else (0, 3, 4, 1, 2)
            return np.ascontiguousarray(out.transpose(axes)).reshape(lags.size * s * s, width)

        if labels_only:
            lags = chunks[0]
            return shifted(lags, +1, False), shifted(lags, +1, True), shifted(lags, -1, True)
        full = np.empty((taps, s, s, taps, s, s))  # [l, j, k, l', j', k']
        for rows_ in chunks:
            left = shifted(rows_, +1, False)  # [(l, k, j'), (tau, tau')]
            for cols_ in chunks:
                one = (left @ shifted(cols_, +1, True).T).reshape(rows_.size, s, s, cols_.size, s, s)
                two = (left @ shifted(cols_, -1, True).T).reshape(rows_.size, s, s, cols_.size, s, s)
                block = one.transpose(0, 5, 1, 3, 2, 4) + two.transpose(0, 5, 1, 3, 4, 2)
                full[rows_[0]:rows_[-1] + 1, :, :, cols_[0]:cols_[-1] + 1] = block
        out = full.reshape(n, n)[np.ix_(self.keep, self.keep)]
        out *= 2.0
        return out

    def map_of(self, H: np.ndarray) -> np.ndarray:
        g = np.zeros(self.order.size)
        g[self.order] = H.ravel()
        return g.reshape(self.shape)



class ReducedBarrier(ReducedHInf):
    r"""A reduced H-infinity problem: ``v = v_0 + N (W) y``, ``vec G = J y + g_0``, and its Toeplitz dual blocks.

    With the mirror symmetry ``y = y_sym + N_sym \hat y`` and the blocks are in ``\hat y``; :meth:`full` maps
    the blocks' variables back to ``y``, :meth:`map_of` gives the map ``G`` itself.
    """

    def full(self, yhat: np.ndarray) -> np.ndarray:
        return yhat if self.Nsym is None else self.ysym + self.Nsym @ yhat

    def map_of(self, yhat: np.ndarray) -> np.ndarray:
        return (np.asarray(self.J @ self.full(yhat)) + self.g0).reshape(self.shape)

    def exact_norm(self, yhat: np.ndarray) -> float:
        """``||G||_inf`` of the map of ``yhat``: the largest of its blocks' norms (the blocks are an orthogonal
        change of coordinates of the map, less its zero taps)."""
        return max(fir_hinf_peaks(b.map_of(b.response(yhat)), all_peaks=False)[0] for b in self.blocks)

