"""The DLMPC step record and the validation of the solvers' parameters and ADMM options."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_flag, as_matrix, check_numeric, readonly
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError
from slspy.synthesis.core.executors import make_executor

__all__ = ["DLMPCStep", "check_options"]



@dataclass(frozen=True)
class DLMPCStep:
    """One DLMPC solve.

    Attributes
    ----------
    x_pred : ndarray, shape (T, n)
        Predicted states ``x(0..T-1)`` (``x_pred[0]`` is the measured state), from
        the column variable ``Psi``, which satisfies the dynamics exactly.
    u_pred : ndarray, shape (T-1, m)
        Predicted inputs ``u(0..T-2)``; the controller applies ``u_pred[0]``.
    objective_value : float
        The cost of ``(x_pred, u_pred)``.
    iterations : int
        ADMM iterations of this solve.
    primal_residual, dual_residual : float
        ``||Phi - Psi||`` and ``rho ||Psi^k - Psi^{k-1}||`` (Frobenius, over the
        row agents' copies) at the last iteration.
    status : str
        ``"optimal"`` (stopping rule met) or ``"max_iterations"``.
    solve_time : float
        Wall time of the solve, seconds.
    rho : float
        The penalty at the end (changes with ``adaptive_rho``).
    constraint_violation : float
        Largest violation of the state/input constraints by ``(x_pred, u_pred)``
        (the row variables satisfy them exactly; ``Psi`` up to the residual).
    input_correction : float
        How far (largest entry) the predicted inputs were moved onto the hard
        input set ``lower <= K_u u <= upper``. ``Psi``'s inputs may exceed a bound
        by the ADMM tolerance ``tolerance (1 + |bound|)`` when the stopping rule
        holds; an ``"optimal"`` step's inputs are then projected onto the set
        (entry-wise clipping for rows on one input, a small QP otherwise) and
        ``x_pred`` is re-simulated from them, so that no input of an
        ``"optimal"`` step violates a hard bound. 0 when nothing was moved (and
        always for a ``"max_iterations"`` step, whose violation is
        ``constraint_violation``).
    setup_time : float
        Seconds of this solve spent on one-off start-up work, included in
        ``solve_time``: robust DLMPC's cold-start disturbance responses, built
        on the first cold start and cached per controller (0 on later solves
        and for the nominal solver). The constructor's own build time is the
        solver's ``build_time``.
    """

    x_pred: np.ndarray
    u_pred: np.ndarray
    objective_value: float
    iterations: int
    primal_residual: float
    dual_residual: float
    status: str
    solve_time: float
    rho: float = 1.0
    constraint_violation: float = 0.0
    input_correction: float = 0.0
    setup_time: float = 0.0

    def __post_init__(self) -> None:
        if self.status not in ("optimal", "max_iterations"):
            raise InvalidValueError(f"status must be 'optimal' or 'max_iterations'; got {self.status!r}.")
        readonly(self.x_pred)
        readonly(self.u_pred)

    @property
    def u(self) -> np.ndarray:
        """The input to apply, ``u_pred[0]``."""
        return self.u_pred[0]


# --------------------------------------------------------------------------- validation


def _as_int(value: Any, name: str, *, minimum: int) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise InvalidTypeError(f"{name} must be an int >= {minimum}; got {value!r} ({type(value).__name__}).")
    if value < minimum:
        raise InvalidValueError(f"{name} must be >= {minimum}; got {value}.")
    return int(value)


def _as_positive(value: Any, name: str) -> float:
    check_numeric(value, name, what="a positive number")
    if np.ndim(value) != 0:
        raise InvalidTypeError(f"{name} must be a positive number; got an array of shape {np.shape(value)}.")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise InvalidValueError(f"{name} must be a finite positive number; got {value}.")
    return value


def check_options(**options: Any) -> dict[str, Any]:
    """The ADMM options among ``rho``, ``adaptive_rho``, ``tolerance``, ``max_iterations``, ``chunk_size``,
    ``relaxation`` and ``executor``, validated (typed errors naming the option) and normalized.

    :class:`~slspy.mpc.SLSMPC` calls it when it is built, so a bad option is refused there and not on the
    first solve. ``executor`` is checked by building it (no worker starts before the first solve).
    """
    checks = {
        "rho": lambda v: _as_positive(v, "rho"),
        "adaptive_rho": lambda v: as_flag(v, "adaptive_rho"),
        "tolerance": lambda v: _as_positive(v, "tolerance"),
        "max_iterations": lambda v: _as_int(v, "max_iterations", minimum=1),
        "chunk_size": lambda v: _as_int(v, "chunk_size", minimum=1),
        "relaxation": _as_relaxation,
        "executor": lambda v: (make_executor(v), v)[1],
    }
    unknown = sorted(set(options) - set(checks))
    if unknown:
        raise InvalidValueError(f"unknown ADMM options {unknown}; the options are {tuple(checks)}.")
    return {key: checks[key](value) for key, value in options.items()}


def _as_relaxation(value: Any) -> float:
    value = _as_positive(value, "relaxation")
    if not value < 2.0:
        raise InvalidValueError(f"relaxation must lie in (0, 2); got {value}.")
    return value


def _as_bounds(value: Any, name: str, size: int, default: float) -> np.ndarray:
    if value is None:
        return np.full(size, default)
    check_numeric(value, name, what="a vector of numbers (+-inf allowed)")
    arr = np.array(value, dtype=float).reshape(-1) if np.ndim(value) else np.full(size, float(value))
    if arr.shape != (size,):
        raise DimensionError(f"{name} must have {size} entries (one per constraint row); got shape {arr.shape}.")
    if np.isnan(arr).any():
        raise InvalidValueError(f"{name} contains NaN; use -inf / +inf for a missing bound.")
    return arr


def _as_constraint_matrix(K: Any, name: str, cols: int) -> sp.csr_array:
    if K is None:
        return sp.csr_array((0, cols))
    if not sp.issparse(K) and np.size(K) == 0:
        return sp.csr_array((0, cols))
    K = as_matrix(K, name, allow_sparse=True)
    if K.shape[1] != cols:
        raise DimensionError(f"{name} must have {cols} columns; got shape {K.shape}.")
    return sp.csr_array(K)

