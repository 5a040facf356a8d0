"""The frequency-sampled cutting-plane H-infinity path against the exact LMI, dense grids and simulation."""

from __future__ import annotations

import numpy as np
import pytest

import slspy
from slspy.exceptions import DimensionError, InvalidValueError, NotSupportedError
from slspy.fir import fir_hinf_norm
from slspy.synthesis.sls import H2, SLS, HInf, Locality
from slspy.synthesis.sls.hinf_cutting import HInfCuttingPlanePath, fir_hinf_peaks

CUTS = "cvxpy-hinf-cuts"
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
    lmi = _solve(chain3, 4, HInf(), method="cvxpy")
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
    lmi = _solve(chain4, 4, HInf(), loc, method="cvxpy")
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
    lmi = _solve(chain3, 4, module, method="cvxpy")
    g = _sf_map(chain3, cuts.maps, C1=C1, D12=D12, B1=B1)
    assert cuts.objective_value == pytest.approx(0.5 * fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert cuts.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)


def test_maps_are_achievable_and_the_controller_reproduces_them(chain3):
    """Impulses on each w_j through the realized controller give x = Phi_x e_j and u = Phi_u e_j."""
    res = _solve(chain3, 4, HInf(), method=CUTS)
    d = chain3.dense
    A, B2 = d("A"), d("B2")
    px, pu = res.maps["x"], res.maps["u"]
    # achievability: Phi_x[1] = I, Phi_x[t+1] = A Phi_x[t] + B2 Phi_u[t], A Phi_x[T] + B2 Phi_u[T] = 0
    np.testing.assert_allclose(px[1], np.eye(3), atol=1e-8)
    for t in range(1, 4):
        np.testing.assert_allclose(px[t + 1], A @ px[t] + B2 @ pu[t], atol=1e-7)
    np.testing.assert_allclose(A @ px[4] + B2 @ pu[4], 0.0, atol=1e-7)
    horizon = 10
    xs, us = [], []
    for j in range(3):
        noise = slspy.noise.ImpulseNoise(n_w=3, index=j, magnitude=1.0)
        sim = slspy.Simulator(system=chain3, controller=res.controller, noise=noise, horizon=horizon).run()
        xs.append(sim.x)
        us.append(sim.u)
    x, u = np.stack(xs, axis=2), np.stack(us, axis=2)  # (time, state, impulse)
    want_x, want_u = np.zeros((horizon, 3, 3)), np.zeros((horizon, 3, 3))
    want_x[:5], want_u[:5] = px, pu
    np.testing.assert_allclose(x, want_x, atol=1e-8)
    np.testing.assert_allclose(u, want_u, atol=1e-8)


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


def test_auto_keeps_the_exact_lmi(chain3):
    """The cutting planes were slower than the LMI on every measured problem (benchmarks/hinf.py): auto keeps it."""
    res = (SLS(horizon=4) + HInf()).solve(chain3)
    assert res.info["path"] == "cvxpy"
    assert res.info["estimates"][CUTS] > res.info["estimates"]["cvxpy"]


def test_declines_to_the_lmi_when_the_gap_stays_open(chain3):
    """With one relaxation allowed the gap cannot close: the path declines and the exact LMI answers."""
    alg = SLS(horizon=4, method="cvxpy") + HInf()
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
    """chain(2) with B1 = [I 0], C2 = I, D21 = [0 0.5 I]: SLS(horizon=2) + HInf() on both paths."""
    base = slspy.systems.chain(n=2)
    eye, zero = np.eye(2), np.zeros((2, 2))
    plant = slspy.LTISystem(A=base.dense("A"), B1=np.hstack([eye, zero]), B2=eye, C1=np.vstack([eye, zero]),
                            D12=np.vstack([zero, eye]), C2=eye, D21=np.hstack([zero, 0.5 * eye]))
    cuts = _solve(plant, 2, HInf(), method=CUTS)
    lmi = SLS(horizon=2, solver_options={"static_regularization_constant": 1e-7}).add(HInf()).solve(plant)
    d = plant.dense
    left, right = np.hstack([d("C1"), d("D12")]), np.vstack([d("B1"), d("D21")])
    m = cuts.maps
    phi = np.concatenate([np.concatenate([m["xx"], m["xy"]], axis=2), np.concatenate([m["ux"], m["uy"]], axis=2)],
                         axis=1)
    g = np.einsum("ij,tjk,kl->til", left, phi, right)
    assert cuts.objective_value == pytest.approx(fir_hinf_norm(g, n_grid=1 << 15), rel=1e-8)
    assert cuts.objective_value == pytest.approx(lmi.objective_value, rel=1e-6)
    assert cuts.info["hinf_gap"] <= 1e-7 * max(1.0, cuts.info["hinf_lower_bound"])
