"""The closed loop of a plant and a realized controller, as one state-space realization from ``w`` to ``z``."""

from __future__ import annotations

import numpy as np

from slspy._validation import check_memory
from slspy.controllers.base import ControllerModel
from slspy.exceptions import DimensionError, InvalidValueError
from slspy.systems.lti import LTISystem

__all__ = ["closed_loop"]


def closed_loop(system: LTISystem, controller: ControllerModel, *, max_bytes: float | None = None):
    """State-space ``(Ac, Bc, Cc, Dc)`` of the loop from ``w`` to ``z``, with ``u = K y``.

    The closed-loop state is ``[x; xi]`` with ``xi`` the controller's state
    (from ``controller.to_statespace()``). ``system`` is an
    :class:`~slspy.LTISystem` (or has ``to_lti()``, like an
    :class:`~slspy.LTIFIRSystem`).

    The matrices are dense: their memory (about ``24 k^2`` bytes for
    ``k = n_states + controller states``, the blocks and their temporaries) is
    estimated before anything is allocated, against ``max_bytes`` (default:
    the memory available now).

    Raises
    ------
    ResourceLimitError
        The dense closed loop (or the controller's realization) would not fit.
    DimensionError
        The controller was designed for another plant: its measurements or
        controls do not match the system's outputs or inputs.
    InvalidValueError
        ``system`` is not linear, ``controller`` not a controller, or the loop is ill-posed.

    See Also
    --------
    h2_norm : the H2 norm of the loop it returns.
    hinf_norm : the H-infinity norm of the loop it returns.
    closed_loop_spectral_radius : only the stability of the loop.

    Examples
    --------
    >>> import numpy as np
    >>> import slspy
    >>> from slspy import analysis
    >>> plant = slspy.systems.chain(4)
    >>> lqr = slspy.LQR().synthesize(plant)
    >>> Ac, Bc, Cc, Dc = analysis.closed_loop(plant, lqr)
    >>> bool(np.allclose(Ac, plant.A + plant.B2 @ lqr.K))
    True
    """
    system = _as_lti(system, "closed_loop")
    if not isinstance(controller, ControllerModel):
        raise InvalidValueError(f"controller must be a ControllerModel; got {type(controller).__name__}.")
    _check_pair(system, controller)
    k = controller.to_statespace() if max_bytes is None else controller.to_statespace(max_bytes=max_bytes)
    _check_pair(system, k)
    size = system.n_states + k.n_states
    check_memory(
        8.0 * (3 * size * size + size * (system.n_disturbances + system.n_regulated)),
        f"the dense closed loop of a {system.n_states}-state plant and a {k.n_states}-state controller",
        limit=max_bytes,
        advice="check_closed_loop_stability(..., method='simulation') needs no dense matrices; or pass max_bytes= "
               "if that memory really is there.",
    )
    d = system.dense
    A, B1, B2, C1, D11, D12 = d("A"), d("B1"), d("B2"), d("C1"), d("D11"), d("D12")
    C2, D21, D22 = d("C2"), d("D21"), d("D22")
    AK, BK, CK, DK = k.A, k.B, k.C, k.D
    m = system.n_inputs
    try:
        Nn = np.linalg.inv(np.eye(m) - DK @ D22)
    except np.linalg.LinAlgError:
        raise InvalidValueError("the loop is ill-posed: I - D_K D22 is singular.") from None
    Ux, Uxi, Uw = Nn @ DK @ C2, Nn @ CK, Nn @ DK @ D21
    Yx, Yxi, Yw = C2 + D22 @ Ux, D22 @ Uxi, D21 + D22 @ Uw
    Ac = np.block([[A + B2 @ Ux, B2 @ Uxi], [BK @ Yx, AK + BK @ Yxi]])
    Bc = np.vstack([B1 + B2 @ Uw, BK @ Yw])
    Cc = np.hstack([C1 + D12 @ Ux, D12 @ Uxi])
    Dc = D11 + D12 @ Uw
    return Ac, Bc, Cc, Dc


def _as_lti(system, purpose: str) -> LTISystem:
    if isinstance(system, LTISystem):
        return system
    to_lti = getattr(system, "to_lti", None)
    if to_lti is None:
        raise InvalidValueError(
            f"need an LTISystem (or a system with to_lti()) for {purpose}; got {type(system).__name__}."
        )
    return to_lti()


def _check_pair(system: LTISystem, controller) -> None:
    """DimensionError unless ``controller`` reads the system's ``y`` and drives its ``u``."""
    n_y, n_u = controller.n_measurements, controller.n_controls
    if n_y != system.n_outputs or n_u != system.n_inputs:
        raise DimensionError(
            f"the controller is for another plant: it reads {n_y} measurements and drives {n_u} controls, "
            f"but the system has {system.n_outputs} outputs (n_outputs) and {system.n_inputs} inputs (n_inputs). "
            "Use the controller with the plant it was designed for (or design one for this plant)."
        )
