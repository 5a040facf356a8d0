"""Exact H-infinity norms against the frequency grids they replace.

``slspy.analysis.hinf_norm`` (src/slspy/analysis/norms.py) is the two-step algorithm of Boyd–Balakrishnan and
Bruinsma–Steinbuch on the discrete-time symplectic pencil, certified to ``rtol = 1e-10``; the function it
replaces evaluated ``sigma_max(C (e^{jw} I - A)^{-1} B + D)`` on 4096 equally spaced frequencies with one dense
complex solve each. ``slspy.fir.fir_hinf_norm`` is a branch and bound on an FFT grid (with the pencil test for flat
maps); it replaces an 8192-point FFT grid.

State-space problems: random stable systems of 100 and 1000 states (2 inputs, 2 outputs, a feed-through), with
three resonances of pole radius 0.9999 placed between grid frequencies, as a block-triangular part that keeps them
eigenvalues. For each: the exact norm and its time, the old grid's value (evaluated through the Schur form, which
gives the same numbers to rounding), the old grid's time, and an independent check: the grid plus 401 points across
each resonance (``refined_grid``, a lower bound the exact value must not be below). At 1000 states the dense
4096-point loop is timed on ``--sample`` frequencies and scaled to 4096 (``grid_seconds_extrapolated``: true),
unless ``--full-grid``.

FIR problems: the truncated impulse response of a radius-0.9998 resonance (20000 taps, 1 x 1) and a random
60 x 30 map with 21 taps, each against the 8192-point FFT grid.

Prints a table and writes ``benchmarks/results/hinf_norm.json``; the machine load (``os.getloadavg``) is recorded
before and after, since other jobs may share the cores.

    python benchmarks/hinf_norm.py [--sizes 100 1000] [--sample 256] [--full-grid]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np


def _rotation(radius: float, angle: float) -> np.ndarray:
    return radius * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])


_ANGLES = np.pi * np.array([300.5, 1200.5, 3000.5]) / 4095  # between the points of the 4096 grid


def _system(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    A[6:, 6:] *= 0.95 / max(abs(np.linalg.eigvals(A[6:, 6:])))
    A[:6, :6] = 0.0
    for k, angle in enumerate(_ANGLES):
        A[2 * k:2 * k + 2, 2 * k:2 * k + 2] = _rotation(0.9999, angle)
    A[6:, :6] = 0.0  # block triangular: the resonances stay eigenvalues
    B, C = rng.standard_normal((n, 2)), rng.standard_normal((2, n))
    D = 0.1 * rng.standard_normal((2, 2))
    return A, B, C, D


def _old_grid_loop(A, B, C, D, freqs) -> float:
    """The replaced implementation: one dense complex solve per frequency."""
    n = A.shape[0]
    best = 0.0
    for w in freqs:
        g = C @ np.linalg.solve(np.exp(1j * w) * np.eye(n) - A, B) + D
        best = max(best, float(np.linalg.norm(g, 2)))
    return best


def state_space_row(n: int, sample: int, full_grid: bool) -> dict:
    from slspy.analysis import _FrequencyResponse, hinf_norm

    A, B, C, D = _system(n)
    start = time.perf_counter()
    exact = hinf_norm(A, B, C, D)
    exact_seconds = time.perf_counter() - start
    freqs = np.linspace(0.0, np.pi, 4096)
    response = _FrequencyResponse(A, B, C, D)
    grid_value = float(response(freqs).max())
    # an independent lower bound: 401 points across each resonance (+-5 half-widths)
    near = np.concatenate([a + np.linspace(-5e-4, 5e-4, 401) for a in _ANGLES])
    refined = max(grid_value, float(response(near).max()))
    timed = freqs if full_grid or n <= 200 else freqs[:: max(1, 4096 // sample)]
    start = time.perf_counter()
    _old_grid_loop(A, B, C, D, timed)
    grid_seconds = (time.perf_counter() - start) * 4096 / timed.size
    return {"kind": "state space", "size": f"{n} states", "exact": exact, "exact_seconds": exact_seconds,
            "grid": grid_value, "grid_points": 4096, "grid_seconds": grid_seconds,
            "grid_seconds_extrapolated": bool(timed.size < 4096), "grid_low_by": 1.0 - grid_value / exact,
            "refined_grid": refined, "exact_over_refined": exact / refined - 1.0}


def fir_row(name: str, g: np.ndarray) -> dict:
    from slspy.fir import fir_hinf_norm

    start = time.perf_counter()
    exact = fir_hinf_norm(g)
    exact_seconds = time.perf_counter() - start
    start = time.perf_counter()
    spectrum = np.fft.rfft(g, n=max(2 * 8192, g.shape[0]), axis=0)  # the replaced implementation
    grid_value = float(np.max(np.linalg.svd(spectrum, compute_uv=False)))
    grid_seconds = time.perf_counter() - start
    return {"kind": "FIR", "size": name, "exact": exact, "exact_seconds": exact_seconds, "grid": grid_value,
            "grid_points": 8193, "grid_seconds": grid_seconds, "grid_seconds_extrapolated": False,
            "grid_low_by": 1.0 - grid_value / exact}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 1000])
    parser.add_argument("--sample", type=int, default=256, help="frequencies timed for the old grid above 200 states")
    parser.add_argument("--full-grid", action="store_true", help="time all 4096 old-grid frequencies at every size")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "hinf_norm.json"))
    args = parser.parse_args()
    meta = {"python": platform.python_version(), "numpy": np.__version__, "machine": platform.machine(),
            "cpus": os.cpu_count(), "load_before": os.getloadavg(), "rtol": 1e-10,
            "threads": os.environ.get("OMP_NUM_THREADS", "unset")}
    rows = [state_space_row(n, args.sample, args.full_grid) for n in args.sizes]
    k = np.arange(20000)
    narrow = (0.9998**k * np.sin(np.pi * 1000.5 / 8192 * (k + 1)))[:, None, None]
    rows.append(fir_row("20000 taps, 1 x 1, resonance 0.9998", narrow))
    rows.append(fir_row("21 taps, 60 x 30, random", np.random.default_rng(1).standard_normal((21, 60, 30))))
    meta["load_after"] = os.getloadavg()
    header = f"{'kind':<12}{'size':<38}{'exact':>14}{'s':>9}{'grid':>14}{'s':>9}{'grid low by':>13}"
    print(header)
    print("-" * len(header))
    for r in rows:
        mark = "*" if r["grid_seconds_extrapolated"] else " "
        print(f"{r['kind']:<12}{r['size']:<38}{r['exact']:>14.8g}{r['exact_seconds']:>9.2f}{r['grid']:>14.8g}"
              f"{r['grid_seconds']:>8.2f}{mark}{r['grid_low_by']:>13.2%}")
    print("* timed on a sample of the frequencies and scaled to the full grid")
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump({"meta": meta, "rows": rows}, fh, indent=1)


if __name__ == "__main__":
    main()
