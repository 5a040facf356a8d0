"""slspy.mpc: centralized SLS-MPC against plain cvxpy problems written from the math, closed loops, bad input,
locality saturation, the locally bounded tightening, plots and the cost."""

from __future__ import annotations

import sys
import time

import numpy as np
import pytest
import scipy.sparse as sp
from mpc_reference import TIGHT, example_args, examples, masks, reference, stacked

import slspy
from slspy.exceptions import (
    DimensionError,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
    NotSupportedError,
)
from slspy.mpc import SLSMPC, LinearConstraint, LocallyBoundedDisturbance, PolytopicDisturbance, locality_masks
from slspy.mpc.plants import pendulum_chain
from slspy.noise import FixedNoise

EX = examples()


def _constraints(entries):
    return [LinearConstraint(c["K"], lower=c["lower"], upper=c["upper"]) for c in entries or []]


def _dist(e):
    if "disturbance" not in e:
        return None
    d = e["disturbance"]
    if d["kind"] == "polytopic":
        return PolytopicDisturbance(d["G"], lower=d["lower"], upper=d["upper"])
    return LocallyBoundedDisturbance(sigma=d["sigma"])


def make(e, *, locality="data", horizon=None, plant=None, **kw):
    plant = plant or slspy.LTISystem(A=e["A"], B2=e["B2"])
    return SLSMPC(plant, horizon=horizon or e["horizon"], locality=e["locality_d"] if locality == "data" else locality,
                  Q_sqrt=e["Q_sqrt"], R_sqrt=e["R_sqrt"],
                  state_constraints=kw.pop("state_constraints", _constraints(e.get("state_constraints"))),
                  input_constraints=kw.pop("input_constraints", _constraints(e.get("input_constraints"))),
                  disturbance=kw.pop("disturbance", _dist(e)),
                  solver_options=kw.pop("solver_options", TIGHT), **kw)


def ref(e, x0, *, locality="data", horizon=None, **kw):
    args = example_args(e)
    if locality != "data":
        args["d"] = locality
    args.update(kw)
    return reference(e["A"], e["B2"], e["Q_sqrt"], e["R_sqrt"], horizon or e["horizon"], x0, **args)


