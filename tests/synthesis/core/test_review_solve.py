"""Review of the solve paths (issue 11): concurrency, bad input, honest estimates, resource limits.

Each test's docstring holds the reproduction of the defect it pins; the assertions are against
independent references (scipy's DARE, tracemalloc's measured peak, the limits set by the test).
"""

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
from slspy.exceptions import DimensionError, InvalidValueError, ResourceLimitError
from slspy.synthesis.sls import H2, L1, SLS, Custom, HInf, Locality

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


# -- concurrency: processes forked after a Clarabel solve ----------------------------------------------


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


# -- honest memory estimates ---------------------------------------------------------------------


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


def test_riccati_blocked_residual_check_on_a_badly_scaled_plant():
    """The blocked residual check (several blocks of taps at ``T = 6000`` on 8 states) still certifies the
    recursion on ``B2 = 1e-3 I`` (inputs of 1e3): the path is ``direct-riccati`` (not declined) and the cost
    equals ``trace(B1' P B1)`` from scipy's DARE (the FIR optimum tends to it with the horizon)."""
    base = slspy.systems.chain(8)
    n = 8
    eye, zero = np.eye(n), np.zeros((n, n))
    plant = slspy.LTISystem(A=base.dense("A"), B1=eye, B2=1e-3 * eye, C1=np.vstack([eye, zero]),
                            D12=np.vstack([zero, eye]))
    result = (SLS(horizon=6000) + H2()).solve(plant)
    assert result.info["path"] == "direct-riccati"
    d = plant.dense
    P = la.solve_discrete_are(d("A"), d("B2"), d("C1").T @ d("C1"), d("D12").T @ d("D12"))
    assert result.objective_value == pytest.approx(float(np.trace(P)), rel=1e-9)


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


# -- resource limits: containers and ulimit -v -----------------------------------------------------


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


# -- bad input -----------------------------------------------------------------------------------


@pytest.mark.parametrize("module", [H2, HInf, L1])
@pytest.mark.parametrize("weight", ["C1", "D12", "B1", "D21", "D11"])
@pytest.mark.parametrize("value, error", [(np.nan, InvalidValueError), ("abc", InvalidValueError),
                                          ([[1.0, 2.0], [3.0]], DimensionError), (True, InvalidValueError),
                                          (np.array([[1 + 2j]]), InvalidValueError)])
def test_objective_weights_are_checked_when_the_module_is_made(module, weight, value, error):
    """A NaN, text, ragged, boolean or complex weight was stored as given and only looked at during the
    solve; a weight the plant does not use was never looked at, so the solve succeeded::

        (SLS(horizon=3) + H2(D21="abc")).solve(slspy.systems.chain(2))    # optimal, "abc" ignored
        (SLS(horizon=3) + H2(D21=float("nan"))).solve(slspy.systems.chain(2))

    Now the module refuses it when it is made, naming the weight."""
    with pytest.raises(error, match=weight):
        module(**{weight: value})


def test_valid_weights_are_kept_as_given():
    """Dense, sparse and list weights are still accepted (and solve as the plant's own matrices do)."""
    import scipy.sparse as sp

    plant = slspy.systems.chain(3)
    eye, zero = np.eye(3), np.zeros((3, 3))
    plain = (SLS(horizon=6) + H2()).solve(plant).objective_value
    for C1 in (np.vstack([eye, zero]), sp.csr_array(np.vstack([eye, zero])), np.vstack([eye, zero]).tolist()):
        assert (SLS(horizon=6) + H2(C1=C1)).solve(plant).objective_value == pytest.approx(plain, rel=1e-12)


@pytest.mark.parametrize("mask", [np.nan, "abc", [[1, 0], [1]], np.full((2, 2), np.inf), np.array([[1j]])])
def test_iop_support_mask_refuses_bad_masks(mask):
    """``slspy.iop.SupportMask`` compared the mask with 0 as given: NaN counted as "allowed", a string
    became one ``True``, and a ragged list raised numpy's untyped ``ValueError``::

        slspy.iop.SupportMask({"Y": [[1, 0], [1]]})   # ValueError: inhomogeneous shape
        slspy.iop.SupportMask({"Y": float("nan")})    # accepted

    It now checks the masks as the SLS ``SupportMask`` does (typed errors that say what to pass)."""
    with pytest.raises(InvalidValueError, match="mask for Y"):
        slspy.iop.SupportMask({"Y": mask})


def test_iop_support_mask_numeric_masks_still_work():
    """0/1 masks are still masks: the solve with ``[[1, 0], [0, 1]]`` equals the one with booleans."""
    eye, zero = np.eye(2), np.zeros((2, 2))
    plant = slspy.LTIFIRSystem(G=np.array([zero, eye, 0.5 * eye]), P_yw=np.array([eye]),
                               P_zu=np.array([zero, eye]), P_zw=np.array([eye, eye]))  # an objective that sees Y
    numeric = (slspy.iop.IOP(horizon=4) + slspy.iop.H2() + slspy.iop.SupportMask({"Y": [[1, 0], [0, 1]]}))
    boolean = (slspy.iop.IOP(horizon=4) + slspy.iop.H2() + slspy.iop.SupportMask({"Y": np.eye(2, dtype=bool)}))
    a, b = numeric.solve(plant), boolean.solve(plant)
    assert a.objective_value == pytest.approx(b.objective_value, rel=1e-12)
    assert np.all(np.asarray(a.maps["Y"])[:, [0, 1], [1, 0]] == 0)


def test_custom_objective_that_is_complex_or_not_finite():
    """A Custom function returning a complex expression surfaced as cvxpy's untyped ``ValueError`` ("The
    'minimize' objective must be real valued"), and one with a NaN constant as an error about the cvxpy
    path's result, not about the function::

        f = lambda phi, h: h + 1j
        (SLS(horizon=5) + H2() + Custom(f)).solve(slspy.systems.chain(3))             # ValueError
        g = lambda phi, h: h + float("nan")
        (SLS(horizon=5) + H2() + Custom(g)).solve(slspy.systems.chain(3))             # "CvxpyPath ... nan"

    Both are now ``InvalidValueError`` naming the function."""
    plant = slspy.systems.chain(3)

    def complex_term(phi, h):
        return h + 1j

    def nan_term(phi, h):
        return h + float("nan")

    def nan_alone(phi, h):
        return float("nan")

    for function, text in ((complex_term, "complex"), (nan_term, "NaN"), (nan_alone, "nan")):
        with pytest.raises(InvalidValueError, match=function.__name__) as info:
            (SLS(horizon=5) + H2() + Custom(function)).solve(plant)
        assert text in str(info.value)
