"""The synthesis core: solve paths as objects, capabilities, per-solve state, layering, lazy imports."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from sls_helpers import lqg_cost, lqr_cost, output_feedback_chain

import slspy
from slspy.sls import H2, SLS, ActuatorNorm, Custom, ElementwiseL1, Locality, SLSConstraint, SupportMask
from slspy.synthesis.core import Cost, PathDeclined, Solution, SolvePath
from slspy.synthesis.core.paths import KKTPath

ROOT = Path(__file__).resolve().parents[3]
SRC = ROOT / "src" / "slspy"
LOC = dict(d=3, comm_speed=2, act_delay=1)


def _maps_equal(a, b) -> bool:
    if a.keys() != b.keys():
        return False
    return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)


# -- concurrency ----------------------------------------------------------------------------------
def _jobs():
    fir = slspy.LTIFIRSystem.from_lti(slspy.systems.chain(6), taps=30)
    return [
        ("localized 60", lambda: (SLS(horizon=12) + H2() + Locality(**LOC)).solve(slspy.systems.chain(60))),
        ("localized grid", lambda: (SLS(horizon=10) + H2() + Locality(d=2)).solve(slspy.systems.grid_2d(5, 6))),
        ("centralized", lambda: (SLS(horizon=15) + H2()).solve(slspy.systems.chain(12))),
        ("centralized kkt", lambda: (SLS(horizon=8, decomposition=False) + H2()).solve(slspy.systems.chain(7))),
        ("output feedback", lambda: (SLS(horizon=8) + H2()).solve(output_feedback_chain(4, sigma=0.5))),
        ("iop", lambda: (slspy.IOP(horizon=8) + slspy.iop.H2()).solve(fir)),
        ("l1 columns", lambda: (SLS(horizon=6) + H2() + 0.1 * ElementwiseL1() + Locality(d=2)).solve(
            slspy.systems.chain(8))),
        ("localized 200", lambda: (SLS(horizon=20) + H2() + Locality(**LOC)).solve(slspy.systems.chain(200))),
    ]


def test_concurrent_solves_in_threads_equal_their_serial_answers_bit_for_bit():
    jobs = _jobs()
    serial = {name: job() for name, job in jobs}
    results: dict[str, list] = {name: [] for name, _ in jobs}
    errors: list[BaseException] = []

    def worker(offset: int) -> None:
        try:
            for k in range(len(jobs)):  # every thread runs every job, in a different order
                name, job = jobs[(k + offset) % len(jobs)]
                results[name].append(job())
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(2 * i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    for name, ref in serial.items():
        assert len(results[name]) == 4
        for res in results[name]:
            assert res.info["path"] == ref.info["path"]
            assert res.objective_value == ref.objective_value, name
            assert _maps_equal(res.maps, ref.maps), name


def test_no_module_level_mutable_state_in_the_synthesis_packages():
    """Module-level assignments of dicts/lists/sets (per-solve state) are a bug; constants are tuples/numbers."""
    offenders = []
    for path in sorted((SRC / "synthesis").rglob("*.py")):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in tree.body:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(
                node, ast.AnnAssign) else []
            value = getattr(node, "value", None)
            if isinstance(value, (ast.Dict, ast.List, ast.Set, ast.DictComp, ast.ListComp, ast.SetComp)):
                names = [t.id for t in targets if isinstance(t, ast.Name)]
                if names and names != ["__all__"]:
                    offenders.append(f"{path.relative_to(SRC)}: {names}")
    assert not offenders, offenders


# -- the path contract --------------------------------------------------------------------------------
def _table():
    chain = slspy.systems.chain
    return [
        ("sf centralized", chain(6), [H2()], lqr_cost(chain(6))),
        ("sf localized", chain(8), [H2(), Locality(**LOC)], None),
        ("sf l1 localized", chain(6), [H2(), 0.2 * ElementwiseL1(), Locality(d=2)], None),
        ("sf actuator norm", chain(5), [H2(), ActuatorNorm()], None),
        ("of centralized", output_feedback_chain(3, sigma=0.5), [H2()], None),
    ]


@pytest.mark.parametrize("case", _table(), ids=lambda c: c[0])
def test_accepts_agrees_with_what_each_path_solves(case):
    _, system, modules, _ = case
    ref = SLS(horizon=12, method="cvxpy", decomposition=False, solver_options={
        "tol_gap_abs": 1e-11, "tol_gap_rel": 1e-11, "tol_feas": 1e-11})
    for m in modules:
        ref += m
    want = ref.solve(system).objective_value
    alg = SLS(horizon=12)
    for m in modules:
        alg += m
    paths = {p.name: p for p in SLS.solve_paths()}
    for row in alg.plan(system):
        forced = SLS(horizon=12, method=paths[row["path"]])  # the instance: "cvxpy" alone is also a family
        for m in modules:
            forced += m
        if row["accepted"]:
            res = forced.solve(system)
            assert res.info["path"] == row["path"]
            assert res.objective_value == pytest.approx(want, rel=1e-6), row["path"]
        else:
            with pytest.raises(slspy.NotSupportedError, match=row["path"]):
                forced.solve(system)


def test_info_records_the_path_and_the_rejected_ones():
    res = (SLS(horizon=20) + H2() + Locality(**LOC)).solve(slspy.systems.chain(30))
    assert res.info["path"] == "direct-columns"
    assert "restricts" in res.info["rejected"]["direct-riccati"]
    assert set(res.info["estimates"]) >= {"direct-columns", "direct-kkt", "cvxpy"}
    with pytest.raises(TypeError):
        res.info["path"] = "x"


def test_riccati_covers_any_horizon_and_equals_the_dare():
    system = slspy.systems.chain(10)
    res = (SLS(horizon=90) + H2()).solve(system)
    assert res.info["path"] == "direct-riccati"
    assert res.objective_value == pytest.approx(lqr_cost(system), rel=1e-9)  # the FIR optimum reaches LQR
    ref = (SLS(horizon=70, decomposition=False) + H2()).solve(slspy.systems.chain(5))
    fast = (SLS(horizon=70) + H2()).solve(slspy.systems.chain(5))
    assert (ref.info["path"], fast.info["path"]) == ("direct-kkt", "direct-riccati")
    np.testing.assert_allclose(fast.maps["u"], ref.maps["u"], atol=1e-10)


def test_localized_columns_cover_horizons_beyond_62_taps():
    system = slspy.systems.chain(12)
    cols = (SLS(horizon=70) + H2() + Locality(d=3)).solve(system)
    cent = (SLS(horizon=70, decomposition=False) + H2() + Locality(d=3)).solve(system)
    assert (cols.info["path"], cent.info["path"]) == ("direct-columns", "direct-kkt")
    for name in ("x", "u"):
        np.testing.assert_allclose(cols.maps[name], cent.maps[name], atol=1e-10, rtol=0)
    assert cols.objective_value == pytest.approx(cent.objective_value, rel=1e-10)
    # a per-tau mask whose pattern changes after tau = 62 (bits beyond the first word)
    mask = np.ones((71, 12, 12), dtype=bool)
    mask[65:, 0, 1] = False
    a = (SLS(horizon=70) + H2() + Locality(d=3) + SupportMask({"x": mask})).solve(system)
    b = (SLS(horizon=70, decomposition=False) + H2() + Locality(d=3) + SupportMask({"x": mask})).solve(system)
    assert a.info["path"] == "direct-columns" and np.all(a.maps["x"][65:, 0, 1] == 0)
    np.testing.assert_allclose(a.maps["x"], b.maps["x"], atol=1e-10, rtol=0)


def test_output_feedback_default_path_equals_lqg():
    system = output_feedback_chain(4, sigma=0.5)
    res = (SLS(horizon=40) + H2()).solve(system)
    assert res.info["path"] == "direct-twosided"
    assert res.objective_value == pytest.approx(lqg_cost(system), rel=1e-9)


# -- capabilities ---------------------------------------------------------------------------------------
class MyH2(H2):
    """A user subclass that only adds a parameter."""

    def __init__(self, *, note: str = "", **weights):
        super().__init__(**weights)
        self.note = note


class Banded(SLSConstraint):
    """A user constraint that declares only support()."""

    def __init__(self, width: int) -> None:
        self.width = width

    def support(self, system, horizon):
        n = system.n_states
        band = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= self.width
        return {"x": np.broadcast_to(band, (horizon + 1, n, n))}


def test_user_subclass_and_support_only_constraint_keep_the_column_path():
    system = slspy.systems.chain(20)
    ref = (SLS(horizon=10, decomposition=False) + H2() + Banded(3)).solve(system)
    res = (SLS(horizon=10) + MyH2(note="mine") + Banded(3)).solve(system)
    assert res.info["path"] == "direct-columns"
    assert res.objective_value == pytest.approx(ref.objective_value, rel=1e-10)
    np.testing.assert_allclose(res.maps["x"], ref.maps["x"], atol=1e-10)
    assert np.all(res.maps["x"][:, 0, 5] == 0)
    assert (SLS(horizon=10) + MyH2()).solve(system).info["path"] == "direct-riccati"


def test_a_subclass_that_changes_compose_loses_the_fast_paths():
    class Doubled(H2):
        def compose(self, phi, h):
            return 2 * super().compose(phi, 0) + h

    m = Doubled()
    assert not m.quadratic and not m.column_separable
    res = (SLS(horizon=6) + Doubled()).solve(slspy.systems.chain(4))
    assert res.info["path"] == "cvxpy"
    ref = (SLS(horizon=6) + 2.0 * H2()).solve(slspy.systems.chain(4))
    assert res.objective_value == pytest.approx(ref.objective_value, rel=1e-6)


def test_testing_checks_catch_a_module_that_drops_h():
    from slspy.testing import check_constraint, check_objective

    for module in (H2(), 3.0 * H2(), ElementwiseL1(), ActuatorNorm(), MyH2()):
        check_objective(module)
    for module in (Locality(d=2), SupportMask({"x": np.eye(3, dtype=bool)}), Banded(1)):
        check_constraint(module)

    class Forgetful(H2):
        def compose(self, phi, h):
            return super().compose(phi, 0)  # forgets "+ h"

        def compose_quadratic(self, phi, h):
            return super().compose_quadratic(phi, h)

    with pytest.raises(slspy.ConformanceError, match="threads h"):
        check_objective(Forgetful())

    class ForgetfulQuadratic(H2):
        def compose_quadratic(self, phi, h):
            return super().compose_quadratic(phi, phi.zero_quadratic())

    with pytest.raises(slspy.ConformanceError, match="compose_quadratic threads h"):
        check_objective(ForgetfulQuadratic())

    class BadMask(SLSConstraint):
        def support(self, system, horizon):
            return {"x": np.ones((2, 2), dtype=bool)}

    with pytest.raises(slspy.ConformanceError, match="shape"):
        check_constraint(BadMask())


# -- user paths ----------------------------------------------------------------------------------------
class DenseLstsqPath(SolvePath):
    """A user path: the quadratic problem by a dense null-space solve (small problems only)."""

    name = "dense-lstsq"
    family = "direct"

    def accepts(self, problem):
        return KKTPath().accepts(problem) or (None if problem.n_variables_estimate <= 3000 else "too large")

    def estimate(self, problem):
        return Cost(1e-9, 1.0)  # claims to be the cheapest

    def solve(self, problem):
        import time

        from slspy.synthesis.core.kkt import solve_dense_equality_qp

        form = problem.quadratic
        phi = problem.variables
        E, e = problem.stacked_equalities()
        H, g = form.normal_equations(phi.n_variables)
        t = time.perf_counter()
        v = solve_dense_equality_qp(H, g, E, e)
        if v is None:
            raise PathDeclined("inconsistent equations")
        phi.set_value(v)
        return Solution(maps=problem.algorithm.read_maps(phi), value=form.value(v), solver=self.name,
                        solve_time=time.perf_counter() - t, built_at=t)


def test_a_user_path_is_one_more_class():
    system = slspy.systems.chain(5)
    ref = (SLS(horizon=8) + H2(B1=np.ones((5, 5)))).solve(system)  # not column-separable: direct-kkt
    mine = (SLS(horizon=8, method=DenseLstsqPath()) + H2(B1=np.ones((5, 5)))).solve(system)
    assert mine.info["path"] == "dense-lstsq" and ref.info["path"] == "direct-kkt"
    assert mine.objective_value == pytest.approx(ref.objective_value, rel=1e-9)

    class MySLS(SLS):
        pass

    MySLS.register_path(DenseLstsqPath())
    res = (MySLS(horizon=8) + H2(B1=np.ones((5, 5)))).solve(system)
    assert res.info["path"] == "dense-lstsq"
    assert (SLS(horizon=8) + H2(B1=np.ones((5, 5)))).solve(system).info["path"] == "direct-kkt"  # SLS unchanged
    assert (MySLS(horizon=8, method="dense-lstsq") + H2()).solve(system).info["path"] == "dense-lstsq"
    with pytest.raises(slspy.InvalidValueError, match="registered already"):
        MySLS.register_path(DenseLstsqPath())
    with pytest.raises(slspy.InvalidValueError, match="SolvePath"):
        MySLS.register_path("not a path")


def test_a_broken_user_path_gets_a_typed_error():
    class NoCost(DenseLstsqPath):
        name = "no-cost"

        def estimate(self, problem):
            return 1.0

    class NoSolution(DenseLstsqPath):
        name = "no-solution"

        def solve(self, problem):
            return {"x": 1}

    system = slspy.systems.chain(3)
    with pytest.raises(slspy.InvalidValueError, match="Cost"):
        (SLS(horizon=4, method=NoCost()) + H2()).solve(system)
    with pytest.raises(slspy.InvalidValueError, match="Solution"):
        (SLS(horizon=4, method=NoSolution()) + H2()).solve(system)
    with pytest.raises(slspy.InvalidValueError, match="method"):
        SLS(horizon=4, method=None)


# -- memory: refuse before allocating --------------------------------------------------------------------
def test_no_path_that_fits_raises_a_typed_error_before_allocating():
    system = slspy.systems.chain(100_000, sparse=True)
    alg = SLS(horizon=20) + H2() + ActuatorNorm() + Locality(**LOC)
    with pytest.raises(slspy.ResourceLimitError, match="memory") as info:
        alg.solve(system)
    assert isinstance(info.value, MemoryError) and "ActuatorNorm" in str(info.value)
    with pytest.raises(slspy.ResourceLimitError, match="memory_limit"):
        (SLS(horizon=10, memory_limit=1e4) + H2()).solve(slspy.systems.chain(10))
    with pytest.raises(slspy.InvalidValueError, match="memory_limit"):
        SLS(horizon=3, memory_limit=-1)


# -- parameters, copies, reprs -----------------------------------------------------------------------------
def test_plus_copies_by_parameters_and_shares_nothing_mutable():
    base = SLS(horizon=5, solver_options={"max_iter": 50}, executor=("processes", 2))
    other = base + H2()
    assert other is not base and base.modules == [] and len(other.modules) == 1
    assert other.solver_options == base.solver_options and other.solver_options is not base.solver_options
    assert other.executor is not base.executor and other.executor.workers == 2
    assert "SLS(horizon=5" in repr(other) and "H2()" in repr(other) and len(repr(other)) < 200


def test_iop_takes_only_parameters_it_uses():
    for bad in ({"decomposition": True}, {"executor": "processes"}, {"progress": True}):
        with pytest.raises(TypeError):
            slspy.IOP(horizon=3, **bad)
    assert [p.name for p in slspy.IOP.solve_paths()] == ["direct-gram", "cvxpy"]


def test_custom_must_return_an_expression():
    """Reproduction: ``(SLS(horizon=3) + H2() + Custom(lambda phi, h: None)).solve(chain(3))`` (a Custom objective
    returning None or a non-expression) gave status 'optimal' with objective_value = nan; it now raises
    InvalidValueError naming the Custom function and what it must return."""
    with pytest.raises(slspy.InvalidValueError, match="Custom"):
        (SLS(horizon=3) + H2() + Custom(lambda phi, h: None)).solve(slspy.systems.chain(3))
    with pytest.raises(slspy.InvalidValueError, match="scalar"):
        (SLS(horizon=3) + Custom(lambda phi, h: phi.variable)).solve(slspy.systems.chain(3))


def test_check_system_runs_once_per_solve(monkeypatch):
    calls = []
    original = SLS.check_system

    def spy(self, system):
        calls.append(1)
        return original(self, system)

    monkeypatch.setattr(SLS, "check_system", spy)
    (SLS(horizon=4) + H2()).solve(slspy.systems.chain(3))
    assert len(calls) == 1
    (SLS(horizon=4) + H2()).synthesize(slspy.systems.chain(3))
    assert len(calls) == 2


# -- the automatic choice against the benchmark ---------------------------------------------------------------
def test_auto_picks_the_fastest_path_measured_in_the_benchmark():
    """benchmarks/paths.py measured every applicable path; "auto" must pick the fastest (within its noise)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import paths as bench
    finally:
        sys.path.pop(0)
    data = json.loads((ROOT / "benchmarks" / "results" / "paths.json").read_text())
    rows = {row["problem"]: row for row in data["rows"]}
    noise = data["meta"]["noise"]
    for name, system_factory, make in bench.problems():
        row = rows[name]
        measured = {p: v["seconds"] for p, v in row["paths"].items() if "seconds" in v}
        fastest = min(measured.values())
        chosen = [r for r in make().plan(system_factory()) if r["accepted"]]
        pick = min(chosen, key=lambda r: r["seconds"])["path"]
        assert pick in measured, (name, pick)
        assert measured[pick] <= noise * fastest, (name, pick, measured)


