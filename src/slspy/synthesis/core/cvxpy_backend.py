"""The cvxpy backend: run a cvxpy problem and map its status to slspy's errors.

cvxpy is imported here on first use only (``import slspy`` does not load it).
"""

from __future__ import annotations

import time
import warnings
from typing import Any

from slspy.exceptions import (
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidValueError,
    SolverError,
    UnboundedError,
)

__all__ = ["solve_cvxpy", "installed_solvers", "check_solver", "solver_options"]

DEFAULT_SOLVER = "CLARABEL"


def solver_options(solver: str | None, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` for ``solver`` (``None``: the default), with Clarabel held to one thread unless told otherwise.

    Clarabel's first solve starts a process-wide pool of native threads
    (``max_threads=0``, its default), and a process forked after that (a
    ``multiprocessing`` / ``concurrent.futures`` worker under the ``"fork"``
    start method, Linux's default before Python 3.14) hangs in its next
    Clarabel solve, since the pool's threads do not survive the fork.
    ``max_threads=1`` starts none, and costs nothing with its default
    factorization (QDLDL, single-threaded). A ``max_threads`` in ``options``
    is kept.
    """
    kwargs = dict(options)
    if (solver or DEFAULT_SOLVER).upper() == "CLARABEL":
        kwargs.setdefault("max_threads", 1)
    return kwargs


def installed_solvers() -> list[str]:
    """The cvxpy solvers installed here."""
    import cvxpy as cp

    return list(cp.installed_solvers())


def check_solver(solver: Any) -> str | None:
    """``solver`` itself if it is ``None`` or an installed cvxpy solver's name, else a typed error."""
    if solver is None:
        return None
    if not isinstance(solver, str):
        raise InvalidValueError(f"solver must be a cvxpy solver name such as 'CLARABEL'; got {solver!r}.")
    installed = installed_solvers()
    if solver not in installed:
        raise InvalidValueError(f"solver {solver!r} is not installed; installed: {installed}.")
    return solver


def solve_cvxpy(problem: Any, *, solver: str | None, options: dict[str, Any],
                warn_inaccurate: bool = True) -> tuple[str, float, float]:
    """Solve ``problem`` and map cvxpy's status to slspy's errors.

    Returns ``(status, compile_time, solve_time)``: cvxpy's canonicalization
    time and the solver's own time, measured separately. An
    ``optimal_inaccurate`` status warns (:class:`~slspy.InaccurateSolutionWarning`)
    unless ``warn_inaccurate=False`` (a caller that checks the answer first and
    then warns or declines it). A solver that stops without an answer (an
    iteration or time limit) raises :class:`~slspy.SolverError` with the
    solver's ``status`` as an attribute.
    """
    import cvxpy as cp

    if solver is None:
        solver = DEFAULT_SOLVER
    kwargs = solver_options(solver, options)
    try:
        with warnings.catch_warnings():
            # cvxpy's own "may be inaccurate" warning is replaced by ours below.
            warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
            start = time.perf_counter()
            # get_problem_data / solve_via_data / unpack_results is cvxpy's documented
            # split of Problem.solve: it lets us time canonicalization and the solver apart.
            data, chain, inverse_data = problem.get_problem_data(solver, solver_opts=kwargs)
            mid = time.perf_counter()
            raw = chain.solve_via_data(problem, data, solver_opts=kwargs)
            problem.unpack_results(raw, chain, inverse_data)
            end = time.perf_counter()
    except cp.error.DCPError as exc:
        raise InvalidValueError(
            f"the composed objective or a constraint is not convex under cvxpy's DCP rules ({exc}); "
            "a Custom module must return a convex expression."
        ) from None
    except cp.error.SolverError as exc:
        raise SolverError(f"solver {solver} failed: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise InvalidValueError(f"bad solver or solver options for {solver}: {exc}") from None
    compile_time, elapsed = mid - start, end - mid
    status = problem.status
    if status == cp.OPTIMAL:
        return "optimal", compile_time, float(elapsed)
    if status == cp.OPTIMAL_INACCURATE:
        if not warn_inaccurate:
            return "optimal_inaccurate", compile_time, float(elapsed)
        warnings.warn(
            f"{solver} returned an inaccurate solution (optimal_inaccurate); check the result or tighten "
            "the solver tolerances.",
            InaccurateSolutionWarning,
            stacklevel=4,
        )
        return "optimal_inaccurate", compile_time, float(elapsed)
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise InfeasibleError(
            f"the synthesis problem is infeasible ({status} from {solver}): relax the constraints "
            "(larger locality d, faster comm_speed, smaller act_delay, longer horizon)."
        )
    if status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        raise UnboundedError(f"the synthesis problem is unbounded ({status} from {solver}).")
    error = SolverError(
        f"{solver} stopped with status {status!r} (for example an iteration or time limit); the result "
        "is not optimal. Raise the solver's limits or try another solver."
    )
    error.status = status
    raise error
