"""``slspy.sls``: the SLS algorithm and its modules (alias of :mod:`slspy.synthesis.sls`)."""

import slspy.synthesis.sls as _impl
from slspy.synthesis.sls.feasibility import (
    LocalityFailure,
    LocalityFeasibility,
    locality_feasibility,
    smallest_feasible_locality,
)
from slspy.synthesis.sls.hinf_bracket import __all__ as _bracket_all
from slspy.synthesis.sls.iir import __all__ as _iir_all
from slspy.synthesis.sls.implementation import __all__ as _implementation_all
from slspy.synthesis.sls.refinement import __all__ as _refinement_all
from slspy.synthesis.sls.rfd import __all__ as _rfd_all
from slspy.synthesis.sls.robust_dphi import __all__ as _dphi_all
from slspy.synthesis.sls.two_blend import __all__ as _blend_all

# the SLS-MATLAB toolbox's research workflows (docs/toolbox.md)
_WORKFLOWS = {
    "slspy.synthesis.sls.implementation": _implementation_all,
    "slspy.synthesis.sls.refinement": _refinement_all,
    "slspy.synthesis.sls.robust_dphi": _dphi_all,
    "slspy.synthesis.sls.rfd": _rfd_all,
    "slspy.synthesis.sls.two_blend": _blend_all,
    "slspy.synthesis.sls.iir": _iir_all,
    "slspy.synthesis.sls.hinf_bracket": _bracket_all,
}

__all__ = [*_impl.__all__, "smallest_feasible_locality", "locality_feasibility", "LocalityFeasibility",
           "LocalityFailure", *(name for names in _WORKFLOWS.values() for name in names)]
globals().update({_name: getattr(_impl, _name) for _name in _impl.__all__})
for _module, _names in _WORKFLOWS.items():
    import importlib as _importlib

    globals().update({_name: getattr(_importlib.import_module(_module), _name) for _name in _names})
