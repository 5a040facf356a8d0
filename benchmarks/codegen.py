"""C code generation: generated code size, compile time, and the C step time against the Python step.

Cases (each designed here, then written with ``slspy.codegen.to_c``):

* a 100-state chain, centralized SLS state feedback (``SLS(horizon=20) + H2()``): dense maps;
* a 10^4-state chain, localized SLS state feedback (``+ Locality(d=3, comm_speed=2, act_delay=1)``,
  ``T = 20``): sparse maps, emitted in CSR form;
* a 1000-state chain, localized SLS output feedback (``y = x + 0.5 v``, ``Locality(d=4, comm_speed=2)``,
  ``T = 8``): sparse maps.

Measured: the size of the generated ``.h`` + ``.c`` and of the object file, the time of ``to_c`` and of
``cc -O2 -std=c99 -c`` (wall clock, one run: the machine has 2 shared cores), and the time per sample of

* ``<name>_step`` in C: a C timing loop (``clock_gettime(CLOCK_MONOTONIC)``) compiled with the generated
  file, over a recording of closed-loop measurements (a Python simulation of the plant with Gaussian
  noise), the controller reset at the start of each pass; no Python or ctypes in the loop;
* the Python controller's step (``u = output(y)``, then ``update(y, u)``, as ``slspy.Simulator`` calls
  it) over the same recording, timed with ``time.perf_counter``.

The best of 3 timing runs is kept. Usage::

    python benchmarks/codegen.py            # all cases (about 2 minutes on 2 cores)
    python benchmarks/codegen.py --quick    # the 100-state and 1000-state cases only

Writes ``benchmarks/results/codegen.json`` (not with ``--quick``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

import slspy  # noqa: E402
from slspy.codegen import to_c  # noqa: E402
from slspy.sls import H2, SLS, Locality  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "codegen.json"
RECORDING = 200  # closed-loop samples replayed by both timing loops

HARNESS = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "ctrl.h"

/* usage: bench recording.bin samples passes; prints seconds per ctrl_step and a checksum */
int main(int argc, char **argv)
{
    static double y[%(samples)d][ctrl_N_Y > 0 ? ctrl_N_Y : 1], u[ctrl_N_U > 0 ? ctrl_N_U : 1];
    struct timespec t0, t1;
    double checksum = 0.0, seconds;
    long samples, passes, p, t;
    int i;
    FILE *f;
    if (argc != 4) return 2;
    samples = atol(argv[2]);
    passes = atol(argv[3]);
    f = fopen(argv[1], "rb");
    if (!f || fread(y, sizeof(double), (size_t)(samples * ctrl_N_Y), f) != (size_t)(samples * ctrl_N_Y)) return 3;
    fclose(f);
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (p = 0; p < passes; ++p) {
        ctrl_reset();
        for (t = 0; t < samples; ++t) {
            ctrl_step(y[t], u);
            checksum += u[0];
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    seconds = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
    for (i = 0; i < ctrl_N_U; ++i) checksum += 0.0 * u[i];
    printf("%%.9e %%.17g\n", seconds / (double)(samples * passes), checksum);
    return 0;
}
"""


def output_feedback_chain(n: int) -> slspy.LTISystem:
    base = slspy.systems.chain(n, sparse=True)
    return slspy.LTISystem(
        A=sp.csr_array(base.A), B2=sp.csr_array(base.B2), C2=sp.eye_array(n).tocsr(),
        B1=sp.hstack([sp.eye_array(n), sp.csr_array((n, n))]).tocsr(),
        D21=sp.hstack([sp.csr_array((n, n)), 0.5 * sp.eye_array(n)]).tocsr(),
        C1=sp.vstack([sp.eye_array(n), sp.csr_array((n, n))]).tocsr(),
        D12=sp.vstack([sp.csr_array((n, n)), sp.eye_array(n)]).tocsr(), state_feedback=False,
    )


def design(case: str):
    if case == "dense-100":
        system = slspy.systems.chain(100)
        algorithm = SLS(horizon=20) + H2()
    elif case == "localized-10000":
        system = slspy.systems.chain(10_000, sparse=True)
        algorithm = SLS(horizon=20) + H2() + Locality(d=3, comm_speed=2, act_delay=1)
    elif case == "localized-of-1000":
        system = output_feedback_chain(1000)
        algorithm = SLS(horizon=8) + H2() + Locality(d=4, comm_speed=2)
    else:
        raise ValueError(case)
    start = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        controller = algorithm.synthesize(system)
    return system, controller, time.perf_counter() - start


