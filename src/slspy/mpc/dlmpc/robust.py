"""Robust DLMPC: the distributed ADMM of :mod:`slspy.mpc.dlmpc` for polytopic and locally bounded disturbances.

The problem is the centralized robust SLS-MPC problem of ``docs/mpc.md``
(the SLS-MATLAB toolbox's ``rmpc_distributed``): the maps ``Psi`` are the
block-lower-triangular response from ``[x(0); w(0); ...; w(T-2)]`` to the
trajectory, every block localized, and every constraint row ``H_r z <= h_r``
of the nominal prediction is tightened over the disturbance set,

    H_r Psi_x0 x(0) + tau_r(H_r Psi_w) <= h_r,

with ``tau`` the support function of the set (``sigma ||.||_2`` for a locally
bounded disturbance, ``min {xi' g : xi >= 0, xi' Gbar = .}`` for a polytope, exact: as in the
centralized solver, ``xi`` lives on every row of ``Gbar`` in the coupling
components the row reaches, see :func:`_coupling_components`). The cost is that of
the nominal prediction (``x(0)`` columns only).

ADMM splits it as the nominal solver does:

* **column agents** ``(i, j)``: column ``j`` of block column ``i`` (``i = 0``:
  ``x(0)``, ``i >= 1``: ``w(i-1)``) obeys the nominal achievability with the
  horizon ``T - i`` (``Phi_x^{i,i} = I``, ``Phi_x^{k+1,i} = A Phi_x^{k,i} +
  B2 Phi_u^{k,i}``): its update is the nominal column projection (the same
  null-space bases, :func:`slspy.mpc.dlmpc.columns._column_classes`). Disturbance
  columns no constraint row can see are left out (they are free).
* **row agents**: the nominal agents (each constraint row of ``K_x``/``K_u``
  in an agent of its own, which also takes the cost rows inside its support,
  or in a cost agent whose support contains it) at every time; a constraint
  agent also holds the copies of its rows of every disturbance block it can
  reach. Its update is the exact prox
  ``argmin f_a + rho/2 ||Phi_a - V_a||^2`` over the tightened row: the
  ``x(0)`` part moves along ``x(0)|L_i`` only, the disturbance part only
  through ``c = h' W`` (the row's response to the disturbance, with the metric
  ``1 / sum_i h_i^2`` per entry), which reduces it to a scalar ``a = h' Psi_x0
  x(0)`` and the vector ``c``:

  - a box (diagonal ``G``, ``lower = -upper``): ``|a - mid| + sum_j rad_j |c_j|
    <= half-width`` (or ``a + ... <= upper`` one-sided) is a weighted l1 ball;
    its projection is a common soft threshold, found exactly from the sorted
    breakpoints of a piecewise-linear function;
  - locally bounded with a uniform metric (one state or input per row):
    ``c`` shrinks along itself; one monotone scalar equation (safeguarded
    Newton to machine precision);
  - anything else (a general ``G`` with its multipliers, coupled rows with a
    locally bounded set): all such agents of a chunk form one block-diagonal
    Clarabel QP / SOCP per iteration (exact, one solve per chunk).

Both phases are batched numpy over the agents of a chunk and run on slspy's
executors with identical results. The row agents enforce the rows backed off
by ``tolerance * (1 + |h_r|)`` so that, once the stopping rule holds, the
returned ``Psi`` (which satisfies the dynamics exactly) satisfies the
tightened rows with the original bounds: a step reported ``"optimal"`` is
robustly feasible.
"""


