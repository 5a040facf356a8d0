"""The frequency-sampled cutting-plane H-infinity path against the exact LMI, dense grids and simulation."""

from __future__ import annotations

import numpy as np
import pytest

import slspy
from slspy.exceptions import DimensionError, InvalidValueError, NotSupportedError
from slspy.fir import fir_hinf_norm
from slspy.synthesis.core.paths import CvxpyPath
from slspy.synthesis.sls import H2, SLS, HInf, Locality
from slspy.synthesis.sls.hinf.cutting import HInfCuttingPlanePath
from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks

CUTS = "cvxpy-hinf-cuts"
LMI = CvxpyPath()  # the plain bounded-real LMI (method="cvxpy" names the family, which holds the other paths too)
LOC = dict(d=3, comm_speed=2, act_delay=1)


def _sf_map(system, maps, *, C1=None, D12=None, B1=None):
    d = system.dense
    C1 = d("C1") if C1 is None else C1
    D12 = d("D12") if D12 is None else D12
    B1 = d("B1") if B1 is None else B1
    return np.einsum("ij,tjk,kl->til", C1, maps["x"], B1) + np.einsum("ij,tjk,kl->til", D12, maps["u"], B1)


def _solve(system, T, *modules, method):
    alg = SLS(horizon=T, method=method)
    for m in modules:
        alg = alg + m
    return alg.solve(system)


# -- the exact norm -----------------------------------------------------------------------


def test_peaks_closed_form_between_grid_points():
    """|1 + 0.9 z^-3| peaks at 1.9 for omega = 0 and 2 pi / 3; the grid k pi / 10 misses 2 pi / 3."""
    g = np.zeros((4, 1, 1))
    g[0, 0, 0], g[3, 0, 0] = 1.0, 0.9
    norm, w, vals = fir_hinf_peaks(g, n_grid=10)
    assert norm == pytest.approx(1.9, rel=1e-12)
    near = np.argmin(np.abs(w - 2 * np.pi / 3))
    assert abs(w[near] - 2 * np.pi / 3) < 1e-6
    assert vals[near] == pytest.approx(1.9, rel=1e-12)
    grid = np.arange(11) * np.pi / 10
    assert np.max(np.abs(1 + 0.9 * np.exp(-3j * grid[5:8]))) < 1.9 - 1e-2  # the grid values near 2 pi / 3


def test_peaks_match_a_fine_grid_on_a_random_matrix_map():
    g = np.random.default_rng(3).normal(size=(7, 3, 2))
    norm, _, _ = fir_hinf_peaks(g)
    assert norm == pytest.approx(fir_hinf_norm(g, n_grid=1 << 16), rel=1e-9)
    assert norm >= fir_hinf_norm(g, n_grid=1 << 16) - 1e-12


def test_peaks_bad_input():
    with pytest.raises(DimensionError):
        fir_hinf_peaks(np.ones((3, 2)))
    with pytest.raises(InvalidValueError):
        fir_hinf_peaks(np.full((2, 1, 1), np.nan))
    with pytest.raises(InvalidValueError):
        HInfCuttingPlanePath(tol=0.0)
    with pytest.raises(InvalidValueError):
        HInfCuttingPlanePath(time_limit=-1.0)


# -- agreement with the exact LMI ----------------------------------------------------------


@pytest.fixture(scope="module")
def chain3():
    return slspy.systems.chain(n=3)


@pytest.fixture(scope="module")
def chain4():
    return slspy.systems.chain(n=4)


def _check_certified(res, g):
    info = res.info
    exact = fir_hinf_norm(g, n_grid=1 << 15)
    assert res.objective_value == pytest.approx(exact, rel=1e-8)  # the value is the map's own norm
    assert info["hinf_upper_bound"] - info["hinf_lower_bound"] <= 1e-7 * max(1.0, info["hinf_lower_bound"])
    assert info["hinf_iterations"] >= 1 and info["hinf_working_set"] >= 1
    assert res.info["path"] == CUTS


