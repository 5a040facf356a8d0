"""The slspy file container (private): an ``.npz`` zip archive of ``.npy`` members, read defensively.

The format itself is described in :mod:`slspy.persistence`. This module knows
the archive only: the suffix rule (:func:`npz_path`), reading every member
with its header checked before anything is allocated (:func:`_read_members`)
and parsing the JSON metadata member (:func:`_parse_meta`). What the members
mean is the codec's business (:mod:`slspy._io.codec`).
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from typing import Any

import numpy as np

from slspy._validation import check_memory
from slspy.exceptions import (
    DataFileError,
    InvalidValueError,
    MissingDataFileError,
    OutputPathError,
    ResourceLimitError,
    SLSpyError,
)

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "SUFFIX", "npz_path"]

#: The ``format`` entry of every slspy file.
FORMAT_NAME = "slspy"
#: The newest file format version this slspy writes and reads.
FORMAT_VERSION = 2
#: The suffix of slspy files (appended when missing, in saving and loading alike).
SUFFIX = ".npz"

_META_MEMBER = "slspy_metadata"
_ARRAY_KINDS = "biufc"  # bool, signed, unsigned, float, complex: never objects or strings


# ----------------------------------------------------------------------------- paths


def npz_path(path: Any) -> str:
    """``path`` as a string with ``.npz`` appended unless it already ends with it (case-insensitive).

    The one suffix rule of saving and loading: ``save("run")`` writes
    ``run.npz`` and ``load("run")`` reads ``run.npz``. A non-path raises
    :class:`~slspy.InvalidValueError`; an empty path an
    :class:`~slspy.OutputPathError`.

    See Also
    --------
    write_file : writes to the path it returns.
    load : reads from it.

    Examples
    --------
    >>> from slspy.persistence import npz_path
    >>> npz_path("run"), npz_path("RUN.NPZ"), npz_path("results/run.v2")
    ('run.npz', 'RUN.NPZ', 'results/run.v2.npz')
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
