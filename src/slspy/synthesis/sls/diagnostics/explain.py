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
   (:func:`slspy.synthesis.sls.diagnostics.feasibility.locality_feasibility`, same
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

from slspy.exceptions import InfeasibleError
from slspy.synthesis.core.blas import single_threaded
from slspy.synthesis.core.locality import total_hops
from slspy.synthesis.sls.diagnostics.equations import dense, transposed
from slspy.synthesis.sls.diagnostics.feasibility import DENSE_MAX_STATES, locality_feasibility, locality_test
from slspy.synthesis.sls.diagnostics.messages import _describe_equation, _modes_message
from slspy.synthesis.sls.diagnostics.rank import first_failing_column
from slspy.systems.controllability import deadbeat_index, uncontrollable_modes

__all__ = ["explain", "failing_line", "DENSE_MAX_STATES"]

#: how many columns before the one a solve path found failing are checked, to name the lowest
_SCAN_BEFORE_HINT = 400


def explain(problem: Any, error: InfeasibleError) -> Any:
    """A new :class:`~slspy.InfeasibleError` whose message says why the SLS problem is infeasible and what helps.

    Or a :class:`~slspy.synthesis.core.paths.PathDeclined` when the tests find the problem feasible (see the
    module docstring, point 5).
    """
    with single_threaded():  # dense rank tests of some hundreds of rows: see diagnostics.feasibility._test
        return _explain(problem, error)


def _explain(problem: Any, error: InfeasibleError) -> Any:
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
            modes = uncontrollable_modes(dense(A).T, dense(C2).T)
            if modes:
                return _new(error, _modes_message(modes, "unobservable", "C2"))
        need = deadbeat_index(A, B2, limit=n + 1, start=T)
        if not sf:
            need_o = deadbeat_index(dense(A).T, dense(C2).T, limit=n + 1, start=T)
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
        found = failing_line(system, supports, T, side=side, order=order, refine=True)
        if found is None and not sf:
            side = "row"
            found = failing_line(system, supports, T, side=side, refine=True)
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

def failing_line(system: Any, supports: dict[str, list[Any]], T: int, *, side: str, order: Any = None,
             refine: bool = False):
    """The first failing column (``side="column"``) or output-feedback row (``side="row"``) on ``supports``."""
    A, B2 = system.A, system.B2
    if side == "column":
        x, u = ("x", "u") if system.state_feedback else ("xx", "ux")
        return first_failing_column(A, B2, supports.get(x), supports.get(u), T=T, order=order, refine=refine)
    return first_failing_column(dense(A).T, dense(system.C2).T, transposed(supports.get("xx")),
                                transposed(supports.get("xy")), T=T, order=order, refine=refine)

def _locality_fixes(problem: Any, j: int, side: str) -> str:
    """Which single change of the problem's Locality makes the failing column (or row) feasible."""
    from slspy.synthesis.sls.constraints import Locality

    system, T = problem.system, problem.algorithm.horizon
    supports_of = [m for m in problem.constraints if _is_support(m)]
    if len(supports_of) != 1 or not isinstance(supports_of[0], Locality) or (
            getattr(problem.algorithm, "overrides_initial_masks", True)):
        return ("Relax the support constraints (a larger locality, faster communication, a smaller delay) or "
                "lengthen the horizon.")
    loc = supports_of[0]
    here = dict(d=loc.d, comm_speed=loc.comm_speed, act_delay=loc.act_delay, graph=loc.graph)
    candidates = []
    for d in range(loc.d + 1, loc.d + 9):  # the smallest larger d that works, if one of the next 8 does
        wider = Locality(**{**here, "d": d}).sparse_support(system, T)
        if failing_line(system, wider, T, side=side, order=[j]) is None:
            candidates.append((f"d={d}", {**here, "d": d}, T))
            break
    if loc.act_delay > 0:
        candidates.append(("act_delay=0", {**here, "act_delay": 0.0}, T))
    candidates.append((f"comm_speed={2 * loc.comm_speed:g}", {**here, "comm_speed": 2 * loc.comm_speed}, T))
    candidates.append((f"horizon={2 * T}", here, 2 * T))
    works = []
    for label, params, horizon in candidates:
        supports = Locality(**params).sparse_support(system, horizon)
        if failing_line(system, supports, horizon, side=side, order=[j]) is None:
            works.append(label)
    if works:
        return (f"With Locality(d={loc.d}, comm_speed={loc.comm_speed:g}, act_delay={loc.act_delay:g}) it cannot; "
                f"this {side} becomes feasible with {' or '.join(works)} (other {side}s may need more).")
    return ("None of a larger d (up to d+8), no actuation delay, twice the communication speed or twice the "
            "horizon makes it feasible: relax the locality further or add actuators near that node.")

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
            getattr(problem.algorithm, "overrides_initial_masks", True)):
        return None
    return supports_of[0]

def _locality_budget(system: Any, loc: Any, T: int) -> bool:
    """Whether the search for the smallest d stays small (bounded work in an error message)."""
    from slspy.synthesis.sls.constraints import Locality

    # the largest d the search tries: beyond 1 + (hops of the information by tau = T) the supports stop growing
    top = 1 + min(total_hops(T, loc.comm_speed, loc.act_delay), system.n_states - 1)
    big = Locality(d=top, comm_speed=loc.comm_speed, act_delay=loc.act_delay, graph=loc.graph)
    supports = big.sparse_support(system, T)
    if system.state_feedback:
        return int(supports["x"][T].nnz + supports["u"][T].nnz) * T <= SMALLEST_D_MAX_ENTRIES_SF
    return sum(int(supports[k][T].nnz) for k in ("xx", "ux", "xy", "uy")) <= SMALLEST_D_MAX_ENTRIES_OF_TAP

def _smallest_locality_note(problem: Any) -> tuple[str, int | None]:
    """A sentence with the smallest feasible d (same comm_speed and act_delay), when it is cheap to find."""
    from slspy.exceptions import SolverError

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

    system, T = problem.system, problem.algorithm.horizon
    if sum(int(supports[k][T].nnz) for k in ("xx", "ux", "xy", "uy") if supports.get(k) is not None) > \
            SMALLEST_D_MAX_ENTRIES_OF_TAP or any(supports.get(k) is None for k in ("xx", "ux", "xy", "uy")):
        return None
    try:
        return locality_test(system, supports, T)
    except SolverError:
        return None