def check_step(res, want):
    assert res.status == "optimal"
    np.testing.assert_allclose(res.objective_value, want["value"], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(res.u, want["u0"], atol=1e-6)


# -- the first step against the references -----------------------------------------------------------------


def test_unconstrained_nominal_is_the_finite_horizon_riccati_solution():
    e = EX["nominal_coupled_A"]
    A, B, Qs, Rs = (np.array(e[k]) for k in ("A", "B2", "Q_sqrt", "R_sqrt"))
    Q, R, T, x0 = Qs.T @ Qs, Rs.T @ Rs, e["horizon"], np.array(e["x0"])
    P = Q  # cost-to-go of x(T-1): no input there
    for _ in range(T - 1):
        K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ (A + B @ K)
    res = make(e, locality=None).solve(x0)
    np.testing.assert_allclose(res.objective_value, x0 @ P @ x0, rtol=1e-8)
    np.testing.assert_allclose(res.u, K @ x0, atol=1e-8)
    assert res.x_pred.shape == (T, 4) and res.u_pred.shape == (T - 1, 3)
    np.testing.assert_allclose(res.x_pred[0], x0)
    np.testing.assert_allclose(res.x_pred[1:], res.x_pred[:-1] @ A.T + res.u_pred @ B.T, atol=1e-9)


@pytest.mark.parametrize("name", ["nominal_coupled_B", "nominal_coupled_C", "nominal_uncoupled_C", "pendula4_box"])
def test_nominal_without_locality_matches_the_trajectory_problem(name):
    e = EX[name]
    x0 = np.array(e["x0"])
    check_step(make(e, locality=None).solve(x0), ref(e, x0, locality=None))


def _sparse_x0(e):
    x0 = np.array(e["x0"])
    x0[1:-2] = 0.0  # columns with x0_j = 0 drop out, so the locality of the others binds
    return x0


@pytest.mark.parametrize("name,d", [("nominal_uncoupled_C", 3), ("pendula10", 2), ("pendula4_box", 2)])
def test_localized_nominal_matches_the_maps_problem(name, d):
    e = EX[name]
    x0 = _sparse_x0(e)
    want = ref(e, x0, locality=d)
    check_step(make(e, locality=d).solve(x0), want)
    free = ref(e, x0, locality=None)
    assert want["value"] > free["value"] * (1 + 1e-3)  # the locality binds: the test sees it


@pytest.mark.parametrize("name,d", [("nominal_coupled_C", 1), ("nominal_uncoupled_B", 2)])
def test_too_tight_locality_is_infeasible_in_both(name, d):
    e = EX[name]
    with pytest.raises(AssertionError, match="infeasible"):
        ref(e, e["x0"], locality=d)
    with pytest.raises(InfeasibleError, match="locality"):
        make(e, locality=d).solve(e["x0"])


def test_nonbinding_locality_equals_the_trajectory_problem():
    e = EX["nominal_coupled_C"]  # 4 states in a chain: d = 4 reaches every state
    x0 = np.array(e["x0"])
    check_step(make(e, locality=4).solve(x0), ref(e, x0, locality=None))


def test_sparse_data_gives_the_same_step():
    e = EX["nominal_uncoupled_C"]
    x0 = _sparse_x0(e)
    plant = slspy.LTISystem(A=sp.csr_array(np.array(e["A"])), B2=sp.csr_array(np.array(e["B2"])))
    mpc = SLSMPC(plant, horizon=e["horizon"], locality=3, Q_sqrt=sp.csr_array(np.array(e["Q_sqrt"])),
                 R_sqrt=sp.csr_array(np.array(e["R_sqrt"])), solver_options=TIGHT,
                 state_constraints=[LinearConstraint(sp.csr_array(np.array(c["K"])), lower=c["lower"],
                                                     upper=c["upper"]) for c in e["state_constraints"]],
                 input_constraints=_constraints(e["input_constraints"]))
    check_step(mpc.solve(x0), ref(e, x0, locality=3))


def _polytopic_x0(e):
    return 0.5 * np.sin(np.arange(len(e["x0"])) + 1.0)


@pytest.mark.parametrize("locality", [3, None])
def test_polytopic_matches_the_dual_tightening(locality):
    e = EX["robust_polytopic"]
    x0 = _polytopic_x0(e)
    check_step(make(e, horizon=5, locality=locality).solve(x0), ref(e, x0, horizon=5, locality=locality))


@pytest.mark.parametrize("coupled,bound,input_bound", [(True, 0.05, None), (False, 0.5, 1.2)])
def test_polytopic_with_coupled_rows_or_input_constraints(coupled, bound, input_bound):
    e = EX["robust_polytopic"]
    n = 8
    # coupled: rows touch two neighbours, so the multiplier restriction matters
    G = np.eye(n) + np.diag(np.ones(n - 1), 1) if coupled else np.eye(n)
    x0 = _polytopic_x0(e)
    inputs = None if input_bound is None else (np.eye(5), -input_bound * np.ones(5), input_bound * np.ones(5))
    mpc = make(e, horizon=4, disturbance=PolytopicDisturbance(G, lower=-bound, upper=bound),
               input_constraints=[] if inputs is None else [LinearConstraint(inputs[0], lower=inputs[1],
                                                                             upper=inputs[2])])
    args = dict(state=stacked(e["state_constraints"], n), d=3, dist=("polytopic", G, -bound * np.ones(n),
                                                                    bound * np.ones(n)))
    want = reference(e["A"], e["B2"], e["Q_sqrt"], e["R_sqrt"], 4, x0, inputs=inputs, **args)
    check_step(mpc.solve(x0), want)
    if inputs is not None:  # the tightened input bounds bind
        free = reference(e["A"], e["B2"], e["Q_sqrt"], e["R_sqrt"], 4, x0, **args)
        assert want["value"] > free["value"] * (1 + 1e-3)


def test_coupled_multipliers_are_exact_where_the_reachable_rows_rule_was_infeasible():
    # the toolbox's rule (a multiplier only for rows of G that lie inside a constraint row's reach) made this
    # problem infeasible; the exact LP-duality tightening (xi unrestricted) solves it, and so must slspy
    e = EX["robust_polytopic"]
    n = 8
    G = np.eye(n) + np.diag(np.ones(n - 1), 1)
    inputs = (np.eye(5), -4.0 * np.ones(5), 4.0 * np.ones(5))
    x0 = _polytopic_x0(e)
    want = reference(e["A"], e["B2"], e["Q_sqrt"], e["R_sqrt"], 4, x0, state=stacked(e["state_constraints"], n),
                     inputs=inputs, d=3, dist=("polytopic", G, -0.05 * np.ones(n), 0.05 * np.ones(n)))
    mpc = make(e, horizon=4, disturbance=PolytopicDisturbance(G, lower=-0.05, upper=0.05),
               input_constraints=[LinearConstraint(inputs[0], lower=inputs[1], upper=inputs[2])])
    check_step(mpc.solve(x0), want)


def test_locally_bounded_matches_the_row_norm_tightening():
    e = EX["robust_locally_bounded"]
    x0 = _polytopic_x0(e)
    x0[5] = 1.25  # near the bound x6 <= 1.3
    want = ref(e, x0)
    check_step(make(e).solve(x0), want)
    nominal = ref(e, x0, dist=None)
    assert want["value"] > nominal["value"] * (1 + 1e-6)  # the tightening binds


# -- closed loops ---------------------------------------------------------------------------------------------


def _simulate(mpc, e, w, steps):
    n = len(e["x0"])
    plant = slspy.LTISystem(A=e["A"], B1=np.eye(n), B2=e["B2"], x0=e["x0"])
    controller = mpc.controller()
    run = slspy.Simulator(system=plant, controller=controller, noise=FixedNoise(w), horizon=steps).run()
    return run, controller


@pytest.mark.parametrize("name,locality", [("nominal_coupled_C", None), ("nominal_uncoupled_C", 3),
                                           ("robust_locally_bounded", "data")])
def test_simulator_closed_loop_equals_a_hand_written_loop(name, locality):
    e = EX[name]
    steps = 4
    n = len(e["x0"])
    w = np.zeros((steps, n))
    if "w" in e:
        w = np.array(e["w"])[:steps]
    run, controller = _simulate(make(e, locality=locality), e, w, steps)
    A, B = np.array(e["A"]), np.array(e["B2"])
    x = np.array(e["x0"])
    for t in range(steps):
        np.testing.assert_allclose(run.x[t], x, atol=1e-6)
        want = ref(e, x, locality=locality)
        np.testing.assert_allclose(run.u[t], want["u0"], atol=1e-6)
        np.testing.assert_allclose(controller.results[t].objective_value, want["value"], rtol=1e-6, atol=1e-9)
        x = A @ x + B @ want["u0"] + w[t]
    assert len(controller.results) == steps
    run2 = slspy.Simulator(system=slspy.LTISystem(A=e["A"], B1=np.eye(n), B2=e["B2"], x0=e["x0"]),
                           controller=controller, noise=FixedNoise(w), horizon=2).run()
    np.testing.assert_allclose(run2.u, run.u[:2], atol=1e-9)  # reset: a new run starts afresh
    assert len(controller.results) == 2


def _box_vertices_and_samples(rng, steps, n, bound):
    """Disturbance sequences: random vertices of the box, samples inside, and a constant vertex."""
    return [bound * rng.choice([-1.0, 1.0], size=(steps, n)),
            rng.uniform(-bound, bound, size=(steps, n)),
            bound * np.ones((steps, n))]


def test_robust_polytopic_closed_loop_never_violates_the_constraints():
    e = EX["robust_polytopic"]
    rng = np.random.default_rng(3)
    K, lo, up = stacked(e["state_constraints"], 8)
    mpc = make(e, horizon=5, solver_options={})
    seqs = _box_vertices_and_samples(rng, 8, 8, 1.0) + [np.array(e["w"])[:8]]
    active = 0
    for w in seqs:
        run, _ = _simulate(mpc, e, w, 8)
        v = run.x @ K.T
        assert np.all(v >= lo - 1e-7) and np.all(v <= up + 1e-7)
        active += int(np.any(np.isclose(v, lo, atol=1e-5) | np.isclose(v, up, atol=1e-5)))
    assert active  # some run reaches a bound: the constraints are exercised


def test_robust_locally_bounded_closed_loop_never_violates_the_constraints():
    e = EX["robust_locally_bounded"]
    rng = np.random.default_rng(4)
    K, lo, up = stacked(e["state_constraints"], 8)
    sigma = e["disturbance"]["sigma"]
    mpc = make(e, solver_options={})
    steps = 8
    directions = rng.normal(size=(steps, 8))
    on_sphere = sigma * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    inside = on_sphere * rng.uniform(0, 1, size=(steps, 1))
    worst = np.zeros((steps, 8))
    worst[:, 5] = sigma  # all of the bound pushed into the constrained state
    top = -np.inf
    for w in (on_sphere, inside, worst, np.array(e["w"])[:steps]):
        run, _ = _simulate(mpc, e, w, steps)
        v = run.x @ K.T
        assert np.all(v <= up + 1e-7) and np.all(v >= lo - 1e-7)
        top = max(top, float(np.max(run.x[1:, 5])))
    assert top > 1.3 - 0.05  # the bound x6 <= 1.3 is approached


# -- soft constraints and infeasibility ----------------------------------------------------------------------


def test_soft_constraints_equal_hard_when_feasible_and_rescue_infeasible_states():
    e = EX["nominal_uncoupled_B"]
    x0 = np.array(e["x0"])
    hard, soft = make(e, locality=None), make(e, locality=None, soft_constraints=True, penalty=1e3)
    a, b = hard.solve(x0), soft.solve(x0)
    np.testing.assert_allclose(b.u, a.u, atol=1e-6)
    assert b.max_slack < 1e-6
    far = 4.0 * np.ones(8)  # x(1) cannot get back below 1.7 in one step
    with pytest.raises(InfeasibleError, match="infeasible"):
        hard.solve(far)
    res = soft.solve(far)
    assert res.max_slack > 0.1
    want = ref(e, far, locality=None, penalty=1e3)
    np.testing.assert_allclose(res.u, want["u0"], atol=1e-6)
    np.testing.assert_allclose(res.objective_value, want["value"], rtol=1e-6)


def test_infeasible_step_in_closed_loop_names_the_step():
    e = EX["nominal_uncoupled_B"]
    n = 8
    w = np.zeros((5, n))
    w[1] = 3.0  # a disturbance the nominal controller does not expect
    with pytest.raises(InfeasibleError, match="closed-loop step 2"):
        _simulate(make(e, locality=None), e, w, 5)
    run, controller = _simulate(make(e, locality=None, soft_constraints=True), e, w, 5)
    assert controller.results[2].max_slack > 0


# -- the locality masks, results, the admm method -----------------------------------------------------------


@pytest.mark.parametrize("d", [1, 2, 3, 5])
def test_locality_masks_are_boolean_powers(d):
    e = EX["pendula10"]
    A, B = np.array(e["A"]), np.array(e["B2"])
    mx, mu = locality_masks(A, B, d)
    want_x, want_u = masks(A, B, d)
    np.testing.assert_array_equal(mx.toarray() > 0, want_x)
    np.testing.assert_array_equal(mu.toarray() > 0, want_u)


def test_result_is_immutable():
    e = EX["nominal_coupled_B"]
    res = make(e).solve(e["x0"])
    with pytest.raises(ValueError):
        res.u[0] = 1.0
    with pytest.raises(AttributeError):
        res.status = "x"
    assert res.iterations > 0 and res.solve_time > 0 and res.method == "centralized"
    assert res.primal_residual is None


def test_admm_without_the_engine_is_not_supported(monkeypatch):
    e = EX["nominal_coupled_B"]
    monkeypatch.setitem(sys.modules, "slspy.mpc.dlmpc", None)  # import raises ImportError
    mpc = make(e, method="admm", solver_options=None)
    with pytest.raises(NotSupportedError, match="dlmpc"):
        mpc.solve(e["x0"])


@pytest.mark.parametrize("name", ["nominal_coupled_B", "nominal_uncoupled_C", "pendula4_box", "robust_polytopic",
                                  "robust_locally_bounded"])
def test_admm_first_step_equals_centralized(name):
    pytest.importorskip("slspy.mpc.dlmpc")
    e = EX[name]
    x0 = np.array(e["x0"]) if name != "robust_polytopic" else _polytopic_x0(e)
    # from a cold start at the example's T = 10 this state needs more than 5000 ADMM iterations (see
    # docs/mpc.md); T = 5 converges, and the whole T = 10 closed loop is checked in test_dlmpc_robust.py
    kw = dict(horizon=5) if name == "robust_polytopic" else {}
    central = make(e, **kw).solve(x0)
    try:
        admm = make(e, method="admm", solver_options=None, **kw).solve(x0)
    except NotSupportedError as exc:  # an engine without this variant (the robust DLMPC) says so
        pytest.skip(str(exc))
    assert admm.method == "admm" and admm.iterations > 0 and admm.primal_residual is not None
    assert admm.status == "optimal"
    assert abs(admm.objective_value - central.objective_value) <= 1e-4 * max(1.0, abs(central.objective_value))


# -- bad input ------------------------------------------------------------------------------------------------

PLANT = slspy.LTISystem(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])


