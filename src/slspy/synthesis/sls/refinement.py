r"""Two-step controller refinement (Li & Ho, arXiv 2006.05040).

Step one designs closed-loop maps :math:`(R, M)` of horizon :math:`T`
(typically centralized). Step two, :func:`refine_controller`, looks for
*controller* maps :math:`(R_c, M_c)` of horizon :math:`T_c`, localized and
delay-constrained, whose implementation reproduces that closed loop. The
implemented controller gives the closed loop :math:`[R_c; M_c](I + \Delta_c)^{-1}`
with :math:`I + \Delta_c = [zI - A,\ -B_2][R_c; M_c]`
(:mod:`slspy.synthesis.sls.implementation`), so it equals :math:`(R, M)` exactly
when the *controller equation*

.. math:: [R; M]\,(I + \Delta_c) = [R_c; M_c]

holds. Step two minimizes

.. math::

    \lambda_{1} \|[C_1\ D_{12}][R_c; M_c] B_1\|_{\ell_1}
    + \lambda_{\Delta} \|[\Delta_c[1] \cdots \Delta_c[T_c]]\|_{\infty}
    + \lambda_{E} \big\|[R; M](I + \Delta_c) - [R_c; M_c]\big\|_F

with :math:`R_c[1] = I`: the l1 norm of the controller's maps, the
approximate-achievability penalty (largest absolute row sum of the residual,
:class:`~slspy.synthesis.sls.robust.ApproximateAchievability`), and the
Frobenius norm of the controller-equation error over all :math:`T + T_c`
coefficients. Locality, communication speed and actuation delay apply to
:math:`(R_c, M_c)` through :class:`~slspy.synthesis.sls.constraints.Locality`.
This is ``refine_ctrller`` of the MATLAB SLS toolbox.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count, as_positive_float
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError
from slspy.fir import as_fir
from slspy.synthesis.sls.algorithm import SLS
from slspy.synthesis.sls.maps import SLSVariables
from slspy.synthesis.sls.modules import SLSConstraint, SLSObjective
from slspy.synthesis.sls.norms import L1
from slspy.synthesis.sls.robust import ApproximateAchievability
from slspy.systems.lti import LTISystem

if TYPE_CHECKING:  # cvxpy and the result type load on first use
    from slspy.synthesis.result import SynthesisResult

__all__ = ["ControllerEquationError", "controller_equation_error", "refine_controller"]


class ControllerEquationError(SLSObjective):
    r"""Frobenius norm of the controller-equation error against given closed-loop maps.

    .. math::

        g(\Phi, h) = \lambda\, \big\|[R; M]\,\big([zI - A,\ -B_2]\,[\Phi_x; \Phi_u]\big)
        - [\Phi_x; \Phi_u]\big\|_F + h

    over the coefficients ``tau = 1..T + T_c`` of the FIR product, where
    ``(R, M)`` are the given maps of horizon ``T`` and ``(Phi_x, Phi_u)`` the
    controller maps being designed (horizon ``T_c``). Zero exactly when the
    implemented controller reproduces ``(R, M)``. State feedback only; a
    second-order cone (the cvxpy path solves it). ``result.info["equation_error"]``
    is the solved value of the norm (without ``weight``).

    Parameters
    ----------
    phi_x, phi_u : array_like, shape ``(T+1, n, n)`` and ``(T+1, m, n)``
        The closed-loop maps to reproduce (``phi_x[0] = phi_u[0] = 0``).
    weight : float, default 1
        :math:`\lambda \ge 0`.

    See Also
    --------
    controller_equation_error : the same error of given maps.
    refine_controller : the workflow built on it.

    Examples
    --------
    Controller maps of a shorter horizon, fitted to a design; the reported error is the error of the fitted maps:

    >>> import numpy as np, slspy
    >>> from slspy.sls import H2, SLS, ControllerEquationError, controller_equation_error
    >>> plant = slspy.systems.chain(3)
    >>> design = (SLS(horizon=4) + H2()).solve(plant)
    >>> short = (SLS(horizon=2) + ControllerEquationError(design.phi_x, design.phi_u)).solve(plant)
    >>> error = controller_equation_error(plant, design.phi_x, design.phi_u, short.phi_x, short.phi_u)
    >>> bool(np.isclose(short.info["equation_error"], error, rtol=1e-4)), bool(error > 0)
    (True, True)
    """

    parametrization = "sls"
    supports_output_feedback = False
    column_coupling = "ControllerEquationError (a Frobenius norm over every coefficient) couples the columns"

    def __init__(self, phi_x: Any, phi_u: Any, *, weight: float = 1.0) -> None:
        px = as_fir(phi_x, "phi_x", min_taps=2)
        pu = as_fir(phi_u, "phi_u", min_taps=2)
        if px.shape[1] != px.shape[2] or pu.shape[0] != px.shape[0] or pu.shape[2] != px.shape[1]:
            raise DimensionError(
                f"phi_x must be (T+1, n, n) and phi_u (T+1, m, n) with the same T and n; got {px.shape} and "
                f"{pu.shape}."
            )
        self.phi_x, self.phi_u = px, pu
        self.weight = as_positive_float(weight, "weight", allow_zero=True)

    def __repr__(self) -> str:
        return f"ControllerEquationError(T={self.phi_x.shape[0] - 1}, weight={self.weight:g})"

    def _check(self, phi: SLSVariables) -> None:
        s = phi.system
        if self.phi_x.shape[1] != s.n_states or self.phi_u.shape[1] != s.n_inputs:
            raise DimensionError(
                f"the given maps are for {self.phi_x.shape[1]} states and {self.phi_u.shape[1]} inputs; the "
                f"system has {s.n_states} and {s.n_inputs}."
            )

    def error_matrix(self, phi: SLSVariables) -> sp.csr_array:
        """``E`` with ``E v = vec`` of the error's coefficients ``tau = 1..T+T_c`` (C order, ``(n+m) x n`` each)."""
        self._check(phi)
        s = phi.system
        n = s.n_states
        # D v = coefficients tau = 0..T_c of [zI - A, -B2] Phi = I + Delta_c (vec in C order, n x n each)
        D = phi.linear([("x", None, None)], shift=1) - phi.linear([("x", s.A, None)]) - phi.linear([("u", s.B2, None)])
        G = np.concatenate([self.phi_x, self.phi_u], axis=1)  # (T+1, n+m, n), G[0] = 0
        T, Tc, r = G.shape[0] - 1, phi.horizon, G.shape[1]
        eye = sp.identity(n, format="csr")
        # row-major vec(G[i] D[j]) = (G[i] kron I) vec(D[j]); block (k, j) of the FIR product for k = i + j
        blocks = [[None] * (Tc + 1) for _ in range(T + Tc)]
        for k in range(1, T + Tc + 1):
            for j in range(Tc + 1):
                if 1 <= k - j <= T and np.any(G[k - j]):
                    blocks[k - 1][j] = sp.kron(sp.csr_array(G[k - j]), eye, format="csr")
        for j in range(Tc + 1):  # fix the column widths of empty block columns
            if blocks[0][j] is None:
                blocks[0][j] = sp.csr_array((r * n, n * n))
        toeplitz = sp.block_array(blocks, format="csr")
        conv = toeplitz @ sp.csr_array(D)
        # minus [Phi_x[k]; Phi_u[k]] in block k = 1..T_c
        sel_x, sel_u = phi["x"].selector(), phi["u"].selector()
        m = s.n_inputs
        stacked = []
        for k in range(1, T + Tc + 1):
            if k <= Tc:
                stacked.append(sel_x[k * n * n:(k + 1) * n * n])
                stacked.append(sel_u[k * m * n:(k + 1) * m * n])
            else:
                stacked.append(sp.csr_array((r * n, phi.n_variables)))
        return sp.csr_array(conv - sp.vstack(stacked, format="csr"))

    def compose(self, phi: SLSVariables, h: Any) -> Any:
        import cvxpy as cp

        if self.weight == 0:
            return h
        E = self.error_matrix(phi)
        E.eliminate_zeros()
        rows = np.flatnonzero(np.diff(E.indptr) > 0)
        if rows.size == 0:
            return h
        return self.weight * cp.norm(phi.expression(sp.csr_array(E[rows])), 2) + h

    def report(self, phi: SLSVariables) -> dict[str, Any]:
        return {"equation_error": controller_equation_error(phi.system, self.phi_x, self.phi_u,
                                                            phi.value("x"), phi.value("u"))}


