"""Implemented-controller statistics and two-step controller refinement (the toolbox's refinement workflow).

References are written here from the definitions: the residual and the controller equation as loops, the
poles of ``(I + Delta)^-1`` from a shift-register realization, a time-domain simulation of the controller's
own equations, scipy's DARE, and the refinement problem as a cvxpy program on per-tap matrices.
"""

from __future__ import annotations

import json

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg as la

from slspy import LTISystem
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError, StabilityWarning
from slspy.sls import H2, SLS, ApproximateAchievability, Locality
from slspy.synthesis.sls.implementation import (
    implementation_residual,
    implementation_statistics,
    implemented_closed_loop,
    internal_stability_radius,
)
from slspy.synthesis.sls.refinement import ControllerEquationError, controller_equation_error, refine_controller

A4 = np.array([[0.6, 0.4, 0.0, 0.0], [0.4, 0.2, 0.4, 0.0], [0.0, 0.4, 0.2, 0.4], [0.0, 0.0, 0.4, 0.6]])
B4 = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])


@pytest.fixture(scope="module")
def plant():
    return LTISystem.from_plant(1.1 * A4, B4)


@pytest.fixture(scope="module")
def central(plant):
    return (SLS(horizon=6) + H2()).solve(plant)


@pytest.fixture(scope="module")
def virtual(plant):
    return (SLS(horizon=5) + H2() + Locality(d=2) + ApproximateAchievability(penalty=5.0)).solve(plant)


# -- independent references ------------------------------------------------------------------------------------
def residual_loop(A, B2, R, M):
    T, n = R.shape[0] - 1, R.shape[1]
    delta = np.zeros((T + 1, n, n))
    for k in range(1, T + 1):
        nxt = R[k + 1] if k < T else np.zeros((n, n))
        delta[k] = nxt - A @ R[k] - B2 @ M[k]
    return delta


def poles_of_inverse(delta):
    """Poles of (I + Delta(z))^-1 from a shift-register realization of Delta (not the companion matrix)."""
    T, n = delta.shape[0] - 1, delta.shape[1]
    # Delta(z) = C_d (zI - A_d)^-1 B_d with the state holding w[t-1], ..., w[t-T]
    A_d = np.zeros((n * T, n * T))
    A_d[n:, :-n] = np.eye(n * (T - 1))
    B_d = np.zeros((n * T, n))
    B_d[:n] = np.eye(n)
    C_d = np.hstack([delta[k] for k in range(1, T + 1)])
    # (I + Delta)^-1: y = w - Delta y, so the loop matrix is A_d - B_d C_d
    return la.eigvals(A_d - B_d @ C_d)


def simulate_implementation(A, B1, B2, C1, D12, Rc, Mc, steps):
    """The toolbox's controller equations in the time domain, one impulse per disturbance channel."""
    n, nw = B1.shape
    T = Rc.shape[0] - 1
    cost = 0.0
    for i in range(nw):
        w = np.zeros((steps + 1, nw))
        w[0, i] = 1.0
        x = np.zeros((steps + 2, n))
        u = np.zeros((steps + 1, B2.shape[1]))
        what = np.zeros((steps + 1, n))
        for t in range(steps + 1):
            u[t] = sum(Mc[tau] @ what[t - tau] for tau in range(1, min(t, T) + 1))
            xhat = sum((Rc[tau + 1] @ what[t - tau] for tau in range(1, min(t, T - 1) + 1)), np.zeros(n))
            x[t + 1] = A @ x[t] + B1 @ w[t] + B2 @ u[t]
            what[t] = x[t + 1] - xhat
        z = x[: steps + 1] @ C1.T + u @ D12.T
        cost += float(np.sum(z * z))
    return cost


def toolbox_supports(A, B2, horizon, d, comm_speed):
    """get_supports of the toolbox: C^(d-1) AND C^floor(comm_speed * tau), actuators read through |B2|'."""
    C = (np.abs(A) > 0).astype(int)
    power = lambda k: np.linalg.matrix_power(C, k) > 0  # noqa: E731
    local = power(d - 1)
    rs = [None] + [power(int(np.floor(comm_speed * tau))) & local for tau in range(1, horizon + 1)]
    ms = [None] + [(np.abs(B2).T @ r) > 0 for r in rs[1:]]
    return rs, ms


# -- statistics of an implementation --------------------------------------------------------------------
def test_residual_matches_its_definition(plant, virtual):
    A, B2 = plant.dense("A"), plant.dense("B2")
    ref = residual_loop(A, B2, virtual.phi_x, virtual.phi_u)
    got = implementation_residual(plant, virtual.phi_x, virtual.phi_u, rounding=False)
    np.testing.assert_allclose(got, ref, atol=1e-14)
    assert np.max(np.abs(ref)) > 1e-3  # the approximate design really has a residual