@pytest.mark.parametrize("kwargs,error,match", [
    (dict(horizon=1), InvalidValueError, "horizon"),
    (dict(horizon=2.5), InvalidTypeError, "horizon"),
    (dict(locality=0), InvalidValueError, "locality"),
    (dict(locality=1.5), InvalidTypeError, "locality"),
    (dict(locality=True), InvalidTypeError, "locality"),
    (dict(Q_sqrt=np.eye(3)), DimensionError, "Q_sqrt"),
    (dict(R_sqrt=[[np.nan]]), InvalidValueError, "R_sqrt"),
    (dict(state_constraints=[LinearConstraint(np.eye(3), upper=1.0)]), DimensionError, "state_constraints"),
    (dict(input_constraints=["box"]), InvalidTypeError, "input_constraints"),
    (dict(disturbance=PolytopicDisturbance(np.eye(3), lower=-1, upper=1)), DimensionError, "G"),
    (dict(disturbance="box"), InvalidTypeError, "disturbance"),
    (dict(method="gurobi"), InvalidValueError, "method"),
    (dict(method="admm"), NotSupportedError, "locality"),
    (dict(method="admm", locality=1, soft_constraints=True), NotSupportedError, "soft"),
    (dict(soft_constraints="yes"), InvalidTypeError, "soft_constraints"),
    (dict(penalty=-1.0), InvalidValueError, "penalty"),
    (dict(admm_options={"rho": 1.0}), InvalidValueError, "admm"),
    (dict(method="admm", locality=1, admm_options={"step": 1.0}), InvalidValueError, "unknown"),
    (dict(solver_options=[1]), InvalidTypeError, "solver_options"),
])
def test_bad_arguments_raise_typed_errors(kwargs, error, match):
    kw = dict(horizon=5)
    kw.update(kwargs)
    with pytest.raises(error, match=match):
        SLSMPC(PLANT, **kw)


