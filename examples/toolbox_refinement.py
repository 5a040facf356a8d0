"""SLS-MATLAB's ``ctrller_refinement_example.m`` in slspy: the ``refinement`` part of the toolbox examples.

A 10-state doubly stochastic chain with 3 actuators (the data file's ``refinement`` entry). Five designs are
compared through the statistics of their *implementation* (the maps used as the controller):

* centralized H2 (toolbox ``T_ = 20``, i.e. horizon 19 with ``R{20} = 0``);
* localized H2 (Locality d = 3, comm speed 1): infeasible with the exact FIR equations;
* virtually localized H2 (approximate achievability, penalty 1e3; in approximate mode the toolbox's ``T_`` is
  the horizon, its last tap is free);
* two-step refinement of the centralized design with controller horizon Tc = 20 and Tc = 2.

For each: the simulated H2 cost over 200 steps relative to the LQR cost ``trace(P)``, the internal stability
radius and the l1 norm of the controller maps. ``python examples/toolbox_refinement.py`` prints the JSON
object; ``--timings`` also prints the seconds of each part on stderr.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg as la

from slspy import LTISystem
from slspy.exceptions import InfeasibleError
from slspy.sls import H2, SLS, ApproximateAchievability, Locality
from slspy.synthesis.sls.implementation import implementation_statistics
from slspy.synthesis.sls.refinement import refine_controller

DATA_NAME = "toolbox_examples.json"
STEPS = 200  # the toolbox's tTotal


def data_path() -> Path:
    """``../shared/data`` next to the repository when it exists, else ``examples/data``."""
    here = Path(__file__).resolve().parent
    shared = here.parent.parent / "shared" / "data" / DATA_NAME
    return shared if shared.exists() else here / "data" / DATA_NAME


def load_entry() -> dict:
    with open(data_path(), encoding="utf-8") as fh:
        return json.load(fh)["examples"]["refinement"]


def _stats(plant: LTISystem, phi_x, phi_u, lqr_cost: float) -> dict:
    s = implementation_statistics(plant, phi_x, phi_u, steps=STEPS)
    return {"cost_ratio": s.h2_cost / lqr_cost, "stability_radius": s.stability_radius, "l1": s.l1_norm}


def run(*, timings: dict | None = None) -> dict:
    """The ``refinement`` object of the toolbox examples' JSON contract.

    Parameters
    ----------
    timings : dict, optional
        Filled with the seconds of each part (design plus its statistics).
    """
    times = {} if timings is None else timings
    d = load_entry()
    A, B2 = np.array(d["A"]), np.array(d["B2"])
    Q, R = np.array(d["Q_sqrt"]) @ np.array(d["Q_sqrt"]), np.array(d["R_sqrt"]) @ np.array(d["R_sqrt"])
    plant = LTISystem.from_plant(A, B2, Q=Q, R=R)
    horizon, toolbox_T = int(d["horizon_fir"]), int(d["toolbox_T"])
    locality = Locality(d=int(d["locality_d"]), comm_speed=float(d["comm_speed"]), act_delay=float(d["act_delay"]))
    out: dict = {}

    t0 = time.perf_counter()
    lqr_cost = float(np.trace(la.solve_discrete_are(A, B2, Q, R)))
    out["lqr_cost"] = lqr_cost
    central = (SLS(horizon=horizon) + H2()).solve(plant)
    out["centralized_h2"] = float(central.objective_value)
    out["centralized"] = _stats(plant, central.phi_x, central.phi_u, lqr_cost)
    times["centralized"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    try:
        localized = (SLS(horizon=horizon) + H2() + locality).solve(plant)
        out["localized"] = float(localized.objective_value)
    except InfeasibleError:
        out["localized"] = "infeasible"
    times["localized"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    virtual = (SLS(horizon=toolbox_T) + H2() + locality
               + ApproximateAchievability(penalty=float(d["approx_stab_coeff"]), norm="l1")).solve(plant)
    out["virtual"] = _stats(plant, virtual.phi_x, virtual.phi_u, lqr_cost)
    times["virtual"] = time.perf_counter() - t0

    for tc in d["two_step_Tc"]:
        t0 = time.perf_counter()
        refined = refine_controller(plant, central.phi_x, central.phi_u, horizon=int(tc), locality=locality,
                                    l1_weight=1.0, stability_weight=1.0, equation_weight=1.0)
        out[f"two_step_T{int(tc)}"] = _stats(plant, refined.phi_x, refined.phi_u, lqr_cost)
        times[f"two_step_T{int(tc)}"] = time.perf_counter() - t0
    return out


if __name__ == "__main__":
    timings: dict = {}
    print(json.dumps(run(timings=timings), indent=2))
    if "--timings" in sys.argv[1:]:
        print(json.dumps({k: round(v, 2) for k, v in timings.items()}), file=sys.stderr)
