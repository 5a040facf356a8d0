"""slspy: System Level Synthesis and friends, as a framework.

The five components of the paper are :class:`SystemModel`,
:class:`SynthesisAlgorithm`, :class:`ControllerModel`, :class:`NoiseModel` and
:class:`Simulator`; the synthesis workflow is ``algorithm.synthesize(system)``
and the simulation workflow is ``Simulator(...).run()``.
"""

# The sub-packages, so that ``import slspy`` is enough for ``slspy.sls.H2()``,
# ``slspy.iop.H2()``, ``slspy.plotting.heatmap(...)`` and the rest.
from slspy import analysis as analysis
from slspy import controllers as controllers
from slspy import fir as fir
from slspy import iop as iop
from slspy import mpc as mpc
from slspy import noise as noise
from slspy import persistence as persistence
from slspy import plotting as plotting
from slspy import simulation as simulation
from slspy import sls as sls
from slspy import synthesis as synthesis
from slspy import systems as systems
from slspy import testing as testing
from slspy._version import __version__
from slspy.controllers import ControllerModel, StateSpaceController, StaticController, balanced_truncation
from slspy.exceptions import (
    ConformanceError,
    ConvergenceError,
    DataFileError,
    DegenerateProblemWarning,
    DimensionError,
    DivergenceError,
    DivergenceWarning,
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
    MissingDataFileError,
    NotSupportedError,
    OutputPathError,
    ResourceLimitError,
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

__all__ = [
    "SystemModel",
    "LTISystem",
    "LTIFIRSystem",
    "ControllerModel",
    "StaticController",
    "StateSpaceController",
    "balanced_truncation",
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
    "OutputPathError",
    "ResourceLimitError",
    "InvalidTypeError",
    "DataFileError",
    "MissingDataFileError",
    "DivergenceError",
    "SLSpyWarning",
    "InaccurateSolutionWarning",
    "StabilityWarning",
    "TruncationWarning",
    "DivergenceWarning",
    "DegenerateProblemWarning",
    "__version__",
]
