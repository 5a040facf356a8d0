r"""The smallest locality ``d`` for which the SLS achievability equations have a solution.

A :class:`~slspy.synthesis.sls.constraints.Locality` restricts the closed-loop
maps to supports; the achievability equations (state feedback:
``[zI - A, -B2] [Phi_x; Phi_u] = I``; output feedback: both affine sets on
``Phi_xx, Phi_ux, Phi_xy, Phi_uy``, see
:class:`~slspy.synthesis.sls.constraints.OutputFeedbackAchievability`) are a
linear system in the entries left free, and the problem is feasible exactly
when that system is consistent. :func:`locality_feasibility` decides it for
each candidate ``d`` without an optimization:

* **state feedback** decomposes by columns: column ``j`` of ``(Phi_x, Phi_u)``
  has its own small system on its footprint. Columns are grouped by their
  local equations (exact bytes of the local matrix and right-hand side), each
  distinct one is tested once by an SVD rank test (singular values under
  ``1e-10`` of the largest are zero; consistent when the part of the
  right-hand side outside the range is at most ``1e-9``, the repo's equality
  tolerance), and the first failing column is named;
* **output feedback** couples rows and columns. Every column of the first
  equation and every row of the second is tested alone first (a necessary
  condition, and it names a column or row), then the coupled system of all
  four equations by a sweep over ``tau`` (:func:`_sweep_consistent`: each
  equation block couples the taps ``tau`` and ``tau + 1`` only, so one tap's
  dense blocks are factorized at a time, by pivoted QR, and a solution found
  is checked row by row against all the equations); the worst equation is
  named. The sweep costs ``O(T k^3)`` for ``k`` free entries per tap (up to
  :data:`SWEEP_MAX_TAP_UNKNOWNS`; beyond, or when the sweep cannot certify
  its answer, the sparse least-squares test :func:`achievability_consistent`
  decides).

A tolerance is unavoidable: on long horizons some localities leave a
least-squares residual of ``1e-9`` or less without an exact solution (the
disturbance decays below it before it reaches the support's edge). Those
count as feasible here, as they do for the solve paths (whose equality
tolerance is the same), so the answer agrees with a solve per ``d``.

The candidates: with a communication graph that has every self-loop (the
default graph ``|A| > 0`` when ``A`` has a non-zero diagonal) the supports
grow with ``d`` (``C^(d-1)`` is contained in ``C^d``), so feasibility is
monotone in ``d``: in state feedback a galloping search (``d = 1, 2, 4,
...``) followed by a bisection finds the smallest ``d`` in ``O(log d)``
tests, the cheap small ``d`` first; in output feedback, where a failing test
stops at its first inconsistent ``tau`` and costs far less than a succeeding
one, an increasing scan (a single success) is cheaper. Beyond ``d = 1 + h`` (``h``: the hops the information travels
by ``tau = T``, at most ``n - 1``) the supports no longer change, so that is
the largest ``d`` ever tested. Without self-loops the supports need not be
nested and every ``d = 1..d_max`` is tested in turn.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count
from slspy.exceptions import DimensionError, InfeasibleError, InvalidTypeError, InvalidValueError
from slspy.synthesis.core.blas import single_threaded
from slspy.synthesis.core.locality import total_hops
from slspy.synthesis.sls.diagnostics.equations import Equations, dense, transpose_system, transposed
from slspy.synthesis.sls.diagnostics.messages import _describe, _modes_message
from slspy.synthesis.sls.diagnostics.rank import (
    SWEEP_MAX_TAP_UNKNOWNS,
    _first_failing_column,
    _sweep_consistent,
    achievability_consistent,
)
from slspy.synthesis.sls.diagnostics.results import LocalityFailure, LocalityFeasibility
from slspy.systems.controllability import deadbeat_index, uncontrollable_modes

__all__ = ["LocalityFailure", "LocalityFeasibility", "locality_feasibility", "smallest_feasible_locality",
           "achievability_consistent", "locality_test", "DENSE_MAX_STATES"]

#: the mode and horizon tests use dense O(n^3) linear algebra up to this many states
DENSE_MAX_STATES = 400


def _test(system: Any, supports: dict[str, list[Any] | None], T: int, d: int) -> LocalityFailure | None:
    """:func:`_rank_tests` with the BLAS pools on one thread: its dense rank tests (SVDs and pivoted QRs of some
    hundreds of rows) ran 12 times slower with OpenBLAS's two threads when the machine was busy (0.3 s against
    4 s for one output-feedback test of the paper chain)."""
    with single_threaded():
        return _rank_tests(system, supports, T, d)


def _rank_tests(system: Any, supports: dict[str, list[Any] | None], T: int, d: int) -> LocalityFailure | None:
    """``None`` when the achievability equations hold on ``supports``, else where they fail."""
    sf = system.state_feedback
    if sf:
        eqs = Equations(system, {"x": supports.get("x"), "u": supports.get("u")}, T, equations=(0,))
        found = _first_failing_column(eqs)
        if found is None:
            return None
        j, row = found
        _, tau, i, jj = eqs.label(row)
        side, text, index, node = _describe(0, tau, i, jj, T, state_feedback=True)
        return LocalityFailure(d=d, side="column", index=j, tau=tau, node=node, equation=text, output_feedback=False)
    # output feedback: each column of the first equation alone, then each row of the second alone
    from slspy.systems.lti import LTISystem

    first = LTISystem(A=sp.csr_array(system.A), B2=sp.csr_array(system.B2))
    eqs = Equations(first, {"x": supports.get("xx"), "u": supports.get("ux")}, T, equations=(0,))
    found = _first_failing_column(eqs)
    if found is not None:
        j, row = found
        _, tau, i, jj = eqs.label(row)
        _, text, _, node = _describe(0, tau, i, jj, T, state_feedback=False)
        return LocalityFailure(d=d, side="column", index=j, tau=tau, node=node, equation=text, output_feedback=True)
    dual = transpose_system(system)
    eqs = Equations(dual, {"x": transposed(supports.get("xx")), "u": transposed(supports.get("xy"))}, T,
                     equations=(0,))
    found = _first_failing_column(eqs)
    if found is not None:
        j, row = found
        _, tau, i, jj = eqs.label(row)
        # transposed back: row j of the second equation, node i
        _, text, _, node = _describe(2, tau, jj, i, T, state_feedback=False)
        return LocalityFailure(d=d, side="row", index=j, tau=tau, node=node, equation=text, output_feedback=True)
    eqs = Equations(system, supports, T, equations=(0, 1, 2, 3))
    per_tap = int(np.bincount(eqs.var_tau, minlength=T + 1).max(initial=0)) if eqs.n_unknowns else 0
    ok = None
    if per_tap <= SWEEP_MAX_TAP_UNKNOWNS:
        ok, worst = _sweep_consistent(eqs)
        if ok is None:  # the pivoted QR could not certify its answer: SVDs, then the sparse least-squares test
            ok, worst = _sweep_consistent(eqs, svd=True)
    if ok is None:
        ok, worst = achievability_consistent(eqs.E, eqs.e)
    if ok:
        return None
    eq, tau, i, j = eqs.label(worst)
    side, text, index, node = _describe(eq, tau, i, j, T, state_feedback=False)
    return LocalityFailure(d=d, side="coupled", index=index, tau=tau, node=node, equation=text, output_feedback=True)

def locality_test(system: Any, supports: dict[str, list[Any] | None], horizon: int) -> LocalityFailure | None:
    """Whether the achievability equations of ``system`` hold on ``supports`` (``None`` if so, else where not).

    ``supports`` maps map names (``"x"``, ``"u"``; or ``"xx"``, ``"ux"``,
    ``"xy"``, ``"uy"``) to ``T + 1`` sparse boolean taps (absent or ``None``:
    unrestricted); the strictly proper maps' ``tau = 0`` tap is ignored. The
    returned failure's ``d`` is 0 (no locality named).
    """
    return _test(system, supports, horizon, 0)

def _check_system(system: Any) -> None:
    from slspy.systems.lti import LTISystem

    if not isinstance(system, LTISystem):
        raise InvalidTypeError(f"system must be an LTISystem; got {type(system).__name__}.")
    if system.n_inputs == 0:
        raise InvalidValueError("the system has no control inputs (B2 is empty); no locality can be feasible.")

def _why_none(system: Any, horizon: int, loc: Any, upper: int, saturation: int, failure: LocalityFailure,
              nested: bool) -> str:
    """The reason no ``d <= upper`` works: modes, horizon, the communication pattern, or ``d_max``."""
    n, sf = system.n_states, system.state_feedback
    if n <= DENSE_MAX_STATES:
        A, B2 = dense(system.A), dense(system.B2)
        modes = uncontrollable_modes(A, B2)
        if modes:
            return _modes_message(modes, "uncontrollable", "B2")
        if not sf:
            modes = uncontrollable_modes(A.T, dense(system.C2).T)
            if modes:
                return _modes_message(modes, "unobservable", "C2")
        need = deadbeat_index(A, B2, limit=n + 1, start=horizon)
        if not sf:
            need_o = deadbeat_index(A.T, dense(system.C2).T, limit=n + 1, start=horizon)
            need = None if need is None or need_o is None else max(need, need_o)
        if need is not None and horizon < need:
            return (f"the horizon T = {horizon} is too short: this plant needs at least T = {need} steps to bring "
                    f"every state to 0 (its deadbeat index), with any locality; use horizon >= {need}.")
    where = failure.describe()
    if not nested:
        return (f"no d <= d_max = {upper} works ({where}); the communication graph lacks self-loops, so the supports "
                "are not nested in d and a larger d_max may still help.")
    if upper < saturation:
        return (f"no d <= d_max = {upper} works ({where}); the supports keep growing up to d = {saturation}: "
                f"raise d_max.")
    return (f"with comm_speed={loc.comm_speed:g} and act_delay={loc.act_delay:g} even d = {upper} (where the "
            f"information pattern, not d, limits the supports) is infeasible ({where}): communicate faster, "
            f"reduce the actuation delay or lengthen the horizon.")

def locality_feasibility(
    system: Any,
    *,
    horizon: int,
    comm_speed: float = 1.0,
    act_delay: float = 0.0,
    d_max: int | None = None,
    graph: Any = None,
) -> LocalityFeasibility:
    """The smallest ``d`` for which SLS with ``Locality(d=d, ...)`` is feasible, and why ``d - 1`` is not.

    State and output feedback (from ``system.state_feedback``). The test is
    a consistency test of the achievability equations on the locality's
    supports (see the module docstring), never an optimization, so it
    ignores objectives and other constraints: a problem with more
    constraints may need more.

    Parameters
    ----------
    system : LTISystem
        The plant.
    horizon : int
        The FIR horizon ``T >= 1``.
    comm_speed, act_delay : float
        As in :class:`~slspy.synthesis.sls.constraints.Locality`.
    d_max : int, optional
        The largest ``d`` to try. Default: the ``d`` beyond which the supports
        no longer change (``1 + min(h, n - 1)``, ``h`` the hops of the
        information pattern by ``tau = T``) when the communication graph has
        every self-loop, else ``n``.
    graph : array_like, optional
        The communication graph (default ``|A| > 0``).

    Returns
    -------
    LocalityFeasibility

    Raises
    ------
    InfeasibleError
        No ``d <= d_max`` is feasible; the message says why (an
        uncontrollable or unobservable mode, too short a horizon, the
        communication speed or delay, or ``d_max``) and names the failing
        column or row; the error's ``failure`` attribute holds the
        :class:`LocalityFailure` at the largest ``d`` tested.

    See Also
    --------
    LocalityFeasibility : the result.
    smallest_feasible_locality : only the radius.
    slspy.analysis.uncontrollable_modes : a cause no locality removes.

    Examples
    --------
    >>> import slspy
    >>> from slspy.sls import locality_feasibility
    >>> result = locality_feasibility(slspy.systems.chain(10), horizon=10, comm_speed=2, act_delay=1)
    >>> result.d, result.failing_below.side
    (3, 'column')
    """
    from slspy.synthesis.sls.constraints import Locality

    _check_system(system)
    horizon = as_count(horizon, "horizon", minimum=1)
    base = Locality(d=1, comm_speed=comm_speed, act_delay=act_delay, graph=graph)
    if d_max is not None:
        d_max = as_count(d_max, "d_max", minimum=1)
    n = system.n_states
    C = sp.csr_array(system.A if base.graph is None else base.graph)
    if C.shape != (n, n):
        raise DimensionError(f"graph must be {n}x{n} (n_states x n_states); got {C.shape}.")
    nested = bool(np.all(C.diagonal() != 0))
    if nested:
        saturation = 1 + min(total_hops(horizon, base.comm_speed, base.act_delay), n - 1)
        upper = saturation if d_max is None else min(d_max, saturation)
    else:
        saturation = n if d_max is None else d_max
        upper = saturation
    tested: list[tuple[int, bool]] = []
    failures: dict[int, LocalityFailure] = {}

    def feasible(d: int) -> bool:
        loc = Locality(d=d, comm_speed=base.comm_speed, act_delay=base.act_delay, graph=base.graph)
        failure = _test(system, loc.sparse_support(system, horizon), horizon, d)
        tested.append((d, failure is None))
        if failure is not None:
            failures[d] = failure
        return failure is None

    found = None
    # Output feedback: a test that fails stops early (at the first inconsistent tau) and costs little next to one
    # that succeeds, so an increasing scan (one success) beats a bisection (several). State feedback: every test
    # costs about the same, so gallop and bisect.
    if nested and system.state_feedback:
        lo, d = 0, 1  # feasible(lo) is False (lo = 0 is no d at all)
        while True:
            if feasible(d):
                hi = d
                break
            lo = d
            if d == upper:
                hi = None
                break
            d = min(2 * d, upper)
        if hi is not None:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if feasible(mid):
                    hi = mid
                else:
                    lo = mid
            found = hi
        search = "bisection"
    else:  # with nested supports the first feasible d is the smallest; without, every d is tried in turn
        for d in range(1, upper + 1):
            if feasible(d):
                found = d
                break
        search = "scan"
    if found is None:
        failure = failures[upper]
        error = InfeasibleError(
            f"no locality d <= {upper} is feasible at horizon {horizon}: "
            f"{_why_none(system, horizon, base, upper, saturation, failure, nested)}"
        )
        error.failure = failure
        raise error
    return LocalityFeasibility(d=found, failing_below=failures.get(found - 1), tested=tuple(tested),
                               saturation=saturation, search=search, output_feedback=not system.state_feedback)

def smallest_feasible_locality(
    system: Any,
    *,
    horizon: int,
    comm_speed: float = 1.0,
    act_delay: float = 0.0,
    d_max: int | None = None,
    graph: Any = None,
) -> int:
    """The smallest ``d`` for which SLS with ``Locality(d=d, comm_speed=..., act_delay=...)`` is feasible.

    A shortcut for ``locality_feasibility(...).d``; see
    :func:`locality_feasibility` for the method, the parameters and the
    :class:`~slspy.InfeasibleError` raised when no ``d <= d_max`` works.

    See Also
    --------
    locality_feasibility : the same search, with the reason ``d - 1`` fails.
    Locality : the constraint searched over.

    Examples
    --------
    >>> import slspy
    >>> from slspy.sls import smallest_feasible_locality
    >>> smallest_feasible_locality(slspy.systems.chain(10), horizon=10, comm_speed=2, act_delay=1)
    3
    """
    return locality_feasibility(system, horizon=horizon, comm_speed=comm_speed, act_delay=act_delay,
                                d_max=d_max, graph=graph).d
