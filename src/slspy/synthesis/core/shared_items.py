"""Work items and their results in shared memory: workers claim items one by one, with no round trip to the
process that submitted them.

Through a pool's pipes, each item a worker takes and each result it returns waits for a thread of the submitting
process to be scheduled, on a machine whose cores the workers keep busy; a Dask map adds a round trip through
the scheduler per batch. On the 3000-state heterogeneous chain (50 chunks, 2 workers on 2 cores) that was
0.9 ms between two chunks in the process pool (5 % of a solve), and 20-35 ms of start, 1-7 ms between the
batches and 5-10 ms at the end of a Dask map. Here (:func:`shared_map`):

- the submitting process starts one task per worker (:func:`run_claimed`), then writes the items to a POSIX
  shared-memory segment (created with :class:`multiprocessing.shared_memory.SharedMemory`, so that the
  interpreter's resource tracker removes it should this process die first), each item's arrays out of band
  (pickle protocol 5), and publishes them one by one: the workers start on the first item while the others
  are written;
- a worker takes the next published item's number under an ``flock`` on the segment, reads the item, solves it,
  writes the result to the segment (space taken under the same lock) and logs it as done;
- the submitting process reads the results as they are logged, while the workers solve the next items.

Every item a worker sees is the one submitted, bit for bit, and every result the one it computed, as through a
pipe. Linux only (the segment is read through its file in ``/dev/shm``): :func:`available` says whether this
machine can, and the executors keep their pipes where it cannot or where the segment would not fit.

The segment: a header of int64 fields (:data:`NEXT`, :data:`PUBLISHED`, :data:`END`, :data:`DONE`,
:data:`TOKEN`), the item table and the result table (``(record offset, metadata length, record length)`` per
item), the log of finished items (their numbers, in the order they finished), then the records: a record is the
pickle of ``(pickle, places)`` followed by the arrays at their aligned places.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import time
from collections.abc import Callable, Sequence
from typing import Any

from slspy.exceptions import SolverError

__all__ = ["SharedItems", "SharedSpaceError", "array_bytes", "available", "fits", "run_claimed", "shared_map", "usable"]

#: where the POSIX shared-memory segments appear as files (Linux)
SHM_DIR = "/dev/shm"

#: every record and every array in it starts at a multiple of this many bytes of the segment
ALIGN = 64

#: the header's int64 fields: the next item to claim, the items published, the end of the space taken, the items
#: finished, and the map's token (random: a task of an earlier map that finds a new segment under its old name
#: claims nothing from it)
NEXT, PUBLISHED, END, DONE, TOKEN = 0, 1, 2, 3, 4
HEADER = ALIGN

#: the value of ``NEXT`` once the segment is closed: no item is left to claim
CLOSED = 2**62

#: a table entry: ``(record offset, metadata length, record length)``, three int64
ENTRY = 24

#: the padding written between a record's arrays, and the buffers one ``pwritev`` takes (below Linux's IOV_MAX)
_ZEROS = bytes(ALIGN)
IOV_BATCH = 512

#: a worker waiting for the next item to be published looks again after this many seconds, twice as long each
#: time up to :data:`POLL_MAX`, and gives up when nothing was published for :data:`PUBLISH_TIMEOUT` seconds (the
#: submitting process is gone)
POLL = 5e-5
POLL_MAX = 1e-3
PUBLISH_TIMEOUT = 60.0

#: the submitting process reads the finished items this often (seconds) while the workers run, and at once when
#: a task ends (the ``poll`` of :meth:`SharedItems.collect` returns then): each look costs the workers a little
#: of their cores (at 1 ms, some 40 ms of a 0.5 s map on 2 cores)
COLLECT_POLL = 0.025
COLLECT_TAIL = 5e-4

#: once the first item of each worker is published, the submitting process waits up to this many seconds for the
#: workers to claim them before it writes the others (:meth:`SharedItems.wait_claimed`)
HANDOFF_WAIT = 0.01

#: the shared space a map may take: at most this share of the free space of :data:`SHM_DIR` (a container's
#: ``/dev/shm`` is often 64 MB), the items' arrays counting this many times (their results take as much again)
SHM_SHARE = 0.5
SHM_FACTOR = 2.5


class SharedSpaceError(OSError):
    """The shared-memory segment is full (``/dev/shm`` too small): the executor sends the items through pipes."""


def available() -> bool:
    """Whether items can be shared here: POSIX shared memory visible under :data:`SHM_DIR`, and ``flock``."""
    try:
        import fcntl  # noqa: F401
        from multiprocessing import shared_memory  # noqa: F401
    except ImportError:
        return False
    return os.path.isdir(SHM_DIR) and os.access(SHM_DIR, os.R_OK | os.W_OK)


def array_bytes(items: Sequence[Any]) -> int:
    """The bytes of the numpy arrays among the values of ``items`` that are dicts (what :func:`fits` weighs)."""
    return sum(int(getattr(v, "nbytes", 0)) for item in items if isinstance(item, dict) for v in item.values())


def usable(items: Sequence[Any]) -> bool:
    """Whether a map of ``items`` goes through a segment: :func:`available`, and the items :func:`fits`."""
    return len(items) > 1 and available() and fits(array_bytes(items))


def fits(nbytes: int) -> bool:
    """Whether a map whose items' arrays take ``nbytes`` fits in the free shared space (see :data:`SHM_SHARE`)."""
    try:
        stat = os.statvfs(SHM_DIR)
    except OSError:
        return False
    return SHM_FACTOR * nbytes <= SHM_SHARE * stat.f_bavail * stat.f_frsize


