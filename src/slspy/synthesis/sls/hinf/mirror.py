r"""The mirror symmetry of a plant (reversing the state order) and the problem it reduces to.

When the plant and the achievable maps are invariant under the mirror, the H-infinity optimum is attained by
an invariant map, block diagonal in the symmetry-adapted coordinates (:func:`symmetric_blocks`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.synthesis.sls.hinf.reduction import MAX_DENSE_STATES

__all__ = ["mirror_symmetry", "mirror_basis", "symmetric_blocks", "plant_mirror"]


def _involution_matching(M: np.ndarray, moved: np.ndarray, axis: int) -> np.ndarray | None:
    """The permutation ``q`` with ``moved`` equal to ``M`` with its rows (``axis=0``) or columns reordered by ``q``.

    ``moved[k] == M[q[k]]`` along ``axis``, matched exactly after rounding to 12 significant digits; ``None``
    when no such involution exists.
    """
    A, B = (M, moved) if axis == 0 else (M.T, moved.T)
    scale = max(float(np.max(np.abs(A), initial=0.0)), 1e-300)
    keys: dict[bytes, list[int]] = {}
    for i, row in enumerate(np.round(A / scale, 12) + 0.0):
        keys.setdefault(row.tobytes(), []).append(i)
    q = np.empty(A.shape[0], dtype=int)
    for k, row in enumerate(np.round(B / scale, 12) + 0.0):
        found = keys.get(row.tobytes())
        if not found:
            return None
        q[k] = found.pop(0)
    return q if np.array_equal(q[q], np.arange(q.size)) else None


def mirror_symmetry(A: Any, B1: Any, B2: Any, C1: Any, D12: Any) -> tuple[np.ndarray, np.ndarray] | None:
    r"""``(pi_z, pi_w)``: the permutations of ``z`` and ``w`` induced by reversing the state order, if it is a symmetry.

    Reversing the states (``P_x``) is a symmetry of the state-feedback map
    ``G = C_1 \Phi_x B_1 + D_{12} \Phi_u B_1`` when ``P_x A P_x^T = A`` and some permutations of the inputs,
    disturbances and regulated outputs satisfy ``P_x B_2 = B_2 P_u``, ``P_x B_1 = B_1 P_w`` and
    ``[C_1 P_x^T,\ D_{12} P_u^T] = P_z [C_1,\ D_{12}]``; they are found by matching columns and rows exactly.
    ``None`` when any match fails. (The caller checks the symmetry again on the constrained maps themselves:
    locality and other supports must respect it too.)

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[0.4, 0.1, 0.0], [0.1, 0.3, 0.1], [0.0, 0.1, 0.4]])
    >>> pz, pw = mirror_symmetry(A, np.eye(3), np.eye(3), np.vstack([np.eye(3), np.zeros((3, 3))]),
    ...                          np.vstack([np.zeros((3, 3)), np.eye(3)]))
    >>> pz.tolist(), pw.tolist()
    ([2, 1, 0, 5, 4, 3], [2, 1, 0])
    """
    A, B1, B2, C1, D12 = (np.asarray(m.toarray() if sp.issparse(m) else m, dtype=float) for m in (A, B1, B2, C1, D12))
    n = A.shape[0]
    rev = np.arange(n)[::-1]
    if n < 2 or not np.allclose(A[np.ix_(rev, rev)], A, rtol=0.0, atol=1e-12 * max(1.0, np.abs(A).max())):
        return None
    pu = _involution_matching(B2, B2[rev], axis=1)  # B2[rev][:, k] == B2[:, pu[k]]
    pw = _involution_matching(B1, B1[rev], axis=1)
    if pu is None or pw is None:
        return None
    pz = _involution_matching(np.hstack([C1, D12]), np.hstack([C1[:, rev], D12[:, pu]]), axis=0)
    if pz is None:
        return None
    return pz, pw


def mirror_basis(perm: np.ndarray) -> tuple[np.ndarray, int]:
    """``(V, k)``: an orthonormal basis whose first ``k`` columns span the +1 eigenspace of the involution ``perm``."""
    n = perm.size
    plus, minus = [], []
    for i in range(n):
        j = int(perm[i])
        if j == i:
            e = np.zeros(n)
            e[i] = 1.0
            plus.append(e)
        elif i < j:
            e = np.zeros(n)
            e[i], e[j] = 1.0, 1.0
            plus.append(e / np.sqrt(2.0))
            f = np.zeros(n)
            f[i], f[j] = 1.0, -1.0
            minus.append(f / np.sqrt(2.0))
    return np.array(plus + minus).T, len(plus)


def symmetric_blocks(J: sp.csr_array, g0: np.ndarray, shape: tuple[int, int, int], pz: np.ndarray,
                      pw: np.ndarray) -> tuple[list[tuple[Any, np.ndarray, tuple[int, int, int]]], np.ndarray,
                                               np.ndarray] | None:
    r"""The maps of the symmetry-reduced problem, or ``None`` when the achievable set is not invariant.

    ``P`` maps ``G[\tau] \mapsto P_z G[\tau] P_w^T`` (``G[tau][pz, :][:, pw]``). The set
    ``{g_0 + J y}`` is invariant when ``P J = J X`` and ``P g_0 - g_0 = J x_0`` are solvable (checked to
    1e-10 relative); its fixed maps are ``y = x_0 / 2 + N \hat y`` with ``N`` a basis of the +1 eigenspace of
    ``X``. In the symmetry-adapted bases ``V_z``, ``V_w`` of ``P_z``, ``P_w`` a fixed map is block diagonal, so
    its norm is the larger of the norms of its two diagonal blocks. Returns the blocks as ``(J_b, g_b, shape_b)``
    in ``\hat y``, and ``(N, x_0 / 2)``.
    """
    import scipy.linalg as sla

    taps, rows, cols = shape
    idx = np.arange(taps * rows * cols).reshape(taps, rows, cols)
    moved = idx[:, pz][:, :, pw].ravel()  # (P g)[k] = g[moved[k]]
    J = sp.csr_array(J)
    PJ, Pg = J[moved], g0[moved]
    rhs_g = Pg - g0
    scale = max(float(np.abs(PJ.data).max(initial=0.0)), float(np.abs(rhs_g).max(initial=0.0)),
                float(np.abs(g0).max(initial=0.0)), 1e-300)

    def misfit(sol: np.ndarray) -> float:
        return float(np.abs(np.asarray(J @ sol) - np.column_stack([PJ.toarray(), rhs_g])).max())

    # P J = J X, P g0 - g0 = J x0: the normal equations (sparse Gram) first, Householder QR if they are inaccurate
    sol = None
    try:
        factor = sla.cho_factor(np.asarray((J.T @ J).todense()))
        sol = sla.cho_solve(factor, np.column_stack([np.asarray((J.T @ PJ).todense()), J.T @ rhs_g]))
        if misfit(sol) > 1e-10 * scale:
            sol = None
    except np.linalg.LinAlgError:
        sol = None
    if sol is None:
        Q, R = np.linalg.qr(J.toarray())
        sol = sla.solve_triangular(R, Q.T @ np.column_stack([PJ.toarray(), rhs_g]))
        if misfit(sol) > 1e-10 * scale:
            return None
    X, x0 = sol[:, :-1], sol[:, -1]
    # (I + X) / 2 is a projection onto the fixed directions (X is an involution): its range by pivoted QR,
    # whose diagonal separates the rank (entries of order one) from rounding
    Qp, Rp, _ = sla.qr((np.eye(X.shape[0]) + X) / 2.0, pivoting=True, mode="economic")
    diag = np.abs(np.diag(Rp))
    rank = int(np.sum(diag > 1e-8 * max(float(diag[0]) if diag.size else 0.0, 1e-300)))
    N = Qp[:, :rank]
    if N.shape[1] == 0:
        return None
    Vz, kz = mirror_basis(pz)
    Vw, kw = mirror_basis(pw)
    Js = np.asarray(J @ N).reshape(taps, rows, cols, -1)
    gs = (g0 + np.asarray(J @ (x0 / 2.0))).reshape(taps, rows, cols)
    Jt = np.tensordot(np.tensordot(Js, Vz, axes=([1], [0])), Vw, axes=([1], [0])).transpose(0, 2, 3, 1)
    gt = np.tensordot(np.tensordot(gs, Vz, axes=([1], [0])), Vw, axes=([1], [0]))
    blocks = []
    for zs, ws in ((slice(0, kz), slice(0, kw)), (slice(kz, rows), slice(kw, cols))):
        Jb, gb = Jt[:, zs, ws], gt[:, zs, ws]
        if Jb.shape[1] and Jb.shape[2]:
            blocks.append((sp.csr_array(Jb.reshape(-1, N.shape[1])), gb.ravel().copy(), gb.shape))
    off = [(slice(0, kz), slice(kw, cols)), (slice(kz, rows), slice(0, kw))]
    leak = max(max(float(np.abs(Jt[:, a, b]).max(initial=0.0)), float(np.abs(gt[:, a, b]).max(initial=0.0)))
               for a, b in off)
    if leak > 1e-9 * max(scale, float(np.abs(Jt).max(initial=0.0))):
        return None
    return blocks, N, x0 / 2.0


def plant_mirror(problem: Any, module: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`mirror_symmetry` of the state-feedback plant (with the objective's weights), else ``None``.

    Plants above :data:`~slspy.synthesis.sls.hinf.reduction.MAX_DENSE_STATES` states are not checked (the check
    compares dense matrices).
    """
    system = problem.system
    if not getattr(system, "state_feedback", False) or system.n_states > MAX_DENSE_STATES:
        return None
    weights = getattr(module, "weights", {})
    try:
        mats = [system.dense(k) if weights.get(k) is None else np.asarray(weights[k], dtype=float)
                for k in ("A", "B1", "B2", "C1", "D12")]
        return mirror_symmetry(*mats)
    except (TypeError, ValueError, IndexError):
        return None
