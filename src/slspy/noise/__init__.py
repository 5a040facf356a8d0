"""Noise models: the disturbances a simulation is driven by."""

from slspy.noise.base import NoiseModel
from slspy.noise.models import (
    ConcatenatedNoise,
    FixedNoise,
    GaussianNoise,
    ImpulseNoise,
    SumNoise,
    UniformNoise,
    ZeroNoise,
    concatenate,
)

__all__ = [
    "NoiseModel",
    "ZeroNoise",
    "GaussianNoise",
    "UniformNoise",
    "FixedNoise",
    "ImpulseNoise",
    "SumNoise",
    "ConcatenatedNoise",
    "concatenate",
]
