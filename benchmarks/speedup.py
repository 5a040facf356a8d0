"""Parallel columns against serial on the heterogeneous chain, solve for solve, with the machine's own ceiling.

One long-lived subprocess per executor (``serial``, ``processes`` = ``("processes", 2)``, ``dask`` = slspy's
private cluster ``("dask", 2)``, ``dask-client`` = a ``Client(LocalCluster(n_workers=2,
threads_per_worker=1))``, ``auto`` = ``("auto", 2)``; ``processes-pipes`` and ``dask-batches`` = the process pool and
the private cluster without the shared-memory segment of :mod:`slspy.synthesis.core.shared_items`, as they were
before it), each set up and warmed up once (imports, the workers, a
first solve of the case), then asked for one solve at a time, in rounds: every round asks each executor for one
solve, in an order that rotates from round to round. Solves of one round are seconds apart, so a change in the
machine's speed (this shared VM's drifts by 25-50 % within a minute) hits them alike; the speed-up reported
first is the median over the rounds of serial's solve over the executor's in the same round (``paired``),
beside the ratios of the medians and of the best solves.

Each round also measures the **ceiling**: the chunks of one solve (the parallel part, recorded from a serial
solve) solved by one process alone, then by two forked processes at once, started together at a barrier.
``ceiling = t_alone * (1 / t_1 + 1 / t_2)`` is how much more of this very work the two cores do per second
than one, that minute (2 on two idle cores of their own; less when they slow each other down: shared caches
and memory, or the host running one of the VM's two vCPUs slower, as it often does here: one copy takes 0.9 s
and the other 1.5 s). ``of_ceiling`` is each executor's paired speed-up over it.

Usage::

    python benchmarks/speedup.py 3000 --rounds 15 --executors serial processes dask

Prints a table and writes ``benchmarks/results/scale_speedup.json`` (every solve's time, per round).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE))

from scale import HORIZON, LOCALITY, _system  # noqa: E402  (the case of scale.py)

SPECS = {"serial": "serial", "processes": ("processes", 2), "auto": ("auto", 2), "dask": ("dask", 2),
         "processes-pipes": ("processes", 2), "dask-batches": ("dask", 2)}
#: the executors as they were before their workers took the chunks from shared memory: the server turns the shared
#: segment off (``shared_items.available``), so the pool sends the chunks through its pipes and Dask in batches
WITHOUT_SHARED = ("processes-pipes", "dask-batches")


def _reply(payload: dict) -> None:
    sys.stdout.write(json.dumps(payload) + "\n")
    sys.stdout.flush()


def serve(n: int, executor: str) -> None:
    """A server: set up ``executor``, warm up, then one solve per ``solve`` line on stdin until ``quit``."""
    from slspy.synthesis.sls import H2, SLS, Locality

    cluster = client = None
    spec: object = SPECS.get(executor)
    if executor in WITHOUT_SHARED:
        from slspy.synthesis.core import shared_items

        shared_items.available = lambda: False  # this server only (a benchmark switch, not an option)
    if executor == "dask-client":
        from dask.distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0")
        client = spec = Client(cluster)
    system = _system("hetero", n)
    sls = SLS(horizon=HORIZON, executor=spec) + H2() + Locality(**LOCALITY)
    sls.solve(_system("hetero", 100))  # imports and the workers
    sls.solve(system)  # the case's first solve (the workers' heaps grow to its size)
    _reply({"ready": executor})
    for line in sys.stdin:
        if line.strip() != "solve":
            break
        t0, c0 = time.perf_counter(), time.process_time()
        result = sls.solve(system)
        _reply({"s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                "objective": result.objective_value, "load": os.getloadavg()[0]})
    if hasattr(sls.executor, "close"):
        sls.executor.close()
    if client is not None:
        client.close()
        cluster.close()


def serve_ceiling(n: int) -> None:
    """The ceiling's server: ``alone`` solves the recorded chunks here, ``together`` in two forked copies at once."""
    import multiprocessing as mp

    from slspy.synthesis.core.executors import SerialExecutor, _init_worker, single_threaded
    from slspy.synthesis.sls import H2, SLS, Locality

    work: list = []

    class Recording(SerialExecutor):  # a user executor: keeps the map's function and chunks
        def submit_all(self, function, items):
            work[:] = [function, list(items)]
            return super().submit_all(function, items)

    _init_worker()  # the pool's settings (one BLAS thread, WORKER_MALLOC), here and in the forked copies
    (SLS(horizon=HORIZON, executor=Recording()) + H2() + Locality(**LOCALITY)).solve(_system("hetero", n))
    function, items = work

    def once() -> float:
        t0 = time.perf_counter()
        with single_threaded():
            for item in items:
                function(item)
        return time.perf_counter() - t0

    fork = mp.get_context("fork")
    barrier, times = fork.Barrier(3), fork.Queue()

    def copy() -> None:
        once()  # warm-up: a forked copy's first writes copy its pages
        try:
            while True:
                barrier.wait()
                times.put(once())
        except Exception:  # noqa: BLE001 - the barrier is aborted at the end
            return

    copies = [fork.Process(target=copy, daemon=True) for _ in range(2)]
    for proc in copies:
        proc.start()
    once()
    _reply({"ready": "ceiling", "chunks": len(items)})
    for line in sys.stdin:
        command = line.strip()
        if command == "alone":
            _reply({"s": once(), "load": os.getloadavg()[0]})
        elif command == "together":
            barrier.wait()
            _reply({"s": [times.get(), times.get()], "load": os.getloadavg()[0]})
        else:
            break
    barrier.abort()
    for proc in copies:
        proc.join(timeout=10)


