"""Output-feedback SLS: the two-sided H2 path against LQG (uncorrelated and general weights and noises), plain cvxpy
formulations and brute-force simulation; threads, python-control, honest estimates, bad input, the controller's
arguments, other objectives and unused solver settings.

The general references (LQG with cross terms, the brute-force loop, Markov parameters, localized SLS in cvxpy) are in
tests/output_feedback_reference.py."""

from __future__ import annotations

import os
import time
import tracemalloc
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp
from output_feedback_reference import (
    brute_force_impulses,
    cvxpy_output_feedback_h2,
    designed_impulses,
    markov,
    padded,
)
from output_feedback_reference import lqg_reference as general_lqg_reference
from sls_helpers import LQG_CASES, assert_output_feedback_realization, conv, output_feedback_chain, random_plant

import slspy
import slspy.iop
from slspy.controllers.sls import SLSOutputFeedbackController
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError, NotSupportedError
from slspy.sls import H2, SLS, Locality


def lqg_reference(system: slspy.LTISystem) -> float:
    """Squared H2 norm of the current-measurement LQG loop, from two DAREs and one Lyapunov equation.

    Written here from the textbook formulas (uncorrelated weights and noises: C1'D12 = 0, B1 D21' = 0),
    independently of slspy.LQG and slspy.analysis.
    """
    d = system.dense
    A, B1, B2, C1, D12, C2, D21 = (d(k) for k in ("A", "B1", "B2", "C1", "D12", "C2", "D21"))
    P = la.solve_discrete_are(A, B2, C1.T @ C1, D12.T @ D12)
    K = -np.linalg.solve(D12.T @ D12 + B2.T @ P @ B2, B2.T @ P @ A)
    S = la.solve_discrete_are(A.T, C2.T, B1 @ B1.T, D21 @ D21.T)
    L = S @ C2.T @ np.linalg.inv(C2 @ S @ C2.T + D21 @ D21.T)  # x_hat = x_pred + L (y - C2 x_pred)
    n = A.shape[0]
    eye, F = np.eye(n), A + B2 @ K
    Ac = np.block([[A + B2 @ K @ L @ C2, B2 @ K @ (eye - L @ C2)], [F @ L @ C2, F @ (eye - L @ C2)]])
    Bc = np.vstack([B1 + B2 @ K @ L @ D21, F @ L @ D21])
    Cc = np.hstack([C1 + D12 @ K @ L @ C2, D12 @ K @ (eye - L @ C2)])
    Dc = D12 @ K @ L @ D21
    W = la.solve_discrete_lyapunov(Ac, Bc @ Bc.T)
    return float(np.trace(Cc @ W @ Cc.T) + np.sum(Dc**2))


LQG_PLANTS = {
    "paper chain": (lambda: output_feedback_chain(10, sigma=0.5), 20),
    "partial sensing": (lambda: random_plant(5, 2, 3, rho=0.8, seed=3), 40),
    "unstable, few sensors": (lambda: random_plant(6, 3, 2, rho=1.1, seed=4), 40),
    "more inputs than sensors": (lambda: random_plant(4, 4, 2, rho=0.9, seed=5), 40),
}


@pytest.mark.parametrize("name", list(LQG_PLANTS))
def test_centralized_output_feedback_h2_equals_lqg(name):
    make, horizon = LQG_PLANTS[name]
    system = make()
    result = (SLS(horizon=horizon) + H2()).solve(system)
    assert result.info["path"] == "direct-twosided"
    assert result.status == "optimal"
    assert result.objective_value == pytest.approx(lqg_reference(system), rel=1e-9)
    assert result.info["achievability_residual"] < 1e-9


GENERAL_PLANTS = {
    "correlated weights": dict(n=6, m=3, p=2, rho=1.2, seed=1, correlated=True),
    "D22 and D11": dict(n=5, m=2, p=2, rho=0.9, seed=2, correlated=True, D22=True, D11=True),
    "square": dict(n=8, m=8, p=8, rho=1.0, seed=6),
    "one sensor": dict(n=4, m=2, p=1, rho=0.7, seed=7),
}


@pytest.mark.parametrize("name", list(GENERAL_PLANTS))
def test_every_path_agrees_with_cvxpy(name):
    system = random_plant(**GENERAL_PLANTS[name])
    fast = (SLS(horizon=10) + H2()).solve(system)
    assert fast.info["path"] == "direct-twosided"
    conic = (SLS(horizon=10, method="cvxpy") + H2()).solve(system)
    kkt = (SLS(horizon=10, method="direct-kkt") + H2()).solve(system)
    assert fast.objective_value == pytest.approx(conic.objective_value, rel=1e-7)
    assert fast.objective_value == pytest.approx(kkt.objective_value, rel=1e-9)
    for key in ("xx", "xy", "ux", "uy"):  # the optimum is unique (positive definite weights)
        np.testing.assert_allclose(fast.maps[key], kkt.maps[key], atol=1e-7)


def test_the_value_is_the_h2_norm_of_the_returned_maps():
    system = random_plant(5, 2, 2, rho=0.9, seed=2, correlated=True, D22=True, D11=True)
    result = (SLS(horizon=10) + H2()).solve(system)
    d = system.dense
    Cz, Bw = np.hstack([d("C1"), d("D12")]), np.vstack([d("B1"), d("D21")])
    phi = np.block([[result.maps["xx"], result.maps["xy"]], [result.maps["ux"], result.maps["uy"]]])
    G = np.einsum("ij,tjk,kl->til", Cz, phi, Bw)
    G[0] += d("D11")
    assert result.objective_value == pytest.approx(float(np.sum(G**2)), rel=1e-12)


