r"""The bounded-real LMI of the reduced H-infinity problem: SCS data (:class:`ReducedLMI`) and a Clarabel solve.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import SolverError
from slspy.synthesis.sls.hinf.certificate import orientation

__all__ = ["ReducedLMI", "solve_fir_hinf_lmi"]

_SQRT2 = np.sqrt(2.0)


def _svec_index(D: int) -> np.ndarray:
    """``pos[i, j]``: index in SCS's svec (lower triangle, column by column) of entry ``(i, j)``, ``i >= j``."""
    pos = -np.ones((D, D), dtype=np.int64)
    k = 0
    for j in range(D):
        pos[j:, j] = np.arange(k, k + D - j)
        k += D - j
    return pos


class ReducedLMI:
    """The bounded-real LMI in the reduced variables ``y``, as SCS data (``A x + s = b``, ``s`` in one PSD cone).

    ``x = (gamma, y, svec-free P)``; the slack is ``S = [[gamma e0 - L(P), -H^T], [-H, gamma I]] >= 0`` with
    ``L(P) = E1' P E1 - E2' P E2`` (see :func:`~slspy.synthesis.sls.norms.fir_hinf_epigraph`).
    """

    def __init__(self, J: sp.csr_array, g0: np.ndarray, shape: tuple[int, int, int]) -> None:
        taps, rows, cols = shape
        order, r, s = orientation(taps, rows, cols)
        self.shape, self.r, self.s = shape, r, s
        K = taps * s
        D = K + r
        Nn = (taps - 1) * s
        p = J.shape[1]
        self.K, self.D, self.p, self.Nn = K, D, p, Nn
        pos = _svec_index(D)
        entries_r, entries_c, entries_v = [], [], []
        b = np.zeros(D * (D + 1) // 2)
        # gamma: +1 on the diagonal of e0 (first s) and of the last r
        diag = np.concatenate([np.arange(s), np.arange(K, D)])
        entries_r.append(pos[diag, diag])
        entries_c.append(np.zeros(diag.size, dtype=np.int64))
        entries_v.append(-np.ones(diag.size))  # A x + s = b: s = -A x + b, so A holds minus the slack's coefficient
        # y: -H in block (K + i, tau * s + j); H = J[order] y + g0[order] reshaped (r, K); svec scales by sqrt(2)
        Jo = sp.coo_array(J[order])
        i_of, col_of = np.divmod(Jo.row, K)
        entries_r.append(pos[K + i_of, col_of])
        entries_c.append(1 + Jo.col.astype(np.int64))
        entries_v.append(_SQRT2 * Jo.data)
        go = np.asarray(g0)[order]
        nzg = np.flatnonzero(go)
        gi, gc = np.divmod(nzg, K)
        b[pos[K + gi, gc]] = -_SQRT2 * go[nzg]
        # P (lower triangle a >= c of the Nn-square Gram matrix, each with its own variable):
        # slack -L(P): -P[a, c] at (a, c), +P[a, c] at (a + s, c + s)
        a_idx, c_idx = np.tril_indices(Nn)
        var = 1 + p + np.arange(a_idx.size)
        w = np.where(a_idx == c_idx, 1.0, _SQRT2)
        entries_r.append(pos[a_idx, c_idx])
        entries_c.append(var)
        entries_v.append(w)
        entries_r.append(pos[a_idx + s, c_idx + s])
        entries_c.append(var)
        entries_v.append(-w)
        n_x = 1 + p + a_idx.size
        self.A = sp.csc_matrix((np.concatenate(entries_v), (np.concatenate(entries_r), np.concatenate(entries_c))),
                               shape=(b.size, n_x))
        self.A.sum_duplicates()
        self.b = b
        self.c = np.zeros(n_x)
        self.c[0] = 1.0
        self.pos = pos

    def dual_lags(self, dual: np.ndarray) -> np.ndarray:
        """SCS's PSD dual as a symmetric matrix, its leading ``K x K`` block averaged along the block diagonals."""
        D, K, s = self.D, self.K, self.s
        taps = K // s
        Z = np.zeros((D, D))
        il, jl = np.tril_indices(D)
        # tril_indices is row by row; svec is column by column: map through pos
        vals = dual[self.pos[il, jl]]
        vals = np.where(il == jl, vals, vals / _SQRT2)
        Z[il, jl] = vals
        Z[jl, il] = vals
        B = Z[:K, :K].reshape(taps, s, taps, s)
        R = np.zeros((taps, s, s))
        for lag in range(taps):
            a = np.arange(taps - lag)
            R[lag] = B[a, :, a + lag, :].mean(axis=0)
        return R



def _clarabel_rows(D: int) -> np.ndarray:
    """``perm[k]``: Clarabel's index (upper triangle, column-major) of SCS's svec entry ``k`` (lower, column-major)."""
    a_idx, b_idx = [], []
    for j in range(D):
        a_idx.append(np.arange(j, D))
        b_idx.append(np.full(D - j, j))
    a, b = np.concatenate(a_idx), np.concatenate(b_idx)  # entry (a, b), a >= b, in SCS order
    return a * (a + 1) // 2 + b


def solve_fir_hinf_lmi(J: Any, g0: Any, shape: tuple[int, int, int], *, tol: float = 1e-10
                       ) -> tuple[np.ndarray, np.ndarray, int]:
    r"""Minimize :math:`\|G_y\|_\infty` over ``y`` by the bounded-real LMI on Clarabel (small problems).

    ``vec(G_y) = J y + g0`` (C order over ``(tau, row, col)``, ``shape = (T+1, rows,
    cols)``); the LMI is that of :func:`~slspy.synthesis.sls.norms.fir_hinf_epigraph`
    written in ``y`` directly. Its size is ``(T+1) s + r`` (``s = min(rows, cols)``):
    meant for small maps such as one mode of a decoupled problem.

    Returns
    -------
    y : ndarray
        The minimizer.
    lags : ndarray, shape ``(T+1, s, s)``
        The dual's leading block averaged along its block diagonals: the block
        Toeplitz matrix to pass to :func:`~slspy.synthesis.sls.hinf.certificate.toeplitz_dual_bound`.
    iterations : int
        Clarabel's interior-point iterations.

    Raises
    ------
    SolverError
        When Clarabel does not report a solution.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.synthesis.sls.hinf.lmi import solve_fir_hinf_lmi
    >>> # G_y = 1 + y z^-1 (1 x 1): the norm 1 + |y| is smallest at y = 0
    >>> y, _, _ = solve_fir_hinf_lmi(np.array([[0.0], [1.0]]), np.array([1.0, 0.0]), (2, 1, 1))
    >>> abs(float(y[0])) < 1e-6
    True
    """
    import clarabel

    J = sp.csr_array(J, dtype=float)
    g0 = np.asarray(g0, dtype=float)
    lmi = ReducedLMI(J, g0, shape)
    perm = _clarabel_rows(lmi.D)
    A = sp.csc_matrix(lmi.A)[np.argsort(perm)]
    b = lmi.b[np.argsort(perm)]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = tol
    settings.tol_feas = tol
    n_x = lmi.c.size
    solver = clarabel.DefaultSolver(sp.csc_matrix((n_x, n_x)), lmi.c, sp.csc_matrix(A), b,
                                    [clarabel.PSDTriangleConeT(lmi.D)], settings)
    out = solver.solve()
    status = str(out.status)
    if "Solved" not in status:
        raise SolverError(f"Clarabel did not solve the bounded-real LMI of size {lmi.D} (status {status}).")
    x = np.asarray(out.x)
    z = np.asarray(out.z)[perm]  # back to SCS's order, which ReducedLMI.dual_lags reads
    return x[1:1 + lmi.p], lmi.dual_lags(z), int(out.iterations)