class Server:
    """A long-lived benchmark subprocess (``--serve``), one JSON line per command."""

    def __init__(self, n: int, executor: str) -> None:
        self.name = executor
        self.proc = subprocess.Popen([sys.executable, __file__, "--serve", str(n), executor], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True,
                                     env={**os.environ, "PYTHONWARNINGS": "ignore"})
        self.ready = self._read()

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the {self.name} server stopped (exit code {self.proc.wait()})")
        return json.loads(line)

    def ask(self, command: str) -> dict:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return self._read()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.write("quit\n")
            self.proc.stdin.flush()
            self.proc.wait(timeout=60)


def _median(values: list[float]) -> float:
    return float(statistics.median(values))


def speedup(n: int, rounds: int, executors: list[str]) -> int:
    names = ["serial"] + [ex for ex in executors if ex != "serial"]
    parallel = names[1:]
    load_start = os.getloadavg()
    servers = {ex: Server(n, ex) for ex in names}
    servers["ceiling"] = Server(n, "ceiling")
    steps = [*names, "alone", "together"]
    runs: dict[str, list] = {step: [] for step in steps}
    try:
        for r in range(rounds):
            order = steps[r % len(steps):] + steps[: r % len(steps)]  # rotated: no executor always goes first
            for step in order:
                server = servers["ceiling"] if step in ("alone", "together") else servers[step]
                runs[step].append(server.ask(step if step in ("alone", "together") else "solve"))
            row = "  ".join(f"{step} {_fmt(runs[step][-1]['s'])}" for step in steps)
            print(f"round {r + 1:2d}: {row}  load {runs['serial'][-1]['load']:.2f}", flush=True)
    finally:
        for server in servers.values():
            server.close()
    t = {ex: [row["s"] for row in runs[ex]] for ex in names}
    paired = {ex: _median([s / p for s, p in zip(t["serial"], t[ex])]) for ex in parallel}
    # throughput: the two copies together do 1/t1 + 1/t2 solves' worth per second, one alone 1/t_alone
    ceilings = [a["s"] * sum(1.0 / t for t in b["s"]) for a, b in zip(runs["alone"], runs["together"])]
    ceiling = _median(ceilings)
    out = {
        "n_states": n, "horizon": HORIZON, "locality": LOCALITY, "cpus": os.cpu_count(), "workers": 2,
        "rounds": rounds, "system": "slspy.systems.random_chain(n, rng=0, spectral_radius=0.9, sparse=True)",
        "executors": {"processes": "('processes', 2)", "dask": "('dask', 2): slspy's private LocalCluster",
                      "dask-client": "Client(LocalCluster(n_workers=2, threads_per_worker=1))",
                      "auto": "('auto', 2)", "processes-pipes": "('processes', 2), the chunks through pipes",
                      "dask-batches": "('dask', 2), the chunks in batches through the scheduler"},
        "method": "one long-lived subprocess per executor, one solve each per round, the order rotating",
        "speedup_paired_median": paired,
        "median_s": {ex: _median(t[ex]) for ex in names},
        "best_s": {ex: min(t[ex]) for ex in names},
        "speedup_median": {ex: _median(t["serial"]) / _median(t[ex]) for ex in parallel},
        "speedup_best": {ex: min(t["serial"]) / min(t[ex]) for ex in parallel},
        "ceiling": ceiling, "ceiling_per_round": ceilings,
        "of_ceiling": {ex: paired[ex] / ceiling for ex in parallel},
        "chunks": servers["ceiling"].ready["chunks"],
        "objectives_identical": len({row["objective"] for ex in names for row in runs[ex]}) == 1,
        "loadavg_start": load_start, "loadavg_end": os.getloadavg(), "runs": runs,
    }
    print(f"\nceiling (the {out['chunks']} chunks of a solve: one process alone against two at once, median over "
          f"the rounds): {ceiling:.2f}x")
    for ex in parallel:
        print(f"{ex:11s} over serial: paired median {paired[ex]:.2f}x ({out['of_ceiling'][ex]:.0%} of the "
              f"ceiling); medians {out['speedup_median'][ex]:.2f}x; best solves {out['speedup_best'][ex]:.2f}x")
    print("median solve: " + ", ".join(f"{ex} {out['median_s'][ex]:.3f} s" for ex in names))
    print(f"objectives identical: {out['objectives_identical']}; load {load_start[0]:.2f} -> "
          f"{out['loadavg_end'][0]:.2f}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "scale_speedup.json").write_text(json.dumps(out, indent=2))
    print(f"wrote {RESULTS / 'scale_speedup.json'}")
    return 0


def _fmt(value: float | list[float]) -> str:
    if isinstance(value, list):
        return "/".join(f"{v:.3f}" for v in value)
    return f"{value:.3f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("n", type=int, nargs="?", default=3000, help="states of the heterogeneous chain")
    parser.add_argument("--rounds", type=int, default=15)
    parser.add_argument("--executors", nargs="+", default=["serial", "processes", "dask"],
                        help="serial, processes, auto, dask (slspy's private cluster), dask-client (a Client); "
                             "processes-pipes and dask-batches: without the shared-memory segment")
    parser.add_argument("--serve", nargs=2, metavar=("N", "EXECUTOR"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.serve:
        n, executor = int(args.serve[0]), args.serve[1]
        serve_ceiling(n) if executor == "ceiling" else serve(n, executor)
        return 0
    return speedup(args.n, args.rounds, args.executors)


if __name__ == "__main__":
    sys.exit(main())
