"""Column-wise localized SLS: agreement with the centralized problem, executors, sparse scale."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp

import slspy
from slspy.controllers.sls import SLSStateFeedbackController, SparseFIRMap
from slspy.exceptions import InfeasibleError, InvalidValueError, NotSupportedError
from slspy.synthesis.sls import H2, SLS, Custom, Locality, SupportMask

LOCALITIES = [
    dict(d=3, comm_speed=2, act_delay=1),
    dict(d=2, comm_speed=1, act_delay=0),
    dict(d=4, comm_speed=1.5, act_delay=0.5),
]


def _solve(system, horizon=12, *, decomposition, method="auto", locality=None, executor="serial", extra=(),
           column_options=None):
    s = SLS(horizon=horizon, decomposition=decomposition, method=method, executor=executor,
            column_options=column_options)
    s += H2()
    if locality is not None:
        s += Locality(**locality)
    for module in extra:
        s += module
    return s.solve(system)


def _dense(fir):
    return fir.toarray() if isinstance(fir, SparseFIRMap) else np.asarray(fir)


@pytest.mark.parametrize("locality", LOCALITIES)
@pytest.mark.parametrize("make", [lambda: slspy.systems.chain(9), lambda: slspy.systems.grid_2d(3, 4)])
def test_columns_match_centralized(make, locality):
    system = make()
    cols = _solve(system, decomposition=True, locality=locality)
    cent = _solve(system, decomposition=False, locality=locality)
    assert cols.solver == "direct-columns" and cent.solver == "direct-kkt"
    for name in ("x", "u"):
        np.testing.assert_allclose(_dense(cols.maps[name]), cent.maps[name], atol=1e-8, rtol=0)
    assert cols.objective_value == pytest.approx(cent.objective_value, rel=1e-8, abs=1e-8)


def test_columns_match_clarabel_and_auto_picks_columns():
    system = slspy.systems.chain(8)
    loc = LOCALITIES[0]
    auto = _solve(system, decomposition="auto", locality=loc)
    assert auto.solver == "direct-columns"
    conic = _solve(system, decomposition=False, method="cvxpy", locality=loc)
    for name in ("x", "u"):
        np.testing.assert_allclose(_dense(auto.maps[name]), conic.maps[name], atol=1e-6)
    assert auto.objective_value == pytest.approx(conic.objective_value, rel=1e-6)


def test_direct_centralized_matches_clarabel():
    system = slspy.systems.grid_2d(2, 3)
    direct = _solve(system, decomposition=False, method="direct", locality=LOCALITIES[1])
    conic = _solve(system, decomposition=False, method="cvxpy", locality=LOCALITIES[1])
    np.testing.assert_allclose(direct.maps["x"], conic.maps["x"], atol=1e-6)
    assert direct.objective_value == pytest.approx(conic.objective_value, rel=1e-6)


def test_unconstrained_limit_is_the_dare_cost():
    """No locality, long horizon: the FIR H2 cost tends to trace(B1' P B1) of the DARE."""
    system = slspy.systems.chain(6)
    res = _solve(system, horizon=40, decomposition=True)
    d = system.dense
    P = la.solve_discrete_are(d("A"), d("B2"), d("C1").T @ d("C1"), d("D12").T @ d("D12"))
    assert res.objective_value == pytest.approx(float(np.trace(d("B1").T @ P @ d("B1"))), rel=1e-9)


def test_weighted_objective_and_support_mask_match_centralized():
    system = slspy.systems.chain(7)
    n = system.n_states
    band = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= 2
    B1 = np.diag(np.linspace(0.5, 2.0, n))
    mods = [SupportMask({"x": band, "u": band})]
    s1 = SLS(horizon=10, decomposition=True) + 2.0 * H2(B1=B1) + H2()
    s2 = SLS(horizon=10, decomposition=False) + 2.0 * H2(B1=B1) + H2()
    for m in mods:
        s1 += m
        s2 += m
    r1, r2 = s1.solve(system), s2.solve(system)
    np.testing.assert_allclose(_dense(r1.maps["u"]), r2.maps["u"], atol=1e-8)
    assert r1.objective_value == pytest.approx(r2.objective_value, rel=1e-9)


def test_infeasible_locality_raises_the_same_error_on_both_paths():
    system = slspy.systems.chain(6)
    for decomposition in (True, False):
        with pytest.raises(InfeasibleError):
            _solve(system, decomposition=decomposition, locality=dict(d=1))


def test_forced_decomposition_explains_why_it_does_not_apply():
    out = slspy.LTISystem(A=np.eye(3) * 0.5, B2=np.eye(3), B1=np.eye(3), C1=np.eye(3), C2=np.eye(3))
    with pytest.raises(NotSupportedError, match="output feedback"):
        SLS(horizon=5, decomposition=True).add(H2()).solve(out)
    chain = slspy.systems.chain(4)
    with pytest.raises(NotSupportedError, match="diagonal"):
        SLS(horizon=5, decomposition=True).add(H2(B1=np.ones((4, 4)))).solve(chain)
    custom = Custom(lambda phi, h: h)
    with pytest.raises(NotSupportedError, match="not a"):
        SLS(horizon=5, decomposition=True).add(H2()).add(custom).solve(chain)
    # "auto" falls back to the centralized problem for the same modules
    res = SLS(horizon=5).add(H2()).add(Locality(d=3)).add(custom).solve(chain)
    assert res.solver != "direct-columns"
    with pytest.raises(InvalidValueError):
        SLS(horizon=5, decomposition="yes")
    with pytest.raises(InvalidValueError):
        SLS(horizon=5, executor="threads")


def test_executors_give_identical_results():
    from dask.distributed import Client, LocalCluster

    system = slspy.systems.grid_2d(4, 5)
    loc = LOCALITIES[0]
    ref = _solve(system, decomposition=True, locality=loc)
    procs = _solve(system, decomposition=True, locality=loc, executor=("processes", 2))
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=":0") as cluster:
        with Client(cluster) as client:
            dask = _solve(system, decomposition=True, locality=loc, executor=client)
        by_address = _solve(system, decomposition=True, locality=loc, executor=cluster.scheduler_address)
    for other in (procs, dask, by_address):
        for name in ("x", "u"):
            assert np.array_equal(_dense(ref.maps[name]), _dense(other.maps[name]))
        assert other.objective_value == ref.objective_value
    assert (procs.info["executor"], dask.info["executor"]) == ("processes", "dask")


