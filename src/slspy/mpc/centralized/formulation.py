"""One compiled centralized SLS-MPC problem: cvxpy variables, constraints and cost, and its Clarabel re-solves."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

import slspy.mpc.centralized.limits as limits
from slspy.exceptions import (
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
    SolverError,
)
from slspy.mpc.centralized.achievability import _achievability
from slspy.mpc.centralized.blocks import Solution, _seen_columns, _sum_of_squares
from slspy.mpc.centralized.tightening import _Tightenings
from slspy.mpc.formulation import Support, left_map, locality_masks

__all__: list[str] = []


def _diagonal_gram(E: np.ndarray) -> bool:
    """Whether ``E E'`` is diagonal (the tube cost then keeps the columns of the maps apart)."""
    G = np.abs(np.asarray(E, dtype=float)) @ np.abs(np.asarray(E, dtype=float)).T
    return bool(np.count_nonzero(G - np.diag(np.diag(G))) == 0)


def _tube_cost(cp: Any, columns: list, tube: tuple, Q_sqrt: sp.sparray, R_sqrt: sp.sparray) -> Any:
    """``weight * sum_j sum_k ||Q_sqrt Phi_x^{k,j} E||_F^2 + ||R_sqrt Phi_u^{k,j} E||_F^2`` over the disturbance
    columns' blocks with variables (the identity blocks ``Phi^{j,j} = I`` add a constant, left out)."""
    weight, E = tube
    Et = sp.csr_array(np.asarray(E, dtype=float).T)
    # vec(S Phi E) = (E' (x) I) vec(S Phi): one right factor per weight
    right = {id(S): sp.csr_array(sp.kron(Et, sp.identity(S.shape[0], format="csr"))) for S in (Q_sqrt, R_sqrt)}
    terms = []
    for x_blocks, u_blocks in columns:
        for blocks, S in ((x_blocks, Q_sqrt), (u_blocks, R_sqrt)):
            for block in blocks:
                if block.expr is None or block.support.size == 0:
                    continue
                L = sp.csr_array(right[id(S)] @ left_map(S, block.support))
                terms.append(cp.sum_squares(L @ block.expr))
    return weight * sum(terms[1:], terms[0]) if terms else 0.0


