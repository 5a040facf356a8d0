"""Inaccurate answers are checked, and declined or raised: never a useless controller labelled optimal.

The plant that showed it: a chain of masses and springs discretized with a zero-order hold
(``control.c2d``), a locality on the physical coupling graph. The ZOH ``A`` couples every pair of states, so
that locality is infeasible; Clarabel still answered ``optimal_inaccurate`` with a cost of 1e16 and a
realized closed loop far from the designed maps.
"""

from __future__ import annotations

import time
import warnings

import control
import numpy as np
import pytest
from sls_helpers import lqr_cost

import slspy
from slspy.exceptions import InfeasibleError, SolverError
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.core import Cost, Solution, SolvePath
from slspy.synthesis.core.paths import CvxpyPath


def spring_chain(n_masses: int, *, actuated: list[int], dt: float = 0.2, k: float = 1.0, c: float = 0.05):
    """Masses in a row joined by springs, forces on ``actuated``, disturbance forces on all; ZOH with ``dt``.

    Returns the plant and the physical coupling graph (the pattern of the continuous-time ``A``).
    """
    N = n_masses
    K = 2 * k * np.eye(N) - k * (np.eye(N, k=1) + np.eye(N, k=-1))
    K[-1, -1] = k
    Ac = np.block([[np.zeros((N, N)), np.eye(N)], [-K, -c * np.eye(N)]])
    Bu = np.zeros((2 * N, len(actuated)))
    Bu[[N + i for i in actuated], range(len(actuated))] = 1.0
    Bw = np.vstack([np.zeros((N, N)), np.eye(N)])
    discrete = control.c2d(control.ss(Ac, np.hstack([Bw, Bu]), np.eye(2 * N), 0), dt)
    n, m = 2 * N, len(actuated)
    plant = slspy.LTISystem(A=discrete.A, B1=discrete.B[:, :N], B2=discrete.B[:, N:],
                            C1=np.vstack([np.eye(n), np.zeros((m, n))]), D12=np.vstack([np.zeros((n, m)), np.eye(m)]),
                            state_feedback=True)
    return plant, (np.abs(Ac) > 0) | np.eye(n, dtype=bool)


def column_feasible(plant, supports, j: int, horizon: int, rows=None) -> bool:
    """Whether column ``j`` of ``(zI - A) Phi_x - B2 Phi_u = I`` has a solution on ``supports`` (dense SVD ranks).

    ``rows``: only the equations ``(tau, node)`` listed (equation ``tau`` reads
    ``Phi_x[tau+1] - A Phi_x[tau] - B2 Phi_u[tau] = delta(tau) e_j``).
    """
    A, B = plant.dense("A"), plant.dense("B2")
    n, m = B.shape
    sx = [np.flatnonzero(supports["x"][t].toarray()[:, j]) for t in range(horizon + 1)]
    su = [np.flatnonzero(supports["u"][t].toarray()[:, j]) for t in range(horizon + 1)]
    cols, offset = {}, 0
    for t in range(1, horizon + 1):
        cols[("x", t)], offset = offset, offset + sx[t].size
        cols[("u", t)], offset = offset, offset + su[t].size
    E = np.zeros(((horizon + 1) * n, offset))
    e = np.zeros((horizon + 1) * n)
    e[j] = 1.0
    for t in range(horizon + 1):  # Phi_x[t+1] - A Phi_x[t] - B2 Phi_u[t] = delta(t) e_j
        block = slice(t * n, (t + 1) * n)
        if t + 1 <= horizon:
            E[block, cols[("x", t + 1)] + np.arange(sx[t + 1].size)] += np.eye(n)[:, sx[t + 1]]
        if t >= 1:
            E[block, cols[("x", t)] + np.arange(sx[t].size)] -= A[:, sx[t]]
            E[block, cols[("u", t)] + np.arange(su[t].size)] -= B[:, su[t]]
    if rows is not None:
        keep = [tau * n + node for tau, node in rows]
        E, e = E[keep], e[keep]
    rank = np.linalg.matrix_rank(E)
    return rank == np.linalg.matrix_rank(np.column_stack([E, e]))


