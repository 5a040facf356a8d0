"""Short alias of :mod:`slspy.synthesis.iop`: ``slspy.iop.H2()``, ``slspy.iop.IOP``, ..."""

from slspy.synthesis.iop import (
    H2,
    IOP,
    GramForm,
    IOPVariables,
    SupportMask,
    achievability_residual,
    compose_gram,
    fir_product,
)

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
