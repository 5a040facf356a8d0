"""Output feedback at scale: centralized and localized H2 (LQG) synthesis, time, peak memory, iterations.

Every case runs in its own subprocess, so that its peak memory (``ru_maxrss``) is its own. Cases:

* centralized output-feedback H2 on the paper's chain (``B1 = [I 0]``, ``D21 = [0 0.5 I]``, ``C2 = I``,
  ``T = 20``) at 10..200 states: the default path (``direct-twosided``), against ``method="cvxpy"``
  where that finishes, and the original SLSpy's published times (issue 9: 1.5 s at 10 states, 89 s at
  20 states, hours at 50);
* localized output-feedback H2 (``Locality(d=4, comm_speed=2, act_delay=0)``, ``T = 20``) on chains of
  10^2..10^4 states (``direct-twosided-local``), against cvxpy + Clarabel on the same localized
  problem where that fits;
* the same on power grids with phase-only sensing (``sensors="phase"``-style: ``y = theta + 0.5 v``).

Usage::

    python benchmarks/output_feedback.py            # the full table (about 12 minutes on 2 cores)
    python benchmarks/output_feedback.py --quick    # small sizes only
    python benchmarks/output_feedback.py --frontier # localized chain at 10^3..10^5 states (about 15 minutes)
    python benchmarks/output_feedback.py --stiff    # phase-sensed power grids, 5..2000 buses (about 9 minutes)
    python benchmarks/output_feedback.py --stiff-profile 1000  # where the time goes at 1000 buses

Writes ``benchmarks/results/output_feedback.json`` (``--frontier``: ``output_feedback_frontier.json``, with
the load average around every case and the objective's per-state increment between sizes; ``--stiff``:
``output_feedback_stiff.json``, the dual's iterations with and without the regrouped row side, against cvxpy).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "output_feedback.json"

ORIGINAL_SLSPY = {10: 1.5, 20: 89.0}  # seconds, issue 9 (measured by the author)

CASE_CODE = r'''
import json, resource, sys, time, warnings
import numpy as np, scipy.sparse as sp
import slspy
from slspy.sls import SLS, H2, Locality

kind, size, method, d = sys.argv[1], int(sys.argv[2]), sys.argv[3], int(sys.argv[4])
if method.endswith(":patience"):  # the dual's former stopping rule: 25 iterations without a new best, 3 restarts
    import slspy.synthesis.sls.twosided_local as twosided_local
    twosided_local.PROGRESS_WINDOW = None
    method = method[: -len(":patience")]
if method.endswith(":plain"):  # the dual without the regrouped row side (column equations stay on their side)
    import slspy.synthesis.sls.twosided_local as twosided_local
    twosided_local.REGROUP = False
    method = method[: -len(":plain")]

def of(base, sensors=None, sigma=0.5):
    n, m = base.n_states, base.n_inputs
    rows = np.arange(n) if sensors is None else np.asarray(sensors)
    p = rows.size
    C2 = sp.csr_array((np.ones(p), (np.arange(p), rows)), shape=(p, n))
    return slspy.LTISystem(
        A=sp.csr_array(base.A), B2=sp.csr_array(base.B2),
        B1=sp.hstack([sp.eye_array(n), sp.csr_array((n, p))]).tocsr(),
        D21=sp.hstack([sp.csr_array((p, n)), sigma * sp.eye_array(p)]).tocsr(),
        C1=sp.vstack([sp.eye_array(n), sp.csr_array((m, n))]).tocsr(),
        D12=sp.vstack([sp.csr_array((n, m)), sp.eye_array(m)]).tocsr(), C2=C2, state_feedback=False)

if kind == "chain-central":
    base = slspy.systems.chain(size)
    eye, zero = np.eye(size), np.zeros((size, size))
    system = slspy.LTISystem(A=base.A, B1=np.hstack([eye, zero]), B2=eye, C1=np.vstack([eye, zero]),
                             D12=np.vstack([zero, eye]), C2=eye, D21=np.hstack([zero, 0.5 * eye]))
    alg = lambda: SLS(horizon=20, method=method) + H2()
elif kind == "chain-local":
    system = of(slspy.systems.chain(size, sparse=True))
    alg = lambda: SLS(horizon=20, method=method) + H2() + Locality(d=d, comm_speed=2, act_delay=0)
elif kind == "grid-phase":  # slspy.systems.power_grid(..., sensors="phase"): B1 = [I 0], D21 = [0 I]
    system = slspy.systems.power_grid(size, rng=0, sparse=True, sensors="phase")
    alg = lambda: SLS(horizon=20, method=method) + H2() + Locality(d=d, comm_speed=2, act_delay=0)
elif kind == "grid-local":
    base = slspy.systems.power_grid(size, rng=0, sparse=True)
    system = of(base, sensors=np.arange(0, base.n_states, 2))
    alg = lambda: SLS(horizon=20, method=method) + H2() + Locality(d=d, comm_speed=2, act_delay=0)
repeats = 3 if size <= 50 and method != "cvxpy" else 1
best = np.inf
for _ in range(repeats):
    a = alg()
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = a.solve(system)
    except slspy.exceptions.NotSupportedError as exc:  # the path declined: report where its dual stopped
        import re
        found = re.search(r"after (\d+) iterations with an achievability residual of ([0-9.]+e[+-]?\d+)", str(exc))
        print(json.dumps({"declined": str(exc)[-300:], "seconds": time.perf_counter() - t0,
                          "iterations": int(found.group(1)) if found else None,
                          "achievability_residual": float(found.group(2)) if found else None,
                          "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                          "n_states": system.n_states}))
        sys.exit(0)
    best = min(best, time.perf_counter() - t0)
info = result.info
print(json.dumps({
    "seconds": best, "objective": result.objective_value, "path": info["path"],
    "iterations": info.get("iterations"), "restarts": info.get("restarts"), "stop_reason": info.get("stop_reason"),
    "row_residual": info.get("row_residual"), "achievability_residual": info.get("achievability_residual"),
    "moved_equations": info.get("moved_equations"), "row_groups": info.get("row_groups"),
    "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    "n_states": system.n_states,
}))
'''


#: where a phase-sensed grid's localized solve spends its time: the two sides' setup (line factors) and the
#: dual's conjugate-gradient iterations, timed over a fixed number of them (the run is cut there)
PROFILE_CODE = r'''
import json, resource, sys, time
import numpy as np
import slspy
import slspy.synthesis.sls.twosided_local as tl
from slspy.sls import SLS, H2, Locality

size, iterations = int(sys.argv[1]), int(sys.argv[2])
system = slspy.systems.power_grid(size, rng=0, sparse=True, sensors="phase")
stamps = {"start": time.perf_counter()}
real_dual = tl._dual


def timed_dual(col, row, psi_c, *, tol, max_iterations):
    stamps["setup_done"] = time.perf_counter()
    out = real_dual(col, row, psi_c, tol=tol, max_iterations=iterations)
    stamps["dual_done"] = time.perf_counter()
    stamps["iterations"], stamps["row_residual"] = out[1], out[3][-1]
    stamps["passes"] = (col.passes, row.passes)
    return out


tl._dual = timed_dual
try:
    (SLS(horizon=20, method="direct-twosided-local") + H2() + Locality(d=6, comm_speed=2, act_delay=0)).solve(system)
except slspy.exceptions.NotSupportedError:
    pass  # cut at the iteration budget: the path declines, as it should
print(json.dumps({
    "buses": size, "setup_seconds": stamps["setup_done"] - stamps["start"],
    "dual_seconds": stamps["dual_done"] - stamps["setup_done"], "iterations": stamps["iterations"],
    "seconds_per_iteration": (stamps["dual_done"] - stamps["setup_done"]) / stamps["iterations"],
    "row_residual": stamps["row_residual"], "refinement_passes": stamps["passes"],
    "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}))
'''


def profile_case(size: int, iterations: int) -> dict:
    """:data:`PROFILE_CODE` in its own subprocess."""
    env = {"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "2"}
    load_before = os.getloadavg()
    done = subprocess.run([sys.executable, "-c", PROFILE_CODE, str(size), str(iterations)], capture_output=True,
                          text=True, env=env, cwd=ROOT, timeout=1800)
    if done.returncode != 0:
        return {"error": done.stderr.strip().splitlines()[-1] if done.stderr.strip() else f"exit {done.returncode}"}
    result = json.loads(done.stdout.strip().splitlines()[-1])
    result["loadavg_before"], result["loadavg_after"] = load_before, os.getloadavg()
    return result


def _rss_bytes(pid: int) -> int:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def run_case(kind: str, size: int, method: str = "auto", d: int = 4, timeout: float = 900.0,
             rss_limit: float | None = None) -> dict:
    """One case in its own subprocess; killed past ``timeout`` seconds or ``rss_limit`` bytes of resident memory."""
    env = {"PYTHONPATH": str(ROOT / "src"), "PATH": "/usr/bin:/bin", "OMP_NUM_THREADS": "2"}
    started = time.perf_counter()
    load_before = os.getloadavg()
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen([sys.executable, "-c", CASE_CODE, kind, str(size), method, str(d)], stdout=out,
                                stderr=err, text=True, env=env, cwd=ROOT)
        stopped = None
        while proc.poll() is None:
            time.sleep(0.5)
            if time.perf_counter() - started > timeout:
                stopped = f"timeout after {timeout:.0f} s"
            elif rss_limit is not None and _rss_bytes(proc.pid) > rss_limit:
                stopped = f"stopped: resident memory above {rss_limit / 2**30:.0f} GiB"
            if stopped:
                proc.kill()
                proc.wait()
                return {"error": stopped, "wall": time.perf_counter() - started}
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if proc.returncode != 0:
        return {"error": stderr.strip().splitlines()[-1] if stderr.strip() else f"exit {proc.returncode}",
                "wall": time.perf_counter() - started}
    result = json.loads(stdout.strip().splitlines()[-1])
    result["loadavg_before"], result["loadavg_after"] = load_before, os.getloadavg()
    return result


#: the localized frontier: chain sizes (each in its own subprocess), stopped above 18 GiB resident
FRONTIER = [1000, 2000, 10000, 20000, 100000]
FRONTIER_RSS_LIMIT = 18 * 2**30
#: the code before the streamed line assembly (commit 53559bf, dense padded blocks per chunk), measured with
#: this script's CASE_CODE on the same machine (load average 3.4-3.6 for 10^3 and 3*10^3; 10^4 from
#: output_feedback.json)
BEFORE = {1000: {"seconds": 6.27, "peak_rss_bytes": 775647232},
          3000: {"seconds": 18.23, "peak_rss_bytes": 2172026880},
          10000: {"seconds": 85.51, "peak_rss_bytes": 7094677504}}


def frontier(max_size: int) -> None:
    """The localized chain at 10^3..10^5 states: time, peak memory and the objective's per-state increment.

    On the paper's chain the objective is exactly affine in ``n`` once the ends are farther apart than the
    locality, so ``(J(n2) - J(n1)) / (n2 - n1)`` is one number for every pair of sizes.
    """
    out = RESULTS.with_name("output_feedback_frontier.json")
    meta = {"machine": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "before": BEFORE,
            "case": "localized OF H2, paper chain, Locality(d=4, comm_speed=2, act_delay=0), T = 20"}
    rows: list[dict] = []
    print(f"{'n':>7} {'seconds':>9} {'peak GiB':>9} {'it':>4} {'J':>22} {'dJ/dn':>20} {'load':>5}")
    for n in [size for size in FRONTIER if size <= max_size]:
        res = run_case("chain-local", n, timeout=1800.0, rss_limit=FRONTIER_RSS_LIMIT)
        row = {"size": n, "result": res}
        previous = next((r for r in reversed(rows) if "error" not in r["result"]), None)
        if "error" not in res and previous is not None:
            row["increment_per_state"] = ((res["objective"] - previous["result"]["objective"])
                                          / (n - previous["size"]))
            row["increment_from"] = previous["size"]
        rows.append(row)
        increments = [r["increment_per_state"] for r in rows if "increment_per_state" in r]
        meta["increment_relative_spread"] = ((max(increments) - min(increments)) / abs(increments[0])
                                             if increments else None)
        out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
        if "error" in res:
            print(f"{n:>7} ERROR {res['error']}", flush=True)
            continue
        inc = f"{row['increment_per_state']:.16f}" if "increment_per_state" in row else ""
        print(f"{n:>7} {res['seconds']:9.2f} {res['peak_rss_bytes'] / 2**30:9.3f} {res['iterations']:>4} "
              f"{res['objective']:22.13f} {inc:>20} {res['loadavg_before'][0]:5.2f}", flush=True)
    print(f"relative spread of the per-state increments: {meta['increment_relative_spread']}")
    print(f"wrote {out}")


#: phase-sensed power grids (``power_grid(n, rng=0, sensors="phase")``, ``Locality(d=6, comm_speed=2)``, T = 20)
STIFF_SIZES = [5, 10, 20, 100, 1000, 2000]
STIFF_CVXPY = [5, 10, 20, 100]  # before this stop's estimate, cvxpy was refused at 100 buses (218 GiB estimated)
#: the plain split (no regrouping, ``REGROUP = False``) is run up to this size (it takes minutes at 1000 buses)
STIFF_PLAIN = 100
#: measured before the regrouped row side and the factor fix (commit 2a25451, this script's CASE_CODE, previous
#: session; 10 and 20 buses re-measured at the start of this one with the dual's iterations printed): the
#: refinement passes were (3, 4), each dual iteration ran three column projections
STIFF_BEFORE = {
    5: {"iterations": 488, "seconds": 1.26, "stop_reason": "converged", "load": 5.2},
    10: {"iterations": 971, "seconds": 4.39, "seconds_per_iteration": 0.00434, "stop_reason": "converged", "load": 1.6},
    20: {"iterations": 3960, "seconds": 31.7, "seconds_per_iteration": 0.0079, "stop_reason": "declined at 2000 "
         "(3960 with a budget of 4000)", "load": 1.6},
    100: {"iterations": 1243, "seconds": 58.8, "seconds_per_iteration": 0.0487, "stop_reason": "converged",
          "load": 2.5, "peak_rss_bytes": 403197952},
    1000: {"iterations": 1221, "seconds": 824.7, "stop_reason": "converged", "load": 2.4,
           "peak_rss_bytes": 2109005824},
}


#: the regrouped row side at two earlier commits, measured with this script's CASE_CODE and ``--stiff-profile``:
#: 564bc67 (one SuperLU factorization of the whole shifted Gram matrix, before the fixed-entry elimination; load 4,
#: profiles at load 1.3-2.4) and 45d074a (the elimination, SuperLU by runs of 20000 rows; load 0.9-1.0)
STIFF_PREVIOUS = {
    "564bc67": {
        100: {"iterations": 203, "seconds": 23.1, "seconds_per_iteration": 0.114, "peak_rss_bytes": 787738624,
              "profile": {"setup_seconds": 7.09, "dual_seconds_per_iteration": 0.079, "superlu_fill": 19425672}},
        1000: {"iterations": 203, "seconds": 372.9, "seconds_per_iteration": 1.84, "peak_rss_bytes": 9323290624,
               "profile": {"setup_seconds": 106.1, "dual_seconds_per_iteration": 1.57, "superlu_fill": 273651513,
                           "peak_rss_bytes": 13419393024}},
    },
    "45d074a": {
        100: {"iterations": 200, "seconds": 8.15, "peak_rss_bytes": 378241024,
              "profile": {"setup_seconds": 2.85, "dual_seconds_per_iteration": 0.0314}},
        1000: {"iterations": 200, "seconds": 107.5, "peak_rss_bytes": 2517078016,
               "profile": {"setup_seconds": 27.2, "dual_seconds_per_iteration": 0.341}},
    },
}


#: what the rows mean (written into the JSON's meta)
STIFF_NOTES = [
    "after: the regrouped row side with the entries fixed by single-entry equations eliminated before its Gram "
    "matrix is factored (QDLDL's L D L', by runs of whole groups of about 5000 rows); previous: meta.previous "
    "(commits 564bc67 and 45d074a, SuperLU); before: meta.before (commit 2a25451)",
    "cvxpy at 100 buses: its memory estimate was 218 GiB (SuperLU's KKT fill) and it was refused; it needs about "
    "5 GB, and the estimate for localized output feedback is now fitted to the conic solver's peaks (6.2 GiB); at "
    "1000 buses the objective equals the previous commits' (SuperLU) to 1e-16 (44038.52307831127)",
    "profiles: --stiff-profile (setup, then 100 dual iterations, cut there)",
]


def stiff_profile(size: int, iterations: int) -> None:
    """Add :func:`profile_case` at ``size`` buses to ``output_feedback_stiff.json`` (under ``profiles``)."""
    out = RESULTS.with_name("output_feedback_stiff.json")
    data = json.loads(out.read_text()) if out.exists() else {"meta": {}, "rows": []}
    res = profile_case(size, iterations)
    res["date"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    data.setdefault("profiles", []).append(res)
    out.write_text(json.dumps(data, indent=1))
    print(json.dumps(res, indent=1))


def stiff(sizes: list[int]) -> None:
    """The localized path on phase-sensed power grids: the regrouped row side (``after``), the plain split
    (``plain``: the column equations stay on their side), cvxpy on the same problem, and :data:`STIFF_BEFORE`.

    A declined run reports the iterations and the achievability residual at which its dual stopped. The rows of
    sizes not run now are kept from the file (so that the 1000-bus case can run on its own).
    """
    out = RESULTS.with_name("output_feedback_stiff.json")
    kept = []
    if out.exists():
        old = json.loads(out.read_text())
        if "before" in old.get("meta", {}):
            kept = [r for r in old["rows"] if r["buses"] not in sizes]
    meta = {"machine": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "case": "localized OF H2, power_grid(n, rng=0, sensors='phase'), Locality(d=6, comm_speed=2, "
                    "act_delay=0), T = 20",
            "issue": "issue 23, item 2: 100 buses under 10 s, 1000 under 100 s, 20 on the fast path",
            "before": STIFF_BEFORE, "previous": STIFF_PREVIOUS, "notes": STIFF_NOTES,
            "seconds_per_iteration": "the case's seconds (setup included) over its iterations; --stiff-profile "
                                     "splits setup and dual"}
    rows: list[dict] = list(kept)
    profiles = old.get("profiles", []) if out.exists() else []
    print(f"{'buses':>6} {'rule':<9} {'seconds':>9} {'peak GiB':>9} {'it':>5} {'stop':<10} {'residual':>9} "
          f"{'load':>5}  J")
    for n in sizes:
        cases = [("after", "direct-twosided-local")]
        if n <= STIFF_PLAIN:
            cases.append(("plain", "direct-twosided-local:plain"))
        if n in STIFF_CVXPY:
            cases.append(("cvxpy", "cvxpy"))
        for rule, method in cases:
            res = run_case("grid-phase", n, method, d=6, timeout=900.0, rss_limit=12 * 2**30)
            row = {"buses": n, "rule": rule, "method": method, "result": res}
            if res.get("iterations"):
                row["seconds_per_iteration"] = res["seconds"] / res["iterations"]
            rows.append(row)
            if "error" in res:
                print(f"{n:>6} {rule:<9} ERROR {res['error']}", flush=True)
            else:
                stop = res.get("stop_reason") or ("declined" if "declined" in res else "")
                resid = res.get("achievability_residual") or res.get("row_residual")
                print(f"{n:>6} {rule:<9} {res['seconds']:9.2f} {res['peak_rss_bytes'] / 2**30:9.3f} "
                      f"{res.get('iterations') or '-':>5} {stop:<10} {resid if resid is None else f'{resid:9.1e}'} "
                      f"{res['loadavg_before'][0]:5.2f}  {res.get('objective', '')}", flush=True)
        done = {r["rule"]: r["result"] for r in rows if r["buses"] == n and "objective" in r["result"]}
        if "cvxpy" in done:
            for rule in ("plain", "after"):
                if rule in done:
                    gap = abs(done[rule]["objective"] - done["cvxpy"]["objective"]) / done["cvxpy"]["objective"]
                    next(r for r in rows if r["buses"] == n and r["rule"] == rule)["relative_gap_to_cvxpy"] = gap
                    print(f"{'':>6} {rule:<9} relative gap to cvxpy: {gap:.2e}")
        rows.sort(key=lambda r: r["buses"])
        out.write_text(json.dumps({"meta": meta, "rows": rows, "profiles": profiles}, indent=1))
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes only")
    parser.add_argument("--frontier", action="store_true",
                        help="the localized chain at 10^3..10^5 states (writes output_feedback_frontier.json)")
    parser.add_argument("--stiff", action="store_true",
                        help="phase-sensed power grids of 5..2000 buses (writes output_feedback_stiff.json)")
    parser.add_argument("--max-size", type=int, default=None, help="largest frontier (or --stiff) size")
    parser.add_argument("--sizes", default=None, help="--stiff: comma-separated bus counts (others kept from the file)")
    parser.add_argument("--stiff-profile", type=int, default=None, metavar="BUSES",
                        help="time the setup and 100 dual iterations on a phase-sensed grid of BUSES buses")
    args = parser.parse_args()
    if args.stiff_profile:
        stiff_profile(args.stiff_profile, 100)
        return
    if args.stiff:
        sizes = [int(v) for v in args.sizes.split(",")] if args.sizes else STIFF_SIZES
        stiff([v for v in sizes if v <= (args.max_size or max(sizes))])
        return
    if args.frontier:
        frontier(args.max_size or max(FRONTIER))
        return
    central = [10, 20, 50] if args.quick else [10, 20, 50, 100, 200]
    local = [100, 1000] if args.quick else [100, 1000, 10000]
    grids = [100] if args.quick else [100, 1000]
    rows = []
    meta = {"machine": platform.platform(), "python": platform.python_version(), "cpus": 2,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}

    def record(row):
        rows.append(row)
        if not args.quick:  # written after every row: a long run keeps what it measured
            RESULTS.parent.mkdir(parents=True, exist_ok=True)
            RESULTS.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
        res = row["result"]
        if "error" in res:
            print(f"{row['case']:<34} {row['size']:>6} {row['method']:<8} ERROR {res['error']}")
            return
        orig = row.get("original_slspy_seconds")
        extra = f"  original SLSpy {orig:.1f} s ({orig / res['seconds']:.0f}x)" if orig else ""
        print(f"{row['case']:<34} {row['size']:>6} {row['method']:<8} {res['seconds']:9.3f} s "
              f"{res['peak_rss_bytes'] / 2**30:6.2f} GiB  {res['path']:<22} it={res['iterations']} "
              f"J={res['objective']:.10g}{extra}", flush=True)

    for n in central:
        row = {"case": "centralized OF H2, paper chain", "size": n, "method": "auto",
               "result": run_case("chain-central", n)}
        if n in ORIGINAL_SLSPY:
            row["original_slspy_seconds"] = ORIGINAL_SLSPY[n]
        record(row)
        if n <= 20:
            record({"case": "centralized OF H2, paper chain", "size": n, "method": "cvxpy",
                    "result": run_case("chain-central", n, "cvxpy")})
    for n in local:
        record({"case": "localized OF H2, chain d=4", "size": n, "method": "auto",
                "result": run_case("chain-local", n)})
        if n <= 100:
            ref = run_case("chain-local", n, "cvxpy")
            record({"case": "localized OF H2, chain d=4", "size": n, "method": "cvxpy", "result": ref})
            mine = rows[-2]["result"]
            if "error" not in ref and "error" not in mine:
                rows[-2]["relative_gap_to_cvxpy"] = abs(mine["objective"] - ref["objective"]) / ref["objective"]
                print(f"{'':<34} relative gap to cvxpy: {rows[-2]['relative_gap_to_cvxpy']:.2e}")
    for n in grids:  # the stretch goal: the localized path only (its fallback, cvxpy, does not fit at this size)
        record({"case": "localized OF H2, power grid phase-only d=6", "size": n, "method": "direct-twosided-local",
                "result": run_case("grid-local", n, "direct-twosided-local", d=6, timeout=240.0)})
    if not args.quick:
        print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
