"""Locality on discretized plants: the warning when the default graph is (nearly) complete, and the message that
names the equations a zero-order-hold model cannot meet on its physical graph."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest
from test_inaccurate_answers import column_feasible, spring_chain

import slspy
from slspy.exceptions import InfeasibleError
from slspy.sls import H2, SLS, Locality, LocalityWarning


def test_a_zoh_model_warns_and_its_default_locality_is_the_centralized_design():
    plant, _ = spring_chain(4, actuated=[0, 1, 2, 3])
    A = plant.dense("A")
    assert np.count_nonzero(A - np.diag(np.diag(A))) == A.shape[0] * (A.shape[0] - 1)  # c2d: dense A
    with pytest.warns(LocalityWarning, match=r"graph=G"):
        local = (SLS(horizon=15) + H2() + Locality(d=2)).solve(plant)
    centralized = (SLS(horizon=15) + H2()).solve(plant)
    assert local.objective_value == pytest.approx(centralized.objective_value, rel=1e-9)


def test_the_physical_graph_and_sparse_models_do_not_warn():
    plant, graph = spring_chain(4, actuated=[0, 1, 2, 3])
    euler_A = np.eye(8) + 0.2 * np.where(graph & ~np.eye(8, dtype=bool), 1.0, 0.0)
    euler = slspy.LTISystem(A=euler_A, B1=np.eye(8), B2=np.eye(8), C1=np.vstack([np.eye(8), np.zeros((8, 8))]),
                            D12=np.vstack([np.zeros((8, 8)), np.eye(8)]), state_feedback=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for system, locality in ((plant, Locality(d=8, graph=graph)), (euler, Locality(d=2)),
                                 (slspy.systems.chain(10), Locality(d=3)),
                                 (slspy.systems.grid_2d(3, 3), Locality(d=2))):
            assert Locality.graph_warning(locality, system) is None
        (SLS(horizon=15) + H2() + Locality(d=8, graph=graph)).plan(plant)


def test_a_graph_coupled_through_entries_of_very_different_sizes_warns():
    """Half of the pairs coupled (a band), but the far band is 1e-10: the mark of a ZOH model."""
    n = 6
    A = 0.5 * np.eye(n) + 0.2 * (np.eye(n, k=1) + np.eye(n, k=-1)) + 1e-10 * (np.eye(n, k=2) + np.eye(n, k=-2))
    system = slspy.LTISystem(A=A, B1=np.eye(n), B2=np.eye(n), C1=np.vstack([np.eye(n), np.zeros((n, n))]),
                             D12=np.vstack([np.zeros((n, n)), np.eye(n)]), state_feedback=True)
    reason = Locality(d=2).graph_warning(system)
    assert reason is not None and "span 2.0e+09" in reason
    A[np.abs(A) < 1e-8] = 0.0  # the band alone: a chain, not warned
    chain = slspy.LTISystem(A=A, B1=np.eye(n), B2=np.eye(n), C1=np.vstack([np.eye(n), np.zeros((n, n))]),
                            D12=np.vstack([np.zeros((n, n)), np.eye(n)]), state_feedback=True)
    assert Locality(d=2).graph_warning(chain) is None


def test_the_message_names_the_first_equations_in_time_that_cannot_hold():
    """ZOH chain, locality on the physical graph: column 0's equations hold for tap 0 alone and fail from tap 1
    (independent dense rank tests on truncated horizons); the message names tap 1, not 'Phi_x[1] = I'."""
    plant, graph = spring_chain(4, actuated=[0, 3])
    T = 10
    locality = Locality(d=4, graph=graph)
    with pytest.raises(InfeasibleError) as info:
        (SLS(horizon=T, method="direct-kkt") + H2() + locality).solve(plant)
    message = str(info.value)
    assert "Phi_x[2] = A Phi_x[1] + B2 Phi_u[1] at nodes" in message and "together" in message
    assert "Phi_x[1] = I" not in message
    named = [int(k) for k in re.search(r"at nodes ([\d, ]+) together", message).group(1).split(", ")]
    supports = locality.sparse_support(plant, T)
    n = plant.n_states
    tap0 = [(0, node) for node in range(n)]
    assert column_feasible(plant, supports, 0, T, rows=tap0 + [(1, k) for k in range(n) if k not in named])
    assert not column_feasible(plant, supports, 0, T, rows=tap0 + [(1, k) for k in named])
    for drop in named:  # minimal: without any one of them the rest can hold
        assert column_feasible(plant, supports, 0, T, rows=tap0 + [(1, k) for k in named if k != drop])


def test_the_chain_message_for_d_equal_1_names_the_neighbour():
    with pytest.raises(InfeasibleError, match=r"Phi_x\[2\] = A Phi_x\[1\] \+ B2 Phi_u\[1\] at node 1 cannot hold"):
        (SLS(horizon=10) + H2() + Locality(d=1)).solve(slspy.systems.chain(6))


def test_d_equal_1_on_a_zoh_model_does_not_blame_the_identity():
    """Reproduction: Locality(d=1) on the ZOH chain said 'Phi_x[1] = I at node 0 cannot hold' (the least-squares
    point's worst row; that equation holds on any support). The cause is the next tap, at several nodes."""
    plant, _ = spring_chain(4, actuated=[0, 3])
    with pytest.warns(LocalityWarning), pytest.raises(InfeasibleError) as info:
        (SLS(horizon=10, method="direct-kkt") + H2() + Locality(d=1)).solve(plant)
    message = str(info.value)
    assert "Phi_x[1] = I" not in message
    named = [int(k) for k in re.search(r"Phi_x\[2\] = A Phi_x\[1\] \+ B2 Phi_u\[1\] at nodes ([\d, ]+) together",
                                       message).group(1).split(", ")]
    supports = Locality(d=1).sparse_support(plant, 10)
    tap0 = [(0, node) for node in range(plant.n_states)]
    assert column_feasible(plant, supports, 0, 10, rows=tap0)
    assert not column_feasible(plant, supports, 0, 10, rows=tap0 + [(1, k) for k in named])


def test_the_kkt_path_proves_a_localized_infeasibility_without_the_dense_svd(monkeypatch):
    """Reproduction: direct-kkt took 97-241 s on infeasible ZOH chains (estimated 0.1-1.2 s), all of it in the dense
    SVD fallback. The per-column rank test on the supports (SLS.certify_infeasible) now answers first."""
    import slspy.synthesis.core.kkt as kkt

    def no_dense(*args, **kwargs):
        raise AssertionError("the dense fallback ran")

    monkeypatch.setattr(kkt, "solve_dense_equality_qp", no_dense)
    plant, graph = spring_chain(4, actuated=[0, 3])
    with pytest.raises(InfeasibleError, match="column 0"):
        (SLS(horizon=10, method="direct-kkt") + H2() + Locality(d=4, graph=graph)).solve(plant)
    supports = Locality(d=4, graph=graph).sparse_support(plant, 10)
    assert not column_feasible(plant, supports, 0, 10)
