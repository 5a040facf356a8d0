"""SLS-MPC's solve paths: the nominal dense QP (DAQP), the ellipsoidal disturbance on the conic path, plan().

References are written here from the math: the trajectory QP and the robust problem with one 2-norm per
disturbance time (plain cvxpy + Clarabel at tight tolerances), and brute-force closed loops.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.sparse as sp
from mpc_reference import reference, robust_tube_reference

import slspy
from slspy.exceptions import (
    DimensionError,
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
    NotSupportedError,
    ResourceLimitError,
)
from slspy.mpc import (
    SLSMPC,
    EllipsoidalDisturbance,
    LinearConstraint,
    LocallyBoundedDisturbance,
    PolytopicDisturbance,
    TerminalSet,
)
from slspy.mpc.plants import mass_spring_chain, pendulum_chain


def _msd_chain(masses):
    plant = mass_spring_chain(masses)
    return np.asarray(plant.A), np.asarray(plant.B2)


def test_the_mass_spring_chain_is_the_zero_order_hold_of_its_physics():
    """Two masses by hand: forces -k p1 - c v1 (ground) + k (p2 - p1) + c (v2 - v1) and k (p1 - p2) + c (v1 - v2)."""
    k, c = 10.0, 2.0
    Ac = np.array([[0, 1, 0, 0], [-2 * k, -2 * c, k, c], [0, 0, 0, 1], [k, c, -k, -c]], dtype=float)
    Bc = np.array([[0, 0], [1, 0], [0, 0], [0, 1]], dtype=float)
    dt = 0.1
    A_ref = sla.expm(Ac * dt)
    B_ref = sum(sla.expm(Ac * s) @ Bc for s in np.linspace(0, dt, 2001)[:-1] + dt / 4000) * dt / 2000  # midpoints
    plant = mass_spring_chain(2)
    np.testing.assert_allclose(plant.A, A_ref, atol=1e-14)
    np.testing.assert_allclose(plant.B2, B_ref, atol=1e-8)
    assert plant.dt == 0.1 and plant.n_inputs == 2


PLANTS = {
    "msd3": _msd_chain(3),
    "unstable": (np.array([[1.2, 0.3], [0.0, 1.05]]), np.array([[0.0], [0.5]])),
    "double_integrator": (np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])),
    "random4": (np.random.default_rng(3).normal(size=(4, 4)) * 0.45, np.random.default_rng(4).normal(size=(4, 2))),
}


def _trajectory_qp(A, B, T, x0, xb, ub, F=None, f=None):
    """min sum ||x(k)||^2 + sum ||u(k)||^2 over the plant's trajectories, |x(k)| <= xb (k >= 1), |u| <= ub."""
    import cvxpy as cp

    n, m = B.shape
    x, u = cp.Variable((T, n)), cp.Variable((T - 1, m))
    cons = [x[0] == x0] + [x[k + 1] == A @ x[k] + B @ u[k] for k in range(T - 1)]
    cons += [cp.abs(x[1:]) <= xb, cp.abs(u) <= ub]
    if F is not None:
        cons.append(F @ x[T - 1] <= f)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum_squares(u)), cons)
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    return prob, x.value, u.value


def _robust_reference(A, B, T, x0, xb, ub, E, support):
    """The robust problem of docs/mpc.md in plain cvxpy (:func:`mpc_reference.robust_tube_reference`)."""
    return robust_tube_reference(A, B, T, x0, xb, ub, E, support)


def _robust_ellipsoid(A, B, T, x0, xb, ub, E):
    """||e(t)|| <= 1, w = E e: one 2-norm per disturbance time."""
    import cvxpy as cp

    return _robust_reference(A, B, T, x0, xb, ub, E, lambda M: cp.norm(M, 2, axis=1))


def _robust_box(A, B, T, x0, xb, ub, d):
    """|w_i(t)| <= d_i: the support function is an l1 norm, sum_i d_i |(H_r Phi)_i|."""
    import cvxpy as cp

    return _robust_reference(A, B, T, x0, xb, ub, np.diag(d), lambda M: cp.sum(cp.abs(M), axis=1))


