"""The slspy file format: one ``.npz`` archive of numeric arrays plus one JSON metadata member.

Every object that slspy saves (:class:`~slspy.SimulationResult`,
:class:`~slspy.SynthesisResult`, the built-in controllers) is written by
:func:`write_file` and read by :func:`read_file`:

* The file is a zip archive as written by :func:`numpy.savez`, so
  ``numpy.load(path)`` opens it too. Array members are named ``a0``, ``a1``,
  ...; they hold numbers only (bool, int, float or complex), never Python
  objects, and are read with ``allow_pickle=False``, so loading never
  executes code from the file.
* The member ``slspy_metadata`` is a 0-d string array holding one JSON object::

      {"format": "slspy", "format_version": 2, "slspy_version": "0.1.0",
       "kind": "SynthesisResult", "arrays": {"a0": {"dtype": "<f8", "shape": [21, 10, 10]}, ...},
       "content": {...}}

  ``content`` is the object's tree: numbers, strings, ``null``, lists and
  objects as in JSON, and tagged objects for the rest: ``{"$array": "a0"}``
  (an array member, stored as it is: shape, dtype and bytes), ``{"$scalar":
  "a1"}`` (a numpy scalar, a 0-d member), ``{"$tuple": [...]}``, ``{"$sparse": {...}}`` (a CSR
  matrix as ``data``, ``indices``, ``indptr`` members and its shape),
  ``{"$sparse_fir": [...]}`` (a :class:`~slspy.fir.SparseFIRMap`, one
  ``$sparse`` per tap, never densified), ``{"$controller": {"kind": ...,
  "arguments": {...}}}`` (a built-in controller by its constructor
  arguments), ``{"$object": {"kind": ..., "fields": {...}}}`` (an object of
  a class registered with :func:`register_object`) and ``{"$dict": {...}}``
  (a mapping with a key starting with ``$``).

Paths follow one rule in saving and loading: ``.npz`` is appended when the
path does not end with it (:func:`npz_path`), so ``save("run")`` and
``load("run")`` name the same file ``run.npz``. Writes are atomic
(:func:`slspy._io.atomic_write`). Every problem met while reading raises
:class:`~slspy.exceptions.DataFileError` (or its subclass
:class:`~slspy.exceptions.MissingDataFileError` for a missing file) naming
the file and the fix.

Version policy: ``format_version`` grows when the layout changes in a way an
older reader would misread; a reader refuses versions newer than
:data:`FORMAT_VERSION` (upgrade slspy) and reads every older one. A file is
written with the oldest version that holds its content (version 2 added
``$scalar``, ``$object`` and sparse data other than float), so files without
them stay readable by older releases. Everything :func:`write_file` accepts is read back exactly (the
same types, dtypes, shapes and bytes; sparse matrices as ``csr_array``);
what it cannot read back exactly it refuses before the file is created.
``SimulationResult`` files written before the format existed (the five
signals and a ``metadata`` string member) are read as version 0.

Examples
--------
>>> import os, tempfile
>>> import slspy
>>> system = slspy.systems.chain(n=3)
>>> result = slspy.LQR().solve(system)
>>> folder = tempfile.mkdtemp()
>>> path = result.save(os.path.join(folder, "lqr"))   # writes lqr.npz
>>> back = slspy.SynthesisResult.load(path)
>>> bool((back.values["P"] == result.values["P"]).all())
True
"""

from __future__ import annotations

import json
import numbers
import os
import zipfile
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._io import atomic_write, check_output_path
from slspy._validation import check_memory
from slspy.exceptions import (
    DataFileError,
    InvalidTypeError,
    InvalidValueError,
    MissingDataFileError,
    NotSupportedError,
    OutputPathError,
    ResourceLimitError,
    SLSpyError,
)
from slspy.fir import SparseFIRMap

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "SUFFIX", "npz_path", "load", "file_info", "write_file", "read_file",
           "register_object"]

