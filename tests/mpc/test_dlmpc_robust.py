"""Robust DLMPC (slspy.mpc.dlmpc_robust) against the centralized robust SLS-MPC solve.

The reference is the centralized ``SLSMPC`` (cvxpy + Clarabel), itself checked
against plain cvxpy formulations written from the math in ``tests/mpc/test_mpc.py``.
The toolbox's examples ``robust_polytopic`` and ``robust_locally_bounded`` are
run in closed loop (the example's own disturbance sequence) with and without
adaptive rho; the robust closed loops are simulated for disturbances sampled
from the set, including its vertices, and must never violate the constraints.
"""

from __future__ import annotations

import importlib.util
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import slspy
from slspy.exceptions import (
    DimensionError,
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
)
from slspy.mpc import SLSMPC, LinearConstraint, LocallyBoundedDisturbance, PolytopicDisturbance
from slspy.mpc.dlmpc import DLMPCSolver, DLMPCStep, RobustDLMPCSolver
from slspy.noise import FixedNoise

pytest.importorskip("cvxpy")
sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "examples"))
import mpc_examples  # noqa: E402  (the examples' own builders: the same controllers as the example script)

EX = mpc_examples.load_examples()


def _x0(e):
    return 0.5 * np.sin(np.arange(len(e["x0"])) + 1.0)


def _cost(name, x, u, steps):
    """The example's closed-loop cost of the first ``steps`` held states and ``steps - 1`` applied inputs."""
    Qs, Rs = np.array(EX[name]["Q_sqrt"]), np.array(EX[name]["R_sqrt"])
    return float(np.sum((x[:steps] @ Qs.T) ** 2) + np.sum((u[:steps - 1] @ Rs.T) ** 2))


_CENTRAL: dict[str, dict] = {}


def _central(name):
    """The centralized closed loop of the whole example (a shorter run is its prefix: same states, inputs)."""
    if name not in _CENTRAL:
        _CENTRAL[name] = mpc_examples.closed_loop(EX[name])
    return _CENTRAL[name]


def _solver_types(mpc):
    """The row-subproblem solvers a built ADMM controller uses (closed form 'box' / 'ball', or 'general')."""
    solver = mpc._engine.solve.__closure__[0].cell_contents  # the engine's DLMPC solver
    return {bt["type"] for chunk in solver._row_chunks for bt in chunk["batches"]}, solver


# -- the toolbox's examples ------------------------------------------------------------------------------------


