"""H-infinity synthesis: the exact paths against the certified reduced LMI and the plain bounded-real LMI.

The exact paths (src/slspy/synthesis/sls/hinf/ (modal.py, dual_barrier.py, primal_dual.py)) are
``"hinf-modal"`` (modal decoupling; the chains without locality),
``"hinf-primal-dual"`` (a primal-dual interior-point method on the block
Toeplitz dual) and ``"hinf-dual-barrier"`` (Newton on the barrier of that
dual); the last two take any single HInf objective with at most
``max_parameters`` dual parameters, so the 10-state chain with locality but not
the 50-state one. A path that refuses a problem is recorded with its reason.

Problems: the paper's chain (10 states) and a 50-state chain, ``T = 20``,
state feedback, ``SLS(horizon=20) + HInf()`` with and without
``Locality(d=3, comm_speed=2, act_delay=1)``. Each path runs in its own
process under a wall-clock limit (``--limit`` seconds, ``--limit50`` at 50
states; a run that exceeds it is recorded as ``"timeout"``); the plain LMI
path (``"cvxpy"``) is not run at 50 states (its LMI is 1100 x 1100 with about
500 000 multiplier variables) and the JSON says so. The cutting-plane path
(``"cvxpy-hinf-cuts"``) is run only with ``--cuts`` (it timed out at 400 s on
all four problems before). For every finished run: seconds, rounds and SCS
iterations, the certified gap, the returned value and the exact norm of the
returned map on an independent fine grid.

Prints a table and writes ``benchmarks/results/hinf.json``; the machine load
(``os.getloadavg``) is recorded before and after, since other jobs may share
the cores.

    python benchmarks/hinf.py [--limit 600] [--limit50 120] [--only 10] [--sizes 10 50] [--cuts] [--horizon 20]
    python benchmarks/hinf.py --methods hinf-modal hinf-primal-dual hinf-dual-barrier auto --append   # exact paths
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import time

import numpy as np

LOC = dict(d=3, comm_speed=2, act_delay=1)


def _run(n: int, local: bool, method: str, queue: mp.Queue, horizon: int = 20) -> None:
    import slspy
    from slspy.fir import fir_hinf_norm
    from slspy.sls import SLS, HInf, Locality
    from slspy.synthesis.core.paths import CvxpyPath

    plant = slspy.systems.chain(n=n)
    # "cvxpy" as a string selects the cvxpy family (which holds the certified path too): force the plain LMI
    alg = SLS(horizon=horizon, method=CvxpyPath() if method == "cvxpy" else method) + HInf()
    if local:
        alg = alg + Locality(**LOC)
    start = time.perf_counter()
    try:
        res = alg.solve(plant)
    except Exception as exc:  # recorded, not raised: the table shows what failed
        queue.put({"status": f"{type(exc).__name__}: {str(exc)[:300]}", "seconds": time.perf_counter() - start})
        return
    seconds = time.perf_counter() - start
    d = plant.dense
    g = np.einsum("ij,tjk,kl->til", d("C1"), res.maps["x"], d("B1")) + np.einsum(
        "ij,tjk,kl->til", d("D12"), res.maps["u"], d("B1"))
    info = res.info
    queue.put({
        "status": res.status, "seconds": seconds, "path": info["path"], "value": res.objective_value,
        "grid_norm": fir_hinf_norm(g, n_grid=1 << 15),
        "iterations": info.get("hinf_iterations", info.get("scs_iterations")),
        "solver": res.solver, "n_dual_parameters": info.get("n_dual_parameters"),
        "modes_solved": info.get("hinf_modes_solved"),
        "rounds": info.get("hinf_rounds"), "n_variables": info.get("n_variables"),
        "n_reduced": info.get("n_reduced"), "lmi_size": info.get("lmi_size"),
        "working_set": info.get("hinf_working_set"),
        "lower": info.get("hinf_lower_bound"), "upper": info.get("hinf_upper_bound"), "gap": info.get("hinf_gap"),
    })


def run(n: int, local: bool, method: str, limit: float, horizon: int = 20) -> dict:
    queue: mp.Queue = mp.get_context("spawn").Queue()
    proc = mp.get_context("spawn").Process(target=_run, args=(n, local, method, queue, horizon))
    start = time.perf_counter()
    proc.start()
    proc.join(limit)
    if proc.is_alive():
        proc.terminate()
        proc.join()
        return {"status": "timeout", "seconds": time.perf_counter() - start, "limit": limit}
    return queue.get() if not queue.empty() else {"status": f"exit code {proc.exitcode}"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--limit", type=float, default=600.0)
    parser.add_argument("--limit50", type=float, default=120.0, help="limit for the 50-state chain")
    parser.add_argument("--only", type=int, default=None, help="run only the chain of this many states")
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 50], help="chain sizes (default 10 50)")
    parser.add_argument("--cuts", action="store_true", help="also run the cutting-plane path")
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--methods", nargs="+", default=None, help="run only these paths")
    parser.add_argument("--local", choices=("both", "yes", "no"), default="both")
    parser.add_argument("--append", action="store_true", help="add the rows to an existing JSON file")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "hinf.json"))
    args = parser.parse_args()
    meta = {"machine": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "load_before": os.getloadavg(), "limit_seconds": args.limit, "limit_seconds_50": args.limit50,
            "goal": "paper chain T=20 < 2 s, 50-state chain T=20 < 60 s, with and without locality",
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS"), "methods": args.methods, "local": args.local}
    rows = []
    for n in args.sizes:
        if args.only is not None and n != args.only:
            continue
        for local in (False, True):
            methods = ("hinf-modal", "hinf-primal-dual", "hinf-dual-barrier", "scs-hinf-certified", "cvxpy") + (
                ("cvxpy-hinf-cuts",) if args.cuts else ())
            if args.methods:
                methods = tuple(args.methods)
            if args.local != "both" and local != (args.local == "yes"):
                continue
            for method in methods:
                name = f"chain {n}, T={args.horizon}{', locality' if local else ''}"
                if method == "cvxpy" and n > 10:
                    out = {"status": "skipped: the exact LMI is 1100 x 1100 with ~500k multiplier variables "
                                     "(far beyond 5 minutes on this machine)"}
                else:
                    out = run(n, local, method, args.limit if n <= 10 else args.limit50, args.horizon)
                out.update(problem=name, method=method)
                rows.append(out)
                print(f"{name:28s} {method:18s} {out.get('seconds', float('nan')):9.2f} s  "
                      f"{str(out.get('iterations')):>5s} it  gap {out.get('gap')}  value {out.get('value')}  "
                      f"grid {out.get('grid_norm')}  {out['status'][:60]}", flush=True)
    meta["load_after"] = os.getloadavg()
    meta["horizon"] = args.horizon
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    if args.append and os.path.exists(args.out):
        with open(args.out) as fh:
            old = json.load(fh)
        meta = {"runs": [*old.get("meta", {}).get("runs", [old.get("meta", {})]), meta]}
        rows = [*old.get("rows", []), *rows]
    tmp = args.out + ".tmp"
    with open(tmp, "w") as fh:
        json.dump({"meta": meta, "rows": rows}, fh, indent=1)
    os.replace(tmp, args.out)


if __name__ == "__main__":
    main()
