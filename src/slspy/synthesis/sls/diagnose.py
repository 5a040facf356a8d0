"""Why an SLS problem is infeasible: the cause, the first failing column, and the change that helps.

When a solve path proves infeasibility, :meth:`SLS.explain_infeasible` asks
:func:`explain` for a message in this order, stopping at the first cause found:

1. **modes**: an uncontrollable mode of ``(A, B2)`` (or, in output feedback, an
   unobservable mode of ``(A, C2)``) that is not at 0 makes every FIR closed
   loop impossible, whatever the horizon or locality: the message names the
   eigenvalue and the nodes it lives on (add actuators or sensors there);
2. **horizon**: the plant needs at least ``T*`` steps to reach 0 (its deadbeat
   index); a shorter horizon cannot work, a longer one can;
3. **supports**: the first column (state feedback: the response to a
   disturbance at node ``j``; output feedback: a column of the first
   achievability equation, then a row of the second) whose equations cannot
   hold on the allowed supports, with the equation (map, tap, node) that fails
   and the changes of the :class:`~slspy.synthesis.sls.constraints.Locality`
   that make that column feasible (larger ``d``, faster communication, no
   actuation delay) or, when none does, that the support must grow; with a
   single :class:`~slspy.synthesis.sls.constraints.Locality` and a small
   enough problem (:data:`SMALLEST_D_MAX_ENTRIES_SF`,
   :data:`SMALLEST_D_MAX_ENTRIES_OF_TAP`), also the smallest ``d`` that makes
   the whole problem's achievability equations feasible
   (:func:`slspy.synthesis.sls.feasibility.locality_feasibility`, same
   ``comm_speed`` and ``act_delay``). In output feedback whose columns and
   rows are all feasible alone, the coupled test names an equation that
   cannot hold. The error carries ``failing = (side, index)`` and
   ``smallest_feasible_d`` (``None`` when not searched or not found);
4. otherwise the achievability and support equations are feasible, and the
   other constraints are named as the cause;
5. without other constraints, a state-feedback problem whose tests above all
   pass is feasible: the path's claim is contradicted, and :func:`explain`
   returns a :class:`~slspy.synthesis.core.paths.PathDeclined`, so that the
   next path answers (a badly scaled plant must never be called infeasible).
   Without any support constraint the message never suggests relaxing one.

Each test is a rank test on small dense or local sparse equations, never a
full solve. The dense tests (modes, horizon) run for up to
:data:`DENSE_MAX_STATES` states.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy.exceptions import InfeasibleError

la = lazy_module("scipy.linalg")

__all__ = ["explain", "uncontrollable_modes", "deadbeat_index", "first_failing_column", "DENSE_MAX_STATES"]

#: the mode and horizon tests use dense O(n^3) linear algebra up to this many states
DENSE_MAX_STATES = 400
#: a column's equations get a dense rank test up to this many unknowns (a regularized sparse KKT solve beyond)
_DENSE_COLUMN = 600
#: how many columns before the one a solve path found failing are checked, to name the lowest
_SCAN_BEFORE_HINT = 400


def _dense(M: Any) -> np.ndarray:
    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)


def _staircase(A: np.ndarray, B: np.ndarray) -> list[np.ndarray]:
    """Orthonormal blocks ``Q_1, Q_2, ...`` with ``span(Q_1..Q_k) = span(B, AB, ..., A^(k-1) B)``.

    The controllability staircase: each block is ``A`` applied to the last
    block only, orthogonalized (twice) against all earlier ones, its rank
    decided by an SVD relative to ``||A||`` and the unit-normalized columns
    of ``B`` (the range does not depend on their scale). Numerically stable
    (no powers of ``A``) and ``O(n^3)`` in all.
    """
    n = A.shape[0]
    if B.size:  # only the range of B matters: unit columns, so that a B2 of 1e-8 is judged as well as one of 1
        norms = np.linalg.norm(B, axis=0)
        B = B[:, norms > 0] / norms[norms > 0]
    tol = 1e-10 * max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)) if B.size else 0.0)
    blocks: list[np.ndarray] = []
    basis = np.zeros((n, 0))
    new = B
    while basis.shape[1] < n:
        new = new - basis @ (basis.T @ new)
        new = new - basis @ (basis.T @ new)
        if new.size == 0:
            break
        u, sv, _ = np.linalg.svd(new, full_matrices=False)
        block = u[:, sv > tol]
        if block.shape[1] == 0:
            break
        blocks.append(block)
        basis = np.hstack([basis, block])
        new = A @ block
    return blocks


def uncontrollable_modes(A: Any, B: Any) -> list[tuple[complex, np.ndarray]]:
    """The non-zero eigenvalues of ``A`` on the uncontrollable subspace of ``(A, B)``, each with its weight per state.

    The controllable subspace comes from :func:`_staircase`; ``A`` restricted
    to its orthogonal complement carries the uncontrollable modes. Zero
    (nilpotent) modes are harmless for FIR synthesis and left out.
    """
    A, B = _dense(A), _dense(B)
    n = A.shape[0]
    blocks = _staircase(A, B)
    Q = np.hstack(blocks) if blocks else np.zeros((n, 0))
    if Q.shape[1] == n:
        return []
    perp = la.null_space(Q.T) if Q.shape[1] else np.eye(n)
    values, vectors = np.linalg.eig(perp.T @ A @ perp)
    scale = max(1.0, float(np.linalg.norm(A, 2)))
    out = []
    for lam, vec in zip(values, vectors.T):
        if abs(lam) > 1e-8 * scale:
            weight = np.abs(perp @ vec)
            out.append((complex(lam), weight / max(weight.max(), 1e-300)))
    return out


def deadbeat_index(A: Any, B: Any, *, limit: int, start: int = 0) -> int | None:
    """The smallest ``k <= limit`` such that every state can be driven to 0 in ``k`` steps, else ``None``.

    With ``start``, ``start`` itself is returned as soon as it suffices (one
    check: "is this horizon long enough?"), and the search runs above it.

    ``k`` steps suffice iff ``range(A^k)`` lies in ``range([B, AB, ..., A^(k-1) B])``
    (the first ``k`` staircase blocks); the property is monotone in ``k``, so
    the smallest ``k`` is found by bisection.
    """
    A, B = _dense(A), _dense(B)
    n = A.shape[0]
    blocks = _staircase(A, B)
    scale = max(1.0, float(np.linalg.norm(A, 2)))
    limit = min(limit, len(blocks) + 1) if len(blocks) and np.hstack(blocks).shape[1] == n else limit

    def enough(k: int) -> bool:
        power = np.linalg.matrix_power(A / scale, k)  # only its range matters
        Q = np.hstack(blocks[:k]) if k and blocks else np.zeros((n, 0))
        leftover = power - Q @ (Q.T @ power)
        return float(np.abs(leftover).max(initial=0.0)) <= 1e-8 * max(float(np.abs(power).max(initial=0.0)), 1e-300)

    if start > 0 and enough(start):
        return start
    if not enough(limit):
        return None
    lo, hi = start, limit  # enough(hi) holds and enough(lo) does not; find the smallest
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if enough(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _by_column(taps: list[Any] | None) -> list[Any] | None:
    """The taps as CSC arrays (converted once per distinct tap) for fast column reads."""
    if taps is None:
        return None
    seen: dict[int, Any] = {}
    out = []
    for tap in taps:
        if tap is not None and id(tap) not in seen:
            csc = sp.csc_array(tap, dtype=bool)
            csc.eliminate_zeros()
            csc.sort_indices()
            seen[id(tap)] = csc
        out.append(None if tap is None else seen[id(tap)])
    return out


def _column_supports(taps: list[Any] | None, j: int, rows: int, T: int) -> list[np.ndarray]:
    """Allowed rows of column ``j`` of a map at ``tau = 0..T`` (all rows when the map is unrestricted)."""
    if taps is None:
        return [np.arange(rows)] * (T + 1)
    return [np.arange(rows) if tap is None else tap.indices[tap.indptr[j] : tap.indptr[j + 1]].astype(np.int64)
            for tap in taps]


def column_equations(A: Any, B: Any, sx: list[np.ndarray], su: list[np.ndarray], j: int | None, T: int):
    """The equations of one column of ``[zI - A, -B] [X; U] = [e_j]`` on the supports ``sx[tau]``, ``su[tau]``.

    Unknowns: ``X[tau]`` on ``sx[tau]`` and ``U[tau]`` on ``su[tau]``, ``tau = 1..T``
    (``U[0]`` is 0: state feedback and the first output-feedback equation are
    strictly proper). Equation block ``tau = 0..T`` is
    ``X[tau+1] - A X[tau] - B U[tau] = delta(tau) e_j`` with ``X[0] = X[T+1] = 0``.
    Returns ``(E, e, labels)``: ``labels[k] = (tau, node)`` of equation row ``k``.
    """
    A, B = sp.csc_array(A), sp.csc_array(B)
    n = A.shape[0]
    offsets, blocks_x, blocks_u = 0, {}, {}
    for tau in range(1, T + 1):
        blocks_x[tau] = (offsets, sx[tau])
        offsets += sx[tau].size
        blocks_u[tau] = (offsets, su[tau])
        offsets += su[tau].size
    n_unknowns = offsets
    rows, cols, vals = [], [], []
    for tau in range(T + 1):
        base = tau * n
        if tau + 1 <= T:  # + X[tau+1]
            off, idx = blocks_x[tau + 1]
            rows.append(base + idx)
            cols.append(off + np.arange(idx.size))
            vals.append(np.ones(idx.size))
        if tau >= 1:  # - A X[tau] - B U[tau]
            for (off, idx), M in ((blocks_x[tau], A), (blocks_u[tau], B)):
                if idx.size:
                    sub = sp.coo_array(M[:, idx])
                    rows.append(base + sub.row)
                    cols.append(off + sub.col)
                    vals.append(-sub.data)
    E = sp.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                     shape=((T + 1) * n, n_unknowns)) if rows else sp.csr_array(((T + 1) * n, n_unknowns))
    e = np.zeros((T + 1) * n)
    if j is not None:
        e[j] = 1.0
    used = np.flatnonzero((np.diff(E.indptr) > 0) | (e != 0))
    labels = [(int(k // n), int(k % n)) for k in used]
    return sp.csr_array(E[used]), e[used], labels


def _worst_row(E: sp.csr_array, e: np.ndarray, *, tol: float = 1e-9) -> int | None:
    """Index of the worst-violated row at the least-squares point, or ``None`` if ``E v = e`` is solvable."""
    if E.shape[1] == 0:
        bad = np.flatnonzero(np.abs(e) > 0)
        return int(bad[0]) if bad.size else None
    from slspy.synthesis.core.equations import equilibrate

    # judged on the balanced equations (rows and columns, powers of two): relative to the data
    balance = equilibrate(E)
    Es = E
    if balance is not None:
        Es, e = sp.csr_array(sp.diags_array(balance[0]) @ E @ sp.diags_array(balance[1])), balance[0] * e
    if Es.shape[1] <= _DENSE_COLUMN:
        # an SVD rank test (the one of smallest_feasible_locality): a pivoted-QR least-squares point can be
        # huge on nearly dependent equations and then pass the row-wise test below
        from slspy.synthesis.sls.feasibility import _dense_consistent

        ok, worst = _dense_consistent(Es.toarray(), e)
        return None if ok else worst
    else:  # a regularized sparse KKT solve (banded in tau): exact when it succeeds, a least-squares point if not
        from slspy.synthesis.core.kkt import _kkt_solve

        k = Es.shape[1]
        y, _ = _kkt_solve(sp.identity(k, format="csr"), np.zeros(k), Es, e, reg=1e-10, refinements=30)
    r = np.abs(Es @ y - e)
    scale = abs(Es) @ np.abs(y) + np.abs(e)
    big = max(1.0, float(scale.max(initial=0.0)))
    if np.all(r <= tol * (scale + big)):
        return None
    return int(np.argmax(r / (scale + big)))


def _first_failing_equation(E: sp.csr_array, e: np.ndarray, labels: list[tuple[int, int]],
                            fallback: int) -> list[int]:
    """The rows of an inconsistent ``E v = e`` that name the cause: the first equations in time that cannot hold.

    The worst row at the least-squares point is a poor name: least squares spreads the residual over every
    equation, and often the largest share lands on ``Phi_x[1] = I`` at the disturbed node, which holds on
    any support (its unknown is free). Instead: the smallest ``k`` such that the equations of taps
    ``0..k`` are already inconsistent (bisection), then a minimal set of equations of tap ``k`` that cannot
    hold together with those of taps ``0..k-1``. ``[fallback]`` (the worst row) when that search does not end.
    """
    taus = np.array([tau for tau, _ in labels])
    if taus.size == 0:
        return [fallback]

    def inconsistent(mask: np.ndarray) -> bool:
        return _worst_row(sp.csr_array(E[np.flatnonzero(mask)]), e[mask]) is not None

    lo, hi = -1, int(taus.max())  # taps 0..hi are inconsistent; 0..lo are consistent
    if not inconsistent(taus <= hi):
        return [fallback]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if inconsistent(taus <= mid):
            hi = mid
        else:
            lo = mid
    before = taus < hi
    rows = list(np.flatnonzero(taus == hi))
    if len(rows) > 64:  # bounded work in an error message
        return [fallback]
    # a deletion filter: drop each equation of tap ``hi`` that is not needed for the contradiction, leaving a
    # minimal set that cannot hold together (often several nodes: the actuators can cancel each alone)
    keep = list(rows)
    for k in rows:
        trial = [r for r in keep if r != k]
        mask = before.copy()
        mask[trial] = True
        if trial and inconsistent(mask):
            keep = trial
    return [int(k) for k in keep]


def first_failing_column(A: Any, B: Any, supp_x: Any, supp_u: Any, *, T: int, rhs: bool = True,
                         order: Any = None, refine: bool = False) -> tuple[int, tuple[int, int]] | None:
    """The first column ``j`` (in ``order``, default ``0..n-1``) without a solution, and its failing ``(tau, node)``.

    ``supp_x``/``supp_u`` are per-tap supports (lists of sparse boolean
    matrices, or ``None`` for unrestricted maps). The ``(tau, node)`` is the
    worst row at the least-squares point, or with ``refine`` the first
    equation in time that cannot hold (:func:`_first_failing_equation`,
    a few more rank tests: for an error message).
    """
    n = sp.csc_array(A).shape[0]
    m = sp.csc_array(B).shape[1]
    columns = range(n) if order is None else order
    supp_x, supp_u = _by_column(supp_x), _by_column(supp_u)
    for j in columns:
        sx = _column_supports(supp_x, j, n, T)
        su = _column_supports(supp_u, j, m, T)
        E, e, labels = column_equations(A, B, sx, su, j if rhs else None, T)
        bad = _worst_row(E, e)
        if bad is not None:
            if refine:
                rows = _first_failing_equation(E, e, labels, bad)
                if len(rows) > 1:
                    return j, (labels[rows[0]][0], tuple(labels[r][1] for r in rows))
                bad = rows[0]
            return j, labels[bad]
    return None


def _transposed(taps: list[Any] | None) -> list[Any] | None:
    return None if taps is None else [None if t is None else sp.csr_array(t.T) for t in taps]


def _describe_equation(tau: int, node: Any, x: str, u: str, T: int, *, left: bool) -> str:
    if isinstance(node, tuple):  # several nodes that cannot hold together (each alone can)
        shown = ", ".join(str(k) for k in node[:12]) + (", ..." if len(node) > 12 else "")
        return _describe_equation(tau, shown, x, u, T, left=left).replace(" at node ", " at nodes ") + " together"
    if left:
        if tau == 0:
            return f"Phi_{x}[1] = I at node {node}"
        if tau == T:
            return f"A Phi_{x}[{T}] + B2 Phi_{u}[{T}] = 0 (the FIR end) at node {node}"
        return f"Phi_{x}[{tau + 1}] = A Phi_{x}[{tau}] + B2 Phi_{u}[{tau}] at node {node}"
    if tau == 0:
        return f"Phi_{x}[1] = I at node {node}"
    if tau == T:
        return f"Phi_{x}[{T}] A + Phi_{u}[{T}] C2 = 0 (the FIR end) at node {node}"
    return f"Phi_{x}[{tau + 1}] = Phi_{x}[{tau}] A + Phi_{u}[{tau}] C2 at node {node}"


def _modes_message(modes, what: str, where: str) -> str:
    shown = ", ".join(f"{lam.real:.4g}{lam.imag:+.4g}j" if abs(lam.imag) > 1e-12 else f"{lam.real:.4g}"
                      for lam, _ in modes[:5])
    nodes = sorted({int(k) for _, w in modes[:5] for k in np.flatnonzero(w > 0.5)})[:10]
    return (f"(A, {where}) has {len(modes)} {what} mode(s) not at 0 (eigenvalue(s) {shown}), living mostly on "
            f"state(s) {nodes}: no controller makes the closed loop FIR, for any horizon or locality. "
            f"Add {'actuators' if where == 'B2' else 'sensors'} that reach those states (columns of "
            f"{'B2' if where == 'B2' else 'rows of C2'}).")


def explain(problem: Any, error: InfeasibleError) -> Any:
    """A new :class:`~slspy.InfeasibleError` whose message says why the SLS problem is infeasible and what helps.

    Or a :class:`~slspy.synthesis.core.paths.PathDeclined` when the tests find the problem feasible (see the
    module docstring, point 5).
    """
    system, T = problem.system, problem.algorithm.horizon
    A, B2 = system.A, system.B2
    n = system.n_states
    sf = system.state_feedback
    C2 = None if sf else system.C2
    notes: list[str] = []
    if n <= DENSE_MAX_STATES:
        modes = uncontrollable_modes(A, B2)
        if modes:
            return _new(error, _modes_message(modes, "uncontrollable", "B2"))
        if not sf:
            modes = uncontrollable_modes(_dense(A).T, _dense(C2).T)
            if modes:
                return _new(error, _modes_message(modes, "unobservable", "C2"))
        need = deadbeat_index(A, B2, limit=n + 1, start=T)
        if not sf:
            need_o = deadbeat_index(_dense(A).T, _dense(C2).T, limit=n + 1, start=T)
            need = None if need is None or need_o is None else max(need, need_o)
        if need is not None and T < need:
            local = problem.algorithm.sparse_supports(problem)
            return _new(error, f"the horizon T = {T} is too short: this plant needs at least T = {need} steps to "
                               f"bring every state to 0 (its deadbeat index)"
                               + (f", with any locality. Use horizon >= {need} (a locality constraint may need "
                                  "more)." if local else f". Use horizon >= {need}."))
    supports = problem.algorithm.sparse_supports(problem)
    from slspy.synthesis.sls.constraints import Achievability

    others = [m for m in problem.constraints if not isinstance(m, Achievability) and not _is_support(m)]
    if supports:
        hint = getattr(error, "column", None)
        # the lowest failing column: those before the solver's hint first (a bounded scan), then the hint itself
        order = None if hint is None else [*range(max(0, hint - _SCAN_BEFORE_HINT), hint), hint, *range(hint + 1, n)]
        side = "column"
        found = _failing(system, supports, T, side=side, order=order, refine=True)
        if found is None and not sf:
            side = "row"
            found = _failing(system, supports, T, side=side, refine=True)
        if found is not None:
            j, (tau, node) = found
            if sf:
                what = f"column {j} of Phi_x/Phi_u (the response to a disturbance at node {j})"
                eq = _describe_equation(tau, node, "x", "u", T, left=True)
            elif side == "column":
                what = f"column {j} of [Phi_xx; Phi_ux] (the first achievability equation)"
                eq = _describe_equation(tau, node, "xx", "ux", T, left=True)
            else:
                what = f"row {j} of [Phi_xx, Phi_xy] (the second achievability equation)"
                eq = _describe_equation(tau, node, "xx", "xy", T, left=False)
            fixes = _locality_fixes(problem, j, side)
            smallest, d_found = _smallest_locality_note(problem)
            if isinstance(node, tuple):
                eq += (" cannot hold (the inputs allowed there can meet each of these equations alone, not all: the "
                       "plant spreads the response beyond the allowed support faster than they can cancel it)")
            else:
                eq += " cannot hold"
            return _new(error, f"{what} has no solution on the allowed supports: {eq}. {fixes}{smallest}",
                        side=side, index=j, smallest_d=d_found)
        if not sf:
            coupled = _coupled_failure(problem, supports)
            smallest, d_found = _smallest_locality_note(problem)
            where = "" if coupled is None else f" ({coupled.equation} cannot hold)"
            message = ("every column of the first and every row of the second achievability equation is feasible "
                       f"alone, but not both together{where}: output feedback needs a larger locality than state "
                       f"feedback (larger d, faster comm_speed, smaller act_delay).{smallest}")
            if coupled is not None or d_found is not None:
                return _new(error, message, side="coupled", index=None if coupled is None else coupled.index,
                            smallest_d=d_found)
            notes.append(message)
    if notes:
        return _new(error, " ".join(notes))
    if others:
        names = ", ".join(repr(m) for m in others)
        return _new(error, f"the achievability{' and support' if supports else ''} equations are feasible at this "
                           f"horizon; the other constraint(s) {names} make the problem infeasible: relax them.")
    if sf and (supports or n <= DENSE_MAX_STATES):
        # State feedback, and every column's equations hold on its support (the scan above), or, without
        # supports, every state reaches 0 within T (the deadbeat test): the problem is feasible, so the
        # path failed numerically. Let the next path answer.
        from slspy.synthesis.core.paths import PathDeclined

        tested = ("every column's achievability equations have a solution on its support (a rank test on the "
                  "balanced equations)" if supports else
                  f"every state of the plant can be driven to 0 within T = {T} steps (no support constraint)")
        return PathDeclined(f"it reported the problem infeasible ({error}), but {tested}: a numerical failure")
    if not supports:
        # no locality to relax: the plant or the horizon is the cause (the path's advice may name a locality)
        limit = "" if n <= DENSE_MAX_STATES else f" (the mode and horizon tests run up to {DENSE_MAX_STATES} states)"
        sensors = "" if sf else " or sensors (rows of C2)"
        return _new(error, f"the achievability equations have no solution at horizon T = {T}, and there is no "
                           f"locality or support constraint{limit}: lengthen the horizon, or add actuators "
                           f"(columns of B2){sensors} that reach the states the controller cannot bring to 0.")
    return error


def _is_support(module: Any) -> bool:
    from slspy.synthesis.core.modules import Constraint

    cls = type(module)
    return cls.support is not Constraint.support or cls.sparse_support is not Constraint.sparse_support


def _failing(system: Any, supports: dict[str, list[Any]], T: int, *, side: str, order: Any = None,
             refine: bool = False):
    """The first failing column (``side="column"``) or output-feedback row (``side="row"``) on ``supports``."""
    A, B2 = system.A, system.B2
    if side == "column":
        x, u = ("x", "u") if system.state_feedback else ("xx", "ux")
        return first_failing_column(A, B2, supports.get(x), supports.get(u), T=T, order=order, refine=refine)
    return first_failing_column(_dense(A).T, _dense(system.C2).T, _transposed(supports.get("xx")),
                                _transposed(supports.get("xy")), T=T, order=order, refine=refine)


def _locality_fixes(problem: Any, j: int, side: str) -> str:
    """Which single change of the problem's Locality makes the failing column (or row) feasible."""
    from slspy.synthesis.sls.constraints import Locality

    system, T = problem.system, problem.algorithm.horizon
    supports_of = [m for m in problem.constraints if _is_support(m)]
    if len(supports_of) != 1 or not isinstance(supports_of[0], Locality) or (
            type(problem.algorithm).initial_masks is not _sls_initial_masks()):
        return ("Relax the support constraints (a larger locality, faster communication, a smaller delay) or "
                "lengthen the horizon.")
    loc = supports_of[0]
    here = dict(d=loc.d, comm_speed=loc.comm_speed, act_delay=loc.act_delay, graph=loc.graph)
    candidates = []
    for d in range(loc.d + 1, loc.d + 9):  # the smallest larger d that works, if one of the next 8 does
        if _failing(system, Locality(**{**here, "d": d}).sparse_support(system, T), T, side=side, order=[j]) is None:
            candidates.append((f"d={d}", {**here, "d": d}, T))
            break
    if loc.act_delay > 0:
        candidates.append(("act_delay=0", {**here, "act_delay": 0.0}, T))
    candidates.append((f"comm_speed={2 * loc.comm_speed:g}", {**here, "comm_speed": 2 * loc.comm_speed}, T))
    candidates.append((f"horizon={2 * T}", here, 2 * T))
    works = []
    for label, params, horizon in candidates:
        supports = Locality(**params).sparse_support(system, horizon)
        if _failing(system, supports, horizon, side=side, order=[j]) is None:
            works.append(label)
    if works:
        return (f"With Locality(d={loc.d}, comm_speed={loc.comm_speed:g}, act_delay={loc.act_delay:g}) it cannot; "
                f"this {side} becomes feasible with {' or '.join(works)} (other {side}s may need more).")
    return ("None of a larger d (up to d+8), no actuation delay, twice the communication speed or twice the "
            "horizon makes it feasible: relax the locality further or add actuators near that node.")