def test_stability_radius_is_the_largest_pole_of_the_implementation(plant, virtual):
    radius = internal_stability_radius(plant, virtual.phi_x, virtual.phi_u)
    ref = np.max(np.abs(poles_of_inverse(residual_loop(plant.dense("A"), plant.dense("B2"), virtual.phi_x,
                                                       virtual.phi_u))))
    assert radius == pytest.approx(ref, rel=1e-9)
    assert 0.05 < radius < 1.0


def test_stability_radius_of_a_scalar_residual_is_the_largest_root():
    # (I + Delta(z)) = 1 + d1 z^-1 + d2 z^-2: poles are the roots of z^2 + d1 z + d2
    plant = LTISystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0], [0.0]], D12=[[0.0], [1.0]])
    R = np.array([[[0.0]], [[1.0]], [[0.3]]])
    M = np.array([[[0.0]], [[-0.1]], [[-0.25]]])
    d = residual_loop(np.array([[0.5]]), np.array([[1.0]]), R, M)
    ref = np.max(np.abs(np.roots([1.0, d[1, 0, 0], d[2, 0, 0]])))
    assert internal_stability_radius(plant, R, M) == pytest.approx(ref, rel=1e-12)


def test_stability_radius_of_an_exactly_achievable_design_is_zero(plant, central):
    # dyadic maps with B2 = I: M[k] = R[k+1] - A R[k] is exact in floating point
    A = np.array([[0.5, 0.25], [0.0, 0.75]])
    sys2 = LTISystem.from_plant(A, np.eye(2))
    R = np.zeros((4, 2, 2))
    R[1], R[2], R[3] = np.eye(2), [[0.5, -0.25], [0.125, 0.0]], [[0.0, 0.0625], [0.0, 0.25]]
    M = np.zeros((4, 2, 2))
    for k in range(1, 4):
        M[k] = (R[k + 1] if k < 3 else 0.0) - A @ R[k]
    assert not np.any(residual_loop(A, np.eye(2), R, M))
    assert internal_stability_radius(sys2, R, M) == 0.0
    # a solved exact design: the residual is rounding only
    assert internal_stability_radius(plant, central.phi_x, central.phi_u) == 0.0


def test_simulated_h2_matches_a_time_domain_simulation(plant, virtual):
    d = plant.dense
    stats = implementation_statistics(plant, virtual.phi_x, virtual.phi_u, steps=60)
    ref = simulate_implementation(d("A"), d("B1"), d("B2"), d("C1"), d("D12"), virtual.phi_x, virtual.phi_u, 60)
    assert stats.h2_cost == pytest.approx(ref, rel=1e-10)
    # the implemented loop differs from the designed maps when Delta != 0
    designed = float(np.sum(virtual.phi_x ** 2) + np.sum(virtual.phi_u ** 2))
    assert abs(stats.h2_cost - designed) > 1e-4 * designed
    assert stats.tail_fraction < 1e-10


def test_simulated_h2_of_an_exact_design_is_its_designed_h2(plant, central):
    stats = implementation_statistics(plant, central.phi_x, central.phi_u, steps=50)
    assert stats.h2_cost == pytest.approx(central.objective_value, rel=1e-10)
    x_map, u_map = implemented_closed_loop(plant, central.phi_x, central.phi_u, steps=10)
    np.testing.assert_allclose(x_map[:7], central.phi_x, atol=1e-10)
    np.testing.assert_allclose(u_map[:7], central.phi_u, atol=1e-10)
    np.testing.assert_allclose(x_map[7:], 0.0, atol=1e-10)


def test_simulated_h2_of_a_long_centralized_design_is_the_lqr_cost(plant):
    design = (SLS(horizon=60) + H2()).solve(plant)
    P = la.solve_discrete_are(plant.dense("A"), plant.dense("B2"), np.eye(4), np.eye(2))
    stats = implementation_statistics(plant, design.phi_x, design.phi_u, steps=100)
    assert stats.h2_cost == pytest.approx(np.trace(P), rel=1e-9)


def test_l1_norm_is_the_largest_row_sum_over_all_taps(plant, virtual):
    stacked = np.concatenate([virtual.phi_x, virtual.phi_u], axis=1)
    ref = max(sum(np.sum(np.abs(stacked[t, i])) for t in range(stacked.shape[0])) for i in range(stacked.shape[1]))
    assert implementation_statistics(plant, virtual.phi_x, virtual.phi_u).l1_norm == pytest.approx(ref, rel=1e-14)


def test_unstable_implementation_warns():
    plant = LTISystem(A=[[1.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0], [0.0]], D12=[[0.0], [1.0]])
    with pytest.warns(StabilityWarning, match="internally unstable"):
        stats = implementation_statistics(plant, [[[0.0]], [[1.0]]], [[[0.0]], [[0.0]]], steps=20)
    assert stats.stability_radius == pytest.approx(1.5)