# -- layering and lazy imports ----------------------------------------------------------------------------
def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("slspy"):
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("slspy"))
    return out


def test_layering_core_below_sls_and_iop_fir_below_everything():
    problems = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).as_posix()
        used = _imports(path)
        if rel.startswith("synthesis/core/"):
            bad = {u for u in used if u.startswith(("slspy.synthesis.sls", "slspy.synthesis.iop", "slspy.sls",
                                                    "slspy.iop", "slspy.controllers", "slspy.simulation"))}
            problems += [f"{rel} imports {b}" for b in bad]
        if rel.startswith("synthesis/sls/"):
            problems += [f"{rel} imports {u}" for u in used if u.startswith("slspy.synthesis.iop")]
        if rel.startswith("synthesis/iop/"):
            problems += [f"{rel} imports {u}" for u in used if u.startswith("slspy.synthesis.sls")]
        if rel.startswith("synthesis/"):
            # synthesis builds controllers but takes no data types from them
            problems += [f"{rel} imports {u}" for u in used if u.endswith("SparseFIRMap") and "controllers" in u]
        if rel.startswith("fir/"):  # the FIR package (maps, norms, hinf)
            problems += [f"{rel} imports {u}" for u in used
                         if not u.startswith(("slspy.exceptions", "slspy._validation", "slspy.fir."))]
    assert not problems, problems


