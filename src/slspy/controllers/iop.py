"""The time-domain realization of an IOP controller ``K = Y X^{-1}``."""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy._validation import as_fir
from slspy.controllers.base import ControllerModel
from slspy.controllers.linear import StateSpaceController
from slspy.exceptions import DimensionError, InvalidValueError

__all__ = ["IOPController"]


def _fir(array: Any, name: str) -> np.ndarray:
    return as_fir(array, name, min_taps=1)


class IOPController(ControllerModel):
    r"""The IOP controller ``u = K y`` with ``K = Y X^{-1}``, by recursion on the past.

    With FIR ``X`` (``L_X`` coefficients, ``X[0]`` invertible) and ``Y``
    (``T + 1`` coefficients), ``beta = X^{-1} y`` and ``u = Y beta``:

    .. math::

        \beta[t] &= X[0]^{-1} \Big( y[t] - \sum_{k=1}^{L_X - 1} X[k]\, \beta[t-k] \Big), \\
        u[t] &= \sum_{k=0}^{T} Y[k]\, \beta[t-k],

    with zero past. In closed loop with the plant ``G`` the design used,
    ``X = I + G Y`` makes ``beta[t] = y[t] - (G u)[t]``: the disturbance at
    the plant's output, recovered from past measurements and controls.

    Parameters
    ----------
    X : array_like, shape ``(L_X, n_measurements, n_measurements)``
    Y : array_like, shape ``(T + 1, n_controls, n_measurements)``

    Attributes ``X`` and ``Y`` are read-only; the state is
    ``[beta[t-1]; ...; beta[t-H]]`` with ``H = max(T, L_X - 1)``.
    """

    def __init__(self, *, X: Any, Y: Any) -> None:
        self.X = _fir(X, "X")
        self.Y = _fir(Y, "Y")
        p = self.X.shape[1]
        if self.X.shape[2] != p or self.Y.shape[2] != p:
            raise DimensionError(
                f"X must be (L, p, p) and Y (T+1, m, p) with the same p; got {self.X.shape} and {self.Y.shape}."
            )
        self.n_measurements, self.n_controls = p, self.Y.shape[1]
        self.horizon = self.Y.shape[0] - 1
        try:
            self._x0i = np.linalg.inv(self.X[0])
        except np.linalg.LinAlgError:
            raise InvalidValueError("X[0] is singular: the IOP controller Y X^{-1} is not causal.") from None
        self._depth = max(self.horizon, self.X.shape[0] - 1)
        H = self._depth
        xs = np.zeros((H, p, p))
        xs[: self.X.shape[0] - 1] = self.X[1:]
        ys = np.zeros((H, self.n_controls, p))
        ys[: self.horizon] = self.Y[1:]
        self._hx = np.concatenate(list(xs), axis=1) if H else np.zeros((p, 0))
        self._hy = np.concatenate(list(ys), axis=1) if H else np.zeros((self.n_controls, 0))
        self.reset()

    def reset(self) -> None:
        self._past = np.zeros(self._depth * self.n_measurements)  # beta[t-1], ..., beta[t-H]

    def _beta(self, y: np.ndarray) -> np.ndarray:
        return self._x0i @ (np.asarray(y, dtype=float) - self._hx @ self._past)

    def output(self, y: np.ndarray) -> np.ndarray:
        return self.Y[0] @ self._beta(y) + self._hy @ self._past

    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        if self._past.size:
            p = self.n_measurements
            self._past = np.concatenate([self._beta(y), self._past[:-p]])

    @property
    def feedthrough(self) -> np.ndarray:
        return self.Y[0] @ self._x0i

    def to_statespace(self) -> StateSpaceController:
        """The realization with state ``[beta[t-1]; ...; beta[t-H]]``."""
        p, H = self.n_measurements, self._depth
        k = H * p
        A = np.zeros((k, k))
        B = np.zeros((k, p))
        if k:
            A[:p] = -self._x0i @ self._hx
            A[p:, :-p] = np.eye(k - p)
            B[:p] = self._x0i
        C = self._hy - self.Y[0] @ self._x0i @ self._hx
        return StateSpaceController(A=A, B=B, C=C, D=self.Y[0] @ self._x0i)