class _Formulation(_Tightenings):
    r"""One compiled SLS-MPC problem (cvxpy + a persistent Clarabel solver).

    Block ``Phi_x^{k,i}`` maps the ``i``-th entry of ``[x(0); w(0); ...; w(T-2)]``
    to ``x(k)``; ``Phi_u^{k,i}`` likewise to ``u(k)``. The nominal problem uses
    block column ``i = 0`` only; the robust ones the whole block-lower-triangular
    response. Every block has the locality support of its kind and
    ``Phi_x^{i,i} = I``, ``Phi_x^{k+1,i} = A Phi_x^{k,i} + B_2 Phi_u^{k,i}``.
    Without locality and without disturbance the equivalent trajectory QP in
    ``x(1..T-1), u(0..T-2)`` is solved instead.
    """

    def __init__(
        self, *, A: sp.csr_array, B2: sp.csr_array, Q_sqrt: sp.csr_array, R_sqrt: sp.csr_array, horizon: int,
        locality: int | None, state_rows: tuple[sp.csr_array, np.ndarray],
        input_rows: tuple[sp.csr_array, np.ndarray], disturbance: Any, soft: bool, penalty: float,
        solver_options: dict[str, Any], nominal: tuple | None = None, terminal: tuple | None = None,
        elastic: bool = False, tube: tuple | None = None,
    ) -> None:
        import cvxpy as cp

        self._cp = cp
        # elastic: every constraint row (state, input, terminal) softened and the cost the sum of the slacks
        # alone, a phase-1 problem that says which rows cannot all be met (see infeasible_rows)
        soft = soft or elastic
        n, m, T = A.shape[0], B2.shape[1], horizon
        self.n, self.m, self.T = n, m, T
        self._solver_options = dict(solver_options)
        self._robust = disturbance is not None
        self._tube = tube is not None
        self._intervals = limits._box_intervals(disturbance, n)
        self._coupling: tuple | None = None  # the coupling components of a polytope (_dual_tightening)
        self.x0 = cp.Parameter(n, name="x0")
        Hx, hx = state_rows
        Hu, hu = input_rows
        cons: list[Any] = []
        # x(1), ..., x(T-1) and u(0), ..., u(T-2), stored as vectors (column-major) so that the cost is a
        # quadratic form of the variables themselves (cvxpy adds no auxiliary variables for it)
        x_vec = cp.Variable(n * (T - 1), name="x")
        u_vec = cp.Variable(m * (T - 1), name="u")
        X = cp.reshape(x_vec, (n, T - 1), order="F")
        U = cp.reshape(u_vec, (m, T - 1), order="F")
        self._X, self._U = X, U
        # The nominal trajectory: the trajectory QP without locality and disturbance; the maps (block column 0)
        # in the nominal localized problem; in the robust problems the trajectory QP restricted to the nominal
        # trajectories of the maps (``nominal``, see _NominalSubspaces), or the maps when that is not available.
        self._fixed = None if nominal is None else nominal[2]
        if nominal is not None and nominal[2] is not None:
            # S = {0}: the nominal trajectory is P x(0) (rows with one entry each: exact, e.g. zero at x(0) = 0)
            cons.append(x_vec == nominal[2][0] @ self.x0)
            cons.append(u_vec == nominal[2][1] @ self.x0)
        elif nominal is not None or (locality is None and disturbance is None):
            prev = cp.hstack([cp.reshape(self.x0, (n, 1), order="F"), X[:, :-1]]) if T > 2 else \
                cp.reshape(self.x0, (n, 1), order="F")
            cons.append(X == A @ prev + B2 @ U)
            if nominal is not None and nominal[0].shape[0]:
                C, CPu, _ = nominal
                cons.append(C @ u_vec == CPu @ self.x0)
        columns: list[Any] = [None]
        if locality is not None or disturbance is not None:
            mask_x, mask_u = locality_masks(A, B2, locality)
            self._sup_x, self._sup_u = Support.of(mask_x), Support.of(mask_u)
            # Condensed maps (Phi_x eliminated) make the KKT systems smaller and faster; the nominal column of
            # the robust problems, when it is solved as maps, keeps Phi_x as a variable (its rows carry x(0)
            # and, condensed, fill in and stall Clarabel on the toolbox's examples).
            if disturbance is None:
                columns = [_achievability(cp, cons, A, B2, T, (self._sup_x, self._sup_u), condensed=True)]
            else:
                if nominal is None:
                    columns = [_achievability(cp, cons, A, B2, T, (self._sup_x, self._sup_u), condensed=False)]
                # A disturbance column j that no constraint row can see (|H| supp Phi[:, j] = 0 for every
                # row) only adds free variables: achievability is column-separable, so it is left out.
                seen = _seen_columns(Hx, mask_x, n) | _seen_columns(Hu, mask_u, n)
                if terminal is not None:
                    seen |= _seen_columns(terminal[0], mask_x, n)
                if tube is not None and not _diagonal_gram(tube[1]):
                    seen[:] = True  # the tube cost ||Q Phi E||_F couples the columns that E E' couples
                keep = sp.diags(seen.astype(float))
                restricted = (Support.of(sp.csc_array(mask_x @ keep)), Support.of(sp.csc_array(mask_u @ keep)))
                columns += [_achievability(cp, cons, A, B2, T - i, restricted, condensed=True) for i in range(1, T)]
            if columns[0] is not None:  # x(k) = Phi_x^{k,0} x(0), u(k) = Phi_u^{k,0} x(0)
                x_blocks, u_blocks = columns[0]
                for k in range(1, T):
                    sup = x_blocks[k].support
                    cons.append(X[:, k - 1] == sup.row_selector() @ cp.multiply(self.x0[sup.cols],
                                                                                 x_blocks[k].expr))
                for k in range(T - 1):
                    sup = u_blocks[k].support
                    cons.append(U[:, k] == sup.row_selector() @ cp.multiply(self.x0[sup.cols], u_blocks[k].expr))
        self._columns = columns
        # constraints on the nominal trajectory, tightened for the disturbance
        self._slack = None
        if Hx.shape[0]:
            tight = self._tightening(cons, Hx, "x", disturbance)
            lhs = Hx @ X + (tight if tight is not None else 0)
            if soft:
                self._slack = cp.Variable((Hx.shape[0], T - 1), name="slack")  # no attribute: cvxpy would rename it
                cons.append(self._slack >= 0)
                cons.append(lhs <= hx[:, None] + self._slack)
            else:
                cons.append(lhs <= hx[:, None])
        self._input_slack = None
        if Hu.shape[0]:
            tight = self._tightening(cons, Hu, "u", disturbance)
            lhs = Hu @ U + (tight if tight is not None else 0)
            if elastic:
                self._input_slack = cp.Variable((Hu.shape[0], T - 1), name="input_slack")
                cons += [self._input_slack >= 0, lhs <= hu[:, None] + self._input_slack]
            else:
                cons.append(lhs <= hu[:, None])
        if elastic:  # the state and terminal slacks weigh `penalty` (0: rows that are soft anyway), inputs 1
            cost = 0.0
            if self._input_slack is not None:
                cost = cp.sum(self._input_slack)
        else:
            # the cost as quadratic forms: P = I (x) Q_sqrt' Q_sqrt on vec(X) (no auxiliary variables Q_sqrt X)
            cost = _sum_of_squares(cp, Q_sqrt, x_vec, T - 1) + _sum_of_squares(cp, R_sqrt, u_vec, T - 1)
        if tube is not None and not elastic:  # tube_weight * sum ||Q_sqrt Phi E||_F^2 + ||R_sqrt Phi_u E||_F^2
            cost = cost + _tube_cost(cp, columns[1:], tube, Q_sqrt, R_sqrt)
        if self._slack is not None:
            cost = cost + penalty * cp.sum(self._slack)
        self._terminal_slack = None
        if terminal is not None:  # F x(T-1) <= f, tightened; the gauge max(0, max_i F_i x / f_i) as a cost
            F, f, weight = terminal
            tight = self._tightening(cons, F, "x", disturbance, times=[T - 1])
            lhs = F @ X[:, T - 2] + (tight[:, 0] if tight is not None else 0)
            if soft:
                slack = self._terminal_slack = cp.Variable(F.shape[0], name="terminal_slack")
                cons += [slack >= 0, lhs <= f + slack]
                cost = cost + penalty * cp.sum(slack)
            else:
                cons.append(lhs <= f)
            if weight and not elastic:
                gauge = cp.Variable(name="terminal_gauge")
                cons += [gauge >= 0, sp.diags(1.0 / f) @ F @ X[:, T - 2] <= gauge]
                cost = cost + weight * gauge
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        # With second-order cones, cvxpy's parametrized (DPP) data cost memory of order (variables x entries of
        # x(0)), quadratic in the network (970 MB instead of 260 MB at 400 states, 21 GB at 2000); above the size
        # where the affine data model is read off, each step re-compiles instead (linear, and small next to the
        # Clarabel solve).
        self._ignore_dpp = bool(disturbance is not None and disturbance.second_order_cone
                                and n > limits._AFFINE_STATES)
        self._named = {"x": x_vec, "u": u_vec, "slack": self._slack, "terminal_slack": self._terminal_slack}
        self._offsets: dict[str, int] | None = None
        self._settings_obj = None
        self._fallbacks: tuple = ()
        self._solver: Any = None
        self._affine: tuple | None = None
        self._synced = False  # the persistent solver holds the affine model's values (then: partial updates)
        self._changed: tuple[np.ndarray, np.ndarray] = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        self.n_variables = int(sum(v.size for v in self.problem.variables()))
        self._named["input_slack"] = self._input_slack  # the elastic problem's
        self._elastic = elastic

    # -- solving -----------------------------------------------------------------
    def _settings(self, defaults: dict[str, Any] | None = None, **forced: Any) -> Any:
        """Clarabel settings: ``defaults``, then the user's ``solver_options``, then ``forced``."""
        import clarabel

        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for key, value in {**(defaults or {}), **self._solver_options, **forced}.items():
            if not hasattr(settings, key):
                raise InvalidValueError(f"unknown Clarabel setting {key!r} in solver_options.")
            try:
                setattr(settings, key, value)
            except TypeError:
                raise InvalidTypeError(f"solver_options[{key!r}] = {value!r} has the wrong type for Clarabel.") \
                    from None
        return settings

    def _data(self, x0: np.ndarray) -> dict[str, Any]:
        """cvxpy's Clarabel data at ``x0`` (the DPP cache makes this a sparse product after the first call)."""
        self.x0.value = x0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # cvxpy's own warnings; the status is checked by the caller
            data, _, _ = self.problem.get_problem_data(self._cp.CLARABEL, ignore_dpp=self._ignore_dpp)
        return data

    def _setup(self) -> None:
        """First call: variable offsets, settings, the fixed sparsity pattern and the persistent solver.

        The pattern of ``A`` is taken at a generic ``x0`` (every entry that any
        ``x0`` can make non-zero), so that each step only overwrites values
        (Clarabel's data update keeps the symbolic factorization and the
        equilibration of this first, generic data).
        """
        import clarabel
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import dims_to_solver_cones

        generic = 1.0 + np.random.default_rng(0).uniform(0.0, 1.0, self.n)
        data = self._data(generic)
        cols = data["param_prob"].var_id_to_col
        self._offsets = {name: cols[var.id] for name, var in self._named.items() if var is not None}
        # Without a tube cost, the robust problems' many optimal maps make Clarabel's iterative refinement spin
        # (about half of the solve time) without changing the answer (checked against the refined solve to 1e-10
        # on the examples). With one the optimum is unique and the unrefined solve often stops short
        # (InsufficientProgress) and is run again: refinement stays on (a 50-step pushed loop of the 3-mass chain,
        # horizon 11: 47 s unrefined, 31 s refined; without the tube cost 15 s and 19 s). The user's
        # solver_options override this default.
        defaults = {"iterative_refinement_enable": False} if self._robust and not self._tube else {}
        self._settings_obj = self._settings(defaults, presolve_enable=False, input_sparse_dropzeros=False)
        # faer's LDL fails (NumericalError) on some long-horizon robust problems that QDLDL solves (pendulum
        # chain, horizon 30, box disturbance): the other factorization first, then more regularization, shorter steps
        self._fallbacks = (self._settings(direct_solve_method="qdldl"),
                           self._settings(static_regularization_constant=1e-7),
                           self._settings(max_step_fraction=0.9))
        A = sp.csc_array(data["A"])
        A.sum_duplicates()
        A.sort_indices()
        self._A_pattern = A
        self._A_keys = np.repeat(np.arange(A.shape[1], dtype=np.int64), np.diff(A.indptr)) * A.shape[0] + A.indices
        self._P = sp.triu(data["P"]).tocsc() if "P" in data else sp.csc_array((data["c"].size, data["c"].size))
        self._cones = dims_to_solver_cones(data["dims"])
        try:
            self._solver = clarabel.DefaultSolver(self._P, data["c"], A, data["b"], self._cones, self._settings_obj)
        except Exception as exc:  # Clarabel raises plain exceptions on bad data
            raise SolverError(f"Clarabel refused the SLS-MPC problem ({exc}).") from None
        if self.n <= limits._AFFINE_STATES:
            self._affine = self._affine_model(generic, data)
        if self._affine is not None:
            _, Va, _, Vb, _ = self._affine
            self._changed = (np.flatnonzero(np.diff(Va.indptr)), np.flatnonzero(np.diff(Vb.indptr)))

    def _affine_data(self, x0: np.ndarray) -> dict[str, Any]:
        """The problem data at ``x0`` from the affine model."""
        a0, Va, b0, Vb, c0 = self._affine
        A = self._A_pattern.copy()
        A.data = a0 + Va @ x0
        return {"A": A, "b": b0 + Vb @ x0, "c": c0}

    def _affine_model(self, generic: np.ndarray, at_generic: dict[str, Any]) -> tuple | None:
        """The problem data as an affine function of ``x0``, read off at ``0`` and the unit vectors.

        DPP makes the data exactly affine in the parameter, so ``n + 1``
        evaluations determine it; each step is then two sparse products instead
        of cvxpy's re-application. The model is checked at the generic point
        (``None``, i.e. cvxpy every step, if it does not reproduce it).
        """
        def values(x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
            data = self._data(x0)
            A = self._on_pattern(data["A"])
            return None if A is None else (A.data, np.asarray(data["b"], dtype=float), np.asarray(data["c"]))

        base = values(np.zeros(self.n))
        if base is None:
            return None
        a0, b0, c0 = base
        da, db = [], []
        for j in range(self.n):
            unit = np.zeros(self.n)
            unit[j] = 1.0
            vals = values(unit)
            if vals is None or not np.array_equal(vals[2], c0):
                return None
            da.append(vals[0] - a0)
            db.append(vals[1] - b0)
        Va, Vb = sp.csr_array(np.column_stack(da)), sp.csr_array(np.column_stack(db))
        check = self._on_pattern(at_generic["A"])
        if check is None:
            return None
        scale = 1.0 + np.abs(check.data).max(initial=0.0)
        if np.abs(a0 + Va @ generic - check.data).max(initial=0.0) > 1e-12 * scale or \
                np.abs(b0 + Vb @ generic - at_generic["b"]).max(initial=0.0) > 1e-12 * (1 + np.abs(b0).max(initial=0)):
            return None
        return a0, Va, b0, Vb, c0

    def _on_pattern(self, A: Any) -> sp.csc_array | None:
        """``A`` with the first step's sparsity pattern (explicit zeros kept); ``None`` if it has other entries."""
        A = sp.csc_array(A)
        A.sum_duplicates()
        keys = np.repeat(np.arange(A.shape[1], dtype=np.int64), np.diff(A.indptr)) * A.shape[0] + A.indices
        where = np.searchsorted(self._A_keys, keys)
        if where.size and (where.max() >= self._A_keys.size or np.any(self._A_keys[where] != keys)):
            return None
        fixed = self._A_pattern.copy()
        fixed.data = np.zeros(fixed.nnz)
        fixed.data[where] = A.data
        return fixed

    def prepare(self) -> None:
        """Compile now (otherwise on the first :meth:`solve`)."""
        if self._offsets is None:
            self._setup()

    def solve(self, x0: np.ndarray) -> Solution:
        """Solve from ``x0``: cvxpy re-applies the parameter; the persistent Clarabel solver gets the new values."""
        import clarabel

        n, m, T = self.n, self.m, self.T
        if self._offsets is None:
            self._setup()
        if self._affine is not None:
            data = self._affine_data(x0)
            A = data["A"]
        else:
            data = self._data(x0)
            A = self._on_pattern(data["A"])
        result, status = None, ""
        if A is not None:
            try:
                if self._affine is not None and self._synced:
                    # only the entries that depend on x0 change (much cheaper than a full update)
                    changed_a, changed_b = self._changed
                    self._solver.update(A=(changed_a, A.data[changed_a]), **(
                        {"b": (changed_b, data["b"][changed_b])} if changed_b.size else {}))
                else:
                    self._solver.update(q=data["c"], A=A, b=data["b"])
                    self._synced = self._affine is not None
                result = self._solver.solve()
                status = str(result.status)
            except Exception:  # an update Clarabel refuses: solve afresh below
                self._synced = False
                result = None
        if result is None or not (status == "Solved" or "Infeasible" in status):
            # The robust problems have many optimal maps (only the tightening they produce matters), which can
            # stall the interior-point method; then Clarabel is run afresh, with the other factorization (QDLDL),
            # with more regularization and with shorter steps, before giving up.
            A_data = sp.csc_array(data["A"])
            almost = None  # the first inaccurate solution, used when no later attempt solves
            if status == "AlmostSolved":
                almost = (result, status)
            for settings in (self._settings(), *self._fallbacks):
                try:
                    solver = clarabel.DefaultSolver(self._P, data["c"], A_data, data["b"], self._cones, settings)
                    result = solver.solve()
                except Exception as exc:  # Clarabel raises plain exceptions on bad data
                    raise SolverError(f"Clarabel failed on the SLS-MPC problem ({exc}).") from None
                status = str(result.status)
                if status == "Solved" or "Infeasible" in status:
                    break
                if status == "AlmostSolved" and almost is None:
                    almost = (result, status)
            else:
                if almost is not None:
                    result, status = almost
        if "Infeasible" in status:
            raise InfeasibleError("the SLS-MPC problem is infeasible")
        if status not in ("Solved", "AlmostSolved"):
            raise SolverError(f"Clarabel stopped with status {status} on the SLS-MPC problem (also with QDLDL, more "
                              "regularization and shorter steps); try soft_constraints=True or looser solver_options.")
        if status == "AlmostSolved":
            warnings.warn("Clarabel reports an inaccurate solution of the SLS-MPC problem.",
                          InaccurateSolutionWarning, stacklevel=3)
        z = np.asarray(result.x)

        def value(name: str, shape: tuple[int, int]) -> np.ndarray:
            start = self._offsets[name]
            return z[start:start + shape[0] * shape[1]].reshape(shape, order="F")

        if self._fixed is not None:  # S = {0}: the nominal trajectory is P x(0), exactly
            x_pred = np.vstack([x0[None, :], (self._fixed[0] @ x0).reshape((T - 1, n))])
            u_pred = (self._fixed[1] @ x0).reshape((T - 1, m))
        else:
            x_pred = np.vstack([x0[None, :], value("x", (n, T - 1)).T])
            u_pred = value("u", (m, T - 1)).T.copy()
        slack = 0.0 if self._slack is None else float(max(0.0, value("slack", self._slack.shape).max()))
        if self._terminal_slack is not None:
            slack = max(slack, float(value("terminal_slack", (self._terminal_slack.size, 1)).max()))
        slacks = None
        if self._elastic:
            slacks = tuple(np.zeros((0, T - 1)) if var is None else value(name, var.shape)
                           for name, var in (("slack", self._slack), ("input_slack", self._input_slack)))
            tv = self._terminal_slack
            slacks += (np.zeros(0) if tv is None else value("terminal_slack", (tv.size, 1))[:, 0],)
        return Solution(x_pred=x_pred, u_pred=u_pred, status="optimal" if status == "Solved" else
                        "optimal_inaccurate", iterations=int(result.iterations), max_slack=slack, slacks=slacks)
