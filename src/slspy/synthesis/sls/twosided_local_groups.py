r"""The row side of the localized two-sided projection regrouped: column equations moved onto groups of row lines.

*Why.* The dual's preconditioned spectrum is the squared sines of the principal angles between the two sides'
row spaces (:mod:`slspy.synthesis.sls.twosided_local`). On a power grid with phase-only sensing the smallest
(``sin^2`` about ``4e-5``) belong to modes that live on the rows of one bus (its angle's and its input's rows of
``Psi``, smooth in ``tau``): the column equation of an angle row, ``theta_b[t+1] = theta_b[t] + dt omega_b[t]``,
touches the rows ``theta_b`` and ``omega_b`` of ``Psi`` only, and together with the row equations of those rows it
nearly repeats itself. Such an equation is moved to the row side, where the row lines it touches form one
*group*: the group's Gram matrix holds both and is factored exactly. The equations are the same, only split
differently between the sides, so the intersection of the two affine sets, and the optimum, do not change; the
angles between the new sides are larger (the smallest ``sin^2`` about ``3e-3`` on the 5-bus grid) and the
dual needs about five times fewer iterations (``benchmarks/output_feedback.py --stiff``).

*Which.* :func:`row_groups` joins two rows of ``Psi`` into a group when column equations touch only them on
the support (the most frequent pairs first, groups of at most :data:`GROUP_LINES` rows); it does so only on
plants with a row of ``[A B2]`` that touches two rows (``{k}`` and one more, as an angle's). Then every column
equation whose entries, on the support, all lie on the rows of one group moves (this includes the equations
the support cuts down to a single row; both kinds are needed: on the 5-bus grid moving only the pairs leaves
800 iterations, only the single rows 470, both 150). On plants without such rows (a chain with ``B2 = I``) no
group forms and the row side is the plain one.

*How.* Every equation at ``tau`` touches ``Psi_tau`` and ``Psi_{tau+1}`` only and the groups share no entry, so the
row side's Gram matrix is block diagonal over the groups and block tridiagonal in ``tau``. By default
(:data:`FACTORIZATION` ``"sparse"``) the side's equations are first recombined by :func:`eliminate_fixed`: about a
third of them touch a single entry of the support (the locality cuts them down to it), which they fix; those entries
are eliminated from the other equations, which may fix more, and so on (five rounds on the grids). The fixing
equations become unit rows, orthogonal to the others, whose Gram block is the identity; the others keep about half
of the side's rows with fewer entries each, and their Gram matrix, shifted by :data:`SHIFT` times its diagonal, is
factored as ``L D L'`` by QDLDL (a cvxpy dependency; AMD ordering, one triangle stored, so that its solve reads about
half of what SuperLU's ``L`` and ``U`` hold), by runs of whole groups (:data:`GRAM_CHUNK_ROWS`). The recombination is
invertible on the kept equations, so the row space (hence the dual's spectrum) and the solutions are those of the
equations as given, and the factor is much smaller (SuperLU's ``L`` and ``U`` of the Gram matrix as given: 19.4
million entries on 100 buses, 274 million on 1000; QDLDL's ``L`` of the recombined one: 2.9 and 35 million). The
equations that repeat others on the fixed entries (or are emptied by them) are dropped;
:meth:`GroupedSide.residuals` checks every equation as given.
The alternative (``"blocks"``): the groups are sorted by size and cut into chunks; a chunk's blocks are read from the
sparse Gram matrix into padded arrays and factored at once by the lines' pivoted block Cholesky
(:mod:`slspy.synthesis.sls.twosided_local_lines`). A moved equation may repeat what the row equations say about
``Phi_xx`` (the two-sided problem's redundancy, which lay between the sides before the move): its pivot
vanishes and it is dropped, exactly, since the problem is feasible.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from slspy.synthesis.sls.twosided_local_lines import (
    _block_diagonal,
    _lower_inverse,
    _pivoted_cholesky,
    chunk_gram_solve,
)

__all__ = ["FACTORIZATION", "GRAM_CHUNK_ROWS", "GROUP_LINES", "SHIFT", "GroupedSide", "eliminate_fixed", "row_groups"]

#: the most lines (rows of ``Psi``) a group of the row side may hold: on the 100-bus grid 8 leaves the dual at
#: 1484 iterations, 10, 12 and 16 at 203 (wider groups cost more to factor and to solve: 20 s, 26 s, 29 s); on
#: the 1000-bus grid 16 gives 203 iterations, 10 did not finish in 900 s
GROUP_LINES = 16

#: how a grouped side factors its Gram matrix: ``"sparse"`` (the fixed entries eliminated, then sparse ``L D L'``
#: factorizations of the other equations' Gram matrix, shifted by :data:`SHIFT` times its diagonal) or ``"blocks"``
#: (the lines' batched pivoted block Cholesky per group, exact, dropping the repeated equations; dense blocks,
#: slower on wide groups)
FACTORIZATION = "sparse"

#: the relative diagonal shift of the sparse factorization: the side's Gram matrix is singular (a moved equation
#: may repeat the row equations); the shifted one is a positive definite preconditioner of the dual (which stays
#: exact: the preconditioner only changes the speed). ``1e-8`` loses nothing measurable on 5..20 buses against
#: the exact drop; ``1e-10`` lets rounding in the null space stall the iteration.
SHIFT = 1e-8

#: rows of the sparse factorization's Gram matrix per factorization (runs of whole groups, whose equations share
#: no entry): small runs keep each factor's solve in cache (on 1000 buses, 1.26 million rows: runs of 5000 rows
#: factor in 5.2 s and solve in 0.106 s, runs of 20000 in 5.4 s and 0.123 s, one factorization in 7.8 s and 0.143 s)
GRAM_CHUNK_ROWS = 5_000

#: padded entries per array of one chunk of groups (its Gram blocks, factors and couplings)
CHUNK_ENTRIES = 8_000_000


def _blocked_cholesky(D, unit, own, threshold, block: int = 48):
    """:func:`~slspy.synthesis.sls.twosided_local_lines._pivoted_cholesky` by blocks of columns: each diagonal block
    unblocked (with its drops), the panel below by its inverse factor and the trailing update as batched matrix
    products (the groups' blocks are several hundred rows wide)."""
    L, r, _ = D.shape
    if r <= block:
        return _pivoted_cholesky(D, unit, own, threshold)
    A = D.copy()
    c = np.zeros_like(D)
    dropped = np.zeros((L, r), dtype=bool)
    for s in range(0, r, block):
        e = min(s + block, r)
        c11, d11 = _pivoted_cholesky(A[:, s:e, s:e], unit[:, s:e], own[:, s:e], threshold)
        c[:, s:e, s:e] = c11
        dropped[:, s:e] = d11
        lg, ig = np.nonzero(d11)
        c[lg, s + ig, :s] = 0.0  # a dropped row is a unit row of the factor
        if e < r:
            c21 = np.matmul(A[:, e:, s:e], np.swapaxes(_inverse(c11), 1, 2))  # L21 = A21 L11^{-T}
            c21 *= ~(d11 | unit[:, s:e])[:, None, :]
            c[:, e:, s:e] = c21
            A[:, e:, e:] -= np.matmul(c21, np.swapaxes(c21, 1, 2))
    return c, dropped


def _inverse(c, block: int = 64):
    """Inverses of stacked lower-triangular matrices, by halves: ``[[X11, 0], [-X22 L21 X11, X22]]``."""
    r = c.shape[1]
    if r <= block:
        return _lower_inverse(c)
    h = r // 2
    x11, x22 = _inverse(c[:, :h, :h]), _inverse(c[:, h:, h:])
    out = np.zeros_like(c)
    out[:, :h, :h], out[:, h:, h:] = x11, x22
    out[:, h:, :h] = -np.matmul(np.matmul(x22, c[:, h:, :h]), x11)
    return out


def _pairs(E1: sp.csc_array, S: sp.csc_array, S_next: sp.csc_array | None, n: int) -> np.ndarray:
    """The pairs of rows ``(i1, i2)``, ``i1 < i2``, of the column equations at one ``tau`` that touch exactly two rows.

    Equation ``(k, j)`` touches the rows ``i`` with ``E1[k, i] != 0`` and ``(i, j)`` in ``S`` (``Psi_tau``'s
    support), and row ``k`` when ``(k, j)`` is in ``S_next`` (``Psi_{tau+1}``'s).
    """
    col_of = np.repeat(np.arange(S.shape[1]), np.diff(S.indptr))
    reps = np.diff(E1.indptr)[S.indices]
    at = np.repeat(E1.indptr[S.indices], reps) + (np.arange(int(reps.sum())) - np.repeat(np.cumsum(reps) - reps, reps))
    k, j, i = E1.indices[at], np.repeat(col_of, reps), np.repeat(S.indices, reps)
    if S_next is not None:
        nxt = S_next.indices < n
        k = np.concatenate([k, S_next.indices[nxt]])
        j = np.concatenate([j, np.repeat(np.arange(S_next.shape[1]), np.diff(S_next.indptr))[nxt]])
        i = np.concatenate([i, S_next.indices[nxt]])
    n_rows = S.shape[0]
    triple = np.unique((k.astype(np.int64) * S.shape[1] + j) * n_rows + i)
    eq, i = np.divmod(triple, n_rows)
    starts = np.flatnonzero(np.r_[True, eq[1:] != eq[:-1]])
    counts = np.diff(np.r_[starts, eq.size])
    two = starts[counts == 2]
    return np.stack([i[two], i[two + 1]], axis=1)


def row_groups(E1: sp.csr_array, supports: list[sp.csc_array], n: int) -> np.ndarray | None:
    """Each row of ``Psi``'s group number, or ``None`` when no row of ``[A B2]`` touches exactly two rows.

    ``E1`` is the column side's ``[-A -B2]`` (scaled) and ``supports`` the taps' supports. When the plant has
    such rows (an angle: ``theta[t+1] = theta[t] + dt omega[t]``), the pairs of rows that column equations touch
    alone on the support (those rows' equations, and others the support cuts down to two rows) are joined, the
    most frequent first, into groups of at most :data:`GROUP_LINES` rows.
    """
    rows = sp.csr_array(E1 != 0)
    rows = rows + sp.csr_array(sp.eye_array(n, rows.shape[1], dtype=bool))  # the row itself, at tau + 1
    if not np.any(np.diff(sp.csr_array(rows).indptr) == 2):
        return None  # no equation of the plant joins two rows alone (a chain with B2 = I): the plain split
    E1 = sp.csc_array(E1 != 0)
    E1.sort_indices()
    n_rows = E1.shape[1]
    found: dict[tuple[int, int], np.ndarray] = {}
    for t, S in enumerate(supports):
        S_next = supports[t + 1] if t + 1 < len(supports) else None
        key = (id(S), id(S_next))
        if key not in found:
            found[key] = _pairs(E1, S, S_next, n)
    pairs = np.concatenate([found[(id(S), id(supports[t + 1]) if t + 1 < len(supports) else id(None))]
                            for t, S in enumerate(supports)])
    if not pairs.size:
        return None
    unique, weight = np.unique(pairs[:, 0] * n_rows + pairs[:, 1], return_counts=True)
    parent = np.arange(n_rows)
    size = np.ones(n_rows, dtype=np.int64)

    def find(x: int) -> int:
        root = x
        while parent[root] != root:
            root = parent[root]
        while parent[x] != root:
            parent[x], x = root, parent[x]
        return root

    for pair in unique[np.argsort(-weight, kind="stable")]:
        a, b = find(int(pair // n_rows)), find(int(pair % n_rows))
        if a != b and size[a] + size[b] <= GROUP_LINES:
            parent[b] = a
            size[a] += size[b]
    return np.unique([find(i) for i in range(n_rows)], return_inverse=True)[1]


def eliminate_fixed(op: sp.csr_array, rhs: np.ndarray):
    """The equations recombined: the entries fixed by single-entry equations, and the others without those entries.

    An equation that touches one entry ``e`` (``a x_e = b``) fixes it; it is rewritten ``x_e = b / a`` and ``e``'s
    column is eliminated from the other equations (their right-hand sides take ``a' b / a``), which may leave new
    single-entry equations, until none is left. Further equations on an entry already fixed, and those left
    without entries, are dropped (they repeat the others when the equations are consistent; the caller checks them
    on the result). This is an invertible recombination of the kept equations, so their row space and solution set
    are the given ones. Returns ``(entry, value, pivot, reduced, reduced_op, reduced_rhs, dropped)``: the fixed
    entries and values with the equation that fixed each, the other kept equations' numbers, their rows (without
    the fixed entries) and right-hand sides, and the dropped equations' numbers.
    """
    cur = sp.csr_array(op, copy=True)
    cur.eliminate_zeros()
    b = np.array(rhs, dtype=float)
    m, n_var = cur.shape
    role = np.zeros(m, dtype=np.int8)  # 0: kept (reduced), 1: fixes an entry, 2: dropped
    entry, value = np.full(m, -1, dtype=np.int64), np.zeros(n_var)
    while True:
        counts = np.diff(cur.indptr)
        role[(counts == 0) & (role == 0)] = 2
        single = np.flatnonzero((counts == 1) & (role == 0))
        if not single.size:
            break
        at = cur.indptr[single]
        fixed, first = np.unique(cur.indices[at], return_index=True)
        role[single] = 2
        pivot = single[first]
        role[pivot], entry[pivot] = 1, fixed
        value[fixed] = b[pivot] / cur.data[at[first]]
        is_fixed = np.zeros(n_var, dtype=bool)
        is_fixed[fixed] = True
        row = np.repeat(np.arange(m), counts)
        hit = is_fixed[cur.indices] & (role[row] == 0)
        b -= np.bincount(row[hit], weights=cur.data[hit] * value[cur.indices[hit]], minlength=m)
        cur.data[hit] = 0.0
        cur.eliminate_zeros()
    pivot, reduced, dropped = (np.flatnonzero(role == k) for k in (1, 0, 2))
    order = np.argsort(entry[pivot], kind="stable")
    pivot = pivot[order]
    return (entry[pivot], value[entry[pivot]], pivot, reduced, sp.csr_array(cur[reduced]), b[reduced], dropped)


class GroupedSide:
    """A side given by its sparse equations: ``Op`` (rows x entries), each row's group and ``tau``, the right-hand
    side and each row's source (``0`` the side's own equations, ``1`` the moved ones); the same interface as
    :class:`~slspy.synthesis.sls.twosided_local.LocalSide` for the dual (``apply``, ``adjoint``, ``gram_solve``,
    ``rhs``), plus :meth:`residuals`. ``"blocks"``: rows reordered by chunk, ``tau`` and group, dropped rows leave
    ``Op``; ``"sparse"``: the rows of :func:`eliminate_fixed` (the fixing rows first, then the others).
    """

    def __init__(self, name, op, group, tau, rhs, source, K, threshold=1e-10, factorization=None):
        self.name, self.K, self.n_var = name, K, op.shape[1]
        self.passes = 1  # as LocalSide's refinement passes: the dual uses this side's Gram solve as its preconditioner
        op = sp.csr_array(op)
        n_groups = int(group.max()) + 1 if group.size else 0
        cnt = np.bincount(group * K + tau, minlength=n_groups * K).reshape(n_groups, K)
        rank = np.empty(n_groups, dtype=np.int64)
        rank[np.argsort(cnt.sum(axis=1), kind="stable")] = np.arange(n_groups)
        by_rank = cnt[np.argsort(rank)]
        chunk_of_rank = np.zeros(n_groups, dtype=np.int64)
        lo, widest, chunk = 0, np.zeros(K, dtype=np.int64), 0
        for g in range(n_groups):  # greedy chunks: the padded arrays stay under CHUNK_ENTRIES
            wider = np.maximum(widest, by_rank[g])
            if g > lo and (g - lo + 1) * int(np.sum(wider.astype(np.float64) ** 2)) > CHUNK_ENTRIES:
                chunk, lo, wider = chunk + 1, g, by_rank[g].copy()
            widest = wider
            chunk_of_rank[g] = chunk
        r = rank[group]
        if (factorization or FACTORIZATION) == "sparse":
            self._sparse_setup(op, group, tau, rhs, source)
            return
        order = np.lexsort((np.arange(group.size), r, tau, chunk_of_rank[r]))
        op, tau, r, rhs, source = op[order], tau[order], r[order], rhs[order], source[order]
        self._check = (op, rhs, source)
        self.group = group[order]
        chunk_of_row = chunk_of_rank[r]
        starts = np.searchsorted(chunk_of_row, np.arange(chunk + 2))
        keep = np.ones(op.shape[0], dtype=bool)
        self.blocks, self.ranges = [], []
        for c in range(chunk + 1):
            r0, r1 = int(starts[c]), int(starts[c + 1])
            if r1 > r0:
                g0 = int(np.flatnonzero(chunk_of_rank == c)[0])
                dropped = self._factor_chunk(op[r0:r1], tau[r0:r1], r[r0:r1] - g0, by_rank[chunk_of_rank == c],
                                             threshold)
                keep[r0:r1] = ~dropped
            self.ranges.append((r0, r1))
        mask = sp.diags_array(keep.astype(float))
        self.op = sp.csr_array(mask @ op)
        self.op.eliminate_zeros()
        self.op_t = self.op.T
        self._rhs, self.source = np.where(keep, rhs, 0.0), source
        self.dropped = (sp.csr_array(op[~keep]), rhs[~keep], source[~keep])

    def _sparse_setup(self, op, group, tau, rhs, source):
        """The fixed entries eliminated (:func:`eliminate_fixed`), then sparse ``L D L'`` factorizations (QDLDL, AMD
        ordering) of the shifted Gram matrix of the remaining equations, by runs of whole groups; the fixing rows'
        Gram block is ``I``."""
        import qdldl

        order = np.lexsort((np.arange(group.size), tau, group))
        op = sp.csr_array(op[order])
        group, tau, rhs, source = group[order], tau[order], rhs[order], source[order]
        self._check = (op, rhs, source)
        entry, value, pivot, reduced, red_op, red_rhs, dropped = eliminate_fixed(op, rhs)
        fixing = sp.csr_array((np.ones(entry.size), entry, np.arange(entry.size + 1)), shape=(entry.size, op.shape[1]))
        self.op = sp.csr_array(sp.vstack([fixing, red_op]))
        self.op_t = self.op.T
        self._rhs = np.concatenate([value, red_rhs])
        self.group = np.concatenate([group[pivot], group[reduced]])
        self.source = np.concatenate([source[pivot], source[reduced]])
        self._fixed = entry.size
        gram = sp.csr_array(red_op @ red_op.T)
        own = gram.diagonal()
        scale = float(np.mean(own)) if own.size else 1.0
        gram = sp.csr_array(gram + sp.diags_array(np.where(own > 0, SHIFT * own, scale)))
        g = group[reduced]  # sorted: the Gram matrix is block diagonal over runs of whole groups
        starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]]) if g.size else np.zeros(0, dtype=np.int64)
        bounds = [0]
        for at in starts[1:]:
            if at - bounds[-1] >= GRAM_CHUNK_ROWS:
                bounds.append(int(at))
        bounds.append(int(g.size))
        # the lower triangle's CSR arrays are the upper triangle's CSC arrays (the matrix is symmetric); a run of whole
        # groups holds the rows and the columns lo..hi only
        lower = sp.csr_array(sp.tril(gram, format="csr"))
        del gram
        self._lu = []
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            if hi > lo:
                a, b = lower.indptr[lo], lower.indptr[hi]
                upper = sp.csc_matrix((lower.data[a:b], lower.indices[a:b] - lo, lower.indptr[lo:hi + 1] - a),
                                      shape=(hi - lo, hi - lo))
                self._lu.append((self._fixed + lo, self._fixed + hi, qdldl.Solver(upper)))
        self.dropped = (sp.csr_array(op[dropped]), rhs[dropped], source[dropped])
        self.blocks, self.ranges = None, None

    def _factor_chunk(self, op, tau, g, cnt, threshold):
        """Factor one chunk (rows sorted by ``tau``, then group); returns the dropped rows."""
        K, L = self.K, cnt.shape[0]
        sizes = cnt.sum(axis=0)
        bases = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        first = [np.concatenate([[0], np.cumsum(cnt[:, t])[:-1]]).astype(np.int64) for t in range(K)]
        widths = cnt.max(axis=0) if L else np.zeros(K, dtype=np.int64)
        pos = np.empty(tau.size, dtype=np.int64)
        for t in range(K):
            at = slice(int(bases[t]), int(bases[t + 1]))
            pos[at] = np.arange(int(sizes[t])) - first[t][g[at]]
        valid = [np.arange(int(widths[t]))[None, :] < cnt[:, t][:, None] for t in range(K)]
        gram = sp.coo_array(op @ op.T)
        i, j, v = gram.row, gram.col, gram.data
        if np.any(g[i] != g[j]):
            raise ValueError("two groups of the regrouped side share an entry")  # a bug: row_groups keeps them apart
        D = [np.zeros((L, int(widths[t]), int(widths[t]))) for t in range(K)]
        off = [None] + [np.zeros((L, int(widths[t - 1]), int(widths[t]))) for t in range(1, K)]
        same, up = tau[i] == tau[j], tau[j] == tau[i] + 1
        for t in range(K):
            at = np.flatnonzero(same & (tau[i] == t))
            D[t][g[i[at]], pos[i[at]], pos[j[at]]] = v[at]
            if t > 0:
                at = np.flatnonzero(up & (tau[j] == t))
                off[t][g[i[at]], pos[i[at]], pos[j[at]]] = v[at]
        del gram, i, j, v
        C, G, dropped_rows = [], [None], np.zeros(tau.size, dtype=bool)
        previous = None
        for t in range(K):
            w = int(widths[t])
            Dt, pad, idx = D[t], ~valid[t], np.arange(w)
            own = Dt[:, idx, idx].copy()
            Dt[:, idx, idx] = np.where(pad, 1.0, own)
            if t > 0:
                s = np.swapaxes(np.matmul(previous, off[t]), 1, 2)  # M_t = G_{t-1,t}' C_{t-1}'
                Dt -= np.matmul(s, np.swapaxes(s, 1, 2))
                del s
            c, dropped = _blocked_cholesky(Dt, pad | (own == 0), own, threshold)
            D[t] = None
            if np.any(dropped):  # a dropped equation leaves the couplings to both neighbouring taps
                at = slice(int(bases[t]), int(bases[t + 1]))
                lg, pg = np.nonzero(dropped)
                rows_at = first[t][lg] + pg
                dropped_rows[at][rows_at] = True
                if t > 0:
                    off[t][lg, :, pg] = 0.0
                if t + 1 < K:
                    off[t + 1][lg, pg, :] = 0.0
            if t > 0:
                G.append(_block_diagonal(off[t], valid[t - 1], valid[t], first[t - 1], first[t],
                                         (int(sizes[t - 1]), int(sizes[t]))))
                off[t] = None
            previous = _inverse(c)
            C.append(_block_diagonal(previous, valid[t], valid[t], first[t], first[t], (int(sizes[t]), int(sizes[t])),
                                     lower=True))
        self.blocks.append((bases, C, [m.T for m in C], G, [None] + [m.T for m in G[1:]]))
        return dropped_rows

    @property
    def rhs(self) -> np.ndarray:
        return self._rhs.copy()

    def apply(self, v: np.ndarray) -> np.ndarray:
        return self.op @ v

    def adjoint(self, y: np.ndarray) -> np.ndarray:
        return self.op_t @ y

    def gram_solve(self, y: np.ndarray) -> np.ndarray:
        if self.blocks is None:  # the fixing rows are orthonormal and orthogonal to the others
            out = y.copy()
            for lo, hi, lu in self._lu:
                out[lo:hi] = lu.solve(y[lo:hi])
            return out
        out = np.zeros_like(y)
        blocks = iter(self.blocks)
        for r0, r1 in self.ranges:
            if r1 > r0:
                out[r0:r1] = chunk_gram_solve(next(blocks), y[r0:r1])
        return out

    def residuals(self, psi: np.ndarray) -> tuple[float, float]:
        """The largest residual of the side's own equations and of the moved ones, as given (the dropped ones too)."""
        op, rhs, source = self._check
        residual = np.abs(rhs - op @ psi)
        return tuple(float(np.max(residual[source == s], initial=0.0)) for s in (0, 1))
