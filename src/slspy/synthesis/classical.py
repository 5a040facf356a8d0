"""LQR and LQG: the classical baselines (and the references SLS is tested against)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg as la

from slspy._validation import as_matrix
from slspy.controllers.linear import StateSpaceController, StaticController
from slspy.exceptions import InvalidValueError, NotSupportedError
from slspy.synthesis.base import SynthesisAlgorithm
from slspy.systems.lti import LTISystem

__all__ = ["LQR", "LQG", "lqr_gain", "kalman_gain"]


def _dare(a, b, q, r, s, what: str) -> np.ndarray:
    try:
        return la.solve_discrete_are(a, b, q, r, s=s)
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
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + N.T)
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


class LQR(SynthesisAlgorithm):
    r"""Infinite-horizon LQR for state feedback: a static ``u[t] = K x[t]``.

    Minimizes :math:`\sum_t x'Qx + u'Ru + 2x'Nu`. Weights default to the
    system's regulated output: ``Q = C1'C1``, ``R = D12'D12``, ``N = C1'D12``.
    The returned :class:`~slspy.controllers.StaticController` holds
    ``K = -(R + B2'PB2)^{-1}(B2'PA + N')`` (negative feedback is in ``K``);
    ``P`` (the DARE solution) is kept as :attr:`P` after :meth:`synthesize`.
    """

    def __init__(self, *, Q: Any = None, R: Any = None, N: Any = None) -> None:
        self.Q, self.R, self.N = Q, R, N
        self.P: np.ndarray | None = None

    def check_system(self, system) -> None:
        super().check_system(system)
        if not isinstance(system, LTISystem):
            raise NotSupportedError(f"LQR needs an LTISystem; got {type(system).__name__}.")
        if not system.state_feedback:
            raise NotSupportedError("LQR needs a state-feedback system (y = x); use LQG for output feedback.")

    def weights(self, system: LTISystem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Q, R, N)`` for ``system`` (a hook: override to change the weights)."""
        return _weights(system, self.Q, self.R, self.N)

    def design(self, system: LTISystem) -> StaticController:
        Q, R, N = self.weights(system)
        K, self.P = lqr_gain(system.dense("A"), system.dense("B2"), Q, R, N)
        return StaticController(K)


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
    vanishes when ``B1 D21' = 0`` and ``D11 = 0``. The result is a
    :class:`~slspy.controllers.StateSpaceController` from ``y`` to ``u``.
    """

    def __init__(self, *, Q: Any = None, R: Any = None, N: Any = None, W: Any = None, V: Any = None, S: Any = None):
        self.Q, self.R, self.N, self.W, self.V, self.S = Q, R, N, W, V, S

    def check_system(self, system) -> None:
        super().check_system(system)
        if not isinstance(system, LTISystem):
            raise NotSupportedError(f"LQG needs an LTISystem; got {type(system).__name__}.")

    def design(self, system: LTISystem) -> StateSpaceController:
        d = system.dense
        A, B1, B2, C2 = d("A"), d("B1"), d("B2"), d("C2")
        D11, D12, D21, D22 = d("D11"), d("D12"), d("D21"), d("D22")
        n, p = system.n_states, system.n_outputs
        Q, R, N = _weights(system, self.Q, self.R, self.N)
        F, P = lqr_gain(A, B2, Q, R, N)
        F0 = -np.linalg.solve(R + B2.T @ P @ B2, B2.T @ P @ B1 + D12.T @ D11)
        W = B1 @ B1.T if self.W is None else np.array(as_matrix(self.W, "W", shape=(n, n)))
        V = D21 @ D21.T if self.V is None else np.array(as_matrix(self.V, "V", shape=(p, p)))
        S = B1 @ D21.T if self.S is None else np.array(as_matrix(self.S, "S", shape=(n, p)))
        Sigma = kalman_gain(A, C2, W, V, S)
        M = C2 @ Sigma @ C2.T + V
        Minv = np.linalg.inv(M)
        L = Sigma @ C2.T @ Minv
        Wg = D21.T @ Minv  # w-hat = Wg e
        G = F @ L + F0 @ Wg
        J = A @ L + B1 @ Wg
        H = np.linalg.inv(np.eye(system.n_inputs) + G @ D22)
        Cu = H @ (F - G @ C2)
        Du = H @ G
        AK = A + B2 @ Cu - J @ (C2 + D22 @ Cu)
        BK = B2 @ Du + J @ (np.eye(p) - D22 @ Du)
        self.P, self.Sigma = P, Sigma
        return StateSpaceController(A=AK, B=BK, C=Cu, D=Du)
