"""The ControllerModel conceptual component."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from slspy.exceptions import NotSupportedError

__all__ = ["ControllerModel"]


class ControllerModel(ABC):
    """A controller in the time domain: measurement ``y[t]`` in, control ``u[t]`` out.

    Declared dimensions: ``n_measurements`` (length of ``y``) and ``n_controls``
    (length of ``u``).

    What a subclass overrides, and when the framework calls it:

    ``reset()``
        Called by :class:`~slspy.Simulator` at the start of every run; it
        clears the internal state so that runs are independent.
    ``output(y) -> u``
        Called once or more per time step with the current measurement; it
        must not change the internal state (the simulator may call it several
        times while it resolves an algebraic loop).
    ``update(y, u)``
        Called once per time step after ``y[t]`` and ``u[t]`` are settled; it
        advances the internal state.

    Optional hook: :attr:`feedthrough` returns ``K0`` when ``output`` is affine
    in ``y`` (``output(y) = output(0) + K0 y``); the simulator then solves the
    loop with a linear plant exactly. ``None`` (the default) means the
    controller is nonlinear or its feed-through is unknown.
    """

    n_measurements: int
    n_controls: int

    @abstractmethod
    def reset(self) -> None:
        """Clear the internal state."""

    @abstractmethod
    def output(self, y: np.ndarray) -> np.ndarray:
        """The control ``u[t]`` for measurement ``y[t]``; no state change."""

    @abstractmethod
    def update(self, y: np.ndarray, u: np.ndarray) -> None:
        """Advance the internal state with the settled ``y[t]`` and ``u[t]``."""

    @property
    def feedthrough(self) -> np.ndarray | None:
        """``K0`` if ``output`` is affine in ``y``; ``None`` otherwise."""
        return None

    def to_statespace(self):
        """A state-space realization ``(A_K, B_K, C_K, D_K)`` of ``K(z)``, from ``y`` to ``u``.

        Returned as a :class:`~slspy.controllers.StateSpaceController`. Not every
        controller has one; the default raises :class:`~slspy.NotSupportedError`.
        """
        raise NotSupportedError(f"{type(self).__name__} has no state-space realization.")
