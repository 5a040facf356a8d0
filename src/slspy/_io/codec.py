"""The slspy file codec (private): value trees to JSON content plus numeric array members, and back.

The format is described in :mod:`slspy.persistence` (the public face of
these functions). The codec imports no class it saves: built-in controllers
and registered objects are found through :mod:`slspy._io.registry`, so every
component can save itself without an import cycle.
"""

from __future__ import annotations

import json
import numbers
import os
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._io.files import atomic_write, check_output_path
from slspy._io.npz import (
    _ARRAY_KINDS,
    _META_MEMBER,
    FORMAT_NAME,
    FORMAT_VERSION,
    SUFFIX,
    _parse_meta,
    _read_members,
    npz_path,
)
from slspy._io.registry import controller_bases, controller_classes, object_codec, object_codec_of_kind
from slspy._version import __version__
from slspy.exceptions import (
    DataFileError,
    InvalidTypeError,
    InvalidValueError,
    MissingDataFileError,
    NotSupportedError,
    OutputPathError,
    SLSpyError,
)
from slspy.fir import SparseFIRMap

__all__ = ["write_file", "read_file", "file_info", "FORMAT_VERSION"]

_TAGS = ("$array", "$scalar", "$tuple", "$sparse", "$sparse_fir", "$controller", "$object", "$dict")
_MAX_INT_DIGITS = 4300  # Python's json refuses longer integers (sys.get_int_max_str_digits)
_INT_LIMIT = 10**_MAX_INT_DIGITS


# ----------------------------------------------------------------------------- encoding


