"""The ``slspy`` command.

``slspy demo --out DIR`` reproduces the paper's example: the 10-node chain hit by
the impulse ``w[0] = 10`` at its centre node, simulated under each demo case's
controller; it writes one heat-map PNG per case and a ``summary.json`` /
``summary.md`` with the cost ``sum_t ||z[t]||^2`` and the peaks of ``|x|`` and ``|u|``.

The demo is a list of :class:`DemoCase` built by :func:`demo_cases`; adding a
case (an SLS or IOP design, say) is one more ``DemoCase(...)`` in that list.
This module is the command line, so it writes to stdout; the library never does.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence

import numpy as np

from slspy._io import atomic_write
from slspy.demo_paper import DemoCase, paper_cases, paper_markdown, paper_table
from slspy.exceptions import OutputPathError, SLSpyError
from slspy.noise.models import ImpulseNoise
from slspy.simulation.result import SimulationResult
from slspy.simulation.simulator import Simulator
from slspy.synthesis.base import SynthesisAlgorithm
from slspy.synthesis.classical import LQR
from slspy.systems.generators import chain

__all__ = ["main", "DemoCase", "demo_cases", "run_case", "run_demo"]

DEFAULT_OUT = "slspy-output"
DEFAULT_HORIZON = 30


def demo_cases() -> list[DemoCase]:
    """The paper's cases: the chain (spectral radius 0.5), impulse 10 at node 5 (zero-based).

    Append to this list to add a case; every case gets its own heat map and
    summary row.
    """
    system = chain()
    impulse = ImpulseNoise(n_w=system.n_disturbances, index=5, magnitude=10.0)
    from slspy.sls import H2, SLS, Locality

    return [
        DemoCase(name="lqr", system=system, controller=LQR(), noise=impulse, signals=("x", "u")),
        DemoCase(name="sls_centralized", system=system, controller=SLS(horizon=20) + H2(), noise=impulse,
                 signals=("x", "u")),
        DemoCase(name="sls_localized", system=system,
                 controller=SLS(horizon=20) + H2() + Locality(d=3, comm_speed=2, act_delay=1), noise=impulse,
                 signals=("x", "u")),
        *paper_cases(),  # the paper's Section V: setup, IOP, LQG without and with measurement noise
    ]


def run_case(case: DemoCase, *, horizon: int) -> SimulationResult:
    """Synthesize (if needed) and simulate one case."""
    controller = case.controller
    if isinstance(controller, SynthesisAlgorithm):
        controller = controller.synthesize(case.system)
    return Simulator(system=case.system, controller=controller, noise=case.noise, horizon=horizon).run()


def _summary_row(case: DemoCase, result: SimulationResult, image: str) -> dict:
    def peak(a: np.ndarray) -> float:
        return float(np.max(np.abs(a))) if a.size else 0.0

    return {
        "name": case.name,
        "controller": type(case.controller).__name__ if case.controller is not None else "open loop",
        "cost": result.cost(),
        "peak_abs_x": peak(result.x),
        "peak_abs_u": peak(result.u),
        "heatmap": image,
    }


def _write_text(path: str, text: str) -> None:
    atomic_write(path, lambda handle: handle.write(text), binary=False)


def _markdown(rows: list[dict], horizon: int) -> str:
    lines = [
        "# slspy demo",
        "",
        f"Chain of 10 nodes, impulse w[0] = 10 at node 5 (zero-based), horizon {horizon}.",
        "",
        "| case | controller | cost (sum over t of squared norm of z) | peak abs(x) | peak abs(u) | heat map |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['name']} | {r['controller']} | {r['cost']:.10g} | {r['peak_abs_x']:.10g} | "
            f"{r['peak_abs_u']:.10g} | {r['heatmap']} |"
        )
    return "\n".join(lines) + "\n"


def _check_out_folder(out: str) -> None:
    """:class:`~slspy.OutputPathError` unless ``out`` names a folder that exists or can be created."""
    if not out.strip():
        raise OutputPathError("the output folder is empty; give a folder name such as --out slspy-output.")
    if os.path.exists(out) and not os.path.isdir(out):
        raise OutputPathError(f"cannot write into {out!r}: it is a file, not a folder; choose another --out.")
    parent = os.path.abspath(out)
    while not os.path.exists(parent):  # the deepest existing ancestor must be a writable folder
        parent = os.path.dirname(parent)
    if not os.path.isdir(parent):
        raise OutputPathError(f"cannot create the folder {out!r}: {parent!r} is a file; choose another --out.")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"cannot write into {out!r}: {parent!r} is not writable; choose another --out.")


def run_demo(out: str | os.PathLike, *, horizon: int = DEFAULT_HORIZON, cases: list[DemoCase] | None = None) -> dict:
    """Run every case and write heat maps, ``summary.json`` and ``summary.md`` into ``out``.

    Everything is computed before anything is written: an error in a case
    (a horizon too large for memory, a failing synthesis) leaves no file and no
    new folder behind. ``out`` is created when missing.

    Returns the summary (the content of ``summary.json``).

    Raises
    ------
    OutputPathError
        ``out`` is empty, a file, or cannot be created or written.
    """
    from slspy.plotting import plot_heatmaps  # matplotlib only when a figure is drawn

    out = os.fspath(out)
    _check_out_folder(out)
    default = cases is None
    runs = [(case, run_case(case, horizon=horizon)) for case in (demo_cases() if default else cases)]
    paper = paper_table(horizon=horizon) if default else None
    rows = []
    try:
        os.makedirs(out, exist_ok=True)
    except OSError as exc:
        raise OutputPathError(
            f"cannot create the folder {out!r} ({exc.strerror or exc}); choose another --out."
        ) from None
    for case, result in runs:
        image = f"heatmap_{case.name}.png"
        plot_heatmaps(result, case.signals, path=os.path.join(out, image), title=case.name)
        rows.append(_summary_row(case, result, image))
    summary = {"horizon": horizon, "cases": rows}
    _write_text(os.path.join(out, "summary.json"), json.dumps(summary, indent=2) + "\n")
    _write_text(os.path.join(out, "summary.md"), _markdown(rows, horizon))
    if paper is not None:  # the paper's comparison table (IOP vs LQR, costs under both noise models)
        summary["paper"] = paper
        _write_text(os.path.join(out, "paper.json"), json.dumps(paper, indent=2) + "\n")
        _write_text(os.path.join(out, "paper.md"), paper_markdown(paper))
    return summary


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _parser() -> argparse.ArgumentParser:
    from slspy._version import __version__

    parser = argparse.ArgumentParser(
        prog="slspy",
        description=(
            f"slspy {__version__}, System Level Synthesis in Python. The command line has one command, demo, "
            "which reproduces the paper's example; everything else is the Python API (import slspy)."
        ),
        epilog="Run 'slspy demo --help' for the demo's options.",
    )

    parser.add_argument("--version", action="version", version=f"slspy {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    demo = sub.add_parser(
        "demo", help="simulate the paper's chain under each demo controller; write heat maps and a summary"
    )
    demo.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default: {DEFAULT_OUT})")
    demo.add_argument(
        "--horizon", type=_positive_int, default=DEFAULT_HORIZON, help=f"time steps (default: {DEFAULT_HORIZON})"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``slspy`` console script; returns the exit code.

    Bad arguments make argparse exit with code 2; a library error prints its
    message to stderr and returns 1.
    """
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    if args.command == "demo":
        try:
            summary = run_demo(args.out, horizon=args.horizon)
        except (SLSpyError, OSError) as exc:
            print(f"slspy demo: error: {exc}", file=sys.stderr)
            return 1
        for row in summary["cases"]:
            print(
                f"{row['name']}: cost {row['cost']:.6g}, peak |x| {row['peak_abs_x']:.6g}, "
                f"peak |u| {row['peak_abs_u']:.6g} -> {os.path.join(args.out, row['heatmap'])}"
            )
        print(f"summary: {os.path.join(args.out, 'summary.json')}")
        return 0
    parser.error(f"unknown command {args.command!r}")  # pragma: no cover - argparse rejects it first
    return 2  # pragma: no cover


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
