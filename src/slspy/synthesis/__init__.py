"""Synthesis workflow: algorithms that turn a system into a controller."""

from slspy.synthesis.base import SynthesisAlgorithm
from slspy.synthesis.classical import LQG, LQR

__all__ = ["SynthesisAlgorithm", "LQR", "LQG"]
