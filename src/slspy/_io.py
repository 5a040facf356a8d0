"""Atomic file writes (private): a temporary file in the target folder, then ``os.replace``."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from typing import IO, Any

from slspy.exceptions import OutputPathError


def _default_mode() -> int:
    """The mode a plain ``open(path, "w")`` would give: 0o666 less the umask."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write(path: str | os.PathLike, write: Callable[[IO[Any]], None], *, binary: bool) -> str:
    """Write ``path`` through ``write(handle)`` so that it is complete or absent.

    A failure leaves no partial file (the temporary one is removed). The file
    gets the usual permissions (``0o666`` less the umask), not mkstemp's 0o600.
    """
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise OutputPathError(f"cannot write {path!r}: the folder {folder!r} does not exist; create it first.")
    fd, tmp = tempfile.mkstemp(prefix=".slspy-", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})) as handle:
            write(handle)
        os.chmod(tmp, _default_mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
    return path