@pytest.mark.parametrize("seed", [3, 8])
def test_the_controller_realizes_the_designed_maps(seed):
    n, m, p, sigma, T = 5, 2, 3, 0.5, 12
    system = random_plant(n, m, p, rho=0.9, seed=seed, sigma=sigma, D22=True)
    result = (SLS(horizon=T) + H2()).solve(system)
    assert result.info["path"] == "direct-twosided"
    assert_output_feedback_realization(system, result, sigma=sigma, horizon=T + 6)


def test_singular_weights_fall_back_to_an_exact_path():
    system = output_feedback_chain(6, sigma=0.0)  # D21 = 0: [B1; D21] has no full row rank
    result = (SLS(horizon=10) + H2()).solve(system)
    assert result.info["path"] != "direct-twosided"
    assert "direct-twosided" in result.info["rejected"]
    forced = SLS(horizon=10, method="direct-kkt") + H2()
    assert result.objective_value == pytest.approx(forced.solve(system).objective_value, rel=1e-9)


def test_concurrent_solves_do_not_interfere():
    from concurrent.futures import ThreadPoolExecutor

    plants = [random_plant(5, 2, 3, rho=0.8, seed=s) for s in range(6)]
    alone = [(SLS(horizon=10) + H2()).solve(s).objective_value for s in plants]
    algorithm = SLS(horizon=10) + H2()
    with ThreadPoolExecutor(4) as pool:
        together = list(pool.map(lambda s: algorithm.solve(s).objective_value, plants * 2))
    assert together == alone * 2


# -- localized output feedback ------------------------------------------------------------------------


def as_output_feedback(base: slspy.LTISystem, *, sensors=None, sigma=0.5, sparse=False) -> slspy.LTISystem:
    """``base``'s A, B2 with B1 = [I 0], y = C2 x + sigma v (C2 = I, or the rows ``sensors``), diagonal weights."""
    import scipy.sparse as sp

    n, m = base.n_states, base.n_inputs
    rows = np.arange(n) if sensors is None else np.asarray(sensors)
    p = rows.size
    C2 = sp.csr_array((np.ones(p), (np.arange(p), rows)), shape=(p, n))
    mats = dict(
        A=sp.csr_array(base.A), B2=sp.csr_array(base.B2),
        B1=sp.hstack([sp.eye_array(n), sp.csr_array((n, p))]).tocsr(),
        D21=sp.hstack([sp.csr_array((p, n)), sigma * sp.eye_array(p)]).tocsr(),
        C1=sp.vstack([sp.eye_array(n), sp.csr_array((m, n))]).tocsr(),
        D12=sp.vstack([sp.csr_array((n, m)), sp.eye_array(m)]).tocsr(), C2=C2,
    )
    if not sparse:
        mats = {k: v.toarray() for k, v in mats.items()}
    return slspy.LTISystem(state_feedback=False, **mats)


def phase_sensing_grid(n_buses: int, *, seed: int = 0, sparse=False) -> slspy.LTISystem:
    base = slspy.systems.power_grid(n_buses, rng=seed, sparse=True)
    return as_output_feedback(base, sensors=np.arange(0, base.n_states, 2), sparse=sparse)  # theta_i: even states


LOCAL_CASES = {
    "chain 10, d=4, comm 2": (lambda: as_output_feedback(slspy.systems.chain(10)), dict(d=4, comm_speed=2), 20),
    "chain 12, d=6, delay 1": (lambda: as_output_feedback(slspy.systems.chain(12)),
                               dict(d=6, comm_speed=2, act_delay=1), 15),
    "chain 9, d=6, half sensed": (lambda: as_output_feedback(slspy.systems.chain(9), sensors=[0, 2, 4, 6, 8]),
                                  dict(d=6, comm_speed=3), 12),
    "grid 3x3, d=4": (lambda: as_output_feedback(slspy.systems.grid_2d(3, 3)), dict(d=4, comm_speed=2), 10),
    "power grid 5 buses, phase only": (lambda: phase_sensing_grid(5, seed=1), dict(d=6, comm_speed=2), 12),
}


@pytest.mark.parametrize("name", list(LOCAL_CASES))
def test_localized_output_feedback_equals_cvxpy(name):
    from slspy.sls import Locality

    make, locality, horizon = LOCAL_CASES[name]
    system = make()
    fast = (SLS(horizon=horizon, method="direct-twosided-local") + H2() + Locality(**locality)).solve(system)
    conic = (SLS(horizon=horizon, method="cvxpy") + H2() + Locality(**locality)).solve(system)
    assert fast.objective_value == pytest.approx(conic.objective_value, rel=1e-7)
    assert fast.info["iterations"] >= 1 and fast.info["row_residual"] <= 1e-10
    # the maps respect the locality and are the unique optimum
    for key in ("xx", "xy", "ux", "uy"):
        outside = np.abs(np.asarray(fast.maps[key])) * (np.abs(np.asarray(conic.maps[key])) < 1e-12)
        assert np.max(outside) < 1e-6
        np.testing.assert_allclose(fast.maps[key], conic.maps[key], atol=2e-5)


