"""Column-wise (separable, localized) SLS for state feedback.

With a column-separable objective and constraints, the state-feedback
synthesis splits into one small problem per column ``j`` of ``Phi``
(Wang, Matni, Doyle, *Separable and localized system level synthesis*,
arXiv:1701.05880):

.. math::

    \\min \\sum_{\\tau=1}^{T} s_j \\|C_1 x_\\tau + D_{12} u_\\tau\\|^2
    \\quad\\text{s.t.}\\quad x_1 = e_j,\\ x_{\\tau+1} = A x_\\tau + B_2 u_\\tau,\\ x_{T+1} = 0,

with ``x_tau = Phi_x[tau][:, j]``, ``u_tau = Phi_u[tau][:, j]`` restricted to
their supports and ``s_j = (B_1 B_1')_{jj}`` (separability needs ``B_1 B_1'``
diagonal). Only the states ``F_j`` and actuators ``U_j`` of column ``j``'s
footprint are variables, and only the equation rows ``R_j`` they touch are
kept, so each subproblem's size is independent of the network's size.

How the work is organized (everything vectorized over columns):

1. the per-``tau`` supports come from
   :func:`~slspy.synthesis.sls.constraints.locality_patterns` (sparse) and are
   packed into one sparse integer matrix whose entry bits say at which ``tau``
   an entry is free;
2. columns are grouped by footprint shape ``(|F|, |U|, |R|)``; the local data
   (``A[R, F]``, ``B2[R, U]``, the embedding of ``F`` in ``R``, the bit masks,
   the local Gram matrix of the weights) are gathered for a whole group at
   once and hashed: columns with identical local data share one KKT
   factorization, and columns whose row ``j`` also sits at the same position
   share the solution;
3. each distinct local KKT system is ordered by time, which makes it banded
   (bandwidth ``|F| + |U| + |R|``), and factorized with LAPACK's banded LU
   (``O(T k^3)`` instead of ``O((T k)^3)``); tiny regularizations keep it
   non-singular when locality makes equations redundant, iterative
   refinement on the unregularized system removes their bias, and every
   solution's residuals are checked (inconsistent equations raise
   :class:`~slspy.InfeasibleError`);
4. the distinct problems are split into chunks and run by an
   :mod:`~slspy.synthesis.sls.executors` executor (with
   ``executor="processes"`` and a large network, step 2's gathering is also
   split by column blocks among forked workers; results are bit-identical);
5. each tap of the maps is gathered straight from the distinct solutions
   (int32 indices when they fit, no dense per-column blocks kept).

Without locality or support constraints every footprint is the whole
network, so all columns share one KKT matrix (up to the factor ``s_j``) and
differ only in the right-hand side ``x_1 = e_j``:
:func:`solve_shared_columns` solves them all with one backward Riccati
recursion of the terminal-constrained LQR and one forward pass with every
right-hand side at once (``O(T (n+m)^3)``), checking the KKT residuals.

Element-wise l1 terms (:class:`~slspy.ElementwiseL1` on ``Phi_x``/``Phi_u``,
weighted, alone or added to H2) are sums over entries, hence also separable:
each column then adds ``sum_tau W[tau, :, j]' |(x_tau, u_tau)|`` to its cost
and its subproblem is a small conic problem. Steps 1, 2, 4 and 5 are the
same (the local weights join the deduplication key); step 3 is replaced by
:func:`solve_conic_chunk`, one parametrized cvxpy problem per local structure
(right-hand side and weights as parameters, so canonicalization is paid once
per structure) solved with the user's solver (Clarabel by default) and
options, whose statuses are checked as on the centralized cvxpy path.
:class:`~slspy.ActuatorNorm` (rows of ``Phi_u`` across columns),
:class:`~slspy.L1` and :class:`~slspy.HInf` couple the columns and are not
decomposed.

The result's maps are :class:`~slspy.controllers.sls.SparseFIRMap` (one
``scipy.sparse`` matrix per ``tau``) when the network is large; see
:data:`DENSE_MAPS_MAX_STATES`.
"""

from __future__ import annotations

import logging
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.linalg import lapack

from slspy.controllers.sls import SparseFIRMap
from slspy.exceptions import (
    DimensionError,
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidValueError,
    NotSupportedError,
    SolverError,
    UnboundedError,
)
from slspy.synthesis.sls.constraints import Locality, StateFeedbackAchievability, SupportMask
from slspy.synthesis.sls.direct import solve_dense_equality_qp
from slspy.synthesis.sls.modules import SLSConstraint, SLSObjective, Weighted
from slspy.synthesis.sls.norms import L1, ActuatorNorm, ElementwiseL1, HInf
from slspy.synthesis.sls.objectives import H2, Scale

__all__ = [
    "ColumnPlan",
    "plan_columns",
    "solve_columns",
    "solve_shared_columns",
    "solve_local_chunk",
    "solve_conic_chunk",
    "DENSE_MAPS_MAX_STATES",
    "SHARED_MAX_STATES",
]

logger = logging.getLogger(__name__)

#: Results keep dense ``(T+1, n, n)`` maps up to this many states; above it,
#: ``result.maps`` holds :class:`~slspy.controllers.sls.SparseFIRMap` objects.
DENSE_MAPS_MAX_STATES = 300

#: The shared-matrix (Riccati) path for problems without locality handles up
#: to this many states (its maps are dense).
SHARED_MAX_STATES = 2000

_MAX_BITS = 62  # the per-entry tau bit masks are int64


def _csr(matrix: Any) -> sp.csr_array:
    out = sp.csr_array(matrix, dtype=float)
    out.sum_duplicates()
    out.sort_indices()
    return out


@dataclass
class ColumnPlan:
    """Why and how a problem decomposes by columns (see :func:`plan_columns`)."""

    weights: list[tuple[float, dict[str, Any]]]  # (alpha, H2 weights) per objective term
    constant: float  # sum alpha ||D11||_F^2 (the tau = 0 coefficient)
    scales: np.ndarray  # (n,) combined s_j per term stacked: shape (terms, n)
    grams: list[tuple[Any, Any, Any]]  # (C1'C1, C1'D12, D12'D12) per term (sparse or dense)
    locality: list[Locality]
    masks: list[SupportMask]
    #: ``(alpha, map name, weight)`` per element-wise l1 term (``alpha * sum W |Phi_name|``); a
    #: non-empty list makes every column subproblem a small conic problem (:func:`solve_conic_chunk`)
    l1: list[tuple[float, str, np.ndarray]] = field(default_factory=list)

    @property
    def conic(self) -> bool:
        """Whether the column subproblems need a conic solver (a non-quadratic term)."""
        return bool(self.l1)


#: Objectives that couple the columns, and why (the reason given for ``decomposition=True``).
_COUPLING = {
    ActuatorNorm: "ActuatorNorm is a group norm on the rows of Phi_u across all columns, which couples "
                  "the columns",
    L1: "L1 (the l1 norm of the closed-loop map, a maximum over its rows of sums along the rows) couples "
        "the columns",
    HInf: "HInf (an H-infinity norm of the whole closed-loop map, an LMI) couples the columns",
}


def _objective_terms(modules: list[SLSObjective]):
    """``([(alpha, H2)], [(alpha, ElementwiseL1)])`` for a column-separable objective, or the reason."""
    h2: list[tuple[float, Any]] = []
    l1: list[tuple[float, Any]] = []
    for module in modules:
        if isinstance(module, SLSConstraint):
            continue
        alpha, inner = (module.alpha, module.module) if type(module) is Weighted else (1.0, module)
        if type(inner) is H2:
            h2.append((alpha, inner))
        elif type(inner) is ElementwiseL1:
            l1.append((alpha, inner))
        elif type(inner) is Scale and inner is module:
            h2 = [(inner.alpha * a, m) for a, m in h2]
            l1 = [(inner.alpha * a, m) for a, m in l1]
        elif type(inner) in _COUPLING:
            return f"{_COUPLING[type(inner)]}; only H2, ElementwiseL1 and their weighted sums are column-separable"
        else:
            return f"objective {module!r} is not a (weighted) H2 or ElementwiseL1 term"
    if not h2 and not l1:
        return "there is no H2 or ElementwiseL1 objective"
    return h2, l1


