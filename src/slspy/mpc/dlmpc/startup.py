"""Robust DLMPC's cold start: the achievable disturbance responses the tightened rows see least.

Built once per solver, on its first cold start (lazily: a solver that is only warm-started from a restored state
never pays for it), and once per column class: columns whose local achievability system and check rows are equal
(byte for byte) share one solve, so the result is exactly the per-column one.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from slspy.mpc.dlmpc.columns import ColumnData, _nullspace

__all__ = ["disturbance_start"]


def disturbance_start(columns: list, ptr: np.ndarray, data: ColumnData, *, horizon: int, locality: int,
                      check_map: sp.csc_array) -> tuple[np.ndarray, np.ndarray, int]:
    """Cold-start disturbance responses: per column, the achievable one with the least ``sum ||c||^2``.

    ``c = h' W`` is what the tightened rows see (``check_map @ psi``, one row per check slot); the per-entry
    minimum norm (the nominal cold start) ignores that rows of one constraint can cancel each other (an
    actuated state cancelling an unactuated one) and starts far from robust feasibility. Column-local: each
    column ``(g, j)`` (block column ``g >= 1``, state ``j``) uses only the check rows in its footprint; a tiny
    ridge picks the smallest such response.

    Returns ``(entries, values, classes)``: the psi entries set, their values and the number of distinct
    column classes solved.
    """
    if not columns:
        return np.zeros(0, dtype=np.int64), np.zeros(0), 0
    indptr, indices, values = check_map.indptr, check_map.indices, check_map.data
    solved: dict[tuple, np.ndarray] = {}
    idx, vals = [], []
    for g, j in columns:
        E, b, _, _ = data.system(j, horizon - g)
        p = E.shape[1]
        e0 = int(ptr[g, j])
        # the non-empty rows of check_map[:, e0:e0 + p], dense, read off the CSC arrays of the slice (O(its
        # entries): a CSR pass would visit every check row per column, quadratic in the network)
        lo, hi = indptr[e0], indptr[e0 + p]
        used, row_of = np.unique(indices[lo:hi], return_inverse=True)
        C = np.zeros((used.size, p))
        np.add.at(C, (row_of, np.repeat(np.arange(p), np.diff(indptr[e0:e0 + p + 1]))), values[lo:hi])
        key = (E.shape, C.shape, E.tobytes(), b.tobytes(), C.tobytes())
        y = solved.get(key)
        if y is None:
            N, y = _nullspace(E, b, j, locality)
            if C.shape[0] and N.shape[1]:
                CN = C @ N
                ridge = 1e-9 * (1.0 + float(np.sum(CN * CN)))
                z = -np.linalg.solve(CN.T @ CN + ridge * np.eye(N.shape[1]), CN.T @ (C @ y))
                y = y + N @ z
            solved[key] = y
        idx.append(e0 + np.arange(p))
        vals.append(y)
    return np.concatenate(idx), np.concatenate(vals), len(solved)


def check_matrix(chk: dict, n_checks: int, nnz: int) -> sp.csc_array:
    """``c = check_map @ psi``: every check slot's disturbance response (rows), from the solver's check data."""
    return sp.csc_array((chk["w_coef"], (chk["w_slot"], chk["w_e"])), shape=(n_checks * chk["K"], nnz))
