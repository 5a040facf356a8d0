"""The Dask side of :class:`~slspy.synthesis.core.executors.DaskExecutor`: batches by cost and a private cluster.

Nothing here imports dask at module level (``import slspy`` stays light); the executor passes in the callables
its workers run, so this module needs nothing from :mod:`~slspy.synthesis.core.executors`.

Where a Dask map's time went on the 3000-state heterogeneous chain (T = 20, 50 chunks of 2 to 64 distinct local
problems, 2 worker processes of one thread on 2 cores), before the changes this module makes:

- the workers' allocator: Dask's nanny starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536``, so glibc
  hands back every large temporary of a chunk and maps it anew (the page faults that once slowed the process
  pool, see :data:`~slspy.synthesis.core.executors.WORKER_MALLOC`): 1.8 s against 1.0 s serial. Each worker
  process is set up once, on its first task, as the process pool's workers are (:func:`run_batch`);
- one task per chunk (50 tasks, each a scheduler round trip) handed out in submission order: the chunks are
  grouped into batches of decreasing cost, the costliest first (guided scheduling, :func:`cost_batches`):
  few round trips, and no worker waits long for the other at the end;
- Dask's own monitors in the workers (its profiler samples a busy worker's stack every 10 ms): off or slowed
  down in the private cluster (:data:`CLUSTER_CONFIG`);
- a ``LocalCluster`` started for each solve (seconds): ``executor="dask"`` keeps its cluster alive and reuses it
  until :meth:`~slspy.synthesis.core.executors.DaskExecutor.close` (or the executor's garbage collection, or the
  interpreter's exit);
- the chunks and their results through the scheduler, and a round trip per batch (20-35 ms to start, 1-7 ms
  between batches, 5-10 ms to end; 0.09-0.27 s of the solving process's CPU per solve): the private cluster,
  which runs on this machine, has its workers claim the chunks one by one from shared memory
  (:func:`run_shared`, :mod:`~slspy.synthesis.core.shared_items`; 7-12 ms to start, 0.5 ms between chunks,
  2-4 ms to end, 30-50 ms of CPU).
"""

from __future__ import annotations

import logging
import os
import threading
import weakref
from collections.abc import Callable, Sequence
from typing import Any

from slspy.exceptions import NotSupportedError, SolverError

__all__ = ["CLUSTER_CONFIG", "DASK_GUIDED", "DASK_SMALLEST", "WORKER_READY", "OwnedCluster", "cost_batches",
           "run_batch", "run_batches", "run_claimed_task", "run_shared"]

#: guided scheduling of a Dask map's batches (:func:`cost_batches`): a batch holds 1 / (this * threads) of the work
#: not yet batched, and at least 1 / (:data:`DASK_SMALLEST` * threads) of the whole (a floor of 1/32 of the work
#: on 2 workers left them finishing 40-120 ms apart on the 3000-state heterogeneous chain; 1/128, 20 ms)
DASK_GUIDED = 2.0
DASK_SMALLEST = 64.0

#: dask settings of the private cluster's scheduler and workers (the caller's own configuration is left as it is):
#: Dask's statistical profiler samples a busy worker's stack every 10 ms, and its event-loop and memory monitors
#: wake every 20 to 500 ms; together some 10 % more CPU time than the column solves on 2 cores
CLUSTER_CONFIG = (
    # two tasks in flight per worker thread (Dask's default 1.1 also rounds up to two; said here so that a change
    # of that default does not leave a worker waiting a scheduler round trip between its batches)
    ("distributed.scheduler.worker-saturation", 2.0),
    ("distributed.worker.profile.enabled", False),
    ("distributed.admin.tick.interval", "1s"),
    ("distributed.worker.memory.monitor-interval", "1s"),
    ("distributed.admin.system-monitor.interval", "1s"),
)

#: seconds a new private cluster may take to register all its workers
WORKERS_TIMEOUT = 120.0

_SETUP_LOCK = threading.Lock()
#: set once this worker process has run its setup (the allocator and BLAS pools belong to the process)
WORKER_READY = threading.Event()


