"""Distributed and localized SLS-MPC (DLMPC) by ADMM.

Amo Alonso & Matni, "Distributed and localized closed-loop model predictive
control via system level synthesis" (CDC 2020; IEEE TCNS 2022). At each step
the localized SLS-MPC problem

    minimize    sum_{k=0}^{T-1} ||Q_sqrt x(k)||^2 + sum_{k=0}^{T-2} ||R_sqrt u(k)||^2
    subject to  x(k) = Phi_x[k+1] x0,  u(k) = Phi_u[k+1] x0,
                Phi_x[1] = I,  Phi_x[k+1] = A Phi_x[k] + B2 Phi_u[k]    (k = 1..T-1),
                supp Phi_x[k] in M,  supp Phi_u[k] in M_u                (locality),
                lower_x <= K_x x(k) <= upper_x  (k = 1..T-1),
                lower_u <= K_u u(k) <= upper_u  (k = 0..T-2),

with ``M = (I | (A != 0))^(d-1)`` (boolean power; equal to ``(A != 0)^(d-1)``
whenever ``A`` has a nonzero diagonal, as in every toolbox example) and
``M_u = (|B2|' M != 0)``, is solved by consensus ADMM between

* **row agents** (the cost and constraint rows). Every row of ``Q_sqrt``,
  ``R_sqrt``, ``K_x`` and ``K_u`` touches a few states (or inputs) of one time
  step; the terms with the same support form one agent (a term whose support
  lies inside a larger agent's is absorbed into it, up to three constraint
  rows per agent), which holds its own copy of the rows of ``Phi`` it touches.
  Its update, ``argmin f_a(Phi_a x0) + rho/2 ||Phi_a - Psi_a + Lambda_a||^2``,
  moves every row ``i`` only along ``x0`` restricted to the row's locality,
  ``phi_i = v_i + alpha_i x0|L_i``, so it is a QP in ``|support|`` scalars:
  a clip in closed form for single-row agents ("explicit DLMPC", box
  constraints) and an exact active-set enumeration (at most ``3^3`` systems,
  batched) for coupled rows;
* **column agents** (the achievability equations of one column of
  ``Phi``, on its locality footprint): the update is the weighted projection
  of the copies' average onto the affine set, precomputed once per column as a
  null-space basis; columns with identical local data share one basis and are
  projected by one matrix product.

Every subproblem has the size of a locality footprint (independent of the
network size); both phases are batched numpy operations over groups of equal
size and run on slspy's executors by chunks (serial, processes, Dask) with
bit-identical results.

Robust DLMPC (``DLMPCSolver(..., disturbance=...)``, polytopic or locally
bounded) is :class:`slspy.mpc.dlmpc_robust.RobustDLMPCSolver`, built on the
same agents, column projections and ADMM loop.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_flag, as_matrix, check_memory, check_numeric, readonly
from slspy.exceptions import (
    DimensionError,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
    NotSupportedError,
)
from slspy.mpc.formulation import same_pattern
from slspy.synthesis.core.executors import make_executor, single_threaded

__all__ = ["DLMPCSolver", "DLMPCStep"]

_RHO_FIRST, _RHO_EVERY, _RHO_GROWTH = 10, 5, 1.2  # penalty updates at iterations 10, 15, 20, 25, 30, 36, ...
_RHO_TRIGGER = 2.0  # update rho when the relative residuals differ by more than this factor
# rho stays within [1e-6, 1e6] (OSQP's range; the iterations run on x0 / scale, so absolute bounds fit every
# plant) or the user's rho0 if outside: on an infeasible step the updates would otherwise double it for ever,
# until it overflows and the warm start becomes NaN
_RHO_MIN, _RHO_MAX = 1e-6, 1e6
_MAX_AGENT_CONSTRAINTS = 3  # coupled rows per agent solved by active-set enumeration (3^r systems)


@dataclass(frozen=True)
class DLMPCStep:
    """One DLMPC solve.

    Attributes
    ----------
    x_pred : ndarray, shape (T, n)
        Predicted states ``x(0..T-1)`` (``x_pred[0]`` is the measured state), from
        the column variable ``Psi``, which satisfies the dynamics exactly.
    u_pred : ndarray, shape (T-1, m)
        Predicted inputs ``u(0..T-2)``; the controller applies ``u_pred[0]``.
    objective_value : float
        The cost of ``(x_pred, u_pred)``.
    iterations : int
        ADMM iterations of this solve.
    primal_residual, dual_residual : float
        ``||Phi - Psi||`` and ``rho ||Psi^k - Psi^{k-1}||`` (Frobenius, over the
        row agents' copies) at the last iteration.
    status : str
        ``"optimal"`` (stopping rule met) or ``"max_iterations"``.
    solve_time : float
        Wall time of the solve, seconds.
    rho : float
        The penalty at the end (changes with ``adaptive_rho``).
    constraint_violation : float
        Largest violation of the state/input constraints by ``(x_pred, u_pred)``
        (the row variables satisfy them exactly; ``Psi`` up to the residual).
    input_correction : float
        How far (largest entry) the predicted inputs were moved onto the hard
        input set ``lower <= K_u u <= upper``. ``Psi``'s inputs may exceed a bound
        by the ADMM tolerance ``tolerance (1 + |bound|)`` when the stopping rule
        holds; an ``"optimal"`` step's inputs are then projected onto the set
        (entry-wise clipping for rows on one input, a small QP otherwise) and
        ``x_pred`` is re-simulated from them, so that no input of an
        ``"optimal"`` step violates a hard bound. 0 when nothing was moved (and
        always for a ``"max_iterations"`` step, whose violation is
        ``constraint_violation``).
    """

    x_pred: np.ndarray
    u_pred: np.ndarray
    objective_value: float
    iterations: int
    primal_residual: float
    dual_residual: float
    status: str
    solve_time: float
    rho: float = 1.0
    constraint_violation: float = 0.0
    input_correction: float = 0.0

    def __post_init__(self) -> None:
        if self.status not in ("optimal", "max_iterations"):
            raise InvalidValueError(f"status must be 'optimal' or 'max_iterations'; got {self.status!r}.")
        readonly(self.x_pred)
        readonly(self.u_pred)

    @property
    def u(self) -> np.ndarray:
        """The input to apply, ``u_pred[0]``."""
        return self.u_pred[0]


# --------------------------------------------------------------------------- validation


def _as_int(value: Any, name: str, *, minimum: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise InvalidTypeError(f"{name} must be an int >= {minimum}; got {value!r} ({type(value).__name__}).")
    if value < minimum:
        raise InvalidValueError(f"{name} must be >= {minimum}; got {value}.")
    return int(value)


def _as_positive(value: Any, name: str) -> float:
    check_numeric(value, name, what="a positive number")
    if np.ndim(value) != 0:
        raise InvalidTypeError(f"{name} must be a positive number; got an array of shape {np.shape(value)}.")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise InvalidValueError(f"{name} must be a finite positive number; got {value}.")
    return value


def check_options(**options: Any) -> dict[str, Any]:
    """The ADMM options among ``rho``, ``adaptive_rho``, ``tolerance``, ``max_iterations``, ``chunk_size``,
    ``relaxation`` and ``executor``, validated (typed errors naming the option) and normalized.

    :class:`~slspy.mpc.SLSMPC` calls it when it is built, so a bad option is refused there and not on the
    first solve. ``executor`` is checked by building it (no worker starts before the first solve).
    """
    checks = {
        "rho": lambda v: _as_positive(v, "rho"),
        "adaptive_rho": lambda v: as_flag(v, "adaptive_rho"),
        "tolerance": lambda v: _as_positive(v, "tolerance"),
        "max_iterations": lambda v: _as_int(v, "max_iterations", minimum=1),
        "chunk_size": lambda v: _as_int(v, "chunk_size", minimum=1),
        "relaxation": _as_relaxation,
        "executor": lambda v: (make_executor(v), v)[1],
    }
    unknown = sorted(set(options) - set(checks))
    if unknown:
        raise InvalidValueError(f"unknown ADMM options {unknown}; the options are {tuple(checks)}.")
    return {key: checks[key](value) for key, value in options.items()}


def _as_relaxation(value: Any) -> float:
    value = _as_positive(value, "relaxation")
    if not value < 2.0:
        raise InvalidValueError(f"relaxation must lie in (0, 2); got {value}.")
    return value


def _as_bounds(value: Any, name: str, size: int, default: float) -> np.ndarray:
    if value is None:
        return np.full(size, default)
    check_numeric(value, name, what="a vector of numbers (+-inf allowed)")
    arr = np.array(value, dtype=float).reshape(-1) if np.ndim(value) else np.full(size, float(value))
    if arr.shape != (size,):
        raise DimensionError(f"{name} must have {size} entries (one per constraint row); got shape {arr.shape}.")
    if np.isnan(arr).any():
        raise InvalidValueError(f"{name} contains NaN; use -inf / +inf for a missing bound.")
    return arr


def _as_constraint_matrix(K: Any, name: str, cols: int) -> sp.csr_array:
    if K is None:
        return sp.csr_array((0, cols))
    if not sp.issparse(K) and np.size(K) == 0:
        return sp.csr_array((0, cols))
    K = as_matrix(K, name, allow_sparse=True)
    if K.shape[1] != cols:
        raise DimensionError(f"{name} must have {cols} columns; got shape {K.shape}.")
    return sp.csr_array(K)


# --------------------------------------------------------------------------- row agents


class _AgentSet:
    """The row agents of one signal (states or inputs) at one time step (the same at every step)."""

    def __init__(self, dim: int, cost: sp.csr_array, K: sp.csr_array, lower: np.ndarray, upper: np.ndarray,
                 what: str, max_constraints: int = _MAX_AGENT_CONSTRAINTS) -> None:
        terms = []  # (support, kind, coefficients, lower, upper)
        cost = sp.csr_array(cost, copy=True)  # a copy: the caller's weight is neither tidied nor required writable
        cost.eliminate_zeros()
        for r in range(cost.shape[0]):
            lo_, hi_ = cost.indptr[r], cost.indptr[r + 1]
            if hi_ > lo_:
                terms.append((tuple(cost.indices[lo_:hi_]), 0, cost.data[lo_:hi_], 0.0, 0.0))
        K = sp.csr_array(K, copy=True)
        K.eliminate_zeros()
        for r in range(K.shape[0]):
            if lower[r] == -np.inf and upper[r] == np.inf:
                continue
            if lower[r] > upper[r]:
                raise InfeasibleError(f"{what} constraint row {r} has lower {lower[r]} > upper {upper[r]}.")
            lo_, hi_ = K.indptr[r], K.indptr[r + 1]
            if hi_ == lo_:
                if not lower[r] <= 0.0 <= upper[r]:
                    raise InfeasibleError(f"{what} constraint row {r} is zero and its bounds exclude 0.")
                continue
            order = np.argsort(K.indices[lo_:hi_])
            terms.append((tuple(K.indices[lo_:hi_][order]), 1, K.data[lo_:hi_][order], lower[r], upper[r]))
        terms.sort(key=lambda t: -len(t[0]))  # stable: large supports first, so smaller ones can join them
        supports: list[tuple[int, ...]] = []
        members: list[list[int]] = []
        n_cons: list[int] = []
        by_support: dict[tuple[int, ...], int] = {}
        by_row: dict[int, list[int]] = {}
        for t, (support, kind, _, _, _) in enumerate(terms):
            a = by_support.get(support)
            if a is None:
                wanted = set(support)
                for b in by_row.get(support[0], ()):
                    if wanted.issubset(supports[b]) and (kind == 0 or n_cons[b] < max_constraints):
                        a = b
                        break
            if a is None or (kind == 1 and n_cons[a] >= max_constraints):
                a = len(supports)
                supports.append(support)
                members.append([])
                n_cons.append(0)
                by_support.setdefault(support, a)
                for i in support:
                    by_row.setdefault(i, []).append(a)
            members[a].append(t)
            n_cons[a] += kind
        covered = np.zeros(dim, dtype=bool)
        for s in supports:
            covered[list(s)] = True
        for i in np.flatnonzero(~covered):  # rows in no term: a zero-cost agent keeps them in the consensus
            supports.append((int(i),))
            members.append([])
            n_cons.append(0)
        self.supports = supports
        self.P: list[np.ndarray] = []
        self.G: list[np.ndarray] = []
        self.lo: list[np.ndarray] = []
        self.hi: list[np.ndarray] = []
        for s, mem in zip(supports, members):
            pos = {i: k for k, i in enumerate(s)}
            P = np.zeros((len(s), len(s)))
            G, lo, hi = [], [], []
            for t in mem:
                support, kind, coef, l_, u_ = terms[t]
                vec = np.zeros(len(s))
                vec[[pos[i] for i in support]] = coef
                if kind == 0:
                    P += np.outer(vec, vec)
                else:
                    G.append(vec)
                    lo.append(l_)
                    hi.append(u_)
            self.P.append(P)
            self.G.append(np.array(G).reshape(len(G), len(s)))
            self.lo.append(np.array(lo, dtype=float))
            self.hi.append(np.array(hi, dtype=float))
        self.count = np.zeros(dim, dtype=np.int64)  # agents per row
        for s in supports:
            self.count[list(s)] += 1


def _segment_sum(static: dict, values: np.ndarray) -> np.ndarray:
    """Sum of ``values`` over every agent row's copies (contiguous segments)."""
    if static["starts"] is not None:  # every agent row has copies
        return np.add.reduceat(values, static["starts"]) if values.size else np.zeros(static["n_rows"])
    return np.bincount(static["seg"], weights=values, minlength=static["n_rows"])


def _row_chunk(item: tuple) -> np.ndarray:
    """Row phase on one chunk of agents: the new copies ``Phi_a`` from ``V = Psi_a - Lambda_a``.

    ``item = (static, V, xc, c, rho, scale)``; ``xc`` holds ``x0[j] / scale`` for every copy entry, ``c`` the
    squared norm of ``x0 / scale`` on every agent row's locality; the bounds are divided by ``scale``.
    """
    static, V, xc, c, rho, scale = item
    seg, n_rows, starts = static["seg"], static["n_rows"], static["starts"]
    sv = _segment_sum(static, V * xc)
    alpha = np.zeros(n_rows)
    idx = static["scalar_rows"]
    if idx.size:
        p, lo, hi = static["scalar_p"], static["scalar_lo"] / scale, static["scalar_hi"] / scale
        svs, cs = sv[idx], c[idx]
        a = -2.0 * p * svs / (2.0 * p * cs + rho)
        s = svs + cs * a
        safe = np.where(cs > 0, cs, 1.0)
        a = np.where(s > hi, (hi - svs) / safe, np.where(s < lo, (lo - svs) / safe, a))
        alpha[idx] = np.where(cs > 0, a, 0.0)
    for group in static["groups"]:
        gi = group["rows"]
        alpha[gi] = _solve_group(sv[gi], c[gi], group, rho, scale)
    spread = np.repeat(alpha, static["lengths"]) if starts is not None else alpha[seg]
    spread *= xc
    spread += V
    return spread


def _row_static(agent_sets: tuple, agents: list, local: np.ndarray, n_rows: int, copies: tuple[int, int]) -> dict:
    """The static data of the row phase on the agents ``agents`` (``(kind, agent, time)``) of one chunk.

    ``local`` is the agent row (numbered from 0 in this chunk) of every copy entry, ``copies`` the range of
    the chunk's copies in the copy vector.
    """
    scal_rows, scal_p, scal_lo, scal_hi = [], [], [], []
    groups: dict[tuple[int, int], dict[str, list]] = {}
    row = 0
    for kind, a, _k in agents:
        aset = agent_sets[kind]
        s = aset.supports[a]
        P, G, lo, hi = aset.P[a], aset.G[a], aset.lo[a], aset.hi[a]
        if len(s) == 1:
            lo_i, hi_i = -np.inf, np.inf
            for g, lo_g, hi_g in zip(G[:, 0], lo, hi):
                a_, b_ = (lo_g / g, hi_g / g) if g > 0 else (hi_g / g, lo_g / g)
                lo_i, hi_i = max(lo_i, a_), min(hi_i, b_)
            if lo_i > hi_i:
                raise InfeasibleError(f"the constraints on {'state' if kind == 0 else 'input'} {s[0]} "
                                      f"are contradictory (empty interval [{lo_i}, {hi_i}]).")
            scal_rows.append(row)
            scal_p.append(P[0, 0])
            scal_lo.append(lo_i)
            scal_hi.append(hi_i)
        else:
            key = (len(s), G.shape[0])
            grp = groups.setdefault(key, {"rows": [], "P": [], "G": [], "lo": [], "hi": []})
            grp["rows"].append(np.arange(row, row + len(s)))
            grp["P"].append(P)
            grp["G"].append(G)
            grp["lo"].append(lo)
            grp["hi"].append(hi)
        row += len(s)
    assert row == n_rows
    lengths = np.bincount(local, minlength=int(n_rows))
    contiguous = bool(lengths.size) and bool(np.all(lengths > 0))
    return {
        "seg": None if contiguous else local,  # contiguous rows need only starts and lengths
        "n_rows": int(n_rows),
        "lengths": lengths,
        "starts": (np.concatenate([[0], np.cumsum(lengths)[:-1]]) if contiguous else None),
        "copies": (int(copies[0]), int(copies[1])),
        "scalar_rows": np.array(scal_rows, dtype=np.int64),
        "scalar_p": np.array(scal_p, dtype=float),
        "scalar_lo": np.array(scal_lo, dtype=float),
        "scalar_hi": np.array(scal_hi, dtype=float),
        "groups": [{k: np.array(v) for k, v in g.items()} for g in groups.values()],
    }


def _solve_group(sv: np.ndarray, c: np.ndarray, group: dict, rho: float, scale: float) -> np.ndarray:
    """Exact prox of a batch of multi-row agents: ``min (s)'P s + rho/2 ||s - sv||^2_{C^-1}``, ``lo <= G s <= hi``.

    Written in ``alpha`` (``s = sv + c * alpha``): stationarity ``(2 P C + rho I) alpha + G' mu = -2 P sv``.
    With constraints, every active set (each row inactive, at its lower or at its upper bound) is solved
    and the one satisfying the KKT conditions (smallest violation) is kept.
    """
    P, G, lo, hi = group["P"], group["G"], group["lo"] / scale, group["hi"] / scale
    na, k = sv.shape
    H = 2.0 * P * c[:, None, :] + rho * np.eye(k)
    rhs = -2.0 * np.einsum("aij,aj->ai", P, sv)
    r = G.shape[1]
    if r == 0:
        return np.linalg.solve(H, rhs[..., None])[..., 0]
    gs0 = np.einsum("aij,aj->ai", G, sv)
    GC = G * c[:, None, :]
    best = np.zeros((na, k))
    best_score = np.full(na, np.inf)
    scale = 1.0 + np.abs(sv).max(axis=1) + np.abs(rhs).max(axis=1)
    for combo in itertools.product((0, 1, 2), repeat=r):
        act = [i for i, v in enumerate(combo) if v]
        if act:
            bnd = np.stack([lo[:, i] if combo[i] == 1 else hi[:, i] for i in act], axis=1)
            finite = np.isfinite(bnd).all(axis=1)
            bnd = np.where(np.isfinite(bnd), bnd, 0.0)
            nA = len(act)
            KKT = np.zeros((na, k + nA, k + nA))
            KKT[:, :k, :k] = H
            KKT[:, :k, k:] = np.transpose(G[:, act, :], (0, 2, 1))
            KKT[:, k:, :k] = GC[:, act, :]
            b = np.concatenate([rhs, bnd - gs0[:, act]], axis=1)
            try:
                sol = np.linalg.solve(KKT, b[..., None])[..., 0]
            except np.linalg.LinAlgError:  # a degenerate active set (e.g. x0 = 0 on a row): least squares
                sol = np.einsum("aij,aj->ai", np.linalg.pinv(KKT), b)
            alpha, mu = sol[:, :k], sol[:, k:]
            stat = np.abs(np.einsum("aij,aj->ai", H, alpha) + np.einsum("aji,aj->ai", G[:, act, :], mu) - rhs)
            eq = np.abs(np.einsum("aij,aj->ai", GC[:, act, :], alpha) + gs0[:, act] - bnd)
            sign = np.array([1.0 if combo[i] == 2 else -1.0 for i in act])
            dual = np.maximum(-(mu * sign), 0.0).max(axis=1)
            kkt = np.maximum(stat.max(axis=1), eq.max(axis=1))
        else:
            alpha = np.linalg.solve(H, rhs[..., None])[..., 0]
            finite = np.ones(na, dtype=bool)
            dual = kkt = np.zeros(na)
        gs = gs0 + np.einsum("aij,aj->ai", GC, alpha)
        primal = np.maximum(np.maximum(lo - gs, gs - hi), 0.0).max(axis=1)
        score = np.where(finite, np.maximum(np.maximum(primal, dual), kkt / scale), np.inf)
        better = score < best_score
        best[better] = alpha[better]
        best_score = np.minimum(best_score, score)
    return best


# --------------------------------------------------------------------------- column agents


def _col_chunk(item: tuple) -> np.ndarray:
    """Column phase on one chunk of columns: project the averaged copies onto the achievability set."""
    static, vbar = item
    out = np.empty_like(vbar)
    for cls in static["classes"]:
        lo, hi = cls["slice"]
        y0 = vbar[lo:hi].reshape(-1, cls["p"])
        sqrtw = cls["sqrtw"]
        if sqrtw is not None:
            y0 = y0 * sqrtw
        if "Pi" in cls:  # entries without copies (weight 0): the oblique projection y = Pi v + off
            Pi = cls["Pi"]
            y = y0 @ Pi.T if Pi.ndim == 2 else np.einsum("cpq,cq->cp", Pi, y0)
            y += cls["off"]
            out[lo:hi] = y.ravel()
            continue
        N = cls["N"]
        if N.ndim == 2:
            y = (y0 @ N) @ N.T
        else:
            y = np.einsum("cpr,cr->cp", N, np.einsum("cpr,cp->cr", N, y0))
        y += cls["yb"]
        if sqrtw is not None:
            y /= sqrtw
        out[lo:hi] = y.ravel()
    return out


def column_system(j: int, horizon: int, Mc: sp.csc_array, Muc: sp.csc_array, Acsc: sp.csc_array,
                  Bcsc: sp.csc_array) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The achievability ``E y = b`` of column ``j`` on its footprint, and its state and input rows ``Mj, Uj``.

    ``y = [X_2..X_T on Mj, U_1..U_{T-1} on Uj]``, ``X_1 = e_j``, ``X_{k+1} = A X_k + B2 U_k`` on the rows
    the column can reach (``T = horizon``).
    """
    T = horizon
    Mj = Mc.indices[Mc.indptr[j]:Mc.indptr[j + 1]]
    Uj = Muc.indices[Muc.indptr[j]:Muc.indptr[j + 1]]
    parts = [Mj, Acsc.indices[Acsc.indptr[j]:Acsc.indptr[j + 1]]]
    parts += [Acsc.indices[Acsc.indptr[c]:Acsc.indptr[c + 1]] for c in Mj]
    parts += [Bcsc.indices[Bcsc.indptr[c]:Bcsc.indptr[c + 1]] for c in Uj]
    rows = np.unique(np.concatenate(parts))
    nr, nxj, nuj = rows.size, Mj.size, Uj.size
    A_RM = _dense_block(Acsc, rows, Mj)
    B_RU = _dense_block(Bcsc, rows, Uj)
    a_j = _dense_block(Acsc, rows, np.array([j]))[:, 0]
    S = np.zeros((nr, nxj))
    S[np.searchsorted(rows, Mj), np.arange(nxj)] = 1.0
    pj = (T - 1) * (nxj + nuj)
    E = np.zeros(((T - 1) * nr, pj))
    b = np.zeros((T - 1) * nr)
    for k in range(T - 1):  # X_{k+2} = A X_{k+1} + B U_{k+1}
        r = slice(k * nr, (k + 1) * nr)
        E[r, k * nxj:(k + 1) * nxj] = S
        if k > 0:
            E[r, (k - 1) * nxj:k * nxj] = -A_RM
        E[r, (T - 1) * nxj + k * nuj:(T - 1) * nxj + (k + 1) * nuj] = -B_RU
    b[:nr] = a_j
    return E, b, Mj, Uj


def _column_classes(columns: Any, horizon: int, Mc: sp.csc_array, Muc: sp.csc_array, Acsc: sp.csc_array,
                    Bcsc: sp.csc_array, count_x: np.ndarray, count_u: np.ndarray, cache: dict,
                    locality: int) -> list[dict]:
    """The column projections of ``columns``, grouped into classes (shared basis or batched).

    Column ``j``'s entries are ``[X_2..X_T on M[:, j], U_1..U_{T-1} on Mu[:, j]]`` (``T = horizon``), with
    ``X_1 = I``, ``X_{k+1} = A X_k + B2 U_k``; ``count_x[i]`` (``count_u[i]``) copies of state (input) row
    ``i`` weigh its entries in the projection; a zero count leaves the entry free (it has no copy, and the
    projection is the oblique one of :func:`_oblique_projection`). ``cache`` shares the bases between calls.
    """
    T = horizon
    patterns: dict[tuple, list] = {}
    oblique: dict[tuple, list] = {}
    for j in columns:
        E, b, Mj, Uj = column_system(j, T, Mc, Muc, Acsc, Bcsc)
        pj = E.shape[1]
        sqrtw = np.sqrt(np.concatenate([np.tile(count_x[Mj], T - 1), np.tile(count_u[Uj], T - 1)]))
        if not np.all(sqrtw > 0):
            key = ("oblique", E.shape, E.tobytes(), b.tobytes(), sqrtw.tobytes())
            got = cache.get(key)
            if got is None:
                got = _oblique_projection(E, b, sqrtw, j, locality)
                cache[key] = got
            oblique.setdefault((pj, id(got[0])), []).append((j, got))
            continue
        F = E / sqrtw
        key = (F.shape, F.tobytes(), b.tobytes())
        got = cache.get(key)
        if got is None:
            got = _nullspace(F, b, j, locality)
            cache[key] = got
        patterns.setdefault((pj, got[0].shape[1], id(got[0])), []).append((j, got, sqrtw))
    unit = all(bool(np.all(w == 1.0)) for members in patterns.values() for _, _, w in members)
    classes = []
    batched: dict[tuple[int, int], list] = {}
    for (pj, rk, _), members in patterns.items():
        if len(members) >= 8:
            N, yb = members[0][1]
            classes.append({"cols": np.array([j for j, _, _ in members]), "p": pj,
                            "sqrtw": members[0][2], "N": N, "yb": yb})
        else:
            batched.setdefault((pj, rk), []).extend(members)
    for (pj, _rk), members in batched.items():
        classes.append({"cols": np.array([j for j, _, _ in members]), "p": pj,
                        "sqrtw": np.array([w for _, _, w in members]),
                        "N": np.array([g[0] for _, g, _ in members]),
                        "yb": np.array([g[1] for _, g, _ in members])})
    if unit:  # every entry is copied once: no weighting
        for cls in classes:
            cls["sqrtw"] = None
    stacked: dict[int, list] = {}
    for (pj, _), members in oblique.items():
        if len(members) >= 8:
            classes.append({"cols": np.array([j for j, _ in members]), "p": pj, "sqrtw": None,
                            "Pi": members[0][1][0], "off": members[0][1][1]})
        else:
            stacked.setdefault(pj, []).extend(members)
    for pj, members in stacked.items():
        classes.append({"cols": np.array([j for j, _ in members]), "p": pj, "sqrtw": None,
                        "Pi": np.array([g[0] for _, g in members]), "off": np.array([g[1] for _, g in members])})
    return classes


def _oblique_projection(E: np.ndarray, b: np.ndarray, sqrtw: np.ndarray, j: int,
                        locality: int) -> tuple[np.ndarray, np.ndarray]:
    """``argmin_y ||W^(1/2) (y - v)||^2`` s.t. ``E y = b`` for weights ``W`` with zeros, as ``y = Pi v + off``.

    With ``y = yb + N z`` (``N`` a null-space basis of ``E``), ``z = pinv(W^(1/2) N) W^(1/2) (v - yb)``: the
    weighted entries are determined, the free ones take the minimum-norm ``z``.
    """
    N, yb = _nullspace(E, b, j, locality)
    WN = sqrtw[:, None] * N
    Pi = N @ np.linalg.pinv(WN, rcond=1e-12) * sqrtw[None, :]
    return np.ascontiguousarray(Pi), yb - Pi @ yb


def _nullspace(F: np.ndarray, b: np.ndarray, j: int, locality: int) -> tuple[np.ndarray, np.ndarray]:
    """A null-space basis of ``F`` and the minimum-norm solution of ``F y = b`` (column ``j``)."""
    U, s, Vt = np.linalg.svd(F, full_matrices=True)
    tol = max(F.shape) * np.finfo(float).eps * (s[0] if s.size else 0.0)
    rank = int((s > tol).sum())
    yb = Vt[:rank].T @ ((U[:, :rank].T @ b) / s[:rank])
    if np.linalg.norm(F @ yb - b) > 1e-8 * (1.0 + np.linalg.norm(b)):
        raise InfeasibleError(
            f"locality d = {locality} is too small: column {j} of the closed-loop maps has no "
            "response satisfying the dynamics inside its locality footprint. Increase locality."
        )
    return np.ascontiguousarray(Vt[rank:].T), yb


def _part_residuals(sel: np.ndarray, phi: np.ndarray, psi_c: np.ndarray, psi_c_old: np.ndarray, lam: np.ndarray,
                    rho: float, eps: float, floor: float) -> tuple[float, float, float, float]:
    """The residuals and thresholds of the stopping rule restricted to the copies ``sel``."""
    r = float(np.linalg.norm(phi[sel] - psi_c[sel]))
    s = rho * float(np.linalg.norm(psi_c[sel] - psi_c_old[sel]))
    p = eps * (floor + max(np.linalg.norm(phi[sel]), np.linalg.norm(psi_c[sel])))
    d = eps * (floor + rho * np.linalg.norm(lam[sel]))
    return r, s, p, d


def _passes(r: float, s: float, p: float, d: float) -> bool:
    return r <= p and s <= d


def _rescale_rho(rho: float, factor: float, lam: np.ndarray, rho_range: tuple[float, float]) -> float:
    """``rho * factor`` clipped to ``rho_range``; ``lam`` (the scaled dual) is rescaled in place: ``rho lam`` stays."""
    new = min(max(rho * factor, rho_range[0]), rho_range[1])
    if new != rho:
        lam *= rho / new
    return new


def _bool_power(Ab: sp.csr_array, power: int) -> sp.csr_array:
    n = Ab.shape[0]
    M = sp.identity(n, format="csr", dtype=float)
    for _ in range(power):
        nxt = sp.csr_array(M @ Ab)
        nxt.data[:] = 1.0
        nxt.sort_indices()
        if same_pattern(nxt, M):  # a fixed point: every higher power is the same (a huge d costs nothing)
            break
        M = nxt
    M.sort_indices()
    return M


def _dense_block(Acsc: sp.csc_array, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``A[rows][:, cols]`` as a dense block; every nonzero of ``A[:, cols]`` must lie in ``rows`` (sorted)."""
    out = np.zeros((rows.size, cols.size))
    for k, j in enumerate(cols):
        s, e = Acsc.indptr[j], Acsc.indptr[j + 1]
        out[np.searchsorted(rows, Acsc.indices[s:e]), k] = Acsc.data[s:e]
    return out


# --------------------------------------------------------------------------- the solver


class DLMPCSolver:
    """Localized SLS-MPC solved by distributed ADMM (DLMPC), compiled once and re-solved each step.

    Parameters
    ----------
    A, B2 : array_like or scipy.sparse, shapes (n, n) and (n, m)
        The plant ``x(t+1) = A x(t) + B2 u(t) (+ w(t))``.
    Q_sqrt, R_sqrt : array_like or scipy.sparse, shapes (n, n) and (m, m)
        Cost factors: stage cost ``||Q_sqrt x||^2 + ||R_sqrt u||^2``.
    horizon : int
        ``T >= 2``: the prediction holds ``x(0..T-1)`` and ``u(0..T-2)``.
    locality : int
        ``d >= 1``: ``supp Phi_x[k] = (I | (A != 0))^(d-1)``, ``supp Phi_u[k] = |B2|' supp Phi_x[k]``.
    state_K, state_lower, state_upper : stacked state constraints ``lower <= K x(k) <= upper``, ``k = 1..T-1``
        ``state_K`` of shape ``(r_x, n)`` (``r_x`` may be 0), bounds of shape ``(r_x,)`` with ``+-inf`` for none.
    input_K, input_lower, input_upper : the same for the inputs, ``k = 0..T-2``.
    disturbance : None or tuple
        ``None``: the nominal problem. ``("polytopic", G, lower, upper)`` or
        ``("locally_bounded", sigma)`` (or the :mod:`slspy.mpc` disturbance objects):
        robust DLMPC, and the constructor returns a
        :class:`~slspy.mpc.dlmpc_robust.RobustDLMPCSolver`.
    rho : float
        Initial ADMM penalty.
    adaptive_rho : bool
        Residual balancing (Boyd et al. 2011, sec. 3.4.1, in OSQP's relative form): at
        iterations 10, 15, 20, 25, 30, 36, ... (every 5, then every 20%), with
        ``q = sqrt((||r|| / eps_pri) / (||s|| / eps_dual))`` (the thresholds of the stopping
        rule), if ``q > 2`` or ``q < 1/2`` then ``rho <- q rho`` and the scaled dual
        ``Lambda <- Lambda / q``, so the unscaled multiplier ``rho Lambda`` is unchanged.
        When both residuals pass but the prediction still violates a constraint,
        ``rho`` doubles (``Lambda`` halves), at most every 5 iterations.
    tolerance : float
        ``eps`` of the stopping rule (below).
    max_iterations : int
        Iteration limit per solve (status ``"max_iterations"`` when reached).
    executor : str, tuple, Executor or dask Client
        Where the row and column phases run, by chunks (``"serial"``, ``"processes"``,
        ``("processes", k)``, a ``dask.distributed.Client``); results are identical on each.
    relaxation : float
        Over-relaxation ``alpha`` in (0, 2) (Boyd et al. 2011, sec. 3.4.3): the column and dual
        updates use ``alpha Phi + (1 - alpha) Psi``; 1 is plain ADMM.
    chunk_size : int
        Columns per chunk of the column phase (the row agents are cut into as many chunks).
        It fixes the work items, so it, not the executor, determines the arithmetic.

    Notes
    -----
    Stopping rule, checked after every iteration ``k``, with ``p`` the number
    of copied entries, ``r = Phi - Psi`` and ``s = rho (Psi^k - Psi^{k-1})``
    on the copies:

        ``||r|| <= eps (sqrt(p) * 1e-3 + max(||Phi||, ||Psi||))`` and
        ``||s|| <= eps (sqrt(p) * 1e-3 + ||rho Lambda||)``, and
        the prediction from ``Psi`` violates no constraint row ``r`` by more than
        ``eps (1 + |bound_r|)``.

    The default ``eps = 1e-5`` gives a first-step objective within 1e-4
    (relative) of the centralized optimum on the toolbox's examples
    (``tests/test_dlmpc.py``). ``solve(x0, warm_start=True)`` starts from the
    previous solve's ``Psi``, ``Lambda`` and ``rho``; the iterations run on
    ``x0 / s`` (and bounds ``/ s``, ``s`` the root mean square of ``||x0|L_i||``
    over the agent rows), which leaves the maps unchanged and keeps the cost's
    weight against ``rho`` independent of the size of the state.

    Each iteration exchanges the copies between the phases (a gather and a
    scatter, the communication of the distributed algorithm). With
    ``executor="processes"`` or Dask every chunk and its data are sent to the
    workers at every iteration, so they pay off only for large chunks; the
    serial executor is the fast one on one machine. A solver holds the warm
    start: use one solver per thread.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.mpc.dlmpc import DLMPCSolver
    >>> from slspy.mpc.plants import pendulum_chain
    >>> plant = pendulum_chain(4)
    >>> n, m = plant.B2.shape
    >>> solver = DLMPCSolver(plant.A, plant.B2, np.eye(n), np.eye(m), horizon=5, locality=3,
    ...                      state_K=np.eye(n), state_lower=-2 * np.ones(n), state_upper=2 * np.ones(n),
    ...                      input_K=None, input_lower=None, input_upper=None)
    >>> step = solver.solve(np.full(n, 0.5))
    >>> step.status, step.u_pred.shape
    ('optimal', (4, 4))
    """

    def __new__(cls, *args: Any, disturbance: Any = None, **kwargs: Any) -> DLMPCSolver:
        if cls is DLMPCSolver and disturbance is not None:  # robust DLMPC: the subclass of dlmpc_robust
            from slspy.mpc.dlmpc_robust import RobustDLMPCSolver

            return super().__new__(RobustDLMPCSolver)
        return super().__new__(cls)

    def __init__(self, A, B2, Q_sqrt, R_sqrt, *, horizon, locality, state_K, state_lower, state_upper,
                 input_K, input_lower, input_upper, disturbance=None, rho=1.0, adaptive_rho=True,
                 tolerance=1e-5, max_iterations=5000, executor="serial", chunk_size=2048,
                 relaxation=1.6) -> None:
        A = sp.csr_array(as_matrix(A, "A", allow_sparse=True))
        n = A.shape[0]
        if A.shape != (n, n) or n == 0:
            raise DimensionError(f"A must be a nonempty square matrix; got shape {A.shape}.")
        B2 = sp.csr_array(as_matrix(B2, "B2", allow_sparse=True))
        if B2.shape[0] != n or B2.shape[1] == 0:
            raise DimensionError(f"B2 must have {n} rows (one per state) and >= 1 column; got shape {B2.shape}.")
        m = B2.shape[1]
        Qs = sp.csr_array(as_matrix(Q_sqrt, "Q_sqrt", allow_sparse=True))
        if Qs.shape != (n, n):
            raise DimensionError(f"Q_sqrt must have shape ({n}, {n}); got {Qs.shape}.")
        Rs = sp.csr_array(as_matrix(R_sqrt, "R_sqrt", allow_sparse=True))
        if Rs.shape != (m, m):
            raise DimensionError(f"R_sqrt must have shape ({m}, {m}); got {Rs.shape}.")
        T = _as_int(horizon, "horizon", minimum=2)
        d = _as_int(locality, "locality", minimum=1)
        Kx = _as_constraint_matrix(state_K, "state_K", n)
        Ku = _as_constraint_matrix(input_K, "input_K", m)
        lx = _as_bounds(state_lower, "state_lower", Kx.shape[0], -np.inf)
        ux = _as_bounds(state_upper, "state_upper", Kx.shape[0], np.inf)
        lu = _as_bounds(input_lower, "input_lower", Ku.shape[0], -np.inf)
        uu = _as_bounds(input_upper, "input_upper", Ku.shape[0], np.inf)
        self.disturbance = self._parse_disturbance(disturbance, n)
        opts = check_options(rho=rho, adaptive_rho=adaptive_rho, tolerance=tolerance, max_iterations=max_iterations,
                             chunk_size=chunk_size, relaxation=relaxation)
        self.rho0, self.adaptive_rho, self.tolerance = opts["rho"], opts["adaptive_rho"], opts["tolerance"]
        self.max_iterations, self.chunk_size, self.relaxation = (opts["max_iterations"], opts["chunk_size"],
                                                                 opts["relaxation"])
        self._executor = make_executor(executor)
        self.n_states, self.n_inputs, self.horizon, self.locality = n, m, T, d
        self._A, self._B2, self._Qs, self._Rs = A, B2, Qs, Rs
        self._Kx, self._Ku, self._bounds = Kx, Ku, (lx, ux, lu, uu)
        self._build()
        self._psi: np.ndarray | None = None
        self._lam: np.ndarray | None = None
        self._rho = self.rho0

    # ------------------------------------------------------------------ setup

    def _parse_disturbance(self, disturbance: Any, n: int) -> Any:
        """The nominal solver has no disturbance (the robust subclass overrides this)."""
        if disturbance is not None:
            raise NotSupportedError("this solver is the nominal DLMPC; build robust DLMPC with "
                                    "DLMPCSolver(..., disturbance=...) or RobustDLMPCSolver.")
        return None

    #: peak bytes per map entry (block times support entry) of a solver and its solve, measured on the
    #: pendulum chains up to 10^5 pendula (about 190 nominal, 700 robust) with a margin
    _bytes_per_entry = 300.0

    def _map_blocks(self) -> int:
        """Blocks of the maps, each on the locality support: ``Phi_x[2..T]``, ``Phi_u[1..T-1]``."""
        return self.horizon - 1

    def _check_memory(self, M: sp.csr_array, Mu: sp.csr_array) -> None:
        """Refuse (:class:`~slspy.ResourceLimitError`) a solver that would not fit in the memory available now."""
        entries = self._map_blocks() * (M.nnz + Mu.nnz)
        # a column's achievability system and its null-space basis are dense, about p x p for the p = (T - 1)
        # (|M[:, j]| + |Mu[:, j]|) entries of the column (a few such matrices at a time)
        widest = (self.horizon - 1) * float(np.diff(sp.csc_array(M).indptr).max(initial=0)
                                            + np.diff(sp.csc_array(Mu).indptr).max(initial=0))
        check_memory(self._bytes_per_entry * entries + 4 * 8.0 * widest * widest,
                     f"DLMPC with {self.n_states} states, horizon {self.horizon} and locality {self.locality} "
                     f"({entries} map entries)",
                     advice="Use a smaller locality or horizon (the memory grows with the locality footprint "
                            "and the horizon), or a smaller network.")

    def _build(self) -> None:
        n, m, T, d = self.n_states, self.n_inputs, self.horizon, self.locality
        A, B2 = self._A, self._B2
        lx, ux, lu, uu = self._bounds
        Ab = sp.csr_array((abs(A) + sp.identity(n)) > 0, dtype=float)
        M = _bool_power(Ab, d - 1)  # (n, n) state locality
        Mu = sp.csr_array(abs(B2).T @ M)
        Mu.eliminate_zeros()
        Mu.data[:] = 1.0
        Mu.sort_indices()
        self._check_memory(M, Mu)
        xs = _AgentSet(n, self._Qs, self._Kx, lx, ux, "state")
        us = _AgentSet(m, self._Rs, self._Ku, lu, uu, "input")
        self._agents = (xs, us)
        # ---- psi layout: column-major by column j: [X_2..X_T on M[:, j], U_1..U_{T-1} on Mu[:, j]]
        Mc, Muc = sp.csc_array(M), sp.csc_array(Mu)
        Mc.sort_indices()
        Muc.sort_indices()
        nx = np.diff(Mc.indptr)
        nu = np.diff(Muc.indptr)
        p = (T - 1) * (nx + nu)
        # ---- column chunks (contiguous ranges of j); inside a chunk the columns are grouped by class so
        # that a class's entries are one contiguous block of psi (a reshape, not a gather)
        cbounds = list(range(0, n, self.chunk_size)) + [n]
        self._nullspace_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
        Acsc, Bcsc = sp.csc_array(A), sp.csc_array(B2)
        Acsc.sort_indices()
        Bcsc.sort_indices()
        chunk_classes = [_column_classes(range(cbounds[q], cbounds[q + 1]), T, Mc, Muc, Acsc, Bcsc, xs.count,
                                         us.count, self._nullspace_cache, d)
                         for q in range(len(cbounds) - 1)]
        del self._nullspace_cache
        order = np.array([j for classes in chunk_classes for cls in classes for j in cls["cols"]], dtype=np.int64)
        starts_in_order = np.concatenate([[0], np.cumsum(p[order])])
        nnz = int(starts_in_order[-1])
        ptr = np.empty(n, dtype=np.int64)
        ptr[order] = starts_in_order[:-1]
        self._col_chunks = []
        for classes in chunk_classes:
            first_col = classes[0]["cols"][0]
            base = int(ptr[first_col])
            offset = base
            for cls in classes:
                cls["slice"] = (offset - base, offset - base + cls["cols"].size * cls["p"])
                offset += cls["cols"].size * cls["p"]
                del cls["cols"]
            self._col_chunks.append({"classes": classes, "entries": (base, offset)})
        # position of (i, j) inside column j's M (resp. Mu) list, in row-major (CSR) order
        # (stored + 1 so that no position is an explicit zero a conversion could drop)
        posM = sp.csc_array((1.0 + np.arange(Mc.nnz) - np.repeat(Mc.indptr[:-1], nx), Mc.indices, Mc.indptr),
                            shape=M.shape).tocsr()
        posM.sort_indices()
        posU = sp.csc_array((1.0 + np.arange(Muc.nnz) - np.repeat(Muc.indptr[:-1], nu), Muc.indices, Muc.indptr),
                            shape=Mu.shape).tocsr()
        posU.sort_indices()
        # entry metadata: trajectory index and column of every psi entry
        traj = np.empty(nnz, dtype=np.int64)
        ecol = np.repeat(order, p[order])
        for k in range(T - 1):  # X_{k+2}: state x(k+1)
            j = np.repeat(np.arange(n), nx)
            off = np.arange(Mc.nnz) - np.repeat(Mc.indptr[:-1], nx)
            traj[ptr[j] + k * nx[j] + off] = k * n + Mc.indices
            j = np.repeat(np.arange(n), nu)
            off = np.arange(Muc.nnz) - np.repeat(Muc.indptr[:-1], nu)
            traj[ptr[j] + (T - 1) * nx[j] + k * nu[j] + off] = (T - 1) * n + k * m + Muc.indices
        self._nnz, self._ecol, self._traj = nnz, ecol, traj
        # ---- copies: agent rows in agent order (state agents then input agents; time inside agent)
        agent_list = []  # (0 states / 1 inputs, agent index, time)
        for kind, aset in ((0, xs), (1, us)):
            order = sorted(range(len(aset.supports)), key=lambda a: aset.supports[a][0])
            for a in order:
                for k in range(T - 1):
                    agent_list.append((kind, a, k))
        counts_entry = np.empty(nnz)
        # weights: a psi entry of row i at any time is copied by count[i] agents
        for k in range(T - 1):
            j = np.repeat(np.arange(n), nx)
            off = np.arange(Mc.nnz) - np.repeat(Mc.indptr[:-1], nx)
            counts_entry[ptr[j] + k * nx[j] + off] = xs.count[Mc.indices]
            j = np.repeat(np.arange(n), nu)
            off = np.arange(Muc.nnz) - np.repeat(Muc.indptr[:-1], nu)
            counts_entry[ptr[j] + (T - 1) * nx[j] + k * nu[j] + off] = us.count[Muc.indices]
        self._count_entry = counts_entry
        self._unit_counts = bool(np.all(counts_entry == 1.0))
        # rows (kind, time, i) of every agent-row, then their copy entries, vectorized per (kind)
        ar_kind, ar_time, ar_row, ar_agent = [], [], [], []
        for g, (kind, a, k) in enumerate(agent_list):
            s = self._agents[kind].supports[a]
            ar_kind.extend([kind] * len(s))
            ar_time.extend([k] * len(s))
            ar_row.extend(s)
            ar_agent.extend([g] * len(s))
        ar_kind = np.array(ar_kind, dtype=np.int64)
        ar_time = np.array(ar_time, dtype=np.int64)
        ar_row = np.array(ar_row, dtype=np.int64)
        ar_agent = np.array(ar_agent, dtype=np.int64)
        n_agent_rows = ar_row.size
        lengths = np.empty(n_agent_rows, dtype=np.int64)
        starts = np.empty(n_agent_rows, dtype=np.int64)
        for kind, pos in ((0, posM), (1, posU)):
            sel = ar_kind == kind
            lengths[sel] = np.diff(pos.indptr)[ar_row[sel]]
            starts[sel] = pos.indptr[ar_row[sel]]
        total = int(lengths.sum())
        seg = np.repeat(np.arange(n_agent_rows), lengths)
        first = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        within = np.arange(total) - first[seg]
        copy_entry = np.empty(total, dtype=np.int64)
        for kind, pos in ((0, posM), (1, posU)):
            sel = ar_kind[seg] == kind
            csr_pos = starts[seg[sel]] + within[sel]
            j = pos.indices[csr_pos]
            off = pos.data[csr_pos].astype(np.int64) - 1
            k = ar_time[seg[sel]]
            if kind == 0:
                copy_entry[sel] = ptr[j] + k * nx[j] + off
            else:
                copy_entry[sel] = ptr[j] + (T - 1) * nx[j] + k * nu[j] + off
        self._copy_entry = copy_entry
        self._copy_col = ecol[copy_entry]
        self._seg = seg
        # ---- row chunks: contiguous agents
        n_col_chunks = max(1, -(-n // self.chunk_size))
        n_ag = len(agent_list)
        bounds = np.linspace(0, n_ag, n_col_chunks + 1).round().astype(np.int64)
        agent_row_start = np.searchsorted(ar_agent, np.arange(n_ag + 1))
        self._row_chunks = []
        for q in range(n_col_chunks):
            a0, a1 = bounds[q], bounds[q + 1]
            r0, r1 = agent_row_start[a0], agent_row_start[a1]
            c0, c1 = (first[r0] if r0 < n_agent_rows else total), (first[r1] if r1 < n_agent_rows else total)
            self._row_chunks.append(_row_static(self._agents, agent_list[a0:a1], seg[c0:c1] - r0, int(r1 - r0),
                                                (int(c0), int(c1))))

    # ------------------------------------------------------------------ solve

    #: copies whose residuals balance rho and must also pass the residual tests on their own (None: all)
    _balance_copies: np.ndarray | None = None

    def _cold_start(self) -> np.ndarray:
        """``Psi`` of a cold start: the minimum-norm achievable maps (the column phase from 0)."""
        return self._col_phase(np.zeros(self._nnz))

    def _step_data(self, x0: np.ndarray) -> tuple:
        """What the row phase needs from ``x0`` for one solve: ``(xc, c, scale)``.

        The maps do not depend on the size of ``x0``: the iterations run on ``x0 / scale`` (bounds
        ``/ scale``), so that the cost's weight against ``rho`` does not shrink with the state (which would
        slow them); ``scale`` is the root mean square of ``||x0 on L_i||`` over the agent rows.
        ``xc`` holds ``x0[j] / scale`` for every copy entry, ``c`` (per row chunk) the squared norms of
        ``x0 / scale`` on the agent rows' localities.
        """
        xc = x0[self._copy_col]
        c = [_segment_sum(st, xc[st["copies"][0]:st["copies"][1]] ** 2) for st in self._row_chunks]
        scale = math.sqrt(sum(float(cq.sum()) for cq in c) / max(1, sum(cq.size for cq in c)))
        if not scale > 0:
            scale = 1.0
        return xc / scale, [cq / (scale * scale) for cq in c], scale

    def _row_phase(self, V: np.ndarray, data: tuple, rho: float) -> np.ndarray:
        xc, c, scale = data
        items = [(st, V[st["copies"][0]:st["copies"][1]], xc[st["copies"][0]:st["copies"][1]], cq, rho, scale)
                 for st, cq in zip(self._row_chunks, c)]
        return np.concatenate(self._executor.map(_row_chunk, items))

    def _accepts(self, psi: np.ndarray, x0: np.ndarray) -> bool:
        """The stopping rule's feasibility part: ``Psi``'s prediction violates no row by more than ``eps (1 + |b|)``."""
        return self._violation(*self._trajectory(psi, x0), relative=True) <= self.tolerance

    def _final_violation(self, psi: np.ndarray, x0: np.ndarray, x_pred: np.ndarray, u_pred: np.ndarray) -> float:
        """``DLMPCStep.constraint_violation`` of the returned ``Psi``."""
        return self._violation(x_pred, u_pred)

    def _col_phase(self, vbar: np.ndarray) -> np.ndarray:
        items = [(st, vbar[st["entries"][0]:st["entries"][1]]) for st in self._col_chunks]
        return np.concatenate(self._executor.map(_col_chunk, items))

    def solve(self, x0: Any, *, warm_start: bool = True) -> DLMPCStep:
        """Solve the MPC problem from the measured state ``x0``.

        Parameters
        ----------
        x0 : array_like, shape (n,)
            The measured state.
        warm_start : bool
            Start from the previous solve's ``Psi``, ``Lambda`` and ``rho`` (default);
            ``False`` starts from the minimum-norm achievable ``Psi``, ``Lambda = 0``
            and the initial ``rho``.

        Returns
        -------
        DLMPCStep
        """
        check_numeric(x0, "x0", what="a state vector")
        x0 = np.array(x0, dtype=float).reshape(-1)
        n = self.n_states
        if x0.shape != (n,):
            raise DimensionError(f"x0 must have {n} entries (one per state); got shape {np.shape(x0)}.")
        if not np.all(np.isfinite(x0)):
            raise InvalidValueError("x0 contains NaN or infinite entries.")
        warm_start = as_flag(warm_start, "warm_start")
        start = time.perf_counter()
        ce, cnt = self._copy_entry, self._count_entry
        if not warm_start or self._psi is None:
            psi = self._cold_start()
            lam = np.zeros(ce.size)
            rho = self.rho0
        else:
            psi, lam, rho = self._psi.copy(), self._lam.copy(), self._rho
        data = self._step_data(x0)
        alpha = self.relaxation
        eps = self.tolerance
        floor = 1e-3 * math.sqrt(ce.size)
        psi_c = psi[ce]
        status = "max_iterations"
        r_norm = s_norm = float("nan")
        it = 0
        next_update = _RHO_FIRST
        next_boost = 0
        unit = self._unit_counts  # every entry copied once: ce is a permutation
        vbar = np.zeros(self._nnz)
        work = np.empty(ce.size)
        rho_range = (min(self.rho0, _RHO_MIN), max(self.rho0, _RHO_MAX))
        with np.errstate(divide="ignore", invalid="ignore"), single_threaded():
            for it in range(1, self.max_iterations + 1):
                np.subtract(psi_c, lam, out=work)
                phi = self._row_phase(work, data, rho)
                # work = phi_hat + lam, phi_hat = alpha phi + (1 - alpha) psi_c (over-relaxation)
                if alpha == 1.0:
                    np.add(phi, lam, out=work)
                else:
                    np.multiply(phi, alpha, out=work)
                    work += (1.0 - alpha) * psi_c
                    work += lam
                if unit:
                    vbar[ce] = work
                else:
                    # entries without a copy (robust DLMPC's free disturbance entries) average to 0: the
                    # column projection gives them weight 0
                    np.divide(np.bincount(ce, weights=work, minlength=self._nnz), cnt, out=vbar, where=cnt > 0)
                psi = self._col_phase(vbar)
                psi_c_new = psi[ce]
                psi_c_old = psi_c
                # lam <- lam + phi_hat - psi_c_new, with work = phi_hat + lam
                np.subtract(work, psi_c_new, out=lam)
                np.subtract(psi_c_new, psi_c, out=work)
                s_norm = rho * float(np.sqrt(work @ work))
                np.subtract(phi, psi_c_new, out=work)
                r_norm = float(np.sqrt(work @ work))
                psi_c = psi_c_new
                eps_pri = eps * (floor + max(np.linalg.norm(phi), np.linalg.norm(psi_c)))
                eps_dual = eps * (floor + rho * np.linalg.norm(lam))
                sel = self._balance_copies
                if r_norm <= eps_pri and s_norm <= eps_dual and (
                        sel is None or _passes(*_part_residuals(sel, phi, psi_c, psi_c_old, lam, rho, eps, floor))):
                    if self._accepts(psi, x0):
                        status = "optimal"
                        break
                    if self.adaptive_rho and it >= next_boost:
                        # the residuals are small but Psi's prediction still violates a constraint:
                        # weigh primal feasibility more (the scaled dual rescaled as always)
                        next_boost = it + _RHO_EVERY
                        rho = _rescale_rho(rho, 2.0, lam, rho_range)
                        continue
                if self.adaptive_rho and it >= next_update:
                    next_update = max(it + _RHO_EVERY, int(it * _RHO_GROWTH))
                    # balance the residuals relative to their stopping thresholds, on the copies where rho
                    # matters (robust DLMPC: the x(0) part; its disturbance part is a feasibility problem,
                    # whose iterates do not depend on rho)
                    if sel is None:
                        rb, sb, pb, db = r_norm, s_norm, eps_pri, eps_dual
                    else:
                        rb, sb, pb, db = _part_residuals(sel, phi, psi_c, psi_c_old, lam, rho, eps, floor)
                    ratio = math.sqrt((rb / pb) / max(sb / db, 1e-300))
                    if not (1.0 / _RHO_TRIGGER <= ratio <= _RHO_TRIGGER):
                        rho = _rescale_rho(rho, min(max(ratio, 1e-3), 1e3), lam, rho_range)
        if np.isfinite(psi).all() and np.isfinite(lam).all():
            self._psi, self._lam, self._rho = psi, lam, rho
        else:  # a non-finite iterate is no start for the next step (it would make every later step non-finite)
            self.reset()
        x_pred, u_pred = self._trajectory(psi, x0)
        correction = 0.0
        if status == "optimal":
            projected = self._project_inputs(u_pred)
            correction = float(np.abs(projected - u_pred).max(initial=0.0))
            if correction > 0.0:  # the inputs the stopping rule let exceed a bound by the tolerance
                u_pred, x_pred = projected, self._simulate(x0, projected)
        objective = self._objective(x_pred, u_pred)
        violation = self._final_violation(psi, x0, x_pred, u_pred)
        return DLMPCStep(x_pred=x_pred, u_pred=u_pred, objective_value=objective, iterations=it,
                         primal_residual=r_norm, dual_residual=s_norm, status=status,
                         solve_time=time.perf_counter() - start, rho=rho, constraint_violation=violation,
                         input_correction=correction)

    def _simulate(self, x0: np.ndarray, u_pred: np.ndarray) -> np.ndarray:
        """The nominal trajectory ``x(k+1) = A x(k) + B2 u(k)`` from ``x0`` (rows ``x(0..T-1)``)."""
        x = [x0]
        for u in u_pred:
            x.append(self._A @ x[-1] + self._B2 @ u)
        return np.vstack(x)

    def _project_inputs(self, u_pred: np.ndarray) -> np.ndarray:
        """Each predicted input moved to the nearest point of ``lower <= K_u u <= upper`` (unchanged if inside).

        Rows on one input are intervals (clipping); coupled rows give a QP in ``u(k)`` alone (Clarabel), solved
        only at the steps that violate a row. The set is non-empty when the stopping rule held (``Psi``'s inputs
        are within the tolerance of it).
        """
        _, _, lo, hi = self._bounds
        K = sp.csr_array(self._Ku)
        if not K.shape[0]:
            return u_pred
        with np.errstate(invalid="ignore"):
            val = (K @ u_pred.T).T
            outside = np.any((val > hi) | (val < lo), axis=1)
        if not outside.any():
            return u_pred
        out = u_pred.copy()
        K.eliminate_zeros()
        counts = np.diff(K.indptr)
        if np.all(counts <= 1):  # intervals per input: lo / k <= u_j <= hi / k
            single = np.flatnonzero(counts == 1)
            cols, g = K.indices[K.indptr[single]], K.data[K.indptr[single]]
            with np.errstate(invalid="ignore", over="ignore"):
                low = np.where(g > 0, lo[single] / g, hi[single] / g)
                up = np.where(g > 0, hi[single] / g, lo[single] / g)
            lb, ub = np.full(self.n_inputs, -np.inf), np.full(self.n_inputs, np.inf)
            np.maximum.at(lb, cols, low)
            np.minimum.at(ub, cols, up)
            out[outside] = np.clip(out[outside], lb, np.maximum(lb, ub))
            return out
        import clarabel

        fin_hi, fin_lo = np.isfinite(hi), np.isfinite(lo)
        A_ub = sp.csc_array(sp.vstack([K[fin_hi], -K[fin_lo]]))
        b_ub = np.concatenate([hi[fin_hi], -lo[fin_lo]])
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
        P = sp.csc_array(sp.identity(self.n_inputs, format="csc"))
        for k in np.flatnonzero(outside):  # min ||v - u||^2 / 2 s.t. K v <= hi, -K v <= -lo
            solver = clarabel.DefaultSolver(P, -u_pred[k], A_ub, b_ub, [clarabel.NonnegativeConeT(b_ub.size)],
                                            settings)
            result = solver.solve()
            if str(result.status) in ("Solved", "AlmostSolved"):
                out[k] = np.asarray(result.x)
        return out

    def _trajectory(self, psi: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, m, T = self.n_states, self.n_inputs, self.horizon
        flat = np.bincount(self._traj, weights=psi * x0[self._ecol], minlength=(T - 1) * (n + m))
        x_pred = np.vstack([x0[None, :], flat[:(T - 1) * n].reshape(T - 1, n)])
        u_pred = flat[(T - 1) * n:].reshape(T - 1, m).copy()
        return x_pred, u_pred

    def _objective(self, x_pred: np.ndarray, u_pred: np.ndarray) -> float:
        qx = self._Qs @ x_pred.T
        ru = self._Rs @ u_pred.T
        return float(np.sum(qx * qx) + np.sum(ru * ru))

    def _violation(self, x_pred: np.ndarray, u_pred: np.ndarray, *, relative: bool = False) -> float:
        """Largest constraint violation of a prediction (``relative``: divided by ``1 + |bound|``)."""
        lx, ux, lu, uu = self._bounds
        worst = 0.0
        with np.errstate(invalid="ignore"):
            for K, lo, hi, sig in ((self._Kx, lx, ux, x_pred[1:]), (self._Ku, lu, uu, u_pred)):
                if not K.shape[0]:
                    continue
                val = (K @ sig.T).T
                below, above = lo - val, val - hi
                if relative:
                    below = below / (1.0 + np.abs(lo))  # an infinite bound gives -inf or nan: never violated
                    above = above / (1.0 + np.abs(hi))
                viol = np.fmax(below, above)
                worst = max(worst, float(np.nanmax(viol, initial=0.0)))
        return max(worst, 0.0)

    def warm_start_state(self) -> tuple | None:
        """A copy of the warm start ``(Psi, Lambda, rho)`` the next solve would use (None before the first)."""
        if self._psi is None:
            return None
        return self._psi.copy(), self._lam.copy(), float(self._rho)

    def set_warm_start_state(self, state: tuple | None) -> None:
        """Restore a state from :meth:`warm_start_state` (None: the next solve starts cold)."""
        if state is None:
            self.reset()
            return
        psi, lam, rho = state
        psi, lam = np.asarray(psi, dtype=float), np.asarray(lam, dtype=float)
        if psi.shape != (self._nnz,) or lam.shape != self._copy_entry.shape:
            raise DimensionError("the warm-start state does not belong to this solver (wrong sizes).")
        self._psi, self._lam, self._rho = psi.copy(), lam.copy(), _as_positive(rho, "rho")

    def reset(self) -> None:
        """Forget the warm start (the next solve starts cold)."""
        self._psi = self._lam = None
        self._rho = self.rho0

    def close(self) -> None:
        """Shut down the executor's worker processes, if any."""
        close = getattr(self._executor, "close", None)
        if close is not None:
            close()
