"""Executors for independent subproblems: serial, local processes, or Dask.

An executor maps a pure function over a list of work items (chunks of column
subproblems, see :func:`~slspy.synthesis.sls.columns.local_kkt.solve_local_chunk`) and
returns the results in order. Whatever the executor, every chunk is solved by
the same code with the BLAS thread pool pinned to one thread
(``threadpoolctl``), so results are bit-for-bit identical.

Choose one with ``SLS(horizon=..., executor=...)``:

``"serial"`` (default)
    In this process.
``"processes"`` or ``("processes", k)``
    A local pool of ``k`` worker processes (default: the number of CPUs),
    started on the first solve and reused by the next ones; each worker
    keeps freed memory for its next chunk (:data:`WORKER_MALLOC`) and takes
    one chunk at a time, the costliest first: from shared memory where the
    machine has it (:mod:`~slspy.synthesis.core.shared_items`), else through
    the pool's pipes.
``"auto"`` or ``("auto", k)``
    Serial unless a pool of ``k`` processes would be faster, decided on each
    map by a cost model (:class:`AutoExecutor`): the first work item is solved
    here and timed, and the rest go to the pool only when its start-up, the
    transfer of the items and their results, and the remaining work split
    over the workers take less than the remaining work in this process.
``"dask"`` or ``("dask", k)``
    A private ``dask.distributed.LocalCluster`` of ``k`` worker processes
    (default: the number of CPUs), started on the first solve and reused
    until :meth:`DaskExecutor.close` (see :class:`DaskExecutor`); its workers
    take the chunks from shared memory as the process pool's do.
a ``dask.distributed.Client`` or a scheduler address (``"tcp://..."``)
    Chunks are submitted to that cluster, in batches by cost.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import logging
import os
import sys
import threading
from collections.abc import Callable, Iterable
from typing import Any

from slspy.exceptions import InvalidValueError, NotSupportedError, SolverError
from slspy.synthesis.core.blas import BLAS_THREADING_FLOOR, single_threaded  # noqa: F401 (re-exported here)

__all__ = ["AutoExecutor", "Executor", "SerialExecutor", "ProcessExecutor", "DaskExecutor", "make_executor",
           "single_threaded"]

logger = logging.getLogger(__name__)



def _checked_weights(weights: Iterable[float] | None, count: int) -> list[float] | None:
    """The work items' relative costs as floats; ``InvalidValueError`` unless ``count`` positive finite numbers."""
    w = None if weights is None else [float(v) for v in weights]
    if w is not None and (len(w) != count or not all(0 < v < float("inf") for v in w)):
        raise InvalidValueError(f"weights must be {count} positive finite numbers, one per work item.")
    return w


def _shown(results: list[Any], progress: bool) -> list[Any]:
    """The results, through a tqdm progress bar when asked."""
    if progress:
        from tqdm.auto import tqdm

        results = list(tqdm(results, total=len(results), desc="SLS columns", unit="chunk"))
    return results

def _pinned(function: Callable[[Any], Any], item: Any) -> Any:
    """``function(item)`` with the BLAS/OpenMP pools limited to one thread."""
    with single_threaded():
        return function(item)


class Executor:
    """Base: ``map(function, items, progress=False) -> list`` in order.

    Subclasses override :meth:`submit_all` (return an iterable of results in
    order). ``progress=True`` shows a tqdm bar over the work items; ``weights``
    (the items' relative costs) are a hint that only :class:`AutoExecutor` uses.
    """

    name = "executor"

    def submit_all(self, function: Callable[[Any], Any], items: list[Any]) -> Iterable[Any]:
        raise NotImplementedError

    def map(self, function: Callable[[Any], Any], items: Iterable[Any], *, progress: bool = False,
            weights: Iterable[float] | None = None) -> list[Any]:
        items = list(items)
        results = self.submit_all(function, items)
        if progress:
            from tqdm.auto import tqdm

            results = tqdm(results, total=len(items), desc="SLS columns", unit="chunk")
        return list(results)

    def clone(self) -> Executor:
        """A new executor with the same configuration (no shared pool or connection).

        The default makes ``type(self)()``; a user executor whose constructor
        needs arguments is copied (override ``clone`` to do better).
        """
        import copy

        try:
            return type(self)()
        except TypeError:
            return copy.copy(self)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


class SerialExecutor(Executor):
    """Everything in this process."""

    name = "serial"

    def submit_all(self, function, items):
        return (_pinned(function, item) for item in items)