def test_bad_systems_and_states():
    with pytest.raises(InvalidTypeError, match="LTISystem"):
        SLSMPC(np.eye(2), horizon=3)
    output_feedback = slspy.LTISystem(A=np.eye(2), B2=np.eye(2), C2=np.eye(2), state_feedback=False)
    with pytest.raises(NotSupportedError, match="state-feedback"):
        SLSMPC(output_feedback, horizon=3)
    with pytest.raises(DimensionError, match="no control inputs"):
        SLSMPC(slspy.LTISystem(A=np.eye(2)), horizon=3)
    mpc = SLSMPC(PLANT, horizon=3)
    with pytest.raises(DimensionError, match="x"):
        mpc.solve([1.0, 2.0, 3.0])
    with pytest.raises(InvalidValueError, match="NaN"):
        mpc.solve([np.nan, 0.0])
    with pytest.raises(InvalidTypeError):
        mpc.solve("ab")
    bad = SLSMPC(PLANT, horizon=3, solver_options={"no_such_setting": 1})
    with pytest.raises(InvalidValueError, match="no_such_setting"):
        bad.solve([0.1, 0.0])


@pytest.mark.parametrize("make_bad,error,match", [
    (lambda: LinearConstraint(np.eye(2), lower=[1.0, 0.0], upper=[0.0, 1.0]), InvalidValueError, "lower > upper"),
    (lambda: LinearConstraint(np.eye(2), lower=[np.nan, 0.0]), InvalidValueError, "NaN"),
    (lambda: LinearConstraint(np.eye(2), upper=[1.0, 2.0, 3.0]), DimensionError, "length 2"),
    (lambda: LinearConstraint([[np.inf, 0.0]], upper=1.0), InvalidValueError, "K"),
    (lambda: LinearConstraint([["a", "b"]], upper=1.0), InvalidTypeError, "K"),
    (lambda: LinearConstraint(np.eye(2), lower=np.inf), InvalidValueError, "lower=\\+inf"),
    (lambda: LinearConstraint(np.eye(2), upper="1"), InvalidTypeError, "upper"),
    (lambda: PolytopicDisturbance(np.eye(2)), InvalidValueError, "no finite bound"),
    (lambda: LocallyBoundedDisturbance(sigma=-1.0), InvalidValueError, "sigma"),
    (lambda: LocallyBoundedDisturbance(sigma="1"), InvalidTypeError, "sigma"),
    (lambda: LocallyBoundedDisturbance(sigma=np.inf), InvalidValueError, "sigma"),
])
def test_bad_constraints_and_disturbances(make_bad, error, match):
    with pytest.raises(error, match=match):
        make_bad()


def test_plot_mpc_draws_bounds_and_writes_by_suffix(tmp_path):
    from slspy.plotting import plot_mpc

    e = EX["nominal_coupled_C"]
    mpc = make(e, locality=None)
    run, _ = _simulate(mpc, e, np.zeros((5, 4)), 5)
    path = tmp_path / "mpc.png"
    fig = plot_mpc(run, state_constraints=mpc.state_constraints, input_constraints=mpc.input_constraints,
                   path=path, title="coupled")
    assert path.stat().st_size > 1000
    assert len(fig.axes) == 3  # coupled state rows get their own panel
    dashed = [ln for ln in fig.axes[2].lines if ln.get_linestyle() == "--"]
    assert sorted(ln.get_ydata()[0] for ln in dashed) == [0.8, 0.8]
    lower = [ln.get_ydata()[0] for ln in fig.axes[1].lines if ln.get_linestyle() == "--"]
    assert lower == [-0.8, -0.8, -0.8]
    with pytest.raises(InvalidValueError, match="suffix"):
        plot_mpc(run, path=tmp_path / "mpc.bmp")
    with pytest.raises(InvalidTypeError):
        plot_mpc(run.x)


