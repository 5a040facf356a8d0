"""``slspy.sls``: the SLS algorithm and its modules (alias of :mod:`slspy.synthesis.sls`)."""

import slspy.synthesis.sls as _impl
from slspy.synthesis.sls.feasibility import (
    LocalityFailure,
    LocalityFeasibility,
    locality_feasibility,
    smallest_feasible_locality,
)

__all__ = [*_impl.__all__, "smallest_feasible_locality", "locality_feasibility", "LocalityFeasibility",
           "LocalityFailure"]
globals().update({_name: getattr(_impl, _name) for _name in _impl.__all__})
