"""LQR and LQG: the classical baselines (and the references SLS is tested against)."""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from slspy._lazy import lazy_module
from slspy._validation import as_matrix
from slspy.controllers.linear import StateSpaceController, StaticController
from slspy.exceptions import DegenerateProblemWarning, InvalidValueError, NotSupportedError
from slspy.synthesis.base import SynthesisAlgorithm
from slspy.synthesis.result import SynthesisResult
from slspy.systems.lti import LTISystem

la = lazy_module("scipy.linalg")

__all__ = ["LQR", "LQG", "lqr_gain", "kalman_gain"]


def _dare(a, b, q, r, s, what: str) -> np.ndarray:
    try:
        with np.errstate(all="ignore"):  # weights near the float range overflow inside scipy: judged below
            P = la.solve_discrete_are(a, b, q, r, s=s)
        if not np.all(np.isfinite(P)):
            raise ValueError("the solution overflowed floating point; rescale the weights")
        return P
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise InvalidValueError(
            f"the {what} Riccati equation has no stabilizing solution ({exc}); check "
            "stabilizability/detectability and that the weight R (or noise covariance V) is positive definite."
        ) from None


def lqr_gain(A, B, Q, R, N=None) -> tuple[np.ndarray, np.ndarray]:
    """``(K, P)`` for ``u = K x`` minimizing ``sum x'Qx + u'Ru + 2 x'Nu``.

    ``P`` solves the DARE and ``K = -(R + B'PB)^{-1} (B'PA + N')``.
    """
    n, m = np.shape(B)
    N = np.zeros((n, m)) if N is None else N
    P = _dare(A, B, Q, R, N, "control")
    try:
        with np.errstate(all="ignore"):  # judged below, as in _dare
            K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + N.T)
    except np.linalg.LinAlgError:
        K = None
    if K is None or not np.all(np.isfinite(K)):
        raise InvalidValueError(
            "R + B'PB is singular or overflows for these weights, so the LQR gain is undefined; rescale the "
            "weights Q, R, N (or make R positive definite)."
        )
    return K, P


def kalman_gain(A, C, W, V, S=None) -> np.ndarray:
    """The predictor covariance ``Sigma`` for ``x+ = Ax + noise(W)``, ``y = Cx + noise(V)``, cross ``S``."""
    n, p = A.shape[0], C.shape[0]
    S = np.zeros((n, p)) if S is None else S
    return _dare(A.T, C.T, W, V, S, "filter")


def _weights(system: LTISystem, Q, R, N):
    d = system.dense
    n, m = system.n_states, system.n_inputs
    Q = d("C1").T @ d("C1") if Q is None else np.array(as_matrix(Q, "Q", shape=(n, n)))
    R = d("D12").T @ d("D12") if R is None else np.array(as_matrix(R, "R", shape=(m, m)))
    if N is None:
        N = d("C1").T @ d("D12")
    else:
        N = np.array(as_matrix(N, "N", shape=(n, m)))
    return Q, R, N


def _check_quadratic_form(blocks: tuple[np.ndarray, np.ndarray, np.ndarray], names: tuple[str, str, str],
                          what: str) -> None:
    """Refuse ``[[X, Z], [Z', Y]]`` (``blocks = (X, Y, Z)``) unless it is symmetric positive semidefinite.

    A weight or covariance that is not would make the H2 "cost" unbounded below
    or the "covariance" meaningless; scipy's Riccati solver would either fail
    with an unrelated message or return a solution of the wrong problem.
    """
    X, Y, Z = blocks
    x, y, z = names
    joint = np.block([[X, Z], [Z.T, Y]])
    if joint.size == 0:
        return
    scale = max(1.0, float(np.abs(joint).max()))
    # in units of the largest entry: weights near the float range (1e308) would overflow otherwise
    for name, M in ((x, X), (y, Y)):
        asym = float(np.abs(M / scale - M.T / scale).max(initial=0.0))
        if asym > 1e-10:
            raise InvalidValueError(
                f"{name} must be symmetric; got max |{name} - {name}'| = {asym * scale:.3g}. Pass "
                f"({name} + {name}') / 2 (the symmetric part is what the quadratic form uses)."
            )
    unit = joint / scale
    try:
        low = float(np.linalg.eigvalsh((unit + unit.T) / 2)[0])
    except np.linalg.LinAlgError:
        raise InvalidValueError(f"{what} [[{x}, {z}], [{z}', {y}]] has no computable eigenvalues; rescale "
                                f"{x}, {y} and {z}.") from None
    if low < -1e-10 * joint.shape[0]:
        low *= scale
        raise InvalidValueError(
            f"{what} [[{x}, {z}], [{z}', {y}]] must be positive semidefinite; its smallest eigenvalue is "
            f"{low:.3g}. Check the signs of {x} and {y}, and that {z} is small enough for them "
            f"({x} = F'F, {y} = H'H, {z} = F'H is always valid)."
        )


