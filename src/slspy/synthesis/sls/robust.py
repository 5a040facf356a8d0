r"""Robust and bounding constraint modules for SLS.

* :class:`Bound` (alias :class:`MapBound`): element-wise bounds on a closed-loop map.
* :class:`NormBound`: keep an objective module's value below a bound
  (for example ``HInf() <= gamma_max`` while minimizing ``H2``).
* :class:`ApproximateAchievability`: the approximate ("virtually localized")
  SLS of Matni et al., which relaxes the achievability equations to a
  penalized residual and reports the robust-stability certificate.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_choice, as_positive_float, as_real_array
from slspy.exceptions import DimensionError, InfeasibleError, InvalidValueError
from slspy.fir import fir_l1_norm
from slspy.synthesis.core.modules import Constraint, Objective
from slspy.synthesis.sls.constraints import Achievability
from slspy.synthesis.sls.maps import SLSVariables
from slspy.synthesis.sls.modules import SLSConstraint
from slspy.synthesis.sls.norms import fir_hinf_epigraph

if TYPE_CHECKING:  # cvxpy is imported on first use
    import cvxpy as cp

__all__ = ["Bound", "MapBound", "NormBound", "ApproximateAchievability"]


def _bound_array(value: Any, name: str) -> np.ndarray | None:
    if value is None:
        return None
    a = as_real_array(value, name)
    if np.any(np.isnan(a)):
        raise InvalidValueError(f"{name} has NaN entries (use +-inf for 'no bound').")
    return a


class Bound(SLSConstraint):
    r"""Element-wise bounds on one closed-loop map: ``lower <= Phi_name[tau] <= upper``.

    Parameters
    ----------
    name : str
        The map: ``"x"``, ``"u"`` (state feedback) or ``"xx"``, ``"ux"``,
        ``"xy"``, ``"uy"`` (output feedback).
    upper, lower : float or array_like, optional
        Broadcast to ``(T+1, rows, cols)`` (so a ``(rows, cols)`` array is the
        same for every ``tau``); ``+-inf`` means no bound. At least one is given.

    See Also
    --------
    NormBound : a bound on a norm of the map instead of its entries.
    Locality : structural zeros, the supports the bounds apply on.

    Notes
    -----
    Entries outside the map's support are structurally zero; if a bound
    excludes zero there, :class:`~slspy.InfeasibleError` is raised before
    solving. Example: ``Bound("u", upper=1, lower=-1)`` caps every gain of
    ``Phi_u``.

    Examples
    --------
    Capping the gains of ``Phi_u`` (the unconstrained design exceeds the cap) costs H2 performance:

    >>> import numpy as np, slspy
    >>> from slspy.sls import H2, SLS, Bound
    >>> plant = slspy.systems.chain(3)
    >>> free = (SLS(horizon=6) + H2()).solve(plant)
    >>> capped = (SLS(horizon=6) + H2() + Bound("u", upper=0.1, lower=-0.1)).solve(plant)
    >>> bool(np.abs(free.phi_u).max() > 0.1), bool(np.abs(capped.phi_u).max() <= 0.1 + 1e-6)
    (True, True)
    >>> bool(capped.objective_value >= free.objective_value)
    True
    """

    parametrization = "sls"

    def __init__(self, name: str, *, upper: Any = None, lower: Any = None) -> None:
        if not isinstance(name, str):
            raise InvalidValueError(f"name must be a map name such as 'x' or 'u'; got {name!r}.")
        self.name = name
        self.upper = _bound_array(upper, "upper")
        self.lower = _bound_array(lower, "lower")
        if self.upper is None and self.lower is None:
            raise InvalidValueError("Bound needs upper=..., lower=... or both.")

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"

    def _broadcast(self, value: np.ndarray | None, shape: tuple[int, ...], which: str) -> np.ndarray | None:
        if value is None:
            return None
        try:
            return np.broadcast_to(value, shape)
        except ValueError:
            raise DimensionError(
                f"{which} of shape {value.shape} does not broadcast to Phi_{self.name}'s shape {shape}."
            ) from None

    def constraints(self, phi: SLSVariables) -> list[cp.Constraint]:
        fmap = phi[self.name]
        up = self._broadcast(self.upper, fmap.shape, "upper")
        lo = self._broadcast(self.lower, fmap.shape, "lower")
        if up is not None and lo is not None and np.any(lo > up):
            raise InfeasibleError(f"Bound on Phi_{self.name}: lower > upper for some entries.")
        fixed = ~fmap.mask
        if (up is not None and np.any(up[fixed] < 0)) or (lo is not None and np.any(lo[fixed] > 0)):
            raise InfeasibleError(
                f"Bound on Phi_{self.name} excludes 0 on entries that the support forces to zero "
                "(for example tau = 0 of a strictly proper map, or outside a locality pattern): "
                "relax the bound there."
            )
        var = phi.variable[fmap.offset : fmap.offset + fmap.size] if fmap.size else None
        out = []
        for bound, sign in ((up, 1.0), (lo, -1.0)):
            if bound is None or var is None:
                continue
            b = bound[fmap.mask]
            finite = np.isfinite(b)
            if not np.any(finite):
                continue
            sel = np.flatnonzero(finite)
            out.append(sign * var[sel] <= sign * b[sel])
        return out


MapBound = Bound


class NormBound(SLSConstraint):
    r"""``g(Phi, 0) <= bound`` for an objective module ``g`` (a convex constraint).

    For example ``NormBound(HInf(), 2.0)`` keeps the closed-loop H-infinity
    norm at most 2 while another module is minimized. The bound applies to
    what the module composes: :class:`~slspy.synthesis.sls.objectives.H2` is
    the *squared* H2 norm. Supports the settings its module supports.

    See Also
    --------
    Bound : element-wise bounds on one map.
    HInf : an objective to bound.

    Examples
    --------
    Holding the closed-loop H-infinity norm below that of the H2 design (checked on the designed maps):

    >>> import numpy as np, slspy
    >>> from slspy.fir import fir_hinf_norm
    >>> from slspy.sls import H2, SLS, HInf, NormBound
    >>> plant = slspy.systems.chain(3)
    >>> def hinf(result):  # ||[C1 Phi_x + D12 Phi_u] B1||_inf with the chain's C1 = [I; 0], D12 = [0; I], B1 = I
    ...     return fir_hinf_norm(np.concatenate([result.phi_x, result.phi_u], axis=1))
    >>> free = (SLS(horizon=6) + H2()).solve(plant)
    >>> gamma = 0.9 * hinf(free)
    >>> held = (SLS(horizon=6) + H2() + NormBound(HInf(), gamma)).solve(plant)
    >>> bool(hinf(held) <= gamma * (1 + 1e-5))
    True
    """

    def __init__(self, objective: Objective, bound: float) -> None:
        if not isinstance(objective, Objective) or isinstance(objective, Constraint):
            raise InvalidValueError(f"NormBound needs an objective module (such as HInf()); got {objective!r}.")
        self.objective = objective
        self.bound = as_positive_float(bound, "bound", allow_zero=True)
        self.supports_state_feedback = objective.supports_state_feedback
        self.supports_output_feedback = objective.supports_output_feedback
        self.parametrization = objective.parametrization

    def __repr__(self) -> str:
        return f"NormBound({self.objective!r}, {self.bound:g})"

    def constraints(self, phi: SLSVariables) -> list[cp.Constraint]:
        return [self.objective.compose(phi, 0) <= self.bound]

    def report(self, phi: SLSVariables) -> dict[str, Any]:
        return self.objective.report(phi)


_NORMS = ("l1", "hinf", "fro")


class ApproximateAchievability(Achievability):
    r"""Approximate state-feedback achievability with a penalized residual (Matni et al.).

    Keeps :math:`\Phi_x[1] = I` exactly and lets the remaining equations hold
    up to the residual

    .. math::

        \Delta[\tau] = \Phi_x[\tau+1] - A\,\Phi_x[\tau] - B_2\,\Phi_u[\tau],
        \qquad \tau = 1..T \quad (\Phi_x[T+1] = 0),

    i.e. :math:`[zI - A,\ -B_2]\,\Phi = I + \Delta` with the strictly proper
    FIR :math:`\Delta(z) = \sum_{\tau=1}^{T} \Delta[\tau] z^{-\tau}`, and adds
    ``penalty * ||Delta||`` to the objective. Being an
    :class:`~slspy.synthesis.sls.constraints.Achievability`, it replaces the
    exact constraint. Use it where the exact problem is infeasible, for
    example with :class:`~slspy.synthesis.sls.constraints.Locality` of
    ``d = 1`` or slow communication.

    The realized controller :math:`K = \Phi_u \Phi_x^{-1}` gives the closed
    loop :math:`\Phi (I + \Delta)^{-1}`, which is stable if
    :math:`\|\Delta\| < 1` in an induced norm (small gain). After the solve,
    ``result.info`` holds

    ``delta``
        the residual, ``(T+1, n, n)`` with ``delta[0] = 0``;
    ``delta_norm``
        its H-infinity norm on a dense frequency grid
        (:func:`slspy.analysis.fir_hinf_norm`);
    ``delta_norm_l1``
        its l-infinity induced norm (largest absolute row sum over ``tau``);
    ``delta_penalty_norm``
        the value of the penalized norm;
    ``certified``
        ``delta_norm < 1`` or ``delta_norm_l1 < 1`` (either induced norm
        below one certifies stability of the realized controller).

    Parameters
    ----------
    penalty : float, default 1
        Weight ``lambda`` > 0 of the residual norm.
    norm : {"l1", "hinf", "fro"}, default "l1"
        ``"l1"``: the l-infinity induced norm (largest absolute row sum of
        :math:`[\Delta[1] \cdots \Delta[T]]`), a linear program and itself a
        certificate when below one — the default, since it is cheap and keeps
        localized problems separable by rows. ``"hinf"``: the exact
        H-infinity norm through the bounded-real lemma (an LMI of size
        ``(T+1) n + n``; the tightest certificate, but a semidefinite
        program). ``"fro"``: the Frobenius norm of the stacked coefficients
        (the H2 norm of ``Delta``), a second-order cone; not itself a certificate.

    See Also
    --------
    Locality : the constraint that can make the exact problem infeasible.
    internal_stability_radius : the stability of the controller implemented from the maps.

    Examples
    --------
    With ``d = 1`` the exact problem is infeasible; the residual the design reports is the achievability
    residual of its maps:

    >>> import numpy as np, slspy
    >>> from slspy.sls import H2, SLS, ApproximateAchievability, Locality
    >>> plant = slspy.systems.chain(4)
    >>> A, B2 = plant.dense("A"), plant.dense("B2")
    >>> res = (SLS(horizon=6) + H2() + Locality(d=1) + ApproximateAchievability(penalty=10.0)).solve(plant)
    >>> px, pu = res.phi_x, res.phi_u
    >>> shifted = np.concatenate([px[2:], np.zeros_like(px[:1])])  # Phi_x[tau + 1], Phi_x[T + 1] = 0
    >>> bool(np.allclose(res.info["delta"][1:], shifted - A @ px[1:] - B2 @ pu[1:], atol=1e-6))
    True
    >>> bool(res.info["delta_norm"] < 1)  # small gain: the realized controller is stable
    True
    """

    supports_output_feedback = False

    def __init__(self, *, penalty: float = 1.0, norm: str = "l1") -> None:
        self.penalty = as_positive_float(penalty, "penalty")
        self.norm = as_choice(norm, "norm", _NORMS)

    def __repr__(self) -> str:
        return f"ApproximateAchievability(penalty={self.penalty:g}, norm={self.norm!r})"

    @staticmethod
    def _residual(phi: SLSVariables) -> tuple[sp.csr_array, np.ndarray]:
        """``E``, ``e`` with ``vec([zI - A, -B2] Phi) - vec(I at tau=0) = E v - e`` over ``tau = 0..T``."""
        s = phi.system
        E = phi.linear([("x", None, None)], shift=1) - phi.linear([("x", s.A, None)]) - phi.linear([("u", s.B2, None)])
        n = s.n_states
        e = np.zeros((phi.horizon + 1, n, n))
        e[0] = np.eye(n)
        return sp.csr_array(E), e.ravel()

    def equalities(self, phi: SLSVariables):
        E, e = self._residual(phi)
        k = phi.system.n_states ** 2
        return [(sp.csr_array(E[:k]), e[:k])]  # Phi_x[1] = I

    def compose(self, phi: SLSVariables, h: Any) -> Any:
        import cvxpy as cp

        E, e = self._residual(phi)
        n = phi.system.n_states
        M = sp.csr_array(E).copy()
        M.eliminate_zeros()
        k = n * n
        if self.norm == "hinf":
            # tau = 0 block of Delta is zero (it is the exact equation Phi_x[1] = I).
            M0 = sp.vstack([sp.csr_array((k, phi.n_variables)), M[k:]], format="csr")
            c0 = np.concatenate([np.zeros(k), -e[k:]])
            gamma, cons = fir_hinf_epigraph(phi, sp.csr_array(M0), c0, (n, n))
            phi.add_constraints(cons)
            return self.penalty * gamma + h
        rows = k + np.flatnonzero(np.diff(M[k:].indptr) > 0)
        if rows.size == 0:
            return h
        delta = phi.expression(sp.csr_array(M[rows]), -e[rows])
        if self.norm == "fro":
            return self.penalty * cp.norm(delta, 2) + h
        row_of = (rows // n) % n
        S = sp.csr_array((np.ones(rows.size), (row_of, np.arange(rows.size))), shape=(n, rows.size))
        return self.penalty * cp.max(S @ cp.abs(delta)) + h

    def delta(self, phi: SLSVariables) -> np.ndarray:
        """The residual ``Delta`` of the solved maps, ``(T+1, n, n)`` with ``Delta[0] = 0``."""
        s = phi.system
        A, B2 = np.asarray(s.dense("A")), np.asarray(s.dense("B2"))
        px, pu = phi.value("x"), phi.value("u")
        nxt = np.concatenate([px[1:], np.zeros_like(px[:1])])
        d = nxt - np.einsum("ij,tjk->tik", A, px) - np.einsum("ij,tjk->tik", B2, pu)
        d[0] = 0.0
        return d

    def report(self, phi: SLSVariables) -> dict[str, Any]:
        from slspy.fir import fir_hinf_norm

        d = self.delta(phi)
        hinf = fir_hinf_norm(d)
        l1 = fir_l1_norm(d)
        penalized = {"l1": l1, "hinf": hinf, "fro": float(np.linalg.norm(d))}[self.norm]
        return {
            "delta": d,
            "delta_norm": hinf,
            "delta_norm_l1": l1,
            "delta_penalty_norm": penalized,
            "certified": bool(hinf < 1.0 or l1 < 1.0),
        }
