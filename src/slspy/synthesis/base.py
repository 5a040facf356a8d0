"""The SynthesisAlgorithm conceptual component."""

from __future__ import annotations

from abc import ABC, abstractmethod

from slspy.controllers.base import ControllerModel
from slspy.exceptions import InvalidValueError
from slspy.systems.base import SystemModel

__all__ = ["SynthesisAlgorithm"]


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
            raise InvalidValueError(f"system must be a SystemModel; got {type(system).__name__}.")

    @abstractmethod
    def design(self, system: SystemModel) -> ControllerModel:
        """Compute the controller for ``system`` (override this)."""
