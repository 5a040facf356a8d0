"""D-Phi iteration for robust SLS and RFD actuator selection, against formulations written here.

References: numpy's matrix norms and eigenvalues, an enumeration of the cycles of ``M`` (the exact optimum of the
Nu D step), a brute-force search over ``D``, cvxpy problems written from the definitions (the Phi step, the
regularized and the plain H2 designs), scipy's DARE (a lower bound on every FIR H2 cost).
"""

from __future__ import annotations

import itertools
import math
import sys
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg

import slspy
from slspy.exceptions import ConvergenceError, DimensionError, InfeasibleError, InvalidTypeError, InvalidValueError
from slspy.synthesis.sls import Locality
from slspy.synthesis.sls.rfd import rfd_actuator_selection, select_actuators
from slspy.synthesis.sls.robust_dphi import (
    ROBUSTNESS_NORMS,
    ScaledRobustnessBound,
    d_step,
    dphi_iteration,
    phi_step,
    robustness_matrix,
    scaled_bound,
)
from slspy.testing import check_constraint

# a small unstable ring: 4 states, fully actuated (Hu = B2 = I), the toolbox's example in miniature
A_RING = np.array([[0.0, 0.9, 0.0, 0.7], [0.4, 0.0, -0.8, 0.0], [0.0, 1.1, 0.0, 0.5], [0.6, 0.0, -0.3, 0.0]])
B_RING = np.eye(4)
Q_SQRT = np.eye(4)
R_SQRT = 2.0 * np.eye(4)
HORIZON = 6
LOCALITY = 2


def ring():
    return slspy.LTISystem(A=A_RING, B2=B_RING)


# -- reference formulations ----------------------------------------------------------------------------------------
def toolbox_support(A, B, d):
    """supp Phi_x = G^(d-1) with G = (A != 0) | (A' != 0) | I; supp Phi_u = |B|' supp Phi_x (the toolbox's phi_step)."""
    n = A.shape[0]
    G = ((A != 0) | (A.T != 0) | np.eye(n, dtype=bool)).astype(float)
    sx = np.linalg.matrix_power(G, d - 1) > 0
    return sx, ((np.abs(B).T @ sx) > 0)


def cvxpy_phi_step(A, B, *, horizon, d, Q_sqrt, R_sqrt, Hx, Hu, scaling=None, norm="nu", beta=math.inf):
    """min sum ||Q^(1/2) Phi_x[k]||^2 + ||R^(1/2) Phi_u[k]||^2 over k = 1..T, Phi_x[1] = I,
    Phi_x[k+1] = A Phi_x[k] + B Phi_u[k] (Phi_x[T+1] = 0), locality, ||D M D^-1|| <= beta."""
    n, m = B.shape
    sx, su = toolbox_support(A, B, d)
    X = [cp.Variable((n, n)) for _ in range(horizon)]
    U = [cp.Variable((m, n)) for _ in range(horizon)]
    cons = [X[0] == np.eye(n)]
    for k in range(horizon):
        nxt = X[k + 1] if k + 1 < horizon else np.zeros((n, n))
        cons.append(nxt == A @ X[k] + B @ U[k])
        cons += [X[k][~sx] == 0, U[k][~su] == 0]
    cost = sum(cp.sum_squares(Q_sqrt @ X[k]) + cp.sum_squares(R_sqrt @ U[k]) for k in range(horizon))
    M = sum(cp.abs(Hx @ X[k] + Hu @ U[k]) for k in range(horizon))
    if math.isfinite(beta):
        dvec = np.ones(n) if scaling is None else np.asarray(scaling)
        S = cp.multiply(np.outer(dvec, 1.0 / dvec), M)
        if norm == "nu":
            cons.append(S <= beta)
        elif norm == "l1":
            cons.append(cp.sum(S, axis=1) <= beta)
        else:
            cons.append(cp.sum(S, axis=0) <= beta)
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver="CLARABEL")
    if prob.status in ("infeasible", "infeasible_inaccurate"):
        return None, None
    assert prob.status == "optimal", prob.status
    Mv = sum(np.abs(Hx @ X[k].value + Hu @ U[k].value) for k in range(horizon))
    return float(prob.value), Mv


