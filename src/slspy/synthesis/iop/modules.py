r"""Objective and constraint modules for IOP.

IOP modules are synthesis-core modules (:class:`~slspy.synthesis.core.modules.Objective`
and :class:`~slspy.synthesis.core.modules.Constraint`) of the IOP
parametrization: the same composition ``g = g_k(Phi, ... g_1(Phi, 0))`` and
the same hooks as SLS's, with ``phi`` an
:class:`~slspy.synthesis.iop.variables.IOPVariables`. The direct path's
``compose_quadratic(phi, h)`` receives a :class:`GramForm`
``v'Hv + 2g'v + c0``; generic modules (``alpha * module``,
:class:`~slspy.sls.Scale`, :class:`~slspy.sls.Custom`) work with both.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_mask
from slspy.exceptions import DimensionError, InvalidValueError
from slspy.fir import fir_array
from slspy.synthesis.core.modules import Constraint, Objective
from slspy.synthesis.core.quadratic import GramForm
from slspy.synthesis.iop.variables import MAP_NAMES, IOPVariables

__all__ = ["GramForm", "H2", "SupportMask", "compose_gram", "IOPObjective", "IOPConstraint"]


def compose_gram(module: Objective, phi: IOPVariables, h: GramForm) -> GramForm | None:
    """``module``'s composition on a :class:`GramForm`, or ``None`` if it has none.

    The same as ``module.compose_quadratic(phi, h)``: one protocol serves the
    SLS and IOP direct paths (:mod:`slspy.synthesis.core.quadratic`).

    See Also
    --------
    GramForm : the form composed.
    slspy.iop.IOPVariables : the ``phi`` of the call.

    Examples
    --------
    At ``Y = 0`` the H2 objective is the open-loop energy ``sum ||P_zw[k]||_F^2``:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.iop import H2, GramForm, IOPVariables, compose_gram
    >>> plant = slspy.LTIFIRSystem.from_lti(slspy.systems.chain(3), taps=30)
    >>> phi = IOPVariables(plant, 2, np.ones((3, 3, 3), dtype=bool))
    >>> form = compose_gram(H2(), phi, GramForm.zero(27))
    >>> bool(np.isclose(form.value(np.zeros(27)), np.sum(plant.P_zw ** 2)))
    True
    """
    return module.compose_quadratic(phi, h)


class IOPObjective(Objective):
    """An IOP objective module (``parametrization = "iop"``): ``phi`` is an :class:`IOPVariables`.

    See Also
    --------
    IOPConstraint : the constraint base class.
    slspy.sls.SLSObjective : the SLS counterpart.
    slspy.testing.check_objective : checks a subclass's contract.

    Examples
    --------
    >>> import slspy
    >>> from slspy.testing import check_objective
    >>> isinstance(slspy.iop.H2(), slspy.iop.IOPObjective), slspy.iop.IOPObjective.parametrization
    (True, 'iop')
    >>> check_objective(slspy.iop.H2()) is None
    True
    """

    parametrization = "iop"


class IOPConstraint(IOPObjective, Constraint):
    """An IOP constraint module.

    See Also
    --------
    IOPObjective : the objective base class.
    slspy.sls.SLSConstraint : the SLS counterpart.
    slspy.testing.check_constraint : checks a subclass's contract.

    Examples
    --------
    >>> import numpy as np
    >>> import slspy
    >>> from slspy.testing import check_constraint
    >>> mask = slspy.iop.SupportMask({"Y": np.eye(2, dtype=bool)})
    >>> isinstance(mask, slspy.iop.IOPConstraint), check_constraint(mask) is None
    (True, True)
    """


class H2(IOPObjective):
    r"""The squared H2 norm of the IOP closed loop from ``w`` to ``z``.

    .. math:: g(Y, h) = \sum_{\tau} \| (P_{zw} + P_{zu} Y P_{yw})[\tau] \|_F^2 + h

    summed over every coefficient of the (exact, longer than ``T + 1``) FIR
    product. With ``u = K y`` and ``y = G u + P_yw w``, ``Y = K (I - G K)^{-1}``
    is the map from the disturbance at the plant's output to ``u``, so this is
    the closed-loop map from ``w`` to ``z``. ``P_zw, P_zu, P_yw`` default to
    the system's; pass FIR arrays ``(taps, rows, cols)`` (or matrices, one
    coefficient) to weight differently.

    See Also
    --------
    slspy.sls.H2 : the same norm in the SLS parametrization.
    IOP : the algorithm it is added to.

    Examples
    --------
    The optimum is the LQR cost ``trace(P)`` (see :class:`~slspy.iop.IOP`); at ``Y = 0`` the
    objective is the open-loop energy:

    >>> import numpy as np
    >>> import scipy.linalg as la
    >>> import slspy
    >>> from slspy.iop import IOP, H2
    >>> chain = slspy.systems.chain(3)
    >>> plant = slspy.LTIFIRSystem.from_lti(chain, taps=30)
    >>> result = (IOP(horizon=10) + H2()).solve(plant)
    >>> P = la.solve_discrete_are(chain.A, chain.B2, np.eye(3), np.eye(3))
    >>> bool(np.isclose(result.objective_value, np.trace(P))), bool(result.objective_value < np.sum(plant.P_zw ** 2))
    (True, True)
    """

    supports_state_feedback = False

    def __init__(self, *, P_zw: Any = None, P_zu: Any = None, P_yw: Any = None) -> None:
        given = dict(P_zw=P_zw, P_zu=P_zu, P_yw=P_yw)
        self.weights = {k: None if v is None else fir_array(v, k) for k, v in given.items()}

    def gram(self, phi: IOPVariables) -> GramForm:
        s = phi.system
        pick = {k: (getattr(s, k) if v is None else v) for k, v in self.weights.items()}
        try:
            H, g, c0 = phi.gram(pick["P_zu"], pick["P_yw"], pick["P_zw"])
        except DimensionError as exc:
            raise DimensionError(f"H2 weights do not fit the system: {exc}") from None
        return GramForm(H, g, c0)

    def compose_quadratic(self, phi: IOPVariables, h: GramForm) -> GramForm:
        return h.plus(self.gram(phi))

    compose_gram = compose_quadratic

    def compose(self, phi: IOPVariables, h: Any) -> Any:
        return self.gram(phi).expression(phi) + h


class SupportMask(IOPConstraint):
    """Support masks on the IOP maps: entries outside a mask are zero.

    ``masks`` maps ``"Y"``, ``"X"``, ``"W"`` or ``"Z"`` to a boolean array of
    shape ``(rows, cols)`` (the same for every coefficient) or
    ``(taps, rows, cols)`` with the map's number of coefficients (``T + 1``
    for ``Y``; ``T + L`` for ``X`` and ``Z``; ``T + 2L - 1`` for ``W``, with
    ``L = len(G)``). A mask on ``Y`` removes variables; a mask on ``X``, ``W``
    or ``Z`` becomes linear equalities on ``Y``.

    See Also
    --------
    slspy.sls.SupportMask : the SLS counterpart.
    slspy.sls.Locality : supports from a communication graph (SLS).

    Examples
    --------
    A decentralized ``Y`` (diagonal) is zero off the diagonal and costs more than the centralized optimum:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.iop import IOP, H2
    >>> chain = slspy.systems.chain(3)
    >>> plant = slspy.LTIFIRSystem.from_lti(chain, taps=30)
    >>> from slspy.iop import SupportMask
    >>> diagonal = np.eye(3, dtype=bool)
    >>> local = (IOP(horizon=10) + H2() + SupportMask({"Y": diagonal})).solve(plant)
    >>> central = (IOP(horizon=10) + H2()).solve(plant)
    >>> float(np.abs(local.maps["Y"][:, ~diagonal]).max()), bool(local.objective_value > central.objective_value)
    (0.0, True)
    """

    def __init__(self, masks: dict[str, Any]) -> None:
        if not isinstance(masks, dict) or not masks:
            raise InvalidValueError("SupportMask needs a non-empty dict {map name: boolean mask}.")
        unknown = set(masks) - set(MAP_NAMES)
        if unknown:
            raise InvalidValueError(f"unknown IOP map(s) {sorted(unknown)}; use {MAP_NAMES}.")
        self.masks = {k: as_mask(v, f"the mask for {k}") for k, v in masks.items()}

    def support(self, system: Any, horizon: int) -> dict[str, np.ndarray]:
        L = system.G.shape[0]
        m, p = system.n_inputs, system.n_outputs
        shapes = {"X": (horizon + L, p, p), "W": (horizon + 2 * L - 1, p, m), "Y": (horizon + 1, m, p),
                  "Z": (horizon + L, m, m)}
        out = {}
        for name, mask in self.masks.items():
            want = shapes[name]
            if mask.ndim == 2:
                mask = np.broadcast_to(mask, (want[0], *mask.shape))
            if mask.shape != want:
                raise DimensionError(
                    f"mask for {name} must be {want[1:]} or {want}; got {self.masks[name].shape}."
                )
            out[name] = mask
        return out


def masked_equalities(phi: IOPVariables, name: str, mask: np.ndarray) -> tuple[sp.csr_array, np.ndarray]:
    """``E v = e`` forcing the entries of map ``name`` outside ``mask`` to zero."""
    M, c, _ = phi.affine(name)
    rows = np.flatnonzero(~np.asarray(mask, dtype=bool).ravel())
    return sp.csr_array(M[rows]), -c[rows]
