"""Identical column problems found from integer keys and broadcast: the same maps as the per-column gather."""

import numpy as np
import pytest
import scipy.sparse as sp

import slspy
import slspy.synthesis.sls.columns.solve as column_solve
from slspy.fir import SparseFIRMap
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.sls.columns import ColumnOptions
from slspy.synthesis.sls.columns.lookup import Lookup, row_translates, unique_rows

LOCALITY = dict(d=3, comm_speed=2, act_delay=1)


def _dense(fir):
    return fir.toarray() if isinstance(fir, SparseFIRMap) else np.asarray(fir)


def _solve(system, *, broadcast, horizon=12, executor="serial"):
    options = ColumnOptions(broadcast_columns=broadcast)
    algorithm = SLS(horizon=horizon, column_options=options, executor=executor) + H2() + Locality(**LOCALITY)
    return algorithm.solve(system)


def _perturbed_chain(n, rng):
    """A chain whose every entry of A differs: no two columns share their local problem."""
    plant = slspy.systems.chain(n)
    A = np.array(plant.dense("A"))
    A[A != 0] *= 1.0 + 0.01 * rng.random(np.count_nonzero(A))
    return slspy.systems.LTISystem(A=A, B1=plant.dense("B1"), B2=plant.dense("B2"), C1=plant.dense("C1"),
                                   D12=plant.dense("D12"))


@pytest.mark.parametrize("make", [
    lambda: slspy.systems.chain(40),
    lambda: slspy.systems.chain(600, sparse=True),
    lambda: slspy.systems.grid_2d(9, 9, sparse=True),
    lambda: _perturbed_chain(30, np.random.default_rng(1)),
], ids=["chain40", "chain600-sparse", "grid9x9", "perturbed-chain"])
def test_broadcast_equals_the_per_column_gather(make):
    system = make()
    shared = _solve(system, broadcast=True)
    each = _solve(system, broadcast=False)
    assert shared.info["path"] == each.info["path"] == "direct-columns"
    for name in ("x", "u"):
        assert np.array_equal(_dense(shared.maps[name]), _dense(each.maps[name]))
    assert shared.objective_value == each.objective_value
    assert shared.info["n_distinct_subproblems"] == each.info["n_distinct_subproblems"]


def test_homogeneous_chain_interior_columns_are_identical():
    """The broadcast interior columns are translates of one another, as the closed-form argument says:
    Phi_x[tau][j + k, j] does not depend on j away from the ends (checked on the dense maps)."""
    n = 40
    result = _solve(slspy.systems.chain(n), broadcast=True)
    phi = _dense(result.maps["x"])
    interior = range(8, n - 8)
    for tau in range(1, phi.shape[0]):
        ref = phi[tau, 10 - 4 : 10 + 5, 10]
        for j in interior:
            assert np.array_equal(phi[tau, j - 4 : j + 5, j], ref)


def test_broadcast_with_forked_gathering_is_bit_identical():
    system = slspy.systems.chain(300, sparse=True)
    ref = _solve(system, broadcast=False)
    options = ColumnOptions(broadcast_columns=True, parallel_gather_min_columns=0)
    algorithm = SLS(horizon=12, column_options=options, executor=("processes", 2)) + H2() + Locality(**LOCALITY)
    par = algorithm.solve(system)
    for name in ("x", "u"):
        assert np.array_equal(_dense(ref.maps[name]), _dense(par.maps[name]))
    assert par.objective_value == ref.objective_value


def test_row_translates_match_the_lookup():
    """Rows of one class read the same values at the same offsets (checked entry by entry with Lookup)."""
    rng = np.random.default_rng(4)
    n = 30
    M = sp.diags_array([np.full(n - 1, 2.0), np.full(n, -1.0), np.full(n - 2, 0.5)], offsets=[-1, 0, 2]).tolil()
    M[5, 7] = 3.0  # one row differs
    M[9, 9] = rng.random()
    classes = row_translates(M)
    look = Lookup(M)
    for i in range(n):
        for k in range(n):
            if classes[i] != classes[k]:
                continue
            for d in range(-3, 4):
                if 0 <= i + d < n and 0 <= k + d < n:
                    assert look(np.array([i]), np.array([i + d]))[0] == look(np.array([k]), np.array([k + d]))[0]
    assert classes[5] != classes[6] and classes[9] != classes[10]
    assert classes[10] == classes[11]
    wide = sp.csr_array(np.ones((3, 100)))
    assert row_translates(wide) is None


@pytest.mark.parametrize("dtype", [np.float64, np.int32])  # 8-byte rows are hashed; others compared as bytes
def test_unique_rows_against_a_python_set(dtype):
    """``unique_rows`` against a dictionary of the rows' bytes; all-distinct rows keep their order."""
    rng = np.random.default_rng(11)
    base = rng.integers(0, 3, size=(40, 5)).astype(dtype)  # few values: many repeated rows
    for data in (base, np.unique(base, axis=0)[::-1]):
        first, inverse = unique_rows(data)
        seen: dict[bytes, int] = {}
        for row in data:
            seen.setdefault(row.tobytes(), len(seen))
        assert first.size == len(seen)
        assert np.array_equal(data[first][inverse], data)
        assert len({data[i].tobytes() for i in first}) == first.size
        if first.size == data.shape[0]:  # every row distinct: the identity, no copy needed
            assert np.array_equal(first, np.arange(data.shape[0])) and np.array_equal(inverse, first)


def test_no_translate_search_on_a_heterogeneous_network(monkeypatch):
    """Distinct rows of A (every node different): no two columns can be translates, so no classes are built;
    a homogeneous chain gets them. Either way the maps equal the per-column gather (above)."""
    found = []
    real = column_solve._translates
    monkeypatch.setattr(column_solve, "_translates", lambda *args: found.append(real(*args)) or found[-1])
    _solve(_perturbed_chain(30, np.random.default_rng(2)), broadcast=True)
    _solve(slspy.systems.chain(30), broadcast=True)
    assert found[0] is None
    assert found[1] is not None and int(found[1]["A"].max()) + 1 < 30
