"""The SLS-MATLAB toolbox's MPC examples, reproduced with slspy.mpc.

Plant data and conventions: ``examples/data/mpc_examples.json`` (a copy of the
shared data file; its ``convention`` header defines the horizon, the
constraints, the disturbance sequence and the closed-loop cost). For every
example the closed loop runs in :class:`slspy.Simulator` with the MPC
controller; the table gives the closed-loop cost, solver iterations per step
(mean and largest) and time per step (first step, which builds the problem,
and the median of the others). When the DLMPC engine (``slspy.mpc.dlmpc``) is
importable the same runs, the robust ones included, are repeated with
``method="admm"``.

Usage: ``python examples/mpc_examples.py [output folder]`` (writes
``mpc_examples.json`` and ``mpc_robust_polytopic.png`` there; default: the
current folder).
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path

import numpy as np

import slspy
from slspy.mpc import SLSMPC, LinearConstraint, LocallyBoundedDisturbance, PolytopicDisturbance
from slspy.noise import FixedNoise
from slspy.plotting import plot_mpc

DATA = Path(__file__).resolve().parent / "data" / "mpc_examples.json"


def load_examples(path: Path = DATA) -> dict:
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)["examples"]


def _constraints(entries: list) -> list[LinearConstraint]:
    return [LinearConstraint(c["K"], lower=c["lower"], upper=c["upper"]) for c in entries]


def build(example: dict, *, method: str = "centralized", **options) -> tuple[SLSMPC, slspy.LTISystem, np.ndarray]:
    """The controller, the simulated plant (``w`` enters every state: ``B1 = I``) and the disturbance sequence."""
    A = np.array(example["A"], dtype=float)
    n = A.shape[0]
    steps = example["steps"]
    plant = slspy.LTISystem(A=A, B1=np.eye(n), B2=example["B2"], x0=example["x0"])
    dist = None
    if "disturbance" in example:
        d = example["disturbance"]
        if d["kind"] == "polytopic":
            dist = PolytopicDisturbance(d["G"], lower=d["lower"], upper=d["upper"])
        else:
            dist = LocallyBoundedDisturbance(sigma=d["sigma"])
    mpc = SLSMPC(plant, horizon=example["horizon"], locality=example["locality_d"], Q_sqrt=example["Q_sqrt"],
                 R_sqrt=example["R_sqrt"], state_constraints=_constraints(example.get("state_constraints", [])),
                 input_constraints=_constraints(example.get("input_constraints", [])), disturbance=dist,
                 method=method, **options)
    w = np.zeros((steps, n))
    if "w" in example:
        given = np.array(example["w"], dtype=float)[:steps]
        w[: given.shape[0]] = given
    return mpc, plant, w


def closed_loop(example: dict, *, method: str = "centralized", **options) -> dict:
    """Run one example in closed loop; the cost as the data header defines it."""
    mpc, plant, w = build(example, method=method, **options)
    steps = example["steps"]
    controller = mpc.controller()
    run = slspy.Simulator(system=plant, controller=controller, noise=FixedNoise(w), horizon=steps).run()
    Qs, Rs = np.array(example["Q_sqrt"]), np.array(example["R_sqrt"])
    applied = run.u[: steps - 1]  # the last step's input is never applied (the run holds x(0..steps-1))
    cost = float(np.sum((run.x @ Qs.T) ** 2) + np.sum((applied @ Rs.T) ** 2))
    results = controller.results[: steps - 1]
    times = [r.solve_time for r in results]
    return dict(cost=cost, iterations=float(np.mean([r.iterations for r in results])),
                max_iterations=int(max(r.iterations for r in results)), status=[r.status for r in results],
                first_step_s=times[0], median_step_s=float(np.median(times[1:])), max_step_s=float(max(times[1:])),
                x=run.x, u=run.u, run=run, mpc=mpc)


def main(outdir: str = ".") -> dict:
    examples = load_examples()
    admm = importlib.util.find_spec("slspy.mpc.dlmpc") is not None
    table = {}
    header = f"{'example':26s} {'method':12s} {'cost':>12s} {'iters/step':>10s} {'max iters':>9s} " \
             f"{'first [ms]':>10s} {'median [ms]':>11s} {'max [ms]':>9s}"
    print(header)
    print("-" * len(header))
    for name, example in examples.items():
        for method in ("centralized", "admm") if admm else ("centralized",):
            res = closed_loop(example, method=method)
            table.setdefault(name, {})[method] = {k: res[k] for k in ("cost", "iterations", "max_iterations",
                                                                       "first_step_s", "median_step_s",
                                                                       "max_step_s")}
            print(f"{name:26s} {method:12s} {res['cost']:12.6f} {res['iterations']:10.1f} {res['max_iterations']:9d} "
                  f"{1e3 * res['first_step_s']:10.1f} {1e3 * res['median_step_s']:11.1f} "
                  f"{1e3 * res['max_step_s']:9.1f}")
            if name == "robust_polytopic" and method == "centralized":
                plot_mpc(res["run"], state_constraints=res["mpc"].state_constraints,
                         input_constraints=res["mpc"].input_constraints, title=name,
                         path=os.path.join(outdir, "mpc_robust_polytopic.png"))
    if not admm:
        print("(slspy.mpc.dlmpc is not importable here: DLMPC rows skipped)")
    with open(os.path.join(outdir, "mpc_examples.json"), "w", encoding="utf-8") as fh:
        json.dump(table, fh, indent=1)
    return table


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else ".")