def _blind_reason(system: LTISystem, Q: np.ndarray, R: np.ndarray, N: np.ndarray, *, weights_given: bool,
                  noise_given: bool) -> str | None:
    """Why the H2 cost of :class:`LQR` / :class:`LQG` is the same for every controller on ``system``, or ``None``.

    The same cases as :func:`~slspy.synthesis.sls.objectives.blind_objective_reason`
    for SLS's H2: no disturbance ``w`` (``B1`` with 0 columns, or zero, and
    ``D21`` zero in output feedback, unless the noise covariances are given),
    or all-zero weights ``Q, R, N`` (no performance output ``z``, or
    ``C1 = 0`` and ``D12 = 0``, unless the weights are given).
    """
    d = system.dense
    if not (np.any(Q) or np.any(R) or np.any(N)):
        if weights_given:
            return "the weights Q, R and N are all zero"
        if system.n_regulated == 0:
            return "there are no performance outputs z (C1 has 0 rows), so Q = C1'C1, R = D12'D12 and N are 0"
        return "the performance output z does not depend on the state or the input (C1 = 0 and D12 = 0)"
    if noise_given:
        return None
    if system.n_disturbances == 0:
        return "there are no disturbances w (B1 has 0 columns)"
    if not np.any(d("B1")) and (system.state_feedback or not np.any(d("D21"))):
        return "the disturbance w enters nowhere (B1 = 0" + (")" if system.state_feedback else " and D21 = 0)")
    return None


def _warn_blind(algorithm: Any, reason: str | None) -> None:
    if reason is not None:
        warnings.warn(
            f"{algorithm!r}: the H2 cost is the same for every controller on this system: {reason}. The "
            "reported objective_value does not depend on the design; give the system disturbances and "
            "performance outputs (B1, C1, D12, and D21 in output feedback), or pass the weights Q, R "
            "(and W, V for LQG).",
            DegenerateProblemWarning,
            stacklevel=4,
        )


def _brief(value: Any) -> str:
    """A short description of a configured weight for a repr: the number, or the matrix's shape."""
    shape = np.shape(value)
    if shape == ():
        return repr(value)
    return f"<{'x'.join(str(k) for k in shape)} {type(value).__name__}>"


def _config_repr(obj: Any, names: tuple[str, ...]) -> str:
    given = ", ".join(f"{name}={_brief(getattr(obj, name))}" for name in names if getattr(obj, name) is not None)
    return f"{type(obj).__name__}({given})"


def _moved(name: str, algorithm: str, keys: str) -> AttributeError:
    return AttributeError(
        f"{algorithm} does not keep what a solve computed on the instance; use "
        f"{algorithm}().solve(system).values[{name!r}] (the result's values hold {keys})."
    )


