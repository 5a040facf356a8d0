"""The blended controller of two-blend SLS in closed loop (``simulate_two_blend`` of the MATLAB SLS toolbox).

The design is :func:`~slspy.synthesis.sls.two_blend.two_blend_sls`; this module runs it: the disturbance
estimate split by the two saturation levels, each part fed to its controller, and the states and inputs that
result (see :func:`simulate_two_blend` for the estimator indexing, corrected from the toolbox's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from slspy._validation import as_count, as_signal, readonly
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError
from slspy.synthesis.sls.two_blend import TwoBlendResult, _as_limit, _check_plant

__all__ = ["TwoBlendSimulation", "simulate_two_blend"]


@dataclass(frozen=True)
class TwoBlendSimulation:
    """One run of the blended controller (:func:`simulate_two_blend`); every signal is ``(steps + 1, dim)``.

    Attributes
    ----------
    x : ndarray
        States ``x[0..steps]``.
    u : ndarray
        Inputs ``u[0..steps-1]`` (the last row is zero: no input is applied after the last step).
    x_hat : ndarray
        The controller's predictions ``x_hat[t]``.
    w_hat : ndarray
        The disturbance estimates ``w_hat[t] = x[t] - x_hat[t]``.

    See Also
    --------
    simulate_two_blend : returns one.
    TwoBlendResult : the design simulated.

    Examples
    --------
    The run follows the plant, and the estimates are what the controller saw:

    >>> import numpy as np
    >>> from slspy import LTISystem
    >>> from slspy.sls import simulate_two_blend, two_blend_sls
    >>> A = np.array([[0.9, 0.3], [0.3, 0.9]])
    >>> plant = LTISystem.from_plant(A, np.eye(2))
    >>> blend = two_blend_sls(plant, horizon=3, eta=(0.5, 1.0), noise_std=0.5)
    >>> w = np.random.default_rng(0).uniform(-1, 1, (6, 2))
    >>> run = simulate_two_blend(plant, blend, w)
    >>> bool(np.allclose(run.x[1:], run.x[:-1] @ A.T + run.u[:-1] + w))  # x[t+1] = A x[t] + u[t] + w[t]
    True
    >>> bool(np.allclose(run.w_hat, run.x - run.x_hat))
    True
    """

    x: np.ndarray
    u: np.ndarray
    x_hat: np.ndarray
    w_hat: np.ndarray

    def __post_init__(self) -> None:
        for name in ("x", "u", "x_hat", "w_hat"):
            object.__setattr__(self, name, readonly(np.array(getattr(self, name), dtype=float)))

    @property
    def largest_state(self) -> float:
        """``max |x[t]_i|`` over the run (what the toolbox example prints)."""
        return float(np.abs(self.x).max())


def _sat(v: np.ndarray, level: float) -> np.ndarray:
    return np.clip(v, -level, level)


def simulate_two_blend(
    system: Any,
    design: TwoBlendResult,
    disturbance: Any,
    *,
    u_max: float | None = None,
    anti_windup_steps: int = 0,
) -> TwoBlendSimulation:
    r"""Simulate the blended controller of two-blend SLS against a disturbance sequence.

    With :math:`x[0] = 0`, for ``t = 0 .. steps-1``:

    .. math::

        \hat w[t] &= x[t] - \hat x[t], \quad d_1[t] = \mathrm{sat}_{\eta_1}(\hat w[t]), \quad
        d_2[t] = \mathrm{sat}_{\eta_2}(\hat w[t]) - d_1[t], \quad e[t] = \hat w[t] - \mathrm{sat}_{\eta_2}(\hat w[t]) \\
        u[t] &= \mathrm{sat}_{u_{\max}}\Big(\sum_{k=1}^{T} \Phi_u^1[k] d_1[t+1-k] + \Phi_u^2[k] d_2[t+1-k]\Big) \\
        x[t+1] &= A x[t] + B_1 w[t] + B_2 u[t] \\
        \hat x[t+1] &= \sum_{k=2}^{T} \Phi_x^1[k] d_1[t+2-k] + \Phi_x^2[k] d_2[t+2-k]
                      + \sum_{j=1}^{N_{aw}} A^{j} e[t+1-j]

    (terms with a negative time index are zero). Without saturation
    (:math:`|\hat w| \le \eta_1`, no ``u_max``) this is the SLS controller of
    ``Phi^1`` and ``x = Phi_x^1 B1 w``. The last sum is the anti-windup term: the
    part of the estimate beyond :math:`\eta_2`, which neither controller acts
    on, is predicted by the open-loop dynamics for ``N_aw`` steps so that it is
    not estimated again as a new disturbance.

    The toolbox's ``simulate_two_blend`` writes its prediction into ``x_hat(:, t)``
    but reads ``x_hat(:, t+1)`` (still zero) for ``w_hat``, so there ``w_hat`` is the
    state itself; here the prediction is used as ``simulate_state_fdbk`` uses it.
    Its ``satParams.tau_`` is ``anti_windup_steps - 1`` (``tau_ = -2`` or ``-1``:
    none), with the same powers ``A^(k-1)`` of its time index.

    Parameters
    ----------
    system : LTISystem
        The state-feedback plant the design is for.
    design : TwoBlendResult
        From :func:`two_blend_sls` (its ``eta`` is used).
    disturbance : array_like, shape ``(steps, n_w)``
        ``w[t]``, one row per step (a 1-D array is one column: a plant with one disturbance).
    u_max : float, optional
        Input saturation level (``None``: the design's ``u_max``, ``inf`` for none).
    anti_windup_steps : int, default 0
        ``N_aw >= 0``.

    Returns
    -------
    TwoBlendSimulation

    Raises
    ------
    InvalidTypeError
        ``system`` or ``design`` of the wrong type.
    DimensionError
        The disturbance or the design does not fit the plant.

    See Also
    --------
    TwoBlendSimulation : the result.
    two_blend_sls : the design to simulate.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy import LTISystem
    >>> from slspy.sls import two_blend_sls
    >>> plant = LTISystem.from_plant(np.array([[0.9, 0.3], [0.3, 0.9]]), np.eye(2))
    >>> blend = two_blend_sls(plant, horizon=3, eta=(0.5, 1.0), noise_std=0.5)
    >>> run = simulate_two_blend(plant, blend, np.ones((6, 2)))
    >>> run.x.shape
    (7, 2)
    """
    system = _check_plant(system, "simulate_two_blend")
    if not isinstance(design, TwoBlendResult):
        raise InvalidTypeError(f"design must be a TwoBlendResult (from two_blend_sls); got {type(design).__name__}.")
    A, B2 = np.asarray(system.dense("A"), float), np.asarray(system.dense("B2"), float)
    B1 = np.asarray(system.dense("B1"), float)
    n, m = system.n_states, system.n_inputs
    if design.phi_x1.shape[1:] != (n, n) or design.phi_u1.shape[1:] != (m, n):
        raise DimensionError(
            f"the design is for maps {design.phi_x1.shape[1:]} and {design.phi_u1.shape[1:]}; this plant needs "
            f"({n}, {n}) and ({m}, {n})."
        )
    w = as_signal(disturbance, "disturbance")
    if w.shape[1] != B1.shape[1]:
        raise DimensionError(
            f"disturbance must be (steps, {B1.shape[1]}) (one column per column of B1); got shape {w.shape}. "
            "Pass one row per step."
        )
    if not np.all(np.isfinite(w)):
        raise InvalidValueError("disturbance must be finite.")
    u_level = design.u_max if u_max is None else _as_limit(u_max, "u_max")
    n_aw = as_count(anti_windup_steps, "anti_windup_steps")
    e1, e2 = design.eta
    T, steps = design.horizon, w.shape[0]
    powers = [np.linalg.matrix_power(A, j) for j in range(n_aw + 1)]
    x, x_hat, w_hat = np.zeros((steps + 1, n)), np.zeros((steps + 1, n)), np.zeros((steps + 1, n))
    u = np.zeros((steps + 1, m))
    d1, d2, extra = np.zeros((steps + 1, n)), np.zeros((steps + 1, n)), np.zeros((steps + 1, n))
    for t in range(steps):
        w_hat[t] = x[t] - x_hat[t]
        d1[t] = _sat(w_hat[t], e1)
        d2[t] = _sat(w_hat[t], e2) - d1[t]
        extra[t] = w_hat[t] - _sat(w_hat[t], e2)
        acc = np.zeros(m)
        for k in range(1, min(T, t + 1) + 1):
            acc += design.phi_u1[k] @ d1[t + 1 - k] + design.phi_u2[k] @ d2[t + 1 - k]
        u[t] = _sat(acc, u_level) if math.isfinite(u_level) else acc
        x[t + 1] = A @ x[t] + B1 @ w[t] + B2 @ u[t]
        pred = np.zeros(n)
        for k in range(2, min(T, t + 2) + 1):
            pred += design.phi_x1[k] @ d1[t + 2 - k] + design.phi_x2[k] @ d2[t + 2 - k]
        for j in range(1, min(n_aw, t + 1) + 1):
            pred += powers[j] @ extra[t + 1 - j]
        x_hat[t + 1] = pred
    w_hat[steps] = x[steps] - x_hat[steps]
    return TwoBlendSimulation(x=x, u=u, x_hat=x_hat, w_hat=w_hat)
