r"""Localized output-feedback H2: the two-sided projection on the locality supports.

The method of :mod:`slspy.synthesis.sls.twosided` with every map restricted to its support (a
:class:`~slspy.sls.Locality` on all four maps). The H2 weights must be diagonal
(``[C1 D12]' [C1 D12]`` and ``[B1; D21] [B1; D21]'``), so that ``Psi = S_l Phi S_r`` keeps the
supports. Then

* the column equations split by columns of ``Psi``: column ``j``'s unknowns are its entries on the
  support at every ``tau``, its equations the rows ``(tau, k)`` that touch them; the Gram matrix of one
  column is block tridiagonal in ``tau`` with blocks of the footprint's size;
* the row equations split by rows likewise.

Every column (and every row) is a small problem whose size does not depend on the network. The lines
are sorted by footprint and cut into chunks of :data:`CHUNK_LINES`; a chunk is built on arrays padded to
its widest line and factored at once (batched block Cholesky, ``numpy`` on stacked arrays, see
:mod:`slspy.synthesis.sls.twosided_local_lines`), then only what the solve needs is kept, without the
padding: its operator rows, copied into ``Op``'s preallocated CSR arrays, and its factor pieces (the
inverse diagonal factors and the sparse couplings between consecutive ``tau``). The chunks are streamed:
one chunk's padded blocks are the setup's only transient, so the peak memory grows with the support
entries, about 240 bytes each on both sides together, plus the conjugate-gradient vectors. The Gram matrix
is block diagonal over the chunks, so the Gram solve runs chunk by chunk. The dual is the same
conjugate-gradient iteration as the centralized path, so the answer is the exact optimum of the localized
problem to the CG tolerance; the result is checked on both equations. The maps are assembled sparse
from the flat solution after the line factors are freed.

*Stopping rule.* The conjugate-gradient run stops when the relative row residual ``||b - B_r Psi|| / ||b||``
is at most ``tol`` (``1e-11``), after ``max_iterations`` (2000), or early when its progress, judged every
:data:`PROGRESS_WINDOW` iterations and extrapolated geometrically, cannot reach ``tol`` in that budget
(:func:`~slspy.synthesis.sls.twosided.pcg` with ``window``); plateaus of the residual do not end a run.
``info`` reports ``iterations``, ``restarts``, ``row_residual``, ``residual_history`` and ``stop_reason``;
the caller checks both equations and declines above its tolerance (another path runs).

*Stiff plants.* The preconditioned dual's spectrum is the squared sines of the principal angles between the
row spaces of the column and the row equations; it does not change under any invertible recombination of
either side's equations, so the block-Jacobi preconditioner (the exact block Cholesky of each line's Gram
matrix) is already the best of its kind for a given split. On a finely discretized plant actuated and sensed
on different states (a power grid with phase-only sensing) the smallest angles are small (``sin^2`` about
``4e-5``) and belong to modes on the rows of a few buses. The split is what changes them: the column equations
that touch the rows of one small group only (an angle's, ``theta[t+1] = theta[t] + dt omega[t]``) move to the row
side, whose lines are regrouped (:mod:`slspy.synthesis.sls.twosided_local_groups`, switched by
:data:`REGROUP`); the equations, hence the optimum, are the same. The dual's iterations fall from about
1000..4000 to about 150..200 on 5..100 buses (``benchmarks/output_feedback.py --stiff``). Plants without such
rows (the paper's chain) keep the plain split. ``info`` reports ``moved_equations`` and ``row_groups``. The
regrouped side's equations that fix single entries are eliminated from the others before its Gram matrix is
factored (:func:`~slspy.synthesis.sls.twosided_local_groups.eliminate_fixed`), which cuts the factor's fill about
sevenfold and leaves the row space, hence the iterations, as they were. The dual then numbers the entries in the
order in which the regrouped side's equations first touch them (its products read the vector nearly in sequence);
the answer is numbered back before the checks and the maps.

Each chunk is computed by the same code whatever the algorithm's executor, so the results are identical.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.synthesis.sls.twosided import pcg
from slspy.synthesis.sls.twosided_local_groups import GroupedSide, row_groups
from slspy.synthesis.sls.twosided_local_lines import build_lines, chunk_gram_solve

__all__ = ["LocalTwoSidedProblem", "solve_local_two_sided", "diagonal_weights"]

#: lines (columns or rows of ``Psi``) per executor chunk of the setup: the chunk's padded blocks (about
#: 150 kB a line on a chain with ``d = 4``) are the setup's only transient
CHUNK_LINES = 2048

#: the dual's progress check: every this many iterations the conjugate-gradient run extrapolates its rate
#: and stops early when ``tol`` is out of reach within ``max_iterations`` (see :func:`solve_local_two_sided`)
PROGRESS_WINDOW = 100


#: whether column equations that nearly repeat the row equations move to the row side
#: (:mod:`slspy.synthesis.sls.twosided_local_groups`; the benchmarks switch it off to compare)
REGROUP = True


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


def _index_dtype(*sizes: int):
    return np.int32 if max(sizes, default=0) < np.iinfo(np.int32).max else np.int64


class LocalSide:
    """One side's operator ``Op v`` on the flat vector of support entries, its adjoint and its Gram solve.

    The lines are sorted by footprint and cut into chunks of :data:`CHUNK_LINES`; each chunk is built and
    factored by :func:`~slspy.synthesis.sls.twosided_local_lines.build_lines` and streamed into place: its
    operator rows are copied into ``Op``'s preallocated CSR arrays (rows: chunk, then ``tau``, then line,
    then the line's equations, without padding) and its factor pieces are kept as they come. The Gram matrix
    is block diagonal over the chunks, so the Gram solve runs chunk by chunk.

    ``taps``: per ``tau`` the lines' patterns (sparse ``N x n_lines``, data the entry's position within the
    tap plus one; equal taps share one object), ``offsets``: the taps' first positions in the flat vector.
    """

    def __init__(self, name, taps, offsets, E0, E1, rhs_diag, n, n_var, executor, threshold=1e-10, *,
                 groups=None, factor=True):
        self.name, self.K, self.n_var = name, len(taps), n_var
        n_lines = taps[0].shape[1]
        footprint = np.zeros(n_lines, dtype=np.int64)
        for S in taps:
            footprint += np.diff(S.indptr)
        order = np.argsort(footprint, kind="stable")  # lines of one size together: little padding per chunk
        E1 = sp.csr_array(E1)
        # Op's entries: E1's column entries on every support entry, and E0's on the state rows of taps 1..T
        per_entry = np.bincount(E1.indices, minlength=E1.shape[1])
        bound = sum(int(per_entry[S.indices].sum()) + (int(np.count_nonzero(S.indices < n)) if t else 0)
                    for t, S in enumerate(taps))
        idx = _index_dtype(bound, n_var)
        data, indices = np.empty(bound), np.empty(bound, dtype=idx)
        items = []
        for lo in range(0, n_lines, CHUNK_LINES):
            lines = order[lo:lo + CHUNK_LINES]
            sub: dict[int, sp.csc_array] = {}
            for S in taps:
                if id(S) not in sub:
                    sub[id(S)] = sp.csc_array(S[:, lines])
            items.append((lines, [sub[id(S)] for S in taps], offsets, E0, E1, rhs_diag, n, n_var, threshold, groups,
                          factor))
        indptr, rhs, self.blocks, self.ranges = [np.zeros(1, dtype=np.int64)], [], [], []
        labels, excluded = [], []
        self._patterns: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        at = row = 0
        for part in executor.submit_all(build_lines, items):
            if part[0] == "infeasible":
                raise LocalInfeasible(name, part[1], part[2], part[3])
            pieces = part[1]
            ptr, ind, val = pieces["op"]
            nnz = int(ptr[-1])
            data[at:at + nnz] = val
            indices[at:at + nnz] = ind
            indptr.append(ptr[1:].astype(np.int64) + at)
            at += nnz
            bases = np.concatenate([[0], np.cumsum(pieces["rows"])]).astype(np.int64)
            if factor:
                C = [self._shared(c) for c in pieces["C"]]
                G = [None] + [self._shared(g) for g in pieces["G"][1:]]
                self.blocks.append((bases, C, [c.T for c in C], G, [None] + [g.T for g in G[1:]]))
            else:
                labels.append(pieces["labels"])
            if pieces["excluded"] is not None:
                (e_ptr, e_ind, e_val), e_labels, e_rhs = pieces["excluded"]
                excluded.append((sp.csr_array((e_val, e_ind, e_ptr), shape=(e_ptr.size - 1, n_var)), e_labels, e_rhs))
            self.ranges.append((row, row + int(bases[-1])))
            row += int(bases[-1])
            nonzero = np.flatnonzero(pieces["rhs"])
            rhs.append((nonzero + (row - int(bases[-1])), pieces["rhs"][nonzero]))
            del part, pieces, ptr, ind, val
        items.clear()
        self.op = sp.csr_array((data[:at], indices[:at], np.concatenate(indptr).astype(idx)), shape=(row, n_var))
        self.op_t = self.op.T  # a view: the adjoint runs on Op's arrays
        self._rhs = (np.concatenate([r[0] for r in rhs]), np.concatenate([r[1] for r in rhs]))
        del self._patterns
        #: per row of ``Op`` its line, equation and ``tau`` (only when not factored: the other side regroups them)
        self.labels = tuple(np.concatenate(parts) for parts in zip(*labels)) if labels else None
        #: the equations left out by ``groups``: ``(op, (line, group, tau), rhs)`` or ``None``
        self.excluded = None
        if excluded:
            self.excluded = (sp.csr_array(sp.vstack([e[0] for e in excluded])),
                             tuple(np.concatenate(parts) for parts in zip(*[e[1] for e in excluded])),
                             np.concatenate([e[2] for e in excluded]))
        if factor:
            self.calibrate()

    def _shared(self, M: sp.csr_array) -> sp.csr_array:
        """``M`` on index arrays shared with an earlier piece of the same pattern (most taps and chunks repeat)."""
        key = (M.shape, M.nnz, hash(M.indptr.tobytes()), hash(M.indices.tobytes()))
        known = self._patterns.get(key)
        if known is not None and np.array_equal(known[0], M.indices) and np.array_equal(known[1], M.indptr):
            return sp.csr_array((M.data, known[0], known[1]), shape=M.shape)
        self._patterns[key] = (M.indices, M.indptr)
        return M

    @property
    def rhs(self) -> np.ndarray:
        """The right-hand side of ``Op x = rhs`` (kept sparse: only the identity's entries at ``tau = 0``)."""
        out = np.zeros(self.op.shape[0])
        out[self._rhs[0]] = self._rhs[1]
        return out

    def apply(self, v: np.ndarray) -> np.ndarray:
        return self.op @ v

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.op_t @ y

    def gram_solve(self, y: np.ndarray) -> np.ndarray:
        out = np.empty_like(y)
        for (r0, r1), block in zip(self.ranges, self.blocks):
            out[r0:r1] = chunk_gram_solve(block, y[r0:r1])
        return out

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


def _line_taps(supports, *, rows: bool):
    """Per ``tau`` the lines' patterns with each entry's position within its tap plus one (equal taps shared)."""
    out, seen = [], {}
    for P in supports:
        if id(P) not in seen:
            T = sp.csc_array((np.arange(1, P.nnz + 1, dtype=np.int64), P.indices, P.indptr), shape=P.shape)
            if rows:  # rows as lines
                T = T.T.tocsc()
                T.sort_indices()
            seen[id(P)] = T
        out.append(seen[id(P)])
    return out


def _grouped_rows(lines: LocalSide, moved, group: np.ndarray, K: int) -> GroupedSide:
    """The row side with the moved column equations: the row lines' equations (unfactored) and ``moved`` (their
    operator, labels and right-hand side), grouped by :func:`~slspy.synthesis.sls.twosided_local_groups.row_groups`."""
    line, _, tau = lines.labels
    m_op, (_, m_group, m_tau), m_rhs = moved
    op = sp.csr_array(sp.vstack([lines.op, m_op]))
    return GroupedSide("rows", op, np.concatenate([group[line], m_group]), np.concatenate([tau, m_tau]),
                       np.concatenate([lines.rhs, m_rhs]),
                       np.concatenate([np.zeros(line.size, dtype=np.int8), np.ones(m_tau.size, dtype=np.int8)]), K)


def _row_order(op: sp.csr_array, n_var: int) -> np.ndarray:
    """The entries in the order in which the rows of ``op`` first touch them (untouched ones last, in order)."""
    first = np.full(n_var, op.shape[0], dtype=np.int64)
    np.minimum.at(first, op.indices, np.repeat(np.arange(op.shape[0], dtype=np.int64), np.diff(op.indptr)))
    return np.argsort(first, kind="stable")


def _renumber(side, inv: np.ndarray) -> None:
    """Entry ``e`` of ``side``'s operator becomes entry ``inv[e]`` (its adjoint follows: a view)."""
    op = side.op
    side.op = sp.csr_array((op.data, inv[op.indices].astype(op.indices.dtype), op.indptr), shape=op.shape)
    side.op_t = side.op.T


def _dual(col, row, psi_c, *, tol, max_iterations):
    """``Psi = Psi_c + P_N B_r^* mu`` with ``mu`` from the preconditioned CG on the dual (module docstring)."""
    rhs = row.rhs - row.apply(psi_c)

    def schur(mu):
        return row.apply(col.null_project(row.adjoint(mu)))

    mu, iterations, restarts, history, reason = pcg(schur, row.gram_solve, rhs, scale=float(np.linalg.norm(row.rhs)),
                                                    tol=tol, max_iterations=max_iterations, window=PROGRESS_WINDOW)
    del rhs
    psi = col.null_project(row.adjoint(mu))
    psi += psi_c
    return psi, iterations, restarts, history, reason


def solve_local_two_sided(data: LocalTwoSidedProblem, *, executor: Any, tol: float = 1e-11,
                          max_iterations: int = 2000) -> dict[str, Any]:
    """The localized H2 optimum: ``{"taps": [Phi[tau] sparse], "info": {...}}``; raises LocalInfeasible.

    The dual runs until the relative row residual is at most ``tol``, for at most ``max_iterations``, or until
    its extrapolated progress misses that (the module docstring's stopping rule; ``info["stop_reason"]``).
    """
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
    offsets = np.concatenate([[0], np.cumsum([P.nnz for P in supports])]).astype(np.int64)
    n_var = int(offsets[-1])
    # column side: E0 = [I 0] diag(1/sl), E1 = [-A -B2] diag(1/sl); rhs 0 at tau = 0: sr_j on line j < n
    E1c = sp.csr_array(sp.hstack([-A, -B2]) @ sp.diags_array(1.0 / sl))
    E1r = sp.csr_array(sp.hstack([-A.T, -C2.T]) @ sp.diags_array(1.0 / sr))
    group = row_groups(E1c, supports, n) if REGROUP else None
    if group is None:
        col = LocalSide("columns", _line_taps(supports, rows=False), offsets, 1.0 / sl[:n], E1c, sr, n, n_var, executor)
        row = LocalSide("rows", _line_taps(supports, rows=True), offsets, 1.0 / sr[:n], E1r, sl, n, n_var, executor)
    else:  # the column equations that nearly repeat the row equations move to the row side (its groups)
        col = LocalSide("columns", _line_taps(supports, rows=False), offsets, 1.0 / sl[:n], E1c, sr, n, n_var, executor,
                        groups=group)
        if col.excluded is None:
            row = LocalSide("rows", _line_taps(supports, rows=True), offsets, 1.0 / sr[:n], E1r, sl, n, n_var, executor)
        else:
            row = _grouped_rows(LocalSide("rows", _line_taps(supports, rows=True), offsets, 1.0 / sr[:n], E1r, sl, n,
                                          n_var, executor, factor=False), col.excluded, group, len(supports))
            col.excluded = None
    # a regrouped row side reads its entries group by group, all taps of a group together; numbered in that order,
    # its products read the vector nearly in sequence (on 1000 buses: 8.8 ms a product instead of 24; the column
    # side's grow from 16 to 26 ms), and the dual works on the renumbered vector
    perm = _row_order(row.op, n_var) if isinstance(row, GroupedSide) else None
    if perm is not None:
        inv = np.empty_like(perm)
        inv[perm] = np.arange(n_var)
        for side in (col, row):
            _renumber(side, inv)
    if data.shift is not None:
        target = np.zeros(n_var)
        shift = sp.csr_array(data.shift)
        P0 = supports[0].tocoo()
        order = np.lexsort((P0.row, P0.col))  # CSC order
        vals = np.asarray(shift[P0.row[order], P0.col[order]]).ravel() if P0.nnz else np.zeros(0)
        target[offsets[0]:offsets[1]] = -vals
        if perm is not None:
            target = target[perm]
        psi_c = target + col.min_norm(col.rhs - col.apply(target))
        del target
    else:
        psi_c = col.min_norm(col.rhs)
    psi, iterations, restarts, history, reason = _dual(col, row, psi_c, tol=tol, max_iterations=max_iterations)
    del psi_c
    column_residual = float(np.max(np.abs(col.rhs - col.apply(psi)), initial=0.0))
    if perm is not None:
        psi = psi[inv]  # the entries' own numbering: the row side's equations as given, and the maps
    if isinstance(row, GroupedSide):
        row_residual, moved_residual = row.residuals(psi)
        column_residual = max(column_residual, moved_residual)
        passes = (col.passes, 1)
        regrouped = {"moved_equations": int(np.count_nonzero(row.source == 1) + np.count_nonzero(row.dropped[2] == 1)),
                     "row_groups": int(group.max()) + 1}
    else:
        row_residual = float(np.max(np.abs(row.rhs - row.apply(psi)), initial=0.0))
        passes = (col.passes, row.passes)
        regrouped = {"moved_equations": 0}
    del col, row  # the maps are assembled without the line factors
    inv_l, inv_r = 1.0 / sl, 1.0 / sr
    taps = []
    for t, P in enumerate(supports):
        vals = psi[offsets[t]:offsets[t + 1]] * inv_l[P.indices]
        vals *= np.repeat(inv_r, np.diff(P.indptr))
        taps.append(sp.csc_array((vals, P.indices, P.indptr), shape=P.shape).tocsr())
    info = {
        "iterations": iterations,
        "restarts": restarts,
        "row_residual": history[-1],
        "residual_history": history,
        "stop_reason": reason,
        "column_residual_abs": column_residual,
        "row_residual_abs": row_residual,
        "n_variables": n_var,
        "refinement_passes": passes,
        **regrouped,
    }
    return {"taps": taps, "info": info}
