r"""The paper's examples (Section V) as demo cases and a comparison table.

- Setup: the 10-node chain, impulse ``w[0] = 10`` at its centre (node 5,
  zero-based), open loop (heat map of ``x``).
- IOP (paper, Fig. 4): ``slspy.IOP(horizon=20) + slspy.iop.H2()`` designed on
  the chain truncated to 40 taps, run on the chain itself (``y`` and ``u``).
- Output-feedback LQG by SLS (Figs. 5 and 6): ``SLS(horizon=20) + H2()`` on the
  chain with ``B1 = [I 0]``, ``C2 = I``, ``D21 = [0 sigma I]`` (the design
  expects measurement noise of standard deviation ``sigma``), simulated without
  measurement noise (``y`` and ``u``) and with it (``y``, ``u`` and ``x``).

:func:`paper_table` compares the IOP and LQR closed loops (the paper finds them
identical) and reports every controller's cost ``sum_t ||z[t]||^2`` under both
noise models, all on the output-feedback plant (without measurement noise it
is the state-feedback chain, ``y = x``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from slspy.controllers.base import ControllerModel
from slspy.noise.base import NoiseModel
from slspy.noise.models import GaussianNoise, ImpulseNoise, ZeroNoise, concatenate
from slspy.simulation.simulator import Simulator
from slspy.synthesis.base import SynthesisAlgorithm
from slspy.synthesis.classical import LQR
from slspy.synthesis.iop import H2 as IOPH2
from slspy.synthesis.iop import IOP
from slspy.synthesis.sls import H2, SLS
from slspy.systems.base import SystemModel
from slspy.systems.fir import LTIFIRSystem
from slspy.systems.generators import chain
from slspy.systems.lti import LTISystem

__all__ = ["DemoCase", "paper_cases", "paper_table", "paper_markdown", "output_feedback_chain", "SIGMA", "HORIZON",
           "TAPS"]

SIGMA = 0.5  # the design's measurement-noise level (the paper does not state its value)
HORIZON = 20  # FIR horizon T of both syntheses
TAPS = 40  # taps of the truncated chain for IOP (0.5^39 ~ 2e-12: the impulse response has decayed)
SEED = 2021


@dataclass(frozen=True)
class DemoCase:
    """One row of the demo: a system, how to control it, the noise, what to plot.

    Parameters
    ----------
    name : str
        Short identifier, used in file names (``heatmap_<name>.png``).
    system : SystemModel
    controller : SynthesisAlgorithm or ControllerModel or None
        An algorithm is synthesized on ``system`` first; ``None`` is open loop.
    noise : NoiseModel
    signals : tuple of str
        Signals drawn as heat-map panels (``"x"``, ``"y"``, ``"z"``, ``"u"``, ``"w"``).
    """

    name: str
    system: SystemModel
    controller: SynthesisAlgorithm | ControllerModel | None
    noise: NoiseModel
    signals: tuple[str, ...] = ("x", "u")


def output_feedback_chain(sigma: float = SIGMA) -> LTISystem:
    """The chain with ``y = x + sigma v``: ``B1 = [I 0]``, ``C2 = I``, ``D21 = [0 sigma I]``."""
    base = chain()
    n = base.n_states
    return LTISystem(
        A=base.A, B1=np.hstack([np.eye(n), np.zeros((n, n))]), B2=base.B2, C1=base.C1, D12=base.D12,
        C2=np.eye(n), D21=np.hstack([np.zeros((n, n)), sigma * np.eye(n)]), state_feedback=False,
    )


@lru_cache(maxsize=2)
def _controllers(sigma: float = SIGMA) -> dict[str, ControllerModel]:
    system = chain()
    fir = LTIFIRSystem.from_lti(system, taps=TAPS)
    return {
        "IOP": (IOP(horizon=HORIZON) + IOPH2()).synthesize(fir),
        "LQR": LQR().synthesize(system),
        "LQG (SLS)": (SLS(horizon=HORIZON) + H2()).synthesize(output_feedback_chain(sigma)),
    }


def _noises(n: int) -> dict[str, object]:
    impulse = ImpulseNoise(n_w=n, index=5, magnitude=10.0)
    return {
        "no measurement noise": concatenate(impulse, ZeroNoise(n)),
        "measurement noise": concatenate(impulse, GaussianNoise(n, std=1.0, rng=SEED)),
    }


def paper_cases(sigma: float = SIGMA) -> list:
    """The paper's cases as :class:`slspy.cli.DemoCase` (setup, IOP, LQG without and with measurement noise)."""
    system = chain()
    impulse = ImpulseNoise(n_w=system.n_disturbances, index=5, magnitude=10.0)
    ctrl = _controllers(sigma)
    of = output_feedback_chain(sigma)
    noises = _noises(system.n_states)
    return [
        DemoCase(name="paper_setup", system=system, controller=None, noise=impulse, signals=("w", "x")),
        DemoCase(name="paper_iop", system=system, controller=ctrl["IOP"], noise=impulse, signals=("y", "u")),
        DemoCase(name="paper_lqg_noiseless", system=of, controller=ctrl["LQG (SLS)"],
                 noise=noises["no measurement noise"], signals=("y", "u")),
        DemoCase(name="paper_lqg_noisy", system=of, controller=ctrl["LQG (SLS)"],
                 noise=noises["measurement noise"], signals=("y", "u", "x")),
    ]


def paper_table(horizon: int = 30, sigma: float = SIGMA) -> dict:
    """The IOP-vs-LQR difference and the cost of each controller under each noise model.

    Returns ``{"iop_vs_lqr_max_abs_difference": float, "costs": {controller: {noise: cost}}}``
    (the difference is the largest entry of ``|x_IOP - x_LQR|`` and ``|u_IOP - u_LQR|``
    under the impulse, over ``horizon`` steps).
    """
    system = chain()
    ctrl = _controllers(sigma)
    impulse = ImpulseNoise(n_w=system.n_disturbances, index=5, magnitude=10.0)
    runs = {k: Simulator(system=system, controller=ctrl[k], noise=impulse, horizon=horizon).run()
            for k in ("IOP", "LQR")}
    diff = max(float(np.abs(runs["IOP"].x - runs["LQR"].x).max()), float(np.abs(runs["IOP"].u - runs["LQR"].u).max()))
    of = output_feedback_chain(sigma)
    costs = {
        name: {label: Simulator(system=of, controller=c, noise=noise, horizon=horizon).run().cost()
               for label, noise in _noises(system.n_states).items()}
        for name, c in ctrl.items()
    }
    return {"horizon": horizon, "sigma": sigma, "iop_vs_lqr_max_abs_difference": diff, "costs": costs}


def paper_markdown(table: dict) -> str:
    """The table of :func:`paper_table` as Markdown."""
    labels = list(next(iter(table["costs"].values())))
    lines = [
        "# The paper's examples",
        "",
        f"Largest difference between the IOP and LQR closed-loop responses (x and u, impulse, "
        f"{table['horizon']} steps): {table['iop_vs_lqr_max_abs_difference']:.3g}.",
        "",
        f"Cost sum_t ||z[t]||^2 (z = [x; u]), design measurement-noise level sigma = {table['sigma']}:",
        "",
        "| controller | " + " | ".join(labels) + " |",
        "|---|" + "---|" * len(labels),
    ]
    for name, row in table["costs"].items():
        lines.append(f"| {name} | " + " | ".join(f"{row[k]:.8g}" for k in labels) + " |")
    return "\n".join(lines) + "\n"
