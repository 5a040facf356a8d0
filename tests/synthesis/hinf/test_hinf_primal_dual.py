"""The primal-dual H-infinity path ("hinf-primal-dual") against the plain LMI, fine grids, the dual barrier and
simulation: hand-made plants, scale invariance, mirror symmetry on and off, failures, threads and plan()."""

from __future__ import annotations

import contextlib
import time

import numpy as np
import pytest
from test_hinf_exact import LMI, LOC, _solve_in_threads
from test_hinf_fast import _check_achievable_and_realized, _sf_map

import slspy
from slspy.exceptions import InfeasibleError, InvalidTypeError, InvalidValueError, NotSupportedError
from slspy.fir import fir_hinf_norm
from slspy.synthesis.sls import SLS, HInf, Locality, LocalityWarning, SupportMask
from slspy.synthesis.sls.hinf.primal_dual import HInfPrimalDualPath

PD, BARRIER = "hinf-primal-dual", "hinf-dual-barrier"
OF_OPTIONS = {"static_regularization_constant": 1e-7}


def _solve(system, T, *modules, method, **options):
    alg = SLS(horizon=T, method=method, **options)
    for m in modules:
        alg = alg + m
    return alg.solve(system)


def _check(res, g, *, tol=1e-6):
    """The value is the returned map's own norm on an independent fine grid, and the certificate closes."""
    info = res.info
    assert info["path"] == PD
    assert res.objective_value == pytest.approx(fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert info["hinf_lower_bound"] <= info["hinf_upper_bound"]
    assert info["hinf_gap"] <= tol * max(1.0, info["hinf_lower_bound"])
    assert info["hinf_norm"] == res.objective_value


@pytest.mark.parametrize("n, T, local", [(3, 4, False), (4, 4, True), (5, 3, True), (6, 5, True)])
def test_agrees_with_the_plain_lmi_and_realizes_its_maps(n, T, local):
    """Chains with and without locality (odd and even: the mirror symmetry has a fixed state or not)."""
    plant = slspy.systems.chain(n=n)
    mods = (HInf(), Locality(**LOC)) if local else (HInf(),)
    res = _solve(plant, T, *mods, method=PD)
    lmi = _solve(plant, T, *mods, method=LMI)
    _check(res, _sf_map(plant, res.maps))
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    assert res.info["hinf_lower_bound"] <= lmi.objective_value * (1 + 1e-7)
    if local:
        masks = Locality(**LOC).support(plant, T)
        for name in ("x", "u"):
            assert np.all(res.maps[name][~masks[name]] == 0)
    _check_achievable_and_realized(plant, res, horizon=T + 6, atol=1e-8, recursion_atol=1e-8)


def test_the_paper_chain_with_locality_agrees_with_the_lmi():
    """The paper's 10-state chain with Locality(d=3, comm_speed=2, act_delay=1) at T = 6 (the LMI's size allows)."""
    plant = slspy.systems.chain(n=10)
    res = _solve(plant, 6, HInf(), Locality(**LOC), method="auto")
    lmi = _solve(plant, 6, HInf(), Locality(**LOC), method=LMI)
    _check(res, _sf_map(plant, res.maps))
    assert res.info["hinf_symmetry"]
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)


def test_symmetry_off_and_the_dual_barrier_reach_the_same_optimum():
    plant = slspy.systems.chain(n=5)
    loc = Locality(**LOC)
    sym = _solve(plant, 4, HInf(), loc, method=PD)
    plain = _solve(plant, 4, HInf(), loc, method=HInfPrimalDualPath(symmetry=False))
    barrier = _solve(plant, 4, HInf(), loc, method=BARRIER)
    assert sym.info["hinf_symmetry"] and not plain.info["hinf_symmetry"]
    assert sym.objective_value == pytest.approx(plain.objective_value, rel=2e-6)
    assert sym.objective_value == pytest.approx(barrier.objective_value, rel=2e-6)
    # fewer iterations than the barrier's Newton steps, which is the point of the path
    assert sym.info["hinf_iterations"] < barrier.info["hinf_iterations"]


def test_weighted_wide_map_agrees_with_the_lmi():
    """0.5 * HInf with a 2 x 4 map (wide: the dual is on the transposed side)."""
    plant = slspy.systems.chain(n=3)
    C1 = np.vstack([np.array([[1.0, 0.5, 0.0]]), np.zeros((1, 3))])
    D12 = np.vstack([np.zeros((1, 3)), np.array([[0.0, 0.3, 0.0]])])
    B1 = np.hstack([np.eye(3), np.array([[0.2], [0.0], [1.0]])])
    module = 0.5 * HInf(C1=C1, D12=D12, B1=B1, D11=np.zeros((2, 4)))
    res = _solve(plant, 3, module, method=PD)
    lmi = _solve(plant, 3, module, method=LMI)
    g = _sf_map(plant, res.maps, C1=C1, D12=D12, B1=B1)
    assert res.objective_value == pytest.approx(0.5 * fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)


