"""The SLS decision variables: the closed-loop maps ``Phi`` on their supports.

The machinery (one decision vector, each map a sparse linear image of it) is
the synthesis core's :class:`~slspy.synthesis.core.variables.FIRVariables`;
this module adds what is specific to SLS.
"""

from __future__ import annotations

import numpy as np

from slspy.synthesis.core.variables import FIRMapVariable, FIRVariables

__all__ = ["FIRMapVariable", "SLSVariables"]


class SLSVariables(FIRVariables):
    """The SLS maps of one problem: ``"x"``, ``"u"`` (state feedback) or ``"xx"``, ``"ux"``, ``"xy"``, ``"uy"``.

    See :class:`~slspy.synthesis.core.variables.FIRVariables` for the
    decision vector and the operators modules build their terms with.

    See Also
    --------
    slspy.sls.FIRMapVariable : one map inside it.
    slspy.iop.IOPVariables : the IOP counterpart.
    slspy.sls.closed_loop_map : builds the closed-loop map from it.

    Examples
    --------
    >>> import numpy as np
    >>> import slspy
    >>> full = np.ones((4, 4, 4), dtype=bool)
    >>> phi = slspy.sls.SLSVariables(slspy.systems.chain(4), 3, {"x": full, "u": full})
    >>> phi.state_feedback, phi.horizon, phi.n_variables
    (True, 3, 128)
    """

    parametrization = "sls"

    @property
    def state_feedback(self) -> bool:
        return "x" in self.maps

    def unit_scale(self) -> np.ndarray | None:
        """``1 / max|B2[:, k]|`` on the rows of the input maps, ``1 / max|C2[l, :]|`` on the columns of the maps
        from measurements (their product on ``Phi_uy``): the size of each map entry in the plant's units.

        A plant with ``B2 = 1e-6 I`` needs inputs of ``1e6`` per unit of state: the input maps are that large,
        and the equations are balanced only when they are measured so (output feedback's second achievability
        equation is homogeneous in them and fixes no size). ``None`` when every factor is about 1.
        """
        system = self.system

        def inverse_norms(M, axis):
            size = np.abs(system.dense(M)).max(axis=axis, initial=0.0)
            return np.where(size > 0, 1.0 / np.where(size > 0, size, 1.0), 1.0)

        du = inverse_norms("B2", 0)
        dy = None if self.state_feedback else inverse_norms("C2", 1)
        out = np.ones(self.n_variables)
        for name, fmap in self.maps.items():
            if name[0] != "u" and not name.endswith("y"):
                continue
            _, rows, cols = fmap.shape
            flat = np.flatnonzero(fmap.mask.ravel())
            factor = np.ones(flat.size)
            if name[0] == "u":
                factor *= du[(flat // cols) % rows]
            if name.endswith("y") and dy is not None:
                factor *= dy[flat % cols]
            out[fmap.offset : fmap.offset + flat.size] = factor
        return None if np.all((out > 2.0**-10) & (out < 2.0**10)) else out