def test_state_feedback_agrees_with_the_lmi(chain3):
    """SLS(horizon=4) + HInf() on chain(3): cutting planes vs the bounded-real LMI, to 1e-6."""
    cuts = _solve(chain3, 4, HInf(), method=CUTS)
    lmi = _solve(chain3, 4, HInf(), method=LMI)
    g = _sf_map(chain3, cuts.maps)
    _check_certified(cuts, g)
    assert cuts.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    # the deadbeat design Phi_x = I z^-1, Phi_u = -A z^-1 is achievable with norm sqrt(1 + ||A||^2): no better
    # design exists here (the LMI agrees), so the optimum is that closed form
    deadbeat = np.sqrt(1.0 + np.linalg.norm(chain3.dense("A"), 2) ** 2)
    assert cuts.objective_value == pytest.approx(deadbeat, rel=1e-7)
    # the LMI optimum is a lower bound up to its solver's accuracy: the cut path's map is no worse
    assert cuts.objective_value <= fir_hinf_norm(_sf_map(chain3, lmi.maps), n_grid=1 << 15) * (1 + 1e-7)


def test_locality_agrees_with_the_lmi(chain4):
    """SLS(horizon=4) + HInf() + Locality(d=3, comm_speed=2, act_delay=1) on chain(4)."""
    loc = Locality(**LOC)
    cuts = _solve(chain4, 4, HInf(), loc, method=CUTS)
    lmi = _solve(chain4, 4, HInf(), loc, method=LMI)
    g = _sf_map(chain4, cuts.maps)
    _check_certified(cuts, g)
    assert cuts.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    # the support is respected
    masks = loc.support(chain4, 4)
    for name in ("x", "u"):
        assert np.all(cuts.maps[name][~masks[name]] == 0)


def test_weighted_hinf_agrees_with_the_lmi(chain3):
    """0.5 * HInf(C1=..., B1=...) with weights other than the system's."""
    C1 = np.vstack([np.diag([1.0, 2.0, 0.5]), np.zeros((3, 3))])
    D12 = np.vstack([np.zeros((3, 3)), 0.3 * np.eye(3)])
    B1 = np.eye(3) + 0.2 * np.eye(3, k=1)
    module = 0.5 * HInf(C1=C1, D12=D12, B1=B1)
    cuts = _solve(chain3, 4, module, method=CUTS)
    lmi = _solve(chain3, 4, module, method=LMI)
    g = _sf_map(chain3, cuts.maps, C1=C1, D12=D12, B1=B1)
    assert cuts.objective_value == pytest.approx(0.5 * fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert cuts.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)


def _check_achievable_and_realized(system, res, *, horizon: int, atol: float, recursion_atol: float) -> None:
    """Achievability of the FIR maps (``n`` states, ``B1 = I``), and impulses on each w_j through the realized
    controller give x = Phi_x e_j and u = Phi_u e_j."""
    d = system.dense
    A, B2 = d("A"), d("B2")
    px, pu = res.maps["x"], res.maps["u"]
    T, n, m = px.shape[0] - 1, A.shape[0], B2.shape[1]
    # achievability: Phi_x[1] = I, Phi_x[t+1] = A Phi_x[t] + B2 Phi_u[t], A Phi_x[T] + B2 Phi_u[T] = 0
    np.testing.assert_allclose(px[1], np.eye(n), atol=atol)
    for t in range(1, T):
        np.testing.assert_allclose(px[t + 1], A @ px[t] + B2 @ pu[t], atol=recursion_atol)
    np.testing.assert_allclose(A @ px[T] + B2 @ pu[T], 0.0, atol=recursion_atol)
    xs, us = [], []
    for j in range(n):
        noise = slspy.noise.ImpulseNoise(n_w=n, index=j, magnitude=1.0)
        sim = slspy.Simulator(system=system, controller=res.controller, noise=noise, horizon=horizon).run()
        xs.append(sim.x)
        us.append(sim.u)
    x, u = np.stack(xs, axis=2), np.stack(us, axis=2)  # (time, state, impulse)
    want_x, want_u = np.zeros((horizon, n, n)), np.zeros((horizon, m, n))
    want_x[:T + 1], want_u[:T + 1] = px, pu
    np.testing.assert_allclose(x, want_x, atol=atol)
    np.testing.assert_allclose(u, want_u, atol=atol)


def test_maps_are_achievable_and_the_controller_reproduces_them(chain3):
    _check_achievable_and_realized(chain3, _solve(chain3, 4, HInf(), method=CUTS), horizon=10, atol=1e-8,
                                   recursion_atol=1e-7)


# -- path selection --------------------------------------------------------------------------


def test_path_is_reachable_and_refuses_what_it_cannot_solve(chain3):
    rows = {r["path"]: r for r in (SLS(horizon=4) + HInf()).plan(chain3)}
    assert rows[CUTS]["accepted"] and rows["cvxpy"]["accepted"]
    reason = {r["path"]: r for r in (SLS(horizon=4) + HInf() + H2()).plan(chain3)}[CUTS]["reason"]
    assert "single HInf" in reason
    reason = {r["path"]: r for r in (SLS(horizon=4) + H2()).plan(chain3)}[CUTS]["reason"]
    assert "sampled_map" in reason
    with pytest.raises(NotSupportedError, match=CUTS):
        (SLS(horizon=4, method=CUTS) + H2()).solve(chain3)


