"""The SLS-MATLAB toolbox's synthesis examples in slspy, as one JSON object (issue 21's contract).

Each part lives in its own script and is run here in turn:

* ``refinement`` — ``examples/toolbox_refinement.py`` (``ctrller_refinement_example.m``): implemented
  closed-loop statistics and two-step controller refinement;
* ``robust_dphi`` and ``rfd`` — ``examples/toolbox_dphi_rfd.py`` (``d_phi_iteration_example.m``,
  ``state_fdbk_rfd_example.m``): the D-Phi iteration and RFD actuator selection;
* ``two_blend`` — ``examples/toolbox_two_blend.py`` (``two_blend_example.m``): two controllers designed jointly
  and blended with saturation;
* ``iir_h2`` — ``examples/toolbox_iir.py`` (``h2_sls.m``, corrected): the localized infinite-horizon H2, column by
  column, against the FIR localized H2 at growing horizons;
* ``hinf_local_50`` — ``examples/toolbox_hinf.py``: a certified bracket on the localized H-infinity optimum of the
  50-state chain (a minute).

The plants come from ``toolbox_examples.json`` (``../shared/data`` beside the repository when it exists, else
the copy in ``examples/data``).

Usage::

    python examples/toolbox_examples.py --json      # the JSON object on stdout, seconds per part on stderr
    python examples/toolbox_examples.py DIR         # the same, and DIR/toolbox_examples.json
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PARTS = ("toolbox_refinement", "toolbox_dphi_rfd", "toolbox_two_blend", "toolbox_iir", "toolbox_hinf")


def _module(name: str):
    spec = importlib.util.spec_from_file_location(name, HERE / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run() -> tuple[dict, dict]:
    """The JSON object and the seconds of each part."""
    report: dict = {}
    seconds: dict = {}
    for name in PARTS:
        start = time.perf_counter()
        out = _module(name).run()
        seconds[name] = time.perf_counter() - start
        if name == "toolbox_refinement":
            report["refinement"] = out
        else:
            report.update(out)
    return report, seconds


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", nargs="?", type=Path, help="a folder to write toolbox_examples.json into")
    parser.add_argument("--json", action="store_true", help="print the JSON object (the default output)")
    args = parser.parse_args(argv)
    if args.out is not None and not args.out.is_dir():
        parser.error(f"{args.out} is not a folder")
    report, seconds = run()
    text = json.dumps(report, indent=1)
    print(text)
    if args.out is not None:
        (args.out / "toolbox_examples.json").write_text(text + "\n", encoding="utf-8")
    for name, value in seconds.items():
        print(f"{name}: {value:.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
