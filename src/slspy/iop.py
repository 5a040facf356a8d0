"""``slspy.iop``: the IOP algorithm and its modules (alias of :mod:`slspy.synthesis.iop`)."""

import slspy.synthesis.iop as _impl

__all__ = list(_impl.__all__)
globals().update({_name: getattr(_impl, _name) for _name in __all__})