def test_localized_controller_realizes_the_designed_maps():
    from slspy.sls import Locality

    n, T, sigma = 8, 14, 0.5
    system = as_output_feedback(slspy.systems.chain(n), sigma=sigma)
    result = (SLS(horizon=T, method="direct-twosided-local") + H2() + Locality(d=4, comm_speed=2)).solve(system)
    assert_output_feedback_realization(system, result, sigma=sigma, horizon=T + 5)


def test_large_localized_design_stays_sparse_and_its_controller_realizes_it():
    """A 400-state chain (above DENSE_MAPS_MAX_STATES): sparse maps, a sparse controller, checked by simulation."""
    from slspy.fir import SparseFIRMap
    from slspy.sls import Locality

    n, T, sigma = 400, 10, 0.5
    system = as_output_feedback(slspy.systems.chain(n, sparse=True), sigma=sigma, sparse=True)
    result = (SLS(horizon=T) + H2() + Locality(d=4, comm_speed=2)).solve(system)
    assert result.info["path"] == "direct-twosided-local"
    assert isinstance(result.maps["xx"], SparseFIRMap)
    assert result.controller.sparse
    for j in (0, 200, n + 7):  # impulses on w_j: a process-noise entry and a measurement-noise entry
        noise = slspy.noise.ImpulseNoise(n_w=system.n_disturbances, index=j, magnitude=1.0)
        run = slspy.Simulator(system=system, controller=result.controller, noise=noise, horizon=T + 3).run()
        name_x, name_u, scale, col = ("xx", "ux", 1.0, j) if j < n else ("xy", "uy", sigma, j - n)
        for t in range(T + 3):
            want_x = result.maps[name_x].taps[t][:, [col]].toarray().ravel() if t <= T else 0.0
            want_u = result.maps[name_u].taps[t][:, [col]].toarray().ravel() if t <= T else 0.0
            np.testing.assert_allclose(run.x[t], scale * want_x, atol=1e-8)
            np.testing.assert_allclose(run.u[t], scale * want_u, atol=1e-8)
    # the value is the H2 norm of the returned maps (closed form for these weights: a sum of squares)
    total = sum(float(np.sum(result.maps[k].taps[t].data ** 2)) * (sigma**2 if k in ("xy", "uy") else 1.0)
                for k in ("xx", "xy", "ux", "uy") for t in range(T + 1))
    assert result.objective_value == pytest.approx(total, rel=1e-10)


def test_localized_results_do_not_depend_on_the_executor():
    from slspy.sls import Locality

    system = as_output_feedback(slspy.systems.chain(12))
    method = "direct-twosided-local"
    serial = (SLS(horizon=12, method=method) + H2() + Locality(d=4, comm_speed=2)).solve(system)
    with_processes = (SLS(horizon=12, method=method, executor=("processes", 2)) + H2()
                      + Locality(d=4, comm_speed=2)).solve(system)
    assert with_processes.objective_value == serial.objective_value
    for key in ("xx", "xy", "ux", "uy"):
        assert np.array_equal(serial.maps[key], with_processes.maps[key])


def test_too_small_a_locality_is_infeasible_with_a_typed_error():
    from slspy.sls import Locality

    system = as_output_feedback(slspy.systems.chain(10))
    with pytest.raises(slspy.InfeasibleError):
        (SLS(horizon=20) + H2() + Locality(d=3, comm_speed=2, act_delay=1)).solve(system)


def test_non_diagonal_weights_fall_back_from_the_localized_path():
    from slspy.sls import Locality

    system = as_output_feedback(slspy.systems.chain(6))
    Q_sqrt = np.eye(6) + 0.3 * np.eye(6, k=1)
    weights = H2(C1=np.vstack([Q_sqrt, np.zeros((6, 6))]))
    result = (SLS(horizon=10) + weights + Locality(d=4, comm_speed=2)).solve(system)
    assert "not diagonal" in result.info["rejected"]["direct-twosided-local"]
    conic = (SLS(horizon=10, method="cvxpy") + weights + Locality(d=4, comm_speed=2)).solve(system)
    assert result.objective_value == pytest.approx(conic.objective_value, rel=1e-6)


def test_localized_with_a_feedthrough_d11_equals_cvxpy():
    """D11 shifts the projection's target at tau = 0 (only Phi_uy[0] can meet it)."""
    from slspy.sls import Locality

    D11 = np.zeros((12, 12))
    D11[0, 0], D11[7, 8], D11[3, 9] = 0.3, -0.2, 0.5
    system = as_output_feedback(slspy.systems.chain(6)).with_matrices(D11=D11)
    fast = (SLS(horizon=10, method="direct-twosided-local") + H2() + Locality(d=4, comm_speed=2)).solve(system)
    conic = (SLS(horizon=10, method="cvxpy") + H2() + Locality(d=4, comm_speed=2)).solve(system)
    assert fast.objective_value == pytest.approx(conic.objective_value, rel=1e-7)


# -- general weights, realizations, threads, python-control, estimates, bad input, other objectives, solvers -----------