@pytest.mark.parametrize("adaptive", [True, False], ids=["adaptive_rho", "fixed_rho"])
@pytest.mark.parametrize(("name", "horizon"), [("robust_polytopic", 5), ("robust_locally_bounded", None)])
def test_first_step_matches_centralized(name, horizon, adaptive):
    e = EX[name]
    x0 = _x0(e)  # states near a bound, so that the tightening binds
    if name == "robust_locally_bounded":
        x0[5] = 1.25  # x6 <= 1.3
    else:
        x0[:2] += 1.0  # x1 + x2 <= 3
    mpc, _, _ = mpc_examples.build(e, method="admm", admm_options={"adaptive_rho": adaptive})
    central, _, _ = mpc_examples.build(e)
    if horizon is not None:  # from a cold start at T = 10 the nominal DLMPC too needs > 5000 iterations here
        mpc = SLSMPC(mpc.system, horizon=horizon, locality=mpc.locality, Q_sqrt=mpc.Q_sqrt, R_sqrt=mpc.R_sqrt,
                     state_constraints=list(mpc.state_constraints), disturbance=mpc.disturbance, method="admm",
                     admm_options={"adaptive_rho": adaptive})
        central = SLSMPC(mpc.system, horizon=horizon, locality=mpc.locality, Q_sqrt=mpc.Q_sqrt, R_sqrt=mpc.R_sqrt,
                         state_constraints=list(mpc.state_constraints), disturbance=mpc.disturbance)
    want = central.solve(x0)
    got = mpc.solve(x0)
    nominal = SLSMPC(mpc.system, horizon=mpc.horizon, locality=mpc.locality, Q_sqrt=mpc.Q_sqrt, R_sqrt=mpc.R_sqrt,
                     state_constraints=list(mpc.state_constraints)).solve(x0)
    assert want.objective_value > nominal.objective_value * (1 + 1e-3)  # the tightening binds
    assert got.status == "optimal" and got.iterations > 1
    assert abs(got.objective_value - want.objective_value) <= 1e-4 * want.objective_value
    np.testing.assert_allclose(got.u, want.u, atol=2e-3 * (1 + np.abs(want.u).max()))
    # the prediction is a trajectory of the plant, and the reported cost is its cost
    A, B2 = np.array(e["A"]), np.array(e["B2"])
    x = x0.copy()
    for k in range(mpc.horizon - 1):
        np.testing.assert_allclose(got.x_pred[k], x, atol=1e-9)
        x = A @ x + B2 @ got.u_pred[k]
    np.testing.assert_allclose(got.x_pred[-1], x, atol=1e-9)
    assert got.objective_value == pytest.approx(mpc.cost(got.x_pred, got.u_pred), rel=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("adaptive", [True, False], ids=["adaptive_rho", "fixed_rho"])
@pytest.mark.parametrize("name", ["robust_polytopic", "robust_locally_bounded"])
def test_closed_loop_cost_matches_centralized(name, adaptive):
    """The example's own closed loop (its horizon, x0 and disturbance sequence), DLMPC against centralized.

    Closed-loop cost to 1e-3 and the first step (the example's x0, cold start) to 1e-4, with and without
    adaptive rho; the other executors give bit-identical steps (test_executors_give_identical_results).
    """
    steps = EX[name]["steps"]
    want = _central(name)
    got = mpc_examples.closed_loop(EX[name], method="admm", admm_options={"adaptive_rho": adaptive})
    assert got["cost"] == pytest.approx(_cost(name, got["x"], got["u"], steps), rel=1e-12)
    reference = _cost(name, want["x"], want["u"], steps)
    assert abs(got["cost"] - reference) <= 1e-3 * reference
    assert set(got["status"]) == {"optimal"}
    x0 = np.array(EX[name]["x0"], dtype=float)
    first, first_ref = got["mpc"].solve(x0), want["mpc"].solve(x0)
    assert abs(first.objective_value - first_ref.objective_value) <= 1e-4 * first_ref.objective_value
    assert got["run"].x.shape[0] == steps


def _vertex_and_sampled_sequences(rng, steps, n, bound):
    return [bound * rng.choice([-1.0, 1.0], size=(steps, n)),  # random vertices of the box
            rng.uniform(-bound, bound, size=(steps, n))]  # inside


def _simulate(mpc, e, w):
    n = len(e["x0"])
    plant = slspy.LTISystem(A=e["A"], B1=np.eye(n), B2=e["B2"], x0=e["x0"])
    controller = mpc.controller()
    run = slspy.Simulator(system=plant, controller=controller, noise=FixedNoise(w), horizon=w.shape[0]).run()
    return run, controller


@pytest.mark.slow
def test_robust_polytopic_closed_loop_never_violates_the_constraints():
    e = EX["robust_polytopic"]
    c = e["state_constraints"][0]
    K, lo, up = np.array(c["K"]), c["lower"][0], c["upper"][0]
    mpc, _, _ = mpc_examples.build(e, method="admm")
    mpc = SLSMPC(mpc.system, horizon=5, locality=mpc.locality, Q_sqrt=mpc.Q_sqrt, R_sqrt=mpc.R_sqrt,
                 state_constraints=list(mpc.state_constraints), disturbance=mpc.disturbance, method="admm")
    steps = 5
    seqs = _vertex_and_sampled_sequences(np.random.default_rng(3), steps, 8, 1.0) + [np.array(e["w"])[:steps]]
    near = 0
    for w in seqs:
        run, controller = _simulate(mpc, e, w)
        v = run.x @ K.T
        assert np.all(v >= lo) and np.all(v <= up)
        assert all(r.status == "optimal" for r in controller.results)
        near += int(np.any(v >= up - 0.3) or np.any(v <= lo + 0.3))
    assert near  # some run comes close to a bound: the constraint is exercised


@pytest.mark.slow
def test_robust_locally_bounded_closed_loop_never_violates_the_constraints():
    e = EX["robust_locally_bounded"]
    sigma = e["disturbance"]["sigma"]
    mpc, _, _ = mpc_examples.build(e, method="admm", admm_options={"max_iterations": 1500})
    steps = 5
    rng = np.random.default_rng(4)
    directions = rng.normal(size=(steps, 8))
    on_sphere = sigma * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    worst = np.zeros((steps, 8))
    worst[:, 5] = sigma  # the whole bound pushed into the constrained state
    top = -np.inf
    for w in (on_sphere, worst, np.array(e["w"])[:steps]):
        with warnings.catch_warnings(record=True) as caught:  # a step at the iteration limit warns (typed)
            warnings.simplefilter("always")
            run, controller = _simulate(mpc, e, w)
        limited = [r for r in controller.results if r.status == "max_iterations"]
        assert len(caught) == len(limited) and all(issubclass(c.category, InaccurateSolutionWarning) for c in caught)
        assert np.all(run.x[:, 5] <= 1.3)
        # a measured state with an entry near 0 makes the localized problem ill-conditioned (its optimum
        # jumps at x_j = 0: the maps may use gains ~ 1/x_j), and the ADMM may stop at its iteration limit
        # there; every other step converges
        for x, r in zip(run.x, controller.results):
            assert r.status == "optimal" or np.min(np.abs(x)) < 0.02
        top = max(top, float(np.max(run.x[1:, 5])))
    assert top > 1.3 - 0.05  # the bound is approached


def test_tightened_input_rows_match_centralized():
    """Input constraints under a box disturbance: the Phi_u^{k,i} blocks enter the tightening of u(k)."""
    e = EX["robust_polytopic"]
    mpc, _, _ = mpc_examples.build(e)

    def make(method, dist, **kw):
        return SLSMPC(mpc.system, horizon=4, locality=3, Q_sqrt=mpc.Q_sqrt, R_sqrt=mpc.R_sqrt,
                      state_constraints=list(mpc.state_constraints),
                      input_constraints=[LinearConstraint(np.eye(5), lower=-1.2, upper=1.2)], disturbance=dist,
                      method=method, **kw)

    box = PolytopicDisturbance(np.eye(8), lower=-0.5, upper=0.5)
    x0 = _x0(e)
    want = make("centralized", box).solve(x0)
    assert want.objective_value > make("centralized", None).solve(x0).objective_value * (1 + 1e-3)  # binds
    got = make("admm", box, admm_options={"tolerance": 1e-7}).solve(x0)
    assert got.status == "optimal"
    assert abs(got.objective_value - want.objective_value) <= 1e-5 * want.objective_value
    np.testing.assert_allclose(got.u, want.u, atol=1e-4)


# -- the general row subproblems (one Clarabel problem per chunk) ----------------------------------------------

N_SMALL = 4
A_SMALL = np.diag(np.full(N_SMALL, 1.0)) + np.diag(np.full(N_SMALL - 1, 0.3), 1) + np.diag(np.full(N_SMALL - 1, -0.2),
                                                                                         -1)
B_SMALL = np.eye(N_SMALL)[:, [0, 2]] + 0.5 * np.eye(N_SMALL)[:, [1, 3]]
K_PAIRS = LinearConstraint([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]], lower=[-1.2, None], upper=[0.9, 0.15])