def test_import_slspy_loads_no_heavy_dependency():
    code = ("import sys, slspy; heavy = [m for m in ('cvxpy', 'matplotlib', 'dask', 'distributed', 'tqdm') "
            "if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
    # and the direct paths never need cvxpy
    code = ("import sys, slspy; from slspy.sls import SLS, H2, Locality; "
            "(SLS(horizon=10) + H2() + Locality(d=2)).solve(slspy.systems.chain(8)); "
            "(SLS(horizon=10) + H2()).solve(slspy.systems.chain(8)); print('cvxpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# -- subclassed modules, malformed supports and user paths, a shared process pool -----------------------------
def test_a_locality_subclass_that_overrides_support_is_honoured_on_every_path():
    from slspy.sls import Locality as Loc

    class MyLocality(Loc):
        def support(self, system, horizon):
            out = super().support(system, horizon)
            out["x"] = out["x"].copy()
            out["x"][:, 0, 2] = False
            return out

    class OnlySparse(SLSConstraint):
        def sparse_support(self, system, horizon):
            import scipy.sparse as sp

            n = system.n_states
            band = sp.csr_array(np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= 2)
            return {"x": [band] * (horizon + 1)}

    system = slspy.systems.chain(6)
    for module, entry in ((MyLocality(d=3), (0, 2)), (OnlySparse(), (0, 5))):
        a = (SLS(horizon=8) + H2() + module).solve(system)
        b = (SLS(horizon=8, decomposition=False) + H2() + module).solve(system)
        assert np.all(a.maps["x"][:, entry[0], entry[1]] == 0) and np.all(b.maps["x"][:, entry[0], entry[1]] == 0)
        assert a.objective_value == pytest.approx(b.objective_value, rel=1e-9)


def test_malformed_supports_and_weights_get_typed_errors_on_every_path():
    system = slspy.systems.chain(5)
    bad = SupportMask({"x": np.ones((9, 5, 4), dtype=bool)})
    for kw in ({}, {"decomposition": False}):
        with pytest.raises(slspy.DimensionError):
            (SLS(horizon=8, **kw) + H2() + bad).solve(system)
        with pytest.raises(slspy.DimensionError, match="D11"):
            (SLS(horizon=6, **kw) + H2(D11=np.ones((3, 3)))).solve(system)

    class Garbage(SLSConstraint):
        def support(self, system, horizon):
            return "everything"

    for kw in ({}, {"decomposition": False}):
        with pytest.raises(slspy.InvalidValueError, match="dict"):
            (SLS(horizon=4, **kw) + H2() + Garbage()).solve(system)


def test_user_paths_that_return_bad_data_get_typed_errors():
    class MissingMap(DenseLstsqPath):
        name = "direct-kkt"  # a user path may reuse a built-in's name when passed as method=

        def solve(self, problem):
            sol = super().solve(problem)
            sol.maps.pop("u")
            return sol

    class Raises(DenseLstsqPath):
        name = "raises"

        def accepts(self, problem):
            raise KeyError("oops")

    system = slspy.systems.chain(3)
    with pytest.raises(slspy.InvalidValueError, match="'u'"):
        (SLS(horizon=4, method=MissingMap()) + H2()).solve(system)
    with pytest.raises(slspy.SolverError, match="accepts raised KeyError"):
        (SLS(horizon=4, method=Raises()) + H2()).solve(system)


def test_processes_executor_shared_by_threads_starts_one_pool():
    from concurrent.futures import ThreadPoolExecutor

    alg = SLS(horizon=10, decomposition=True, executor=("processes", 2)) + H2() + Locality(d=2)
    systems = [slspy.systems.chain(40) for _ in range(4)]
    try:
        with ThreadPoolExecutor(4) as pool:
            results = list(pool.map(alg.solve, systems))
        assert len({r.objective_value for r in results}) == 1
        pools = [v for v in vars(alg.executor).values() if type(v).__name__ == "ProcessPoolExecutor"]
        assert len(pools) <= 1
    finally:
        alg.executor.close()
