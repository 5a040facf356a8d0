"""The immutable history of one simulation."""

from __future__ import annotations

import numbers
import os
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slspy._validation import as_signal
from slspy.exceptions import DataFileError, DimensionError, InvalidValueError, NotSupportedError

__all__ = ["SimulationResult"]

_SIGNALS = ("x", "y", "z", "u", "w")


def _transposed_hint(arrays: dict[str, np.ndarray]) -> str:
    """A hint when signals look like ``(dim, T)`` instead of ``(T, dim)``: the shape is exactly the transpose."""
    rows = {n: a.shape[0] for n, a in arrays.items()}
    cols = {n: a.shape[1] for n, a in arrays.items()}
    if len(set(cols.values())) == 1:  # every signal has T columns: all were passed transposed
        (horizon,) = set(cols.values())
        return (
            f" They look like (dim, T) with T = {horizon}: every signal is (T, dim) (row t is time t); "
            "transpose them (pass x.T, y.T, ...)."
        )
    horizon = Counter(rows.values()).most_common(1)[0][0]
    flipped = [n for n in arrays if rows[n] != horizon and cols[n] == horizon]
    return "".join(
        f" {n}: got (dim, T) = {arrays[n].shape}, expected (T, dim) = {arrays[n].shape[::-1]}: transpose it "
        f"({n}.T)."
        for n in flipped
    )


def _freeze_metadata(value: Any) -> Any:
    from slspy._io.frozen import frozen_copy

    if value is None:
        value = {}
    if not isinstance(value, Mapping):
        raise InvalidValueError(f"metadata must be a mapping (for example a dict); got {type(value).__name__}.")
    return frozen_copy(value)


def _check_finite(arrays: dict[str, np.ndarray], metadata: Mapping[str, Any]) -> None:
    """Non-finite entries only where a diverged run puts them: rows ``diverged_at`` onwards of x, y, z, u."""
    horizon = next(iter(arrays.values())).shape[0]
    k = metadata.get("diverged_at", None)
    if k is not None and (isinstance(k, (bool, np.bool_)) or not isinstance(k, numbers.Integral)
                          or not 0 <= int(k) <= horizon):
        raise InvalidValueError(f"metadata['diverged_at'] must be the step (an integer in [0, {horizon}]) at which "
                                f"the run diverged; got {k!r}.")
    for name, arr in arrays.items():
        finite_rows = arr if k is None or name == "w" else arr[: int(k)]
        if not np.isfinite(finite_rows).all():
            t, i = (int(v) for v in np.argwhere(~np.isfinite(finite_rows))[0])
            where = ("every row" if k is None or name == "w" else f"rows before metadata['diverged_at'] = {k}")
            raise InvalidValueError(
                f"signal {name} holds {finite_rows[t, i]} at row {t}, entry {i}; {where} must be finite. Only a "
                "diverged run (metadata['diverged_at'] = k, as the Simulator records it) holds non-finite values, "
                "in rows k onwards of x, y, z and u."
            )


def _rebuild(cls: type, state: dict[str, Any]) -> SimulationResult:
    return cls(**state)


def _import_control() -> Any:
    try:
        import control
    except ImportError:
        raise NotSupportedError(
            "python-control is needed for SimulationResult.to_control(): pip install 'slspy[control]'."
        ) from None
    major, minor = (int(p) for p in control.__version__.split(".")[:2])
    if (major, minor) < (0, 10):
        raise NotSupportedError(
            f"SimulationResult.to_control() needs python-control >= 0.10; found {control.__version__}: "
            "pip install -U 'slspy[control]'."
        )
    return control


