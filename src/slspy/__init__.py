"""slspy: System Level Synthesis and friends, as a framework.

The five components of the paper are :class:`SystemModel`,
:class:`SynthesisAlgorithm`, :class:`ControllerModel`, :class:`NoiseModel` and
:class:`Simulator`; the synthesis workflow is ``algorithm.synthesize(system)``
and the simulation workflow is ``Simulator(...).run()``.
"""

# The components load with the package; the synthesis packages, SLS-MPC, the analysis, plotting and the
# conformance checks load on first use (``slspy.sls.H2()``, ``slspy.mpc.SLSMPC``, ``slspy.plotting.heatmap``
# and ``import slspy.mpc`` all work), so that ``import slspy`` stays fast: benchmarks/import_time.py.
import importlib as _importlib
from typing import TYPE_CHECKING

from slspy import controllers as controllers
from slspy import fir as fir
from slspy import noise as noise
from slspy import persistence as persistence  # registers the modules of the built-in file kinds with the codec
from slspy import simulation as simulation
from slspy import synthesis as synthesis
from slspy import systems as systems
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
from slspy.synthesis.result import SynthesisResult
from slspy.systems import LTIFIRSystem, LTISystem, SystemModel

if TYPE_CHECKING:  # what the lazy tables below give, for type checkers and editors
    from slspy import analysis as analysis
    from slspy import iop as iop
    from slspy import mpc as mpc
    from slspy import plotting as plotting
    from slspy import sls as sls
    from slspy import testing as testing
    from slspy.synthesis.iop.algorithm import IOP
    from slspy.synthesis.sls.algorithm import SLS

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

#: sub-packages loaded on first attribute access
_LAZY_MODULES = {name.rpartition(".")[2]: name for name in (
    "slspy.analysis", "slspy.iop", "slspy.mpc", "slspy.plotting", "slspy.sls", "slspy.testing")}
#: public names whose modules load on first access: name -> module
_LAZY_NAMES = {"IOP": "slspy.synthesis.iop.algorithm", "SLS": "slspy.synthesis.sls.algorithm"}


def __getattr__(name: str):
    if name in _LAZY_MODULES:
        value = _importlib.import_module(_LAZY_MODULES[name])
    elif name in _LAZY_NAMES:
        value = getattr(_importlib.import_module(_LAZY_NAMES[name]), name)
    else:
        raise AttributeError(f"module 'slspy' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY_MODULES) | set(_LAZY_NAMES))
