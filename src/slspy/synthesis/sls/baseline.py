r"""The infinite-horizon baseline of a centralized H2 problem: what the FIR horizon costs.

An FIR design with horizon ``T`` is a restriction of the infinite-horizon
problem, so its H2 cost is at least the LQR cost (state feedback) or the LQG
cost (output feedback) of the same plant and weights. On a lightly damped
plant a short horizon can cost many times that optimum without any sign in
the result. For the centralized problem ``SLS + H2()`` (the system's own
weights, no constraint besides achievability) on a small plant (at most
:data:`BASELINE_MAX_SIZE` states plus inputs or outputs, where the two
Riccati equations cost little against the FIR solve),
:meth:`SLS.postprocess <slspy.synthesis.sls.algorithm.SLS.postprocess>` puts

``result.info["baseline_cost"]``
    the infinite-horizon optimum (:class:`~slspy.LQR` / :class:`~slspy.LQG`, from
    ``scipy.linalg.solve_discrete_are``), or ``None`` when it does not apply;
``result.info["baseline_ratio"]``
    the FIR cost over it (``>= 1`` up to solver accuracy);
``result.info["horizon_hint"]``
    the horizon at which the slowest closed-loop mode of the infinite-horizon
    design has decayed to :data:`HINT_DECAY` of its size:
    :math:`T = \lceil \ln(\text{HINT\_DECAY}) / \ln \rho \rceil` with
    :math:`\rho` the spectral radius of ``A + B2 K`` (state feedback), or the
    larger of that and the estimator's ``A - J C2`` (output feedback).

When the ratio is above :attr:`SLS.horizon_gap <slspy.synthesis.sls.algorithm.SLS.horizon_gap>`
(default 1.5: the FIR design costs 50% more than the best controller), the
solve warns :class:`HorizonWarning` with the hint.
"""

from __future__ import annotations

import math
import warnings
from typing import Any

import numpy as np

from slspy.exceptions import SLSpyError, SLSpyWarning, TruncationWarning

__all__ = ["HorizonWarning", "infinite_horizon_baseline", "BASELINE_MAX_SIZE", "HINT_DECAY"]

#: the baseline is computed only when ``n_states + max(n_inputs, n_outputs)`` is at most this
BASELINE_MAX_SIZE = 150
#: the horizon hint: the slowest mode of the infinite-horizon closed loop has decayed to this fraction
HINT_DECAY = 1e-2


class HorizonWarning(TruncationWarning):
    """The FIR horizon costs much more than the infinite-horizon optimum (``result.info["baseline_ratio"]``)."""


def infinite_horizon_baseline(system: Any) -> tuple[float, float] | None:
    """``(cost, rho)``: the LQR/LQG optimum of ``system``'s own H2 weights and its slowest closed-loop mode.

    ``None`` when the plant is too large (see :data:`BASELINE_MAX_SIZE`) or a
    Riccati equation has no stabilizing solution (then no finite baseline exists).
    """
    from slspy.synthesis.classical import LQG, LQR

    n = system.n_states
    if n + max(system.n_inputs, system.n_outputs) > BASELINE_MAX_SIZE:
        return None
    d = system.dense
    A, B2 = d("A"), d("B2")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SLSpyWarning)  # a degenerate problem was reported by SLS already
            if system.state_feedback:
                result = LQR().solve(system)
                K = result.values["K"]
                rho = float(np.max(np.abs(np.linalg.eigvals(A + B2 @ K))))
            else:
                result = LQG().solve(system)
                F, L = result.values["F"], result.values["L"]
                C2, B1, D21 = d("C2"), d("B1"), d("D21")
                M = C2 @ result.values["Sigma"] @ C2.T + D21 @ D21.T
                J = A @ L + B1 @ D21.T @ np.linalg.inv(M)
                rho = float(max(np.max(np.abs(np.linalg.eigvals(A + B2 @ F))),
                                np.max(np.abs(np.linalg.eigvals(A - J @ C2)))))
    except (SLSpyError, np.linalg.LinAlgError, ValueError):
        return None
    cost = float(result.objective_value)
    if not (np.isfinite(cost) and np.isfinite(rho)):
        return None
    return cost, rho


def horizon_hint(rho: float) -> int | None:
    """The horizon at which ``rho ** T`` is :data:`HINT_DECAY` (``None`` for ``rho`` outside ``(0, 1)``)."""
    if not 0.0 < rho < 1.0:
        return None
    return int(math.ceil(math.log(HINT_DECAY) / math.log(rho)))