def _small(method, dist, **kw):
    return SLSMPC(slspy.LTISystem(A=A_SMALL, B2=B_SMALL), horizon=3, locality=3, R_sqrt=0.5 * np.eye(2),
                  state_constraints=[K_PAIRS], disturbance=dist, method=method, **kw)


@pytest.mark.parametrize(("dist", "kind"), [
    (PolytopicDisturbance(np.eye(4) + np.eye(4, k=1), lower=-0.03, upper=0.03), {"general"}),  # coupled rows of G
    (PolytopicDisturbance(np.vstack([np.eye(4), np.eye(4)]), lower=-0.05, upper=0.05), {"general"}),  # a box as [I; I]
    (PolytopicDisturbance(np.eye(4), lower=-0.05, upper=0.05), {"box"}),
    (LocallyBoundedDisturbance(sigma=0.05), {"ball", "general"}),  # the pair rows: a non-uniform metric
], ids=["coupled_G", "box_as_general", "box", "ball"])
def test_small_problem_matches_centralized(dist, kind):
    x0 = np.array([0.6, 0.3, -0.4, 0.5])
    want = _small("centralized", dist).solve(x0)
    nominal = _small("centralized", None).solve(x0)
    assert want.objective_value > nominal.objective_value * (1 + 1e-3)  # the tightening binds
    mpc = _small("admm", dist)
    got = mpc.solve(x0)
    assert _solver_types(mpc)[0] == kind
    assert got.status == "optimal"
    assert abs(got.objective_value - want.objective_value) <= 1e-4 * want.objective_value
    np.testing.assert_allclose(got.u, want.u, atol=1e-3)
    again = mpc.solve(0.8 * x0)  # warm started from the first solve
    assert again.status == "optimal"
    assert abs(again.objective_value - _small("centralized", dist).solve(0.8 * x0).objective_value) <= \
        1e-4 * again.objective_value