class _Encoder:
    """Turns a value tree into JSON content plus numbered array members.

    ``version`` is the oldest file format version that holds what was
    encoded so far (:data:`FORMAT_VERSION` at most): a file that uses none of
    the newer tags stays readable by an older slspy.
    """

    def __init__(self, what: str) -> None:
        self.what = what
        self.arrays: dict[str, np.ndarray] = {}
        self.version = 1
        self._seen: dict[int, tuple[np.ndarray, str]] = {}  # an array shared by two fields is stored once

    def _refuse(self, where: str, what: str, fix: str) -> InvalidValueError:
        return InvalidValueError(f"{self.what} must be JSON-serializable to save: {where} is {what}; {fix}")

    def _member(self, array: np.ndarray, where: str) -> str:
        if array.dtype.kind not in _ARRAY_KINDS or array.dtype.hasobject:
            raise self._refuse(where, f"an array of dtype {array.dtype}",
                               "only numeric arrays (bool, int, float, complex) can be saved. Convert it, or drop it "
                               "before saving.")
        if isinstance(array, np.ma.MaskedArray):  # its mask would be lost
            raise self._refuse(where, "a masked array", "its mask cannot be saved; save np.ma.filled(value) and "
                               "np.ma.getmaskarray(value) as two arrays instead.")
        seen = self._seen.get(id(array))
        if seen is not None and seen[0] is array:
            return seen[1]
        name = f"a{len(self.arrays)}"
        # stored as it is: numpy.save keeps the shape (0-d included), the dtype (byte order included) and the
        # Fortran order, and writes a non-contiguous view's values in C order (np.ascontiguousarray made 0-d 1-D)
        self.arrays[name] = array.view(np.ndarray) if type(array) is not np.ndarray else array
        self._seen[id(array)] = (array, name)
        return name

    def _sparse(self, matrix: Any, where: str) -> dict[str, Any]:
        csr = matrix if isinstance(matrix, sp.csr_array) else sp.csr_array(matrix)
        if csr.dtype.kind != "f":  # readers of version 1 took only float sparse data: they now say "upgrade"
            self.version = max(self.version, 2)
        return {
            "shape": [int(s) for s in csr.shape],
            "data": self._member(csr.data, f"{where}.data"),
            "indices": self._member(csr.indices, f"{where}.indices"),
            "indptr": self._member(csr.indptr, f"{where}.indptr"),
        }

    def encode(self, value: Any, where: str) -> Any:
        if value is None or type(value) is str:
            return value
        if isinstance(value, str):  # numpy.str_, a StrEnum, ...: saved as the plain string it is
            return str(value)
        if isinstance(value, np.generic):  # a numpy scalar keeps its dtype: a 0-d member
            if value.dtype.kind not in _ARRAY_KINDS:
                raise self._refuse(where, f"a numpy {type(value).__name__}",
                                   "only numeric numpy scalars (bool, int, float, complex) can be saved.")
            self.version = max(self.version, 2)
            return {"$scalar": self._member(np.asarray(value), where)}
        if isinstance(value, bool):
            return bool(value)
        if isinstance(value, int):
            if abs(value) >= _INT_LIMIT:
                raise self._refuse(where, f"an integer of more than {_MAX_INT_DIGITS} digits",
                                   "JSON readers refuse such integers; store it as a string.")
            return int(value)
        if isinstance(value, float):
            return float(value)
        if isinstance(value, numbers.Number):  # complex, Fraction, ...: converting would not be exact
            raise self._refuse(where, f"a {type(value).__name__}",
                               "only int, float and numpy numbers can be saved; convert it (for example to a "
                               "0-d numpy array) before saving.")
        if isinstance(value, np.ndarray):
            return {"$array": self._member(value, where)}
        if isinstance(value, SparseFIRMap):
            return {"$sparse_fir": [self._sparse(tap, f"{where}[{k}]") for k, tap in enumerate(value.taps)]}
        if sp.issparse(value):
            return {"$sparse": self._sparse(value, where)}
        bases = controller_bases()
        if bases and isinstance(value, bases):
            return {"$controller": controller_arguments(value, self, where)}
        codec = object_codec(type(value))
        if codec is not None:
            self.version = max(self.version, 2)
            try:
                fields = codec.fields(value)
            except SLSpyError:
                raise
            except Exception as exc:  # a registered codec that cannot describe this instance
                raise NotSupportedError(f"cannot save {where}: the {codec.kind} codec failed "
                                        f"({type(exc).__name__}: {exc}).") from None
            return {"$object": {"kind": codec.kind,
                                "fields": {k: self.encode(v, f"{where}.{k}") for k, v in fields.items()}}}
        if isinstance(value, Mapping):
            out = {}
            for key, item in value.items():
                if not isinstance(key, str):
                    raise self._refuse(where, f"a mapping with the key {key!r} ({type(key).__name__})",
                                       "keys must be strings.")
                out[str(key)] = self.encode(item, f"{where}[{key!r}]")
            return {"$dict": out} if any(k.startswith("$") for k in out) else out
        if isinstance(value, list):
            return [self.encode(item, f"{where}[{k}]") for k, item in enumerate(value)]
        if isinstance(value, tuple):
            return {"$tuple": [self.encode(item, f"{where}[{k}]") for k, item in enumerate(value)]}
        raise InvalidValueError(
            f"{self.what} must be JSON-serializable to save: {where} is a {type(value).__name__}; only numbers, "
            "strings, None, lists, tuples, dicts, numeric arrays, sparse matrices, SparseFIRMap, built-in "
            "controllers and the classes registered with slspy.persistence.register_object can be saved. Convert "
            "it (or drop it) before saving."
        )


def controller_arguments(controller: Any, encoder: _Encoder, where: str) -> dict[str, Any]:
    """The ``$controller`` record of a built-in controller: its kind and encoded constructor arguments."""
    classes = controller_classes()
    kind = type(controller).__name__
    if classes.get(kind) is not type(controller):
        raise NotSupportedError(
            f"cannot save {where}: {type(controller).__qualname__} is not a built-in controller "
            f"({', '.join(classes)}). Save its parameters yourself (for example with numpy.savez), or pickle it."
        )
    arguments = controller._init_arguments()
    record = {"kind": kind, "arguments": {k: encoder.encode(v, f"{where}.{k}") for k, v in arguments.items()}}
    if getattr(controller, "sampling_time", None) is not None:
        record["sampling_time"] = float(controller.sampling_time)
    return record


