"""single_threaded() limits every BLAS the solves use, scipy's own OpenBLAS included, even when it is entered
before scipy.linalg is loaded (the first solve after ``import slspy``); processes forked after a solve do
not hang, and an explicit solver thread count is kept."""

import os
import subprocess
import sys
import textwrap

import pytest

_CODE = """
import slspy
from slspy.synthesis.core.executors import single_threaded
from threadpoolctl import threadpool_info
assert 'scipy.linalg._fblas' not in __import__('sys').modules
with single_threaded():
    import scipy.linalg
    scipy.linalg.solve
    inside = [(i['filepath'], i['num_threads']) for i in threadpool_info() if i['internal_api'] == 'openblas']
outside = [(i['filepath'], i['num_threads']) for i in threadpool_info() if i['internal_api'] == 'openblas']
print(repr((inside, outside)))
"""


def test_single_threaded_limits_scipys_openblas_when_entered_before_scipy_linalg_loads():
    pytest.importorskip("threadpoolctl")
    out = subprocess.run([sys.executable, "-c", _CODE], capture_output=True, text=True, check=True,
                         env={"OPENBLAS_NUM_THREADS": "2", "PATH": "", "PYTHONPATH": ":".join(sys.path)})
    inside, outside = eval(out.stdout.strip().splitlines()[-1])  # noqa: S307 - our own repr
    scipy_libs = [threads for path, threads in inside if "scipy_openblas-" in path or "scipy" in path]
    if len(inside) < 2:
        pytest.skip(f"one OpenBLAS only in this environment ({inside})")
    assert scipy_libs and all(threads == 1 for _, threads in inside), inside
    assert all(threads == 2 for _, threads in outside), outside  # restored afterwards


def test_small_plants_are_post_processed_single_threaded(monkeypatch):
    """The SLS baseline (a Riccati equation of the plant's size) runs with one BLAS thread on a small plant;
    below BLAS_THREADING_FLOOR rows (where OpenBLAS's products run on one thread whatever the setting) the
    limiter is not entered at all."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    import slspy
    from slspy.sls import H2, SLS
    from slspy.synthesis.sls import algorithm as sls_algorithm

    seen = []
    original = sls_algorithm.SLS.postprocess

    def spy(self, problem, solution):
        seen.append(max(i["num_threads"] for i in threadpoolctl.threadpool_info() if i["internal_api"] == "openblas"))
        return original(self, problem, solution)

    monkeypatch.setattr(sls_algorithm.SLS, "postprocess", spy)
    from slspy.synthesis.core.executors import BLAS_THREADING_FLOOR

    outside = max(i["num_threads"] for i in threadpoolctl.threadpool_info() if i["internal_api"] == "openblas")
    (SLS(horizon=5) + H2()).solve(slspy.systems.chain(4))  # 4 states + 4 inputs: below the floor
    n = BLAS_THREADING_FLOOR  # n states + n inputs: above it
    (SLS(horizon=5) + H2()).solve(slspy.systems.chain(n))
    assert seen == [outside, 1]


# -- processes forked after a solve, the solvers' thread count ---------------------------------------------------------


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


def test_forked_workers_after_a_cvxpy_solve_do_not_hang():
    """Clarabel's first solve started a process-wide pool of native threads (its ``max_threads=0``), and a
    worker forked after that (``concurrent.futures.ProcessPoolExecutor`` on Linux, start method "fork")
    hung for ever in its own Clarabel solve::

        import concurrent.futures as cf, multiprocessing as mp, slspy
        from slspy.sls import SLS, H2, Locality
        def f(_):
            return (SLS(horizon=10) + H2() + Locality(d=6, comm_speed=2, act_delay=1)).solve(
                slspy.systems.chain(6, sensor_density=1.0)).objective_value   # output feedback: "cvxpy"
        f(0)
        with cf.ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as ex:
            list(ex.map(f, range(2)))                                           # never returned

    The cvxpy paths now run Clarabel with ``max_threads=1`` unless told otherwise: no thread is started,
    the forked workers answer, and equal the serial solve to 1e-10 (which equals the direct KKT path).
    """
    out = _run_script("""
        import concurrent.futures as cf, multiprocessing as mp, os, numpy as np, slspy
        from slspy.sls import SLS, H2, Locality
        plant = slspy.systems.chain(5, sensor_density=1.0)
        def f(method):
            alg = SLS(horizon=8, method=method) + H2() + Locality(d=5, comm_speed=2, act_delay=1)
            r = alg.solve(plant)
            return r.objective_value, {k: np.asarray(v) for k, v in r.maps.items()}
        serial = f("cvxpy")
        print("threads", len(os.listdir("/proc/self/task")))
        kkt = f("direct-kkt")
        with cf.ProcessPoolExecutor(2, mp_context=mp.get_context("fork")) as ex:
            forked = list(ex.map(f, ["cvxpy"] * 3, timeout=60))
        gap = max(abs(v - serial[0]) + max(float(np.abs(m[k] - serial[1][k]).max()) for k in m) for v, m in forked)
        print("gap", gap)
        print("kkt", abs(kkt[0] - serial[0]) / kkt[0])
    """, timeout=150)
    lines = dict(line.split() for line in out.split("\n") if line)
    assert int(lines["threads"]) == 1  # Clarabel started no thread pool
    assert float(lines["gap"]) <= 1e-10
    assert float(lines["kkt"]) <= 1e-6  # the conic answer is the KKT one


def test_solver_options_keep_an_explicit_max_threads():
    """The default ``max_threads=1`` is for Clarabel only and never overrides the user's value."""
    from slspy.synthesis.core.cvxpy_backend import solver_options

    assert solver_options(None, {}) == {"max_threads": 1}
    assert solver_options("CLARABEL", {"max_threads": 4, "tol_gap_abs": 1e-9}) == {"max_threads": 4,
                                                                                   "tol_gap_abs": 1e-9}
    assert solver_options("SCS", {"eps": 1e-6}) == {"eps": 1e-6}