def _sls_initial_masks():
    from slspy.synthesis.sls.algorithm import SLS

    return SLS.initial_masks


def _new(error: InfeasibleError, message: str, *, side: str | None = None, index: int | None = None,
         smallest_d: int | None = None) -> InfeasibleError:
    """The explained error; ``failing`` is ``(side, index)`` of the failing column or row when one is named."""
    out = InfeasibleError(message)
    out.column = getattr(error, "column", None)
    out.failing = None if side is None else (side, index)
    out.smallest_feasible_d = smallest_d
    return out


#: the smallest feasible d is searched for in an error message only up to this many free entries of the
#: largest locality tried (state feedback: all columns; output feedback: the entries of one tap, which the
#: coupled test handles densely)
SMALLEST_D_MAX_ENTRIES_SF = 200_000
SMALLEST_D_MAX_ENTRIES_OF_TAP = 500


def _only_locality(problem: Any) -> Any:
    """The problem's single support constraint when it is a plain :class:`Locality` on the standard masks."""
    from slspy.synthesis.sls.constraints import Locality

    supports_of = [m for m in problem.constraints if _is_support(m)]
    if len(supports_of) != 1 or type(supports_of[0]) is not Locality or (
            type(problem.algorithm).initial_masks is not _sls_initial_masks()):
        return None
    return supports_of[0]