#: The ``format`` entry of every slspy file.
FORMAT_NAME = "slspy"
#: The newest file format version this slspy writes and reads.
FORMAT_VERSION = 2
#: The suffix of slspy files (appended when missing, in saving and loading alike).
SUFFIX = ".npz"

_META_MEMBER = "slspy_metadata"
_ARRAY_KINDS = "biufc"  # bool, signed, unsigned, float, complex: never objects or strings
_TAGS = ("$array", "$scalar", "$tuple", "$sparse", "$sparse_fir", "$controller", "$object", "$dict")
_MAX_INT_DIGITS = 4300  # Python's json refuses longer integers (sys.get_int_max_str_digits)
_INT_LIMIT = 10**_MAX_INT_DIGITS


# ----------------------------------------------------------------------------- paths


def npz_path(path: Any) -> str:
    """``path`` as a string with ``.npz`` appended unless it already ends with it (case-insensitive).

    The one suffix rule of saving and loading: ``save("run")`` writes
    ``run.npz`` and ``load("run")`` reads ``run.npz``. A non-path raises
    :class:`~slspy.InvalidValueError`; an empty path an
    :class:`~slspy.OutputPathError`.
    """
    try:
        text = os.fspath(path)
    except TypeError:
        raise InvalidValueError(f"a file path must be a string or os.PathLike; got {type(path).__name__}.") from None
    if isinstance(text, bytes):
        text = os.fsdecode(text)
    if not text.strip():
        raise OutputPathError("the file path is empty; give a file name such as 'result.npz'.")
    if text.endswith((os.sep, "/")) or os.path.basename(text) in (".", ".."):
        raise OutputPathError(f"{text!r} names a folder; give a file name inside it, such as 'result.npz'.")
    return text if text.lower().endswith(SUFFIX) else text + SUFFIX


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
        from slspy.controllers.base import ControllerModel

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
        if isinstance(value, ControllerModel):
            return {"$controller": controller_arguments(value, self, where)}
        codec = _object_codec(type(value))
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


# ----------------------------------------------------------------------------- registered objects


@dataclass(frozen=True)
class _ObjectCodec:
    cls: type
    kind: str
    fields: Callable[[Any], dict[str, Any]]
    build: Callable[[dict[str, Any]], Any]


_CODECS_BY_TYPE: dict[type, _ObjectCodec] = {}
_CODECS_BY_KIND: dict[str, _ObjectCodec] = {}
#: Modules whose import registers the built-in object codecs (imported on first need, never at import time).
_CODEC_MODULES = ("slspy.mpc.controller",)
_codecs_loaded = False