def _aligned(size: int) -> int:
    return -(-size // ALIGN) * ALIGN


def _get(fd: int, field: int, count: int = 1) -> list[int]:
    data = os.pread(fd, 8 * count, 8 * field)
    return [int.from_bytes(data[k : k + 8], "little") for k in range(0, 8 * count, 8)]


def _put(fd: int, offset: int, *values: int) -> None:
    _write(fd, b"".join(v.to_bytes(8, "little") for v in values), offset)


def _write(fd: int, view: Any, start: int) -> None:
    """All of ``view`` to the segment from ``start`` (extending it); :class:`SharedSpaceError` when it is full."""
    view = memoryview(view).cast("B")
    done = 0
    try:
        while done < view.nbytes:
            written = os.pwrite(fd, view[done:], start + done)
            if written <= 0:
                raise OSError(28, "no space left on the shared-memory device")
            done += written
    except OSError as exc:
        if exc.errno == 28:  # ENOSPC
            raise SharedSpaceError(f"the shared-memory segment is full ({exc}).") from None
        raise


@contextlib.contextmanager
def _locked(fd: int):
    """An exclusive ``flock`` on the segment: the header's fields are read and written under it."""
    import fcntl

    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        yield
    finally:
        fcntl.flock(fd, fcntl.LOCK_UN)


class _Layout:
    """Where the tables of a segment for ``count`` items lie."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.items = HEADER
        self.results = self.items + ENTRY * count
        self.log = self.results + ENTRY * count
        self.records = _aligned(self.log + 8 * count)


def _write_record(fd: int, obj: Any) -> tuple[int, int, int]:
    """``obj`` as a record at the end of the segment (one ``pwritev``); its table entry."""
    raw: list[pickle.PickleBuffer] = []
    data = pickle.dumps(obj, protocol=5, buffer_callback=raw.append)
    views = [buffer.raw() for buffer in raw]  # the arrays' bytes (pickle hands out contiguous buffers only)
    places, offset = [], 0
    for view in views:
        places.append((offset, view.nbytes))
        offset += _aligned(view.nbytes)
    meta = pickle.dumps((data, places), protocol=5)
    head = _aligned(len(meta))
    parts: list[Any] = [meta]
    end = len(meta)  # the bytes written so far, from the record's start
    for (place, size), view in zip(places, views):
        if size:
            parts += [_ZEROS[: head + place - end], view]  # the padding before the array, then the array
            end = head + place + size
    with _locked(fd):
        (start,) = _get(fd, END)
        _put(fd, 8 * END, start + head + offset)
    _writev(fd, parts, start)
    return start, len(meta), end


def _writev(fd: int, parts: list[Any], start: int) -> None:
    """``parts`` one after the other from ``start`` (``pwritev``, :data:`IOV_BATCH` buffers at a time)."""
    views = [memoryview(part).cast("B") for part in parts if len(part)]
    position = start
    while views:
        batch = views[:IOV_BATCH]
        try:
            written = os.pwritev(fd, batch, position)
        except OSError as exc:
            if exc.errno == 28:  # ENOSPC
                raise SharedSpaceError(f"the shared-memory segment is full ({exc}).") from None
            raise
        if written <= 0:
            raise SharedSpaceError("the shared-memory segment is full (nothing written).")
        position += written
        while written and views:  # drop what was written (a short write leaves part of a buffer)
            if written >= views[0].nbytes:
                written -= views[0].nbytes
                views.pop(0)
            else:
                views[0] = views[0][written:]
                written = 0


def _read_record(fd: int, table: int, index: int) -> Any:
    """The object of entry ``index`` of the table at ``table``: its arrays in a fresh writeable buffer."""
    import numpy as np

    start, length, size = _get(fd, (table + ENTRY * index) // 8, 3)
    block = np.empty(size, dtype=np.uint8)
    if size and os.preadv(fd, [block], start) != size:
        raise OSError(f"the shared work item {index} is incomplete (wanted {size} bytes at {start}).")
    memory = memoryview(block)
    data, places = pickle.loads(memory[:length])
    head = _aligned(length)
    return pickle.loads(data, buffers=[memory[head + offset : head + offset + n] for offset, n in places])


class SharedItems:
    """A segment for ``count`` items: :meth:`publish` them in order, and :meth:`collect` the results.

    :attr:`descriptor` is what a :func:`run_claimed` task needs. Use as a context manager (or call
    :meth:`close`): the segment is removed at the end, and a worker still claiming then finds no item left.
    """

    def __init__(self, count: int) -> None:
        from multiprocessing import shared_memory

        layout = _Layout(count)
        shm = shared_memory.SharedMemory(create=True, size=layout.records)
        shm.close()  # written and read through its file: no mapping to keep
        self._shm: Any = shm
        self._layout = layout
        self.count = count
        self.published = 0
        self._seen = 0
        self._out: list[Any] = [None] * count
        path = os.path.join(SHM_DIR, shm.name.lstrip("/"))
        try:
            self._fd = os.open(path, os.O_RDWR)
            token = int.from_bytes(os.urandom(8), "little") >> 1
            _put(self._fd, 0, 0, 0, layout.records, 0, token)
        except BaseException:
            self.close()
            raise
        #: ``(path, count, token)``: all a worker needs
        self.descriptor = (path, count, token)

    def publish(self, item: Any) -> None:
        """Write the next item and make it claimable."""
        entry = _write_record(self._fd, item)
        _put(self._fd, self._layout.items + ENTRY * self.published, *entry)
        with _locked(self._fd):
            self.published += 1
            _put(self._fd, 8 * PUBLISHED, self.published)

    def wait_claimed(self, count: int) -> None:
        """Sleep until ``count`` items are claimed, at most :data:`HANDOFF_WAIT` seconds.

        Publishing holds the interpreter's lock, which the threads that hand the tasks to the workers (the
        process pool's, Dask's client's) need: without a pause here the last worker gets its task only at the
        next switch of threads, some 5 ms later, once most items are written.
        """
        deadline = time.monotonic() + HANDOFF_WAIT
        while time.monotonic() < deadline:
            with _locked(self._fd):
                (claimed,) = _get(self._fd, NEXT)
            if claimed >= count:
                return
            time.sleep(POLL)

    def _read_new(self) -> None:
        """Read the results logged since the last call."""
        fd, layout = self._fd, self._layout
        with _locked(fd):
            done, = _get(fd, DONE)
        if done > self._seen:
            for index in _get(fd, layout.log // 8 + self._seen, done - self._seen):
                self._out[index] = _read_record(fd, layout.results, index)
            self._seen = done

    def collect(self, handles: Any, poll: Callable[[Any, float], bool]) -> list[Any]:
        """The results, in the items' order, read as the workers log them.

        ``poll(handles, timeout)`` waits up to ``timeout`` seconds for the tasks (returning as soon as one ends),
        raises the error of one that failed, and says whether all have ended; a task that ended with items
        claimed but not finished (its worker was lost) is a :class:`~slspy.SolverError`.
        """
        while True:
            self._read_new()
            if self._seen == self.count:
                return self._out
            # near the end (no more items left than workers) look often: the last result is read as soon as it
            # is logged, not when its task's end reaches this process (some 5 ms later through Dask)
            tail = self.count - self._seen <= len(handles) if hasattr(handles, "__len__") else False
            if poll(handles, COLLECT_TAIL if tail else COLLECT_POLL):  # every task ended: all is logged by now
                self._read_new()
                if self._seen < self.count:
                    raise SolverError(f"a worker stopped without the results of {self.count - self._seen} of "
                                      f"{self.count} work items; use executor='serial'.")
                return self._out

    def close(self) -> None:
        """Remove the segment; workers still claiming see every item taken."""
        shm, self._shm = getattr(self, "_shm", None), None
        if shm is None:
            return
        fd = getattr(self, "_fd", None)
        if fd is not None:
            try:
                with _locked(fd):
                    _put(fd, 8 * NEXT, CLOSED)
            finally:
                os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            shm.unlink()

    def __enter__(self) -> SharedItems:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _claim(fd: int, count: int) -> int | None:
    """The next item's number once it is published; ``None`` when none is left (or the segment is gone)."""
    waited, pause = 0.0, POLL
    while True:
        with _locked(fd):
            index, published = _get(fd, NEXT, 2)
            if index >= count:
                return None
            if index < published:
                _put(fd, 8 * NEXT, index + 1)
                return index
        if os.fstat(fd).st_nlink == 0 or waited > PUBLISH_TIMEOUT:  # removed: the submitting process is gone
            return None
        time.sleep(pause)
        waited += pause
        pause = min(2.0 * pause, POLL_MAX)


def run_claimed(descriptor: tuple[str, int, int], runner: Callable[[Callable[[Any], Any], Any], Any],
                function: Callable[[Any], Any]) -> int:
    """A worker's task: ``runner(function, item)`` for each item it claims, until none is left; how many.

    Each result is written to the segment and logged as done. A segment already removed (the map ended, or
    failed elsewhere) leaves nothing to claim.
    """
    path, count, token = descriptor
    try:
        fd = os.open(path, os.O_RDWR)
    except FileNotFoundError:
        return 0
    layout = _Layout(count)
    solved = 0
    try:
        if _get(fd, TOKEN) != [token]:  # another map's segment under the name of this one's, long removed
            return 0
        while (index := _claim(fd, count)) is not None:
            entry = _write_record(fd, runner(function, _read_record(fd, layout.items, index)))
            _put(fd, layout.results + ENTRY * index, *entry)
            with _locked(fd):
                done, = _get(fd, DONE)
                _put(fd, layout.log + 8 * done, index)
                _put(fd, 8 * DONE, done + 1)
            solved += 1
    finally:
        os.close(fd)
    return solved


def shared_map(start: Callable[[tuple[str, int, int]], Any], poll: Callable[[Any, float], bool],
               items: Sequence[Any]) -> list[Any]:
    """The results of ``items`` through a segment, in order.

    ``start(descriptor)`` starts the :func:`run_claimed` tasks (one per worker) and returns their handles;
    ``poll`` is as in :meth:`SharedItems.collect`. The items are published while the workers start.
    :class:`SharedSpaceError` when the segment filled up; whatever fails, no worker is left claiming.
    """
    with SharedItems(len(items)) as shared:
        handles = start(shared.descriptor)
        tasks = len(handles) if hasattr(handles, "__len__") else 1
        try:
            for k, item in enumerate(items):
                shared.publish(item)
                if k + 1 == tasks:
                    shared.wait_claimed(tasks)
        except BaseException:
            shared.close()  # the workers stop at their next claim
            with contextlib.suppress(Exception):  # what failed here is the error to report
                while not poll(handles, COLLECT_POLL):
                    pass
            raise
        return shared.collect(handles, poll)
