"""System models: plants in the time domain, and generators of test plants."""

from slspy.systems.base import SystemModel
from slspy.systems.fir import LTIFIRSystem
from slspy.systems.generators import chain, doubly_stochastic_chain, grid_2d, power_grid, random_chain
from slspy.systems.lti import LTISystem

__all__ = [
    "SystemModel",
    "LTISystem",
    "LTIFIRSystem",
    "chain",
    "doubly_stochastic_chain",
    "random_chain",
    "grid_2d",
    "power_grid",
]
