"""Stability of a realized closed loop: the spectral test on the interconnection, or a simulated decay."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slspy._validation import as_choice, as_count, as_positive_float, as_real, check_memory
from slspy.analysis.interconnection import _as_lti, closed_loop
from slspy.analysis.spectral import UNIT_CIRCLE_TOL, spectral_radius
from slspy.controllers.base import ControllerModel
from slspy.exceptions import InvalidTypeError, InvalidValueError, NotSupportedError, ResourceLimitError
from slspy.systems.base import SystemModel

__all__ = ["StabilityReport", "closed_loop_spectral_radius", "check_closed_loop_stability"]


@dataclass(frozen=True)
class StabilityReport:
    """The verdict of :func:`check_closed_loop_stability`.

    Attributes
    ----------
    stable : bool
    method : str
        ``"spectral"`` (eigenvalues of the closed-loop state matrix) or ``"simulation"``.
    spectral_radius : float or None
        Of the closed-loop ``A`` (``"spectral"`` only).
    growth : float or None
        ``"simulation"`` only: the largest ``|x|, |u|`` in the last tenth of the run
        divided by the largest over the first tenth.

    See Also
    --------
    check_closed_loop_stability : returns one.

    Examples
    --------
    >>> import slspy
    >>> from slspy import analysis
    >>> plant = slspy.systems.chain(4)
    >>> lqr = slspy.LQR().synthesize(plant)
    >>> report = analysis.check_closed_loop_stability(plant, lqr)
    >>> report.stable, report.method
    (True, 'spectral')
    """

    stable: bool
    method: str
    spectral_radius: float | None = None
    growth: float | None = None


def closed_loop_spectral_radius(system, controller: ControllerModel) -> float:
    """Spectral radius of the closed loop of ``system`` and ``controller.to_statespace()``.

    ``system`` is an :class:`~slspy.LTISystem` or anything with ``to_lti()``
    (an :class:`~slspy.LTIFIRSystem`: its shift-register realization).

    See Also
    --------
    check_closed_loop_stability : the verdict, with a margin.
    closed_loop : the closed-loop matrices themselves.

    Examples
    --------
    >>> import numpy as np
    >>> import slspy
    >>> from slspy import analysis
    >>> plant = slspy.systems.chain(4)
    >>> lqr = slspy.LQR().synthesize(plant)
    >>> bool(np.isclose(analysis.closed_loop_spectral_radius(plant, lqr),
    ...                 max(abs(np.linalg.eigvals(plant.A + plant.B2 @ lqr.K)))))
    True
    """
    system = _as_lti(system, "the spectral test")
    return spectral_radius(closed_loop(system, controller)[0])


def check_closed_loop_stability(
    system,
    controller: ControllerModel,
    *,
    method: str = "auto",
    margin: float = 0.0,
    horizon: int = 2000,
    tol: float = 1e-6,
    rng=None,
    spectral_limit: int = 2000,
) -> StabilityReport:
    r"""Check that a realized closed loop is (Schur) stable.

    ``method="spectral"``: ``rho(A_cl) < 1 - margin - UNIT_CIRCLE_TOL`` for the
    state-space interconnection of the plant and ``controller.to_statespace()``
    (see :func:`closed_loop_spectral_radius`): as in :func:`is_stable`, an
    eigenvalue within :data:`UNIT_CIRCLE_TOL` of the unit circle is on it, to
    rounding. ``method="simulation"``: a run of ``horizon`` steps from random
    disturbances at ``t = 0`` (``rng``); stable when the largest ``|x|, |u|``
    over the last tenth of the run is at most ``tol`` times the largest over
    the first tenth (a decayed response). ``"auto"`` uses the spectral test
    when the controller has a state-space realization and the plant has at
    most ``spectral_limit`` states (the test is a dense eigenvalue problem of
    the whole loop), else the simulation.

    The two tests agree on loops with ``rho`` at or above ``1 - UNIT_CIRCLE_TOL``
    (both unstable: a mode of radius ``1 - 1e-9`` is marginal for the spectral
    test and has not decayed in any practical run) and on loops that decay
    well within the run. They cannot agree in between, and this is not a
    tolerance to tune: a run sees a mode of radius ``rho`` decay by about
    ``rho^(0.9 horizon)``, so the simulation calls a loop unstable unless
    ``rho <~ tol^(1 / (0.9 horizon))`` (``0.9923`` at the defaults; less when
    transients grow first). It answers "has the response decayed by ``tol``
    within ``horizon`` steps", a stricter question than Schur stability; pass
    a longer ``horizon`` for slowly decaying loops.

    See Also
    --------
    StabilityReport : the result.
    is_stable : the test on a matrix.

    Examples
    --------
    >>> import slspy
    >>> from slspy import analysis
    >>> plant = slspy.systems.chain(4)
    >>> lqr = slspy.LQR().synthesize(plant)
    >>> report = analysis.check_closed_loop_stability(plant, lqr, method="simulation", rng=0)
    >>> report.stable, report.method
    (True, 'simulation')
    """
    from slspy.noise.models import FixedNoise
    from slspy.simulation.simulator import Simulator

    if not isinstance(system, SystemModel):
        raise InvalidTypeError(f"system must be an slspy SystemModel (an LTISystem, LTIFIRSystem...); got "
                               f"{type(system).__name__}.")
    as_choice(method, "method", ("auto", "spectral", "simulation"))
    margin = as_real(margin, "margin")
    tol = as_positive_float(tol, "tol")
    spectral_limit = as_count(spectral_limit, "spectral_limit")
    if method == "auto" and getattr(system, "n_states", 0) > spectral_limit:
        method = "simulation"  # a dense eigen-decomposition of a huge loop would not fit in memory
    if method in ("auto", "spectral"):
        try:
            rho = closed_loop_spectral_radius(system, controller)
        except (NotSupportedError, InvalidValueError, ResourceLimitError):
            # no realization, or one too large for memory: the simulation needs neither
            if method == "spectral":
                raise
        else:
            return StabilityReport(stable=bool(rho < 1.0 - margin - UNIT_CIRCLE_TOL), method="spectral",
                                   spectral_radius=rho)
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 10:
        raise InvalidValueError(f"horizon must be an integer >= 10; got {horizon!r}.")
    if isinstance(rng, (bool, np.bool_)) or not (rng is None or isinstance(rng, (int, np.integer,
                                                                              np.random.SeedSequence,
                                                                              np.random.Generator))):
        raise InvalidTypeError(f"rng must be None, an integer seed, a SeedSequence or a numpy Generator; got "
                               f"{type(rng).__name__}.")
    if isinstance(rng, (int, np.integer)) and rng < 0:
        raise InvalidValueError(f"rng must be a non-negative integer seed; got {rng}.")
    generator = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    check_memory(8.0 * int(horizon) * (2 * system.n_states + system.n_inputs + system.n_disturbances + 2),
                 f"the stability simulation of {int(horizon)} steps", advice="Use a smaller horizon.")
    w = np.zeros((int(horizon), system.n_disturbances))
    w[0] = generator.standard_normal(system.n_disturbances)
    with np.errstate(over="ignore", invalid="ignore"):
        result = Simulator(system=system, controller=controller, noise=FixedNoise(w), horizon=int(horizon),
                           on_divergence="ignore").run()  # a divergence is the answer "unstable", not a warning
        mag = np.concatenate([np.abs(result.x), np.abs(result.u)], axis=1).max(axis=1, initial=0.0)
    if not np.all(np.isfinite(mag)):
        return StabilityReport(stable=False, method="simulation", growth=float("inf"))
    tenth = max(int(horizon) // 10, 1)
    peak = float(mag[:tenth].max(initial=0.0))
    tail = float(mag[-tenth:].max(initial=0.0))
    growth = tail / peak if peak > 0 else (0.0 if tail == 0 else float("inf"))
    return StabilityReport(stable=bool(growth <= tol), method="simulation", growth=growth)
