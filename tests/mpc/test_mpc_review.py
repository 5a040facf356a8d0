"""slspy.mpc as a new user finds it: one test per defect of the review, the docstring holds the reproduction.

Every expected value comes from an independent reference (tests/mpc_reference.py: plain cvxpy problems written
from the math; numpy matrix powers; the centralized solve for DLMPC), never from the code under test.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from mpc_reference import masks, reference

import slspy
from slspy.exceptions import (
    DimensionError,
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
    ResourceLimitError,
)
from slspy.mpc import SLSMPC, LinearConstraint, LocallyBoundedDisturbance, PolytopicDisturbance, locality_masks
from slspy.mpc.plants import pendulum_chain

TWO = dict(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])


def _two(**kw):
    return SLSMPC(slspy.LTISystem(**TWO), horizon=kw.pop("horizon", 5), **kw)


def _box(n, bound):
    return [LinearConstraint(np.eye(n), lower=-bound, upper=bound)]


def _random_plant(seed):
    """3 states, inputs on states 0 and 1 only (state 2 is unactuated), sparse coupling."""
    r = np.random.default_rng(seed)
    A = r.normal(size=(3, 3))
    A = A / max(abs(np.linalg.eigvals(A))) * 1.1
    A[np.abs(A) < 0.5] = 0.0
    np.fill_diagonal(A, 1.0)
    return A, np.eye(3)[:, :2], r.uniform(-1, 1, 3)


# -- locality ----------------------------------------------------------------------------------------------------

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


# -- construction --------------------------------------------------------------------------------------------------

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


# -- centralized formulations ------------------------------------------------------------------------------------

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


def test_coupled_polytope_without_an_allowed_multiplier_is_infeasible_in_both():
    """Coupled G = [[1,1,0],[0,1,1],[1,0,1]] with locality=1: no row of G is usable for some constraint row, and
    SLSMPC(...).solve(x0) raised an untyped ValueError from cp.vstack (a scalar 0 among the tightening columns).
    The reference (the multiplier rule written out in cvxpy) is infeasible, and locality 2 agrees with it."""
    A = np.array([[1.0, 0.3, 0.0], [0.0, 1.0, 0.3], [0.0, 0.0, 1.0]])
    B = np.eye(3)[:, :2]
    G = np.array([[1.0, 1, 0], [0, 1, 1], [1, 0, 1]])
    x0 = np.array([0.5, -0.4, 0.3])
    ip = (np.eye(2), -np.ones(2), np.ones(2))
    ref_dist = ("polytopic", G, -0.05 * np.ones(3), 0.05 * np.ones(3))

    def mpc(d):
        return SLSMPC(slspy.LTISystem(A=A, B2=B), horizon=5, locality=d,
                      input_constraints=[LinearConstraint(ip[0], lower=ip[1], upper=ip[2])],
                      disturbance=PolytopicDisturbance(G, lower=-0.05, upper=0.05))

    with pytest.raises(AssertionError, match="infeasible"):  # reference() asserts an optimal status
        reference(A, B, np.eye(3), np.eye(2), 5, x0, inputs=ip, d=1, dist=ref_dist)
    with pytest.raises(InfeasibleError):
        mpc(1).solve(x0)
    want = reference(A, B, np.eye(3), np.eye(2), 5, x0, inputs=ip, d=2, dist=ref_dist)
    np.testing.assert_allclose(mpc(2).solve(x0).objective_value, want["value"], rtol=1e-6)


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


# -- disturbance sets ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("G,lower,upper", [
    (np.vstack([np.eye(2), -np.eye(2)]), None, [-1.0, -1.0, -1.0, -1.0]),  # w >= 1 and w <= -1
    (np.vstack([np.eye(2), np.eye(2)]), [0.1, 0.1, -1, -1], [1, 1, 0, 0]),  # [0.1, 1] and [-1, 0]
    (np.array([[1.0, 1.0], [-1.0, -1.0]]), None, [-1.0, -1.0]),  # coupled rows: w0 + w1 <= -1 and >= 1 (an LP)
    (np.array([[0.0, 0.0], [1.0, 0.0]]), [0.5, -1], [1.0, 1]),  # a zero row that excludes 0
])
def test_empty_polytopic_disturbance_is_refused(G, lower, upper):
    """PolytopicDisturbance(vstack([I, -I]), upper=-1) (an empty set) was accepted, and robust to an empty set
    made every constraint vacuous: SLSMPC(..., state |x| <= 1).solve([10, 0]) returned "optimal" with x = 10."""
    with pytest.raises(InvalidValueError, match="empty"):
        PolytopicDisturbance(G, lower=lower, upper=upper)


def test_degenerate_but_nonempty_disturbance_sets_are_accepted():
    """A point (lower = upper) and a coupled set that is not empty stay allowed."""
    PolytopicDisturbance(np.eye(2), lower=0.01, upper=0.01)
    PolytopicDisturbance(np.array([[1.0, 1.0], [1.0, -1.0]]), lower=[-0.1, 0.0], upper=[0.1, 0.0])


# -- DLMPC -----------------------------------------------------------------------------------------------------------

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


# -- controller --------------------------------------------------------------------------------------------------------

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


@pytest.mark.parametrize("y,error", [("abc", InvalidTypeError), ([np.nan] * 2, InvalidValueError),
                                     ([1.0, 2.0, 3.0], DimensionError), ([1 + 1j, 0.0], InvalidValueError)])
def test_controller_output_checks_the_measurement(y, error):
    """MPCController.output("abc") raised an untyped ValueError ("could not convert string to float")."""
    with pytest.raises(error):
        _two().controller().output(y)


def test_infeasible_message_with_soft_constraints_names_the_input_rows():
    """With soft_constraints=True an infeasible step (contradictory input rows) said "Use soft_constraints=True"."""
    mpc = _two(soft_constraints=True, state_constraints=_box(2, 1.0),
               input_constraints=[LinearConstraint([[1.0], [1.0]], lower=[1.0, -3.0], upper=[2.0, -2.0])])
    with pytest.raises(InfeasibleError, match=r"input_constraints\[0\] row") as info:
        mpc.solve([0.0, 0.0])
    assert "Use soft_constraints=True" not in str(info.value)
    assert "state_constraints" not in str(info.value)


# -- sizes ------------------------------------------------------------------------------------------------------------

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


# -- terminal set ---------------------------------------------------------------------------------------------------

def test_terminal_set_arguments_are_checked():
    """TerminalSet.maximal(..., tol="abc") raised an untyped ValueError, tol=True was accepted as 1.0,
    ts.contains(x, tol="x") an untyped UFuncTypeError; TerminalSet(F, f) with mismatched shapes was accepted and
    broke SLSMPC later (untyped broadcast ValueError); a 2e5-state plant an untyped MemoryError (dense copy)."""
    from slspy.mpc.terminal import TerminalSet

    A, B = np.array(TWO["A"]), np.array(TWO["B2"])
    sc = _box(2, 1.0)
    for tol, error in (("abc", InvalidTypeError), (True, InvalidTypeError), ([1e-9], InvalidTypeError),
                       (0.0, InvalidValueError)):
        with pytest.raises(error):
            TerminalSet.maximal(A, B, state_constraints=sc, tol=tol)
    ts = TerminalSet.maximal(A, B, state_constraints=sc, input_constraints=[LinearConstraint([[1.0]], lower=-2,
                                                                                             upper=2)])
    with pytest.raises(InvalidTypeError):
        ts.contains([0.0, 0.0], tol="x")
    with pytest.raises(DimensionError):
        TerminalSet(F=np.ones((2, 2)), f=np.ones(3), A_cl=np.eye(2), K=np.zeros((1, 2)))
    with pytest.raises(InvalidValueError):
        TerminalSet(F=np.full((2, 2), np.nan), f=np.ones(2), A_cl=np.eye(2), K=np.zeros((1, 2)))
    big = pendulum_chain(10**5)
    with pytest.raises(ResourceLimitError):
        TerminalSet.maximal(big.A, big.B2, state_constraints=[LinearConstraint(sp.identity(2 * 10**5,
                                                                                           format="csr"), upper=1)])


# -- plots ------------------------------------------------------------------------------------------------------------

def _run():
    plant = slspy.LTISystem(A=[[0.5]], B2=[[1.0]], x0=[1.0])
    return slspy.Simulator(system=plant, horizon=5).run()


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


# -- solver fallbacks ----------------------------------------------------------------------------------------------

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


# -- copies -----------------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("method", ["centralized", "admm"])
def test_mpc_and_controller_can_be_pickled_and_copied(method):
    """pickle.dumps(SLSMPC(...)) raised TypeError ("cannot pickle '_thread.lock'"), also copy.deepcopy; a solved
    one "Can't pickle local object". The compiled engine is rebuilt; a copied controller continues the run exactly
    like the original."""
    import copy
    import pickle

    plant = pendulum_chain(3, sparse=False)
    n = plant.A.shape[0]
    mpc = SLSMPC(plant, horizon=5, locality=2, method=method, state_constraints=_box(n, 1.0))
    ys = [np.full(n, 0.2), np.linspace(-0.3, 0.3, n), np.full(n, -0.1)]
    first = mpc.solve(ys[0])
    np.testing.assert_array_equal(pickle.loads(pickle.dumps(mpc)).solve(ys[0]).u, first.u)
    controller = mpc.controller()
    controller.update(ys[0], controller.output(ys[0]))
    copies = [pickle.loads(pickle.dumps(controller)), copy.deepcopy(controller)]
    for y in ys[1:]:
        u = controller.output(y)
        controller.update(y, u)
        for other in copies:
            np.testing.assert_array_equal(other.output(y), u)
            other.update(y, u)
    assert all(len(c.results) == 3 for c in copies)


def test_cost_checks_its_arguments():
    """mpc.cost(x_pred of shape (3, 4), ...) on a 2-state plant raised an untyped numpy ValueError (matmul)."""
    mpc = _two()
    with pytest.raises(DimensionError):
        mpc.cost(np.zeros((3, 4)), np.zeros((2, 1)))
    with pytest.raises(InvalidTypeError):
        mpc.cost("a", "b")
    x, u = np.array([[1.0, 2.0], [0.5, -1.0]]), np.array([[3.0]])
    assert mpc.cost(x, u) == pytest.approx(1 + 4 + 0.25 + 1 + 9)
