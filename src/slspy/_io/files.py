"""Atomic file writes (private): a temporary file in the target folder, then ``os.replace``.

:func:`check_output_path` is the one boundary check for every path the
library writes (saved results and controllers, figures): it runs before
anything is computed or written, so a bad path costs nothing and leaves
nothing behind.
"""

from __future__ import annotations

import os
import tempfile
import threading
from collections.abc import Callable
from typing import IO, Any

from slspy.exceptions import OutputPathError, SLSpyError

_UMASK_LOCK = threading.Lock()


def _umask() -> int:
    """The process umask, read without changing it where the system allows.

    Linux reports it in ``/proc/self/status``. Elsewhere it is read the only
    portable way, setting it (to the restrictive ``0o077``) and restoring it,
    under a lock: two slspy writes in two threads never see each other's
    temporary value or leave it behind (with ``umask(0)``, unlocked, they
    could, and then every later file of the process was world-writable).
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o077)
        os.umask(mask)
    return mask


def _default_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give: 0o666 less the umask."""
    return 0o666 & ~_umask()


def _name_max(folder: str) -> int | None:
    try:
        return os.pathconf(folder, "PC_NAME_MAX")
    except (AttributeError, OSError, ValueError):
        return None


def check_output_path(path: Any) -> str:
    """``path`` as a string, if a file can be written there; :class:`~slspy.OutputPathError` otherwise.

    Refused: a path that is not a string or PathLike, the empty path, a path
    with a NUL character, a path naming a folder (an existing one, ``.`` or
    ``..``, or one ending with a separator), a missing folder, a folder this
    process cannot write into and a file name longer than the folder's file
    system allows.
    """
    try:
        path = os.fspath(path)
    except TypeError:
        raise OutputPathError(
            f"the output path must be a string or os.PathLike; got {type(path).__name__}."
        ) from None
    if isinstance(path, bytes):
        path = os.fsdecode(path)
    if not path.strip():
        raise OutputPathError("the output path is empty; give a file name such as 'result.npz'.")
    if "\0" in path:
        raise OutputPathError(f"cannot write {path!r}: it contains a NUL character; remove it.")
    name = os.path.basename(path)
    if path.endswith((os.sep, "/")) or name in (".", "..") or os.path.isdir(path):
        raise OutputPathError(f"cannot write {path!r}: it is a folder; give a file name inside it.")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        if os.path.exists(folder):
            raise OutputPathError(f"cannot write {path!r}: {folder!r} is a file, not a folder; choose another path.")
        raise OutputPathError(f"cannot write {path!r}: the folder {folder!r} does not exist; create it first.")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputPathError(
            f"cannot write {path!r}: the folder {folder!r} is not writable; choose another folder or change its "
            "permissions."
        )
    longest = _name_max(folder)
    if longest is not None and len(os.fsencode(name)) > longest:
        raise OutputPathError(
            f"cannot write {path!r}: the file name is {len(os.fsencode(name))} bytes long, but the folder "
            f"{folder!r} allows at most {longest}; choose a shorter name."
        )
    return path


def atomic_write(path: str | os.PathLike, write: Callable[[IO[Any]], None], *, binary: bool) -> str:
    """Write ``path`` through ``write(handle)`` so that it is complete or absent.

    The path is checked first (:func:`check_output_path`). A failure leaves
    no partial file (the temporary one is removed) and keeps a previous file
    of that name intact; an operating-system failure (disk full, read-only
    file system, ...) raises :class:`~slspy.OutputPathError` with the reason.
    The file gets the usual permissions (``0o666`` less the umask), not
    mkstemp's 0o600, and is flushed to the disk (``fsync``) before the rename,
    so that a crash right after it cannot leave an empty file under ``path``.
    Concurrent writes to one path leave one of them complete.
    """
    path = check_output_path(path)
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(prefix=".slspy-", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise OutputPathError(
            f"cannot write {path!r}: no file can be created in {folder!r} ({exc.strerror or exc}); "
            "choose another folder."
        ) from None
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp, _default_mode())
        os.replace(tmp, path)
    except SLSpyError:
        raise
    except OSError as exc:
        raise OutputPathError(
            f"could not write {path!r}: {exc}; nothing was written (a previous file of that name is unchanged)."
        ) from exc
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path