def write_file(path: Any, *, kind: str, content: Any, what: str | None = None) -> str:
    """Write ``content`` (a value tree) as an slspy file of ``kind``; return the path written.

    The path gets the suffix rule of :func:`npz_path` and is checked
    (:func:`slspy._io.files.check_output_path`) before anything is encoded; a
    value that cannot be saved raises :class:`~slspy.InvalidValueError`
    before anything is written; the write itself is atomic.

    See Also
    --------
    read_file : reads the file back.
    file_info : the metadata of the file, without decoding it.
    register_object : makes another class savable inside the content.

    Examples
    --------
    A value tree written and read back (arrays come back read-only):

    >>> import os, tempfile
    >>> import numpy as np
    >>> from slspy.persistence import read_file, write_file
    >>> gain = np.array([[1.0, 2.0], [3.0, 4.0]])
    >>> path = write_file(os.path.join(tempfile.mkdtemp(), "gain"), kind="doc.Gain", content={"K": gain, "note": "lqr"})
    >>> os.path.basename(path)
    'gain.npz'
    >>> kind, content = read_file(path, kinds=("doc.Gain",), expected="a gain")
    >>> kind, bool(np.array_equal(content["K"], gain)), content["note"], content["K"].flags.writeable
    ('doc.Gain', True, 'lqr', False)
    """
    if not isinstance(kind, str) or not kind:
        raise InvalidTypeError(f"kind must be a non-empty string naming what the file holds; got {kind!r}.")
    if what is not None and not isinstance(what, str):
        raise InvalidTypeError(f"what must be a string or None; got {type(what).__name__}.")
    target = npz_path(path)
    if os.path.isdir(os.fspath(path)):  # save(folder) would write folder.npz beside it, not a file inside it
        raise OutputPathError(
            f"cannot write {os.fspath(path)!r}: it is a folder; give a file name inside it (or end the name with "
            f"{SUFFIX} to write {target!r})."
        )
    target = check_output_path(target)
    encoder = _Encoder(what or kind)
    tree = encoder.encode(content, what or kind)
    meta = {
        "format": FORMAT_NAME,
        "format_version": encoder.version,  # the oldest version that holds this content
        "slspy_version": __version__,
        "kind": kind,
        "arrays": {name: {"dtype": a.dtype.str, "shape": list(a.shape)} for name, a in encoder.arrays.items()},
        "content": tree,
    }
    members = {**encoder.arrays, _META_MEMBER: np.array(json.dumps(meta))}
    return atomic_write(target, lambda handle: np.savez(handle, **members), binary=True)


def file_info(path: Any) -> dict[str, Any]:
    """The metadata of an slspy file (format, versions, kind, declared arrays), after checking the whole file.

    Raises :class:`~slspy.exceptions.DataFileError` for a damaged or foreign file.

    See Also
    --------
    read_file : decodes the content too.
    write_file : writes the metadata it returns.

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np
    >>> from slspy.persistence import FORMAT_NAME, file_info, write_file
    >>> path = write_file(os.path.join(tempfile.mkdtemp(), "gain"), kind="doc.Gain", content={"K": np.eye(2)})
    >>> info = file_info(path)
    >>> info["kind"], info["format"] == FORMAT_NAME, [a["shape"] for a in info["arrays"].values()]
    ('doc.Gain', True, [[2, 2]])
    """
    try:
        path = npz_path(path)
    except OutputPathError as exc:
        raise MissingDataFileError(str(exc)) from None
    members = _read_members(path)
    if _META_MEMBER not in members:
        raise DataFileError(f"{path!r} is not an slspy file: it has no {_META_MEMBER!r} member.")
    meta = _parse_meta(path, members)
    return {k: v for k, v in meta.items() if k != "content"}


