"""The per-step result of SLS-MPC and the engine record the solve paths build (below every engine)."""

from __future__ import annotations

import numbers
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slspy._validation import as_real_array
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError

__all__ = ["MPCResult"]


@dataclass(frozen=True)
class MPCResult:
    """One SLS-MPC step, solved from the measured state ``x(0)``.

    Attributes
    ----------
    u : ndarray, shape (m,)
        The input to apply, ``u(0)``.
    objective_value : float
        The MPC cost of the predicted (nominal) trajectory,
        ``sum_{k=0}^{T-1} ||Q_sqrt x(k)||^2 + sum_{k=0}^{T-2} ||R_sqrt u(k)||^2``
        (``x(0)`` included; without the soft-constraint penalty).
    x_pred : ndarray, shape (T, n)
        Predicted states ``x(0), ..., x(T-1)`` (row ``k`` is ``x(k)``; ``x(0)`` is the measured state).
    u_pred : ndarray, shape (T-1, m)
        Predicted inputs ``u(0), ..., u(T-2)``.
    status : str
        ``"optimal"`` (``"optimal_inaccurate"`` when Clarabel says so; for ADMM
        ``"max_iterations"`` when it stopped on the iteration limit).
    iterations : int
        Solver iterations (Clarabel's interior-point iterations, or ADMM iterations).
    solve_time : float
        Wall-clock seconds of this step (the first centralized step includes building the problem).
    method : str
        ``"centralized"`` or ``"admm"``.
    max_slack : float
        Largest softening of a state constraint (0 with hard constraints).
    primal_residual, dual_residual : float or None
        The final ADMM residuals (``None`` for the centralized solve).
    build_time : float or None
        Seconds the engine (DLMPC: the solver's agents and column projections)
        took to build, apart from ``solve_time`` (``None`` for the other paths).
    setup_time : float or None
        Seconds of ``solve_time`` spent on one-off start-up work (robust DLMPC's
        cold-start disturbance responses, built once per controller; 0 on later
        steps; ``None`` for the other paths).

    See Also
    --------
    SLSMPC.solve : returns one.
    MPCController : keeps one per closed-loop step.

    Examples
    --------
    The predicted trajectory starts at the measured state, follows the plant's dynamics and keeps the input
    bounds:

    >>> import numpy as np, slspy
    >>> from slspy.mpc import SLSMPC, LinearConstraint
    >>> plant = slspy.LTISystem(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])
    >>> mpc = SLSMPC(plant, horizon=10, input_constraints=[LinearConstraint([[1.0]], lower=-2, upper=2)])
    >>> res = mpc.solve([0.5, 0.0])
    >>> bool(np.allclose(res.x_pred[0], [0.5, 0.0]) and np.allclose(res.u_pred[0], res.u))
    True
    >>> bool(np.allclose(res.x_pred[1:], res.x_pred[:-1] @ plant.A.T + res.u_pred @ plant.B2.T, atol=1e-6))
    True
    >>> bool(np.abs(res.u_pred).max() <= 2 + 1e-6)
    True
    """

    u: np.ndarray
    objective_value: float
    x_pred: np.ndarray
    u_pred: np.ndarray
    status: str
    iterations: int
    solve_time: float
    method: str = "centralized"
    max_slack: float = 0.0
    primal_residual: float | None = None
    dual_residual: float | None = None
    build_time: float | None = None
    setup_time: float | None = None

    def __post_init__(self) -> None:
        # a step is a solved problem: every number in it is finite, whatever its status
        value = self.objective_value
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
            raise InvalidTypeError(f"objective_value must be a real number; got {value!r}.")
        if not np.isfinite(float(value)):
            raise InvalidValueError(f"objective_value must be finite; got {float(value)}. A step with a non-finite "
                                    "cost is not a solution: raise SolverError instead of returning it.")
        object.__setattr__(self, "objective_value", float(value))
        for name in ("u", "x_pred", "u_pred"):
            arr = np.array(as_real_array(getattr(self, name), name), dtype=float)
            bad = np.flatnonzero(~np.isfinite(arr.reshape(-1)))
            if bad.size:
                raise InvalidValueError(f"{name} must be finite; it holds {arr.reshape(-1)[bad[0]]} at flat entries "
                                        f"{bad[:5].tolist()}. A step with non-finite predictions is not a solution "
                                        f"(status {self.status!r}): raise SolverError instead of returning it.")
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
        if self.x_pred.ndim != 2 or self.u_pred.ndim != 2 or self.u_pred.shape[0] != self.x_pred.shape[0] - 1:
            raise DimensionError(f"x_pred must be (T, n) and u_pred (T-1, m); got {self.x_pred.shape} and "
                                 f"{self.u_pred.shape}.")
        if self.u.shape != (self.u_pred.shape[1],):
            raise DimensionError(f"u must have shape ({self.u_pred.shape[1]},); got {self.u.shape}.")
        if not isinstance(self.status, str) or not isinstance(self.method, str):
            raise InvalidTypeError(f"status and method must be strings; got {self.status!r} and {self.method!r}.")
        if isinstance(self.iterations, (bool, np.bool_)) or not isinstance(self.iterations, numbers.Integral) \
                or self.iterations < 0:
            raise InvalidValueError(f"iterations must be an integer >= 0; got {self.iterations!r}.")
        object.__setattr__(self, "iterations", int(self.iterations))
        for name, optional in (("solve_time", False), ("max_slack", False), ("primal_residual", True),
                               ("dual_residual", True), ("build_time", True), ("setup_time", True)):
            number = getattr(self, name)
            if optional and number is None:
                continue
            if isinstance(number, (bool, np.bool_)) or not isinstance(number, numbers.Real):
                raise InvalidTypeError(f"{name} must be a real number{' or None' if optional else ''}; got "
                                       f"{number!r}.")
            if not (np.isfinite(float(number)) and float(number) >= 0):
                raise InvalidValueError(f"{name} must be finite and >= 0; got {float(number)}.")
            object.__setattr__(self, name, float(number))



def _no_state() -> None:
    return None


def _ignore_state(state: Any) -> None:
    return None


@dataclass
class _Engine:
    """A compiled solver for one user of the controller (the SLSMPC itself, or one MPCController).

    ``snapshot()`` returns what the next solve starts from (ADMM's warm start; ``None`` for the centralized
    solve, whose answer does not depend on earlier solves) and ``restore(state)`` puts it back, so that a
    controller's ``output`` can solve without changing what the next step starts from.
    """

    solve: Any
    lock: threading.Lock = field(default_factory=threading.Lock)
    warm: bool = False
    snapshot: Any = _no_state
    restore: Any = _ignore_state
    stateful: bool = False  # snapshot/restore hold a warm start (False: the solve starts from its own state)


_CURRENT = object()  # SLSMPC._run_from: start from the engine's current state