@pytest.mark.parametrize("beta", [1e-3, 1e-7])
def test_a_badly_scaled_plant_has_the_unscaled_optimum(beta):
    """B2 = beta I with D12 = beta [0; I]: Phi_u' = beta Phi_u maps the achievable sets onto each other and leaves
    the map unchanged, so the optimum is the unscaled plant's."""
    base = slspy.systems.chain(n=4)
    d = base.dense
    scaled = slspy.LTISystem(A=d("A"), B1=d("B1"), B2=beta * d("B2"), C1=d("C1"), D12=beta * d("D12"))
    ref = _solve(base, 4, HInf(), Locality(**LOC), method=PD)
    res = _solve(scaled, 4, HInf(), Locality(**LOC), method=PD)
    assert res.objective_value == pytest.approx(ref.objective_value, rel=1e-6)
    np.testing.assert_allclose(beta * res.maps["u"], ref.maps["u"], atol=1e-5)


def test_declines_refuses_and_falls_back():
    plant = slspy.systems.chain(n=3)
    with pytest.raises(NotSupportedError, match="did not close the gap in 1 iterations"):
        _solve(plant, 4, HInf(), method=HInfPrimalDualPath(max_iterations=1))
    rows = {r["path"]: r for r in (SLS(horizon=4, method=HInfPrimalDualPath(max_parameters=10)) + HInf()).plan(plant)}
    assert not rows[PD]["accepted"] and "max_parameters" in rows[PD]["reason"]
    # with method="auto" a declined primal-dual path hands over to the next one (modal on this plant, first)
    plan = (SLS(horizon=4) + HInf() + Locality(**LOC)).plan(plant)
    order = [r["path"] for r in plan if r["accepted"]]
    assert order.index(PD) < order.index(BARRIER)


def test_bad_input():
    for kwargs in ({"tol": 0.0}, {"tol": 1.5}, {"step_fraction": 1.0}, {"step_fraction": 0.0},
                   {"max_iterations": 0}):
        with pytest.raises(InvalidValueError):
            HInfPrimalDualPath(**kwargs)
    for kwargs in ({"tol": True}, {"tol": "1e-6"}, {"max_parameters": 2.5}, {"symmetry": "yes"}):
        with pytest.raises(InvalidTypeError):
            HInfPrimalDualPath(**kwargs)


def test_concurrent_solves_match_the_serial_ones():
    """Each solve limits the BLAS pool to one thread while inside (reference-counted): threads get the serial
    answers, to rounding (OpenBLAS may ignore the limit in a thread other than the main one, and its thread count
    changes the last bits of the larger products; a solve that shared state with another would be far off)."""
    jobs = [(slspy.systems.chain(n=4), SLS(horizon=4, method=PD) + HInf() + Locality(**LOC)),
            (slspy.systems.chain(n=5), SLS(horizon=3, method=PD) + HInf() + Locality(**LOC)),
            (slspy.systems.chain(n=3), SLS(horizon=4, method=PD) + HInf())]
    serial = [alg.solve(plant).objective_value for plant, alg in jobs]
    threaded = [res.objective_value for res in _solve_in_threads(jobs)]
    assert threaded == pytest.approx(serial, rel=1e-10)


def test_zero_taps_are_trimmed_without_changing_the_norm():
    """A delay leaves the H-infinity norm unchanged: the blocks drop the zero taps, the exact norm is the same."""
    import scipy.sparse as sp

    from slspy.synthesis.sls.hinf.barrier import DualBarrier as _DualBarrier
    from slspy.synthesis.sls.hinf.barrier import ReducedBarrier as _Reduced
    from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks
    from slspy.synthesis.sls.hinf.reduction import trim_taps as _trim_taps

    rng = np.random.default_rng(7)
    taps, rows, cols = 7, 3, 2
    J = rng.standard_normal((taps, rows, cols, 4))
    g0 = rng.standard_normal((taps, rows, cols))
    J[[0, 1, 6]] = 0.0
    g0[[0, 1, 6]] = 0.0
    Jt, gt, shape = _trim_taps(sp.csr_array(J.reshape(-1, 4)), g0.ravel(), (taps, rows, cols))
    assert shape == (4, rows, cols) and Jt.shape == (4 * rows * cols, 4)
    red = _Reduced(J=sp.csr_array(J.reshape(-1, 4)), g0=g0.ravel(), shape=(taps, rows, cols), Nsym=None, ysym=None,
                   blocks=[_DualBarrier(Jt, gt, shape)])
    y = rng.standard_normal(4)
    full = (J.reshape(-1, 4) @ y + g0.ravel()).reshape(taps, rows, cols)
    assert red.exact_norm(y) == pytest.approx(fir_hinf_peaks(full)[0], rel=1e-12)
    assert red.exact_norm(y) == pytest.approx(fir_hinf_norm(full, n_grid=1 << 14), rel=1e-8)


