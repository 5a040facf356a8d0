"""Two-blend SLS (the toolbox's ``two_blend_example.m``): joint synthesis, blend covariance, blended simulation.

References are written here from the definitions: the moments by numerical integration of the truncated normal,
the joint synthesis as a cvxpy program on per-tap matrices (two sets of maps, the Kronecker-weighted Frobenius
objective, the saturation row-sum constraints), the blended closed loop as the superposition
``x = Phi_x1 sat1(w) + Phi_x2 (sat2(w) - sat1(w))`` (Yu & Ho) and as a hand-written controller loop.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg as la
from scipy import integrate, stats

from slspy import LTISystem
from slspy.exceptions import DimensionError, InfeasibleError, InvalidTypeError, InvalidValueError
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.sls.two_blend import TwoBlendResult, blend_covariance, two_blend_sls
from slspy.synthesis.sls.two_blend_simulation import simulate_two_blend

A3 = np.array([[1.05, 0.3, 0.0], [0.3, 1.05, 0.3], [0.0, 0.3, 1.05]])
B3 = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
A4 = np.array([[0.8, 0.4, 0.0, 0.0], [0.4, 0.6, 0.4, 0.0], [0.0, 0.4, 0.6, 0.4], [0.0, 0.0, 0.4, 0.8]])
ETA = (0.5, 1.0)
STD = 0.5


@pytest.fixture(scope="module")
def plant3():
    return LTISystem.from_plant(A3, B3)


@pytest.fixture(scope="module")
def plant4():
    return LTISystem.from_plant(A4, np.eye(4))


# -- independent references ------------------------------------------------------------------------------------
def moments_by_quadrature(std, eta):
    e1, e2 = eta
    dist = stats.norm(scale=std)
    Z = dist.cdf(e2) - dist.cdf(-e2)

    def expect(f):
        pieces = [(-e2, -e1), (-e1, e1), (e1, e2)]
        return sum(integrate.quad(lambda w: f(w) * dist.pdf(w), lo, hi, epsabs=1e-14)[0] for lo, hi in pieces) / Z

    def p1(w):
        return min(max(w, -e1), e1)

    return np.array([[expect(lambda w: p1(w) ** 2), expect(lambda w: p1(w) * (w - p1(w)))],
                     [expect(lambda w: p1(w) * (w - p1(w))), expect(lambda w: (w - p1(w)) ** 2)]])


def joint_cvxpy(system, T, eta, std, *, x_max=math.inf, u_max=math.inf, masks=None):
    """The joint two-blend program on per-tap matrices, from the definitions; returns (value, maps)."""
    A, B2 = system.dense("A"), system.dense("B2")
    C1, D12, B1 = system.dense("C1"), system.dense("D12"), system.dense("B1")
    n, m = B2.shape
    S = moments_by_quadrature(std, eta)
    root = np.real(la.sqrtm(S))
    designs, cons = [], []
    for _ in range(2):
        R = [cp.Variable((n, n)) for _ in range(T)]
        M = [cp.Variable((m, n)) for _ in range(T)]
        cons.append(R[0] == np.eye(n))
        cons += [R[k + 1] == A @ R[k] + B2 @ M[k] for k in range(T - 1)]
        cons.append(A @ R[T - 1] + B2 @ M[T - 1] == 0)
        if masks is not None:
            sx, su = masks
            cons += [cp.multiply(R[k], ~sx) == 0 for k in range(T)]
            cons += [cp.multiply(M[k], ~su) == 0 for k in range(T)]
        designs.append((R, M))
    Z = [cp.hstack([(C1 @ R[k] + D12 @ M[k]) @ B1 for k in range(T)]) for R, M in designs]
    cols = Z[0].shape[1]
    weighted = cp.hstack(Z) @ np.kron(root, np.eye(cols))
    e1, e2 = eta

    def inf_norm(blocks):
        return cp.max(cp.sum(cp.abs(cp.hstack([b @ B1 for b in blocks])), axis=1))

    if math.isfinite(x_max):
        cons.append(e1 * inf_norm(designs[0][0]) + (e2 - e1) * inf_norm(designs[1][0]) <= x_max)
    if math.isfinite(u_max):
        cons.append(e1 * inf_norm(designs[0][1]) + (e2 - e1) * inf_norm(designs[1][1]) <= u_max)
    prob = cp.Problem(cp.Minimize(cp.norm(weighted, "fro")), cons)
    prob.solve(solver="CLARABEL")
    assert prob.status == "optimal"
    return prob.value, designs


def achievability_residual(A, B2, R, M):
    """max |R[k+1] - A R[k] - B2 M[k]| over k = 1..T with R[1] - I and R[T+1] = 0."""
    T, n = R.shape[0] - 1, R.shape[1]
    worst = np.abs(R[1] - np.eye(n)).max()
    for k in range(1, T + 1):
        nxt = R[k + 1] if k < T else np.zeros((n, n))
        worst = max(worst, np.abs(nxt - A @ R[k] - B2 @ M[k]).max())
    return worst


def row_sum_norm(maps, B1):
    return max(np.abs(np.hstack([maps[k] @ B1 for k in range(1, maps.shape[0])])).sum(axis=1))


def sat(v, level):
    return np.minimum(np.maximum(v, -level), level)


def blended_loop(A, B1, B2, design, w, *, u_max, n_aw):
    """The blended controller written out with newest-first histories (a second, separate implementation)."""
    e1, e2 = design.eta
    T = design.horizon
    n, m = B2.shape
    x = np.zeros(n)
    pred = np.zeros(n)
    hist = []  # hist[0] = (d1, d2, e) of the current step, hist[j] of j steps ago
    xs = [x.copy()]
    for t in range(w.shape[0]):
        west = x - pred
        s1, s2 = sat(west, e1), sat(west, e2)
        hist.insert(0, (s1, s2 - s1, west - s2))
        u = sum(design.phi_u1[j + 1] @ hist[j][0] + design.phi_u2[j + 1] @ hist[j][1]
                for j in range(min(T, len(hist))))
        u = sat(u, u_max)
        x = A @ x + B1 @ w[t] + B2 @ u
        # prediction of the next state: taps 2..T on the histories, open-loop A^(j+1) on the clipped parts
        pred = np.zeros(n)
        for j in range(min(T - 1, len(hist))):
            pred += design.phi_x1[j + 2] @ hist[j][0] + design.phi_x2[j + 2] @ hist[j][1]
        for j in range(min(n_aw, len(hist))):
            pred += np.linalg.matrix_power(A, j + 1) @ hist[j][2]
        xs.append(x.copy())
    return np.array(xs)


# -- the blend covariance ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("std, eta", [(0.5, (0.5, 1.0)), (0.1, (0.9, 1.0)), (2.0, (0.3, 0.7))])
def test_blend_covariance_matches_quadrature(std, eta):
    S = blend_covariance(std, eta)
    ref = moments_by_quadrature(std, eta)
    np.testing.assert_allclose(S, ref, rtol=1e-7, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(S) >= -1e-15)


def test_blend_covariance_of_the_toolbox_example_is_plain_variance_far_tail():
    # eta_1 = 9 sigma: the large part is (almost) never used, E p1^2 is the truncated variance
    S = blend_covariance(0.1, (0.9, 1.0))
    truncated = stats.truncnorm(-10.0, 10.0, scale=0.1).var()
    assert S[0, 0] == pytest.approx(truncated, rel=1e-9)
    assert 0 < S[1, 1] < 1e-20 and 0 < S[0, 1] < 1e-18


# -- the joint synthesis against cvxpy -----------------------------------------------------------------------------
@pytest.mark.parametrize("limits", [{}, {"x_max": "tight"}, {"u_max": "tight"}])
def test_joint_synthesis_matches_cvxpy(plant3, limits):
    T = 5
    free = two_blend_sls(plant3, horizon=T, eta=ETA, noise_std=STD)
    kwargs = {}
    if "x_max" in limits:
        kwargs["x_max"] = 0.85 * free.x_bound
    if "u_max" in limits:
        kwargs["u_max"] = 0.9 * free.u_bound
    ours = two_blend_sls(plant3, horizon=T, eta=ETA, noise_std=STD, **kwargs)
    value, _ = joint_cvxpy(plant3, T, ETA, STD, **kwargs)
    assert ours.objective_value == pytest.approx(value, rel=1e-5)
    for R, M in ((ours.phi_x1, ours.phi_u1), (ours.phi_x2, ours.phi_u2)):
        assert achievability_residual(A3, B3, R, M) < 1e-7
    e1, e2 = ETA
    B1 = plant3.dense("B1")
    x_bound = e1 * row_sum_norm(ours.phi_x1, B1) + (e2 - e1) * row_sum_norm(ours.phi_x2, B1)
    assert ours.x_bound == pytest.approx(x_bound, rel=1e-9)
    for name in kwargs:
        assert getattr(ours, name.replace("max", "bound")) <= kwargs[name] * (1 + 1e-6)
        assert ours.objective_value > free.objective_value * (1 + 1e-3)  # the limit binds


def test_joint_synthesis_with_locality_matches_cvxpy(plant4):
    T, d = 6, 2
    locality = Locality(d=d, comm_speed=5.0)  # locality only
    ours = two_blend_sls(plant4, horizon=T, eta=ETA, noise_std=STD, locality=locality, x_max=1.3)
    C = (np.abs(A4) > 0).astype(int)
    sx = np.linalg.matrix_power(C, d - 1) > 0
    su = (np.eye(4) @ sx) > 0
    value, _ = joint_cvxpy(plant4, T, ETA, STD, x_max=1.3, masks=(sx, su))
    assert ours.objective_value == pytest.approx(value, rel=1e-5)
    for maps in (ours.phi_x1, ours.phi_x2, ours.phi_u1, ours.phi_u2):
        assert np.abs(maps[:, ~sx]).max() == 0.0
    assert ours.status == "optimal"


def test_blend_objective_is_bounded_by_the_localized_h2(plant4):
    # J^2 = sum_ij S_ij <G_i, G_j> >= lambda_min(S) (||G_1||^2 + ||G_2||^2) >= 2 lambda_min(S) * optimal H2
    locality = Locality(d=2, comm_speed=5.0)
    h2 = (SLS(horizon=6) + H2() + locality).solve(plant4).objective_value
    blend = two_blend_sls(plant4, horizon=6, eta=ETA, noise_std=STD, locality=locality)
    S = blend_covariance(STD, ETA)
    assert blend.objective_value**2 >= 2 * np.linalg.eigvalsh(S)[0] * h2 * (1 - 1e-6)
    # and no worse than using the plain H2 design for both parts
    assert blend.objective_value**2 <= S.sum() * h2 * (1 + 1e-6)


# -- the blended controller's simulation --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def blend3(plant3):
    free = two_blend_sls(plant3, horizon=5, eta=ETA, noise_std=STD)
    return two_blend_sls(plant3, horizon=5, eta=ETA, noise_std=STD, x_max=0.85 * free.x_bound)


def test_unsaturated_blend_is_the_superposition_of_the_two_closed_loops(plant3, blend3):
    rng = np.random.default_rng(3)
    w = rng.uniform(-0.99, 0.99, size=(30, 3))  # |w| < eta_2: nothing beyond the outer level
    run = simulate_two_blend(plant3, blend3, w)
    e1 = ETA[0]
    expected = np.zeros((31, 3))
    for t in range(1, 31):
        for k in range(1, blend3.horizon + 1):
            if t - k >= 0:
                small = sat(w[t - k], e1)
                expected[t] += blend3.phi_x1[k] @ small + blend3.phi_x2[k] @ (w[t - k] - small)
    np.testing.assert_allclose(run.x, expected, atol=1e-9)
    np.testing.assert_allclose(run.w_hat[1:], w, atol=1e-9)  # the estimate recovers the disturbance
    assert run.largest_state <= blend3.x_bound + 1e-9  # the saturation guarantee


def test_blend_simulation_matches_a_hand_written_loop(plant3, blend3):
    rng = np.random.default_rng(7)
    w = rng.uniform(-1.6, 1.6, size=(25, 3))
    for u_max, n_aw in ((math.inf, 0), (0.8, 0), (0.8, 3), (math.inf, 2)):
        run = simulate_two_blend(plant3, blend3, w, u_max=u_max, anti_windup_steps=n_aw)
        ref = blended_loop(A3, plant3.dense("B1"), B3, blend3, w, u_max=u_max, n_aw=n_aw)
        np.testing.assert_allclose(run.x, ref, rtol=1e-10, atol=1e-10)
        if math.isfinite(u_max):
            assert np.abs(run.u).max() <= u_max + 1e-12


def test_linear_case_is_the_sls_closed_loop(plant3):
    # eta_1 above every estimate: the blend is controller 1 alone, x = Phi_x1 w
    blend = two_blend_sls(plant3, horizon=5, eta=(10.0, 20.0), noise_std=1.0)
    w = np.random.default_rng(1).normal(size=(12, 3))
    run = simulate_two_blend(plant3, blend, w)
    expected = np.zeros((13, 3))
    for t in range(13):
        for k in range(1, min(t, blend.horizon) + 1):
            expected[t] += blend.phi_x1[k] @ w[t - k]
    np.testing.assert_allclose(run.x, expected, atol=1e-9)


# -- typed errors ------------------------------------------------------------------------------------------------
def test_bad_input_is_refused(plant3, blend3):
    with pytest.raises(InvalidTypeError):
        two_blend_sls("plant", horizon=3, eta=ETA, noise_std=STD)
    with pytest.raises(InvalidValueError):
        two_blend_sls(plant3, horizon=3, eta=(1.0, 0.5), noise_std=STD)
    with pytest.raises(DimensionError):
        two_blend_sls(plant3, horizon=3, eta=(0.1, 0.5, 1.0), noise_std=STD)
    with pytest.raises(InvalidValueError):
        two_blend_sls(plant3, horizon=3, eta=ETA, noise_std=-1.0)
    with pytest.raises(InvalidTypeError):
        two_blend_sls(plant3, horizon=3, eta=ETA, noise_std="big")
    with pytest.raises(InvalidValueError):
        two_blend_sls(plant3, horizon=3, eta=ETA, noise_std=STD, x_max=0.0)
    with pytest.raises(InvalidTypeError):
        two_blend_sls(plant3, horizon=3, eta=ETA, noise_std=STD, locality=3)
    with pytest.raises(InvalidTypeError):
        two_blend_sls(plant3, horizon=2.5, eta=ETA, noise_std=STD)
    with pytest.raises(InfeasibleError):  # Phi_x[1] = I: the state bound is at least eta_2
        two_blend_sls(plant3, horizon=3, eta=ETA, noise_std=STD, x_max=0.9)
    with pytest.raises(InvalidValueError):  # output feedback
        two_blend_sls(LTISystem.from_plant(A3, B3, C=np.eye(3)[:1]), horizon=3, eta=ETA, noise_std=STD)
    with pytest.raises(InvalidTypeError):
        simulate_two_blend(plant3, {"phi_x1": blend3.phi_x1}, np.zeros((4, 3)))
    with pytest.raises(DimensionError):
        simulate_two_blend(plant3, blend3, np.zeros((4, 2)))
    with pytest.raises(InvalidValueError):
        simulate_two_blend(plant3, blend3, np.full((4, 3), np.nan))
    with pytest.raises(InvalidValueError):
        simulate_two_blend(plant3, blend3, np.zeros((4, 3)), anti_windup_steps=-1)
    with pytest.raises(DimensionError):
        simulate_two_blend(LTISystem.from_plant(A4, np.eye(4)), blend3, np.zeros((4, 4)))


def test_result_is_immutable(blend3):
    assert isinstance(blend3, TwoBlendResult)
    with pytest.raises(ValueError):
        blend3.phi_x1[1, 0, 0] = 5.0
    with pytest.raises(AttributeError):
        blend3.objective_value = 0.0
    with pytest.raises(TypeError):
        blend3.info["status"] = "changed"


# -- the toolbox example -------------------------------------------------------------------------------------------
def test_toolbox_example_meets_its_guarantees():
    path = Path(__file__).resolve().parents[3] / "examples" / "toolbox_two_blend.py"
    spec = importlib.util.spec_from_file_location("toolbox_two_blend", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.run()["two_blend"]
    assert set(out) == {"localized_h2", "blend_objective", "largest_state"}
    # |w| <= eta_2 = 1 in the example: the state stays within x_max
    assert out["largest_state"] <= module.X_MAX + 1e-6
    # sigma_12, sigma_22 ~ 0 there: J^2 ~ E p1^2 ||G_1||^2 >= E p1^2 * (the optimal localized H2)
    s11 = blend_covariance(module.NOISE_STD, module.ETA)[0, 0]
    assert out["blend_objective"] ** 2 >= s11 * out["localized_h2"] * (1 - 1e-6)
