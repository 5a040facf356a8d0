r"""Two-blend SLS: two closed loops designed jointly and blended with saturations (Yu & Ho, arXiv 2006.12766).

A disturbance estimate :math:`\hat w` is split by two saturation levels
:math:`0 < \eta_1 < \eta_2` into a small part, a large part and what lies beyond
:math:`\eta_2`:

.. math::

    d_1 = \mathrm{sat}_{\eta_1}(\hat w), \qquad
    d_2 = \mathrm{sat}_{\eta_2}(\hat w) - \mathrm{sat}_{\eta_1}(\hat w), \qquad
    e = \hat w - \mathrm{sat}_{\eta_2}(\hat w)

(entrywise). Controller 1, :math:`(\Phi_x^1, \Phi_u^1)`, acts on the small part,
controller 2 on the large part. Both are achievable closed loops of horizon
``T`` (``Phi_x^i[1] = I``, ``Phi_x^i[k+1] = A Phi_x^i[k] + B2 Phi_u^i[k]``,
``Phi_x^i[T+1] = 0``) under the same locality, and :func:`two_blend_sls` picks them
jointly, minimizing

.. math::

    J = \big\| [G^1\ G^2]\,(\Sigma^{1/2} \otimes I) \big\|_F, \qquad
    G^i = [(C_1 \Phi_x^i[1] + D_{12} \Phi_u^i[1]) B_1 \ \cdots\ (C_1 \Phi_x^i[T] + D_{12} \Phi_u^i[T]) B_1],

the expected cost for a disturbance whose parts have the second moments
:math:`\Sigma = \mathbb{E}\,[d_1; d_2][d_1; d_2]'` per entry (:func:`blend_covariance`), subject to
the saturation constraints

.. math::

    \eta_1 \|\Phi_x^1 B_1\|_\infty + (\eta_2 - \eta_1) \|\Phi_x^2 B_1\|_\infty \le x_{\max}, \qquad
    \eta_1 \|\Phi_u^1 B_1\|_\infty + (\eta_2 - \eta_1) \|\Phi_u^2 B_1\|_\infty \le u_{\max},

where :math:`\|\Phi B_1\|_\infty` is the largest absolute row sum of
:math:`[\Phi[1] B_1 \cdots \Phi[T] B_1]`: for :math:`|\hat w| \le \eta_2` the state and the
input stay within ``x_max`` and ``u_max``. This is ``two_blend_sls`` of the MATLAB
SLS toolbox (``matlab/sls_blend``); the objective is its ``norm(., 'fro')``, not squared.

The joint problem is one SLS problem on the block-diagonal plant
``(A ⊕ A, B2 ⊕ B2)``, whose maps are block diagonal (locality on the doubled
graph keeps the two designs apart), so the achievability equations and the
locality supports come from the SLS core.

:func:`~slspy.synthesis.sls.two_blend_simulation.simulate_two_blend` runs the blended controller
(``simulate_two_blend`` of the toolbox, with its estimator indexing corrected, see the function).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg as la
import scipy.sparse as sp
from scipy.special import ndtr

from slspy._validation import as_count, as_positive_float, as_real_array, readonly
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError
from slspy.synthesis.sls.algorithm import SLS
from slspy.synthesis.sls.constraints import Locality, SupportMask
from slspy.synthesis.sls.maps import SLSVariables
from slspy.synthesis.sls.modules import SLSConstraint, SLSObjective
from slspy.synthesis.sls.objectives import closed_loop_map
from slspy.systems.lti import LTISystem

if TYPE_CHECKING:  # cvxpy is imported on first use
    import cvxpy as cp

__all__ = ["TwoBlendResult", "blend_covariance", "two_blend_sls"]


def _as_eta(eta: Any) -> tuple[float, float]:
    values = as_real_array(eta, "eta")
    if values.shape != (2,):
        raise DimensionError(f"eta must be two saturation levels (eta_1, eta_2); got shape {values.shape}.")
    e1, e2 = float(values[0]), float(values[1])
    if not (np.isfinite(e1) and np.isfinite(e2) and 0 < e1 < e2):
        raise InvalidValueError(
            f"eta must satisfy 0 < eta_1 < eta_2 (both finite); got ({e1:g}, {e2:g}). The toolbox example uses "
            "(0.9, 1)."
        )
    return e1, e2


def _as_limit(value: Any, name: str) -> float:
    if value is None:
        return math.inf
    v = as_real_array(value, name)
    if v.shape != () or not (v > 0):
        raise InvalidValueError(f"{name} must be a number > 0 or inf (no constraint); got {value!r}.")
    return float(v)


def blend_covariance(noise_std: float, eta: Any) -> np.ndarray:
    r"""Second moments of the two blended parts of a truncated normal disturbance.

    For :math:`w \sim N(0, \sigma^2)` truncated to :math:`[-\eta_2, \eta_2]`,
    :math:`p_1 = \mathrm{sat}_{\eta_1}(w)` and :math:`p_2 = w - p_1`, returns

    .. math::

        \Sigma = \begin{bmatrix} \mathbb{E}\,p_1^2 & \mathbb{E}\,p_1 p_2 \\
                                 \mathbb{E}\,p_1 p_2 & \mathbb{E}\,p_2^2 \end{bmatrix}

    in closed form (the toolbox's ``get_cov_mtx`` estimates the same numbers from
    1e5 samples): with :math:`Z = \Phi(\eta_2/\sigma) - \Phi(-\eta_2/\sigma)` and
    :math:`t = (\eta_1, \eta_2)` the tail, :math:`\mathbb{E}\,p_1 p_2 = 2 \eta_1
    \mathbb{E}[(w - \eta_1) 1_t] / Z` and :math:`\mathbb{E}\,p_2^2 = 2 \mathbb{E}[(w - \eta_1)^2 1_t] / Z`.

    Parameters
    ----------
    noise_std : float
        :math:`\sigma > 0`.
    eta : sequence of two floats
        :math:`0 < \eta_1 < \eta_2`.

    Returns
    -------
    ndarray, shape (2, 2)

    See Also
    --------
    two_blend_sls : uses these moments in its objective.

    Examples
    --------
    >>> S = blend_covariance(0.1, (0.9, 1.0))
    >>> bool(abs(S[0, 0] - 0.01) < 1e-12), bool(S[1, 1] < 1e-15)
    (True, True)
    """
    sigma = as_positive_float(noise_std, "noise_std")
    e1, e2 = _as_eta(eta)
    a, b = e1 / sigma, e2 / sigma
    Z = ndtr(b) - ndtr(-b)
    phi_a, phi_b = math.exp(-a * a / 2) / math.sqrt(2 * math.pi), math.exp(-b * b / 2) / math.sqrt(2 * math.pi)
    tail = ndtr(-a) - ndtr(-b)  # P(eta_1 < w < eta_2) untruncated (upper tails: ndtr(a) rounds to 1 far out)
    # partial moments of N(0, 1) on (a, b): int s phi = phi(a) - phi(b), int s^2 phi = tail + a phi(a) - b phi(b)
    m1 = phi_a - phi_b
    m2 = tail + a * phi_a - b * phi_b
    inner = (ndtr(a) - ndtr(-a)) - 2 * a * phi_a  # int_{-a}^{a} s^2 phi
    e_p1p1 = sigma**2 * (inner + 2 * a * a * tail) / Z
    e_p1p2 = 2 * e1 * sigma * (m1 - a * tail) / Z
    e_p2p2 = 2 * sigma**2 * (m2 - 2 * a * m1 + a * a * tail) / Z
    e_p2p2 = max(e_p2p2, 0.0)  # rounding when the tail is far out
    return np.array([[e_p1p1, e_p1p2], [e_p1p2, e_p2p2]])


def _psd_sqrt(S: np.ndarray) -> np.ndarray:
    w, V = la.eigh(S)
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def _selectors(n: int, m: int, block: int) -> tuple[np.ndarray, np.ndarray]:
    """``E_x`` (``n x 2n``) and ``E_u`` (``m x 2m``) picking block ``block`` of the doubled plant."""
    ex, eu = np.zeros((n, 2 * n)), np.zeros((m, 2 * m))
    ex[:, block * n:(block + 1) * n] = np.eye(n)
    eu[:, block * m:(block + 1) * m] = np.eye(m)
    return ex, eu


class _BlendObjective(SLSObjective):
    """``|| [G1 G2] (sqrt(Sigma) kron I) ||_F`` on the doubled plant's block-diagonal maps."""

    parametrization = "sls"
    supports_output_feedback = False
    column_coupling = "the two-blend objective is a Frobenius norm (not squared) over both designs"

    def __init__(self, C1: np.ndarray, D12: np.ndarray, B1: np.ndarray, covariance: np.ndarray) -> None:
        self.C1, self.D12, self.B1 = C1, D12, B1
        self.root = _psd_sqrt(covariance)

    def _maps(self, phi: SLSVariables) -> list[sp.csr_array]:
        n, m = self.C1.shape[1], self.D12.shape[1]
        out = []
        for i in range(2):
            ex, eu = _selectors(n, m, i)
            M, _, _ = closed_loop_map(phi, C1=self.C1 @ ex, D12=self.D12 @ eu, B1=ex.T @ self.B1,
                                      D11=np.zeros((self.C1.shape[0], self.B1.shape[1])))
            out.append(sp.csr_array(M))
        return out

    def compose(self, phi: SLSVariables, h: Any) -> Any:
        import cvxpy as cp

        G1, G2 = self._maps(phi)
        r = self.root
        blocks = [sp.csr_array(r[0, 0] * G1 + r[1, 0] * G2), sp.csr_array(r[0, 1] * G1 + r[1, 1] * G2)]
        stacked = sp.csr_array(sp.vstack(blocks, format="csr"))
        stacked.eliminate_zeros()
        rows = np.flatnonzero(np.diff(stacked.indptr) > 0)
        if rows.size == 0:
            return h
        return cp.norm(phi.expression(sp.csr_array(stacked[rows])), 2) + h


