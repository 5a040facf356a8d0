r"""Regularization for design (RFD): actuator selection by a group norm (SLS-MATLAB's ``state_fdbk_rfd_example``).

For each weight :math:`\lambda` of a sweep, the SLS problem

.. math:: \min\ \|G(\Phi)\|_{H_2}^2 + \lambda \sum_{i=1}^{m} \big\|\text{row}_i\,[\Phi_u[0] \cdots \Phi_u[T]]\big\|_2

(:class:`~slspy.synthesis.sls.objectives.H2` plus :class:`~slspy.synthesis.sls.norms.ActuatorNorm`, under the
user's constraints) drives whole rows of :math:`\Phi_u` to zero; the actuators whose row norm stays above a
threshold are kept, and the plain H2 problem is solved again on the plant with only those actuators
(:func:`select_actuators`, the toolbox's ``update_actuation``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from slspy._validation import as_count, as_positive_float, readonly
from slspy.exceptions import DimensionError, InfeasibleError, InvalidTypeError, InvalidValueError
from slspy.synthesis.sls.algorithm import SLS
from slspy.synthesis.sls.modules import SLSConstraint
from slspy.synthesis.sls.norms import ActuatorNorm
from slspy.synthesis.sls.objectives import H2
from slspy.systems.lti import LTISystem

__all__ = ["select_actuators", "RFDStep", "RFDResult", "rfd_actuator_selection"]


def _check_system(system: Any) -> LTISystem:
    if not isinstance(system, LTISystem):
        raise InvalidTypeError(f"system must be an slspy LTISystem; got {type(system).__name__}.")
    if not system.state_feedback:
        raise InvalidValueError("RFD actuator selection is for state feedback; the system has C2. Pass a "
                                "state-feedback LTISystem.")
    return system


def select_actuators(system: LTISystem, kept: Iterable[int]) -> LTISystem:
    """The plant with only the actuators ``kept`` (0-based columns of ``B2`` and ``D12``; the toolbox's
    ``update_actuation``).

    Parameters
    ----------
    system : LTISystem
        State feedback.
    kept : iterable of int
        Distinct 0-based actuator indices, at least one.

    See Also
    --------
    rfd_actuator_selection : chooses the actuators to keep.

    Examples
    --------
    >>> import slspy
    >>> select_actuators(slspy.systems.chain(n=4), [0, 2]).n_inputs
    2
    """
    system = _check_system(system)
    idx = [as_count(int(k) if isinstance(k, np.integer) else k, "an actuator index") for k in kept]
    m = system.n_inputs
    if not idx:
        raise InvalidValueError("select_actuators needs at least one actuator; got none (a plant without inputs "
                                "has nothing to design).")
    if len(set(idx)) != len(idx) or max(idx) >= m:
        raise InvalidValueError(f"kept must be distinct actuator indices in 0..{m - 1}; got {idx}.")
    return system.with_matrices(B2=system.dense("B2")[:, idx], D12=system.dense("D12")[:, idx])


@dataclass(frozen=True)
class RFDStep:
    """One weight of the sweep.

    Attributes
    ----------
    weight : float
        The actuator-norm weight ``lambda``.
    actuator_norms : ndarray
        Each actuator's row norm ``||row_i [Phi_u[0..T]]||_2`` in the regularized design.
    kept : ndarray of int
        The 0-based actuators whose norm exceeds the threshold (:attr:`kept_one_based` as the toolbox prints them).
    h2_after : float or None
        The squared H2 norm of the plain H2 design with only those actuators; ``None`` when it is infeasible
        (or no actuator is kept).

    See Also
    --------
    RFDResult : holds one per weight.
    rfd_actuator_selection : the sweep.

    Examples
    --------
    >>> import numpy as np, slspy
    >>> from slspy.sls import rfd_actuator_selection
    >>> out = rfd_actuator_selection(slspy.systems.chain(n=4), horizon=6, weights=[0.0])
    >>> step = out.steps[0]  # no actuator penalty: every actuator in use, the same design as with all of them
    >>> step.kept_one_based, bool(np.isclose(step.h2_after, out.h2_full, rtol=1e-6))
    ([1, 2, 3, 4], True)
    """

    weight: float
    actuator_norms: np.ndarray
    kept: np.ndarray
    h2_after: float | None

    def __post_init__(self) -> None:
        readonly(np.asarray(self.actuator_norms))
        readonly(np.asarray(self.kept))
        if self.h2_after is not None and not (math.isfinite(self.h2_after) and self.h2_after >= 0):
            raise InvalidValueError(f"h2_after must be a finite non-negative number or None; got {self.h2_after}.")

    @property
    def kept_one_based(self) -> list[int]:
        """The kept actuators numbered from 1 (SLS-MATLAB's ``acts_``)."""
        return [int(k) + 1 for k in self.kept]

    @property
    def feasible(self) -> bool:
        """Whether the re-solved H2 problem with the kept actuators is feasible."""
        return self.h2_after is not None


@dataclass(frozen=True)
class RFDResult:
    """What :func:`rfd_actuator_selection` computed.

    Attributes
    ----------
    h2_full : float or None
        The squared H2 norm of the plain design with every actuator (``None``: infeasible).
    steps : tuple of RFDStep
        One per weight, in the order given.
    threshold : float
        The row norm above which an actuator is kept.

    See Also
    --------
    rfd_actuator_selection : returns one.
    RFDStep : one weight of the sweep.

    Examples
    --------
    With no actuator penalty every actuator is kept and the full design is the plain H2 design:

    >>> import numpy as np, slspy
    >>> from slspy.sls import H2, SLS, rfd_actuator_selection
    >>> plant = slspy.systems.chain(n=4)
    >>> out = rfd_actuator_selection(plant, horizon=6, weights=[0.0])
    >>> plain = (SLS(horizon=6) + H2()).solve(plant)
    >>> bool(np.isclose(out.h2_full, plain.objective_value, rtol=1e-6)), out.steps[0].kept.tolist()
    (True, [0, 1, 2, 3])
    """

    h2_full: float | None
    steps: tuple[RFDStep, ...]
    threshold: float


def _h2_design(system: LTISystem, horizon: int, constraints: Sequence[SLSConstraint], solver: str | None,
               regularizer: ActuatorNorm | None = None):
    algorithm = SLS(horizon=horizon, solver=solver) + H2()
    if regularizer is not None:
        algorithm = algorithm + regularizer
    for module in constraints:
        algorithm = algorithm + module
    return algorithm.solve(system)


def _h2_value(system: LTISystem, result: Any) -> float:
    """``sum_tau ||(C1 Phi_x[tau] + D12 Phi_u[tau]) B1||_F^2`` (+ ``D11`` at tau = 0) of the design's maps."""
    px, pu = np.asarray(result.maps["x"], dtype=float), np.asarray(result.maps["u"], dtype=float)
    G = (system.dense("C1") @ px + system.dense("D12") @ pu) @ system.dense("B1")
    G[0] = G[0] + system.dense("D11")
    return float(np.sum(G**2))


def rfd_actuator_selection(
    system: LTISystem,
    *,
    horizon: int,
    weights: Iterable[float],
    constraints: Sequence[SLSConstraint] = (),
    threshold: float = 1e-4,
    solver: str | None = None,
) -> RFDResult:
    r"""Sweep the actuator-norm weight, keep the actuators that stay in use, re-solve plain H2 with them.

    For each ``lambda`` in ``weights``: solve ``SLS(horizon) + H2() + ActuatorNorm(weight=lambda)`` with
    ``constraints``; keep actuator ``i`` when :math:`\|\text{row}_i [\Phi_u[0] \cdots \Phi_u[T]]\|_2 >`
    ``threshold``; then solve ``SLS(horizon) + H2()`` with the same constraints on
    ``select_actuators(system, kept)``. An infeasible re-solve (or an empty selection) is reported as
    ``h2_after = None``.

    Parameters
    ----------
    system : LTISystem
        State feedback with the H2 weights (``C1``, ``D12``, ``B1``) of the design.
    horizon : int
        slspy's FIR horizon ``T``; SLS-MATLAB's ``T_`` is ``T + 1``.
    weights : iterable of float
        The weights ``lambda >= 0`` (the toolbox's ``10.^powers``), each used alone.
    constraints : sequence of SLSConstraint
        Constraint modules of both designs, for example ``[Locality(d=4, comm_speed=3, act_delay=1)]``; they
        must not depend on the number of actuators (a :class:`Locality` recomputes its supports per plant).
    threshold : float, default 1e-4
        The row-norm threshold (the toolbox's ``tol``).
    solver : str, optional
        A cvxpy solver (default Clarabel).

    Returns
    -------
    RFDResult

    See Also
    --------
    RFDResult : the result.
    select_actuators : the plant with the kept actuators.
    ActuatorNorm : the actuator-norm penalty of the sweep.

    Examples
    --------
    >>> import slspy
    >>> out = rfd_actuator_selection(slspy.systems.chain(n=4), horizon=6, weights=[0.0])
    >>> out.steps[0].kept_one_based
    [1, 2, 3, 4]
    """
    system = _check_system(system)
    horizon = as_count(horizon, "horizon", minimum=1)
    threshold = as_positive_float(threshold, "threshold")
    if isinstance(weights, (str, bytes)) or not isinstance(weights, Iterable):
        raise InvalidTypeError(f"weights must be an iterable of numbers >= 0; got {type(weights).__name__}.")
    lambdas = [as_positive_float(w, "each weight", allow_zero=True) for w in weights]
    if not lambdas:
        raise DimensionError("weights is empty; pass at least one actuator-norm weight.")
    constraints = tuple(constraints)
    for module in constraints:
        if not isinstance(module, SLSConstraint):
            raise InvalidTypeError(f"constraints must be SLSConstraint modules; got {type(module).__name__}.")

    def plain_h2(plant: LTISystem) -> float | None:
        try:
            return _h2_value(plant, _h2_design(plant, horizon, constraints, solver))
        except InfeasibleError:
            return None

    steps = []
    for lam in lambdas:
        regularizer = ActuatorNorm(weight=lam)
        result = _h2_design(system, horizon, constraints, solver, regularizer)
        norms = _actuator_norms(result)
        kept = np.flatnonzero(norms > threshold)
        h2_after = plain_h2(select_actuators(system, kept)) if kept.size else None
        steps.append(RFDStep(weight=lam, actuator_norms=norms, kept=kept, h2_after=h2_after))
    return RFDResult(h2_full=plain_h2(system), steps=tuple(steps), threshold=threshold)


def _actuator_norms(result: Any) -> np.ndarray:
    """``||row_i [Phi_u[0] ... Phi_u[T]]||_2`` of a design (the same groups as :class:`ActuatorNorm`)."""
    pu = np.asarray(result.maps["u"], dtype=float)  # (T+1, m, n)
    return np.linalg.norm(np.moveaxis(pu, 1, 0).reshape(pu.shape[1], -1), axis=1)
