"""Robust DLMPC with a general polytope or coupled rows: the conic template of the general row agents and the
exact tightening ``min xi' gbar`` of every row (LP duality), evaluated with Clarabel."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.mpc.dlmpc.robust_rows import RobustForm, _clarabel_settings, _coupling_components

__all__ = ["conic_template", "polytope_tightening"]


def conic_template(form: RobustForm, members: list, p: int, K: int) -> dict:
    """The sparsity and constant data of the general agents' block-diagonal QP / SOCP (one per chunk).

    Variables per agent: ``beta`` (p), ``c`` (K), then for a polytope the multipliers ``xi`` of every
    usable row of ``Gbar`` per sign and block, for a ball one epigraph variable ``t``.
    """
    dist = form
    poly = dist.kind == "polytope"
    if poly:
        Gbar = sp.csr_array(dist.Gbar)
        gbar = dist.gbar
        Gcsc = sp.csc_array(Gbar)
        # the exact multipliers of a row: every row of Gbar in a coupling component it reaches, with the
        # equations on those components' entries (zero where the row's response vanishes)
        label, comp_rows, comp_entries = _coupling_components(Gbar)
    na = len(members)
    beta_var = np.zeros((na, p), dtype=np.int64)
    c_var = np.zeros((na, K), dtype=np.int64)
    nvar = 0
    eq, ineq, soc_rows = [], [], []  # rows as (cols, vals, drow, gscale, b_const, b_bound, b_sv, b_sigma)
    soc_dims = []
    sides, nonneg = [], []  # (row among the inequalities, agent, sign); the rows xi >= 0
    P_agent, P_i, P_j, P_row, P_col = [], [], [], [], []
    for b, info in enumerate(members):
        k = len(info["s"])
        beta_var[b] = nvar + np.arange(p)
        nvar += p
        c_var[b] = nvar + np.arange(K)
        nvar += K
        for i in range(p):
            for j in range(i, p):
                if i == j or (i < k and j < k and info["P"][i, j] != 0):
                    P_agent.append(b)
                    P_i.append(i)
                    P_j.append(j)
                    P_row.append(beta_var[b, i])
                    P_col.append(beta_var[b, j])
        signs = ([1.0] if info["side"] >= 0 else []) + ([-1.0] if info["side"] <= 0 else [])
        bounds = {1.0: info["bu"], -1.0: -info["bl"]}
        # a = h' sv + (D h)' beta: the beta coefficients are h_i, scaled by D_i each step (drow = agent row)
        arow = [(beta_var[b, i], info["h"][i], b * p + i) for i in range(k)]
        blocks: dict[Any, list[tuple[int, int]]] = {}
        for (g, j), q in info["slots"].items():
            blocks.setdefault(g, []).append((j, q))
        if poly:
            fixed_block = [(j, hv) for j, hv in zip(info["fixed"], info["h"])] if info["fixed"] else []
            for sgn in signs:
                cols_, vals_, drow_, gs_ = [], [], [], []
                for var, hv, dr in arow:
                    cols_.append(var)
                    vals_.append(sgn * hv)
                    drow_.append(dr)
                    gs_.append(False)
                for key in list(blocks) + (["fixed"] if fixed_block else []):
                    reach = ({j for j, _ in blocks[key]} if key != "fixed" else {j for j, _ in fixed_block})
                    comps = sorted({int(label[j]) for j in reach})
                    usable = sorted(l_ for cmp in comps for l_ in comp_rows[cmp])
                    xi = {l_: nvar + t_ for t_, l_ in enumerate(usable)}
                    nvar += len(usable)
                    for l_, var in xi.items():  # xi >= 0
                        nonneg.append(len(ineq))
                        ineq.append(([var], [-1.0], [-1], [False], 0.0, 0.0, None, 0.0))
                        cols_.append(var)
                        vals_.append(gbar[l_])
                        drow_.append(-1)
                        gs_.append(True)
                    entries_ = list(blocks[key] if key != "fixed" else fixed_block)
                    # the other entries of the reached components: sum_l xi_l Gbar_lj = 0 there
                    extra = [(int(j), None) for cmp in comps for j in comp_entries[cmp] if int(j) not in reach]
                    for j, qv in entries_ + extra:
                        rows_l = Gcsc.indices[Gcsc.indptr[j]:Gcsc.indptr[j + 1]]
                        vals_l = Gcsc.data[Gcsc.indptr[j]:Gcsc.indptr[j + 1]]
                        ecols = [xi[l_] for l_ in rows_l if l_ in xi]
                        evals = [v for l_, v in zip(rows_l, vals_l) if l_ in xi]
                        if qv is None:  # an entry the row does not reach
                            eq.append((ecols, evals, [-1] * len(ecols), [False] * len(ecols), 0.0, 0.0, None,
                                       0.0))
                        elif key != "fixed":  # sum_l xi_l Gbar_lj - sgn c_q = 0
                            ecols.append(c_var[b, qv])
                            evals.append(-sgn)
                            eq.append((ecols, evals, [-1] * len(ecols), [False] * len(ecols), 0.0, 0.0, None,
                                       0.0))
                        else:  # sum_l xi_l Gbar_lj = sgn h_j
                            eq.append((ecols, evals, [-1] * len(ecols), [False] * len(ecols), sgn * qv, 0.0,
                                       None, 0.0))
                sides.append((len(ineq), b, sgn))
                ineq.append((cols_, vals_, drow_, gs_, 0.0, bounds[sgn], (b, sgn), 0.0))
        else:
            tvar = nvar
            nvar += 1
            for sgn in signs:
                cols_ = [var for var, _, _ in arow] + [tvar]
                vals_ = [sgn * hv for _, hv, _ in arow] + [1.0]
                drow_ = [dr for _, _, dr in arow] + [-1]
                ineq.append((cols_, vals_, drow_, [False] * len(cols_), 0.0, bounds[sgn], (b, sgn), 0.0))
            # (t, sigma c, sigma h_fixed) in the second-order cone; sigma / scale at each step
            cone = [([tvar], [-1.0], [-1], [False], 0.0, 0.0, None, 0.0)]
            for q in range(len(info["slots"])):
                cone.append(([c_var[b, q]], [-dist.sigma], [-1], [True], 0.0, 0.0, None, 0.0))
            for hv in (info["h"] if info["fixed"] else []):
                cone.append(([], [], [], [], 0.0, 0.0, None, dist.sigma * hv))
            soc_rows.extend(cone)
            soc_dims.append(len(cone))
    all_rows = eq + ineq + soc_rows
    A_row, A_col, A_val, A_drow, A_gs = [], [], [], [], []
    b_const = np.zeros(len(all_rows))
    b_bound = np.zeros(len(all_rows))
    b_sigma = np.zeros(len(all_rows))
    sv_r, sv_c, sv_v = [], [], []
    for r_, (cols_, vals_, drow_, gs_, bc, bb, svinfo, bs) in enumerate(all_rows):
        A_row.extend([r_] * len(cols_))
        A_col.extend(cols_)
        A_val.extend(vals_)
        A_drow.extend(drow_)
        A_gs.extend(gs_)
        b_const[r_], b_bound[r_], b_sigma[r_] = bc, bb, bs
        if svinfo is not None:  # b = bound - sgn h' sv
            b, sgn = svinfo
            info = members[b]
            for i in range(len(info["s"])):
                sv_r.append(r_)
                sv_c.append(b * p + i)
                sv_v.append(sgn * info["h"][i])
    return {"n_var": nvar, "n_con": len(all_rows), "n_eq": len(eq), "n_ineq": len(ineq), "soc": soc_dims,
            "beta_var": beta_var, "c_var": c_var, "P_agent": np.array(P_agent, dtype=np.int64),
            "P_i": np.array(P_i, dtype=np.int64), "P_j": np.array(P_j, dtype=np.int64),
            "P_row": np.array(P_row, dtype=np.int64), "P_col": np.array(P_col, dtype=np.int64),
            "A_row": np.array(A_row, dtype=np.int64), "A_col": np.array(A_col, dtype=np.int64),
            "A_val": np.array(A_val, dtype=float), "A_drow": np.array(A_drow, dtype=np.int64),
            "A_gscale": np.flatnonzero(np.array(A_gs, dtype=bool)), "b_const": b_const, "b_bound": b_bound,
            "b_sigma": b_sigma, "sides": np.array(sides, dtype=float).reshape(-1, 3),
            "nonneg": np.array(nonneg, dtype=np.int64),
            "b_sv": sp.csr_array((sv_v, (sv_r, sv_c)), shape=(len(all_rows), na * p))}


def polytope_tightening(lp: dict, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``min xi' gbar`` for every row and side at the given ``c`` (one Clarabel LP; ``inf``: not representable)."""
    import clarabel

    na, nvar = c.shape[0], lp["n_var"]
    A = sp.csr_array((lp["A_val"], (lp["A_row"], lp["A_col"])), shape=(lp["n_con"], nvar))
    fixed = np.concatenate([lp["beta_var"].ravel(), lp["c_var"].ravel()])
    A_fix = sp.csr_array((np.ones(fixed.size), (np.arange(fixed.size), fixed)), shape=(fixed.size, nvar))
    b_fix = np.concatenate([np.zeros(lp["beta_var"].size), c.ravel()])
    eq = np.arange(lp["n_eq"])
    nonneg = lp["n_eq"] + lp["nonneg"]
    side_rows = lp["n_eq"] + lp["sides"][:, 0].astype(np.int64)
    gmask = np.zeros(lp["A_val"].size, dtype=bool)
    gmask[lp["A_gscale"]] = True
    q = np.zeros(nvar)
    np.add.at(q, lp["A_col"][gmask], lp["A_val"][gmask])  # each multiplier's cost gbar_l
    A_all = sp.vstack([A_fix, A[eq], A[nonneg]], format="csc")
    b_all = np.concatenate([b_fix, lp["b_const"][eq], np.zeros(nonneg.size)])
    settings = _clarabel_settings()
    cones = [clarabel.ZeroConeT(fixed.size + eq.size), clarabel.NonnegativeConeT(nonneg.size)]
    result = clarabel.DefaultSolver(sp.csc_array((nvar, nvar)), q, A_all, b_all, cones, settings).solve()
    if str(result.status) not in ("Solved", "AlmostSolved"):
        return np.full(na, np.inf), np.full(na, np.inf)
    z = np.asarray(result.x)
    cost = sp.csr_array((np.where(gmask, lp["A_val"], 0.0) * z[lp["A_col"]], (lp["A_row"], lp["A_col"])),
                        shape=(lp["n_con"], nvar))
    per_row = np.asarray(cost.sum(axis=1)).ravel()[side_rows]
    up, low = np.zeros(na), np.zeros(na)
    agent, sign = lp["sides"][:, 1].astype(np.int64), lp["sides"][:, 2]
    up[agent[sign > 0]] = per_row[sign > 0]
    low[agent[sign < 0]] = per_row[sign < 0]
    return up, low

