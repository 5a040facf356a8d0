"""The small-problem overhead of ``solve``: the paper chain's state-feedback H2 at T = 20.

Two numbers (issue 20, item 8):

* **warm**: the median of many ``(SLS(horizon=20) + H2()).solve(chain())`` calls in one process, after a
  warm-up (every lazy import done, every cache filled);
* **first solve**: the same call in a fresh interpreter, timed after ``import slspy`` (so it includes whatever
  import cost lazy loading moved into the first solve), in ``--processes`` fresh processes (median and max).

``plan()`` is timed too (it lists every path's verdict, so it asks every path). Prints a table and writes
``benchmarks/results/overhead.json``.

    python benchmarks/overhead.py [--warm 200] [--processes 7] [--src OTHER/src --no-write]

On a shared machine the absolute numbers follow the load (``load_average`` is recorded): compare two trees by
running both back to back (``--src``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from typing import Any

_FIRST = (
    "import time, slspy\n"
    "from slspy.sls import SLS, H2\n"
    "plant = slspy.systems.chain()\n"
    "{preload}"
    "t0 = time.perf_counter()\n"
    "(SLS(horizon=20) + H2()).solve(plant)\n"
    "print(time.perf_counter() - t0)\n"
)
#: what the first solve imports or inspects on first use (lazily, to keep ``import slspy`` fast): timed apart
_PRELOAD = "import scipy.linalg, threadpoolctl; scipy.linalg.solve; threadpoolctl.ThreadpoolController()\n"


def _median(values: list[float]) -> float:
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


def warm(repeats: int) -> dict[str, float]:
    import slspy
    from slspy.sls import H2, SLS

    plant = slspy.systems.chain()
    algorithm = SLS(horizon=20) + H2()
    for _ in range(10):
        algorithm.solve(plant)
    times, plans = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        algorithm.solve(plant)
        times.append(time.perf_counter() - t0)
    for _ in range(max(repeats // 4, 5)):
        t0 = time.perf_counter()
        algorithm.plan(plant)
        plans.append(time.perf_counter() - t0)
    path = algorithm.solve(plant).info["path"]
    return {"warm_median_s": _median(times), "warm_min_s": min(times), "plan_median_s": _median(plans),
            "path": path}


def first(processes: int, src: str) -> dict[str, float]:
    """The first solve after ``import slspy`` in fresh processes, and the same with scipy.linalg and
    threadpoolctl loaded before the clock starts (what is left is slspy's own first-solve cost)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
    out: dict[str, Any] = {}
    for label, preload in (("first", ""), ("first_preloaded", _PRELOAD)):
        times = []
        for _ in range(processes):
            run = subprocess.run([sys.executable, "-c", _FIRST.format(preload=preload)], capture_output=True,
                                 text=True, check=True, env=env)
            times.append(float(run.stdout.strip().splitlines()[-1]))
        out.update({f"{label}_median_s": _median(times), f"{label}_max_s": max(times), f"{label}_all_s": times})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--warm", type=int, default=200)
    parser.add_argument("--processes", type=int, default=7)
    parser.add_argument("--src", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src"),
                        help="the slspy source tree to time (default: this checkout's; another one to compare)")
    parser.add_argument("--no-write", action="store_true", help="print only (for a comparison run)")
    args = parser.parse_args()
    src = os.path.abspath(args.src)
    sys.path.insert(0, src)
    result = {**warm(args.warm), **first(args.processes, src), "machine": platform.platform(),
              "cpus": os.cpu_count(), "load_average": os.getloadavg()}
    print(f"path: {result['path']}")
    print(f"warm solve (median of {args.warm}): {1e3 * result['warm_median_s']:.2f} ms "
          f"(min {1e3 * result['warm_min_s']:.2f} ms)")
    print(f"plan() (median): {1e3 * result['plan_median_s']:.2f} ms")
    print(f"first solve after import ({args.processes} fresh processes): median "
          f"{1e3 * result['first_median_s']:.1f} ms, max {1e3 * result['first_max_s']:.1f} ms")
    print(f"  the same with scipy.linalg and threadpoolctl loaded first: median "
          f"{1e3 * result['first_preloaded_median_s']:.1f} ms, max {1e3 * result['first_preloaded_max_s']:.1f} ms")
    if args.no_write:
        return
    os.makedirs(os.path.join(os.path.dirname(__file__), "results"), exist_ok=True)
    with open(os.path.join(os.path.dirname(__file__), "results", "overhead.json"), "w") as f:
        json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
