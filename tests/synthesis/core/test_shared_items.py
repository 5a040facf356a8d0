"""Work items in shared memory (slspy.synthesis.core.shared_items): what a worker reads is what was submitted and
what comes back is what it computed, bit for bit; failures are raised, fall back to pipes or end the claiming,
and no segment is left behind.

The references: the items themselves (each read back is compared with the original, bits, dtype, shape and
layout), and the same map run in this process (``[function(item) for item in items]``). The segments are the
files of ``/dev/shm``, listed before and after.
"""

from __future__ import annotations

import copy
import os
import pickle
import threading
import time

import numpy as np
import pytest

import slspy
from slspy.synthesis.core import shared_items
from slspy.synthesis.core.executors import ProcessExecutor
from slspy.synthesis.core.shared_items import SharedItems, SharedSpaceError, run_claimed

pytestmark = pytest.mark.skipif(not shared_items.available(), reason="POSIX shared memory under /dev/shm")


@pytest.fixture()
def made(monkeypatch):
    """The segments this test's maps create (other processes, a parallel test run's, make their own)."""
    paths = []
    init = SharedItems.__init__
    monkeypatch.setattr(SharedItems, "__init__",
                        lambda self, count: init(self, count) or paths.append(self.descriptor[0]))
    return paths


def _gone(paths):
    return not any(os.path.exists(path) for path in paths)


def _items():
    rng = np.random.default_rng(0)
    a = rng.standard_normal((5, 7))
    return [
        {"A": a, "F": np.asfortranarray(a), "strided": a[::2, 1::3], "i": np.arange(9, dtype=np.int32),
         "b": a > 0, "c": a + 1j * a[::-1], "empty": np.zeros((0, 3)), "zero_d": np.array(2.5), "n": 3},
        [np.full(4, np.nan), "text", (1, 2.0), None],
        {"nothing": "but a string"},
        np.array([-0.0, np.inf, 5e-324]),
        {"last_empty": np.zeros(0), "big": rng.standard_normal(100_000)},
        [np.arange(k % 7, dtype=np.int16) * k for k in range(1500)],  # more arrays than one pwritev takes
    ]


def _same(a, b):
    """Equal bit for bit, dtype, shape and memory layout included, through any nesting (``a``: the reference, the
    item through a pipe's pickle, which stores a strided view as a contiguous array)."""
    assert type(a) is type(b)
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape
        assert a.flags.c_contiguous == b.flags.c_contiguous and a.flags.f_contiguous == b.flags.f_contiguous
        assert np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()
        assert b.flags.writeable
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _same(a[key], b[key])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    else:
        assert a == b


def _run(function, item):
    return function(item)


def test_items_and_results_come_back_bit_for_bit_in_order(made):
    items = _items()
    with SharedItems(len(items)) as shared:
        for item in items:
            shared.publish(item)
        assert run_claimed(shared.descriptor, _run, copy.deepcopy) == len(items)  # one worker: this process
        assert run_claimed(shared.descriptor, _run, copy.deepcopy) == 0  # nothing left to claim
        out = shared.collect(None, lambda handles, timeout: True)
    for original, back in zip(items, out):
        _same(pickle.loads(pickle.dumps(original, protocol=5)), back)
    assert made and _gone(made)


def test_the_process_pool_equals_the_map_in_this_process_and_leaves_no_segment(made):
    items = [np.random.default_rng(k).standard_normal((k + 1, 40)) for k in range(30)]
    pool = ProcessExecutor(2)
    try:
        out = pool.map(np.negative, items, weights=[float(k % 7 + 1) for k in range(30)])
        assert all(np.array_equal(a, -b) and a.dtype == b.dtype for a, b in zip(out, items))
        out = pool.map(copy.deepcopy, _items())
        for original, back in zip(_items(), out):
            _same(pickle.loads(pickle.dumps(original, protocol=5)), back)
    finally:
        pool.close()
    assert made and _gone(made)


def test_a_worker_error_is_raised_and_the_next_map_works(made):
    pool = ProcessExecutor(2)
    try:
        with pytest.raises(ValueError, match="invalid literal"):
            pool.map(int, ["1", "2", "x", "4", "5"])
        assert pool.map(int, ["6", "7", "8"]) == [6, 7, 8]
    finally:
        pool.close()
    assert made and _gone(made)


def test_a_worker_that_dies_is_a_solver_error_and_the_pool_starts_anew(made):
    pool = ProcessExecutor(2)
    try:
        with pytest.raises(slspy.SolverError, match="worker processes failed"):
            pool.map(os._exit, [3, 3, 3])
        assert pool.map(abs, [-1, -2, -3]) == [1, 2, 3]
    finally:
        pool.close()
    assert made and _gone(made)