def cost_batches(weights: Sequence[float], threads: int) -> list[list[int]]:
    """Item indices in groups of decreasing total weight (guided scheduling over ``threads`` worker threads).

    The items are taken by decreasing weight (ties by index); a group is closed once it holds
    1 / (:data:`DASK_GUIDED` * ``threads``) of the weight not yet grouped, but not less than
    1 / (:data:`DASK_SMALLEST` * ``threads``) of the total: the first groups are large (few round trips), the
    last ones small, so that the workers finish together. Deterministic: the grouping depends only on the
    weights.
    """
    order = sorted(range(len(weights)), key=lambda i: (-float(weights[i]), i))
    total = left = float(sum(weights))
    floor = total / (DASK_SMALLEST * max(1, threads))
    groups: list[list[int]] = []
    current: list[int] = []
    cost = 0.0
    for i in order:
        current.append(i)
        cost += float(weights[i])
        if cost >= max(left / (DASK_GUIDED * max(1, threads)), floor):
            groups.append(current)
            left -= cost
            current, cost = [], 0.0
    if current:
        groups.append(current)
    return groups


def run_batch(setup: Callable[[], None], home: int, runner: Callable[[Any, Any], Any], function: Callable[[Any], Any],
              items: list[Any]) -> list[Any]:
    """A Dask task: ``[runner(function, item) for item in items]``, after ``setup()`` once per worker process.

    ``setup`` (the process pool's worker initializer: one BLAS thread, :data:`WORKER_MALLOC`) is skipped in
    the process ``home`` that submitted the work (a cluster of threads in the caller's own process), whose
    settings are the caller's.
    """
    _set_up(setup, home)
    return [runner(function, item) for item in items]


def _set_up(setup: Callable[[], None], home: int) -> None:
    """``setup()`` once in this worker process, unless it is ``home`` (the process that submitted the work)."""
    if os.getpid() != home and not WORKER_READY.is_set():
        with _SETUP_LOCK:
            if not WORKER_READY.is_set():
                setup()
                WORKER_READY.set()


def run_claimed_task(setup: Callable[[], None], home: int, descriptor: Any, runner: Callable[[Any, Any], Any],
                     function: Callable[[Any], Any]) -> list[Any]:
    """A Dask task: :func:`~slspy.synthesis.core.shared_items.run_claimed` after ``setup()`` (as :func:`run_batch`)."""
    from slspy.synthesis.core.shared_items import run_claimed

    _set_up(setup, home)
    return run_claimed(descriptor, runner, function)


def run_batches(client: Any, setup: Callable[[], None], runner: Callable[[Any, Any], Any],
                function: Callable[[Any], Any], items: list[Any], weights: Sequence[float] | None,
                threads: int) -> list[Any]:
    """``runner(function, item)`` for every item on ``client``'s cluster of ``threads`` worker threads, in order."""
    from distributed import KilledWorker, as_completed

    if weights is None:
        weights = [1.0] * len(items)
    groups = cost_batches(weights, threads)
    # costliest first: the scheduler starts the tasks in the order they were submitted
    futures = client.map(run_batch, [setup] * len(groups), [os.getpid()] * len(groups), [runner] * len(groups),
                         [function] * len(groups), [[items[i] for i in g] for g in groups], pure=False)
    group_of = {future.key: group for future, group in zip(futures, groups)}
    out: list[Any] = [None] * len(items)
    try:
        # each batch's results are fetched as soon as it is done, while the workers solve the next ones
        for future, results in as_completed(futures, with_results=True, loop=client.loop):
            for i, result in zip(group_of[future.key], results):
                out[i] = result
    except KilledWorker as exc:
        raise SolverError(
            f"a dask worker died while solving ({exc}); a worker needs the memory of a chunk of column "
            "subproblems (a few MB) and must import slspy. Or use executor='serial'."
        ) from None
    finally:
        client.cancel([f for f in futures if not f.done()])
    return out