def realized_impulse_responses(plant, maps, steps: int) -> np.ndarray:
    """Brute-force simulation of the SLS controller realized from ``maps`` on the plant, one impulse per node.

    The textbook realization (Wang, Matni, Doyle 2019): ``w_hat[t] = x[t] - sum_{k>=2} Phi_x[k] w_hat[t+1-k]``,
    ``u[t] = sum_{k>=1} Phi_u[k] w_hat[t+1-k]``; the disturbance ``e_j`` enters at ``t = 0`` (``x[1] = e_j``).
    Returns ``x`` as ``(steps + 1, n, n)``: ``x[t][:, j]`` is the response to node ``j``, to compare with ``Phi_x[t]``.
    """
    A, B2 = plant.dense("A"), plant.dense("B2")
    X, U = np.asarray(maps["x"]), np.asarray(maps["u"])
    T, n = X.shape[0] - 1, A.shape[0]
    out = np.zeros((steps + 1, n, n))
    for j in range(n):
        x = np.zeros(n)
        history: list[np.ndarray] = []  # w_hat[t], w_hat[t-1], ...
        for t in range(steps + 1):
            out[t, :, j] = x
            w_hat = x - sum(X[k] @ history[k - 2] for k in range(2, min(T, len(history) + 1) + 1))
            history.insert(0, w_hat)
            u = sum(U[k] @ history[k - 1] for k in range(1, min(T, len(history)) + 1))
            x = A @ x + B2 @ u + (np.eye(n)[:, j] if t == 0 else 0.0)
    return out


@pytest.fixture(scope="module")
def zoh_case():
    plant, graph = spring_chain(4, actuated=[0, 3])
    return plant, graph, 10, Locality(d=4, graph=graph)


def test_the_zoh_locality_is_infeasible_by_an_independent_rank_test(zoh_case):
    plant, _, T, locality = zoh_case
    supports = locality.sparse_support(plant, T)
    assert not column_feasible(plant, supports, 0, T)


def test_an_inaccurate_conic_answer_is_declined_and_raised_alone(zoh_case):
    plant, _, T, locality = zoh_case
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no InaccurateSolutionWarning for an answer that is not returned
        with pytest.raises(SolverError, match="realized by the controller") as info:
            (SLS(horizon=T, method="cvxpy") + H2() + locality).solve(plant)
    assert "cvxpy: declined after trying" in str(info.value)


def test_auto_lets_the_next_path_prove_infeasibility(zoh_case):
    plant, _, T, locality = zoh_case
    with pytest.raises(InfeasibleError, match="column 0"):
        (SLS(horizon=T) + H2() + locality).solve(plant)


class _Answer(SolvePath):
    """A path that returns a given answer with a given status (cheaper than every built-in path)."""

    family = "cvxpy"

    def __init__(self, name, maps, value, status):
        self.name, self._maps, self._value, self._status = name, maps, value, status

    def accepts(self, problem):
        return None

    def estimate(self, problem):
        return Cost(0.0, 0.0)

    def solve(self, problem):
        return Solution(maps=self._maps, value=self._value, solver=self.name, solve_time=0.0,
                        built_at=time.perf_counter(), status=self._status)


class _Checked(SLS):
    pass


def test_an_inaccurate_answer_with_a_broken_loop_is_declined_and_the_next_path_answers():
    """A fake 'optimal_inaccurate' answer whose Phi_x[1] is 0.5 I (not I): the realized loop is not the designed one.
    It is declined; the direct path answers the LQR-grade optimum (scipy's DARE at a long horizon)."""
    plant = slspy.systems.chain(4)
    T = 30
    good = (SLS(horizon=T) + H2()).solve(plant)
    broken = {"x": 0.5 * np.asarray(good.maps["x"]), "u": 0.5 * np.asarray(good.maps["u"])}

    class Alg(_Checked):
        pass

    Alg.register_path(_Answer("fake-broken", broken, 0.25 * good.objective_value, "optimal_inaccurate"))
    result = (Alg(horizon=T) + H2()).solve(plant)
    assert result.info["path"] != "fake-broken" and result.status == "optimal"
    assert "sum_tau ||Delta[tau]||_2 = 5.00e-01" in result.info["rejected"]["fake-broken"]
    assert result.objective_value == pytest.approx(lqr_cost(plant), rel=1e-6)
    x = realized_impulse_responses(plant, result.maps, 2 * T)
    assert np.abs(x[: T + 1] - np.asarray(result.maps["x"])).max() < 1e-9 and np.abs(x[T + 1:]).max() < 1e-9


