"""The Dask executors (a private cluster, a Client, an address) against serial: the same maps bit for bit.

The reference is the serial solve of the same problem; the batching is checked against its own rule (every item
once, in order, the costliest batches first); the private cluster's worker processes are checked to be gone after
``close()`` (the operating system says whether their pids still run).
"""

from __future__ import annotations

import gc
import importlib.util
import math
import os
import pickle
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import slspy
from slspy.exceptions import InvalidValueError, NotSupportedError
from slspy.synthesis.core import dask_cluster
from slspy.synthesis.core.dask_cluster import DASK_GUIDED, DASK_SMALLEST, cost_batches
from slspy.synthesis.core.executors import DaskExecutor, make_executor
from slspy.synthesis.sls import H2, SLS, Locality

distributed = pytest.importorskip("distributed")


def _alg(executor):
    return SLS(horizon=8, decomposition=True, executor=executor) + H2() + Locality(d=2)


def _system():
    # every node different: every column its own local problem, in chunks of several sizes
    return slspy.systems.random_chain(150, rng=1, spectral_radius=0.9, sparse=True)


def _same(a, b):
    for name in ("x", "u"):
        np.testing.assert_array_equal(np.asarray(a.maps[name]), np.asarray(b.maps[name]))
    assert a.objective_value == b.objective_value


def _alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _gone(pids):
    deadline = time.monotonic() + 30
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return not any(_alive(p) for p in pids)


@given(st.lists(st.floats(0.01, 100.0), min_size=1, max_size=80), st.integers(1, 8))
@settings(max_examples=200, deadline=None)
def test_cost_batches_hold_every_item_once_and_shrink_to_the_floor(weights, threads):
    groups = cost_batches(weights, threads)
    assert sorted(i for g in groups for i in g) == list(range(len(weights)))
    total = sum(weights)
    floor = total / (DASK_SMALLEST * threads)
    left = total
    for k, g in enumerate(groups):
        cost = sum(weights[i] for i in g)
        if k < len(groups) - 1:  # each closed group holds its guided share (or the floor), and not one item more
            target = max(left / (DASK_GUIDED * threads), floor)
            assert cost >= target * (1 - 1e-12)
            assert cost - min(weights[i] for i in g) < target * (1 + 1e-12)
        left -= cost
    # the costliest items go first
    order = [i for g in groups for i in g]
    assert [weights[i] for i in order] == sorted(weights, reverse=True)


def test_private_cluster_equals_serial_bit_for_bit_and_is_reused_then_closed():
    system = _system()
    serial = _alg("serial").solve(system)
    procs_alg = _alg(("processes", 2))
    try:
        procs = procs_alg.solve(system)
    finally:
        procs_alg.executor.close()
    alg = _alg(("dask", 2))
    ex = alg.executor
    assert isinstance(ex, DaskExecutor) and ex.workers == 2 and not ex._own.running  # nothing starts before a map
    with ex:
        first = alg.solve(system)
        client = ex._own.client()
        pids = sorted(client.run(os.getpid).values())
        assert len(pids) == 2 and os.getpid() not in pids
        # the workers that ran a task set themselves up (one that found every item taken may have had none)
        assert any(client.run(lambda: dask_cluster.WORKER_READY.is_set()).values())
        second = alg.solve(system)
        assert ex._own.client() is client  # the same cluster, not a new one per solve
    assert not ex._own.running
    assert _gone(pids), "the private cluster's worker processes outlived close()"
    for other in (procs, first, second):
        _same(other, serial)
    assert first.info["executor"] == "dask"


def test_a_private_cluster_that_is_never_closed_ends_with_its_executor():
    alg = _alg(("dask", 1))
    alg.solve(slspy.systems.random_chain(40, rng=0, sparse=True))
    pids = list(alg.executor._own.client().run(os.getpid).values())
    assert pids and all(_alive(p) for p in pids)
    del alg
    gc.collect()
    assert _gone(pids), "a garbage-collected executor left its cluster's worker processes running"


def test_a_client_and_an_address_equal_serial_and_leave_the_calling_process_alone():
    system = _system()
    serial = _alg("serial").solve(system)
    assert not dask_cluster.WORKER_READY.is_set()
    # a cluster of threads inside this process: its workers must not retune this process's allocator or BLAS
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=":0") as cl:
        with distributed.Client(cl) as client:
            by_client = _alg(client).solve(system)
            alg = _alg(client)
            assert alg.executor.client is client and alg.executor.clone().client is client
        by_address = _alg(cl.scheduler_address).solve(system)
    assert not dask_cluster.WORKER_READY.is_set()
    for other in (by_client, by_address):
        _same(other, serial)
        assert other.info["executor"] == "dask"