def scaled_entries(M, a, b):
    """d_i M_ij / d_j for D = diag(1, e^a, e^b) over the grids a, b: shape (len(a), len(b), 3, 3)."""
    A, B = np.meshgrid(a, b, indexing="ij")
    log_d = np.stack([np.zeros_like(A), A, B], axis=-1)
    return M * np.exp(log_d[..., :, None] - log_d[..., None, :])


def grid_search(M, a, b):
    """The smallest max-entry of D M D^-1 over the grid and where it is."""
    peak = scaled_entries(M, a, b).max(axis=(-2, -1))
    i, j = np.unravel_index(np.argmin(peak), peak.shape)
    return float(peak[i, j]), a[i], b[j]


def cycle_mean_optimum(M):
    """The exact inf over D of max_ij d_i M_ij / d_j: the largest geometric mean of M over its simple cycles."""
    n = M.shape[0]
    best = 0.0
    for length in range(1, n + 1):
        for cycle in itertools.permutations(range(n), length):
            if cycle[0] != min(cycle):
                continue
            prod = np.prod([M[cycle[i], cycle[(i + 1) % length]] for i in range(length)])
            best = max(best, prod ** (1.0 / length))
    return best


def reference_d_step(M, norm):
    """The D step from numpy's Perron vectors (l1, linf), and for nu the optimum of the cycle enumeration.

    The Nu minimizer is not unique (only the critical cycles are pinned): the loop takes slspy's D, whose
    optimality and lexicographic choice are tested on their own, and checks its bound against the enumeration.
    """
    if norm == "nu":
        d, bound = d_step(M, norm="nu")
        assert bound == pytest.approx(cycle_mean_optimum(M), rel=1e-7)
        return d, bound
    values, vectors = np.linalg.eig(M if norm == "l1" else M.T)
    v = np.abs(np.real(vectors[:, np.argmax(np.abs(values))]))
    d = 1.0 / v if norm == "l1" else v
    S = d[:, None] * M / d[None, :]
    return d, float(S.sum(axis=1 if norm == "l1" else 0).max())


# -- the robustness matrix and the bounds --------------------------------------------------------------------------
def test_robustness_matrix_and_scaled_bounds_match_numpy_norms():
    rng = np.random.default_rng(0)
    px, pu = rng.standard_normal((5, 3, 3)), rng.standard_normal((5, 2, 3))
    Hx, Hu = rng.standard_normal((3, 3)), rng.standard_normal((3, 2))
    M = robustness_matrix(px, pu, Hx=Hx, Hu=Hu)
    want = sum(np.abs(Hx @ px[k] + Hu @ pu[k]) for k in range(5))
    np.testing.assert_allclose(M, want, rtol=1e-13)
    d = rng.uniform(0.2, 3.0, 3)
    S = np.diag(d) @ M @ np.linalg.inv(np.diag(d))
    assert scaled_bound(M, d, norm="nu") == pytest.approx(np.abs(S).max(), rel=1e-12)
    assert scaled_bound(M, d, norm="l1") == pytest.approx(np.linalg.norm(S, np.inf), rel=1e-12)  # max row sum
    assert scaled_bound(M, d, norm="linf") == pytest.approx(np.linalg.norm(S, 1), rel=1e-12)  # max column sum


@pytest.mark.parametrize("norm", ["l1", "linf"])
def test_perron_d_step_bound_is_the_spectral_radius(norm):
    rng = np.random.default_rng(1)
    for M in (rng.uniform(0, 1, (5, 5)), np.abs(A_RING) + 0.1 * np.eye(4)):
        d, bound = d_step(M, norm=norm)
        rho = np.abs(scipy.linalg.eigvals(M)).max()
        assert bound == pytest.approx(rho, rel=1e-10)
        assert np.all(d > 0)
        # no D does better than the spectral radius: random scalings never beat it
        for _ in range(200):
            assert scaled_bound(M, rng.uniform(0.01, 1.0, M.shape[0]), norm=norm) >= rho * (1 - 1e-12)
    # a reducible M (upper triangular): the infimum rho(M) = max diagonal is approached
    M = np.array([[0.5, 2.0, 1.0], [0.0, 0.3, 4.0], [0.0, 0.0, 0.2]])
    assert d_step(M, norm=norm)[1] == pytest.approx(0.5, abs=1e-4)


