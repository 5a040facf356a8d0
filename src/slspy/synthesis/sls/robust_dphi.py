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

* :func:`robustness_matrix`, :func:`scaled_bound`, :func:`d_step`: the numbers.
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

from slspy._validation import as_choice, as_count, as_matrix, as_positive_float, as_real, readonly
from slspy.exceptions import (
    ConvergenceError,
    DimensionError,
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
    SolverError,
)
from slspy.synthesis.sls.algorithm import SLS
from slspy.synthesis.sls.constraints import Locality
from slspy.synthesis.sls.maps import SLSVariables
from slspy.synthesis.sls.modules import SLSConstraint
from slspy.synthesis.sls.objectives import H2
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

#: The norms of :math:`D M D^{-1}` the D-Phi iteration knows (SLS-MATLAB's ``StabType.Nu``, ``.L1``, ``.LInf``).
ROBUSTNESS_NORMS = ("nu", "l1", "linf")

# log-scalings are kept in [-_LOG_SCALE_MAX, _LOG_SCALE_MAX]: an acyclic M has its infimum only as D degenerates
_LOG_SCALE_MAX = 30.0


def _as_norm(norm: Any) -> str:
    return as_choice(norm, "norm", ROBUSTNESS_NORMS)


def _as_taps(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidTypeError(f"{name} must be a numeric array (taps, rows, cols); got {type(value).__name__}.") \
            from None
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3:
        raise DimensionError(f"{name} must be an array (taps, rows, cols); got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise InvalidValueError(f"{name} contains NaN or infinite entries; every tap must be finite.")
    return arr


def _weights(n: int, m: int, Hx: Any, Hu: Any) -> tuple[np.ndarray, np.ndarray]:
    """``Hx`` (default I) and ``Hu`` checked: ``Hx`` is ``n x n`` (D acts on both sides of M), ``Hu`` is ``n x m``."""
    Hx = np.eye(n) if Hx is None else np.asarray(as_matrix(Hx, "Hx"))
    if Hx.shape != (n, n):
        raise DimensionError(f"Hx must be n_states x n_states = {(n, n)} (D M D^-1 needs a square M); got "
                             f"{Hx.shape}. Pass an Hx with one row per state.")
    if Hu is None:
        raise InvalidValueError("Hu is required (the toolbox's example uses Hu = B2: per-node self uncertainty).")
    Hu = np.asarray(as_matrix(Hu, "Hu"))
    if Hu.shape != (n, m):
        raise DimensionError(f"Hu must be n_states x n_inputs = {(n, m)}; got {Hu.shape}.")
    return Hx, Hu


def robustness_matrix(phi_x: Any, phi_u: Any, *, Hx: Any = None, Hu: Any) -> np.ndarray:
    r"""The robustness matrix :math:`M = \sum_\tau |H_x \Phi_x[\tau] + H_u \Phi_u[\tau]|` (entry-wise).

    Parameters
    ----------
    phi_x, phi_u : array_like
        The maps as ``(taps, n, n)`` and ``(taps, m, n)`` (slspy's ``result.maps["x"]``,
        ``result.maps["u"]``; any tap indexing, the sum runs over all of them).
    Hx : array_like, optional
        ``n x n`` (default the identity).
    Hu : array_like
        ``n x m``.

    Returns
    -------
    ndarray
        ``(n, n)``, non-negative.

    Examples
    --------
    >>> import numpy as np
    >>> robustness_matrix(np.array([np.eye(2), -np.eye(2)]), np.zeros((2, 1, 2)), Hu=np.ones((2, 1)))
    array([[2., 0.],
           [0., 2.]])
    """
    px, pu = _as_taps(phi_x, "phi_x"), _as_taps(phi_u, "phi_u")
    if px.shape[1] != px.shape[2] or pu.shape[2] != px.shape[2] or pu.shape[0] != px.shape[0]:
        raise DimensionError(f"phi_x must be (taps, n, n) and phi_u (taps, m, n) with the same taps; got {px.shape} "
                             f"and {pu.shape}.")
    Hx, Hu = _weights(px.shape[1], pu.shape[1], Hx, Hu)
    return np.abs(np.einsum("ij,tjk->tik", Hx, px) + np.einsum("ij,tjk->tik", Hu, pu)).sum(axis=0)


def _as_robustness_matrix(M: Any) -> np.ndarray:
    M = np.asarray(as_matrix(M, "M"))
    if M.shape[0] != M.shape[1]:
        raise DimensionError(f"M must be square (n x n); got {M.shape}.")
    if np.any(M < 0):
        raise InvalidValueError("M must be entry-wise non-negative (a sum of absolute values); got negative "
                                "entries. Build it with robustness_matrix().")
    return M


def _as_scaling(scaling: Any, n: int) -> np.ndarray:
    if scaling is None:
        return np.ones(n)
    d = np.asarray(as_matrix(scaling, "scaling")).ravel()
    if d.size != n:
        raise DimensionError(f"scaling must hold the {n} diagonal entries of D; got {d.size}.")
    if np.any(d <= 0):
        raise InvalidValueError("scaling (the diagonal of D) must be positive; got entries <= 0.")
    return d


def scaled_bound(M: Any, scaling: Any = None, *, norm: str) -> float:
    r"""The robust-stability bound :math:`\|D M D^{-1}\|` (SLS-MATLAB's ``get_bound``).

    Parameters
    ----------
    M : array_like
        The ``n x n`` non-negative robustness matrix (:func:`robustness_matrix`).
    scaling : array_like, optional
        The positive diagonal of ``D`` (default ones).
    norm : {"nu", "l1", "linf"}
        Largest entry, largest row sum or largest column sum.

    Examples
    --------
    >>> scaled_bound([[1.0, 4.0], [1.0, 1.0]], [0.5, 1.0], norm="nu")
    2.0
    """
    norm = _as_norm(norm)
    M = _as_robustness_matrix(M)
    d = _as_scaling(scaling, M.shape[0])
    S = d[:, None] * M / d[None, :]
    if norm == "nu":
        return float(S.max())
    return float(S.sum(axis=1 if norm == "l1" else 0).max())


def _perron_vector(M: np.ndarray) -> np.ndarray:
    """A positive right Perron vector of the non-negative ``M`` (of a slightly perturbed ``M`` if it is reducible)."""
    n = M.shape[0]
    top = float(M.max(initial=0.0))
    if top == 0:
        return np.ones(n)
    for eps in (0.0, 1e-12, 1e-9, 1e-6):
        values, vectors = np.linalg.eig(M + eps * top)
        v = np.abs(np.real(vectors[:, int(np.argmax(np.real(values)))]))
        if v.min() > 1e-12 * v.max():
            return v / v.max()
    return np.ones(n)  # pragma: no cover - eps = 1e-6 makes M positive, whose Perron vector is positive


def _nu_scaling(M: np.ndarray) -> np.ndarray:
    """``argmin_D max_ij d_i M_ij / d_j``: linear programs in ``l = log d`` (the toolbox's geometric program).

    ``min eta`` subject to ``log M_ij + l_i - l_j <= eta`` for ``M_ij > 0``, ``i != j`` (the diagonal is not
    scaled); its optimum is the largest geometric cycle mean of ``M``. The minimizer is not unique (only the
    critical cycles are pinned), so the rest is made as small as possible too, lexicographically: the entries
    whose multiplier is positive are tight in every optimum and are fixed at ``eta``, and the next program
    minimizes the largest of the others, until every entry is fixed. This canonical ``D`` does not depend on
    the LP solver's choice of vertex.
    """
    from scipy.optimize import linprog

    n = M.shape[0]
    top = float(M.max(initial=0.0))
    rows, cols = np.nonzero((M > 1e-14 * top) & ~np.eye(n, dtype=bool))
    if rows.size == 0:
        return np.ones(n)
    logm = np.log(M[rows, cols] / top)  # relative to the largest entry: well scaled
    k = rows.size
    # variables [eta, l_0 .. l_{n-1}]; row r: l_i - l_j - eta <= -log M_ij (eta dropped once the entry is fixed)
    L = sp.csr_array((np.r_[np.ones(k), -np.ones(k)], (np.r_[np.arange(k), np.arange(k)], np.r_[rows, cols] + 1)),
                     shape=(k, n + 1))
    level = np.full(k, np.nan)  # the fixed value of log(d_i M_ij / d_j), once known
    c = np.zeros(n + 1)
    c[0] = 1.0
    bounds = [(None, None)] + [(-_LOG_SCALE_MAX, _LOG_SCALE_MAX)] * n
    x = np.zeros(n + 1)
    for _ in range(k):
        free = np.isnan(level)
        if not free.any():
            break
        eta_col = sp.csr_array((-np.ones(int(free.sum())), (np.flatnonzero(free), np.zeros(int(free.sum()), int))),
                               shape=(k, n + 1))
        b = np.where(free, -logm, level - logm)
        res = linprog(c, A_ub=L + eta_col, b_ub=b, bounds=bounds, method="highs")
        if res.status != 0:  # pragma: no cover - the programs are feasible and bounded
            raise SolverError(f"the Nu D-step linear program failed ({res.message}).")
        x = res.x
        critical = free & (np.abs(res.ineqlin.marginals) > 1e-9)
        if not critical.any():  # pragma: no cover - the multipliers of the free rows sum to one
            critical = free & (L @ x + logm >= x[0] - 1e-9)
        level[critical] = x[0]
    log_d = x[1:] - x[1:].mean()
    return np.exp(log_d)


def d_step(M: Any, *, norm: str) -> tuple[np.ndarray, float]:
    r"""The D step: a positive diagonal ``D`` minimizing :math:`\|D M D^{-1}\|` and the bound it gives.

    ``"nu"``
        exact, by the linear program in :math:`l = \log d` of SLS-MATLAB's
        geometric program (:math:`\min \eta` s.t. :math:`\log M_{ij} + l_i - l_j \le \eta`);
        its optimum is the largest geometric cycle mean of ``M``.
    ``"l1"`` / ``"linf"``
        the Perron vector (right for ``"l1"``: :math:`D = \mathrm{diag}(v)^{-1}`, left for
        ``"linf"``: :math:`D = \mathrm{diag}(w)`), for which every row (column) sum of
        :math:`D M D^{-1}` is the spectral radius :math:`\rho(M)`, the infimum over ``D``.
        A reducible ``M`` has a Perron vector with zeros; then that of
        ``M + eps max(M) 11'`` (smallest ``eps`` in 1e-12, 1e-9, 1e-6 that makes it positive) is used,
        and the bound is at most :math:`\rho(M) + n\,\epsilon \max M`.

    Parameters
    ----------
    M : array_like
        The ``n x n`` non-negative robustness matrix (:func:`robustness_matrix`).
    norm : {"nu", "l1", "linf"}

    Returns
    -------
    scaling : ndarray
        The diagonal of ``D`` (positive, read-only).
    bound : float
        :func:`scaled_bound` of ``M`` with that ``D``.

    Examples
    --------
    >>> import numpy as np
    >>> d, bound = d_step([[0.0, 4.0], [1.0, 0.0]], norm="l1")
    >>> round(bound, 12)  # the spectral radius
    2.0
    """
    norm = _as_norm(norm)
    M = _as_robustness_matrix(M)
    if norm == "nu":
        d = _nu_scaling(M)
    elif norm == "l1":
        d = 1.0 / _perron_vector(M)
    else:
        d = _perron_vector(M.T)
    d = d / d.max()
    return readonly(d), scaled_bound(M, d, norm=norm)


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
        self.scaling = None if scaling is None else _as_scaling(scaling, np.size(scaling))
        self.norm = _as_norm(norm)
        self.bound = as_positive_float(bound, "bound")

    def __repr__(self) -> str:
        return f"ScaledRobustnessBound(norm={self.norm!r}, bound={self.bound:g})"

    def _parts(self, phi: SLSVariables) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n, m = phi.system.n_states, phi.system.n_inputs
        Hx, Hu = _weights(n, m, self.Hx, self.Hu)
        return Hx, Hu, _as_scaling(self.scaling, n)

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
    """One Phi step's design: the maps ``(T+1, n, n)`` / ``(T+1, m, n)``, their nominal cost and ``M``."""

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
    """
    system = _check_system(system)
    n, m = system.n_states, system.n_inputs
    Hx, Hu = _weights(n, m, Hx, system.dense("B2") if Hu is None else Hu)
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

    Examples
    --------
    >>> import slspy
    >>> plant = slspy.systems.chain(n=3)
    >>> out = dphi_iteration(plant, horizon=6, norm="l1", beta_step=0.5)
    >>> bool(all(b1 >= b2 for b1, b2 in zip(out.bounds, out.bounds[1:])))
    True
    """
    system = _check_system(system)
    norm = _as_norm(norm)
    beta_step = as_positive_float(beta_step, "beta_step")
    if not (isinstance(beta_stop, float) and math.isinf(beta_stop) and beta_stop < 0):
        beta_stop = as_real(beta_stop, "beta_stop")
    max_iterations = as_count(max_iterations, "max_iterations", minimum=1)
    Hx, Hu = _weights(system.n_states, system.n_inputs, Hx, system.dense("B2") if Hu is None else Hu)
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
