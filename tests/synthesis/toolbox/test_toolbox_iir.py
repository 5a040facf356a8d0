"""Localized infinite-horizon (IIR) H2 by columns (the toolbox's ``h2_sls``, corrected).

References written here from the definitions: scipy's DARE for the centralized LQR cost (a lower bound), the
FIR localized H2 problem as a cvxpy program per column (an upper bound that must approach the IIR value), the
free-end finite-horizon localized LQR as an equality-constrained least-squares problem solved through its KKT
system (a lower bound that approaches it from below), and a simulation of each column's loop on the full plant.
"""

from __future__ import annotations

import json
from pathlib import Path

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg as la

from slspy import LTISystem
from slspy.exceptions import DimensionError, InfeasibleError, InvalidTypeError, InvalidValueError, SLSpyError
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.sls.iir import column_iir_lqr, localized_iir_h2

DATA = Path(__file__).resolve().parents[3] / "examples" / "data" / "toolbox_examples.json"


def _entry(name):
    e = json.loads(DATA.read_text(encoding="utf-8"))["examples"][name]
    return (np.array(e["A"]), np.array(e["B2"]), np.array(e["Q_sqrt"]), np.array(e["R_sqrt"]),
            int(e["locality_d"]))


@pytest.fixture(scope="module")
def full():
    return _entry("iir_h2_full")


@pytest.fixture(scope="module")
def half():
    return _entry("iir_h2_half")


def _coupled_chain(diagonal=0.4, coupling=0.3):
    """6-state chain whose actuator k also pushes state k+1 (leakage through the inputs: B_OU != 0)."""
    n = 6
    A = diagonal * np.eye(n) + coupling * (np.eye(n, k=1) + np.eye(n, k=-1))
    B2 = np.eye(n) + 0.5 * np.eye(n, k=-1)
    Q_sqrt = np.diag(np.linspace(1.0, 2.0, n))
    R_sqrt = 0.7 * np.eye(n) + 0.1 * np.eye(n, k=1)
    return A, B2, Q_sqrt, R_sqrt, 2


# -- independent references ------------------------------------------------------------------------------------
def supports(A, B2, d):
    """Patch states (C^(d-1), C = |A| > 0) and their actuators, per column, by repeated boolean products."""
    C = (np.abs(A) > 0).astype(int)
    L = np.eye(A.shape[0], dtype=int)
    for _ in range(d - 1):
        L = ((C @ L) > 0).astype(int)
    Lu = ((np.abs(B2).T > 0).astype(int) @ L) > 0
    return [(np.flatnonzero(L[:, j]), np.flatnonzero(Lu[:, j])) for j in range(A.shape[0])]


def fir_column_cvxpy(A, B2, Q_sqrt, R_sqrt, S, U, j, horizon):
    """FIR localized column: x(1) = e_j, x(T+1) = 0, x on S and u on U; the optimal cost or inf."""
    n, m = B2.shape
    X, V = cp.Variable((n, horizon)), cp.Variable((m, horizon))
    cons = [X[:, 0] == np.eye(n)[:, j]]
    cons += [X[:, t + 1] == A @ X[:, t] + B2 @ V[:, t] for t in range(horizon - 1)]
    cons += [A @ X[:, horizon - 1] + B2 @ V[:, horizon - 1] == 0]
    out_s, out_u = np.setdiff1d(np.arange(n), S), np.setdiff1d(np.arange(m), U)
    if out_s.size:
        cons.append(X[out_s, :] == 0)
    if out_u.size:
        cons.append(V[out_u, :] == 0)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(Q_sqrt @ X) + cp.sum_squares(R_sqrt @ V)), cons)
    prob.solve(solver=cp.CLARABEL)
    return prob.value if prob.status == cp.OPTIMAL else np.inf