def test_statistics_refuse_bad_input(plant, central):
    px, pu = np.array(central.phi_x), np.array(central.phi_u)
    with pytest.raises(InvalidTypeError):
        implementation_statistics("plant", px, pu)
    with pytest.raises(DimensionError):
        implementation_statistics(plant, px[:, :3, :3], pu)
    with pytest.raises(DimensionError):
        implementation_statistics(plant, px, pu[:-1])
    bad = px.copy()
    bad[1] *= 2.0
    with pytest.raises(InvalidValueError, match="identity"):
        implementation_statistics(plant, bad, pu)
    with pytest.raises(InvalidValueError, match="strictly proper"):
        implementation_statistics(plant, px[1:], pu[1:])
    with pytest.raises(InvalidValueError):
        implementation_statistics(plant, px, pu, steps=0)
    with pytest.raises(InvalidTypeError):
        implementation_statistics(plant, px, pu, steps=2.5)
    output_feedback = LTISystem(A=np.eye(2), B1=np.eye(2), B2=np.eye(2), C1=np.eye(2), C2=np.eye(2))
    with pytest.raises(InvalidValueError, match="state feedback"):
        internal_stability_radius(output_feedback, px[:, :2, :2], px[:, :2, :2])


# -- two-step refinement --------------------------------------------------------------------------------
def controller_equation_loop(A, B2, R, M, Rc, Mc):
    G = np.concatenate([R, M], axis=1)
    delta = residual_loop(A, B2, Rc, Mc)
    D = delta.copy()
    D[0] = Rc[1]
    T, Tc = G.shape[0] - 1, Rc.shape[0] - 1
    err = np.zeros((T + Tc + 1,) + G.shape[1:])
    for i in range(1, T + 1):
        for j in range(Tc + 1):
            err[i + j] += G[i] @ D[j]
    err[: Tc + 1] -= np.concatenate([Rc, Mc], axis=1)
    return err


def refinement_by_cvxpy(A, B2, R, M, *, horizon, d, comm_speed, weights=(1.0, 1.0, 1.0)):
    n, m = B2.shape
    rs, ms = toolbox_supports(A, B2, horizon, d, comm_speed)
    Rv = [None] + [cp.Variable((n, n)) for _ in range(horizon)]
    Mv = [None] + [cp.Variable((m, n)) for _ in range(horizon)]
    cons = [Rv[1] == np.eye(n)]
    for k in range(1, horizon + 1):
        cons += [cp.multiply(~rs[k], Rv[k]) == 0, cp.multiply(~ms[k], Mv[k]) == 0]
    delta = [Rv[k + 1] - A @ Rv[k] - B2 @ Mv[k] for k in range(1, horizon)] + [-A @ Rv[horizon] - B2 @ Mv[horizon]]
    D = [Rv[1]] + delta  # coefficients of [zI - A, -B2][Rc; Mc] = I + Delta_c, tau = 0..Tc
    T = R.shape[0] - 1
    err = []
    for k in range(1, T + horizon + 1):
        term = sum(np.vstack([R[k - j], M[k - j]]) @ D[j] for j in range(horizon + 1) if 1 <= k - j <= T)
        if k <= horizon:
            term = term - cp.vstack([Rv[k], Mv[k]])
        err.append(cp.vec(term, order="C"))
    l1 = cp.max(sum(cp.sum(cp.abs(cp.vstack([Rv[k], Mv[k]])), axis=1) for k in range(1, horizon + 1)))
    stab = cp.max(sum(cp.sum(cp.abs(dk), axis=1) for dk in delta))
    objective = weights[0] * l1 + weights[1] * stab + weights[2] * cp.norm(cp.hstack(err), 2)
    problem = cp.Problem(cp.Minimize(objective), cons)
    problem.solve(solver=cp.CLARABEL)
    return problem.value


def toolbox_objective(A, B2, R, M, Rc, Mc):
    stacked = np.concatenate([Rc, Mc], axis=1)
    l1 = np.max(np.sum(np.abs(stacked), axis=(0, 2)))
    stab = np.max(np.sum(np.abs(residual_loop(A, B2, Rc, Mc)), axis=(0, 2)))
    return l1 + stab + np.linalg.norm(controller_equation_loop(A, B2, R, M, Rc, Mc))


def test_controller_equation_error_matches_its_definition(plant, central, virtual):
    A, B2 = plant.dense("A"), plant.dense("B2")
    ref = np.linalg.norm(controller_equation_loop(A, B2, central.phi_x, central.phi_u, virtual.phi_x, virtual.phi_u))
    got = controller_equation_error(plant, central.phi_x, central.phi_u, virtual.phi_x, virtual.phi_u)
    assert got == pytest.approx(ref, rel=1e-12)
    assert ref > 1e-3
    assert controller_equation_error(plant, central.phi_x, central.phi_u, central.phi_x, central.phi_u) < 1e-10


