r"""The line problems of the localized two-sided projection: one chunk of lines, built, factored and compacted.

A *line* is a column of ``Psi`` (the column side) or a row of ``Psi`` read as a column of ``Psi'`` (the row
side). Line ``j``'s unknowns are its support entries at every ``tau``; its equations at ``tau`` are the rows
``k`` of ``E1 Psi_tau + E0 Psi_{tau+1}`` that touch them (``E0`` is diagonal on the first ``n`` rows). The
Gram matrix of one line is block tridiagonal in ``tau``,

.. math::

    G_{\tau\tau} = E_1^{(\tau)} E_1^{(\tau)\prime} + E_0^{(\tau)} E_0^{(\tau)\prime},\qquad
    G_{\tau-1,\tau} = E_0^{(\tau-1)} E_1^{(\tau)\prime},

and its block Cholesky factor is ``L_tau L_tau' = G_tau,tau - M_tau M_tau'`` with
``M_tau = G_{tau-1,tau}' L_{tau-1}^{-T}``. :func:`build_lines` computes a chunk of lines at once on
arrays padded to the chunk's widest line (the caller sorts the lines by footprint, so that a chunk holds
lines of one size), then keeps only what the solve needs, without the padding (a ragged layout):

* the rows of the operator ``Op`` (sparse, rows ``(tau, line, equation)`` of the chunk);
* ``C_tau = L_tau^{-1}`` (block diagonal over the lines, lower triangular blocks);
* ``G_{tau-1,tau}`` (block diagonal, a few entries per row): ``M_tau`` is applied as ``G' C_{tau-1}'``,
  which is cheaper to keep than ``M_tau`` itself (dense blocks).

Everything else (the padded blocks, the Gram matrices) is freed when the chunk returns.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["build_lines", "chunk_gram_solve"]


def _lower_inverse(c: np.ndarray) -> np.ndarray:
    """Inverses of a stack of lower-triangular matrices ``(L, r, r)``: by forward substitution over ``r`` (batched),
    or from :data:`LAPACK_INVERSE_WIDTH` rows on by LAPACK's ``dtrtri`` per matrix."""
    L, r, _ = c.shape
    if r >= LAPACK_INVERSE_WIDTH:
        from scipy.linalg.lapack import dtrtri

        out = np.empty_like(c)
        for k in range(L):
            out[k], info = dtrtri(c[k], lower=1)
            if info != 0:  # a zero pivot: not a factor of this module (its pivots are positive)
                raise ValueError(f"singular triangular factor (dtrtri info {info})")
        return out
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
        c[drop, i, :i] = 0.0  # a dropped row is a unit row of the factor: no coupling to the rows before it
        c[:, i, i] = root
        if i + 1 < r:
            col = (D[:, i + 1:, i] - np.einsum("ljk,lk->lj", c[:, i + 1:, :i], c[:, i, :i])) / root[:, None]
            col[drop | unit[:, i]] = 0.0
            c[:, i + 1:, i] = col
    return c, dropped


#: block width from which :func:`_lower_inverse` calls LAPACK's ``dtrtri`` line by line instead of the batched
#: substitution over the rows (measured on 2048 lines: about equal at 16..24 rows, ``dtrtri`` twice as fast at 32)
LAPACK_INVERSE_WIDTH = 28


def _cholesky(D: np.ndarray, unit: np.ndarray, own: np.ndarray, threshold: float):
    """:func:`_pivoted_cholesky`'s result, by LAPACK's batched Cholesky where no pivot falls below the threshold.

    The unit rows get a unit diagonal (their couplings are zero), so that the blocks are positive definite when the
    line's equations are independent. A batch whose factorization fails is factored by :func:`_pivoted_cholesky`
    (which drops the rows whose pivot is at most ``threshold`` times their own norm), and so is every line of a
    factored batch with such a pivot (``diag(c)**2``).
    """
    r = D.shape[1]
    idx = np.arange(r)
    A = D.copy()
    A[:, idx, idx] = np.where(unit, 1.0, D[:, idx, idx])
    try:
        c = np.linalg.cholesky(A)
    except np.linalg.LinAlgError:  # a dependent equation (on the paper's chain, in most lines of some taps)
        return _pivoted_cholesky(D, unit, own, threshold)
    del A
    redo = np.flatnonzero(np.any(~unit & (c[:, idx, idx] ** 2 <= threshold * own), axis=1))
    dropped = np.zeros(unit.shape, dtype=bool)
    if redo.size:
        c[redo], dropped[redo] = _pivoted_cholesky(D[redo], unit[redo], own[redo], threshold)
    return c, dropped


