"""The SystemModel conceptual component."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

__all__ = ["SystemModel"]


class SystemModel(ABC):
    """A plant in the time domain (paper, Section III-A).

    A system is driven by a disturbance ``w`` and a control ``u`` and produces a
    measurement ``y`` and a regulated output ``z``; it may keep internal state.

    Declared dimensions (set by the subclass in ``__init__``):
    ``n_states`` (length of :attr:`state`), ``n_inputs`` (length of ``u``),
    ``n_disturbances`` (``w``), ``n_outputs`` (``y``) and ``n_regulated``
    (``z``). ``state_feedback`` is True when ``y`` is the state itself.

    What a subclass overrides, and when the framework calls it
    ("don't call us, we'll call you"):

    ``reset()``
        Called by :class:`~slspy.Simulator` once at the start of every run; it
        must restore the initial condition, so that two runs are identical.
    ``outputs(u, w) -> (y, z)``
        Called once or more per time step, before :meth:`step`; it returns the
        measurement and regulated output at the current time and must not
        change the state (the simulator may call it again while it resolves an
        algebraic loop).
    ``step(u, w)``
        Called once per time step, after the control is settled; it advances
        the internal state by one step.
    ``state``
        The current state, recorded as ``x`` in the simulation history.

    Optional hook: :attr:`input_feedthrough` returns the matrix ``D22`` when
    ``y`` is affine in ``u`` (``y = outputs(0, w)[0] + D22 u``); the simulator then
    solves an algebraic loop with a linear controller exactly. The default,
    ``None``, means "nonlinear or unknown" and the simulator iterates.
    """

    n_states: int
    n_inputs: int
    n_disturbances: int
    n_outputs: int
    n_regulated: int
    state_feedback: bool = False

    @abstractmethod
    def reset(self) -> None:
        """Restore the initial condition."""

    @abstractmethod
    def outputs(self, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(y, z)`` at the current time without changing the state."""

    @abstractmethod
    def step(self, u: np.ndarray, w: np.ndarray) -> None:
        """Advance the state by one time step."""

    @property
    @abstractmethod
    def state(self) -> np.ndarray:
        """The current state vector (a copy or a read-only view)."""

    @property
    def input_feedthrough(self) -> np.ndarray | None:
        """``D22`` if the measurement is affine in ``u``; ``None`` otherwise."""
        return None

    def measure(self, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        """The measurement ``y`` at the current time (``outputs(u, w)[0]``)."""
        return self.outputs(u, w)[0]
