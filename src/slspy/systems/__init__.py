"""System models: plants in the time domain, and generators of test plants."""

from slspy.systems.base import SystemModel
from slspy.systems.generators import chain
from slspy.systems.lti import LTISystem

__all__ = ["SystemModel", "LTISystem", "chain"]
