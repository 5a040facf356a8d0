r"""D-Phi iteration for robust SLS (Algorithm 1 of arXiv 2204.02493; SLS-MATLAB's ``d_phi_iteration``).

For state-feedback maps :math:`\Phi_x, \Phi_u` and a regulated output
:math:`z = H_x x + H_u u`, the robustness matrix is the entry-wise sum

.. math:: M(\Phi) = \sum_{\tau} \big| H_x \Phi_x[\tau] + H_u \Phi_u[\tau] \big|,

and the robust-stability bound of a positive diagonal scaling :math:`D` is
:math:`\|D M D^{-1}\|` in one of three norms:

``"nu"``
    the largest entry, :math:`\max_{ij} d_i M_{ij} / d_j`;
``"l1"``
    the largest row sum, :math:`\max_i \sum_j d_i M_{ij} / d_j`;
``"linf"``
    the largest column sum, :math:`\max_j \sum_i d_i M_{ij} / d_j`.

The iteration alternates a Phi step (minimize the nominal cost
:math:`\sum_\tau \|Q^{1/2}\Phi_x[\tau]\|_F^2 + \|R^{1/2}\Phi_u[\tau]\|_F^2`
subject to the scaled bound :math:`\le \beta`, the first step unconstrained)
and a D step (minimize the bound over :math:`D` for the new :math:`M`);
:math:`\beta` is the previous bound minus a fixed step, and the iteration
stops when the Phi step is infeasible.

* :func:`robustness_matrix`, :func:`scaled_bound`, :func:`d_step`: the numbers
  (:mod:`slspy.synthesis.sls.robust_scaling`, exported here too).
* :class:`ScaledRobustnessBound`: the Phi step's constraint, an SLS module.
* :func:`phi_step`, :func:`dphi_iteration`: the two steps and the loop, on the SLS core.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count, as_matrix, as_positive_float, as_real, readonly
from slspy.exceptions import (
    ConvergenceError,
    DimensionError,
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
)
from slspy.synthesis.sls.algorithm import SLS
from slspy.synthesis.sls.constraints import Locality
from slspy.synthesis.sls.maps import SLSVariables
from slspy.synthesis.sls.modules import SLSConstraint
from slspy.synthesis.sls.objectives import H2
from slspy.synthesis.sls.robust_scaling import (
    ROBUSTNESS_NORMS,
    as_norm,
    as_scaling,
    d_step,
    robustness_matrix,
    robustness_weights,
    scaled_bound,
)
from slspy.systems.lti import LTISystem

if TYPE_CHECKING:  # cvxpy is imported on first use
    import cvxpy as cp

__all__ = [
    "ROBUSTNESS_NORMS",
    "robustness_matrix",
    "scaled_bound",
    "d_step",
    "ScaledRobustnessBound",
    "PhiStep",
    "phi_step",
    "DPhiResult",
    "dphi_iteration",
]


class ScaledRobustnessBound(SLSConstraint):
    r"""The Phi step's constraint :math:`\|D M(\Phi) D^{-1}\| \le \beta` (convex in ``Phi`` for a fixed ``D``).

    With :math:`M(\Phi) = \sum_\tau |H_x \Phi_x[\tau] + H_u \Phi_u[\tau]|` and ``D = diag(scaling)``:
    every entry (``"nu"``), row sum (``"l1"``) or column sum (``"linf"``) of
    :math:`d_i M_{ij} / d_j` is at most ``bound``. State feedback only.

    Parameters
    ----------
    Hx, Hu : array_like
        ``n x n`` (``None``: the identity) and ``n x m``.
    scaling : array_like
        The positive diagonal of ``D`` (``None``: ones).
    norm : {"nu", "l1", "linf"}
    bound : float
        ``beta`` > 0.

    After the solve ``result.info["robustness_matrix"]`` is ``M`` of the design and
    ``result.info["scaled_bound"]`` its bound with this ``D``.

    See Also
    --------
    robustness_matrix : the matrix it bounds.
    phi_step : the Phi step built on it.

    Examples
    --------
    >>> import slspy
    >>> from slspy.synthesis.sls import SLS, H2
    >>> plant = slspy.systems.chain(n=3)
    >>> bound = ScaledRobustnessBound(Hu=plant.B2, norm="nu", bound=10.0)
    >>> result = (SLS(horizon=8) + H2() + bound).solve(plant)
    >>> result.info["scaled_bound"] <= 10.0 + 1e-6
    True
    """

    parametrization = "sls"
    supports_output_feedback = False
    column_coupling = "the robustness bound sums |Hx Phi_x + Hu Phi_u| over taps and rows, which couples the columns"

    def __init__(self, *, Hx: Any = None, Hu: Any, scaling: Any = None, norm: str, bound: float) -> None:
        self.Hx = None if Hx is None else as_matrix(Hx, "Hx")
        if Hu is None:
            raise InvalidValueError("Hu is required (the toolbox's example uses Hu = B2).")
        self.Hu = as_matrix(Hu, "Hu")
        self.scaling = None if scaling is None else as_scaling(scaling, np.size(scaling))
        self.norm = as_norm(norm)
        self.bound = as_positive_float(bound, "bound")

    def __repr__(self) -> str:
        return f"ScaledRobustnessBound(norm={self.norm!r}, bound={self.bound:g})"

    def _parts(self, phi: SLSVariables) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, m = phi.system.n_states, phi.system.n_inputs
        Hx, Hu = robustness_weights(n, m, self.Hx, self.Hu)
        return Hx, Hu, as_scaling(self.scaling, n)

    def constraints(self, phi: SLSVariables) -> list[cp.Constraint]:
        import cvxpy as cp

        Hx, Hu, d = self._parts(phi)
        n = phi.system.n_states
        E = sp.csr_array(phi.linear([("x", Hx, None), ("u", Hu, None)]))  # vec over (tau, i, j), C order
        live = np.flatnonzero(np.diff(E.indptr))  # entries that are not structurally zero
        if live.size == 0:
            return []
        entry = live % (n * n)  # (i, j) of each live row
        i, j = entry // n, entry % n
        # P maps |E v| (live rows) to the entries (nu), row sums (l1) or column sums (linf) of D M D^-1
        target = {"nu": entry, "l1": i, "linf": j}[self.norm]
        P = sp.csr_array((d[i] / d[j], (target, np.arange(live.size))), shape=(n * n if self.norm == "nu" else n,
                                                                              live.size))
        return [P @ cp.abs(phi.expression(E[live])) <= self.bound]

    def report(self, phi: SLSVariables) -> dict[str, Any]:
        Hx, Hu, d = self._parts(phi)
        M = robustness_matrix(phi.value("x"), phi.value("u"), Hx=Hx, Hu=Hu)
        return {"robustness_matrix": M, "scaled_bound": scaled_bound(M, d, norm=self.norm)}


def _locality_graph(A: np.ndarray) -> np.ndarray:
    """The toolbox's D-Phi communication graph: ``A != 0`` made symmetric, with self-loops."""
    G = np.asarray(A) != 0
    return G | G.T | np.eye(A.shape[0], dtype=bool)


