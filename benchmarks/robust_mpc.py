"""SLS-MPC on the fast-SLS benchmark plant: per-solve times of each path in a closed loop.

The plant (Leeman et al., "Fast System Level Synthesis", 2024): a chain of
``M`` masses (m = 1, springs k = 10, dampers c = 2, a ground spring on the
first mass, a force on every mass), exact zero-order hold at dt = 0.1,
``nx = 2M``; ``|x_i| <= 4``, ``|u_i| <= 4``, Q = I, R = I. Each row is a
closed loop of ``--steps`` steps from ``x(0)`` with every position at 2.5,
one fresh controller per path; reported: the first solve (it builds the
problem), the median and largest of the other solves, the cost of the first
step (the paths must agree on it), the median iterations and how many steps
the tube engine left to the conic path (not certified). Robust rows use the ellipsoid
``||w(t)||_2 <= 0.1`` (``EllipsoidalDisturbance(0.1, n_states=nx)``) with
disturbances drawn on its boundary; a path whose first solve takes longer
than ``--budget`` seconds is not run further.

Usage::

    python benchmarks/robust_mpc.py                 # the default sweep
    python benchmarks/robust_mpc.py --steps 20 --budget 60

Prints a table and writes ``benchmarks/results/robust_mpc.json``.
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


def msd_chain(masses: int) -> tuple[np.ndarray, np.ndarray]:
    from slspy.mpc.plants import mass_spring_chain

    plant = mass_spring_chain(masses)
    return np.asarray(plant.A), np.asarray(plant.B2)


def run(nx: int, horizon: int, robust: bool, method: str, steps: int, budget: float, seed: int = 0) -> dict:
    import slspy
    from slspy.mpc import SLSMPC, EllipsoidalDisturbance, LinearConstraint

    A, B = msd_chain(nx // 2)
    n, m = B.shape
    dist = EllipsoidalDisturbance(0.1, n_states=n) if robust else None
    mpc = SLSMPC(slspy.LTISystem(A=A, B2=B), horizon=horizon, method=method, disturbance=dist,
                 state_constraints=[LinearConstraint(np.eye(n), lower=-4, upper=4)],
                 input_constraints=[LinearConstraint(np.eye(m), lower=-4, upper=4)])
    rng = np.random.default_rng(seed)
    x = np.zeros(n)
    x[0::2] = 2.5
    times, first_cost, iterations, answered = [], None, [], []
    for t in range(steps):
        start = time.perf_counter()
        res = mpc.solve(x)
        times.append(time.perf_counter() - start)
        iterations.append(res.iterations)
        answered.append(res.method)
        if t == 0:
            first_cost = res.objective_value
            if times[0] > budget:
                break
        w = np.zeros(n)
        if robust:
            e = rng.normal(size=n)
            w = 0.1 * e / np.linalg.norm(e)
        x = A @ x + B @ res.u + w
    rest = times[1:]
    return dict(nx=nx, horizon=horizon, set="ellipsoid" if robust else "nominal", path=mpc.path,
                first_s=times[0], median_s=float(np.median(rest)) if rest else None,
                max_s=float(np.max(rest)) if rest else None, steps=len(times), first_cost=first_cost,
                median_iterations=float(np.median(iterations)),
                conic_fallbacks=sum(1 for a in answered if a != mpc.path))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--budget", type=float, default=120.0, help="seconds a first solve may take")
    parser.add_argument("--output", type=Path, default=RESULTS / "robust_mpc.json")
    args = parser.parse_args()
    cases = [(20, T, False, meth) for T in (11, 31, 51, 71) for meth in ("qp", "centralized")]
    cases += [(nx, 10, False, meth) for nx in (22, 62, 102, 142) for meth in ("qp", "centralized")]
    cases += [(20, T, True, "tube-riccati") for T in (11, 31, 51, 71)]
    cases += [(nx, 10, True, "tube-riccati") for nx in (22, 62, 102, 142)]
    cases += [(20, 11, True, "centralized")]
    rows = []
    header = (f"{'nx':>4} {'T':>3} {'set':<9} {'path':<12} {'first s':>9} {'median s':>10} {'max s':>9} "
              f"{'cost':>12} {'iters':>5} {'fallbacks':>9}")
    print(header)
    for nx, T, robust, meth in cases:
        row = run(nx, T, robust, meth, args.steps if meth != "centralized" or not robust else 3, args.budget)
        rows.append(row)
        med = "-" if row["median_s"] is None else f"{row['median_s']:.5f}"
        mx = "-" if row["max_s"] is None else f"{row['max_s']:.5f}"
        print(f"{nx:>4} {T:>3} {row['set']:<9} {row['path']:<12} {row['first_s']:>9.4f} {med:>10} {mx:>9} "
              f"{row['first_cost']:>12.6f} {row['median_iterations']:>5.0f} {row['conic_fallbacks']:>9}", flush=True)
    by = {(r["nx"], r["horizon"], r["set"], r["path"]): r for r in rows}
    ratios = []
    for (nx, T, kind, path), r in by.items():
        other = by.get((nx, T, kind, "centralized"))
        if kind == "ellipsoid" and path == "tube-riccati" and other:
            ratios.append(dict(nx=nx, horizon=T, set=kind, speedup_first=other["first_s"] / r["first_s"],
                               cost_rel_diff=abs(r["first_cost"] - other["first_cost"]) / other["first_cost"]))
        if path == "qp" and other and r["median_s"] and other["median_s"]:
            ratios.append(dict(nx=nx, horizon=T, speedup=other["median_s"] / r["median_s"],
                               cost_rel_diff=abs(r["first_cost"] - other["first_cost"]) / other["first_cost"]))
    for q in ratios:
        if q.get("set") == "ellipsoid":
            print(f"robust nx={q['nx']} T={q['horizon']}: tube-riccati's first step {q['speedup_first']:.0f}x faster "
                  f"than the conic path's, first-step costs agree to {q['cost_rel_diff']:.1e}")
            continue
        print(f"nominal nx={q['nx']} T={q['horizon']}: qp {q['speedup']:.0f}x faster than centralized per re-solve, "
              f"first-step costs agree to {q['cost_rel_diff']:.1e}")
    args.output.parent.mkdir(parents=True, exist_ok=True)
    args.output.write_text(json.dumps(dict(machine=dict(cpus=os.cpu_count(), python=platform.python_version()),
                                           rows=rows, ratios=ratios), indent=2) + "\n")
    print(f"wrote {args.output}")


if __name__ == "__main__":
    main()
