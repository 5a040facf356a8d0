"""The toolbox's localized H-infinity design on the paper's 50-state chain: the ``hinf_local_50`` part.

SLS-MATLAB solves localized H-infinity state feedback (``state_fdbk_sls.m`` with ``sls_obj = 'HInf'``) by handing
the whole FIR problem to CVX. In slspy the exact paths refuse this size (the Toeplitz dual has 24 400 parameters),
so :func:`slspy.synthesis.sls.hinf.bracket.hinf_bracket` returns a certified bracket instead: a localized
controller with its exact H-infinity norm (``upper``) and a lower bound on the optimum from a column-separable
dual (``lower``), stopping at a relative gap of 1e-3 or at the time limit, whichever comes first (``status`` says
which). On the 50-state chain it reaches ``status = "bracketed"``, about ``[1.1710, 1.1720]`` (gap below 1e-3)
(``benchmarks/hinf_bracket.py`` records the time and the machine load).

The plant is ``slspy.systems.chain(n=50)`` (B1 = B2 = I, C1 = [I; 0], D12 = [0; I]) with Locality d = 3, comm
speed 2, actuation delay 1, horizon 20. ``python examples/toolbox_hinf.py [FOLDER]`` prints the JSON object (the
optional folder argument is accepted and ignored); ``--time-limit S`` changes the limit (default 60 s).
"""

from __future__ import annotations

import json
import sys
import time

import slspy
from slspy.synthesis.sls import Locality
from slspy.synthesis.sls.hinf.bracket import hinf_bracket

N_STATES, HORIZON, GAP = 50, 20, 1e-3
LOCALITY = dict(d=3, comm_speed=2, act_delay=1)


def run(*, time_limit: float = 60.0, n_states: int = N_STATES, horizon: int = HORIZON) -> dict:
    """The ``hinf_local_50`` object of the toolbox examples' JSON contract.

    Parameters
    ----------
    time_limit : float, default 60
        Seconds after which the bracket stops (after the iteration under way) if the gap is not reached.
    n_states, horizon : int
        The chain's size and the FIR horizon (smaller values for a quick look).
    """
    start = time.perf_counter()
    b = hinf_bracket(slspy.systems.chain(n=n_states), horizon=horizon, locality=Locality(**LOCALITY), gap=GAP,
                     time_limit=time_limit)
    return {"hinf_local_50": {"upper": b.upper, "lower": b.lower, "seconds": time.perf_counter() - start,
                              "status": b.status, "gap": b.gap, "iterations": b.iterations,
                              "history": [list(h) for h in b.history]}}


def main(argv: list[str]) -> int:
    limit = 60.0
    if "--time-limit" in argv:
        limit = float(argv[argv.index("--time-limit") + 1])
    print(json.dumps(run(time_limit=limit), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
