"""Robust SLS-MPC with a coupled polytopic disturbance set: the exact LP-duality tightening.

The references are plain cvxpy problems (``mpc_reference.reference``): disturbance-feedback maps ``Phi^{k,i}``
written as full matrices, every constraint row tightened by ``xi' gbar`` with ``xi >= 0``, ``Gbar' xi =
(h' Phi)'`` and no restriction on ``xi`` (LP duality: exact).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mpc_reference import TIGHT, reference

import slspy
from slspy.exceptions import (
    InfeasibleError,
)
from slspy.mpc import SLSMPC, LinearConstraint, PolytopicDisturbance

# the plant that showed the defect: 2 states, fully actuated, and a set whose rows both touch both entries of w
A2 = np.array([[1.0, 0.2], [0.1, 0.9]])
G2 = np.array([[1.0, 1.0], [1.0, -1.0]])
# an unstable 3-state chain; G couples entries 0 and 1 (one component) and bounds entry 2 alone
A3 = np.array([[1.2, 0.3, 0.0], [0.3, 1.1, 0.3], [0.0, 0.3, 1.05]])
G3 = np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
# a 4-state chain; the rows of G link the whole chain (one component)
A4 = np.array([[0.9, 0.2, 0.0, 0.0], [0.2, 1.0, 0.2, 0.0], [0.0, 0.2, 1.0, 0.2], [0.0, 0.0, 0.2, 0.9]])
G4 = np.eye(4) + np.eye(4, k=1)


def _box(n, bound):
    return (np.eye(n), -bound * np.ones(n), bound * np.ones(n))


def _mpc(A, G, bound, *, horizon, locality, state, inputs=None, method="centralized", **kw):
    n = A.shape[0]
    plant = slspy.LTISystem(A=A, B2=np.eye(n))
    options = dict(solver_options=TIGHT) if method == "centralized" else {}
    return SLSMPC(plant, horizon=horizon, locality=locality, method=method,
                  state_constraints=[LinearConstraint(state[0], lower=state[1], upper=state[2])],
                  input_constraints=[] if inputs is None else [LinearConstraint(inputs[0], lower=inputs[1],
                                                                                upper=inputs[2])],
                  disturbance=PolytopicDisturbance(G, lower=-bound, upper=bound), **options, **kw)


def _reference(A, G, bound, x0, *, horizon, locality, state, inputs=None, dist=True):
    n = A.shape[0]
    lo, up = -bound * np.ones(G.shape[0]), bound * np.ones(G.shape[0])
    return reference(A, np.eye(n), np.eye(n), np.eye(n), horizon, x0, state=state, inputs=inputs, d=locality,
                     dist=("polytopic", G, lo, up) if dist else None, maps=True)


def _check(res, want):
    assert res.status == "optimal"
    np.testing.assert_allclose(res.objective_value, want["value"], rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(res.u_pred, want["u"], atol=1e-6)


# -- the coupled example and the closed form -----------------------------------------------------------------------


@pytest.mark.parametrize("locality", [None, 2])
def test_a_coupled_set_is_feasible_with_optimum_zero_at_the_origin(locality):
    # x0 = 0, constraints of +-100: u = 0 keeps the nominal prediction at 0, so the optimum is 0
    res = _mpc(A2, G2, 0.05, horizon=4, locality=locality, state=_box(2, 100.0), inputs=_box(2, 100.0)).solve([0, 0])
    assert res.status == "optimal"
    assert abs(res.objective_value) <= 1e-9
    np.testing.assert_allclose(res.u_pred, 0.0, atol=1e-7)


@pytest.mark.parametrize("locality", [None, 2])
def test_the_first_step_tightening_is_the_support_function_of_the_set(locality):
    # {|w1 + w2| <= 0.05, |w1 - w2| <= 0.05}: max w1 = 0.05 (at w = (0.05, 0)), so |x1(1)| <= b robustly needs
    # b >= 0.05 (x(1) = u(0) + w(0) from x(0) = 0); the reachable-rows rule gave this row no multiplier at all
    ok = _mpc(A2, G2, 0.05, horizon=2, locality=locality, state=(np.array([[1.0, 0.0]]), [-0.0501], [0.0501]))
    assert ok.solve([0.0, 0.0]).status == "optimal"
    bad = _mpc(A2, G2, 0.05, horizon=2, locality=locality, state=(np.array([[1.0, 0.0]]), [-0.0499], [0.0499]))
    with pytest.raises(InfeasibleError):
        bad.solve([0.0, 0.0])


# -- against the reference ----------------------------------------------------------------------------------------


# state bounds 0.01 above the largest |x_j(k)| of the unconstrained nominal prediction: the tightening binds
CASES = {
    "two_states": (A2, G2, 0.05, np.array([1.0, -0.5]), _box(2, 0.367), _box(2, 2.0), 4),
    "unstable_chain": (A3, G3, 0.04, np.array([0.8, -0.6, 0.5]), _box(3, 0.293), None, 4),
    "linked_chain": (A4, G4, 0.03, np.array([0.7, -0.5, 0.4, 0.6]), _box(4, 0.244), _box(4, 0.8), 4),
}


@pytest.mark.parametrize("locality", [None, 2])
@pytest.mark.parametrize("name", sorted(CASES))
def test_coupled_sets_match_the_lp_duality_reference(name, locality):
    A, G, bound, x0, state, inputs, T = CASES[name]
    want = _reference(A, G, bound, x0, horizon=T, locality=locality, state=state, inputs=inputs)
    nominal = _reference(A, G, bound, x0, horizon=T, locality=locality, state=state, inputs=inputs, dist=False)
    assert want["value"] > nominal["value"] * (1 + 1e-4)  # the tightening binds
    _check(_mpc(A, G, bound, horizon=T, locality=locality, state=state, inputs=inputs).solve(x0), want)


@pytest.mark.parametrize("name", ["unstable_chain", "linked_chain"])
def test_robust_dlmpc_on_coupled_sets_matches_the_centralized_answer(name):
    A, G, bound, x0, state, inputs, T = CASES[name]
    want = _reference(A, G, bound, x0, horizon=T, locality=2, state=state, inputs=inputs)
    got = _mpc(A, G, bound, horizon=T, locality=2, state=state, inputs=inputs, method="admm",
               admm_options=dict(tolerance=1e-7, max_iterations=20000)).solve(x0)
    assert got.status == "optimal"
    assert abs(got.objective_value - want["value"]) <= 1e-4 * want["value"]
    np.testing.assert_allclose(got.u, want["u0"], atol=1e-3)


# -- random small coupled sets ------------------------------------------------------------------------------------


@st.composite
def _coupled_problems(draw):
    n = draw(st.sampled_from([2, 3]))
    rows = []
    for _ in range(draw(st.integers(n, n + 1))):
        i, j = draw(st.lists(st.integers(0, n - 1), min_size=2, max_size=2, unique=True))
        row = np.zeros(n)
        row[i] = draw(st.sampled_from([-2.0, -1.0, 1.0, 2.0]))
        row[j] = draw(st.sampled_from([-1.0, 0.5, 1.0]))
        rows.append(row)
    G = np.array(rows)
    off = np.array(draw(st.lists(st.sampled_from([-0.3, 0.0, 0.2, 0.4]), min_size=n * n, max_size=n * n)))
    A = 1.05 * np.eye(n) + off.reshape(n, n) * (1 - np.eye(n))
    locality = draw(st.sampled_from([None, 2]))
    if locality is not None and n == 3:  # a chain: the locality restricts the maps
        A[0, 2] = A[2, 0] = 0.0
    x0 = np.array(draw(st.lists(st.sampled_from([-0.8, -0.3, 0.0, 0.5, 0.9]), min_size=n, max_size=n)))
    bound = draw(st.sampled_from([0.02, 0.05]))
    return A, G, bound, x0, locality


@settings(max_examples=10, deadline=None, database=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(_coupled_problems())
def test_random_coupled_sets_match_the_reference(problem):
    A, G, bound, x0, locality = problem
    n = A.shape[0]
    if np.linalg.matrix_rank(G) < n:  # an unbounded set: every constrained direction it reaches is infeasible
        G = np.vstack([G, np.eye(n)[:1]])
        if np.linalg.matrix_rank(G) < n:
            G = np.vstack([G, np.eye(n)])
    state, inputs = _box(n, 1.0), _box(n, 2.0)
    mpc = _mpc(A, G, bound, horizon=3, locality=locality, state=state, inputs=inputs)
    try:
        want = _reference(A, G, bound, x0, horizon=3, locality=locality, state=state, inputs=inputs)
    except AssertionError:  # the reference is infeasible: so must slspy be
        with pytest.raises(InfeasibleError):
            mpc.solve(x0)
        return
    _check(mpc.solve(x0), want)


def test_the_memory_estimate_counts_the_multipliers_of_a_linked_set(monkeypatch):
    """A G whose rows link the whole chain gives every constraint row multipliers on all of it: refused up front
    (centralized and DLMPC), not built until the machine runs out of memory."""
    import time

    import scipy.sparse as sp

    import slspy._validation as validation
    from slspy.exceptions import ResourceLimitError
    from slspy.mpc.centralized import memory_estimate
    from slspy.mpc.plants import pendulum_chain

    monkeypatch.setattr(validation, "available_memory", lambda: 64e9)  # a machine with 64 GB free
    plant = pendulum_chain(500)
    n = 2 * 500
    state = [LinearConstraint(sp.identity(n, format="csr"), lower=-1.0, upper=1.0)]
    linked = PolytopicDisturbance(sp.identity(n) + sp.eye(n, k=1), lower=-0.01, upper=0.01)
    box = PolytopicDisturbance(sp.identity(n), lower=-0.01, upper=0.01)
    mpc = SLSMPC(plant, horizon=10, locality=3, state_constraints=state, disturbance=linked, method="centralized")
    for method in ("centralized", "admm"):
        start = time.perf_counter()
        with pytest.raises(ResourceLimitError, match="would need"):
            SLSMPC(plant, horizon=10, locality=3, state_constraints=state, disturbance=linked,
                   method=method).solve(np.zeros(n))
        assert time.perf_counter() - start < 10.0
    # the multipliers: (T - 1) T / 2 = 45 blocks, 2 n signed state rows, each with all 2 n signed rows of G
    rows = signed = 2 * n
    args = dict(horizon=10, locality=3, state_rows=mpc._signed()[0], input_rows=mpc._signed()[1])
    extra = memory_estimate(mpc.A, mpc.B2, disturbance=linked, **args) - memory_estimate(mpc.A, mpc.B2,
                                                                                          disturbance=box, **args)
    assert extra >= 45 * rows * signed * 1000.0  # at least 1 kB per multiplier (cvxpy and Clarabel data)


# -- a coupled polytope without an allowed multiplier ------------------------------------------------------------------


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