def test_the_size_limit_counts_the_halves_of_a_mirror_symmetric_plant():
    """chain(4), T = 3: the unreduced dual has 10 + 3 * 16 = 58 parameters, the two mirror halves 2 (3 + 3 * 4) = 30.
    With max_parameters=40 the path accepts the symmetric plant and solves it (the LMI's optimum); a support that
    breaks the mirror leaves the full dual (42 parameters once the zero tap is dropped), and the path declines
    saying why, while method="auto" answers through another path."""
    from slspy.sls import SupportMask

    plant = slspy.systems.chain(n=4)
    path = HInfPrimalDualPath(max_parameters=40)
    rows = {r["path"]: r for r in (SLS(horizon=3, method=path) + HInf() + Locality(**LOC)).plan(plant)}
    assert rows[PD]["accepted"]
    res = _solve(plant, 3, HInf(), Locality(**LOC), method=path)
    lmi = _solve(plant, 3, HInf(), Locality(**LOC), method=LMI)
    assert res.info["hinf_symmetry"] and res.info["n_dual_parameters"] <= 40
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    mask = np.ones((4, 4, 4), dtype=bool)
    mask[:, 0, 1] = False  # u_0 may not react to w_1; its mirror u_3 <- w_2 stays allowed
    with pytest.raises(NotSupportedError, match="mirror symmetry"):
        _solve(plant, 3, HInf(), SupportMask({"u": mask}), method=path)
    # without the symmetry the unreduced count decides, as before
    rows = {r["path"]: r for r in (SLS(horizon=3, method=HInfPrimalDualPath(max_parameters=40, symmetry=False))
                                   + HInf()).plan(plant)}
    assert not rows[PD]["accepted"] and "58 parameters" in rows[PD]["reason"]


def test_the_symmetric_estimates_cover_the_measured_peak_and_are_not_far_above_it():
    """The plan's memory for the paper's chain with locality (T = 12, mirror halves) against tracemalloc's peak of
    the solve: at least the peak, at most four times it (the unreduced count was ten times too high)."""
    import tracemalloc

    plant = slspy.systems.chain(n=10)
    alg = SLS(horizon=12, method=PD) + HInf() + Locality(**LOC)
    row = {r["path"]: r for r in alg.plan(plant)}[PD]
    tracemalloc.start()
    try:
        res = alg.solve(plant)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert res.info["hinf_symmetry"]
    assert peak <= row["memory"] <= 4.0 * peak


def test_planning_hinf_on_a_huge_sparse_plant_is_quick_and_typed():
    """Reproduction: (SLS(horizon=20) + HInf()).plan(plant) on a 100 000-state sparse chain with 30 disturbances
    raised numpy's MemoryError (75 GiB): the modal path densified A, B2, C1 and D12 to test its conditions. It is
    now refused by size, the Toeplitz-dual paths by their parameter count, and a solve is a ResourceLimitError."""
    import time

    import scipy.sparse as sp

    from slspy.exceptions import ResourceLimitError

    n = 100_000
    A = sp.diags([0.3 * np.ones(n - 1), 0.5 * np.ones(n), 0.3 * np.ones(n - 1)], [-1, 0, 1], format="csr")
    B1 = sp.csr_matrix((np.ones(30), (np.arange(30) * 1000, np.arange(30))), shape=(n, 30))
    eye, zero = sp.identity(n, format="csr"), sp.csr_matrix((n, n))
    plant = slspy.LTISystem(A=A, B1=B1, B2=eye, C1=sp.vstack([eye, zero]).tocsr(), D12=sp.vstack([zero, eye]).tocsr())
    alg = SLS(horizon=20) + HInf()
    start = time.perf_counter()
    rows = {r["path"]: r for r in alg.plan(plant)}
    assert time.perf_counter() - start < 10.0
    assert not rows["hinf-modal"]["accepted"] and "100000 states" in rows["hinf-modal"]["reason"]
    assert not rows[PD]["accepted"] and "18465 parameters" in rows[PD]["reason"]
    with pytest.raises(ResourceLimitError):
        alg.solve(plant)


