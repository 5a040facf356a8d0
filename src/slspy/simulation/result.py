"""The immutable history of one simulation."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slspy._io import atomic_write
from slspy.exceptions import DimensionError, InvalidValueError

__all__ = ["SimulationResult"]

_SIGNALS = ("x", "y", "z", "u", "w")


@dataclass(frozen=True)
class SimulationResult:
    """The history of a simulation: signals ``x, y, z, u, w``.

    Axis convention (the same for every signal): shape ``(horizon, dim)``, row
    ``t`` is the value at time ``t``. So ``x[0]`` is the initial state and
    ``x[t+1] = A x[t] + B1 w[t] + B2 u[t]`` for an :class:`~slspy.LTISystem`.
    Arrays are read-only.
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    u: np.ndarray
    w: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        lengths = set()
        for name in _SIGNALS:
            arr = np.array(getattr(self, name), dtype=float)
            if arr.ndim != 2:
                raise DimensionError(f"signal {name} must be 2-D (horizon, dim); got shape {arr.shape}.")
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)
            lengths.add(arr.shape[0])
        if len(lengths) != 1:
            raise DimensionError(
                "every signal must have the same number of rows (the horizon); got "
                + ", ".join(f"{n}: {getattr(self, n).shape[0]}" for n in _SIGNALS)
            )

    @property
    def horizon(self) -> int:
        """Number of recorded time steps."""
        return self.x.shape[0]

    def cost(self) -> float:
        """``sum_t ||z[t]||^2`` over the recorded horizon.

        ``inf`` when the sum overflows float64, NaN for a diverged run (its rows
        after the divergence are NaN; see :class:`~slspy.Simulator`).
        """
        with np.errstate(over="ignore"):  # an overflow is the answer inf, not a warning
            return float(np.sum(self.z**2))

    def save(self, path: str | os.PathLike) -> str:
        """Write to a ``.npz`` file (``.npz`` is appended if missing); return the path written.

        :meth:`load` reads it back exactly. The write is atomic: a failure
        never leaves a half-written file.
        """
        path = os.fspath(path)
        if not path.endswith(".npz"):
            path += ".npz"
        try:
            meta = json.dumps(self.metadata)
        except TypeError as exc:
            raise InvalidValueError(f"metadata must be JSON-serializable to save: {exc}") from None
        arrays = {n: getattr(self, n) for n in _SIGNALS}
        return atomic_write(path, lambda handle: np.savez(handle, **arrays, metadata=np.array(meta)), binary=True)

    @classmethod
    def load(cls, path: str | os.PathLike) -> SimulationResult:
        """Read a file written by :meth:`save`."""
        try:
            data = np.load(os.fspath(path), allow_pickle=False)
        except FileNotFoundError:
            raise InvalidValueError(f"no such file: {os.fspath(path)!r}.") from None
        except (ValueError, OSError) as exc:
            raise InvalidValueError(
                f"{os.fspath(path)!r} is not a SimulationResult file (a .npz written by SimulationResult.save): {exc}"
            ) from None
        if not hasattr(data, "files"):
            raise InvalidValueError(f"{os.fspath(path)!r} holds a single array, not a SimulationResult .npz file.")
        with data:
            missing = [n for n in _SIGNALS if n not in data]
            if missing:
                raise InvalidValueError(f"{path} is not a SimulationResult file: missing {missing}.")
            meta = json.loads(str(data["metadata"])) if "metadata" in data else {}
            return cls(**{n: data[n] for n in _SIGNALS}, metadata=meta)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SimulationResult):
            return NotImplemented
        return all(np.array_equal(getattr(self, n), getattr(other, n)) for n in _SIGNALS)

    __hash__ = None  # type: ignore[assignment]
