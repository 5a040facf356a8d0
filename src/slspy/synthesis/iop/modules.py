r"""Objective and constraint modules for IOP.

IOP modules are SLS modules (:class:`~slspy.synthesis.sls.modules.SLSObjective`
and :class:`~slspy.synthesis.sls.modules.SLSConstraint`): the same composition
``g = g_k(Phi, ... g_1(Phi, 0))`` and the same hooks, with ``phi`` an
:class:`~slspy.synthesis.iop.variables.IOPVariables`. One extra, optional hook
serves IOP's direct path:

``compose_gram(phi, h) -> GramForm | None``
    The composition on a :class:`GramForm` ``v'Hv + 2g'v + c0`` (``None``,
    the default, sends the problem to cvxpy).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.linalg as la
import scipy.sparse as sp

from slspy.exceptions import DimensionError, InvalidValueError
from slspy.synthesis.iop.variables import MAP_NAMES, IOPVariables
from slspy.synthesis.sls.modules import SLSConstraint, SLSObjective, Weighted
from slspy.synthesis.sls.objectives import Scale

__all__ = ["GramForm", "H2", "SupportMask", "compose_gram"]


@dataclass
class GramForm:
    """``v'Hv + 2 g'v + c0``: a quadratic objective held by its (dense) Gram matrix."""

    H: np.ndarray
    g: np.ndarray
    c0: float = 0.0

    @classmethod
    def zero(cls, n: int) -> GramForm:
        return cls(np.zeros((n, n)), np.zeros(n), 0.0)

    def plus(self, other: GramForm) -> GramForm:
        return GramForm(self.H + other.H, self.g + other.g, self.c0 + other.c0)

    def scaled(self, alpha: float) -> GramForm:
        return GramForm(alpha * self.H, alpha * self.g, alpha * self.c0)

    def value(self, v: np.ndarray) -> float:
        return float(v @ self.H @ v + 2 * self.g @ v + self.c0)

    def expression(self, phi: IOPVariables) -> Any:
        """The same objective as a cvxpy expression ``||U v + b||^2 + offset`` (``U'U = H``)."""
        n = self.H.shape[0]
        try:
            U = la.cholesky(self.H + 1e-14 * np.trace(self.H) / max(n, 1) * np.eye(n), lower=False)
            b = la.solve_triangular(U, self.g, trans="T", lower=False)
        except la.LinAlgError:
            lam, V = la.eigh(self.H)
            keep = lam > 1e-12 * max(lam.max(initial=0.0), 1.0)
            U = np.sqrt(lam[keep])[:, None] * V[:, keep].T
            b = (V[:, keep].T @ self.g) / np.sqrt(lam[keep])
        offset = self.c0 - float(b @ b)
        return cp.sum_squares(U @ phi.variable[:n] + b) + offset


def compose_gram(module: SLSObjective, phi: IOPVariables, h: GramForm) -> GramForm | None:
    """``module``'s composition on a :class:`GramForm`, or ``None`` if it has none.

    Handles IOP modules (``compose_gram``), constraints (no change), and SLS's
    generic :class:`~slspy.synthesis.sls.modules.Weighted` and
    :class:`~slspy.synthesis.sls.objectives.Scale`.
    """
    hook = getattr(module, "compose_gram", None)
    if hook is not None:
        return hook(phi, h)
    if isinstance(module, Weighted):
        inner = compose_gram(module.module, phi, GramForm.zero(h.H.shape[0]))
        return None if inner is None else h.plus(inner.scaled(module.alpha))
    if isinstance(module, Scale):
        return h.scaled(module.alpha)
    if isinstance(module, SLSConstraint) and type(module).compose is SLSConstraint.compose:
        return h
    return None


class H2(SLSObjective):
    r"""The squared H2 norm of the IOP closed loop from ``w`` to ``z``.

    .. math:: g(Y, h) = \sum_{\tau} \| (P_{zw} + P_{zu} Y P_{yw})[\tau] \|_F^2 + h

    summed over every coefficient of the (exact, longer than ``T + 1``) FIR
    product. With ``u = K y`` and ``y = G u + P_yw w``, ``Y = K (I - G K)^{-1}``
    is the map from the disturbance at the plant's output to ``u``, so this is
    the closed-loop map from ``w`` to ``z``. ``P_zw, P_zu, P_yw`` default to
    the system's; pass FIR arrays ``(taps, rows, cols)`` (or matrices, one
    coefficient) to weight differently.
    """

    supports_state_feedback = False

    def __init__(self, *, P_zw: Any = None, P_zu: Any = None, P_yw: Any = None) -> None:
        self.weights = dict(P_zw=P_zw, P_zu=P_zu, P_yw=P_yw)

    def gram(self, phi: IOPVariables) -> GramForm:
        s = phi.system
        pick = {k: (getattr(s, k) if v is None else v) for k, v in self.weights.items()}
        try:
            H, g, c0 = phi.gram(pick["P_zu"], pick["P_yw"], pick["P_zw"])
        except DimensionError as exc:
            raise DimensionError(f"H2 weights do not fit the system: {exc}") from None
        return GramForm(H, g, c0)

    def compose_gram(self, phi: IOPVariables, h: GramForm) -> GramForm:
        return h.plus(self.gram(phi))

    def compose(self, phi: IOPVariables, h: Any) -> Any:
        return self.gram(phi).expression(phi) + h


class SupportMask(SLSConstraint):
    """Support masks on the IOP maps: entries outside a mask are zero.

    ``masks`` maps ``"Y"``, ``"X"``, ``"W"`` or ``"Z"`` to a boolean array of
    shape ``(rows, cols)`` (the same for every coefficient) or
    ``(taps, rows, cols)`` with the map's number of coefficients (``T + 1``
    for ``Y``; ``T + L`` for ``X`` and ``Z``; ``T + 2L - 1`` for ``W``, with
    ``L = len(G)``). A mask on ``Y`` removes variables; a mask on ``X``, ``W``
    or ``Z`` becomes linear equalities on ``Y``.
    """

    def __init__(self, masks: dict[str, Any]) -> None:
        if not isinstance(masks, dict) or not masks:
            raise InvalidValueError("SupportMask needs a non-empty dict {map name: boolean mask}.")
        unknown = set(masks) - set(MAP_NAMES)
        if unknown:
            raise InvalidValueError(f"unknown IOP map(s) {sorted(unknown)}; use {MAP_NAMES}.")
        self.masks = {k: np.asarray(v) != 0 for k, v in masks.items()}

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
