"""The Input-Output Parametrization: the algorithm, its variables, modules and solve path."""

from slspy.fir import fir_product
from slspy.synthesis.core.quadratic import GramForm
from slspy.synthesis.iop.algorithm import IOP, GramPath, achievability_residual
from slspy.synthesis.iop.modules import H2, IOPConstraint, IOPObjective, SupportMask, compose_gram
from slspy.synthesis.iop.variables import IOPVariables

__all__ = [
    "IOP",
    "H2",
    "SupportMask",
    "IOPObjective",
    "IOPConstraint",
    "GramForm",
    "GramPath",
    "compose_gram",
    "IOPVariables",
    "fir_product",
    "achievability_residual",
]
