"""IOP: the H2 optimum against DARE, the realized controller against the designed maps and LQR."""

from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.linalg as la
from sls_helpers import conv

import slspy
import slspy.iop
from slspy.analysis import check_closed_loop_stability, closed_loop_spectral_radius
from slspy.controllers import StaticController
from slspy.controllers.iop import IOPController
from slspy.exceptions import NotSupportedError, StabilityWarning, TruncationWarning
from slspy.noise.models import FixedNoise, ImpulseNoise
from slspy.simulation import Simulator
from slspy.synthesis import LQR
from slspy.synthesis.sls import H2 as SLSH2
from slspy.synthesis.sls import SLSConstraint
from slspy.systems import LTIFIRSystem, chain
from slspy.testing import check_controller


def pad(a, n):
    out = np.zeros((n, *a.shape[1:]))
    out[: a.shape[0]] = a
    return out


@pytest.fixture(scope="module")
def paper():
    system = chain()
    fir = LTIFIRSystem.from_lti(system, taps=40)
    start = time.perf_counter()
    result = (slspy.IOP(horizon=20) + slspy.iop.H2()).solve(fir)
    elapsed = time.perf_counter() - start
    return system, fir, result, elapsed


def test_h2_optimum_equals_the_lqr_cost(paper):
    system, _, result, elapsed = paper
    A = system.dense("A")
    P = la.solve_discrete_are(A, np.eye(10), np.eye(10), np.eye(10))
    assert result.status == "optimal"
    assert result.objective_value == pytest.approx(np.trace(P), rel=1e-6)
    assert elapsed < 30.0  # seconds, not minutes (about 1 s on 2 cores)


def test_realized_controller_reproduces_the_lqr_closed_loop(paper):
    system, _, result, _ = paper
    noise = ImpulseNoise(n_w=10, index=5, magnitude=10.0)
    iop = Simulator(system=system, controller=result.controller, noise=noise, horizon=60).run()
    lqr = Simulator(system=system, controller=LQR().synthesize(system), noise=noise, horizon=60).run()
    scale = np.abs(lqr.x).max()
    assert np.abs(iop.x - lqr.x).max() <= 1e-6 * scale
    assert np.abs(iop.u - lqr.u).max() <= 1e-6 * scale
    # and the H2 value is the simulated cost of unit impulses (trace P) up to the 1/100 of the impulse
    assert check_closed_loop_stability(system, result.controller).stable


def test_achievability_holds_to_machine_precision(paper):
    _, fir, result, _ = paper
    G = fir.G
    X, W, Y, Z = (result.maps[k] for k in "XWYZ")
    p, m = G.shape[1:]
    n = W.shape[0]
    I_p, I_m = pad(np.eye(p)[None], n), pad(np.eye(m)[None], n)
    # [I -G][X W; Y Z] = [I 0]
    assert np.abs(pad(X, n) - pad(conv(G, Y), n) - I_p).max() < 1e-13
    assert np.abs(pad(W, n) - pad(conv(G, Z), n)).max() < 1e-13
    # [X W; Y Z][-G; I] = [0; I]
    assert np.abs(pad(W, n) - pad(conv(X, G), n)).max() < 1e-13
    assert np.abs(pad(Z, n) - pad(conv(Y, G), n) - I_m).max() < 1e-13
    assert result.info["achievability_residual"] < 1e-13
    assert Y.shape[0] == 21 and X.shape[0] == 60  # X is the exact (longer) product


def test_closed_loop_maps_are_the_designed_maps():
    # A small plant with feed-through, G[0] != 0; disturbances d_y at the output and d_u at the input.
    rng = np.random.default_rng(3)
    L, p, m, T = 6, 3, 2, 5
    G = 0.5 * rng.standard_normal((L, p, m))
    plant = LTIFIRSystem(G=G, P_yw=np.eye(p)[None], P_zu=pad(np.vstack([np.zeros((p, m)), np.eye(m)])[None], 1),
                         P_zw=np.vstack([np.eye(p), np.zeros((m, p))])[None])
    result = (slspy.IOP(horizon=T) + slspy.iop.H2()).solve(plant)
    X, W, Y, Z = (result.maps[k] for k in "XWYZ")
    P_yw = np.zeros((L, p, p + m))
    P_yw[0, :, :p] = np.eye(p)
    P_yw[:, :, p:] = G
    test_plant = LTIFIRSystem(G=G, P_yw=P_yw, n_regulated=0)  # y = G (u + d_u) + d_y
    H = 40
    for j in range(p + m):
        w = np.zeros((H, p + m))
        w[0, j] = 1.0
        run = Simulator(system=test_plant, controller=result.controller, noise=FixedNoise(w), horizon=H).run()
        if j < p:
            np.testing.assert_allclose(run.y, pad(X[:, :, j], H), atol=1e-10)
            np.testing.assert_allclose(run.u, pad(Y[:, :, j], H), atol=1e-10)
        else:
            np.testing.assert_allclose(run.y, pad(W[:, :, j - p], H), atol=1e-10)
            plant_input = run.u + w[:, p:]
            np.testing.assert_allclose(plant_input, pad(Z[:, :, j - p], H), atol=1e-10)