def test_docs_simulator_example_runs():
    import re
    from pathlib import Path

    page = (Path(__file__).resolve().parents[2] / "docs" / "mpc.md").read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```python\n(.*?)```", page, flags=re.S) if "Simulator(" in b]
    assert len(blocks) == 1
    namespace: dict = {}
    exec(compile(blocks[0], "mpc.md", "exec"), namespace)
    run = namespace["run"]
    assert len(namespace["controller"].results) == 60
    assert np.all(np.abs(run.x) <= 1.5 + 1e-6) and np.all(np.abs(run.u) <= 2.0 + 1e-6)
    assert np.linalg.norm(run.x[-1]) < 0.1 * np.linalg.norm(run.x[0])  # the loop regulates


def test_mpc_controller_passes_the_conformance_checks():
    e = EX["nominal_coupled_C"]
    slspy.testing.check_controller(make(e, soft_constraints=True, solver_options={}).controller())


def test_admm_step_at_the_iteration_limit_warns():
    """A DLMPC step that stops at max_iterations is returned with its status and a typed warning."""
    from slspy.exceptions import InaccurateSolutionWarning

    e = EX["pendula4_box"]
    mpc = make(e, method="admm", solver_options=None, admm_options={"max_iterations": 2})
    with pytest.warns(InaccurateSolutionWarning, match="iteration limit"):
        res = mpc.solve(np.array(e["x0"], dtype=float))
    assert res.status == "max_iterations" and res.iterations == 2


def test_admm_wiring_through_the_engine_contract(monkeypatch):
    """A stand-in DLMPC engine: the arguments it gets, the warm starts, the mapping of its steps to MPCResult."""
    import types

    from slspy.mpc.dlmpc import DLMPCStep as Step  # the engine's own record

    calls = {}

    class FakeSolver:
        def __init__(self, A, B2, Q_sqrt, R_sqrt, **kw):
            calls["init"] = dict(A=A, B2=B2, **kw)
            calls["warm"] = []
            self.A, self.B = sp.csr_array(A).toarray(), sp.csr_array(B2).toarray()
            self.T = kw["horizon"]

        def solve(self, x0, *, warm_start=True):
            calls["warm"].append(warm_start)
            xs, us = [np.asarray(x0)], []
            for _ in range(self.T - 1):  # u = -0.5 x on the actuated states: any fixed rule will do
                us.append(-0.5 * self.B.T @ xs[-1])
                xs.append(self.A @ xs[-1] + self.B @ us[-1])
            return Step(np.array(xs), np.array(us), -1.0, 7, 1e-6, 2e-6, "optimal", 0.0)

    monkeypatch.setitem(sys.modules, "slspy.mpc.dlmpc",
                        types.SimpleNamespace(DLMPCSolver=FakeSolver, make_dlmpc_solver=FakeSolver))
    e = EX["robust_polytopic"]
    mpc = make(e, horizon=4, method="admm", solver_options=None, admm_options={"rho": 2.0, "executor": "serial"})
    x0 = _polytopic_x0(e)
    res = mpc.solve(x0)
    init = calls["init"]
    assert init["horizon"] == 4 and init["locality"] == 3 and init["rho"] == 2.0 and init["executor"] == "serial"
    assert init["state_K"].shape == (1, 8) and init["input_K"].shape == (0, 5)
    np.testing.assert_array_equal(init["state_lower"], [-3.5])
    dist = init["disturbance"]  # the set itself (one disturbance interface), no longer a tagged tuple
    assert isinstance(dist, PolytopicDisturbance) and dist.G.shape == (8, 8) and np.all(dist.upper == 1.0)
    assert res.method == "admm" and res.iterations == 7 and res.primal_residual == 1e-6 and res.dual_residual == 2e-6
    np.testing.assert_allclose(res.u, -0.5 * np.array(e["B2"]).T @ x0)
    assert res.objective_value == pytest.approx(mpc.cost(res.x_pred, res.u_pred))  # ours, not the engine's
    mpc.solve(x0)
    assert calls["warm"] == [False, True]
    controller = mpc.controller()
    run, _ = _simulate(mpc, e, np.zeros((3, 8)), 3)
    assert calls["warm"] == [False, True, True]  # a controller of its own: cold first step, then warm
    locally = make(EX["robust_locally_bounded"], method="admm", solver_options=None)
    locally.solve(EX["robust_locally_bounded"]["x0"])
    assert isinstance(calls["init"]["disturbance"], LocallyBoundedDisturbance)
    assert calls["init"]["disturbance"].sigma == 1.0
    assert controller.n_controls == 5


@pytest.mark.parametrize("name,locality", [("nominal_uncoupled_C", 3), ("robust_locally_bounded", "data")])
def test_cvxpy_per_step_path_equals_the_affine_data_path(monkeypatch, name, locality):
    """Above 100 states cvxpy re-applies x(0) every step; forced here on a small example, it gives the same steps."""
    import slspy.mpc.centralized.limits as centralized  # the size thresholds and interval test read at call time

    e = EX[name]
    x0s = [_sparse_x0(e), _polytopic_x0(e), 0.3 * np.ones(len(e["x0"]))]
    fast = make(e, locality=locality)
    fast.solve(x0s[0])  # the data model is set up on the first solve
    monkeypatch.setattr(centralized, "_AFFINE_STATES", 0)
    slow = make(e, locality=locality)
    for x0 in x0s:
        a, b = fast.solve(x0), slow.solve(x0)
        np.testing.assert_allclose(b.u, a.u, atol=1e-7)
        np.testing.assert_allclose(b.objective_value, a.objective_value, rtol=1e-7)
    assert fast._engine.solve.__closure__[0].cell_contents._affine is not None
    assert slow._engine.solve.__closure__[0].cell_contents._affine is None


def test_user_solver_options_reach_clarabel_and_cannot_break_the_persistent_solver():
    e = EX["nominal_coupled_C"]
    x0 = np.array(e["x0"])
    want = make(e).solve(x0)
    for options in ({"presolve_enable": True}, {"iterative_refinement_enable": True, "max_iter": 100}):
        res = make(e, solver_options=options).solve(x0)
        np.testing.assert_allclose(res.u, want.u, atol=1e-6)
    with pytest.raises(InvalidTypeError, match="max_iter"):
        make(e, solver_options={"max_iter": "many"}).solve(x0)


# -- the centralized formulation: box disturbances, nominal subspaces, structure -------------------------------


def _engine_problem(mpc):
    """The CentralizedProblem behind an SLSMPC (after its first solve)."""
    return mpc._engine.solve.__closure__[0].cell_contents


def test_box_intervals_are_the_intersection_of_the_rows_on_each_entry():
    from slspy.mpc.centralized import _box_intervals

    G = np.array([[2.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    dist = PolytopicDisturbance(G, lower=[-1.0, -0.2, -0.4, -5.0], upper=[3.0, 0.6, np.inf, 5.0])
    lb, ub = _box_intervals(dist, 3)
    # 2 w0 in [-1, 3] and w0 >= -0.4: w0 in [-0.4, 1.5]; -w1 in [-0.2, 0.6]: w1 in [-0.6, 0.2]; w2 free
    np.testing.assert_array_equal(lb, [-0.4, -0.6, -np.inf])
    np.testing.assert_array_equal(ub, [1.5, 0.2, np.inf])
    assert _box_intervals(PolytopicDisturbance(np.eye(3) + np.eye(3, k=1), lower=-1, upper=1), 3) is None
    rows = dict(lower=np.array([0.0, 0, 0, -2, -2, -2]), upper=np.array([1.0, 1, 1, -1, -1, -1]))
    with pytest.raises(InvalidValueError, match="empty"):  # w in [0, 1] and in [-2, -1]: refused when built
        PolytopicDisturbance(np.vstack([np.eye(3), np.eye(3)]), **rows)
    empty = object.__new__(PolytopicDisturbance)  # such a set, had it been built
    empty.G, empty.lower, empty.upper = np.vstack([np.eye(3), np.eye(3)]), rows["lower"], rows["upper"]
    assert _box_intervals(empty, 3) is None


@pytest.mark.parametrize("G,lower,upper", [
    (np.eye(8), -0.3, 0.3),
    (np.diag([2.0, 0.5, -1.0, 1.5, 1.0, -2.0, 0.8, 1.0]), -0.2, 0.5),  # non-unit (and negative) diagonal, no symmetry
    (np.vstack([np.eye(8), 2.0 * np.eye(8)]), np.r_[-0.4 * np.ones(8), -0.5 * np.ones(8)],
     np.r_[0.2 * np.ones(8), 0.8 * np.ones(8)]),  # two rows on each entry: their intersection
    (np.eye(8), np.r_[-0.3, -0.3, -np.inf, -0.3, -0.3 * np.ones(4)],
     np.r_[0.3, 0.3, np.inf, np.inf, 0.3 * np.ones(4)]),  # w2 free (its response must vanish), w3 >= -0.3 only
])
def test_box_disturbance_without_multipliers_equals_the_multiplier_form_and_the_reference(monkeypatch, G, lower,
                                                                                          upper):
    import slspy.mpc.centralized.limits as centralized  # the size thresholds and interval test read at call time

    e = EX["robust_polytopic"]
    n = 8
    x0 = np.array([1.09, 0.12, -0.6, -0.23, -1.42, -1.13, 0.51, 0.44])  # a state where every tightening binds
    lo = np.broadcast_to(np.asarray(lower, dtype=float), (G.shape[0],))
    up = np.broadcast_to(np.asarray(upper, dtype=float), (G.shape[0],))
    dist = PolytopicDisturbance(G, lower=lo, upper=up)
    assert centralized._box_intervals(dist, n) is not None
    want = ref(e, x0, horizon=5, dist=("polytopic", G, lo, up))
    eliminated = make(e, horizon=5, disturbance=dist).solve(x0)
    check_step(eliminated, want)
    monkeypatch.setattr(centralized, "_box_intervals", lambda dist, n: None)  # the general multiplier form
    general = make(e, horizon=5, disturbance=dist).solve(x0)
    check_step(general, want)
    np.testing.assert_allclose(eliminated.u_pred, general.u_pred, atol=1e-6)
    nominal = ref(e, x0, horizon=5, dist=None)
    assert want["value"] > nominal["value"] * (1 + 1e-3)  # the tightening binds


def _pendula_robust(**kw):
    e = dict(EX["pendula4_box"])
    kw.setdefault("disturbance", PolytopicDisturbance(np.eye(8), lower=-0.02, upper=0.03))
    return e, make(e, horizon=4, locality=2, **kw)


def test_robust_nominal_subspaces_equal_the_maps_for_every_zero_pattern(monkeypatch):
    """The nominal column as C u = C P_u x(0) on the trajectory equals the maps, also where zeros shrink S."""
    import slspy.mpc.centralized as centralized

    e, mpc = _pendula_robust()
    dist = ("polytopic", np.eye(8), -0.02 * np.ones(8), 0.03 * np.ones(8))
    generic = 0.4 * np.sin(np.arange(8) + 1.0)
    single = np.zeros(8)
    single[2] = 0.5  # one column: S is a proper subspace (C has rows)
    some = generic.copy()
    some[[0, 5]] = 0.0
    states = [np.zeros(8), generic, single, some, generic]
    maps_only = None
    for x0 in states:
        want = ref(e, x0, horizon=4, locality=2, dist=dist)
        got = mpc.solve(x0)
        check_step(got, want)
        if maps_only is None:
            with monkeypatch.context() as patch:
                patch.setattr(centralized._NominalSubspaces, "or_none", lambda self: None)
                maps_only = make(e, horizon=4, locality=2, disturbance=mpc.disturbance)
                maps_only.solve(x0)
        check_step(maps_only.solve(x0), want)
    problem = _engine_problem(mpc)
    assert _engine_problem(maps_only)._subspaces is None
    key, C = problem._subspaces.basis(single != 0)
    assert key != "generic" and 0 < C.shape[0] < 8 * 3  # the zero pattern binds: S is a proper subspace
    assert set(problem._forms) == {"generic", (np.zeros(8) != 0).tobytes(), (single != 0).tobytes()}


def test_compiled_problems_per_zero_pattern_are_bounded_and_stay_right(monkeypatch):
    """Many distinct zero patterns of x(0): at most _SUBSPACE_CACHE compiled problems, every step still right."""
    import slspy.mpc.centralized.limits as centralized  # the size thresholds and interval test read at call time

    monkeypatch.setattr(centralized, "_SUBSPACE_CACHE", 3)
    e, mpc = _pendula_robust()
    dist = ("polytopic", np.eye(8), -0.02 * np.ones(8), 0.03 * np.ones(8))
    generic = 0.4 * np.sin(np.arange(8) + 1.0)
    for j in [0, 2, 4, 6, 0, 1]:  # single-entry states: a proper subspace each, revisiting an evicted one
        x0 = np.zeros(8)
        x0[j] = generic[j]
        check_step(mpc.solve(x0), ref(e, x0, horizon=4, locality=2, dist=dist))
        problem = _engine_problem(mpc)
        assert len(problem._forms) <= 3 and len(problem._subspaces._cache) <= 3
    assert "generic" in problem._forms  # built with the first step, never evicted
    check_step(mpc.solve(generic), ref(e, generic, horizon=4, locality=2, dist=dist))


def test_robust_locality_that_cannot_be_met_is_infeasible_in_both():
    from slspy.mpc.centralized import _NominalSubspaces

    e = EX["robust_polytopic"]
    x0 = _polytopic_x0(e)
    A, B2 = sp.csr_array(np.array(e["A"])), sp.csr_array(np.array(e["B2"]))
    assert not _NominalSubspaces(A, B2, *locality_masks(A, B2, 2), 4).feasible  # the maps are solved instead
    with pytest.raises(AssertionError, match="infeasible"):
        ref(e, x0, horizon=4, locality=2)
    with pytest.raises(InfeasibleError, match="robustly"):
        make(e, horizon=4, locality=2).solve(x0)


@pytest.mark.parametrize("name", ["robust_polytopic", "robust_locally_bounded"])
def test_robust_equality_rows_are_linearly_independent(name):
    """Structurally zero map entries are not variables: no repeated rows (a singular KKT system for Clarabel)."""
    e = EX[name]
    mpc = make(e, solver_options={})
    x0 = _polytopic_x0(e)
    mpc.solve(x0)
    form = _engine_problem(mpc)._last
    A = form._affine_data(x0)["A"].toarray()
    zero_rows = int(str(form._cones[0]).split("(")[1].rstrip(")"))
    assert zero_rows > 0
    assert np.linalg.matrix_rank(A[:zero_rows]) == zero_rows


def test_re_solves_with_partial_updates_equal_fresh_solves():
    """The persistent solver gets only the x(0)-dependent entries after its first solve; the steps are unchanged."""
    e = EX["robust_polytopic"]
    rng = np.random.default_rng(7)
    mpc = make(e, horizon=5)
    states = [_polytopic_x0(e)] + [rng.uniform(-0.6, 0.6, 8) for _ in range(3)]
    for x0 in states:
        a = mpc.solve(x0)
        b = make(e, horizon=5).solve(x0)
        np.testing.assert_allclose(a.u, b.u, atol=1e-7)
        np.testing.assert_allclose(a.objective_value, b.objective_value, rtol=1e-8)
    check_step(a, ref(e, states[-1], horizon=5))
    assert _engine_problem(mpc)._last._synced


# -- locality saturation, unactuated columns, locally bounded tightening, outputs, plots, cost -------------------------


TWO = dict(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])


def _two(**kw):
    return SLSMPC(slspy.LTISystem(**TWO), horizon=kw.pop("horizon", 5), **kw)


def _random_plant(seed):
    """3 states, inputs on states 0 and 1 only (state 2 is unactuated), sparse coupling."""
    r = np.random.default_rng(seed)
    A = r.normal(size=(3, 3))
    A = A / max(abs(np.linalg.eigvals(A))) * 1.1
    A[np.abs(A) < 0.5] = 0.0
    np.fill_diagonal(A, 1.0)
    return A, np.eye(3)[:, :2], r.uniform(-1, 1, 3)


def _lb_mpc(n_pendula, K):
    plant = pendulum_chain(n_pendula, sparse=False)
    n, m = plant.B2.shape
    return SLSMPC(plant, horizon=4, locality=2, disturbance=LocallyBoundedDisturbance(sigma=0.01),
                  state_constraints=[LinearConstraint(K, lower=-1.5, upper=1.5)],
                  input_constraints=[LinearConstraint(np.eye(m), lower=-3, upper=3)]), plant


def _soc_entries(mpc, x0):
    import cvxpy as cp

    mpc.solve(x0)
    form = mpc._engine.solve.__closure__[0].cell_contents._last
    data, _, _ = form.problem.get_problem_data(cp.CLARABEL)
    return sum(data["dims"].soc)


def _run():
    plant = slspy.LTISystem(A=[[0.5]], B2=[[1.0]], x0=[1.0])
    return slspy.Simulator(system=plant, horizon=5).run()


def test_huge_locality_saturates_instead_of_looping():
    """SLSMPC(plant, horizon=5, locality=10**6).solve(x) took 63 s on a 2-state plant (the boolean power looped
    d - 1 times; locality_masks(A, B2, 10**5) 6.5 s). The mask stops growing after at most n steps."""
    plant = pendulum_chain(10, sparse=False)
    A, B = np.asarray(plant.A), np.asarray(plant.B2)
    start = time.perf_counter()
    mx, mu = locality_masks(A, B, 10**9)
    assert time.perf_counter() - start < 2.0
    want_x, want_u = masks(A, B, A.shape[0] + 1)  # numpy matrix power past saturation
    np.testing.assert_array_equal(mx.toarray() != 0, want_x)
    np.testing.assert_array_equal(mu.toarray() != 0, want_u)
    for d in (1, 2, 3, 7):
        np.testing.assert_array_equal(locality_masks(A, B, d)[0].toarray() != 0, masks(A, B, d)[0])
    x0 = np.array([0.5, 0.2])
    start = time.perf_counter()
    res = _two(locality=10**6).solve(x0)
    admm = _two(locality=10**6, method="admm").solve(x0)
    assert time.perf_counter() - start < 10.0
    want = reference(TWO["A"], TWO["B2"], np.eye(2), np.eye(1), 5, x0, d=3)  # 2 states: saturated at d = 2
    np.testing.assert_allclose(res.objective_value, want["value"], rtol=1e-6)
    np.testing.assert_allclose(admm.objective_value, want["value"], rtol=1e-4)


@pytest.mark.parametrize("dist", [("locally_bounded", 0.02), ("polytopic", np.eye(3), -0.02, 0.02)])
def test_robust_problem_with_an_unactuated_state_column(dist):
    """A robust localized problem where some column of the maps has no input in its locality (state 2 is not
    actuated): SLSMPC(..., locality=2, disturbance=...).solve(x0) raised an untyped ValueError ("zero-size array
    to reduction operation maximum") in the nominal-subspace set-up."""
    A, B, x0 = _random_plant(0)
    st = (np.eye(3), -1.2 * np.ones(3), 1.2 * np.ones(3))
    ip = (np.eye(2), -np.ones(2), np.ones(2))
    ref_dist = dist if dist[0] == "locally_bounded" else ("polytopic", dist[1], dist[2] * np.ones(3),
                                                        dist[3] * np.ones(3))
    want = reference(A, B, np.eye(3), np.eye(2), 6, x0, state=st, inputs=ip, d=2, dist=ref_dist)
    disturbance = LocallyBoundedDisturbance(sigma=dist[1]) if dist[0] == "locally_bounded" else \
        PolytopicDisturbance(dist[1], lower=dist[2], upper=dist[3])
    res = SLSMPC(slspy.LTISystem(A=A, B2=B), horizon=6, locality=2, disturbance=disturbance,
                 state_constraints=[LinearConstraint(st[0], lower=st[1], upper=st[2])],
                 input_constraints=[LinearConstraint(ip[0], lower=ip[1], upper=ip[2])]).solve(x0)
    np.testing.assert_allclose(res.objective_value, want["value"], rtol=1e-6)
    np.testing.assert_allclose(res.u, want["u0"], atol=1e-6)


def test_locally_bounded_tightening_grows_linearly_and_matches_the_reference():
    """The row norms sigma ||H_r Psi_w||_2 took every column some row could reach into every row's norm: the
    cones grew as rows x states (centralized, pendulum_chain(1000): killed at 24 GB). Each row now holds its own
    reachable entries: the cone size doubles with the network, and the step equals the reference, also with
    coupled constraint rows (rows of K on two states)."""
    sizes = []
    for n_pendula in (5, 10):
        n = 2 * n_pendula
        mpc, _ = _lb_mpc(n_pendula, np.eye(n))
        sizes.append(_soc_entries(mpc, np.full(n, 0.3)))
    assert sizes[1] <= 2.2 * sizes[0]
    n = 8
    K = np.eye(n) + np.eye(n, k=3)  # coupled rows: each reaches a different set of columns
    mpc, plant = _lb_mpc(4, K)
    x0 = np.array([0.4, -0.2, 0.1, 0.3, -0.5, 0.2, 0.3, -0.1])
    want = reference(plant.A, plant.B2, np.eye(n), np.eye(4), 4, x0, state=(K, -1.5 * np.ones(n), 1.5 * np.ones(n)),
                     inputs=(np.eye(4), -3 * np.ones(4), 3 * np.ones(4)), d=2, dist=("locally_bounded", 0.01))
    res = mpc.solve(x0)
    np.testing.assert_allclose(res.objective_value, want["value"], rtol=1e-6)
    np.testing.assert_allclose(res.u, want["u0"], atol=1e-6)


@pytest.mark.parametrize("y,error", [("abc", InvalidTypeError), ([np.nan] * 2, InvalidValueError),
                                     ([1.0, 2.0, 3.0], DimensionError), ([1 + 1j, 0.0], InvalidValueError)])
def test_controller_output_checks_the_measurement(y, error):
    """MPCController.output("abc") raised an untyped ValueError ("could not convert string to float")."""
    with pytest.raises(error):
        _two().controller().output(y)


@pytest.mark.parametrize("kw,error", [
    (dict(figsize=(-1.0, 2.0)), InvalidValueError), (dict(figsize="big"), InvalidTypeError),
    (dict(figsize=(0.0, 1.0)), InvalidValueError), (dict(figsize=(1.0,)), InvalidTypeError),
    (dict(dpi=0), InvalidValueError), (dict(dpi=float("nan")), InvalidValueError), (dict(dpi="100"), InvalidTypeError),
    (dict(figsize=(1000.0, 1000.0)), InvalidValueError),  # 100000 x 100000 pixels: std::bad_alloc before
])
def test_plot_sizes_are_checked_before_drawing(tmp_path, kw, error):
    """plot_mpc(run, figsize=(-1, 2)) raised an untyped ValueError, figsize=(1000, 1000) an untyped MemoryError
    (std::bad_alloc) when saved, dpi=0 or NaN drew a 0x0 / NaN-size figure (dpi=0 failed on save)."""
    from slspy.plotting import plot_heatmaps, plot_mpc, plot_trajectories

    run = _run()
    with pytest.raises(error):
        plot_mpc(run, path=tmp_path / "f.png", **kw)
    with pytest.raises(error):
        plot_trajectories(run, **kw)
    heat = {("panel_size" if k == "figsize" else k): v for k, v in kw.items()}
    with pytest.raises(error):
        plot_heatmaps(run, **heat)
    assert not (tmp_path / "f.png").exists()


def test_cost_checks_its_arguments():
    """mpc.cost(x_pred of shape (3, 4), ...) on a 2-state plant raised an untyped numpy ValueError (matmul)."""
    mpc = _two()
    with pytest.raises(DimensionError):
        mpc.cost(np.zeros((3, 4)), np.zeros((2, 1)))
    with pytest.raises(InvalidTypeError):
        mpc.cost("a", "b")
    x, u = np.array([[1.0, 2.0], [0.5, -1.0]]), np.array([[3.0]])
    assert mpc.cost(x, u) == pytest.approx(1 + 4 + 0.25 + 1 + 9)