@dataclass(frozen=True)
class SimulationResult:
    """The history of a simulation: signals ``x, y, z, u, w``.

    Axis convention (the same for every signal): shape ``(horizon, dim)``, row
    ``t`` is the value at time ``t``. So ``x[0]`` is the initial state and
    ``x[t+1] = A x[t] + B1 w[t] + B2 u[t]`` for an :class:`~slspy.LTISystem`.
    python-control's time-last layout ``(dim, horizon)`` is
    :meth:`to_control`. Arrays are read-only copies and ``metadata`` is a
    read-only mapping, also after pickling or :meth:`load`.

    A signal given as ``(dim, horizon)`` (exactly the transpose) is refused
    with a :class:`~slspy.DimensionError` saying so.

    Every entry is finite, except in the history of a diverged run (see
    :class:`~slspy.Simulator`'s ``on_divergence``): with
    ``metadata["diverged_at"] = k``, rows ``k`` onwards of ``x``, ``y``, ``z``
    and ``u`` may be NaN or infinite (the simulator writes NaN there). Any
    other non-finite entry raises :class:`~slspy.InvalidValueError`.

    See Also
    --------
    slspy.simulation.Simulator : produces one.
    slspy.plotting.plot_heatmaps : draws one.

    Examples
    --------
    Row ``t`` of every signal is its value at time ``t``:

    >>> import numpy as np
    >>> import slspy
    >>> plant = slspy.systems.chain(4)
    >>> noise = slspy.noise.ImpulseNoise(n_w=4, index=1)
    >>> run = slspy.Simulator(system=plant, controller=slspy.LQR().synthesize(plant), noise=noise, horizon=5).run()
    >>> run.x.shape, bool(np.allclose(run.x[1], plant.A @ run.x[0] + plant.B1 @ run.w[0] + plant.B2 @ run.u[0]))
    ((5, 4), True)
    """

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    u: np.ndarray
    w: np.ndarray
    metadata: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        arrays = {}
        for name in _SIGNALS:
            value = getattr(self, name)
            arr = as_signal(value, f"signal {name}", copy=True, vector=False)
            arr.flags.writeable = False
            arrays[name] = arr
        if len({a.shape[0] for a in arrays.values()}) != 1:
            raise DimensionError(
                "every signal must have the same number of rows (the horizon); got "
                + ", ".join(f"{n}: {a.shape[0]}" for n, a in arrays.items())
                + "."
                + _transposed_hint(arrays)
            )
        metadata = _freeze_metadata(self.metadata)
        _check_finite(arrays, metadata)
        for name, arr in arrays.items():
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "metadata", metadata)

    # Unpickling goes through the constructor, so the copy is read-only again.
    def __reduce__(self) -> tuple[Any, ...]:
        from slspy._io.frozen import thawed

        state = {n: np.array(getattr(self, n)) for n in _SIGNALS}
        return _rebuild, (type(self), {**state, "metadata": thawed(self.metadata)})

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

    def to_control(self, *, dt: float | None = None, system: Any = None) -> Any:
        """The history as a python-control ``TimeResponseData`` (time-last layout, ``(dim, horizon)``).

        The layout follows :meth:`slspy.LTISystem.to_statespace` (the plant
        as a python-control ``StateSpace``), whose inputs are ``[w; u]`` and
        outputs ``[z; y]``:

        * ``states``: ``x.T``, shape ``(n_x, horizon)``, labels ``x[0]``, ...;
        * ``inputs``: ``[w; u]``, shape ``(n_w + n_u, horizon)``, labels
          ``w[0]``, ..., ``u[0]``, ...;
        * ``outputs``: ``[z; y]``, shape ``(n_z + n_y, horizon)``, labels
          ``z[0]``, ..., ``y[0]``, ...;
        * ``time``: ``t * dt`` for ``t = 0, ..., horizon - 1``, with ``dt``
          from the argument, else from ``system`` (its :attr:`~slspy.LTISystem.dt`),
          else from ``metadata["dt"]``; without any of them the integer steps
          ``0, 1, ...``.

        So ``control.forced_response(system.to_statespace(), resp.time, resp.inputs,
        X0=history.x[0])`` with ``resp = history.to_control(system=system)``
        reproduces ``resp.states`` and ``resp.outputs`` for an
        :class:`~slspy.LTISystem`. Pass the plant (or its ``dt``) when it has a
        sampling time: python-control reads integer steps against a plant with
        ``dt = 0.1`` as samples ten steps apart and answers a different
        response without a warning. Needs python-control >= 0.10
        (:class:`~slspy.NotSupportedError` otherwise: ``pip install 'slspy[control]'``).

        Parameters
        ----------
        dt : float, optional
            Sampling time in seconds (finite, > 0).
        system : SystemModel, optional
            The plant that was simulated: its ``dt`` is used (when ``dt`` is not
            given) and its dimensions are checked against the signals
            (:class:`~slspy.DimensionError` for another plant).

        Examples
        --------
        >>> import slspy
        >>> history = slspy.Simulator(system=slspy.systems.chain(n=3), horizon=5).run()
        >>> resp = history.to_control()
        >>> resp.states.shape, resp.inputs.shape, resp.outputs.shape
        ((3, 5), (6, 5), (9, 5))
        """
        if system is not None:
            self._check_plant(system)
            if dt is None:
                dt = getattr(system, "dt", None)
        if dt is None and "dt" in self.metadata:
            dt = self.metadata["dt"]
        if dt is not None and (
            isinstance(dt, bool) or not isinstance(dt, numbers.Real) or not np.isfinite(float(dt)) or dt <= 0
        ):
            raise InvalidValueError(f"dt must be a finite number > 0 (the sample time); got {dt!r}.")
        control = _import_control()
        steps = np.arange(self.horizon)
        time = steps if dt is None else steps * float(dt)

        def labels(*names: str) -> list[str]:
            return [f"{n}[{i}]" for n in names for i in range(getattr(self, n).shape[1])]

        return control.TimeResponseData(
            time,
            np.vstack([self.z.T, self.y.T]),
            states=np.array(self.x.T),
            inputs=np.vstack([self.w.T, self.u.T]),
            issiso=False,
            output_labels=labels("z", "y"),
            state_labels=labels("x"),
            input_labels=labels("w", "u"),
            title="slspy simulation",
        )

    def _check_plant(self, system: Any) -> None:
        """:class:`~slspy.DimensionError` unless ``system``'s declared dimensions are those of the signals."""
        for signal, attribute in (("x", "n_states"), ("w", "n_disturbances"), ("u", "n_inputs"),
                                  ("z", "n_regulated"), ("y", "n_outputs")):
            want = getattr(system, attribute, None)
            have = getattr(self, signal).shape[1]
            if isinstance(want, numbers.Integral) and not isinstance(want, bool) and want != have:
                raise DimensionError(
                    f"the history has {signal} of dimension {have} but the system has {attribute} = {want}; "
                    "pass the plant that was simulated."
                )

    def save(self, path: str | os.PathLike) -> str:
        """Write to an slspy ``.npz`` file (``.npz`` is appended if missing); return the path written.

        :meth:`load` reads it back exactly (same bytes, same metadata). The
        metadata must hold numbers, strings, None, lists, tuples, dicts or
        numeric arrays (:class:`~slspy.InvalidValueError` otherwise). A bad
        path (empty, a folder, a missing or unwritable folder) raises
        :class:`~slspy.OutputPathError` before anything is written; the write is
        atomic: a failure never leaves a half-written file. See
        :mod:`slspy.persistence` for the format.
        """
        from slspy._io.codec import write_file
        from slspy._io.frozen import thawed

        content = {n: getattr(self, n) for n in _SIGNALS}
        content["metadata"] = thawed(self.metadata)
        return write_file(path, kind=type(self).__name__, content=content, what="metadata")

    @classmethod
    def load(cls, path: str | os.PathLike) -> SimulationResult:
        """Read a file written by :meth:`save` (``.npz`` appended if missing).

        Files of the first slspy releases (no format metadata) are read too.
        A missing, empty, truncated, corrupted, foreign or wrong-kind file
        raises :class:`~slspy.exceptions.DataFileError` (a
        :class:`~slspy.InvalidValueError`); a missing one
        :class:`~slspy.exceptions.MissingDataFileError` (also a
        ``FileNotFoundError``).
        """
        from slspy._io.codec import read_file
        from slspy._io.npz import npz_path

        _, content = read_file(path, kinds=(cls.__name__,), expected="a SimulationResult", legacy=_legacy_content)
        where = repr(npz_path(path))  # the file read, with its suffix
        if not isinstance(content, dict) or set(content) != {*_SIGNALS, "metadata"}:
            raise DataFileError(
                f"{where} is damaged: a SimulationResult needs the signals {list(_SIGNALS)} and metadata."
            )
        for name in _SIGNALS:
            value = content[name]
            if not isinstance(value, np.ndarray) or value.dtype.kind != "f" or value.ndim != 2:
                raise DataFileError(f"{where} is damaged: signal {name} is not a 2-D float array.")
        if not isinstance(content["metadata"], dict):
            raise DataFileError(f"{where} is damaged: metadata is not a mapping.")
        try:
            return cls(**content)
        except (DimensionError, InvalidValueError) as exc:
            raise DataFileError(f"{where} holds an invalid SimulationResult: {exc}") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SimulationResult):
            return NotImplemented
        return all(np.array_equal(getattr(self, n), getattr(other, n)) for n in _SIGNALS)

    __hash__ = None  # type: ignore[assignment]


def _legacy_content(path: str, members: dict[str, np.ndarray]) -> dict[str, Any]:
    """A file of the first releases (format version 0): the five signals and a JSON ``metadata`` string."""
    missing = [n for n in _SIGNALS if n not in members]
    if missing:
        raise DataFileError(
            f"{path!r} is not a SimulationResult file: missing the slspy metadata and the signals {missing}."
        )
    content: dict[str, Any] = {n: members[n] for n in _SIGNALS}
    meta = members.get("metadata")
    if meta is None:
        content["metadata"] = {}
    else:
        from slspy._io.npz import _json

        content["metadata"] = _json(path, str(meta)) if meta.dtype.kind == "U" and meta.ndim == 0 else None
    return content
