"""Robust DLMPC's row agents: the static data of a row chunk (copies, batches by solver type, checks)."""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy.exceptions import InfeasibleError
from slspy.mpc.dlmpc.agents import _row_static
from slspy.mpc.dlmpc.polytope import conic_template
from slspy.mpc.dlmpc.robust_rows import RobustForm

__all__ = ["row_chunk_static"]


def row_chunk_static(sets: tuple, form: RobustForm, tol: float, chunk: list, row_cols: Any, entries: Any,
                     seen: np.ndarray, groups: list, start: int) -> tuple:
    """Static data of one row chunk: cost agents (the nominal prox), then constraint agents by solver type.

    ``sets`` are the solver's two agent sets, ``tol`` its tolerance (the rows' back-off); returns
    ``(static, copy_entries, copy_columns, checks)``.
    """
    cost = [ag for ag in chunk if sets[ag[0]].G[ag[1]].shape[0] == 0]
    cons = [ag for ag in chunk if sets[ag[0]].G[ag[1]].shape[0] == 1]
    ce_cost, col_cost, seg_cost = [], [], []
    r = 0
    for kind, a, kk in cost:
        for i in sets[kind].supports[a]:
            cols, where = row_cols(kind, i)
            t = kk + 1 if kind == 0 else kk
            ce_cost.append(entries(0, kind, t, i, cols, where))
            col_cost.append(cols)
            seg_cost.append(np.full(cols.size, r))
            r += 1
    n_cost = int(sum(x.size for x in ce_cost))
    static_cost = None
    if cost:
        local = np.concatenate(seg_cost)
        static_cost = _row_static(sets, cost, local, r, (0, n_cost))
    # constraint agents
    ce_x, col_x, seg_x = [], [], []
    ce_w = []
    per_agent = []
    crow = 0
    wpos = 0
    n_cx_so_far = 0
    for kind, a, kk in cons:
        aset = sets[kind]
        s = aset.supports[a]
        h = aset.G[a][0]
        t = kk + 1 if kind == 0 else kk
        rows_idx, x_local = [], []
        for i in s:
            cols, where = row_cols(kind, i)
            x_local.append(n_cx_so_far + np.arange(cols.size))
            n_cx_so_far += cols.size
            ce_x.append(entries(0, kind, t, i, cols, where))
            col_x.append(cols)
            seg_x.append(np.full(cols.size, crow))
            rows_idx.append(crow)
            crow += 1
        slots: dict[tuple[int, int], int] = {}
        wq, wslot, wcoef, went = [], [], [], []
        blocks = [g for g in groups[1:] if (g <= t - 1 if kind == 0 else g <= t)]
        for g in blocks:
            for hi_, i in zip(h, s):
                cols, where = row_cols(kind, i)
                keep = seen[cols]
                e = entries(g, kind, t, i, cols[keep], where[keep])
                for j, ee in zip(cols[keep], e):
                    q = slots.setdefault((g, int(j)), len(slots))
                    wq.append(wpos)
                    wpos += 1
                    wslot.append(q)
                    wcoef.append(hi_)
                    went.append(ee)
        ce_w.append(np.array(went, dtype=np.int64))
        lo, hi = float(aset.lo[a][0]), float(aset.hi[a][0])
        side = 0 if (np.isfinite(lo) and np.isfinite(hi)) else (1 if np.isfinite(hi) else -1)
        bu = hi - tol * (1.0 + abs(hi)) if np.isfinite(hi) else np.inf
        bl = lo + tol * (1.0 + abs(lo)) if np.isfinite(lo) else -np.inf
        if side == 0 and bl > bu:  # a band narrower than the back-off: its middle
            bu = bl = 0.5 * (lo + hi)
        fixed = list(s) if kind == 0 else []  # w(t-1) enters x(t) through Phi_x^{t,t} = I
        nslot = np.zeros(len(slots))
        np.add.at(nslot, np.array(wslot, dtype=np.int64), np.array(wcoef) ** 2)
        info = dict(kind=kind, s=s, h=h, t=t, rows=rows_idx, slots=slots, wq=np.array(wq, dtype=np.int64),
                    wslot=np.array(wslot, dtype=np.int64), wcoef=np.array(wcoef, dtype=float), side=side,
                    lo=lo, hi=hi, bu=bu, bl=bl, fixed=fixed, nslot=nslot, P=aset.P[a], x_local=x_local)
        info["type"] = _solver_type(form, info)
        _structural_check(form, info)
        per_agent.append(info)
    n_cx = int(sum(x.size for x in ce_x))
    batches = []
    for typ in ("box", "ball", "general"):
        members = [info for info in per_agent if info["type"] == typ]
        if members:
            batches.append(_batch(form, typ, members, crow))
    static = {"n_cost": n_cost, "n_cx": n_cx, "cost": static_cost,
              "cseg": np.concatenate(seg_x) if seg_x else np.zeros(0, dtype=np.int64),
              "n_crows": crow, "batches": batches, "copies": (start, start + n_cost + n_cx + wpos)}
    # what the stopping rule evaluates per constraint agent: positions in this chunk's copies
    checks = []
    for info in per_agent:
        checks.append(dict(info, x_off=start + n_cost, w_off=start + n_cost + n_cx))
    ce = ce_cost + ce_x + ce_w
    cols = col_cost + col_x + [np.zeros(x.size, dtype=np.int64) for x in ce_w]
    return static, ce, cols, checks