from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import check_memory
from slspy.exceptions import InvalidValueError, SolverError
from slspy.mpc.disturbances import as_disturbance_set
from slspy.mpc.dlmpc.agents import _AgentSet, _segment_sum
from slspy.mpc.dlmpc.columns import (
    ColumnData,
    _affine_chunk,
    _block_diagonal,
    _class_operators,
    _column_classes,
    _supports,
)
from slspy.mpc.dlmpc.nominal import DLMPCSolver
from slspy.mpc.dlmpc.polytope import conic_template, polytope_tightening
from slspy.mpc.dlmpc.registry import register_solver
from slspy.mpc.dlmpc.robust_layout import row_chunk_static
from slspy.mpc.dlmpc.robust_rows import RobustForm, _coupling_components, _robust_row_chunk
from slspy.mpc.dlmpc.startup import check_matrix, disturbance_start

__all__ = ["RobustDLMPCSolver"]


@register_solver("robust")
class RobustDLMPCSolver(DLMPCSolver):
    """Robust DLMPC: localized SLS-MPC for a polytopic or locally bounded disturbance, by distributed ADMM.

    Built by :func:`~slspy.mpc.dlmpc.make_dlmpc_solver` (or ``DLMPCSolver(...,
    disturbance=...)``, or directly, with the same parameters); the problem is the centralized robust problem of
    ``docs/mpc.md`` and :mod:`slspy.mpc.dlmpc.robust` describes the algorithm.

    Parameters
    ----------
    disturbance : DisturbanceSet or tuple
        A :class:`~slspy.mpc.PolytopicDisturbance`, a :class:`~slspy.mpc.LocallyBoundedDisturbance` (or any
        :class:`~slspy.mpc.DisturbanceSet` with a box, ball or polytope form), or the tuples
        ``("polytopic", G, lower, upper)`` (``lower <= G w(t) <= upper``) or
        ``("locally_bounded", sigma)`` (``||(w(0), ..., w(T-2))||_2 <= sigma``), converted to the sets.
    **others
        As :class:`~slspy.mpc.dlmpc.DLMPCSolver` (``rho``, ``adaptive_rho``,
        ``tolerance``, ``max_iterations``, ``executor``, ``chunk_size``,
        ``relaxation``).

    Notes
    -----
    Stopping rule: the nominal solver's residual tests (``||r|| <= eps (1e-3
    sqrt(p) + max(||Phi||, ||Psi||))``, ``||s|| <= eps (1e-3 sqrt(p) + ||rho
    Lambda||)``, over all copies and over the ``x(0)`` copies alone) and the
    returned ``Psi`` satisfies every tightened row with the original bounds
    (the row agents enforce the rows backed off by ``eps (1 + |h_r|)``).
    ``DLMPCStep.constraint_violation`` is the largest violation of a
    tightened row by ``Psi`` (0 when ``"optimal"``).

    The cold start's disturbance responses are built on the first cold solve
    (:mod:`slspy.mpc.dlmpc.startup`, once per solver and per column class);
    ``startup_time`` and ``startup_classes`` say what that cost, and the
    step's ``setup_time`` reports it apart.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.mpc.dlmpc import DLMPCSolver
    >>> from slspy.mpc.plants import pendulum_chain
    >>> plant = pendulum_chain(3)
    >>> n, m = plant.B2.shape
    >>> solver = DLMPCSolver(plant.A, plant.B2, np.eye(n), np.eye(m), horizon=4, locality=3,
    ...                      state_K=np.eye(n), state_lower=-np.ones(n), state_upper=np.ones(n),
    ...                      input_K=None, input_lower=None, input_upper=None,
    ...                      disturbance=("polytopic", np.eye(n), -0.05, 0.05))
    >>> step = solver.solve(np.full(n, 0.3))
    >>> type(solver).__name__, step.status, step.constraint_violation
    ('RobustDLMPCSolver', 'optimal', 0.0)
    """

    #: the robust maps have ``T (T - 1) / 2`` disturbance blocks besides the nominal ones (measured peak: about
    #: 700 bytes per entry on the pendulum chains, with a margin)
    _bytes_per_entry = 1200.0

    #: bytes per multiplier of a general polytope (its template entries, equations and Clarabel data; about
    #: 2300 measured on pendulum chains of 5 and 10 pendula with a G linking the chain)
    _bytes_per_multiplier = 3000.0

    def _map_blocks(self) -> int:
        T = self.horizon
        return (T - 1) + T * (T - 1) // 2

    def _check_memory(self, M: sp.csr_array, Mu: sp.csr_array) -> None:
        """The maps' estimate, and a general polytope's multipliers: a G that links the whole network gives
        every constraint row multipliers on all of it (quadratic in the network), refused up front."""
        super()._check_memory(M, Mu)
        if self._form.kind != "polytope":
            return
        n = self.n_states
        label, rows, _ = _coupling_components(self._form.Gbar)
        per_component = np.array([len(r) for r in rows], dtype=float)
        component = sp.csr_array((np.ones(n), (np.arange(n), label)), shape=(n, per_component.size))
        count = 0.0
        for K, mask in ((self._Kx, M), (self._Ku, Mu)):
            if K.shape[0]:
                reach = sp.csr_array(abs(sp.csr_array(K)) @ mask)
                touched = sp.csr_array(reach @ component)
                touched.data[:] = 1.0
                count += float(np.asarray(touched.sum(axis=0)).ravel() @ per_component)
        T = self.horizon
        multipliers = 2.0 * (T * (T - 1) // 2) * count  # both sides of a row, every disturbance block
        check_memory(self._bytes_per_multiplier * multipliers,
                     f"robust DLMPC's multipliers of the polytope ({multipliers:.3g}: every row of G in the "
                     "coupling components a constraint row reaches)",
                     advice="Use a G whose rows couple few states (a box is one component per state), or "
                            "method='centralized' on a smaller network.")

    def _parse_disturbance(self, disturbance: Any, n: int) -> Any:
        if disturbance is None:
            raise InvalidValueError("RobustDLMPCSolver needs a disturbance; use DLMPCSolver for the nominal problem.")
        disturbance = as_disturbance_set(disturbance, n)
        self._form = RobustForm.of(disturbance, n)
        return disturbance

    # ------------------------------------------------------------------ setup

    def _build(self) -> None:
        n, m, T, d = self.n_states, self.n_inputs, self.horizon, self.locality
        A, B2 = self._A, self._B2
        lx, ux, lu, uu = self._bounds
        M, Mu = _supports(A, B2, d)  # (n, n) state and (m, n) input locality
        self._check_memory(M, Mu)
        xs = _AgentSet(n, self._Qs, self._Kx, lx, ux, "state", max_constraints=1)
        us = _AgentSet(m, self._Rs, self._Ku, lu, uu, "input", max_constraints=1)
        self._agents = (xs, us)
        masks = (sp.csr_array(M), sp.csr_array(Mu))
        dims = (n, m)
        # ---- rows with a constraint, and the disturbance columns they can see
        cons_count = [np.zeros(n, dtype=np.int64), np.zeros(m, dtype=np.int64)]
        seen = np.zeros(n, dtype=bool)
        for kind, aset in enumerate((xs, us)):
            for a, s in enumerate(aset.supports):
                if aset.G[a].shape[0]:
                    cons_count[kind][list(s)] += 1
                    for i in s:
                        row = masks[kind]
                        seen[row.indices[row.indptr[i]:row.indptr[i + 1]]] = True
        seen_cols = np.flatnonzero(seen)
        count_w = cons_count  # a disturbance entry no constraint agent holds has no copy (weight 0)
        groups = [0] + list(range(1, T - 1)) if seen_cols.size else [0]
        # ---- column agents (group g, column j), chunked; psi ordered by chunk, class, member
        Mc, Muc = sp.csc_array(M), sp.csc_array(Mu)
        Mc.sort_indices()
        Muc.sort_indices()
        nx, nu = np.diff(Mc.indptr), np.diff(Muc.indptr)
        col_agents = [(0, j) for j in range(n)] + [(g, int(j)) for g in groups[1:] for j in seen_cols]
        Acsc, Bcsc = sp.csc_array(A), sp.csc_array(B2)
        Acsc.sort_indices()
        Bcsc.sort_indices()
        cache: dict = {}
        columns = ColumnData(Mc, Muc, Acsc, Bcsc)  # the local blocks, shared by every block column
        cbounds = list(range(0, len(col_agents), self.chunk_size)) + [len(col_agents)]
        ptr = np.full((T - 1, n), -1, dtype=np.int64)
        self._col_chunks = []
        offset = 0
        for q in range(len(cbounds) - 1):
            members = col_agents[cbounds[q]:cbounds[q + 1]]
            classes = []
            for g in sorted({g for g, _ in members}):
                cols = [j for gg, j in members if gg == g]
                counts = (xs.count, us.count) if g == 0 else count_w
                for cls in _column_classes(cols, T - g, columns, counts[0], counts[1], cache, d):
                    cls["group"] = g
                    classes.append(cls)
            base = offset
            blocks, offs = [], []
            for cls in classes:
                ptr[cls["group"], cls["cols"]] = offset + np.arange(cls["cols"].size) * cls["p"]
                offset += cls["cols"].size * cls["p"]
                for op, off in _class_operators(cls):
                    blocks.append(op)
                    offs.append(off)
            self._col_chunks.append({"op": _block_diagonal(blocks),
                                     "off": np.concatenate(offs), "entries": (base, offset)})
        nnz = offset
        self._nnz = nnz
        self._layout = (ptr, nx, nu, Mc, Muc, seen)
        # position of (i, j) inside column j's mask list, per row i (CSR order)
        pos = []
        for Mk, Mck in ((M, Mc), (Mu, Muc)):
            counts = np.diff(Mck.indptr)
            P_ = sp.csc_array((1.0 + np.arange(Mck.nnz) - np.repeat(Mck.indptr[:-1], counts), Mck.indices,
                               Mck.indptr), shape=Mk.shape).tocsr()
            P_.sort_indices()
            pos.append(P_)

        def entries(g: int, kind: int, t: int, i: int, cols: np.ndarray, where: np.ndarray) -> np.ndarray:
            """psi positions of row ``i`` of block (g, kind, time t), columns ``cols`` at mask positions ``where``."""
            if kind == 0:  # Phi_x^{t,g} = X_{t-g+1}: local index t - g - 1 among X_2..
                return ptr[g, cols] + (t - g - 1) * nx[cols] + where
            return ptr[g, cols] + (T - g - 1) * nx[cols] + (t - g) * nu[cols] + where

        def row_cols(kind: int, i: int) -> tuple[np.ndarray, np.ndarray]:
            P_ = pos[kind]
            sl = slice(P_.indptr[i], P_.indptr[i + 1])
            return P_.indices[sl], P_.data[sl].astype(np.int64) - 1

        # ---- the nominal prediction (group 0) and the entry weights, for every row at once per (kind, time):
        # each trajectory entry's terms keep their order (np.bincount then sums them as one row at a time would)
        traj_e, traj_i, traj_c = [], [], []
        count_entry = np.zeros(nnz)
        for kind in (0, 1):
            P_ = pos[kind]
            rows_all = np.repeat(np.arange(dims[kind]), np.diff(P_.indptr))
            cols_all, where_all = P_.indices.astype(np.int64), P_.data.astype(np.int64) - 1
            for t in (range(1, T) if kind == 0 else range(T - 1)):
                traj_e.append(entries(0, kind, t, -1, cols_all, where_all))
                traj_i.append((t - 1) * n + rows_all if kind == 0 else (T - 1) * n + t * m + rows_all)
                traj_c.append(cols_all)
            for g in groups:
                keep = seen[cols_all] if g else np.ones(cols_all.size, dtype=bool)
                weight = (self._agents[kind].count if g == 0 else count_w[kind])[rows_all[keep]]
                for t in (range(g + 1, T) if kind == 0 else range(g, T - 1)):
                    count_entry[entries(g, kind, t, -1, cols_all[keep], where_all[keep])] = weight
        self._traj_e = np.concatenate(traj_e)
        self._traj = np.concatenate(traj_i)
        self._ecol = np.concatenate(traj_c)
        # ---- row agents at every time; constraint agents also copy their rows' disturbance blocks
        agent_list = []
        for kind, aset in ((0, xs), (1, us)):
            for a in sorted(range(len(aset.supports)), key=lambda a: aset.supports[a][0]):
                for kk in range(T - 1):
                    agent_list.append((kind, a, kk))
        n_chunks = len(self._col_chunks)
        bounds = np.linspace(0, len(agent_list), n_chunks + 1).round().astype(np.int64)
        copy_entry, copy_col = [], []
        self._row_chunks = []
        self._checks = []  # per constraint agent: what the stopping rule evaluates on Psi
        start = 0
        for q in range(n_chunks):
            chunk = agent_list[bounds[q]:bounds[q + 1]]
            static, ce, cc_col, checks = row_chunk_static(self._agents, self._form, self.tolerance, chunk, row_cols,
                                                          entries, seen, groups, start)
            self._row_chunks.append(static)
            copy_entry.extend(ce)
            copy_col.extend(cc_col)
            self._checks.extend(checks)
            start += sum(x.size for x in ce)
        self._copy_entry = np.concatenate(copy_entry).astype(np.int64)
        self._copy_col = np.concatenate(copy_col).astype(np.int64)
        got = np.bincount(self._copy_entry, minlength=nnz)
        if not np.array_equal(got, count_entry):  # the layout's own invariant: every entry has its copies
            raise SolverError("robust DLMPC layout error: copies and weights disagree (please report).")
        self._count_entry = count_entry
        self._unit_counts = bool(np.all(count_entry == 1.0))
        self._check_data()
        is_x0 = np.zeros(self._copy_entry.size, dtype=bool)
        for st in self._row_chunks:
            lo = st["copies"][0]
            is_x0[lo:lo + st["n_cost"] + st["n_cx"]] = True
        self._balance_copies = np.flatnonzero(is_x0)
        # the cold start's disturbance responses: built on the first cold start (startup.py), then kept
        self._w_start: tuple | None = None
        self._start_inputs = (col_agents[n:], ptr, columns) if self._n_checks else None
        self.startup_time = 0.0
        self.startup_classes = 0

    def _cold_start(self) -> np.ndarray:
        psi = self._col_phase(np.zeros(self._nnz))
        if self._w_start is None:
            self._w_start = self._build_start()
        psi[self._w_start[0]] = self._w_start[1]
        return psi

    def _build_start(self) -> tuple[np.ndarray, np.ndarray]:
        """The cold start's disturbance responses (once per solver; its time is the step's ``setup_time``)."""
        started = time.perf_counter()
        if self._start_inputs is None:
            got: tuple = (np.zeros(0, dtype=np.int64), np.zeros(0), 0)
        else:
            columns, ptr, data = self._start_inputs
            got = disturbance_start(columns, ptr, data, horizon=self.horizon, locality=self.locality,
                                    check_map=check_matrix(self._chk, self._n_checks, self._nnz))
        self._start_inputs = None  # the column data are no longer needed
        self.startup_classes = got[2]
        self.startup_time = time.perf_counter() - started
        self._setup_seconds += self.startup_time
        return got[0], got[1]

    def _check_data(self) -> None:
        """Index arrays to evaluate every tightened row on ``Psi`` (the stopping rule and the reported violation)."""
        checks = self._checks
        self._n_checks = len(checks)
        if not checks:
            return
        ce = self._copy_entry
        x_e, x_col, x_coef, x_agent, w_e, w_coef, w_slot = [], [], [], [], [], [], []
        kmax = max(1, max(len(c["slots"]) for c in checks))
        rad = np.zeros((len(checks), kmax))
        for b, c in enumerate(checks):
            for local, hv in zip(c["x_local"], c["h"]):  # the x(0) part: this agent's copies, row by row
                where = c["x_off"] + local
                x_e.append(ce[where])
                x_col.append(self._copy_col[where])
                x_coef.append(np.full(where.size, hv))
                x_agent.append(np.full(where.size, b))
            w_e.append(ce[c["w_off"] + c["wq"]])
            w_coef.append(c["wcoef"])
            w_slot.append(c["wslot"] + b * kmax)
            if self._form.kind == "box":
                for (_g, j), q in c["slots"].items():
                    rad[b, q] = self._form.rad[j]
        self._chk = {
            "x_e": np.concatenate(x_e), "x_col": np.concatenate(x_col), "x_coef": np.concatenate(x_coef),
            "x_agent": np.concatenate(x_agent), "w_e": np.concatenate(w_e), "w_coef": np.concatenate(w_coef),
            "w_slot": np.concatenate(w_slot), "K": kmax, "rad": rad,
            "hi": np.array([c["hi"] for c in checks]), "lo": np.array([c["lo"] for c in checks]),
            "fixed_box": np.array([float(np.sum(self._form.rad[c["fixed"]] * np.abs(c["h"])))
                                   if (c["fixed"] and self._form.kind == "box") else 0.0 for c in checks]),
            "kappa2": np.array([float(np.sum(c["h"] ** 2)) if c["fixed"] else 0.0 for c in checks]),
        }
        if self._form.kind == "polytope":
            self._lp = conic_template(self._form, checks, max(len(c["s"]) for c in checks), kmax)

    # ------------------------------------------------------------------ the ADMM hooks

    def _step_data(self, x0: np.ndarray) -> tuple:
        xc = x0[self._copy_col]
        c_cost, c_cons, total, count = [], [], 0.0, 0
        for st in self._row_chunks:
            lo = st["copies"][0]
            n0, n1 = lo + st["n_cost"], lo + st["n_cost"] + st["n_cx"]
            cq = _segment_sum(st["cost"], xc[lo:n0] ** 2) if st["cost"] is not None else np.zeros(0)
            cc = np.bincount(st["cseg"], weights=xc[n0:n1] ** 2, minlength=st["n_crows"])
            c_cost.append(cq)
            c_cons.append(cc)
            total += float(cq.sum() + cc.sum())
            count += cq.size + cc.size
        scale = math.sqrt(total / max(1, count))
        if not scale > 0:
            scale = 1.0
        xc = xc / scale
        s2 = scale * scale
        return xc, [(cq / s2, cc / s2) for cq, cc in zip(c_cost, c_cons)], scale

    def _col_phase(self, vbar: np.ndarray) -> np.ndarray:
        items = [(st, vbar[st["entries"][0]:st["entries"][1]]) for st in self._col_chunks]
        return np.concatenate(self._executor.map(_affine_chunk, items))

    def _row_phase(self, V: np.ndarray, data: tuple, rho: float) -> np.ndarray:
        xc, c, scale = data
        items = [(st, V[st["copies"][0]:st["copies"][1]], xc[st["copies"][0]:st["copies"][1]], cq, rho, scale)
                 for st, cq in zip(self._row_chunks, c)]
        return np.concatenate(self._executor.map(_robust_row_chunk, items))

    def _trajectory(self, psi: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, m, T = self.n_states, self.n_inputs, self.horizon
        flat = np.bincount(self._traj, weights=psi[self._traj_e] * x0[self._ecol], minlength=(T - 1) * (n + m))
        x_pred = np.vstack([x0[None, :], flat[:(T - 1) * n].reshape(T - 1, n)])
        u_pred = flat[(T - 1) * n:].reshape(T - 1, m).copy()
        return x_pred, u_pred

    def block(self, i: int, k: int, *, inputs: bool = False, psi: np.ndarray | None = None) -> np.ndarray:
        """The block ``Phi_x^{k,i}`` (``inputs``: ``Phi_u^{k,i}``) of ``Psi`` (default: the last solve's), dense.

        Block column ``i = 0`` is the response to ``x(0)``, ``i >= 1`` to ``w(i-1)``; ``Phi_x^{i,i} = I``. The
        disturbance columns no constraint row can see are not part of the problem and are returned as 0.
        """
        psi = self._psi if psi is None else np.asarray(psi, dtype=float)
        if psi is None:
            raise InvalidValueError("no solve yet: call solve(x0) first or pass psi.")
        T, n = self.horizon, self.n_states
        rows = self.n_inputs if inputs else n
        last = T - 2 if inputs else T - 1
        if not (0 <= i <= T - 1 and i <= k <= last):
            raise InvalidValueError(f"no block ({k}, {i}): need 0 <= i <= k <= {last}.")
        if not inputs and k == i:
            return np.eye(n)
        ptr, nx, nu, Mc, Muc, _seen = self._layout
        out = np.zeros((rows, n))
        if i > T - 2:
            return out
        for j in np.flatnonzero(ptr[i] >= 0):
            if inputs:
                start = ptr[i, j] + (T - i - 1) * nx[j] + (k - i) * nu[j]
                out[Muc.indices[Muc.indptr[j]:Muc.indptr[j + 1]], j] = psi[start:start + nu[j]]
            else:
                start = ptr[i, j] + (k - i - 1) * nx[j]
                out[Mc.indices[Mc.indptr[j]:Mc.indptr[j + 1]], j] = psi[start:start + nx[j]]
        return out

    def tightened_rows(self, psi: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every constraint row at every time, evaluated on ``psi`` (one entry per constraint agent).

        Returns ``(a, tau_up, tau_low)``: the nominal value ``a = h' Psi_x0 x(0)`` and the tightenings of
        the upper and lower sides; the row holds for every disturbance in the set when
        ``lower + tau_low <= a <= upper - tau_up``.
        """
        chk = self._chk
        na = self._n_checks
        a = np.bincount(chk["x_agent"], weights=chk["x_coef"] * psi[chk["x_e"]] * x0[chk["x_col"]], minlength=na)
        c = np.bincount(chk["w_slot"], weights=chk["w_coef"] * psi[chk["w_e"]], minlength=na * chk["K"])
        c = c.reshape(na, chk["K"])
        kind = self._form.kind
        if kind == "box":
            tau = np.sum(chk["rad"] * np.abs(c), axis=1) + chk["fixed_box"]
            return a, tau, tau
        if kind == "ball":
            tau = self._form.sigma * np.sqrt(np.sum(c * c, axis=1) + chk["kappa2"])
            return a, tau, tau
        return (a, *polytope_tightening(self._lp, c))

    def _robust_violation(self, psi: np.ndarray, x0: np.ndarray, *, relative: bool) -> float:
        if not self._n_checks:
            return 0.0
        a, tau_up, tau_low = self.tightened_rows(psi, x0)
        hi, lo = self._chk["hi"], self._chk["lo"]
        with np.errstate(invalid="ignore"):
            above = a + tau_up - hi
            below = lo + tau_low - a
            if relative:
                above = above / (1.0 + np.abs(hi))
                below = below / (1.0 + np.abs(lo))
            worst = np.fmax(np.where(np.isfinite(hi), above, -np.inf), np.where(np.isfinite(lo), below, -np.inf))
        return float(np.max(worst, initial=-np.inf))

    def _accepts(self, psi: np.ndarray, x0: np.ndarray) -> bool:
        return self._robust_violation(psi, x0, relative=True) <= 0.0

    def _final_violation(self, psi: np.ndarray, x0: np.ndarray, x_pred: np.ndarray, u_pred: np.ndarray) -> float:
        return max(0.0, self._robust_violation(psi, x0, relative=False))