def register_object(cls: type, *, fields: Callable[[Any], dict[str, Any]], build: Callable[[dict[str, Any]], Any],
                    kind: str | None = None) -> None:
    """Make instances of ``cls`` (exactly that class, not its subclasses) savable inside slspy files.

    ``fields(obj)`` returns a dict of str to values that can be saved
    (numbers, arrays, sparse matrices, other registered objects, ...);
    ``build(fields)`` rebuilds the object from that dict read back from a file
    (read-only arrays; its typed errors become
    :class:`~slspy.exceptions.DataFileError`). The file stores
    ``{"$object": {"kind": kind, "fields": {...}}}``; ``kind`` defaults to
    ``cls.__name__`` and names the record in files, so keep it stable.
    A subclass is not covered (it may hold more state): register it too.

    Registering a class again (a re-run notebook cell, a reloaded module:
    same module and name) replaces its entry; another class under a kind
    already taken raises :class:`~slspy.InvalidValueError`.

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np, slspy
    >>> from slspy.persistence import register_object
    >>> class Box:
    ...     def __init__(self, lower, upper):
    ...         self.lower, self.upper = lower, upper
    >>> register_object(Box, fields=lambda b: {"lower": b.lower, "upper": b.upper},
    ...                 build=lambda f: Box(f["lower"], f["upper"]), kind="doc.Box")
    >>> history = slspy.Simulator(system=slspy.systems.chain(n=2), horizon=3).run()
    >>> tagged = slspy.SimulationResult(**{n: getattr(history, n) for n in "xyzuw"},
    ...                                 metadata={"box": Box(np.zeros(2), np.ones(2))})
    >>> back = slspy.SimulationResult.load(tagged.save(os.path.join(tempfile.mkdtemp(), "run")))
    >>> type(back.metadata["box"]).__name__, back.metadata["box"].upper.tolist()
    ('Box', [1.0, 1.0])
    """
    if not isinstance(cls, type):
        raise InvalidTypeError(f"cls must be a class; got {type(cls).__name__}.")
    kind = cls.__name__ if kind is None else kind
    if not isinstance(kind, str) or not kind:
        raise InvalidTypeError(f"kind must be a non-empty string; got {kind!r}.")
    if not (callable(fields) and callable(build)):
        raise InvalidTypeError("fields and build must be callables: fields(obj) -> dict, build(dict) -> obj.")
    other = _CODECS_BY_KIND.get(kind)
    same = other is not None and (other.cls.__module__, other.cls.__qualname__) == (cls.__module__, cls.__qualname__)
    if other is not None and not same:
        raise InvalidValueError(f"the kind {kind!r} is registered for {other.cls.__qualname__} already; give "
                                f"{cls.__qualname__} another kind.")
    codec = _ObjectCodec(cls, kind, fields, build)
    if other is not None:
        _CODECS_BY_TYPE.pop(other.cls, None)
    _CODECS_BY_TYPE[cls] = codec
    _CODECS_BY_KIND[kind] = codec


def _load_codecs() -> None:
    global _codecs_loaded
    if not _codecs_loaded:
        import importlib

        for module in _CODEC_MODULES:
            importlib.import_module(module)
        _codecs_loaded = True


def _object_codec(cls: type) -> _ObjectCodec | None:
    if cls not in _CODECS_BY_TYPE:
        _load_codecs()
    return _CODECS_BY_TYPE.get(cls)


def controller_arguments(controller: Any, encoder: _Encoder, where: str) -> dict[str, Any]:
    """The ``$controller`` record of a built-in controller: its kind and encoded constructor arguments."""
    classes = _controller_classes()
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


def _controller_classes() -> dict[str, type]:
    from slspy.controllers.iop import IOPController
    from slspy.controllers.linear import StateSpaceController, StaticController
    from slspy.controllers.sls import SLSOutputFeedbackController, SLSStateFeedbackController
    from slspy.mpc.controller import MPCController

    return {
        c.__name__: c
        for c in (
            StaticController,
            StateSpaceController,
            SLSStateFeedbackController,
            SLSOutputFeedbackController,
            IOPController,
            MPCController,
        )
    }


def write_file(path: Any, *, kind: str, content: Any, what: str | None = None) -> str:
    """Write ``content`` (a value tree) as an slspy file of ``kind``; return the path written.

    The path gets the suffix rule of :func:`npz_path` and is checked
    (:func:`slspy._io.check_output_path`) before anything is encoded; a
    value that cannot be saved raises :class:`~slspy.InvalidValueError`
    before anything is written; the write itself is atomic.
    """
    from slspy import __version__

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


# ----------------------------------------------------------------------------- reading


