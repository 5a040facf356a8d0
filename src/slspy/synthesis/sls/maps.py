"""The SLS decision variables: the closed-loop maps ``Phi`` on their supports.

The machinery (one decision vector, each map a sparse linear image of it) is
the synthesis core's :class:`~slspy.synthesis.core.variables.FIRVariables`;
this module adds what is specific to SLS.
"""

from __future__ import annotations

from slspy.synthesis.core.variables import FIRMapVariable, FIRVariables

__all__ = ["FIRMapVariable", "SLSVariables"]


class SLSVariables(FIRVariables):
    """The SLS maps of one problem: ``"x"``, ``"u"`` (state feedback) or ``"xx"``, ``"ux"``, ``"xy"``, ``"uy"``.

    See :class:`~slspy.synthesis.core.variables.FIRVariables` for the
    decision vector and the operators modules build their terms with.
    """

    parametrization = "sls"

    @property
    def state_feedback(self) -> bool:
        return "x" in self.maps