def _cost_weights(n: int, m: int, Q_sqrt: Any, R_sqrt: Any) -> tuple[np.ndarray, np.ndarray]:
    Q_sqrt = np.eye(n) if Q_sqrt is None else np.asarray(as_matrix(Q_sqrt, "Q_sqrt", shape=(None, n)))
    R_sqrt = np.eye(m) if R_sqrt is None else np.asarray(as_matrix(R_sqrt, "R_sqrt", shape=(None, m)))
    C1 = np.vstack([Q_sqrt, np.zeros((R_sqrt.shape[0], n))])
    D12 = np.vstack([np.zeros((Q_sqrt.shape[0], m)), R_sqrt])
    return C1, D12


def _check_system(system: Any) -> LTISystem:
    if not isinstance(system, LTISystem):
        raise InvalidTypeError(f"system must be an slspy LTISystem; got {type(system).__name__}. Build one with "
                               "LTISystem(A=..., B2=...).")
    if not system.state_feedback:
        raise InvalidValueError("the D-Phi iteration is for state feedback; the system is an output-feedback plant "
                                "(it has C2). Pass LTISystem(A=..., B2=...).")
    return system


@dataclass(frozen=True)
class PhiStep:
    """One Phi step's design: the maps ``(T+1, n, n)`` / ``(T+1, m, n)``, their nominal cost and ``M``.

    See Also
    --------
    phi_step : returns one.
    dphi_iteration : runs the steps.

    Examples
    --------
    Without a bound the Phi step is the plain H2 design, and ``M`` is the robustness matrix of its maps:

    >>> import numpy as np, slspy
    >>> from slspy.sls import H2, SLS, phi_step, robustness_matrix
    >>> plant = slspy.systems.chain(3)
    >>> step = phi_step(plant, horizon=6, locality_d=None, norm="l1")
    >>> nominal = (SLS(horizon=6) + H2()).solve(plant)  # no bound: the plain H2 design
    >>> bool(np.isclose(step.nominal_cost, nominal.objective_value, rtol=1e-5)), step.status
    (True, 'optimal')
    >>> bool(np.allclose(step.robustness_matrix, robustness_matrix(step.phi_x, step.phi_u, Hu=plant.dense("B2"))))
    True
    """

    phi_x: np.ndarray
    phi_u: np.ndarray
    nominal_cost: float
    robustness_matrix: np.ndarray
    status: str

    def __post_init__(self) -> None:
        for name in ("phi_x", "phi_u", "robustness_matrix"):
            readonly(np.asarray(getattr(self, name)))


