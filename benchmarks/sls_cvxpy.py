"""SLS synthesis time through the cvxpy path (issue: SLS synthesis).

Chains of 10, 20, 50 and 100 nodes at T = 20, H2 state feedback, centralized
and localized (d = 3, comm_speed = 2, act_delay = 1), through cvxpy + Clarabel
(``method="cvxpy"``) and, for comparison, the generic sparse KKT path and the
default path (``"auto"``: Riccati for centralized, column decomposition for
localized problems). Reported
separately: model build (slspy's construction of the problem), cvxpy's
canonicalization (compile) and the solver's own time; ``solve`` = compile +
solver. Each entry is the median of ``--repeats`` runs after a warm-up.
Prints a table and writes ``benchmarks/results/sls_cvxpy.json``.

    python benchmarks/sls_cvxpy.py [--sizes 10 20 50 100] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import slspy
from slspy.sls import H2, SLS, Locality

PATHS = {
    "cvxpy": dict(method="cvxpy", decomposition=False),  # the "cvxpy path"
    "kkt": dict(method="direct", decomposition=False),  # generic sparse KKT
    "auto": {},  # what SLS(horizon=20) + H2() does by default (Riccati / column path)
}


def run(n: int, localized: bool, method: str, repeats: int) -> dict:
    system = slspy.systems.chain(n)
    rows = []
    for _ in range(repeats + 1):
        alg = SLS(horizon=20, **PATHS[method]) + H2()
        if localized:
            alg += Locality(d=3, comm_speed=2, act_delay=1)
        t0 = time.perf_counter()
        result = alg.solve(system)
        total = time.perf_counter() - t0
        result_solver = result.solver
        rows.append(
            (
                result.build_time,
                result.solve_time,
                total,
                result.objective_value,
                result.info.get("compile_time", 0.0),
                result.info.get("solver_time", result.solve_time),
            )
        )
    rows = rows[1:]  # drop the warm-up
    med = lambda i: statistics.median(r[i] for r in rows)  # noqa: E731
    return {
        "n": n,
        "structure": "localized" if localized else "centralized",
        "method": method,
        "solver": result_solver,
        "build_s": med(0),
        "solve_s": med(1),
        "total_s": med(2),
        "compile_s": med(4),
        "solver_s": med(5),
        "objective": rows[-1][3],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 50, 100])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "sls_cvxpy.json"))
    args = parser.parse_args()
    entries = []
    head = ("n", "structure", "method", "build [s]", "compile [s]", "solver [s]", "total [s]")
    print("{:>5} {:>12} {:>7} {:>10} {:>11} {:>10} {:>10}".format(*head))
    for n in args.sizes:
        for localized in (False, True):
            for method in PATHS:
                e = run(n, localized, method, args.repeats if n <= 50 else max(1, args.repeats // 2))
                entries.append(e)
                print(
                    f"{n:>5} {e['structure']:>12} {method:>7} {e['build_s']:>10.4f} {e['compile_s']:>11.4f} "
                    f"{e['solver_s']:>10.4f} {e['total_s']:>10.4f}"
                )
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        meta = {"machine": platform.platform(), "cpus": os.cpu_count(), "horizon": 20}
        json.dump({**meta, "results": entries}, fh, indent=2)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
