"""The certified localized H-infinity bracket (``slspy.sls.hinf_bracket``) on the paper's chain.

Cases: the 10-state chain at horizon 6 (where the exact path also runs: its value and certified lower bound are
recorded next to the bracket, and the bracket must contain the optimum) and the toolbox's ``hinf_local_50``, the
50-state chain at horizon 20; both with ``Locality(d=3, comm_speed=2, act_delay=1)``, ``gap=1e-3`` and a 60 s
time limit. Each case runs in its own subprocess (fresh imports, its own memory). The goal: ``status ==
"bracketed"`` (relative gap at most 1e-3) within 60 s on the 50-state chain.

Prints a table and writes ``benchmarks/results/hinf_bracket.json``; the machine load (``os.getloadavg``) is
recorded before and after each case, since other jobs may share the cores.

    python benchmarks/hinf_bracket.py [--cases 10 50] [--time-limit 60]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

HORIZONS = {10: 6, 50: 20}


def case(n: int, time_limit: float) -> dict:
    """One case, in this process."""
    import slspy
    from slspy.synthesis.sls import SLS, HInf, Locality
    from slspy.synthesis.sls.hinf.bracket import hinf_bracket

    loc = dict(d=3, comm_speed=2, act_delay=1)
    plant = slspy.systems.chain(n=n)
    row = {"states": n, "horizon": HORIZONS[n], "load_before": os.getloadavg()}
    start = time.perf_counter()
    b = hinf_bracket(plant, horizon=HORIZONS[n], locality=Locality(**loc), gap=1e-3, time_limit=time_limit)
    row.update(seconds=time.perf_counter() - start, status=b.status, lower=b.lower, upper=b.upper, gap=b.gap,
               stages=b.iterations, history=[list(h) for h in b.history], load_after=os.getloadavg())
    if n <= 10:
        start = time.perf_counter()
        exact = (SLS(horizon=HORIZONS[n]) + HInf() + Locality(**loc)).solve(plant)
        value, bound = exact.objective_value, exact.info["hinf_lower_bound"]
        row.update(exact_seconds=time.perf_counter() - start, exact_value=value, exact_lower=bound,
                   contains_optimum=bool(b.lower <= value and b.upper >= bound))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, nargs="+", default=[10, 50], choices=sorted(HORIZONS))
    parser.add_argument("--time-limit", type=float, default=60.0)
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)  # run one case here, print its JSON
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "hinf_bracket.json"))
    args = parser.parse_args()
    if args.one is not None:
        print(json.dumps(case(args.one, args.time_limit)))
        return
    rows = []
    for n in args.cases:
        proc = subprocess.run([sys.executable, __file__, "--one", str(n), "--time-limit", str(args.time_limit)],
                              capture_output=True, text=True, check=True)
        rows.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    import numpy as np

    meta = {"python": platform.python_version(), "numpy": np.__version__, "machine": platform.machine(),
            "cpus": os.cpu_count(), "time_limit": args.time_limit, "gap_goal": 1e-3}
    print(f"{'states':>6} {'T':>3} {'status':>16} {'lower':>12} {'upper':>12} {'gap':>9} {'seconds':>8} "
          f"{'stages':>6} {'load':>6}")
    for r in rows:
        print(f"{r['states']:>6} {r['horizon']:>3} {r['status']:>16} {r['lower']:>12.8f} {r['upper']:>12.8f} "
              f"{r['gap']:>9.2e} {r['seconds']:>8.1f} {r['stages']:>6} {r['load_before'][0]:>6.2f}")
        if "exact_value" in r:
            print(f"{'':>6} exact path: {r['exact_value']:.8f} (lower {r['exact_lower']:.8f}) in "
                  f"{r['exact_seconds']:.1f} s; bracket contains the optimum: {r['contains_optimum']}")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump({"meta": meta, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