def phi_step(
    system: LTISystem,
    *,
    horizon: int,
    locality_d: int | None,
    Hx: Any = None,
    Hu: Any = None,
    Q_sqrt: Any = None,
    R_sqrt: Any = None,
    scaling: Any = None,
    norm: str = "nu",
    bound: float = math.inf,
    solver: str | None = None,
) -> PhiStep:
    r"""The Phi step: minimize the nominal cost subject to :math:`\|D M(\Phi) D^{-1}\| \le \beta`.

    .. math::

        \min \sum_{\tau=0}^{T} \|Q^{1/2}\Phi_x[\tau]\|_F^2 + \|R^{1/2}\Phi_u[\tau]\|_F^2
        \quad \text{s.t. achievability, locality, } \|D M(\Phi) D^{-1}\| \le \beta

    built as ``SLS(horizon) + H2(C1=[Q^(1/2); 0], D12=[0; R^(1/2)], B1=I) + Locality(...)``
    ``+ ScaledRobustnessBound(...)`` (the last only for a finite ``bound``).

    Parameters
    ----------
    system : LTISystem
        State feedback (``A``, ``B2``).
    horizon : int
        slspy's FIR horizon ``T`` (``Phi_x[1] = I``, ``Phi_x[T+1] = 0``); SLS-MATLAB's ``tFIR_`` is ``T + 1``.
    locality_d : int or None
        ``Phi_x[tau]`` on ``G^(d-1)`` with the toolbox's graph ``G = (A != 0) | (A' != 0) | I``
        (no communication delay); ``None`` for no locality.
    Hx, Hu : array_like, optional
        The regulated output of the uncertainty (default ``I`` and ``B2``).
    Q_sqrt, R_sqrt : array_like, optional
        Cost factors (default identities).
    scaling, norm, bound
        ``D``'s diagonal, the norm and ``beta`` of :class:`ScaledRobustnessBound`.
    solver : str, optional
        A cvxpy solver (default Clarabel).

    Returns
    -------
    PhiStep

    Raises
    ------
    InfeasibleError
        When no map meets the bound (the iteration's stopping rule).

    See Also
    --------
    PhiStep : the result.
    d_step : the other half of the iteration.
    dphi_iteration : the iteration.

    Examples
    --------
    A bound at 90% of the unconstrained design's scaled bound holds, at a nominal cost:

    >>> import numpy as np, slspy
    >>> from slspy.sls import phi_step, scaled_bound
    >>> plant = slspy.systems.chain(3)
    >>> free = phi_step(plant, horizon=6, locality_d=None, norm="l1")
    >>> beta = 0.9 * scaled_bound(free.robustness_matrix, norm="l1")
    >>> held = phi_step(plant, horizon=6, locality_d=None, norm="l1", bound=beta)
    >>> bool(scaled_bound(held.robustness_matrix, norm="l1") <= beta * (1 + 1e-6))
    True
    >>> bool(held.nominal_cost >= free.nominal_cost)  # the bound costs nominal performance
    True
    """
    system = _check_system(system)
    n, m = system.n_states, system.n_inputs
    Hx, Hu = robustness_weights(n, m, Hx, system.dense("B2") if Hu is None else Hu)
    C1, D12 = _cost_weights(n, m, Q_sqrt, R_sqrt)
    if not (isinstance(bound, (int, float)) and (math.isinf(bound) and bound > 0)):
        bound = as_positive_float(bound, "bound")
    algorithm = SLS(horizon=as_count(horizon, "horizon", minimum=1), solver=solver)
    algorithm = algorithm + H2(C1=C1, D12=D12, B1=np.eye(n))
    if locality_d is not None:
        A = system.dense("A")
        algorithm = algorithm + Locality(d=as_count(locality_d, "locality_d", minimum=1), comm_speed=float(n),
                                         graph=_locality_graph(A))
    if math.isfinite(bound):
        algorithm = algorithm + ScaledRobustnessBound(Hx=Hx, Hu=Hu, scaling=scaling, norm=norm, bound=bound)
    result = algorithm.solve(system)
    px, pu = np.asarray(result.maps["x"], dtype=float), np.asarray(result.maps["u"], dtype=float)
    cost = float(np.sum((C1 @ px + D12 @ pu) ** 2))
    return PhiStep(px, pu, cost, robustness_matrix(px, pu, Hx=Hx, Hu=Hu), result.status)