def chain_with_sensors(n: int, sensors, sigma: float = 0.5) -> slspy.LTISystem:
    base = slspy.systems.chain(n)
    p = len(sensors)
    C2 = np.zeros((p, n))
    C2[np.arange(p), sensors] = 1.0
    return slspy.LTISystem(
        A=base.dense("A"), B2=base.dense("B2"), B1=np.hstack([np.eye(n), np.zeros((n, p))]),
        D21=np.hstack([np.zeros((p, n)), sigma * np.eye(p)]), C1=np.vstack([np.eye(n), np.zeros((n, n))]),
        D12=np.vstack([np.zeros((n, n)), np.eye(n)]), C2=C2,
    )


SENSOR_CASES = {  # each d is the smallest feasible one (slspy.sls.smallest_feasible_locality)
    "full sensing, d=4, comm 2": (lambda: chain_with_sensors(6, list(range(6))), dict(d=4, comm_speed=2), 8),
    "actuation delay 1": (lambda: chain_with_sensors(8, list(range(8))), dict(d=6, comm_speed=2, act_delay=1), 10),
    "half sensed, comm 3": (lambda: chain_with_sensors(8, [0, 2, 4, 6]), dict(d=5, comm_speed=3), 10),
}


@pytest.fixture(scope="module")
def of_maps():
    result = (SLS(horizon=5) + H2()).solve(random_plant(3, 2, 2, rho=0.8, seed=1))
    return {f"phi_{k}": np.asarray(v) for k, v in result.maps.items()}


def _fir_plant(**weights):
    """``G = z^-1 I + 0.5 z^-2 I`` with the disturbance at the measurement and ``z = u[t-1]`` (or ``weights``)."""
    eye, zero = np.eye(2), np.zeros((2, 2))
    base = dict(P_yw=np.array([eye]), P_zu=np.array([zero, eye]), P_zw=np.array([zero]))
    return slspy.LTIFIRSystem(G=np.array([zero, eye, 0.5 * eye]), **{**base, **weights})


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("name", list(LQG_CASES))
def test_long_horizon_output_feedback_h2_equals_the_lqg_cost(name):
    """``SLS(horizon=60) + H2()`` and ``slspy.LQG()`` against the two-DARE reference, to 1e-10."""
    system = random_plant(**LQG_CASES[name])
    reference = general_lqg_reference(system)
    assert slspy.LQG().solve(system).objective_value == pytest.approx(reference, rel=1e-11)
    result = (SLS(horizon=60) + H2()).solve(system)
    assert result.info["path"] == "direct-twosided"
    assert result.objective_value == pytest.approx(reference, rel=1e-10)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("name", ["correlated weights and noises", "unstable, D11 and D22",
                                  "wide B2 (5 inputs, 1 sensor)", "tall C2 (1 input, 6 sensors)"])
@pytest.mark.parametrize("method", ["auto", "direct-kkt", "cvxpy"])
def test_every_path_realizes_its_maps_by_brute_force(name, method):
    """General ``B1``, ``D21`` (not ``[I 0]``) and ``D22``: the simulated impulse responses are the maps."""
    system = random_plant(**LQG_CASES[name])
    horizon = 8
    result = (SLS(horizon=horizon, method=method) + H2()).solve(system)
    x, u, _ = brute_force_impulses(system, result.controller, horizon + 6)
    want_x, want_u = designed_impulses(system, result.maps, horizon + 6)
    scale = max(1.0, np.abs(want_x).max(), np.abs(want_u).max())
    np.testing.assert_allclose(x, want_x, atol=1e-10 * scale)
    np.testing.assert_allclose(u, want_u, atol=1e-10 * scale)
    # and the value is the H2 norm of those simulated responses (plus D11)
    d = system.dense
    z = d("C1") @ x + d("D12") @ u
    z[0] += d("D11")
    assert result.objective_value == pytest.approx(float(np.sum(z**2)), rel=1e-7)


@pytest.mark.usefixtures("nothing_printed")
def test_simulator_agrees_with_the_brute_force_loop():
    """``slspy.Simulator`` with impulse noise on ``w_j`` gives the same ``x``, ``u`` as the loop written here."""
    system = random_plant(**LQG_CASES["unstable, D11 and D22"])
    result = (SLS(horizon=10) + H2()).solve(system)
    x, u, _ = brute_force_impulses(system, result.controller, 14)
    for j in (0, 3, 6):
        noise = slspy.noise.ImpulseNoise(n_w=system.n_disturbances, index=j, magnitude=1.0)
        run = slspy.Simulator(system=system, controller=result.controller, noise=noise, horizon=14).run()
        np.testing.assert_allclose(run.x, x[:, :, j], atol=1e-10)
        np.testing.assert_allclose(run.u, u[:, :, j], atol=1e-10)


@pytest.mark.usefixtures("nothing_printed")
def test_output_feedback_concurrent_solves_on_one_system_and_every_path():
    system = random_plant(**LQG_CASES["unstable, D11 and D22"])
    for method in ("auto", "direct-kkt"):
        algorithm = SLS(horizon=8, method=method) + H2()
        serial = algorithm.solve(system)
        with ThreadPoolExecutor(4) as pool:
            together = list(pool.map(algorithm.solve, [system] * 4))
        for other in together:
            assert abs(other.objective_value - serial.objective_value) <= 1e-10 * serial.objective_value
            for key in serial.maps:
                np.testing.assert_allclose(other.maps[key], serial.maps[key], rtol=0, atol=1e-10)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("name", ["correlated weights and noises", "unstable, D11 and D22"])