def test_auto_does_not_pick_the_cutting_planes(chain3):
    """The cutting planes were slower than the LMI on every measured problem (benchmarks/hinf.py)."""
    res = (SLS(horizon=4) + HInf()).solve(chain3)
    assert res.info["path"] != CUTS
    assert res.info["estimates"][CUTS] > res.info["estimates"]["cvxpy"]


def test_declines_to_the_lmi_when_the_gap_stays_open(chain3):
    """With one relaxation allowed the gap cannot close: the path declines and the exact LMI answers."""
    alg = SLS(horizon=4, method=LMI) + HInf()
    slow = HInfCuttingPlanePath(max_iterations=1)
    res = (SLS(horizon=4, method=slow) + HInf())
    with pytest.raises(NotSupportedError, match="did not close the gap"):
        res.solve(chain3)
    assert alg.solve(chain3).info["path"] == "cvxpy"


def test_subclass_overriding_compose_loses_the_capability(chain3):
    class Other(HInf):
        def compose(self, phi, h):
            return super().compose(phi, h)

    reason = {r["path"]: r for r in (SLS(horizon=4) + Other()).plan(chain3)}[CUTS]["reason"]
    assert "sampled_map" in reason


def test_output_feedback_agrees_with_the_lmi():
    """chain(2) with B1 = [I 0], C2 = I, D21 = [0 0.5 I]: SLS(horizon=2) + HInf() on both paths.

    The cutting planes run at ``tol=1e-6``: near this optimum Clarabel 0.11 calls the relaxations
    inaccurate and the certified gap stops at about 2.3e-7 (the path declines at its default 1e-7).
    """
    base = slspy.systems.chain(n=2)
    eye, zero = np.eye(2), np.zeros((2, 2))
    plant = slspy.LTISystem(A=base.dense("A"), B1=np.hstack([eye, zero]), B2=eye, C1=np.vstack([eye, zero]),
                            D12=np.vstack([zero, eye]), C2=eye, D21=np.hstack([zero, 0.5 * eye]))
    cuts = _solve(plant, 2, HInf(), method=HInfCuttingPlanePath(tol=1e-6))
    lmi = SLS(horizon=2, method=LMI, solver_options={"static_regularization_constant": 1e-7}).add(HInf()).solve(plant)
    d = plant.dense
    left, right = np.hstack([d("C1"), d("D12")]), np.vstack([d("B1"), d("D21")])
    m = cuts.maps
    phi = np.concatenate([np.concatenate([m["xx"], m["xy"]], axis=2), np.concatenate([m["ux"], m["uy"]], axis=2)],
                         axis=1)
    g = np.einsum("ij,tjk,kl->til", left, phi, right)
    assert cuts.objective_value == pytest.approx(fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert cuts.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    assert cuts.info["hinf_gap"] <= 1e-6 * max(1.0, cuts.info["hinf_lower_bound"])


# -- the reduced LMI with a duality certificate ("scs-hinf-certified") --------------------------

from slspy.synthesis.sls.hinf import HInfCertifiedPath, affine_null_space, toeplitz_dual_bound  # noqa: E402

CERT = "scs-hinf-certified"


def _check_exact(res, g, *, tol=1e-7):
    """The value is the returned map's own norm (independent grid) and the certificate closes."""
    info = res.info
    assert res.info["path"] == CERT
    assert res.objective_value == pytest.approx(fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert info["hinf_lower_bound"] <= info["hinf_upper_bound"]
    assert info["hinf_upper_bound"] - info["hinf_lower_bound"] <= tol * max(1.0, info["hinf_lower_bound"])


def test_null_space_spans_every_solution():
    """Random sparse equations in three independent groups: E N = 0, E v0 = e, rank from numpy."""
    rng = np.random.default_rng(0)
    blocks = [rng.normal(size=(3, 7)), rng.normal(size=(2, 2)) @ np.ones((2, 5)), rng.normal(size=(4, 6))]
    import scipy.linalg as la
    import scipy.sparse as sp

    E = la.block_diag(*blocks)
    E = np.hstack([E, np.zeros((E.shape[0], 3))])  # three free variables
    perm = rng.permutation(E.shape[1])
    E = E[:, perm]
    e = E @ rng.normal(size=E.shape[1])
    v0, N, residual = affine_null_space(sp.csr_array(E), e, E.shape[1])
    Nd = N.toarray()
    assert residual < 1e-12
    np.testing.assert_allclose(E @ v0, e, atol=1e-12)
    np.testing.assert_allclose(E @ Nd, 0.0, atol=1e-12)
    np.testing.assert_allclose(Nd.T @ Nd, np.eye(Nd.shape[1]), atol=1e-12)
    assert Nd.shape[1] == E.shape[1] - np.linalg.matrix_rank(E)


def test_dual_bound_of_one_atom_is_the_gain_along_it():
    """R = moments of the atom v v^T at omega = 0 and pi (real): the bound is sqrt(mean of ||G(w) v||^2)."""
    rng = np.random.default_rng(1)
    g = rng.normal(size=(4, 3, 2))  # tall: the s-side is the 2 columns
    v = np.array([0.6, 0.8])
    R = np.zeros((4, 2, 2))
    for lag in range(4):  # half the mass at 0, half at pi
        R[lag] = 0.5 * (1.0 + (-1.0) ** lag) * np.outer(v, v)
    bound, _ = toeplitz_dual_bound(np.zeros((g.size, 0)), g.ravel(), g.shape, R)
    at0, atpi = g.sum(axis=0) @ v, np.einsum("t,tij->ij", (-1.0) ** np.arange(4), g) @ v
    assert bound == pytest.approx(np.sqrt(0.5 * at0 @ at0 + 0.5 * atpi @ atpi), rel=1e-12)
    assert bound <= fir_hinf_norm(g, n_grid=1 << 14)


def test_dual_bound_never_exceeds_the_norm_for_random_measures():
    """Random positive semidefinite measures on 5 frequencies (wide maps use the transposed side)."""
    rng = np.random.default_rng(2)
    for shape in ((5, 2, 3), (5, 3, 2), (5, 1, 1)):
        g = rng.normal(size=shape)
        s = min(shape[1:])
        R = np.zeros((5, s, s))
        for w in rng.uniform(0, np.pi, 5):
            X = rng.normal(size=(s, s))
            W = X @ X.T
            for lag in range(5):  # the symmetric pair +-w gives real lags cos(lag w) W
                R[lag] += np.cos(lag * w) * W
        bound, _ = toeplitz_dual_bound(np.zeros((g.size, 0)), g.ravel(), shape, R)
        assert 0 < bound <= fir_hinf_norm(g, n_grid=1 << 14) * (1 + 1e-12)


def test_certified_state_feedback_agrees_with_the_lmi_and_the_deadbeat_optimum(chain3):
    """chain(3), T = 4: the certified path, the bounded-real LMI (Clarabel) and sqrt(1 + ||A||^2)."""
    cert = _solve(chain3, 4, HInf(), method=CERT)
    lmi = _solve(chain3, 4, HInf(), method=LMI)
    _check_exact(cert, _sf_map(chain3, cert.maps))
    assert cert.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    deadbeat = np.sqrt(1.0 + np.linalg.norm(chain3.dense("A"), 2) ** 2)
    assert cert.objective_value == pytest.approx(deadbeat, rel=1e-7)


def test_certified_paper_chain_is_sqrt5_over_2():
    """The paper's chain (10 states): the deadbeat response sqrt(1 + ||A||^2) = sqrt(5)/2 is optimal (T = 2)."""
    plant = slspy.systems.chain(n=10)
    assert np.linalg.norm(plant.dense("A"), 2) == pytest.approx(0.5, rel=1e-12)
    res = _solve(plant, 2, HInf(), method=CERT)
    _check_exact(res, _sf_map(plant, res.maps))
    assert res.objective_value == pytest.approx(np.sqrt(5.0) / 2.0, rel=1e-7)
    assert res.info["hinf_lower_bound"] == pytest.approx(np.sqrt(5.0) / 2.0, rel=1e-7)


def test_certified_locality_agrees_with_the_lmi_and_respects_the_support(chain4):
    loc = Locality(**LOC)
    cert = _solve(chain4, 4, HInf(), loc, method=CERT)
    lmi = _solve(chain4, 4, HInf(), loc, method=LMI)
    _check_exact(cert, _sf_map(chain4, cert.maps))
    assert cert.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    assert cert.info["n_reduced"] < cert.info["n_variables"]
    masks = loc.support(chain4, 4)
    for name in ("x", "u"):
        assert np.all(cert.maps[name][~masks[name]] == 0)


def test_certified_weighted_wide_map_agrees_with_the_lmi(chain3):
    """0.5 * HInf with a 2 x 4 weighted map (wide: the transposed side of the LMI and of the bound)."""
    C1 = np.vstack([np.array([[1.0, 0.5, 0.0]]), np.zeros((1, 3))])
    D12 = np.vstack([np.zeros((1, 3)), np.array([[0.0, 0.3, 0.0]])])
    B1 = np.hstack([np.eye(3), np.array([[0.2], [0.0], [1.0]])])
    module = 0.5 * HInf(C1=C1, D12=D12, B1=B1, D11=np.zeros((2, 4)))
    cert = _solve(chain3, 3, module, method=CERT)
    lmi = _solve(chain3, 3, module, method=LMI)
    g = _sf_map(chain3, cert.maps, C1=C1, D12=D12, B1=B1)
    assert g.shape[1:] == (2, 4)
    assert cert.objective_value == pytest.approx(0.5 * fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert cert.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)


def test_certified_controller_reproduces_the_maps(chain3):
    _check_achievable_and_realized(chain3, _solve(chain3, 4, HInf(), method=CERT), horizon=9, atol=1e-9,
                                   recursion_atol=1e-9)


def test_certified_output_feedback_agrees_with_the_lmi():
    base = slspy.systems.chain(n=2)
    eye, zero = np.eye(2), np.zeros((2, 2))
    plant = slspy.LTISystem(A=base.dense("A"), B1=np.hstack([eye, zero]), B2=eye, C1=np.vstack([eye, zero]),
                            D12=np.vstack([zero, eye]), C2=eye, D21=np.hstack([zero, 0.5 * eye]))
    cert = _solve(plant, 2, HInf(), method=CERT)
    lmi = SLS(horizon=2, method=LMI, solver_options={"static_regularization_constant": 1e-7}).add(HInf()).solve(plant)
    d = plant.dense
    left, right = np.hstack([d("C1"), d("D12")]), np.vstack([d("B1"), d("D21")])
    m = cert.maps
    phi = np.concatenate([np.concatenate([m["xx"], m["xy"]], axis=2), np.concatenate([m["ux"], m["uy"]], axis=2)],
                         axis=1)
    g = np.einsum("ij,tjk,kl->til", left, phi, right)
    _check_exact(cert, g)
    assert cert.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)


def test_certified_declines_when_the_gap_stays_open(chain3):
    """One very loose SCS round cannot close a 1e-12 gap: the path declines (forced: NotSupportedError)."""
    loose = HInfCertifiedPath(tol=1e-12, eps=0.5, max_rounds=1)
    with pytest.raises(NotSupportedError, match="certificate did not close"):
        (SLS(horizon=4, method=loose) + HInf()).solve(chain3)


def test_certified_auto_and_refusals(chain3):
    # with locality the modes do not decouple ("hinf-modal" refuses); "auto" runs the dual barrier
    # (tests/synthesis/hinf/test_hinf_exact.py) and, among the conic paths, the certified one ranks first
    res = (SLS(horizon=4, method="cvxpy") + HInf() + Locality(**LOC)).solve(chain3)
    assert res.info["path"] == CERT
    assert (SLS(horizon=4) + HInf() + Locality(**LOC)).solve(chain3).info["path"] == "hinf-primal-dual"
    rows = {r["path"]: r for r in (SLS(horizon=4, solver="CLARABEL") + HInf()).plan(chain3)}
    assert not rows[CERT]["accepted"] and "SCS" in rows[CERT]["reason"]
    rows = {r["path"]: r for r in (SLS(horizon=4, solver_options={"max_iters": 10}) + HInf()).plan(chain3)}
    assert not rows[CERT]["accepted"] and "solver_options" in rows[CERT]["reason"]
    rows = {r["path"]: r for r in (SLS(horizon=4) + HInf() + H2()).plan(chain3)}
    assert "single HInf" in rows[CERT]["reason"]


def test_certified_bad_input():
    for kwargs in ({"tol": 0.0}, {"tol": 1.5}, {"eps": True}, {"eps": "1e-7"}, {"max_rounds": 0},
                   {"max_iters": -3}):
        with pytest.raises(InvalidValueError):
            HInfCertifiedPath(**kwargs)
    with pytest.raises(DimensionError):
        toeplitz_dual_bound(np.zeros((8, 0)), np.zeros(8), (2, 2, 2), np.zeros((3, 2, 2)))
