"""single_threaded() limits every BLAS the solves use, scipy's own OpenBLAS included, even when it is entered
before scipy.linalg is loaded (the first solve after ``import slspy``)."""

import subprocess
import sys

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
    """The SLS baseline (a Riccati equation of the plant's size) runs with one BLAS thread on a small plant."""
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
    (SLS(horizon=5) + H2()).solve(slspy.systems.chain(4))
    assert seen == [1]