def _block_diagonal(blocks: np.ndarray, rows_valid: np.ndarray, cols_valid: np.ndarray, row_start: np.ndarray,
                    col_start: np.ndarray, shape: tuple[int, int], lower: bool = False) -> sp.csr_array:
    """The non-zero entries of padded blocks ``(L, r, c)`` on their valid rows and columns, as one sparse matrix.

    Block ``l``'s entry ``(i, j)`` lands at ``(row_start[l] + i, col_start[l] + j)``.
    """
    mask = rows_valid[:, :, None] & cols_valid[:, None, :] & (blocks != 0)
    if lower:
        mask &= np.tril(np.ones(blocks.shape[1:], dtype=bool))[None]
    line, i, j = np.nonzero(mask)
    out = sp.csr_array((blocks[line, i, j], (row_start[line] + i, col_start[line] + j)), shape=shape)
    out.sort_indices()
    return out


def _equation_rows(absE1, pats, K, n, lines):
    """Per ``tau``: the equations each line touches, as ``(indices, indptr, width)`` (sorted per line)."""
    L = lines.size
    rows = []
    touched: dict[tuple[int, int], sp.csc_array] = {}
    diag = np.flatnonzero(lines < n)
    for tau in range(K):
        key = (id(pats[tau]), id(pats[tau + 1]) if tau + 1 < K else -1)
        if key not in touched:
            touch = sp.csc_array(absE1 @ pats[tau])
            if tau + 1 < K:
                touch = touch + sp.csc_array(pats[tau + 1][:n])
            touched[key] = sp.csc_array(touch)
        touch = touched[key]
        if tau == 0:  # the identity's entry on line j < n, row j
            touch = touch + sp.csc_array((np.ones(diag.size), (lines[diag], diag)), shape=(n, L))
        touch = sp.csc_array(touch, copy=True)
        touch.sum_duplicates()
        touch.sort_indices()
        r_idx, r_ptr = touch.indices.copy(), touch.indptr.copy()
        counts = np.diff(r_ptr)
        rows.append((r_idx, r_ptr, int(counts.max()) if counts.size else 0))
    return rows


def chunk_gram_solve(block, y):
    """Solve the Gram system of one chunk: ``L z = y`` forward in ``tau``, then ``L' x = z`` backward."""
    bases, C, CT, G, GT = block
    K = len(C)
    z = [None] * K
    z[0] = C[0] @ y[bases[0]:bases[1]]
    for t in range(1, K):  # z_t = C_t (y_t - M_t z_{t-1}),  M_t = G_t' C_{t-1}'
        z[t] = C[t] @ (y[bases[t]:bases[t + 1]] - GT[t] @ (CT[t - 1] @ z[t - 1]))
    x = np.empty_like(y)
    xt = CT[K - 1] @ z[K - 1]
    x[bases[K - 1]:bases[K]] = xt
    for t in range(K - 2, -1, -1):  # x_t = C_t' (z_t - M_{t+1}' x_{t+1})
        xt = CT[t] @ (z[t] - C[t] @ (G[t + 1] @ xt))
        x[bases[t]:bases[t + 1]] = xt
    return x


