"""The primal-dual H-infinity path ("hinf-primal-dual", issue 11 item 19) against the plain LMI, fine grids, the
dual barrier and simulation."""

from __future__ import annotations

import numpy as np
import pytest
from test_hinf_exact import LMI, LOC, _solve, _solve_in_threads
from test_hinf_fast import _check_achievable_and_realized, _sf_map

import slspy
from slspy.exceptions import InvalidTypeError, InvalidValueError, NotSupportedError
from slspy.fir import fir_hinf_norm
from slspy.synthesis.sls import SLS, HInf, Locality
from slspy.synthesis.sls.hinf.primal_dual import HInfPrimalDualPath

PD, BARRIER = "hinf-primal-dual", "hinf-dual-barrier"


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

    from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks
    from slspy.synthesis.sls.hinf.barrier import DualBarrier as _DualBarrier
    from slspy.synthesis.sls.hinf.barrier import ReducedBarrier as _Reduced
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
