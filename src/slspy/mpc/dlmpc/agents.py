"""DLMPC's row agents: the cost and constraint rows grouped by support, and their exact prox (the row phase).

Every row of ``Q_sqrt``, ``R_sqrt``, ``K_x`` and ``K_u`` touches a few states (or inputs) of one time step; the
terms with the same support form one agent (a term whose support lies inside a larger agent's joins it, up to
``_MAX_AGENT_CONSTRAINTS`` constraint rows per agent). An agent's update moves each of its rows ``i`` only along
``x0`` restricted to the row's locality, so it is a QP in ``|support|`` scalars: a clip in closed form for
single-row agents, an exact active-set enumeration (batched) for coupled rows.
"""

from __future__ import annotations

import itertools

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import InfeasibleError

__all__: list[str] = []

_MAX_AGENT_CONSTRAINTS = 3  # coupled rows per agent solved by active-set enumeration (3^r systems)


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