def test_to_control_closes_the_loop_to_the_designed_maps(name, tmp_path):
    """``control.feedback(G, K, sign=+1)`` is the map from a disturbance at the plant input to ``y``:
    ``y = C2 (Phi_xx B2 + Phi_xy D22) + D22 (Phi_ux B2 + Phi_uy D22) + D22`` (coefficient by coefficient)."""
    control = pytest.importorskip("control")
    system = random_plant(**LQG_CASES[name])
    d = system.dense
    B2, C2, D22 = d("B2"), d("C2"), d("D22")
    G = control.ss(d("A"), B2, C2, D22, dt=True)
    result = (SLS(horizon=8) + H2()).solve(system)
    taps = 20
    x = padded(result.maps["xx"], taps) @ B2 + padded(result.maps["xy"], taps) @ D22
    u = padded(result.maps["ux"], taps) @ B2 + padded(result.maps["uy"], taps) @ D22
    want = C2 @ x + D22 @ u
    want[0] += D22
    loop = control.feedback(G, result.controller.to_control(system=system), sign=+1)
    got = markov(loop.A, loop.B, loop.C, loop.D, taps)
    np.testing.assert_allclose(got, want, atol=1e-10 * max(1.0, np.abs(want).max()))
    # the same by to_statespace, and after a save/load round trip of the result and of the controller
    K = result.controller.to_statespace()
    for ctrl in (slspy.SynthesisResult.load(result.save(os.fspath(tmp_path / "r"))).controller,
                 SLSOutputFeedbackController.load(result.controller.save(os.fspath(tmp_path / "c")))):
        K2 = ctrl.to_statespace()
        for a, b in zip((K.A, K.B, K.C, K.D), (K2.A, K2.B, K2.C, K2.D)):
            assert np.array_equal(a, b)
        x1, u1, _ = brute_force_impulses(system, result.controller, 12)
        x2, u2, _ = brute_force_impulses(system, ctrl, 12)
        assert np.array_equal(x1, x2) and np.array_equal(u1, u2)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("name", list(SENSOR_CASES))
def test_localized_output_feedback_equals_a_plain_cvxpy_formulation(name):
    make, locality, horizon = SENSOR_CASES[name]
    system = make()
    module = Locality(**locality)
    result = (SLS(horizon=horizon) + H2() + module).solve(system)
    value, maps = cvxpy_output_feedback_h2(system, horizon, module.support(system, horizon))
    assert result.objective_value == pytest.approx(value, rel=1e-6)
    masks = module.support(system, horizon)
    for key in ("xx", "ux", "xy", "uy"):
        got = padded(result.maps[key], horizon + 1)
        assert np.all(got[~masks[key]] == 0.0)
        np.testing.assert_allclose(got, maps[key], atol=1e-5)
    x, u, _ = brute_force_impulses(system, result.controller, horizon + 4)
    want_x, want_u = designed_impulses(system, result.maps, horizon + 4)
    np.testing.assert_allclose(x, want_x, atol=1e-9)
    np.testing.assert_allclose(u, want_u, atol=1e-9)


@pytest.mark.usefixtures("nothing_printed")
def test_two_sided_time_estimate_is_honest():
    """Reproduction::

        alg = SLS(horizon=1_000_000) + H2()
        alg.plan(plant)    # direct-twosided: about 1 s (3 states, 2 inputs, 2 sensors)
        alg.solve(plant)   # 343 s

    The estimate counted flops only; the recursions' per-step numpy calls (about 0.5 ms per step) were
    missing, so a long horizon was about 300 times faster on paper. Here a shorter horizon, measured: the
    estimate is within a factor of 10 either way (it was 140 times too low at T = 5000).
    """
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    algorithm = SLS(horizon=4000) + H2()
    (row,) = [r for r in algorithm.plan(system) if r["path"] == "direct-twosided"]
    started = time.perf_counter()
    result = algorithm.solve(system)
    elapsed = time.perf_counter() - started
    assert result.info["path"] == "direct-twosided"
    assert elapsed / 10 <= row["seconds"] <= 10 * elapsed
    assert result.objective_value == pytest.approx(general_lqg_reference(system), rel=1e-10)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("dims, horizon", [((3, 2, 2), 3000), ((20, 5, 8), 200)])
def test_two_sided_memory_estimate_covers_its_measured_peak(dims, horizon):
    """Reproduction: on 3 states at ``T = 3000`` ``plan`` said 8.5 MB, the solve peaked at 10.6 MB (tracemalloc);
    the block Cholesky factors' per-step arrays were not counted. Now peak <= estimate <= 2 peak."""
    system = random_plant(*dims, rho=0.8, seed=1)
    algorithm = SLS(horizon=horizon) + H2()
    algorithm.solve(system)  # imports and caches first
    (row,) = [r for r in algorithm.plan(system) if r["path"] == "direct-twosided"]
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        algorithm.solve(system)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert peak <= row["memory"] <= 2 * peak


