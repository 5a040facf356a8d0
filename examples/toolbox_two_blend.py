"""SLS-MATLAB's ``two_blend_example.m`` in slspy: the ``two_blend`` part of the toolbox examples.

The plant is the data file's ``two_blend`` entry (a 10-state doubly stochastic chain, one actuator per state,
``z = [x; u]``, ``w`` in every state); the toolbox's ``T_ = 20`` is horizon 19 with ``R{20} = 0``; locality
d = 3 and no communication-speed constraint (the toolbox's default speed ``Nx + 1``).

* ``localized_h2``: the plain localized H2 design (the toolbox's "standard SLS" controller).
* ``blend_objective``: the joint two-blend synthesis (``eta = (0.9, 1)``, noise std 0.1, ``x_max = 1.01``, no
  input limit): the Frobenius norm ``|| [G1 G2] (Sigma^(1/2) kron I) ||_F``, not squared, as the toolbox's.
* ``largest_state``: ``max |x|`` when the blended controller (no anti-windup: the toolbox's ``tau_ = -2``, no
  input saturation) runs against the example's disturbance sequence in state 5 (1-based) for 25 samples.

``python examples/toolbox_two_blend.py [folder]`` prints the JSON object (the folder is accepted and ignored);
the seconds of each part go to stderr.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from slspy import LTISystem
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.sls.two_blend import two_blend_sls
from slspy.synthesis.sls.two_blend_simulation import simulate_two_blend

DATA_NAME = "toolbox_examples.json"
ETA = (0.9, 1.0)  # satParams.eta_
NOISE_STD = 0.1  # satParams.noiseStd_
X_MAX = 1.01  # satParams.xMax_ (uMax_ = Inf)


def data_path() -> Path:
    """``../shared/data`` next to the repository when it exists, else ``examples/data``."""
    here = Path(__file__).resolve().parent
    shared = here.parent.parent / "shared" / "data" / DATA_NAME
    return shared if shared.exists() else here / "data" / DATA_NAME


def load_entry() -> dict:
    with open(data_path(), encoding="utf-8") as fh:
        return json.load(fh)["examples"]["two_blend"]


def run(*, timings: dict | None = None) -> dict:
    """``{"two_blend": {"localized_h2", "blend_objective", "largest_state"}}`` of the JSON contract.

    Parameters
    ----------
    timings : dict, optional
        Filled with the seconds of each part.
    """
    times = {} if timings is None else timings
    d = load_entry()
    A, B2 = np.array(d["A"]), np.array(d["B2"])
    plant = LTISystem.from_plant(A, B2)
    n = plant.n_states
    horizon = int(d["horizon_fir"])
    locality = Locality(d=int(d["locality_d"]), comm_speed=float(n + 1))  # "locality only": the toolbox's default
    out: dict = {}

    t0 = time.perf_counter()
    out["localized_h2"] = float((SLS(horizon=horizon) + H2() + locality).solve(plant).objective_value)
    times["localized_h2"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    blend = two_blend_sls(plant, horizon=horizon, eta=ETA, noise_std=NOISE_STD, x_max=X_MAX, locality=locality)
    out["blend_objective"] = float(blend.objective_value)
    times["blend_objective"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    steps = int(d["sim_steps"])
    w = np.zeros((steps - 1, n))  # the toolbox's tSim_ samples are x(1..tSim_): tSim_ - 1 steps from x = 0
    w[:, int(d["disturbance_state"]) - 1] = np.asarray(d["disturbance_sequence"], dtype=float)[: steps - 1]
    out["largest_state"] = simulate_two_blend(plant, blend, w, anti_windup_steps=0).largest_state
    times["largest_state"] = time.perf_counter() - t0
    return {"two_blend": out}


if __name__ == "__main__":
    seconds: dict = {}
    print(json.dumps(run(timings=seconds), indent=1))
    print("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in seconds.items()), file=sys.stderr)