def _read_array(stream: Any, info: zipfile.ZipInfo, shown: str) -> np.ndarray:
    """One ``.npy`` member, streamed from the archive into a new array after its header is checked.

    The header's dtype and shape must account for exactly the member's size,
    so a damaged or hostile header (a shape of terabytes, or one the data
    cannot fill) is refused before anything is allocated; object dtypes are
    refused without unpickling anything.
    """
    name = info.filename
    fmt = np.lib.format
    try:
        version = fmt.read_magic(stream)
        if version not in ((1, 0), (2, 0)):
            raise DataFileError(f"{shown}: member {name!r} is an .npy array of version {version}, which slspy "
                                "never writes; it is not an slspy file.")
        read_header = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
        shape, fortran, dtype = read_header(stream)
    except (SLSpyError, zipfile.BadZipFile):
        raise
    except Exception as exc:  # numpy parses the header with ast and tokenize: any of their errors means damage
        raise DataFileError(f"{shown}: member {name!r} has a damaged array header ({type(exc).__name__}: {exc}); "
                            "the file is damaged. Save it again.") from None
    if dtype.hasobject:
        raise DataFileError(
            f"{shown} holds Python objects in member {name!r}; slspy never loads pickled data (it could run code). "
            "Only files written by save() can be loaded."
        )
    if any(int(size) < 0 for size in shape):
        raise DataFileError(f"{shown}: member {name!r} declares the negative shape {list(shape)}; the file is "
                            "damaged. Save it again.")
    count = 1
    for size in shape:
        count *= int(size)
    nbytes = count * dtype.itemsize
    header = stream.tell()
    if header + nbytes != info.file_size:
        raise DataFileError(
            f"{shown}: member {name!r} declares {dtype.str} {list(shape)} ({nbytes} bytes of data) but holds "
            f"{info.file_size - header} bytes; the file is truncated or damaged. Save it again."
        )
    flat = np.empty(count, dtype=dtype)
    view = flat.view(np.uint8)  # the bytes of any fixed-size dtype
    filled = 0
    while filled < nbytes:
        got = stream.readinto(view[filled:])
        if not got:
            raise DataFileError(f"{shown}: member {name!r} ends early; the file is truncated. Save it again.")
        filled += got
    if stream.read(1):  # also the read that checks the CRC when the data ended exactly
        raise DataFileError(f"{shown}: member {name!r} is longer than its header says; the file is damaged.")
    if fortran:
        return flat.reshape(shape[::-1]).transpose()
    return flat.reshape(shape)


def _read_members(path: str, expected: str = "an slspy", *, only: str | None = None) -> dict[str, np.ndarray]:
    """Every member of the archive at ``path``, each read in full (so every CRC is checked).

    With ``only``, just that member (when present): how :func:`load` reads the
    kind before the loader reads the whole file once. The total size the
    members declare is checked against the free memory before reading
    (:class:`~slspy.ResourceLimitError`).
    """
    shown = repr(path)
    if not os.path.exists(path):
        hint = ""
        bare = path[: -len(SUFFIX)]
        if bare and os.path.isdir(bare):
            hint = f" ({bare!r} is a folder: give the path of a file inside it)"
        elif bare and os.path.isfile(bare):
            hint = f" ({bare!r} exists, but slspy files end in {SUFFIX}: rename it)"
        raise MissingDataFileError(f"no such file: {shown}{hint}; check the path (save() writes it with {SUFFIX}).")
    if os.path.isdir(path):
        raise DataFileError(f"{shown} is a folder, not a file; give the path of a file written by save().")
    if not os.path.isfile(path):
        raise DataFileError(f"{shown} is not a regular file (a device or a pipe); give the path of a file written "
                            "by save().")
    try:
        size = os.path.getsize(path)
        if size == 0:
            raise DataFileError(f"{shown} is empty (0 bytes): it was not written completely; save it again.")
        members: dict[str, np.ndarray] = {}
        with open(path, "rb") as handle, zipfile.ZipFile(handle) as archive:
            infos = archive.infolist()
            for info in infos:
                if not info.filename.endswith(".npy"):
                    raise DataFileError(
                        f"{shown} has a member {info.filename!r} that is not an array; it is not an slspy file."
                    )
            if only is not None:
                infos = [info for info in infos if info.filename == only + ".npy"]
            check_memory(float(sum(info.file_size for info in infos)), f"loading {shown}",
                         advice="Load it on a machine with more memory.")
            for info in infos:
                with archive.open(info) as stream:
                    members[info.filename[:-4]] = _read_array(stream, info, shown)
        return members
    except SLSpyError:
        raise
    except zipfile.BadZipFile as exc:
        if "CRC" in str(exc):
            raise DataFileError(f"{shown} is corrupted ({exc}): the file is damaged; save it again.") from None
        raise DataFileError(
            f"{shown} is not {expected} file, or it is truncated or damaged (not a readable zip archive: {exc}); "
            "if save() wrote it, save it again."
        ) from None
    except (EOFError, zlib.error) as exc:
        raise DataFileError(f"{shown} is truncated or damaged ({type(exc).__name__}: {exc}); save it again.") from None
    except PermissionError:
        raise DataFileError(f"{shown} cannot be read: permission denied; check its permissions.") from None
    except MemoryError:
        raise ResourceLimitError(f"loading {shown} ran out of memory; load it on a machine with more memory.") from None
    except (ValueError, OSError, NotImplementedError, RuntimeError, TypeError, SyntaxError) as exc:
        raise DataFileError(
            f"{shown} cannot be read as {expected} file ({type(exc).__name__}: {exc}); it is damaged or was not "
            "written by save(): save it again."
        ) from None