def controller_equation_error(system: Any, phi_x: Any, phi_u: Any, controller_x: Any, controller_u: Any) -> float:
    r"""Frobenius norm of :math:`[R; M](I + \Delta_c) - [R_c; M_c]` for given maps (numbers, not variables).

    Parameters
    ----------
    system : LTISystem
        A state-feedback plant.
    phi_x, phi_u : array_like
        The closed loop ``(R, M)``, ``(T+1, n, n)`` and ``(T+1, m, n)``.
    controller_x, controller_u : array_like
        The controller maps ``(R_c, M_c)``, ``(T_c+1, n, n)`` and ``(T_c+1, m, n)``.

    Returns
    -------
    float
        Zero exactly when the implemented controller reproduces ``(R, M)``.

    See Also
    --------
    ControllerEquationError : the same error as a synthesis module.
    refine_controller : minimizes it.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy import LTISystem
    >>> plant = LTISystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0], [0.0]], D12=[[0.0], [1.0]])
    >>> R, M = np.array([[[0.0]], [[1.0]]]), np.array([[[0.0]], [[-0.5]]])
    >>> controller_equation_error(plant, R, M, R, M)
    0.0
    """
    A, B2 = np.asarray(system.dense("A"), dtype=float), np.asarray(system.dense("B2"), dtype=float)
    g = np.concatenate([as_fir(phi_x, "phi_x", min_taps=2), as_fir(phi_u, "phi_u", min_taps=2)], axis=1)
    cx, cu = as_fir(controller_x, "controller_x", min_taps=2), as_fir(controller_u, "controller_u", min_taps=2)
    if cx.shape[0] != cu.shape[0] or g.shape[1] != cx.shape[1] + cu.shape[1] or g.shape[2] != cx.shape[2]:
        raise DimensionError(
            f"the closed loop {g.shape} and the controller maps {cx.shape}, {cu.shape} do not stack as "
            "[R; M] and [R_c; M_c] with the same number of states."
        )
    nxt = np.concatenate([cx[1:], np.zeros_like(cx[:1])])
    d = nxt - np.einsum("ij,tjk->tik", A, cx) - np.einsum("ij,tjk->tik", B2, cu)  # d[0] = R_c[1]
    T, Tc = g.shape[0] - 1, cx.shape[0] - 1
    err = np.zeros((T + Tc + 1,) + g.shape[1:])
    for i in range(1, T + 1):
        for j in range(Tc + 1):
            err[i + j] += g[i] @ d[j]
    err[: Tc + 1] -= np.concatenate([cx, cu], axis=1)
    return float(np.linalg.norm(err))


