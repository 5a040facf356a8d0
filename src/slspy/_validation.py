"""Boundary validation shared by every component (private)."""

from __future__ import annotations

import numbers
import os
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError, ResourceLimitError


def readonly(array: np.ndarray) -> np.ndarray:
    """Return ``array`` marked read-only (no copy)."""
    array.flags.writeable = False
    return array


def check_rectangular(value: Any, name: str) -> None:
    """Raise DimensionError if nested lists/tuples ``value`` are ragged (rows of different lengths)."""
    if not isinstance(value, (list, tuple)):
        return
    lengths = set()
    nested = 0
    for item in value:
        if isinstance(item, (list, tuple, np.ndarray)):
            nested += 1
            lengths.add(len(item))
            check_rectangular(item, name)
        else:
            lengths.add(None)
    if nested and len(lengths) > 1:
        shown = sorted(("scalar" if n is None else str(n)) for n in lengths)
        raise DimensionError(
            f"{name} is ragged: its rows have different lengths ({', '.join(shown)}); "
            "give a rectangular matrix (every row the same length)."
        )


def check_numeric(value: Any, name: str, *, allow_bool: bool = False, what: str = "numeric") -> None:
    """Raise InvalidTypeError for strings, booleans (unless allowed) and non-numeric objects.

    ``np.array("1.5", dtype=float)`` silently parses text, and ``True`` becomes 1.0:
    neither is a number meant as one.
    """
    if isinstance(value, (str, bytes)):
        raise InvalidTypeError(f"{name} must be {what}; got the string {value!r}. Pass numbers, not text.")
    if isinstance(value, (bool, np.bool_)) and not allow_bool:
        raise InvalidTypeError(f"{name} must be {what}; got the boolean {value!r}. Pass a number (0 or 1).")
    try:
        kind = np.asarray(value).dtype.kind
    except (TypeError, ValueError):  # ragged or otherwise not array-like; float conversion says why
        return
    if kind in "USV":
        raise InvalidTypeError(f"{name} must be {what}; got text entries ({np.asarray(value).dtype}). Pass numbers.")
    if kind == "b" and not allow_bool:
        raise InvalidTypeError(
            f"{name} must be {what}; got a boolean array. Convert it with .astype(float) if 0/1 is meant."
        )
    if kind == "O":
        check_rectangular(value, name)  # older numpy makes ragged lists object arrays instead of refusing them
        for item in np.asarray(value).ravel():
            if isinstance(item, (str, bytes)) or (isinstance(item, (bool, np.bool_)) and not allow_bool) or not (
                isinstance(item, numbers.Number)
            ):
                raise InvalidTypeError(
                    f"{name} must be {what}; it contains {item!r} ({type(item).__name__}). Pass numbers only."
                )


