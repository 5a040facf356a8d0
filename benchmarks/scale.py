"""Scaling of localized SLS: synthesis time, time per column, peak memory, impulse simulation.

Chains and 2-D grids with about 1e2, 1e3, 1e4, 1e5 (and, with ``--max-n
1000000``, 1e6) states (T = 20, d = 3, comm_speed = 2, act_delay = 1, H2), for
each executor, each run in a fresh subprocess so that its peak resident memory
(``ru_maxrss``) is its own (reported after synthesis and after a 100-step
impulse simulation, 25 steps for 1e6 states); synthesis time is the best of
three solves (one for 1e6 states); every run first solves a 100-state problem (imports,
worker start-up) outside the timing. Plus the paper's 10-node and a 50-node
chain: ``alg.solve(system)`` timed with ``time.perf_counter`` (median of 20
after a warm-up) for ``SLS(horizon=20) + H2()`` (centralized, the default
"auto" path), the same with locality, and the generic sparse KKT for reference.

``--kinds hetero`` (or ``--frontier``) adds the heterogeneous chain
``slspy.systems.random_chain(n, rng=0, spectral_radius=0.9)``: every node
different, so every column is its own local problem (no broadcast).
Each run also records its CPU time (``synthesis_cpu_s``), the load average
before and after, and ``realization_s``: the controller stacks its taps for
the recursion on first use (the first ``reset``), not during the synthesis.

``--speedup N`` is ``benchmarks/speedup.py N --rounds TRIALS``: serial against the parallel ``--executors`` on
the heterogeneous chain of ``N`` states, solve for solve, beside the machine's own ceiling (see that script).

Usage::

    python benchmarks/scale.py                   # everything up to 1e5 states
    python benchmarks/scale.py --max-n 10000     # quicker
    python benchmarks/scale.py --max-n 1000000 --kinds chain --executors serial processes
    python benchmarks/scale.py --executors serial processes dask
    python benchmarks/scale.py --frontier --executors serial processes   # 1e6 chain, 1e5 heterogeneous
    python benchmarks/scale.py --speedup 3000 --trials 15 --executors serial processes dask dask-client
    python benchmarks/scale.py --auto --trials 2                  # executor="auto" picks the faster one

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
    if kind == "hetero":  # every node different: no two columns share a local problem
        return slspy.systems.random_chain(n, rng=0, spectral_radius=0.9, sparse=True)
    side = int(round(math.sqrt(n)))
    return slspy.systems.grid_2d(side, side, sparse=True)


def child(kind: str, n: int, executor: str, repeat: int = 0) -> dict:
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
    elif executor == "auto":
        spec = ("auto", 2)
    elif executor == "dask":  # slspy's private LocalCluster of 2 worker processes, kept for the solves
        spec = ("dask", 2)
    elif executor == "dask-client":  # the caller's own LocalCluster, passed as a Client
        from dask.distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
        client = Client(cluster)
        spec = client
    sls = SLS(horizon=HORIZON, executor=spec) + H2() + Locality(**LOCALITY)
    # imports, first calls and (for pools) the workers, once, outside the timing
    t0 = time.perf_counter()
    sls.solve(_system(kind, 100))
    cold = time.perf_counter() - t0
    # best of three (one for 1e6 states): the machine is shared, and the minimum is the least disturbed run
    times, cpu = [], []
    load_before = os.getloadavg()
    for _ in range(repeat if repeat else (3 if n <= 100_000 and kind != "hetero" else 1)):
        result = None
        t0, c0 = time.perf_counter(), time.process_time()
        result = sls.solve(system)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    synth = min(times)
    synth_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    load_after = os.getloadavg()
    # the controller stacks its taps for the recursion on first use (not part of the synthesis)
    t0 = time.perf_counter()
    result.controller.reset()
    realization = time.perf_counter() - t0
    noise = slspy.noise.ImpulseNoise(n_w=system.n_disturbances, index=n // 2)
    steps = 100 if n < 1_000_000 else 25  # the simulator keeps every signal: 100 steps of 1e6 states is ~16 GiB
    t1 = time.perf_counter()
    sim = slspy.Simulator(system=system, controller=result.controller, noise=noise, horizon=steps).run()
    sim_time = (time.perf_counter() - t1) * 100 / steps
    if client is not None:
        client.close()
        cluster.close()
    if hasattr(sls.executor, "close"):
        sls.executor.close()
    return {
        "kind": kind,
        "n_states": n,
        "executor": executor,
        "synthesis_s": synth,
        "synthesis_runs_s": times,
        "synthesis_cpu_s": cpu,
        "realization_s": realization,
        "loadavg_before": load_before,
        "loadavg_after": load_after,
        "warmup_s": cold,
        "per_column_us": 1e6 * synth / n,
        "simulation_100_steps_s": sim_time,
        "simulation_steps_run": steps,
        "peak_rss_synthesis_gib": synth_peak,
        "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "objective": result.objective_value,
        "objective_per_state": result.objective_value / n,
        "distinct_subproblems": result.info.get("n_distinct_subproblems"),
        "executor_choice": result.info.get("executor_choice"),
        "solver": result.solver,
        "final_state_norm": float((sim.x[-1] ** 2).sum() ** 0.5),
    }


def paper_chains(repeat: int = 20) -> list[dict]:
    """The paper's 10-node chain and a 50-node chain: ``alg.solve(system)``, median of ``repeat``."""
    import slspy
    from slspy.synthesis.sls import H2, SLS, Locality

    rows = []
    for n in (10, 50):
        system = slspy.systems.chain(n)
        for label, loc, kwargs in (
            ("centralized, SLS(horizon=20) + H2()", None, {}),
            ("localized, + Locality(d=3, comm_speed=2, act_delay=1)", LOCALITY, {}),
            ("centralized, generic sparse KKT (decomposition=False)", None, {"decomposition": False}),
        ):
            alg = SLS(horizon=HORIZON, **kwargs) + H2()
            if loc:
                alg += Locality(**loc)
            result = alg.solve(system)  # warm-up
            times = []
            for _ in range(repeat):
                t0 = time.perf_counter()
                result = alg.solve(system)
                times.append(time.perf_counter() - t0)
            times.sort()
            rows.append(
                {"n_states": n, "case": label, "median_ms": 1e3 * times[len(times) // 2],
                 "best_ms": 1e3 * times[0], "objective": result.objective_value, "solver": result.solver}
            )
    return rows


def _linearity(runs: list[dict]) -> dict:
    """``t(1e5) / t(1e4)`` (and ``t(1e6) / t(1e5)``) per kind and executor (1.0 = linear per decade: 10)."""
    out = {}
    for r in runs:
        for lo, hi in ((10_000, 100_000), (100_000, 1_000_000)):
            if r["n_states"] != hi and not (r["kind"] == "grid" and abs(r["n_states"] - hi) < hi * 0.01):
                continue
            base = [q for q in runs if q["kind"] == r["kind"] and q["executor"] == r["executor"]
                    and abs(q["n_states"] - lo) < lo * 0.03]
            if base:
                out[f"{r['kind']}/{r['executor']}/{lo}->{hi}"] = r["synthesis_s"] / base[0]["synthesis_s"]
    return out


def _run_child(kind: str, n: int, ex: str, repeat: int = 0) -> dict | None:
    """One case in a fresh subprocess (its own peak RSS), or ``None`` when it failed."""
    proc = subprocess.run(
        [sys.executable, __file__, "--child", kind, str(n), ex, "--repeat", str(repeat)],
        capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": "ignore"},
    )
    if proc.returncode != 0:
        print(f"{kind} n={n} {ex}: FAILED\n{proc.stderr[-2000:]}", file=sys.stderr)
        return None
    return json.loads(proc.stdout.strip().splitlines()[-1])


def frontier(executors: list[str], repeat: int = 0) -> int:
    """The homogeneous chain up to 1e6 states and the heterogeneous chain up to 1e5, each case in a subprocess."""
    cases = [("chain", n) for n in (10_000, 100_000, 1_000_000)] + [("hetero", n) for n in (10_000, 100_000)]
    runs = []
    for kind, n in cases:
        for ex in executors:
            row = _run_child(kind, n, ex, repeat)
            if row is None:
                continue
            runs.append(row)
            print(f"{kind:6s} N={n:>8d} {ex:9s} synth {row['synthesis_s']:8.3f} s (cpu "
                  f"{min(row['synthesis_cpu_s']):7.3f} s)  realization {row['realization_s']:6.3f} s  peak synth "
                  f"{row['peak_rss_synthesis_gib']:5.2f} GiB  objective/N {row['objective_per_state']:.12f}  "
                  f"distinct {row['distinct_subproblems']}  load {row['loadavg_before'][0]:.2f}", flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / "scale_frontier.json"
    out = {"horizon": HORIZON, "locality": LOCALITY, "cpus": os.cpu_count(), "loadavg_end": os.getloadavg(),
           "hetero_system": "slspy.systems.random_chain(n, rng=0, spectral_radius=0.9, sparse=True)", "runs": runs}
    if path.exists():  # the earlier records (before/after comparisons, the previous run) are kept beside the new one
        old = json.loads(path.read_text())
        out.update({key: value for key, value in old.items() if key not in out and key != "previous_runs"})
        out["previous_runs"] = old.get("runs", [])
    path.write_text(json.dumps(out, indent=2))
    print(f"\nwrote {RESULTS / 'scale_frontier.json'}")
    return 0


def auto_choice(trials: int) -> int:
    """``executor="auto"`` against serial and a 2-worker pool, on problems where the pool loses and wins.

    Six solves per subprocess after a warm-up on 100 states (which starts the pool of ``"processes"``): ``auto``
    starts its pool only once the savings it would have made pay for the start-up, so its first solves of a
    large problem are serial and the later ones use the pool; the best of the six is reported, and every run."""
    cases = [("chain", 1000), ("chain", 10_000), ("hetero", 300), ("hetero", 3000)]
    rows = []
    for kind, n in cases:
        runs: dict[str, list[dict]] = {"serial": [], "processes": [], "auto": []}
        for _ in range(trials):
            for ex in runs:  # interleaved: a change in the machine's load hits all three
                row = _run_child(kind, n, ex, 6)
                if row is None:
                    return 1
                runs[ex].append(row)
        best = {ex: min(r["synthesis_s"] for r in rr) for ex, rr in runs.items()}
        choices = sorted({r["executor_choice"] for r in runs["auto"]} - {None})
        out = {"kind": kind, "n_states": n, "best_s": best, "auto_choices": choices,
               "auto_runs_s": [r["synthesis_runs_s"] for r in runs["auto"]],
               "auto_over_best": best["auto"] / min(best["serial"], best["processes"]),
               "faster": min(("serial", "processes"), key=lambda ex: best[ex]),
               "objectives_identical": len({r["objective"] for rr in runs.values() for r in rr}) == 1,
               "loadavg": [r["loadavg_before"][0] for rr in runs.values() for r in rr]}
        rows.append(out)
        print(f"{kind:6s} N={n:>6d} serial {best['serial']:7.3f} s  processes {best['processes']:7.3f} s  "
              f"auto {best['auto']:7.3f} s ({'/'.join(choices)})  auto/best {out['auto_over_best']:.2f}  "
              f"faster: {out['faster']}  identical: {out['objectives_identical']}", flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "scale_auto.json").write_text(json.dumps({"cpus": os.cpu_count(), "workers": 2, "horizon": HORIZON,
                                                         "locality": LOCALITY, "rows": rows}, indent=2))
    print(f"wrote {RESULTS / 'scale_auto.json'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-n", type=int, default=100_000)
    parser.add_argument("--executors", nargs="+", default=["serial", "processes", "dask"],
                        help="serial, processes, auto, dask (slspy's private LocalCluster), dask-client (a Client)")
    parser.add_argument("--kinds", nargs="+", default=["chain", "grid"])
    parser.add_argument("--merge", action="store_true",
                        help="keep the runs of an existing scale.json that this invocation does not repeat")
    parser.add_argument("--frontier", action="store_true",
                        help="only the frontier cases (chain 1e4..1e6 and the heterogeneous chain 1e4, 1e5, for "
                             "--executors), written to results/scale_frontier.json")
    parser.add_argument("--repeat", type=int, default=0, help="solves per case (default 3, 1 for 1e6 and hetero)")
    parser.add_argument("--speedup", type=int, metavar="N",
                        help="only serial vs the parallel --executors on the heterogeneous chain of N states "
                             "(scale_speedup.json)")
    parser.add_argument("--auto", action="store_true",
                        help="only executor='auto' against serial and processes, where the pool loses and wins "
                             "(scale_auto.json)")
    parser.add_argument("--trials", type=int, default=3,
                        help="rounds of --speedup (one solve per executor each); subprocesses per executor for --auto")
    parser.add_argument("--child", nargs=3, metavar=("KIND", "N", "EXECUTOR"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        kind, n, ex = args.child
        print(json.dumps(child(kind, int(n), ex, args.repeat)))
        return 0
    if args.speedup:  # benchmarks/speedup.py, with --trials rounds
        from speedup import speedup

        return speedup(args.speedup, args.trials, args.executors)
    if args.auto:
        return auto_choice(args.trials)
    if args.frontier:
        return frontier(args.executors, args.repeat)
    parser_sizes = (100, 1_000, 10_000, 100_000, 1_000_000)
    sizes = [n for n in parser_sizes if n <= args.max_n]
    runs = []
    for kind in args.kinds:
        for n in sizes:
            if kind in ("grid", "hetero") and n > 100_000:
                continue  # a 1000 x 1000 grid (or 1e6 distinct local problems) is beyond this machine's time budget
            for ex in args.executors:
                row = _run_child(kind, n, ex, args.repeat)
                if row is None:
                    continue
                runs.append(row)
                print(
                    f"{row['kind']:5s} N={row['n_states']:>8d} {row['executor']:9s} "
                    f"synth {row['synthesis_s']:8.3f} s  {row['per_column_us']:7.1f} us/col  "
                    f"sim100 {row['simulation_100_steps_s']:7.3f} s  peak synth {row['peak_rss_synthesis_gib']:6.2f} "
                    f"/ +sim {row['peak_rss_gib']:6.2f} GiB  "
                    f"distinct {row['distinct_subproblems']}",
                    flush=True,
                )
    paper = paper_chains()
    print("\nPaper chains (T=20, H2, alg.solve(system), median of 20):")
    for row in paper:
        print(f"  n={row['n_states']:3d} {row['case']:55s} median {row['median_ms']:8.2f} ms  "
              f"best {row['best_ms']:8.2f} ms  {row['solver']:15s} cost {row['objective']:.6f}")
    linear = _linearity(runs)
    for key, ratio in linear.items():
        print(f"  time ratio {key}: {ratio:.2f}x")
    RESULTS.mkdir(parents=True, exist_ok=True)
    previous = {}
    if (RESULTS / "scale.json").exists() and args.merge:
        previous = json.loads((RESULTS / "scale.json").read_text())
        keep = {(r["kind"], r["n_states"], r["executor"]) for r in runs}
        runs = [r for r in previous.get("runs", []) if (r["kind"], r["n_states"], r["executor"]) not in keep] + runs
        runs.sort(key=lambda r: (r["kind"], r["n_states"], r["executor"]))
        linear = _linearity(runs)
    out = {"horizon": HORIZON, "locality": LOCALITY, "cpus": os.cpu_count(), "loadavg_end": os.getloadavg(),
           "runs": runs, "paper_chains": paper,
           "time_ratios": linear}
    (RESULTS / "scale.json").write_text(json.dumps(out, indent=2))
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4))
        for kind, ex in sorted({(r["kind"], r["executor"]) for r in runs}):
            pts = sorted((r["n_states"], r["synthesis_s"]) for r in runs if r["kind"] == kind and r["executor"] == ex)
            ax.loglog(*zip(*pts), marker="o", label=f"{kind}, {ex}")
        if runs:
            lo = min(r["n_states"] for r in runs)
            hi = max(r["n_states"] for r in runs)
            ref = min(r["synthesis_s"] for r in runs if r["n_states"] == max(q["n_states"] for q in runs))
            ax.loglog([lo, hi], [ref * lo / hi, ref], "k:", lw=1, label="linear in N")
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
