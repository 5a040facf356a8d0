"""The ControllerModel conceptual component."""

from __future__ import annotations

import os
from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from slspy.exceptions import DataFileError, NotSupportedError, SLSpyError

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

    Persistence: the built-in controllers :meth:`save` to an ``.npz`` file
    (see :mod:`slspy.persistence`) and :meth:`load` back; they pickle too, and
    their public arrays stay read-only after unpickling. A user subclass is
    saved by pickling (or by overriding :meth:`save` / :meth:`load`).
    """

    n_measurements: int
    n_controls: int

    #: Public attributes holding arrays (or SparseFIRMap) that are read-only; unpickling marks them again.
    _readonly_attributes: tuple[str, ...] = ()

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

    # ------------------------------------------------------------------ persistence

    def _init_arguments(self) -> dict[str, Any]:
        """The keyword arguments that rebuild this controller (the built-ins override it)."""
        raise NotSupportedError(f"{type(self).__name__} cannot be saved to an slspy file; pickle it instead.")

    @classmethod
    def _from_arguments(cls, arguments: dict[str, Any]) -> ControllerModel:
        """Rebuild from :meth:`_init_arguments` read back from a file (arrays must be float)."""
        for name, value in arguments.items():
            if isinstance(value, np.ndarray) and value.dtype.kind != "f":
                raise DataFileError(f"the {cls.__name__} argument {name} has dtype {value.dtype}, expected float.")
        try:
            return cls(**arguments)
        except TypeError as exc:
            raise DataFileError(f"the {cls.__name__} record has wrong arguments ({exc}).") from None
        except SLSpyError as exc:
            raise DataFileError(f"the {cls.__name__} record does not make a valid controller ({exc}).") from None

    def save(self, path: str | os.PathLike) -> str:
        """Write this controller to an slspy ``.npz`` file (``.npz`` appended if missing); return the path written.

        Stores the constructor arguments (the design, not the run-time state:
        a loaded controller starts reset). Sparse maps stay sparse. The write
        is atomic; a bad path raises :class:`~slspy.OutputPathError` before
        anything is written. Only the built-in controllers can be saved
        (:class:`~slspy.NotSupportedError` otherwise).

        Examples
        --------
        >>> import os, tempfile
        >>> import slspy
        >>> controller = slspy.StaticController([[1.0, -0.5]])
        >>> path = controller.save(os.path.join(tempfile.mkdtemp(), "k"))
        >>> slspy.StaticController.load(path).K
        array([[ 1. , -0.5]])
        """
        from slspy.persistence import write_file

        return write_file(path, kind=type(self).__name__, content=self, what="controller")

    @classmethod
    def load(cls, path: str | os.PathLike) -> ControllerModel:
        """Read a controller written by :meth:`save`; ``.npz`` is appended if missing.

        ``ControllerModel.load`` reads any built-in controller; a subclass
        reads only its own kind (``StaticController.load`` refuses an IOP
        controller file). A damaged, foreign or wrong-kind file raises
        :class:`~slspy.exceptions.DataFileError`.
        """
        from slspy.persistence import _controller_classes, read_file

        classes = _controller_classes()
        accepted = tuple(k for k, c in classes.items() if issubclass(c, cls))
        _, controller = read_file(path, kinds=accepted, expected=f"a {cls.__name__}")
        if not isinstance(controller, cls):
            raise DataFileError(f"{os.fspath(path)!r} does not hold a {cls.__name__}.")
        return controller

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        for name in self._readonly_attributes:
            _mark_readonly(self.__dict__.get(name))


def _mark_readonly(value: Any) -> None:
    from slspy.fir import SparseFIRMap

    if isinstance(value, np.ndarray):
        value.flags.writeable = False
    elif isinstance(value, SparseFIRMap):
        for tap in value.taps:
            for part in (tap.data, tap.indices, tap.indptr):
                part.flags.writeable = False