def free_end_lower_bound(A, B2, Q_sqrt, R_sqrt, S, U, j, horizon):
    """min sum_{t=1..T} cost with x on S and u on U at every step, x(T+1) free (but on S): a lower bound."""
    n, m = B2.shape
    X, V = cp.Variable((n, horizon + 1)), cp.Variable((m, horizon))
    cons = [X[:, 0] == np.eye(n)[:, j]]
    cons += [X[:, t + 1] == A @ X[:, t] + B2 @ V[:, t] for t in range(horizon)]
    out_s, out_u = np.setdiff1d(np.arange(n), S), np.setdiff1d(np.arange(m), U)
    if out_s.size:
        cons.append(X[out_s, :] == 0)
    if out_u.size:
        cons.append(V[out_u, :] == 0)
    prob = cp.Problem(cp.Minimize(cp.sum_squares(Q_sqrt @ X[:, :horizon]) + cp.sum_squares(R_sqrt @ V)), cons)
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return float(prob.value)


def lqr_cost(A, B2, Q_sqrt, R_sqrt):
    return float(np.trace(la.solve_discrete_are(A, B2, Q_sqrt.T @ Q_sqrt, R_sqrt.T @ R_sqrt)))


# -- the bracket: centralized LQR <= IIR <= FIR -----------------------------------------------------------------
def test_full_chain_between_lqr_and_fir_and_fir_approaches_from_above(full):
    A, B2, Q_sqrt, R_sqrt, d = full
    iir = localized_iir_h2(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, d=d).cost
    assert iir > lqr_cost(A, B2, Q_sqrt, R_sqrt) + 0.5  # locality costs something here
    plant = LTISystem.from_plant(A, B2, Q=Q_sqrt.T @ Q_sqrt, R=R_sqrt.T @ R_sqrt)
    gaps = []
    for horizon in (3, 5, 10, 20):
        fir = (SLS(horizon=horizon) + H2() + Locality(d=d, comm_speed=10.0)).solve(plant).objective_value
        assert fir >= iir * (1 - 1e-9)
        gaps.append(fir - iir)
    assert all(b <= a + 1e-9 * iir for a, b in zip(gaps, gaps[1:]))  # non-increasing
    assert gaps[-1] <= 1e-8 * iir and gaps[0] > 1e-6  # reaches the IIR value, not there from the start


def test_full_chain_columns_against_cvxpy_fir_and_free_end_bound(full):
    A, B2, Q_sqrt, R_sqrt, d = full
    res = localized_iir_h2(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, d=d)
    for j, (S, U) in enumerate(supports(A, B2, d)):
        col = res.columns[j]
        assert col.states.tolist() == S.tolist() and col.inputs.tolist() == U.tolist()
        upper = fir_column_cvxpy(A, B2, Q_sqrt, R_sqrt, S, U, j, 15)
        lower = free_end_lower_bound(A, B2, Q_sqrt, R_sqrt, S, U, j, 40)
        assert lower <= col.cost * (1 + 1e-9) and col.cost <= upper * (1 + 1e-7)
        assert upper - lower <= 1e-6 * col.cost


def test_half_actuated_iir_finite_while_fir_infeasible(half):
    A, B2, Q_sqrt, R_sqrt, d = half
    res = localized_iir_h2(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, d=d)
    assert res.cost > lqr_cost(A, B2, Q_sqrt, R_sqrt)
    sup = supports(A, B2, d)
    for j in (0, 4, 6):  # locality alone fixes these columns to a decaying mode that never reaches zero
        assert res.columns[j].free_inputs == 0
    for j in (4, 6):  # (column 0 decays as 0.3^t: numerically at rest after 20 steps)
        assert fir_column_cvxpy(A, B2, Q_sqrt, R_sqrt, *sup[j], j, 20) == np.inf
    # column 0 in closed form: x_2 = 0 forces x_1 = 0, so u = -1.2 x_0 and x_0(t) = 0.3^(t-1)
    assert res.columns[0].cost == pytest.approx((1 + 1.44) / (1 - 0.09), rel=1e-12)
    # columns 4 and 6: x_{j+-1} = 0, u_{j+-1} = -1.2 x_j, x_j(t) = (-0.9)^(t-1)
    assert res.columns[4].cost == pytest.approx((1 + 2 * 1.44) / (1 - 0.81), rel=1e-12)
    with pytest.raises(InfeasibleError):
        plant = LTISystem.from_plant(A, B2, Q=Q_sqrt.T @ Q_sqrt, R=R_sqrt.T @ R_sqrt)
        (SLS(horizon=5) + H2() + Locality(d=d, comm_speed=10.0)).solve(plant)


