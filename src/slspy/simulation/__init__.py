"""Simulation workflow: the Simulator and its SimulationResult."""

from slspy.simulation.result import SimulationResult
from slspy.simulation.simulator import Simulator

__all__ = ["Simulator", "SimulationResult"]