def read_file(
    path: Any,
    *,
    kinds: tuple[str, ...] | Callable[[str], bool],
    expected: str,
    legacy: Callable[[str, dict[str, np.ndarray]], Any] | None = None,
) -> tuple[str, Any]:
    """Read an slspy file; return ``(kind, content)`` with the tree decoded.

    ``kinds`` lists the kinds accepted (or is a predicate); ``expected``
    names them in the error for another kind. ``legacy(path, members)``
    decodes a file without metadata (format version 0), or ``None``.
    Decoded arrays are read-only copies; sparse maps stay sparse.

    See Also
    --------
    write_file : writes such a file.
    load : reads any slspy result or controller by its kind.

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np
    >>> from slspy.persistence import read_file, write_file
    >>> gain = np.array([[1.0, 2.0], [3.0, 4.0]])
    >>> path = write_file(os.path.join(tempfile.mkdtemp(), "gain"), kind="doc.Gain", content={"K": gain, "note": "lqr"})
    >>> os.path.basename(path)
    'gain.npz'
    >>> kind, content = read_file(path, kinds=("doc.Gain",), expected="a gain")
    >>> kind, bool(np.array_equal(content["K"], gain)), content["note"], content["K"].flags.writeable
    ('doc.Gain', True, 'lqr', False)
    """
    if not callable(kinds) and not (isinstance(kinds, (tuple, list, set, frozenset))
                                    and all(isinstance(k, str) for k in kinds)):
        raise InvalidTypeError(f"kinds must be a tuple of kind names or a predicate; got {type(kinds).__name__}.")
    if not isinstance(expected, str):
        raise InvalidTypeError(f"expected must be a string (what the file should hold); got {type(expected).__name__}.")
    try:
        path = npz_path(path)
    except OutputPathError as exc:  # the same rule as saving, but a reader's error type
        raise MissingDataFileError(str(exc)) from None
    members = _read_members(path, expected)
    if _META_MEMBER not in members:
        if legacy is not None:
            return "legacy", legacy(path, members)
        raise DataFileError(f"{path!r} is not {expected} file: it has no slspy metadata (written by something else).")
    meta = _parse_meta(path, members)
    kind = meta["kind"]
    accepted = kinds(kind) if callable(kinds) else kind in kinds
    if not accepted:
        raise DataFileError(
            f"{path!r} holds a {kind}, not {expected}; load it with {kind}.load (or slspy.persistence.load)."
        )
    try:
        return kind, _Decoder(path, members).decode(meta["content"])
    except RecursionError:
        raise DataFileError(f"{path!r} is damaged: its content is nested too deeply to be an {kind}.") from None
    except SLSpyError as exc:
        if isinstance(exc, DataFileError):
            raise
        raise DataFileError(f"{path!r} holds an invalid {kind}: {exc}") from None