def _l1_terms(system: Any, horizon: int, terms: list[tuple[float, Any]]) -> list[tuple[float, str, np.ndarray]] | str:
    """``(alpha, name, weight)`` per map an :class:`~slspy.ElementwiseL1` term weights (zero terms dropped)."""
    out = []
    shapes = {"x": (horizon + 1, system.n_states, system.n_states),
              "u": (horizon + 1, system.n_inputs, system.n_states)}
    for alpha, module in terms:
        if module.name is not None and module.name not in shapes:
            return f"{module!r} weights Phi_{module.name}, which a state-feedback problem does not have"
        for name in [module.name] if module.name is not None else ["x", "u"]:
            try:
                np.broadcast_to(module.weight, shapes[name])
            except ValueError:
                raise DimensionError(
                    f"weight of shape {module.weight.shape} does not broadcast to Phi_{name}'s {shapes[name]}."
                ) from None
            if alpha != 0 and np.any(module.weight != 0):
                out.append((float(alpha), name, module.weight))
    return out


def plan_columns(system: Any, horizon: int, modules: list[SLSObjective]) -> ColumnPlan | str:
    """A :class:`ColumnPlan` when the problem is column-separable, else the reason (a string).

    Applies to state feedback with (weighted) :class:`~slspy.H2` objectives whose
    ``B1 B1'`` is diagonal and (weighted) :class:`~slspy.ElementwiseL1` terms on
    ``Phi_x``/``Phi_u`` (sums of per-entry terms, hence separable by column),
    composed with ``alpha * module`` and :class:`~slspy.Scale`, and constraints
    among :class:`StateFeedbackAchievability`, :class:`Locality`,
    :class:`SupportMask` (masks on ``"x"``/``"u"`` only).
    :class:`~slspy.ActuatorNorm` (rows of ``Phi_u`` across columns),
    :class:`~slspy.L1` and :class:`~slspy.HInf` (norms of the whole closed-loop
    map) couple the columns.
    """
    if not system.state_feedback:
        return "the system is output feedback (the column decomposition is for state feedback)"
    if horizon > _MAX_BITS:
        return f"the horizon {horizon} exceeds {_MAX_BITS}"
    locality, masks = [], []
    for module in modules:
        if not isinstance(module, SLSConstraint):
            continue
        kind = type(module)
        if kind is StateFeedbackAchievability:
            continue
        if kind is Locality:
            locality.append(module)
        elif kind is SupportMask:
            if set(module.masks) - {"x", "u"}:
                return f"{module!r} constrains maps other than Phi_x, Phi_u"
            masks.append(module)
        else:
            return f"constraint {module!r} is not known to be column-separable"
    terms = _objective_terms(modules)
    if isinstance(terms, str):
        return terms
    terms, l1_modules = terms
    l1 = _l1_terms(system, horizon, l1_modules)
    if isinstance(l1, str):
        return l1
    if not terms and not l1:
        return "every ElementwiseL1 term has a zero weight and there is no H2 objective"
    n = system.n_states
    weights, scales, grams, constant = [], [], [], 0.0
    given = system.matrices()
    for alpha, module in terms:
        w = module.weights
        if w.get("D21") is not None:
            return "an H2 term has a D21 weight (output feedback)"
        mats = [given[name] if w.get(name) is None else w[name] for name in ("C1", "D12", "B1", "D11")]
        if any(sp.issparse(a) for a in mats):  # large networks: stay sparse
            C1, D12, B1, D11 = (_csr(a) for a in mats)
        else:  # small dense plants: plain numpy (no scipy.sparse overhead)
            C1, D12, B1, D11 = (np.asarray(a, dtype=float) for a in mats)
        if B1.shape[0] != n or C1.shape[1] != n or D12.shape[1] != system.n_inputs or C1.shape[0] != D12.shape[0]:
            return "an H2 term's weights do not fit the system"
        S = B1 @ B1.T
        if sp.issparse(S):
            S = _csr(S)
            coo = S.tocoo()
            off_diagonal = bool(np.any(np.abs(coo.data[coo.row != coo.col]) > 0))
            diagonal = S.diagonal()
        else:
            diagonal = np.diagonal(S).copy()
            off_diagonal = bool(np.any(S[~np.eye(n, dtype=bool)] != 0))
        if off_diagonal:
            return "B1 B1' is not diagonal, so H2 is not column-separable"
        scales.append(alpha * diagonal)
        grams.append((C1.T @ C1, C1.T @ D12, D12.T @ D12))
        weights.append((alpha, w))
        constant += alpha * float(np.sum(D11.data**2) if sp.issparse(D11) else np.sum(D11**2))
    return ColumnPlan(weights, constant, np.array(scales).reshape(len(scales), n), grams, locality, masks, l1)


# -- supports ------------------------------------------------------------------------------
def _bool(matrix: Any) -> sp.csr_array:
    out = sp.csr_array(matrix, dtype=bool)
    out.eliminate_zeros()
    out.sort_indices()
    return out


def _bmul(a: sp.csr_array, b: sp.csr_array) -> sp.csr_array:
    return _bool(a.astype(np.float64) @ b.astype(np.float64))


def _locality_patterns(loc: Locality, system: Any, horizon: int):
    """:func:`~slspy.synthesis.sls.constraints.locality_patterns`, computed once per distinct step.

    The same convention (``L = C^(d-1)``; the information pattern is multiplied
    by ``C`` each time the counter reaches 1), but a pattern is recomputed only
    when the information pattern changes, and once ``info AND L == L`` it can
    no longer change. The tests check it against the centralized problem.
    """
    graph = system.A if loc.graph is None else loc.graph
    C = _bool(sp.csr_array(graph) != 0)
    n = C.shape[0]
    if C.shape != (n, n) or n != system.n_states:
        return loc.patterns(system, horizon)  # let Locality raise its own error
    eye = _bool(sp.identity(n, format="csr"))
    L = eye
    for _ in range(loc.d - 1):
        L = _bmul(L, C)
    absBt = _bool(sp.csr_array(system.B2) != 0).T.tocsr()
    info, counter = eye, -loc.comm_speed * loc.act_delay
    sx, su = [], []
    px = pu = None
    saturated, changed = False, True
    for _tau in range(1, horizon + 1):
        counter += loc.comm_speed
        while counter >= 1 - 1e-12:
            if not saturated:
                info = _bmul(C, info)
                changed = True
            counter -= 1
        if changed:
            px = _bool(info.multiply(L))
            pu = _bmul(absBt, px)
            saturated = px.nnz == L.nnz
            changed = False
        sx.append(px)
        su.append(pu)
    return sx, su


def _patterns(system: Any, horizon: int, plan: ColumnPlan) -> tuple[list[sp.csr_array], list[sp.csr_array]]:
    n, m = system.n_states, system.n_inputs
    if plan.locality:
        px, pu = _locality_patterns(plan.locality[0], system, horizon)
        for loc in plan.locality[1:]:
            qx, qu = _locality_patterns(loc, system, horizon)
            px = [_bool(a.multiply(b)) for a, b in zip(px, qx)]
            pu = [_bool(a.multiply(b)) for a, b in zip(pu, qu)]
    else:
        px = [_bool(np.ones((n, n), dtype=bool))] * horizon
        pu = [_bool(np.ones((m, n), dtype=bool))] * horizon
    for mask_module in plan.masks:
        support = mask_module.support(system, horizon)
        if "x" in support:
            px = [_bool(p.multiply(sp.csr_array(support["x"][t + 1]))) for t, p in enumerate(px)]
        if "u" in support:
            pu = [_bool(p.multiply(sp.csr_array(support["u"][t + 1]))) for t, p in enumerate(pu)]
    return px, pu


