"""The Simulator against hand-written numpy loops and a Riccati reference."""

from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.linalg as la
from scipy.optimize import brentq

import slspy
from slspy.controllers import ControllerModel, StateSpaceController
from slspy.noise import FixedNoise, ImpulseNoise
from slspy.systems import chain


def paper_chain_matrix(n: int = 10) -> np.ndarray:
    """The paper's A written out by hand (0.4 at the ends, 0.3 inside, 0.1 off the diagonal)."""
    A = 0.3 * np.eye(n) + 0.1 * (np.eye(n, k=1) + np.eye(n, k=-1))
    A[0, 0] = A[-1, -1] = 0.4
    return A


def dare_gain(A, B, Q, R):
    P = la.solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A), P


def test_lqr_chain_impulse_matches_numpy_loop():
    n, T = 10, 30
    A, eye = paper_chain_matrix(n), np.eye(n)
    K, _ = dare_gain(A, eye, eye, eye)
    w = np.zeros((T, n))
    w[0, 5] = 10.0
    x = np.zeros((T, n))
    u = np.zeros((T, n))
    z = np.zeros((T, 2 * n))
    state = np.zeros(n)
    for t in range(T):
        x[t] = state
        u[t] = K @ state
        z[t] = np.concatenate([state, u[t]])
        state = A @ state + w[t] + u[t]

    system = chain()
    result = slspy.Simulator(
        system=system, controller=slspy.LQR().synthesize(system), noise=ImpulseNoise(n_w=10, index=5, magnitude=10),
        horizon=T,
    ).run()
    for name, ref in (("x", x), ("u", u), ("z", z), ("y", x), ("w", w)):
        np.testing.assert_allclose(getattr(result, name), ref, rtol=0, atol=1e-12, err_msg=name)


def test_lqr_impulse_cost_equals_riccati_value():
    # x[1] = 10 e_5 and z[0] = 0, so the infinite-horizon cost is x[1]' P x[1] = 100 P[5, 5]
    A, eye = paper_chain_matrix(), np.eye(10)
    _, P = dare_gain(A, eye, eye, eye)
    system = chain()
    result = slspy.Simulator(
        system=system, controller=slspy.LQR().synthesize(system), noise=ImpulseNoise(n_w=10, index=5, magnitude=10),
        horizon=200,
    ).run()
    assert result.cost() == pytest.approx(100.0 * P[5, 5], rel=1e-11)


def _output_feedback_plant(rng, d22_scale=0.5):
    n, m, p, nw = 4, 2, 3, 3
    return dict(
        A=0.5 * rng.standard_normal((n, n)) / np.sqrt(n),
        B1=rng.standard_normal((n, nw)),
        B2=rng.standard_normal((n, m)),
        C1=rng.standard_normal((2, n)),
        D11=rng.standard_normal((2, nw)),
        D12=rng.standard_normal((2, m)),
        C2=rng.standard_normal((p, n)),
        D21=rng.standard_normal((p, nw)),
        D22=d22_scale * rng.standard_normal((p, m)),
    )


def test_algebraic_loop_with_feedthrough_is_solved_exactly():
    rng = np.random.default_rng(7)
    M = _output_feedback_plant(rng)
    K = dict(A=0.3 * rng.standard_normal((3, 3)), B=rng.standard_normal((3, 3)), C=rng.standard_normal((2, 3)),
             D=0.7 * rng.standard_normal((2, 3)))
    T = 25
    w = rng.standard_normal((T, 3))

    x, xi = np.zeros(4), np.zeros(3)
    ref = {k: [] for k in "xyzu"}
    loop = np.linalg.inv(np.eye(2) - K["D"] @ M["D22"])
    for t in range(T):
        ut = loop @ (K["C"] @ xi + K["D"] @ (M["C2"] @ x + M["D21"] @ w[t]))
        yt = M["C2"] @ x + M["D21"] @ w[t] + M["D22"] @ ut
        assert np.allclose(ut, K["C"] @ xi + K["D"] @ yt)  # the loop closes
        zt = M["C1"] @ x + M["D11"] @ w[t] + M["D12"] @ ut
        for k, v in zip("xyzu", (x, yt, zt, ut)):
            ref[k].append(v)
        x = M["A"] @ x + M["B1"] @ w[t] + M["B2"] @ ut
        xi = K["A"] @ xi + K["B"] @ yt

    result = slspy.Simulator(
        system=slspy.LTISystem(**M), controller=StateSpaceController(**K), noise=FixedNoise(w), horizon=T
    ).run()
    for k in "xyzu":
        np.testing.assert_allclose(getattr(result, k), np.array(ref[k]), rtol=1e-10, atol=1e-12, err_msg=k)