@pytest.mark.usefixtures("nothing_printed")
def test_huge_requests_are_refused_at_once():
    """Reproduction::

        (SLS(horizon=10**9) + H2()).solve(plant)                    # 4 minutes, then ResourceLimitError
        (SLS(horizon=10**9) + H2() + Locality(d=4)).solve(plant)    # ran on, filling the memory

    The variable count behind every path's estimate looped over the taps in Python, and the locality patterns
    were built as one list entry per tap before any estimate. Now the count is in closed form and the patterns'
    lists are sized first. 3000 states, and a horizon of 10^9 (with and without locality): refused in
    well under a second each, with the paths' reasons; ``plan`` says the same without solving."""
    eye = sp.eye_array(3000, format="csr")
    big = slspy.LTISystem(A=0.5 * eye, B1=eye, B2=eye, C1=eye, D12=eye, C2=eye, D21=eye)
    small = random_plant(3, 2, 2, rho=0.8, seed=1)
    for system, horizon in ((big, 50), (small, 10**9)):
        algorithm = SLS(horizon=horizon) + H2()
        started = time.perf_counter()
        with pytest.raises(slspy.ResourceLimitError, match="direct-twosided"):
            algorithm.solve(system)
        assert time.perf_counter() - started < 5.0
        assert not any(row["accepted"] and row["fits"] for row in algorithm.plan(system))
    local = SLS(horizon=10**9) + H2() + Locality(d=4, comm_speed=2)
    started = time.perf_counter()
    with pytest.raises(slspy.ResourceLimitError, match="support patterns of 4 maps over 1000000001 taps"):
        local.solve(chain_with_sensors(6, list(range(6))))
    assert time.perf_counter() - started < 5.0
    fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
    with pytest.raises(slspy.ResourceLimitError, match="direct-gram"):
        (slspy.IOP(horizon=10**5) + slspy.iop.H2()).solve(fir)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("D22, error, pattern", [
    ("x", InvalidTypeError, "D22 must be a numeric matrix; got the string"),
    ([[1, 2], [3]], DimensionError, "D22 is ragged"),
    (np.full((2, 2), np.nan), InvalidValueError, "D22 contains NaN"),
    (True, InvalidTypeError, "D22 .* boolean"),
    (np.ones((3, 3)), DimensionError, r"D22 must have shape \(2, 2\); got \(3, 3\)"),
    (np.eye(2) * 1j, InvalidValueError, "D22 must be real"),
])
def test_output_feedback_controller_checks_d22(of_maps, D22, error, pattern):
    """Reproduction::

        SLSOutputFeedbackController(**maps, D22="x")            # ValueError: could not convert string to float
        SLSOutputFeedbackController(**maps, D22=[[1, 2], [3]])  # ValueError: inhomogeneous shape
        SLSOutputFeedbackController(**maps, D22=np.full((2, 2), np.nan))  # accepted; every output NaN
    """
    with pytest.raises(error, match=pattern):
        SLSOutputFeedbackController(**of_maps, D22=D22)


@pytest.mark.usefixtures("nothing_printed")
def test_output_feedback_controller_d22_sparse_and_dense_agree(of_maps):
    D22 = np.array([[0.3, 0.0], [0.1, -0.2]])
    dense = SLSOutputFeedbackController(**of_maps, D22=D22)
    given_sparse = SLSOutputFeedbackController(**of_maps, D22=sp.csr_array(D22))
    assert np.array_equal(dense.feedthrough, given_sparse.feedthrough)
    with pytest.raises(ValueError):
        dense.D22[0, 0] = 1.0  # read-only


@pytest.mark.usefixtures("nothing_printed")
def test_output_feedback_controller_names_every_shape(of_maps):
    """Reproduction: ``SLSOutputFeedbackController(phi_xx=maps["phi_xx"][:3], ...)`` said "phi_ux must have
    shape (3, 2, 3); got (6, 2, 3)": the short map was phi_xx, the message blamed phi_ux."""
    with pytest.raises(DimensionError, match=r"phi_xx \(3, 3, 3\), phi_ux \(6, 2, 3\)"):
        SLSOutputFeedbackController(**{**of_maps, "phi_xx": of_maps["phi_xx"][:3]})
    with pytest.raises(DimensionError, match=r"phi_xx must be \(T\+1, n, n\)"):
        SLSOutputFeedbackController(**{**of_maps, "phi_xx": of_maps["phi_xx"][:, :1]})


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("horizon, error", [
    (0, InvalidValueError), (-1, InvalidValueError), (2.5, InvalidTypeError), (True, InvalidTypeError),
    ("3", InvalidTypeError), (float("nan"), InvalidTypeError), (None, InvalidTypeError), (3.0, InvalidTypeError),
])
@pytest.mark.parametrize("algorithm", ["SLS", "IOP"])
def test_bad_horizons(algorithm, horizon, error):
    cls = SLS if algorithm == "SLS" else slspy.IOP
    with pytest.raises(error, match="horizon must be an integer >= 1"):
        cls(horizon=horizon)


@pytest.mark.usefixtures("nothing_printed")
def test_horizon_one_is_refused_with_the_deadbeat_index_or_solved():
    """SLS output feedback at ``T = 1`` is infeasible for a plant that needs 2 steps (typed, with the fix);
    IOP at ``T = 1`` is a valid (short) design whose maps satisfy achievability."""
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    with pytest.raises(slspy.InfeasibleError, match="horizon >= 2"):
        (SLS(horizon=1) + H2()).solve(system)
    fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
    result = (slspy.IOP(horizon=1) + slspy.iop.H2()).solve(fir)
    X = np.zeros(result.maps["X"].shape)
    X[0] = np.eye(2)
    X += padded(conv(fir.G, result.maps["Y"]), X.shape[0])
    np.testing.assert_allclose(result.maps["X"], X, atol=1e-14)


