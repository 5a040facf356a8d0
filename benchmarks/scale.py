"""Scaling of localized SLS: synthesis time, time per column, peak memory, impulse simulation.

Chains and 2-D grids with about 1e2, 1e3, 1e4, 1e5 states (T = 20, d = 3,
comm_speed = 2, act_delay = 1, H2), for each executor, each run in a fresh
subprocess so that its peak resident memory (``ru_maxrss``) is its own; plus
the paper's 10-node and 50-node chains through the direct path.

Usage::

    python benchmarks/scale.py                 # everything up to 1e5 states
    python benchmarks/scale.py --max-n 10000   # quicker
    python benchmarks/scale.py --executors serial processes dask

Prints a table and writes ``benchmarks/results/scale.json`` and
``benchmarks/results/scale.png`` (log-log synthesis time vs N).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
LOCALITY = dict(d=3, comm_speed=2, act_delay=1)
HORIZON = 20


def _system(kind: str, n: int):
    import slspy

    if kind == "chain":
        return slspy.systems.chain(n, sparse=True)
    side = int(round(math.sqrt(n)))
    return slspy.systems.grid_2d(side, side, sparse=True)


def child(kind: str, n: int, executor: str) -> dict:
    """One measurement (run in a subprocess)."""
    import resource

    import slspy
    from slspy.synthesis.sls import H2, SLS, Locality

    system = _system(kind, n)
    n = system.n_states
    spec: object = executor
    cluster = client = None
    if executor == "processes":
        spec = ("processes", 2)
    elif executor == "dask":
        from dask.distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
        client = Client(cluster)
        spec = client
    sls = SLS(horizon=HORIZON, executor=spec) + H2() + Locality(**LOCALITY)
    cold = None
    if executor != "serial":  # start the workers (and import slspy there) once, outside the timing
        t0 = time.perf_counter()
        sls.solve(_system(kind, 100))
        cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = sls.solve(system)
    synth = time.perf_counter() - t0
    noise = slspy.noise.ImpulseNoise(n_w=system.n_disturbances, index=n // 2)
    t1 = time.perf_counter()
    sim = slspy.Simulator(system=system, controller=result.controller, noise=noise, horizon=100).run()
    sim_time = time.perf_counter() - t1
    if client is not None:
        client.close()
        cluster.close()
    return {
        "kind": kind,
        "n_states": n,
        "executor": executor,
        "synthesis_s": synth,
        "worker_startup_s": cold,
        "per_column_us": 1e6 * synth / n,
        "simulation_100_steps_s": sim_time,
        "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "objective": result.objective_value,
        "distinct_subproblems": result.info.get("n_distinct_subproblems"),
        "solver": result.solver,
        "final_state_norm": float((sim.x[-1] ** 2).sum() ** 0.5),
    }


def paper_chains(repeat: int = 20) -> list[dict]:
    """The paper's 10-node chain and a 50-node chain, direct path, centralized and localized."""
    import slspy
    from slspy.synthesis.sls import H2, SLS, Locality

    rows = []
    for n in (10, 50):
        system = slspy.systems.chain(n)
        for label, loc, dec in (
            ("centralized (no locality)", None, False),
            ("centralized + locality", LOCALITY, False),
            ("localized columns", LOCALITY, True),
        ):
            sls = SLS(horizon=HORIZON, method="direct", decomposition=dec) + H2()
            if loc:
                sls += Locality(**loc)
            result = sls.solve(system)  # warm-up
            times = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                result = sls.solve(system)
                times.append(time.perf_counter() - t0)
            rows.append(
                {"n_states": n, "case": label, "best_ms": 1e3 * min(times),
                 "median_ms": 1e3 * sorted(times)[len(times) // 2], "objective": result.objective_value,
                 "solver": result.solver}
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-n", type=int, default=100_000)
    parser.add_argument("--executors", nargs="+", default=["serial", "processes", "dask"])
    parser.add_argument("--kinds", nargs="+", default=["chain", "grid"])
    parser.add_argument("--child", nargs=3, metavar=("KIND", "N", "EXECUTOR"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        kind, n, ex = args.child
        print(json.dumps(child(kind, int(n), ex)))
        return 0
    sizes = [n for n in (100, 1_000, 10_000, 100_000, 1_000_000) if n <= args.max_n]
    runs = []
    for kind in args.kinds:
        for n in sizes:
            for ex in args.executors:
                proc = subprocess.run(
                    [sys.executable, __file__, "--child", kind, str(n), ex],
                    capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"},
                )
                if proc.returncode != 0:
                    print(f"{kind} n={n} {ex}: FAILED\n{proc.stderr[-2000:]}", file=sys.stderr)
                    continue
                row = json.loads(proc.stdout.strip().splitlines()[-1])
                runs.append(row)
                print(
                    f"{row['kind']:5s} N={row['n_states']:>8d} {row['executor']:9s} "
                    f"synth {row['synthesis_s']:8.3f} s  {row['per_column_us']:7.1f} us/col  "
                    f"sim100 {row['simulation_100_steps_s']:7.3f} s  peak {row['peak_rss_gib']:6.2f} GiB  "
                    f"distinct {row['distinct_subproblems']}",
                    flush=True,
                )
    paper = paper_chains()
    print("\nPaper chains (T=20, H2, direct path):")
    for row in paper:
        print(f"  n={row['n_states']:3d} {row['case']:28s} best {row['best_ms']:8.2f} ms  "
              f"median {row['median_ms']:8.2f} ms  cost {row['objective']:.6f}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = {"horizon": HORIZON, "locality": LOCALITY, "cpus": os.cpu_count(), "runs": runs, "paper_chains": paper}
    (RESULTS / "scale.json").write_text(json.dumps(out, indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for kind in args.kinds:
            for ex in args.executors:
                pts = sorted(
                    (r["n_states"], r["synthesis_s"]) for r in runs if r["kind"] == kind and r["executor"] == ex
                )
                if pts:
                    ax.loglog(*zip(*pts), marker="o", label=f"{kind}, {ex}")
        ax.set_xlabel("states N")
        ax.set_ylabel("synthesis time [s]")
        ax.set_title(f"Localized SLS, T={HORIZON}, d=3")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(RESULTS / "scale.png", dpi=120)
    except ImportError:  # pragma: no cover
        pass
    print(f"\nwrote {RESULTS / 'scale.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
