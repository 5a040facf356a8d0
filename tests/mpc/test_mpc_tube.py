"""The structured robust MPC engine (slspy.mpc.tube): certified steps against a plain cvxpy SOCP written here.

The reference is the robust problem of docs/mpc.md from the math (disturbance-feedback tubes, every row tightened by
the support function of its tubes summed over the disturbance times, a terminal set tightened the same way), solved
by Clarabel at tight tolerances; the engine's own certificates (tubes, backoffs, residual) are recomputed here.
"""

from __future__ import annotations

import numpy as np
import pytest
from mpc_reference import robust_tube_reference

import slspy
from slspy.mpc import SLSMPC, EllipsoidalDisturbance, LinearConstraint, PolytopicDisturbance, TerminalSet
from slspy.mpc.plants import mass_spring_chain
from slspy.mpc.tube import TubeEngine

UNSTABLE = (np.array([[1.2, 0.3], [0.0, 1.05]]), np.array([[0.0], [0.5]]))
RANDOM4 = (np.random.default_rng(3).normal(size=(4, 4)) * 0.45, np.random.default_rng(4).normal(size=(4, 2)))


def _socp(A, B, T, x0, xb, ub, E, *, box, F=None, f=None):
    """min sum ||z||^2 + ||v||^2 over nominal z, v and tubes Phi^{k,j} (Phi^{j,j} = E): rows tightened by the
    support function of each tube (2-norm for the ellipsoid w = E e, ||e|| <= 1; l1 of d_i |.| for the box)."""
    import cvxpy as cp

    support = (lambda M: cp.sum(cp.abs(M), axis=1)) if box else (lambda M: cp.norm(M, 2, axis=1))
    prob, _, v = robust_tube_reference(A, B, T, x0, xb, ub, E, support, F=F, f=f)
    return prob, v


def _engine(A, B, T, xb, ub, E, *, box=False, F=None, f=None):
    n, m = B.shape
    return TubeEngine(A, B, np.eye(n), np.eye(m), horizon=T, Hx=np.vstack([np.eye(n), -np.eye(n)]),
                      hx=np.full(2 * n, xb), Hu=np.vstack([np.eye(m), -np.eye(m)]), hu=np.full(2 * m, ub), E=E,
                      F=F, f=f, separable=box)


def _check_certificate(engine, sol, A, B, xb, ub, E, *, box, F=None, f=None):
    """The returned tubes are tubes, their backoffs are the support functions, and the nominal trajectory meets
    every row tightened by them (robust feasibility), all recomputed here from the tubes."""
    T, n = engine.T, A.shape[0]
    Phi, Psi = engine._tubes.Phi, engine._tubes.Psi
    nb = E.shape[1] if box else 1
    blocks = [E[:, [b]] for b in range(E.shape[1])] if box else [E]
    norm = (lambda M: np.abs(M).sum(axis=-1)) if box else (lambda M: np.linalg.norm(M, axis=-1))
    for t in range((T - 1) * nb):
        j = t // nb + 1
        np.testing.assert_array_equal(Phi[j, t], blocks[t % nb])
        for k in range(j, T - 1):
            np.testing.assert_allclose(Phi[k + 1, t], A @ Phi[k, t] + B @ Psi[k, t], atol=1e-12)
    H = np.vstack([np.eye(n), -np.eye(n)])
    m = B.shape[1]
    G = np.vstack([np.eye(m), -np.eye(m)])
    for k in range(1, T):
        back = sum(norm(H @ Phi[k, t]) for t in range(k * nb))
        np.testing.assert_allclose(sol.backoff_x[k, :2 * n], back, atol=1e-12)
        assert np.all(H @ sol.x_pred[k] + back <= xb + 1e-9)
    for k in range(1, T - 1):
        back = sum(norm(G @ Psi[k, t]) for t in range(k * nb))
        assert np.all(G @ sol.u_pred[k] + back <= ub + 1e-9)
    assert np.all(G @ sol.u_pred[0] <= ub + 1e-9)
    if F is not None:
        back = sum(norm(F @ Phi[T - 1, t]) for t in range((T - 1) * nb))
        assert np.all(F @ sol.x_pred[T - 1] + back <= f + 1e-9)


CASES = {
    # name: plant, horizon, state bound, input bound, the set's scale
    "unstable": (UNSTABLE, 6, 1.0, 1.0, 0.05),
    "random4": (RANDOM4, 5, 1.0, 1.0, 0.1),
}


