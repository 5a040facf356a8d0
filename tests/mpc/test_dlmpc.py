"""DLMPC (slspy.mpc.dlmpc) against an exact centralized solve of the same localized problem.

The reference is written here from the math (see ``localized_reference``): the
entries of Phi_x[2..T] and Phi_u[1..T-1] on their locality masks are cvxpy
variables, the achievability equations are imposed entry by entry and the
problem is solved by Clarabel. The masks are built with dense numpy matrix
powers, independently of the solver's sparse construction.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

import slspy
from slspy.exceptions import (
    DimensionError,
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
)
from slspy.mpc import SLSMPC, LinearConstraint
from slspy.mpc.dlmpc import DLMPCSolver, DLMPCStep
from slspy.mpc.plants import pendulum_chain

cp = pytest.importorskip("cvxpy")

# the toolbox's examples (a copy of shared/data/mpc_examples.json)
_ROOT = Path(__file__).resolve().parents[2]
DATA = _ROOT / "examples" / "data" / "mpc_examples.json"
CLARABEL = dict(max_iter=400, static_regularization_constant=1e-7)  # robust on states at a constraint
NOMINAL = ["nominal_coupled_A", "nominal_coupled_B", "nominal_coupled_C", "nominal_uncoupled_A",
           "nominal_uncoupled_B", "nominal_uncoupled_C", "pendula4_box", "pendula5", "pendula10"]


def _example(name):
    e = json.loads(DATA.read_text(encoding="utf-8"))["examples"][name]
    A, B2 = np.array(e["A"]), np.array(e["B2"])
    n, m = B2.shape

    def stack(key, dim):
        blocks = e.get(key, [])
        if not blocks:
            return np.zeros((0, dim)), np.zeros(0), np.zeros(0)
        bound = lambda vals, inf: np.array([inf if v is None else v for v in vals], dtype=float)  # noqa: E731
        return (np.vstack([np.array(c["K"], dtype=float) for c in blocks]),
                np.concatenate([bound(c["lower"], -np.inf) for c in blocks]),
                np.concatenate([bound(c["upper"], np.inf) for c in blocks]))

    Kx, lx, ux = stack("state_constraints", n)
    Ku, lu, uu = stack("input_constraints", m)
    problem = dict(A=A, B2=B2, Q_sqrt=np.array(e["Q_sqrt"]), R_sqrt=np.array(e["R_sqrt"]), horizon=e["horizon"],
                   locality=e["locality_d"], state_K=Kx, state_lower=lx, state_upper=ux, input_K=Ku,
                   input_lower=lu, input_upper=uu)
    return problem, np.array(e["x0"], dtype=float), e["steps"]


def localized_reference(problem, x0):
    """Objective and inputs u(0..T-2) of the localized SLS-MPC problem, from the math, by Clarabel.

    The free entries of Phi_x[k] (k = 2..T) and Phi_u[k] (k = 1..T-1) on their masks are the variables;
    ``Phi_x[k+1] = A Phi_x[k] + B2 Phi_u[k]`` holds entry by entry (zero outside the masks).
    """
    A, B2 = problem["A"], problem["B2"]
    n, m = B2.shape
    T, d = problem["horizon"], problem["locality"]
    hop = ((A != 0) | np.eye(n, dtype=bool)).astype(int)
    M = np.linalg.matrix_power(hop, d - 1) > 0           # supp Phi_x[k]
    Mu = (np.abs(B2).T @ M) > 0                          # supp Phi_u[k]
    # E_x: free entries -> full matrix (column-major vec); the same for inputs
    Ex = np.eye(n * n)[:, M.reshape(-1, order="F")]
    Eu = np.eye(m * n)[:, Mu.reshape(-1, order="F")]
    IA, IB = np.kron(np.eye(n), A), np.kron(np.eye(n), B2)
    X = [cp.Variable(Ex.shape[1]) for _ in range(T - 1)]
    U = [cp.Variable(Eu.shape[1]) for _ in range(T - 1)]
    cons = [Ex @ X[0] == A.reshape(-1, order="F") + IB @ Eu @ U[0]]
    cons += [Ex @ X[k + 1] == IA @ Ex @ X[k] + IB @ Eu @ U[k + 1] for k in range(T - 2)]
    times_x0 = lambda rows: np.kron(x0[None, :], np.eye(rows))  # noqa: E731  (vec(Phi) -> Phi x0)
    xs = [x0] + [times_x0(n) @ Ex @ Xk for Xk in X]
    us = [times_x0(m) @ Eu @ Uk for Uk in U]
    cost = sum(cp.sum_squares(problem["Q_sqrt"] @ x) for x in xs) + sum(
        cp.sum_squares(problem["R_sqrt"] @ u) for u in us)
    for K, lo, hi, signals in ((problem["state_K"], problem["state_lower"], problem["state_upper"], xs[1:]),
                               (problem["input_K"], problem["input_lower"], problem["input_upper"], us)):
        up, low = np.isfinite(hi), np.isfinite(lo)
        for s in signals:
            if up.any():
                cons.append(K[up] @ s <= hi[up])
            if low.any():
                cons.append(K[low] @ s >= lo[low])
    prob = cp.Problem(cp.Minimize(cost), cons)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the status is checked below
        prob.solve(solver="CLARABEL", **CLARABEL)
    assert prob.status == "optimal", prob.status
    return prob.value, np.array([u.value for u in us])


def _closed_loop(problem, x0, steps, policy):
    A, B2 = problem["A"], problem["B2"]
    Q = problem["Q_sqrt"].T @ problem["Q_sqrt"]
    R = problem["R_sqrt"].T @ problem["R_sqrt"]
    x, cost = x0.copy(), 0.0
    for t in range(steps):
        cost += x @ Q @ x
        if t == steps - 1:
            break
        u = policy(x)
        cost += u @ R @ u
        x = A @ x + B2 @ u
    return cost


@pytest.mark.parametrize("adaptive", [True, False], ids=["adaptive_rho", "fixed_rho"])
@pytest.mark.parametrize("name", NOMINAL)
def test_first_step_matches_centralized(name, adaptive):
    problem, x0, _ = _example(name)
    solver = DLMPCSolver(**problem, adaptive_rho=adaptive)
    step = solver.solve(x0)
    ref, ref_u = localized_reference(problem, x0)
    assert step.status == "optimal"
    assert step.iterations >= 1
    assert abs(step.objective_value - ref) <= 1e-4 * abs(ref)
    assert np.allclose(step.u_pred, ref_u, atol=1e-2 * (1 + np.abs(ref_u).max()))
    # the prediction is a trajectory of the plant: simulate the predicted inputs
    x = x0.copy()
    for k in range(problem["horizon"] - 1):
        assert np.allclose(step.x_pred[k], x, atol=1e-9)
        x = problem["A"] @ x + problem["B2"] @ step.u_pred[k]
    assert np.allclose(step.x_pred[-1], x, atol=1e-9)
    # the reported cost is the cost of the prediction
    cost = sum(np.sum((problem["Q_sqrt"] @ xk) ** 2) for xk in step.x_pred) + sum(
        np.sum((problem["R_sqrt"] @ uk) ** 2) for uk in step.u_pred)
    assert step.objective_value == pytest.approx(cost, rel=1e-12)
    assert step.constraint_violation <= 1e-3


@pytest.mark.parametrize(("name", "adaptive"), [("nominal_coupled_C", True), ("nominal_uncoupled_B", False),
                                                ("pendula4_box", True), ("pendula10", False)])
def test_closed_loop_cost_matches_centralized(name, adaptive):
    problem, x0, steps = _example(name)
    solver = DLMPCSolver(**problem, adaptive_rho=adaptive)
    iterations = []

    def dlmpc(x):
        step = solver.solve(x)
        assert step.status == "optimal"
        iterations.append(step.iterations)
        return step.u_pred[0]

    ours = _closed_loop(problem, x0, steps, dlmpc)
    ref = _closed_loop(problem, x0, steps, lambda x: localized_reference(problem, x)[1][0])
    assert abs(ours - ref) <= 1e-3 * ref
    assert len(iterations) == steps - 1


def test_warm_start_at_the_same_state_converges_at_once():
    problem, x0, _ = _example("pendula5")
    solver = DLMPCSolver(**problem)
    first = solver.solve(x0)
    again = solver.solve(x0)
    cold = solver.solve(x0, warm_start=False)
    assert again.iterations < 5 < first.iterations
    assert cold.iterations == first.iterations
    assert again.objective_value == pytest.approx(first.objective_value, rel=1e-6)
    # a saved warm start replays a solve exactly
    state = solver.warm_start_state()
    a = solver.solve(0.5 * x0)
    solver.set_warm_start_state(state)
    b = solver.solve(0.5 * x0)
    assert a.iterations == b.iterations and np.array_equal(a.u_pred, b.u_pred)
    with pytest.raises(DimensionError):
        solver.set_warm_start_state((state[0][:-1], state[1], 1.0))
    solver.set_warm_start_state(None)
    assert solver.warm_start_state() is None


@pytest.mark.parametrize("rho", [1e-3, 1e3])
def test_adaptive_rho_recovers_from_a_bad_penalty(rho):
    """Residual balancing with the scaled dual rescaled: converges to the optimum from a poor rho."""
    problem, x0, _ = _example("nominal_uncoupled_C")
    ref, _ = localized_reference(problem, x0)
    step = DLMPCSolver(**problem, rho=rho, adaptive_rho=True).solve(x0)
    assert step.status == "optimal"
    assert step.rho != rho
    assert abs(step.objective_value - ref) <= 1e-4 * ref


def test_residuals_and_iteration_limit():
    problem, x0, _ = _example("nominal_coupled_C")
    solver = DLMPCSolver(**problem, max_iterations=3)
    step = solver.solve(x0)
    assert isinstance(step, DLMPCStep)
    assert step.status == "max_iterations" and step.iterations == 3
    assert step.primal_residual > 0 and step.dual_residual >= 0
    done = DLMPCSolver(**problem, tolerance=1e-7).solve(x0)
    assert done.status == "optimal"
    assert done.primal_residual <= 1e-7 * 10 * np.sqrt(1e6)  # the stated rule: eps (1e-3 sqrt(p) + ||Phi||)
    ref, _ = localized_reference(problem, x0)
    assert abs(done.objective_value - ref) <= 1e-6 * ref
    with pytest.raises(AttributeError):
        done.iterations = 0
    with pytest.raises(ValueError):
        done.x_pred[0, 0] = 1.0


def test_executors_give_identical_results():
    from dask.distributed import Client, LocalCluster

    problem, x0, _ = _example("nominal_coupled_C")

    def run(executor):
        solver = DLMPCSolver(**problem, executor=executor, chunk_size=2, max_iterations=12)
        try:
            return [solver.solve(x0), solver.solve(0.5 * x0)]
        finally:
            solver.close()

    serial = run("serial")
    others = [run(("processes", 2))]
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=":0") as cluster:
        with Client(cluster) as client:
            others.append(run(client))
    for other in others:
        for a, b in zip(serial, other):
            assert a.iterations == b.iterations
            assert np.array_equal(a.x_pred, b.x_pred) and np.array_equal(a.u_pred, b.u_pred)
            assert a.objective_value == b.objective_value
    one_chunk = DLMPCSolver(**problem, max_iterations=12).solve(x0)
    assert one_chunk.objective_value == pytest.approx(serial[0].objective_value, rel=1e-9)


def test_sparse_and_dense_input_agree():
    problem, x0, _ = _example("pendula10")
    dense = DLMPCSolver(**problem).solve(x0)
    sparse = DLMPCSolver(**{k: (sp.csr_array(v) if k in ("A", "B2", "Q_sqrt", "R_sqrt") else v)
                            for k, v in problem.items()}).solve(x0)
    assert sparse.iterations == dense.iterations
    assert np.allclose(sparse.u_pred, dense.u_pred, atol=1e-12)


def test_pendulum_chain_is_the_examples_plant():
    examples = json.loads(DATA.read_text(encoding="utf-8"))["examples"]
    for name in ("pendula5", "pendula10", "pendula25"):
        A, B2 = np.array(examples[name]["A"]), np.array(examples[name]["B2"])
        plant = pendulum_chain(A.shape[0] // 2)
        assert np.array_equal(plant.A, A) and np.array_equal(plant.B2, B2)
    # forward Euler at 0.1 s of the continuous chain
    Ac = np.kron(np.eye(3), [[0, 1], [-3, -3]]) + np.kron(np.eye(3, k=1) + np.eye(3, k=-1), [[0, 0], [1, 1]])
    assert np.allclose(pendulum_chain(3).A, np.eye(6) + 0.1 * Ac)
    assert pendulum_chain(3).dt == 0.1 and pendulum_chain(3, sparse=True).dt == 0.1  # the Euler step, as documented
    assert DATA.relative_to(_ROOT).as_posix() in " ".join(pendulum_chain.__doc__.split())  # the file it cites
    big = pendulum_chain(300)
    assert sp.issparse(big.A) and big.A.shape == (600, 600)
    assert np.array_equal(pendulum_chain(4, sparse=True).A.toarray(), pendulum_chain(4).A)
    with pytest.raises(InvalidValueError):
        pendulum_chain(0)
    with pytest.raises(InvalidTypeError):
        pendulum_chain(2.5)


def _kw(**over):
    problem, _, _ = _example("nominal_coupled_C")
    problem.update(over)
    return problem


@pytest.mark.parametrize(("over", "error"), [
    (dict(A=np.zeros((3, 4))), DimensionError),
    (dict(B2=np.zeros((3, 3))), DimensionError),
    (dict(Q_sqrt=np.eye(3)), DimensionError),
    (dict(R_sqrt="1"), InvalidTypeError),
    (dict(horizon=1), InvalidValueError),
    (dict(horizon=True), InvalidTypeError),
    (dict(locality=0), InvalidValueError),
    (dict(locality=2.0), InvalidTypeError),
    (dict(state_K=np.ones((2, 3))), DimensionError),
    (dict(state_upper=[0.8]), DimensionError),
    (dict(state_lower=[np.nan, 0.0]), InvalidValueError),
    (dict(input_lower=[1.0, 1.0, 1.0], input_upper=[0.0, 0.0, 0.0]), InfeasibleError),
    (dict(rho=-1.0), InvalidValueError),
    (dict(tolerance="small"), InvalidTypeError),
    (dict(max_iterations=0), InvalidValueError),
    (dict(relaxation=2.0), InvalidValueError),
    (dict(disturbance=("ellipsoid", 0.1)), InvalidValueError),  # robust DLMPC: polytopic or locally_bounded
])
def test_bad_input_is_refused(over, error):
    with pytest.raises(error):
        DLMPCSolver(**_kw(**over))


def test_locality_too_small_is_infeasible():
    plant = pendulum_chain(4)
    n, m = plant.B2.shape
    with pytest.raises(InfeasibleError, match="locality"):
        DLMPCSolver(plant.A, plant.B2, np.eye(n), np.eye(m), horizon=4, locality=1, state_K=None,
                    state_lower=None, state_upper=None, input_K=None, input_lower=None, input_upper=None)


def test_bad_state_is_refused_and_nothing_changes():
    problem, x0, _ = _example("pendula5")
    solver = DLMPCSolver(**problem)
    first = solver.solve(x0)
    with pytest.raises(DimensionError):
        solver.solve(x0[:-1])
    with pytest.raises(InvalidValueError):
        solver.solve(np.full_like(x0, np.nan))
    with pytest.raises(InvalidTypeError):
        solver.solve(["a"] * x0.size)
    assert solver.solve(x0).iterations < 5 < first.iterations  # the warm start survived


def test_general_structure_matches_centralized():
    """Actuators on two states, a coupled cost, coupled and box constraints merged into 3-row agents."""
    n = 6
    A = np.diag(np.full(n, 0.9)) + np.diag(np.full(n - 1, 0.3), 1) + np.diag(np.full(n - 1, -0.2), -1)
    B2 = np.zeros((n, 2))
    B2[[0, 1], 0] = 1.0, 0.5
    B2[[3, 4], 1] = 1.0, 0.3
    Kx = np.vstack([np.eye(n), [[1, 1, 0, 0, 0, 0], [0, 0, 1, -1, 0, 0]]])
    problem = dict(A=A, B2=B2, Q_sqrt=np.eye(n) + 0.3 * np.eye(n, k=1), R_sqrt=np.diag([1.0, 2.0]), horizon=4,
                   locality=3, state_K=Kx, state_lower=np.r_[np.full(n, -0.6), -np.inf, -0.3],
                   state_upper=np.r_[np.full(n, 0.6), 0.5, 0.3], input_K=np.array([[1.0, 0.0]]),
                   input_lower=np.array([-0.4]), input_upper=np.array([0.4]))
    x0 = np.array([0.5, 0.4, -0.3, 0.2, 0.5, -0.5])
    solver = DLMPCSolver(**problem)
    step = solver.solve(x0)
    ref, ref_u = localized_reference(problem, x0)
    assert step.status == "optimal"
    assert abs(step.objective_value - ref) <= 1e-4 * ref
    assert np.allclose(step.u_pred, ref_u, atol=1e-3)
    assert np.isclose(step.x_pred[1, 2] - step.x_pred[1, 3], -0.3, atol=1e-4)  # a coupled row is active
    assert step.constraint_violation <= 1e-4


@pytest.mark.parametrize("name", ["nominal_coupled_C", "nominal_uncoupled_C"])
def test_an_optimal_step_never_violates_a_hard_input_bound(name):
    """Psi's inputs may exceed a bound by the ADMM tolerance; an "optimal" step's inputs are projected onto the set."""
    problem, x0, _ = _example(name)
    step = DLMPCSolver(**problem).solve(x0)
    assert step.status == "optimal"
    assert step.input_correction > 0  # here the stopping rule let Psi's inputs exceed a bound (the reported case)
    K, lo, hi = problem["input_K"], problem["input_lower"], problem["input_upper"]
    values = step.u_pred @ K.T
    assert np.all(values <= hi + 1e-12) and np.all(values >= lo - 1e-12)
    # moved by at most what the stopping rule tolerates: tolerance (1 + |bound|) per row (K has unit rows)
    bound = np.abs(np.concatenate([lo[np.isfinite(lo)], hi[np.isfinite(hi)]])).max()
    assert step.input_correction <= 1e-5 * (1 + bound) * 1.001
    x = x0.copy()  # the prediction is still a trajectory of the plant, and its cost the reported one
    for k in range(problem["horizon"] - 1):
        np.testing.assert_allclose(step.x_pred[k], x, atol=1e-12)
        x = problem["A"] @ x + problem["B2"] @ step.u_pred[k]
    np.testing.assert_allclose(step.x_pred[-1], x, atol=1e-12)
    cost = sum(np.sum((problem["Q_sqrt"] @ xk) ** 2) for xk in step.x_pred) + sum(
        np.sum((problem["R_sqrt"] @ uk) ** 2) for uk in step.u_pred)
    assert step.objective_value == pytest.approx(cost, rel=1e-12)
    ref, _ = localized_reference(problem, x0)
    assert abs(step.objective_value - ref) <= 1e-4 * abs(ref)


def test_the_input_projection_with_coupled_rows_is_the_euclidean_projection():
    """Coupled input rows: the projection is the QP min ||v - u||^2 s.t. lower <= K v <= upper (cvxpy here)."""
    A = np.array([[0.9, 0.2], [0.0, 0.8]])
    K = np.array([[1.0, 1.0], [1.0, -1.0], [1.0, 0.0]])
    lo, hi = np.array([-0.5, -np.inf, -0.4]), np.array([0.5, 0.3, np.inf])
    solver = DLMPCSolver(A, np.eye(2), np.eye(2), np.eye(2), horizon=3, locality=2, state_K=None,
                         state_lower=None, state_upper=None, input_K=K, input_lower=lo, input_upper=hi)
    u = np.array([[0.45, 0.2], [0.4, -0.3], [-0.1, 0.1]])  # rows 0 and 1 violate, row 2 is inside
    got = solver._project_inputs(u)
    for k in range(3):
        v = cp.Variable(2)
        cp.Problem(cp.Minimize(cp.sum_squares(v - u[k])), [K[[0, 1]] @ v <= hi[[0, 1]],
                                                            K[[0, 2]] @ v >= lo[[0, 2]]]).solve(solver="CLARABEL")
        np.testing.assert_allclose(got[k], v.value, atol=1e-7)
    np.testing.assert_array_equal(got[2], u[2])


def test_dlmpc_leaves_the_callers_sparse_weights_untouched():
    """_AgentSet tidied the caller's sparse Q_sqrt in place (an explicit zero vanished) and failed on a read-only
    one."""
    import scipy.sparse as sp

    from slspy.mpc import SLSMPC, LinearConstraint
    from slspy.mpc.plants import pendulum_chain

    plant = pendulum_chain(3)
    n, m = plant.B2.shape
    Q = sp.csr_array((np.array([1.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0]), (np.array([0, 0, 1, 2, 3, 4, 5]),
                                                                      np.array([0, 1, 1, 2, 3, 4, 5]))), shape=(n, n))
    Q.data.flags.writeable = False
    before = (Q.data.copy(), Q.indices.copy(), Q.nnz)
    mpc = SLSMPC(plant, horizon=4, locality=2, Q_sqrt=Q, method="admm",
                 input_constraints=[LinearConstraint(np.eye(m), lower=-1, upper=1)])
    res = mpc.solve(np.full(n, 0.2))
    assert res.status == "optimal"
    assert Q.nnz == before[2] and np.array_equal(Q.data, before[0]) and np.array_equal(Q.indices, before[1])


# -- ADMM options, infeasible steps and the controller's warm start ----------------------------------------------------


TWO = dict(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])


def _two(**kw):
    return SLSMPC(slspy.LTISystem(**TWO), horizon=kw.pop("horizon", 5), **kw)


def _box(n, bound):
    return [LinearConstraint(np.eye(n), lower=-bound, upper=bound)]


@pytest.mark.parametrize("options,error", [
    ({"rho": -1.0}, InvalidValueError), ({"rho": float("nan")}, InvalidValueError),
    ({"tolerance": 0}, InvalidValueError),
    ({"max_iterations": 0}, InvalidValueError), ({"max_iterations": 1.5}, InvalidTypeError),
    ({"executor": "gpu"}, InvalidValueError), ({"executor": 3}, InvalidValueError),
    ({"adaptive_rho": "no"}, InvalidTypeError), ({"relaxation": 2.0}, InvalidValueError),
    ({"chunk_size": 0}, InvalidValueError), ({"rho": "1"}, InvalidTypeError),
])
def test_admm_options_are_checked_when_the_controller_is_built(options, error):
    """SLSMPC(..., method="admm", admm_options={"rho": -1}) was accepted; the error came on the first solve
    (docs: every argument is validated when the controller is built)."""
    with pytest.raises(error):
        _two(locality=2, method="admm", admm_options=options)


def test_admm_infeasible_steps_do_not_poison_the_warm_start():
    """DLMPC on infeasible states doubled rho without bound: after ~5000 iterations it overflowed (numpy
    "overflow encountered in scalar multiply" RuntimeWarnings leaked), the warm start became NaN, and every
    later solve, feasible ones too, raised SolverError("non-finite predictions")."""
    plant = pendulum_chain(3, sparse=False)
    n, m = plant.B2.shape
    kw = dict(horizon=6, locality=3, state_constraints=_box(n, 1.0), input_constraints=_box(m, 3.0))
    mpc = SLSMPC(plant, method="admm", admm_options={"max_iterations": 2500}, **kw)
    bad = np.array([1.5, -1.2, 1.4, 0.9, -1.3, 1.1])  # x(1) cannot return into the box
    with pytest.raises(InfeasibleError):
        SLSMPC(plant, **kw).solve(bad)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):
            step = mpc.solve(bad)
            assert step.status == "max_iterations" and np.isfinite(step.u_pred).all()
    assert {w.category for w in caught} == {InaccurateSolutionWarning}
    good = np.array([0.3, -0.2, 0.1, 0.2, -0.3, 0.1])
    res = mpc.solve(good)
    want = SLSMPC(plant, **kw).solve(good)
    assert res.status == "optimal"
    np.testing.assert_allclose(res.objective_value, want.objective_value, rtol=1e-4)


def test_admm_controller_output_has_no_side_effect():
    """MPCController.output(y) with ADMM changed the warm start of the next steps, so
    slspy.testing.check_controller(mpc.controller()) failed 'output does not change the state'. The warm start of
    a step is now that of the last update."""
    plant = pendulum_chain(3, sparse=False)
    n, m = plant.B2.shape
    mpc = SLSMPC(plant, horizon=5, locality=2, method="admm", state_constraints=_box(n, 10.0),
                 input_constraints=_box(m, 3.0))
    slspy.testing.check_controller(mpc.controller())
    controller = mpc.controller()
    ys = [np.full(n, 0.2), np.linspace(-0.3, 0.3, n)]
    u_plain = []
    for y in ys:
        u_plain.append(controller.output(y))
        controller.update(y, u_plain[-1])
    controller.reset()
    for y, u in zip(ys, u_plain):
        controller.output(-y)  # a probe in between
        np.testing.assert_array_equal(controller.output(y), u)
        controller.update(y, u)
