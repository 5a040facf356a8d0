"""Static-gain and state-space controllers."""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy._io.registry import register_controller
from slspy._validation import as_matrix, as_positive_float, as_step_vector, readonly
from slspy.controllers.base import ControllerModel, _check_realization_memory
from slspy.controllers.reduction import (
    BalancedTruncation,
    balanced_truncation,
    check_order_arguments,
    check_reduction_memory,
)
from slspy.exceptions import DimensionError
from slspy.fir import markov_parameters

__all__ = ["StaticController", "StateSpaceController"]


class StaticController(ControllerModel):
    """The static gain ``u[t] = K y[t]`` (no internal state).

    ``LQR`` returns one with ``K = -(R + B2' P B2)^{-1} (B2' P A + N')``, so the
    sign of the feedback is inside ``K``.

    See Also
    --------
    StateSpaceController : a controller with internal state.
    slspy.synthesis.LQR : returns one.

    Examples
    --------
    >>> import numpy as np
    >>> import slspy
    >>> controller = slspy.StaticController([[1.0, -0.5]])
    >>> controller.output(np.array([2.0, 2.0])).tolist()
    [1.0]
    """

    _readonly_attributes = ("K",)

    def __init__(self, K: Any) -> None:
        self.K = as_matrix(K, "K")
        self.n_controls, self.n_measurements = self.K.shape

    def _init_arguments(self) -> dict[str, Any]:
        return {"K": self.K}

    def reset(self) -> None:
        pass

    def output(self, y: np.ndarray) -> np.ndarray:
        return self.K @ as_step_vector(y, "y", self.n_measurements)

    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        as_step_vector(y, "y", self.n_measurements)

    @property
    def feedthrough(self) -> np.ndarray:
        return self.K

    def to_statespace(
        self, *, max_bytes: float | None = None, order: int | None = None, tol: float | None = None
    ) -> StateSpaceController:
        """The realization with no state and ``D = K`` (keeping :attr:`sampling_time`).

        ``order`` (only 0) and ``tol`` are accepted for uniformity with the
        dynamic controllers (see :meth:`ControllerModel.to_statespace`); there is
        nothing to reduce and the bound is 0.
        """
        return export_statespace(self, n_states=0, build=lambda: StateSpaceController(
            A=np.zeros((0, 0)), B=np.zeros((0, self.n_measurements)), C=np.zeros((self.n_controls, 0)), D=self.K
        ), order=order, tol=tol, max_bytes=max_bytes)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(n_measurements={self.n_measurements}, n_controls={self.n_controls})"


