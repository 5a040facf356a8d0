"""Terminal sets for SLS-MPC (slspy.mpc.terminal) against closed forms and brute-force simulation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from slspy.exceptions import (
    DimensionError,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
    NotSupportedError,
    ResourceLimitError,
)
from slspy.mpc import LinearConstraint, LocallyBoundedDisturbance, PolytopicDisturbance
from slspy.mpc.plants import pendulum_chain
from slspy.mpc.terminal import TerminalSet, lqr_gain


def _rotation(radius: float, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return radius * np.array([[c, -s], [s, c]])


BOX2 = LinearConstraint(np.eye(2), lower=-1.0, upper=1.0)
ZERO_B = np.zeros((2, 1))
ZERO_K = np.zeros((1, 2))


def test_scalar_set_is_the_tighter_of_state_and_input_bound():
    """x+ = 0.9 x + u, u = -0.5 x (closed loop 0.4): O = {|x| <= min(1, 0.3 / 0.5)} = {|x| <= 0.6}."""
    ts = TerminalSet.maximal(np.array([[0.9]]), np.array([[1.0]]), np.array([[-0.5]]),
                             state_constraints=LinearConstraint(np.eye(1), lower=-1, upper=1),
                             input_constraints=LinearConstraint(np.eye(1), lower=-0.3, upper=0.3))
    assert ts.contains(np.array([0.6 - 1e-7])) and ts.contains(np.array([-0.6 + 1e-7]))
    assert not ts.contains(np.array([0.6 + 1e-6])) and not ts.contains(np.array([-0.6 - 1e-6]))
    assert ts.gauge(np.array([0.3])) == pytest.approx(0.5, abs=1e-12)
    assert ts.is_invariant()


@pytest.mark.parametrize("angle", [0.4, 1.3])
def test_nominal_set_equals_brute_force_membership(angle):
    """x in O_inf iff the trajectory A^k x stays in the box (checked here by simulating 400 steps)."""
    A = _rotation(0.95, angle)
    ts = TerminalSet.maximal(A, ZERO_B, ZERO_K, state_constraints=BOX2)
    assert ts.steps >= 2  # a rotation needs more than the toolbox's one precursor step
    rng = np.random.default_rng(3)
    points = rng.uniform(-1, 1, size=(600, 2))
    traj, inside = points.copy(), np.ones(len(points), dtype=bool)
    for _ in range(400):  # all points at once
        inside &= np.max(np.abs(traj), axis=1) <= 1 + 1e-12
        traj = traj @ A.T
    margin = np.max(points @ ts.F.T - ts.f, axis=1)
    clear = np.abs(margin) > 1e-6  # away from the boundary the two tests must agree
    assert clear.sum() > 500 and inside[clear].any() and not inside[clear].all()
    assert np.array_equal((margin <= 0)[clear], inside[clear])
    assert all(ts.contains(x) == (m <= 0) for x, m in zip(points[clear][:50], margin[clear][:50]))
    assert ts.is_invariant()


def test_one_precursor_set_is_not_invariant_but_the_maximal_set_is():
    """The toolbox's terminal_set.m keeps the rows of steps 0 and 1 only; for a rotation that set is not invariant."""
    A = _rotation(0.98, 0.3)
    H = np.vstack([np.eye(2), -np.eye(2)])
    h = np.ones(4)
    precursor = TerminalSet(F=np.vstack([H, H @ A]), f=np.concatenate([h, h]), A_cl=A, K=ZERO_K)
    assert precursor.invariance_margin() > 1e-3
    assert not precursor.is_invariant()
    full = TerminalSet.maximal(A, ZERO_B, ZERO_K, state_constraints=BOX2)
    assert full.invariance_margin() <= 1e-9