def test_map_keeps_the_order_of_the_items_whatever_their_weights():
    items = list(range(-20, 20))
    weights = [1.0 + (7 * i) % 11 for i in range(len(items))]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=":0") as cl:
        with distributed.Client(cl) as client:
            ex = DaskExecutor(client)
            assert ex.map(abs, items, weights=weights) == [abs(i) for i in items]
            assert ex.map(abs, items) == [abs(i) for i in items]
            assert ex.map(abs, []) == []
            assert ex.workers == 2
            with pytest.raises(ValueError, match="math domain"):  # a failing item's own error, as serial raises it
                ex.map(math.log, [1.0, 0.0, 2.0])
            with pytest.raises(InvalidValueError, match="weights"):
                ex.map(abs, items, weights=weights[:-1])
            with pytest.raises(InvalidValueError, match="weights"):
                ex.map(abs, items, weights=[0.0] * len(items))


def test_a_private_cluster_claims_the_items_from_shared_memory_in_order_and_raises_their_errors(monkeypatch):
    """The private cluster runs on this machine: its workers claim the items from a shared-memory segment
    (:func:`~slspy.synthesis.core.dask_cluster.run_shared`); the results come back in order, a failing item's
    own error is raised, and no segment is left in /dev/shm."""
    from slspy.synthesis.core import shared_items

    if not shared_items.available():
        pytest.skip("POSIX shared memory under /dev/shm")
    used = []
    real = dask_cluster.run_shared
    monkeypatch.setattr(dask_cluster, "run_shared", lambda *args: used.append(1) or real(*args))
    made = []
    init = shared_items.SharedItems.__init__
    monkeypatch.setattr(shared_items.SharedItems, "__init__",
                        lambda self, count: init(self, count) or made.append(self.descriptor[0]))
    items = list(range(-20, 20))
    weights = [1.0 + (7 * i) % 11 for i in range(len(items))]
    with DaskExecutor(workers=2) as ex:
        assert ex.map(abs, items, weights=weights) == [abs(i) for i in items]
        assert ex.map(np.negative, [np.arange(k, dtype=float) for k in range(9)])[8].tolist() == [-k for k in range(8)]
        with pytest.raises(ValueError, match="math domain"):
            ex.map(math.log, [1.0, 0.0, 2.0])
        assert ex.map(abs, [-1, -2]) == [1, 2]  # the cluster still serves
    assert len(used) == 4 and len(made) == 4
    assert not any(os.path.exists(path) for path in made)


def test_two_private_clusters_at_once_start_without_a_warning():
    """Each private cluster's scheduler serves HTTP on a free port: two at once (two solvers on one machine) do
    not fight for Dask's default port 8787, whose loser would warn."""
    first, second = dask_cluster.OwnedCluster(1), dask_cluster.OwnedCluster(1)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            clients = [first.client(), second.client()]
        assert clients[0].scheduler.address != clients[1].scheduler.address
        assert [c.submit(abs, -3).result() for c in clients] == [3, 3]
    finally:
        first.close()
        second.close()


@pytest.mark.parametrize("spec", [("dask", 0), ("dask", -1), ("dask", True), ("dask", 2.0), ("dask", "two")])
def test_bad_dask_options_get_typed_errors(spec):
    with pytest.raises(InvalidValueError, match="positive int"):
        make_executor(spec)


def test_workers_with_a_client_and_a_missing_dask_get_typed_errors(monkeypatch):
    with pytest.raises(InvalidValueError, match="workers="):
        DaskExecutor("tcp://127.0.0.1:1", workers=2)
    with pytest.raises(InvalidValueError, match="Client or a scheduler address"):
        DaskExecutor(8786)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "distributed" else real(name))
    with pytest.raises(NotSupportedError, match="slspy\\[distributed\\]"):
        make_executor("dask")


def test_a_private_cluster_pickles_and_clones_by_its_configuration():
    ex = make_executor(("dask", 3))
    for copy in (pickle.loads(pickle.dumps(ex)), ex.clone()):
        assert isinstance(copy, DaskExecutor) and copy.workers == 3 and copy._own is not ex._own
        assert not copy._own.running
    assert repr(ex) == "DaskExecutor(workers=3)"
    ex.close()  # nothing ran: a no-op


def test_make_executor_never_imports_dask_for_other_specs():
    code = ("import sys; from slspy.synthesis.core.executors import make_executor; "
            "ex = [make_executor(s) for s in ('serial', ('processes', 2), 'auto', 'dask', ('dask', 2))]; "
            "print(sorted(m for m in ('dask', 'distributed') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