@pytest.mark.parametrize("box", [False, True], ids=["ellipsoid", "box"])
@pytest.mark.parametrize("name", sorted(CASES))
def test_certified_steps_equal_the_socp_and_are_robustly_feasible(name, box):
    """Every step the engine certifies equals the SOCP (objective 1e-6, inputs 1e-5), within 20 iterations, with
    the residual it reports at most its tolerance; its tubes and backoffs are checked from the definitions."""
    (A, B), T, xb, ub, scale = CASES[name]
    n = A.shape[0]
    E = scale * np.eye(n)
    engine = _engine(A, B, T, xb, ub, E, box=box)
    rng = np.random.default_rng(1)
    certified = 0
    for _ in range(6):
        x0 = rng.uniform(-0.8, 0.8, n)
        prob, v_ref = _socp(A, B, T, x0, xb, ub, E, box=box)
        if prob.status != "optimal":
            continue
        sol = engine.solve(x0)
        if sol is None:  # not certified: the solve path answers by the conic path (tested in test_mpc_paths.py)
            continue
        certified += 1
        assert sol.status == "optimal" and sol.iterations <= 20 and sol.residual <= engine.tol
        assert sol.history and sol.history[-1][0] <= engine.tol
        value = float(np.sum(sol.x_pred ** 2) + np.sum(sol.u_pred ** 2))
        assert abs(value - prob.value) <= 1e-6 * (1.0 + prob.value)
        np.testing.assert_allclose(sol.u_pred, v_ref, atol=1e-5)
        _check_certificate(engine, sol, A, B, xb, ub, E, box=box)
    assert certified >= 3


def test_a_binding_step_is_certified_and_equals_the_socp():
    """random4 from this state: the robust optimum costs more than the nominal one (a row binds) and the engine
    certifies it without the conic path."""
    A, B = RANDOM4
    n = A.shape[0]
    E = 0.1 * np.eye(n)
    T = 6
    mpc = SLSMPC(slspy.LTISystem(A=A, B2=B), horizon=T, disturbance=EllipsoidalDisturbance(E),
                 state_constraints=[LinearConstraint(np.eye(n), lower=-1.0, upper=1.0)],
                 input_constraints=[LinearConstraint(np.eye(2), lower=-1.0, upper=1.0)])
    nominal = SLSMPC(slspy.LTISystem(A=A, B2=B), horizon=T,
                     state_constraints=[LinearConstraint(np.eye(n), lower=-1.0, upper=1.0)],
                     input_constraints=[LinearConstraint(np.eye(2), lower=-1.0, upper=1.0)])
    rng = np.random.default_rng(0)
    for _ in range(10):
        x0 = rng.uniform(-1, 1, n) * rng.uniform(0.5, 1.0)
        prob, v_ref = _socp(A, B, T, x0, 1.0, 1.0, E, box=False)
        if prob.status != "optimal":
            continue
        res = mpc.solve(x0)
        if prob.value > nominal.solve(x0).objective_value * (1 + 1e-6):
            break
    else:
        pytest.fail("no binding state among the draws")
    assert res.method == "tube-riccati" and res.iterations <= 20
    assert abs(res.objective_value - prob.value) <= 1e-6 * (1.0 + prob.value)
    np.testing.assert_allclose(res.u_pred, v_ref, atol=1e-5)


@pytest.mark.parametrize("box", [False, True], ids=["ellipsoid", "box"])
def test_steps_with_a_robust_terminal_set_equal_the_socp(box):
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    d = np.array([0.01, 0.02])
    E = np.diag(d) if box else np.array([[0.02, 0.0], [0.01, 0.03]])
    box_x = [LinearConstraint(np.eye(2), lower=-1.0, upper=1.0)]
    box_u = [LinearConstraint(np.eye(1), lower=-1.0, upper=1.0)]
    dist = PolytopicDisturbance(np.eye(2), lower=-d, upper=d) if box else EllipsoidalDisturbance(E)
    ts = TerminalSet.maximal(A, B, state_constraints=box_x, input_constraints=box_u, disturbance=dist)
    T = 6
    engine = _engine(A, B, T, 1.0, 1.0, E, box=box, F=np.asarray(ts.F), f=np.asarray(ts.f))
    certified = 0
    for x0 in ([0.7, -0.2], [0.2, 0.3], [-0.5, 0.1]):
        x0 = np.array(x0)
        prob, v_ref = _socp(A, B, T, x0, 1.0, 1.0, E, box=box, F=np.asarray(ts.F), f=np.asarray(ts.f))
        assert prob.status == "optimal"
        sol = engine.solve(x0)
        if sol is None:
            continue
        certified += 1
        value = float(np.sum(sol.x_pred ** 2) + np.sum(sol.u_pred ** 2))
        assert abs(value - prob.value) <= 1e-6 * (1.0 + prob.value) and sol.iterations <= 20
        np.testing.assert_allclose(sol.u_pred, v_ref, atol=1e-5)
        _check_certificate(engine, sol, A, B, 1.0, 1.0, E, box=box, F=np.asarray(ts.F), f=np.asarray(ts.f))
    assert certified >= 2


def test_the_warm_start_reuses_the_tubes_and_their_backoffs():
    """A repeated step starts from the last step's tubes: nothing left to iterate, the same answer; an easy
    step costs one QP (no tube update)."""
    plant = mass_spring_chain(3)
    A, B = np.asarray(plant.A), np.asarray(plant.B2)
    E = 0.1 * np.eye(6)
    engine = _engine(A, B, 8, 4.0, 4.0, E)
    x0 = np.tile([2.5, 0.0], 3)
    first = engine.solve(x0)
    again = engine.solve(x0)
    assert first is not None and again is not None and again.iterations == 0
    np.testing.assert_allclose(again.u_pred, first.u_pred, atol=1e-12)
    prob, v_ref = _socp(A, B, 8, x0, 4.0, 4.0, E, box=False)
    np.testing.assert_allclose(again.u_pred, v_ref, atol=1e-5)
