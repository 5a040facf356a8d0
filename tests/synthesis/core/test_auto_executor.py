"""executor="auto": serial unless its cost model says a process pool pays; the same maps either way.

The reference is the serial solve of the same problem (bit for bit); the choice is checked against the model's own
terms, with the model's constants set so that the pool must lose (a start-up of 10^9 s) or must win (no start-up,
no transfer cost), and on a small problem with the measured defaults.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

import slspy
from slspy.synthesis.core import executors
from slspy.synthesis.core.executors import AutoExecutor, make_executor
from slspy.synthesis.sls import H2, SLS, Locality


def _solve(executor):
    system = slspy.systems.random_chain(120, rng=0, spectral_radius=0.9, sparse=True)
    alg = SLS(horizon=8, decomposition=True, executor=executor) + H2() + Locality(d=2)
    return alg, alg.solve(system)


def _same_maps(a, b):
    for name in ("x", "u"):
        np.testing.assert_array_equal(np.asarray(a.maps[name]), np.asarray(b.maps[name]))
    assert a.objective_value == b.objective_value


def test_auto_chooses_serial_when_the_pool_cannot_pay(monkeypatch):
    monkeypatch.setattr(executors, "AUTO_POOL_START", 1e9)
    _, serial = _solve("serial")
    alg, auto = _solve(("auto", 2))
    est = alg.executor.last_estimate
    assert auto.info["executor"] == "auto" and auto.info["executor_choice"] == "serial"
    assert est["start"] == 1e9 and est["parallel"] > est["serial"] > 0
    assert getattr(alg.executor._pool, "_pool", None) is None  # no pool was started
    _same_maps(auto, serial)


def test_auto_uses_the_pool_when_it_pays_and_returns_the_same_maps(monkeypatch):
    for name, value in (("AUTO_POOL_START", 0.0), ("AUTO_BANDWIDTH", np.inf), ("AUTO_ROUND_TRIP", 0.0),
                        ("AUTO_MARGIN", 1.0)):
        monkeypatch.setattr(executors, name, value)
    monkeypatch.setattr(executors, "_free_cores", lambda workers: float(workers))  # an idle machine
    _, serial = _solve("serial")
    alg, auto = _solve(("auto", 2))
    try:
        est = alg.executor.last_estimate
        assert auto.info["executor_choice"] == "processes"
        assert est["parallel"] == pytest.approx(est["serial"] / 2)
        _same_maps(auto, serial)
    finally:
        alg.executor.close()


def test_auto_starts_a_pool_once_its_savings_would_have_paid_for_it(monkeypatch):
    """Items of 50 ms: a running pool of two would save about 75 ms on each map of four; with a start-up of
    0.2 s the first two maps stay serial and the third starts the pool."""
    import time

    monkeypatch.setattr(executors, "AUTO_POOL_START", 0.2)
    monkeypatch.setattr(executors, "_free_cores", lambda workers: float(workers))
    ex = AutoExecutor(2)
    try:
        choices = []
        for _ in range(3):
            assert ex.map(time.sleep, [0.05] * 4) == [None] * 4
            choices.append(ex.last_choice)
        assert choices == ["serial", "serial", "processes"]
        assert 0.06 < ex.last_estimate["gain"] < 0.2
    finally:
        ex.close()


def test_auto_keeps_a_small_problem_serial_with_the_measured_model():
    """The paper's chain (a few chunks of microseconds each): the pool's start-up alone exceeds the work."""
    alg = SLS(horizon=20, decomposition=True, executor="auto") + H2() + Locality(d=3, comm_speed=2, act_delay=1)
    result = alg.solve(slspy.systems.chain(10))
    assert result.info["executor_choice"] == "serial"
    assert getattr(alg.executor._pool, "_pool", None) is None


def test_auto_counts_only_the_cores_the_machine_has_free(monkeypatch):
    """With the other processes' load, a pool of two on two CPUs gets one core: it cannot beat serial."""
    monkeypatch.setattr(executors.os, "cpu_count", lambda: 2)
    monkeypatch.setattr(executors, "_other_load", lambda: 2.5)
    assert executors._free_cores(2) == 1.0
    monkeypatch.setattr(executors, "_other_load", lambda: 0.2)
    assert executors._free_cores(2) == pytest.approx(1.8)
    monkeypatch.setattr(executors.os, "cpu_count", lambda: 8)
    assert executors._free_cores(2) == 2.0
    monkeypatch.undo()
    assert executors._other_load() >= 0.0


def test_auto_executor_weights_clone_pickle_and_bad_input():
    ex = make_executor(("auto", 2))
    assert isinstance(ex, AutoExecutor) and ex.workers == 2
    assert ex.map(abs, [-1, -2, 3], weights=[1, 2, 3]) == [1, 2, 3]
    assert ex.last_choice == "serial"  # microsecond items: the model keeps them here
    with pytest.raises(slspy.InvalidValueError, match="weights"):
        ex.map(abs, [-1, -2], weights=[1.0])
    with pytest.raises(slspy.InvalidValueError, match="weights"):
        ex.map(abs, [-1, -2], weights=[1.0, -1.0])
    with pytest.raises(slspy.InvalidValueError, match="workers"):
        make_executor(("auto", 0))
    copy = pickle.loads(pickle.dumps(ex))
    assert isinstance(copy, AutoExecutor) and copy.workers == 2 and copy.last_choice is None
    assert ex.clone().workers == 2 and repr(ex) == "AutoExecutor(workers=2)"


def test_each_thread_reads_its_own_choice():
    """Threads sharing one executor (and its pool) each see what their own last map did."""
    import threading

    ex = AutoExecutor(2)
    seen = {}

    def run():
        ex.map(abs, [-1, -2, -3])
        seen["thread"] = ex.last_choice

    worker = threading.Thread(target=run)
    worker.start()
    worker.join()
    assert seen["thread"] == "serial"
    assert ex.last_choice is None and ex.last_estimate == {}


def test_the_process_pool_hands_out_the_costliest_items_first_and_returns_them_in_order(monkeypatch):
    """Longest processing time first: the items reach the pool by decreasing weight (ties in order), and the
    results come back in the items' own order, as serial's."""
    handed = []

    def fake_submit_all(self, function, items):
        handed.append(list(items))
        return [function(item) for item in items]

    monkeypatch.setattr(executors.ProcessExecutor, "submit_all", fake_submit_all)
    pool = executors.ProcessExecutor(2)
    items = [3, 1, 4, 1, 5, 9, 2, 6]
    weights = [1.0, 5.0, 2.0, 5.0, 0.5, 3.0, 2.0, 7.0]
    out = pool.map(lambda x: 10 * x, items, weights=weights)
    assert out == [10 * x for x in items]
    by_cost = sorted(range(len(items)), key=lambda i: (-weights[i], i))
    assert handed == [[items[i] for i in by_cost]]
    assert pool.map(lambda x: -x, items) == [-x for x in items]  # without weights: in order
    assert handed[-1] == items
    with pytest.raises(slspy.InvalidValueError, match="weights"):
        pool.map(abs, items, weights=[1.0] * 3)
