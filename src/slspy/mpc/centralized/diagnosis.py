"""Which constraint rows cannot all be met: the elastic (phase-1) centralized problem."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import InaccurateSolutionWarning, InfeasibleError, SLSpyError
from slspy.mpc.centralized.problem import CentralizedProblem, memory_estimate
from slspy.mpc.constraints import signed_rows

__all__ = ["infeasible_rows"]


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
