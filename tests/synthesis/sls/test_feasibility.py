"""The smallest feasible locality, against brute force (one SLS solve per d)."""

from __future__ import annotations

import re
import warnings

import numpy as np
import pytest

import slspy
from slspy.exceptions import DimensionError, InfeasibleError, InvalidTypeError, InvalidValueError
from slspy.sls import (
    H2,
    SLS,
    Locality,
    LocalityFeasibility,
    SupportMask,
    locality_feasibility,
    locality_patterns,
    smallest_feasible_locality,
)


def paper_output_feedback(n: int) -> slspy.LTISystem:
    """The paper's chain in output feedback: B1 = [I 0], D21 = [0 I], C2 = I."""
    ch = slspy.systems.chain(n)
    return slspy.LTISystem(
        A=ch.dense("A"), B2=ch.dense("B2"), B1=np.hstack([np.eye(n), np.zeros((n, n))]),
        C1=np.vstack([np.eye(n), np.zeros((n, n))]), D12=np.vstack([np.zeros((n, n)), np.eye(n)]),
        C2=np.eye(n), D21=np.hstack([np.zeros((n, n)), np.eye(n)]),
    )


def brute_feasible(system, T: int, d: int, **loc) -> bool:
    """SLS + H2 + Locality(d) solved by cvxpy (Clarabel): feasible or not."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            result = (SLS(horizon=T, method="cvxpy") + H2() + Locality(d=d, **loc)).solve(system)
        except InfeasibleError:
            return False
    assert result.status == "optimal"
    return True


def assert_nested(system, T: int, d_top: int, **loc) -> None:
    """The supports grow with d (so feasibility is monotone and d*-1 infeasible, d* feasible pin d*)."""
    prev = None
    for d in range(1, d_top + 1):
        px, _ = locality_patterns(system.A, system.B2, horizon=T, d=d, **loc)
        dense = np.array([p.toarray() for p in px])
        if prev is not None:
            assert not np.any(prev & ~dense)
        prev = dense


# -- state feedback: agrees with brute force -------------------------------------------------------

SF_CASES = {
    "chain10 delay": (slspy.systems.chain(10), 10, dict(comm_speed=2.0, act_delay=1.0)),
    "chain10 slow": (slspy.systems.chain(10), 10, dict(comm_speed=1.0, act_delay=0.0)),
    "chain8 half actuated": (slspy.systems.chain(8, actuator_density=0.5), 10, dict(comm_speed=2.0, act_delay=1.0)),
    "grid 3x3": (slspy.systems.grid_2d(3, 3), 8, dict(comm_speed=2.0, act_delay=1.0)),
    "power grid 4": (slspy.systems.power_grid(4, rng=3), 8, dict(comm_speed=1.0, act_delay=0.0)),
}


@pytest.mark.parametrize("name", sorted(SF_CASES))
def test_state_feedback_agrees_with_a_solve_per_d(name):
    system, T, loc = SF_CASES[name]
    result = locality_feasibility(system, horizon=T, **loc)
    assert isinstance(result, LocalityFeasibility) and result.search == "bisection"
    assert smallest_feasible_locality(system, horizon=T, **loc) == result.d
    # nested supports make feasibility monotone in d: d - 1 infeasible and d feasible pin the smallest d
    assert_nested(system, T, result.d, **loc)
    assert not brute_feasible(system, T, result.d - 1, **loc)
    assert brute_feasible(system, T, result.d, **loc)


def test_state_feedback_agrees_with_brute_force_at_every_d():
    system, T = slspy.systems.power_grid(4, rng=3), 8
    result = locality_feasibility(system, horizon=T, comm_speed=1.0)
    expected = [brute_feasible(system, T, d, comm_speed=1.0) for d in range(1, result.saturation + 1)]
    assert expected == [False] * (result.d - 1) + [True] * (result.saturation - result.d + 1)


def test_the_failing_column_below_the_smallest_d_is_infeasible_alone():
    """failing_below names the first failing column: restricted alone (a SupportMask) it is infeasible, the ones
    before it are not (one KKT solve each)."""
    system, T = slspy.systems.chain(8, actuator_density=0.5), 6
    result = locality_feasibility(system, horizon=T, comm_speed=1.0)
    fail = result.failing_below
    assert fail.d == result.d - 1 and fail.side == "column" and fail.index > 0
    n, m = system.n_states, system.n_inputs
    px, pu = locality_patterns(system.A, system.B2, horizon=T, d=fail.d, comm_speed=1.0, act_delay=0.0)

    def column_alone(j):
        mx = np.ones((T + 1, n, n), dtype=bool)
        mu = np.ones((T + 1, m, n), dtype=bool)
        for t in range(1, T + 1):
            mx[t][:, j] = px[t - 1].toarray()[:, j]
            mu[t][:, j] = pu[t - 1].toarray()[:, j]
        return SLS(horizon=T, method="direct-kkt") + H2() + SupportMask({"x": mx, "u": mu})

    with pytest.raises(InfeasibleError):
        column_alone(fail.index).solve(system)
    for j in range(fail.index):
        assert column_alone(j).solve(system).status == "optimal"
    assert f"Phi_x[{fail.tau + 1}]" in fail.equation and f"node {fail.node}" in fail.equation


def test_a_graph_without_every_self_loop_is_scanned_and_agrees_with_brute_force():
    """Node 3 without a self-loop: C^(d-1) has its diagonal entry for d = 1 and d >= 3 but not d = 2 (not nested)."""
    system, T = slspy.systems.chain(6), 6
    graph = (system.dense("A") != 0).astype(float)
    graph[3, 3] = 0.0
    result = locality_feasibility(system, horizon=T, graph=graph, act_delay=1.0)
    assert result.search == "scan"
    assert [d for d, _ in result.tested] == list(range(1, result.d + 1))
    expected = [brute_feasible(system, T, d, graph=graph, act_delay=1.0) for d in range(1, result.d + 1)]
    assert expected == [False] * (result.d - 1) + [True]
    with pytest.raises(InfeasibleError, match="lacks self-loops"):
        locality_feasibility(system, horizon=T, graph=graph)


# -- output feedback -------------------------------------------------------------------------------

OF_CASES = {
    "paper chain 5": (paper_output_feedback(5), 6, dict(comm_speed=1.0, act_delay=0.0)),
    "power grid 3 phase only": (slspy.systems.power_grid(3, rng=3, sensors="phase"), 6,
                                dict(comm_speed=2.0, act_delay=0.0)),
    "grid 2x2": (slspy.systems.grid_2d(2, 2, sensor_density=1.0), 5, dict(comm_speed=2.0, act_delay=0.0)),
}


@pytest.mark.parametrize("name", sorted(OF_CASES))
def test_output_feedback_agrees_with_brute_force(name):
    system, T, loc = OF_CASES[name]
    result = locality_feasibility(system, horizon=T, **loc)
    assert result.output_feedback and result.d > 1
    assert not brute_feasible(system, T, result.d - 1, **loc)
    assert brute_feasible(system, T, result.d, **loc)
    assert_nested(system, T, result.d, **loc)
    fail = result.failing_below
    assert fail.d == result.d - 1 and fail.side in ("column", "row", "coupled")


@pytest.mark.slow
def test_smallest_feasible_locality_on_the_papers_chain_in_output_feedback():
    """T = 20: d = 3, comm_speed = 2, act_delay = 1 is infeasible; d = 4 without delay is feasible (and 3 is not)."""
    system, T = paper_output_feedback(10), 20
    assert smallest_feasible_locality(system, horizon=T, comm_speed=2, act_delay=0) == 4
    assert brute_feasible(system, T, 4, comm_speed=2.0)
    assert not brute_feasible(system, T, 3, comm_speed=2.0)
    delayed = smallest_feasible_locality(system, horizon=T, comm_speed=2, act_delay=1)
    assert delayed > 3  # the infeasible setting (test_diagnostics solves it: infeasible)
    # output feedback needs a larger d than state feedback on the same chain
    assert smallest_feasible_locality(slspy.systems.chain(10), horizon=T, comm_speed=2, act_delay=1) < delayed


def test_output_feedback_failure_is_named_coupled_when_columns_and_rows_are_feasible_alone():
    system, T = paper_output_feedback(5), 6
    fail = locality_feasibility(system, horizon=T, comm_speed=1.0).failing_below
    assert fail.side == "coupled"
    assert re.search(r"\((column|row) \d+\)", fail.equation)
    assert "coupled" in fail.describe()


# -- no d works ------------------------------------------------------------------------------------


def test_no_d_works_when_the_information_arrives_too_late():
    """act_delay 2 at T = 3 with comm_speed 1: the information never moves, so no d is feasible."""
    system, T = slspy.systems.chain(6), 3
    with pytest.raises(InfeasibleError, match=r"comm_speed=1 and act_delay=2") as info:
        locality_feasibility(system, horizon=T, comm_speed=1, act_delay=2)
    failure = info.value.failure
    assert failure.side == "column" and "column 0" in str(info.value)
    # brute force: the largest d (the whole network) is infeasible too
    assert not brute_feasible(system, T, 6, comm_speed=1.0, act_delay=2.0)


def test_no_d_works_for_an_uncontrollable_plant():
    A = np.diag([1.2, 0.5])
    system = slspy.LTISystem(A=A, B2=np.array([[0.0], [1.0]]), B1=np.eye(2), C1=np.eye(2),
                             D12=np.zeros((2, 1)))
    with pytest.raises(InfeasibleError, match=r"uncontrollable.*1\.2"):
        smallest_feasible_locality(system, horizon=5)


def test_no_d_works_when_the_horizon_is_too_short():
    """A 3-state integrator chain actuated at its end needs 3 steps; at T = 3 the full locality solves."""
    A = np.array([[0.5, 1.0, 0.0], [0.0, 0.5, 1.0], [0.0, 0.0, 0.5]])
    system = slspy.LTISystem(A=A, B2=np.array([[0.0], [0.0], [1.0]]), B1=np.eye(3), C1=np.eye(3),
                             D12=np.zeros((3, 1)))
    graph = (A + A.T) != 0  # |A| > 0 alone would keep node 0's response at node 0, away from the actuator
    with pytest.raises(InfeasibleError, match=r"T = 2 is too short.*at least T = 3"):
        smallest_feasible_locality(system, horizon=2, graph=graph)
    d = smallest_feasible_locality(system, horizon=3, comm_speed=2, graph=graph)
    assert brute_feasible(system, 3, d, comm_speed=2.0, graph=graph)
    assert d == 1 or not brute_feasible(system, 3, d - 1, comm_speed=2.0, graph=graph)


def test_d_max_below_the_answer_says_so():
    system, T = slspy.systems.chain(10), 10
    with pytest.raises(InfeasibleError, match=r"d_max = 2.*raise d_max"):
        smallest_feasible_locality(system, horizon=T, comm_speed=2, act_delay=1, d_max=2)
    assert smallest_feasible_locality(system, horizon=T, comm_speed=2, act_delay=1, d_max=3) == 3


# -- error messages of SLS.solve ------------------------------------------------------------------


def test_a_too_small_locality_error_names_the_column_and_the_smallest_d():
    system, T = slspy.systems.chain(10), 10
    with pytest.raises(InfeasibleError) as info:
        (SLS(horizon=T) + H2() + Locality(d=2, comm_speed=2, act_delay=1)).solve(system)
    message = str(info.value)
    assert re.search(r"column \d+ of Phi_x/Phi_u", message)
    d = int(re.search(r"smallest feasible locality .* is d = (\d+)", message).group(1))
    assert d == info.value.smallest_feasible_d == 3
    assert info.value.failing == ("column", 0)
    assert brute_feasible(system, T, d, comm_speed=2.0, act_delay=1.0)


def test_an_output_feedback_locality_error_names_the_coupled_equation_and_the_smallest_d():
    system, T = paper_output_feedback(5), 6
    with pytest.raises(InfeasibleError) as info:
        (SLS(horizon=T) + H2() + Locality(d=3, comm_speed=1)).solve(system)
    message = str(info.value)
    assert "not both together" in message and re.search(r"\((column|row) \d+\)", message)
    assert info.value.failing[0] == "coupled"
    assert info.value.smallest_feasible_d == smallest_feasible_locality(system, horizon=T, comm_speed=1) == 5
    assert "is d = 5" in message


def test_a_locality_error_with_no_feasible_d_says_so():
    system, T = slspy.systems.chain(6), 3
    with pytest.raises(InfeasibleError, match=r"No d makes the achievability equations feasible"):
        (SLS(horizon=T) + H2() + Locality(d=2, comm_speed=1, act_delay=2)).solve(system)


# -- bad input -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, error",
    [
        (dict(horizon=0), InvalidValueError),
        (dict(horizon=2.5), InvalidTypeError),
        (dict(horizon=5, comm_speed=0), InvalidValueError),
        (dict(horizon=5, comm_speed="fast"), InvalidTypeError),
        (dict(horizon=5, act_delay=-1), InvalidValueError),
        (dict(horizon=5, d_max=0), InvalidValueError),
        (dict(horizon=5, d_max=True), InvalidTypeError),
        (dict(horizon=5, graph=np.ones((3, 3))), DimensionError),
    ],
)
def test_bad_input_is_a_typed_error(kwargs, error):
    with pytest.raises(error):
        smallest_feasible_locality(slspy.systems.chain(4), **kwargs)


def test_a_system_that_is_not_an_lti_system_is_refused():
    with pytest.raises(InvalidTypeError, match="LTISystem"):
        smallest_feasible_locality(np.eye(3), horizon=5)
    with pytest.raises(InvalidValueError, match="no control inputs"):
        smallest_feasible_locality(slspy.LTISystem(A=np.eye(2) * 0.5, B1=np.eye(2)), horizon=5)


# -- the sparse consistency test (large systems) ------------------------------------------------------


def test_the_sparse_consistency_test_agrees_with_a_dense_least_squares_residual():
    """k > 600 unknowns: the regularized augmented solve; reference: numpy's least squares on the dense matrix."""
    import scipy.sparse as sp

    from slspy.synthesis.sls.diagnostics import achievability_consistent

    rng = np.random.default_rng(0)
    base = sp.random(900, 500, density=0.01, random_state=rng, format="csr") + sp.eye(900, 500)
    E = sp.csr_array(sp.hstack([base, base[:, :300] * 2.0]))  # 800 unknowns, rank 500
    dense = E.toarray()
    e_in = dense @ rng.standard_normal(800)
    u, s, _ = np.linalg.svd(dense, full_matrices=True)
    outside = u[:, 600]  # orthogonal to range(E) (rank 500)
    for e, expected in ((e_in, True), (e_in + 1e-3 * outside, False)):
        resid = e - dense @ np.linalg.lstsq(dense, e, rcond=None)[0]
        assert (np.abs(resid).max() < 1e-9) == expected
        ok, worst = achievability_consistent(E, e)
        assert ok == expected
        if not ok:
            assert abs(resid[worst]) > 0.1 * np.abs(resid).max()
