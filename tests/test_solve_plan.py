"""plan(): a printable table that is still a sequence of dicts, the same error wrapping as solve(), and the
settings the answering path does not use."""

from __future__ import annotations

import pytest

import slspy
from slspy.exceptions import SolverError
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.core import Cost, SolvePath
from slspy.synthesis.core.paths import SolvePlan
from slspy.synthesis.sls.paths import ColumnsPath, RiccatiPath


class _Raising(SolvePath):
    name = "raising"

    def __init__(self, hook: str) -> None:
        self.hook = hook

    def accepts(self, problem):
        if self.hook == "accepts":
            raise KeyError("missing")
        return None

    def estimate(self, problem):
        if self.hook == "estimate":
            raise ZeroDivisionError("estimate")
        return Cost(0.0, 0.0)

    def solve(self, problem):  # pragma: no cover - never reached
        raise AssertionError


@pytest.mark.parametrize(("hook", "raw"), [("accepts", "KeyError"), ("estimate", "ZeroDivisionError")])
def test_plan_wraps_a_paths_raw_exception_as_solve_does(hook, raw):
    plant = slspy.systems.chain(4)
    alg = SLS(horizon=5, method=_Raising(hook)) + H2()
    with pytest.raises(SolverError) as from_solve:
        alg.solve(plant)
    with pytest.raises(SolverError) as from_plan:
        alg.plan(plant)
    assert str(from_plan.value) == str(from_solve.value)
    assert f"solve path 'raising': {hook} raised {raw}" in str(from_plan.value)


def test_plan_is_a_sequence_of_dicts_that_prints_as_a_table_and_names_what_auto_runs():
    plant = slspy.systems.chain(6)
    alg = SLS(horizon=10) + H2() + Locality(d=2)
    plan = alg.plan(plant)
    assert isinstance(plan, SolvePlan) and isinstance(plan, tuple)
    assert [row["path"] for row in plan] == [p.name for p in SLS.solve_paths()]
    assert all(set(row) == {"path", "accepted", "reason", "seconds", "memory", "fits", "in_time"} for row in plan)
    ran = alg.solve(plant).info["path"]
    assert plan.chosen == ran == "direct-columns"
    text = repr(plan)
    lines = text.splitlines()
    assert len(lines) == 2 + len(plan) and str(plan) == text
    (marked,) = [line for line in lines if line.startswith("*")]
    assert marked.split()[1] == ran and marked.rstrip().endswith("first")
    riccati = next(line for line in lines if " direct-riccati " in line)
    assert "no: a locality or support constraint" in riccati


def test_plan_chosen_is_none_when_nothing_can_run():
    plant = slspy.systems.chain(6)
    plan = (SLS(horizon=10, memory_limit=1.0) + H2()).plan(plant)
    assert plan.chosen is None and "no: out of memory" in repr(plan)


def test_an_executor_the_answering_path_does_not_use_is_listed():
    plant = slspy.systems.chain(4)
    alg = SLS(horizon=5, executor=("processes", 2), progress=True) + H2()
    result = alg.solve(plant)  # no locality: the Riccati path, which runs no subproblems
    assert result.info["path"] == "direct-riccati"
    assert result.info["unused_settings"] == ["executor", "progress"]
    assert alg.unused_settings("direct", path=ColumnsPath()) == []
    assert alg.unused_settings("direct", path=RiccatiPath()) == ["executor", "progress"]
    plain = (SLS(horizon=5) + H2()).solve(plant)
    assert plain.info["unused_settings"] == []