def _locality_budget(system: Any, loc: Any, T: int) -> bool:
    """Whether the search for the smallest d stays small (bounded work in an error message)."""
    from slspy.synthesis.sls.constraints import Locality
    from slspy.synthesis.sls.feasibility import _total_hops

    # the largest d the search tries: beyond 1 + (hops of the information by tau = T) the supports stop growing
    top = 1 + min(_total_hops(T, loc.comm_speed, loc.act_delay), system.n_states - 1)
    big = Locality(d=top, comm_speed=loc.comm_speed, act_delay=loc.act_delay, graph=loc.graph)
    supports = big.sparse_support(system, T)
    if system.state_feedback:
        return int(supports["x"][T].nnz + supports["u"][T].nnz) * T <= SMALLEST_D_MAX_ENTRIES_SF
    return sum(int(supports[k][T].nnz) for k in ("xx", "ux", "xy", "uy")) <= SMALLEST_D_MAX_ENTRIES_OF_TAP


def _smallest_locality_note(problem: Any) -> tuple[str, int | None]:
    """A sentence with the smallest feasible d (same comm_speed and act_delay), when it is cheap to find."""
    from slspy.exceptions import SolverError
    from slspy.synthesis.sls.feasibility import locality_feasibility

    loc = _only_locality(problem)
    system, T = problem.system, problem.algorithm.horizon
    if loc is None or not _locality_budget(system, loc, T):
        return "", None
    try:
        found = locality_feasibility(system, horizon=T, comm_speed=loc.comm_speed, act_delay=loc.act_delay,
                                     graph=loc.graph)
    except InfeasibleError:
        return (f" No d makes the achievability equations feasible with comm_speed={loc.comm_speed:g} and "
                f"act_delay={loc.act_delay:g} at horizon {T}: communicate faster, reduce the delay or lengthen the "
                "horizon."), None
    except SolverError:
        return "", None
    if found.d <= loc.d:  # the equations hold: something else (another constraint) fails
        return "", None
    return (f" The smallest feasible locality with comm_speed={loc.comm_speed:g} and act_delay={loc.act_delay:g} "
            f"is d = {found.d} (slspy.sls.smallest_feasible_locality)."), found.d


def _coupled_failure(problem: Any, supports: dict[str, list[Any]]) -> Any:
    """Where the coupled output-feedback equations fail on ``supports`` (bounded work), else ``None``."""
    from slspy.exceptions import SolverError
    from slspy.synthesis.sls.feasibility import locality_test

    system, T = problem.system, problem.algorithm.horizon
    if sum(int(supports[k][T].nnz) for k in ("xx", "ux", "xy", "uy") if supports.get(k) is not None) > \
            SMALLEST_D_MAX_ENTRIES_OF_TAP or any(supports.get(k) is None for k in ("xx", "ux", "xy", "uy")):
        return None
    try:
        return locality_test(system, supports, T)
    except SolverError:
        return None