@pytest.mark.parametrize("horizon", [2, 4])
def test_refinement_matches_a_cvxpy_formulation(plant, central, horizon):
    A, B2 = plant.dense("A"), plant.dense("B2")
    refined = refine_controller(plant, central.phi_x, central.phi_u, horizon=horizon,
                                locality=Locality(d=2, comm_speed=1))
    ref = refinement_by_cvxpy(A, B2, central.phi_x, central.phi_u, horizon=horizon, d=2, comm_speed=1)
    assert refined.objective_value == pytest.approx(ref, rel=1e-5)
    # the returned maps attain that value and keep the supports
    assert toolbox_objective(A, B2, central.phi_x, central.phi_u, refined.phi_x, refined.phi_u) == pytest.approx(
        ref, rel=1e-5)
    rs, ms = toolbox_supports(A, B2, horizon, 2, 1)
    for k in range(1, horizon + 1):
        assert not np.any(refined.phi_x[k][~rs[k]]) and not np.any(refined.phi_u[k][~ms[k]])
    assert refined.info["equation_error"] == pytest.approx(
        np.linalg.norm(controller_equation_loop(A, B2, central.phi_x, central.phi_u, refined.phi_x, refined.phi_u)),
        rel=1e-9, abs=1e-9)


def test_refinement_with_the_design_horizon_returns_an_exact_design(plant, central):
    refined = refine_controller(plant, central.phi_x, central.phi_u, horizon=6, equation_weight=1e3,
                                stability_weight=1e3)
    np.testing.assert_allclose(refined.phi_x, central.phi_x, atol=1e-6)
    np.testing.assert_allclose(refined.phi_u, central.phi_u, atol=1e-6)
    stats = implementation_statistics(plant, refined.phi_x, refined.phi_u, steps=50)
    assert stats.h2_cost == pytest.approx(central.objective_value, rel=1e-6)


def test_controller_equation_error_module_keeps_the_objective_contract(plant, central):
    from slspy.testing import check_objective

    check_objective(ControllerEquationError(central.phi_x, central.phi_u, weight=2.0), system=plant)


def test_refinement_refuses_bad_input(plant, central):
    px, pu = central.phi_x, central.phi_u
    with pytest.raises(InvalidTypeError):
        refine_controller(plant, px, pu, horizon=2, locality=3)
    with pytest.raises(InvalidTypeError):
        refine_controller(plant, px, pu, horizon=2, locality=[Locality(d=2), "fast"])
    with pytest.raises(InvalidTypeError):
        refine_controller(np.eye(4), px, pu, horizon=2)
    with pytest.raises(InvalidValueError):
        refine_controller(plant, px, pu, horizon=0)
    with pytest.raises(InvalidValueError):
        refine_controller(plant, px, pu, horizon=2, stability_weight=0.0)
    with pytest.raises(InvalidValueError):
        refine_controller(plant, px, pu, horizon=2, equation_weight=-1.0)
    with pytest.raises(DimensionError):
        refine_controller(plant, px[:, :3, :3], pu[:, :, :3], horizon=2)
    with pytest.raises(DimensionError):
        ControllerEquationError(px, pu[:-1])


# -- the example (the JSON contract's ``refinement`` object) ----------------------------------------------------
@pytest.mark.slow
def test_toolbox_refinement_example_contract():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[3] / "examples" / "toolbox_refinement.py"
    spec = importlib.util.spec_from_file_location("toolbox_refinement", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.run()
    d = module.load_entry()
    A, B2 = np.array(d["A"]), np.array(d["B2"])
    assert out["lqr_cost"] == pytest.approx(np.trace(la.solve_discrete_are(A, B2, np.eye(10), np.eye(3))), rel=1e-12)
    assert out["lqr_cost"] < out["centralized_h2"] < 1.01 * out["lqr_cost"]
    assert out["localized"] == "infeasible"
    for key in ("centralized", "virtual", "two_step_T20", "two_step_T2"):
        assert set(out[key]) == {"cost_ratio", "stability_radius", "l1"}
        assert out[key]["cost_ratio"] >= 1.0 - 1e-12  # no implementation beats the LQR cost
        assert 0.0 <= out[key]["stability_radius"] < 1.0
        assert out[key]["l1"] >= 1.0 - 1e-6  # R[1] = I alone contributes 1 to every state row
    # the exact design's implementation is the design
    assert out["centralized"]["cost_ratio"] == pytest.approx(out["centralized_h2"] / out["lqr_cost"], rel=1e-10)
    assert out["centralized"]["stability_radius"] == 0.0
    json.dumps(out)