class StateSpaceController(ControllerModel):
    r"""A linear controller in state-space form.

    .. math::

        \xi[t+1] = A \xi[t] + B y[t], \qquad u[t] = C \xi[t] + D y[t],

    with ``xi[0] = 0``.

    Attributes
    ----------
    reduction : BalancedTruncation or None
        When this realization came from a reduced export
        (``controller.to_statespace(order=...)`` or ``tol=...``), the record of
        that reduction: all the Hankel singular values of the full realization,
        the order kept and the error bound ``2 * sum(discarded values)`` on
        ``max_w ||K(e^{jw}) - K_r(e^{jw})||_2``. ``None`` otherwise. It is not
        saved by :meth:`save` (the file holds the matrices).

    See Also
    --------
    StaticController : no internal state.
    slspy.controllers.balanced_truncation : reduces a realization.

    Examples
    --------
    With ``A = 0.5, B = C = 1, D = 0`` the response to an impulse is ``0, C B, C A B``:

    >>> import numpy as np
    >>> import slspy
    >>> controller = slspy.StateSpaceController(A=[[0.5]], B=[[1.0]], C=[[1.0]], D=[[0.0]])
    >>> controller.reset()
    >>> response = []
    >>> for y in ([1.0], [0.0], [0.0]):
    ...     u = controller.output(np.array(y))
    ...     controller.update(np.array(y), u)
    ...     response.append(float(u[0]))
    >>> response
    [0.0, 1.0, 0.5]
    """

    _readonly_attributes = ("A", "B", "C", "D")
    reduction: BalancedTruncation | None = None

    def __init__(self, *, A: Any, B: Any, C: Any, D: Any) -> None:
        a = as_matrix(A, "A")
        n = a.shape[0]
        if a.shape != (n, n):
            raise DimensionError(f"A must be square; got {a.shape}.")
        d = as_matrix(D, "D")
        n_u, n_y = d.shape
        self.A = a
        self.B = as_matrix(B, "B", shape=(n, n_y)) if n else readonly(np.zeros((0, n_y)))
        self.C = as_matrix(C, "C", shape=(n_u, n)) if n else readonly(np.zeros((n_u, 0)))
        self.D = d
        self.n_states = n
        self.n_controls, self.n_measurements = n_u, n_y
        self._xi = np.zeros(n)

    def _init_arguments(self) -> dict[str, Any]:
        return {"A": self.A, "B": self.B, "C": self.C, "D": self.D}

    def reset(self) -> None:
        self._xi = np.zeros(self.n_states)

    def output(self, y: np.ndarray) -> np.ndarray:
        return self.C @ self._xi + self.D @ as_step_vector(y, "y", self.n_measurements)

    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        self._xi = self.A @ self._xi + self.B @ as_step_vector(y, "y", self.n_measurements)

    @property
    def feedthrough(self) -> np.ndarray:
        return self.D

    def to_statespace(
        self, *, max_bytes: float | None = None, order: int | None = None, tol: float | None = None
    ) -> StateSpaceController:
        """This controller itself; with ``order`` or ``tol``, its balanced truncation.

        See :meth:`ControllerModel.to_statespace` for ``order``, ``tol`` and
        what the poles of the realization mean; the reduced controller keeps
        :attr:`sampling_time` and reports the reduction in :attr:`reduction`.
        """
        if order is None and tol is None:
            return self
        return export_statespace(self, n_states=self.n_states, build=lambda: self, order=order, tol=tol,
                                 max_bytes=max_bytes)

    def to_control(
        self, *, dt: Any = None, system: Any = None, max_bytes: float | None = None, order: int | None = None,
        tol: float | None = None,
    ):
        """The same controller as a python-control ``StateSpace`` from ``y`` to ``u``.

        ``dt`` defaults to ``system.dt`` when a system is given, else ``True``
        (discrete time, unspecified sampling time). Close the loop with
        ``control.feedback(P, K, sign=+1)``: slspy applies ``u = K y``, which is
        positive feedback in python-control. See :meth:`ControllerModel.to_control`.
        The inputs are named ``y[i]``, the outputs ``u[i]`` and the states
        ``xi[i]``, matching :meth:`slspy.LTISystem.to_control`'s signal names.
        ``order`` / ``tol`` export the balanced truncation instead
        (:meth:`to_statespace`; read its bound there).
        """
        from slspy.systems.lti import _import_control, _labels

        if order is not None or tol is not None:
            reduced = self.to_statespace(max_bytes=max_bytes, order=order, tol=tol)
            return reduced.to_control(dt=dt, system=system, max_bytes=max_bytes)
        if max_bytes is not None:
            _check_realization_memory(
                self, n_states=self.n_states, n_in=self.n_measurements, n_out=self.n_controls, copies=1,
                per_tap=0, max_bytes=max_bytes,
            )
        if system is not None:  # checks the dimensions and takes the system's dt
            return super().to_control(dt=dt, system=system)
        if dt is None:
            dt = getattr(self, "sampling_time", None)
        if dt is None:
            dt = True
        elif dt is not True:
            dt = as_positive_float(dt, "dt")
        return _import_control().ss(
            self.A, self.B, self.C, self.D, dt=dt, inputs=_labels(("y", self.n_measurements)),
            outputs=_labels(("u", self.n_controls)), states=_labels(("xi", self.n_states)),
        )

    def impulse_response(self, taps: int) -> np.ndarray:
        """Markov parameters ``K[0..taps-1]``, shape ``(taps, n_controls, n_measurements)``.

        ``K[0] = D`` and ``K[k] = C A^{k-1} B`` (:func:`slspy.fir.markov_parameters`).
        """
        return markov_parameters(self.A, self.B, self.C, self.D, taps)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(n_states={self.n_states}, n_measurements={self.n_measurements}, "
            f"n_controls={self.n_controls})"
        )