def _bits(patterns: list[sp.csr_array], shape: tuple[int, int]) -> sp.csc_array:
    """One int64 sparse matrix: bit ``t`` of an entry is set when it is free at ``tau = t + 1``."""
    # consecutive taus often share one pattern object: OR their bits once per distinct pattern
    distinct: dict[int, list[Any]] = {}
    for t, p in enumerate(patterns):
        entry = distinct.setdefault(id(p), [p, 0])
        entry[1] |= 1 << t
    out = sp.csc_array(shape, dtype=np.int64)
    for p, bits in distinct.values():
        out = out + sp.csc_array(p, dtype=np.int64) * bits
    out = sp.csc_array(out, dtype=np.int64)
    out.sum_duplicates()  # distinct bits: the sum is the OR
    out.sort_indices()
    return out


class _Lookup:
    """Vectorized ``M[rows, cols]`` for a sparse ``M`` (zero off its support).

    Rows with few entries (networks) are scanned directly: each query reads
    its row's window of at most ``width`` entries, which is contiguous in
    memory; otherwise a binary search over the sorted ``row * ncols + col`` keys.
    """

    _MAX_WIDTH = 8

    def __init__(self, matrix: Any) -> None:
        c = _csr(matrix)
        self.ncols = c.shape[1]
        counts = np.diff(c.indptr)
        self.width = int(counts.max()) if counts.size else 0
        if self.width <= self._MAX_WIDTH:
            # pad the column indices with -1 so that every window of `width` entries is in range
            self.indptr = c.indptr.astype(np.int64)
            self.indices = np.concatenate([c.indices.astype(np.int64), np.full(self.width, -1)])
            self.data = np.concatenate([c.data, np.zeros(self.width)])
            self.keys = None
            return
        rows = np.repeat(np.arange(c.shape[0], dtype=np.int64), counts)
        self.keys = rows * self.ncols + c.indices.astype(np.int64)
        self.data = c.data

    def __call__(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        rows, cols = np.broadcast_arrays(rows, cols)
        if self.keys is None:
            out = np.zeros(rows.shape)
            if self.width == 0:
                return out
            start = self.indptr[rows]
            end = self.indptr[rows + 1]
            for k in range(self.width):  # the windows may overrun a row: check the position too
                pos = start + k
                hit = (self.indices[pos] == cols) & (pos < end)
                out += np.where(hit, self.data[pos], 0.0)
            return out
        q = rows.astype(np.int64) * self.ncols + cols
        if self.keys.size == 0:
            return np.zeros(q.shape)
        pos = np.minimum(np.searchsorted(self.keys, q), self.keys.size - 1)
        return np.where(self.keys[pos] == q, self.data[pos], 0.0)


def _column_entries(mat: sp.csc_array, cols: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices and data of columns ``cols`` (each with ``k`` entries) as ``(len(cols), k)``."""
    idx = mat.indptr[cols][:, None] + np.arange(k)[None, :]
    return mat.indices[idx].astype(np.int64), mat.data[idx]


def _positions(haystack: np.ndarray, needles: np.ndarray, n: int) -> np.ndarray:
    """Row-wise ``searchsorted`` of sorted rows (``needles[g]`` inside ``haystack[g]``)."""
    g, r = haystack.shape
    if r * needles.shape[1] <= 1024:  # short rows: count the smaller entries directly
        return np.sum(haystack[:, None, :] < needles[:, :, None], axis=2)
    off = (np.arange(g, dtype=np.int64) * (n + 1))[:, None]
    flat = (haystack + off).ravel()
    pos = np.searchsorted(flat, (needles + off).ravel()).reshape(needles.shape)
    return pos - (np.arange(g) * haystack.shape[1])[:, None]


# -- the local banded KKT ------------------------------------------------------------------
#: Local problems whose equation residual after refinement exceeds this are re-solved densely.
LOCAL_RESIDUAL_RETRY = 1e-11


def solve_local_chunk(chunk: dict[str, Any]) -> dict[str, np.ndarray]:
    """Solve a chunk of distinct local problems of one shape (the executors' unit of work).

    ``chunk`` holds ``f, u, r, T`` and, per distinct problem, ``A (r, f)``,
    ``B (r, u)``, ``P (f,)`` (positions of the footprint states among the
    equation rows), ``fbits (f,)``, ``ubits (u,)``, ``Q (f+u, f+u)`` and
    ``rhs_keys``/``rhs_pos`` (which problem and which equation row carries the
    ``1`` of ``x_1 = e_j``). Returns ``X (pairs, T, f)``, ``U (pairs, T, u)``,
    ``cost (pairs,)`` and ``eq_residual (pairs,)``. Pure numpy/LAPACK: safe
    to run in another process.
    """
    f, u, r, T = chunk["f"], chunk["u"], chunk["r"], chunk["T"]
    blk = f + u + r
    N = r + T * blk
    b = blk
    keys, pos = chunk["rhs_keys"], chunk["rhs_pos"]
    X = np.zeros((keys.size, T, f))
    U = np.zeros((keys.size, T, u))
    cost = np.zeros(keys.size)
    eqres = np.zeros(keys.size)
    starts = r + np.arange(T) * blk
    lam_rows = np.concatenate([np.arange(r), *(s + f + u + np.arange(r) for s in starts)])
    for k in range(chunk["A"].shape[0]):
        A, B, P, Q = chunk["A"][k], chunk["B"][k], chunk["P"][k], chunk["Q"][k]
        fb, ub = chunk["fbits"][k], chunk["ubits"][k]
        tt = np.arange(T)
        ax = ((fb[None, :] >> tt[:, None]) & 1).astype(float)  # (T, f): x_tau free?
        au = ((ub[None, :] >> tt[:, None]) & 1).astype(float)
        allowed = np.concatenate([ax, au], axis=1)  # (T, f+u)
        k_ = f + u
        # Hessian blocks 2 Q on the free entries; a forbidden entry is decoupled (1 on the diagonal)
        hr = (starts[:, None, None] + np.arange(k_)[None, :, None]) + np.zeros((1, 1, k_), dtype=np.int64)
        hc = (starts[:, None, None] + np.arange(k_)[None, None, :]) + np.zeros((1, k_, 1), dtype=np.int64)
        hv = 2.0 * Q[None] * allowed[:, :, None] * allowed[:, None, :]
        hv = hv + np.eye(k_)[None] * (1.0 - allowed)[:, :, None]
        # equation rows: tau = t+1: P x_{tau+1} - A x_tau - B u_tau = 0, and x_1 = e_j
        lam = starts + f + u
        er = [np.broadcast_to(lam[:, None, None] + np.arange(r)[None, :, None], (T, r, f)),
              np.broadcast_to(lam[:, None, None] + np.arange(r)[None, :, None], (T, r, u)),
              np.broadcast_to(np.concatenate([[0], lam[:-1]])[:, None] + P[None, :], (T, f))]
        ec = [np.broadcast_to(starts[:, None, None] + np.arange(f)[None, None, :], (T, r, f)),
              np.broadcast_to(starts[:, None, None] + f + np.arange(u)[None, None, :], (T, r, u)),
              np.broadcast_to(starts[:, None] + np.arange(f)[None, :], (T, f))]
        ev = [-A[None] * ax[:, None, :], -B[None] * au[:, None, :], ax]
        er = np.concatenate([a.ravel() for a in er])
        ec = np.concatenate([a.ravel() for a in ec])
        ev = np.concatenate([a.ravel() for a in ev])
        rows = np.concatenate([hr.ravel(), er, ec])
        cols = np.concatenate([hc.ravel(), ec, er])
        vals = np.concatenate([hv.ravel(), ev, ev])
        nz = vals != 0
        rows, cols, vals = rows[nz], cols[nz], vals[nz]
        K = sp.csr_array((vals, (rows, cols)), shape=(N, N))
        scale = max(1.0, float(np.abs(vals).max()) if vals.size else 1.0)
        rho, delta = 1e-10 * scale, 1e-10 * scale
        ab = np.zeros((3 * b + 1, N))
        np.add.at(ab, (2 * b + rows - cols, cols), vals)
        ab[2 * b] += rho
        ab[2 * b, lam_rows] -= rho + delta
        lu, piv, info = lapack.dgbtrf(ab, b, b)
        if info < 0:
            raise SolverError(f"LAPACK dgbtrf failed (info={info}).")
        sel = np.flatnonzero(keys == k)
        rhs = np.zeros((N, sel.size))
        rhs[pos[sel], np.arange(sel.size)] = 1.0
        sol, info = lapack.dgbtrs(lu, b, b, rhs, piv)
        res = rhs - K @ sol
        last = np.inf
        for _ in range(30):  # iterative refinement on the unregularized system
            size = float(np.max(np.abs(res))) if res.size else 0.0
            if size <= 1e-15 * (1.0 + float(np.max(np.abs(sol)))) or size > 0.5 * last:
                break
            last = size
            step, info = lapack.dgbtrs(lu, b, b, res, piv)
            sol = sol + step
            res = rhs - K @ sol
        res = -res
        eqres[sel] = np.linalg.norm(res[lam_rows], axis=0)
        stuck = np.flatnonzero(eqres[sel] > LOCAL_RESIDUAL_RETRY)
        if stuck.size:
            # Ill-conditioned local equations (a tiny but non-zero coupling, say): the
            # regularized LU cannot reach them, so decide with a rank-revealing solve.
            var_rows = np.setdiff1d(np.arange(N), lam_rows)
            Hl = K[var_rows][:, var_rows]
            El = K[lam_rows][:, var_rows]
            for c in stuck:
                v = solve_dense_equality_qp(Hl, np.zeros(var_rows.size), El, rhs[lam_rows, c], tol=1e-9)
                if v is None:
                    continue  # inconsistent: left for the caller's infeasibility check
                sol[:, c] = 0.0
                sol[var_rows, c] = v
                eqres[sel[c]] = float(np.linalg.norm(El @ v - rhs[lam_rows, c]))
        for t in range(T):
            s = starts[t]
            X[sel, t] = sol[s : s + f].T
            U[sel, t] = sol[s + f : s + f + u].T
        z = np.concatenate([X[sel], U[sel]], axis=2)  # (pairs, T, f+u)
        cost[sel] = np.einsum("ptk,kl,ptl->p", z, Q, z)
    return {"X": X, "U": U, "cost": cost, "eq_residual": eqres}


# -- the local conic problem (non-quadratic, column-separable objectives) -------------------
def _local_equations(A, B, P, allowed, T: int):
    """The local achievability equations on the free entries: ``(E (rows, free), free index, kept rows)``.

    Unknowns ``y = (x_1, u_1, ..., x_T, u_T)`` restricted to their footprints;
    equation block 0 is ``P x_1 = e_j`` (the ``1`` is set later), block
    ``t = 1..T`` is ``P x_{t+1} - A x_t - B u_t = 0`` with ``x_{T+1} = 0``.
    Structurally empty rows are dropped (``kept`` says which remain).
    """
    r, f = A.shape
    u = B.shape[1]
    k = f + u
    rows, cols, vals = [], [], []
    for t in range(T):
        base = t * k
        rows.append(t * r + P)  # x_{t+1} in block t
        cols.append(base + np.arange(f))
        vals.append(np.ones(f))
        ii, aa = np.nonzero(A)  # -A x_{t+1} - B u_{t+1} in block t+1
        rows.append((t + 1) * r + ii)
        cols.append(base + aa)
        vals.append(-A[ii, aa])
        ii, bb = np.nonzero(B)
        rows.append((t + 1) * r + ii)
        cols.append(base + f + bb)
        vals.append(-B[ii, bb])
    rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    free = np.flatnonzero(allowed.ravel())
    where = np.full(T * k, -1)
    where[free] = np.arange(free.size)
    keep = where[cols] >= 0
    E = sp.csr_array((vals[keep], (rows[keep], where[cols[keep]])), shape=((T + 1) * r, free.size))
    kept = np.flatnonzero(np.diff(E.indptr) > 0)
    return sp.csr_array(E[kept]), free, kept


def _conic_problem(A, B, P, Q, W, fb, ub, T: int):
    """The parametrized cvxpy problem of one local structure (right-hand side and l1 weights are parameters)."""
    import cvxpy as cp

    tt = np.arange(T)
    allowed = np.concatenate([(fb[None, :] >> tt[:, None]) & 1, (ub[None, :] >> tt[:, None]) & 1], axis=1) != 0
    E, free, kept = _local_equations(A, B, P, allowed, T)
    # Q on the free entries of each tau, block-diagonal over tau
    H = sp.csc_array(sp.block_diag([Q[np.ix_(allowed[t], allowed[t])] for t in range(T)], format="csc"))
    H.eliminate_zeros()
    on = np.flatnonzero(W.ravel()[free] != 0)
    if free.size == 0:  # nothing is free: x_1[j] = 1 cannot hold (the caller reports it)
        return None, None, None, None, E, H, free, kept, on
    z = cp.Variable(free.size)
    b = cp.Parameter(E.shape[0])
    wpar = cp.Parameter(on.size, nonneg=True) if on.size else None
    terms = []
    if H.nnz:
        terms.append(cp.quad_form(z, H, assume_PSD=True))
    if wpar is not None:
        terms.append(cp.sum(cp.multiply(wpar, cp.abs(z[on]))))
    problem = cp.Problem(cp.Minimize(sum(terms[1:], terms[0]) if terms else 0), [E @ z == b])
    return problem, z, b, wpar, E, H, free, kept, on


def solve_conic_chunk(chunk: dict[str, Any]) -> dict[str, Any]:
    r"""Solve a chunk of distinct local conic problems of one shape (the executors' unit of work).

    Each local problem is

    .. math::

        \min_y \sum_{\tau=1}^{T} y_\tau' Q y_\tau + \sum_{\tau, k} W_{\tau k} |y_{\tau k}|
        \quad\text{s.t. the local achievability equations (see :func:`_local_equations`)},

    ``y_tau = (x_tau, u_tau)`` on the free entries. It is built once per local
    structure as a cvxpy problem whose right-hand side and l1 weights are
    :class:`cvxpy.Parameter` objects, so that the columns sharing it (``e_j``
    at different positions, other weights) pay the canonicalization once. ``chunk`` holds what :func:`solve_local_chunk`
    reads, plus ``W (problems, T, f+u)``, ``solver`` and ``options``. Returns
    ``X``, ``U``, ``cost`` and ``eq_residual`` (per right-hand side, as there),
    ``status`` (cvxpy's status, ``"infeasible"`` for an equation without a free
    entry, or ``"error"``) and ``message``. It never raises for a solver's
    failure and never warns: the caller decides (the same in any process).
    """
    import cvxpy as cp

    f, u, T = chunk["f"], chunk["u"], chunk["T"]
    keys, pos = chunk["rhs_keys"], chunk["rhs_pos"]
    solver = chunk["solver"] or cp.CLARABEL
    options = chunk["options"]
    X = np.zeros((keys.size, T, f))
    U = np.zeros((keys.size, T, u))
    cost = np.zeros(keys.size)
    eqres = np.zeros(keys.size)
    status = np.array(["optimal"] * keys.size, dtype=object)
    message = np.array([""] * keys.size, dtype=object)
    built: dict[bytes, tuple[Any, ...]] = {}  # structure -> (problem, z, b, w, E, H, free, kept, on)
    for k in range(chunk["A"].shape[0]):
        A, B, P, Q, W = chunk["A"][k], chunk["B"][k], chunk["P"][k], chunk["Q"][k], chunk["W"][k]
        fb, ub = chunk["fbits"][k], chunk["ubits"][k]
        # local problems that differ only in their l1 weights share one parametrized cvxpy problem
        structure = b"".join(a.tobytes() for a in (A, B, P, Q, fb, ub, W != 0))
        if structure not in built:
            built[structure] = _conic_problem(A, B, P, Q, W, fb, ub, T)
        problem, z, b, wpar, E, H, free, kept, on = built[structure]
        w = W.ravel()[free]
        if wpar is not None:
            wpar.value = w[on]
        for p in np.flatnonzero(keys == k):
            rhs = np.zeros(E.shape[0])
            row = np.searchsorted(kept, pos[p])
            if row >= kept.size or kept[row] != pos[p]:  # x_1[j] = 1 has no free entry
                status[p], message[p] = "infeasible", "the equation x_1[j] = 1 has no free entry"
                continue
            rhs[row] = 1.0
            b.value = rhs
            try:
                with warnings.catch_warnings():
                    warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
                    problem.solve(solver=solver, **options)
            except cp.error.SolverError as exc:
                status[p], message[p] = "solver_error", str(exc)
                continue
            except (TypeError, ValueError) as exc:
                status[p], message[p] = "bad_options", str(exc)
                continue
            status[p] = problem.status
            if z.value is None:
                continue
            zv = z.value
            y = np.zeros(T * (f + u))
            y[free] = zv
            y = y.reshape(T, f + u)
            X[p], U[p] = y[:, :f], y[:, f:]
            cost[p] = float(zv @ (H @ zv) + w @ np.abs(zv))
            scale = max(1.0, float((abs(E) @ np.abs(zv) + np.abs(rhs)).max(initial=0.0)))
            eqres[p] = float(np.abs(E @ zv - rhs).max(initial=0.0)) / scale
    return {"X": X, "U": U, "cost": cost, "eq_residual": eqres, "status": status, "message": message}


def _check_conic(results: list[dict[str, Any]], solver: str | None, tolerance: float) -> str:
    """The conic subproblems' overall status; raise or warn as the centralized cvxpy path does."""
    import cvxpy as cp

    name = solver or cp.CLARABEL
    status = np.concatenate([res["status"] for res in results]) if results else np.zeros(0, dtype=object)
    message = np.concatenate([res["message"] for res in results]) if results else np.zeros(0, dtype=object)
    residual = max((float(res["eq_residual"].max(initial=0.0)) for res in results), default=0.0)

    def first(*kinds: str) -> tuple[int, str] | None:
        hit = np.flatnonzero(np.isin(status, kinds))
        return (hit.size, f"{status[hit[0]]}{': ' + message[hit[0]] if message[hit[0]] else ''}") if hit.size else None

    if hit := first("bad_options"):
        raise InvalidValueError(f"bad solver or solver options for {name}: {hit[1].split(': ', 1)[-1]}")
    if hit := first(cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE, "infeasible"):
        raise InfeasibleError(
            f"the synthesis problem is infeasible ({hit[0]} column subproblem(s), {hit[1]} from {name}): relax "
            "the constraints (larger locality d, faster comm_speed, smaller act_delay, longer horizon)."
        )
    if hit := first(cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        raise UnboundedError(f"the synthesis problem is unbounded ({hit[1]} from {name} in a column subproblem).")
    if hit := first("solver_error"):
        raise SolverError(f"solver {name} failed on a column subproblem: {hit[1].split(': ', 1)[-1]}")
    bad = np.flatnonzero(~np.isin(status, [cp.OPTIMAL, cp.OPTIMAL_INACCURATE]))
    if bad.size:
        raise SolverError(
            f"{name} stopped with status {status[bad[0]]!r} on {bad.size} column subproblem(s) (for example an "
            "iteration or time limit); the result is not optimal. Raise the solver's limits or try another solver."
        )
    if np.any(status == cp.OPTIMAL_INACCURATE):
        warnings.warn(
            f"{name} returned an inaccurate solution (optimal_inaccurate) on some column subproblems; check the "
            "result or tighten the solver tolerances.",
            InaccurateSolutionWarning,
            stacklevel=3,
        )
        return "optimal_inaccurate"
    if residual > tolerance:
        warnings.warn(
            f"{name} reported optimal, but the achievability/structure equations of some column hold only to a "
            f"relative residual of {residual:.2e}; the problem may be nearly infeasible (try tighter solver "
            "tolerances or relaxed constraints).",
            InaccurateSolutionWarning,
            stacklevel=3,
        )
        return "optimal_inaccurate"
    return "optimal"


# -- no locality: every column shares one KKT matrix -------------------------------------
def _riccati_columns(A, B, Q, S, R, T: int, X1: np.ndarray):
    """All columns of the terminal-constrained finite-horizon LQR at once.

    ``min sum_{t=1}^T x'Qx + 2x'Su + u'Ru`` s.t. ``x_{t+1} = A x_t + B u_t``,
    ``x_1 = X1[:, j]``, ``x_{T+1} = 0``. The terminal constraint has the
    multiplier ``nu``: the cost-to-go is ``x'P x + 2 x'G nu + nu'H nu`` with
    ``P_{T+1} = 0, G_{T+1} = I, H_{T+1} = 0``, the control ``u = -K x - L nu``
    and ``nu = -H_1^{-1} G_1' x_1``. Returns ``(X, U, residual)`` with
    ``X (T+2, n, k)`` (``X[0] = 0``; ``X[T+1]``, the terminal state, ideally 0),
    ``U (T+1, m, k)`` (``U[0] = 0``) and the relative KKT residual (stationarity,
    dynamics and the terminal constraint), or ``None`` when a factorization fails.
    """
    n, m = B.shape
    k = X1.shape[1]
    Ps = np.zeros((T + 2, n, n))  # P_t (P_{T+1} = 0)
    Gs = np.empty((T + 2, n, n))  # G_t (G_{T+1} = I)
    Gs[T + 1] = np.eye(n)
    KL = np.empty((T + 1, m, 2 * n))  # [K_t, L_t]
    H = np.zeros((n, n))
    At, Bt, St = A.T, B.T, S.T
    rhs = np.empty((m, 2 * n))
    posv = lapack.dposv
    for t in range(T, 0, -1):
        P, G = Ps[t + 1], Gs[t + 1]
        PB = P @ B
        np.matmul(PB.T, A, out=rhs[:, :n])
        rhs[:, :n] += St
        BtG = np.matmul(Bt, G, out=rhs[:, n:])
        _, sol, info = posv(R + Bt @ PB, rhs)
        if info != 0:
            return None
        KL[t] = sol
        K, L = sol[:, :n], sol[:, n:]
        H -= BtG.T @ L
        Pn = Q + At @ (P @ A) - (S + At @ PB) @ K
        Ps[t] = 0.5 * (Pn + Pn.T)
        np.matmul((A - B @ K).T, G, out=Gs[t])
    H = 0.5 * (H + H.T)
    _, Nu, info = posv(-H, Gs[1].T @ X1)  # -H_1 is positive definite when x_{T+1} = 0 is reachable
    if info != 0:
        return None
    X = np.zeros((T + 2, n, k))
    U = np.zeros((T + 1, m, k))
    X[1] = X1
    for t in range(1, T + 1):
        np.matmul(KL[t], np.concatenate([X[t], Nu]), out=U[t])
        np.negative(U[t], out=U[t])
        np.matmul(A, X[t], out=X[t + 1])
        X[t + 1] += B @ U[t]
    # KKT residuals with the multipliers mu_t = P_{t+1} x_{t+1} + G_{t+1} nu of x_{t+1} = A x_t + B u_t
    Xt, Ut = X[1 : T + 1], U[1:]
    mu = Ps[2:] @ X[2:] + Gs[2:] @ Nu  # mu_1..mu_T
    ru = R @ Ut + St @ Xt + Bt @ mu
    rx = Q @ Xt[1:] + S @ Ut[1:] + At @ mu[1:] - mu[:-1]
    big = max(1.0, float(np.abs(Xt).max()), float(np.abs(Ut).max()))
    size = big * (1.0 + max(float(np.abs(Q).max()), float(np.abs(R).max())))
    worst = max(float(np.abs(X[T + 1]).max()) / big, float(np.abs(ru).max()) / size,
                float(np.abs(rx).max()) / size if T > 1 else 0.0)
    return X, U, worst


def solve_shared_columns(
    system: Any, horizon: int, plan: ColumnPlan, *, tol: float = 1e-10
) -> tuple[dict[str, Any], float, dict[str, Any]] | None:
    """The decomposed problem without locality: one Riccati recursion for many columns.

    Without locality every column's footprint is the whole network, so all
    columns share one KKT matrix up to the positive factor ``s_j``, which does
    not change the minimizer; only the right-hand side ``x_1 = e_j`` differs.
    Columns whose weight vectors (over the objective terms) are proportional
    share one backward Riccati recursion (:func:`_riccati_columns`, ``O(T (n+m)^3)``)
    and a forward pass with all their right-hand sides at once.

    Returns ``(maps, objective, info)`` with dense maps, or ``None`` when this
    path does not apply or cannot certify its answer (a column with zero weight,
    a singular ``D12' D12 + B' P B``, an ill-conditioned terminal constraint, a
    KKT residual above ``tol``); the caller then uses a general path, which
    also decides infeasibility.
    """
    if plan.locality or plan.masks or plan.conic:
        return None
    T = horizon
    n, m = system.n_states, system.n_inputs
    if n > SHARED_MAX_STATES:
        return None
    scales = plan.scales  # (terms, n)
    c = scales.sum(axis=0)
    if not np.all(c > 0) or not np.all(np.isfinite(c)):
        return None
    A, B = system.dense("A"), system.dense("B2")
    dense = [tuple(g.toarray() if sp.issparse(g) else g for g in gram) for gram in plan.grams]
    if scales.shape[0] == 1:
        groups = [(np.arange(n), np.ones(1))]
    else:
        v = scales / c
        _, first, inverse = np.unique(v.T, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
        groups = [(np.flatnonzero(inverse == g), v[:, j]) for g, j in enumerate(first)]
    X = U = None
    worst = 0.0
    objective = plan.constant
    eye = np.eye(n)
    for cols, weights in groups:
        Q, S, R = (sum(w * g[i] for w, g in zip(weights, dense)) for i in range(3))
        full = cols.size == n
        out = _riccati_columns(A, B, Q, S, R, T, eye if full else eye[:, cols])
        if out is None or not np.isfinite(out[2]) or out[2] > tol:
            return None
        Xg, Ug, res = out
        worst = max(worst, res)
        if full:
            X, U = Xg[: T + 1], Ug
        else:
            if X is None:
                X, U = np.zeros((T + 1, n, n)), np.zeros((T + 1, m, n))
            X[:, :, cols], U[:, :, cols] = Xg[: T + 1], Ug
        Xt, Ut = Xg[1 : T + 1], Ug[1:]
        per_column = np.sum(Xt * (Q @ Xt + 2.0 * (S @ Ut)), axis=(0, 1)) + np.sum(Ut * (R @ Ut), axis=(0, 1))
        objective += float(c[cols] @ per_column)
    info = {
        "decomposition": "columns",
        "n_columns": n,
        "n_shapes": 1,
        "n_distinct_subproblems": len(groups),
        "n_distinct_solutions": n,
        "max_footprint": n,
        "equation_residual": 0.0,
        "kkt_residual": worst,
    }
    return {"x": X, "u": U}, objective, info


# -- the whole decomposition ---------------------------------------------------------------
def _unique_rows(data: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(first, inverse)`` of the distinct rows (bitwise), hashing rows before the exact check."""
    data = np.ascontiguousarray(data)
    if data.shape[0] <= 1:
        return np.arange(data.shape[0]), np.zeros(data.shape[0], dtype=np.int64)
    words = data.view(np.uint64).reshape(data.shape[0], -1) if data.dtype.itemsize == 8 else None
    if words is not None:
        mult = np.random.default_rng(12345).integers(1, 2**63, size=words.shape[1], dtype=np.uint64) | np.uint64(1)
        with np.errstate(over="ignore"):
            h = (words * mult).sum(axis=1, dtype=np.uint64) ^ (words[:, ::-1] * mult).sum(axis=1, dtype=np.uint64)
        _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
        inverse = inverse.ravel()
        if np.array_equal(words, words[first[inverse]]):  # no collision: the hash classes are exact
            return first, inverse
    view = data.view(np.dtype((np.void, data.dtype.itemsize * data.shape[1]))).ravel()
    _, first, inverse = np.unique(view, return_index=True, return_inverse=True)
    return first, inverse.ravel()


_LOCAL = ("A", "B", "P", "fbits", "ubits", "Q")
_GATHER: dict[str, Any] = {}  # the running gathering's inputs (forked workers inherit them)

#: Gather in forked worker processes (``executor="processes"``) from this many columns on.
PARALLEL_GATHER_MIN_COLUMNS = 20_000


def _gather_block(task: tuple[int, int]) -> dict[str, Any]:
    """Local data of one block of columns of one shape, reduced to its distinct problems."""
    ctx = _GATHER
    gi, c0 = task
    f, u, r = ctx["shapes"][gi]
    n = ctx["n"]
    J = ctx["members"][gi][c0 : c0 + ctx["block"]]
    Fidx, fbits = _column_entries(ctx["Fb"], J, f)
    Uidx, ubits = _column_entries(ctx["Ub"], J, u)
    Ridx, _ = _column_entries(ctx["Rpat"], J, r)
    Aloc = ctx["lookA"](Ridx[:, :, None], Fidx[:, None, :])
    Bloc = ctx["lookB"](Ridx[:, :, None], Uidx[:, None, :])
    P = _positions(Ridx, Fidx, n)
    jpos = _positions(Ridx, J[:, None].astype(np.int64), n)[:, 0]
    Q = np.zeros((J.size, f + u, f + u))
    for term, (gxx, gxu, guu) in enumerate(ctx["looks"]):
        s = ctx["scales"][term][J][:, None, None]
        Q[:, :f, :f] += s * gxx(Fidx[:, :, None], Fidx[:, None, :])
        xu = s * gxu(Fidx[:, :, None], Uidx[:, None, :])
        Q[:, :f, f:] += xu
        Q[:, f:, :f] += np.transpose(xu, (0, 2, 1))
        Q[:, f:, f:] += s * guu(Uidx[:, :, None], Uidx[:, None, :])
    parts = [Aloc.reshape(J.size, -1), Bloc.reshape(J.size, -1), P.astype(np.float64),
             fbits.view(np.float64), ubits.view(np.float64), Q.reshape(J.size, -1)]
    names, values = list(_LOCAL), [Aloc, Bloc, P, fbits, ubits, Q]
    if ctx["l1"]:
        W = _l1_weights(ctx, J, Fidx, Uidx, fbits, ubits)
        parts.append(W.reshape(J.size, -1))
        names.append("W")
        values.append(W)
    key = np.concatenate(parts, axis=1)
    first, inverse = _unique_rows(key)
    local = dict(zip(names, values))
    return {"J": J, "shape": (f, u, r), "key": key[first], "inverse": inverse, "jpos": jpos,
            **{name: value[first] for name, value in local.items()}}


def _l1_weights(ctx: dict[str, Any], J: np.ndarray, Fidx: np.ndarray, Uidx: np.ndarray, fbits: np.ndarray,
                ubits: np.ndarray) -> np.ndarray:
    """``(len(J), T, f+u)``: the l1 weight of each local entry (zero where it is not free), normalized."""
    T = ctx["T"]
    f, u = Fidx.shape[1], Uidx.shape[1]
    W = np.zeros((J.size, T, f + u))
    for alpha, name, weight in ctx["l1"]:
        rows, sl = (Fidx, slice(0, f)) if name == "x" else (Uidx, slice(f, f + u))
        if weight.ndim == 0:
            W[:, :, sl] += alpha * float(weight)
            continue
        full = np.broadcast_to(weight, (T + 1, ctx["n" if name == "x" else "m"], ctx["n"]))[1:]
        # full[t, rows[c, k], J[c]] -> (T, len(J), k): a gather from the (possibly broadcast) weight
        W[:, :, sl] += alpha * np.transpose(full[:, rows, J[:, None]], (1, 0, 2))
    tt = np.arange(T)
    free = np.concatenate([(fbits[:, None, :] >> tt[None, :, None]) & 1, (ubits[:, None, :] >> tt[None, :, None]) & 1],
                          axis=2)
    # a column's minimizer is unchanged when its whole objective is scaled: the same factor as its H2 terms
    return W * free / ctx["norm"][J][:, None, None]


def _map_gather(tasks: list[tuple[int, int]], executor: Any) -> list[dict[str, Any]]:
    """:func:`_gather_block` over ``tasks``, in order.

    With a :class:`~slspy.synthesis.sls.executors.ProcessExecutor` and a
    large network, the blocks are split among forked workers, which inherit
    the inputs instead of receiving them pickled; they run the same numpy
    code (no BLAS), so the result is the same bit for bit.
    """
    import multiprocessing as mp

    from slspy.synthesis.sls.executors import ProcessExecutor

    workers = getattr(executor, "workers", 1)
    parallel = (
        isinstance(executor, ProcessExecutor) and workers > 1 and len(tasks) > 1
        and _GATHER["n"] >= PARALLEL_GATHER_MIN_COLUMNS and "fork" in mp.get_all_start_methods()
    )
    if not parallel:
        return [_gather_block(task) for task in tasks]
    with mp.get_context("fork").Pool(min(workers, len(tasks))) as pool:
        return pool.map(_gather_block, tasks, chunksize=1)


def _assemble(bits_mat: sp.csc_array, values: np.ndarray, pair_of_col: np.ndarray, nrows: int, T: int,
              dense: bool):
    """The map with ``tap[tau][i, j] = values[pair_of_col[j], tau - 1, k]`` on the support of ``bits_mat``.

    ``k`` is the position of row ``i`` among column ``j``'s entries. The
    entries are put in row-major (CSR) order once; each tap is then gathered
    straight into its final CSR arrays (int32 indices when they fit; no
    ``(T, nnz)`` intermediate, no per-tap format conversion), as a dense
    ``(T+1, nrows, n)`` array or a :class:`~slspy.controllers.sls.SparseFIRMap`.
    """
    n = bits_mat.shape[1]
    nnz = bits_mat.nnz
    counts = np.diff(bits_mat.indptr)
    kmax = values.shape[2]
    small = max(nnz, nrows + 1, n + 1, values.shape[0] * kmax) < 2**31 - 1
    itype = np.int32 if small else np.int64
    # entry e (in bits_mat's column order) -> its value's index in values[:, t, :].ravel()
    within = np.arange(nnz, dtype=itype) - np.repeat(bits_mat.indptr[:-1].astype(itype), counts)
    local = pair_of_col.astype(itype)[np.repeat(np.arange(n, dtype=itype), counts)] * kmax + within
    del within
    # the CSR order of the entries: transpose a matrix whose values are the entry numbers (linear time)
    order = sp.csc_array((np.arange(nnz, dtype=itype), bits_mat.indices, bits_mat.indptr), shape=(nrows, n)).tocsr()
    perm = order.data
    cols_csr = order.indices.astype(itype, copy=False)
    rows_csr = np.repeat(np.arange(nrows, dtype=itype), np.diff(order.indptr))
    bits_csr = bits_mat.data[perm]
    local = local[perm]
    del order, perm
    buf = np.empty(nnz, dtype=bits_csr.dtype)
    if dense:
        out = np.zeros((T + 1, nrows, n))
    else:
        taps = [sp.csr_array((nrows, n))]
    for t in range(T):
        np.right_shift(bits_csr, t, out=buf)
        np.bitwise_and(buf, 1, out=buf)
        sel = np.flatnonzero(buf)
        data = np.ascontiguousarray(values[:, t, :]).reshape(-1)[local[sel]]
        if dense:
            out[t + 1, rows_csr[sel], cols_csr[sel]] = data
            continue
        indptr = np.zeros(nrows + 1, dtype=itype)
        np.cumsum(np.bincount(rows_csr[sel], minlength=nrows), out=indptr[1:])
        taps.append(sp.csr_array((data, cols_csr[sel], indptr), shape=(nrows, n)))
        del data, sel
    return out if dense else SparseFIRMap(taps)


def solve_columns(
    system: Any,
    horizon: int,
    plan: ColumnPlan,
    *,
    executor: Any,
    progress: bool = False,
    chunk_size: int = 64,
    block_columns: int = 8192,
    dense_maps: bool | None = None,
    solver: str | None = None,
    solver_options: dict[str, Any] | None = None,
    equality_tolerance: float = 1e-6,
) -> tuple[dict[str, Any], float, dict[str, Any]]:
    """Solve the decomposed problem; return ``(maps, objective, info)``.

    A quadratic plan's subproblems are banded KKT systems
    (:func:`solve_local_chunk`); a conic plan's (:attr:`ColumnPlan.conic`, an
    :class:`~slspy.ElementwiseL1` term) are small cvxpy problems solved with
    ``solver`` (default Clarabel) and ``solver_options``
    (:func:`solve_conic_chunk`); their statuses are checked as on the
    centralized cvxpy path, and ``info["status"]`` is ``"optimal"`` or
    ``"optimal_inaccurate"`` (an equation residual above ``equality_tolerance``
    also counts as inaccurate, with an :class:`~slspy.InaccurateSolutionWarning`).

    ``maps["x"]``/``maps["u"]`` are dense ``(T+1, rows, n)`` arrays when
    ``dense_maps`` (default: ``n <= DENSE_MAPS_MAX_STATES``), else
    :class:`~slspy.controllers.sls.SparseFIRMap`. Columns are processed in
    blocks of ``block_columns`` so that the temporary local data stay small;
    ``chunk_size`` distinct subproblems form one unit of work for the executor.
    """
    T = horizon
    n, m = system.n_states, system.n_inputs
    px, pu = _patterns(system, T, plan)
    Fb = _bits(px, (n, n))
    Ub = _bits(pu, (m, n))
    A, B2 = _csr(system.A), _csr(system.B2)
    Fpat = sp.csc_array(Fb != 0, dtype=float)
    Upat = sp.csc_array(Ub != 0, dtype=float)
    Rpat = sp.csc_array(
        Fpat + (abs(A) @ Fpat) + (abs(B2) @ Upat) + sp.identity(n, format="csc"), dtype=float
    )
    Rpat.sum_duplicates()
    Rpat.sort_indices()
    del Fpat, Upat
    lookA, lookB = _Lookup(A), _Lookup(B2)
    looks = [(_Lookup(g1), _Lookup(g2), _Lookup(g3)) for g1, g2, g3 in plan.grams]
    fcount, ucount, rcount = np.diff(Fb.indptr), np.diff(Ub.indptr), np.diff(Rpat.indptr)
    shapes = np.stack([fcount, ucount, rcount], axis=1)
    shape_keys, shape_inv = np.unique(shapes, axis=0, return_inverse=True)
    shape_inv = shape_inv.ravel()

    # 1. distinct local problems (hash of the local data) and distinct right-hand sides
    members = [np.flatnonzero(shape_inv == gi) for gi in range(len(shape_keys))]
    tasks = [(gi, c0) for gi in range(len(shape_keys)) for c0 in range(0, members[gi].size, block_columns)]
    # a column's minimizer does not change when its weights are scaled: normalize them (sum 1 over the
    # terms), so that columns that differ only by s_j share the local problem; the cost is scaled back
    weight = plan.scales.sum(axis=0)
    weight = np.where(weight > 0, weight, 1.0)
    _GATHER.update(Fb=Fb, Ub=Ub, Rpat=Rpat, lookA=lookA, lookB=lookB, looks=looks, scales=plan.scales / weight,
                   shapes=[tuple(int(v) for v in key) for key in shape_keys], members=members,
                   block=block_columns, n=n, m=m, T=T, l1=plan.l1, norm=weight)
    local_names = (*_LOCAL, "W") if plan.conic else _LOCAL
    try:
        gathered = _map_gather(tasks, executor)
    finally:
        _GATHER.clear()
    mat_ids: dict[bytes, int] = {}
    mats: list[dict[str, Any]] = []
    pair_ids: dict[tuple[int, int], int] = {}
    pairs: list[tuple[int, int]] = []
    pair_of_col = np.empty(n, dtype=np.int64)
    for block in gathered:  # in task order: the numbering does not depend on the executor
        f, u, r = block["shape"]
        local_ids = np.empty(block["key"].shape[0], dtype=np.int64)
        for i in range(local_ids.size):
            kb = bytes(np.array([f, u, r], dtype=np.int64)) + block["key"][i].tobytes()
            mid = mat_ids.get(kb)
            if mid is None:
                mid = mat_ids[kb] = len(mats)
                mats.append({"shape": (f, u, r), **{name: block[name][i] for name in local_names}})
            local_ids[i] = mid
        jpos = block["jpos"]
        mid_col = local_ids[block["inverse"]]
        code = mid_col * (n + 1) + jpos
        ufirst, uinv = np.unique(code, return_index=True, return_inverse=True)[1:]
        pid_local = np.empty(ufirst.size, dtype=np.int64)
        for i, row in enumerate(ufirst):
            pk = (int(mid_col[row]), int(jpos[row]))
            pid = pair_ids.get(pk)
            if pid is None:
                pid = pair_ids[pk] = len(pairs)
                pairs.append(pk)
            pid_local[i] = pid
        pair_of_col[block["J"]] = pid_local[uinv.ravel()]
    del gathered

    # 2. chunks of distinct problems of one shape (each with all its right-hand sides)
    pair_arr = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    by_shape: dict[tuple[int, int, int], list[int]] = {}
    for mid, mat in enumerate(mats):
        by_shape.setdefault(mat["shape"], []).append(mid)
    chunks, chunk_pairs = [], []
    for (f, u, r), mids in by_shape.items():
        for c0 in range(0, len(mids), chunk_size):
            sel = mids[c0 : c0 + chunk_size]
            local = {mid: i for i, mid in enumerate(sel)}
            in_chunk = np.flatnonzero(np.isin(pair_arr[:, 0], sel))
            chunks.append({
                "f": f, "u": u, "r": r, "T": T,
                **{name: np.stack([mats[mid][name] for mid in sel]) for name in local_names},
                "rhs_keys": np.array([local[int(k)] for k in pair_arr[in_chunk, 0]], dtype=np.int64),
                "rhs_pos": pair_arr[in_chunk, 1],
            })
            if plan.conic:
                chunks[-1].update(solver=solver, options=dict(solver_options or {}))
            chunk_pairs.append(in_chunk)
    logger.info("column decomposition: %d columns, %d shapes, %d distinct local problems, %d chunks",
                n, len(shape_keys), len(mats), len(chunks))
    results = executor.map(solve_conic_chunk if plan.conic else solve_local_chunk, chunks, progress=progress)
    status = _check_conic(results, solver, equality_tolerance) if plan.conic else "optimal"

    # every distinct solution, zero-padded to the largest footprint: (pairs, T, f_max) and (pairs, T, u_max)
    fmax = int(shape_keys[:, 0].max()) if n else 0
    umax = int(shape_keys[:, 1].max()) if n else 0
    pair_x = np.zeros((len(pairs), T, fmax))
    pair_u = np.zeros((len(pairs), T, umax))
    pair_cost = np.zeros(len(pairs))
    worst = 0.0
    for in_chunk, res in zip(chunk_pairs, results):
        pair_x[in_chunk, :, : res["X"].shape[2]] = res["X"]
        pair_u[in_chunk, :, : res["U"].shape[2]] = res["U"]
        pair_cost[in_chunk] = res["cost"]
        if res["eq_residual"].size:
            worst = max(worst, float(res["eq_residual"].max()))
    del results, chunks
    if worst > 1e-9 and not plan.conic:
        raise InfeasibleError(
            f"the achievability/locality equations of some column have no solution (residual {worst:.2e}): "
            "relax the locality (larger d), speed up communication or lengthen the horizon."
        )
    objective = plan.constant + float(weight @ pair_cost[pair_of_col])

    # 3. the maps, tap by tap, gathered straight from the distinct solutions
    if dense_maps is None:
        dense_maps = n <= DENSE_MAPS_MAX_STATES
    jobs = {"x": (Fb, pair_x, pair_of_col, n, T, dense_maps), "u": (Ub, pair_u, pair_of_col, m, T, dense_maps)}
    if getattr(executor, "workers", 1) > 1 and n >= PARALLEL_GATHER_MIN_COLUMNS:
        # numpy's gathers release the GIL: build Phi_x and Phi_u side by side (the same operations)
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(2) as pool:
            futures = {name: pool.submit(_assemble, *args) for name, args in jobs.items()}
            maps: dict[str, Any] = {name: future.result() for name, future in futures.items()}
    else:
        maps = {name: _assemble(*args) for name, args in jobs.items()}
    del jobs
    info = {
        "decomposition": "columns",
        "n_columns": n,
        "n_shapes": int(len(shape_keys)),
        "n_distinct_subproblems": len(mats),
        "n_distinct_solutions": len(pairs),
        "max_footprint": int(fcount.max()) if n else 0,
        "equation_residual": worst,
        "status": status,
    }
    return maps, objective, info


def require(plan: ColumnPlan | str) -> ColumnPlan:
    """``plan`` itself, or :class:`~slspy.NotSupportedError` naming why it does not decompose."""
    if isinstance(plan, str):
        raise NotSupportedError(f"decomposition=True, but the problem is not column-separable: {plan}.")
    return plan