@dataclass(frozen=True)
class DPhiResult:
    """What :func:`dphi_iteration` computed, one entry per completed iteration (the toolbox's outputs).

    Attributes
    ----------
    norm : str
        ``"nu"``, ``"l1"`` or ``"linf"``.
    nominal_costs, bounds : ndarray
        Each iteration's nominal cost (squared H2) and its D-step bound; the bounds never increase.
    betas : ndarray
        The bound each Phi step was held to (``inf`` for the first).
    scalings : tuple of ndarray
        Each iteration's ``D`` (its diagonal) from the D step.
    phi_x, phi_u : ndarray
        The last completed iteration's maps.
    stop_reason : str
        Why the iteration stopped (an infeasible Phi step, ``beta_stop`` reached).
    statuses : tuple of str
        Each Phi step's solver status.

    See Also
    --------
    dphi_iteration : returns one.
    PhiStep : one Phi step.

    Examples
    --------
    The last bound is the scaled bound of the last maps under the last D step's scaling:

    >>> import numpy as np, slspy
    >>> from slspy.sls import dphi_iteration, robustness_matrix, scaled_bound
    >>> plant = slspy.systems.chain(n=3)
    >>> out = dphi_iteration(plant, horizon=6, norm="l1", beta_step=0.5)
    >>> M = robustness_matrix(out.phi_x, out.phi_u, Hu=plant.dense("B2"))
    >>> bool(np.isclose(scaled_bound(M, out.scalings[-1], norm="l1"), out.bounds[-1], rtol=1e-6))
    True
    >>> len(out.bounds) == len(out.scalings) == len(out.nominal_costs)
    True
    """

    norm: str
    nominal_costs: np.ndarray
    bounds: np.ndarray
    betas: np.ndarray
    scalings: tuple[np.ndarray, ...]
    phi_x: np.ndarray
    phi_u: np.ndarray
    stop_reason: str
    statuses: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        sizes = {len(self.nominal_costs), len(self.bounds), len(self.betas), len(self.scalings)}
        if len(sizes) != 1:
            raise DimensionError(f"DPhiResult needs one cost, bound, beta and scaling per iteration; got {sizes}.")
        for name in ("nominal_costs", "bounds", "betas", "phi_x", "phi_u"):
            readonly(np.asarray(getattr(self, name)))

    @property
    def n_iterations(self) -> int:
        """The number of completed iterations."""
        return len(self.bounds)

    @property
    def trace(self) -> list[list[float]]:
        """``[[nominal_cost, bound], ...]``, one pair per completed iteration."""
        return [[float(c), float(b)] for c, b in zip(self.nominal_costs, self.bounds)]


