"""Robust DLMPC's start-up: the cold-start disturbance responses are built once per solver, lazily, and shared by
the columns of one local structure without changing them; the build and start-up times are reported apart."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from slspy.mpc import SLSMPC, LinearConstraint, LocallyBoundedDisturbance, PolytopicDisturbance
from slspy.mpc.dlmpc import RobustDLMPCSolver, make_dlmpc_solver
from slspy.mpc.dlmpc.columns import column_system
from slspy.mpc.dlmpc.startup import check_matrix, disturbance_start
from slspy.mpc.plants import pendulum_chain

N = 10  # pendula: the interior columns share their local structure (28 classes for 40 columns)


def _solver(dist, **kw):
    plant = pendulum_chain(N)
    n, m = plant.B2.shape
    return make_dlmpc_solver(plant.A, plant.B2, np.eye(n), np.eye(m), horizon=4, locality=3, state_K=np.eye(n),
                             state_lower=-np.ones(n), state_upper=np.ones(n), input_K=None, input_lower=None,
                             input_upper=None, disturbance=dist, **kw)


def _x0():
    return 0.5 * np.sin(np.arange(2 * N) + 1.0)


@pytest.mark.parametrize("dist", [PolytopicDisturbance(np.eye(2 * N), lower=-0.02, upper=0.02),
                                  LocallyBoundedDisturbance(sigma=0.02)])
def test_start_is_built_lazily_once_and_timed_apart(dist):
    solver = _solver(dist)
    assert isinstance(solver, RobustDLMPCSolver) and solver.build_time > 0
    assert solver._w_start is None  # nothing built before the first cold start
    first = solver.solve(_x0(), warm_start=False)
    assert first.setup_time > 0 and first.setup_time == solver.startup_time
    assert first.setup_time < first.solve_time  # part of the step's time
    assert solver.startup_classes < sum(1 for g in range(1, solver.horizon - 1) for _ in range(2 * N))  # shared
    again = solver.solve(_x0(), warm_start=False)  # cold again: the cached start, no new start-up
    assert again.setup_time == 0.0
    np.testing.assert_array_equal(again.x_pred, first.x_pred)
    warm_only = _solver(dist)
    warm_only.set_warm_start_state(solver.warm_start_state())
    warm_only.solve(_x0())
    assert warm_only._w_start is None  # a restored warm start never needs the cold start


def test_shared_classes_give_exactly_the_per_column_start():
    """Sharing one solve per column class changes nothing: each column solved on its own gives the same values."""
    solver = _solver(PolytopicDisturbance(np.eye(2 * N), lower=-0.02, upper=0.02))
    columns, ptr, data = solver._start_inputs
    check = check_matrix(solver._chk, solver._n_checks, solver._nnz)
    shared = disturbance_start(columns, ptr, data, horizon=solver.horizon, locality=solver.locality, check_map=check)
    pieces = [disturbance_start([c], ptr, data, horizon=solver.horizon, locality=solver.locality, check_map=check)
              for c in columns]
    np.testing.assert_array_equal(shared[0], np.concatenate([p[0] for p in pieces]))
    np.testing.assert_array_equal(shared[1], np.concatenate([p[1] for p in pieces]))
    assert shared[2] < len(columns)


def test_start_is_the_constrained_least_squares_response():
    """Each column's start minimizes ||C y||^2 + ridge ||y||^2 subject to its achievability E y = b (a KKT system
    written here), and is achievable."""
    solver = _solver(LocallyBoundedDisturbance(sigma=0.02))
    columns, ptr, data = solver._start_inputs
    check_map = check_matrix(solver._chk, solver._n_checks, solver._nnz)
    entries, values, _ = disturbance_start(columns, ptr, data, horizon=solver.horizon, locality=solver.locality,
                                           check_map=check_map)
    check = check_map.toarray()
    found = dict(zip(entries.tolist(), values.tolist()))
    _, nx, nu, Mc, Muc, _ = solver._layout
    A, B2 = data.Acsc, data.Bcsc
    for g, j in columns:
        E, b, _, _ = column_system(j, solver.horizon - g, Mc, Muc, A, B2)
        e = ptr[g, j] + np.arange(E.shape[1])
        y = np.array([found[i] for i in e])
        np.testing.assert_allclose(E @ y, b, atol=1e-10)
        C = check[:, e]
        C = C[np.any(C != 0, axis=1)]
        N_ = sla.null_space(E)
        ridge = 1e-9 * (1.0 + float(np.sum((C @ N_) ** 2)))
        p = E.shape[1]
        K = np.block([[2 * (C.T @ C + ridge * np.eye(p)), E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
        ref = np.linalg.lstsq(K, np.concatenate([np.zeros(p), b]), rcond=None)[0][:p]
        np.testing.assert_allclose(C @ y, C @ ref, atol=1e-7)


def test_slsmpc_reports_build_and_startup_times():
    plant = pendulum_chain(N)
    rows = [LinearConstraint(np.eye(2 * N), lower=-1.0, upper=1.0)]
    dist = PolytopicDisturbance(np.eye(2 * N), lower=-0.02, upper=0.02)
    admm = SLSMPC(plant, horizon=4, locality=3, state_constraints=rows, disturbance=dist, method="admm")
    first, second = admm.solve(_x0()), admm.solve(_x0())
    assert first.build_time > 0 and first.setup_time > 0 and second.setup_time == 0.0
    assert second.build_time == first.build_time  # one engine, built once
    central = SLSMPC(plant, horizon=4, locality=3, state_constraints=rows, disturbance=dist).solve(_x0())
    assert central.build_time is None and central.setup_time is None
    assert first.objective_value == pytest.approx(central.objective_value, rel=1e-3)
