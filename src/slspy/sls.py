"""``slspy.sls``: the SLS algorithm and its modules (alias of :mod:`slspy.synthesis.sls`).

The SLS-MATLAB toolbox's research workflows (``docs/toolbox.md``) are exported here too; their modules load on
first use, so that ``import slspy`` stays fast.
"""

import importlib as _importlib

import slspy.synthesis.sls as _impl
from slspy.synthesis.sls.diagnostics import (
    LocalityFailure,
    LocalityFeasibility,
    locality_feasibility,
    smallest_feasible_locality,
)

#: module (under slspy.synthesis.sls) -> the names it exports here; tests/meta/test_framework.py checks them against
#: each module's __all__
_WORKFLOWS = {
    "implementation": ("ImplementationStatistics", "implementation_residual", "internal_stability_matrix",
                       "internal_stability_radius", "implemented_closed_loop", "implementation_statistics"),
    "refinement": ("ControllerEquationError", "controller_equation_error", "refine_controller"),
    "robust_dphi": ("ROBUSTNESS_NORMS", "robustness_matrix", "scaled_bound", "d_step", "ScaledRobustnessBound",
                    "PhiStep", "phi_step", "DPhiResult", "dphi_iteration"),
    "rfd": ("select_actuators", "RFDStep", "RFDResult", "rfd_actuator_selection"),
    "two_blend": ("TwoBlendResult", "blend_covariance", "two_blend_sls"),
    "two_blend_simulation": ("TwoBlendSimulation", "simulate_two_blend"),
    "iir": ("IIRColumn", "LocalizedIIRResult", "column_iir_lqr", "localized_iir_h2"),
    "hinf.bracket": ("HInfBracket", "hinf_bracket"),
}
_MODULE_OF = {name: module for module, names in _WORKFLOWS.items() for name in names}

__all__ = [*_impl.__all__, "smallest_feasible_locality", "locality_feasibility", "LocalityFeasibility",
           "LocalityFailure", *_MODULE_OF]
globals().update({_name: getattr(_impl, _name) for _name in _impl.__all__})


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'slspy.sls' has no attribute {name!r}")
    value = getattr(_importlib.import_module(f"slspy.synthesis.sls.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_MODULE_OF))
