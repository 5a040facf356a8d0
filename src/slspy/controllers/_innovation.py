r"""The innovation recursion shared by the SLS state-feedback and the IOP controllers (private).

Both controllers invert an FIR map ``M`` with an invertible leading
coefficient and apply another FIR map ``G`` to the result, ``u = G M^{-1} y``:

.. math::

    \delta[t] &= M_0^{-1} \Big( y[t] - \sum_{k=1}^{H} F[k]\, \delta[t-k] \Big), \\
    u[t] &= G[0]\, \delta[t] + \sum_{k=1}^{H} G[k]\, \delta[t-k],

with ``F[k] = M[k]`` and zero past. The SLS state-feedback controller has
``M_0 = I``, ``F[k] = Phi_x[k+1]``, ``G[k] = Phi_u[k+1]``; the IOP controller
``M_0 = X[0]``, ``F[k] = X[k]``, ``G[k] = Y[k]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy._validation import to_dense

__all__ = ["InnovationRecursion"]


class InnovationRecursion:
    """The state ``[delta[t-1]; ...; delta[t-H]]`` of the recursion and its step.

    Parameters
    ----------
    feedback : ndarray or scipy.sparse matrix, shape ``(p, H p)``
        ``[F[1], ..., F[H]]`` side by side (see :func:`slspy.fir.stack_taps`).
    output_now : ndarray or scipy.sparse matrix, shape ``(m, p)``
        ``G[0]``.
    output_past : ndarray or scipy.sparse matrix, shape ``(m, H p)``
        ``[G[1], ..., G[H]]`` side by side.
    m0_inverse : ndarray, shape ``(p, p)``, optional
        ``M_0^{-1}``; ``None`` means the identity (no product is formed).

    Sparse matrices stay sparse, so a step costs time proportional to their
    non-zeros.
    """

    def __init__(self, *, feedback: Any, output_now: Any, output_past: Any, m0_inverse: Any = None) -> None:
        self.feedback = feedback
        self.output_now = output_now
        self.output_past = output_past
        self.m0_inverse = m0_inverse
        self.n_inputs = output_now.shape[1]
        self.reset()

    def reset(self) -> None:
        self._past = np.zeros(self.feedback.shape[1])  # delta[t-1], ..., delta[t-H], newest first
        self._cache = None

    def innovation(self, y: np.ndarray) -> np.ndarray:
        """``delta[t]`` for the measurement ``y[t]``; no state change."""
        # output() and update() of one step see the same y and past: compute delta once
        cached = self._cache
        if cached is not None and cached[0] is self._past and np.array_equal(cached[1], y):
            return cached[2]
        residual = np.asarray(y, dtype=float) - self.feedback @ self._past
        delta = residual if self.m0_inverse is None else self.m0_inverse @ residual
        self._cache = (self._past, np.array(y, dtype=float, copy=True), delta)
        return delta

    def output(self, y: np.ndarray) -> np.ndarray:
        """``u[t]``; no state change."""
        return self.output_now @ self.innovation(y) + self.output_past @ self._past

    def update(self, y: np.ndarray) -> None:
        """Shift ``delta[t]`` into the past."""
        if self._past.size:
            self._past = np.concatenate([self.innovation(y), self._past[: -self.n_inputs]])

    @property
    def feedthrough(self) -> np.ndarray:
        """``G[0] M_0^{-1}``, dense."""
        g0 = to_dense(self.output_now)
        return g0 if self.m0_inverse is None else g0 @ self.m0_inverse

    def realization(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Dense ``(A, B, C, D)`` with state ``[delta[t-1]; ...; delta[t-H]]``, from ``y`` to ``u``."""
        p = self.n_inputs
        k = self._past.size
        feedback, output_past = to_dense(self.feedback), to_dense(self.output_past)
        D = self.feedthrough
        A = np.zeros((k, k))
        B = np.zeros((k, p))
        if k:
            A[:p] = -feedback if self.m0_inverse is None else -self.m0_inverse @ feedback
            A[p:, :-p] = np.eye(k - p)
            B[:p] = np.eye(p) if self.m0_inverse is None else self.m0_inverse
        return A, B, output_past - D @ feedback, D