def test_general_and_closed_form_box_take_the_same_iterations():
    """The same box as diag(G) (closed form) and as [I; I] (Clarabel): the exact proxes agree."""
    x0 = np.array([0.6, 0.3, -0.4, 0.5])
    a = _small("admm", PolytopicDisturbance(np.eye(4), lower=-0.05, upper=0.05)).solve(x0)
    b = _small("admm", PolytopicDisturbance(np.vstack([np.eye(4), np.eye(4)]), lower=-0.05, upper=0.05)).solve(x0)
    assert a.iterations == b.iterations
    np.testing.assert_allclose(a.u_pred, b.u_pred, atol=1e-7)


def test_the_returned_maps_satisfy_the_constraints_for_every_vertex():
    """Brute force: the returned maps keep every constraint row for all 2^8 vertex sequences of the box."""
    import itertools

    x0 = np.array([0.6, 0.3, -0.4, 0.5])
    mpc = _small("admm", PolytopicDisturbance(np.eye(4), lower=-0.05, upper=0.05))
    step = mpc.solve(x0)
    assert step.status == "optimal"
    _, solver = _solver_types(mpc)
    np.testing.assert_allclose(solver.block(0, 1) @ x0, step.x_pred[1], atol=1e-12)
    np.testing.assert_allclose(solver.block(0, 0, inputs=True) @ x0, step.u_pred[0], atol=1e-12)
    # the blocks obey the dynamics: Phi_x^{k+1,i} = A Phi_x^{k,i} + B2 Phi_u^{k,i} (on the seen columns)
    seen = np.any(solver.block(1, 2) != 0, axis=0) | np.any(solver.block(1, 1, inputs=True) != 0, axis=0)
    np.testing.assert_allclose((A_SMALL + B_SMALL @ solver.block(1, 1, inputs=True))[:, seen],
                               solver.block(1, 2)[:, seen], atol=1e-12)
    K, lo, up = np.asarray(K_PAIRS.K), K_PAIRS.lower, K_PAIRS.upper
    top = -np.inf
    for signs in itertools.product([-1.0, 1.0], repeat=8):
        w = 0.05 * np.array(signs).reshape(2, 4)
        x1 = step.x_pred[1] + w[0]
        x2 = step.x_pred[2] + solver.block(1, 2) @ w[0] + w[1]
        for x in (x1, x2):
            v = K @ x
            assert np.all(v <= up + 1e-12) and np.all(v >= lo - 1e-12)
        top = max(top, float(K[1] @ x1), float(K[1] @ x2))
    assert top >= up[1] - 1e-3  # the worst vertex reaches the bound: the tightening is not conservative


# -- executors, warm start, bad input -----------------------------------------------------------------------------


