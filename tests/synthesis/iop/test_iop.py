"""IOP: the H2 optimum against DARE and LQG, the realized controller against the designed maps, LQR and a brute-force
loop; threads, python-control, support masks, huge horizons and objectives that see nothing."""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import scipy.linalg as la
from output_feedback_reference import (
    brute_force_impulses,
    lqg_reference,
    markov,
    padded,
)
from sls_helpers import conv, random_plant

import slspy
import slspy.iop
from slspy.analysis import check_closed_loop_stability, closed_loop_spectral_radius
from slspy.controllers import StaticController
from slspy.controllers.iop import IOPController
from slspy.exceptions import (
    InvalidValueError,
    NotSupportedError,
    StabilityWarning,
    TruncationWarning,
)
from slspy.noise.models import FixedNoise, ImpulseNoise
from slspy.simulation import Simulator
from slspy.sls import H2, SLS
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


# -- support masks -----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("mask", [np.nan, "abc", [[1, 0], [1]], np.full((2, 2), np.inf), np.array([[1j]])])
def test_iop_support_mask_refuses_bad_masks(mask):
    """``slspy.iop.SupportMask`` compared the mask with 0 as given: NaN counted as "allowed", a string
    became one ``True``, and a ragged list raised numpy's untyped ``ValueError``::

        slspy.iop.SupportMask({"Y": [[1, 0], [1]]})   # ValueError: inhomogeneous shape
        slspy.iop.SupportMask({"Y": float("nan")})    # accepted

    It now checks the masks as the SLS ``SupportMask`` does (typed errors that say what to pass)."""
    with pytest.raises(InvalidValueError, match="mask for Y"):
        slspy.iop.SupportMask({"Y": mask})


def test_iop_support_mask_numeric_masks_still_work():
    """0/1 masks are still masks: the solve with ``[[1, 0], [0, 1]]`` equals the one with booleans."""
    eye, zero = np.eye(2), np.zeros((2, 2))
    plant = slspy.LTIFIRSystem(G=np.array([zero, eye, 0.5 * eye]), P_yw=np.array([eye]),
                               P_zu=np.array([zero, eye]), P_zw=np.array([eye, eye]))  # an objective that sees Y
    numeric = (slspy.iop.IOP(horizon=4) + slspy.iop.H2() + slspy.iop.SupportMask({"Y": [[1, 0], [0, 1]]}))
    boolean = (slspy.iop.IOP(horizon=4) + slspy.iop.H2() + slspy.iop.SupportMask({"Y": np.eye(2, dtype=bool)}))
    a, b = numeric.solve(plant), boolean.solve(plant)
    assert a.objective_value == pytest.approx(b.objective_value, rel=1e-12)
    assert np.all(np.asarray(a.maps["Y"])[:, [0, 1], [1, 0]] == 0)


# -- output feedback: LQG costs, realizations, threads, python-control, masks, huge horizons, blind objectives


IOP_CASES = {
    "uncorrelated": dict(n=3, m=2, p=2, rho=0.6, seed=1),
    "correlated": dict(n=3, m=2, p=2, rho=0.6, seed=1, correlated=True),
    "D11 and D22 (G[0] != 0)": dict(n=3, m=1, p=2, rho=0.5, seed=2, correlated=True, D22=True, D11=True),
    "wide": dict(n=3, m=3, p=1, rho=0.5, seed=4),
}


def _fir_plant(**weights):
    """``G = z^-1 I + 0.5 z^-2 I`` with the disturbance at the measurement and ``z = u[t-1]`` (or ``weights``)."""
    eye, zero = np.eye(2), np.zeros((2, 2))
    base = dict(P_yw=np.array([eye]), P_zu=np.array([zero, eye]), P_zw=np.array([zero]))
    return slspy.LTIFIRSystem(G=np.array([zero, eye, 0.5 * eye]), **{**base, **weights})


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("name", list(IOP_CASES))
def test_iop_h2_on_stable_plants_equals_the_lqg_cost(name):
    system = random_plant(**IOP_CASES[name])
    fir = slspy.LTIFIRSystem.from_lti(system, taps=60)
    result = (slspy.IOP(horizon=40) + slspy.iop.H2()).solve(fir)
    assert result.objective_value == pytest.approx(lqg_reference(system), rel=1e-10)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("name", ["correlated", "D11 and D22 (G[0] != 0)"])