class SaturatedGain(ControllerModel):
    """u = gain * tanh(y): nonlinear, no feedthrough declared (the simulator must iterate)."""

    def __init__(self, gain: float) -> None:
        self.gain = gain
        self.n_measurements = self.n_controls = 1

    def reset(self) -> None:
        pass

    def output(self, y):
        return self.gain * np.tanh(y)

    def update(self, y, u) -> None:
        pass


class LinearNoFeedthrough(ControllerModel):
    """u = gain * y, but without declaring the feedthrough."""

    def __init__(self, gain: float) -> None:
        self.gain = gain
        self.n_measurements = self.n_controls = 1

    def reset(self) -> None:
        pass

    def output(self, y):
        return self.gain * np.asarray(y)

    def update(self, y, u) -> None:
        pass


def test_nonlinear_loop_converges_to_the_fixed_point():
    a, b1, b2, c2, d21, d22 = 0.9, 1.0, 1.0, 1.0, 0.5, 0.8
    system = slspy.LTISystem(A=a, B1=b1, B2=b2, C1=1.0, C2=c2, D21=d21, D22=d22)
    T = 15
    w = np.random.default_rng(3).standard_normal((T, 1))
    x, xs, us = 0.0, [], []
    for t in range(T):
        y0 = c2 * x + d21 * w[t, 0]
        # contraction: |d/du 0.5 tanh(y0 + d22 u)| <= 0.4, so the root is unique in [-1, 1]
        ut = brentq(lambda v, y0=y0: v - 0.5 * np.tanh(y0 + d22 * v), -1.0, 1.0, xtol=1e-15, rtol=1e-15)
        xs.append(x)
        us.append(ut)
        x = a * x + b1 * w[t, 0] + b2 * ut
    result = slspy.Simulator(system=system, controller=SaturatedGain(0.5), noise=FixedNoise(w), horizon=T).run()
    np.testing.assert_allclose(result.u[:, 0], us, rtol=0, atol=1e-10)
    np.testing.assert_allclose(result.x[:, 0], xs, rtol=0, atol=1e-9)


def test_divergent_loop_raises_convergence_error_quickly():
    system = slspy.LTISystem(A=0.5, B1=1.0, B2=1.0, C1=1.0, C2=1.0, D21=1.0, D22=1.0)
    sim = slspy.Simulator(system=system, controller=LinearNoFeedthrough(2.0), noise=FixedNoise(np.ones((5, 1))),
                          horizon=5)
    start = time.perf_counter()
    with pytest.raises(slspy.ConvergenceError, match=r"algebraic loop .* did not converge at t=0"):
        sim.run()
    assert time.perf_counter() - start < 5.0


def test_ill_posed_linear_loop_is_detected():
    # K0 D22 = 1: (eye - K0 D22) is singular
    system = slspy.LTISystem(A=0.5, B1=1.0, B2=1.0, C1=1.0, C2=1.0, D21=1.0, D22=1.0)
    controller = slspy.StaticController([[1.0]])
    sim = slspy.Simulator(system=system, controller=controller, noise=FixedNoise(np.ones((3, 1))), horizon=3)
    with pytest.raises(slspy.ConvergenceError, match="singular"):
        sim.run()


def test_runs_are_independent():
    system = chain()
    sim = slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system),
                          noise=ImpulseNoise(n_w=10, index=5, magnitude=10), horizon=12)
    assert sim.run() == sim.run()


def test_diverging_algebraic_loop_is_an_error_not_an_overflow():
    # y = 0.5 x + w + 2 u and u = -3 y: the fixed-point map has gain 6, so it diverges fast.
    plant = slspy.LTISystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C2=[[1.0]], D21=[[1.0]], D22=[[2.0]])
    sim = slspy.Simulator(
        system=plant, controller=LinearNoFeedthrough(-3.0), noise=FixedNoise(np.ones((5, 1))), horizon=5
    )
    with pytest.raises(slspy.ConvergenceError, match="did not converge"):
        sim.run()


def test_controller_making_nan_from_a_finite_measurement_is_rejected():
    plant = chain(1)
    with pytest.raises(slspy.InvalidValueError, match="non-finite"):
        slspy.Simulator(system=plant, controller=LinearNoFeedthrough(float("nan")), horizon=3).run()


# -- x0: the initial state of a run ----------------------------------------------------