def _solver_type(form: RobustForm, info: dict) -> str:
    kind = form.kind
    if kind == "box":
        return "box"
    if kind == "ball":
        ns = info["nslot"]
        if ns.size == 0 or np.all(np.abs(ns - ns[0]) <= 1e-12 * ns[0]):
            return "ball"
    return "general"

def _structural_check(form: RobustForm, info: dict) -> None:
    """A row that w(t-1) alone (through Phi_x^{t,t} = I, which no control changes) already violates."""
    if not info["fixed"]:
        return
    dist = form
    h = info["h"]
    if dist.kind == "box":
        t_fix = float(np.sum(dist.rad[list(info["s"])] * np.abs(h)))
    elif dist.kind == "ball":
        t_fix = dist.sigma * float(np.linalg.norm(h))
    else:
        return  # the general polytope's multipliers decide; an infeasible step then says so
    width = (info["hi"] - info["lo"]) if info["side"] == 0 else np.inf
    if 2.0 * t_fix > width:
        raise InfeasibleError(
            f"the {'state' if info['kind'] == 0 else 'input'} constraint on rows {list(info['s'])} has width "
            f"{width:g}, but the disturbance w(k-1) alone moves x(k) over {2 * t_fix:g} along it: no "
            "controller keeps it for every disturbance in the set. Shrink the set or widen the constraint.")

def _batch(form: RobustForm, typ: str, members: list, n_crows: int) -> dict:
    na = len(members)
    p = max(len(info["s"]) for info in members)
    K = max(1, max(len(info["slots"]) for info in members))
    rows = np.full((na, p), n_crows, dtype=np.int64)
    P = np.zeros((na, p, p))
    h = np.zeros((na, p))
    nslot = np.zeros((na, K))
    wq, slot, coef = [], [], []
    for b, info in enumerate(members):
        k = len(info["s"])
        rows[b, :k] = info["rows"]
        P[b, :k, :k] = info["P"]
        h[b, :k] = info["h"]
        nslot[b, :info["nslot"].size] = info["nslot"]
        wq.append(info["wq"])
        slot.append(info["wslot"] + b * K)
        coef.append(info["wcoef"])
    bt = {"type": typ, "rows": rows, "P": P, "h": h, "nslot": nslot, "no_cost": not np.any(P),
          "wq": np.concatenate(wq), "slot": np.concatenate(slot), "coef": np.concatenate(coef),
          "side": np.array([info["side"] for info in members]),
          "bu": np.array([info["bu"] for info in members]), "bl": np.array([info["bl"] for info in members])}
    dist = form
    if typ == "box":
        rad = np.zeros((na, K))
        tfix = np.zeros(na)
        for b, info in enumerate(members):
            for (_g, j), q in info["slots"].items():
                rad[b, q] = dist.rad[j]
            tfix[b] = float(np.sum(dist.rad[info["fixed"]] * np.abs(info["h"]))) if info["fixed"] else 0.0
        bt.update(rad=rad, tfix=tfix)
    elif typ == "ball":
        bt.update(sigma=dist.sigma, nu=np.array([info["nslot"][0] if info["nslot"].size else 1.0
                                                    for info in members]),
                  kappa2=np.array([float(np.sum(info["h"] ** 2)) if info["fixed"] else 0.0
                                   for info in members]))
    else:
        bt["conic"] = conic_template(form, members, p, K)
    return bt

