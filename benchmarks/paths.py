"""Every applicable solve path on a table of problems, against what ``method="auto"`` picks.

For each problem (state and output feedback, centralized and localized,
small and large, quadratic and conic, SLS and IOP) every registered path that
accepts it is run on its own (``method=<path name>``), best of ``--repeats``
after a warm-up, with the path's estimate beside the measurement. A path
whose estimate exceeds ``--max-seconds`` is not run (recorded as skipped:
the estimate says it is far slower than the others). The last columns say
which path ``"auto"`` picks and which measured fastest.

Prints a table and writes ``benchmarks/results/paths.json``; the test suite
checks that ``"auto"``'s choice on each row is the fastest measured path
(within the noise ratio recorded in the file).

    python benchmarks/paths.py [--repeats 3] [--max-seconds 60]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings

import numpy as np

import slspy
from slspy.sls import H2, SLS, ActuatorNorm, ElementwiseL1, Locality

NOISE = 1.3  # "auto" counts as right when its path is within this factor of the fastest measured


def _of_chain(n: int) -> slspy.LTISystem:
    base = slspy.systems.chain(n)
    return slspy.LTISystem(
        A=base.A, B1=np.hstack([np.eye(n), np.zeros((n, n))]), B2=base.B2, C1=base.C1, D12=base.D12,
        C2=np.eye(n), D21=np.hstack([np.zeros((n, n)), 0.5 * np.eye(n)]), state_feedback=False)


def _sls(T, *modules):
    def make(**kw):
        alg = SLS(horizon=T, **kw)
        for m in modules:
            alg += m
        return alg
    return make


def _iop(T):
    def make(**kw):
        return slspy.IOP(horizon=T, **kw) + slspy.iop.H2()
    return make


LOC = dict(d=3, comm_speed=2, act_delay=1)


def problems():
    """``(name, system factory, algorithm factory)`` rows."""
    chain = slspy.systems.chain
    return [
        ("SF chain 10, H2", lambda: chain(10), _sls(20, H2())),
        ("SF chain 50, H2", lambda: chain(50), _sls(20, H2())),
        ("SF chain 200, H2", lambda: chain(200), _sls(20, H2())),
        ("SF chain 10, H2, non-diagonal B1", lambda: chain(10),
         _sls(20, H2(B1=np.eye(10) + 0.2 * np.eye(10, k=1)))),
        ("SF chain 10, H2, locality", lambda: chain(10), _sls(20, H2(), Locality(**LOC))),
        ("SF chain 100, H2, locality", lambda: chain(100), _sls(20, H2(), Locality(**LOC))),
        ("SF chain 1000, H2, locality", lambda: chain(1000, sparse=True), _sls(20, H2(), Locality(**LOC))),
        ("SF chain 10, H2 + l1, locality", lambda: chain(10), _sls(20, H2(), 0.1 * ElementwiseL1(), Locality(**LOC))),
        ("SF chain 10, H2 + l1", lambda: chain(10), _sls(20, H2(), 0.1 * ElementwiseL1())),
        ("SF chain 10, H2 + ActuatorNorm, locality", lambda: chain(10),
         _sls(20, H2(), ActuatorNorm(), Locality(**LOC))),
        ("OF chain 4, H2", lambda: _of_chain(4), _sls(10, H2())),
        ("OF chain 10, H2", lambda: _of_chain(10), _sls(20, H2())),
        ("OF chain 20, H2", lambda: _of_chain(20), _sls(20, H2())),
        ("OF chain 10, H2, locality d=4", lambda: _of_chain(10), _sls(20, H2(), Locality(d=4, comm_speed=2))),
        ("IOP paper chain", lambda: slspy.LTIFIRSystem.from_lti(chain(10), taps=40), _iop(20)),
    ]


def _time(make, system, repeats, **kw):
    best, result = np.inf, None
    for _ in range(repeats + 1):
        alg = make(**kw)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            result = alg.solve(system)
        best = min(best, time.perf_counter() - t0)
    return best, result


def run(repeats: int, max_seconds: float) -> list[dict]:
    rows = []
    for name, system_factory, make in problems():
        system = system_factory()
        plan = make().plan(system)
        auto_seconds, auto = _time(make, system, repeats)
        row = {"problem": name, "auto": auto.info["path"], "auto_seconds": auto_seconds, "paths": {}}
        for entry in plan:
            path = entry["path"]
            if not entry["accepted"]:
                row["paths"][path] = {"accepted": False, "reason": entry["reason"]}
                continue
            if entry["seconds"] > max_seconds:
                row["paths"][path] = {"accepted": True, "estimate": entry["seconds"], "skipped": True}
                continue
            seconds, res = _time(make, system, repeats if entry["seconds"] < 5 else 0, method=path)
            row["paths"][path] = {"accepted": True, "estimate": entry["seconds"], "seconds": seconds,
                                  "objective": res.objective_value}
        measured = {p: v["seconds"] for p, v in row["paths"].items() if "seconds" in v}
        row["fastest"] = min(measured, key=measured.get)
        row["auto_is_fastest"] = measured[row["auto"]] <= NOISE * measured[row["fastest"]]
        rows.append(row)
        print(_line(row), flush=True)
    return rows


def _line(row: dict) -> str:
    cells = []
    for path, v in row["paths"].items():
        if "seconds" in v:
            cells.append(f"{path} {v['seconds'] * 1e3:.1f} ms (est {v['estimate'] * 1e3:.1f})")
        elif v.get("skipped"):
            cells.append(f"{path} skipped (est {v['estimate']:.0f} s)")
    mark = "ok" if row["auto_is_fastest"] else "WRONG"
    return f"{row['problem']:<44} auto={row['auto']:<15} fastest={row['fastest']:<15} {mark}  | " + "; ".join(cells)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--max-seconds", type=float, default=60.0)
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "paths.json"))
    args = parser.parse_args()
    rows = run(args.repeats, args.max_seconds)
    meta = {"machine": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "slspy": slspy.__version__, "noise": NOISE, "repeats": args.repeats}
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump({"meta": meta, "rows": rows}, fh, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
