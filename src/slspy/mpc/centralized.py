"""Centralized SLS-MPC: one cvxpy problem per controller, compiled once, re-solved with Clarabel each step (private).

The measured state ``x(0)`` is a cvxpy ``Parameter`` and the problem is DPP,
so a re-solve only re-applies the parameter to the cached problem data
and calls the solver. The robust problems keep one compiled problem per
nominal subspace (which depends on the zero entries of ``x(0)``; see
:class:`CentralizedProblem`). docs/mpc.md, "How the centralized solve works".
"""

from __future__ import annotations

import warnings
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import (
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
    SolverError,
)
from slspy.mpc.constraints import EllipsoidalDisturbance, LocallyBoundedDisturbance, PolytopicDisturbance
from slspy.mpc.formulation import Support, left_map, locality_masks

__all__ = ["CentralizedProblem", "signed_rows", "memory_estimate", "infeasible_rows"]

#: Up to this many states the data's dependence on x(0) is read off once (n + 1 cvxpy evaluations at setup).
_AFFINE_STATES = 100
#: The robust problems' nominal subspaces (dense linear algebra, SVDs of size m (T-1)) are used up to this many
#: states and predicted inputs; above, the nominal column is solved as maps.
_SUBSPACE_STATES = 100
_SUBSPACE_INPUTS = 1000
#: Compiled problems (and subspace bases) kept for the zero patterns of x(0) met most recently.
_SUBSPACE_CACHE = 8


#: Peak bytes of the centralized solve (cvxpy, its data, Clarabel), measured on the pendulum chains and the
#: toolbox's examples and rounded up: per scalar of the trajectory QP, per map entry, per entry of the
#: vec(n x n) / vec(rows x n) index arrays of the maps, and per map entry and state of the affine data model
#: (n + 1 evaluations of the data, up to _AFFINE_STATES states).
_BYTES_TRAJECTORY, _BYTES_MAP_ENTRY, _BYTES_INDEX, _BYTES_AFFINE = 600.0, 3500.0, 16.0, 400.0