def test_an_inaccurate_answer_that_passes_its_checks_is_returned_with_its_status():
    plant = slspy.systems.chain(4)
    T = 30
    good = (SLS(horizon=T) + H2()).solve(plant)
    maps = {"x": np.asarray(good.maps["x"]), "u": np.asarray(good.maps["u"])}

    class Alg(_Checked):
        pass

    Alg.register_path(_Answer("fake-good", maps, good.objective_value, "optimal_inaccurate"))
    result = (Alg(horizon=T) + H2()).solve(plant)
    assert result.info["path"] == "fake-good" and result.status == "optimal_inaccurate"
    x = realized_impulse_responses(plant, result.maps, 2 * T)
    assert np.abs(x[: T + 1] - maps["x"]).max() < 1e-9 and np.abs(x[T + 1:]).max() < 1e-9


def test_without_the_check_the_conic_answer_realizes_another_loop(zoh_case, monkeypatch):
    """What the check stops: Clarabel's answer on the infeasible ZOH problem, let through, is labelled
    optimal_inaccurate while the loop its controller realizes leaves the designed FIR maps and grows."""
    plant, _, T, locality = zoh_case
    monkeypatch.setattr(SLS, "solution_defect", lambda self, problem, solution: None)
    with pytest.warns(slspy.InaccurateSolutionWarning):
        result = (SLS(horizon=T, method="cvxpy") + H2() + locality).solve(plant)
    assert result.status == "optimal_inaccurate" and result.objective_value > 1e6
    x = realized_impulse_responses(plant, result.maps, 4 * T)
    designed = np.abs(np.asarray(result.maps["x"])).max()
    assert np.abs(x[T + 1:]).max() > 1e-3 * designed  # not FIR: the realized loop is not the designed one
    monkeypatch.undo()
    with pytest.raises(SolverError):
        (SLS(horizon=T, method="cvxpy") + H2() + locality).solve(plant)


class _CheapCvxpy(CvxpyPath):
    """The cvxpy path, estimated free: ``method="auto"`` runs it first."""

    name = "cheap-cvxpy"

    def estimate(self, problem):
        return Cost(0.0, 0.0)


class _WithCheapCvxpy(SLS):
    pass


_WithCheapCvxpy.register_path(_CheapCvxpy())


def test_an_answer_that_misses_the_equations_is_declined_and_the_next_path_answers():
    """SCS stopped after 2 iterations: its answer misses the equations; the next path gives the DARE optimum."""
    plant = slspy.systems.chain(4)
    with pytest.raises(SolverError, match="declined after trying"):
        (SLS(horizon=8, method="cvxpy", solver="SCS", solver_options={"max_iters": 2}) + H2()).solve(plant)
    result = (_WithCheapCvxpy(horizon=40, solver="SCS", solver_options={"max_iters": 2}) + H2()).solve(plant)
    assert result.info["path"] != "cheap-cvxpy" and result.status == "optimal"
    assert "declined after trying" in result.info["rejected"]["cheap-cvxpy"]
    assert result.objective_value == pytest.approx(lqr_cost(plant), rel=1e-9)


def test_a_solver_stopped_by_a_limit_declines_and_the_next_path_answers(monkeypatch):
    """A solver status such as 'user_limit' (Clarabel's iteration limit) declines; alone it is a SolverError."""
    import slspy.synthesis.core.paths as paths

    def stopped(problem, *, solver, options, warn_inaccurate=True):
        error = SolverError("CLARABEL stopped with status 'user_limit' (for example an iteration or time limit)")
        error.status = "user_limit"
        raise error

    monkeypatch.setattr(paths, "solve_cvxpy", stopped)
    plant = slspy.systems.chain(4)
    with pytest.raises(SolverError, match="user_limit"):
        (SLS(horizon=8, method="cvxpy") + H2()).solve(plant)
    result = (_WithCheapCvxpy(horizon=40) + H2()).solve(plant)
    assert result.status == "optimal" and "user_limit" in result.info["rejected"]["cheap-cvxpy"]
    assert result.objective_value == pytest.approx(lqr_cost(plant), rel=1e-9)
