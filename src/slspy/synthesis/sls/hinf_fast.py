r"""H-infinity synthesis on the reduced bounded-real LMI with an exact duality certificate.

The path :class:`HInfCertifiedPath` (``"scs-hinf-certified"``) solves a
single :class:`~slspy.sls.HInf` objective in three steps.

1. **Eliminate the equalities.** The achievability (and any other linear)
   equations ``E v = e`` are replaced by ``v = v_0 + N y`` with ``N`` a null-space
   basis built block by block: the equations split into independent groups
   of variables (in state feedback one group per column of the maps, as the
   equations are column-separable), and each group gets a dense SVD of its own
   small block. The closed-loop map becomes ``vec(G) = J y + g_0``.
2. **Solve the bounded-real LMI** of :func:`~slspy.synthesis.sls.norms.fir_hinf_epigraph`
   in ``y`` with SCS (called directly, no cvxpy canonicalization), at a
   moderate tolerance first.
3. **Certify.** The upper bound is the exact norm of the returned map
   (:func:`~slspy.synthesis.sls.hinf_cutting.fir_hinf_peaks`). The lower bound
   comes from the dual: for every real symmetric positive semidefinite block
   Toeplitz matrix :math:`R = [R_{b-a}]_{a,b=0}^{T}` (``s x s`` blocks; a moment
   sequence of a matrix measure on the circle, by the matrix Caratheodory-Toeplitz
   theorem),

   .. math:: \|G\|_\infty^2 \;\ge\; \frac{\operatorname{tr}(\mathcal G R \mathcal G^\top)}{\operatorname{tr} R_0},
             \qquad \mathcal G = [G_0\ G_1 \cdots G_T],

   so :math:`\min_y \operatorname{tr}(\mathcal G_y R \mathcal G_y^\top) / \operatorname{tr} R_0`
   (a least-squares problem in ``y``, one dense Cholesky factorization) bounds the
   optimum from below. ``R`` is SCS's dual of the LMI's leading block, averaged
   along its block diagonals and shifted to be positive semidefinite, so the bound
   is valid whatever SCS's accuracy. When ``upper - lower <= tol * max(floor, lower)``
   the answer is returned; otherwise SCS runs again (warm-started) with a 100 times
   tighter tolerance, up to ``max_rounds`` times, and then the path declines
   (:class:`~slspy.synthesis.core.paths.PathDeclined`) so that the plain LMI runs.

The returned value is the exact norm of the returned map, and the certificate
says it is within ``tol`` of the optimum: ``result.info`` carries
``hinf_lower_bound``, ``hinf_upper_bound``, ``hinf_gap``, ``hinf_rounds``
and ``scs_iterations``.

Cost: SCS's iterations each take one eigendecomposition of the
``((T+1) s + r)``-square LMI (``s = min(rows, cols)``, ``r = max(rows, cols)``)
and one solve with a sparse factorization; the Gram variable of the LMI has
``T s (T s + 1) / 2`` entries whatever the elimination does, and SCS needs
thousands of iterations for the certificate to close. ``method="auto"`` ranks
this path below the plain LMI only for LMIs up to
``HInf.max_interior_point_lmi`` (where that path runs Clarabel and this one
was measured faster); above it, SCS on the unreduced LMI was faster. See
``benchmarks/hinf.py``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count
from slspy.exceptions import DimensionError, InvalidValueError
from slspy.synthesis.core.equations import equality_residual
from slspy.synthesis.core.paths import Cost, CvxpyPath, PathDeclined, Solution, SolvePath
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.sls.hinf_cutting import _hinf_term, _map_size, fir_hinf_peaks, gap_floor

__all__ = ["affine_null_space", "toeplitz_dual_bound", "HInfCertifiedPath"]

_SQRT2 = np.sqrt(2.0)


def affine_null_space(E: Any, e: Any, n: int, *, rtol: float = 1e-10) -> tuple[np.ndarray, sp.csr_array, float]:
    r"""All solutions of ``E v = e`` as ``v = v_0 + N y``, block by block.

    The variables are split into the connected components of the equations'
    bipartite graph (variables and equations that share a non-zero); each
    component gets one dense SVD of its rows, after scaling every row to unit
    norm. Variables in no equation are free (identity columns).

    Parameters
    ----------
    E : sparse matrix, shape ``(m, n)``
    e : array_like, shape ``(m,)``
    n : int
        Number of variables.
    rtol : float, default 1e-10
        Singular values below ``rtol`` times a block's largest are treated as zero.

    Returns
    -------
    v0 : ndarray, shape ``(n,)``
        The least-squares (minimum-norm per block) particular solution.
    N : scipy.sparse.csr_array, shape ``(n, k)``
        Orthonormal columns spanning the null space of ``E``.
    residual : float
        ``max |E v0 - e|`` relative to each row's norm and right-hand side
        (large: the equations are inconsistent).

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> v0, N, res = affine_null_space(sp.csr_array(np.array([[1.0, 1.0, 0.0]])), np.array([2.0]), 3)
    >>> N.shape, bool(np.allclose(v0[:2], 1.0)), res < 1e-12
    ((3, 2), True, True)
    """
    import scipy.linalg as sla  # lazily: keeps ``import slspy`` light

    E = sp.csr_array(E, dtype=float)
    e = np.asarray(e, dtype=float)
    m = E.shape[0]
    if m == 0:
        return np.zeros(n), sp.identity(n, format="csr"), 0.0
    norms = np.sqrt(np.asarray(E.multiply(E).sum(axis=1)).ravel())
    norms[norms == 0] = 1.0
    Es = sp.csr_array(sp.diags(1.0 / norms) @ E)
    es = e / norms
    graph = sp.bmat([[None, Es], [Es.T, None]], format="csr")
    import scipy.sparse.csgraph as csgraph  # lazily: keeps ``import slspy`` light

    _, label = csgraph.connected_components(graph, directed=False)
    eq_label, var_label = label[:m], label[m:]
    eq_order = np.argsort(eq_label, kind="stable")
    var_order = np.argsort(var_label, kind="stable")
    eq_bounds = np.searchsorted(eq_label[eq_order], np.unique(var_label), side="left")
    eq_ends = np.searchsorted(eq_label[eq_order], np.unique(var_label), side="right")
    var_bounds = np.searchsorted(var_label[var_order], np.unique(var_label), side="left")
    var_ends = np.searchsorted(var_label[var_order], np.unique(var_label), side="right")
    Ec = sp.csc_array(Es)
    v0 = np.zeros(n)
    rows, cols, vals = [], [], []
    k = 0
    worst = 0.0
    for a0, a1, b0, b1 in zip(eq_bounds, eq_ends, var_bounds, var_ends):
        vi = var_order[b0:b1]
        ei = eq_order[a0:a1]
        if ei.size == 0:
            basis = np.eye(vi.size)
        else:
            block = Ec[:, vi].tocsr()[ei].toarray()
            U, sv, Vt = sla.svd(block, full_matrices=True, lapack_driver="gesvd")
            rank = int(np.sum(sv > rtol * sv[0])) if sv.size and sv[0] > 0 else 0
            x = Vt[:rank].T @ ((U[:, :rank].T @ es[ei]) / sv[:rank])
            v0[vi] = x
            worst = max(worst, float(np.max(np.abs(block @ x - es[ei]) / np.maximum(1.0, np.abs(es[ei])))))
            basis = Vt[rank:].T
        if basis.shape[1]:
            r_, c_ = np.nonzero(basis)
            rows.append(vi[r_])
            cols.append(c_ + k)
            vals.append(basis[r_, c_])
            k += basis.shape[1]
    if k == 0:
        return v0, sp.csr_array((n, 0)), worst
    N = sp.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, k))
    return v0, N, worst


def _orientation(taps: int, rows: int, cols: int) -> tuple[np.ndarray, int, int]:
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
    order, r, s = _orientation(taps, rows, cols)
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


def _svec_index(D: int) -> np.ndarray:
    """``pos[i, j]``: index in SCS's svec (lower triangle, column by column) of entry ``(i, j)``, ``i >= j``."""
    pos = -np.ones((D, D), dtype=np.int64)
    k = 0
    for j in range(D):
        pos[j:, j] = np.arange(k, k + D - j)
        k += D - j
    return pos