class LQR(SynthesisAlgorithm):
    r"""Infinite-horizon LQR for state feedback: a static ``u[t] = K x[t]``.

    Minimizes :math:`\sum_t x'Qx + u'Ru + 2x'Nu`. Weights default to the
    system's regulated output: ``Q = C1'C1``, ``R = D12'D12``, ``N = C1'D12``.
    The controller is a :class:`~slspy.controllers.StaticController` with
    ``K = -(R + B2'PB2)^{-1}(B2'PA + N')`` (negative feedback is in ``K``) and
    ``P`` the stabilizing solution of the control DARE.

    :meth:`solve` returns a :class:`~slspy.SynthesisResult` whose
    ``objective_value`` is the optimal H2 cost

    .. math::

        J = \operatorname{trace}(B_1' P B_1) + \|D_{11}\|_F^2,

    which is :math:`\|T_{zw}\|_2^2` of the closed loop with the default
    weights (with other weights, the weighted cost plus the feed-through that
    no state feedback changes), and whose ``values`` hold ``"P"`` and ``"K"``.
    Nothing computed is stored on the instance. Subclasses override
    :meth:`weights` to change the weights. When that cost is the same for
    every controller (no disturbance ``w``: ``B1`` empty or zero; or all-zero
    weights: no performance output ``z``) :meth:`solve` warns
    :class:`~slspy.DegenerateProblemWarning`, as :class:`~slspy.sls.SLS` does for ``H2``.

    Parameters
    ----------
    Q, R, N : array_like, optional
        State, input and cross weights, ``(n_x, n_x)``, ``(n_u, n_u)``, ``(n_x, n_u)``.

    See Also
    --------
    LQG : the output-feedback counterpart.
    slspy.sls.SLS : the same optimum with FIR maps, and constraints on them.
    slspy.analysis.h2_norm : the cost of the realized loop.

    Examples
    --------
    >>> import slspy
    >>> result = slspy.LQR().solve(slspy.systems.chain())
    >>> round(result.objective_value, 4)  # trace(B1' P B1)
    10.6382
    >>> controller = slspy.LQR().synthesize(slspy.systems.chain())  # the same gain, the controller only
    """

    def __init__(self, *, Q: Any = None, R: Any = None, N: Any = None) -> None:
        self.Q, self.R, self.N = Q, R, N

    def __repr__(self) -> str:
        return _config_repr(self, ("Q", "R", "N"))

    @property
    def P(self) -> np.ndarray:
        """Removed: the Riccati solution is in ``solve(system).values["P"]``."""
        raise _moved("P", "LQR", "'P' and 'K'")

    def check_system(self, system) -> None:
        super().check_system(system)
        if not isinstance(system, LTISystem):
            raise NotSupportedError(f"LQR needs an LTISystem; got {type(system).__name__}.")
        if not system.state_feedback:
            raise NotSupportedError("LQR needs a state-feedback system (y = x); use LQG for output feedback.")

    def weights(self, system: LTISystem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Q, R, N)`` for ``system`` (a hook: override to change the weights)."""
        return _weights(system, self.Q, self.R, self.N)

    def solve(self, system: LTISystem) -> SynthesisResult:
        """Check ``system`` once, solve the DARE and return the :class:`~slspy.SynthesisResult`."""
        self.check_system(system)
        return self._solve_checked(system)

    def design(self, system: LTISystem) -> StaticController:
        """The controller of :meth:`solve` (``synthesize`` has already checked ``system``)."""
        return self._solve_checked(system).controller

    def _solve_checked(self, system: LTISystem) -> SynthesisResult:
        t0 = time.perf_counter()
        d = system.dense
        A, B1, B2, D11 = d("A"), d("B1"), d("B2"), d("D11")
        Q, R, N = self.weights(system)
        _check_quadratic_form((Q, R, N), ("Q", "R", "N"), "the weights")
        given = type(self).weights is not LQR.weights or any(w is not None for w in (self.Q, self.R, self.N))
        _warn_blind(self, _blind_reason(system, Q, R, N, weights_given=given, noise_given=False))
        t1 = time.perf_counter()
        K, P = lqr_gain(A, B2, Q, R, N)
        cost = np.trace(B1.T @ P @ B1) + np.sum(D11**2)
        controller = StaticController(K)
        t2 = time.perf_counter()
        if getattr(system, "dt", None) is not None:
            controller.sampling_time = float(system.dt)  # python-control conversions keep the plant's dt
        return SynthesisResult(
            status="optimal",
            objective_value=float(cost),
            controller=controller,
            maps={},
            build_time=t1 - t0,
            solve_time=t2 - t1,
            solver="scipy-dare",
            info={"path": "riccati-dare"},
            values={"P": P, "K": np.array(K)},
        )


class LQG(SynthesisAlgorithm):
    r"""H2-optimal (LQG) output feedback that uses the current measurement.

    A Kalman filter with the measurement update at time ``t`` plus the LQR gain:

    .. math::

        e[t] &= y[t] - D_{22} u[t] - C_2 \hat x[t|t-1], \quad M = C_2 \Sigma C_2' + V \\
        \hat x[t|t] &= \hat x[t|t-1] + \Sigma C_2' M^{-1} e[t], \quad
        \hat w[t|t] = D_{21}' M^{-1} e[t] \\
        u[t] &= F \hat x[t|t] + F_0 \hat w[t|t] \\
        \hat x[t+1|t] &= A \hat x[t|t] + B_2 u[t] + B_1 \hat w[t|t]

    with ``F`` the LQR gain, ``F0 = -(R + B2'PB2)^{-1}(B2'PB1 + D12'D11)`` the
    full-information feed-forward, and ``Sigma`` the predictor Riccati solution
    for ``W = B1 B1'``, ``V = D21 D21'``, ``S = B1 D21'`` (defaults; pass
    ``W, V, S`` to override). Weights default as in :class:`LQR`. ``F0``'s term
    vanishes when ``B1 D21' = 0`` and ``D11 = 0``. With ``W, V, S`` given, the
    design is that of a plant whose ``[B1; D21]`` has the covariance
    ``[[W, S], [S', V]]``: ``B1 w-hat`` is ``S M^{-1} e``, ``F0 w-hat`` is
    ``-R_P^{-1} (B2'PS + D12'D11 D21') M^{-1} e`` and ``trace(B1'PB1)`` below is
    ``trace(P W)``. The controller is a
    :class:`~slspy.controllers.StateSpaceController` from ``y`` to ``u``.

    :meth:`solve` returns a :class:`~slspy.SynthesisResult` whose
    ``objective_value`` is the optimal H2 cost, from the two Riccati solutions:

    .. math::

        J = \operatorname{trace}(B_1' P B_1) + \|D_{11}\|_F^2
            + \operatorname{trace}\big(R_P (F \Sigma F' - G M^{-1} G')\big),
        \quad R_P = R + B_2' P B_2, \quad G = F \Sigma C_2' + F_0 D_{21}',

    the full-information cost plus the price of estimating ``F x + F0 w``
    from the measurements. With the default weights and noise this is
    :math:`\|T_{zw}\|_2^2` of the closed loop (it does not depend on ``D22``,
    which the controller cancels); with overrides it is the cost the design
    assumes. ``values`` hold ``"P"``, ``"Sigma"``, the gains ``"F"``,
    ``"F0"`` and the Kalman gain ``"L" = Sigma C2' M^{-1}``. Nothing computed
    is stored on the instance. A cost that is the same for every controller
    (no ``w``, or ``B1 = 0`` and ``D21 = 0``, with the default noise; or
    all-zero weights) warns :class:`~slspy.DegenerateProblemWarning` first.

    Parameters
    ----------
    Q, R, N : array_like, optional
        Control weights, as in :class:`LQR`.
    W, V, S : array_like, optional
        Process, measurement and cross noise covariances, ``(n_x, n_x)``,
        ``(n_y, n_y)``, ``(n_x, n_y)``.

    See Also
    --------
    LQR : the state-feedback counterpart.
    slspy.sls.OutputFeedbackAchievability : the SLS output-feedback design.

    Examples
    --------
    >>> import numpy as np
    >>> import slspy
    >>> base, eye = slspy.systems.chain(4), np.eye(4)
    >>> plant = slspy.LTISystem(A=base.A, B1=np.hstack([eye, 0 * eye]), B2=eye, C1=np.vstack([eye, 0 * eye]),
    ...                         D12=np.vstack([0 * eye, eye]), C2=eye, D21=np.hstack([0 * eye, eye]))
    >>> result = slspy.LQG().solve(plant)
    >>> sorted(result.values)
    ['F', 'F0', 'L', 'P', 'Sigma']
    """

    def __init__(self, *, Q: Any = None, R: Any = None, N: Any = None, W: Any = None, V: Any = None, S: Any = None):
        self.Q, self.R, self.N, self.W, self.V, self.S = Q, R, N, W, V, S

    def __repr__(self) -> str:
        return _config_repr(self, ("Q", "R", "N", "W", "V", "S"))

    @property
    def P(self) -> np.ndarray:
        """Removed: the control Riccati solution is in ``solve(system).values["P"]``."""
        raise _moved("P", "LQG", "'P', 'Sigma', 'F', 'F0' and 'L'")

    @property
    def Sigma(self) -> np.ndarray:
        """Removed: the filter Riccati solution is in ``solve(system).values["Sigma"]``."""
        raise _moved("Sigma", "LQG", "'P', 'Sigma', 'F', 'F0' and 'L'")

    def check_system(self, system) -> None:
        super().check_system(system)
        if not isinstance(system, LTISystem):
            raise NotSupportedError(f"LQG needs an LTISystem; got {type(system).__name__}.")

    def solve(self, system: LTISystem) -> SynthesisResult:
        """Check ``system`` once, solve both DAREs and return the :class:`~slspy.SynthesisResult`."""
        self.check_system(system)
        return self._solve_checked(system)

    def design(self, system: LTISystem) -> StateSpaceController:
        """The controller of :meth:`solve` (``synthesize`` has already checked ``system``)."""
        return self._solve_checked(system).controller

    def _solve_checked(self, system: LTISystem) -> SynthesisResult:
        t0 = time.perf_counter()
        d = system.dense
        A, B1, B2, C2 = d("A"), d("B1"), d("B2"), d("C2")
        D11, D12, D21, D22 = d("D11"), d("D12"), d("D21"), d("D22")
        n, p = system.n_states, system.n_outputs
        Q, R, N = _weights(system, self.Q, self.R, self.N)
        W = B1 @ B1.T if self.W is None else np.array(as_matrix(self.W, "W", shape=(n, n)))
        V = D21 @ D21.T if self.V is None else np.array(as_matrix(self.V, "V", shape=(p, p)))
        S = B1 @ D21.T if self.S is None else np.array(as_matrix(self.S, "S", shape=(n, p)))
        _check_quadratic_form((Q, R, N), ("Q", "R", "N"), "the weights")
        _check_quadratic_form((W, V, S), ("W", "V", "S"), "the noise covariance")
        weights_given = any(w is not None for w in (self.Q, self.R, self.N))
        noise_given = any(w is not None for w in (self.W, self.V, self.S))
        _warn_blind(self, _blind_reason(system, Q, R, N, weights_given=weights_given, noise_given=noise_given))
        t1 = time.perf_counter()
        F, P = lqr_gain(A, B2, Q, R, N)
        RP = R + B2.T @ P @ B2
        F0 = -np.linalg.solve(RP, B2.T @ P @ B1 + D12.T @ D11)
        Sigma = kalman_gain(A, C2, W, V, S)
        M = C2 @ Sigma @ C2.T + V
        Minv = np.linalg.inv(M)
        L = Sigma @ C2.T @ Minv
        # What e tells about the disturbance, in the covariances the design assumes: B1 w-hat = S M^{-1} e and
        # F0 w-hat = -R_P^{-1} (B2'P S + D12'D11 D21') M^{-1} e (with the default S = B1 D21' these are
        # B1 D21' M^{-1} e and F0 D21' M^{-1} e); using B1 and D21 here ignored a given S.
        G = F @ L - np.linalg.solve(RP, B2.T @ P @ S + D12.T @ D11 @ D21.T) @ Minv
        J = A @ L + S @ Minv
        H = np.linalg.inv(np.eye(system.n_inputs) + G @ D22)
        Cu = H @ (F - G @ C2)
        Du = H @ G
        AK = A + B2 @ Cu - J @ (C2 + D22 @ Cu)
        BK = B2 @ Du + J @ (np.eye(p) - D22 @ Du)
        controller = StateSpaceController(A=AK, B=BK, C=Cu, D=Du)
        # G here is the docstring's G times M^{-1}, so the docstring's G M^{-1} G' is G M G'.
        estimation = np.trace(RP @ (F @ Sigma @ F.T - G @ M @ G.T))
        cost = np.trace(P @ W) + np.sum(D11**2) + estimation  # trace(B1'P B1) for the default W = B1 B1'
        t2 = time.perf_counter()
        if getattr(system, "dt", None) is not None:
            controller.sampling_time = float(system.dt)  # python-control conversions keep the plant's dt
        return SynthesisResult(
            status="optimal",
            objective_value=float(cost),
            controller=controller,
            maps={},
            build_time=t1 - t0,
            solve_time=t2 - t1,
            solver="scipy-dare",
            info={"path": "riccati-dare"},
            values={"P": P, "Sigma": Sigma, "F": F, "F0": F0, "L": L},
        )