#: glibc ``mallopt`` settings of a worker process: arrays up to ``M_MMAP_THRESHOLD`` bytes come from the heap,
#: which keeps up to ``M_TRIM_THRESHOLD`` bytes of freed memory for the next chunk. With glibc's defaults a fresh
#: worker maps and unmaps every large temporary of a chunk anew (some 125 000 page faults and 0.3 s of system
#: time per worker on a 3000-state heterogeneous chain, T = 20), enough to make two workers no faster than one
#: process; the solving process itself adapts its thresholds over its first solves. (-3, -1: M_MMAP_THRESHOLD
#: and M_TRIM_THRESHOLD in malloc.h.)
WORKER_MALLOC = ((-3, 64 * 2**20), (-1, 512 * 2**20))


def _tune_allocator() -> None:
    """Apply :data:`WORKER_MALLOC` (glibc only; elsewhere nothing). Speed only: the arithmetic is unchanged."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name)
        mallopt = libc.mallopt
    except (OSError, AttributeError, TypeError):  # not glibc (musl, macOS, Windows): keep the allocator's defaults
        return
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    for param, value in WORKER_MALLOC:
        mallopt(param, value)


def _init_worker() -> None:
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)
    _tune_allocator()


#: a process pool's work items are sent in batches of ``len(items) // (this * workers)`` (at least one)
PROCESS_TASKS_PER_WORKER = 32


class ProcessExecutor(Executor):
    """A local process pool (``concurrent.futures``), BLAS pinned to one thread per worker; with ``weights``
    (the items' relative costs), the costliest items go out first."""

    name = "processes"

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
            raise InvalidValueError(f"the number of workers must be a positive int; got {workers!r}.")
        self.workers = workers or os.cpu_count() or 1

    def _get_pool(self):
        lock = self.__dict__.setdefault("_lock", threading.Lock())
        with lock:  # threads sharing this executor share one pool
            return self._make_pool()

    def _make_pool(self):
        pool = getattr(self, "_pool", None)
        if pool is None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
            pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context(method),
                                       initializer=_init_worker)
            self._pool = pool
        return pool

    def map(self, function: Callable[[Any], Any], items: Iterable[Any], *, progress: bool = False,
            weights: Iterable[float] | None = None) -> list[Any]:
        items = list(items)
        w = _checked_weights(weights, len(items))
        if w is None:
            return _shown(list(self.submit_all(function, items)), progress)
        # the costliest first (longest processing time first): handed out one by one, the last ones are the
        # cheapest, so the workers finish together; the results come back in the items' order
        order = sorted(range(len(items)), key=lambda i: (-w[i], i))
        out: list[Any] = [None] * len(items)
        for i, result in zip(order, self.submit_all(function, [items[i] for i in order])):
            out[i] = result
        return _shown(out, progress)

    def submit_all(self, function, items):
        if len(items) <= 1:
            return [_pinned(function, item) for item in items]
        from concurrent.futures.process import BrokenProcessPool

        from slspy.synthesis.core import shared_items

        pool = self._get_pool()  # kept alive (and reused) until close() or garbage collection
        try:
            if shared_items.usable(items):
                # the items in shared memory, each worker claiming the next one as it is free (the costliest
                # first, when they come in that order): no round trip to this process between two items
                with contextlib.suppress(shared_items.SharedSpaceError):  # /dev/shm filled up: the pipes
                    return shared_items.shared_map(
                        lambda descriptor: [pool.submit(shared_items.run_claimed, descriptor, _pinned, function)
                                            for _ in range(min(self.workers, len(items)))],
                        _poll_futures, items)
            # work items differ in cost (chunks of 2 to 64 local problems): hand them out one by one unless there
            # are many per worker, so that no worker idles at the end
            chunksize = max(1, len(items) // (PROCESS_TASKS_PER_WORKER * self.workers))
            return list(pool.map(_pinned, [function] * len(items), items, chunksize=chunksize))
        except (BrokenProcessPool, RuntimeError) as exc:
            self._pool = None  # never reuse a broken pool
            raise SolverError(
                f"the worker processes failed ({type(exc).__name__}: {exc}). A script that uses "
                "executor='processes' must guard its entry point with `if __name__ == '__main__':` "
                "(the workers re-import it); or use executor='serial'."
            ) from None

    def close(self) -> None:
        """Shut the worker processes down (a later solve starts new ones)."""
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown()
            self._pool = None

    def clone(self) -> ProcessExecutor:
        return ProcessExecutor(self.workers)

    def __getstate__(self):
        return {"workers": self.workers}

    def __setstate__(self, state):
        self.workers = state["workers"]

    def __repr__(self) -> str:
        return f"ProcessExecutor(workers={self.workers})"


def _poll_futures(futures: list[Any], timeout: float) -> bool:
    """Wait up to ``timeout`` seconds for ``futures``; raise the error of one that failed; whether all are done."""
    from concurrent.futures import FIRST_EXCEPTION, wait

    done, pending = wait(futures, timeout, return_when=FIRST_EXCEPTION)
    for future in done:
        future.result()
    return not pending


#: The cost model of :class:`AutoExecutor`, measured on a shared 2-core machine (Linux, forkserver): seconds to
#: start a pool and import slspy in its workers (0.6-1.8 s; replaced by the measured time once a pool started),
#: bytes per second through a worker's pipe (pickling included; 2.5e8-6e8), seconds of round trip per work item
#: (5e-5 batched, 1e-4 one by one), and the share of the serial time parallel must save to be chosen.
AUTO_POOL_START = 1.0
AUTO_BANDWIDTH = 2.5e8
AUTO_ROUND_TRIP = 1e-4
AUTO_MARGIN = 0.9


class AutoExecutor(Executor):
    """Serial unless a local process pool would be faster, decided per map by a cost model.

    The first work item is solved in this process and timed (``pilot``); with ``weights`` (the items' relative
    costs, e.g. their problem sizes) the remaining serial time is ``pilot * sum(rest) / first``, else
    ``pilot * len(rest)``. A running pool's time is the pickled bytes of the items and their results sent
    through the workers' pipes (the first item's and its result's size, scaled like the time, over
    :data:`AUTO_BANDWIDTH`), a round trip per item (:data:`AUTO_ROUND_TRIP`) and the remaining serial time over
    the workers; the rest goes to a running pool when that is below :data:`AUTO_MARGIN` of the serial time. A
    pool is started (:data:`AUTO_POOL_START`, then the measured start-up) only once the time it would have
    saved on this executor's maps so far, this one included, pays for its start-up: a single solve shorter than
    the start-up stays serial, and a stream of them moves to the pool after a few. The work splits over the
    cores the machine has free (its CPUs less the other processes' runnable tasks, between 1 and ``workers``):
    on a busy machine the pool's workers would only take turns. Every item is solved by the same code with one
    BLAS thread, so the results do not depend on the choice. ``last_choice`` (``"serial"`` or ``"processes"``) and
    ``last_estimate`` (the model's terms, in seconds) say what the last map did.
    """

    name = "auto"

    def __init__(self, workers: int | None = None) -> None:
        self._pool = ProcessExecutor(workers)
        self.workers = self._pool.workers
        # what the last map did, per thread: threads sharing this executor (and its pool) each read their own
        self._last = threading.local()
        self._lock = threading.Lock()
        self._started: float | None = None  # the measured start-up of this executor's pool
        self._missed = 0.0  # what a running pool would have saved on the maps run serially for its start-up

    @property
    def last_choice(self) -> str | None:
        """``"serial"`` or ``"processes"``: what this thread's last map did (``None`` before one)."""
        return getattr(self._last, "choice", None)

    @property
    def last_estimate(self) -> dict[str, float]:
        """The cost model's terms (seconds) of this thread's last map."""
        return getattr(self._last, "estimate", {})

    def map(self, function: Callable[[Any], Any], items: Iterable[Any], *, progress: bool = False,
            weights: Iterable[float] | None = None) -> list[Any]:
        items = list(items)
        return _shown(self._run(function, items, _checked_weights(weights, len(items))), progress)

    def submit_all(self, function, items):
        return self._run(function, list(items), None)

    def _run(self, function, items: list[Any], weights: list[float] | None) -> list[Any]:
        import pickle
        import time

        self._last.estimate = {}
        if self.workers < 2 or len(items) < 2:
            self._last.choice = "serial"
            return [_pinned(function, item) for item in items]
        tick = time.perf_counter()
        first = _pinned(function, items[0])
        pilot = time.perf_counter() - tick
        rest = items[1:]
        share = (sum(weights[1:]) / weights[0]) if weights is not None else float(len(rest))
        serial = pilot * share
        try:
            sent = len(pickle.dumps(items[0], protocol=pickle.HIGHEST_PROTOCOL)) \
                + len(pickle.dumps(first, protocol=pickle.HIGHEST_PROTOCOL))
        except Exception:  # noqa: BLE001 - an item that cannot be pickled cannot go to a pool
            sent = float("inf")
        running = getattr(self._pool, "_pool", None) is not None
        start = 0.0 if running else (self._started if self._started is not None else AUTO_POOL_START)
        transfer = sent * share / AUTO_BANDWIDTH + AUTO_ROUND_TRIP * len(rest)
        cores = _free_cores(self.workers)
        gain = serial - (transfer + serial / cores)  # what a running pool saves on this map
        self._last.estimate = {"pilot": pilot, "serial": serial, "start": start, "transfer": transfer,
                               "cores": cores, "parallel": start + transfer + serial / cores, "gain": gain}
        # a running pool is used when it saves (1 - AUTO_MARGIN) of the serial time; one is started once the
        # savings it would have made on this executor's maps so far pay for its start-up (rent until buying pays)
        pays = gain > (1.0 - AUTO_MARGIN) * serial
        if pays and not running:
            with self._lock:
                if self._missed + gain < start:
                    self._missed += gain
                    pays = False
        if not pays:
            self._last.choice = "serial"
            return [first] + [_pinned(function, item) for item in rest]
        self._last.choice = "processes"
        tick = time.perf_counter()
        out = self._pool.map(function, rest, weights=None if weights is None else weights[1:])
        if not running:
            # what the start-up cost this time, net of the work: the estimate for a new pool after close()
            self._started = max(0.0, time.perf_counter() - tick - serial / cores - transfer)
            self._missed = 0.0
        return [first] + out

    def close(self) -> None:
        """Shut the worker processes down (a later map starts new ones when they pay)."""
        self._pool.close()

    def clone(self) -> AutoExecutor:
        return AutoExecutor(self.workers)

    def __getstate__(self):
        return {"workers": self.workers}

    def __setstate__(self, state):
        self.__init__(state["workers"])

    def __repr__(self) -> str:
        return f"AutoExecutor(workers={self.workers})"


def _other_load() -> float:
    """Runnable tasks of the other processes now: ``/proc/loadavg``'s running count less this one (Linux), else the
    1-minute load average less one. The instantaneous count is used because the averages still hold the load of this
    process's own pool from its last solve."""
    try:
        with open("/proc/loadavg") as f:
            running = int(f.read().split()[3].split("/")[0])
        return max(0.0, running - 1.0)
    except (OSError, ValueError, IndexError):
        pass
    try:
        return max(0.0, os.getloadavg()[0] - 1.0)
    except (AttributeError, OSError):  # no load average on this platform
        return 0.0


def _free_cores(workers: int) -> float:
    """The cores a pool of ``workers`` would get: the CPUs less the other processes' load, at least one."""
    cpus = float(os.cpu_count() or 1)
    return float(min(float(workers), max(1.0, cpus - _other_load())))


class DaskExecutor(Executor):
    """Submit to Dask: a private local cluster (``workers``), a ``dask.distributed.Client``, or a scheduler address.

    ``DaskExecutor(workers=k)`` (``executor="dask"`` or ``("dask", k)``; default: the number of CPUs) starts a
    ``LocalCluster`` of ``k`` worker processes with one thread each on its first map and reuses it until
    :meth:`close` (also at the end of a ``with`` block, on garbage collection and at the interpreter's exit).
    With an address, a Client is opened for each solve and closed after it, so nothing is left connected once
    the cluster goes away; a Client passed in belongs to the caller and is left open.

    The private cluster's workers claim the work items one by one from shared memory, the costliest first
    (:func:`~slspy.synthesis.core.dask_cluster.run_shared`); a Client's or an address's (whose workers may be on
    other machines), or the private cluster's where ``/dev/shm`` is missing or too small, get them in batches of
    decreasing cost, the costliest first (:func:`~slspy.synthesis.core.dask_cluster.cost_batches`, by the
    ``weights`` hint). Each worker process
    is set up once as the process pool's are (one BLAS thread, :data:`WORKER_MALLOC`; not in a cluster of
    threads inside the calling process). Every item is solved by the same code with one BLAS thread, so the
    results are those of ``"serial"`` bit for bit.
    """

    name = "dask"

    def __init__(self, client: Any = None, *, workers: int | None = None) -> None:
        from slspy.synthesis.core.dask_cluster import OwnedCluster

        self.address = self.client = self._own = None
        if client is None:
            if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
                raise InvalidValueError(f"the number of dask workers must be a positive int; got {workers!r}.")
            if importlib.util.find_spec("distributed") is None:
                raise NotSupportedError(
                    "executor='dask' needs dask.distributed: pip install 'slspy[distributed]'.")
            self._own = OwnedCluster(workers or os.cpu_count() or 1)
        elif workers is not None:
            raise InvalidValueError("workers= is for the private cluster of executor='dask'; a Client or an "
                                    "address brings its own workers.")
        elif isinstance(client, str):
            self.address = client
        elif callable(getattr(client, "map", None)) and callable(getattr(client, "gather", None)):
            self.client = client
        else:
            raise InvalidValueError(f"DaskExecutor takes a dask.distributed.Client or a scheduler address like "
                                    f"'tcp://host:8786' (or nothing, for a private cluster); got {client!r}.")
        self._threads = self._own.workers if self._own is not None else 1

    @property
    def workers(self) -> int:
        """The worker threads of the cluster: the private cluster's size, else the count at the last map."""
        return self._threads

    def map(self, function: Callable[[Any], Any], items: Iterable[Any], *, progress: bool = False,
            weights: Iterable[float] | None = None) -> list[Any]:
        items = list(items)
        return _shown(self._submit(function, items, _checked_weights(weights, len(items))), progress)

    def submit_all(self, function, items):
        return self._submit(function, list(items), None)

    def _submit(self, function, items: list[Any], weights: list[float] | None) -> list[Any]:
        if not items:
            return []
        if self._own is not None:
            return self._run(self._own.client(), function, items, weights)
        if self.client is not None:
            return self._run(self.client, function, items, weights)
        from distributed import Client

        try:
            client = Client(self.address, timeout="10s", set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise SolverError(
                f"could not reach the dask scheduler at {self.address!r} ({exc}); start it, or pass a "
                "dask.distributed.Client, or use executor='serial'."
            ) from None
        with client:
            return self._run(client, function, items, weights)

    def _run(self, client, function, items, weights):
        from slspy.synthesis.core import shared_items
        from slspy.synthesis.core.dask_cluster import run_batches, run_shared

        if self._own is None:
            self._threads = max(1, sum(client.nthreads().values()))
        # the BLAS limit is the process's: set here too, so that a cluster of threads in this process (whose limits
        # set from their own threads OpenBLAS may ignore) computes with one BLAS thread as well
        with single_threaded():
            if self._own is not None and shared_items.usable(items):
                # the private cluster runs on this machine: the items in shared memory, claimed by the workers
                with contextlib.suppress(shared_items.SharedSpaceError):  # /dev/shm filled up: through Dask
                    return run_shared(client, _init_worker, _pinned, function, items, weights, self._threads)
            return run_batches(client, _init_worker, _pinned, function, items, weights, self._threads)

    def close(self) -> None:
        """Shut the private cluster down (a later map starts a new one); a Client or an address is left alone."""
        if self._own is not None:
            self._own.close()

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def clone(self) -> DaskExecutor:
        # a Client passed in belongs to the caller and is shared on purpose; a private cluster is not
        if self._own is not None:
            return DaskExecutor(workers=self._own.workers)
        return DaskExecutor(self.address if self.client is None else self.client)

    def __getstate__(self):
        # a private cluster is not pickled: the copy starts its own
        return {"client": self.client or self.address, "workers": None if self._own is None else self._own.workers}

    def __setstate__(self, state):
        self.__init__(state["client"], workers=state["workers"])

    def __repr__(self) -> str:
        if self._own is not None:
            return f"DaskExecutor(workers={self._own.workers})"
        return f"DaskExecutor({self.address or self.client!r})"


def make_executor(spec: Any) -> Executor:
    """An :class:`Executor` from ``SLS(executor=...)``'s value (see the module docstring)."""
    if isinstance(spec, Executor):
        return spec
    if spec is None or isinstance(spec, str) and spec == "serial":
        return SerialExecutor()
    if isinstance(spec, str) and spec == "processes":
        return ProcessExecutor()
    if isinstance(spec, tuple) and len(spec) == 2 and spec[0] == "processes":
        return ProcessExecutor(spec[1])
    if isinstance(spec, str) and spec == "auto":
        return AutoExecutor()
    if isinstance(spec, tuple) and len(spec) == 2 and spec[0] == "auto":
        return AutoExecutor(spec[1])
    if isinstance(spec, str) and spec == "dask":
        return DaskExecutor()
    if isinstance(spec, tuple) and len(spec) == 2 and spec[0] == "dask":
        return DaskExecutor(workers=spec[1])
    if isinstance(spec, str) and "://" in spec:
        return DaskExecutor(spec)
    Client = None
    if "distributed" in sys.modules:  # a Client exists only once dask.distributed is imported: never import it here
        from distributed import Client
    if Client is not None and isinstance(spec, Client):
        return DaskExecutor(spec)
    raise InvalidValueError(
        "executor must be 'serial', 'processes', ('processes', k), 'auto', ('auto', k), 'dask', ('dask', k), a "
        f"dask.distributed.Client or a scheduler address like 'tcp://host:8786'; got {spec!r}."
    )