def _x0_loop(M, K, w, x0):
    """The output-feedback loop by hand: y = C2 x + D21 w + D22 u, u = Ck xi + Dk y, solved for u each step."""
    T = w.shape[0]
    n_u = M["B2"].shape[1]
    x, xi = np.array(x0, dtype=float), np.zeros(K["A"].shape[0])
    xs, us, zs, ys = [], [], [], []
    for t in range(T):
        # u = Ck xi + Dk (C2 x + D21 w + D22 u)  =>  (I - Dk D22) u = Ck xi + Dk (C2 x + D21 w)
        u = np.linalg.solve(np.eye(n_u) - K["D"] @ M["D22"], K["C"] @ xi + K["D"] @ (M["C2"] @ x + M["D21"] @ w[t]))
        y = M["C2"] @ x + M["D21"] @ w[t] + M["D22"] @ u
        xs.append(x), us.append(u), ys.append(y), zs.append(M["C1"] @ x + M["D11"] @ w[t] + M["D12"] @ u)
        x, xi = M["A"] @ x + M["B1"] @ w[t] + M["B2"] @ u, K["A"] @ xi + K["B"] @ y
    return np.array(xs), np.array(ys), np.array(zs), np.array(us)


def test_x0_overrides_the_plant_initial_state_without_changing_the_plant():
    rng = np.random.default_rng(11)
    M = _output_feedback_plant(rng)
    K = dict(A=0.3 * rng.standard_normal((3, 3)), B=rng.standard_normal((3, 3)), C=rng.standard_normal((2, 3)),
             D=0.4 * rng.standard_normal((2, 3)))
    own_x0 = rng.standard_normal(4)
    plant = slspy.LTISystem(**M, x0=own_x0, state_feedback=False)
    x0 = rng.standard_normal(4)
    w = rng.standard_normal((25, 3))
    sim = slspy.Simulator(system=plant, controller=StateSpaceController(**K), noise=FixedNoise(w), horizon=25, x0=x0)
    before = plant.state
    result = sim.run()
    for name, ref in zip("xyzu", _x0_loop(M, K, w, x0)):
        np.testing.assert_allclose(getattr(result, name), ref, rtol=1e-12, atol=1e-12, err_msg=name)
    # the plant is untouched: its x0, its current state, and a run without x0 starts from its own x0
    np.testing.assert_array_equal(plant.x0, own_x0)
    np.testing.assert_array_equal(plant.state, before)
    assert sim.system is plant
    again = slspy.Simulator(system=plant, controller=StateSpaceController(**K), noise=FixedNoise(w), horizon=25).run()
    for name, ref in zip("xyzu", _x0_loop(M, K, w, own_x0)):
        np.testing.assert_allclose(getattr(again, name), ref, rtol=1e-12, atol=1e-12, err_msg=name)
    # runs are independent: a second run of the x0 simulator repeats the first
    np.testing.assert_array_equal(sim.run().x, result.x)


def test_x0_accepts_a_column_and_keeps_a_copy():
    plant = slspy.LTISystem(A=[[0.5, 0.0], [0.0, 0.25]], B1=np.eye(2), B2=np.eye(2), C1=np.eye(2))
    x0 = np.array([[1.0], [2.0]])
    sim = slspy.Simulator(system=plant, horizon=3, x0=x0)
    x0[0, 0] = 100.0  # changing the caller's array afterwards does not change the runs
    np.testing.assert_allclose(sim.run().x, [[1.0, 2.0], [0.5, 0.5], [0.25, 0.125]], rtol=0, atol=0)


@pytest.mark.parametrize(
    ("x0", "error"),
    [
        ([1.0, 2.0, 3.0], slspy.DimensionError),
        ([[1.0, 2.0], [3.0, 4.0]], slspy.DimensionError),
        ([[1.0, 2.0], [3.0]], slspy.DimensionError),
        ([1.0, float("nan")], slspy.InvalidValueError),
        ([1.0, float("inf")], slspy.InvalidValueError),
        ("12", slspy.InvalidTypeError),
        (True, slspy.InvalidTypeError),
        ([1j, 0.0], slspy.InvalidTypeError),
        ([None, 1.0], slspy.InvalidTypeError),
    ],
)
def test_bad_x0_is_a_typed_error(x0, error):
    plant = slspy.LTISystem(A=0.5 * np.eye(2), B1=np.eye(2), B2=np.eye(2), C1=np.eye(2))
    with pytest.raises(error, match="x0"):
        slspy.Simulator(system=plant, horizon=3, x0=x0)
    np.testing.assert_array_equal(plant.x0, [0.0, 0.0])


def test_x0_needs_a_system_that_can_copy_itself():
    fir = slspy.LTIFIRSystem.from_lti(slspy.LTISystem(A=[[0.0]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]]), taps=5)
    with pytest.raises(slspy.NotSupportedError, match="reset"):
        slspy.Simulator(system=fir, horizon=3, x0=np.zeros(fir.n_states))
