"""SLSMPC's infeasibility messages name the rows that cannot be met (or say that no row, or nothing known, is)."""

from __future__ import annotations

import numpy as np
import pytest
from mpc_reference import reference

import slspy
from slspy.exceptions import (
    InfeasibleError,
)
from slspy.mpc import SLSMPC, LinearConstraint, PolytopicDisturbance
from slspy.mpc.centralized import infeasible_rows

A2 = np.array([[1.0, 0.2], [0.1, 0.9]])
G2 = np.array([[1.0, 1.0], [1.0, -1.0]])  # |w1 + w2| <= 0.05, |w1 - w2| <= 0.05: max |w1| = max |w2| = 0.05


def _mpc(**kw):
    return SLSMPC(slspy.LTISystem(A=A2, B2=np.eye(2)), horizon=kw.pop("horizon", 3), method="centralized", **kw)


def _ref(x0, *, state, inputs=None, d=None, dist=True):
    return reference(A2, np.eye(2), np.eye(2), np.eye(2), 3, x0, state=state, inputs=inputs, d=d, maps=True,
                     dist=("polytopic", G2, -0.05 * np.ones(2), 0.05 * np.ones(2)) if dist else None)


def test_the_state_row_that_the_disturbance_alone_violates_is_named_and_the_others_are_not():
    # |x1(k)| <= 0.04 cannot hold for every w(k-1) (x1 moves by up to 0.05 alone); row 1 (|x2| <= 5) can
    x0 = np.array([0.3, -0.2])
    K, lo, up = np.eye(2), np.array([-0.04, -5.0]), np.array([0.04, 5.0])
    mpc = _mpc(state_constraints=[LinearConstraint(K, lower=lo, upper=up)],
               disturbance=PolytopicDisturbance(G2, lower=-0.05, upper=0.05))
    with pytest.raises(InfeasibleError) as info:
        mpc.solve(x0)
    message = str(info.value)
    assert "state_constraints[0] row 0" in message
    assert "row 1" not in message
    assert "soft_constraints=True" in message
    with pytest.raises(AssertionError, match="infeasible"):  # the reference agrees that it is infeasible
        _ref(x0, state=(K, lo, up))
    # and relaxing the named row alone makes it feasible
    _ref(x0, state=(K, np.array([-np.inf, -5.0]), np.array([np.inf, 5.0])))


def test_with_soft_state_constraints_only_the_input_rows_are_named():
    # u1(k) >= 1 and u1(k) <= -2 contradict each other; the state rows are soft and must not be blamed
    mpc = _mpc(soft_constraints=True, state_constraints=[LinearConstraint(np.eye(2), lower=-0.01, upper=0.01)],
               input_constraints=[LinearConstraint([[1.0, 0.0], [1.0, 0.0]], lower=[1.0, None],
                                                   upper=[None, -2.0])])
    with pytest.raises(InfeasibleError) as info:
        mpc.solve([0.5, 0.5])
    message = str(info.value)
    assert "input_constraints[0] row" in message
    assert "state_constraints" not in message
    assert "Use soft_constraints=True" not in message


def test_soft_constraints_without_input_constraints_never_blame_the_inputs():
    # locality 1 (diagonal maps, B2 = I) cannot cancel the off-diagonal of A: no maps exist at all
    with pytest.raises(AssertionError, match="infeasible"):
        _ref(np.array([1.0, 0.0]), state=(np.eye(2), -100 * np.ones(2), 100 * np.ones(2)), d=1)
    mpc = _mpc(soft_constraints=True, locality=1, state_constraints=[LinearConstraint(np.eye(2), lower=-100,
                                                                                      upper=100)],
               disturbance=PolytopicDisturbance(G2, lower=-0.05, upper=0.05))
    with pytest.raises(InfeasibleError) as info:
        mpc.solve([1.0, 0.0])
    message = str(info.value)
    assert "input" not in message
    assert "No constraint row is the cause" in message and "locality" in message


def test_soft_constraints_without_input_rows_are_feasible():
    # this problem was once reported "infeasible because of the input constraints" (it has none)
    mpc = _mpc(soft_constraints=True, horizon=4, state_constraints=[LinearConstraint(np.eye(2), lower=-100,
                                                                                      upper=100)],
               disturbance=PolytopicDisturbance(G2, lower=-0.05, upper=0.05))
    res = mpc.solve([0.0, 0.0])
    assert res.status == "optimal" and abs(res.objective_value) <= 1e-9 and res.max_slack <= 1e-9


def test_infeasible_rows_reports_the_phase_one_slack():
    # x1(1) = x1(0) + 0.2 x2(0) + 0.3 u1(0) >= 0.97 from x(0) = (1, 0) with |u| <= 0.1: the bound x1 <= 0.7 is
    # short at x(1) and x(2); softening the state row is cheaper than the input rows (gain 0.3), so the
    # phase-1 optimum softens only the state row (a unit of u1(0) buys 0.3 + 0.3 < 1), by the LP written here
    import cvxpy as cp
    import scipy.sparse as sp

    B = np.diag([0.3, 1.0])
    state = (sp.csr_array(np.array([[1.0, 0.0]])), np.array([-np.inf]), np.array([0.7]))
    inputs = (sp.csr_array(np.eye(2)), -0.1 * np.ones(2), 0.1 * np.ones(2))
    kind, found = infeasible_rows(A=sp.csr_array(A2), B2=sp.csr_array(B), horizon=3, locality=None,
                                  state_K=state, input_K=inputs, disturbance=None, terminal=None,
                                  x0=np.array([1.0, 0.0]), solver_options={})
    x = [np.array([1.0, 0.0])] + [cp.Variable(2) for _ in range(2)]
    u = [cp.Variable(2) for _ in range(2)]
    slack = cp.Variable(2, nonneg=True)
    t = cp.Variable((2, 2), nonneg=True)
    cons = [x[k + 1] == A2 @ x[k] + B @ u[k] for k in range(2)]
    cons += [x[k + 1][0] <= 0.7 + slack[k] for k in range(2)]
    cons += [cp.abs(u[k]) <= 0.1 + t[k] for k in range(2)]
    cp.Problem(cp.Minimize(cp.sum(slack) + cp.sum(t)), cons).solve(solver=cp.CLARABEL)
    assert np.all(t.value <= 1e-7) and np.all(slack.value > 0.1)
    assert kind == "rows"
    assert [f[:4] for f in found] == [("state", 0, "upper", 1), ("state", 0, "upper", 2)]
    np.testing.assert_allclose([f[4] for f in found], slack.value, atol=1e-6)


# -- soft constraints --------------------------------------------------------------------------------------------------


TWO = dict(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])


def _two(**kw):
    return SLSMPC(slspy.LTISystem(**TWO), horizon=kw.pop("horizon", 5), **kw)


def _box(n, bound):
    return [LinearConstraint(np.eye(n), lower=-bound, upper=bound)]


def test_infeasible_message_with_soft_constraints_names_the_input_rows():
    """With soft_constraints=True an infeasible step (contradictory input rows) said "Use soft_constraints=True"."""
    mpc = _two(soft_constraints=True, state_constraints=_box(2, 1.0),
               input_constraints=[LinearConstraint([[1.0], [1.0]], lower=[1.0, -3.0], upper=[2.0, -2.0])])
    with pytest.raises(InfeasibleError, match=r"input_constraints\[0\] row") as info:
        mpc.solve([0.0, 0.0])
    assert "Use soft_constraints=True" not in str(info.value)
    assert "state_constraints" not in str(info.value)
