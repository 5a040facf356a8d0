"""The SystemModel conceptual component."""

from __future__ import annotations

import numbers
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError

__all__ = ["SystemModel", "check_dimensions"]

_DIMENSIONS = ("n_states", "n_inputs", "n_disturbances", "n_outputs", "n_regulated")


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

    See Also
    --------
    slspy.systems.LTISystem : the built-in linear plant.
    slspy.testing.check_system : checks that a subclass keeps the contract.
    slspy.simulation.Simulator : the framework code that calls the hooks.

    Examples
    --------
    The class is abstract; every built-in plant is one:

    >>> import slspy
    >>> isinstance(slspy.systems.chain(4), slspy.SystemModel)
    True
    >>> try:
    ...     slspy.SystemModel()
    ... except TypeError:
    ...     print("abstract: subclass it and implement the hooks above")
    abstract: subclass it and implement the hooks above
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


def check_dimensions(system: Any) -> dict[str, int]:
    """The declared dimensions of ``system``, checked: each ``n_*`` present and a non-negative int.

    Called by the framework's entry points (the simulator, the analysis) so
    that a custom :class:`SystemModel` without, say, ``n_regulated`` gets a
    typed error naming the attribute instead of an ``AttributeError`` deep
    inside a loop.

    Raises
    ------
    InvalidValueError
        ``system`` is not a :class:`SystemModel`, or an ``n_*`` attribute is missing.
    InvalidTypeError
        An ``n_*`` attribute is not an integer (or is negative: InvalidValueError).
    """
    if not isinstance(system, SystemModel):
        raise InvalidValueError(f"system must be a SystemModel; got {type(system).__name__}.")
    dims = {}
    for name in _DIMENSIONS:
        if not hasattr(system, name):
            raise InvalidValueError(
                f"{type(system).__name__} does not declare {name}; a SystemModel sets all of "
                f"{', '.join(_DIMENSIONS)} (in __init__ or as class attributes)."
            )
        value = getattr(system, name)
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
            raise InvalidTypeError(
                f"{type(system).__name__}.{name} must be a non-negative integer; got {value!r} "
                f"({type(value).__name__})."
            )
        if value < 0:
            raise InvalidValueError(f"{type(system).__name__}.{name} must be a non-negative integer; got {value}.")
        dims[name] = int(value)
    return dims


def _check_step_output(system: Any, name: str, value: Any, expected: int, *, step: int | None = None) -> np.ndarray:
    """``value`` (a signal ``system`` returned: ``"state"``, ``"y"``, ``"z"``) as a float vector of length ``expected``.

    Raises :class:`~slspy.DimensionError` naming the component, the signal,
    the step and both shapes when the length is wrong (instead of numpy's
    broadcast error when the simulator stores it).
    """
    try:
        vector = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidTypeError(
            f"{type(system).__name__} returned a non-numeric {name} ({type(value).__name__}); expected a float "
            f"vector of length {expected}."
        ) from None
    if vector.shape != (expected,):
        where = "" if step is None else f" at step {step}"
        attr = {"state": "n_states", "y": "n_outputs", "z": "n_regulated", "x": "n_states"}.get(name, "its n_*")
        raise DimensionError(
            f"{type(system).__name__} returned {name} of shape {vector.shape}{where}; expected ({expected},) "
            f"from {attr}={expected}. Fix the component's {name} or its declared {attr}."
        )
    return vector