@pytest.mark.parametrize("kind", ["polytopic", "locally_bounded"])
def test_robust_set_keeps_every_sampled_disturbance_inside(kind):
    """Starting anywhere in the robust set, disturbance sequences (vertices and uniform samples) never leave it."""
    A = _rotation(0.8, 0.9)
    if kind == "polytopic":
        dist = PolytopicDisturbance(np.eye(2), lower=-0.05, upper=0.05)
    else:
        dist = LocallyBoundedDisturbance(sigma=0.05)
    ts = TerminalSet.maximal(A, ZERO_B, ZERO_K, state_constraints=BOX2, disturbance=dist)
    assert ts.is_invariant()
    nominal = TerminalSet.maximal(A, ZERO_B, ZERO_K, state_constraints=BOX2)
    rng = np.random.default_rng(0)
    # vertices of the robust set's description: points on its boundary, from LPs in random directions
    from scipy.optimize import linprog

    starts = []
    for _ in range(40):
        c = rng.normal(size=2)
        res = linprog(-c, A_ub=ts.F, b_ub=ts.f, bounds=(None, None), method="highs")
        starts.append(res.x)
        assert nominal.contains(res.x)  # the robust set lies inside the nominal one
    for x0 in starts:
        for trial in range(10):
            x = x0.copy()
            for _ in range(60):
                if kind == "polytopic":
                    w = 0.05 * (rng.choice([-1.0, 1.0], size=2) if trial % 2 else rng.uniform(-1, 1, size=2))
                else:
                    w = rng.normal(size=2)
                    w *= 0.05 / np.linalg.norm(w) * (1.0 if trial % 2 else rng.uniform())
                x = A @ x + w
                assert ts.contains(x, tol=1e-7)


def test_robust_scalar_closed_form_and_empty_set():
    """x+ = 0.5 x + w, |x| <= 1: O = {|x| <= 1} when |w| <= 0.5 (= 1 - 0.5), empty beyond."""
    A, B, K = np.array([[0.5]]), np.array([[1.0]]), np.array([[0.0]])
    box = LinearConstraint(np.eye(1), lower=-1, upper=1)
    ts = TerminalSet.maximal(A, B, K, state_constraints=box, disturbance=PolytopicDisturbance(np.eye(1), lower=-0.4,
                                                                                              upper=0.4))
    assert ts.contains(np.array([1.0])) and not ts.contains(np.array([1.0 + 1e-6]))
    with pytest.raises(InfeasibleError, match="disturbance"):
        TerminalSet.maximal(A, B, K, state_constraints=box,
                            disturbance=PolytopicDisturbance(np.eye(1), lower=-0.6, upper=0.6))


def test_gauge_is_the_minkowski_functional():
    A = _rotation(0.95, 0.7)
    ts = TerminalSet.maximal(A, ZERO_B, ZERO_K, state_constraints=BOX2)
    rng = np.random.default_rng(1)
    for x in rng.normal(size=(20, 2)):
        lo, hi = 0.0, 100.0  # bisection on membership of x / lambda
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if ts.contains(x / mid, tol=0.0) else (mid, hi)
        assert ts.gauge(x) == pytest.approx(hi, rel=1e-9)


