"""The immutable outcome of a synthesis."""

from __future__ import annotations

import numbers
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from slspy._io.frozen import frozen_copy, thawed
from slspy.controllers.base import ControllerModel
from slspy.exceptions import DataFileError, InvalidTypeError, InvalidValueError
from slspy.fir import SparseFIRMap

__all__ = ["SynthesisResult"]

_MAPPINGS = ("maps", "info", "values")


def _freeze(value: Any) -> Any:
    """``value`` made read-only in place (see :func:`slspy.persistence.frozen_copy`)."""
    return frozen_copy(value, copy=False)


_thaw = thawed


def _check_map(key: Any, value: Any) -> None:
    """A closed-loop map is a finite real ``(T+1, rows, cols)`` array (int or float) or a SparseFIRMap."""
    if isinstance(value, SparseFIRMap):  # finite by construction
        return
    if not isinstance(value, np.ndarray) or value.ndim != 3 or value.dtype.kind not in "iuf":
        shown = (f"an array of dtype {value.dtype} and shape {value.shape}" if isinstance(value, np.ndarray)
                 else f"a {type(value).__name__}")
        raise InvalidValueError(f"SynthesisResult.maps[{key!r}] must be a real (T+1, rows, cols) array (int or "
                                f"float) or a SparseFIRMap; got {shown}.")
    if not np.isfinite(value).all():
        bad = np.argwhere(~np.isfinite(value))
        raise InvalidValueError(f"SynthesisResult.maps[{key!r}] has {len(bad)} non-finite entries (the first at "
                                f"index {tuple(int(i) for i in bad[0])}); a closed-loop map of a solved design is "
                                "finite.")


def _restore(cls: type, state: dict[str, Any]) -> SynthesisResult:
    """Unpickle: a bare instance whose ``__setstate__`` freezes the fields again."""
    obj = cls.__new__(cls)
    obj.__setstate__(state)
    return obj