def _against_the_reference(mpc, reference, nominal, n, *, seed, draws):
    """Random states until two steps bind: each solved step equals the reference (objective 1e-6, inputs 1e-5),
    costs at least the nominal step, and an infeasible reference is an InfeasibleError. Returns the binding count."""
    rng = np.random.default_rng(seed)
    binding = solved = 0
    for _ in range(draws):
        x0 = rng.uniform(0.3, 1.0) * np.where(rng.random(n) < 0.5, -1.0, 1.0) * rng.uniform(0.5, 1.0, n)
        prob, _, v_ref = reference(x0)
        if prob.status == "infeasible":
            with pytest.raises(InfeasibleError):
                mpc.solve(x0)
            continue
        assert prob.status == "optimal"
        res = mpc.solve(x0)
        solved += 1
        assert abs(res.objective_value - prob.value) <= 1e-6 * (1.0 + prob.value)
        np.testing.assert_allclose(res.u_pred, v_ref, atol=1e-5)
        lower = nominal.solve(x0).objective_value
        assert res.objective_value >= lower - 1e-9
        binding += res.objective_value > lower * (1 + 1e-6)
        if binding >= 2 and solved >= 3:
            break
    return binding


def _mpc(A, B, T, xb, ub, **kw):
    n, m = B.shape
    return SLSMPC(slspy.LTISystem(A=A, B2=B), horizon=T,
                  state_constraints=[LinearConstraint(np.eye(n), lower=-xb, upper=xb)],
                  input_constraints=[LinearConstraint(np.eye(m), lower=-ub, upper=ub)], **kw)


# -- the nominal QP path ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", sorted(PLANTS))
def test_the_qp_path_equals_the_trajectory_qp(name):
    A, B = PLANTS[name]
    n = A.shape[0]
    T, xb, ub = 8, 2.0, 1.0
    mpc = _mpc(A, B, T, xb, ub)
    assert mpc.path == "qp"
    rng = np.random.default_rng(0)
    solved = 0
    for _ in range(4):
        x0 = rng.uniform(-1.0, 1.0, n)
        prob, x_ref, u_ref = _trajectory_qp(A, B, T, x0, xb, ub)
        if prob.status == "infeasible":
            with pytest.raises(InfeasibleError):
                mpc.solve(x0)
            continue
        assert prob.status == "optimal"
        res = mpc.solve(x0)
        solved += 1
        assert res.method == "qp" and res.status == "optimal"
        assert abs(res.objective_value - prob.value) <= 1e-7 * (1.0 + prob.value)
        np.testing.assert_allclose(res.u_pred, u_ref, atol=1e-5)
        np.testing.assert_allclose(res.x_pred, x_ref, atol=1e-5)
        assert np.all(np.abs(res.x_pred[1:]) <= xb + 1e-8) and np.all(np.abs(res.u_pred) <= ub + 1e-8)
    assert solved >= 2


def test_the_qp_path_with_a_terminal_set_equals_the_trajectory_qp_and_the_conic_path():
    A, B = PLANTS["double_integrator"]
    T, xb, ub = 6, 1.0, 1.0
    box_x = [LinearConstraint(np.eye(2), lower=-xb, upper=xb)]
    box_u = [LinearConstraint(np.eye(1), lower=-ub, upper=ub)]
    ts = TerminalSet.maximal(A, B, state_constraints=box_x, input_constraints=box_u)
    x0 = np.array([0.8, -0.3])
    prob, _, u_ref = _trajectory_qp(A, B, T, x0, xb, ub, F=ts.F, f=ts.f)
    qp = _mpc(A, B, T, xb, ub, terminal_set=ts)
    conic = _mpc(A, B, T, xb, ub, terminal_set=ts, method="centralized")
    a, b = qp.solve(x0), conic.solve(x0)
    assert qp.path == "qp" and abs(a.objective_value - prob.value) <= 1e-7 * prob.value
    assert abs(a.objective_value - b.objective_value) <= 1e-6 * b.objective_value
    np.testing.assert_allclose(a.u_pred, u_ref, atol=1e-5)
    assert ts.contains(a.x_pred[-1], tol=1e-8)


def test_the_qp_path_in_closed_loop_equals_a_brute_force_loop_of_the_reference():
    """A 30-step closed loop of the QP controller in the Simulator, against re-solving the reference each step."""
    A, B = PLANTS["msd3"]
    n = A.shape[0]
    T, xb, ub = 10, 4.0, 4.0
    mpc = _mpc(A, B, T, xb, ub)
    x0 = np.tile([2.5, 0.0], 3)
    plant = slspy.LTISystem(A=A, B2=B, x0=x0)
    history = slspy.Simulator(system=plant, controller=mpc.controller(), horizon=30).run()
    x = x0.copy()
    for t in range(30):
        np.testing.assert_allclose(history.x[t], x, atol=1e-6)
        _, _, u_ref = _trajectory_qp(A, B, T, x, xb, ub)
        np.testing.assert_allclose(history.u[t], u_ref[0], atol=1e-5)
        x = A @ x + B @ u_ref[0]
    assert np.all(np.abs(history.u) <= ub + 1e-8) and n == 6


