"""Robust DLMPC (ADMM) against the centralized robust SLS-MPC on the toolbox's robust examples.

For ``robust_polytopic`` (box ``|w_i| <= 1``, horizon 10, coupled constraint
``-3.5 <= x1 + x2 <= 3``) and ``robust_locally_bounded`` (``sigma = 1``,
horizon 5, ``x6 <= 1.3``) from ``examples/data/mpc_examples.json``, the
example's own closed loop (its ``x0``, disturbance sequence and step count,
``examples/mpc_examples.py``) is run centralized (cvxpy + Clarabel) and with
``method="admm"``, with and without adaptive rho, on the serial executor.
Reported per run: the closed-loop cost and its relative difference to the
centralized one, ADMM iterations per step (mean and largest), the statuses, and
the time per step (mean and median over the steps after the first, which
builds the problem). A second table solves one cold first step from a state
next to the constraint (so that the tightening binds) at horizon 5.

A third table is the robust start-up on a large network: the first robust
DLMPC step on ``pendulum_chain(N)`` (default N = 1000: 2000 states, 1000
inputs), horizon 5, locality 3, Q = I, R = I, ``|x_i| <= 2``, ``x0`` uniform in
``[-1, 1]`` (seed 0), for the box ``|w_i| <= 0.01`` and the locally bounded
``sigma = 0.01``. Reported apart: the solver's build (agents, column
projections: ``MPCResult.build_time``), the start-up inside the first step
(the cold-start disturbance responses, built once per controller and per
column class: ``MPCResult.setup_time``), the first step's solve time, and their
sum (the first step as a user sees it).

Usage::

    python benchmarks/dlmpc_robust.py
    python benchmarks/dlmpc_robust.py --only startup --sizes 1000   # the start-up table alone

Prints the tables and writes ``benchmarks/results/dlmpc_robust.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE.parent / "examples"))

import mpc_examples  # noqa: E402

from slspy.mpc import SLSMPC  # noqa: E402

NAMES = ("robust_polytopic", "robust_locally_bounded")


def closed_loops(names) -> list[dict]:
    examples = mpc_examples.load_examples()
    rows = []
    for name in names:
        central = mpc_examples.closed_loop(examples[name])
        for adaptive in (True, False):
            start = time.perf_counter()
            res = mpc_examples.closed_loop(examples[name], method="admm", admm_options={"adaptive_rho": adaptive})
            wall = time.perf_counter() - start
            rows.append({
                "example": name, "adaptive_rho": adaptive, "cost_centralized": central["cost"],
                "cost_admm": res["cost"], "relative_difference": abs(res["cost"] - central["cost"]) / central["cost"],
                "iterations_mean": res["iterations"], "iterations_max": res["max_iterations"],
                "statuses": sorted(set(res["status"])), "centralized_median_step_s": central["median_step_s"],
                "admm_median_step_s": res["median_step_s"], "admm_max_step_s": res["max_step_s"],
                "admm_first_step_s": res["first_step_s"], "admm_wall_s": wall,
            })
    return rows


def first_steps(names) -> list[dict]:
    examples = mpc_examples.load_examples()
    rows = []
    for name in names:
        e = examples[name]
        x0 = 0.5 * np.sin(np.arange(len(e["x0"])) + 1.0)
        if name == "robust_locally_bounded":
            x0[5] = 1.25
        else:
            x0[:2] += 1.0
        mpc, _, _ = mpc_examples.build(e)

        def make(mpc=mpc, **kw):
            return SLSMPC(mpc.system, horizon=5, locality=mpc.locality, Q_sqrt=mpc.Q_sqrt, R_sqrt=mpc.R_sqrt,
                          state_constraints=list(mpc.state_constraints), **kw)

        central = make(disturbance=mpc.disturbance).solve(x0)
        nominal = make().solve(x0)
        for adaptive in (True, False):
            admm = make(disturbance=mpc.disturbance, method="admm", admm_options={"adaptive_rho": adaptive})
            start = time.perf_counter()
            res = admm.solve(x0)
            wall = time.perf_counter() - start
            rows.append({"example": name, "horizon": 5, "adaptive_rho": adaptive,
                         "objective_centralized": central.objective_value, "objective_nominal": nominal.objective_value,
                         "objective_admm": res.objective_value,
                         "relative_difference": abs(res.objective_value - central.objective_value)
                         / central.objective_value, "iterations": res.iterations, "status": res.status,
                         "time_s": wall, "time_per_iteration_ms": 1e3 * wall / res.iterations})
    return rows


def startup(sizes) -> list[dict]:
    from slspy.mpc import LinearConstraint, LocallyBoundedDisturbance, PolytopicDisturbance
    from slspy.mpc.plants import pendulum_chain

    rows = []
    for N in sizes:
        plant = pendulum_chain(N, sparse=True)
        n = plant.A.shape[0]
        x0 = np.random.default_rng(0).uniform(-1.0, 1.0, n)
        box = [LinearConstraint(sp.identity(n, format="csr"), lower=-2.0, upper=2.0)]
        for name, dist in (("box 0.01", PolytopicDisturbance(sp.identity(n, format="csr"), lower=-0.01, upper=0.01)),
                           ("locally bounded 0.01", LocallyBoundedDisturbance(sigma=0.01))):
            mpc = SLSMPC(plant, horizon=5, locality=3, state_constraints=box, disturbance=dist, method="admm")
            start = time.perf_counter()
            res = mpc.solve(x0)
            wall = time.perf_counter() - start
            again = mpc.solve(x0)
            rows.append({"pendula": N, "states": n, "disturbance": name, "build_s": res.build_time,
                         "startup_s": res.setup_time, "first_solve_s": res.solve_time,
                         "first_step_total_s": wall, "iterations": res.iterations, "status": res.status,
                         "second_step_setup_s": again.setup_time, "second_step_solve_s": again.solve_time})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", default=str(RESULTS / "dlmpc_robust.json"))
    parser.add_argument("--only", choices=("all", "startup"), default="all",
                        help="'startup': run the start-up table alone (and update it in the JSON file)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000], help="pendula of the start-up table")
    args = parser.parse_args()
    starts = startup(args.sizes)
    print(f"{'robust start-up':22s} {'N':>6s} {'build [s]':>9s} {'start-up [s]':>12s} {'solve [s]':>9s} "
          f"{'first step [s]':>14s} {'iters':>6s} {'2nd setup':>9s}")
    for r in starts:
        print(f"{r['disturbance']:22s} {r['pendula']:6d} {r['build_s']:9.3f} {r['startup_s']:12.3f} "
              f"{r['first_solve_s']:9.3f} {r['first_step_total_s']:14.3f} {r['iterations']:6d} "
              f"{r['second_step_setup_s']:9.3f}")
    if args.only == "startup":
        path = Path(args.output)
        result = json.loads(path.read_text(encoding="utf-8")) if path.exists() else {}
        result.update({"machine": platform.platform(), "python": platform.python_version(), "startup": starts})
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
        return
    loops = closed_loops(NAMES)
    print(f"{'example':24s} {'rho':8s} {'cost central':>13s} {'cost admm':>13s} {'rel diff':>9s} {'it mean':>8s} "
          f"{'it max':>7s} {'step med [s]':>12s} {'central [s]':>11s}")
    for r in loops:
        print(f"{r['example']:24s} {'adaptive' if r['adaptive_rho'] else 'fixed':8s} {r['cost_centralized']:13.6f} "
              f"{r['cost_admm']:13.6f} {r['relative_difference']:9.2e} {r['iterations_mean']:8.1f} "
              f"{r['iterations_max']:7d} {r['admm_median_step_s']:12.3f} {r['centralized_median_step_s']:11.3f}")
    firsts = first_steps(NAMES)
    print()
    print(f"{'cold first step, T=5':24s} {'rho':8s} {'obj central':>12s} {'obj nominal':>12s} {'obj admm':>12s} "
          f"{'rel diff':>9s} {'iters':>6s} {'time [s]':>9s} {'ms/iter':>8s}")
    for r in firsts:
        rho = "adaptive" if r["adaptive_rho"] else "fixed"
        print(f"{r['example']:24s} {rho:8s} {r['objective_centralized']:12.6f} "
              f"{r['objective_nominal']:12.6f} {r['objective_admm']:12.6f} {r['relative_difference']:9.2e} "
              f"{r['iterations']:6d} {r['time_s']:9.3f} {r['time_per_iteration_ms']:8.2f}")
    result = {"machine": platform.platform(), "python": platform.python_version(),
              "closed_loops": loops, "first_steps": firsts, "startup": starts,
              "median_admm_step_s": statistics.median(r["admm_median_step_s"] for r in loops)}
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
