"""The infinite-horizon baseline of centralized H2: info['baseline_cost'], the ratio, HorizonWarning and its hint."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.linalg as la
from sls_helpers import lqg_cost

import slspy
from slspy.sls import H2, SLS, HorizonWarning, Locality


def oscillator(*, zeta: float = 0.01, omega: float = 0.3, R: float = 10.0, output_feedback: bool = False):
    """A lightly damped rotation (radius exp(-zeta omega)) with one input on the second state, from LQ weights."""
    r = np.exp(-zeta * omega)
    A = r * np.array([[np.cos(omega), np.sin(omega)], [-np.sin(omega), np.cos(omega)]])
    B = np.array([[0.0], [1.0]])
    if output_feedback:
        return slspy.LTISystem.from_plant(A, B, np.array([[1.0, 0.0]]), Q=np.eye(2), R=R * np.eye(1),
                                          W=np.eye(2), V=np.eye(1))
    return slspy.LTISystem.from_plant(A, B, Q=np.eye(2), R=R * np.eye(1), W=np.eye(2))


def dare_cost(system) -> tuple[float, float]:
    """trace(B1' P B1) and the spectral radius of A + B2 K, from scipy's DARE (Q = C1'C1, R = D12'D12)."""
    d = system.dense
    A, B2, C1, D12, B1 = d("A"), d("B2"), d("C1"), d("D12"), d("B1")
    Q, R = C1.T @ C1, D12.T @ D12
    P = la.solve_discrete_are(A, B2, Q, R)
    K = -np.linalg.solve(R + B2.T @ P @ B2, B2.T @ P @ A)
    return float(np.trace(B1.T @ P @ B1)), float(np.max(np.abs(np.linalg.eigvals(A + B2 @ K))))


def test_state_feedback_baseline_is_the_dare_cost_and_a_short_horizon_warns_with_a_hint_that_works():
    plant = oscillator()
    cost, rho = dare_cost(plant)
    with pytest.warns(HorizonWarning, match=r"costs 1\.85 times the infinite-horizon LQR optimum") as caught:
        short = (SLS(horizon=5) + H2()).solve(plant)
    assert short.info["baseline_cost"] == pytest.approx(cost, rel=1e-9)
    assert short.info["baseline_ratio"] == pytest.approx(short.objective_value / cost, rel=1e-12)
    hint = short.info["horizon_hint"]
    ratio = short.info["baseline_ratio"]
    assert hint == 5 + int(np.ceil(np.log(0.1 / (ratio - 1)) / (2 * np.log(rho))))
    assert f"horizon of about {hint}" in str(caught[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the hinted horizon does not warn
        long = (SLS(horizon=hint) + H2()).solve(plant)
    assert 1.0 - 1e-9 <= long.info["baseline_ratio"] < 1.1  # the hint's aim: within 10%
    assert long.objective_value == pytest.approx(cost, rel=0.1)


def test_output_feedback_baseline_is_the_lqg_cost_of_a_lyapunov_equation():
    plant = oscillator(output_feedback=True)
    with pytest.warns(HorizonWarning, match="LQG optimum"):
        short = (SLS(horizon=8) + H2()).solve(plant)
    assert short.info["baseline_cost"] == pytest.approx(lqg_cost(plant), rel=1e-8)
    assert short.info["baseline_ratio"] > 1.5
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        long = (SLS(horizon=short.info["horizon_hint"]) + H2()).solve(plant)
    assert long.objective_value == pytest.approx(lqg_cost(plant), rel=0.1)


def test_the_threshold_is_a_class_attribute():
    plant = oscillator()

    class Lenient(SLS):
        horizon_gap = 2.0

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = (Lenient(horizon=5) + H2()).solve(plant)  # ratio 1.85 < 2
    assert 1.5 < result.info["baseline_ratio"] < 2.0


def test_no_baseline_with_locality_or_weights():
    plant = slspy.systems.chain(6)
    d = plant.dense
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        local = (SLS(horizon=10) + H2() + Locality(d=2)).solve(plant)
        weighted = (SLS(horizon=10) + H2(C1=2 * d("C1"), D12=d("D12"))).solve(plant)
    assert local.info["baseline_cost"] is None and weighted.info["baseline_cost"] is None
    centralized = (SLS(horizon=10) + H2()).solve(plant)
    cost, _ = dare_cost(plant)
    assert centralized.info["baseline_cost"] == pytest.approx(cost, rel=1e-9)


def test_the_paper_chain_at_its_horizon_is_within_the_gap():
    """The paper's chain (spectral radius 0.5) at T = 20: the FIR optimum is the LQR cost, no warning."""
    plant = slspy.systems.chain(10)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        result = (SLS(horizon=20) + H2()).solve(plant)
    assert result.info["baseline_ratio"] == pytest.approx(1.0, abs=1e-9)


def test_the_hint_accounts_for_expensive_inputs():
    """B2 = 1e-6 I: reaching 0 in T = 3 steps takes inputs of 1e6 (1e10 times the LQR cost); the hint, from the
    excess and the closed loop's spectral radius 0.6, is a horizon where the FIR cost is within 10% of it."""
    A = np.array([[0.5, 0.1], [0.1, 0.5]])
    plant = slspy.LTISystem(A=A, B1=np.eye(2), B2=1e-6 * np.eye(2), C1=np.vstack([np.eye(2), np.zeros((2, 2))]),
                            D12=np.vstack([np.zeros((2, 2)), np.eye(2)]))
    with pytest.warns(HorizonWarning):
        short = (SLS(horizon=3) + H2()).solve(plant)
    assert short.info["baseline_ratio"] > 1e9
    cost, _ = dare_cost(plant)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        long = (SLS(horizon=short.info["horizon_hint"]) + H2()).solve(plant)
    assert long.objective_value / cost < 1.1


def test_the_baselines_doubling_dare_is_scipys_stabilizing_solution():
    """The baseline's DARE (structure-preserving doubling) against scipy's, on random plants with cross terms."""
    from slspy.synthesis.sls.baseline import _doubling_dare

    rng = np.random.default_rng(7)
    checked = 0
    for _ in range(60):
        n, m = int(rng.integers(1, 9)), int(rng.integers(1, 4))
        A = rng.normal(size=(n, n)) * rng.uniform(0.3, 1.3)
        B, C, D = rng.normal(size=(n, m)), rng.normal(size=(n + m, n)), rng.normal(size=(n + m, m))
        Q, R, N = C.T @ C, D.T @ D, C.T @ D
        P = la.solve_discrete_are(A, B, Q, R, s=N)
        if np.linalg.cond(P) > 1e4:  # scipy's own accuracy degrades with the conditioning: compare where it holds
            continue
        found = _doubling_dare(A, B, Q, R, N)
        assert found is not None
        K, X = found
        np.testing.assert_allclose(X, P, rtol=1e-9, atol=1e-9 * np.abs(P).max())
        np.testing.assert_allclose(K, -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + N.T), rtol=1e-7,
                                   atol=1e-8 * max(1.0, np.abs(K).max()))
        checked += 1
    assert checked >= 20
    # an unstabilizable plant (an unstable mode the input cannot reach) has no stabilizing solution
    assert _doubling_dare(np.diag([2.0, 0.5]), np.array([[0.0], [1.0]]), np.eye(2), np.eye(1),
                          np.zeros((2, 1))) is None


def test_the_baseline_is_remembered_per_plant_content_and_recomputed_when_a_sparse_matrix_changes_in_place():
    import scipy.sparse as sp

    from slspy.synthesis.sls.baseline import infinite_horizon_baseline

    dense = oscillator()
    m = dense.matrices()
    plant = slspy.LTISystem(**{k: sp.csr_array(v) for k, v in m.items() if k in ("A", "B1", "B2", "C1", "D12")})
    first = infinite_horizon_baseline(plant)
    assert first == pytest.approx(dare_cost(plant), rel=1e-10)
    assert infinite_horizon_baseline(plant) == first  # remembered: the same numbers
    plant.B2.data[:] *= 2.0  # in place: a stale memo would give the old cost
    again = infinite_horizon_baseline(plant)
    assert again == pytest.approx(dare_cost(plant), rel=1e-10)
    assert abs(again[0] - first[0]) > 1e-3 * first[0]
    # and a solve reports the new plant's DARE cost
    result = (SLS(horizon=60) + H2()).solve(plant)
    assert result.info["baseline_cost"] == pytest.approx(dare_cost(plant)[0], rel=1e-10)
