"""Closed-loop analysis: state-space interconnection, norms and stability checks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slspy._lazy import lazy_module
from slspy._validation import as_choice, as_count, as_matrix, as_positive_float, as_real, check_memory
from slspy.controllers.base import ControllerModel
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError, NotSupportedError, ResourceLimitError
from slspy.fir import fir_hinf_norm
from slspy.systems.base import SystemModel
from slspy.systems.lti import LTISystem

la = lazy_module("scipy.linalg")

__all__ = ["closed_loop", "h2_norm", "hinf_norm", "spectral_radius", "is_stable", "fir_hinf_norm",
           "StabilityReport", "closed_loop_spectral_radius", "check_closed_loop_stability"]


def closed_loop(system: LTISystem, controller: ControllerModel, *, max_bytes: float | None = None):
    """State-space ``(Ac, Bc, Cc, Dc)`` of the loop from ``w`` to ``z``, with ``u = K y``.

    The closed-loop state is ``[x; xi]`` with ``xi`` the controller's state
    (from ``controller.to_statespace()``). ``system`` is an
    :class:`~slspy.LTISystem` (or has ``to_lti()``, like an
    :class:`~slspy.LTIFIRSystem`).

    The matrices are dense: their memory (about ``24 k^2`` bytes for
    ``k = n_states + controller states``, the blocks and their temporaries) is
    estimated before anything is allocated, against ``max_bytes`` (default:
    the memory available now).

    Raises
    ------
    ResourceLimitError
        The dense closed loop (or the controller's realization) would not fit.
    DimensionError
        The controller was designed for another plant: its measurements or
        controls do not match the system's outputs or inputs.
    InvalidValueError
        ``system`` is not linear, ``controller`` not a controller, or the loop is ill-posed.
    """
    system = _as_lti(system, "closed_loop")
    if not isinstance(controller, ControllerModel):
        raise InvalidValueError(f"controller must be a ControllerModel; got {type(controller).__name__}.")
    _check_pair(system, controller)
    k = controller.to_statespace() if max_bytes is None else controller.to_statespace(max_bytes=max_bytes)
    _check_pair(system, k)
    size = system.n_states + k.n_states
    check_memory(
        8.0 * (3 * size * size + size * (system.n_disturbances + system.n_regulated)),
        f"the dense closed loop of a {system.n_states}-state plant and a {k.n_states}-state controller",
        limit=max_bytes,
        advice="check_closed_loop_stability(..., method='simulation') needs no dense matrices; or pass max_bytes= "
               "if that memory really is there.",
    )
    d = system.dense
    A, B1, B2, C1, D11, D12 = d("A"), d("B1"), d("B2"), d("C1"), d("D11"), d("D12")
    C2, D21, D22 = d("C2"), d("D21"), d("D22")
    AK, BK, CK, DK = k.A, k.B, k.C, k.D
    m = system.n_inputs
    try:
        Nn = np.linalg.inv(np.eye(m) - DK @ D22)
    except np.linalg.LinAlgError:
        raise InvalidValueError("the loop is ill-posed: I - D_K D22 is singular.") from None
    Ux, Uxi, Uw = Nn @ DK @ C2, Nn @ CK, Nn @ DK @ D21
    Yx, Yxi, Yw = C2 + D22 @ Ux, D22 @ Uxi, D21 + D22 @ Uw
    Ac = np.block([[A + B2 @ Ux, B2 @ Uxi], [BK @ Yx, AK + BK @ Yxi]])
    Bc = np.vstack([B1 + B2 @ Uw, BK @ Yw])
    Cc = np.hstack([C1 + D12 @ Ux, D12 @ Uxi])
    Dc = D11 + D12 @ Uw
    return Ac, Bc, Cc, Dc


def _square(A, name: str) -> np.ndarray:
    """``A`` as a dense, finite, square float matrix (typed errors otherwise)."""
    A = as_matrix(A, name, allow_sparse=True)
    A = A.toarray() if hasattr(A, "toarray") else A
    if A.shape[0] != A.shape[1]:
        raise DimensionError(f"{name} must be square; got shape {A.shape}.")
    return A


def _realization(Ac, Bc, Cc, Dc) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(Ac, Bc, Cc, Dc)`` as finite float matrices of consistent shapes ``(n, n), (n, k), (p, n), (p, k)``."""
    Ac = _square(Ac, "Ac")
    Bc, Cc, Dc = (np.asarray(as_matrix(M, name)) for M, name in ((Bc, "Bc"), (Cc, "Cc"), (Dc, "Dc")))
    n = Ac.shape[0]
    if n == 0:  # as_matrix keeps an empty (0, k) or (p, 0) as given; a scalar D is 1x1
        Bc, Cc = Bc.reshape(0, Dc.shape[1]) if Bc.size == 0 else Bc, Cc.reshape(Dc.shape[0], 0) if Cc.size == 0 else Cc
    if Bc.shape[0] != n or Cc.shape[1] != n or Dc.shape != (Cc.shape[0], Bc.shape[1]):
        raise DimensionError(f"the realization's shapes do not fit: Ac {Ac.shape}, Bc {Bc.shape}, Cc {Cc.shape}, "
                             f"Dc {Dc.shape}; expected (n, n), (n, k), (p, n) and (p, k).")
    return Ac, Bc, Cc, Dc


def spectral_radius(A) -> float:
    """Largest eigenvalue modulus of a square matrix (0 for an empty one)."""
    A = _square(A, "A")
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def is_stable(A, *, margin: float = 0.0) -> bool:
    """Whether ``spectral_radius(A) < 1 - margin`` (Schur stability)."""
    margin = as_real(margin, "margin")
    return spectral_radius(A) < 1.0 - margin


def _finite_norm(value: float, which: str) -> float:
    if not np.isfinite(value):
        raise InvalidValueError(f"the {which} norm of this realization overflows the float range (entries too "
                                "large); rescale its input or output.")
    return float(value)


def h2_norm(Ac, Bc, Cc, Dc) -> float:
    """H2 norm of a stable discrete-time system, from the controllability Gramian.

    ``||G||_2^2 = trace(Cc Wc Cc') + trace(Dc Dc')`` with ``Wc = Ac Wc Ac' + Bc Bc'``.
    """
    Ac, Bc, Cc, Dc = _realization(Ac, Bc, Cc, Dc)
    if not is_stable(Ac):
        raise InvalidValueError(f"the system is unstable (spectral radius {spectral_radius(Ac):.6g}); H2 is infinite.")
    with np.errstate(over="ignore", invalid="ignore"):
        BB = Bc @ Bc.T
        if not np.isfinite(BB).all():
            return _finite_norm(float("inf"), "H2")
        Wc = la.solve_discrete_lyapunov(Ac, BB) if np.size(Ac) else np.zeros((0, 0))
        value = np.sqrt(np.trace(Cc @ Wc @ Cc.T) + np.trace(Dc @ Dc.T))
    return _finite_norm(value, "H2")


def hinf_norm(Ac, Bc, Cc, Dc, *, n_grid: int = 4096) -> float:
    """H-infinity norm on a dense grid of ``n_grid`` frequencies in ``[0, pi]``.

    ``inf`` when a grid frequency is a pole (``e^{j omega}`` an eigenvalue of
    ``Ac``, an integrator at ``omega = 0`` for instance).

    Raises
    ------
    InvalidValueError
        ``Ac`` is not Schur stable: the H-infinity norm is infinite (the peak on
        the unit circle would be the L-infinity norm, a different quantity).
    """
    Ac, Bc, Cc, Dc = _realization(Ac, Bc, Cc, Dc)
    n_grid = as_count(n_grid, "n_grid", minimum=1)
    check_memory(8.0 * n_grid, f"the frequency grid of hinf_norm (n_grid={n_grid})",
                 advice="Use a smaller n_grid.")
    if spectral_radius(Ac) > 1.0:
        raise InvalidValueError(
            f"the realization is unstable (spectral radius {spectral_radius(Ac):.6g} > 1): its H-infinity norm is "
            "infinite unless the unstable modes are hidden (then pass a minimal realization); the peak on the unit "
            "circle would be the L-infinity norm, a different quantity."
        )
    n = np.shape(Ac)[0]
    best = 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        for om in np.linspace(0.0, np.pi, n_grid):
            zi = np.exp(1j * om)
            try:
                g = Cc @ np.linalg.solve(zi * np.eye(n) - Ac, Bc) + Dc if n else Dc
            except np.linalg.LinAlgError:  # a pole on the grid: the response is unbounded there
                return float("inf")
            if not np.isfinite(g).all():
                return _finite_norm(float("inf"), "H-infinity")
            best = max(best, float(np.linalg.norm(g, 2)) if g.size else 0.0)
    return _finite_norm(best, "H-infinity")


# -- stability of a realized closed loop ------------------------------------------------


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
        divided by the largest over the whole run.
    """

    stable: bool
    method: str
    spectral_radius: float | None = None
    growth: float | None = None


def closed_loop_spectral_radius(system, controller: ControllerModel) -> float:
    """Spectral radius of the closed loop of ``system`` and ``controller.to_statespace()``.

    ``system`` is an :class:`~slspy.LTISystem` or anything with ``to_lti()``
    (an :class:`~slspy.LTIFIRSystem`: its shift-register realization).
    """
    system = _as_lti(system, "the spectral test")
    return spectral_radius(closed_loop(system, controller)[0])


def _as_lti(system, purpose: str) -> LTISystem:
    if isinstance(system, LTISystem):
        return system
    to_lti = getattr(system, "to_lti", None)
    if to_lti is None:
        raise InvalidValueError(
            f"need an LTISystem (or a system with to_lti()) for {purpose}; got {type(system).__name__}."
        )
    return to_lti()


def _check_pair(system: LTISystem, controller) -> None:
    """DimensionError unless ``controller`` reads the system's ``y`` and drives its ``u``."""
    n_y, n_u = controller.n_measurements, controller.n_controls
    if n_y != system.n_outputs or n_u != system.n_inputs:
        raise DimensionError(
            f"the controller is for another plant: it reads {n_y} measurements and drives {n_u} controls, "
            f"but the system has {system.n_outputs} outputs (n_outputs) and {system.n_inputs} inputs (n_inputs). "
            "Use the controller with the plant it was designed for (or design one for this plant)."
        )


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

    ``method="spectral"``: ``rho(A_cl) < 1 - margin`` for the state-space
    interconnection of the plant and ``controller.to_statespace()`` (see
    :func:`closed_loop_spectral_radius`). ``method="simulation"``: a run of
    ``horizon`` steps from random disturbances at ``t = 0`` (``rng``); stable
    when the largest ``|x|, |u|`` over the last tenth of the run is at most
    ``tol`` times the largest over the first tenth (a decayed response).
    ``"auto"`` uses the spectral test when the controller has a
    state-space realization and the plant has at most ``spectral_limit``
    states (the test is a dense eigenvalue problem of the whole loop), else
    the simulation.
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
            return StabilityReport(stable=bool(rho < 1.0 - margin), method="spectral", spectral_radius=rho)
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
