"""The time-domain realization of an IOP controller ``K = Y X^{-1}``."""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy._io.registry import register_controller
from slspy._validation import as_step_vector
from slspy.controllers._innovation import InnovationRecursion
from slspy.controllers.base import ControllerModel
from slspy.controllers.linear import StateSpaceController, recursion_statespace
from slspy.exceptions import DimensionError, InvalidValueError
from slspy.fir import as_fir, stack_taps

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

    _readonly_attributes = ("X", "Y")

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
            x0i = np.linalg.inv(self.X[0])
        except np.linalg.LinAlgError:
            raise InvalidValueError("X[0] is singular: the IOP controller Y X^{-1} is not causal.") from None
        # Y[1..] and X[1..] may have different lengths: both are zero-padded to the deeper one.
        H = max(self.horizon, self.X.shape[0] - 1)
        self._recursion = InnovationRecursion(
            feedback=stack_taps(self.X, 1, H + 1),
            output_now=self.Y[0],
            output_past=stack_taps(self.Y, 1, H + 1),
            m0_inverse=x0i,
        )

    def _init_arguments(self) -> dict[str, Any]:
        return {"X": self.X, "Y": self.Y}

    def reset(self) -> None:
        self._recursion.reset()

    def output(self, y: np.ndarray) -> np.ndarray:
        return self._recursion.output(as_step_vector(y, "y", self.n_measurements))

    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        self._recursion.update(as_step_vector(y, "y", self.n_measurements))

    @property
    def feedthrough(self) -> np.ndarray:
        return self._recursion.feedthrough

    def to_statespace(
        self, *, max_bytes: float | None = None, order: int | None = None, tol: float | None = None
    ) -> StateSpaceController:
        """The realization with state ``[beta[t-1]; ...; beta[t-H]]`` (dense, ``H p`` states).

        Its poles are the zeros of ``det(X(z))`` (see
        :meth:`ControllerModel.to_statespace`); ``order`` / ``tol`` return its
        balanced truncation instead. For a python-control ``StateSpace`` use
        :meth:`to_control`. Above ``max_bytes`` (default: the memory available
        now) it raises :class:`~slspy.ResourceLimitError` before allocating.
        """
        return recursion_statespace(self, self._recursion, max_bytes=max_bytes, order=order, tol=tol)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(p={self.n_measurements}, m={self.n_controls}, T={self.horizon}, "
            f"taps_X={self.X.shape[0]})"
        )


register_controller(IOPController)
