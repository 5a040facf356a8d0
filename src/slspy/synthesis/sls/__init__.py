"""System Level Synthesis: the algorithm, its objective and constraint modules, its solve paths."""

from slspy.synthesis.core.modules import ColumnObjective, Custom, Scale
from slspy.synthesis.sls.algorithm import SLS
from slspy.synthesis.sls.baseline import HorizonWarning
from slspy.synthesis.sls.constraints import (
    Achievability,
    Locality,
    LocalityWarning,
    OutputFeedbackAchievability,
    StateFeedbackAchievability,
    SupportMask,
    locality_patterns,
)
from slspy.synthesis.sls.maps import FIRMapVariable, SLSVariables
from slspy.synthesis.sls.modules import QuadraticForm, SLSConstraint, SLSObjective, Weighted
from slspy.synthesis.sls.norms import L1, ActuatorNorm, ElementwiseL1, HInf, fir_hinf_epigraph, fir_l1_norm
from slspy.synthesis.sls.objectives import H2, closed_loop_map
from slspy.synthesis.sls.paths import ColumnsPath, ConicColumnsPath, RiccatiPath
from slspy.synthesis.sls.robust import ApproximateAchievability, Bound, MapBound, NormBound

__all__ = [
    "SLS",
    "SLSObjective",
    "SLSConstraint",
    "QuadraticForm",
    "Weighted",
    "ColumnObjective",
    "SLSVariables",
    "FIRMapVariable",
    "H2",
    "Scale",
    "Custom",
    "closed_loop_map",
    "Achievability",
    "StateFeedbackAchievability",
    "OutputFeedbackAchievability",
    "Locality",
    "LocalityWarning",
    "HorizonWarning",
    "SupportMask",
    "locality_patterns",
    "HInf",
    "L1",
    "ElementwiseL1",
    "ActuatorNorm",
    "fir_hinf_epigraph",
    "fir_l1_norm",
    "Bound",
    "MapBound",
    "NormBound",
    "ApproximateAchievability",
    "RiccatiPath",
    "ColumnsPath",
    "ConicColumnsPath",
]
