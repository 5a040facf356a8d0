"""The Input-Output Parametrization: the algorithm, its variables and modules."""

from slspy.synthesis.iop.algorithm import IOP, achievability_residual
from slspy.synthesis.iop.modules import H2, GramForm, SupportMask, compose_gram
from slspy.synthesis.iop.variables import IOPVariables, fir_product

__all__ = [
    "IOP",
    "H2",
    "SupportMask",
    "GramForm",
    "compose_gram",
    "IOPVariables",
    "fir_product",
    "achievability_residual",
]