def test_an_infeasible_qp_step_raises_infeasible_error_naming_the_state():
    A, B = PLANTS["unstable"]
    mpc = _mpc(A, B, 5, 1.0, 0.01)
    with pytest.raises(InfeasibleError, match="infeasible"):
        mpc.solve([0.9, 0.9])
    assert mpc.solve([0.0, 0.0]).objective_value == 0.0  # the engine recovers from an infeasible step


def test_plan_explains_the_choice_and_method_names_a_path():
    A, B = PLANTS["double_integrator"]
    mpc = _mpc(A, B, 5, 1.0, 1.0)
    rows = mpc.plan()
    assert [r.path for r in rows] == ["qp", "tube-riccati", "centralized", "admm"]
    assert [r.chosen for r in rows] == [True, False, False, False]
    assert "DLMPC needs a locality" in rows[3].reason and "*qp" in repr(rows)
    robust = _mpc(A, B, 5, 1.0, 1.0, disturbance=EllipsoidalDisturbance(0.01, n_states=2))
    assert robust.path == "tube-riccati" and "not a QP" in robust.plan()[0].reason
    assert _mpc(A, B, 5, 1.0, 1.0, disturbance=EllipsoidalDisturbance(0.01, n_states=2), soft_constraints=True).path \
        == "centralized"
    assert _mpc(A, B, 5, 1.0, 1.0, method="centralized").path == "centralized"
    assert _mpc(A, B, 5, 1.0, 1.0, solver_options={"max_iter": 50}).path == "centralized"
    with pytest.raises(NotSupportedError, match="robust problems are not a QP"):
        _mpc(A, B, 5, 1.0, 1.0, method="qp", disturbance=EllipsoidalDisturbance(0.01, n_states=2))
    with pytest.raises(InvalidValueError, match="solver_options"):
        _mpc(A, B, 5, 1.0, 1.0, method="qp", solver_options={"max_iter": 50})


# -- the ellipsoidal disturbance ----------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["tube-riccati", "centralized"])
@pytest.mark.parametrize("name", ["double_integrator", "random4", "unstable"])
def test_the_ellipsoidal_tightening_equals_the_robust_problem_written_here(name, method):
    A, B = PLANTS[name]
    n = A.shape[0]
    T, xb, ub = 5, 1.0, 1.0
    E = 0.1 * np.eye(n)[:, : max(1, n - 1)]  # rectangular (and singular): one direction undisturbed
    mpc = _mpc(A, B, T, xb, ub, disturbance=EllipsoidalDisturbance(E), method=method)
    binding = _against_the_reference(mpc, lambda x0: _robust_ellipsoid(A, B, T, x0, xb, ub, E),
                                     _mpc(A, B, T, xb, ub), n, seed=5, draws=12)
    assert binding >= 1  # the tightening changes the answer somewhere


def test_auto_takes_the_riccati_tube_engine_and_it_certifies_easy_steps_itself():
    """The fast-SLS plant with x(0) in [-1, 1]^n (the paper's samples): every step certified by the engine."""
    A, B = _msd_chain(4)
    n = A.shape[0]
    E = 0.1 * np.eye(n)
    mpc = _mpc(A, B, 8, 4.0, 4.0, disturbance=EllipsoidalDisturbance(E))
    assert mpc.path == "tube-riccati" and [r.chosen for r in mpc.plan()] == [False, True, False, False]
    rng = np.random.default_rng(2)
    for _ in range(3):
        x0 = rng.uniform(-1.0, 1.0, n)
        res = mpc.solve(x0)
        assert res.method == "tube-riccati" and res.status == "optimal"
        prob, _, v_ref = _robust_ellipsoid(A, B, 8, x0, 4.0, 4.0, E)
        assert abs(res.objective_value - prob.value) <= 1e-6 * (1.0 + prob.value)
        np.testing.assert_allclose(res.u_pred, v_ref, atol=1e-5)