def build_lines(item):
    """The compact operator rows and block-Cholesky pieces of one chunk of lines (see the module docstring).

    ``item = (lines, taps, offsets, E0, E1, rhs_diag, n, n_var, threshold, groups, factor)``: the chunk's line
    numbers, per ``tau`` the chunk's sub-pattern (sparse ``(N, len(lines))``, data the entry's position within its
    tap plus one; equal taps share one object), the taps' offsets in the flat vector, ``E0`` (the first ``n`` entries of
    the diagonal), ``E1`` (sparse ``n x N``), the right-hand side's diagonal, the counts and the pivot
    threshold; ``groups`` (a group number per line of the other side, or ``None``): an equation whose entries all
    lie on lines of one group is left out of this side (it goes to the other one, see
    :mod:`slspy.synthesis.sls.twosided_local_groups`); ``factor``: whether to
    factor the Gram matrices (without, only the operator). Returns ``("infeasible", line, tau, row)`` or
    ``("ok", pieces)`` with ``pieces`` a dict: ``rows`` (equations per ``tau``), ``op`` (CSR
    ``(indptr, indices, data)`` of the chunk's rows), ``C`` and ``G`` (per ``tau``, ``G[0]`` is ``None``; with
    ``factor``), ``rhs``, ``labels`` (each row's line, equation ``k`` and ``tau``) and ``excluded`` (the left-out
    equations that touch the support: ``(op, (line, group, tau), rhs)`` in the same layout, or ``None``).
    """
    (lines, taps, offsets, E0, E1, rhs_diag, n, n_var, threshold, groups, factor) = item
    L, K = lines.size, len(taps)
    absE1 = abs(E1).astype(bool).astype(float)
    struct: dict[int, sp.csc_array] = {}
    for S in taps:
        if id(S) not in struct:
            struct[id(S)] = sp.csc_array((np.ones(S.nnz), S.indices, S.indptr), shape=S.shape)
    pats = [struct[id(S)] for S in taps]
    cols = [(S.indices, S.indptr) for S in taps]
    rows = _equation_rows(absE1, pats, K, n, lines)
    E1c = sp.csc_array(E1)
    E1loc, E0loc, rhs, ops, crossing = [], [], [], [], []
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
        op_r, op_c, op_v = [line * wr + rpos], [offsets[tau] + taps[tau].data[ent] - 1], [E1c.data[nz]]
        op_i = [v_idx[ent]]  # the entry's line of the other side (its row of Psi, or its column)
        b = np.zeros((L, wr))
        if tau == 0:  # the right-hand side: the identity's entry on line j < n, row k = j
            loc = np.flatnonzero(lines < n)
            j = lines[loc]
            pos = np.searchsorted(keys, loc * n + j) - r_ptr[loc]
            b[loc, pos] = rhs_diag[j]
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
            op_c.append(offsets[tau + 1] + taps[tau + 1].data[x_rows] - 1)
            op_v.append(E0[i])
            op_i.append(i)
        ops.append((np.concatenate(op_r), np.concatenate(op_c), np.concatenate(op_v)))
        crossing.append(np.concatenate(op_i))
    # rows that touch no variable but carry a right-hand side: infeasible
    for tau in range(K):
        rownorm = np.einsum("lij,lij->li", E1loc[tau], E1loc[tau])
        if tau + 1 < K:
            rownorm += np.einsum("lij,lij->li", E0loc[tau], E0loc[tau])
        bad = (rownorm == 0) & (rhs[tau] != 0)
        if np.any(bad):
            line, pos = np.argwhere(bad)[0]
            r_idx, r_ptr, _ = rows[tau]
            return ("infeasible", int(lines[line]), tau, int(r_idx[r_ptr[line] + pos]))
    # the left-out equations: rows of the other side (after the feasibility check, which covers them)
    counts = [np.diff(r[1]) for r in rows]
    valid = [np.arange(r[2])[None, :] < c[:, None] for r, c in zip(rows, counts)]
    out_rows = [np.zeros((L, r[2]), dtype=bool) for r in rows]
    out_group = [None] * K
    if groups is not None:  # an equation whose entries all lie on lines of one group of the other side leaves
        for tau in range(K):
            wr = rows[tau][2]
            op_r = ops[tau][0]
            g = groups[crossing[tau]]
            lo = np.full(L * wr, np.iinfo(np.int64).max)
            hi = np.full(L * wr, -1)
            np.minimum.at(lo, op_r, g)
            np.maximum.at(hi, op_r, g)
            out_rows[tau] = ((lo == hi) & valid[tau].ravel()).reshape(L, wr)
            out_group[tau] = hi.reshape(L, wr)
            E1loc[tau][out_rows[tau]] = 0.0
            if tau + 1 < K:
                E0loc[tau][out_rows[tau]] = 0.0
            rhs_out = rhs[tau][out_rows[tau]]
            rhs[tau] = np.where(out_rows[tau], 0.0, rhs[tau])
            out_rows[tau] = (out_rows[tau], rhs_out, out_group[tau])
    else:
        out_rows = [(o, None, None) for o in out_rows]
    first = [np.concatenate([[0], np.cumsum(c)[:-1]]).astype(np.int64) for c in counts]  # a line's first row
    sizes = [int(c.sum()) for c in counts]
    base = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    if not factor:
        removed = [np.zeros((L, r[2]), dtype=bool) for r in rows]
        return ("ok", _compact(rows, ops, removed, out_rows, base, first, sizes, rhs, valid, lines, n_var, K, {}))
    # batched block Cholesky of the per-line Gram matrices (padded rows get a unit diagonal); an equation
    # that depends on the line's earlier ones (a tiny pivot) is dropped: it is redundant when the problem is
    # feasible, and the caller checks every equation on the result
    C, G, removed = [], [None], []
    previous = None
    for tau in range(K):
        r_idx, r_ptr, wr = rows[tau]
        D = np.matmul(E1loc[tau], np.swapaxes(E1loc[tau], 1, 2))
        if tau + 1 < K:
            D += np.matmul(E0loc[tau], np.swapaxes(E0loc[tau], 1, 2))
        pad = ~valid[tau]
        idx = np.arange(wr)
        own = D[:, idx, idx].copy()
        D[:, idx, idx] = np.where(pad, 1.0, own)
        if tau > 0:
            off = np.matmul(E0loc[tau - 1], np.swapaxes(E1loc[tau], 1, 2))  # G_{tau-1,tau}
            s = np.swapaxes(np.matmul(previous, off), 1, 2)  # M_tau = G' C_{tau-1}'
            D -= np.matmul(s, np.swapaxes(s, 1, 2))
            del s
        c, dropped = _cholesky(D, pad | (own == 0), own, threshold)
        del D
        if np.any(dropped):  # the dropped equations leave the operator, the coupling and the right-hand side
            E1loc[tau][dropped] = 0.0
            if tau + 1 < K:
                E0loc[tau][dropped] = 0.0
            rhs[tau][dropped] = 0.0
            if tau > 0:
                lg, pg = np.nonzero(dropped)
                off[lg, :, pg] = 0.0  # G_{tau-1,tau} without the dropped rows' columns
        removed.append(dropped)
        if tau > 0:
            G.append(_block_diagonal(off, valid[tau - 1], valid[tau], first[tau - 1], first[tau],
                                     (sizes[tau - 1], sizes[tau])))
            E0loc[tau - 1] = None
        previous = _lower_inverse(c)
        C.append(_block_diagonal(previous, valid[tau], valid[tau], first[tau], first[tau], (sizes[tau], sizes[tau]),
                                 lower=True))
        E1loc[tau] = None
    return ("ok", _compact(rows, ops, removed, out_rows, base, first, sizes, rhs, valid, lines, n_var, K,
                           {"C": C, "G": G}))