def as_matrix(
    value: Any,
    name: str,
    *,
    shape: tuple[int | None, int | None] | None = None,
    allow_sparse: bool = False,
    allow_bool: bool = False,
) -> np.ndarray | sp.csr_array:
    """Convert ``value`` to a finite 2-D float matrix, naming it in errors.

    Scalars become 1x1 matrices and 1-D arrays become columns, as in
    python-control. Sparse input stays sparse (CSR) when ``allow_sparse``.
    Ragged nested lists raise :class:`~slspy.DimensionError`; strings, booleans
    (unless ``allow_bool``, for masks and graphs) and other non-numbers raise
    :class:`~slspy.exceptions.InvalidTypeError`.
    """
    if value is None:
        raise InvalidValueError(f"{name} is required; got None.")
    if not sp.issparse(value):
        check_rectangular(value, name)
        check_numeric(value, name, allow_bool=allow_bool, what="a numeric matrix")
    elif value.dtype.kind == "b" and not allow_bool:
        raise InvalidTypeError(f"{name} must be a numeric matrix; got a boolean sparse matrix. Use .astype(float).")
    if np.iscomplexobj(value) if not sp.issparse(value) else np.iscomplexobj(value.data):
        raise InvalidValueError(f"{name} must be real; got complex entries.")
    if allow_sparse and sp.issparse(value):
        matrix = sp.csr_array(value, dtype=float)
        data = matrix.data
    else:
        if sp.issparse(value):
            value = value.toarray()
        try:
            matrix = np.array(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidTypeError(
                f"{name} must be a numeric matrix; got {type(value).__name__} "
                f"that cannot be converted to float ({exc})."
            ) from None
        if matrix.ndim == 0:
            matrix = matrix.reshape(1, 1)
        elif matrix.ndim == 1:
            matrix = matrix.reshape(-1, 1)
        elif matrix.ndim != 2:
            raise DimensionError(
                f"{name} must be a 2-D matrix; got an array with {matrix.ndim} dimensions "
                f"and shape {matrix.shape}."
            )
        data = matrix
    if not np.all(np.isfinite(data)):
        raise InvalidValueError(
            f"{name} contains NaN or infinite entries; every entry must be finite."
        )
    if shape is not None:
        rows, cols = shape
        if (rows is not None and matrix.shape[0] != rows) or (
            cols is not None and matrix.shape[1] != cols
        ):
            want = f"({'any' if rows is None else rows}, {'any' if cols is None else cols})"
            raise DimensionError(f"{name} must have shape {want}; got {matrix.shape}.")
    if isinstance(matrix, np.ndarray):
        readonly(matrix)
    return matrix


def as_vector(value: Any, name: str, *, size: int) -> np.ndarray:
    """Convert ``value`` to a finite 1-D float vector of length ``size``."""
    check_rectangular(value, name)
    check_numeric(value, name, what="a numeric vector")
    if np.iscomplexobj(value):
        raise InvalidValueError(f"{name} must be real; got complex entries.")
    try:
        vector = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidTypeError(
            f"{name} must be a numeric vector of length {size}; got {type(value).__name__}."
        ) from None
    if vector.ndim == 2 and 1 in vector.shape:
        vector = vector.reshape(-1)
    if vector.ndim == 0 and size == 1:
        vector = vector.reshape(1)
    if vector.ndim != 1 or vector.shape[0] != size:
        raise DimensionError(
            f"{name} must be a vector of length {size}; got shape {np.shape(value)}."
        )
    if not np.all(np.isfinite(vector)):
        raise InvalidValueError(f"{name} contains NaN or infinite entries.")
    return vector


def as_mask(value: Any, name: str) -> np.ndarray:
    """A boolean mask from booleans or finite numbers (non-zero = allowed); NaN, inf and text are refused."""
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise InvalidValueError(
            f"{name} must be an array of booleans or numbers; got {type(value).__name__}."
        ) from None
    if arr.dtype.kind not in "biuf":
        raise InvalidValueError(f"{name} must hold booleans or numbers; got dtype {arr.dtype}.")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise InvalidValueError(f"{name} has NaN or infinite entries; use True/False (or 1/0) for allowed/forbidden.")
    return arr != 0


def as_count(value: Any, name: str, *, minimum: int = 0) -> int:
    """Check that ``value`` is an integer >= ``minimum`` and return it."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise InvalidTypeError(
            f"{name} must be an integer >= {minimum}; got {value!r} ({type(value).__name__})."
        )
    if value < minimum:
        raise InvalidValueError(f"{name} must be an integer >= {minimum}; got {value}.")
    return int(value)


def as_positive_float(value: Any, name: str, *, allow_zero: bool = False) -> float:
    """Check that ``value`` is a finite real number > 0 (or >= 0) and return it."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InvalidTypeError(f"{name} must be a real number; got {value!r} ({type(value).__name__}).")
    value = float(value)
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidValueError(f"{name} must be finite and {bound}; got {value}.")
    return value


def as_step_vector(value: Any, name: str, size: int) -> np.ndarray:
    """``value`` as the float vector (``u``, ``w``, ``y``) of length ``size`` that one step of a component takes.

    A float array of the right shape (what :class:`~slspy.Simulator` passes) is returned as is, so the
    check costs nothing per step; anything else is converted and checked by name (:func:`as_vector`), so a
    string, ``None``, NaN or a vector of the wrong length raises a typed error instead of a numpy one, or a
    NaN output.
    """
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (size,):
        return value
    return as_vector(value, name, size=size)


def as_signal(value: Any, name: str, *, hint: str = "", copy: bool = False, vector: bool = True) -> np.ndarray:
    """A 2-D float ``(horizon, dim)`` signal from ``value``; complex or text is refused.

    ``vector``: a 1-D value is one column (else refused); ``hint`` ends the complex-entries message (what
    to pass instead); ``copy`` makes the array the caller's own.
    """
    check_rectangular(value, name)  # (np.iscomplexobj raises an untyped ValueError on a ragged list)
    if np.iscomplexobj(value):
        raise InvalidValueError(f"{name} must be real; got complex entries.{hint}")
    try:
        arr = np.array(value, dtype=float) if copy else np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidValueError(
            f"{name} must be a numeric (horizon, dim) array; got {type(value).__name__} ({exc})."
        ) from None
    if arr.ndim == 1 and vector:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise DimensionError(
            f"{name} must be 2-D (horizon, dim); got shape {arr.shape}. Pass a 2-D array, one row per step."
        )
    return arr


def as_real_array(value: Any, name: str, *, what: str = "a number or an array of numbers") -> np.ndarray:
    """``value`` as a float ndarray of any shape: refuses ragged lists, text, booleans, objects and complex numbers.

    ``np.asarray(complex, dtype=float)`` warns and drops the imaginary part;
    here it is a typed error. Finiteness is left to the caller (``inf`` is a
    valid bound).
    """
    check_rectangular(value, name)
    check_numeric(value, name, what=what)
    if np.iscomplexobj(value) or isinstance(value, complex):
        raise InvalidTypeError(f"{name} must be real; got complex entries. Pass real numbers.")
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidTypeError(f"{name} must be {what}; got {type(value).__name__} ({exc}).") from None


def as_real(value: Any, name: str, *, minimum: float | None = None, kind: str = "a finite real number") -> float:
    """Check that ``value`` is a finite real number (not a string, not a bool), optionally ``>= minimum``.

    ``kind`` is how the message names what is expected.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InvalidTypeError(f"{name} must be {kind} (int or float); got {value!r} ({type(value).__name__}).")
    value = float(value)
    if not np.isfinite(value):
        raise InvalidValueError(f"{name} must be {kind}; got {value}.")
    if minimum is not None and value < minimum:
        raise InvalidValueError(f"{name} must be >= {minimum:g}; got {value:g}.")
    return value


def check_quiet(options: dict, name: str) -> None:
    """Refuse solver settings that make a solver print (``verbose``, Clarabel's and cvxpy's): slspy never prints."""
    for key in ("verbose",):
        value = options.get(key)
        quiet = value is None or (isinstance(value, (bool, np.bool_, numbers.Integral)) and not value)
        if not quiet:
            raise InvalidValueError(
                f"{name}[{key!r}] = {options[key]!r} would make the solver print to the terminal, and slspy never "
                f"prints; drop {key!r} (the result's info reports the solver's status, iterations and times)."
            )


def as_choice(value: Any, name: str, choices: Any) -> str:
    """Check that ``value`` is one of the strings ``choices`` (an array or a number is a typed error, not a crash)."""
    if not isinstance(value, str):
        raise InvalidTypeError(f"{name} must be one of {tuple(choices)}; got {value!r} ({type(value).__name__}).")
    if value not in choices:
        raise InvalidValueError(f"{name} must be one of {tuple(choices)}; got {value!r}.")
    return value


def as_flag(value: Any, name: str) -> bool:
    """Check that ``value`` is ``True`` or ``False`` (a string such as ``"yes"`` or an int is refused)."""
    if not isinstance(value, (bool, np.bool_)):
        raise InvalidTypeError(f"{name} must be True or False; got {value!r} ({type(value).__name__}).")
    return bool(value)


def _read_number(path: str) -> float | None:
    """The number in a one-line file such as ``memory.max`` (``None``: absent, unreadable or ``max``)."""
    try:
        with open(path, encoding="ascii") as fh:
            text = fh.read().strip()
    except OSError:
        return None
    try:
        return float(text)
    except ValueError:
        return None


def _stat_field(path: str, field: str) -> float:
    """A field of a cgroup ``memory.stat`` file (0 when absent)."""
    try:
        with open(path, encoding="ascii") as fh:
            for line in fh:
                key, _, value = line.partition(" ")
                if key == field:
                    return float(value)
    except (OSError, ValueError):
        pass
    return 0.0


def _cgroup_headroom() -> float:
    """Bytes this process's memory cgroup (v2 or v1, as mounted in a container) can still take; ``inf`` if none.

    The page cache the kernel reclaims first (``inactive_file``) counts as free.
    """
    limit = _read_number("/sys/fs/cgroup/memory.max")  # v2
    if limit is not None:
        used = _read_number("/sys/fs/cgroup/memory.current") or 0.0
        used -= _stat_field("/sys/fs/cgroup/memory.stat", "inactive_file")
        return max(0.0, limit - max(used, 0.0))
    limit = _read_number("/sys/fs/cgroup/memory/memory.limit_in_bytes")  # v1 ("no limit" is about 2^63)
    if limit is not None and limit < 2.0**60:
        used = _read_number("/sys/fs/cgroup/memory/memory.usage_in_bytes") or 0.0
        used -= _stat_field("/sys/fs/cgroup/memory/memory.stat", "total_inactive_file")
        return max(0.0, limit - max(used, 0.0))
    return float("inf")


def _address_space_headroom() -> float:
    """Bytes of address space left under ``RLIMIT_AS`` (``ulimit -v``); ``inf`` without a limit."""
    try:
        import resource

        soft, _ = resource.getrlimit(resource.RLIMIT_AS)
    except (ImportError, OSError, ValueError, AttributeError):
        return float("inf")
    if soft == resource.RLIM_INFINITY or soft < 0:
        return float("inf")
    size = 0.0
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    size = float(line.split()[1]) * 1024.0
                    break
    except (OSError, ValueError):
        pass
    return max(0.0, float(soft) - size)


def available_memory() -> float:
    """Bytes of memory available to a new allocation now; ``inf`` when unknown.

    The smallest of the machine's ``MemAvailable``, what the process's memory
    cgroup still allows (a container's limit, which ``MemAvailable`` does not
    show) and the address space left under ``RLIMIT_AS`` (``ulimit -v``).
    The one reading of free memory (the solve paths, the controllers and the
    simulator all use it).
    """
    machine = float("inf")
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    machine = float(line.split()[1]) * 1024.0
                    break
    except (OSError, ValueError):
        pass
    if machine == float("inf"):
        try:
            machine = float(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (AttributeError, OSError, ValueError):
            pass
    return min(machine, _cgroup_headroom(), _address_space_headroom())


def format_bytes(value: float) -> str:
    """``1.5 GiB``-style text for a byte count."""
    if value != value or value == float("inf"):
        return "unlimited"
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if value >= size:
            return f"{value / size:.3g} {unit}"
    return f"{value:.0f} B"


def check_memory(needed: float, what: str, *, limit: float | None = None, advice: str = "") -> None:
    """Raise :class:`~slspy.ResourceLimitError` if ``needed`` bytes exceed ``limit``.

    ``limit=None`` means the memory available now (:func:`available_memory`).
    The message says what was to be allocated, both sizes, and ``advice``.
    """
    if limit is None:
        limit = available_memory()  # looked up at call time, so a test can monkeypatch it
    else:
        limit = as_positive_float(limit, "max_bytes")
    if needed > limit:
        raise ResourceLimitError(
            f"{what} would need {format_bytes(needed)} ({needed:.4g} bytes) but only {format_bytes(limit)} "
            f"is available. {advice}".rstrip()
        )


def to_dense(matrix: Any) -> np.ndarray:
    """Dense ndarray view of a dense or sparse matrix."""
    return matrix.toarray() if sp.issparse(matrix) else np.asarray(matrix)
