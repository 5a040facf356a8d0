"""The SynthesisAlgorithm conceptual component."""

from __future__ import annotations

from abc import ABC, abstractmethod

from slspy.controllers.base import ControllerModel
from slspy.exceptions import InvalidValueError
from slspy.systems.base import SystemModel

__all__ = ["SynthesisAlgorithm", "conversion_hint"]


def conversion_hint(system: object) -> str:
    """A sentence naming the constructor that turns ``system`` (python-control, matrices) into an LTISystem.

    Empty when there is nothing more specific to say than "a SystemModel".
    """
    module = type(system).__module__ or ""
    name = type(system).__name__
    if module.split(".")[0] == "control" and name == "StateSpace":
        return (" Convert a python-control StateSpace first: slspy.LTISystem.from_control(plant, nmeas=..., "
                "ncon=...) for a generalized plant partitioned as in control.h2syn (the last ncon inputs are u, "
                "the last nmeas outputs are y), or slspy.LTISystem.from_plant(plant.A, plant.B, plant.C, plant.D, "
                "Q=..., R=..., W=..., V=..., dt=plant.dt) for an LQ/LQG problem.")
    if module.split(".")[0] == "control":
        return (f" A python-control {name} must become a discrete-time StateSpace (control.ss, control.c2d) "
                "and then slspy.LTISystem.from_control(plant, nmeas=..., ncon=...).")
    if isinstance(system, (tuple, list)) or module.split(".")[0] == "numpy":
        return (" Build one from matrices: slspy.LTISystem(A=..., B1=..., B2=..., C1=..., D12=...) or "
                "slspy.LTISystem.from_plant(A, B, Q=..., R=..., W=...).")
    return ""


class SynthesisAlgorithm(ABC):
    """Turns a :class:`~slspy.SystemModel` into a :class:`~slspy.ControllerModel`.

    The framework owns the workflow in :meth:`synthesize`:
    ``check_system(system)`` then ``design(system)``. A subclass overrides

    ``design(system) -> ControllerModel`` (required)
        The algorithm itself.
    ``check_system(system)`` (optional)
        Reject systems the algorithm cannot handle, with a typed error. The
        default only checks that ``system`` is a SystemModel.

    Parameters of the algorithm (weights, horizons, modules) belong to the
    instance, so one algorithm class gives many configured instances, and one
    system instance can be handed to several algorithms (the paper's Fig. 1).

    See Also
    --------
    slspy.sls.SLS : the System Level Synthesis algorithm.
    slspy.iop.IOP : the input-output parametrization.
    slspy.synthesis.LQR : a classical design in a few lines.
    slspy.controllers.ControllerModel : what ``design`` returns.

    Examples
    --------
    The smallest algorithm overrides ``design`` only; the framework checks the system first:

    >>> import numpy as np
    >>> import slspy
    >>> class ZeroGain(slspy.SynthesisAlgorithm):
    ...     def design(self, system):
    ...         return slspy.StaticController(np.zeros((system.n_inputs, system.n_outputs)))
    >>> controller = ZeroGain().synthesize(slspy.systems.chain(3))
    >>> controller.output(np.ones(3)).tolist()
    [0.0, 0.0, 0.0]
    >>> try:
    ...     ZeroGain().synthesize("not a system")
    ... except slspy.SLSpyError as error:
    ...     print(error)
    system must be a SystemModel; got str.
    """

    def synthesize(self, system: SystemModel) -> ControllerModel:
        """Run the synthesis workflow and return the controller."""
        self.check_system(system)
        controller = self.design(system)
        if not isinstance(controller, ControllerModel):
            raise InvalidValueError(
                f"{type(self).__name__}.design must return a ControllerModel; got {type(controller).__name__}."
            )
        if getattr(system, "dt", None) is not None and controller.sampling_time is None:
            controller.sampling_time = float(system.dt)  # python-control conversions keep the plant's dt
        return controller

    def check_system(self, system: SystemModel) -> None:
        """Raise a typed error if the algorithm cannot handle ``system``."""
        if not isinstance(system, SystemModel):
            raise InvalidValueError(
                f"system must be a SystemModel; got {type(system).__name__}.{conversion_hint(system)}"
            )

    @abstractmethod
    def design(self, system: SystemModel) -> ControllerModel:
        """Compute the controller for ``system`` (override this)."""
