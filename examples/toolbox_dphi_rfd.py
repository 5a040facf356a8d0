"""SLS-MATLAB's D-Phi iteration and RFD actuator-selection examples, reproduced with slspy.

Plants and settings: the ``robust_dphi`` and ``rfd`` entries of ``toolbox_examples.json``
(``../shared/data`` next to the repository when it exists, else ``examples/data/``).

* ``robust_dphi`` (``d_phi_iteration_example.m``, Algorithm 1): the LQR cost ``trace(P)`` of the DARE with
  ``Q = Q_sqrt' Q_sqrt``, ``R = R_sqrt' R_sqrt``; for each norm ``nu``, ``l1``, ``linf`` the LQR closed loop's own
  bound (its maps over 1000 taps, the minimizing D) and the iteration's ``[nominal_cost, bound]`` per iteration,
  with ``Hx = I``, ``Hu = B2`` (per-node self uncertainty, as the toolbox's example).
* ``rfd`` (``state_fdbk_rfd_example.m``): the plain H2 design (``z = [x; u]``, ``w`` in every state), then for each
  weight the actuators kept (1-based) and the re-solved H2 with only those (or ``"infeasible"``).

Usage: ``python examples/toolbox_dphi_rfd.py [output folder]`` prints the JSON object (and writes
``toolbox_dphi_rfd.json`` into the folder when one is given); the seconds of each part go to stderr.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import scipy.linalg

import slspy
from slspy.synthesis.sls import Locality
from slspy.synthesis.sls.rfd import rfd_actuator_selection
from slspy.synthesis.sls.robust_dphi import ROBUSTNESS_NORMS, d_step, dphi_iteration, robustness_matrix

_HERE = Path(__file__).resolve().parent
DATA_CANDIDATES = (_HERE.parent / ".." / "shared" / "data" / "toolbox_examples.json",
                   _HERE / "data" / "toolbox_examples.json")

#: Taps of the LQR closed loop summed into its robustness matrix (the toolbox's MAX_HORIZON).
LQR_TAPS = 1000


def load_examples() -> dict:
    """The ``examples`` of the first data file that exists."""
    for path in DATA_CANDIDATES:
        if path.is_file():
            with open(path, encoding="utf-8") as fh:
                return json.load(fh)["examples"]
    raise slspy.exceptions.MissingDataFileError(
        f"toolbox_examples.json not found; looked in {[str(p) for p in DATA_CANDIDATES]}. Put the shared data file "
        "in one of them."
    )


def lqr_maps(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, taps: int = LQR_TAPS):
    """``P`` of the DARE and the LQR closed loop's maps ``Phi_x[k] = (A + B K)^k``, ``Phi_u[k] = K Phi_x[k]``."""
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = -np.linalg.solve(B.T @ P @ B + R, B.T @ P @ A)
    phi_x = np.empty((taps + 1, *A.shape))
    phi_x[0] = np.eye(A.shape[0])
    for k in range(taps):
        phi_x[k + 1] = (A + B @ K) @ phi_x[k]
    return P, phi_x, K @ phi_x


def robust_dphi(example: dict) -> dict:
    A, B = np.array(example["A"]), np.array(example["B2"])
    Q_sqrt, R_sqrt = np.array(example["Q_sqrt"]), np.array(example["R_sqrt"])
    plant = slspy.LTISystem(A=A, B2=B)
    P, phi_x, phi_u = lqr_maps(A, B, Q_sqrt.T @ Q_sqrt, R_sqrt.T @ R_sqrt)
    M_lqr = robustness_matrix(phi_x, phi_u, Hu=B)
    out: dict = {"cost_lqr": float(np.trace(P))}
    for norm in example.get("norms", ROBUSTNESS_NORMS):
        result = dphi_iteration(plant, horizon=example["horizon"], norm=norm, locality_d=example["locality_d"],
                                Hu=B, Q_sqrt=Q_sqrt, R_sqrt=R_sqrt, beta_step=example["beta_step"])
        out[norm] = {"lqr_bound": d_step(M_lqr, norm=norm)[1], "trace": result.trace}
    return out


def rfd(example: dict) -> dict:
    A, B = np.array(example["A"]), np.array(example["B2"])
    n, m = B.shape
    plant = slspy.LTISystem(A=A, B2=B, B1=np.eye(n), C1=np.vstack([np.eye(n), np.zeros((m, n))]),
                            D12=np.vstack([np.zeros((n, m)), np.eye(m)]))
    locality = Locality(d=example["locality_d"], comm_speed=example["comm_speed"], act_delay=example["act_delay"])
    result = rfd_actuator_selection(plant, horizon=example["horizon_fir"], weights=example["lambdas"],
                                    constraints=[locality])
    return {
        "no_rfd_h2": "infeasible" if result.h2_full is None else result.h2_full,
        "sweep": [{"lambda": s.weight, "kept": s.kept_one_based,
                   "h2_after": "infeasible" if s.h2_after is None else s.h2_after} for s in result.steps],
    }


def run(timings: dict | None = None) -> dict:
    """``{"robust_dphi": ..., "rfd": ...}`` as in the toolbox-parity JSON contract; ``timings`` gets the seconds."""
    examples = load_examples()
    out = {}
    for key, part in (("robust_dphi", robust_dphi), ("rfd", rfd)):
        start = time.perf_counter()
        out[key] = part(examples[key])
        if timings is not None:
            timings[key] = time.perf_counter() - start
    return out


if __name__ == "__main__":
    seconds: dict = {}
    report = run(seconds)
    text = json.dumps(report, indent=1)
    print(text)
    if len(sys.argv) > 1:
        Path(sys.argv[1], "toolbox_dphi_rfd.json").write_text(text + "\n", encoding="utf-8")
    print("seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in seconds.items()), file=sys.stderr)