def _numpy_impulse(A, B1, B2, px, pu, j, steps):
    """The SLS controller and plant stepped with plain numpy (dense taps)."""
    n = A.shape[0]
    T = len(px) - 1
    x = np.zeros(n)
    deltas = []
    xs, us = [], []
    for t in range(steps):
        xs.append(x.copy())
        delta = x - sum(px[tau] @ deltas[-(tau - 1)] for tau in range(2, T + 1) if tau - 1 <= len(deltas))
        deltas.append(delta)
        u = sum(pu[tau] @ deltas[-tau] for tau in range(1, T + 1) if tau <= len(deltas))
        us.append(u)
        w = np.zeros(B1.shape[1])
        if t == 0:
            w[j] = 1.0
        x = A @ x + B1 @ w + B2 @ u
    return np.array(xs), np.array(us)


def test_sparse_controller_matches_dense_and_numpy():
    system = slspy.systems.chain(12)
    res = _solve(system, decomposition=True, locality=LOCALITIES[0])
    px, pu = res.maps["x"], res.maps["u"]
    dense = SLSStateFeedbackController(phi_x=px, phi_u=pu)
    sparse = SLSStateFeedbackController(phi_x=[sp.csr_array(p) for p in px], phi_u=[sp.csr_array(p) for p in pu])
    assert isinstance(sparse.phi_x, SparseFIRMap)
    j, steps = 5, 20
    noise = slspy.noise.ImpulseNoise(n_w=12, index=j)
    sims = [slspy.Simulator(system=system, controller=c, noise=noise, horizon=steps).run() for c in (dense, sparse)]
    np.testing.assert_allclose(sims[0].x, sims[1].x, atol=1e-14)
    d = system.dense
    xs, us = _numpy_impulse(d("A"), d("B1"), d("B2"), px, pu, j, steps)
    np.testing.assert_allclose(sims[1].x, xs, atol=1e-12)
    np.testing.assert_allclose(sims[1].u, us, atol=1e-12)


