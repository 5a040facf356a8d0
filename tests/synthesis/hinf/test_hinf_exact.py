"""The exact H-infinity paths ("hinf-modal", "hinf-dual-barrier") against the plain LMI, dense grids and simulation."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from test_hinf_fast import _check_achievable_and_realized, _sf_map

import slspy
from slspy.exceptions import InvalidTypeError, InvalidValueError, NotSupportedError
from slspy.fir import fir_hinf_norm
from slspy.synthesis.core.paths import CvxpyPath
from slspy.synthesis.sls import SLS, HInf, Locality
from slspy.synthesis.sls.hinf import HInfDualBarrierPath, HInfModalPath, scalar_mode_map, solve_fir_hinf_lmi
from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks

MODAL, BARRIER, PD = "hinf-modal", "hinf-dual-barrier", "hinf-primal-dual"
LMI = CvxpyPath()  # the plain bounded-real LMI on Clarabel
LOC = dict(d=3, comm_speed=2, act_delay=1)


def _solve(system, T, *modules, method):
    alg = SLS(horizon=T, method=method)
    for m in modules:
        alg = alg + m
    return alg.solve(system)


def _check_certified(res, g, path, *, tol):
    """The value is the returned map's own norm on an independent fine grid, and the certificate closes."""
    info = res.info
    assert info["path"] == path
    assert res.objective_value == pytest.approx(fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert info["hinf_lower_bound"] <= info["hinf_upper_bound"]
    assert info["hinf_gap"] <= tol * max(1.0, info["hinf_lower_bound"])
    assert info["hinf_iterations"] >= 1


@pytest.fixture(scope="module")
def chain3():
    return slspy.systems.chain(n=3)


@pytest.fixture(scope="module")
def chain4():
    return slspy.systems.chain(n=4)


# -- hinf-modal --------------------------------------------------------------------------------


@pytest.mark.parametrize("n, T", [(4, 4), (5, 3)])
def test_modal_agrees_with_the_lmi_and_the_deadbeat_closed_form(n, T):
    plant = slspy.systems.chain(n=n)
    res = _solve(plant, T, HInf(), method="auto")
    lmi = _solve(plant, T, HInf(), method=LMI)
    _check_certified(res, _sf_map(plant, res.maps), MODAL, tol=1e-7)
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    # the worst mode's deadbeat response is optimal: sqrt(1 + ||A||^2), and the certificate proves it
    closed = np.sqrt(1.0 + np.linalg.norm(plant.dense("A"), 2) ** 2)
    assert res.objective_value == pytest.approx(closed, rel=1e-9)
    assert res.info["hinf_lower_bound"] <= lmi.objective_value * (1 + 1e-7)


def test_modal_weighted_problem_agrees_with_the_lmi(chain3):
    """0.5 * HInf with C1 = [2 I; 0], D12 = [0; 0.5 I], B1 = 0.7 I: scalar weights of every kind."""
    eye, zero = np.eye(3), np.zeros((3, 3))
    C1, D12, B1 = np.vstack([2 * eye, zero]), np.vstack([zero, 0.5 * eye]), 0.7 * eye
    module = 0.5 * HInf(C1=C1, D12=D12, B1=B1)
    res = _solve(chain3, 4, module, method="auto")
    lmi = _solve(chain3, 4, module, method=LMI)
    assert res.info["path"] == MODAL
    g = _sf_map(chain3, res.maps, C1=C1, D12=D12, B1=B1)
    assert res.objective_value == pytest.approx(0.5 * fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)


def test_modal_scalar_problem_matches_a_plain_cvxpy_lmi():
    """One mode (lambda = 0.7, b = 2, T = 5) by the library's LMI against the bounded-real LMI written here."""
    import cvxpy as cp

    T, lam, b = 5, 0.7, 2.0
    J, g0 = scalar_mode_map(lam, b, 1.0, 0.3, T)
    y, _, _ = solve_fir_hinf_lmi(J, g0, (T + 1, 2, 1))
    ours = fir_hinf_peaks((J @ y + g0).reshape(T + 1, 2, 1))[0]
    # bounded-real lemma for the 2 x 1 FIR h(z) = sum h_k z^-k: shift-register state (w_{k-1}, ..., w_{k-T})
    q = cp.Variable(J.shape[1])
    h = cp.reshape(J @ q + g0, (T + 1, 2), order="C")  # h[tau] = (cx phi[tau], cu psi[tau])
    gam = cp.Variable()
    P = cp.Variable((T, T), symmetric=True)
    As = np.eye(T, k=-1)
    Bs = np.eye(T, 1).ravel()
    lyap = As.T @ P @ As - P
    C = h[1:].T  # 2 x T
    Dm = cp.reshape(h[0], (2, 1), order="C")
    lmi = cp.bmat([[lyap, cp.reshape(As.T @ P @ Bs, (T, 1), order="C"), C.T],
                   [cp.reshape(Bs @ P @ As, (1, T), order="C"), cp.reshape(Bs @ P @ Bs - gam, (1, 1), order="C"),
                    Dm.T],
                   [C, Dm, -gam * np.eye(2)]])
    cp.Problem(cp.Minimize(gam), [(lmi + lmi.T) / 2 << 0]).solve(solver="CLARABEL")
    assert ours == pytest.approx(float(gam.value), rel=1e-6)
    # the deadbeat phi = z^-1, psi = -(lambda / b) z^-1 is feasible: the optimum is at most its norm
    assert ours <= np.hypot(1.0, 0.3 * lam / b) + 1e-9


def test_modal_controller_reproduces_the_maps(chain3):
    res = _solve(chain3, 4, HInf(), method=MODAL)
    _check_achievable_and_realized(chain3, res, horizon=10, atol=1e-9, recursion_atol=1e-9)


def test_modal_refuses_what_does_not_decouple(chain3):
    reasons = {r["path"]: r for r in (SLS(horizon=4) + HInf() + Locality(**LOC)).plan(chain3)}
    assert not reasons[MODAL]["accepted"] and "achievability" in reasons[MODAL]["reason"]
    A = chain3.dense("A") + 0.05 * np.eye(3, k=1)  # not symmetric
    skew = slspy.LTISystem(A=A, B1=np.eye(3), B2=np.eye(3), C1=np.vstack([np.eye(3), np.zeros((3, 3))]),
                           D12=np.vstack([np.zeros((3, 3)), np.eye(3)]))
    reasons = {r["path"]: r for r in (SLS(horizon=4) + HInf()).plan(skew)}
    assert not reasons[MODAL]["accepted"] and "symmetric" in reasons[MODAL]["reason"]
    B2 = np.diag([1.0, 2.0, 1.0])
    unequal = slspy.LTISystem(A=chain3.dense("A"), B1=np.eye(3), B2=B2, C1=skew.dense("C1"), D12=skew.dense("D12"))
    reasons = {r["path"]: r for r in (SLS(horizon=4) + HInf()).plan(unequal)}
    assert not reasons[MODAL]["accepted"] and "B2" in reasons[MODAL]["reason"]
    reasons = {r["path"]: r for r in (SLS(horizon=4, solver="SCS") + HInf()).plan(chain3)}
    assert not reasons[MODAL]["accepted"] and "Clarabel" in reasons[MODAL]["reason"]
    with pytest.raises(NotSupportedError, match=MODAL):
        (SLS(horizon=4, method=MODAL) + HInf()).solve(skew)


# -- hinf-dual-barrier ---------------------------------------------------------------------------


@pytest.mark.parametrize("path", [PD, BARRIER])
def test_barrier_locality_agrees_with_the_lmi_and_respects_the_support(chain4, path):
    """Both Toeplitz-dual paths; ``"auto"`` takes the primal-dual one."""
    loc = Locality(**LOC)
    res = _solve(chain4, 4, HInf(), loc, method="auto" if path == PD else path)
    lmi = _solve(chain4, 4, HInf(), loc, method=LMI)
    _check_certified(res, _sf_map(chain4, res.maps), path, tol=1e-6)
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    assert res.info["hinf_lower_bound"] <= lmi.objective_value * (1 + 1e-7)
    masks = loc.support(chain4, 4)
    for name in ("x", "u"):
        assert np.all(res.maps[name][~masks[name]] == 0)


def test_barrier_without_locality_agrees_with_the_lmi(chain3):
    """Forced on a problem the modal path would take: the flat (all-pass) optimum sqrt(1 + ||A||^2)."""
    res = _solve(chain3, 3, HInf(), method=BARRIER)
    _check_certified(res, _sf_map(chain3, res.maps), BARRIER, tol=1e-6)
    closed = np.sqrt(1.0 + np.linalg.norm(chain3.dense("A"), 2) ** 2)
    assert res.objective_value == pytest.approx(closed, rel=1e-6)


def test_barrier_weighted_wide_map_agrees_with_the_lmi(chain3):
    """0.5 * HInf with a 2 x 4 map (wide: the transposed side of the dual)."""
    C1 = np.vstack([np.array([[1.0, 0.5, 0.0]]), np.zeros((1, 3))])
    D12 = np.vstack([np.zeros((1, 3)), np.array([[0.0, 0.3, 0.0]])])
    B1 = np.hstack([np.eye(3), np.array([[0.2], [0.0], [1.0]])])
    module = 0.5 * HInf(C1=C1, D12=D12, B1=B1, D11=np.zeros((2, 4)))
    res = _solve(chain3, 3, module, method=BARRIER)
    lmi = _solve(chain3, 3, module, method=LMI)
    g = _sf_map(chain3, res.maps, C1=C1, D12=D12, B1=B1)
    assert g.shape[1:] == (2, 4)
    assert res.objective_value == pytest.approx(0.5 * fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)


@pytest.mark.parametrize("path", [PD, BARRIER])
def test_barrier_output_feedback_agrees_with_the_lmi(path):
    base = slspy.systems.chain(n=2)
    eye, zero = np.eye(2), np.zeros((2, 2))
    plant = slspy.LTISystem(A=base.dense("A"), B1=np.hstack([eye, zero]), B2=eye, C1=np.vstack([eye, zero]),
                            D12=np.vstack([zero, eye]), C2=eye, D21=np.hstack([zero, 0.5 * eye]))
    res = _solve(plant, 2, HInf(), method="auto" if path == PD else path)
    lmi = SLS(horizon=2, method=LMI, solver_options={"static_regularization_constant": 1e-7}).add(HInf()).solve(plant)
    d = plant.dense
    left, right = np.hstack([d("C1"), d("D12")]), np.vstack([d("B1"), d("D21")])
    m = res.maps
    phi = np.concatenate([np.concatenate([m["xx"], m["xy"]], axis=2), np.concatenate([m["ux"], m["uy"]], axis=2)],
                         axis=1)
    g = np.einsum("ij,tjk,kl->til", left, phi, right)
    _check_certified(res, g, path, tol=1e-6)
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)


