r"""The lower bound of the H-infinity paths: a block Toeplitz dual certificate on ``min_y ||G_y||_inf``.

:func:`toeplitz_dual_bound` turns any block Toeplitz matrix (a solver's dual, averaged along its block diagonals)
into a certified lower bound; :func:`orientation` is the layout ``H = [G_0 ... G_T]`` it and the LMI share.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import DimensionError, InvalidValueError

__all__ = ["orientation", "toeplitz_dual_bound"]


def orientation(taps: int, rows: int, cols: int) -> tuple[np.ndarray, int, int]:
    """``(order, r, s)``: ``vec(G)[order]`` is ``H`` in C order, ``H[i, tau * s + j] = G~[tau][i, j]``.

    ``G~`` is ``G`` or, when it is wide, ``G^T`` (same norm), so ``s = min(rows, cols)``.
    """
    idx = np.arange(taps * rows * cols).reshape(taps, rows, cols)
    r, s = rows, cols
    if cols > rows:
        idx = idx.transpose(0, 2, 1)
        r, s = cols, rows
    return idx.transpose(1, 0, 2).ravel(), r, s


def _assemble_toeplitz(R: np.ndarray) -> np.ndarray:
    """The ``(T+1) s``-square matrix with block ``(a, b)`` equal to ``R[b - a]`` (``R[a - b]^T`` below the diagonal)."""
    taps, s, _ = R.shape
    Z = np.empty((taps * s, taps * s))
    for a in range(taps):
        for b in range(taps):
            Z[a * s:(a + 1) * s, b * s:(b + 1) * s] = R[b - a] if b >= a else R[a - b].T
    return Z


def toeplitz_dual_bound(J: Any, g0: Any, shape: tuple[int, int, int], R: Any) -> tuple[float, np.ndarray]:
    r"""A certified lower bound on :math:`\min_y \|G_y\|_\infty` from a block Toeplitz matrix ``R``.

    ``vec(G_y) = J y + g0`` (C order over ``(tau, row, col)``, ``shape = (T+1,
    rows, cols)``); ``R[l]`` (shape ``(T+1, s, s)``, ``s = min(rows, cols)``)
    are the lags of a block Toeplitz matrix on the ``s``-side of ``G`` (of
    ``G^T`` when ``G`` is wide). ``R`` is first made symmetric positive
    semidefinite by adding ``max(0, -lambda_min) I`` to ``R[0]``; then

    .. math:: \min_y \|G_y\|_\infty \ \ge\ \Big(\min_y \operatorname{tr}(\mathcal G_y R\, \mathcal G_y^\top)
              / \operatorname{tr} R_0\Big)^{1/2}

    (the inner minimum is a least-squares problem solved by one Cholesky
    factorization of a ``p x p`` matrix, ``p = len(y)``).

    Returns
    -------
    bound : float
    y : ndarray
        The minimizer of the weighted least-squares problem.
    """
    import scipy.linalg as sla  # lazily: keeps ``import slspy`` light

    J = sp.csr_array(J)
    g0 = np.asarray(g0, dtype=float)
    taps, rows, cols = shape
    order, r, s = orientation(taps, rows, cols)
    R = np.array(R, dtype=float)
    if R.shape != (taps, s, s):
        raise DimensionError(f"R must have shape (T+1, s, s) = {(taps, s, s)} for a map of shape {tuple(shape)}; "
                             f"got {R.shape}.")
    if J.shape[0] != taps * rows * cols or g0.shape != (J.shape[0],):
        raise DimensionError(f"J must have {taps * rows * cols} rows and g0 as many entries for a map of shape "
                             f"{tuple(shape)}; got J {J.shape} and g0 {g0.shape}.")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(g0)) and np.all(np.isfinite(J.data))):
        raise InvalidValueError("J, g0 and R must be finite (no NaN or inf).")
    R[0] = (R[0] + R[0].T) / 2
    Z = _assemble_toeplitz(R)
    lam = float(np.linalg.eigvalsh(Z)[0])
    if lam < 0:
        R[0] += (-lam) * (1 + 1e-12) * np.eye(s)
        Z = _assemble_toeplitz(R)
    scale = float(np.trace(R[0]))
    if not scale > 0:
        return 0.0, np.zeros(J.shape[1])
    Z /= scale
    K = taps * s
    p = J.shape[1]
    hess, lin, const = _weighted_gram(sp.csr_array(J[order]), g0[order], Z, r, K, s)
    if p:
        # H is singular when R is (a dual optimum usually is): a tiny ridge for the factorization, then
        # refinement against H itself, so the value below is the minimum of the unregularized problem
        ridge = 1e-13 * max(float(np.trace(hess)) / p, 1e-300)
        factor = sla.cho_factor(hess + ridge * np.eye(p))
        y = -sla.cho_solve(factor, lin)
        for _ in range(3):
            y -= sla.cho_solve(factor, hess @ y + lin)
        value = const + 2.0 * lin @ y + y @ hess @ y
    else:
        y, value = np.zeros(0), const
    return float(np.sqrt(max(value, 0.0))), y


def _weighted_gram(Jo: sp.csr_array, go: np.ndarray, Z: np.ndarray, r: int, K: int,
                   s: int) -> tuple[np.ndarray, np.ndarray, float]:
    """``(H, b, c)``: ``sum_i (Jo_i y + go_i)' Z (Jo_i y + go_i) = y' H y + 2 b' y + c`` (``Jo_i``: output ``i``).

    When every variable feeds a single input ``j`` of the map (column-separable equations, as in state
    feedback), ``Jo_i`` is block diagonal by ``j`` and ``H`` is assembled from ``s x s`` pairs of small dense
    blocks; otherwise from the sparse rows directly.
    """
    p = Jo.shape[1]
    hess = np.zeros((p, p))
    lin = np.zeros(p)
    const = 0.0
    taps = K // s
    coo = sp.coo_array(Jo)
    j_of_row = (coo.row % K) % s
    feeds = np.full(p, -1)
    feeds[coo.col] = j_of_row
    single = bool(np.all(feeds[coo.col] == j_of_row))
    G0 = go.reshape(r, K)
    const = float(np.einsum("ik,kl,il->", G0, Z, G0))
    if single and p:
        GZ = (G0 @ Z).reshape(r, taps, s)
        Zb = Z.reshape(taps, s, taps, s)
        Jr = sp.csr_array(Jo)
        groups, blocks = [], []
        for j in range(s):
            cols = np.flatnonzero(feeds == j)
            rows = (np.arange(r)[:, None] * K + np.arange(taps)[None, :] * s + j).ravel()
            groups.append(cols)
            blocks.append(Jr[rows][:, cols].toarray().reshape(r, taps, cols.size))  # (r, taps, p_j)
        for j in range(s):
            if not groups[j].size:
                continue
            lin[groups[j]] += np.einsum("itp,it->p", blocks[j], GZ[:, :, j])
            for k in range(j, s):
                if not groups[k].size:
                    continue
                left = np.einsum("itp,tu->iup", blocks[j], Zb[:, j, :, k])
                block = np.einsum("iup,iuq->pq", left, blocks[k])
                hess[np.ix_(groups[j], groups[k])] += block
                if k != j:
                    hess[np.ix_(groups[k], groups[j])] += block.T
        return hess, lin, const
    for i in range(r):
        block = sp.csr_array(Jo[i * K:(i + 1) * K])
        if not block.nnz:
            continue
        used_cols = np.unique(block.indices)
        sub = sp.csc_array(block[:, used_cols])
        Zsub = np.asarray((sub.T @ Z).T)  # Z is symmetric
        hess[np.ix_(used_cols, used_cols)] += np.asarray(sub.T @ Zsub)
        lin[used_cols] += G0[i] @ Zsub
    return hess, lin, const