def test_half_actuated_columns_against_free_end_bound(half):
    A, B2, Q_sqrt, R_sqrt, d = half
    res = localized_iir_h2(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, d=d)
    for j, (S, U) in enumerate(supports(A, B2, d)):
        lower = free_end_lower_bound(A, B2, Q_sqrt, R_sqrt, S, U, j, 120)
        assert lower <= res.columns[j].cost * (1 + 1e-9)
        assert res.columns[j].cost - lower <= 1e-7 * res.columns[j].cost


def test_leakage_through_inputs_against_cvxpy():
    A, B2, Q_sqrt, R_sqrt, d = _coupled_chain()
    res = localized_iir_h2(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, d=d)
    assert res.cost >= lqr_cost(A, B2, Q_sqrt, R_sqrt)
    for j, (S, U) in enumerate(supports(A, B2, d)):
        upper = fir_column_cvxpy(A, B2, Q_sqrt, R_sqrt, S, U, j, 30)
        lower = free_end_lower_bound(A, B2, Q_sqrt, R_sqrt, S, U, j, 60)
        cost = res.columns[j].cost
        assert lower <= cost * (1 + 1e-9) and cost <= upper * (1 + 1e-7)
        assert cost - lower <= 1e-7 * cost


# -- each column's law, simulated on the full plant -------------------------------------------------------------
@pytest.mark.parametrize("which", ["full", "half", "coupled"])
def test_column_responses_are_achievable_local_and_cost_what_they_say(which, full, half):
    A, B2, Q_sqrt, R_sqrt, d = {"full": full, "half": half, "coupled": _coupled_chain()}[which]
    res = localized_iir_h2(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, d=d)
    steps = 400
    X, U = res.response(A, B2, steps=steps)  # (steps, n, n), (steps, m, n)
    n = A.shape[0]
    assert np.allclose(X[0], np.eye(n))
    for t in range(steps - 1):  # Phi_x[t+1] = A Phi_x[t] + B2 Phi_u[t]: the achievability equation
        assert np.abs(X[t + 1] - A @ X[t] - B2 @ U[t]).max() < 1e-10
    for j, (S, Uj) in enumerate(supports(A, B2, d)):
        assert not np.any(np.delete(X[:, :, j], S, axis=1)) and not np.any(np.delete(U[:, :, j], Uj, axis=1))
        cost = sum(np.sum((Q_sqrt @ X[t, :, j]) ** 2) + np.sum((R_sqrt @ U[t, :, j]) ** 2) for t in range(steps))
        assert cost == pytest.approx(res.columns[j].cost, rel=1e-9)
        # the gain reproduces the same inputs from the patch state
        assert np.allclose(U[:50, res.columns[j].inputs, j], X[:50, res.columns[j].states, j] @ res.columns[j].gain.T,
                           atol=1e-10)
    assert np.abs(X[-1]).max() < 1e-12  # stable
    assert res.cost == pytest.approx(sum(c.cost for c in res.columns)) and res.h2_norm == pytest.approx(res.cost ** 0.5)


# -- no stable localized column: typed errors -------------------------------------------------------------------
def test_leakage_that_cannot_be_cancelled_is_infeasible():
    # one actuator at state 0: column 1 with d = 1 must stay at state 1, but x_1 leaks into 0 and 2 at once
    A = 0.5 * np.eye(3) + np.eye(3, k=1) + np.eye(3, k=-1)
    B2 = np.array([[1.0], [0.0], [0.0]])
    with pytest.raises(InfeasibleError, match="cannot be cancelled"):
        localized_iir_h2(A, B2, d=1)
    S, U = supports(A, B2, 1)[1]
    assert fir_column_cvxpy(A, B2, np.eye(3), np.eye(1), S, U, 1, 10) == np.inf