def _json(path: str, text: str) -> Any:
    """``text`` parsed as JSON; :class:`~slspy.exceptions.DataFileError` for anything that is not valid JSON.

    Besides syntax errors, that is nesting too deep for Python's parser and
    integers too long to convert (hostile metadata): never a RecursionError
    or ValueError of the parser.
    """
    try:
        return json.loads(text)
    except (ValueError, RecursionError) as exc:  # JSONDecodeError is a ValueError
        reason = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
        raise DataFileError(f"{path!r} has invalid JSON metadata ({reason}); the file is damaged, save it again.") \
            from None


def _parse_meta(path: str, members: dict[str, np.ndarray]) -> dict[str, Any]:
    shown = repr(path)
    raw = members.pop(_META_MEMBER)
    if raw.dtype.kind != "U" or raw.ndim != 0:
        raise DataFileError(f"{shown} has a malformed metadata member (dtype {raw.dtype}, shape {raw.shape}).")
    meta = _json(path, str(raw))
    if not isinstance(meta, dict):
        raise DataFileError(f"{shown} has metadata that is not a JSON object; it is not an slspy file.")
    if meta.get("format") != FORMAT_NAME:
        raise DataFileError(f"{shown} is not an slspy file (format {meta.get('format')!r}, expected {FORMAT_NAME!r}).")
    version = meta.get("format_version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise DataFileError(f"{shown} has an invalid format_version {version!r}; the file is damaged.")
    if version > FORMAT_VERSION:
        raise DataFileError(
            f"{shown} was written by a newer slspy ({meta.get('slspy_version', '?')}, file format version "
            f"{version}); this slspy reads format versions up to {FORMAT_VERSION}: upgrade slspy to load it."
        )
    if not isinstance(meta.get("kind"), str) or not isinstance(meta.get("arrays"), dict) or "content" not in meta:
        raise DataFileError(f"{shown} has incomplete metadata (kind, arrays or content missing); the file is damaged.")
    declared = meta["arrays"]
    if set(declared) != set(members):
        raise DataFileError(
            f"{shown} does not hold the arrays its metadata declares (missing {sorted(set(declared) - set(members))}, "
            f"unexpected {sorted(set(members) - set(declared))}); the file is damaged."
        )
    for name, spec in declared.items():
        array = members[name]
        ok = isinstance(spec, dict) and spec.get("dtype") == array.dtype.str and spec.get("shape") == list(array.shape)
        if not ok or array.dtype.kind not in _ARRAY_KINDS:
            raise DataFileError(
                f"{shown}: member {name!r} has dtype {array.dtype.str} and shape {list(array.shape)}, but the "
                f"metadata declares {spec!r}; the file is damaged."
            )
    return meta


def file_info(path: Any) -> dict[str, Any]:
    """The metadata of an slspy file (format, versions, kind, declared arrays), after checking the whole file.

    Raises :class:`~slspy.exceptions.DataFileError` for a damaged or foreign file.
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


def load(path: Any) -> Any:
    """Whatever slspy object the file at ``path`` holds (a result or a controller), read-only.

    The same as ``SimulationResult.load``, ``SynthesisResult.load`` or
    ``ControllerModel.load``, chosen by the file's ``kind``.

    Examples
    --------
    >>> import os, tempfile
    >>> import slspy
    >>> from slspy.persistence import load
    >>> path = slspy.StaticController([[2.0]]).save(os.path.join(tempfile.mkdtemp(), "gain"))
    >>> load(path)
    StaticController(n_measurements=1, n_controls=1)
    """
    from slspy.controllers.base import ControllerModel
    from slspy.simulation.result import SimulationResult
    from slspy.synthesis.result import SynthesisResult

    try:
        target = npz_path(path)
    except OutputPathError as exc:
        raise MissingDataFileError(str(exc)) from None
    members = _read_members(target, only=_META_MEMBER)  # the kind only: the loader below reads the file once
    if _META_MEMBER not in members:  # a first-release SimulationResult file, or a foreign one
        return SimulationResult.load(path)
    raw = members[_META_MEMBER]
    meta = _json(target, str(raw)) if raw.dtype.kind == "U" and raw.ndim == 0 else None
    kind = meta.get("kind") if isinstance(meta, dict) else None
    if not isinstance(kind, str):  # the loader says what is wrong
        return SimulationResult.load(path)
    if kind == "SimulationResult":
        return SimulationResult.load(path)
    if kind == "SynthesisResult":
        return SynthesisResult.load(path)
    if kind in _controller_classes():
        return ControllerModel.load(path)
    raise DataFileError(f"{npz_path(path)!r} holds a {kind!r}, which this slspy cannot load; upgrade slspy.")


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
        if isinstance(kind, str) and kind not in _CODECS_BY_KIND:
            _load_codecs()
        if not isinstance(kind, str) or set(body) != {"kind", "fields"} or not isinstance(body["fields"], dict):
            raise self.fail("an object record is malformed")
        codec = _CODECS_BY_KIND.get(kind)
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
        classes = _controller_classes()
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


def frozen_copy(value: Any, *, copy: bool = True) -> Any:
    """``value`` made read-only: mappings become read-only proxies, arrays and sparse FIR taps read-only.

    With ``copy`` (the default) arrays are copied first; without, they are
    marked in place (what :class:`~slspy.SynthesisResult` does with the maps it
    owns). Lists and tuples are walked so that arrays inside them are marked
    too (the containers keep their type, so ``info["x"] == [...]`` still compares).
    """
    if isinstance(value, np.ndarray):
        out = np.array(value) if copy else value
        out.flags.writeable = False
        return out
    if isinstance(value, SparseFIRMap):  # large designs: every tap's arrays read-only too
        for tap in value.taps:
            for array in (tap.data, tap.indices, tap.indptr):
                array.flags.writeable = False
        return value
    if isinstance(value, Mapping):
        return MappingProxyType({key: frozen_copy(item, copy=copy) for key, item in value.items()})
    if type(value) is list:
        return [frozen_copy(item, copy=copy) for item in value]
    if type(value) is tuple:
        return tuple(frozen_copy(item, copy=copy) for item in value)
    return value


def thawed(value: Any) -> Any:
    """The picklable twin of :func:`frozen_copy`: read-only proxies back to plain dicts (for pickling and JSON)."""
    if isinstance(value, MappingProxyType):
        return {key: thawed(item) for key, item in value.items()}
    if type(value) is list:
        return [thawed(item) for item in value]
    if type(value) is tuple:
        return tuple(thawed(item) for item in value)
    return value
