"""How long ``import slspy`` takes, against ``import numpy, scipy.sparse`` (what slspy cannot do without).

Each import runs in a fresh interpreter (``python -c``), timed inside it with
``time.perf_counter`` around the import statement alone (interpreter start-up
excluded); the two kinds alternate, ``--runs`` of each (default 7), and the
table reports the median, the minimum and the maximum. Bytecode is cached as
for an installed package (``pip`` compiles it), in a temporary
``PYTHONPYCACHEPREFIX`` filled by one untimed run of each, so the source tree
is left alone and ``PYTHONDONTWRITEBYTECODE`` in the environment does not make
every run compile slspy's sources; ``--no-bytecode`` measures that case. It also lists which
heavy optional dependencies the import loaded (none is the goal: cvxpy,
matplotlib, dask and clarabel load on first use) and the extra time
``import slspy`` costs over numpy + scipy.sparse (the goal: at most 0.15 s). A third row times
``import slspy, slspy.sls``, what an SLS user imports: it loads scipy.linalg as well (so that the first solve
does not pay for it; see benchmarks/overhead.py).

Usage::

    python benchmarks/import_time.py             # 7 runs of each
    python benchmarks/import_time.py --runs 15
    python benchmarks/import_time.py --no-bytecode   # every run compiles the sources (no .pyc anywhere)

Prints a table and writes ``benchmarks/results/import_time.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
SRC = HERE.parent / "src"
HEAVY = ("cvxpy", "matplotlib", "dask", "clarabel", "scipy.linalg", "scipy.signal", "scipy.optimize")
#: the third case is what a user of SLS imports (``from slspy.sls import SLS``): it loads scipy.linalg too, so that
#: the first solve does not (benchmarks/overhead.py); reported, not under the budget
CASES = {"numpy + scipy.sparse": "import numpy, scipy.sparse", "slspy": "import slspy",
         "slspy + slspy.sls": "import slspy, slspy.sls"}
BUDGET = 0.15  # seconds that import slspy may add to numpy + scipy.sparse

_PROBE = """
import sys, time, json
t0 = time.perf_counter()
{statement}
t1 = time.perf_counter()
loaded = [m for m in {heavy!r} if m in sys.modules
          and type(sys.modules[m]).__name__ != "_LazyModule"]  # slspy._lazy placeholders are not loaded yet
print(json.dumps({{"seconds": t1 - t0, "modules": len(sys.modules), "heavy": sorted(loaded)}}))
"""


def run_once(statement: str, cache: str | None) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC), *filter(None, [env.get("PYTHONPATH")])])
    env.pop("PYTHONPROFILEIMPORTTIME", None)
    if cache is None:
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        env["PYTHONPYCACHEPREFIX"] = tempfile.mkdtemp(prefix="slspy-nocache-")  # empty: nothing cached is read
    else:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = cache
    code = _PROBE.format(statement=statement, heavy=HEAVY)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=7, help="fresh processes per import (default 7)")
    parser.add_argument("--no-bytecode", action="store_true", help="no cached bytecode: every run compiles")
    args = parser.parse_args(argv)
    samples: dict[str, list[dict]] = {name: [] for name in CASES}
    with tempfile.TemporaryDirectory(prefix="slspy-pycache-") as folder:
        cache = None if args.no_bytecode else folder
        if cache is not None:
            for statement in CASES.values():  # fills the bytecode cache, untimed
                run_once(statement, cache)
        for _ in range(args.runs):  # alternate, so that a slow moment of the machine hits both
            for name, statement in CASES.items():
                samples[name].append(run_once(statement, cache))
    rows = []
    for name, runs in samples.items():
        seconds = [r["seconds"] for r in runs]
        rows.append({"import": name, "median_s": statistics.median(seconds), "min_s": min(seconds),
                     "max_s": max(seconds), "modules": runs[-1]["modules"], "heavy_loaded": runs[-1]["heavy"],
                     "runs": len(seconds)})
    base, ours = rows[0]["median_s"], rows[1]["median_s"]
    summary = {"extra_s": ours - base, "budget_s": BUDGET, "within_budget": ours - base <= BUDGET}
    print(f"{'import':<22} {'median s':>9} {'min s':>7} {'max s':>7} {'modules':>8}  heavy dependencies loaded")
    for row in rows:
        print(f"{row['import']:<22} {row['median_s']:>9.3f} {row['min_s']:>7.3f} {row['max_s']:>7.3f} "
              f"{row['modules']:>8}  {', '.join(row['heavy_loaded']) or '-'}")
    print(f"import slspy adds {summary['extra_s']:.3f} s (budget {BUDGET} s): "
          f"{'within' if summary['within_budget'] else 'OVER'}")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    report = {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
              "load_average_1min": load, "bytecode": "none" if args.no_bytecode else "cached", "rows": rows,
              **summary}
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "import_time.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


if __name__ == "__main__":
    main()
