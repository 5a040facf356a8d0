"""Column-wise localized SLS with non-quadratic, column-separable objectives (H2 + ElementwiseL1).

Every decomposed solve is checked against the centralized cvxpy + Clarabel
problem on the same modules (``decomposition=False, method="cvxpy"``).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import slspy
from slspy.controllers.sls import SparseFIRMap
from slspy.exceptions import InfeasibleError, NotSupportedError, SolverError
from slspy.synthesis.sls import (
    H2,
    L1,
    SLS,
    ActuatorNorm,
    ElementwiseL1,
    HInf,
    Locality,
    Scale,
    SupportMask,
)

LOCALITIES = [
    dict(d=3, comm_speed=2, act_delay=1),
    dict(d=2, comm_speed=1, act_delay=0),
    dict(d=4, comm_speed=1.5, act_delay=0.5),
]

HORIZON = 10
MAP_ATOL = 1e-6
COST_REL = 1e-7
#: Both paths solve with tight tolerances: H2 + l1 is strongly convex, so an optimality gap eps
#: leaves the maps only sqrt(eps) from the minimizer, and entries at the l1 kink (true value 0) come
#: out of Clarabel's defaults (gap 1e-8) as large as 1e-4 -- on either path, in any solve.
TIGHT = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-10}


def _objectives(name: str, system) -> list:
    n = system.n_states
    if name == "h2+l1":
        return [H2(), ElementwiseL1()]
    if name == "h2+weighted_l1_u":
        return [H2(), 0.3 * ElementwiseL1("u")]
    if name == "scaled_array_weight":
        # per-entry weights on Phi_x (growing with tau and with the distance to the diagonal), then Scale
        dist = np.abs(np.subtract.outer(np.arange(n), np.arange(n)))
        w = np.linspace(0.1, 0.5, HORIZON + 1)[:, None, None] * (1.0 + dist)[None]
        return [0.5 * H2(), ElementwiseL1("x", weight=w), Scale(2.0)]
    raise AssertionError(name)


def _solve(system, modules, *, decomposition, method="auto", extra=(), **kwargs):
    if method != "direct":
        kwargs.setdefault("solver_options", TIGHT)
    s = SLS(horizon=HORIZON, decomposition=decomposition, method=method, **kwargs)
    for module in [*modules, *extra]:
        s += module
    return s.solve(system)


def _dense(fir):
    return fir.toarray() if isinstance(fir, SparseFIRMap) else np.asarray(fir)


def _assert_same(cols, cent):
    for name in ("x", "u"):
        np.testing.assert_allclose(_dense(cols.maps[name]), cent.maps[name], atol=MAP_ATOL, rtol=0)
    assert cols.objective_value == pytest.approx(cent.objective_value, rel=COST_REL)


SYSTEMS = {"chain9": lambda: slspy.systems.chain(9), "grid3x4": lambda: slspy.systems.grid_2d(3, 4)}


@pytest.mark.parametrize("objective", ["h2+l1", "h2+weighted_l1_u", "scaled_array_weight"])
@pytest.mark.parametrize("locality", LOCALITIES, ids=["d3c2a1", "d2c1a0", "d4c1.5a0.5"])
@pytest.mark.parametrize("make", list(SYSTEMS.values()), ids=list(SYSTEMS))
def test_columns_match_centralized_clarabel(make, locality, objective):
    system = make()
    mods = _objectives(objective, system)
    loc = [Locality(**locality)]
    cols = _solve(system, mods, decomposition=True, extra=loc)
    cent = _solve(system, mods, decomposition=False, method="cvxpy", extra=loc)
    assert cols.solver == "CLARABEL-columns" and cent.solver == "CLARABEL"
    assert cols.status == "optimal" and cols.info["decomposition"] == "columns"
    _assert_same(cols, cent)


def test_the_l1_term_changes_the_design():
    """The comparison above is not vacuous: the l1 term moves the maps away from the H2 optimum."""
    system = slspy.systems.chain(9)
    loc = [Locality(**LOCALITIES[0])]
    h2 = _solve(system, [H2()], decomposition=True, extra=loc)
    mixed = _solve(system, [H2(), ElementwiseL1()], decomposition=True, extra=loc)
    assert np.max(np.abs(_dense(h2.maps["u"]) - _dense(mixed.maps["u"]))) > 1e-2

    def l1(res):
        return sum(np.abs(_dense(res.maps[k])).sum() for k in ("x", "u"))

    assert l1(mixed) < l1(h2) - 0.1 and mixed.objective_value > h2.objective_value


def test_column_weights_scale_h2_and_l1_together():
    """B1 = diag(b): column j's H2 term is b_j^2 times larger, its l1 term is not; the local
    problems are normalized by b_j^2, so the l1 weight must be normalized with them."""
    system = slspy.systems.chain(8)
    B1 = np.diag(np.linspace(0.5, 2.0, 8))
    mods = [H2(B1=B1), 0.7 * ElementwiseL1()]
    loc = [Locality(**LOCALITIES[0])]
    cols = _solve(system, mods, decomposition=True, extra=loc)
    cent = _solve(system, mods, decomposition=False, method="cvxpy", extra=loc)
    _assert_same(cols, cent)


def test_support_mask_and_l1_only_objective():
    system = slspy.systems.chain(7)
    n = system.n_states
    band = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= 2
    extra = [SupportMask({"x": band, "u": band})]
    mods = [H2(), ElementwiseL1("u", weight=2.0)]
    _assert_same(
        _solve(system, mods, decomposition=True, extra=extra),
        _solve(system, mods, decomposition=False, method="cvxpy", extra=extra),
    )
    # an l1 objective alone is a linear program per column; its minimizer need not be unique,
    # so only the optimal value is compared
    lp = [ElementwiseL1()]
    loc = [Locality(**LOCALITIES[0])]
    cols = _solve(system, lp, decomposition=True, extra=loc)
    cent = _solve(system, lp, decomposition=False, method="cvxpy", extra=loc)
    assert cols.objective_value == pytest.approx(cent.objective_value, rel=COST_REL)
    total = sum(np.abs(_dense(cols.maps[k])).sum() for k in ("x", "u"))
    assert cols.objective_value == pytest.approx(total, rel=COST_REL)


def test_identical_local_problems_are_solved_once():
    system = slspy.systems.chain(40)
    res = _solve(system, [H2(), ElementwiseL1()], decomposition=True, extra=[Locality(**LOCALITIES[0])])
    # a uniform chain: only the columns near its two ends differ
    assert res.info["n_distinct_solutions"] < 15
    assert res.info["n_columns"] == 40


def test_per_column_weights_reuse_one_parametrized_problem():
    """A different l1 weight for every column: no two local problems are alike, but those of one
    structure share a cvxpy problem whose weights are parameters; the answer is unchanged."""
    system = slspy.systems.chain(10)
    mods = [H2(), ElementwiseL1("x", weight=np.linspace(0.5, 1.5, 10)[None, None, :])]
    loc = [Locality(**LOCALITIES[0])]
    cols = _solve(system, mods, decomposition=True, extra=loc)
    assert cols.info["n_distinct_solutions"] == 10
    _assert_same(cols, _solve(system, mods, decomposition=False, method="cvxpy", extra=loc))


def test_without_locality_forced_columns_share_one_parametrized_problem():
    system = slspy.systems.chain(5)
    mods = [H2(), ElementwiseL1()]
    cols = _solve(system, mods, decomposition=True)
    cent = _solve(system, mods, decomposition=False, method="cvxpy")
    assert cols.info["n_distinct_subproblems"] == 1 and cols.info["n_distinct_solutions"] == 5
    _assert_same(cols, cent)


def test_auto_picks_columns_when_a_locality_is_present():
    system = slspy.systems.chain(8)
    mods = [H2(), 0.5 * ElementwiseL1()]
    auto = _solve(system, mods, decomposition="auto", extra=[Locality(**LOCALITIES[0])])
    assert auto.solver == "CLARABEL-columns"
    also = _solve(system, mods, decomposition="auto", method="cvxpy", extra=[Locality(**LOCALITIES[0])])
    assert also.solver == "CLARABEL-columns"
    # without locality every column would be the whole network: "auto" solves centrally
    assert _solve(system, mods, decomposition="auto").solver == "CLARABEL"
    # the purely quadratic problem still takes the banded-KKT column path
    assert _solve(system, [H2()], decomposition="auto", extra=[Locality(**LOCALITIES[0])]).solver == "direct-columns"


def test_user_solver_and_options_apply():
    system = slspy.systems.chain(6)
    mods = [H2(), ElementwiseL1()]
    loc = [Locality(**LOCALITIES[0])]
    opts = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}
    cols = _solve(system, mods, decomposition=True, extra=loc, solver="CLARABEL", solver_options=opts)
    cent = _solve(system, mods, decomposition=False, method="cvxpy", extra=loc, solver="CLARABEL",
                  solver_options=opts)
    assert cols.solver == "CLARABEL-columns"
    _assert_same(cols, cent)
    # an iteration limit is not an answer, on either path
    for decomposition, method in ((True, "auto"), (False, "cvxpy")):
        with pytest.raises(SolverError, match="not optimal"):
            _solve(system, mods, decomposition=decomposition, method=method, extra=loc,
                   solver_options={"max_iter": 1})


def test_infeasible_locality_raises_on_both_paths():
    system = slspy.systems.chain(6)
    for decomposition, method in ((True, "auto"), (False, "cvxpy")):
        with pytest.raises(InfeasibleError):
            _solve(system, [H2(), ElementwiseL1()], decomposition=decomposition, method=method,
                   extra=[Locality(d=1)])


@pytest.mark.parametrize(
    "module, why",
    [
        (ActuatorNorm(), "rows of Phi_u across all columns"),
        (0.5 * ActuatorNorm(ord=1), "rows of Phi_u across all columns"),
        (L1(), "L1 .*couples the columns"),
        (HInf(), "HInf .*couples the columns"),
    ],
)
def test_forcing_columns_with_a_coupling_norm_says_why(module, why):
    system = slspy.systems.chain(4)
    s = SLS(horizon=5, decomposition=True) + H2() + module + Locality(d=2)
    with pytest.raises(NotSupportedError, match=why):
        s.solve(system)


def test_forcing_columns_with_method_direct_and_l1_is_refused():
    system = slspy.systems.chain(4)
    s = SLS(horizon=5, decomposition=True, method="direct") + H2() + ElementwiseL1() + Locality(d=2)
    with pytest.raises(NotSupportedError, match="method='direct'"):
        s.solve(system)


def test_actuator_norm_with_auto_falls_back_to_the_centralized_problem():
    system = slspy.systems.chain(4)
    res = (SLS(horizon=5) + H2() + ActuatorNorm() + Locality(d=2)).solve(system)
    assert res.solver == "CLARABEL"


def test_process_executor_gives_the_same_answer():
    system = slspy.systems.chain(12)
    mods = [H2(), ElementwiseL1()]
    loc = [Locality(**LOCALITIES[1])]
    ref = _solve(system, mods, decomposition=True, extra=loc)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        procs = _solve(system, mods, decomposition=True, extra=loc, executor=("processes", 2))
    assert procs.info["executor"] == "processes"
    for name in ("x", "u"):
        np.testing.assert_allclose(_dense(procs.maps[name]), _dense(ref.maps[name]), atol=1e-12, rtol=0)
    assert procs.objective_value == pytest.approx(ref.objective_value, rel=1e-12)