def test_a_step_the_tube_engine_cannot_certify_is_answered_by_the_conic_path():
    """Near the edge of feasibility the iteration is slow; the step falls back and still equals the reference."""
    A, B = _msd_chain(3)
    n = A.shape[0]
    E = 0.1 * np.eye(n)
    mpc = _mpc(A, B, 6, 4.0, 4.0, disturbance=EllipsoidalDisturbance(E))
    x0 = np.tile([2.9, 0.0], 3)
    prob, _, v_ref = _robust_ellipsoid(A, B, 6, x0, 4.0, 4.0, E)
    res = mpc.solve(x0)
    assert res.method in ("tube-riccati", "centralized")
    assert abs(res.objective_value - prob.value) <= 1e-6 * (1.0 + prob.value)
    np.testing.assert_allclose(res.u_pred, v_ref, atol=1e-4)


def test_an_ellipsoidal_closed_loop_on_the_boundary_never_violates_a_constraint():
    """200 steps with disturbances drawn on the ellipsoid's boundary (the worst case of each direction)."""
    A, B = PLANTS["double_integrator"]
    E = np.array([[0.02, 0.0], [0.01, 0.03]])
    xb, ub = 1.0, 1.0
    box_x = [LinearConstraint(np.eye(2), lower=-xb, upper=xb)]
    box_u = [LinearConstraint(np.eye(1), lower=-ub, upper=ub)]
    dist = EllipsoidalDisturbance(E)
    ts = TerminalSet.maximal(A, B, state_constraints=box_x, input_constraints=box_u, disturbance=dist)
    mpc = SLSMPC(slspy.LTISystem(A=A, B2=B), horizon=6, state_constraints=box_x, input_constraints=box_u,
                 disturbance=dist, terminal_set=ts)
    rng = np.random.default_rng(7)
    x = np.array([0.7, -0.2])
    for _ in range(200):
        u = mpc.solve(x).u  # every step feasible (the terminal set is robustly invariant)
        assert np.all(np.abs(u) <= ub + 1e-7)
        e = rng.normal(size=2)
        x = A @ x + B @ u + E @ (e / np.linalg.norm(e))
        assert np.all(np.abs(x) <= xb + 1e-7)


def test_bad_ellipsoids_are_refused_when_made():
    with pytest.raises(InvalidValueError):
        EllipsoidalDisturbance([[np.nan, 0.0], [0.0, 1.0]])
    with pytest.raises(InvalidValueError):
        EllipsoidalDisturbance([[np.inf]])
    with pytest.raises(DimensionError):
        EllipsoidalDisturbance(np.zeros((2, 0)))
    with pytest.raises(InvalidTypeError):
        EllipsoidalDisturbance("0.1")
    with pytest.raises(InvalidTypeError):
        EllipsoidalDisturbance(0.1, n_states=1.5)
    with pytest.raises(InvalidValueError):
        EllipsoidalDisturbance(np.eye(2), n_states=2)
    A, B = PLANTS["double_integrator"]
    with pytest.raises(DimensionError, match="E must have shape"):
        _mpc(A, B, 5, 1.0, 1.0, disturbance=EllipsoidalDisturbance(0.1, n_states=3))
    with pytest.raises(NotSupportedError, match="ellipsoidal"):
        _mpc(A, B, 5, 1.0, 1.0, disturbance=EllipsoidalDisturbance(0.1, n_states=2), locality=1)
    d = EllipsoidalDisturbance(np.array([[3.0, 0.0], [0.0, 4.0]]))
    np.testing.assert_allclose(d.support([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]), [3.0, 4.0, 5.0])


def test_an_mpc_controller_with_an_ellipsoid_saves_and_loads(tmp_path):
    A, B = PLANTS["double_integrator"]
    mpc = _mpc(A, B, 5, 1.0, 1.0, disturbance=EllipsoidalDisturbance([[0.02], [0.01]]))
    controller = mpc.controller()
    controller.save(tmp_path / "ctrl")
    loaded = slspy.persistence.load(tmp_path / "ctrl.npz")
    x = np.array([0.5, -0.1])
    np.testing.assert_array_equal(loaded.mpc.disturbance.E, mpc.disturbance.E)
    assert loaded.mpc.path == mpc.path
    np.testing.assert_allclose(loaded.mpc.solve(x).u, mpc.solve(x).u, rtol=0, atol=1e-12)



