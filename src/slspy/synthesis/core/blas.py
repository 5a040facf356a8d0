"""The BLAS/OpenMP thread pools limited to one thread: :func:`single_threaded`, a process-wide, re-entrant limit.

Used by the executors (every chunk of column subproblems is solved under it, whatever the executor, so the results
do not depend on it) and by the solve paths whose dense algebra is small (Riccati recursions, rank tests).
"""

from __future__ import annotations

import contextlib
import importlib
import threading
from typing import Any

__all__ = ["BLAS_THREADING_FLOOR", "single_threaded"]


class _BlasLimiter:
    """Limits the process's BLAS/OpenMP pools to one thread while any caller is inside.

    The BLAS thread pool is a resource of the whole process, so this is the
    one process-wide object here: reference-counted under a lock, so that
    concurrent solves in several threads neither restore the limit while
    another is still inside nor race on it (a solve's numbers do not depend
    on what other threads do).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._depth = 0
        self._limit: Any = None
        self._controller: Any = None  # inspecting the loaded BLAS libraries is slow: once (see __enter__)

    def __enter__(self) -> _BlasLimiter:
        with self._lock:
            if self._depth == 0:
                if self._controller is None:
                    # scipy.linalg carries its own OpenBLAS, loaded with it: a controller made before that would
                    # not see it and leave the Riccati and Cholesky work multi-threaded, so load it first
                    importlib.import_module("scipy.linalg._fblas")
                    from threadpoolctl import ThreadpoolController

                    self._controller = ThreadpoolController()
                self._limit = self._controller.limit(limits=1)
            self._depth += 1
        return self

    def __exit__(self, *exc: object) -> None:
        with self._lock:
            self._depth -= 1
            if self._depth == 0 and self._limit is not None:
                self._limit.restore_original_limits()
                self._limit = None


_BLAS = _BlasLimiter()


#: matrices with fewer rows than this are below OpenBLAS's threading thresholds (its level-3 products thread from
#: about 64^3 multiply-adds): :func:`single_threaded` given such a ``size`` changes nothing and skips the limiter
BLAS_THREADING_FLOOR = 64


def single_threaded(size: int | None = None) -> _BlasLimiter | contextlib.nullcontext:
    """A context manager limiting the BLAS/OpenMP pools to one thread (re-entrant, thread-safe).

    ``size`` (optional): the largest matrix dimension of the work inside. Below
    :data:`BLAS_THREADING_FLOOR` OpenBLAS runs on one thread anyway, so the
    limit is skipped (a ``nullcontext``): setting and restoring it costs some
    0.1 ms, and the first use inspects the loaded libraries (milliseconds).

    Small dense linear algebra (matrices of tens to hundreds of rows) is
    fastest on one thread; OpenBLAS's threads cost more than they save there,
    especially on a busy machine. It is a speed setting only: the work done
    under it (the column subproblems, the Riccati recursion) is below
    OpenBLAS's threading thresholds, so its numbers do not depend on the
    thread count. (Recent OpenBLAS builds ignore a thread count set from a
    thread other than the main one; solves started there run as they would
    without the limit, with the same results.) The exact H-infinity paths
    (``"hinf-primal-dual"``, ``"hinf-dual-barrier"``) run under it too, for
    speed; their products reach hundreds to thousands of rows, so a solve
    started off the main thread may differ from the same solve on the main
    thread in the last bits.
    """
    if size is not None and size < BLAS_THREADING_FLOOR:
        return contextlib.nullcontext()
    return _BLAS