@dataclass(frozen=True)
class SynthesisResult:
    """What a solve produced.

    The result is immutable: fields cannot be reassigned, ``maps``, ``info``
    and ``values`` are read-only mappings (:class:`types.MappingProxyType`
    over a private copy; nested dicts are read-only too), and every ndarray
    in them is marked read-only in place (not copied). It pickles, and the
    unpickled copy is read-only again (its controller's arrays too).

    :meth:`save` writes it to an ``.npz`` file with JSON metadata (no
    pickle; sparse maps stay sparse) and :meth:`load` reads it back, read-only;
    see :mod:`slspy.persistence` for the format.

    Attributes
    ----------
    status : str
        ``"optimal"`` (or ``"optimal_inaccurate"``, which also warned); failures raise instead.
    objective_value : float
        The optimal value of the composed objective (0.0 for a feasibility problem).
    controller : ControllerModel
        The time-domain controller realizing the maps.
    maps : mapping of str to ndarray or SparseFIRMap
        The closed-loop maps, ``(T+1, rows, cols)`` each (read-only); also
        available as attributes ``phi_x``, ``phi_u``, ``phi_xx``, ... . Empty
        for the classical designs (:class:`~slspy.LQR`, :class:`~slspy.LQG`).
    build_time, solve_time : float
        Seconds spent building the problem (slspy's own model construction) and
        solving it. On the cvxpy path ``solve_time`` is cvxpy's canonicalization
        plus the solver, reported apart in ``info["compile_time"]`` and
        ``info["solver_time"]``.
    solver : str
        The solver that ran (``"CLARABEL"``, ..., ``"direct-kkt"`` or ``"scipy-dare"``).
    info : mapping
        Extra reported values (for example the achievability residual of an
        approximate design, the number of column subproblems, or ``"path"``:
        the solve path that ran).
    values : mapping of str to Any
        What the solve computed besides the maps, for example the Riccati
        solutions and gains of :class:`~slspy.LQR` (``"P"``, ``"K"``) and
        :class:`~slspy.LQG` (``"P"``, ``"Sigma"``, ``"F"``, ``"F0"``, ``"L"``).

    See Also
    --------
    slspy.sls.SLS : its ``solve`` returns one.
    slspy.persistence.load : reads a saved result back.

    Examples
    --------
    >>> import slspy
    >>> result = slspy.LQR().solve(slspy.systems.chain())
    >>> result.values["P"].shape
    (10, 10)
    >>> result.info["path"]
    'riccati-dare'
    """

    status: str
    objective_value: float
    controller: ControllerModel
    maps: Mapping[str, Any]
    build_time: float
    solve_time: float
    solver: str
    info: Mapping[str, Any] = field(default_factory=dict)
    values: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.status, str):
            raise InvalidTypeError(f"SynthesisResult.status must be a string; got {type(self.status).__name__}.")
        if not isinstance(self.controller, ControllerModel):
            raise InvalidTypeError(f"SynthesisResult.controller must be a ControllerModel; got "
                                   f"{type(self.controller).__name__}.")
        for name in ("objective_value", "build_time", "solve_time"):
            value = getattr(self, name)
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
                raise InvalidTypeError(f"SynthesisResult.{name} must be a real number; got {value!r}.")
            value = float(value)
            if not np.isfinite(value) or (name != "objective_value" and value < 0):
                raise InvalidValueError(
                    f"SynthesisResult.{name} must be a finite number{'' if name == 'objective_value' else ' >= 0'}; "
                    f"got {value}. A solve that produced it failed: raise an error instead of returning a result."
                )
            object.__setattr__(self, name, value)
        if isinstance(self.maps, Mapping):  # checked before anything is marked read-only
            for key, value in self.maps.items():
                _check_map(key, value)
        self._freeze_fields()

    def _freeze_fields(self) -> None:
        for name in _MAPPINGS:
            value = getattr(self, name)
            if not isinstance(value, Mapping):
                raise InvalidValueError(
                    f"SynthesisResult.{name} must be a mapping (for example a dict); got {type(value).__name__}."
                )
            object.__setattr__(self, name, _freeze(value))

    def __getattr__(self, name: str) -> Any:
        if name.startswith("phi_"):
            maps = self.__dict__.get("maps", {})
            key = name[4:]
            if key in maps:
                return maps[key]
        raise AttributeError(f"{type(self).__name__!r} has no attribute {name!r}")

    # MappingProxyType does not pickle: hand pickle plain dicts and freeze them again on the way back.
    def __getstate__(self) -> dict[str, Any]:
        return {f.name: _thaw(getattr(self, f.name)) for f in fields(self)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        for name, value in state.items():
            object.__setattr__(self, name, value)
        self._freeze_fields()

    def __reduce__(self) -> tuple[Any, ...]:
        return _restore, (type(self), self.__getstate__())

    def save(self, path: str | os.PathLike) -> str:
        """Write the result to an slspy ``.npz`` file (``.npz`` appended if missing); return the path written.

        Everything is stored: the scalars, the controller (by its constructor
        arguments), the maps (dense arrays, or :class:`~slspy.fir.SparseFIRMap`
        taps as CSR members, never densified), ``info`` and ``values``. The
        entries of ``info``/``values`` must be numbers, strings, None, lists,
        tuples, dicts, numeric arrays or sparse matrices
        (:class:`~slspy.InvalidValueError` otherwise, before anything is
        written). A bad path raises :class:`~slspy.OutputPathError` before
        anything is written; the write is atomic.

        Examples
        --------
        >>> import os, tempfile
        >>> import slspy
        >>> result = slspy.LQR().solve(slspy.systems.chain(n=3))
        >>> path = result.save(os.path.join(tempfile.mkdtemp(), "lqr"))
        >>> path.endswith("lqr.npz")
        True
        """
        from slspy._io.codec import write_file

        content = {f.name: getattr(self, f.name) for f in fields(self)}
        return write_file(path, kind=type(self).__name__, content=content, what="SynthesisResult")

    @classmethod
    def load(cls, path: str | os.PathLike) -> SynthesisResult:
        """Read a result written by :meth:`save` (``.npz`` appended if missing); it is read-only.

        A missing, damaged, foreign or wrong-kind file (for example a
        controller file) raises :class:`~slspy.exceptions.DataFileError`.

        Examples
        --------
        >>> import os, tempfile
        >>> import slspy
        >>> result = slspy.LQR().solve(slspy.systems.chain(n=3))
        >>> path = result.save(os.path.join(tempfile.mkdtemp(), "lqr"))
        >>> slspy.SynthesisResult.load(path).info["path"]
        'riccati-dare'
        """
        from slspy._io.codec import read_file

        _, content = read_file(path, kinds=(cls.__name__,), expected=f"a {cls.__name__}")
        names = [f.name for f in fields(cls)]
        where = repr(os.fspath(path))
        if not isinstance(content, dict) or set(content) != set(names):
            raise DataFileError(f"{where} is damaged: a {cls.__name__} needs the fields {names}.")
        for name in ("status", "solver"):
            if not isinstance(content[name], str):
                raise DataFileError(f"{where} is damaged: {name} must be a string; got {content[name]!r}.")
        for name in ("objective_value", "build_time", "solve_time"):
            value = content[name]
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise DataFileError(f"{where} is damaged: {name} must be a number; got {value!r}.")
        if not isinstance(content["controller"], ControllerModel):
            raise DataFileError(f"{where} is damaged: the controller record is missing.")
        for name in _MAPPINGS:
            if not isinstance(content[name], dict):
                raise DataFileError(f"{where} is damaged: {name} must be a mapping.")
        try:  # the constructor's checks are the file's (one rule: what can be built can be saved and loaded)
            return cls(**content)
        except (InvalidTypeError, InvalidValueError) as exc:
            raise DataFileError(f"{where} holds an invalid {cls.__name__}: {exc}") from None

    def __repr__(self) -> str:
        parts = [f"status={self.status!r}"]
        try:
            parts.append(f"objective={float(self.objective_value):.6g}")
        except (TypeError, ValueError):
            parts.append(f"objective={self.objective_value!r}")
        parts.append(f"solver={self.solver!r}")
        if "path" in self.info:
            parts.append(f"path={self.info['path']!r}")
        parts.append(f"maps={list(self.maps)}")
        if self.values:
            parts.append(f"values={list(self.values)}")
        try:
            parts.append(f"solve_time={1e3 * float(self.solve_time):.3g} ms")
        except (TypeError, ValueError):
            parts.append(f"solve_time={self.solve_time!r}")
        return f"{type(self).__name__}({', '.join(parts)})"