@pytest.mark.usefixtures("nothing_printed")
def test_wrong_systems_and_modules():
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
    with pytest.raises(NotSupportedError, match="LTIFIRSystem.from_lti"):
        (slspy.IOP(horizon=3) + slspy.iop.H2()).solve(system)
    with pytest.raises(NotSupportedError, match="SLS needs an LTISystem"):
        (SLS(horizon=3) + H2()).solve(fir)
    with pytest.raises(NotSupportedError, match="use it with slspy.SLS"):
        (slspy.IOP(horizon=3) + H2()).solve(fir)
    with pytest.raises(NotSupportedError, match="use it with slspy.IOP"):
        (SLS(horizon=3) + slspy.iop.H2()).solve(system)
    for bad in ("abc", None, 3):
        with pytest.raises(InvalidValueError, match="system must be a SystemModel"):
            (SLS(horizon=3) + H2()).solve(bad)
        with pytest.raises(InvalidValueError, match="system must be a SystemModel"):
            (slspy.IOP(horizon=3) + slspy.iop.H2()).solve(bad)


@pytest.mark.usefixtures("nothing_printed")
def test_a_plant_without_measurements_is_refused_with_the_reason():
    """``state_feedback=False`` with neither ``C2`` nor ``D21``: no measurement at all. SLS cannot make the loop
    FIR (typed InfeasibleError naming (A, C2)); IOP says there is nothing to design."""
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    d = system.dense
    blind = slspy.LTISystem(A=d("A"), B1=d("B1")[:, :3], B2=d("B2"), C1=d("C1"), D12=d("D12"), state_feedback=False)
    assert blind.n_outputs == 0
    with pytest.raises(slspy.InfeasibleError, match=r"\(A, C2\) has 3 unobservable mode"):
        (SLS(horizon=5) + H2()).solve(blind)
    fir = slspy.LTIFIRSystem(G=np.zeros((3, 0, 2)))
    with pytest.raises(InvalidValueError, match="no control inputs or no measurements"):
        (slspy.IOP(horizon=3) + slspy.iop.H2()).solve(fir)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("objective", ["HInf", "L1"])
def test_other_objectives_in_output_feedback_against_a_frequency_grid_and_row_sums(objective):
    """``HInf``: the value is ``max_w sigma_max(Z(e^{jw}))`` of the designed ``z`` response (4001-point grid,
    an FIR map's norm is attained to ~1e-9 there); ``L1``: the largest row sum of ``sum_t |Z[t]|``. Both
    controllers realize their maps by brute force."""
    from slspy.sls import L1, HInf

    system = random_plant(4, 2, 3, rho=0.9, seed=1, correlated=True, D22=True)
    module = HInf() if objective == "HInf" else L1()
    result = (SLS(horizon=6) + module).solve(system)
    d = system.dense
    x, u = designed_impulses(system, result.maps, 7)
    Z = d("C1") @ x + d("D12") @ u
    Z[0] += d("D11")
    if objective == "HInf":
        w = np.linspace(0.0, np.pi, 4001)
        Zf = np.einsum("tij,wt->wij", Z, np.exp(-1j * np.outer(w, np.arange(Z.shape[0]))))
        reference = max(np.linalg.norm(M, 2) for M in Zf)
        assert result.objective_value == pytest.approx(reference, rel=1e-7)
    else:
        assert result.objective_value == pytest.approx(np.abs(Z).sum(axis=0).sum(axis=1).max(), rel=1e-7)
    xs, us, _ = brute_force_impulses(system, result.controller, 11)
    want_x, want_u = designed_impulses(system, result.maps, 11)
    np.testing.assert_allclose(xs, want_x, atol=1e-10)
    np.testing.assert_allclose(us, want_u, atol=1e-10)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("kind", ["sls-output", "sls-state", "iop"])
@pytest.mark.parametrize("bad, error, pattern", [
    ("ab", InvalidTypeError, "y must be a numeric vector; got the string"),
    (None, InvalidTypeError, "y must be a numeric vector; it contains None"),
    ("3-long", DimensionError, "y must be a vector of length"),
    ([1.0, float("nan")], InvalidValueError, "y contains NaN"),
    (True, InvalidTypeError, "y must be a numeric vector; got the boolean"),
])
def test_controller_steps_check_the_measurement(kind, bad, error, pattern):
    """Reproduction::

        controller = (SLS(horizon=5) + H2()).solve(plant).controller   # 2 measurements
        controller.output(np.ones(3))    # ValueError: matmul: Input operand 1 has a mismatch ...
        controller.output("ab")          # numpy UFuncTypeError
        iop_controller.output(None)      # array([nan, nan]): None became NaN, silently

    Float arrays of the right length (what the Simulator passes) go through unchanged; anything else is
    converted and checked by name. The results equal a run with the same values given as float arrays.
    """
    if kind == "iop":
        fir = slspy.LTIFIRSystem.from_lti(random_plant(3, 2, 2, rho=0.5, seed=1), taps=60)
        controller = (slspy.IOP(horizon=4) + slspy.iop.H2()).solve(fir).controller
    elif kind == "sls-state":
        controller = (SLS(horizon=5) + H2()).solve(slspy.systems.chain(2)).controller
    else:
        controller = (SLS(horizon=5) + H2()).solve(random_plant(3, 2, 2, rho=0.8, seed=1)).controller
    p = controller.n_measurements
    if isinstance(bad, str) and bad == "3-long":
        bad = np.ones(p + 1)
    controller.reset()
    with pytest.raises(error, match=pattern):
        controller.output(bad)
    with pytest.raises(error, match=pattern):
        controller.update(bad, np.zeros(controller.n_controls))
    # a list of numbers is accepted and gives the float array's answer; the failed calls changed nothing
    fresh = type(controller)._from_arguments(controller._init_arguments())
    for step in range(3):
        y = [0.5 * step + 1.0, -1.0][:p] + [0.0] * (p - 2)
        u = controller.output(y)
        np.testing.assert_array_equal(u, fresh.output(np.array(y, dtype=float)))
        controller.update(y, u)
        fresh.update(np.array(y, dtype=float), u)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("Q", [np.full((2, 2), 1e308), np.diag([1e308, 1e308])], ids=["full", "diagonal"])