def test_nu_d_step_is_the_optimum_of_a_brute_force_search():
    rng = np.random.default_rng(2)
    for M in (rng.uniform(0.05, 2.0, (3, 3)), np.array([[0.1, 3.0, 0.0], [0.2, 0.0, 5.0], [0.7, 0.0, 0.4]])):
        d, bound = d_step(M, norm="nu")
        assert bound == pytest.approx(cycle_mean_optimum(M), rel=1e-7)
        # brute force over D = diag(1, e^a, e^b) on a grid, refined once around the best point
        grid = np.linspace(-4, 4, 321)
        best, a, b = grid_search(M, grid, grid)
        fine = np.linspace(-0.02, 0.02, 201)
        best, _, _ = grid_search(M, a + fine, b + fine)
        assert bound <= best * (1 + 1e-9)
        assert best == pytest.approx(bound, rel=2e-3)


def test_nu_d_step_also_minimizes_the_entries_below_the_critical_cycle():
    # the 2-cycle 0 <-> 1 is critical (geometric mean 2); entries to and from state 2 are free to be balanced
    M = np.array([[0.0, 4.0, 0.3], [1.0, 0.0, 0.0], [0.5, 0.2, 0.0]])
    d, bound = d_step(M, norm="nu")
    assert bound == pytest.approx(2.0, rel=1e-9)

    S = d[:, None] * M / d[None, :]
    ours = np.sort(S[M > 0])[-3]  # the largest entry off the critical cycle (its two entries are 2)
    assert S.max() == pytest.approx(2.0, rel=1e-9)
    # no D brings the 2-cycle 0 <-> 2 below its geometric mean sqrt(0.3 * 0.5), and slspy's D reaches it
    assert ours == pytest.approx(np.sqrt(0.15), rel=1e-7)
    grid_a, grid_b = np.log(2.0) + np.linspace(-2, 2, 321), np.linspace(-4, 4, 641)  # a = log 2 is on the grid
    entries = scaled_entries(M, grid_a, grid_b)[..., M > 0]  # (a, b, entries)
    optimal = entries.max(axis=-1) <= 2.0 * (1 + 1e-3)
    best = np.sort(entries[optimal], axis=-1)[:, -3].min()
    assert ours <= best * (1 + 1e-3)


# -- the Phi step ------------------------------------------------------------------------------------------------
def test_unconstrained_phi_step_matches_cvxpy():
    step = phi_step(ring(), horizon=HORIZON, locality_d=LOCALITY, Hu=B_RING, Q_sqrt=Q_SQRT, R_sqrt=R_SQRT)
    want, M = cvxpy_phi_step(A_RING, B_RING, horizon=HORIZON, d=LOCALITY, Q_sqrt=Q_SQRT, R_sqrt=R_SQRT,
                             Hx=np.eye(4), Hu=B_RING)
    assert step.nominal_cost == pytest.approx(want, rel=1e-6)
    np.testing.assert_allclose(step.robustness_matrix, M, atol=1e-5)
    # the design meets the achievability equations and the locality pattern
    px, pu = step.phi_x, step.phi_u
    np.testing.assert_allclose(px[1], np.eye(4), atol=1e-9)
    for k in range(1, HORIZON + 1):
        nxt = px[k + 1] if k < HORIZON else 0.0
        np.testing.assert_allclose(nxt, A_RING @ px[k] + B_RING @ pu[k], atol=1e-8)
    sx, _ = toolbox_support(A_RING, B_RING, LOCALITY)
    assert np.all(np.abs(px[:, ~sx]) < 1e-12)
    # the LQR cost is a lower bound on every FIR design's cost
    P = scipy.linalg.solve_discrete_are(A_RING, B_RING, Q_SQRT.T @ Q_SQRT, R_SQRT.T @ R_SQRT)
    assert step.nominal_cost >= np.trace(P) * (1 - 1e-9)


