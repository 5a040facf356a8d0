"""The centralized column path: one Riccati recursion for all columns (no locality)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as la

import slspy
from slspy.exceptions import InfeasibleError
from slspy.synthesis.sls import H2, SLS

TIGHT = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-10}


def _random_plant(n, m, seed, *, cross=True):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    B2 = rng.standard_normal((n, m))
    C1 = np.vstack([rng.standard_normal((n, n)), np.zeros((m, n))])
    D12 = np.vstack([0.3 * rng.standard_normal((n, m)) if cross else np.zeros((n, m)), np.eye(m)])
    return slspy.LTISystem(A=A, B1=np.diag(rng.uniform(0.5, 2.0, n)), B2=B2, C1=C1, D12=D12)


def test_paper_chain_matches_clarabel_and_the_dare():
    system = slspy.systems.chain()
    fast = (SLS(horizon=20) + H2()).solve(system)
    assert fast.solver == "direct-riccati"
    assert fast.maps["x"].shape == (21, 10, 10) and fast.maps["u"].shape == (21, 10, 10)
    conic = (SLS(horizon=20, method="cvxpy", decomposition=False, solver_options=TIGHT) + H2()).solve(system)
    assert conic.solver == "CLARABEL"
    for name in ("x", "u"):
        np.testing.assert_allclose(fast.maps[name], conic.maps[name], atol=1e-8, rtol=0)
    assert fast.objective_value == pytest.approx(conic.objective_value, rel=1e-8, abs=1e-8)
    d = system.dense
    P = la.solve_discrete_are(d("A"), d("B2"), d("C1").T @ d("C1"), d("D12").T @ d("D12"))
    assert fast.objective_value == pytest.approx(float(np.trace(P)), rel=1e-6)
    # the controller realizes the maps: an impulse at node 3 follows column 3
    sim = slspy.Simulator(
        system=system, controller=fast.controller, noise=slspy.noise.ImpulseNoise(n_w=10, index=3), horizon=25
    ).run()
    for t in range(1, 21):
        np.testing.assert_allclose(sim.x[t], fast.maps["x"][t][:, 3], atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
def test_general_weights_match_the_generic_kkt(seed):
    """Cross terms C1'D12, fewer inputs than states, several weighted terms (column groups)."""
    system = _random_plant(6, 3, seed)
    B1 = np.diag(np.linspace(0.5, 2.0, 6))
    fast = (SLS(horizon=9) + 2.0 * H2(B1=B1) + H2()).solve(system)
    ref = (SLS(horizon=9, decomposition=False) + 2.0 * H2(B1=B1) + H2()).solve(system)
    assert (fast.solver, ref.solver) == ("direct-riccati", "direct-kkt")
    assert fast.info["n_distinct_subproblems"] == 6
    for name in ("x", "u"):
        np.testing.assert_allclose(fast.maps[name], ref.maps[name], atol=1e-9, rtol=0)
    assert fast.objective_value == pytest.approx(ref.objective_value, rel=1e-10)
    forced = (SLS(horizon=9, decomposition=True) + 2.0 * H2(B1=B1) + H2()).solve(system)
    assert forced.solver == "direct-riccati"
    assert np.array_equal(forced.maps["x"], fast.maps["x"])


def test_fifty_node_chain_matches_the_generic_kkt():
    system = slspy.systems.chain(50)
    fast = (SLS(horizon=20) + H2()).solve(system)
    ref = (SLS(horizon=20, decomposition=False) + H2()).solve(system)
    assert (fast.solver, ref.solver) == ("direct-riccati", "direct-kkt")
    np.testing.assert_allclose(fast.maps["u"], ref.maps["u"], atol=1e-10, rtol=0)
    assert fast.objective_value == pytest.approx(ref.objective_value, rel=1e-11)


def test_non_diagonal_b1_falls_back_to_the_generic_path():
    system = slspy.systems.chain(5)
    rng = np.random.default_rng(3)
    B1 = np.eye(5) + 0.3 * rng.standard_normal((5, 5))
    res = (SLS(horizon=8) + H2(B1=B1)).solve(system)
    assert res.solver == "direct-kkt"
    conic = (SLS(horizon=8, method="cvxpy", solver_options=TIGHT) + H2(B1=B1)).solve(system)
    for name in ("x", "u"):
        np.testing.assert_allclose(res.maps[name], conic.maps[name], atol=1e-8, rtol=0)
    assert res.objective_value == pytest.approx(conic.objective_value, rel=1e-8)


def test_unreachable_terminal_state_is_infeasible():
    """x_{T+1} = 0 cannot be reached when an unstable mode is not actuated."""
    A = np.diag([1.2, 0.5, 0.3])
    B2 = np.array([[0.0], [1.0], [1.0]])
    system = slspy.LTISystem(A=A, B2=B2, B1=np.eye(3), C1=np.vstack([np.eye(3), np.zeros((1, 3))]),
                             D12=np.vstack([np.zeros((3, 1)), np.eye(1)]))
    for decomposition in ("auto", True):
        with pytest.raises(InfeasibleError):
            (SLS(horizon=6, decomposition=decomposition) + H2()).solve(system)


def test_zero_weight_column_falls_back():
    """A column without weight has no unique minimizer: the generic path decides."""
    system = slspy.systems.chain(4)
    B1 = np.diag([1.0, 0.0, 1.0, 1.0])
    res = (SLS(horizon=6) + H2(B1=B1)).solve(system)
    assert res.solver == "direct-kkt"


def test_subclass_masks_are_honoured_by_auto():
    """A subclass that restricts the supports in initial_masks is solved centrally."""

    class Banded(SLS):
        def initial_masks(self, system):
            masks = super().initial_masks(system)
            n = system.n_states
            band = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= 3
            masks["x"] &= band
            return masks

    system = slspy.systems.chain(6)
    res = (Banded(horizon=8) + H2()).solve(system)
    assert res.solver == "direct-kkt"
    assert np.all(res.maps["x"][:, 0, 5] == 0)
    with pytest.raises(slspy.NotSupportedError, match="initial_masks"):
        (Banded(horizon=8, decomposition=True) + H2()).solve(system)