def test_a_stalling_solve_declines_early_and_auto_answers():
    """A nilpotent state that no input reaches makes the least-squares Gram singular at the optimum and the steps
    short; the path used to run its 60 iterations before declining. It now declines once the steps stay below
    0.2 for 8 iterations, and "auto" answers through the barrier with the LMI's optimum."""
    A = np.array([[0.5, 0.2, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 0.0]])
    stuck = slspy.LTISystem(A=A, B2=np.array([[1.0], [1.0], [0.0]]), B1=np.eye(3),
                            C1=np.vstack([np.eye(3), np.zeros((1, 3))]), D12=np.vstack([np.zeros((3, 1)), [[1.0]]]))
    with pytest.raises(NotSupportedError, match="stayed below 0.2 for 8 iterations"):
        _solve(stuck, 5, HInf(), method=HInfPrimalDualPath(symmetry=False))
    res = _solve(stuck, 5, HInf(), method="auto")
    assert res.info["path"] == BARRIER
    assert res.objective_value == pytest.approx(_solve(stuck, 5, HInf(), method=LMI).objective_value, rel=1e-6)


# -- small gaps, zero optimum, memory estimate; hand-made plants against the LMI; mirror symmetry; failures; threads


def _check_against_lmi(res, lmi, g, alpha):
    """The value is alpha times the returned map's norm on a fine grid, the LMI's optimum to 1e-6, and the
    certificate (a bound on the norm, without alpha) stays below the LMI's optimum."""
    assert res.info["path"] == PD
    assert res.objective_value == pytest.approx(alpha * fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    assert alpha * res.info["hinf_lower_bound"] <= lmi.objective_value * (1 + 1e-7)
    assert res.info["hinf_gap"] <= 1e-6 * res.info["hinf_lower_bound"]


def _random_weights(rng, n, m, nz, nw, *, d11):
    return dict(C1=rng.standard_normal((nz, n)), D12=rng.standard_normal((nz, m)), B1=rng.standard_normal((n, nw)),
                D11=rng.standard_normal((nz, nw)) if d11 else np.zeros((nz, nw)))


def _three_ways(plant, T, *mods):
    sym = _solve(plant, T, *mods, method=PD)
    plain = _solve(plant, T, *mods, method=HInfPrimalDualPath(symmetry=False))
    lmi = _solve(plant, T, *mods, method=LMI)
    assert not plain.info["hinf_symmetry"]
    for res in (sym, plain):
        assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
        assert res.info["hinf_lower_bound"] <= lmi.objective_value * (1 + 1e-7)
    return sym


def _persymmetric(n):
    """A = M + J M J random (J the reversal), two actuators at the end states (B2's columns swap)."""
    rng = np.random.default_rng(n)
    M = 0.4 * rng.standard_normal((n, n))
    B2 = np.zeros((n, 2))
    B2[[0, n - 1], [0, 1]] = 1.7
    plant = slspy.LTISystem(A=M + M[::-1, ::-1], B2=B2, B1=np.eye(n))
    C1, D12 = np.vstack([np.eye(n), np.zeros((2, n))]), np.vstack([np.zeros((n, 2)), np.eye(2)])
    return plant, C1, D12, (HInf(C1=C1, D12=D12), Locality(d=2, comm_speed=2, act_delay=0))


def _complete_graph(n):
    """The dense random A makes the default graph complete: Locality warns from 4 states on (and restricts only
    the information pattern)."""
    return pytest.warns(LocalityWarning, match="complete") if n >= 4 else contextlib.nullcontext()


@pytest.mark.parametrize("path, beta", [(PD, 1e-3), (PD, 1e-8), (BARRIER, 1e-3), (BARRIER, 1e-8),
                                        ("scs-hinf-certified", 1e-3), ("cvxpy-hinf-cuts", 1e-8)])
def test_the_gap_is_relative_for_maps_of_small_norm(path, beta):
    """Reproduction: chain(4), B1 = 1e-8 I, SLS(horizon=4, method="hinf-primal-dual") + HInf() + Locality(d=3,
    comm_speed=2, act_delay=1) returned 1.4377e-08 after one iteration, 23% above the optimum 1.17205e-08
    (B1 scales the map, so the optimum is 1e-8 times the unscaled one); with B1 = 1e-3 I it was 7e-5 too high
    (the barrier 2.8e-4; "scs-hinf-certified" and "cvxpy-hinf-cuts" returned 1.3474e-8). The stopping rule
    ``upper - lower <= tol * max(1, lower)`` was absolute below 1; it is relative now on every certified path,
    down to a floor far below the map's scale."""
    base = slspy.systems.chain(n=4)
    d = base.dense
    scaled = slspy.LTISystem(A=d("A"), B1=beta * d("B1"), B2=d("B2"), C1=d("C1"), D12=d("D12"))
    ref = _solve(base, 4, HInf(), Locality(**LOC), method=LMI).objective_value
    if path in (PD, BARRIER):
        res = _solve(scaled, 4, HInf(), Locality(**LOC), method=path)
    else:
        # the conic paths may not reach a relative 1e-6 at this scale: a typed refusal, never a wrong value
        try:
            res = _solve(scaled, 4, HInf(), Locality(**LOC), method=path)
        except (NotSupportedError, slspy.SolverError) as exc:
            assert "did not close" in str(exc) or "stalled" in str(exc) or "failed" in str(exc)
            return
    assert res.objective_value == pytest.approx(beta * ref, rel=1e-6)
    assert res.info["hinf_lower_bound"] <= beta * ref * (1 + 1e-7)
    assert res.info["hinf_gap"] <= 1e-6 * res.info["hinf_lower_bound"]
    assert res.objective_value == pytest.approx(fir_hinf_norm(_sf_map(scaled, res.maps), n_grid=1 << 15), rel=1e-8)


def test_a_zero_optimum_still_returns():
    """The relative rule keeps a floor: a wide-open plant (B2 = I, one regulated output) whose map can be made
    exactly zero still returns at once, with the zero map, rather than chasing a relative gap at 0."""
    rng = np.random.default_rng(0)
    plant = slspy.LTISystem(A=0.5 * rng.standard_normal((3, 3)), B2=np.eye(3), B1=np.eye(3))
    w = _random_weights(rng, 3, 3, 1, 3, d11=False)
    res = _solve(plant, 3, HInf(**w), method=PD)
    assert res.objective_value < 1e-12
    assert fir_hinf_norm(_sf_map(plant, res.maps, C1=w["C1"], D12=w["D12"], B1=w["B1"]), n_grid=1 << 12) < 1e-12


def test_the_memory_estimate_follows_the_problem_size():
    """Reproduction: (SLS(horizon=6) + HInf() + Locality(d=3, comm_speed=2, act_delay=1)).plan(chain(10)) gave
    281 MB for "hinf-primal-dual" (and "hinf-dual-barrier") whatever the size: 256 MB of it was a fixed
    4 x _CHUNK_BYTES for the chunks of shifted copies, which are far smaller on small problems (measured peak
    9 MB with the symmetry, 20 MB without), so memory_limit=150e6 refused the path. The estimate now counts the
    chunks' true size and still covers the measured peak."""
    import tracemalloc

    plant = slspy.systems.chain(n=6)
    alg = SLS(horizon=6, method=HInfPrimalDualPath(symmetry=False)) + HInf() + Locality(**LOC)
    row = {r["path"]: r for r in alg.plan(plant)}[PD]
    assert row["accepted"] and row["memory"] < 50e6
    tracemalloc.start()
    try:
        alg.solve(plant)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak <= row["memory"]
    small = SLS(horizon=6, memory_limit=150e6) + HInf() + Locality(**LOC)
    assert small.solve(slspy.systems.chain(n=10)).info["path"] == PD


@pytest.mark.parametrize("seed, n, m, nz, nw, T, d11, mask", [
    (2, 3, 2, 4, 2, 5, False, False),  # tall map, non-square B2
    (1, 3, 2, 2, 4, 4, True, False),  # wide map with D11 (G[0] != 0: no tap trimmed)
    (4, 4, 2, 3, 3, 4, True, True),  # support masks on Phi_x and Phi_u
    (2, 4, 3, 1, 4, 3, False, True),  # one regulated output
])
def test_random_state_feedback_agrees_with_the_lmi_and_is_realized(seed, n, m, nz, nw, T, d11, mask):
    """Random plants with 3 * HInf(C1=.., D12=.., B1=.., D11=..): the LMI's optimum, the value the map's own
    norm, and the controller reproduces the maps in simulation (impulses on each w)."""
    rng = np.random.default_rng(seed)
    plant = slspy.LTISystem(A=0.6 * rng.standard_normal((n, n)), B2=rng.standard_normal((n, m)), B1=np.eye(n))
    w = _random_weights(rng, n, m, nz, nw, d11=d11)
    mods = [3 * HInf(**w)]
    if mask:
        mx = rng.random((n, n)) < 0.8
        np.fill_diagonal(mx, True)
        mods.append(SupportMask({"x": mx, "u": rng.random((m, n)) < 0.8}))
    res = _solve(plant, T, *mods, method=PD)
    lmi = _solve(plant, T, *mods, method=LMI)
    g = _sf_map(plant, res.maps, C1=w["C1"], D12=w["D12"], B1=w["B1"])
    g[0] += w["D11"]
    _check_against_lmi(res, lmi, g, 3.0)
    if mask:
        assert np.all(res.maps["x"][:, ~mx] == 0)
    _check_achievable_and_realized(plant, res, horizon=T + 4, atol=1e-8, recursion_atol=1e-8)


def test_random_output_feedback_agrees_with_the_lmi():
    """A random 3-state output-feedback plant (2 inputs, 2 outputs, D11 != 0) at T = 3."""
    rng = np.random.default_rng(11)
    n, m, p, nz, nw = 3, 2, 2, 2, 2
    w = _random_weights(rng, n, m, nz, nw, d11=True)
    D21 = rng.standard_normal((p, nw))
    plant = slspy.LTISystem(A=0.6 * rng.standard_normal((n, n)), B2=rng.standard_normal((n, m)),
                            C2=rng.standard_normal((p, n)), D21=D21, **w)
    res = _solve(plant, 3, 2 * HInf(), method=PD)
    lmi = _solve(plant, 3, 2 * HInf(), method=LMI, solver_options=OF_OPTIONS)
    mp = res.maps
    phi = np.concatenate([np.concatenate([mp["xx"], mp["xy"]], axis=2),
                          np.concatenate([mp["ux"], mp["uy"]], axis=2)], axis=1)
    g = np.einsum("ij,tjk,kl->til", np.hstack([w["C1"], w["D12"]]), phi, np.vstack([w["B1"], D21]))
    g[0] += w["D11"]
    _check_against_lmi(res, lmi, g, 2.0)


@pytest.mark.parametrize("which", ["B2", "C1", "B1"])
@pytest.mark.parametrize("scale", [1e-8, 1e8])
def test_extreme_scaling_gives_the_scaled_optimum(which, scale):
    """chain(4) with Locality and one of B2, C1, B1 multiplied by 1e-8 or 1e8 (the LMI is inaccurate there):
    scaling B1 scales the optimum; scaling B2 is scaling D12 by the inverse; scaling C1 is the unscaled
    problem with HInf(C1=scale * C1). The path answers all of them, to 1e-6 of the reference."""
    base = slspy.systems.chain(n=4)
    d = base.dense
    mats = dict(A=d("A"), B1=d("B1"), B2=d("B2"), C1=d("C1"), D12=d("D12"))
    mats[which] = scale * mats[which]
    res = _solve(slspy.LTISystem(**mats), 4, HInf(), Locality(**LOC), method=PD)
    if which == "B1":
        ref = scale * _solve(base, 4, HInf(), Locality(**LOC), method=PD).objective_value
    elif which == "B2":
        ref = _solve(base, 4, HInf(D12=d("D12") / scale), Locality(**LOC), method=BARRIER).objective_value
    else:
        ref = _solve(base, 4, HInf(C1=scale * d("C1")), Locality(**LOC), method=BARRIER).objective_value
    assert res.objective_value == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("n", [4, 5])
def test_constraints_that_break_the_mirror_symmetry_switch_it_off(n):
    """The chain is mirror symmetric, a support mask on one end is not: the symmetry must not be used."""
    plant = slspy.systems.chain(n=n)
    mu = np.ones((n, n), bool)
    mu[0, 1:] = False
    mx = np.ones((n, n), bool)
    mx[0, n - 1] = False
    sym = _three_ways(plant, 4, HInf(), Locality(**LOC), SupportMask({"u": mu, "x": mx}))
    assert not sym.info["hinf_symmetry"]


@pytest.mark.parametrize("n", [4, 5])
def test_symmetric_weights_other_than_the_identity_use_the_symmetry(n):
    """A persymmetric B1 (B1 = M + J M J, J the reversal) and a B1 whose two columns swap under the reversal."""
    plant = slspy.systems.chain(n=n)
    M = np.random.default_rng(n).standard_normal((n, n))
    for B1 in (M + M[::-1, ::-1], np.eye(n)[:, [0, n - 1]]):
        sym = _three_ways(plant, 4, HInf(B1=B1), Locality(**LOC))
        assert sym.info["hinf_symmetry"]


@pytest.mark.parametrize("n", [3, 4, 6])
def test_persymmetric_plants_with_actuators_at_the_ends(n):
    """_persymmetric(n) at T = 5: the symmetry is used and all three answers agree."""
    plant, C1, D12, mods = _persymmetric(n)
    with _complete_graph(n):
        sym = _three_ways(plant, 5, *mods)
    assert sym.info["hinf_symmetry"]
    g = _sf_map(plant, sym.maps, C1=C1, D12=D12)
    assert sym.objective_value == pytest.approx(fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)


def test_a_stalled_symmetric_solve_hands_over_to_the_barrier():
    """_persymmetric(5) at T = 5: with the symmetry the primal-dual steps shrink to 0.02 (one symmetry block's
    Z tends to zero, the least-squares Gram in its variables becomes singular); the path used to decline after 60
    iterations (lower 4.46863, upper 4.47854). "auto" answers with the LMI's optimum, and so does the unreduced
    primal-dual solve."""
    plant, _, _, mods = _persymmetric(5)
    with _complete_graph(5):
        lmi = _solve(plant, 5, *mods, method=LMI).objective_value
    with _complete_graph(5):
        res = _solve(plant, 5, *mods, method="auto")
    assert res.objective_value == pytest.approx(lmi, rel=1e-6)
    assert res.info["path"] in (PD, BARRIER)
    with _complete_graph(5):
        plain = _solve(plant, 5, *mods, method=HInfPrimalDualPath(symmetry=False))
    assert plain.objective_value == pytest.approx(lmi, rel=1e-6)


def test_the_primal_dual_path_solves_the_stalled_symmetric_case():
    """_persymmetric(5) at T = 5: the symmetry-reduced steps stay short (one block inactive), so the path restarts
    without the reduction and returns the LMI's optimum itself (info says so)."""
    plant, _, _, mods = _persymmetric(5)
    with _complete_graph(5):
        lmi = _solve(plant, 5, *mods, method=LMI).objective_value
    with _complete_graph(5):
        res = _solve(plant, 5, *mods, method=PD)
    assert res.info["hinf_symmetry_restart"] and not res.info["hinf_symmetry"]
    assert res.objective_value == pytest.approx(lmi, rel=1e-6)


def test_a_symmetric_d11_keeps_the_symmetry_and_an_asymmetric_one_breaks_it():
    plant = slspy.systems.chain(n=4)
    D11 = 0.3 * np.vstack([np.eye(4) + np.eye(4)[::-1], np.zeros((4, 4))])
    assert _three_ways(plant, 3, HInf(D11=D11), Locality(**LOC)).info["hinf_symmetry"]
    D11 = np.zeros((8, 4))
    D11[0, 0] = 0.5
    assert not _three_ways(plant, 3, HInf(D11=D11), Locality(**LOC)).info["hinf_symmetry"]


def test_infeasible_locality_and_short_horizons():
    """The path declines (NotSupportedError when asked for by name); with "auto" the infeasibility is reported
    or another path answers."""
    plant = slspy.systems.chain(n=4)
    tight = Locality(d=1, comm_speed=1, act_delay=3)
    with pytest.raises(NotSupportedError, match="infeasible"):
        _solve(plant, 4, HInf(), tight, method=PD)
    with pytest.raises(InfeasibleError):
        _solve(plant, 4, HInf(), tight, method="auto")
    with pytest.raises(NotSupportedError, match="constant map"):  # T = 1: the map is fixed
        _solve(plant, 1, HInf(), method=PD)
    # T = 1: Phi_x = I z^-1 and A + B2 Phi_u[1] = 0 fix the map at (C1 - D12 B2^-1 A) B1 z^-1
    d = plant.dense
    fixed = np.linalg.norm((d("C1") - d("D12") @ np.linalg.solve(d("B2"), d("A"))) @ d("B1"), 2)
    assert _solve(plant, 1, HInf(), method="auto").objective_value == pytest.approx(fixed, rel=1e-6)
    res = _solve(plant, 2, HInf(), Locality(**LOC), method="auto")
    assert res.info["path"] == PD
    assert res.objective_value == pytest.approx(_solve(plant, 2, HInf(), Locality(**LOC), method=LMI)
                                                .objective_value, rel=1e-6)
    for k in (1, 2, 3):
        with pytest.raises(NotSupportedError, match=f"did not close the gap in {k} iterations"):
            _solve(plant, 4, HInf(), method=HInfPrimalDualPath(max_iterations=k))


def test_degenerate_maps():
    """A column of B1 that is zero (a w that reaches nothing), zero rows of C1/D12, and a nilpotent state that
    no input reaches (the path may decline there; "auto" then answers with the LMI's optimum)."""
    plant = slspy.systems.chain(n=4)
    B1 = np.hstack([np.eye(4), np.zeros((4, 1))])
    res = _solve(plant, 4, HInf(B1=B1), Locality(**LOC), method=PD)
    assert res.objective_value == pytest.approx(_solve(plant, 4, HInf(), Locality(**LOC), method=LMI)
                                                .objective_value, rel=1e-6)
    C1 = np.vstack([np.eye(4), np.zeros((2, 4))])
    D12 = np.vstack([np.zeros((4, 4)), np.eye(4)[:1], np.zeros((1, 4))])
    res = _solve(plant, 4, HInf(C1=C1, D12=D12), Locality(**LOC), method=PD)
    lmi = _solve(plant, 4, HInf(C1=C1, D12=D12), Locality(**LOC), method=LMI)
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    A = np.array([[0.5, 0.2, 0.0], [0.0, 0.3, 0.0], [0.0, 0.0, 0.0]])
    stuck = slspy.LTISystem(A=A, B2=np.array([[1.0], [1.0], [0.0]]), B1=np.eye(3),
                            C1=np.vstack([np.eye(3), np.zeros((1, 3))]), D12=np.vstack([np.zeros((3, 1)), [[1.0]]]))
    res = _solve(stuck, 5, HInf(), method="auto")
    assert res.objective_value == pytest.approx(_solve(stuck, 5, HInf(), method=LMI).objective_value, rel=1e-6)


def test_many_threads_get_the_serial_answers_and_the_blas_limit_is_restored():
    """Six different problems (symmetric or not, D11, scaled objective) in six threads, twice: the serial answers
    (to rounding), and the BLAS thread counts are restored afterwards."""
    from threadpoolctl import threadpool_info

    before = [i["num_threads"] for i in threadpool_info()]
    rng = np.random.default_rng(3)
    w = _random_weights(rng, 4, 2, 2, 3, d11=True)
    jobs = [(slspy.systems.chain(n=n), SLS(horizon=T, method=PD) + HInf() + Locality(**LOC))
            for n, T in ((4, 4), (5, 3), (6, 4))]
    jobs.append((slspy.LTISystem(A=0.5 * rng.standard_normal((4, 4)), B2=rng.standard_normal((4, 2))),
                 SLS(horizon=4, method=PD) + 3 * HInf(**w)))
    jobs.append((slspy.systems.chain(n=5), SLS(horizon=4, method=HInfPrimalDualPath(symmetry=False)) + HInf()
                 + Locality(**LOC)))
    jobs.append((slspy.systems.chain(n=3), SLS(horizon=5, method=PD) + HInf()))
    serial = [alg.solve(plant) for plant, alg in jobs]
    for _ in range(2):
        out = _solve_in_threads(jobs)
        for k, ref in enumerate(serial):
            # not bit for bit: a solve started off the main thread may run OpenBLAS with its own thread count
            # (see slspy.synthesis.core.executors.single_threaded), which changes the last bits of large products
            assert out[k].objective_value == pytest.approx(ref.objective_value, rel=1e-10)
            for name in ("x", "u"):
                np.testing.assert_allclose(out[k].maps[name], ref.maps[name], rtol=0,
                                           atol=1e-9 * max(1.0, float(np.abs(ref.maps[name]).max())))
    assert [i["num_threads"] for i in threadpool_info()] == before


def test_a_big_problem_is_refused_quickly_and_clearly():
    """chain(50) with locality at T = 20: 51 275 dual parameters, above max_parameters; plan() and a solve by name
    say so at once (nothing is built)."""
    plant = slspy.systems.chain(n=50)
    alg = SLS(horizon=20, method=PD) + HInf() + Locality(**LOC)
    started = time.perf_counter()
    row = {r["path"]: r for r in alg.plan(plant)}[PD]
    assert not row["accepted"] and "51275 parameters" in row["reason"] and "max_parameters=6000" in row["reason"]
    with pytest.raises(NotSupportedError, match="max_parameters"):
        alg.solve(plant)
    assert time.perf_counter() - started < 5.0
    small = {r["path"]: r for r in (SLS(horizon=6) + HInf() + Locality(**LOC)).plan(slspy.systems.chain(n=10))}
    assert small[PD]["accepted"] and small[PD]["seconds"] < small[BARRIER]["seconds"]
    assert 0 < small[PD]["memory"] < 100e6
