"""Controller models: time-domain controllers that the simulator runs."""

from slspy.controllers.base import ControllerModel
from slspy.controllers.linear import StateSpaceController, StaticController

__all__ = ["ControllerModel", "StaticController", "StateSpaceController"]
