r"""The lower bound of the H-infinity paths: a block Toeplitz dual certificate on ``min_y ||G_y||_inf``.

:func:`toeplitz_dual_bound` turns any block Toeplitz matrix (a solver's dual, averaged along its block diagonals)
into a certified lower bound; :func:`orientation` is the layout ``H = [G_0 ... G_T]`` it and the LMI share.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import DimensionError, InvalidValueError

__all__ = ["orientation", "toeplitz_dual_bound", "RowSideDual"]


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



class RowSideDual:
    r"""The output-side (row-side) Toeplitz dual of ``min_y ||G_y||_inf``, one least-squares problem per column.

    For a positive semidefinite measure ``M_1 .. M_K`` (``rows x rows``) at frequencies ``w_k``,

    .. math:: \min_y \|G_y\|_\infty^2 \ \ge\ \frac{1}{\sum_k \operatorname{tr} M_k}
              \min_y \sum_k \operatorname{tr}\big(G_y(e^{j w_k})^H M_k\, G_y(e^{j w_k})\big),

    since each term is at most ``tr M_k sigma_max(G_y(w_k))^2``. The inner problem is a sum over the columns of
    ``G``: when each variable moves a single column (column-separable equations: state feedback, locality), it
    splits into one small least-squares problem per group of columns that share variables. In column ``j`` it
    is ``g_j^T Q_j g_j`` with ``g_j = J_j y_j + g0_j`` the column's live coefficients and ``Q_j`` the real part
    of the block Toeplitz matrix with lags ``R[d] = sum_k e^{j w_k d} M_k``. A ridge ``eps ||G_y||_F^2`` (the
    uniform measure, whose trace ``eps min(rows, cols)`` is added to the denominator: ``||G||_F^2 <= min(rows,
    cols) ||G||_inf^2`` on average over the circle) with ``eps = 1e-12 tr M / min(rows, cols)`` makes each
    ``H = J_j^T Q_j J_j`` positive definite. Its minimizer ``y_j`` comes from an eigendecomposition; the value
    used is ``q(y_j) - |r|^2 / lambda`` with ``r`` the computed gradient residual and ``lambda = eps
    lambda_min(J_j^T J_j)`` a lower bound on the smallest eigenvalue of ``H``, which is below the exact minimum
    whatever the error of ``y_j``: only the rounding of ``q`` and ``r`` themselves (about ``1e-15`` relative) is
    not covered.

    Parameters
    ----------
    J : sparse matrix, shape ``(taps * rows * cols, n)``
    g0 : ndarray
        ``vec G_y = J y + g0`` in C order over ``(tau, row, col)``.
    shape : tuple of int
        ``(taps, rows, cols)``.

    See Also
    --------
    toeplitz_dual_bound : the input-side dual (one dense least-squares problem).

    Examples
    --------
    A scalar map ``1 + y z^-1`` has norm ``1 + |y| >= 1``; the flat weight certifies 1:

    >>> import numpy as np, scipy.sparse as sp
    >>> from slspy.synthesis.sls.hinf.certificate import RowSideDual
    >>> dual = RowSideDual(sp.csr_array(np.array([[0.0], [1.0]])), np.array([1.0, 0.0]), (2, 1, 1))
    >>> w = np.linspace(0.0, np.pi, 9)[:8] + np.pi / 16
    >>> bound, y = dual.bound(w, np.ones((8, 1, 1)))
    >>> round(bound, 12), abs(float(y[0])) < 1e-12
    (1.0, True)
    """

    def __init__(self, J: Any, g0: Any, shape: tuple[int, int, int]) -> None:
        import scipy.sparse.csgraph as csgraph  # lazily: keeps ``import slspy`` light

        J = sp.csr_array(J)
        self.g0 = np.asarray(g0, dtype=float)
        self.shape = taps, rows, cols = tuple(int(s) for s in shape)
        if J.shape[0] != taps * rows * cols or self.g0.shape != (J.shape[0],):
            raise DimensionError(f"J must have {taps * rows * cols} rows and g0 as many entries for a map of shape "
                                 f"{self.shape}; got J {J.shape} and g0 {self.g0.shape}.")
        self.n_variables = n = J.shape[1]
        coo = sp.coo_array(J)
        column = coo.row % cols
        # columns of G and variables: connected when a variable moves the column
        graph = sp.coo_array((np.ones(coo.nnz), (column, cols + coo.col)), shape=(cols + n, cols + n))
        _, label = csgraph.connected_components(graph, directed=False)
        self.groups = []
        rows_of = np.arange(J.shape[0])
        for lab in np.unique(label[:cols]):
            in_group = np.flatnonzero(label[:cols] == lab)
            variables = np.flatnonzero(label[cols:] == lab)
            sel = rows_of[np.isin(rows_of % cols, in_group)]
            sub = J[sel]
            live = (np.diff(sub.indptr) > 0) | (self.g0[sel] != 0)
            sel = sel[live]
            tau, rest = np.divmod(sel, rows * cols)
            Jb = J[sel][:, variables].toarray()
            gram = float(np.linalg.eigvalsh(Jb.T @ Jb)[0]) if variables.size else 0.0
            self.groups.append((variables, Jb, self.g0[sel], tau, rest // cols, rest % cols, gram))

    def bound(self, w: Any, M: Any, trace: float | None = None) -> tuple[float, np.ndarray]:
        """``(bound, y)``: the lower bound of the class docstring for ``M`` (shape ``(K, rows, rows)``) and the
        minimizer ``y`` of the weighted least-squares problem (an achievable candidate)."""
        taps, rows, _ = self.shape
        w = np.asarray(w, dtype=float)
        M = np.asarray(M, dtype=complex)
        if M.shape != (w.size, rows, rows):
            raise DimensionError(f"M must have shape (K, rows, rows) = {(w.size, rows, rows)}; got {M.shape}.")
        M = (M + np.conj(M.transpose(0, 2, 1))) / 2
        trace = float(np.real(np.trace(M, axis1=1, axis2=2)).sum()) if trace is None else float(trace)
        y = np.zeros(self.n_variables)
        if not trace > 0:
            return 0.0, y
        lags = np.arange(-(taps - 1), taps)
        R = np.real(np.exp(1j * np.outer(lags, w)) @ M.reshape(w.size, -1)).reshape(lags.size, rows, rows)
        # a ridge eps ||G||_F^2 (the uniform measure, trace eps min(rows, cols) at most) makes every least-squares
        # problem positive definite, so the rounding of its solution can be bounded below
        eps = 1e-12 * trace / min(rows, self.shape[2])
        total = 0.0
        for variables, Jb, gb, tau, i, j, gram in self.groups:
            Q = R[tau[:, None] - tau[None, :] + taps - 1, i[:, None], i[None, :]]
            Q = np.where(j[:, None] == j[None, :], (Q + Q.T) / 2, 0.0)  # columns do not mix in tr(G^H M G)
            Q[np.diag_indices_from(Q)] += eps
            if not variables.size:
                total += float(gb @ Q @ gb)
                continue
            H = Jb.T @ Q @ Jb
            b = Jb.T @ (Q @ gb)
            s, U = np.linalg.eigh((H + H.T) / 2)
            yb = -U @ ((U.T @ b) / np.maximum(s, eps * gram))
            g = Jb @ yb + gb
            # q(yb) is at least the minimum, by (yb - y*)' H (yb - y*) = r' H^-1 r <= |r|^2 / (eps lambda_min(J'J))
            r = H @ yb + b
            total += float(g @ Q @ g) - float(r @ r) / max(eps * gram, 1e-300)
            y[variables] = yb
        trace += eps * min(rows, self.shape[2])
        return float(np.sqrt(max(total, 0.0) / trace)), y