@pytest.mark.parametrize("norm", ROBUSTNESS_NORMS)
def test_constrained_phi_step_matches_cvxpy_and_refuses_an_unreachable_bound(norm):
    free = phi_step(ring(), horizon=HORIZON, locality_d=LOCALITY, Hu=B_RING, Q_sqrt=Q_SQRT, R_sqrt=R_SQRT)
    d, bound = d_step(free.robustness_matrix, norm=norm)
    beta = 0.9 * bound
    step = phi_step(ring(), horizon=HORIZON, locality_d=LOCALITY, Hu=B_RING, Q_sqrt=Q_SQRT, R_sqrt=R_SQRT,
                    scaling=d, norm=norm, bound=beta)
    want, M = cvxpy_phi_step(A_RING, B_RING, horizon=HORIZON, d=LOCALITY, Q_sqrt=Q_SQRT, R_sqrt=R_SQRT,
                             Hx=np.eye(4), Hu=B_RING, scaling=d, norm=norm, beta=beta)
    assert step.nominal_cost == pytest.approx(want, rel=1e-5)
    assert step.nominal_cost > free.nominal_cost  # the bound is active
    assert scaled_bound(step.robustness_matrix, d, norm=norm) <= beta * (1 + 1e-6)
    # the smallest reachable bound for this D, from cvxpy; 2% below it the Phi step is infeasible
    n = 4
    sx, su = toolbox_support(A_RING, B_RING, LOCALITY)
    X = [cp.Variable((n, n)) for _ in range(HORIZON)]
    U = [cp.Variable((n, n)) for _ in range(HORIZON)]
    cons = [X[0] == np.eye(n)] + [X[k][~sx] == 0 for k in range(HORIZON)] + [U[k][~su] == 0 for k in range(HORIZON)]
    cons += [(X[k + 1] if k + 1 < HORIZON else 0) == A_RING @ X[k] + U[k] for k in range(HORIZON)]
    S = cp.multiply(np.outer(d, 1.0 / d), sum(cp.abs(X[k] + U[k]) for k in range(HORIZON)))
    top = {"nu": cp.max(S), "l1": cp.max(cp.sum(S, axis=1)), "linf": cp.max(cp.sum(S, axis=0))}[norm]
    lowest = cp.Problem(cp.Minimize(top), cons).solve(solver="CLARABEL")
    with pytest.raises(InfeasibleError):
        phi_step(ring(), horizon=HORIZON, locality_d=LOCALITY, Hu=B_RING, Q_sqrt=Q_SQRT, R_sqrt=R_SQRT,
                 scaling=d, norm=norm, bound=0.98 * lowest)
    phi_step(ring(), horizon=HORIZON, locality_d=LOCALITY, Hu=B_RING, Q_sqrt=Q_SQRT, R_sqrt=R_SQRT,
             scaling=d, norm=norm, bound=1.02 * lowest)  # and just above it, feasible


def test_scaled_robustness_bound_module_reports_its_value():
    plant = slspy.systems.chain(n=3)
    check_constraint(ScaledRobustnessBound(Hu=plant.dense("B2"), norm="nu", bound=5.0), system=plant)
    module = ScaledRobustnessBound(Hu=plant.dense("B2"), scaling=[1.0, 2.0, 0.5], norm="l1", bound=3.0)
    result = (slspy.synthesis.sls.SLS(horizon=6) + slspy.synthesis.sls.H2() + module).solve(plant)
    M = robustness_matrix(result.maps["x"], result.maps["u"], Hu=plant.dense("B2"))
    np.testing.assert_allclose(result.info["robustness_matrix"], M, atol=1e-12)
    assert result.info["scaled_bound"] == pytest.approx(scaled_bound(M, [1.0, 2.0, 0.5], norm="l1"))
    assert result.info["scaled_bound"] <= 3.0 * (1 + 1e-6)