@pytest.mark.slow
def test_executors_give_identical_results():
    e = EX["robust_polytopic"]
    mpc, _, _ = mpc_examples.build(e)
    x0 = _x0(e)

    def run(executor, dist):
        solver = DLMPCSolver(mpc.A, mpc.B2, mpc.Q_sqrt, mpc.R_sqrt, horizon=4, locality=3,
                             state_K=mpc.state_constraints[0].K, state_lower=mpc.state_constraints[0].lower,
                             state_upper=mpc.state_constraints[0].upper, input_K=None, input_lower=None,
                             input_upper=None, disturbance=dist, executor=executor, chunk_size=3, max_iterations=8)
        try:
            return [solver.solve(x0), solver.solve(0.5 * x0)]
        finally:
            solver.close()

    for dist in (("polytopic", np.eye(8), -1.0, 1.0), ("locally_bounded", 0.3)):
        serial = run("serial", dist)
        others = [run(("processes", 2), dist)]
        if dist[0] == "polytopic" and importlib.util.find_spec("dask") is not None and \
                importlib.util.find_spec("distributed") is not None:
            from dask.distributed import Client, LocalCluster

            with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=":0") as cluster:
                with Client(cluster) as client:
                    others.append(run(client, dist))
        for other in others:
            for a, b in zip(serial, other):
                assert a.iterations == b.iterations
                assert np.array_equal(a.x_pred, b.x_pred) and np.array_equal(a.u_pred, b.u_pred)


def test_warm_start_and_step_record():
    x0 = np.array([0.6, 0.3, -0.4, 0.5])
    mpc = _small("admm", LocallyBoundedDisturbance(sigma=0.05))
    first = mpc.solve(x0)
    again = mpc.solve(x0)
    assert again.iterations < first.iterations
    assert again.objective_value == pytest.approx(first.objective_value, rel=1e-4)
    _, solver = _solver_types(mpc)
    assert isinstance(solver, RobustDLMPCSolver)
    step = solver.solve(x0, warm_start=False)
    assert isinstance(step, DLMPCStep) and step.iterations == first.iterations
    limited = RobustDLMPCSolver(A_SMALL, B_SMALL, np.eye(4), 0.5 * np.eye(2), horizon=3, locality=3,
                                state_K=K_PAIRS.K, state_lower=K_PAIRS.lower, state_upper=K_PAIRS.upper,
                                input_K=None, input_lower=None, input_upper=None,
                                disturbance=("locally_bounded", 0.05), max_iterations=2).solve(x0)
    assert limited.status == "max_iterations" and limited.iterations == 2 and limited.primal_residual > 0


def _kw(**over):
    kw = dict(A=A_SMALL, B2=B_SMALL, Q_sqrt=np.eye(4), R_sqrt=np.eye(2), horizon=3, locality=3,
              state_K=K_PAIRS.K, state_lower=K_PAIRS.lower, state_upper=K_PAIRS.upper, input_K=None,
              input_lower=None, input_upper=None, disturbance=("polytopic", np.eye(4), -0.05, 0.05))
    kw.update(over)
    return kw


@pytest.mark.parametrize(("over", "error", "match"), [
    (dict(disturbance=("ellipsoid", 1.0)), InvalidValueError, "kind"),
    (dict(disturbance="box"), InvalidTypeError, "disturbance"),
    (dict(disturbance=("polytopic", np.eye(3), -1.0, 1.0)), DimensionError, "columns"),
    (dict(disturbance=("polytopic", np.eye(4), [-1.0, 0.0], 1.0)), DimensionError, "lower"),
    (dict(disturbance=("polytopic", np.eye(4), np.nan, 1.0)), InvalidValueError, "NaN"),
    (dict(disturbance=("polytopic", np.eye(4), 1.0, -1.0)), InvalidValueError, "exceeds"),
    (dict(disturbance=("locally_bounded", -0.1)), InvalidValueError, "sigma"),
    (dict(disturbance=("locally_bounded", "big")), InvalidTypeError, "sigma"),
    (dict(disturbance=("polytopic", np.eye(4), -1.0, 1.0)), InfeasibleError, "disturbance"),  # w(k-1) alone
])
def test_bad_input_is_refused(over, error, match):
    with pytest.raises(error, match=match):
        DLMPCSolver(**_kw(**over))


def test_the_robust_solver_needs_a_disturbance():
    kw = _kw()
    kw.pop("disturbance")
    with pytest.raises(InvalidValueError, match="disturbance"):
        RobustDLMPCSolver(**kw)
    assert type(DLMPCSolver(**kw)) is DLMPCSolver
    assert type(DLMPCSolver(**_kw())) is RobustDLMPCSolver