class _ReducedLMI:
    """The bounded-real LMI in the reduced variables ``y``, as SCS data (``A x + s = b``, ``s`` in one PSD cone).

    ``x = (gamma, y, svec-free P)``; the slack is ``S = [[gamma e0 - L(P), -H^T], [-H, gamma I]] >= 0`` with
    ``L(P) = E1' P E1 - E2' P E2`` (see :func:`~slspy.synthesis.sls.norms.fir_hinf_epigraph`).
    """

    def __init__(self, J: sp.csr_array, g0: np.ndarray, shape: tuple[int, int, int]) -> None:
        taps, rows, cols = shape
        order, r, s = _orientation(taps, rows, cols)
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


class HInfCertifiedPath(SolvePath):
    r"""A single :class:`~slspy.sls.HInf` objective: the reduced LMI on SCS plus an exact duality certificate.

    See the module docstring for the method.

    Parameters
    ----------
    tol : float, default 1e-7
        Stop when ``upper - lower <= tol * max(floor, lower)`` (upper: exact norm of
        the returned map; lower: the Toeplitz dual bound).
    eps : float, default 1e-7
        SCS's ``eps_abs = eps_rel`` in the first round; each further round divides it by 100.
    max_rounds : int, default 3
        SCS solves before the path declines (the plain LMI then runs).
    max_iters : int, default 100000
        SCS's iteration limit per round.

    Accepts state and output feedback under the same conditions as
    :class:`~slspy.synthesis.sls.hinf_cutting.HInfCuttingPlanePath` (one HInf
    objective, possibly weighted, constraints that are supports or linear equalities).
    """

    name = "scs-hinf-certified"
    family = "cvxpy"

    #: ``seconds = a * L ** b`` with ``L = (T+1) s + r`` the LMI size (benchmarks/hinf.py, 2 shared cores)
    model = (2e-6, 3.0)

    def __init__(self, *, tol: float = 1e-7, eps: float = 1e-7, max_rounds: int = 3,
                 max_iters: int = 100_000) -> None:
        for name, value in (("tol", tol), ("eps", eps)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < 1:
                raise InvalidValueError(f"{name} must be a number in (0, 1); got {value!r}.")
        self.tol, self.eps = float(tol), float(eps)
        self.max_rounds = as_count(max_rounds, "max_rounds", minimum=1)
        self.max_iters = as_count(max_iters, "max_iters", minimum=1)

    def accepts(self, problem: SynthesisProblem) -> str | None:
        term = _hinf_term(problem)
        if isinstance(term, str):
            return term
        if problem.solver is not None and problem.solver.upper() != "SCS":
            return f"solver={problem.solver!r} was requested; this path runs SCS"
        if problem.solver_options:
            return ("solver_options were given; this path sets SCS's tolerances itself (pass "
                    "HInfCertifiedPath(eps=..., max_iters=...) as method= instead)")
        return None

    def _lmi_size(self, problem: SynthesisProblem) -> int:
        module, _ = _hinf_term(problem)  # type: ignore[misc]
        rows, cols = _map_size(module, problem.system)
        return problem.horizon * min(rows, cols) + rows + cols

    def estimate(self, problem: SynthesisProblem) -> Cost:
        size = float(self._lmi_size(problem))
        a, b = self.model
        n = float(max(problem.n_variables_estimate, 1))
        gram = size * size / 2.0
        seconds = 0.05 + a * size**b
        # The generic cvxpy path's fitted model counts only the map variables, not the LMI's Gram matrix, so
        # it underestimates every HInf problem. It runs the same LMI unreduced: on Clarabel up to
        # HInf.max_interior_point_lmi, where this path was measured faster (benchmarks/hinf.py), and on SCS at
        # 1e-9 above it, where SCS converged in fewer iterations on the unreduced LMI than here: rank just
        # below it in the first case and above it in the second.
        plain = CvxpyPath().estimate(problem).seconds
        limit = getattr(_hinf_term(problem)[0], "max_interior_point_lmi", 100)
        seconds = min(seconds, 0.9 * plain) if size <= limit else max(seconds, 1.1 * plain)
        return Cost(seconds=seconds, memory=problem.algorithm.mask_bytes(problem) + 400.0 * (gram + n)
                    + 16.0 * size * size)

    def solve(self, problem: SynthesisProblem) -> Solution:
        import scs

        module, alpha = _hinf_term(problem)  # type: ignore[misc]
        started = time.perf_counter()
        phi = problem.variables
        n = phi.n_variables
        E, e = problem.stacked_equalities()
        v0, N, residual = affine_null_space(E, e, n)
        if residual > 1e-8:
            raise PathDeclined(f"the equations are inconsistent (relative residual {residual:.1e} after "
                               "elimination): the problem is infeasible")
        M, c, (rows, cols) = module.sampled_map(phi)
        M = sp.csr_array(M)
        taps = phi.horizon + 1
        J = sp.csr_array(M @ N)
        g0 = M @ v0 + np.asarray(c, dtype=float)
        shape = (taps, rows, cols)
        lmi = _ReducedLMI(J, g0, shape)
        reduced = time.perf_counter()
        data = {"A": lmi.A, "b": lmi.b, "c": lmi.c}
        cone = {"s": [lmi.D]}
        eps = self.eps
        warm: dict[str, np.ndarray] | None = None
        lower, upper, best = 0.0, np.inf, None
        floor = gap_floor(J)
        iterations = 0
        solver_time = 0.0
        rounds = 0
        for _ in range(self.max_rounds):
            rounds += 1
            solver = scs.SCS(data, cone, eps_abs=eps, eps_rel=eps, max_iters=self.max_iters, verbose=False)
            out = solver.solve(warm_start=warm is not None, **(warm or {}))
            info = out["info"]
            iterations += int(info["iter"])
            solver_time += float(info["solve_time"] + info["setup_time"]) / 1000.0
            if not np.all(np.isfinite(out["x"])) or not np.all(np.isfinite(out["y"])):
                raise PathDeclined(f"SCS returned non-finite values (status {info['status']!r})")
            warm = {"x": out["x"], "y": out["y"], "s": out["s"]}
            y = out["x"][1:1 + lmi.p]
            norm = fir_hinf_peaks((J @ y + g0).reshape(shape))[0]
            if norm < upper:
                upper, best = norm, y
            bound, _ = toeplitz_dual_bound(J, g0, shape, lmi.dual_lags(out["y"]))
            lower = max(lower, bound)
            if upper - lower <= self.tol * max(floor, lower):
                break
            eps /= 100.0
        else:
            raise PathDeclined(f"the certificate did not close after {self.max_rounds} SCS rounds "
                               f"(lower {lower:.10g}, upper {upper:.10g})")
        v = v0 + N @ best
        if E.shape[0] and equality_residual(E, e, v) > problem.equality_tolerance:
            raise PathDeclined("the eliminated equations do not hold to the problem's tolerance after "
                               "reconstruction (badly scaled equations)")
        phi.set_value(v)
        info_out: dict[str, Any] = {"n_variables": n, "n_reduced": int(N.shape[1]), "lmi_size": lmi.D,
                                    "reduce_time": reduced - started, "solver_time": solver_time}
        for mod in problem.modules:
            info_out.update(mod.report(phi))
        info_out.update({"hinf_lower_bound": lower, "hinf_upper_bound": upper, "hinf_gap": upper - lower,
                         "hinf_rounds": rounds, "scs_iterations": iterations, "hinf_tolerance": self.tol})
        return Solution(maps=problem.algorithm.read_maps(phi), value=alpha * upper, solver="SCS-hinf-certified",
                        solve_time=time.perf_counter() - started, built_at=started, info=info_out, variables=phi)