def refine_controller(
    system: Any,
    phi_x: Any,
    phi_u: Any,
    *,
    horizon: int,
    locality: Any = None,
    l1_weight: float = 1.0,
    stability_weight: float = 1.0,
    equation_weight: float = 1.0,
    solver: str | None = None,
    solver_options: dict[str, Any] | None = None,
) -> SynthesisResult:
    r"""Two-step refinement: controller maps of horizon ``T_c`` that implement given closed-loop maps.

    Minimizes ``l1_weight * L1 + stability_weight * ||Delta_c||_inf + equation_weight * ||error||_F``
    (see :mod:`slspy.synthesis.sls.refinement`) over controller maps
    ``(Phi_x, Phi_u)`` of horizon ``T_c`` with ``Phi_x[1] = I``, under
    ``locality``. The toolbox's ``refine_ctrller(sys, clMaps, params, 1)`` with
    ``params.T_ = T_c``, an ``L1`` objective of weight 1 and ``stabCoeff_ = 1``
    is ``refine_controller(plant, R, M, horizon=T_c, locality=Locality(...))``:
    in approximate mode the toolbox's ``T_`` *is* the horizon (its last tap
    ``R{T_}`` is free and ``Delta{T_} = -A R{T_} - B2 M{T_}``).

    Parameters
    ----------
    system : LTISystem
        A state-feedback plant.
    phi_x, phi_u : array_like, shape ``(T+1, n, n)`` and ``(T+1, m, n)``
        The closed loop to implement, for example ``result.phi_x, result.phi_u``
        of a centralized design.
    horizon : int
        ``T_c >= 1``, the controller's horizon (``Phi_x[T_c + 1] = 0``).
    locality : Locality or SLSConstraint or sequence of them, optional
        Constraints on the controller maps (locality, communication speed,
        actuation delay, support masks).
    l1_weight, stability_weight, equation_weight : float, default 1
        The weights; ``stability_weight`` must be positive (it is the penalty
        of :class:`~slspy.synthesis.sls.robust.ApproximateAchievability`), the
        others may be zero.
    solver, solver_options :
        Passed to :class:`~slspy.synthesis.sls.algorithm.SLS` (cvxpy path).

    Returns
    -------
    SynthesisResult
        ``phi_x``, ``phi_u``: the controller maps; ``info`` holds
        ``equation_error`` (the Frobenius norm), ``l1_norm``, and the residual
        report of :class:`~slspy.synthesis.sls.robust.ApproximateAchievability`
        (``delta``, ``delta_norm_l1``, ...). Pass the maps to
        :func:`~slspy.synthesis.sls.implementation.implementation_statistics`
        for the implemented closed loop.

    Raises
    ------
    InvalidTypeError
        ``locality`` is not a constraint module.
    DimensionError
        The maps do not fit the system.

    See Also
    --------
    ControllerEquationError : the module it minimizes.
    implementation_statistics : how well the refined controller does.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy import LTISystem
    >>> from slspy.sls import SLS, H2, Locality
    >>> A = np.array([[0.5, 0.2, 0.0], [0.2, 0.5, 0.2], [0.0, 0.2, 0.5]])
    >>> plant = LTISystem.from_plant(A, np.eye(3))
    >>> design = (SLS(horizon=4) + H2()).solve(plant)
    >>> refined = refine_controller(plant, design.phi_x, design.phi_u, horizon=2, locality=Locality(d=2))
    >>> refined.phi_x.shape
    (3, 3, 3)
    """
    if not isinstance(system, LTISystem):
        raise InvalidTypeError(f"system must be an slspy LTISystem; got {type(system).__name__}.")
    if not system.state_feedback:
        raise InvalidValueError("refine_controller is for state feedback; the system has an output-feedback C2.")
    horizon = as_count(horizon, "horizon", minimum=1)
    l1_weight = as_positive_float(l1_weight, "l1_weight", allow_zero=True)
    stability_weight = as_positive_float(stability_weight, "stability_weight")
    equation = ControllerEquationError(phi_x, phi_u, weight=equation_weight)
    if equation.phi_x.shape[1] != system.n_states or equation.phi_u.shape[1] != system.n_inputs:
        raise DimensionError(
            f"phi_x, phi_u must be (T+1, {system.n_states}, {system.n_states}) and (T+1, {system.n_inputs}, "
            f"{system.n_states}) for this system; got {equation.phi_x.shape} and {equation.phi_u.shape}."
        )
    if locality is None:
        constraints: list[Any] = []
    elif isinstance(locality, SLSConstraint):
        constraints = [locality]
    elif isinstance(locality, (list, tuple)):
        constraints = list(locality)
    else:
        raise InvalidTypeError(
            f"locality must be an SLS constraint module such as Locality(d=3) (or a list of them); got "
            f"{type(locality).__name__}."
        )
    for c in constraints:
        if not isinstance(c, SLSConstraint):
            raise InvalidTypeError(f"every entry of locality must be an SLS constraint module; got {c!r}.")
    algorithm = SLS(horizon=horizon, solver=solver, solver_options=solver_options, method="cvxpy")
    if l1_weight > 0:
        algorithm.add(l1_weight * L1())
    algorithm.add(equation)
    algorithm.add(ApproximateAchievability(penalty=stability_weight, norm="l1"))
    for c in constraints:
        algorithm.add(c)
    return algorithm.solve(system)
