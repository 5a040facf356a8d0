"""Column-wise localized SLS with a non-quadratic objective: H2 + ElementwiseL1.

Chains of 1e2, 1e3 and 1e4 states (T = 20, d = 3, comm_speed = 2,
act_delay = 1), ``SLS(...) + H2() + ElementwiseL1() + Locality(...)``
solved by columns (one small cvxpy + Clarabel problem per distinct local
problem, ``decomposition=True``) and, up to ``--max-central`` states, by the
centralized cvxpy + Clarabel problem (``decomposition=False, method="cvxpy"``)
on the same modules, with Clarabel's default tolerances on both. Times are
``alg.solve(system)`` wall clock (``time.perf_counter``), best of ``--repeat``
for the column path, one run for the centralized one; the largest map
difference and the relative cost difference between the two are reported.

Usage::

    python benchmarks/columns_conic.py                     # 1e2, 1e3, 1e4; centralized up to 1e3
    python benchmarks/columns_conic.py --sizes 100 1000 --max-central 100

Prints a table and writes ``benchmarks/results/columns_conic.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
LOCALITY = dict(d=3, comm_speed=2, act_delay=1)
HORIZON = 20


def _algorithm(decomposition, method="auto", *, n=0, distinct=False):
    from slspy.synthesis.sls import H2, SLS, ElementwiseL1, Locality

    # distinct: a different l1 weight for every column of Phi_x, so that no two local problems are alike
    l1 = ElementwiseL1("x", weight=np.linspace(0.5, 1.5, n)[None, None, :]) if distinct else ElementwiseL1()
    return SLS(horizon=HORIZON, decomposition=decomposition, method=method) + H2() + l1 + Locality(**LOCALITY)


def _dense(fir):
    from slspy.controllers.sls import SparseFIRMap

    return fir.toarray() if isinstance(fir, SparseFIRMap) else np.asarray(fir)


def measure(n: int, *, central: bool, repeat: int, distinct: bool = False) -> dict:
    import slspy

    system = slspy.systems.chain(n, sparse=n > 300)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        cols = _algorithm(True, n=n, distinct=distinct).solve(system)
        times.append(time.perf_counter() - t0)
    row = {
        "n_states": n,
        "distinct_weights": distinct,
        "columns_time_s": min(times),
        "columns_solver": cols.solver,
        "columns_status": cols.status,
        "n_distinct_subproblems": cols.info["n_distinct_subproblems"],
        "n_distinct_solutions": cols.info["n_distinct_solutions"],
        "max_footprint": cols.info["max_footprint"],
        "objective": cols.objective_value,
    }
    if central:
        t0 = time.perf_counter()
        cent = _algorithm(False, "cvxpy", n=n, distinct=distinct).solve(system)
        row["central_time_s"] = time.perf_counter() - t0
        row["central_n_variables"] = cent.info["n_variables"]
        row["central_compile_time_s"] = cent.info["compile_time"]
        row["central_solver_time_s"] = cent.info["solver_time"]
        row["max_map_difference"] = max(
            float(np.max(np.abs(_dense(cols.maps[k]) - _dense(cent.maps[k])))) for k in ("x", "u")
        )
        row["cost_relative_difference"] = abs(cols.objective_value / cent.objective_value - 1.0)
    return row


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10000])
    parser.add_argument("--max-central", type=int, default=1000, help="largest n solved centrally too")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--distinct-sizes", type=int, nargs="*", default=[100, 1000],
                        help="sizes also run with a different l1 weight per column (no deduplication)")
    args = parser.parse_args(argv)
    rows = []
    measure(20, central=False, repeat=1)  # imports and first-call overheads outside the timing
    runs = [(n, False) for n in args.sizes] + [(n, True) for n in args.distinct_sizes]
    for n, distinct in runs:
        row = measure(n, central=n <= args.max_central, repeat=args.repeat if n <= 1000 and not distinct else 1,
                      distinct=distinct)
        rows.append(row)
        print(json.dumps(row), flush=True)
    header = (
        f"{'n':>7} {'weights':>9} {'columns [s]':>12} {'distinct':>9} {'central [s]':>12} {'speed-up':>9} "
        f"{'max |dPhi|':>11} {'rel dcost':>10}"
    )
    print()
    print("H2 + ElementwiseL1, chain, T=20, d=3, comm_speed=2, act_delay=1 (Clarabel defaults)")
    print(header)  # distinct = distinct local solutions actually computed
    for r in rows:
        cent = r.get("central_time_s")
        print(
            f"{r['n_states']:>7} {'per-col' if r['distinct_weights'] else 'uniform':>9} "
            f"{r['columns_time_s']:>12.3f} {r['n_distinct_solutions']:>9} "
            + (f"{cent:>12.3f} {cent / r['columns_time_s']:>9.1f} " if cent is not None else f"{'-':>12} {'-':>9} ")
            + (
                f"{r['max_map_difference']:>11.1e} {r['cost_relative_difference']:>10.1e}"
                if cent is not None
                else f"{'-':>11} {'-':>10}"
            )
        )
    RESULTS.mkdir(exist_ok=True)
    out = {
        "benchmark": "columns_conic",
        "objective": "H2() + ElementwiseL1() (distinct_weights: ElementwiseL1('x', weight varying by column))",
        "system": "slspy.systems.chain(n)",
        "horizon": HORIZON,
        "locality": LOCALITY,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "rows": rows,
    }
    (RESULTS / "columns_conic.json").write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