def python_step_seconds(controller, ys: np.ndarray, repeats: int = 3) -> float:
    best = np.inf
    for _ in range(repeats):
        controller.reset()
        start = time.perf_counter()
        for y in ys:
            controller.update(y, controller.output(y))
        best = min(best, (time.perf_counter() - start) / len(ys))
    return best


def run_case(case: str, cc: str) -> dict:
    system, controller, synthesis_s = design(case)
    noise = slspy.noise.GaussianNoise(system.n_disturbances, rng=0)
    ys = slspy.Simulator(system=system, controller=controller, noise=noise, horizon=RECORDING).run().y
    ys = np.ascontiguousarray(ys, dtype=np.float64)
    row = {"case": case, "controller": repr(controller), "synthesis_s": synthesis_s}
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        h_path, c_path = to_c(controller, name="ctrl", directory=folder)
        row["to_c_s"] = time.perf_counter() - start
        row["source_bytes"] = os.path.getsize(h_path) + os.path.getsize(c_path)
        obj = os.path.join(folder, "ctrl.o")
        start = time.perf_counter()
        subprocess.run([cc, "-O2", "-std=c99", "-c", c_path, "-o", obj], check=True)
        row["compile_s"] = time.perf_counter() - start
        row["object_bytes"] = os.path.getsize(obj)
        harness = os.path.join(folder, "bench.c")
        Path(harness).write_text(HARNESS % {"samples": RECORDING})
        exe = os.path.join(folder, "bench")
        subprocess.run([cc, "-O2", "-std=c99", "-I", folder, harness, obj, "-o", exe], check=True)
        recording = os.path.join(folder, "y.bin")
        ys.tofile(recording)
        passes = max(1, int(2e8 / max(1, row["object_bytes"])))  # about 1 s of work in the timing loop
        passes = min(passes, 2000)
        best, checksum = np.inf, None
        for _ in range(3):
            out = subprocess.run([exe, recording, str(RECORDING), str(passes)], check=True, capture_output=True,
                                 text=True).stdout.split()
            best, checksum = min(best, float(out[0])), float(out[1])
        row["c_step_s"] = best
        row["c_passes"] = passes
    # the C checksum (sum of u[0] over the passes) is the Python one: a sanity check of the timed code
    controller.reset()
    u0 = [controller.output(y)[0] for y in _stepped(controller, ys)]
    row["checksum_relative_error"] = abs(checksum - passes * sum(u0)) / max(abs(passes * sum(u0)), 1e-300)
    row["python_step_s"] = python_step_seconds(controller, ys)
    row["speedup"] = row["python_step_s"] / row["c_step_s"]
    return row


def _stepped(controller, ys):
    """Yield each y after the controller has been stepped through the previous ones (output, then update)."""
    for y in ys:
        yield y
        controller.update(y, controller.output(y))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the 100-state and 1000-state cases only")
    args = parser.parse_args()
    cc = shutil.which("cc")
    if cc is None:
        sys.exit("no C compiler (`cc`) on the PATH")
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    meta = {"machine": platform.platform(), "python": platform.python_version(), "compiler": version, "cpus": 2,
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "c_timing": "C loop over ctrl_step with clock_gettime, best of 3 runs; no ctypes in the loop",
            "python_timing": "controller.output(y) then controller.update(y, u), perf_counter, best of 3"}
    cases = ["dense-100", "localized-of-1000"] + ([] if args.quick else ["localized-10000"])
    rows = []
    print(f"{'case':<20} {'source':>10} {'object':>10} {'to_c':>7} {'cc -O2':>8} {'C step':>10} "
          f"{'Python step':>12} {'speedup':>8}")
    for case in cases:
        row = run_case(case, cc)
        rows.append(row)
        print(f"{case:<20} {row['source_bytes'] / 1e6:8.2f}MB {row['object_bytes'] / 1e6:8.2f}MB "
              f"{row['to_c_s']:6.2f}s {row['compile_s']:7.2f}s {row['c_step_s'] * 1e6:8.2f}us "
              f"{row['python_step_s'] * 1e6:10.2f}us {row['speedup']:7.1f}x", flush=True)
        if not args.quick:
            RESULTS.parent.mkdir(parents=True, exist_ok=True)
            RESULTS.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    if not args.quick:
        print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