@pytest.mark.parametrize("name", ["unstable", "random4"])
def test_a_symmetric_box_is_solved_by_the_tube_engine_and_equals_the_l1_tightening(name):
    from slspy.mpc import PolytopicDisturbance

    A, B = PLANTS[name]
    n = A.shape[0]
    T, xb, ub = 5, 1.0, 1.0
    d = np.linspace(0.05, 0.1, n)
    mpc = _mpc(A, B, T, xb, ub, disturbance=PolytopicDisturbance(np.eye(n), lower=-d, upper=d))
    assert mpc.path == "tube-riccati"
    binding = _against_the_reference(mpc, lambda x0: _robust_box(A, B, T, x0, xb, ub, d), _mpc(A, B, T, xb, ub), n,
                                     seed=11, draws=24)
    assert binding >= 1
    # an asymmetric box or a coupled polytope goes to the conic path
    assert _mpc(A, B, T, xb, ub, disturbance=PolytopicDisturbance(np.eye(n), lower=-d, upper=2 * d)).path \
        == "centralized"


def test_a_box_closed_loop_at_the_vertices_never_violates_a_constraint():
    """200 steps with disturbances at random vertices of the box, a robust terminal set: every step feasible."""
    from slspy.mpc import PolytopicDisturbance

    A, B = PLANTS["double_integrator"]
    d = np.array([0.01, 0.02])
    xb, ub = 1.0, 1.0
    box_x = [LinearConstraint(np.eye(2), lower=-xb, upper=xb)]
    box_u = [LinearConstraint(np.eye(1), lower=-ub, upper=ub)]
    dist = PolytopicDisturbance(np.eye(2), lower=-d, upper=d)
    ts = TerminalSet.maximal(A, B, state_constraints=box_x, input_constraints=box_u, disturbance=dist)
    mpc = SLSMPC(slspy.LTISystem(A=A, B2=B), horizon=6, state_constraints=box_x, input_constraints=box_u,
                 disturbance=dist, terminal_set=ts)
    assert mpc.path == "tube-riccati"
    rng = np.random.default_rng(3)
    x = np.array([0.6, 0.3])
    for _ in range(200):
        u = mpc.solve(x).u
        assert np.all(np.abs(u) <= ub + 1e-7)
        x = A @ x + B @ u + d * np.where(rng.random(2) < 0.5, -1.0, 1.0)
        assert np.all(np.abs(x) <= xb + 1e-7)


# -- sizes, memory and solver fallbacks --------------------------------------------------------------------------------


TWO = dict(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])


def _two(**kw):
    return SLSMPC(slspy.LTISystem(**TWO), horizon=kw.pop("horizon", 5), **kw)


def _box(n, bound):
    return [LinearConstraint(np.eye(n), lower=-bound, upper=bound)]


def _lb_mpc(n_pendula, K):
    plant = pendulum_chain(n_pendula, sparse=False)
    n, m = plant.B2.shape
    return SLSMPC(plant, horizon=4, locality=2, disturbance=LocallyBoundedDisturbance(sigma=0.01),
                  state_constraints=[LinearConstraint(K, lower=-1.5, upper=1.5)],
                  input_constraints=[LinearConstraint(np.eye(m), lower=-3, upper=3)]), plant


def test_locally_bounded_large_problem_is_compiled_without_dpp(monkeypatch):
    """Above 100 states the locally bounded problem re-compiles each step: with x(0) as a cvxpy Parameter, cvxpy's
    parametrized data for second-order cones grow as variables x states (970 MB instead of 260 MB at 400 states,
    21 GB at 2000). Forced on a small example, the re-compiled steps equal the DPP ones."""
    import slspy.mpc.centralized.limits as centralized  # the size thresholds and interval test read at call time

    x0s = [np.full(8, 0.3), np.array([0.4, -0.2, 0.1, 0.3, -0.5, 0.2, 0.3, -0.1])]
    fast, _ = _lb_mpc(4, np.eye(8))
    want = [fast.solve(x) for x in x0s]
    monkeypatch.setattr(centralized, "_AFFINE_STATES", 0)
    slow, _ = _lb_mpc(4, np.eye(8))
    for x, w in zip(x0s, want):
        got = slow.solve(x)
        np.testing.assert_allclose(got.u_pred, w.u_pred, atol=1e-7)
    assert slow._engine.solve.__closure__[0].cell_contents._last._ignore_dpp


