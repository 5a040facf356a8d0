r"""Closed-loop statistics of an *implemented* state-feedback SLS controller.

A state-feedback SLS controller is implemented from FIR maps
:math:`(R, M)` (here ``phi_x``, ``phi_u``, with :math:`R[1] = I`) as

.. math::

    \hat w[t] = x[t+1] - \sum_{\tau \ge 2} R[\tau]\, \hat w[t+1-\tau], \qquad
    u[t] = \sum_{\tau \ge 1} M[\tau]\, \hat w[t-\tau].

When the maps satisfy the achievability equation exactly, the closed loop
is :math:`(R, M)` itself. Approximate ("virtually localized") and refined
designs satisfy it only up to the residual

.. math::

    \Delta[k] = R[k+1] - A R[k] - B_2 M[k], \qquad k = 1..T \quad (R[T+1] = 0),

i.e. :math:`[zI - A,\ -B_2] [R; M] = I + \Delta(z)`, and the implemented loop is
:math:`\hat w = (I + \Delta)^{-1} B_1 w`, :math:`x = R \hat w`, :math:`u = M \hat w`.
It is internally stable exactly when every pole of :math:`(I + \Delta(z))^{-1}`,
the eigenvalues of the block companion matrix of :math:`\Delta`, lies in the
open unit disc (Li & Ho, arXiv 2006.05040, the "internal stability radius").

:func:`implementation_statistics` reports that radius, the H2 cost of the
implemented loop (simulated from an impulse in every disturbance channel),
and the l1 norm of the controller's maps, the three columns of the MATLAB SLS
toolbox's ``get_ctrller_stats``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slspy._validation import as_count, as_real, readonly
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError, StabilityWarning
from slspy.fir import as_fir, fir_l1_norm
from slspy.systems.lti import LTISystem

__all__ = [
    "ImplementationStatistics",
    "implementation_residual",
    "internal_stability_matrix",
    "internal_stability_radius",
    "implemented_closed_loop",
    "implementation_statistics",
]


def _state_feedback_matrices(system: Any) -> dict[str, np.ndarray]:
    if not isinstance(system, LTISystem):
        raise InvalidTypeError(f"system must be an slspy LTISystem; got {type(system).__name__}.")
    if not system.state_feedback:
        raise InvalidValueError(
            "the implementation statistics are defined for state feedback (y = x); got an output-feedback "
            "system. Build the plant with LTISystem(..., state_feedback=True) or without C2, D21, D22."
        )
    return {k: np.asarray(system.dense(k), dtype=float) for k in ("A", "B1", "B2", "C1", "D11", "D12")}


def _maps(system: Any, phi_x: Any, phi_u: Any) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    mats = _state_feedback_matrices(system)
    n, m = mats["B2"].shape
    px = as_fir(np.asarray(phi_x, dtype=float) if hasattr(phi_x, "toarray") else phi_x, "phi_x", min_taps=2)
    pu = as_fir(np.asarray(phi_u, dtype=float) if hasattr(phi_u, "toarray") else phi_u, "phi_u", min_taps=2)
    if px.shape[1:] != (n, n):
        raise DimensionError(f"phi_x must have shape (T+1, {n}, {n}) for this {n}-state system; got {px.shape}.")
    if pu.shape != (px.shape[0], m, n):
        raise DimensionError(
            f"phi_u must have shape ({px.shape[0]}, {m}, {n}) (the taps of phi_x, {m} inputs, {n} states); "
            f"got {pu.shape}."
        )
    scale = max(1.0, float(np.max(np.abs(px))), float(np.max(np.abs(pu))))
    if np.max(np.abs(px[0])) > 0 or np.max(np.abs(pu[0])) > 0:
        raise InvalidValueError(
            "phi_x[0] and phi_u[0] must be zero (state-feedback maps are strictly proper; index tau is the "
            "coefficient of z^-tau). Prepend a zero tap if your maps start at tau = 1."
        )
    if np.max(np.abs(px[1] - np.eye(n))) > 1e-8 * scale:
        raise InvalidValueError(
            "phi_x[1] must be the identity (the controller is implemented with R[1] = I); got a deviation of "
            f"{np.max(np.abs(px[1] - np.eye(n))):.3g}. Normalize the maps or check the tap index convention."
        )
    return mats, px, pu


def implementation_residual(system: Any, phi_x: Any, phi_u: Any, *, rounding: bool = True) -> np.ndarray:
    r"""The achievability residual :math:`\Delta` of maps implemented as an SLS controller.

    .. math:: \Delta[k] = \Phi_x[k+1] - A\,\Phi_x[k] - B_2\,\Phi_u[k], \quad k = 1..T, \quad \Phi_x[T+1] = 0.

    Parameters
    ----------
    system : LTISystem
        A state-feedback plant.
    phi_x, phi_u : array_like, shape ``(T+1, n, n)`` and ``(T+1, m, n)``
        The maps, ``phi_x[0] = phi_u[0] = 0`` and ``phi_x[1] = I``; they need
        not satisfy the achievability equation.
    rounding : bool, default True
        Set to zero the entries of :math:`\Delta` below the rounding error of
        its evaluation, ``(n + m + 2) eps`` times the largest entry of
        ``|Phi_x[k+1]|``, ``|A| |Phi_x[k]|`` and ``|B2| |Phi_u[k]|`` over all
        ``k``: they cannot be told apart from zero at the precision of the
        maps, and the stability radius reacts to them as ``eps**(1/T)``.

    Returns
    -------
    numpy.ndarray, shape ``(T+1, n, n)``
        ``delta[0] = 0`` (the equation ``Phi_x[1] = I`` holds) and ``delta[k]`` for ``k = 1..T``.

    See Also
    --------
    internal_stability_radius : whether the residual keeps the loop stable.
    implemented_closed_loop : the loop it produces.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy import LTISystem
    >>> plant = LTISystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0], [0.0]], D12=[[0.0], [1.0]])
    >>> phi_x = np.array([[[0.0]], [[1.0]]])
    >>> phi_u = np.array([[[0.0]], [[-0.25]]])   # M[1] = -A would be exact
    >>> float(implementation_residual(plant, phi_x, phi_u)[1, 0, 0])
    -0.25
    """
    mats, px, pu = _maps(system, phi_x, phi_u)
    A, B2 = mats["A"], mats["B2"]
    nxt = np.concatenate([px[1:], np.zeros_like(px[:1])])
    ax = np.einsum("ij,tjk->tik", A, px)
    bu = np.einsum("ij,tjk->tik", B2, pu)
    delta = nxt - ax - bu
    if rounding:
        n, m = B2.shape
        terms = (np.abs(nxt), np.einsum("ij,tjk->tik", np.abs(A), np.abs(px)),
                 np.einsum("ij,tjk->tik", np.abs(B2), np.abs(pu)))
        bound = (n + m + 2) * np.finfo(float).eps * max(float(np.max(t)) for t in terms)
        delta[np.abs(delta) <= bound] = 0.0
    delta[0] = 0.0
    return delta


def internal_stability_matrix(delta: Any) -> np.ndarray:
    r"""The block companion matrix whose eigenvalues are the poles of :math:`(I + \Delta(z))^{-1}`.

    For :math:`\Delta(z) = \sum_{k=1}^{T} \Delta[k] z^{-k}`, the ``(nT, nT)`` matrix
    with identities on the block super-diagonal and last block row
    :math:`[-\Delta[T], -\Delta[T-1], \ldots, -\Delta[1]]`: its characteristic
    polynomial is :math:`\det(z^T I + z^{T-1}\Delta[1] + \cdots + \Delta[T])`.

    Parameters
    ----------
    delta : array_like, shape ``(T+1, n, n)``
        The residual with ``delta[0]`` ignored (as from :func:`implementation_residual`).

    Returns
    -------
    numpy.ndarray, shape ``(n T, n T)``

    See Also
    --------
    internal_stability_radius : its spectral radius.
    implementation_residual : the residual it is built from.

    Examples
    --------
    >>> import numpy as np
    >>> internal_stability_matrix(np.array([[[0.0]], [[0.5]], [[0.0]]])).tolist()
    [[0.0, 1.0], [-0.0, -0.5]]
    """
    d = as_fir(delta, "delta", min_taps=2)
    if d.shape[1] != d.shape[2]:
        raise DimensionError(f"delta must have square taps (T+1, n, n); got {d.shape}.")
    T, n = d.shape[0] - 1, d.shape[1]
    C = np.zeros((n * T, n * T))
    for i in range(T - 1):
        C[i * n:(i + 1) * n, (i + 1) * n:(i + 2) * n] = np.eye(n)
    for i in range(T):
        C[(T - 1) * n:, i * n:(i + 1) * n] = -d[T - i]
    return C


def internal_stability_radius(system: Any, phi_x: Any, phi_u: Any, *, rounding: bool = True) -> float:
    r"""The internal stability radius of maps implemented as an SLS controller (Li & Ho).

    The spectral radius of :func:`internal_stability_matrix` of the residual
    :func:`implementation_residual`: the implemented controller is internally
    stable exactly when it is below one. It is ``0`` for maps that satisfy the
    achievability equation exactly.

    Parameters
    ----------
    system : LTISystem
    phi_x, phi_u : array_like
        As in :func:`implementation_residual`.
    rounding : bool, default True
        As in :func:`implementation_residual`.

    Returns
    -------
    float

    See Also
    --------
    internal_stability_matrix : the matrix whose spectral radius it is.
    ApproximateAchievability : designs with a residual to check.

    Notes
    -----
    The radius is a root of a polynomial of degree ``nT``: a residual of size
    ``eps`` (a solver's tolerance) moves it to about ``eps**(1/T)``, so a design
    solved to ``1e-10`` with ``T = 20`` has a radius near 0.3. That is the true
    radius of those maps, not an error of the eigenvalue solver, but the modes
    are excited only at the size of the residual.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy import LTISystem
    >>> plant = LTISystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0], [0.0]], D12=[[0.0], [1.0]])
    >>> internal_stability_radius(plant, np.array([[[0.0]], [[1.0]]]), np.array([[[0.0]], [[-0.5]]]))
    0.0
    """
    return _spectral_radius(implementation_residual(system, phi_x, phi_u, rounding=rounding))


def _spectral_radius(delta: np.ndarray) -> float:
    # an exactly zero residual gives a nilpotent companion matrix: its radius is 0, no eigensolver needed
    if not np.any(delta):
        return 0.0
    return float(np.max(np.abs(np.linalg.eigvals(internal_stability_matrix(delta)))))


def implemented_closed_loop(system: Any, phi_x: Any, phi_u: Any, *, steps: int = 200) -> tuple[np.ndarray, np.ndarray]:
    r"""Closed-loop maps from ``w`` to ``x`` and ``u`` of the implemented controller, by simulation.

    An impulse in every disturbance channel at ``t = 0``, propagated through the
    plant and the controller's own equations (``\hat w = (I + \Delta)^{-1} B_1 w``,
    :math:`x = \Phi_x \hat w`, :math:`u = \Phi_u \hat w`), for ``steps`` steps.
    For maps that satisfy the achievability equation this returns them
    (zero-padded).

    Parameters
    ----------
    system : LTISystem
    phi_x, phi_u : array_like
        As in :func:`implementation_residual`.
    steps : int, default 200
        Simulated steps (the toolbox's ``tTotal``); the maps returned have
        ``steps + 1`` taps.

    Returns
    -------
    x_map, u_map : numpy.ndarray
        Shapes ``(steps+1, n, n_w)`` and ``(steps+1, m, n_w)``; entry ``[t]`` is the
        state and input at time ``t`` for a unit impulse ``w[0]`` in each channel.

    See Also
    --------
    implementation_residual : the residual that makes it differ from the designed maps.
    implementation_statistics : its cost and norms.

    Examples
    --------
    >>> from slspy import LTISystem
    >>> plant = LTISystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0], [0.0]], D12=[[0.0], [1.0]])
    >>> x_map, u_map = implemented_closed_loop(plant, [[[0.0]], [[1.0]]], [[[0.0]], [[-0.25]]], steps=3)
    >>> x_map[:, 0, 0].tolist()
    [0.0, 1.0, 0.25, 0.0625]
    """
    steps = as_count(steps, "steps", minimum=1)
    mats, px, pu = _maps(system, phi_x, phi_u)
    delta = implementation_residual(system, px, pu, rounding=False)
    B1 = mats["B1"]
    T = px.shape[0] - 1
    n, nw = B1.shape
    # what[s] is the controller's estimate of B1 w[s]; (I + Delta) what = B1 w, so what[0] = B1, and
    # what[s] = -sum_k Delta[k] what[s-k] afterwards.
    what = np.zeros((steps + 1, n, nw))
    what[0] = B1
    x_map = np.zeros((steps + 1, n, nw))
    u_map = np.zeros((steps + 1, pu.shape[1], nw))
    for t in range(1, steps + 1):
        k = np.arange(1, min(t, T) + 1)
        with np.errstate(over="ignore", invalid="ignore"):
            x_map[t] = np.einsum("kij,kjl->il", px[k], what[t - k])
            u_map[t] = np.einsum("kij,kjl->il", pu[k], what[t - k])
            what[t] = -np.einsum("kij,kjl->il", delta[k], what[t - k])
        if not (np.all(np.isfinite(what[t])) and np.all(np.isfinite(x_map[t])) and np.all(np.isfinite(u_map[t]))):
            raise InvalidValueError(
                f"the implemented closed loop overflowed at step {t} of {steps} (it is unstable): use fewer steps "
                "or check internal_stability_radius."
            )
    return x_map, u_map


@dataclass(frozen=True)
class ImplementationStatistics:
    r"""Statistics of an implemented state-feedback SLS controller (:func:`implementation_statistics`).

    Attributes
    ----------
    stability_radius : float
        Spectral radius of the block companion matrix of :math:`\Delta`
        (:func:`internal_stability_radius`); the implementation is internally
        stable exactly when it is below one.
    h2_cost : float
        Simulated closed-loop cost :math:`\sum_{t=0}^{N} \|C_1 x_t + D_{11} w_t + D_{12} u_t\|_F^2`
        of the implementation for an impulse in every disturbance channel
        (the squared H2 norm, slspy's ``H2()`` convention).
    l1_norm : float
        The l1 norm of the controller's maps: the largest absolute row sum of
        :math:`[\Phi_x; \Phi_u]` over all taps.
    delta : numpy.ndarray, shape ``(T+1, n, n)``
        The residual (:func:`implementation_residual`).
    steps : int
        The simulated steps ``N``.
    tail_fraction : float
        Share of ``h2_cost`` contributed by the last tenth of the simulated steps
        (small when the simulation has converged).

    See Also
    --------
    implementation_statistics : returns one.
    internal_stability_radius : its first number.

    Examples
    --------
    A deadbeat design implemented exactly, with its cost in closed form:

    >>> from slspy import LTISystem
    >>> from slspy.sls import implementation_statistics
    >>> plant = LTISystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0], [0.0]], D12=[[0.0], [1.0]])
    >>> stats = implementation_statistics(plant, [[[0.0]], [[1.0]]], [[[0.0]], [[-0.5]]])
    >>> stats.h2_cost == 1.0 + 0.5 ** 2, stats.stability_radius  # deadbeat: x(1) = w(0), u(1) = -0.5 w(0)
    (True, 0.0)
    """

    stability_radius: float
    h2_cost: float
    l1_norm: float
    delta: np.ndarray = field(repr=False)
    steps: int
    tail_fraction: float

    def __post_init__(self) -> None:
        for name in ("stability_radius", "h2_cost", "l1_norm", "tail_fraction"):
            as_real(getattr(self, name), name, minimum=0.0)
        object.__setattr__(self, "delta", readonly(np.array(self.delta, dtype=float)))

    def as_dict(self) -> dict[str, float]:
        """``{"stability_radius", "h2_cost", "l1_norm"}`` as plain floats (for JSON)."""
        return {"stability_radius": self.stability_radius, "h2_cost": self.h2_cost, "l1_norm": self.l1_norm}


def implementation_statistics(
    system: Any, phi_x: Any, phi_u: Any, *, steps: int = 200, rounding: bool = True
) -> ImplementationStatistics:
    r"""Stability radius, simulated H2 cost and l1 norm of maps implemented as an SLS controller.

    Parameters
    ----------
    system : LTISystem
        A state-feedback plant; its ``B1`` defines the impulses and
        ``C1, D11, D12`` the cost.
    phi_x, phi_u : array_like, shape ``(T+1, n, n)`` and ``(T+1, m, n)``
        The maps used as the controller (``phi_x[1] = I``); for example
        ``result.phi_x, result.phi_u`` of an approximate design or of
        :func:`~slspy.synthesis.sls.refinement.refine_controller`.
    steps : int, default 200
        Simulated steps for the cost.
    rounding : bool, default True
        Passed to :func:`implementation_residual` for the radius.

    Returns
    -------
    ImplementationStatistics

    Warns
    -----
    StabilityWarning
        When the stability radius is at least one: the simulated cost then
        grows with ``steps`` and is not the cost of a stable loop.

    See Also
    --------
    ImplementationStatistics : the result.
    implemented_closed_loop : the simulated loop.

    Examples
    --------
    >>> from slspy import LTISystem
    >>> plant = LTISystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0], [0.0]], D12=[[0.0], [1.0]])
    >>> stats = implementation_statistics(plant, [[[0.0]], [[1.0]]], [[[0.0]], [[-0.5]]])
    >>> stats.stability_radius, stats.h2_cost, stats.l1_norm
    (0.0, 1.25, 1.0)
    """
    mats, px, pu = _maps(system, phi_x, phi_u)
    steps = as_count(steps, "steps", minimum=1)
    delta = implementation_residual(system, px, pu, rounding=rounding)
    radius = _spectral_radius(delta)
    if radius >= 1.0:
        warnings.warn(
            f"the implemented controller is internally unstable (stability radius {radius:.4g} >= 1): the "
            f"simulated cost over {steps} steps grows with the number of steps.",
            StabilityWarning,
            stacklevel=2,
        )
    x_map, u_map = implemented_closed_loop(system, px, pu, steps=steps)
    z = np.einsum("ij,tjk->tik", mats["C1"], x_map) + np.einsum("ij,tjk->tik", mats["D12"], u_map)
    z[0] += mats["D11"]
    energy = np.sum(z * z, axis=(1, 2))
    cost = float(np.sum(energy))
    tail = float(np.sum(energy[steps - steps // 10:]) / cost) if cost > 0 else 0.0
    l1 = fir_l1_norm(np.concatenate([px, pu], axis=1))
    return ImplementationStatistics(
        stability_radius=radius, h2_cost=cost, l1_norm=l1, delta=delta, steps=steps, tail_fraction=tail
    )