def test_weights_near_the_float_range_give_a_typed_error(Q):
    """Reproduction: ``LQR(Q=np.full((2, 2), 1e308)).solve(chain(2))`` leaked numpy's overflow (a
    RuntimeWarning, an error under -W error) or a ``LinAlgError``; ``Q = diag(1e308)`` a ``LinAlgError:
    Singular matrix`` from the gain."""
    with pytest.raises(InvalidValueError):
        slspy.LQR(Q=Q).solve(slspy.systems.chain(2))


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("weights", ["C1", "B1 and D21", "D12"])
def test_h2_weights_in_output_feedback_equal_lqg_on_the_reweighted_plant(weights):
    """``H2(C1=2 C1)`` etc. at ``T = 60`` equals the two-DARE LQG cost of the plant with those matrices."""
    system = random_plant(4, 2, 3, rho=0.9, seed=1, correlated=True, D22=True)
    d = system.dense
    given = {"C1": dict(C1=2 * d("C1")), "B1 and D21": dict(B1=2 * d("B1"), D21=2 * d("D21")),
             "D12": dict(D12=3 * d("D12"))}[weights]
    result = (SLS(horizon=60) + H2(**given)).solve(system)
    assert result.objective_value == pytest.approx(general_lqg_reference(system.with_matrices(**given)), rel=1e-10)


@pytest.mark.usefixtures("nothing_printed")
def test_solver_settings_are_never_silently_unused():
    """``solver=`` and ``solver_options=`` configure the cvxpy paths, but ``method="auto"`` could pick a
    direct path and drop them without a word, and a named direct path took ``solver_options``::

        r = (SLS(horizon=8, solver_options={"no_such_setting": 1}) + H2()).solve(chain(4, sensor_density=1.0))
        r.info["path"]   # "direct-kkt": the options were never looked at, and nothing said so
        SLS(horizon=8, method="direct-kkt", solver_options={...})   # accepted, options unused

    Now the result names what it did not use (``info["unused_settings"]``), ``method="cvxpy"`` makes them
    apply (Clarabel refuses the unknown setting), and a named direct path with them is refused when the
    algorithm is made. The cvxpy answer with tight tolerances equals the direct one (the reference: the
    direct KKT solve)."""
    plant = slspy.systems.chain(4, sensor_density=1.0)
    tight = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}
    plain = (SLS(horizon=8) + H2()).solve(plant)
    assert plain.info["path"].startswith("direct") and list(plain.info["unused_settings"]) == []
    given = (SLS(horizon=8, solver="CLARABEL", solver_options=tight) + H2()).solve(plant)
    assert given.info["path"] == plain.info["path"]
    assert list(given.info["unused_settings"]) == ["solver", "solver_options"]
    conic = (SLS(horizon=8, method="cvxpy", solver_options=tight) + H2()).solve(plant)
    assert list(conic.info["unused_settings"]) == []
    assert conic.objective_value == pytest.approx(plain.objective_value, rel=1e-7)
    with pytest.raises(InvalidValueError, match="unrecognized solver setting 'no_such_setting'"):
        (SLS(horizon=8, method="cvxpy", solver_options={"no_such_setting": 1}) + H2()).solve(plant)
    for method in ("direct", "direct-kkt"):
        with pytest.raises(InvalidValueError, match="solver_options applies to the cvxpy paths"):
            SLS(horizon=8, method=method, solver_options=tight)
    # IOP: the same record through the shared algorithm
    fir = _fir_plant(P_zw=np.array([np.eye(2), np.eye(2)]))
    base = (slspy.iop.IOP(horizon=4, solver_options=tight) + slspy.iop.H2()).solve(fir)
    assert base.info["path"] == "direct-gram" and list(base.info["unused_settings"]) == ["solver_options"]
    conic = (slspy.iop.IOP(horizon=4, method="cvxpy", solver_options=tight) + slspy.iop.H2()).solve(fir)
    assert conic.objective_value == pytest.approx(base.objective_value, rel=1e-7)
    with pytest.raises(InvalidValueError, match="solver='CLARABEL' applies to the cvxpy paths"):
        slspy.iop.IOP(horizon=4, method="direct-gram", solver="CLARABEL")