def test_iop_controller_realizes_y_and_x_by_brute_force(name):
    """On the state-space plant: ``u = Y P_yw w`` and ``y = X P_yw w`` (products by a double loop here)."""
    system = random_plant(**IOP_CASES[name])
    fir = slspy.LTIFIRSystem.from_lti(system, taps=50)
    result = (slspy.IOP(horizon=10) + slspy.iop.H2()).solve(fir)
    _, u, y = brute_force_impulses(system, result.controller, 30)
    np.testing.assert_allclose(u, conv(result.maps["Y"], fir.P_yw)[:30], atol=1e-12)
    np.testing.assert_allclose(y, conv(result.maps["X"], fir.P_yw)[:30], atol=1e-12)


@pytest.mark.usefixtures("nothing_printed")
def test_iop_concurrent_solves_equal_serial_ones():
    firs = [slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.6, seed=s), taps=80) for s in range(4)]
    algorithm = slspy.IOP(horizon=10) + slspy.iop.H2()
    serial = [algorithm.solve(f) for f in firs]
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(algorithm.solve, firs * 2))
    for a, b in zip(serial * 2, together):
        assert abs(a.objective_value - b.objective_value) <= 1e-10 * a.objective_value
        for key in a.maps:
            np.testing.assert_allclose(a.maps[key], b.maps[key], rtol=0, atol=1e-10)


@pytest.mark.usefixtures("nothing_printed")
def test_iop_to_control_closes_the_loop_and_files_keep_it(tmp_path):
    """``feedback(G, K, +1)`` from ``d_u`` to ``y`` is ``W = G + G Y G`` (the IOP map), to rounding."""
    control = pytest.importorskip("control")
    system = random_plant(**IOP_CASES["D11 and D22 (G[0] != 0)"])
    fir = slspy.LTIFIRSystem.from_lti(system, taps=40)
    result = (slspy.IOP(horizon=6) + slspy.iop.H2()).solve(fir)
    Gf = fir.to_lti()
    d = Gf.dense
    G = control.ss(d("A"), d("B2"), d("C2"), d("D22"), dt=True)
    loop = control.feedback(G, result.controller.to_control(system=fir), sign=+1)
    W = fir.G.copy()
    W = conv(conv(fir.G, result.maps["Y"]), fir.G)
    W[: fir.G.shape[0]] += fir.G
    got = markov(loop.A, loop.B, loop.C, loop.D, W.shape[0] + 3)
    np.testing.assert_allclose(got, padded(W, W.shape[0] + 3), atol=1e-10)
    loaded = slspy.SynthesisResult.load(result.save(os.fspath(tmp_path / "iop")))
    for key in result.maps:
        assert np.array_equal(result.maps[key], loaded.maps[key])
    again = IOPController.load(result.controller.save(os.fspath(tmp_path / "k")))
    assert np.array_equal(again.X, result.controller.X) and np.array_equal(again.Y, result.controller.Y)


@pytest.mark.usefixtures("nothing_printed")
def test_iop_mask_that_empties_an_equation_names_the_iop_maps():
    """Reproduction: ``(IOP(horizon=3) + iop.H2() + iop.SupportMask({"X": np.zeros((2, 2), bool)})).solve(fir)``
    said "... (for example Phi_x[1] = I needs the diagonal)": SLS's maps, in an IOP problem. ``X[0] = I``
    when ``G[0] = 0`` (checked here from the plant), so a mask without X's diagonal is infeasible."""
    fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
    assert not np.any(fir.G[0])
    algorithm = slspy.IOP(horizon=3) + slspy.iop.H2() + slspy.iop.SupportMask({"X": np.zeros((2, 2), dtype=bool)})
    with pytest.raises(slspy.InfeasibleError, match=r"in IOP, a mask on X or Z must keep the diagonal of X\[0\]"):
        algorithm.solve(fir)
    diagonal = slspy.iop.SupportMask({"X": np.eye(2, dtype=bool)})
    result = (slspy.IOP(horizon=3) + slspy.iop.H2() + diagonal).solve(fir)
    off = ~np.eye(2, dtype=bool)
    assert np.abs(result.maps["X"][:, off]).max() < 1e-9


