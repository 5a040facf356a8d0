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

Writes ``benchmarks/results/output_feedback.json`` (``--frontier``: ``output_feedback_frontier.json``, with
the load average around every case and the objective's per-state increment between sizes).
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
elif kind == "grid-local":
    base = slspy.systems.power_grid(size, rng=0, sparse=True)
    system = of(base, sensors=np.arange(0, base.n_states, 2))
    alg = lambda: SLS(horizon=20, method=method) + H2() + Locality(d=d, comm_speed=2, act_delay=0)
repeats = 3 if size <= 50 and method != "cvxpy" else 1
best = np.inf
for _ in range(repeats):
    a = alg()
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = a.solve(system)
    best = min(best, time.perf_counter() - t0)
info = result.info
print(json.dumps({
    "seconds": best, "objective": result.objective_value, "path": info["path"],
    "iterations": info.get("iterations"), "restarts": info.get("restarts"),
    "row_residual": info.get("row_residual"), "achievability_residual": info.get("achievability_residual"),
    "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
    "n_states": system.n_states,
}))
'''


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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes only")
    parser.add_argument("--frontier", action="store_true",
                        help="the localized chain at 10^3..10^5 states (writes output_feedback_frontier.json)")
    parser.add_argument("--max-size", type=int, default=max(FRONTIER), help="largest frontier size")
    args = parser.parse_args()
    if args.frontier:
        frontier(args.max_size)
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
