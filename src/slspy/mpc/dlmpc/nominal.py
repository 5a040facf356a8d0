"""The nominal DLMPC solver: setup (agents, column projections, copy layout) and the solve of one step."""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_flag, as_matrix, check_memory, check_numeric
from slspy.exceptions import DimensionError, InvalidValueError, NotSupportedError
from slspy.mpc.dlmpc.admm import run_admm
from slspy.mpc.dlmpc.agents import _AgentSet, _row_chunk, _row_static, _segment_sum
from slspy.mpc.dlmpc.columns import ColumnData, _col_chunk, _column_classes, _supports
from slspy.mpc.dlmpc.options import (
    DLMPCStep,
    _as_bounds,
    _as_constraint_matrix,
    _as_int,
    _as_positive,
    check_options,
)
from slspy.mpc.dlmpc.registry import register_solver, solver_class
from slspy.synthesis.core.executors import make_executor

__all__ = ["DLMPCSolver"]


class _Construction(type):
    """``DLMPCSolver(..., disturbance=W)`` is :func:`~slspy.mpc.dlmpc.make_dlmpc_solver`: the robust solver.

    The documented call builds the solver the factory picks (the robust class registers itself in
    :mod:`slspy.mpc.dlmpc.registry`, so this module never imports it); every subclass is constructed as usual.
    """

    def __call__(cls, *args: Any, **kwargs: Any) -> Any:
        if cls is DLMPCSolver and kwargs.get("disturbance") is not None:
            return solver_class(kwargs["disturbance"])(*args, **kwargs)
        return super().__call__(*args, **kwargs)


@register_solver("nominal")
class DLMPCSolver(metaclass=_Construction):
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
        robust DLMPC: the constructor returns a
        :class:`~slspy.mpc.dlmpc.RobustDLMPCSolver`, as :func:`~slspy.mpc.dlmpc.make_dlmpc_solver` does.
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
    (``tests/mpc/test_dlmpc.py``). ``solve(x0, warm_start=True)`` starts from the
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
        started = time.perf_counter()
        self._build()
        #: seconds the constructor spent compiling the agents and the column projections
        self.build_time = time.perf_counter() - started
        self._setup_seconds = 0.0
        self._psi: np.ndarray | None = None
        self._lam: np.ndarray | None = None
        self._rho = self.rho0

    # ------------------------------------------------------------------ setup

    def _parse_disturbance(self, disturbance: Any, n: int) -> Any:
        """The nominal solver has no disturbance (the robust subclass overrides this)."""
        if disturbance is not None:
            raise NotSupportedError("this solver is the nominal DLMPC; build robust DLMPC with "
                                    "make_dlmpc_solver(..., disturbance=...) or RobustDLMPCSolver.")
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
        M, Mu = _supports(A, B2, d)  # (n, n) state and (m, n) input locality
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
        columns = ColumnData(Mc, Muc, Acsc, Bcsc, keep=False)  # each column is needed once
        chunk_classes = [_column_classes(range(cbounds[q], cbounds[q + 1]), T, columns, xs.count,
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
        ce = self._copy_entry
        self._setup_seconds = 0.0  # one-off start-up work of this solve (robust DLMPC's first cold start)
        if not warm_start or self._psi is None:
            psi = self._cold_start()
            lam = np.zeros(ce.size)
            rho = self.rho0
        else:
            psi, lam, rho = self._psi.copy(), self._lam.copy(), self._rho
        data = self._step_data(x0)
        psi, lam, rho, status, it, r_norm, s_norm = run_admm(self, psi, lam, rho, data, x0)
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
                         input_correction=correction, setup_time=self._setup_seconds)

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
