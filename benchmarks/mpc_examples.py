"""Centralized SLS-MPC on the toolbox's examples: first-step and re-solve time per example.

Runs the closed loop of every example in ``examples/data/mpc_examples.json``
exactly as ``examples/mpc_examples.py`` does (``closed_loop(example)``: the
controller in ``slspy.Simulator``, ``method="centralized"``, default solver
settings), ``--runs`` times (default 5), each time with a fresh controller.
The runs visit the same states, so step ``t`` of every run is the same
problem: its time is the fastest of the runs (the machine is shared; the
median over all runs is kept too). Reported per example: the first step
(which builds the problem: cvxpy compilation, the affine data model, the
Clarabel setup), the median and the largest re-solve (steps 2, 3, ...),
Clarabel iterations per step and the closed-loop cost. The goal of issue 10
is a re-solve under 20 ms.

Usage::

    python benchmarks/mpc_examples.py                        # every example
    python benchmarks/mpc_examples.py --examples robust_polytopic robust_locally_bounded --runs 9
    PYTHONPATH=<other checkout>/src python benchmarks/mpc_examples.py --output before.json
    python benchmarks/mpc_examples.py --before before.json   # adds the other checkout's times

Prints a table and writes ``benchmarks/results/mpc_examples.json``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
SCRIPT = HERE.parent / "examples" / "mpc_examples.py"
GOAL_S = 0.020


def _script():
    spec = importlib.util.spec_from_file_location("mpc_examples_script", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _kind(example: dict) -> str:
    return example.get("disturbance", {}).get("kind", "nominal")


def measure(script, example: dict, runs: int) -> dict:
    """``runs`` closed loops with fresh controllers; per step the fastest run."""
    import slspy
    from slspy.noise import FixedNoise

    steps = example["steps"]
    Qs, Rs = np.array(example["Q_sqrt"], dtype=float), np.array(example["R_sqrt"], dtype=float)
    per_run, costs, iterations = [], [], []
    for _ in range(runs):
        mpc, plant, w = script.build(example)
        controller = mpc.controller()
        sim = slspy.Simulator(system=plant, controller=controller, noise=FixedNoise(w), horizon=steps).run()
        results = controller.results[: steps - 1]
        per_run.append([r.solve_time for r in results])
        iterations.append([r.iterations for r in results])
        # the closed-loop cost of the data header, as examples/mpc_examples.py computes it
        costs.append(float(np.sum((sim.x @ Qs.T) ** 2) + np.sum((sim.u[: steps - 1] @ Rs.T) ** 2)))
    times = np.array(per_run)
    best = times.min(axis=0)
    resolves = best[1:]
    return dict(n_states=len(example["x0"]), n_inputs=int(np.array(example["B2"]).shape[1]),
                horizon=example["horizon"], locality=example["locality_d"], kind=_kind(example),
                steps=len(best), runs=runs, first_step_s=float(best[0]),
                median_resolve_s=float(np.median(resolves)), max_resolve_s=float(resolves.max()),
                median_resolve_all_runs_s=float(np.median(times[:, 1:])),
                step_times_best_s=best.tolist(), iterations=iterations[0],
                iterations_mean=float(np.mean(iterations[0])), closed_loop_cost=costs[0],
                cost_spread=float(max(costs) - min(costs)), meets_goal=bool(np.median(resolves) < GOAL_S))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--examples", nargs="*", default=None, help="example names (default: all)")
    parser.add_argument("--runs", type=int, default=5, help="closed loops per example (the fastest step is kept)")
    parser.add_argument("--output", default=str(RESULTS / "mpc_examples.json"))
    parser.add_argument("--before", default=None,
                        help="an earlier output of this script (e.g. run on another checkout): adds its times")
    args = parser.parse_args()
    before = json.loads(Path(args.before).read_text(encoding="utf-8"))["examples"] if args.before else {}
    script = _script()
    examples = script.load_examples()
    names = args.examples or list(examples)
    load_before = os.getloadavg()
    header = (f"{'example':24s} {'n':>3} {'T':>3} {'kind':>15} {'first ms':>9} {'median ms':>9} {'max ms':>8} "
              f"{'iters':>6} {'< 20 ms':>7}" + (f" {'before: first':>13} {'median':>7}" if before else ""))
    print(header)
    print("-" * len(header))
    table = {}
    for name in names:
        r = measure(script, examples[name], args.runs)
        old = before.get(name)
        if old is not None:
            r["before"] = {k: old[k] for k in ("first_step_s", "median_resolve_s", "max_resolve_s",
                                                "iterations_mean", "closed_loop_cost")}
        table[name] = r
        print(f"{name:24s} {r['n_states']:>3} {r['horizon']:>3} {r['kind']:>15} {1e3 * r['first_step_s']:>9.1f} "
              f"{1e3 * r['median_resolve_s']:>9.1f} {1e3 * r['max_resolve_s']:>8.1f} {r['iterations_mean']:>6.1f} "
              f"{'yes' if r['meets_goal'] else 'NO':>7}"
              + (f" {1e3 * old['first_step_s']:>13.1f} {1e3 * old['median_resolve_s']:>7.1f}" if old else ""),
              flush=True)
    result = dict(method="centralized", goal_median_resolve_s=GOAL_S, runs=args.runs, before=args.before,
                  timing="per step the fastest of `runs` closed loops with fresh controllers",
                  cpus=os.cpu_count(), machine=platform.processor() or platform.machine(),
                  python=platform.python_version(), versions=_versions(),
                  load_average_before=load_before, load_average_after=os.getloadavg(), examples=table)
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    print(f"load average before/after: {load_before[0]:.2f} / {os.getloadavg()[0]:.2f}; wrote {args.output}")


def _versions() -> dict:
    out = {}
    for module in ("clarabel", "cvxpy", "numpy", "scipy"):
        try:
            out[module] = __import__(module).__version__
        except (ImportError, AttributeError):
            out[module] = None
    return out


if __name__ == "__main__":
    main()