def test_to_statespace_is_y_x_inverse():
    rng = np.random.default_rng(4)
    X = rng.standard_normal((4, 2, 2)) * 0.3
    X[0] += 2 * np.eye(2)
    Y = rng.standard_normal((3, 1, 2))
    ctrl = IOPController(X=X, Y=Y)
    n = 25
    # K = Y X^{-1} by long division: K X = Y
    K = np.zeros((n, 1, 2))
    Yp = pad(Y, n)
    for t in range(n):
        acc = Yp[t] - sum(K[t - k] @ X[k] for k in range(1, min(t, 3) + 1))
        K[t] = acc @ np.linalg.inv(X[0])
    ss = ctrl.to_statespace()
    np.testing.assert_allclose(ss.impulse_response(n), K, atol=1e-10)
    rec = np.zeros((n, 1, 2))
    for j in range(2):
        ctrl.reset()
        for t in range(n):
            y = np.eye(2)[j] if t == 0 else np.zeros(2)
            rec[t, :, j] = ctrl.output(y)
            ctrl.update(y, rec[t, :, j])
    np.testing.assert_allclose(rec, K, atol=1e-10)
    np.testing.assert_allclose(ctrl.feedthrough, K[0])
    check_controller(ctrl)


def test_unstable_plant_warns_and_the_helper_flags_divergence():
    system = chain().with_matrices(A=chain().dense("A") * 2.4)  # spectral radius 1.2
    with pytest.warns(TruncationWarning):
        fir = LTIFIRSystem.from_lti(system, taps=10)
    with pytest.warns(StabilityWarning, match="unstable"):
        (slspy.IOP(horizon=5) + slspy.iop.H2()).solve(fir)
    diverging = StaticController(np.eye(10))  # u = x makes A + I, spectral radius 2.2
    report = check_closed_loop_stability(system, diverging)
    assert not report.stable and report.spectral_radius > 1
    sim = check_closed_loop_stability(system, diverging, method="simulation", horizon=200, rng=0)
    assert not sim.stable and sim.growth > 1
    assert check_closed_loop_stability(chain(), LQR().synthesize(chain()), method="simulation", rng=0).stable
    assert closed_loop_spectral_radius(chain(), LQR().synthesize(chain())) < 1


def test_masks_direct_and_cvxpy_agree_and_user_modules_work():
    fir = LTIFIRSystem.from_lti(chain(n=3), taps=35)
    diag = np.eye(3, dtype=bool)
    alg = slspy.IOP(horizon=4, method="direct") + slspy.iop.H2() + slspy.iop.SupportMask({"Y": diag, "X": diag})
    r1 = alg.solve(fir)
    r2 = (slspy.IOP(horizon=4, method="cvxpy") + slspy.iop.H2() + slspy.iop.SupportMask({"Y": diag, "X": diag})
          ).solve(fir)
    assert np.abs(r1.maps["Y"][:, ~diag]).max() == 0
    assert np.abs(r1.maps["X"][:, ~diag]).max() < 1e-9
    assert r1.objective_value == pytest.approx(r2.objective_value, rel=1e-5)
    free = (slspy.IOP(horizon=4) + slspy.iop.H2()).solve(fir)
    assert free.objective_value <= r1.objective_value + 1e-9

    class NoFeedthrough(SLSConstraint):
        def constraints(self, phi):
            return [phi.coefficient("Y", 0) == 0]

    alg = slspy.IOP(horizon=4)
    alg += slspy.iop.H2()
    alg += NoFeedthrough()
    r3 = alg.solve(fir)
    assert np.abs(r3.maps["Y"][0]).max() < 1e-6
    assert r3.objective_value >= free.objective_value - 1e-7
    # weights compose as in SLS: 2 * H2 doubles the value on the direct path
    assert (slspy.IOP(horizon=4) + 2.0 * slspy.iop.H2()).solve(fir).objective_value == pytest.approx(
        2 * free.objective_value, rel=1e-9)


def test_wrong_inputs_are_rejected():
    with pytest.raises(NotSupportedError, match="from_lti"):
        (slspy.IOP(horizon=3) + slspy.iop.H2()).solve(chain())
    fir = LTIFIRSystem.from_lti(chain(n=3), taps=35)
    with pytest.raises(NotSupportedError, match="SLS module"):
        (slspy.IOP(horizon=3) + SLSH2()).solve(fir)
    assert isinstance(slspy.IOP(horizon=3).synthesize.__self__, slspy.SynthesisAlgorithm)


def test_ill_conditioned_masks_on_z_agree_between_direct_and_cvxpy():
    # Mask equalities on Z are badly conditioned here (singular values decay to 1e-22):
    # the direct path must keep them enforced, as the conic solver does.
    rng = np.random.default_rng(2)
    n, m, p = 5, 2, 3
    A = chain(n).dense("A")
    plant = slspy.LTISystem(
        A=A, B1=np.hstack([np.eye(n), np.zeros((n, p))]), B2=rng.standard_normal((n, m)),
        C1=np.vstack([np.eye(n), np.zeros((m, n))]), D12=np.vstack([np.zeros((n, m)), np.eye(m)]),
        C2=rng.standard_normal((p, n)), D21=np.hstack([np.zeros((p, n)), 0.3 * np.eye(p)]),
        D22=0.2 * rng.standard_normal((p, m)), state_feedback=False,
    )
    with pytest.warns(slspy.TruncationWarning):
        fir = LTIFIRSystem.from_lti(plant, taps=25)
    mz = np.ones((m, m), dtype=bool)
    mz[0, 1] = False
    results = [
        (slspy.IOP(horizon=10, method=method) + slspy.iop.H2() + slspy.iop.SupportMask({"Z": mz})).solve(fir)
        for method in ("direct", "cvxpy")
    ]
    assert results[0].objective_value == pytest.approx(results[1].objective_value, rel=1e-6)
    assert np.abs(results[0].maps["Z"][:, 0, 1]).max() < 1e-12