# -- the iteration ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("norm", ROBUSTNESS_NORMS)
def test_dphi_iteration_matches_a_reference_loop_and_bounds_never_increase(norm):
    step_size = 0.1
    out = dphi_iteration(ring(), horizon=HORIZON, norm=norm, locality_d=LOCALITY, Hu=B_RING, Q_sqrt=Q_SQRT,
                         R_sqrt=R_SQRT, beta_step=step_size)
    # Algorithm 1 written here: cvxpy Phi step, reference D step, stop at the first infeasible Phi step
    trace, d, beta = [], None, math.inf
    while True:
        cost, M = cvxpy_phi_step(A_RING, B_RING, horizon=HORIZON, d=LOCALITY, Q_sqrt=Q_SQRT, R_sqrt=R_SQRT,
                                 Hx=np.eye(4), Hu=B_RING, scaling=d, norm=norm, beta=beta - step_size)
        if cost is None:
            break
        d, beta = reference_d_step(M, norm)
        trace.append([cost, beta])
    assert out.n_iterations == len(trace) >= 3
    np.testing.assert_allclose(out.trace, trace, rtol=1e-4)
    bounds = out.bounds
    assert np.all(np.diff(bounds) <= 1e-9)  # never increase ...
    assert np.all(bounds[1:] <= out.betas[1:] * (1 + 1e-6))  # ... each meets its target, beta_{k-1} - step
    np.testing.assert_allclose(out.betas[1:], bounds[:-1] - step_size, rtol=1e-12)
    assert math.isinf(out.betas[0])
    assert "infeasible" in out.stop_reason


def test_dphi_iteration_stops_at_beta_stop_and_refuses_a_runaway():
    common = dict(horizon=HORIZON, norm="nu", locality_d=LOCALITY, Hu=B_RING, Q_sqrt=Q_SQRT, R_sqrt=R_SQRT)
    full = dphi_iteration(ring(), beta_step=0.25, **common)
    stop = float(full.bounds[1])
    early = dphi_iteration(ring(), beta_step=0.25, beta_stop=stop, **common)
    assert early.n_iterations == 2 and "beta_stop" in early.stop_reason
    with pytest.raises(ConvergenceError, match="max_iterations"):
        dphi_iteration(ring(), beta_step=0.25, max_iterations=1, **common)


def test_dphi_refuses_bad_input():
    with pytest.raises(InvalidValueError):
        d_step(np.ones((2, 2)), norm="l2")
    with pytest.raises(InvalidTypeError):
        d_step(np.ones((2, 2)), norm=1)
    with pytest.raises(InvalidValueError, match="non-negative"):
        d_step([[1.0, -1.0], [0.0, 1.0]], norm="nu")
    with pytest.raises(DimensionError):
        d_step(np.ones((2, 3)), norm="l1")
    with pytest.raises(InvalidValueError, match="positive"):
        scaled_bound(np.ones((2, 2)), [1.0, 0.0], norm="nu")
    with pytest.raises(DimensionError):
        scaled_bound(np.ones((2, 2)), [1.0, 1.0, 1.0], norm="nu")
    with pytest.raises(InvalidValueError):
        ScaledRobustnessBound(Hu=np.eye(2), norm="nu", bound=-1.0)
    with pytest.raises(InvalidTypeError):
        ScaledRobustnessBound(Hu="B2", norm="nu", bound=1.0)
    with pytest.raises(DimensionError, match="Hx"):
        phi_step(ring(), horizon=4, locality_d=2, Hx=np.eye(3))
    with pytest.raises(DimensionError, match="phi_u"):
        robustness_matrix(np.zeros((3, 2, 2)), np.zeros((2, 1, 2)), Hu=np.ones((2, 1)))
    with pytest.raises(InvalidTypeError):
        dphi_iteration(A_RING, horizon=4, norm="nu")
    output_feedback = slspy.LTISystem(A=A_RING, B2=B_RING, C2=np.eye(4))
    with pytest.raises(InvalidValueError, match="state feedback"):
        dphi_iteration(output_feedback, horizon=4, norm="nu")
    with pytest.raises(InvalidValueError):
        dphi_iteration(ring(), horizon=4, norm="nu", beta_step=0.0)


# -- RFD --------------------------------------------------------------------------------------------------------
A_RFD = np.array([[1.05, 0.3, 0.0, 0.0], [0.2, 0.9, 0.3, 0.0], [0.0, 0.25, 1.0, 0.35], [0.0, 0.0, 0.3, 0.95]])
B_RFD = np.diag([1.0, 0.08, 1.2, 0.9])
RFD_HORIZON = 5


