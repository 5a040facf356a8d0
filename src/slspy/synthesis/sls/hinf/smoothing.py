r"""The smoothed H-infinity norm of an affine FIR map on a frequency grid, with its gradient and dual weights.

For ``vec G_b = J_b z + g_b`` (one or more diagonal blocks of the map in orthogonal coordinates, for example the
symmetric and antisymmetric parts of a mirror-invariant map) and frequencies ``w_1 .. w_K``,

.. math::

    f_\mu(z) = \mu \log \sum_{b,k,l} \exp\big(\lambda_l(H_{b,k}) / \mu\big), \qquad
    H_{b,k} = G_b(e^{j w_k})^H G_b(e^{j w_k})

(the smaller side of each block), so ``max_k sigma_max(G(w_k))^2 <= f_mu <= max ... + mu log(#eigenvalues)``.
Its gradient is ``2 Re sum_k e^{j w_k tau} G_k V_k diag(p_k) V_k^H`` per tap, pulled back by ``J_b^T``, where
``p`` are the softmax weights of the eigenvalues (summing to one). The same weights define a positive
semidefinite measure on the output side, ``M_k = sum_l p_{k,l} u_{k,l} u_{k,l}^H`` with ``u = G v / sigma`` the
left singular vectors; :class:`~slspy.synthesis.sls.hinf.certificate.RowSideDual` turns it into a certified lower
bound. At a minimizer of ``f_mu`` the bound is within ``mu log(#eigenvalues)`` of ``f_mu``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

__all__ = ["SmoothedHInf", "SpectralPoint"]


@dataclass(frozen=True)
class SpectralPoint:
    """What :meth:`SmoothedHInf.evaluate` computed at one point: the value, the gradient and the dual weights.

    ``blocks`` holds, per block, ``(G_k, V_k, p_k, lam_k, wide)``: the responses ``(K, rows_b, cols_b)``, the
    eigenvectors and softmax weights of the kept eigenvalues and those eigenvalues, and whether the block was
    handled on its row side (more columns than rows).

    See Also
    --------
    SmoothedHInf : computes it.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> from slspy.synthesis.sls.hinf.smoothing import SmoothedHInf
    >>> s = SmoothedHInf([(sp.csr_array(np.eye(2)), np.zeros(2), (2, 1, 1))])
    >>> point = s.evaluate(np.array([1.0, 0.5]), mu=1e-3, w=np.array([0.0, np.pi]))
    >>> round(point.value, 2)  # |1 + 0.5 z^-1|^2 = 2.25 at z = 1
    2.25
    """

    value: float
    gradient: np.ndarray
    top: float
    blocks: tuple[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, bool], ...]


class SmoothedHInf:
    r"""``f_mu`` of the module docstring for the blocks ``[(J_b, g_b, (taps, rows_b, cols_b)), ...]``.

    Every block shares the variables ``z`` and the number of taps; the map's norm is the largest block norm.

    See Also
    --------
    SpectralPoint : the result of :meth:`evaluate`.
    slspy.synthesis.sls.hinf.certificate.RowSideDual : the lower bound from its weights.

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> from slspy.synthesis.sls.hinf.smoothing import SmoothedHInf
    >>> s = SmoothedHInf([(sp.csr_array(np.eye(2)), np.zeros(2), (2, 1, 1))])
    >>> point = s.evaluate(np.array([1.0, 0.5]), mu=1e-3, w=np.linspace(0.0, np.pi, 5))
    >>> point.gradient.round(3).tolist()  # d/dz of |z0 + z1|^2 at the peak w = 0
    [3.0, 3.0]
    """

    def __init__(self, blocks: list[tuple[Any, np.ndarray, tuple[int, int, int]]]) -> None:
        self.blocks = [(sp.csr_array(Jb), np.asarray(gb, dtype=float), tuple(shape)) for Jb, gb, shape in blocks]
        self.transposed = [sp.csr_array(Jb.T) for Jb, _, _ in self.blocks]
        self.n_variables = self.blocks[0][0].shape[1]

    def responses(self, z: np.ndarray, w: np.ndarray) -> list[np.ndarray]:
        """``G_b(e^{j w_k})`` for each block, shape ``(K, rows_b, cols_b)``."""
        out = []
        for Jb, gb, (taps, rows, cols) in self.blocks:
            phase = np.exp(-1j * np.outer(w, np.arange(taps)))
            out.append((phase @ (Jb @ z + gb).reshape(taps, -1)).reshape(w.size, rows, cols))
        return out

    def evaluate(self, z: np.ndarray, *, mu: float, w: np.ndarray) -> SpectralPoint:
        """``f_mu(z)`` and its gradient on the frequencies ``w`` (see the module docstring)."""
        spectra = []
        for Gk in self.responses(z, w):
            wide = Gk.shape[2] > Gk.shape[1]
            H = Gk @ np.conj(Gk.transpose(0, 2, 1)) if wide else np.conj(Gk.transpose(0, 2, 1)) @ Gk
            lam, V = np.linalg.eigh(H)
            spectra.append((Gk, lam, V, wide))
        top = max(float(lam.max()) for _, lam, _, _ in spectra)
        total = sum(float(np.exp((lam - top) / mu).sum()) for _, lam, _, _ in spectra)
        value = top + mu * np.log(total)
        gradient = np.zeros(self.n_variables)
        kept = []
        for (_, _, (taps, _, _)), JbT, (Gk, lam, V, wide) in zip(self.blocks, self.transposed, spectra):
            p = np.exp((lam - top) / mu) / total
            live = np.flatnonzero((p > 1e-300).any(axis=0))  # eigenvalues sorted ascending: the top ones
            Vr, pr, lr = V[:, :, live], p[:, live], lam[:, live]
            kept.append((Gk, Vr, pr, lr, wide))
            if not live.size:
                continue
            W = (Vr * pr[:, None, :]) @ np.conj(Vr.transpose(0, 2, 1))
            X = W @ Gk if wide else Gk @ W
            phase = np.exp(1j * np.outer(np.arange(taps), w))
            gg = 2.0 * np.real(phase @ X.reshape(w.size, -1))
            gradient += JbT @ gg.ravel()
        return SpectralPoint(value=float(value), gradient=gradient, top=top, blocks=tuple(kept))

    @staticmethod
    def row_atoms(point: SpectralPoint, bases: list[np.ndarray], *,
                  floor: float = 1e-14) -> tuple[np.ndarray, np.ndarray]:
        r"""``(U, p)``: unit output directions ``U[k, :, a]`` (the left singular vectors ``u = G v / sigma`` in the
        map's coordinates) and their softmax weights ``p[k, a]``, shapes ``(K, rows, A)`` and ``(K, A)``.

        ``bases[b]`` (``rows x rows_b``, orthonormal columns) maps block ``b``'s outputs back to the map's. Weights
        below ``floor`` and eigenvalues below ``1e-12`` of the largest are set to zero (the measure only gets
        smaller, so it stays a valid dual).
        """
        directions, weights = [], []
        for (Gk, V, p, lam, wide), Q in zip(point.blocks, bases):
            ok = (p > floor) & (lam > 1e-12 * max(point.top, 1e-300))
            if wide:  # the eigenvectors are already the left singular vectors
                U = V
            else:
                U = (Gk @ V) / np.sqrt(np.where(ok, lam, 1.0))[:, None, :]
            directions.append(Q @ U)
            weights.append(np.where(ok, p, 0.0))
        return np.concatenate(directions, axis=2), np.concatenate(weights, axis=1)

    @staticmethod
    def row_weights(point: SpectralPoint, bases: list[np.ndarray], *,
                    floor: float = 1e-14) -> tuple[np.ndarray, float]:
        r"""``(M, trace)``: the output-side measure ``M_k = sum_a p_{k,a} u_{k,a} u_{k,a}^H`` of :meth:`row_atoms`.

        ``trace`` is ``sum_k tr M_k = sum p``.
        """
        U, p = SmoothedHInf.row_atoms(point, bases, floor=floor)
        return (U * p[:, None, :]) @ np.conj(U.transpose(0, 2, 1)), float(p.sum())