def recursion_statespace(
    owner: ControllerModel, recursion: Any, *, max_bytes: float | None, order: int | None = None,
    tol: float | None = None,
) -> StateSpaceController:
    """The dense realization of an innovation-recursion controller (SLS state feedback, IOP), memory checked first.

    The state is the recursion's past innovations; above ``max_bytes``
    (default: the memory available now) :class:`~slspy.ResourceLimitError`
    is raised before anything is allocated. ``order`` / ``tol`` reduce it
    (:func:`export_statespace`).
    """
    k = recursion.feedback.shape[1]
    if order is not None or tol is not None:
        _check_order_arguments(order, tol, k)
    _check_realization_memory(
        owner, n_states=k, n_in=owner.n_measurements, n_out=owner.n_controls,
        copies=2, per_tap=owner.n_measurements, max_bytes=max_bytes,
    )

    def build() -> StateSpaceController:
        A, B, C, D = recursion.realization()
        return StateSpaceController(A=A, B=B, C=C, D=D)

    return export_statespace(owner, n_states=k, build=build, order=order, tol=tol, max_bytes=max_bytes)


def export_statespace(
    owner: ControllerModel, *, n_states: int, build: Any, order: int | None, tol: float | None,
    max_bytes: float | None,
) -> StateSpaceController:
    """``build()`` (a full :class:`StateSpaceController`), reduced by balanced truncation when ``order``/``tol`` ask.

    The reduction's memory (:func:`~slspy.controllers.reduction.reduction_memory_estimate`)
    is checked before the full realization is built, and the arguments are
    checked before either; the result keeps ``owner``'s ``sampling_time``
    and carries the :class:`BalancedTruncation` record as ``reduction``.
    """
    if order is not None or tol is not None:
        _check_order_arguments(order, tol, n_states)
        check_reduction_memory(
            f"the realization of {type(owner).__name__}", n_states=n_states, n_inputs=owner.n_measurements,
            n_outputs=owner.n_controls, max_bytes=max_bytes,
        )
    full = build()
    if order is None and tol is None:
        return _keep_sampling_time(owner, full)
    record = balanced_truncation(full.A, full.B, full.C, full.D, order=order, tol=tol, max_bytes=max_bytes)
    reduced = StateSpaceController(A=record.A, B=record.B, C=record.C, D=record.D)
    reduced.reduction = record
    if getattr(full, "sampling_time", None) is not None:
        reduced.sampling_time = full.sampling_time
    return _keep_sampling_time(owner, reduced)


def _check_order_arguments(order: Any, tol: Any, n_states: int) -> None:
    """Typed errors for ``order`` / ``tol`` before anything is built (the same checks as balanced_truncation)."""
    check_order_arguments(order, tol, n_states)


def _keep_sampling_time(owner: ControllerModel, realization: StateSpaceController) -> StateSpaceController:
    """``realization`` with the ``sampling_time`` of the controller it realizes.

    So ``controller.to_statespace().to_control()`` (and its :meth:`~ControllerModel.save`) keep the plant's
    ``dt``, as ``controller.to_control()`` does.
    """
    dt = getattr(owner, "sampling_time", None)
    if dt is not None:
        realization.sampling_time = dt
    return realization


register_controller(StaticController)
register_controller(StateSpaceController)