def test_lqr_gain_matches_riccati_iteration():
    A = np.array([[1.1, 0.2], [0.0, 0.9]])
    B = np.array([[0.0], [1.0]])
    P = np.eye(2)
    for _ in range(2000):  # value iteration of the Riccati recursion
        P = A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(1.0 + B.T @ P @ B, B.T @ P @ A) + np.eye(2)
    K_ref = -np.linalg.solve(1.0 + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(lqr_gain(A, B), K_ref, rtol=1e-9, atol=1e-12)
    ts = TerminalSet.maximal(A, B, state_constraints=BOX2,
                             input_constraints=LinearConstraint(np.eye(1), lower=-0.5, upper=0.5))
    np.testing.assert_allclose(ts.K, K_ref, rtol=1e-9, atol=1e-12)
    assert ts.is_invariant()
    # every point of the set keeps state and input constraints along the LQR closed loop
    from scipy.optimize import linprog

    for c in np.random.default_rng(2).normal(size=(20, 2)):
        x = linprog(-c, A_ub=ts.F, b_ub=ts.f, bounds=(None, None), method="highs").x
        for _ in range(100):
            assert np.max(np.abs(x)) <= 1 + 1e-7 and abs((K_ref @ x).item()) <= 0.5 + 1e-7
            x = (A + B @ K_ref) @ x


def test_bad_input_is_typed():
    A = _rotation(0.9, 0.5)
    with pytest.raises(InvalidValueError, match="spectral radius"):
        TerminalSet.maximal(_rotation(1.1, 0.5), ZERO_B, ZERO_K, state_constraints=BOX2)
    with pytest.raises(InvalidValueError, match="no finite constraint"):
        TerminalSet.maximal(A, ZERO_B, ZERO_K)
    with pytest.raises(DimensionError, match="K must have shape"):
        TerminalSet.maximal(A, ZERO_B, np.zeros((2, 2)), state_constraints=BOX2)
    with pytest.raises(InvalidTypeError, match="disturbance"):
        TerminalSet.maximal(A, ZERO_B, ZERO_K, state_constraints=BOX2, disturbance="box")
    with pytest.raises(InvalidTypeError, match="state_constraints"):
        TerminalSet.maximal(A, ZERO_B, ZERO_K, state_constraints=[np.eye(2)])
    with pytest.raises(NotSupportedError, match="max_steps"):
        TerminalSet.maximal(_rotation(0.99, 0.3), ZERO_B, ZERO_K, state_constraints=BOX2, max_steps=1)
    with pytest.raises(NotSupportedError, match="max_rows"):
        TerminalSet.maximal(_rotation(0.99, 0.3), ZERO_B, ZERO_K, state_constraints=BOX2, max_rows=6)
    unpruned = TerminalSet.maximal(_rotation(0.98, 0.3), ZERO_B, ZERO_K, state_constraints=BOX2, prune=False)
    pruned = TerminalSet.maximal(_rotation(0.98, 0.3), ZERO_B, ZERO_K, state_constraints=BOX2)
    assert pruned.F.shape[0] <= unpruned.F.shape[0]
    for c in np.random.default_rng(4).normal(size=(10, 2)):  # the same set: equal support functions
        from scipy.optimize import linprog

        a = linprog(-c, A_ub=pruned.F, b_ub=pruned.f, bounds=(None, None), method="highs").fun
        b = linprog(-c, A_ub=unpruned.F, b_ub=unpruned.f, bounds=(None, None), method="highs").fun
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12)
    with pytest.raises(InvalidValueError, match="unbounded"):
        TerminalSet.maximal(A, ZERO_B, ZERO_K, state_constraints=BOX2,
                            disturbance=PolytopicDisturbance(np.array([[1.0, 0.0]]), lower=-0.1, upper=0.1))
    with pytest.raises(InvalidValueError, match="stabilizing"):
        lqr_gain(np.diag([2.0, 0.5]), np.array([[0.0], [1.0]]))
    ts = TerminalSet.maximal(A, ZERO_B, ZERO_K, state_constraints=BOX2)
    with pytest.raises(DimensionError):
        ts.contains(np.zeros(3))
    with pytest.raises(InvalidValueError):
        ts.gauge(np.array([np.nan, 0.0]))
    with pytest.raises(ValueError):
        ts.F[0, 0] = 5.0  # read-only


# -- the terminal set in SLS-MPC ---------------------------------------------------------------------------------

def _double_integrator():
    import slspy

    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    return slspy.LTISystem(A=A, B2=B), A, B


SC = [LinearConstraint(np.eye(2), lower=-1, upper=1)]
IC = [LinearConstraint([[1.0]], lower=-2, upper=2)]