@pytest.mark.usefixtures("nothing_printed")
def test_iop_huge_horizons_are_refused_before_the_mask_is_built():
    """Reproduction::

        (IOP(horizon=10**9) + iop.H2()).solve(fir)    # 6 s and 4 GB (the dense mask of Y) before the refusal
        (IOP(horizon=10**10) + iop.H2()).solve(fir)   # SolverError: estimate raised MemoryError

    The variable count now needs no mask when no constraint restricts ``Y``, and the mask's size is checked
    before it is allocated (a ``ResourceLimitError`` naming it)."""
    fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
    for horizon in (10**9, 10**10):
        started = time.perf_counter()
        with pytest.raises(slspy.ResourceLimitError, match="direct-gram: needs about"):
            (slspy.IOP(horizon=horizon) + slspy.iop.H2()).solve(fir)
        assert time.perf_counter() - started < 2.0
    masked = slspy.IOP(horizon=10**10) + slspy.iop.H2() + slspy.iop.SupportMask({"Y": np.eye(2, dtype=bool)})
    with pytest.raises(slspy.ResourceLimitError, match="support mask of Y over 10000000001 taps"):
        masked.solve(fir)
    # small problems count the same with and without the shortcut: 2 free entries per tap on the diagonal
    result = (slspy.IOP(horizon=5) + slspy.iop.H2() + slspy.iop.SupportMask({"Y": np.eye(2, dtype=bool)})).solve(fir)
    assert result.info["n_variables"] == 6 * 2
    assert (slspy.IOP(horizon=5) + slspy.iop.H2()).solve(fir).info["n_variables"] == 6 * 4


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("weights, why", [
    (dict(P_yw=None, P_zu=None, P_zw=None), "no performance outputs"),
    (dict(P_zu=np.zeros((2, 2, 2))), "P_zu = 0"),
    (dict(P_yw=np.zeros((1, 2, 2))), "P_yw = 0"),
])
def test_a_blind_iop_objective_warns_and_solves_on_every_path(weights, why):
    """IOP's H2 on a plant whose ``P_zu`` or ``P_yw`` is empty or zero sees nothing of ``Y`` (the blind-objective
    check, at first made for SLS only): ``direct-gram`` reported ``optimal 0.0`` without a
    word, and the cvxpy path failed with a misleading error::

        fir = slspy.LTIFIRSystem(G=np.array([np.zeros((2, 2)), np.eye(2), 0.5 * np.eye(2)]))  # no z, no w
        (IOP(horizon=4, method="cvxpy") + iop.H2()).solve(fir)
        # InvalidValueError: bad solver or solver options for CLARABEL: Cannot combine empty list of tensors

    Now both paths warn ``DegenerateProblemWarning`` naming the cause, and both return the constant,
    ``sum ||P_zw[k]||_F^2`` (computed here from the plant)."""
    fir = _fir_plant(**weights)
    constant = float(np.sum(np.asarray(fir.P_zw) ** 2))
    for method in ("auto", "cvxpy"):
        with pytest.warns(slspy.DegenerateProblemWarning, match=why) as record:
            result = (slspy.iop.IOP(horizon=4, method=method) + slspy.iop.H2()).solve(fir)
        assert result.objective_value == pytest.approx(constant, abs=1e-9)
        assert record[0].filename == __file__  # the warning points at the user's call
    with pytest.warns(slspy.DegenerateProblemWarning) as record:  # SLS's, through the same method
        (SLS(horizon=4) + H2()).solve(slspy.LTISystem(A=0.5 * np.eye(2), B2=np.eye(2), C1=np.eye(2)))
    assert record[0].filename == __file__


@pytest.mark.usefixtures("nothing_printed")
def test_a_seeing_iop_objective_does_not_warn():
    """The plant above with ``z = w[t] + w[t-1] + u[t-1]``: no warning, both paths agree, and the cost is at
    least ``||P_zw[0]||_F^2 = 2`` (the input reaches z one step late, so tap 0 cannot be cancelled)."""
    fir = _fir_plant(P_zw=np.array([np.eye(2), np.eye(2)]))
    values = [(slspy.iop.IOP(horizon=4, method=m) + slspy.iop.H2()).solve(fir).objective_value
              for m in ("auto", "cvxpy")]
    assert values[0] >= 2.0 - 1e-9 and values[1] == pytest.approx(values[0], rel=1e-6)