class _BlendSaturation(SLSConstraint):
    """``eta_1 ||Phi^1 B1||_inf + (eta_2 - eta_1) ||Phi^2 B1||_inf <= limit`` for the state or the input maps."""

    parametrization = "sls"
    supports_output_feedback = False
    column_coupling = "the saturation constraints bound row sums over all columns"

    def __init__(self, name: str, B1: np.ndarray, eta: tuple[float, float], limit: float, rows: int) -> None:
        self.name, self.B1, self.eta, self.limit, self.rows = name, B1, eta, limit, rows

    def __repr__(self) -> str:
        return f"saturation limit {'x_max' if self.name == 'x' else 'u_max'}={self.limit:g}"

    def constraints(self, phi: SLSVariables) -> list[cp.Constraint]:
        import cvxpy as cp

        r, cols = self.rows, self.B1.shape[1]
        n = self.B1.shape[0]
        terms = []
        for i, weight in enumerate((self.eta[0], self.eta[1] - self.eta[0])):
            ex, _ = _selectors(n, 1, i)
            left = np.zeros((r, 2 * r))
            left[:, i * r:(i + 1) * r] = np.eye(r)
            E = sp.csr_array(phi.linear([(self.name, left, ex.T @ self.B1)]))
            E.eliminate_zeros()
            live = np.flatnonzero(np.diff(E.indptr) > 0)
            if live.size == 0:
                continue
            row_of = (live // cols) % r
            S = sp.csr_array((np.ones(live.size), (row_of, np.arange(live.size))), shape=(r, live.size))
            terms.append(weight * cp.max(S @ cp.abs(phi.expression(sp.csr_array(E[live])))))
        return [sum(terms) <= self.limit] if terms else []


def _row_sum_norm(maps: np.ndarray, B1: np.ndarray) -> float:
    """Largest absolute row sum of ``[maps[1] B1 ... maps[T] B1]``."""
    return float(np.abs(np.einsum("tij,jk->tik", maps[1:], B1)).sum(axis=(0, 2)).max())


@dataclass(frozen=True)
class TwoBlendResult:
    """The jointly designed closed loops of two-blend SLS (:func:`two_blend_sls`).

    Attributes
    ----------
    phi_x1, phi_u1 : ndarray, shape ``(T+1, n, n)`` and ``(T+1, m, n)``
        Controller 1 (small disturbances), ``phi_x1[0] = 0``, ``phi_x1[1] = I``.
    phi_x2, phi_u2 : ndarray
        Controller 2 (large disturbances), the same shapes.
    objective_value : float
        ``J``, the Frobenius norm of the module docstring (not squared).
    covariance : ndarray, shape (2, 2)
        The second moments ``Sigma`` used in ``J``.
    eta : tuple of float
        ``(eta_1, eta_2)``.
    x_max, u_max : float
        The saturation limits (``inf``: none).
    x_bound, u_bound : float
        ``eta_1 ||Phi_x1 B1||_inf + (eta_2 - eta_1) ||Phi_x2 B1||_inf`` and the same for the input maps, of
        the solved maps.
    status : str
        The solver's status.
    info : mapping
        The joint solve's ``SynthesisResult.info`` (read-only).

    See Also
    --------
    two_blend_sls : returns one.
    slspy.sls.simulate_two_blend : runs the blended controller.

    Examples
    --------
    The reported state bound is the formula above on the solved maps:

    >>> import numpy as np
    >>> from slspy import LTISystem
    >>> from slspy.fir import fir_l1_norm
    >>> from slspy.sls import two_blend_sls
    >>> plant = LTISystem.from_plant(np.array([[0.9, 0.3], [0.3, 0.9]]), np.eye(2))
    >>> blend = two_blend_sls(plant, horizon=3, eta=(0.5, 1.0), noise_std=0.5, x_max=1.5)
    >>> bound = 0.5 * fir_l1_norm(blend.phi_x1) + 0.5 * fir_l1_norm(blend.phi_x2)  # B1 = I
    >>> bool(np.isclose(blend.x_bound, bound, rtol=1e-6)), bool(blend.x_bound <= 1.5 + 1e-6)
    (True, True)
    """

    phi_x1: np.ndarray
    phi_u1: np.ndarray
    phi_x2: np.ndarray
    phi_u2: np.ndarray
    objective_value: float
    covariance: np.ndarray
    eta: tuple[float, float]
    x_max: float
    u_max: float
    x_bound: float
    u_bound: float
    status: str
    info: Mapping[str, Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        for name in ("phi_x1", "phi_u1", "phi_x2", "phi_u2", "covariance"):
            object.__setattr__(self, name, readonly(np.array(getattr(self, name), dtype=float)))
        object.__setattr__(self, "info", MappingProxyType(dict(self.info)))
        if self.phi_x1.shape != self.phi_x2.shape or self.phi_u1.shape != self.phi_u2.shape:
            raise DimensionError("TwoBlendResult: both controllers must have the same shapes.")
        if not np.isfinite(self.objective_value):
            raise InvalidValueError(f"TwoBlendResult.objective_value must be finite; got {self.objective_value}.")

    @property
    def horizon(self) -> int:
        """``T``, the FIR horizon of both controllers."""
        return self.phi_x1.shape[0] - 1


def _check_plant(system: Any, what: str) -> LTISystem:
    if not isinstance(system, LTISystem):
        raise InvalidTypeError(f"{what}: system must be an slspy LTISystem; got {type(system).__name__}.")
    if not system.state_feedback:
        raise InvalidValueError(f"{what} is for state feedback; the system has an output-feedback C2.")
    return system


def two_blend_sls(
    system: Any,
    *,
    horizon: int,
    eta: Any,
    noise_std: float,
    x_max: float | None = None,
    u_max: float | None = None,
    locality: Locality | None = None,
    solver: str | None = None,
    solver_options: dict[str, Any] | None = None,
) -> TwoBlendResult:
    r"""Design the two closed loops of two-blend SLS jointly (see :mod:`slspy.synthesis.sls.two_blend`).

    The toolbox's ``two_blend_sls(sys, slsParams, satParams)`` with ``T_``,
    ``satParams.eta_``, ``noiseStd_``, ``xMax_``, ``uMax_`` and a locality
    constraint is ``two_blend_sls(plant, horizon=T_ - 1, eta=eta_, noise_std=noiseStd_,
    x_max=xMax_, u_max=uMax_, locality=Locality(d=..., comm_speed=...))``.

    Parameters
    ----------
    system : LTISystem
        A state-feedback plant; ``C1``, ``D12``, ``B1`` weigh the objective and ``B1`` the saturation norms.
    horizon : int
        ``T >= 1`` (``Phi_x[T+1] = 0``).
    eta : sequence of two floats
        The saturation levels ``0 < eta_1 < eta_2``.
    noise_std : float
        Standard deviation of the (truncated normal) disturbance entries, for :func:`blend_covariance`.
    x_max, u_max : float, optional
        Saturation limits on the state and the input (``None`` or ``inf``: no constraint).
    locality : Locality, optional
        Applied to both designs (on the plant's graph, or ``locality.graph``).
    solver, solver_options :
        Passed to :class:`~slspy.synthesis.sls.algorithm.SLS` (cvxpy path).

    Returns
    -------
    TwoBlendResult

    Raises
    ------
    InvalidTypeError
        ``system`` is not an ``LTISystem``, ``locality`` not a ``Locality``, a number is not a number.
    InvalidValueError
        ``eta`` not ordered, a limit not positive, an output-feedback plant.
    DimensionError
        ``eta`` is not two numbers.
    InfeasibleError
        The saturation limits cannot be met (for example ``x_max < eta_2``, as ``Phi_x[1] = I``).

    See Also
    --------
    TwoBlendResult : the result.
    blend_covariance : the moments of its objective.
    slspy.sls.simulate_two_blend : runs the design.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy import LTISystem
    >>> A = np.array([[0.9, 0.3, 0.0], [0.3, 0.9, 0.3], [0.0, 0.3, 0.9]])
    >>> plant = LTISystem.from_plant(A, np.eye(3))
    >>> blend = two_blend_sls(plant, horizon=4, eta=(0.5, 1.0), noise_std=0.5, x_max=1.2)
    >>> bool(blend.x_bound <= 1.2 + 1e-6)
    True
    """
    system = _check_plant(system, "two_blend_sls")
    horizon = as_count(horizon, "horizon", minimum=1)
    eta = _as_eta(eta)
    covariance = blend_covariance(noise_std, eta)
    x_max, u_max = _as_limit(x_max, "x_max"), _as_limit(u_max, "u_max")
    if locality is not None and not isinstance(locality, Locality):
        raise InvalidTypeError(
            f"locality must be a Locality(d=..., comm_speed=..., act_delay=...) or None; got "
            f"{type(locality).__name__}."
        )
    A, B2 = np.asarray(system.dense("A"), float), np.asarray(system.dense("B2"), float)
    C1, D12, B1 = (np.asarray(system.dense(k), float) for k in ("C1", "D12", "B1"))
    n, m = system.n_states, system.n_inputs
    doubled = LTISystem(A=la.block_diag(A, A), B1=np.eye(2 * n), B2=la.block_diag(B2, B2),
                        C1=np.vstack([np.eye(2 * n), np.zeros((2 * m, 2 * n))]),
                        D12=np.vstack([np.zeros((2 * n, 2 * m)), np.eye(2 * m)]))
    algorithm = SLS(horizon=horizon, solver=solver, solver_options=solver_options, method="cvxpy")
    algorithm.add(_BlendObjective(C1, D12, B1, covariance))
    # the two designs do not talk to each other: block-diagonal maps
    blocks_x = la.block_diag(np.ones((n, n)), np.ones((n, n))).astype(bool)
    blocks_u = la.block_diag(np.ones((m, n)), np.ones((m, n))).astype(bool)
    algorithm.add(SupportMask({"x": blocks_x, "u": blocks_u}))
    if locality is not None:
        graph = system.A if locality.graph is None else locality.graph
        graph = np.asarray(sp.csr_array(graph).toarray() != 0, dtype=float)
        algorithm.add(Locality(d=locality.d, comm_speed=locality.comm_speed, act_delay=locality.act_delay,
                               graph=la.block_diag(graph, graph)))
    if math.isfinite(x_max):
        algorithm.add(_BlendSaturation("x", B1, eta, x_max, n))
    if math.isfinite(u_max):
        algorithm.add(_BlendSaturation("u", B1, eta, u_max, m))
    result = algorithm.solve(doubled)
    px, pu = np.asarray(result.phi_x), np.asarray(result.phi_u)
    x1, x2 = px[:, :n, :n], px[:, n:, n:]
    u1, u2 = pu[:, :m, :n], pu[:, m:, n:]
    e1, e2 = eta
    return TwoBlendResult(
        phi_x1=x1, phi_u1=u1, phi_x2=x2, phi_u2=u2,
        objective_value=float(result.objective_value), covariance=covariance, eta=eta,
        x_max=x_max, u_max=u_max,
        x_bound=e1 * _row_sum_norm(x1, B1) + (e2 - e1) * _row_sum_norm(x2, B1),
        u_bound=e1 * _row_sum_norm(u1, B1) + (e2 - e1) * _row_sum_norm(u2, B1),
        status=str(result.status), info=dict(result.info),
    )