@pytest.mark.parametrize("kw", [
    dict(locality=3, method="centralized"),
    dict(locality=3, method="centralized", disturbance=LocallyBoundedDisturbance(sigma=0.01)),
    dict(disturbance=LocallyBoundedDisturbance(sigma=0.01)),
    dict(locality=3, method="admm", disturbance=LocallyBoundedDisturbance(sigma=0.01)),
])
def test_huge_networks_are_refused_quickly_with_a_typed_error(kw):
    """pendulum_chain(10**5) (2e5 states): the centralized localized problem raised an untyped numpy MemoryError
    (a 298 GiB index array over vec(n x n)); with a locally bounded disturbance and 1000 pendula it was killed at
    24 GB; robust DLMPC ran for minutes into a MemoryError. Now a ResourceLimitError before anything large is
    built (an estimate from the sizes)."""
    plant = pendulum_chain(10**5)
    n, m = plant.B2.shape
    mpc = SLSMPC(plant, horizon=5, state_constraints=[LinearConstraint(sp.identity(n, format="csr"), upper=2.0)],
                 input_constraints=[LinearConstraint(sp.identity(m, format="csr"), lower=-5, upper=5)], **kw)
    start = time.perf_counter()
    with pytest.raises(ResourceLimitError, match="would need"):
        mpc.solve(np.zeros(n))
    assert time.perf_counter() - start < 10.0


def test_memory_estimate_refuses_what_does_not_fit(monkeypatch):
    """The estimates are checked against the memory available now (here pretended to be 10 kB)."""
    import slspy._validation as validation

    monkeypatch.setattr(validation, "available_memory", lambda: 1e4)
    plant = pendulum_chain(20)
    n = plant.A.shape[0]
    for kw in (dict(), dict(locality=2), dict(locality=2, method="admm")):
        with pytest.raises(ResourceLimitError):
            SLSMPC(plant, horizon=5, state_constraints=_box(n, 2.0), **kw).solve(np.zeros(n))


def test_out_of_memory_inside_a_solve_is_a_resource_limit_error(monkeypatch):
    """A MemoryError the estimate did not foresee comes out as ResourceLimitError, with advice."""
    mpc = _two()

    def broke(*args, **kwargs):
        raise MemoryError("std::bad_alloc")

    engine = mpc._shared_engine()
    monkeypatch.setattr(engine, "solve", broke)
    with pytest.raises(ResourceLimitError, match="ran out of memory"):
        mpc.solve([0.1, 0.0])


def test_inaccurate_fallback_solution_is_kept_when_later_fallbacks_fail(monkeypatch):
    """pendulum_chain(3), horizon=30, locality=2, box disturbance: Clarabel (faer) stopped with NumericalError,
    the QDLDL re-solve reached AlmostSolved, and the later fallbacks' NumericalError was raised as SolverError
    (the reference solves it; 20 s, so reproduced here by forcing the statuses). QDLDL is now a fallback, and an
    inaccurate solution found on the way is returned (status "optimal_inaccurate", with a warning)."""
    import clarabel

    plant = pendulum_chain(3, sparse=False)
    n, m = plant.B2.shape
    x0 = np.array([0.3, -0.2, 0.1, 0.2, -0.3, 0.1])
    st = (np.eye(n), -np.ones(n), np.ones(n))
    want = reference(plant.A, plant.B2, np.eye(n), np.eye(m), 5, x0, state=st, d=2,
                     dist=("polytopic", np.eye(n), -0.01 * np.ones(n), 0.01 * np.ones(n)))
    real = clarabel.DefaultSolver
    statuses = iter(["NumericalError", "NumericalError", "AlmostSolved", "NumericalError", "NumericalError"])
    methods = []

    class Result:
        def __init__(self, result, status):
            self._result, self.status = result, status

        def __getattr__(self, name):
            return getattr(self._result, name)

    class Solver:
        def __init__(self, *args):
            methods.append(args[-1].direct_solve_method)
            self._solver = real(*args)

        def update(self, **kw):
            return self._solver.update(**kw)

        def solve(self):
            return Result(self._solver.solve(), next(statuses))

    monkeypatch.setattr(clarabel, "DefaultSolver", Solver)
    mpc = SLSMPC(plant, horizon=5, locality=2, state_constraints=[LinearConstraint(st[0], lower=st[1], upper=st[2])],
                 disturbance=PolytopicDisturbance(np.eye(n), lower=-0.01, upper=0.01))
    with pytest.warns(InaccurateSolutionWarning):
        res = mpc.solve(x0)
    assert res.status == "optimal_inaccurate" and "qdldl" in methods
    np.testing.assert_allclose(res.objective_value, want["value"], rtol=1e-6)
