"""SLS model predictive control: centralized, robust and distributed-localized (DLMPC).

>>> from slspy.mpc import SLSMPC, LinearConstraint, PolytopicDisturbance, LocallyBoundedDisturbance

:class:`SLSMPC` states the problem (plant, horizon, locality, costs,
constraints, disturbance set, method) and solves it from a measured state
(:meth:`SLSMPC.solve`) or in closed loop (:meth:`SLSMPC.controller`, a
:class:`~slspy.ControllerModel` for :class:`slspy.Simulator`). The
formulation and its conventions are in ``docs/mpc.md``. cvxpy and the DLMPC
engine load on the first solve, not on import.
"""

from slspy.mpc.constraints import LinearConstraint
from slspy.mpc.controller import MPCController
from slspy.mpc.disturbances import (
    DisturbanceSet,
    EllipsoidalDisturbance,
    LocallyBoundedDisturbance,
    PolytopicDisturbance,
)
from slspy.mpc.formulation import locality_masks
from slspy.mpc.slsmpc import SLSMPC, MPCResult
from slspy.mpc.terminal import TerminalSet

__all__ = [
    "SLSMPC",
    "MPCResult",
    "MPCController",
    "LinearConstraint",
    "PolytopicDisturbance",
    "LocallyBoundedDisturbance",
    "EllipsoidalDisturbance",
    "DisturbanceSet",
    "locality_masks",
    "TerminalSet",
]
