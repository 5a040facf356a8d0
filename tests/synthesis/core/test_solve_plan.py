"""plan(): a printable table that is still a sequence of dicts, the same error wrapping as solve(), and the
settings the answering path does not use; the memory estimates against tracemalloc's measured peak, and the memory
available under a cgroup limit or ``ulimit -v``."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import tracemalloc

import numpy as np
import pytest
import scipy.linalg as la

import slspy
import slspy._validation as validation
from slspy.exceptions import ResourceLimitError, SolverError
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
    assert all(set(row) == {"path", "accepted", "reason", "seconds", "memory", "fits", "in_time", "rank"}
               for row in plan)
    ranks = sorted(row["rank"] for row in plan if row["accepted"])
    assert ranks == list(range(len(ranks))) and all(row["rank"] is None for row in plan if not row["accepted"])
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


class _Fixed(SolvePath):
    """A path that accepts everything with a fixed estimate and tier, and answers with its own name."""

    def __init__(self, name: str, seconds: float, rank: int) -> None:
        self.name, self.seconds, self.rank = name, seconds, rank

    def accepts(self, problem):
        return None

    def estimate(self, problem):
        return Cost(self.seconds, 0.0)

    def solve(self, problem):
        raise slspy.synthesis.core.paths.PathDeclined(f"{self.name} tried")


def test_auto_tries_paths_in_time_first_then_by_declared_rank_then_estimate_then_order(monkeypatch):
    """The tier decides before the estimates (a slow path of a lower rank runs before a fast one), but a path
    estimated over time_limit never runs before one within it."""
    paths = (_Fixed("slow-first", 50.0, -1), _Fixed("fast", 1.0, 0), _Fixed("faster", 0.5, 0),
             _Fixed("tie", 0.5, 0), _Fixed("over-time", 100.0, -5))
    monkeypatch.setattr(SLS, "_paths", paths)
    plant = slspy.systems.chain(3)

    def tried(alg):
        with pytest.raises(slspy.NotSupportedError) as info:
            alg.solve(plant)
        return [part.split(":")[0].strip() for part in str(info.value).split(": ", 1)[1].split(";")]

    def planned(alg):
        return [name for _, name in sorted((row["rank"], row["path"]) for row in alg.plan(plant))]

    alg = SLS(horizon=3, time_limit=60.0) + H2()
    assert tried(alg) == planned(alg) == ["slow-first", "faster", "tie", "fast", "over-time"]
    assert alg.plan(plant).chosen == "slow-first"
    short = SLS(horizon=3, time_limit=10.0) + H2()
    assert tried(short) == planned(short) == ["faster", "tie", "fast", "over-time", "slow-first"]
    assert short.plan(plant).chosen == "faster"


def test_no_hinf_or_column_estimate_is_derived_from_another_paths_estimate(monkeypatch):
    """Every H-infinity path and the localized conic column path estimate without asking the generic cvxpy path
    (their order against it is their declared rank). Only the unlocalized column path asks it: it counts n
    problems as large as the centralized one."""
    from slspy.sls import ElementwiseL1, HInf
    from slspy.synthesis.core.paths import CvxpyPath

    def refuse(self, problem):
        raise AssertionError("CvxpyPath.estimate was asked")

    monkeypatch.setattr(CvxpyPath, "estimate", refuse)
    plant = slspy.systems.chain(4)
    for alg in (SLS(horizon=4) + HInf(), SLS(horizon=4) + HInf() + Locality(d=2),
                SLS(horizon=4) + ElementwiseL1() + Locality(d=2)):
        problem = alg.make_problem(plant)
        for path in SLS.solve_paths():
            if path.name != "cvxpy" and path.accepts(problem) is None:
                assert path.estimate(problem).seconds > 0


def test_cost_profile_reads_the_refusals_kind_not_its_wording(monkeypatch):
    import numpy as np

    from slspy.synthesis.core.paths import Refusal
    from slspy.synthesis.sls import paths as sls_paths

    base = slspy.systems.chain(4)
    coupled = slspy.LTISystem(A=base.A, B1=np.ones((4, 4)) + np.eye(4), B2=base.B2, C1=base.C1, D12=base.D12)
    alg = SLS(horizon=4) + H2()
    assert alg.cost_profile(alg.make_problem(coupled)) == "state-feedback-coupled"  # B1 B1' is not diagonal
    assert alg.cost_profile(alg.make_problem(base)) == "state-feedback"
    monkeypatch.setattr(sls_paths, "plan_columns", lambda problem: Refusal("reworded", kind="coupled-columns"))
    assert alg.cost_profile(alg.make_problem(base)) == "state-feedback-coupled"
    monkeypatch.setattr(sls_paths, "plan_columns", lambda problem: "B1 B1' is not diagonal (a plain string)")
    assert alg.cost_profile(alg.make_problem(base)) == "state-feedback"
    reason = Refusal("text", kind="k")
    import pickle

    assert pickle.loads(pickle.dumps(reason)).kind == "k" and pickle.loads(pickle.dumps(reason)) == "text"


def test_every_sls_path_declares_its_rank_and_the_hinf_ranks_order_the_exact_paths_first():
    from slspy.sls import HInf
    from slspy.synthesis.core.paths import SolvePath

    undeclared = [p.name for p in SLS.solve_paths()
                  if not any("rank" in k.__dict__ for k in type(p).__mro__ if k is not SolvePath)]
    assert not undeclared
    plan = (SLS(horizon=4) + HInf()).plan(slspy.systems.chain(3))
    order = [row["path"] for row in sorted((r for r in plan if r["accepted"]), key=lambda r: r["rank"])]
    assert order[:4] == ["hinf-modal", "hinf-primal-dual", "hinf-dual-barrier", "scs-hinf-certified"]
    assert set(order[4:]) == {"cvxpy", "cvxpy-hinf-cuts"}


# -- memory estimates against the measured peak, the memory available --------------------------------------------------


LOC = dict(d=3, comm_speed=2, act_delay=1)


SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))), "src")


def _run_script(code: str, *, timeout: float = 120.0, preexec=None) -> str:
    """Run ``code`` in a fresh interpreter (slspy from this checkout); its stdout, or fail with its stderr."""
    env = dict(os.environ, PYTHONPATH=SRC, OPENBLAS_NUM_THREADS="1", MPLBACKEND="Agg")
    try:
        out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env, capture_output=True,
                             text=True, timeout=timeout, preexec_fn=preexec)
    except subprocess.TimeoutExpired:
        pytest.fail(f"the script did not finish in {timeout} s (a hang)")
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def _peak_bytes(function) -> tuple[object, int]:
    """``function()`` and the peak of the memory it allocated (tracemalloc, after a warm-up call)."""
    function()  # imports and caches first: they are not the solve's
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        out = function()
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    return out, peak


def _estimate(alg, plant, path: str) -> float:
    (row,) = [r for r in alg.plan(plant) if r["path"] == path]
    assert row["accepted"], row
    return float(row["memory"])


def test_riccati_estimate_covers_its_measured_peak():
    """``direct-riccati`` estimated ``8 (T+2) (3 n^2 + 2 m n)`` bytes, but its KKT-residual check held a
    dozen ``(T, n, n)`` temporaries at once: at ``T = 10^5`` on the paper's chain the estimate was 400 MB
    and the solve peaked at 1.3 GB (ru_maxrss)::

        alg = SLS(horizon=100_000, method="direct-riccati") + H2()
        alg.plan(slspy.systems.chain(10))   # memory 4.0e8
        alg.solve(slspy.systems.chain(10))  # peak RSS 1.3e9

    The residual check now runs in blocks of bounded size (9.5 n^2 floats per tap at the peak) and the
    estimate counts what is held. Here: the measured peak (tracemalloc) is below the estimate, and the
    estimate is at most twice the peak; the answer still equals the DARE cost.
    """
    plant = slspy.systems.chain(10)
    alg = SLS(horizon=3000, method="direct-riccati") + H2()
    result, peak = _peak_bytes(lambda: alg.solve(plant))
    estimate = _estimate(alg, plant, "direct-riccati")
    assert peak <= estimate <= 2.0 * peak
    d = plant.dense
    P = la.solve_discrete_are(d("A"), d("B2"), d("C1").T @ d("C1"), d("D12").T @ d("D12"))
    assert result.objective_value == pytest.approx(float(np.trace(d("B1").T @ P @ d("B1"))), rel=1e-12)


@pytest.mark.parametrize("n, horizon, local", [(10, 1000, False), (10, 3000, True), (30, 400, True)])
def test_columns_estimate_covers_its_measured_peak(n, horizon, local):
    """``direct-columns`` counted only the columns' results (``48 T n (f_x + f_u)`` bytes): the banded KKT
    matrix and LU factor of a local problem, the triplets that build them and the dense maps (held
    three times: the solve's, the controller's, the result's) were left out, so the estimate was 6 to 8
    times below the peak::

        alg = SLS(horizon=10_000, method="direct-columns") + H2()
        alg.plan(slspy.systems.chain(10))    # memory 9.6e7
        alg.solve(slspy.systems.chain(10))   # tracemalloc peak 8.1e8

    Now the measured peak is below the estimate, and the estimate within twice the peak.
    """
    plant = slspy.systems.chain(n)
    alg = SLS(horizon=horizon, method="direct-columns") + H2()
    if local:
        alg += Locality(**LOC)
    _, peak = _peak_bytes(lambda: alg.solve(plant))
    estimate = _estimate(alg, plant, "direct-columns")
    assert peak <= estimate <= 2.0 * peak


def test_available_memory_honours_a_cgroup_limit(monkeypatch):
    """``available_memory()`` read ``MemAvailable`` only, which in a container is the host's: a solve that
    fits the host but not the container's memory limit (cgroup ``memory.max``) was started and killed by
    the kernel instead of raising ``ResourceLimitError``. Simulated cgroup v2 limit of 1 GiB with 300 MiB
    in use (100 MiB of it reclaimable page cache): 824 MiB are left, and a plan that needs more is refused
    before anything is allocated."""
    files = {"/sys/fs/cgroup/memory.max": float(2**30), "/sys/fs/cgroup/memory.current": 300.0 * 2**20}
    monkeypatch.setattr(validation, "_read_number", lambda path: files.get(path))
    monkeypatch.setattr(validation, "_stat_field",
                        lambda path, field: 100.0 * 2**20 if field == "inactive_file" else 0.0)
    assert validation.available_memory() == pytest.approx(824.0 * 2**20)
    plant = slspy.systems.chain(10)
    alg = SLS(horizon=200_000, method="direct-riccati") + H2()
    assert _estimate(alg, plant, "direct-riccati") > 2**30
    with pytest.raises(ResourceLimitError, match="824 MiB"):
        alg.solve(plant)


def test_available_memory_honours_ulimit_v():
    """Under ``ulimit -v`` (``RLIMIT_AS``) a solve whose estimate exceeded the address space left was
    started and died with numpy's untyped ``MemoryError`` after a minute::

        (ulimit -v 8000000; python -c "import slspy; from slspy.sls import SLS, H2;
            (SLS(horizon=10**6) + H2()).solve(slspy.systems.chain(10))")   # MemoryError after 52 s

    Now the address space left counts as available memory: ``ResourceLimitError`` at once."""
    out = _run_script("""
        import resource, time
        size = [float(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmSize:")][0]
        resource.setrlimit(resource.RLIMIT_AS, (int(size + 2**30), resource.RLIM_INFINITY))
        import slspy
        from slspy._validation import available_memory
        from slspy.sls import SLS, H2
        print("available", available_memory())
        started = time.perf_counter()
        try:
            (SLS(horizon=10**6) + H2()).solve(slspy.systems.chain(10))
        except slspy.ResourceLimitError:
            print("refused", time.perf_counter() - started)
    """)
    lines = dict(line.split() for line in out.split("\n") if line)
    assert float(lines["available"]) <= 2**30
    assert float(lines["refused"]) < 10.0