def test_sparse_ten_thousand_states():
    n, T = 10_000, 20
    system = slspy.systems.chain(n, sparse=True)
    res = _solve(system, horizon=T, decomposition="auto", locality=LOCALITIES[0])
    phx, phu = res.maps["x"], res.maps["u"]
    assert isinstance(phx, SparseFIRMap) and phx.shape == (T + 1, n, n)
    assert phx.nnz <= n * 5 * T
    assert res.info["n_distinct_subproblems"] < 20
    # achievability, tap by tap, with sparse algebra only
    A = sp.csr_array(system.A)
    for tau in range(1, T + 1):
        nxt = phx[tau + 1] if tau < T else sp.csr_array((n, n))
        rhs = A @ phx[tau] + phu[tau]
        assert abs(nxt - rhs).max() < 1e-10
    assert abs(phx[1] - sp.identity(n)).max() < 1e-12
    # the impulse response of the closed loop is the column of the maps
    j, steps = n // 2, 30
    sim = slspy.Simulator(
        system=system, controller=res.controller, noise=slspy.noise.ImpulseNoise(n_w=n, index=j), horizon=steps
    ).run()
    for t in range(1, steps):
        want = phx[t][:, [j]].toarray().ravel() if t <= T else np.zeros(n)
        np.testing.assert_allclose(sim.x[t], want, atol=1e-12)
    # its cost is the objective's share of column j (interior columns are identical)
    z = sim.z[1:]
    assert float(np.sum(z**2)) == pytest.approx(res.objective_value / n, rel=1e-3)


def test_parallel_gathering_is_bit_identical():
    """Forked workers gather the local problems (large networks) with the same numbers."""
    from slspy.synthesis.sls import columns

    system = slspy.systems.grid_2d(6, 7)
    loc = LOCALITIES[0]
    ref = _solve(system, decomposition=True, locality=loc)
    # the tunables travel in a ColumnOptions given to SLS: gather in workers from 0 columns on
    parallel = columns.ColumnOptions(parallel_gather_min_columns=0)
    par = _solve(system, decomposition=True, locality=loc, executor=("processes", 2), column_options=parallel)
    assert ref.info["n_shapes"] > 1
    for name in ("x", "u"):
        assert np.array_equal(_dense(ref.maps[name]), _dense(par.maps[name]))
    assert par.objective_value == ref.objective_value


def test_sparse_maps_have_int32_indices():
    system = slspy.systems.chain(400, sparse=True)
    res = _solve(system, horizon=10, decomposition=True, locality=LOCALITIES[0])
    tap = res.maps["x"][3]
    assert isinstance(tap, sp.csr_array) and tap.indices.dtype == np.int32 and tap.indptr.dtype == np.int32
    assert tap.has_sorted_indices


def test_columns_that_differ_only_by_their_weight_share_a_problem():
    """B1 = diag(b): s_j = b_j^2 scales column j's cost but not its minimizer."""
    system = slspy.systems.chain(30)
    B1 = np.diag(np.linspace(0.5, 2.0, 30))
    loc = LOCALITIES[0]
    s1 = SLS(horizon=10, decomposition=True) + H2(B1=B1) + Locality(**loc)
    s2 = SLS(horizon=10, decomposition=True) + H2() + Locality(**loc)
    s3 = SLS(horizon=10, decomposition=False) + H2(B1=B1) + Locality(**loc)
    r1, r2, r3 = s1.solve(system), s2.solve(system), s3.solve(system)
    assert r1.info["n_distinct_subproblems"] == r2.info["n_distinct_subproblems"]
    for name in ("x", "u"):
        np.testing.assert_allclose(_dense(r1.maps[name]), r3.maps[name], atol=1e-8, rtol=0)
    assert r1.objective_value == pytest.approx(r3.objective_value, rel=1e-9)


def test_tiny_coupling_is_not_mistaken_for_infeasibility():
    # A coupling of 1e-5 makes the local equations ill-conditioned; the columns must still
    # agree with the centralized KKT and with cvxpy + Clarabel.
    A = slspy.systems.chain(10).dense("A").copy()
    A[5, 4] = 1e-5
    eye, zero = np.eye(10), np.zeros((10, 10))
    system = slspy.LTISystem(A=A, B1=eye, B2=eye, C1=np.vstack([eye, zero]), D12=np.vstack([zero, eye]))
    loc = Locality(d=3, comm_speed=2, act_delay=1)
    cols = (SLS(horizon=20, decomposition=True) + H2() + loc).solve(system)
    kkt = (SLS(horizon=20, decomposition=False) + H2() + loc).solve(system)
    conic = (SLS(horizon=20, method="cvxpy") + H2() + loc).solve(system)
    assert cols.objective_value == pytest.approx(kkt.objective_value, rel=1e-9)
    assert cols.objective_value == pytest.approx(conic.objective_value, rel=1e-7)
    np.testing.assert_allclose(_dense(cols.maps["x"]), kkt.maps["x"], atol=1e-8)