@pytest.mark.parametrize("diagonal", [1.5, 1.0, -1.0])
def test_a_mode_that_is_not_stable_is_infeasible(half, diagonal):
    A, B2, Q_sqrt, R_sqrt, d = half
    A = A.copy()
    A[0, 0] = diagonal  # column 0 is then x_0(t) = diagonal^(t-1), not in l2 (the free-end cost diverges)
    S, U = supports(A, B2, d)[0]
    assert free_end_lower_bound(A, B2, Q_sqrt, R_sqrt, S, U, 0, 12) >= 25.0
    with pytest.raises(InfeasibleError, match="cannot be stabilized"):
        localized_iir_h2(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, d=d)


def test_an_unstable_leakage_free_mode_through_the_inputs_is_infeasible():
    # the stronger coupled chain: once u_0 and u_3 cancel the leakage of column 2, a mode of its patch is
    # unstable and out of reach of u_1, u_2; the free-end cost grows without bound with the horizon
    A, B2, Q_sqrt, R_sqrt, d = _coupled_chain(0.7, 0.9)
    S, U = supports(A, B2, d)[2]
    costs = [free_end_lower_bound(A, B2, Q_sqrt, R_sqrt, S, U, 2, horizon) for horizon in (4, 8)]
    assert costs[1] > 10 * costs[0] > 100
    with pytest.raises(InfeasibleError, match="column 2.*cannot be stabilized"):
        localized_iir_h2(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, d=d)


# -- bad input --------------------------------------------------------------------------------------------------
def test_bad_input_raises_typed_errors(full):
    A, B2, Q_sqrt, R_sqrt, d = full
    with pytest.raises(DimensionError):
        localized_iir_h2(A[:, :9], B2, d=d)
    with pytest.raises(DimensionError):
        localized_iir_h2(A, B2[:9], d=d)
    with pytest.raises(DimensionError):
        localized_iir_h2(A, B2, Q_sqrt=np.eye(9), d=d)
    with pytest.raises(InvalidValueError):
        localized_iir_h2(A, B2, d=0)
    with pytest.raises(InvalidTypeError):
        localized_iir_h2(A, B2, d=2.5)
    with pytest.raises(InvalidTypeError):
        localized_iir_h2("A", B2, d=d)
    bad = A.copy()
    bad[0, 0] = np.nan
    with pytest.raises(InvalidValueError):
        localized_iir_h2(bad, B2, d=d)
    with pytest.raises(InvalidValueError, match="singular"):
        localized_iir_h2(A, B2, R_sqrt=np.zeros((10, 10)), d=d)
    with pytest.raises(InvalidValueError):
        column_iir_lqr(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, states=[1, 2], inputs=[1, 2], index=0)
    with pytest.raises(InvalidValueError):
        column_iir_lqr(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, states=[0, 10], inputs=[0], index=0)
    with pytest.raises(InvalidValueError):
        column_iir_lqr(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, states=[0.0, 1.0], inputs=[0], index=0)
    assert issubclass(InfeasibleError, SLSpyError)


def test_column_function_matches_the_patch_solution(full):
    A, B2, Q_sqrt, R_sqrt, d = full
    res = localized_iir_h2(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, d=d)
    S, U = supports(A, B2, d)[3]
    col = column_iir_lqr(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, states=S[::-1], inputs=U, index=3)
    assert col.cost == pytest.approx(res.columns[3].cost, rel=1e-12)
    with pytest.raises(ValueError):
        col.gain[0, 0] = 1.0  # read-only result


def test_example_follows_the_json_contract():
    import importlib.util

    path = Path(__file__).resolve().parents[3] / "examples" / "toolbox_iir.py"
    spec = importlib.util.spec_from_file_location("toolbox_iir", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    timings: dict = {}
    out = module.run(timings=timings, horizons=(5,))
    assert set(out) == {"iir_h2"} and set(out["iir_h2"]) == {"full", "half"}
    full, half = out["iir_h2"]["full"], out["iir_h2"]["half"]
    assert set(full) == {"iir", "fir"} and list(full["fir"]) == ["5"] and half["fir"]["5"] == "infeasible"
    assert isinstance(full["iir"], float) and full["fir"]["5"] >= full["iir"]
    assert json.loads(json.dumps(out)) == out and "full iir" in timings
