"""Controller models: time-domain controllers that the simulator runs, and their reduced-order export."""

from slspy.controllers.base import ControllerModel
from slspy.controllers.linear import StateSpaceController, StaticController
from slspy.controllers.reduction import BalancedTruncation, balanced_truncation

__all__ = ["ControllerModel", "StaticController", "StateSpaceController", "BalancedTruncation", "balanced_truncation"]