def dphi_iteration(
    system: LTISystem,
    *,
    horizon: int,
    norm: str,
    locality_d: int | None = None,
    Hx: Any = None,
    Hu: Any = None,
    Q_sqrt: Any = None,
    R_sqrt: Any = None,
    beta_step: float = 0.05,
    beta_stop: float = -math.inf,
    max_iterations: int = 100,
    solver: str | None = None,
) -> DPhiResult:
    r"""D-Phi iteration with the minimizing D step (Algorithm 1; SLS-MATLAB's ``d_phi_iteration``).

    Starting from ``D = I`` and :math:`\beta_0 = \infty`, iteration ``k``

    1. lowers the target, :math:`\beta_k = \beta_{k-1} - \text{beta\_step}`, where
       :math:`\beta_{k-1}` is the previous D-step bound (the first step is unconstrained);
    2. Phi step (:func:`phi_step`): minimum nominal cost with :math:`\|D M(\Phi) D^{-1}\| \le \beta_k`;
       if it is infeasible the iteration stops and that step is not reported;
    3. D step (:func:`d_step`): the ``D`` minimizing the bound for the new ``M``; the bound reported is
       that minimum, so it never exceeds :math:`\beta_k` and the bounds never increase.

    It also stops once a bound is at most ``beta_stop``. A Phi step the solver reports as inaccurate
    is kept when its maps meet :math:`\beta_k` to within ``1e-6`` relative (with one
    :class:`~slspy.InaccurateSolutionWarning` at the end naming those iterations), and ends the iteration otherwise.

    Parameters
    ----------
    system : LTISystem
        State feedback (``A``, ``B2``).
    horizon : int
        slspy's FIR horizon ``T`` (SLS-MATLAB's ``tFIR_`` is ``T + 1``).
    norm : {"nu", "l1", "linf"}
        The norm of :math:`D M D^{-1}` (SLS-MATLAB's ``StabType``).
    locality_d : int, optional
        As in :func:`phi_step` (the toolbox's ``locality_``).
    Hx, Hu, Q_sqrt, R_sqrt : array_like, optional
        As in :func:`phi_step`.
    beta_step : float, default 0.05
        The decrease of the target bound per iteration (``betaStep_``).
    beta_stop : float, default -inf
        Stop once the bound reaches it (``betaStop_``).
    max_iterations : int, default 100
        :class:`~slspy.ConvergenceError` when the Phi step is still feasible after this many iterations.
    solver : str, optional
        A cvxpy solver for the constrained Phi steps.

    Returns
    -------
    DPhiResult

    See Also
    --------
    DPhiResult : the result.
    phi_step, d_step : the two steps.

    Examples
    --------
    >>> import slspy
    >>> plant = slspy.systems.chain(n=3)
    >>> out = dphi_iteration(plant, horizon=6, norm="l1", beta_step=0.5)
    >>> bool(all(b1 >= b2 for b1, b2 in zip(out.bounds, out.bounds[1:])))
    True
    """
    system = _check_system(system)
    norm = as_norm(norm)
    beta_step = as_positive_float(beta_step, "beta_step")
    if not (isinstance(beta_stop, float) and math.isinf(beta_stop) and beta_stop < 0):
        beta_stop = as_real(beta_stop, "beta_stop")
    max_iterations = as_count(max_iterations, "max_iterations", minimum=1)
    Hx, Hu = robustness_weights(system.n_states, system.n_inputs, Hx, system.dense("B2") if Hu is None else Hu)
    common = dict(horizon=horizon, locality_d=locality_d, Hx=Hx, Hu=Hu, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, norm=norm,
                  solver=solver)
    costs: list[float] = []
    bounds: list[float] = []
    betas: list[float] = []
    scalings: list[np.ndarray] = []
    statuses: list[str] = []
    last: PhiStep | None = None
    scaling = np.ones(system.n_states)
    beta = math.inf
    stop_reason = ""
    for _ in range(max_iterations):
        target = beta - beta_step
        if math.isfinite(target) and target <= 0:
            stop_reason = f"the next target bound {target:g} is not positive"
            break
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", InaccurateSolutionWarning)  # judged below by the maps themselves
                step = phi_step(system, scaling=scaling, bound=target, **common)
        except InfeasibleError:
            stop_reason = f"the Phi step with beta = {target:.6g} is infeasible"
            break
        if math.isfinite(target) and step.status != "optimal":
            achieved = scaled_bound(step.robustness_matrix, scaling, norm=norm)
            if achieved > target * (1 + 1e-6):
                stop_reason = (f"the Phi step with beta = {target:.6g} returned an inaccurate design whose bound "
                               f"{achieved:.6g} misses the target")
                break
        scaling, beta = d_step(step.robustness_matrix, norm=norm)
        costs.append(step.nominal_cost)
        bounds.append(beta)
        betas.append(target)
        scalings.append(scaling)
        statuses.append(step.status)
        last = step
        if beta <= beta_stop:
            stop_reason = f"the bound {beta:.6g} reached beta_stop = {beta_stop:g}"
            break
    else:
        raise ConvergenceError(
            f"the D-Phi iteration did not stop within max_iterations = {max_iterations} (the last bound was "
            f"{beta:.6g}, still improvable); raise max_iterations or beta_step."
        )
    inaccurate = [k + 1 for k, status in enumerate(statuses) if status != "optimal"]
    if inaccurate:
        warnings.warn(
            f"the solver reported the Phi step of iteration(s) {inaccurate} as inaccurate; their maps meet the "
            "target bound and are kept (result.statuses). Pass another solver to check them.",
            InaccurateSolutionWarning, stacklevel=2,
        )
    if last is None:
        raise InfeasibleError(f"the first (unconstrained) Phi step is infeasible: {stop_reason}. Relax the locality "
                              "or lengthen the horizon.")
    return DPhiResult(
        norm=norm, nominal_costs=np.array(costs), bounds=np.array(bounds), betas=np.array(betas),
        scalings=tuple(scalings), phi_x=last.phi_x, phi_u=last.phi_u, stop_reason=stop_reason,
        statuses=tuple(statuses),
    )
