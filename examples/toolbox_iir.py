"""SLS-MATLAB's localized infinite-horizon H2 (``h2_sls.m``, corrected) in slspy: the ``iir_h2`` part.

The 10-state chain of the data file's ``iir_h2_full`` (an actuator at every state) and ``iir_h2_half`` (actuators
at the odd states only) entries, Locality d = 3 (column ``j`` on the states within 2 hops of ``j`` and their
actuators). For each plant:

* ``iir``: the localized infinite-horizon H2 cost (squared norm), each column an LQR problem on its patch with
  zero leakage across the boundary (:func:`slspy.synthesis.sls.iir.localized_iir_h2`), or ``"infeasible"``;
* ``fir``: the FIR localized H2 cost (``SLS(horizon=T) + H2() + Locality(d=3)``, communication not limiting) at
  horizons 5, 10, 20, 40 (slspy horizons: ``Phi_x[T + 1] = 0``), each at least the IIR cost, or
  ``"infeasible"``.

With half the actuators the FIR problem is infeasible at every horizon: once the leakage across the boundary
is cancelled, no input direction is left in columns 0, 4 and 6, whose responses are fixed by locality alone to
a decaying mode (0.3 in column 0, -0.9 in columns 4 and 6) that never comes to rest, while the IIR problem only
needs them to decay. ``python examples/toolbox_iir.py [DIR]`` prints
the JSON object (the optional folder argument is accepted and ignored); ``--timings`` prints the seconds of
each part on stderr.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from slspy import LTISystem
from slspy.exceptions import InfeasibleError
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.sls.iir import localized_iir_h2

DATA_NAME = "toolbox_examples.json"
HORIZONS = (5, 10, 20, 40)
ENTRIES = {"full": "iir_h2_full", "half": "iir_h2_half"}


def data_path() -> Path:
    """``../shared/data`` next to the repository when it exists, else ``examples/data``."""
    here = Path(__file__).resolve().parent
    shared = here.parent.parent / "shared" / "data" / DATA_NAME
    return shared if shared.exists() else here / "data" / DATA_NAME


def load_entry(name: str) -> dict:
    with open(data_path(), encoding="utf-8") as fh:
        return json.load(fh)["examples"][name]


def plant_of(entry: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """``A, B2, Q_sqrt, R_sqrt, d`` of a data-file entry."""
    return (np.array(entry["A"], dtype=float), np.array(entry["B2"], dtype=float),
            np.array(entry["Q_sqrt"], dtype=float), np.array(entry["R_sqrt"], dtype=float),
            int(entry["locality_d"]))


def fir_cost(A, B2, Q_sqrt, R_sqrt, d: int, horizon: int) -> float | str:
    """The FIR localized H2 cost at ``horizon`` (locality only: comm speed ``n`` saturates at once)."""
    plant = LTISystem.from_plant(A, B2, Q=Q_sqrt.T @ Q_sqrt, R=R_sqrt.T @ R_sqrt)
    try:
        result = (SLS(horizon=horizon) + H2() + Locality(d=d, comm_speed=float(A.shape[0]))).solve(plant)
    except InfeasibleError:
        return "infeasible"
    return float(result.objective_value)


def run(*, timings: dict | None = None, horizons: tuple[int, ...] = HORIZONS) -> dict:
    """The ``iir_h2`` object of the toolbox examples' JSON contract.

    Parameters
    ----------
    timings : dict, optional
        Filled with the seconds of each part (``"full iir"``, ``"full fir 5"``, ...).
    horizons : tuple of int
        The FIR horizons.
    """
    times = {} if timings is None else timings
    out: dict = {}
    for key, name in ENTRIES.items():
        A, B2, Q_sqrt, R_sqrt, d = plant_of(load_entry(name))
        t0 = time.perf_counter()
        try:
            iir: float | str = localized_iir_h2(A, B2, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, d=d).cost
        except InfeasibleError:
            iir = "infeasible"
        times[f"{key} iir"] = time.perf_counter() - t0
        fir = {}
        for horizon in horizons:
            t0 = time.perf_counter()
            fir[str(horizon)] = fir_cost(A, B2, Q_sqrt, R_sqrt, d, horizon)
            times[f"{key} fir {horizon}"] = time.perf_counter() - t0
        out[key] = {"iir": iir, "fir": fir}
    return {"iir_h2": out}


if __name__ == "__main__":
    timings: dict = {}
    print(json.dumps(run(timings=timings), indent=2))
    if "--timings" in sys.argv[1:]:
        print(json.dumps({k: round(v, 2) for k, v in timings.items()}), file=sys.stderr)