def memory_estimate(A: sp.csr_array, B2: sp.csr_array, *, horizon: int, locality: int | None,
                    state_rows: tuple[sp.csr_array, np.ndarray], input_rows: tuple[sp.csr_array, np.ndarray],
                    disturbance: Any, terminal: tuple | None = None) -> float:
    """Bytes the centralized problem will need (an estimate, from sizes only: nothing large is built).

    The trajectory QP (no locality, no disturbance) is linear in the plant's non-zeros; the maps are
    ``blocks * (|supp Phi_x| + |supp Phi_u|)`` entries (``T - 1`` blocks nominal, ``T - 1 + T (T - 1) / 2``
    robust), plus index arrays over ``vec`` of ``n x n`` and ``rows x n`` matrices (so quadratic in ``n``).
    """
    n, m, T = A.shape[0], B2.shape[1], horizon
    Hx, Hu = state_rows[0], input_rows[0]
    q = Hx.shape[0] + Hu.shape[0] + (0 if terminal is None else terminal[0].shape[0])
    if locality is None and disturbance is None:
        units = (T - 1) * (n + m + A.nnz + B2.nnz + Hx.nnz + Hu.nnz + q)
        return _BYTES_TRAJECTORY * units
    if locality is None:
        entries_per_block = float(n) * n + float(m) * n
    else:
        mask_x, mask_u = locality_masks(A, B2, locality)
        entries_per_block = float(mask_x.nnz + mask_u.nnz)
    blocks = (T - 1) + (0 if disturbance is None else T * (T - 1) // 2)
    entries = blocks * entries_per_block
    affine = _BYTES_AFFINE * entries * n if n <= _AFFINE_STATES else 0.0
    if isinstance(disturbance, PolytopicDisturbance) and _box_intervals(disturbance, n) is None:
        # the multipliers of a general polytope (and about as many equations; neither depends on x(0)): per
        # block, every row of Gbar in the coupling components each constraint row reaches (_dual_tightening)
        per_block = _multiplier_count(disturbance, n, Hx, Hu, None if locality is None else (mask_x, mask_u))
        entries += 2.0 * (T * (T - 1) // 2) * per_block
    return _BYTES_MAP_ENTRY * entries + _BYTES_INDEX * float(n) * (n + q) + affine


def _multiplier_count(dist: PolytopicDisturbance, n: int, Hx: sp.csr_array, Hu: sp.csr_array,
                      masks: tuple | None) -> float:
    """Multipliers of one disturbance block of :meth:`_Formulation._dual_tightening`, from the patterns only.

    ``masks`` are the locality supports of ``Phi_x``, ``Phi_u`` (``None``: no locality, every entry reached).
    """
    Gbar, _ = _signed_polytope(dist)
    entry_of, row_of = _coupling_components(Gbar, n)
    rows_per_component = np.asarray(row_of.sum(axis=0)).ravel()
    total = 0.0
    for k, H in enumerate((Hx, Hu)):
        if H.shape[0] == 0:
            continue
        if masks is None:
            total += float(np.count_nonzero(_row_used(H))) * float(rows_per_component.sum())
        else:
            touched = _ones(_ones(_ones(H) @ masks[k]) @ entry_of)
            total += float(touched.sum(axis=0) @ rows_per_component)
    return total


def signed_rows(K: sp.csr_array, lower: np.ndarray, upper: np.ndarray) -> tuple[sp.csr_array, np.ndarray]:
    """``H v <= h`` from ``lower <= K v <= upper``: finite upper rows as ``K_r``, finite lower rows as ``-K_r``."""
    up = np.flatnonzero(np.isfinite(upper))
    lo = np.flatnonzero(np.isfinite(lower))
    H = sp.csr_array(sp.vstack([K[up], -K[lo]], format="csr")) if up.size + lo.size else sp.csr_array((0, K.shape[1]))
    return H, np.concatenate([upper[up], -lower[lo]])


@dataclass(frozen=True)
class Solution:
    """What one centralized solve returns (turned into an MPCResult by SLSMPC)."""

    x_pred: np.ndarray
    u_pred: np.ndarray
    status: str
    iterations: int
    max_slack: float
    #: ``elastic`` problems: the slacks ``(state (rows, T-1), input (rows, T-1), terminal (rows,))``
    slacks: tuple | None = None


class _Block:
    """One masked matrix: its entries on ``support`` as a cvxpy expression (``None``: the constant identity)."""

    def __init__(self, cp: Any, support: Support, *, expr: Any = None, identity: bool = False,
                 nonneg: bool = False, affine: tuple | None = None) -> None:
        self.support = support
        self.affine = affine  # (M, z, c): the entries are M z + c for a cvxpy variable z (condensed blocks)
        self.identity = identity
        if identity:
            self.expr = None
        elif expr is not None:
            self.expr = expr
        else:
            self.expr = cp.Variable(support.size, nonneg=nonneg)

    def left(self, cp: Any, M: sp.csr_array) -> Any:
        """``M Phi`` as a ``(q, n)`` cvxpy expression (a constant for the identity)."""
        q, n = M.shape[0], self.support.shape[1]
        if self.identity:
            return M.toarray()
        return cp.reshape(left_map(M, self.support) @ self.expr, (q, n), order="F")


class _Formulation:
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
        elastic: bool = False,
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
        self._intervals = _box_intervals(disturbance, n)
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
                columns = [self._response(cons, A, B2, T)]
            else:
                if nominal is None:
                    columns = [self._response_full(cons, A, B2, T)]
                # A disturbance column j that no constraint row can see (|H| supp Phi[:, j] = 0 for every
                # row) only adds free variables: achievability is column-separable, so it is left out.
                seen = _seen_columns(Hx, mask_x, n) | _seen_columns(Hu, mask_u, n)
                if terminal is not None:
                    seen |= _seen_columns(terminal[0], mask_x, n)
                keep = sp.diags(seen.astype(float))
                restricted = (Support.of(sp.csc_array(mask_x @ keep)), Support.of(sp.csc_array(mask_u @ keep)))
                columns += [self._response(cons, A, B2, T - i, restricted) for i in range(1, T)]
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
        self._ignore_dpp = isinstance(disturbance, (LocallyBoundedDisturbance, EllipsoidalDisturbance)) and \
            n > _AFFINE_STATES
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

    # -- construction ------------------------------------------------------------
    def _response(self, cons: list, A: sp.csr_array, B2: sp.csr_array, length: int,
                  supports: tuple[Support, Support] | None = None) -> tuple[list, list]:
        """Blocks ``Phi_x^{0..length-1}``, ``Phi_u^{0..length-2}`` of one block column, with achievability.

        Condensed: the variables are the entries of ``Phi_u^{0..length-2}``; each
        ``Phi_x^{k+1} = A Phi_x^k + B2 Phi_u^k`` is an affine expression of them on
        its support, and its entries off the support are constrained to zero.
        A block's support is the part of the locality support that the expression
        can reach.
        """
        cp = self._cp
        sx, su = supports or (self._sup_x, self._sup_u)
        n = A.shape[0]
        xs = [_Block(cp, sx, identity=True)]
        us: list[_Block] = []
        if length == 1:
            return xs, us
        nu = su.size
        psi = cp.Variable((length - 1) * nu)
        inside = sx.cols * n + sx.rows  # vec positions of the support (column-major)
        pick = sp.csr_array((np.ones(sx.size), (np.arange(sx.size), inside)), shape=(sx.size, n * n))
        is_inside = np.zeros(n * n, dtype=bool)
        is_inside[inside] = True
        LA, LB = left_map(A, sx), left_map(B2, su)
        M = sp.csr_array((sx.size, 0))  # Phi_x^k on its support = M psi[:k nu] + c
        c = sx.identity_values()
        for k in range(length - 1):
            full_M = sp.csr_array(sp.hstack([LA @ M, LB], format="csr"))
            full_c = LA @ c
            used = _row_used(full_M) | (full_c != 0)
            off = np.flatnonzero(used & ~is_inside)
            head = psi[: (k + 1) * nu]
            if off.size:
                cons.append(full_M[off] @ head + full_c[off] == 0)
            M, c = sp.csr_array(pick @ full_M), pick @ full_c
            us.append(_Block(cp, su, expr=psi[k * nu:(k + 1) * nu]))
            eff = np.flatnonzero(_row_used(M) | (c != 0))
            support = Support(shape=sx.shape, rows=sx.rows[eff], cols=sx.cols[eff])
            xs.append(_Block(cp, support, expr=M[eff] @ head + c[eff],
                             affine=(sp.csr_array(sp.hstack([M[eff], sp.csr_array((eff.size, psi.size - head.size))])),
                                     psi, c[eff])))
        return xs, us

    def _response_full(self, cons: list, A: sp.csr_array, B2: sp.csr_array, length: int,
                       supports: tuple[Support, Support] | None = None) -> tuple[list, list]:
        """As :meth:`_response`, with ``Phi_x`` as variables and the achievability as equations.

        ``supports`` (default: the locality supports) may leave out whole columns;
        achievability is column by column, so the other columns are unaffected.
        Each ``Phi_x^{k+1}`` is a variable only where ``A Phi_x^k + B2 Phi_u^k``
        can structurally be non-zero (inside the locality support): the entries
        it cannot reach are zero, and as variables they would only add rows that
        repeat one another (a singular KKT system for the interior-point method).
        """
        cp = self._cp
        sup_x, sup_u = supports or (self._sup_x, self._sup_u)
        xs = [_Block(cp, sup_x, identity=True)]
        us: list[_Block] = []
        n = A.shape[0]
        eye_n = sp.identity(n, format="csr")
        mask_x, mask_u = _pattern(sup_x), _pattern(sup_u)
        a_abs, b_abs = _ones(A), _ones(B2)
        LB = left_map(B2, sup_u)
        reach_u = _ones(b_abs @ mask_u)
        pattern = _ones(mask_x.multiply(eye_n))  # Phi_x^{0} = I on the kept columns
        previous = sup_x
        for k in range(length - 1):
            pattern = _ones(mask_x.multiply(_ones(a_abs @ pattern + reach_u)))
            support = Support.of(pattern)
            us.append(_Block(cp, sup_u))
            xs.append(_Block(cp, support))
            sel = left_map(eye_n, support)
            used = _row_used(sel) | _row_used(LB)
            if k == 0:
                rhs_const = left_map(A, sup_x) @ sup_x.identity_values()
                rows = np.flatnonzero(used | (rhs_const != 0))
                cons.append(sel[rows] @ xs[k + 1].expr - LB[rows] @ us[k].expr == rhs_const[rows])
            else:
                LA = left_map(A, previous)
                rows = np.flatnonzero(used | _row_used(LA))
                cons.append(sel[rows] @ xs[k + 1].expr - LA[rows] @ xs[k].expr - LB[rows] @ us[k].expr == 0)
            previous = support
        return xs, us

    def _tightening(self, cons: list, H: sp.csr_array, kind: str, disturbance: Any, times: Any = None) -> Any:
        """The ``(rows, len(times))`` tightening of ``H z(k) <= h`` over the disturbance responses (``None``: nominal).

        ``times`` defaults to every constrained step: ``x(1..T-1)`` or ``u(0..T-2)``.
        """
        if disturbance is None:
            return None
        cp, T = self._cp, self.T
        if times is None:
            times = range(1, T) if kind == "x" else range(T - 1)
        columns = []
        for k in times:
            blocks = [(self._columns[i][0] if kind == "x" else self._columns[i][1])[k - i] for i in range(1, k + 1)]
            if not blocks:
                columns.append(np.zeros(H.shape[0]))
                continue
            if self._intervals is not None and isinstance(disturbance, PolytopicDisturbance):
                columns.append(self._interval_tightening(cons, H, blocks, disturbance))
                continue
            if isinstance(disturbance, LocallyBoundedDisturbance):
                columns.append(self._norm_tightening(H, blocks, disturbance.sigma))
            elif isinstance(disturbance, EllipsoidalDisturbance):
                columns.append(self._ellipsoid_tightening(H, blocks, disturbance.E))
            else:
                terms = [b.left(cp, H) for b in blocks]  # H Phi^{k,i}, i = 1..k (w(i-1))
                columns.append(self._dual_tightening(cons, H, blocks, terms, disturbance))
        return cp.vstack(columns).T if columns else None

    def _norm_tightening(self, H: sp.csr_array, blocks: list, sigma: float) -> Any:
        r"""``sigma ||H_r [Phi^{k,1}, ..., Phi^{k,k}]||_2`` for every row ``r`` of ``H``, over its reachable entries.

        Only the entries ``(r, j)`` of ``H Phi`` that can be non-zero enter row ``r``'s norm (the others vanish
        structurally), packed into a ``(rows, width)`` matrix, ``width`` the most any row reaches: the size of
        a locality footprint, not of the network (a norm over every column some row reaches would make the
        problem quadratic in the number of states).
        """
        cp = self._cp
        q = H.shape[0]
        # each block's reachable entries as (matrix, variable, constant): entries = matrix @ variable + constant
        pieces, rows = [], []
        for block in blocks:
            sup = Support.of(_reach(H, block))
            if sup.size == 0:
                continue
            if block.identity:  # Phi = I: constant entries
                pieces.append((None, None, np.asarray(sp.csr_array(H)[sup.rows, sup.cols], dtype=float).ravel()))
            else:
                L = sp.csr_array(left_map(H, block.support)[sup.cols * q + sup.rows])  # the entries: L v
                if block.affine is not None:  # v = M z + c0 for a variable z (condensed blocks), composed here
                    M, z, c0 = block.affine
                    pieces.append((sp.csr_array(L @ M), z, L @ c0))
                else:
                    pieces.append((L, block.expr, np.zeros(L.shape[0])))
            rows.append(sup.rows)
        if not pieces:
            return np.zeros(q)
        row = np.concatenate(rows)
        counts = np.bincount(row, minlength=q)
        order = np.argsort(row, kind="stable")
        pos = np.empty(row.size, dtype=np.int64)
        pos[order] = np.arange(row.size) - np.repeat(np.cumsum(counts) - counts, counts)
        width = int(counts.max())
        place = sp.csc_array((np.ones(row.size), (pos * q + row, np.arange(row.size))), shape=(q * width, row.size))
        # vec of the (rows, width) matrix, one sparse product per variable: cvxpy is not given an hstack of the
        # entries to place (its coefficient tensors for that grew quadratically with the network)
        offset, constant, expr = 0, np.zeros(q * width), None
        for matrix, variable, const in pieces:
            part = place[:, offset:offset + const.size]
            offset += const.size
            constant += part @ const
            if matrix is not None:
                term = sp.csr_array(part @ matrix) @ variable
                expr = term if expr is None else expr + term
        stacked = constant if expr is None else expr + constant
        return sigma * cp.norm(cp.reshape(stacked, (q, width), order="F"), 2, axis=1)

    def _ellipsoid_tightening(self, H: sp.csr_array, blocks: list, E: np.ndarray) -> Any:
        r"""``sum_i ||H_r Phi^{k,i} E||_2`` for every row ``r`` of ``H``: one norm per disturbance time."""
        cp = self._cp
        total: Any = np.zeros(H.shape[0])
        for block in blocks:
            term = block.left(cp, H) @ E
            if isinstance(term, np.ndarray):  # Phi = I
                total = total + np.linalg.norm(term, axis=1)
            else:
                total = total + cp.norm(term, 2, axis=1)
        return total

    def _interval_tightening(self, cons: list, H: sp.csr_array, blocks: list, dist: PolytopicDisturbance) -> Any:
        r"""The dual tightening with ``Xi`` eliminated, for a set of intervals ``lb_j <= w_j <= ub_j``.

        When every row of ``G`` touches one entry of ``w`` the set is a box (the
        intersection of the rows on each entry), and the inner LP
        ``min {xi' g : xi >= 0, xi' Gbar = c}`` of one entry ``c = (H_r Phi)_j`` is
        ``max(c ub_j, c lb_j)``: an epigraph variable ``t >= c ub_j``, ``t >= c lb_j``
        (``c ub_j`` with ``c >= 0`` when only ``ub_j`` is finite, ``c = 0`` when
        neither is). Each entry is a coupling component of its own, so the exact
        multipliers of :meth:`_dual_tightening` are the rows on the entries that
        row ``r`` can reach, and the other entries of ``H_r Phi`` vanish: this is
        the same problem. A row ``H_s = -H_r`` (both bounds of one
        constraint) shares the epigraph variables:
        ``max(-c ub, -c lb) = max(c ub, c lb) - c (ub + lb)``.
        """
        cp = self._cp
        lb, ub = self._intervals
        q = H.shape[0]
        partner = _negated_rows(H)
        total: Any = np.zeros(q)  # a vector even when no block reaches a row (cp.vstack needs the row count)
        for block in blocks:
            sup = Support.of(_reach(H, block))  # the entries (r, j) of H Phi that can be non-zero
            if sup.size == 0:
                continue
            lo, up = lb[sup.cols], ub[sup.cols]
            if block.identity:  # Phi = I: a constant tightening
                c = np.asarray(sp.csr_array(H)[sup.rows, sup.cols]).ravel()
                with np.errstate(invalid="ignore"):
                    worst = np.maximum(c * up, c * lo)
                if not np.isfinite(worst).all():  # unbounded: leave the infeasibility to the general form
                    total = total + self._dual_tightening(cons, H, [block], [block.left(cp, H)], dist)
                    continue
                total = total + np.bincount(sup.rows, weights=worst, minlength=q)
                continue
            where = sup.cols * q + sup.rows
            L = sp.csr_array(left_map(H, block.support)[where])  # c = L v (v: the block's entries)
            if block.affine is not None:  # v = M z + c0 for a variable z: c = (L M) z + L c0, composed here
                M, z, c0 = block.affine
                L, v, offset = sp.csr_array(L @ M), z, L @ c0
            else:
                v, offset = block.expr, np.zeros(L.shape[0])
            fin_lo, fin_up = np.isfinite(lo), np.isfinite(up)
            both = np.flatnonzero(fin_lo & fin_up)
            if both.size:
                # entries of a negated row reuse the epigraph variable of their partner's entry
                key = {(int(r), int(j)): e for e, (r, j) in enumerate(zip(sup.rows[both], sup.cols[both]))}
                own = np.array([e for e, (r, j) in enumerate(zip(sup.rows[both], sup.cols[both]))
                                if (int(partner[r]), int(j)) not in key or partner[r] > r], dtype=np.int64)
                source = np.array([e if partner[r] < 0 or partner[r] > r else key.get((int(partner[r]), int(j)), e)
                                   for e, (r, j) in enumerate(zip(sup.rows[both], sup.cols[both]))], dtype=np.int64)
                slot = np.full(both.size, -1, dtype=np.int64)
                slot[own] = np.arange(own.size)
                t = cp.Variable(own.size)
                Lo, oo = L[both[own]], offset[both[own]]
                cons.append(sp.csr_array(sp.diags(up[both[own]]) @ Lo) @ v + up[both[own]] * oo <= t)
                cons.append(sp.csr_array(sp.diags(lo[both[own]]) @ Lo) @ v + lo[both[own]] * oo <= t)
                # entry e: t[slot[source[e]]], minus c_e (ub + lb) when it is the negated copy
                shared = (source != np.arange(both.size)) & (up[both] + lo[both] != 0)  # no term for a symmetric box
                pick = sp.csr_array((np.ones(both.size), (sup.rows[both], slot[source])), shape=(q, own.size))
                total = total + pick @ t
                if shared.any():
                    e = both[shared]
                    corr = sp.csr_array((up[e] + lo[e], (sup.rows[e], np.arange(e.size))), shape=(q, e.size))
                    total = total + sp.csr_array(corr @ L[e]) @ v + corr @ offset[e]
            for side, bound, sign in ((fin_up & ~fin_lo, up, 1.0), (fin_lo & ~fin_up, lo, -1.0)):
                e = np.flatnonzero(side)
                if e.size:
                    cons.append(sign * (L[e] @ v + offset[e]) >= 0)
                    weights = sp.csr_array((bound[e], (sup.rows[e], np.arange(e.size))), shape=(q, e.size))
                    total = total + sp.csr_array(weights @ L[e]) @ v + weights @ offset[e]
            e = np.flatnonzero(~fin_lo & ~fin_up)
            if e.size:
                cons.append(L[e] @ v + offset[e] == 0)
        return total

    def _dual_tightening(self, cons: list, H: sp.csr_array, blocks: list, terms: list, dist: PolytopicDisturbance):
        r"""``sum_i Xi_i gbar`` with ``H Phi^{k,i} = Xi_i Gbar``, ``Xi_i >= 0``: the exact support function.

        By LP duality the worst case of ``c' w`` over ``{w : Gbar w <= gbar}`` is
        ``min {xi' gbar : xi >= 0, Gbar' xi = c}``, exact with no sparsity
        restriction on ``xi``. Row ``r``'s ``c = (H_r Phi^{k,i})'`` is
        structurally zero off the entries it can reach, but its optimal ``xi``
        may need rows of ``Gbar`` on other entries (``e_1 = (g_1 + g_2) / 2`` for
        ``G = [[1, 1], [1, -1]]``). The set is the product of its coupling
        components (:func:`_coupling_components`: the entries linked by rows of
        ``G``), and the support function of a product is the sum over its
        factors, zero on a factor where ``c`` vanishes. So ``xi_r`` is a variable
        exactly on the rows of the components that row ``r`` reaches, with the
        equations on those components' entries: exact, and as local as the
        coupling of ``G`` (a ``G`` that links the whole network gives every row
        multipliers on all of it).
        """
        cp = self._cp
        Gbar, gbar = _signed_polytope(dist)
        q = H.shape[0]
        entry_of, row_of = self._components(Gbar)
        total: Any = np.zeros(q)  # a vector even when no multiplier is allowed (cp.vstack needs the rows)
        for block, term in zip(blocks, terms):
            reach = _reach(H, block)  # the entries (r, j) of H Phi that can be non-zero
            touched = _ones(reach @ entry_of)  # (rows, components) the row reaches
            allowed = _ones(touched @ row_of.T)  # (rows, rows of Gbar): the usable multipliers
            # the equations: every reachable entry and every entry of a reached component (where xi Gbar must
            # cancel); elsewhere both sides vanish structurally
            seen = Support.of(sp.csc_array(_ones(reach + touched @ entry_of.T)))
            where = seen.cols * q + seen.rows
            support = Support.of(sp.csc_array(allowed))
            if support.size == 0:
                if where.size:
                    cons.append(cp.vec(term, order="F")[where] == 0)
                continue
            xi = _Block(cp, support, nonneg=True)
            xi_mat = cp.reshape(left_map(sp.identity(q, format="csr"), support) @ xi.expr,
                                (q, Gbar.shape[0]), order="F")
            cons.append(cp.vec(term - xi_mat @ Gbar, order="F")[where] == 0)
            total = total + xi_mat @ gbar
        return total

    def _components(self, Gbar: sp.csr_array) -> tuple[sp.csr_array, sp.csr_array]:
        """:func:`_coupling_components` of ``Gbar``, computed once per formulation."""
        if self._coupling is None:
            self._coupling = _coupling_components(Gbar, self.n)
        return self._coupling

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
        # The robust problems' many optimal maps make Clarabel's iterative refinement spin (about half of the
        # solve time) without changing the answer (checked against the refined solve to 1e-10 on the
        # examples); the user's solver_options override this default.
        defaults = {} if not self._robust else {"iterative_refinement_enable": False}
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
        if self.n <= _AFFINE_STATES:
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


#: Largest centralized problem (bytes, :func:`memory_estimate`) that :func:`infeasible_rows` builds to diagnose.
_DIAGNOSE_BYTES = 1e9


def _signed_origin(lower: np.ndarray, upper: np.ndarray) -> list[tuple[int, str]]:
    """``(row of K, side)`` of every row of :func:`signed_rows` (finite upper bounds first, then finite lower)."""
    return [(int(r), "upper") for r in np.flatnonzero(np.isfinite(upper))] + \
        [(int(r), "lower") for r in np.flatnonzero(np.isfinite(lower))]


def infeasible_rows(*, A: sp.csr_array, B2: sp.csr_array, horizon: int, locality: int | None,
                    state_K: tuple, input_K: tuple, disturbance: Any, terminal: tuple | None, x0: np.ndarray,
                    solver_options: dict[str, Any], soft_states: bool = False,
                    tolerance: float = 1e-6) -> tuple[str, list]:
    r"""Which constraint rows cannot all be met from ``x0``: the elastic (phase-1) problem.

    Every row ``H_r z + t_r <= h_r`` (state, input and terminal, tightened for
    the disturbance) gets a slack ``s_r >= 0`` and ``sum s`` is minimized over
    the same maps (locality, achievability). Its optimum is 0 exactly when the
    problem is feasible; otherwise the rows with ``s_r > tolerance (1 + |h_r|)``
    are a set whose relaxation by ``s_r`` makes it feasible, i.e. rows that
    cannot all be met. With ``soft_states`` (the controller's soft constraints)
    the state and terminal rows are soft in the real problem too: their slacks
    cost nothing here and only hard (input) rows are named.

    Parameters
    ----------
    state_K, input_K : tuple
        ``(K, lower, upper)`` of the stacked state and input constraints.
    terminal : tuple or None
        ``(F, f)`` of the terminal set.

    Returns
    -------
    (str, list)
        ``("rows", [(kind, row, side, time, slack), ...])`` with ``kind`` one of
        ``"state"``, ``"input"``, ``"terminal"``, ``row`` the row of ``K`` (or
        ``F``), ``side`` ``"upper"``/``"lower"``, ``time`` the step ``k`` of
        ``x(k)`` or ``u(k)``, largest slack first; ``("structure", [])`` when even
        the elastic problem has no solution (no maps meet the locality, or the
        disturbance set is unbounded along a constrained direction);
        ``("unknown", [reason])`` when the diagnosis could not be run.
    """
    from slspy.exceptions import SLSpyError

    T = horizon
    state_rows, input_rows = signed_rows(*state_K), signed_rows(*input_K)
    term = None if terminal is None else (sp.csr_array(terminal[0]), np.asarray(terminal[1], dtype=float), 0.0)
    size = memory_estimate(A, B2, horizon=T, locality=locality, state_rows=state_rows, input_rows=input_rows,
                           disturbance=disturbance, terminal=term)
    if size > _DIAGNOSE_BYTES:
        return "unknown", [f"the phase-1 problem would need about {size / 1e9:.1f} GB"]
    n, m = B2.shape
    try:
        problem = CentralizedProblem(A=A, B2=B2, Q_sqrt=sp.identity(n, format="csr"),
                                     R_sqrt=sp.identity(m, format="csr"), horizon=T, locality=locality,
                                     state_rows=state_rows, input_rows=input_rows, disturbance=disturbance,
                                     soft=True, penalty=0.0 if soft_states else 1.0,
                                     solver_options=solver_options, terminal=term,
                                     elastic=True)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", InaccurateSolutionWarning)
            sol = problem.solve(np.asarray(x0, dtype=float))
    except InfeasibleError:
        return "structure", []
    except (SLSpyError, MemoryError) as exc:
        return "unknown", [str(exc) or type(exc).__name__]
    found = []
    for kind, slack, h, origin, times in (
            ("state", sol.slacks[0], state_rows[1], _signed_origin(*state_K[1:]), range(1, T)),
            ("input", sol.slacks[1], input_rows[1], _signed_origin(*input_K[1:]), range(T - 1)),
            ("terminal", sol.slacks[2][:, None], np.asarray(term[1]) if term is not None else np.zeros(0),
             [(r, "upper") for r in range(0 if term is None else term[1].size)], [T - 1])):
        if soft_states and kind != "input":
            continue
        for s_row, c in zip(*np.nonzero(slack > tolerance * (1.0 + np.abs(h))[:, None])):
            row, side = origin[s_row]
            found.append((kind, row, side, list(times)[c], float(slack[s_row, c])))
    if not found:  # the elastic optimum is 0: feasible after all (within the tolerance), the cause is unclear
        return "unknown", ["every row can be met within the solver's tolerance (a numerically marginal problem)"]
    found.sort(key=lambda item: -item[4])
    return "rows", found


def _sum_of_squares(cp: Any, S: sp.sparray, z: Any, blocks: int) -> Any:
    """``sum_k ||S z_k||^2`` for ``z = (z_1, ..., z_blocks)`` as one quadratic form of the variable ``z``."""
    S = sp.csr_array(S)
    gram = sp.csr_array(S.T @ S)
    gram = (gram + gram.T) / 2.0
    return cp.quad_form(z, sp.kron(sp.identity(blocks), gram, format="csc"), assume_PSD=True)


class CentralizedProblem:
    r"""The SLS-MPC problem of one controller: built on the first solve, re-solved with Clarabel each step.

    Block ``Phi_x^{k,i}`` maps the ``i``-th entry of ``[x(0); w(0); ...; w(T-2)]``
    to ``x(k)``; ``Phi_u^{k,i}`` likewise to ``u(k)``. The nominal problem uses
    block column ``i = 0`` only; the robust ones the whole block-lower-triangular
    response. Every block has the locality support of its kind and
    ``Phi_x^{i,i} = I``, ``Phi_x^{k+1,i} = A Phi_x^{k,i} + B_2 Phi_u^{k,i}``.
    Without locality and without disturbance the equivalent trajectory QP in
    ``x(1..T-1), u(0..T-2)`` is solved instead.

    In the robust problems block column 0 only enters through the nominal
    trajectory ``z = (x(1..T-1), u(0..T-2)) = Phi^{.,0} x(0)``, whose possible
    values form the affine set ``P x(0) + S`` (:class:`_NominalSubspaces`); ``S``
    depends only on which entries of ``x(0)`` are zero. One compiled problem is
    kept per distinct ``S`` (in a closed loop: usually one, the generic ``S``).
    """

    def __init__(
        self, *, A: sp.csr_array, B2: sp.csr_array, Q_sqrt: sp.csr_array, R_sqrt: sp.csr_array, horizon: int,
        locality: int | None, state_rows: tuple[sp.csr_array, np.ndarray],
        input_rows: tuple[sp.csr_array, np.ndarray], disturbance: Any, soft: bool, penalty: float,
        solver_options: dict[str, Any], terminal: tuple | None = None, elastic: bool = False,
    ) -> None:
        self._args = dict(A=A, B2=B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, horizon=horizon, locality=locality,
                          state_rows=state_rows, input_rows=input_rows, disturbance=disturbance, soft=soft,
                          penalty=penalty, solver_options=solver_options, terminal=terminal, elastic=elastic)
        self._subspaces = None
        n, m = B2.shape
        if disturbance is not None and n <= _SUBSPACE_STATES and m * (horizon - 1) <= _SUBSPACE_INPUTS:
            mask_x, mask_u = locality_masks(A, B2, locality)
            self._subspaces = _NominalSubspaces(A, B2, mask_x, mask_u, horizon).or_none()
        self._forms: OrderedDict[Any, _Formulation] = OrderedDict()  # least recently used first
        self._last: _Formulation | None = None

    @property
    def _affine(self) -> tuple | None:
        """The affine data model of the formulation solved last (``None``: cvxpy re-applies ``x(0)``)."""
        return None if self._last is None else self._last._affine

    def solve(self, x0: np.ndarray) -> Solution:
        """Solve from ``x0`` with the compiled problem of its nominal subspace (compiled on first use)."""
        if self._subspaces is None:
            key, nominal = None, None
        else:
            key, C = self._subspaces.basis(x0 != 0)
            nominal = self._subspaces.rows(C)
        if not self._forms and key not in (None, "generic"):
            # a first state with zeros that shrink S (x(0) = 0, say): the generic problem is what the next steps
            # will need, so it is built in this (building) step too, not in the next one
            generic = self._forms["generic"] = _Formulation(**self._args,
                                                            nominal=self._subspaces.rows(self._subspaces.generic))
            generic.prepare()
        form = self._forms.get(key)
        if form is None:
            form = self._forms[key] = _Formulation(**self._args, nominal=nominal)
            while len(self._forms) > _SUBSPACE_CACHE:  # keep the generic problem and the recent patterns
                oldest = next(k for k in self._forms if k != "generic")
                del self._forms[oldest]
        self._forms.move_to_end(key)
        self._last = form
        return form.solve(x0)


class _NominalSubspaces:
    r"""The nominal trajectories ``Phi^{.,0} x(0)`` of localized maps, as input constraints ``C u = C P_u x(0)``.

    Column ``j`` of the maps is a trajectory ``y_j`` from ``e_j`` (``y_j(0) = e_j``,
    ``y_j(k+1) = A y_j(k) + B2 v_j(k)``) with ``y_j(k)`` on column ``j`` of the
    locality support and ``v_j(k)`` on column ``j`` of the input support; its
    inputs ``v_j = (v_j(0), ..., v_j(T-2))`` form an affine set ``p_j + range(V_j)``
    (``p_j`` one of them, ``V_j`` the directions). The columns are independent,
    so the nominal trajectories ``sum_j x0_j y_j`` are exactly the trajectories
    of ``x(k+1) = A x(k) + B2 u(k)`` from ``x(0)`` whose inputs lie in
    ``P_u x(0) + S``, ``P_u = [p_1 ... p_n]``, ``S = sum_{j : x0_j != 0} range(V_j)``
    (a trajectory from ``0`` is determined by its inputs). With ``C`` an
    orthonormal basis of the complement of ``S`` (SVD, relative rank tolerance
    ``1e-10``) that is ``C u = C P_u x(0)``: affine in ``x(0)`` for a fixed set
    of non-zero entries, and no rows at all when the locality does not bind
    (``S`` is every input sequence). When some column has no such trajectory (a
    locality that cannot be met), the maps problem is infeasible for every
    ``x(0)``; :meth:`or_none` then returns ``None`` and the maps are solved.
    ``u = vec(u(0), ..., u(T-2))``, column-major.
    """

    def __init__(self, A: sp.csr_array, B2: sp.csr_array, mask_x: sp.sparray, mask_u: sp.sparray,
                 horizon: int) -> None:
        import scipy.linalg as sla

        A, B = sp.csr_array(A).toarray(), sp.csr_array(B2).toarray()
        n, m, T = A.shape[0], B.shape[1], horizon
        mx, mu = sp.csc_array(mask_x).toarray() != 0, sp.csc_array(mask_u).toarray() != 0
        self.feasible = True
        Pu, directions = np.zeros((m * (T - 1), n)), []
        for j in range(n):
            inputs = np.flatnonzero(mu[:, j])
            nv = inputs.size * (T - 1)
            # y(k) = Y v + y0 for v = (v(0), ..., v(T-2)) on the input support; off the support y(k) = 0
            Y, y0 = np.zeros((n, nv)), np.eye(n)[:, j]
            rows, rhs = [], []
            for k in range(T - 1):
                Bk = np.zeros((n, nv))
                Bk[:, k * inputs.size:(k + 1) * inputs.size] = B[:, inputs]
                Y, y0 = A @ Y + Bk, A @ y0
                rows.append(Y[~mx[:, j]])
                rhs.append(-y0[~mx[:, j]])
            E, f = np.vstack(rows), np.concatenate(rhs)
            if E.shape[0]:
                v, *_ = np.linalg.lstsq(E, f, rcond=None)
                if np.linalg.norm(E @ v - f) > 1e-9 * (1.0 + np.linalg.norm(f)) * (1.0 + np.abs(E).max(initial=0.0)):
                    self.feasible = False
                    return
                N = sla.null_space(E)
            else:
                v, N = np.zeros(nv), np.eye(nv)
            place = (np.arange(T - 1)[:, None] * m + inputs[None, :]).ravel()  # v's entries in vec(u)
            Pu[place, j] = v
            D = np.zeros((m * (T - 1), N.shape[1]))
            D[place] = N
            directions.append(D)
        self.Pu = Pu
        # the state part of P: the trajectories from e_j with the inputs p_j (used when S = {0})
        Px, y = np.zeros((n * (T - 1), n)), np.eye(n)
        for k in range(T - 1):
            y = A @ y + B @ Pu[k * m:(k + 1) * m]
            Px[k * n:(k + 1) * n] = y
        self.Px = Px
        self._directions = directions
        self._generic_rank, self.generic = self._complement(np.ones(n, dtype=bool))
        self._cache: OrderedDict[bytes, tuple[Any, np.ndarray]] = OrderedDict()

    def or_none(self) -> _NominalSubspaces | None:
        return self if self.feasible else None

    def rows(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        """``(C, C P_u, fixed)`` for :class:`_Formulation`; ``fixed = (P_x, P_u)`` when ``S = {0}``."""
        return C, C @ self.Pu, ((self.Px, self.Pu) if C.shape[0] == self.Pu.shape[0] else None)

    def _complement(self, active: np.ndarray) -> tuple[int, np.ndarray]:
        """``(dim S, C)`` for the non-zero entries ``active``: rows of ``C`` span the complement of ``S``."""
        size = self.Pu.shape[0]
        blocks = [d for d, a in zip(self._directions, active) if a and d.shape[1]]
        if not blocks:
            return 0, np.eye(size)
        U, sv, _ = np.linalg.svd(np.hstack(blocks), full_matrices=True)
        rank = int(np.sum(sv > 1e-10 * sv[0])) if sv.size and sv[0] > 0 else 0
        return rank, U[:, rank:].T.copy()

    def basis(self, active: np.ndarray) -> tuple[Any, np.ndarray]:
        """``(key, C)`` for the non-zero entries ``active`` of ``x(0)``; ``key`` names the subspace."""
        token = np.asarray(active, dtype=bool).tobytes()
        if token not in self._cache:
            rank, C = self._complement(active)
            # S(active) lies in the generic S; with its dimension it is the generic S
            self._cache[token] = ("generic", self.generic) if rank == self._generic_rank else (token, C)
            if len(self._cache) > _SUBSPACE_CACHE:
                self._cache.popitem(last=False)
        self._cache.move_to_end(token)
        return self._cache[token]


def _seen_columns(H: sp.csr_array, mask: sp.sparray, n: int) -> np.ndarray:
    """Columns ``j`` with ``|H| mask[:, j] != 0``: the disturbance entries some row of ``H`` can see."""
    if H.shape[0] == 0:
        return np.zeros(n, dtype=bool)
    return np.asarray(abs(sp.csr_array(H)).sum(axis=0) @ sp.csr_array(mask)).ravel() > 0


def _reach(H: sp.csr_array, block: _Block) -> sp.csr_array:
    """The structural support of ``H Phi`` for the block ``Phi`` (ones)."""
    h_abs = sp.csr_array(abs(H))
    reach = h_abs if block.identity else sp.csr_array(h_abs @ _pattern(block.support))
    reach = sp.csr_array(reach, copy=True)
    reach.eliminate_zeros()
    reach.data[:] = 1.0
    return reach


def _pattern(support: Support) -> sp.csr_array:
    return sp.csr_array((np.ones(support.size), (support.rows, support.cols)), shape=support.shape)


def _ones(M: Any) -> sp.csr_array:
    """The structural pattern of ``M`` (ones where ``M`` has a non-zero)."""
    out = sp.csr_array(abs(sp.csr_array(M)))
    out.eliminate_zeros()
    out.data[:] = 1.0
    return out


def _coupling_components(Gbar: sp.csr_array, n: int) -> tuple[sp.csr_array, sp.csr_array]:
    """The coupling components of ``{w : Gbar w <= gbar}``: ``(entry_of, row_of)`` as 0/1 incidence matrices.

    Entries ``j`` and ``j'`` of ``w`` are in one component when a chain of rows
    of ``Gbar`` links them (connected components of ``|Gbar|' |Gbar|``); the set
    is the product of its components' sets. ``entry_of`` is ``(n, components)``,
    ``row_of`` ``(rows of Gbar, components)`` (a zero row belongs to none).
    """
    from scipy.sparse.csgraph import connected_components

    g = _ones(Gbar) if Gbar.shape[0] else sp.csr_array((0, n))
    _, label = connected_components(sp.csr_array(g.T @ g), directed=False)
    count = int(label.max(initial=-1)) + 1
    entry_of = sp.csr_array((np.ones(n), (np.arange(n), label)), shape=(n, count))
    return entry_of, _ones(g @ entry_of)


def _row_used(M: sp.sparray) -> np.ndarray:
    """Rows of ``M`` with a non-zero entry."""
    return np.asarray(abs(sp.csr_array(M)).sum(axis=1)).ravel() > 0


def _negated_rows(H: sp.csr_array) -> np.ndarray:
    """``partner[s] = r`` when row ``H_s = -H_r`` (the other one of a pair; ``-1``: no such row)."""
    H = sp.csr_array(H)
    H.sum_duplicates()
    H.sort_indices()
    seen: dict[tuple, int] = {}
    partner = np.full(H.shape[0], -1, dtype=np.int64)
    for r in range(H.shape[0]):
        idx, val = H.indices[H.indptr[r]:H.indptr[r + 1]], H.data[H.indptr[r]:H.indptr[r + 1]]
        mirror = seen.get((idx.tobytes(), (-val).tobytes()))
        if mirror is not None and partner[mirror] < 0 and idx.size:
            partner[r], partner[mirror] = mirror, r
        else:
            seen.setdefault((idx.tobytes(), val.tobytes()), r)
    return partner


def _box_intervals(dist: Any, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """``(lb, ub)`` with ``{w : lower <= G w <= upper} = {lb <= w <= ub}`` when every row of ``G`` touches one entry.

    ``None`` when some row touches two entries or an interval is empty (both
    are left to the general multiplier form).
    """
    if not isinstance(dist, PolytopicDisturbance):
        return None
    G = sp.csr_array(dist.G)
    G.eliminate_zeros()
    counts = np.diff(G.indptr)
    if np.any(counts > 1):
        return None
    lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
    for r in np.flatnonzero(counts == 1):
        j, g = int(G.indices[G.indptr[r]]), float(G.data[G.indptr[r]])
        lo, up = dist.lower[r] / g, dist.upper[r] / g
        if g < 0:
            lo, up = up, lo
        lb[j], ub[j] = max(lb[j], lo), min(ub[j], up)
    if np.any(lb > ub):
        return None
    return lb, ub


def _signed_polytope(dist: PolytopicDisturbance) -> tuple[sp.csr_array, np.ndarray]:
    """``Gbar w <= gbar`` from ``lower <= G w <= upper`` (finite sides of non-zero rows only)."""
    G = sp.csr_array(dist.G)
    nonzero = np.asarray(abs(G).sum(axis=1)).ravel() > 0
    lower = np.where(nonzero, dist.lower, -np.inf)
    upper = np.where(nonzero, dist.upper, np.inf)
    return signed_rows(G, lower, upper)