@pytest.mark.parametrize("weight", [0.0, 3.0])
@pytest.mark.parametrize("kind", ["nominal", "polytopic", "locally_bounded"])
def test_terminal_constraint_and_gauge_cost_match_the_reference(kind, weight):
    """SLSMPC with terminal_set equals a plain cvxpy problem with F x(T-1) <= f (and the gauge cost) added."""
    from mpc_reference import reference

    from slspy.mpc import SLSMPC

    plant, A, B = _double_integrator()
    dist = {"nominal": None, "polytopic": PolytopicDisturbance(np.eye(2), lower=-0.01, upper=0.02),
            "locally_bounded": LocallyBoundedDisturbance(sigma=0.01)}[kind]
    ref_dist = {"nominal": None, "polytopic": ("polytopic", np.eye(2), -0.01 * np.ones(2), 0.02 * np.ones(2)),
                "locally_bounded": ("locally_bounded", 0.01)}[kind]
    ts = TerminalSet.maximal(A, B, state_constraints=SC, input_constraints=IC, disturbance=dist)
    x0 = np.array([0.6, 0.6])
    T = 8
    free = SLSMPC(plant, horizon=T, state_constraints=SC, input_constraints=IC, disturbance=dist).solve(x0)
    assert not ts.contains(free.x_pred[-1])  # without it the last state ends outside: the terminal set binds
    mpc = SLSMPC(plant, horizon=T, state_constraints=SC, input_constraints=IC, disturbance=dist, terminal_set=ts,
                 terminal_cost=weight)
    got = mpc.solve(x0)
    want = reference(A, B, np.eye(2), np.eye(1), T, x0, state=(np.eye(2), -np.ones(2), np.ones(2)),
                     inputs=(np.eye(1), -2 * np.ones(1), 2 * np.ones(1)), dist=ref_dist,
                     maps=kind != "nominal", terminal=(ts.F, ts.f, weight))
    assert got.objective_value == pytest.approx(want["value"], rel=1e-6, abs=1e-8)
    np.testing.assert_allclose(got.u_pred, want["u"], atol=1e-5)
    assert ts.contains(got.x_pred[-1], tol=1e-6)


def test_robust_closed_loop_with_terminal_set_stays_feasible_and_inside():
    """Recursive feasibility: from a feasible state, every step of the robust closed loop is feasible (vertices)."""
    from slspy.mpc import SLSMPC

    plant, A, B = _double_integrator()
    dist = PolytopicDisturbance(np.eye(2), lower=-0.02, upper=0.02)
    ts = TerminalSet.maximal(A, B, state_constraints=SC, input_constraints=IC, disturbance=dist)
    mpc = SLSMPC(plant, horizon=5, state_constraints=SC, input_constraints=IC, disturbance=dist, terminal_set=ts)
    rng = np.random.default_rng(7)
    for x0 in ([0.8, 0.5], [-0.9, 0.7]):
        x = np.array(x0)
        for _ in range(25):
            res = mpc.solve(x)
            assert ts.contains(res.x_pred[-1], tol=1e-6)
            x = A @ x + B @ res.u + 0.02 * rng.choice([-1.0, 1.0], size=2)
            assert np.max(np.abs(x)) <= 1 + 1e-7 and abs(res.u.item()) <= 2 + 1e-7


def test_terminal_arguments_are_checked():
    from slspy.mpc import SLSMPC

    plant, A, B = _double_integrator()
    ts = TerminalSet.maximal(A, B, state_constraints=SC, input_constraints=IC)
    with pytest.raises(InvalidTypeError, match="TerminalSet"):
        SLSMPC(plant, horizon=4, terminal_set=(ts.F, ts.f))
    with pytest.raises(InvalidValueError, match="terminal_cost"):
        SLSMPC(plant, horizon=4, terminal_cost=1.0)
    with pytest.raises(InvalidValueError, match="terminal_cost"):
        SLSMPC(plant, horizon=4, terminal_set=ts, terminal_cost=-1.0)
    with pytest.raises(NotSupportedError, match="centralized"):
        SLSMPC(plant, horizon=4, locality=1, terminal_set=ts, method="admm")
    other = TerminalSet.maximal(np.array([[0.5]]), np.array([[1.0]]), np.array([[0.0]]),
                                state_constraints=LinearConstraint(np.eye(1), lower=-1, upper=1))
    with pytest.raises(DimensionError, match="states"):
        SLSMPC(plant, horizon=4, terminal_set=other)
    shifted = TerminalSet(F=ts.F, f=ts.f - 2 * np.abs(ts.f).max(), A_cl=ts.A_cl, K=ts.K)  # 0 outside the set
    with pytest.raises(InvalidValueError, match="interior"):
        SLSMPC(plant, horizon=4, terminal_set=shifted, terminal_cost=1.0)


# -- bad arguments -----------------------------------------------------------------------------------------------------


TWO = dict(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])


def _box(n, bound):
    return [LinearConstraint(np.eye(n), lower=-bound, upper=bound)]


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
