"""The paper's Fig. 3 as running code: theirAlgorithm inherits from SLS and adds one module.

One system instance (the paper's chain) goes to two algorithms: the original
``SLS + H2`` and ``TheirAlgorithm``, which adds an extra constraint -- every
entry of the control response ``Phi_u`` bounded by ``bound`` -- through SLS's
documented hook ``default_modules``. Both return the same controller class
(``SLSStateFeedbackController``), fed with different maps, and the two closed
loops are compared in the same simulator.

Run: ``python examples/customization.py``
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np

import slspy
from slspy.noise.models import ImpulseNoise
from slspy.synthesis.sls import H2, SLS, SLSConstraint


class BoundedControl(SLSConstraint):
    """An extra constraint module: ``|Phi_u[tau][i, j]| <= bound`` for every entry."""

    def __init__(self, bound: float) -> None:
        self.bound = float(bound)

    def constraints(self, phi):
        vec_phi_u = phi.expression(phi["u"].selector())  # vec(Phi_u) as one cvxpy expression
        return [cp.abs(vec_phi_u) <= self.bound]


class TheirAlgorithm(SLS):
    """myAlgorithm (SLS) with one more module added to every problem it solves."""

    def __init__(self, *, horizon: int, bound: float) -> None:
        super().__init__(horizon=horizon)
        self.bound = bound

    def default_modules(self, system):
        return [*super().default_modules(system), BoundedControl(self.bound)]


def main() -> dict:
    system = slspy.systems.chain()  # one system instance for both algorithms
    original = SLS(horizon=20) + H2()
    theirs = TheirAlgorithm(horizon=20, bound=0.1) + H2()
    noise = ImpulseNoise(n_w=system.n_disturbances, index=5, magnitude=10.0)
    report = {}
    for name, algorithm in (("original", original), ("theirs", theirs)):
        result = algorithm.solve(system)
        run = slspy.Simulator(system=system, controller=result.controller, noise=noise, horizon=30).run()
        report[name] = {
            "controller": type(result.controller).__name__,
            "h2_value": result.objective_value,
            "max_abs_phi_u": float(np.abs(result.maps["u"]).max()),
            "cost": run.cost(),
        }
    return report


if __name__ == "__main__":
    for name, row in main().items():
        print(f"{name:9s} {row['controller']}: H2 {row['h2_value']:.6f}, max |Phi_u| {row['max_abs_phi_u']:.4f}, "
              f"simulated cost {row['cost']:.4f}")