def _compact(rows, ops, removed, out_rows, base, first, sizes, rhs, valid, lines, n_var, K, factors):
    """The operator's rows, compact: ``(tau, line, equation)`` without the padding, the dropped and the left-out
    equations (those are returned apart, in the same layout, with their labels and right-hand side)."""
    rr, cc, vv, mr, mc, mv = [], [], [], [], [], []
    for tau in range(K):
        wr = rows[tau][2]
        op_r, op_c, op_v = ops[tau]
        ln, pos = np.divmod(op_r, max(wr, 1))
        out = out_rows[tau][0][ln, pos]
        keep = ~removed[tau][ln, pos] & ~out
        row = base[tau] + first[tau][ln] + pos
        rr.append(row[keep])
        cc.append(op_c[keep])
        vv.append(op_v[keep])
        mr.append(row[out])
        mc.append(op_c[out])
        mv.append(op_v[out])
    shape = (int(base[-1]), n_var)
    op = sp.csr_array((np.concatenate(vv), (np.concatenate(rr), np.concatenate(cc))), shape=shape)
    op.sort_indices()
    labels = (np.concatenate([np.repeat(lines, np.diff(rows[tau][1])) for tau in range(K)]),
              np.concatenate([rows[tau][0] for tau in range(K)]),
              np.concatenate([np.full(sizes[tau], tau) for tau in range(K)]))
    excluded = None
    if any(o[1] is not None for o in out_rows):
        moved = sp.csr_array((np.concatenate(mv), (np.concatenate(mr), np.concatenate(mc))), shape=shape)
        flag = np.concatenate([out_rows[tau][0][valid[tau]] for tau in range(K)])
        full_rhs, group = np.zeros(shape[0]), np.zeros(shape[0], dtype=np.int64)
        for tau in range(K):
            o, vals, g = out_rows[tau]
            if vals is not None:
                padded = np.zeros(o.shape)
                padded[o] = vals
                full_rhs[base[tau]:base[tau + 1]] = padded[valid[tau]]
                group[base[tau]:base[tau + 1]] = g[valid[tau]]
        at = np.flatnonzero(flag & (np.diff(moved.indptr) > 0))
        sub = sp.csr_array(moved[at])
        sub.sort_indices()
        excluded = ((sub.indptr, sub.indices, sub.data), (labels[0][at], group[at], labels[2][at]), full_rhs[at])
    pieces = {"rows": sizes, "op": (op.indptr, op.indices, op.data), "labels": labels, "excluded": excluded,
              "rhs": np.concatenate([rhs[tau][valid[tau]] for tau in range(K)]), **factors}
    return pieces

