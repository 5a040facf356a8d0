"""slspy: System Level Synthesis and friends, as a framework.

The five components of the paper are :class:`SystemModel`,
:class:`SynthesisAlgorithm`, :class:`ControllerModel`, :class:`NoiseModel` and
:class:`Simulator`; the synthesis workflow is ``algorithm.synthesize(system)``
and the simulation workflow is ``Simulator(...).run()``.
"""

from slspy.controllers import ControllerModel, StateSpaceController, StaticController
from slspy.exceptions import (
    ConformanceError,
    ConvergenceError,
    DimensionError,
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidValueError,
    NotSupportedError,
    SLSpyError,
    SLSpyWarning,
    SolverError,
    StabilityWarning,
    TruncationWarning,
    UnboundedError,
)
from slspy.noise import NoiseModel
from slspy.simulation import SimulationResult, Simulator
from slspy.synthesis import LQG, LQR, SynthesisAlgorithm
from slspy.synthesis.iop import IOP
from slspy.synthesis.result import SynthesisResult
from slspy.synthesis.sls import SLS
from slspy.systems import LTIFIRSystem, LTISystem, SystemModel

__version__ = "0.1.0"

__all__ = [
    "SystemModel",
    "LTISystem",
    "LTIFIRSystem",
    "ControllerModel",
    "StaticController",
    "StateSpaceController",
    "NoiseModel",
    "Simulator",
    "SimulationResult",
    "SynthesisAlgorithm",
    "LQR",
    "LQG",
    "IOP",
    "SLS",
    "SynthesisResult",
    "SLSpyError",
    "DimensionError",
    "InvalidValueError",
    "NotSupportedError",
    "InfeasibleError",
    "UnboundedError",
    "SolverError",
    "ConvergenceError",
    "ConformanceError",
    "SLSpyWarning",
    "InaccurateSolutionWarning",
    "StabilityWarning",
    "TruncationWarning",
    "__version__",
]
