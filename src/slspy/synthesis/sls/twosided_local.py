r"""Localized output-feedback H2: the two-sided projection on the locality supports.

The method of :mod:`slspy.synthesis.sls.twosided` with every map restricted to its support (a
:class:`~slspy.sls.Locality` on all four maps). The H2 weights must be diagonal
(``[C1 D12]' [C1 D12]`` and ``[B1; D21] [B1; D21]'``), so that ``Psi = S_l Phi S_r`` keeps the
supports. Then

* the column equations split by columns of ``Psi``: column ``j``'s unknowns are its entries on the
  support at every ``tau``, its equations the rows ``(tau, k)`` that touch them; the Gram matrix of one
  column is block tridiagonal in ``tau`` with blocks of the footprint's size;
* the row equations split by rows likewise.

Every column (and every row) is a small problem whose size does not depend on the network. They are
stored padded to a common size per ``tau`` and factored together (batched block Cholesky, ``numpy``
on stacked arrays); applying a projection is a few batched contractions per ``tau``. The dual is the
same conjugate-gradient iteration as the centralized path, so the answer is the exact optimum of the
localized problem to the CG tolerance; the result is checked on both equations.

The setup (building and factoring the local blocks) runs by chunks of lines on the algorithm's
executor; each chunk is computed by the same code whatever the executor, so the results are identical.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.synthesis.sls.twosided import pcg

__all__ = ["LocalTwoSidedProblem", "solve_local_two_sided", "diagonal_weights"]

#: lines (columns or rows of ``Psi``) per executor chunk of the setup
CHUNK_LINES = 4096


class LocalInfeasible(Exception):  # noqa: N818 (a signal: the caller raises InfeasibleError with the details)
    """An equation of one line touches no entry of the support but has a non-zero right-hand side."""

    def __init__(self, side: str, line: int, tau: int, row: int) -> None:
        super().__init__(side, line, tau, row)
        self.side, self.line, self.tau, self.row = side, line, tau, row


def diagonal_weights(Cz: Any, Bw: Any) -> tuple[np.ndarray, np.ndarray] | str:
    """``(s_l, s_r)``: square roots of the diagonal Gram matrices of the weights, or why they are not diagonal."""
    out = []
    for gram, what in ((Cz.T @ Cz, "[C1 D12]'[C1 D12]"), (Bw @ Bw.T, "[B1; D21][B1; D21]'")):
        gram = sp.coo_array(gram)
        off = gram.row != gram.col
        if np.any(np.abs(gram.data[off]) > 0):
            return f"{what} is not diagonal (the localized two-sided path needs diagonal weights)"
        diag = np.asarray(sp.csr_array(gram).diagonal(), dtype=float)
        if diag.size and (np.min(diag) <= 1e-14 * max(np.max(diag), 1e-300)):
            return f"{what} is singular"
        out.append(np.sqrt(diag))
    return out[0], out[1]


@dataclass
class LocalTwoSidedProblem:
    """Sparse data: ``A, B2, C2``, the weights' diagonal roots ``sl`` (n+m) and ``sr`` (n+p), ``shift`` (the
    ``tau = 0`` target, sparse ``(n+m) x (n+p)`` or ``None``), and the supports of ``Phi[tau]``,
    ``tau = 0..T`` (sparse boolean ``(n+m) x (n+p)``, equal taps may share an object)."""

    A: sp.csr_array
    B2: sp.csr_array
    C2: sp.csr_array
    sl: np.ndarray
    sr: np.ndarray
    supports: list[sp.csc_array]
    shift: sp.csr_array | None = None


# -- one side: the lines (columns of Psi, or rows of Psi read as columns of Psi') -------------------


def _lower_inverse(c: np.ndarray) -> np.ndarray:
    """Inverses of a stack of lower-triangular matrices ``(L, r, r)`` by forward substitution over ``r``."""
    L, r, _ = c.shape
    out = np.zeros_like(c)
    eye = np.eye(r)
    for i in range(r):
        acc = eye[i][None, :] - np.einsum("lk,lkj->lj", c[:, i, :i], out[:, :i, :])
        out[:, i, :] = acc / c[:, i, i][:, None]
    return out


def _pivoted_cholesky(D: np.ndarray, unit: np.ndarray, own: np.ndarray, threshold: float):
    """Batched Cholesky of ``(L, r, r)`` that drops a row whose pivot is below ``threshold`` times its own norm.

    ``unit``: rows that are padding (unit pivot, no coupling). Returns ``(factor, dropped)``: a dropped row
    gets a unit pivot and no coupling (as if the equation were not there).
    """
    L, r, _ = D.shape
    c = np.zeros_like(D)
    dropped = np.zeros((L, r), dtype=bool)
    for i in range(r):
        pivot = D[:, i, i] - np.einsum("lk,lk->l", c[:, i, :i], c[:, i, :i])
        drop = ~unit[:, i] & (pivot <= threshold * own[:, i])
        dropped[:, i] = drop
        root = np.where(drop | unit[:, i], 1.0, np.sqrt(np.maximum(pivot, 1e-300)))
        c[:, i, i] = root
        if i + 1 < r:
            col = (D[:, i + 1:, i] - np.einsum("ljk,lk->lj", c[:, i + 1:, :i], c[:, i, :i])) / root[:, None]
            col[drop | unit[:, i]] = 0.0
            c[:, i + 1:, i] = col
    return c, dropped


def _build_chunk(item):
    """Local blocks and their batched block-Cholesky factor for the lines ``lo..hi`` of one side."""
    (lo, hi, patterns, positions, E0, E1, rhs_diag, n, threshold) = item
    L = hi - lo
    K = len(patterns)
    absE1 = abs(E1).astype(bool).astype(float)
    cols = []  # per tau: (indices, indptr) of the lines' support (local variable lists)
    for P in patterns:
        sub = P[:, lo:hi]
        cols.append((sub.indices, sub.indptr))
    rows, E1loc, E0loc, rhs, ops = [], [], [], [], []
    touched: dict[tuple[int, int], sp.csc_array] = {}
    for tau in range(K):
        key = (id(patterns[tau]), id(patterns[tau + 1]) if tau + 1 < K else -1)
        if key not in touched:
            touch = sp.csc_array(absE1 @ patterns[tau][:, lo:hi].astype(float))
            if tau + 1 < K:
                touch = touch + sp.csc_array(patterns[tau + 1][:, lo:hi][:n].astype(float))
            touched[key] = sp.csc_array(touch)
        touch = touched[key]
        if tau == 0:
            diag_lines = np.arange(lo, min(hi, n))
            touch = touch + sp.csc_array((np.ones(diag_lines.size), (diag_lines, diag_lines - lo)), shape=(n, L))
        touch = sp.csc_array(touch, copy=True)
        touch.sum_duplicates()
        touch.sort_indices()
        r_idx, r_ptr = touch.indices.copy(), touch.indptr.copy()
        counts = np.diff(r_ptr)
        width_r = int(counts.max()) if counts.size else 0
        rows.append((r_idx, r_ptr, width_r))
    E1c = sp.csc_array(E1)
    for tau in range(K):
        r_idx, r_ptr, wr = rows[tau]
        v_idx, v_ptr = cols[tau]
        wv = int(np.diff(v_ptr).max()) if L else 0
        keys = np.repeat(np.arange(L), np.diff(r_ptr)) * n + r_idx  # sorted (line, k)
        block = np.zeros((L, wr, wv))
        # E1 on Psi_tau: for each support entry (i, line) and each nonzero k of E1[:, i]
        line_of = np.repeat(np.arange(L), np.diff(v_ptr))
        vpos = np.arange(v_idx.size) - v_ptr[line_of]
        starts, ends = E1c.indptr[v_idx], E1c.indptr[v_idx + 1]
        reps = ends - starts
        ent = np.repeat(np.arange(v_idx.size), reps)
        offs = np.arange(ent.size) - np.repeat(np.cumsum(reps) - reps, reps)
        nz = starts[ent] + offs
        k = E1c.indices[nz]
        line = line_of[ent]
        rpos = np.searchsorted(keys, line * n + k) - r_ptr[line]
        block[line, rpos, vpos[ent]] = E1c.data[nz]
        E1loc.append(block)
        op_r, op_c, op_v = [line * wr + rpos], [positions[tau][ent]], [E1c.data[nz]]
        # right-hand side at tau = 0: the identity's entry on line j < n, row k = j
        b = np.zeros((L, wr))
        if tau == 0:
            j = np.arange(lo, min(hi, n))
            pos = np.searchsorted(keys, (j - lo) * n + j) - r_ptr[j - lo]
            b[j - lo, pos] = rhs_diag[j]
        rhs.append(b)
        if tau + 1 < K:
            w_idx, w_ptr = cols[tau + 1]
            ww = int(np.diff(w_ptr).max()) if L else 0
            block0 = np.zeros((L, wr, ww))
            line_of1 = np.repeat(np.arange(L), np.diff(w_ptr))
            wpos = np.arange(w_idx.size) - w_ptr[line_of1]
            x_rows = w_idx < n
            ln, i = line_of1[x_rows], w_idx[x_rows]
            rpos = np.searchsorted(keys, ln * n + i) - r_ptr[ln]
            block0[ln, rpos, wpos[x_rows]] = E0[i]
            E0loc.append(block0)
            op_r.append(ln * wr + rpos)
            op_c.append(positions[tau + 1][np.flatnonzero(x_rows)])
            op_v.append(E0[i])
        ops.append((np.concatenate(op_r), np.concatenate(op_c), np.concatenate(op_v)))
    # rows that touch no variable but carry a right-hand side: infeasible
    for tau in range(K):
        rownorm = np.sum(E1loc[tau] ** 2, axis=2) + (np.sum(E0loc[tau] ** 2, axis=2) if tau + 1 < K else 0.0)
        bad = (rownorm == 0) & (rhs[tau] != 0)
        if np.any(bad):
            line, pos = np.argwhere(bad)[0]
            r_idx, r_ptr, _ = rows[tau]
            return ("infeasible", lo + int(line), tau, int(r_idx[r_ptr[line] + pos]))
    # batched block Cholesky of the per-line Gram matrices (padded rows get a unit diagonal); an equation
    # that depends on the line's earlier ones (a tiny pivot) is dropped: it is redundant when the problem is
    # feasible, and the caller checks every equation on the result
    cinv, sub, removed = [], [], []
    for tau in range(K):
        r_idx, r_ptr, wr = rows[tau]
        D = np.matmul(E1loc[tau], np.swapaxes(E1loc[tau], 1, 2))
        if tau + 1 < K:
            D += np.matmul(E0loc[tau], np.swapaxes(E0loc[tau], 1, 2))
        pad = np.arange(wr)[None, :] >= np.diff(r_ptr)[:, None]
        idx = np.arange(wr)
        own = D[:, idx, idx].copy()
        D[:, idx, idx] = np.where(pad, 1.0, own)
        if tau > 0:
            off = np.matmul(E0loc[tau - 1], np.swapaxes(E1loc[tau], 1, 2))  # G_{tau-1,tau}
            s = np.swapaxes(np.matmul(cinv[-1], off), 1, 2)  # Off' C^{-T}
            D -= np.matmul(s, np.swapaxes(s, 1, 2))
        c, dropped = _pivoted_cholesky(D, pad | (own == 0), own, threshold)
        if tau > 0:
            s[dropped] = 0.0
            sub.append(s)
        if np.any(dropped):
            E1loc[tau][dropped] = 0.0
            if tau + 1 < K:
                E0loc[tau][dropped] = 0.0
            rhs[tau][dropped] = 0.0
        removed.append(dropped)
        cinv.append(_lower_inverse(c))
    for tau in range(K):  # the dropped equations leave the operator too
        keep = ~removed[tau].ravel()
        op_r, op_c, op_v = ops[tau]
        mask = keep[op_r]
        ops[tau] = (op_r[mask], op_c[mask], op_v[mask])
    # as sparse pieces: the operator from the flat vector v, and the block-diagonal factors
    pieces = []
    for tau in range(K):
        wr = rows[tau][2]
        base = (np.arange(L) * wr)[:, None]
        li, lj = np.tril_indices(wr)
        ci = ((base + li).ravel(), (base + lj).ravel(), cinv[tau][:, li, lj].ravel())
        sb = None
        if tau > 0:
            wprev = rows[tau - 1][2]
            si, sj = np.meshgrid(np.arange(wr), np.arange(wprev), indexing="ij")
            sb = ((base + si.ravel()).ravel(), ((np.arange(L) * wprev)[:, None] + sj.ravel()).ravel(),
                  sub[tau - 1].reshape(L, -1).ravel())
        pieces.append((wr, ops[tau], ci, sb, rhs[tau].ravel()))
    return ("ok", pieces)


class LocalSide:
    """One side's operator ``Op v`` on the flat vector of support entries, its adjoint and its Gram solve.

    ``Op`` is one sparse matrix (rows: equation ``tau``, then line, then the line's local row, padded per
    chunk); the Gram solve runs the block-tridiagonal factor over ``tau`` as block-diagonal sparse matrices.
    """

    def __init__(self, name, patterns, positions, E0, E1, rhs_diag, n, n_var, executor, threshold=1e-10):
        self.name, self.K, self.n_var = name, len(patterns), n_var
        n_lines = patterns[0].shape[1]
        chunks = []
        for lo in range(0, n_lines, CHUNK_LINES):
            hi = min(lo + CHUNK_LINES, n_lines)
            sub_pos = [pos[P.indptr[lo]:P.indptr[hi]] for P, pos in zip(patterns, positions)]
            chunks.append((lo, hi, patterns, sub_pos, E0, E1, rhs_diag, n, threshold))
        parts = executor.map(_build_chunk, chunks)
        for part in parts:
            if part[0] == "infeasible":
                raise LocalInfeasible(name, part[1], part[2], part[3])
        K = self.K
        # row layout: tau-major, chunk by chunk inside a tau
        sizes = [[len(part[1][t][4]) for part in parts] for t in range(K)]
        starts = np.cumsum([0] + [sum(row) for row in sizes])
        self.segments = [(int(starts[t]), int(starts[t + 1])) for t in range(K)]
        rr, cc, vv = [], [], []
        self.cinv, self.sub, rhs = [], [], []
        for t in range(K):
            ci_r, ci_c, ci_v, sb_r, sb_c, sb_v = [], [], [], [], [], []
            at = 0
            prev_at = 0
            for k, part in enumerate(parts):
                wr, op, ci, sb, b = part[1][t]
                rr.append(op[0] + starts[t] + at)
                cc.append(op[1])
                vv.append(op[2])
                ci_r.append(ci[0] + at)
                ci_c.append(ci[1] + at)
                ci_v.append(ci[2])
                if sb is not None:
                    sb_r.append(sb[0] + at)
                    sb_c.append(sb[1] + prev_at)
                    sb_v.append(sb[2])
                    prev_at += sizes[t - 1][k]
                rhs.append(b)
                at += sizes[t][k]
            size = at
            self.cinv.append(sp.csr_array((np.concatenate(ci_v), (np.concatenate(ci_r), np.concatenate(ci_c))),
                                          shape=(size, size)))
            if t > 0:
                self.sub.append(sp.csr_array((np.concatenate(sb_v), (np.concatenate(sb_r), np.concatenate(sb_c))),
                                             shape=(size, sum(sizes[t - 1]))))
        n_rows = int(starts[-1])
        self.op = sp.csr_array((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))), shape=(n_rows, n_var))
        self.op_t = sp.csr_array(self.op.T)
        # fused sweeps: z_t = [C_t, -C_t S_t] [y_t; z_{t-1}],  x_t = [C_t', -(S_{t+1} C_t)'] [z_t; x_{t+1}]
        self.forward = [self.cinv[0]] + [sp.csr_array(sp.hstack([self.cinv[t], -(self.cinv[t] @ self.sub[t - 1])]))
                                         for t in range(1, K)]
        self.backward = [sp.csr_array(sp.hstack([self.cinv[t].T, -(self.cinv[t].T @ self.sub[t].T)]))
                         for t in range(K - 1)] + [sp.csr_array(self.cinv[K - 1].T)]
        del self.cinv, self.sub
        self.rhs = np.concatenate(rhs)
        self.calibrate()

    def apply(self, v: np.ndarray) -> np.ndarray:
        return self.op @ v

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.op_t @ y

    def gram_solve(self, y: np.ndarray) -> np.ndarray:
        seg, K, fwd, bwd = self.segments, self.K, self.forward, self.backward
        z = [None] * K
        z[0] = fwd[0] @ y[seg[0][0]:seg[0][1]]
        for t in range(1, K):
            z[t] = fwd[t] @ np.concatenate([y[seg[t][0]:seg[t][1]], z[t - 1]])
        x = [None] * K
        x[K - 1] = bwd[K - 1] @ z[K - 1]
        for t in range(K - 2, -1, -1):
            x[t] = bwd[t] @ np.concatenate([z[t], x[t + 1]])
        return np.concatenate(x)

    def _min_norm_once(self, y):
        return self.adjoint(self.gram_solve(y))

    def min_norm(self, y):
        """The least-norm solution of ``Op x = y`` on the retained rows, with ``passes - 1`` refinement steps."""
        x = self._min_norm_once(y)
        for _ in range(self.passes - 1):
            x += self._min_norm_once(y - self.apply(x))
        return x

    def null_project(self, v):
        p = v - self._min_norm_once(self.apply(v))
        for _ in range(self.passes - 1):
            p -= self._min_norm_once(self.apply(p))
        return p

    def calibrate(self, max_passes: int = 4, target: float = 1e-13) -> None:
        """Choose the refinement passes: project a fixed pseudo-random vector until it is idempotent to ``target``.

        The Gram matrices of stiff plants (``A`` close to the identity, as a finely discretized power grid) are
        ill-conditioned; each pass multiplies the projection's error by about ``cond(Op Op') * eps``.
        """
        v = np.random.default_rng(0).standard_normal(self.n_var)
        av = max(float(np.linalg.norm(self.apply(v))), 1e-300)
        p = v - self._min_norm_once(self.apply(v))
        self.passes = 1
        while self.passes < max_passes and float(np.linalg.norm(self.apply(p))) > target * av:
            p -= self._min_norm_once(self.apply(p))
            self.passes += 1
        self.projection_error = float(np.linalg.norm(self.apply(p))) / av


def solve_local_two_sided(data: LocalTwoSidedProblem, *, executor: Any, tol: float = 1e-11,
                          max_iterations: int = 2000) -> dict[str, Any]:
    """The localized H2 optimum: ``{"taps": [Phi[tau] sparse], "info": {...}}``; raises LocalInfeasible."""
    A, B2, C2 = (sp.csr_array(M, dtype=float) for M in (data.A, data.B2, data.C2))
    n = A.shape[0]
    sl, sr = data.sl, data.sr
    supports = []
    seen: dict[int, sp.csc_array] = {}
    for t, S in enumerate(data.supports):
        if t == 0 or id(S) not in seen:
            P = sp.csc_array(S != 0)  # the caller keeps only Phi_uy[0] at tau = 0
            P.eliminate_zeros()
            P.sort_indices()
            if t > 0:
                seen[id(S)] = P
            supports.append(P)
        else:
            supports.append(seen[id(S)])
    # flat layout: tau by tau, column-major (CSC order) within a tap
    sizes = [P.nnz for P in supports]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    n_var = int(offsets[-1])
    col_pos, row_patterns, row_pos = [], [], []
    for t, P in enumerate(supports):
        pos = offsets[t] + np.arange(P.nnz)
        col_pos.append(pos)
        Q = sp.csc_array((pos.astype(float) + 1.0, P.indices, P.indptr), shape=P.shape).T.tocsc()  # rows as lines
        Q.sort_indices()
        row_patterns.append(sp.csc_array((np.ones(Q.nnz, dtype=bool), Q.indices, Q.indptr), shape=Q.shape))
        row_pos.append(Q.data.astype(np.int64) - 1)
    # column side: E0 = [I 0] diag(1/sl), E1 = [-A -B2] diag(1/sl); rhs 0 at tau = 0: sr_j on line j < n
    E1c = sp.csr_array(sp.hstack([-A, -B2]) @ sp.diags_array(1.0 / sl))
    E1r = sp.csr_array(sp.hstack([-A.T, -C2.T]) @ sp.diags_array(1.0 / sr))
    col = LocalSide("columns", supports, col_pos, 1.0 / sl[:n], E1c, sr, n, n_var, executor)
    row = LocalSide("rows", row_patterns, row_pos, 1.0 / sr[:n], E1r, sl, n, n_var, executor)
    target = np.zeros(n_var)
    if data.shift is not None:
        shift = sp.csr_array(data.shift)
        P0 = supports[0].tocoo()
        order = np.lexsort((P0.row, P0.col))  # CSC order
        vals = np.asarray(shift[P0.row[order], P0.col[order]]).ravel() if P0.nnz else np.zeros(0)
        target[offsets[0]:offsets[1]] = -vals

    psi_c = target + col.min_norm(col.rhs - col.apply(target))
    rhs = row.rhs - row.apply(psi_c)

    def schur(mu):
        return row.apply(col.null_project(row.adjoint(mu)))

    mu, iterations, restarts, history = pcg(schur, row.gram_solve, rhs, scale=float(np.linalg.norm(row.rhs)),
                                            tol=tol, max_iterations=max_iterations)
    psi = psi_c + col.null_project(row.adjoint(mu))
    col_residual = col.rhs - col.apply(psi)
    row_residual = row.rhs - row.apply(psi)
    taps = []
    for t, P in enumerate(supports):
        vals = psi[offsets[t]:offsets[t + 1]]
        Psi = sp.csc_array((vals, P.indices, P.indptr), shape=P.shape)
        taps.append(sp.csr_array(sp.diags_array(1.0 / sl) @ Psi @ sp.diags_array(1.0 / sr)))
    info = {
        "iterations": iterations,
        "restarts": restarts,
        "row_residual": history[-1],
        "column_residual_abs": float(np.max(np.abs(col_residual), initial=0.0)),
        "row_residual_abs": float(np.max(np.abs(row_residual), initial=0.0)),
        "n_variables": n_var,
        "refinement_passes": (col.passes, row.passes),
    }
    return {"taps": taps, "info": info}