def rfd_plant(A=A_RFD, B=B_RFD):
    n, m = B.shape
    return slspy.LTISystem(A=A, B2=B, B1=np.eye(n), C1=np.vstack([np.eye(n), np.zeros((m, n))]),
                           D12=np.vstack([np.zeros((n, m)), np.eye(m)]))


def cvxpy_rfd(A, B, *, horizon, lam):
    """min sum ||Phi_x[k]||_F^2 + ||Phi_u[k]||_F^2 + lam sum_i ||row i of [Phi_u[1] .. Phi_u[T]]||_2."""
    n, m = B.shape
    X = [cp.Variable((n, n)) for _ in range(horizon)]
    U = [cp.Variable((m, n)) for _ in range(horizon)]
    cons = [X[0] == np.eye(n)] + [(X[k + 1] if k + 1 < horizon else 0) == A @ X[k] + B @ U[k]
                                  for k in range(horizon)]
    h2 = sum(cp.sum_squares(X[k]) + cp.sum_squares(U[k]) for k in range(horizon))
    rows = cp.hstack(U)
    prob = cp.Problem(cp.Minimize(h2 + lam * cp.sum(cp.norm(rows, 2, axis=1))), cons)
    prob.solve(solver="CLARABEL")
    if prob.status in ("infeasible", "infeasible_inaccurate"):
        return None, None
    return float(h2.value), np.linalg.norm(np.hstack([u.value for u in U]), axis=1)


def test_rfd_sweep_matches_cvxpy():
    lambdas = [0.5, 2.0]
    out = rfd_actuator_selection(rfd_plant(), horizon=RFD_HORIZON, weights=lambdas)
    full, _ = cvxpy_rfd(A_RFD, B_RFD, horizon=RFD_HORIZON, lam=0.0)
    assert out.h2_full == pytest.approx(full, rel=1e-6)
    dropped_somewhere = False
    for lam, step in zip(lambdas, out.steps):
        _, norms = cvxpy_rfd(A_RFD, B_RFD, horizon=RFD_HORIZON, lam=lam)
        np.testing.assert_allclose(step.actuator_norms, norms, atol=1e-4)
        kept = np.flatnonzero(norms > 1e-4)
        np.testing.assert_array_equal(step.kept, kept)
        assert step.kept_one_based == [int(k) + 1 for k in kept]
        h2_after, _ = cvxpy_rfd(A_RFD, B_RFD[:, kept], horizon=RFD_HORIZON, lam=0.0)
        assert step.h2_after == pytest.approx(h2_after, rel=1e-6)
        assert step.h2_after >= out.h2_full * (1 - 1e-9)  # fewer actuators never lower the cost
        dropped_somewhere |= kept.size < 4
    assert dropped_somewhere  # the sweep does select actuators


def test_rfd_with_zero_weight_keeps_every_actuator():
    locality = Locality(d=2, comm_speed=2, act_delay=0)
    out = rfd_actuator_selection(rfd_plant(), horizon=RFD_HORIZON, weights=[0.0], constraints=[locality])
    step = out.steps[0]
    assert step.kept_one_based == [1, 2, 3, 4]
    assert step.h2_after == pytest.approx(out.h2_full, rel=1e-9)
    P = scipy.linalg.solve_discrete_are(A_RFD, B_RFD, np.eye(4), np.eye(4))
    assert out.h2_full >= np.trace(P) * (1 - 1e-9)  # LQR is the infinite-horizon, centralized lower bound


def test_rfd_reports_an_infeasible_selection():
    # two decoupled unstable states: without actuator 2 state 2 cannot be brought to zero
    A = np.diag([1.2, 1.1])
    B = np.diag([1.0, 0.01])
    from slspy.sls import HorizonWarning

    with pytest.warns(HorizonWarning):  # T = 4 is short for these unstable states (the re-solve says so)
        out = rfd_actuator_selection(rfd_plant(A, B), horizon=4, weights=[0.0], threshold=1.0)
    step = out.steps[0]
    assert step.actuator_norms[1] > 1.0 > step.actuator_norms[0]  # the weak actuator needs the larger gains
    assert step.kept_one_based == [2]
    assert step.h2_after is None and not step.feasible  # without actuator 1 state 1 diverges
    with pytest.warns(HorizonWarning):
        none_kept = rfd_actuator_selection(rfd_plant(A, B), horizon=4, weights=[0.0], threshold=1e6).steps[0]
    assert none_kept.kept.size == 0 and none_kept.h2_after is None