def test_without_shared_memory_the_items_go_through_pipes(monkeypatch):
    monkeypatch.setattr(shared_items, "SHM_DIR", "/nonexistent-shm-dir-for-test")
    monkeypatch.setattr(shared_items, "SharedItems", None)  # would fail if used
    assert not shared_items.available()
    pool = ProcessExecutor(2)
    try:
        assert pool.map(abs, [-1, 2, -3, 4]) == [1, 2, 3, 4]
    finally:
        pool.close()


def test_a_map_too_large_for_the_free_shared_space_goes_through_pipes(monkeypatch):
    class Tiny:
        f_bavail, f_frsize = 10, 4096

    monkeypatch.setattr(shared_items.os, "statvfs", lambda path: Tiny())
    monkeypatch.setattr(shared_items, "SharedItems", None)
    items = [{"a": np.ones(10_000)} for _ in range(4)]
    assert not shared_items.fits(shared_items.array_bytes(items))
    pool = ProcessExecutor(2)
    try:
        out = pool.map(copy.deepcopy, items)
        for original, back in zip(items, out):
            _same(original, back)
    finally:
        pool.close()


def test_a_segment_that_fills_up_falls_back_to_pipes_and_is_removed(monkeypatch, made):
    real = SharedItems.publish
    calls = []

    def full_after_two(self, item):
        calls.append(1)
        if len(calls) > 2:
            raise SharedSpaceError("the shared-memory segment is full (simulated).")
        real(self, item)

    monkeypatch.setattr(SharedItems, "publish", full_after_two)
    pool = ProcessExecutor(2)
    try:
        assert pool.map(abs, [-5, -4, -3, -2, -1]) == [5, 4, 3, 2, 1]
    finally:
        pool.close()
    assert len(calls) == 3 and len(made) == 1 and _gone(made)


def test_a_waiting_worker_stops_when_the_segment_is_removed():
    shared = SharedItems(3)
    shared.publish(1)
    done = {}
    worker = threading.Thread(target=lambda: done.update(n=run_claimed(shared.descriptor, _run, abs)))
    worker.start()
    deadline = time.monotonic() + 30
    while shared_items._get(shared._fd, shared_items.DONE) != [1] and time.monotonic() < deadline:
        time.sleep(0.01)  # until it solved the one item published
    time.sleep(0.05)
    assert worker.is_alive()  # and waits for the next
    shared.close()
    worker.join(timeout=5)
    assert not worker.is_alive() and done["n"] == 1


def test_a_waiting_worker_gives_up_when_nothing_is_published(monkeypatch):
    monkeypatch.setattr(shared_items, "PUBLISH_TIMEOUT", 0.05)
    with SharedItems(2) as shared:
        start = time.monotonic()
        assert run_claimed(shared.descriptor, _run, abs) == 0
        assert time.monotonic() - start < 5


def test_an_item_claimed_but_never_finished_is_a_solver_error():
    with SharedItems(2) as shared:
        shared.publish(-1)
        shared.publish(-2)
        fd = os.open(shared.descriptor[0], os.O_RDWR)
        try:
            assert shared_items._claim(fd, 2) == 0  # a worker took item 0, then died
        finally:
            os.close(fd)
        assert run_claimed(shared.descriptor, _run, abs) == 1
        with pytest.raises(slspy.SolverError, match="without the results of 1 of 2"):
            shared.collect(None, lambda handles, timeout: True)


def test_two_threads_share_one_pool():
    pool = ProcessExecutor(2)
    out = {}

    def run(key, sign):
        out[key] = pool.map(np.square, [np.full(50, sign * k) for k in range(25)])

    try:
        threads = [threading.Thread(target=run, args=(key, sign)) for key, sign in (("a", 1.0), ("b", -1.0))]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=120)
    finally:
        pool.close()
    for key, sign in (("a", 1.0), ("b", -1.0)):
        assert [float(v[0]) for v in out[key]] == [(sign * k) ** 2 for k in range(25)]


def test_a_task_of_an_earlier_map_claims_nothing_from_a_new_segment_under_its_name():
    with SharedItems(1) as shared:
        shared.publish(-1)
        path, count, token = shared.descriptor
        assert run_claimed((path, count, token ^ 1), _run, abs) == 0  # not this map's token
        assert run_claimed(shared.descriptor, _run, abs) == 1
        assert shared.collect(None, lambda handles, timeout: True) == [1]