def run_shared(client: Any, setup: Callable[[], None], runner: Callable[[Any, Any], Any],
               function: Callable[[Any], Any], items: list[Any], weights: Sequence[float] | None,
               threads: int) -> list[Any]:
    """As :func:`run_batches`, the items in shared memory (:mod:`~slspy.synthesis.core.shared_items`): one task
    per worker of ``client``'s cluster, each claiming the next item (the costliest first) as it is free. For a
    cluster on this machine only; :class:`~slspy.synthesis.core.shared_items.SharedSpaceError` when the
    segment filled up."""
    from distributed import KilledWorker

    from slspy.synthesis.core.shared_items import shared_map

    if weights is None:
        weights = [1.0] * len(items)
    order = sorted(range(len(items)), key=lambda i: (-float(weights[i]), i))
    workers = sorted(client.scheduler_info()["workers"])
    if len(workers) < threads:  # the client's copy of the worker list is behind: ask the scheduler
        workers = sorted(client.nthreads())
    tasks = min(threads, len(items))
    futures: list[Any] = []
    ended = threading.Event()  # set whenever a task ends

    def start(descriptor: Any) -> list[Any]:
        # one task per worker thread, each on a worker of its own (another takes it if that one goes away)
        futures[:] = [client.submit(run_claimed_task, setup, os.getpid(), descriptor, runner, function,
                                    workers=[workers[k % len(workers)]] if workers else None,
                                    allow_other_workers=True, pure=False)
                      for k in range(tasks)]
        for future in futures:
            future.add_done_callback(lambda _: ended.set())
        return futures

    def poll(handles: list[Any], timeout: float) -> bool:
        ended.wait(timeout)
        ended.clear()
        for future in handles:
            if future.status in ("error", "cancelled"):
                future.result()  # raises the task's error
        return all(future.done() for future in handles)

    try:
        solved = shared_map(start, poll, [items[i] for i in order])
    except BaseException as exc:
        client.cancel([f for f in futures if not f.done()])
        if isinstance(exc, KilledWorker):
            raise SolverError(
                f"a dask worker died while solving ({exc}); a worker needs the memory of a chunk of column "
                "subproblems (a few MB) and must import slspy. Or use executor='serial'."
            ) from None
        raise
    # a task still running has found no item left, or will: it ends by itself (a cancel is a scheduler round trip)
    out: list[Any] = [None] * len(items)
    for i, result in zip(order, solved):
        out[i] = result
    return out


def _shutdown(client: Any, cluster: Any) -> None:
    """Close a private cluster's client, then the cluster (its worker processes)."""
    try:
        client.close()
    finally:
        cluster.close()


class OwnedCluster:
    """A ``distributed.LocalCluster`` of ``workers`` processes with one thread each, started on first use.

    It is closed by :meth:`close`, or when this object is garbage-collected, or at the interpreter's exit
    (``weakref.finalize``), whichever comes first; a later :meth:`client` starts a new one.
    """

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._lock = threading.Lock()
        self._client: Any = None
        self._finalizer: Any = None

    @property
    def running(self) -> bool:
        return self._client is not None

    def client(self) -> Any:
        """The running cluster's client (the cluster starts now if none runs)."""
        with self._lock:
            if self._client is None:
                self._start()
            return self._client

    def _start(self) -> None:
        try:
            import dask.config
            from distributed import Client, LocalCluster
        except ImportError:
            raise NotSupportedError(
                "executor='dask' needs dask.distributed: pip install 'slspy[distributed]'."
            ) from None
        try:
            with dask.config.set(dict(CLUSTER_CONFIG)):  # the workers take a copy of the configuration
                # the scheduler's HTTP server binds port 8787 unless told otherwise (a second cluster then warns
                # that the port is taken): a free port, and no dashboard
                cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1, processes=True,
                                       dashboard_address=":0", scheduler_kwargs={"dashboard": False},
                                       silence_logs=logging.ERROR)
        except Exception as exc:  # noqa: BLE001 - whatever stopped the workers, the fix is the same
            raise SolverError(
                f"could not start a local dask cluster of {self.workers} workers ({type(exc).__name__}: {exc}). "
                "A script that uses executor='dask' must guard its entry point with "
                "`if __name__ == '__main__':` (the workers re-import it); or use executor='processes'."
            ) from None
        client = Client(cluster, set_as_default=False)
        try:
            client.wait_for_workers(self.workers, timeout=WORKERS_TIMEOUT)  # all known before the first map
        except Exception as exc:  # noqa: BLE001 - a worker that never came up: nothing is left running
            _shutdown(client, cluster)
            raise SolverError(
                f"the local dask cluster's {self.workers} workers did not all start within {WORKERS_TIMEOUT:g} s "
                f"({type(exc).__name__}: {exc}); use executor='processes'."
            ) from None
        self._client = client
        self._finalizer = weakref.finalize(self, _shutdown, client, cluster)

    def close(self) -> None:
        """Shut the cluster down (nothing when none runs)."""
        with self._lock:
            finalizer, self._finalizer, self._client = self._finalizer, None, None
        if finalizer is not None:
            finalizer()