def test_rfd_refuses_bad_input():
    plant = rfd_plant()
    with pytest.raises(InvalidValueError):
        rfd_actuator_selection(plant, horizon=4, weights=[-1.0])
    with pytest.raises(InvalidTypeError):
        rfd_actuator_selection(plant, horizon=4, weights="1.0")
    with pytest.raises(DimensionError):
        rfd_actuator_selection(plant, horizon=4, weights=[])
    with pytest.raises(InvalidTypeError):
        rfd_actuator_selection(plant, horizon=4, weights=[1.0], constraints=[object()])
    with pytest.raises(InvalidValueError):
        rfd_actuator_selection(plant, horizon=4, weights=[1.0], threshold=0.0)
    with pytest.raises(InvalidValueError):
        select_actuators(plant, [])
    with pytest.raises(InvalidValueError):
        select_actuators(plant, [0, 4])
    with pytest.raises(InvalidValueError):
        select_actuators(plant, [1, 1])
    reduced = select_actuators(plant, [0, 2])
    np.testing.assert_array_equal(reduced.dense("B2"), B_RFD[:, [0, 2]])
    assert plant.n_inputs == 4  # the original is unchanged


# -- the example's JSON contract (the rfd part; robust_dphi on a shortened setting) -------------------------------
def _example_module():
    folder = Path(__file__).resolve().parents[3] / "examples"
    sys.path.insert(0, str(folder))
    try:
        import toolbox_dphi_rfd
    finally:
        sys.path.pop(0)
    return toolbox_dphi_rfd


def test_example_json_contract():
    module = _example_module()
    try:
        examples = module.load_examples()
    except slspy.exceptions.MissingDataFileError:
        pytest.skip("the shared toolbox_examples.json is not available")
    rfd = module.rfd(examples["rfd"])
    assert set(rfd) == {"no_rfd_h2", "sweep"}
    assert [s["lambda"] for s in rfd["sweep"]] == examples["rfd"]["lambdas"]
    for s in rfd["sweep"]:
        assert s["kept"] == sorted(s["kept"]) and all(1 <= k <= 10 for k in s["kept"])
        assert s["h2_after"] == "infeasible" or s["h2_after"] >= rfd["no_rfd_h2"] * (1 - 1e-9)
    short = dict(examples["robust_dphi"], horizon=6, beta_step=1.0)
    robust = module.robust_dphi(short)
    assert set(robust) == {"cost_lqr", "nu", "l1", "linf"}
    A, B = np.array(short["A"]), np.array(short["B2"])
    P = scipy.linalg.solve_discrete_are(A, B, np.eye(10), 50.0 * np.eye(10))
    assert robust["cost_lqr"] == pytest.approx(np.trace(P), rel=1e-10)
    K = -np.linalg.solve(B.T @ P @ B + 50.0 * np.eye(10), B.T @ P @ A)
    M_lqr, X = np.zeros((10, 10)), np.eye(10)
    for _ in range(1001):  # |Phi_x[k] + Phi_u[k]| = |(I + K) (A + B K)^k|, summed until it has converged
        M_lqr += np.abs(X + K @ X)
        X = (A + B @ K) @ X
    rho = np.abs(np.linalg.eigvals(M_lqr)).max()
    assert robust["l1"]["lqr_bound"] == pytest.approx(rho, rel=1e-8)
    assert robust["linf"]["lqr_bound"] == pytest.approx(rho, rel=1e-8)
    assert robust["nu"]["lqr_bound"] == pytest.approx(d_step(M_lqr, norm="nu")[1], rel=1e-8)
    assert robust["nu"]["lqr_bound"] <= M_lqr.max() + 1e-12
    for norm in ROBUSTNESS_NORMS:
        trace = np.array(robust[norm]["trace"])
        assert trace.shape[1] == 2 and trace.shape[0] >= 1
        assert np.all(np.diff(trace[:, 1]) <= 1e-9)
        assert np.all(trace[:, 0] >= robust["cost_lqr"] * (1 - 1e-9))