class _Decoder:
    def __init__(self, path: str, members: dict[str, np.ndarray]) -> None:
        self.path = path
        self.members = members
        self._arrays: dict[str, np.ndarray] = {}

    def fail(self, what: str) -> DataFileError:
        return DataFileError(f"{self.path!r} is damaged: {what.rstrip('.')}.")

    def array(self, name: Any) -> np.ndarray:
        if not isinstance(name, str) or name not in self.members:
            raise self.fail(f"it refers to a missing array {name!r}")
        if name not in self._arrays:  # one read-only array per member, shared like the saved arrays were
            out = self.members[name]  # read from the file for this call alone: no copy needed
            out.flags.writeable = False
            self._arrays[name] = out
        return self._arrays[name]

    def sparse(self, spec: Any) -> sp.csr_array:
        if not isinstance(spec, dict) or set(spec) != {"shape", "data", "indices", "indptr"}:
            raise self.fail("a sparse matrix record is malformed")
        shape = spec["shape"]
        if not (isinstance(shape, list) and len(shape) == 2 and all(type(s) is int and s >= 0 for s in shape)):
            raise self.fail(f"a sparse matrix has the invalid shape {shape!r}")
        data, indices, indptr = (self.array(spec[k]) for k in ("data", "indices", "indptr"))
        if data.dtype.kind not in _ARRAY_KINDS or indices.dtype.kind not in "iu" or indptr.dtype.kind not in "iu":
            raise self.fail("a sparse matrix has non-numeric data or non-integer indices")
        try:
            matrix = sp.csr_array((data, indices, indptr), shape=tuple(shape), copy=False)
            matrix.check_format(full_check=True)
        except (ValueError, TypeError) as exc:
            raise self.fail(f"a sparse matrix is inconsistent ({exc})") from None
        for part in (matrix.data, matrix.indices, matrix.indptr):
            part.flags.writeable = False
        return matrix

    def decode(self, node: Any) -> Any:
        if node is None or isinstance(node, (bool, int, float, str)):
            return node
        if isinstance(node, list):
            return [self.decode(item) for item in node]
        if not isinstance(node, dict):
            raise self.fail(f"unexpected content {type(node).__name__}")
        tag = next(iter(node)) if len(node) == 1 else None
        if tag not in _TAGS:
            return {key: self.decode(item) for key, item in node.items()}
        body = node[tag]
        if tag == "$array":
            return self.array(body)
        if tag == "$scalar":
            array = self.array(body)
            if array.ndim != 0:
                raise self.fail(f"a numpy scalar record refers to an array of shape {array.shape}")
            return array[()]
        if tag == "$object":
            return self.object(body)
        if tag == "$tuple":
            if not isinstance(body, list):
                raise self.fail("a tuple record is not a list")
            return tuple(self.decode(item) for item in body)
        if tag == "$dict":
            if not isinstance(body, dict):
                raise self.fail("a mapping record is not an object")
            return {key: self.decode(item) for key, item in body.items()}
        if tag == "$sparse":
            return self.sparse(body)
        if tag == "$sparse_fir":
            if not isinstance(body, list):
                raise self.fail("a sparse FIR map record is not a list")
            return SparseFIRMap([self.sparse(tap) for tap in body])
        return self.controller(body)

    def object(self, body: Any) -> Any:
        kind = body.get("kind") if isinstance(body, dict) else None
        if not isinstance(kind, str) or set(body) != {"kind", "fields"} or not isinstance(body["fields"], dict):
            raise self.fail("an object record is malformed")
        codec = object_codec_of_kind(kind)
        if codec is None:
            raise self.fail(f"it holds an object of the kind {kind!r}, which this slspy does not know; upgrade "
                            "slspy (or import the module that registers it)")
        fields = {key: self.decode(item) for key, item in body["fields"].items()}
        try:
            return codec.build(fields)
        except DataFileError as exc:
            raise self.fail(str(exc)) from None
        except (SLSpyError, ValueError, TypeError, IndexError, KeyError, AttributeError, ArithmeticError) as exc:
            raise self.fail(f"the {kind} record does not make a valid {codec.cls.__name__} "
                            f"({type(exc).__name__}: {str(exc).rstrip('.')})") from None

    def controller(self, body: Any) -> Any:
        classes = controller_classes()
        kind = body.get("kind") if isinstance(body, dict) else None
        if not isinstance(kind, str) or kind not in classes or not isinstance(body.get("arguments"), dict):
            raise self.fail(f"a controller record is malformed or of an unknown kind {kind!r}")
        cls = classes[body["kind"]]
        arguments = {key: self.decode(item) for key, item in body["arguments"].items()}
        try:
            controller = cls._from_arguments(arguments)
        except DataFileError as exc:
            raise self.fail(str(exc)) from None
        except (ValueError, TypeError, IndexError, KeyError, AttributeError, ArithmeticError) as exc:
            # a constructor meeting values of a type save() never writes (a string for a matrix, ...)
            raise self.fail(f"the {cls.__name__} record does not make a valid controller "
                            f"({type(exc).__name__}: {exc})") from None
        saved = controller._init_arguments()
        for key, value in arguments.items():  # save() wrote exactly these: anything else was not written by it
            if not _identical(value, saved.get(key)):
                raise self.fail(
                    f"the {cls.__name__} argument {key} is {_describe(value)}, which save() never writes "
                    f"(the controller holds {_describe(saved.get(key))})"
                )
        dt = body.get("sampling_time")
        if dt is not None:
            if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (np.isfinite(dt) and dt > 0):
                raise self.fail(f"a controller's sampling_time must be a positive number; got {dt!r}")
            controller.sampling_time = float(dt)
        return controller


def _describe(value: Any) -> str:
    if isinstance(value, np.ndarray):
        return f"an array of dtype {value.dtype} and shape {value.shape}"
    if isinstance(value, SparseFIRMap):
        return f"a sparse FIR map of shape {value.shape}"
    return f"a {type(value).__name__}"


def _identical(a: Any, b: Any) -> bool:
    """Whether ``a`` (decoded from a file) is what ``save()`` writes for ``b``: same types, same values and bytes."""
    if isinstance(a, np.generic):
        return type(a) is type(b) and bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc")))
    if isinstance(a, SparseFIRMap):
        return (isinstance(b, SparseFIRMap) and len(a.taps) == len(b.taps)
                and all(x.shape == y.shape and all(_identical(getattr(x, k), getattr(y, k))
                                                   for k in ("data", "indices", "indptr"))
                        for x, y in zip(a.taps, b.taps)))
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(_identical(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float) and np.isnan(a):
        return bool(np.isnan(b))
    return type(a) is type(b) and a == b