def test_barrier_controller_reproduces_the_maps(chain3):
    res = _solve(chain3, 4, HInf(), Locality(**LOC), method=BARRIER)
    _check_achievable_and_realized(chain3, res, horizon=10, atol=1e-8, recursion_atol=1e-8)


def test_barrier_declines_and_refuses(chain3):
    with pytest.raises(NotSupportedError, match="did not close the gap"):
        (SLS(horizon=4, method=HInfDualBarrierPath(max_steps=2)) + HInf()).solve(chain3)
    small = HInfDualBarrierPath(max_parameters=10)
    rows = {r["path"]: r for r in (SLS(horizon=4, method=small) + HInf()).plan(chain3)}
    assert not rows[BARRIER]["accepted"] and "max_parameters" in rows[BARRIER]["reason"]


# -- both: threads, bad input, the exact norm ------------------------------------------------------


def _solve_in_threads(jobs):
    """``[alg.solve(plant) for plant, alg in jobs]``, each in its own thread, all at once (errors re-raised)."""
    out: dict[int, object] = {}
    errors: list[BaseException] = []

    def run(k):
        try:
            out[k] = jobs[k][1].solve(jobs[k][0])
        except BaseException as exc:  # re-raised below, in the main thread
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(k,)) for k in range(len(jobs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors:
        raise errors[0]
    return [out[k] for k in range(len(jobs))]


def test_concurrent_solves_match_the_serial_ones(chain3, chain4):
    jobs = [(chain3, SLS(horizon=4, method=MODAL) + HInf()),
            (chain4, SLS(horizon=3, method=BARRIER) + HInf() + Locality(**LOC))]
    serial = [alg.solve(plant).objective_value for plant, alg in jobs]
    assert [res.objective_value for res in _solve_in_threads(jobs)] == serial


def test_bad_input():
    for kwargs in ({"tol": 0.0}, {"tol": 1.5}):
        with pytest.raises(InvalidValueError):
            HInfModalPath(**kwargs)
        with pytest.raises(InvalidValueError):
            HInfDualBarrierPath(**kwargs)
    with pytest.raises(InvalidTypeError):
        HInfModalPath(tol="1e-7")
    with pytest.raises(InvalidTypeError):
        HInfDualBarrierPath(tol=True)
    with pytest.raises(InvalidValueError):
        HInfDualBarrierPath(shrink=1.0)
    with pytest.raises(InvalidValueError):
        HInfDualBarrierPath(max_steps=0)
    with pytest.raises(InvalidTypeError):
        HInfDualBarrierPath(max_parameters=2.5)
    with pytest.raises(InvalidValueError):
        scalar_mode_map(0.5, 0.0, 1.0, 1.0, 3)
    with pytest.raises(InvalidTypeError):
        fir_hinf_peaks(np.ones((2, 1, 1)), all_peaks="no")


def test_peaks_pruned_and_single_tap_forms_agree_with_a_fine_grid():
    rng = np.random.default_rng(5)
    for shape in ((9, 3, 2), (6, 1, 4), (21, 2, 1)):
        g = rng.normal(size=shape)
        full = fir_hinf_peaks(g)[0]
        assert fir_hinf_peaks(g, all_peaks=False)[0] == pytest.approx(full, rel=1e-13)
        assert full == pytest.approx(fir_hinf_norm(g, n_grid=1 << 16), rel=1e-9)
    one = np.zeros((5, 3, 2))
    one[3] = rng.normal(size=(3, 2))  # G[3] z^-3: flat at sigma_max(G[3])
    assert fir_hinf_peaks(one)[0] == pytest.approx(np.linalg.norm(one[3], 2), rel=1e-14)
    assert fir_hinf_peaks(one)[0] == pytest.approx(fir_hinf_norm(one, n_grid=1 << 12), rel=1e-12)


# -- the barrier's derivatives, cost models and the time limit ----------------------------------------------


def _toeplitz_basis(dual):
    """Every ``E_a = U_a + U_a^T`` of the kept dual parameters, built entry by entry (the brute-force reference)."""
    taps, s = dual.taps, dual.s
    K = taps * s
    basis = []
    for a in np.flatnonzero(dual.keep):
        lag, j, k = np.unravel_index(a, (taps, s, s))
        U = np.zeros((taps, s, taps, s))
        for tau in range(taps - lag):
            U[tau, j, tau + lag, k] = 1.0
        U = U.reshape(K, K)
        basis.append(U + U.T)
    return basis


@pytest.mark.parametrize("shape", [(4, 3, 2), (3, 2, 5)])
@pytest.mark.parametrize("gathers", [True, False])
def test_barrier_derivatives_match_brute_force_and_finite_differences(shape, gathers, monkeypatch):
    """log det's Hessian tr(Y E_a Y E_b) entry by entry (by the precomputed gathers, or chunked into single lags),
    and D by finite differences."""
    import scipy.sparse as sp

    from slspy.synthesis.sls.hinf import barrier

    monkeypatch.setattr(barrier, "_CHUNK_BYTES", 1.0)  # one lag per chunk: every chunk pairing is exercised
    if not gathers:
        monkeypatch.setattr(barrier, "_GATHER_ENTRIES", 0)
    rng = np.random.default_rng(3)
    taps, rows, cols = shape
    J = sp.csr_array(rng.standard_normal((taps * rows * cols, 6)) * (rng.random((taps * rows * cols, 6)) < 0.5))
    dual = barrier.DualBarrier(J, rng.standard_normal(taps * rows * cols), shape)
    basis = _toeplitz_basis(dual)
    M = rng.standard_normal((dual.K, dual.K))
    Y = M @ M.T + dual.K * np.eye(dual.K)
    brute = np.array([[np.trace(Y @ Ea @ Y @ Eb) for Eb in basis] for Ea in basis])
    np.testing.assert_allclose(dual.logdet_hessian(Y), brute, rtol=1e-12, atol=1e-12 * np.abs(brute).max())
    # D[:, a]: the change of the least-squares gradient 2 sum_i J_i^T Z h_i as theta_a moves (linear in theta)
    H = rng.standard_normal((dual.r, dual.K))

    def gradient(Z):
        return 2.0 * np.asarray(dual.Jo.T @ (H @ Z).ravel())

    Z0 = dual.toeplitz(dual.start())
    D = np.column_stack([gradient(Z0 + Ea) - gradient(Z0) for Ea in basis])
    np.testing.assert_allclose(dual.mixed(H), D, rtol=1e-10, atol=1e-10 * np.abs(D).max())


def test_modal_memory_model_covers_clarabel_measured_peak():
    """The modal path's memory model (52 N^2 bytes, N = (T+3)(T+4)/2) against the peak RSS of one mode's LMI.

    Reproduction: ``(SLS(horizon=1000) + HInf()).solve(chain(10))`` killed the interpreter (Clarabel asked
    for 2 TB) while the estimate said 13 MB. Measured here in a fresh process at T = 60 (about 0.2 GB).
    """
    import os
    import subprocess
    import sys

    if not os.path.exists("/proc/self/clear_refs"):
        pytest.skip("needs Linux's resettable peak RSS (/proc/self/clear_refs)")
    code = (
        "from slspy.synthesis.sls.hinf import scalar_mode_map, solve_fir_hinf_lmi\n"
        "def kib(key):\n"
        "    for line in open('/proc/self/status'):\n"
        "        if line.startswith(key):\n"
        "            return int(line.split()[1])\n"
        "J, g0 = scalar_mode_map(0.5, 1.0, 1.0, 1.0, 60)\n"
        "solve_fir_hinf_lmi(*scalar_mode_map(0.5, 1.0, 1.0, 1.0, 4), (5, 2, 1))  # everything imported\n"
        "open('/proc/self/clear_refs', 'w').write('5')  # the peak (VmHWM) restarts from the current RSS\n"
        "base = kib('VmRSS:')\n"
        "solve_fir_hinf_lmi(J, g0, (61, 2, 1))\n"
        "print((kib('VmHWM:') - base) * 1024)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    measured = float(out.stdout.strip())
    assert measured > 0
    entries = 63 * 64 / 2
    model = 52.0 * entries**2
    assert 0.6 * measured <= model <= 2.5 * measured


def test_a_huge_hinf_horizon_is_refused_at_once_naming_the_limits():
    """Reproduction: ``(SLS(horizon=1000) + HInf()).solve(chain(10))`` crashed the process (hinf-modal's LMI
    needs ~13 TB); now the modal path is refused for memory and the others, which fit, are estimated at weeks."""
    import time

    from slspy.exceptions import ResourceLimitError

    plant = slspy.systems.chain(n=10)
    alg = SLS(horizon=1000) + HInf()
    rows = {r["path"]: r for r in alg.plan(plant)}
    assert rows[MODAL]["accepted"] and not rows[MODAL]["fits"]
    start = time.perf_counter()
    with pytest.raises(ResourceLimitError, match="time_limit=None"):
        alg.solve(plant)
    assert time.perf_counter() - start < 30.0
    # a short horizon is not affected, and the limit can be lifted or tightened
    assert (SLS(horizon=5, time_limit=None) + HInf()).solve(slspy.systems.chain(n=3)).status == "optimal"
    with pytest.raises(ResourceLimitError, match="estimated to take"):
        (SLS(horizon=20, time_limit=1e-9) + HInf()).solve(slspy.systems.chain(n=3))
    for bad in (0, -1.0, "1 day", True, float("nan")):
        with pytest.raises(InvalidValueError, match="time_limit"):
            SLS(horizon=5, time_limit=bad)


# -- the mirror symmetry of the dual barrier -------------------------------------------------------------


def test_mirror_symmetry_of_the_chain_and_its_absence():
    """The chain's reversal maps z = (x, u) block-wise; a non-symmetric A or B1 has none."""
    from slspy.synthesis.sls.hinf.mirror import mirror_symmetry

    plant = slspy.systems.chain(n=5)
    d = plant.dense
    pz, pw = mirror_symmetry(d("A"), d("B1"), d("B2"), d("C1"), d("D12"))
    assert pw.tolist() == [4, 3, 2, 1, 0]
    assert pz.tolist() == [4, 3, 2, 1, 0, 9, 8, 7, 6, 5]
    A = d("A").copy()
    A[0, 0] += 0.01
    assert mirror_symmetry(A, d("B1"), d("B2"), d("C1"), d("D12")) is None
    B1 = np.diag([1.0, 2.0, 3.0, 4.0, 5.0])
    assert mirror_symmetry(d("A"), B1, d("B2"), d("C1"), d("D12")) is None


@pytest.mark.parametrize("n, T", [(4, 4), (5, 3)])
def test_barrier_with_symmetry_equals_the_barrier_without_and_the_lmi(n, T):
    """Even and odd chains with locality: the symmetric barrier's certified value equals the unreduced one's and
    the plain LMI's, its map is the exact norm on a fine grid, and its controller realizes the maps."""
    plant = slspy.systems.chain(n=n)
    loc = Locality(**LOC)
    sym = _solve(plant, T, HInf(), loc, method=BARRIER)
    full = _solve(plant, T, HInf(), loc, method=HInfDualBarrierPath(symmetry=False))
    lmi = _solve(plant, T, HInf(), loc, method=LMI)
    assert sym.info["hinf_symmetry"] and not full.info["hinf_symmetry"]
    _check_certified(sym, _sf_map(plant, sym.maps), BARRIER, tol=1e-6)
    assert sym.info["n_dual_parameters"] < full.info["n_dual_parameters"]
    assert sym.objective_value == pytest.approx(full.objective_value, rel=2e-6)
    assert sym.objective_value == pytest.approx(lmi.objective_value, rel=2e-6)
    masks = loc.support(plant, T)
    for name in ("x", "u"):
        assert np.all(sym.maps[name][~masks[name]] == 0)
    _check_achievable_and_realized(plant, sym, horizon=T + 6, atol=1e-8, recursion_atol=1e-8)


def test_a_support_that_breaks_the_mirror_is_detected_on_the_maps():
    """A SupportMask that removes one corner entry of Phi_u: the plant is symmetric, the maps are not, so the
    reduction is not used (it would change the optimum) and the answer still matches the plain LMI."""
    from slspy.sls import SupportMask

    plant = slspy.systems.chain(n=4)
    T = 3
    mask = np.ones((T + 1, 4, 4), dtype=bool)
    mask[:, 0, 1] = False  # u_0 may not react to w_1; its mirror u_3 <- w_2 stays allowed
    module = SupportMask({"u": mask})
    res = _solve(plant, T, HInf(), module, method=BARRIER)
    lmi = _solve(plant, T, HInf(), module, method=LMI)
    assert not res.info["hinf_symmetry"]
    assert res.objective_value == pytest.approx(lmi.objective_value, rel=2e-6)
    assert np.all(res.maps["u"][:, 0, 1] == 0)
