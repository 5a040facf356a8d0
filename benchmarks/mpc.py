"""DLMPC (ADMM) on chains of coupled pendula: time per MPC step, iterations, accuracy.

The CDC 2020 DLMPC benchmark: ``slspy.mpc.plants.pendulum_chain(N)`` for
N = 10, 100, 1000, 10^4 pendula (2N states, N inputs), horizon T = 5,
locality d = 3, Q = I, R = I, the box ``|x_i| <= 2`` on every state. Each run
draws ``x0`` uniformly in ``[-1, 1]^{2N}`` (seed 0; inside the box. Draws
from the whole box are often infeasible for the *localized* problem, which
the centralized solve confirms) and runs a closed loop of ``--steps`` MPC
steps (default 5), each DLMPC solve warm-started from the previous one.
Every step is solved ``--repeat`` times (default 3) from the same warm start and
the fastest is reported (the machine is shared). Reported: setup time
(compiling the agents and the column projections), the
cold first step, the warm steps (median), ADMM iterations per step, and for
N <= ``--max-central`` (default 1000) the relative gap of DLMPC's first-step
objective to a centralized cvxpy + Clarabel solve of the same localized
problem (written independently below from the math).

A second scenario (``--active-sizes``, default N = 10, 100) tightens the box
to ``|x_i| <= 1`` with ``x0`` uniform in ``[-0.8, 0.8]^{2N}``, so that some
state constraints are active at the optimum: ADMM needs many more iterations
there (the row and column projections meet at a small angle).

Usage::

    python benchmarks/mpc.py                       # N = 10 .. 10^4, serial
    python benchmarks/mpc.py --sizes 10 100 1000 --executors serial processes

Prints a table and writes ``benchmarks/results/mpc.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
HORIZON, LOCALITY, BOX = 5, 3, 2.0


def centralized(A, B2, T, d, x0, box):
    """The localized SLS-MPC problem with Q = R = I and |x| <= box, by cvxpy + Clarabel (sparse, masked entries)."""
    import cvxpy as cp

    A, B2 = sp.csc_array(A), sp.csc_array(B2)
    n, m = B2.shape
    hop = sp.csr_array(((abs(A) + sp.identity(n)) > 0).astype(float))
    M = sp.identity(n, format="csr")
    for _ in range(d - 1):
        M = sp.csr_array(((M @ hop) > 0).astype(float))
    Mu = sp.coo_array(((abs(B2).T @ M) > 0).astype(float))
    M = sp.coo_array(M)
    ix, jx, iu, ju = M.row, M.col, Mu.row, Mu.col

    def left(Mat, rows, cols):  # entries of Phi (on the mask) -> vec(Mat @ Phi), column-major n x n
        Mat = sp.csc_array(Mat)
        r, c, v = [], [], []
        for k, (i, j) in enumerate(zip(rows, cols)):
            s, e = Mat.indptr[i], Mat.indptr[i + 1]
            r.append(j * n + Mat.indices[s:e])
            c.append(np.full(e - s, k))
            v.append(Mat.data[s:e])
        return sp.csr_array((np.concatenate(v), (np.concatenate(r), np.concatenate(c))), shape=(n * n, len(rows)))

    Sx = sp.csr_array((np.ones(ix.size), (jx * n + ix, np.arange(ix.size))), shape=(n * n, ix.size))
    AX, BU = left(A, ix, jx), left(B2, iu, ju)
    vecA = sp.csr_array(sp.coo_array(A).reshape((1, n * n), order="F")).toarray()[0] if n * n < 2**31 else None
    keep = np.unique(np.concatenate([Sx.tocoo().row, AX.tocoo().row, BU.tocoo().row]))
    Px = sp.csr_array((x0[jx], (ix, np.arange(ix.size))), shape=(n, ix.size))
    Pu = sp.csr_array((x0[ju], (iu, np.arange(iu.size))), shape=(m, iu.size))
    X = [cp.Variable(ix.size) for _ in range(T - 1)]
    U = [cp.Variable(iu.size) for _ in range(T - 1)]
    Sk, AXk, BUk = Sx[keep], AX[keep], BU[keep]
    cons = [Sk @ X[0] - BUk @ U[0] == vecA[keep]]
    cons += [Sk @ X[k + 1] - AXk @ X[k] - BUk @ U[k + 1] == 0 for k in range(T - 2)]
    xs = [Px @ Xk for Xk in X]
    us = [Pu @ Uk for Uk in U]
    cons += [cp.abs(x) <= box for x in xs]
    cost = float(x0 @ x0) + sum(cp.sum_squares(x) for x in xs) + sum(cp.sum_squares(u) for u in us)
    prob = cp.Problem(cp.Minimize(cost), cons)
    start = time.perf_counter()
    prob.solve(solver="CLARABEL", max_iter=400, static_regularization_constant=1e-7)
    return prob.status, prob.value, time.perf_counter() - start


def run(n_pendula: int, executor, steps: int, max_central: int, box: float = BOX, amplitude: float = 1.0,
        repeat: int = 3) -> dict:
    from slspy.mpc.dlmpc import DLMPCSolver
    from slspy.mpc.plants import pendulum_chain

    plant = pendulum_chain(n_pendula, sparse=True)
    A, B2 = plant.A, plant.B2
    n, m = B2.shape
    start = time.perf_counter()
    solver = DLMPCSolver(A, B2, sp.identity(n, format="csr"), sp.identity(m, format="csr"), horizon=HORIZON,
                         locality=LOCALITY, state_K=sp.identity(n, format="csr"), state_lower=np.full(n, -box),
                         state_upper=np.full(n, box), input_K=None, input_lower=None, input_upper=None,
                         executor=executor)
    setup = time.perf_counter() - start
    rng = np.random.default_rng(0)
    x0 = rng.uniform(-amplitude, amplitude, n)
    x = x0.copy()
    records = []
    closed_loop_cost = 0.0
    try:
        for _ in range(steps):
            state = solver.warm_start_state()
            times = []
            for _ in range(repeat):  # the same warm-started solve, best of `repeat` (a shared, busy machine)
                solver.set_warm_start_state(state)
                step = solver.solve(x)
                times.append(step.solve_time)
            if not records:
                first_pred = step.x_pred[1:]
            records.append(dict(time_s=min(times), times_s=times, iterations=step.iterations, status=step.status,
                                objective=step.objective_value, primal_residual=step.primal_residual,
                                dual_residual=step.dual_residual, rho=step.rho,
                                constraint_violation=step.constraint_violation))
            u = step.u_pred[0]
            closed_loop_cost += float(x @ x + u @ u)
            x = A @ x + B2 @ u
    finally:
        solver.close()
    warm = [r["time_s"] for r in records[1:]] or [records[0]["time_s"]]
    out = dict(box=box, x0_amplitude=amplitude, n_pendula=n_pendula, n_states=n, n_inputs=m,
               executor=str(executor), setup_s=setup,
               first_step_s=records[0]["time_s"], warm_step_median_s=statistics.median(warm),
               step_mean_s=statistics.mean(r["time_s"] for r in records),
               iterations=[r["iterations"] for r in records], steps=records, closed_loop_cost=closed_loop_cost,
               max_abs_state=float(np.max(np.abs(x))), nnz_maps=int(solver._nnz),
               active_constraints_first_step=int(np.sum(np.abs(first_pred) >= box * (1 - 1e-4))))
    if n_pendula <= max_central:
        status, value, t_central = centralized(A, B2, HORIZON, LOCALITY, x0, box)
        out.update(central_status=status, central_objective=value, central_time_s=t_central,
                   first_step_rel_gap=abs(records[0]["objective"] - value) / abs(value))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 1000, 10000])
    parser.add_argument("--executors", nargs="+", default=["serial"])
    parser.add_argument("--steps", type=int, default=5)
    parser.add_argument("--repeat", type=int, default=3, help="timed repetitions of each step (best is kept)")
    parser.add_argument("--max-central", type=int, default=1000)
    parser.add_argument("--active-sizes", type=int, nargs="*", default=[10, 100])
    parser.add_argument("--output", default=str(RESULTS / "mpc.json"))
    args = parser.parse_args()
    load_before = os.getloadavg()
    runs = []
    header = (f"{'N':>6} {'box':>4} {'exec':>10} {'setup s':>8} {'1st s':>8} {'warm s':>8} {'iters':>26} "
              f"{'active':>6} {'gap':>9} {'central s':>9}")
    print(header)
    jobs = [(executor, n_p, BOX, 1.0) for executor in args.executors for n_p in args.sizes]
    jobs += [("serial", n_p, 1.0, 0.8) for n_p in args.active_sizes]
    for executor, n_p, box, amplitude in jobs:
        spec = ("processes", 2) if executor == "processes" else executor
        r = run(n_p, spec, args.steps, args.max_central, box=box, amplitude=amplitude, repeat=args.repeat)
        runs.append(r)
        gap = f"{r['first_step_rel_gap']:.1e}" if "first_step_rel_gap" in r else "-"
        tc = f"{r['central_time_s']:.2f}" if "central_time_s" in r else "-"
        print(f"{n_p:>6} {box:>4} {executor:>10} {r['setup_s']:>8.2f} {r['first_step_s']:>8.3f} "
              f"{r['warm_step_median_s']:>8.3f} {str(r['iterations']):>26} {r['active_constraints_first_step']:>6} "
              f"{gap:>9} {tc:>9}", flush=True)
    by = {(r["executor"], r["n_pendula"]): r for r in runs if r["box"] == BOX}
    ratios = {}
    for executor in {r["executor"] for r in runs}:
        for a, b in ((100, 1000), (1000, 10000)):
            if (executor, a) in by and (executor, b) in by:
                ratios[f"{executor}:{b}/{a}"] = by[(executor, b)]["warm_step_median_s"] / by[(executor, a)][
                    "warm_step_median_s"]
    for key, value in ratios.items():
        print(f"warm step time ratio {key}: {value:.2f}")
    result = dict(horizon=HORIZON, locality=LOCALITY, box=BOX, x0="uniform in [-1, 1], seed 0",
                  cpus=os.cpu_count(), machine=platform.processor() or platform.machine(),
                  load_average_before=load_before, load_average_after=os.getloadavg(),
                  goals=dict(warm_step_1000_s=0.5, warm_step_10000_s=5.0, ratio_max=12.0),
                  ratios=ratios, runs=runs)
    Path(args.output).parent.mkdir(parents=True, exist_ok=True)
    Path(args.output).write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
