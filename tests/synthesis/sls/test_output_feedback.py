"""Output feedback at scale: the two-sided H2 path against LQG, cvxpy + Clarabel and simulation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as la
from sls_helpers import assert_output_feedback_realization, output_feedback_chain, random_plant

import slspy
from slspy.sls import H2, SLS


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
