"""Closed-loop analysis: interconnection, norms, stability checks; controllability (:mod:`.controllability`)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from slspy._lazy import lazy_module
from slspy._validation import as_choice, as_count, as_matrix, as_positive_float, as_real, check_memory
from slspy.systems.controllability import deadbeat_index, uncontrollable_modes
from slspy.controllers.base import ControllerModel
from slspy.exceptions import (
    DimensionError,
    InaccurateSolutionWarning,
    InvalidTypeError,
    InvalidValueError,
    NotSupportedError,
    ResourceLimitError,
)
from slspy.fir import _two_step, _vector_norms, fir_hinf_norm
from slspy.systems.base import SystemModel
from slspy.systems.lti import LTISystem

la = lazy_module("scipy.linalg")

__all__ = ["closed_loop", "h2_norm", "hinf_norm", "spectral_radius", "is_stable", "fir_hinf_norm", "UNIT_CIRCLE_TOL",
           "StabilityReport", "closed_loop_spectral_radius", "check_closed_loop_stability", "uncontrollable_modes",
           "deadbeat_index"]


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

    See Also
    --------
    h2_norm : the H2 norm of the loop it returns.
    hinf_norm : the H-infinity norm of the loop it returns.
    closed_loop_spectral_radius : only the stability of the loop.

    Examples
    --------
    >>> import numpy as np
    >>> import scipy.linalg as la
    >>> import slspy
    >>> from slspy import analysis
    >>> plant = slspy.systems.chain(4)
    >>> lqr = slspy.LQR().synthesize(plant)
    >>> Ac, Bc, Cc, Dc = analysis.closed_loop(plant, lqr)
    >>> bool(np.allclose(Ac, plant.A + plant.B2 @ lqr.K))
    True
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


#: Eigenvalues within this distance of the unit circle are on it: ``sqrt(eps)``, the accuracy to which double
#: precision resolves a double (defective) eigenvalue. :func:`is_stable`, :func:`h2_norm`, :func:`hinf_norm` and
#: the spectral test of :func:`check_closed_loop_stability` all use it.
UNIT_CIRCLE_TOL = float(np.sqrt(np.finfo(float).eps))


def spectral_radius(A) -> float:
    """Largest eigenvalue modulus of a square matrix (0 for an empty one).

    See Also
    --------
    is_stable : the Schur stability test built on it.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy import analysis
    >>> round(analysis.spectral_radius(np.array([[0.0, 2.0], [-2.0, 0.0]])), 12)  # eigenvalues +-2j
    2.0
    """
    A = _square(A, "A")
    return float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0


def is_stable(A, *, margin: float = 0.0) -> bool:
    """Whether ``spectral_radius(A) < 1 - margin - UNIT_CIRCLE_TOL`` (Schur stability).

    An eigenvalue within :data:`UNIT_CIRCLE_TOL` of the unit circle is on it, to rounding (an undamped
    oscillator's computed radius is ``1 - 1e-16``, a defective eigenvalue's off by ``1e-8``): not stable.

    See Also
    --------
    spectral_radius : the quantity it tests.
    check_closed_loop_stability : the same test on a plant and a controller.

    Examples
    --------
    An undamped oscillator (eigenvalues on the unit circle) is not stable:

    >>> import numpy as np
    >>> from slspy import analysis
    >>> analysis.is_stable(np.diag([0.5, -0.9])), analysis.is_stable(np.array([[0.0, 1.0], [-1.0, 0.0]]))
    (True, False)
    """
    margin = as_real(margin, "margin")
    return spectral_radius(A) < 1.0 - margin - UNIT_CIRCLE_TOL


def _finite_norm(value: float, which: str) -> float:
    if not np.isfinite(value):
        raise InvalidValueError(f"the {which} norm of this realization overflows the float range (entries too "
                                "large); rescale its input or output.")
    return float(value)


def h2_norm(Ac, Bc, Cc, Dc) -> float:
    """H2 norm of a stable discrete-time system, from the controllability Gramian.

    ``||G||_2^2 = trace(Cc Wc Cc') + trace(Dc Dc')`` with ``Wc = Ac Wc Ac' + Bc Bc'``.

    Raises
    ------
    InvalidValueError
        ``Ac`` is not stable in the sense of :func:`is_stable` (an eigenvalue on, within
        :data:`UNIT_CIRCLE_TOL` of, or outside the unit circle): the H2 norm is infinite.

    See Also
    --------
    hinf_norm : the worst-case gain instead of the energy.
    closed_loop : the state-space loop to pass in.

    Examples
    --------
    The LQR closed loop's squared H2 norm is ``trace(P)`` of the Riccati solution (``Q = R = I``, ``B1 = I``):

    >>> import numpy as np
    >>> import scipy.linalg as la
    >>> import slspy
    >>> from slspy import analysis
    >>> plant = slspy.systems.chain(4)
    >>> lqr = slspy.LQR().synthesize(plant)
    >>> P = la.solve_discrete_are(plant.A, plant.B2, np.eye(4), np.eye(4))
    >>> bool(np.isclose(analysis.h2_norm(*analysis.closed_loop(plant, lqr)) ** 2, np.trace(P)))
    True
    """
    Ac, Bc, Cc, Dc = _realization(Ac, Bc, Cc, Dc)
    if not is_stable(Ac):
        raise InvalidValueError(f"the system is unstable or marginal (spectral radius {spectral_radius(Ac):.12g}, not "
                                f"below 1 - UNIT_CIRCLE_TOL = 1 - {UNIT_CIRCLE_TOL:.3g}); H2 is infinite.")
    with np.errstate(over="ignore", invalid="ignore"):
        BB = Bc @ Bc.T
        if not np.isfinite(BB).all():
            return _finite_norm(float("inf"), "H2")
        Wc = la.solve_discrete_lyapunov(Ac, BB) if np.size(Ac) else np.zeros((0, 0))
        value = np.sqrt(np.trace(Cc @ Wc @ Cc.T) + np.trace(Dc @ Dc.T))
    return _finite_norm(value, "H2")



_DENSE_STATES = 48  # below this, batched dense solves beat the Schur form for frequency responses


class _FrequencyResponse:
    """``sigma_max(G(e^{j omega}))`` of a realization, at any batch of frequencies.

    Above ``_DENSE_STATES`` states ``A = U T U^*`` (complex Schur form, from the real one) is computed once,
    and each frequency costs one triangular solve, ``O(n^2 min(p, m))``, instead of a dense ``O(n^3)`` one.
    """

    def __init__(self, A, B, C, D):
        if B.shape[1] > C.shape[0]:  # sigma(G) = sigma(G^T): solve with the fewer right-hand sides
            A, B, C, D = A.T, C.T, B.T, D.T
        self.n = A.shape[0]
        self.D = D
        if self.n <= _DENSE_STATES:
            self.A, self.B, self.C = A, B, C
            self.poles = np.linalg.eigvals(A) if self.n else np.zeros(0, dtype=complex)
            self.schur = False
        else:
            T, U = la.schur(A)
            T, U = la.rsf2csf(T, U)
            self.T, self.B, self.C = T, U.conj().T @ B, C @ U
            self.poles = np.diag(T).copy()
            self.schur = True

    def __call__(self, omegas) -> np.ndarray:
        omegas = np.atleast_1d(np.asarray(omegas, dtype=float))
        out = np.empty(omegas.size)
        p, m = self.D.shape
        if p == 0 or m == 0:
            out[:] = 0.0
            return out
        with np.errstate(over="ignore", invalid="ignore"):
            if self.n == 0:
                out[:] = np.linalg.norm(self.D, 2)
                return out
            if not self.schur:
                eye = np.eye(self.n)
                chunk = max(1, int(2e6 // (self.n * self.n + 1)))
                for start in range(0, omegas.size, chunk):
                    z = np.exp(1j * omegas[start:start + chunk])
                    g = self.C @ np.linalg.solve(z[:, None, None] * eye - self.A, self.B) + self.D
                    out[start:start + chunk] = _top_singular(g)
                return out
            T = self.T
            diag = np.diag_indices(self.n)
            for k, w in enumerate(omegas):
                M = -T
                M[diag] += np.exp(1j * w)
                x = la.solve_triangular(M, self.B, check_finite=False)
                out[k] = _top_singular((self.C @ x + self.D)[None])[0]
        return out


def _top_singular(g: np.ndarray) -> np.ndarray:
    """The largest singular value of each matrix of a stack ``(k, p, m)`` (``inf`` where it overflowed)."""
    bad = ~np.isfinite(g).all(axis=(1, 2))
    if bad.any():
        g = np.where(bad[:, None, None], 0.0, g)
    if min(g.shape[1:]) == 1:
        top = _vector_norms(g)
    else:
        top = np.linalg.svd(g, compute_uv=False)[:, 0]
    top[bad] = np.inf
    return top


def _compress(B: np.ndarray, C: np.ndarray, D: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(B, C, D)`` with at most ``n + m`` outputs and ``n + p`` inputs, and the same singular values of ``G``.

    ``G = [C, D] [(zI - A)^{-1} B; I]``: with ``[C, D] = Q R`` (``Q`` orthonormal columns), ``G`` and ``R [...]``
    have the same singular values; likewise ``[B; D] = R^T Q^T`` on the input side.
    """
    n = B.shape[0]
    p, m = D.shape
    if p > n + m:
        R = np.linalg.qr(np.hstack([C, D]), mode="r")
        C, D = R[:, :n], R[:, n:]
        p = D.shape[0]
    if m > n + p:
        R = np.linalg.qr(np.vstack([B, D]).T, mode="r").T
        B, D = R[:n], R[n:]
    return B, C, D


def _maximize(response: _FrequencyResponse, lo: float, hi: float, start: float, value: float) -> float:
    """Brent's local maximization of the response on ``[lo, hi]`` (around ``start``); at least ``value``."""
    from scipy.optimize import minimize_scalar

    # scipy's bounded Brent stops at sqrt(eps) |x|: a second pass, offset to the first one's maximizer,
    # resolves a narrow peak to rounding
    for _ in range(2):
        if not hi > lo:
            break
        res = minimize_scalar(lambda t, at=start: -response(at + t)[0], bounds=(lo - start, hi - start),
                              method="bounded", options={"xatol": 1e-15 + 1e-12 * (hi - lo), "maxiter": 200})
        if np.isfinite(res.fun) and -res.fun >= value:
            value = float(-res.fun)
            start = start + float(res.x)
        width = 1e-4 * (hi - lo)
        lo, hi = max(lo, start - width), min(hi, start + width)
    return value


def _local_peaks(freqs: np.ndarray, values: np.ndarray, count: int):
    """Up to ``count`` discrete local maxima of ``values`` over sorted ``freqs``, with their brackets, best first."""
    left = np.concatenate([[-np.inf], values[:-1]])
    right = np.concatenate([values[1:], [-np.inf]])
    peaks = np.flatnonzero((values >= left) & (values >= right))
    peaks = peaks[np.argsort(values[peaks])[::-1][:count]]
    return [(freqs[max(k - 1, 0)], freqs[min(k + 1, freqs.size - 1)], freqs[k], values[k]) for k in peaks]


def hinf_norm(Ac, Bc, Cc, Dc, *, n_grid: int = 64, rtol: float = 1e-10) -> float:
    r"""The H-infinity norm of a stable discrete-time system, to a certified relative tolerance.

    .. math::

        \|G\|_{\mathcal H_\infty} = \max_{\omega \in [0, \pi]} \sigma_{\max}\big(G(e^{j\omega})\big),
        \qquad G(z) = C_c (zI - A_c)^{-1} B_c + D_c .

    The two-step algorithm of Boyd–Balakrishnan and Bruinsma–Steinbuch, for discrete time (as SLICOT's
    AB13DD): a lower bound ``gamma_lb`` is the largest response found at ``n_grid`` equally spaced
    frequencies, ``0``, ``pi`` and the angles of the lightly damped poles, each best local maximum refined
    by Brent's method. Then ``gamma = (1 + rtol) gamma_lb`` is tested: the frequencies where ``gamma`` is a
    singular value of ``G(e^{j omega})`` are the unit-circle eigenvalues of a symplectic pencil (see
    ``slspy.fir._circle_crossings``), and they bound the intervals where ``sigma_max > gamma``; the response at their
    midpoints gives a new ``gamma_lb``, refined again, until no midpoint exceeds ``gamma``. The returned
    value is a response actually attained, and

    .. math:: \text{value} \le \|G\|_{\mathcal H_\infty} \le (1 + \text{rtol})\,\text{value}

    up to the rounding of the eigenvalue problem. It costs a few ``2n x 2n`` eigenvalue problems (usually one or
    two) and ``O(n^2)`` per frequency after one Schur decomposition.

    Parameters
    ----------
    Ac, Bc, Cc, Dc : array_like
        The realization, shapes ``(n, n)``, ``(n, m)``, ``(p, n)``, ``(p, m)``.
    n_grid : int, default 64
        The size of the starting grid (the result does not depend on it, beyond rounding; a larger grid may
        save a pencil iteration).
    rtol : float, default 1e-10
        The certified relative tolerance, in ``[1e-13, 1)``.

    Returns
    -------
    float
        ``inf`` when ``Ac`` has an eigenvalue within :data:`UNIT_CIRCLE_TOL` of the unit circle (a pole on
        it: an integrator, an undamped oscillator; the response is unbounded unless the mode is hidden, then
        pass a minimal realization).

    Raises
    ------
    InvalidValueError
        ``Ac`` has an eigenvalue outside the unit circle by more than :data:`UNIT_CIRCLE_TOL`: the
        H-infinity norm is infinite (the peak on the unit circle would be the L-infinity norm, a different
        quantity); or the response overflows the float range.

    See Also
    --------
    h2_norm : the energy gain.
    slspy.fir.fir_hinf_norm : the same norm of an FIR map.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.analysis import hinf_norm
    >>> # 1 / (z - 0.5) peaks at z = 1: 1 / (1 - 0.5)
    >>> round(hinf_norm([[0.5]], [[1.0]], [[1.0]], [[0.0]]), 12)
    2.0
    >>> hinf_norm([[1.0]], [[1.0]], [[1.0]], [[0.0]])  # an integrator
    inf
    """
    Ac, Bc, Cc, Dc = _realization(Ac, Bc, Cc, Dc)
    n_grid = as_count(n_grid, "n_grid", minimum=1)
    rtol = as_real(rtol, "rtol")
    if not 1e-13 <= rtol < 1:
        raise InvalidValueError(f"rtol must be in [1e-13, 1); got {rtol!r}. The certificate cannot be finer than "
                                "rounding; pass e.g. 1e-10.")
    check_memory(8.0 * n_grid, f"the frequency grid of hinf_norm (n_grid={n_grid})", advice="Use a smaller n_grid.")
    n = Ac.shape[0]
    p, m = Dc.shape
    if p == 0 or m == 0:
        return 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        Bc, Cc, Dc = _compress(Bc, Cc, Dc)  # many signals: only n + m outputs (n + p inputs) are independent
    if not (np.isfinite(Bc).all() and np.isfinite(Cc).all() and np.isfinite(Dc).all()):
        return _finite_norm(float("inf"), "H-infinity")
    p, m = Dc.shape
    check_memory(8.0 * 6 * (2 * n + p + m) ** 2, f"the symplectic pencil of hinf_norm ({n} states)",
                 advice="The exact norm needs dense matrices of twice the state dimension.")
    response = _FrequencyResponse(Ac, Bc, Cc, Dc)
    radii = np.abs(response.poles)
    if radii.size and radii.max() > 1.0 + UNIT_CIRCLE_TOL:
        raise InvalidValueError(
            f"the realization is unstable (spectral radius {radii.max():.6g} > 1): its H-infinity norm is "
            "infinite unless the unstable modes are hidden (then pass a minimal realization); the peak on the unit "
            "circle would be the L-infinity norm, a different quantity."
        )
    if radii.size and radii.max() >= 1.0 - UNIT_CIRCLE_TOL:
        return float("inf")  # a pole on the unit circle (to rounding): the response is unbounded there
    # the starting frequencies: a grid, both ends, and the angles of the 64 most lightly damped poles
    order = np.argsort(radii)[::-1][:64]
    freqs = np.unique(np.concatenate([np.linspace(0.0, np.pi, n_grid), [0.0, np.pi],
                                      np.abs(np.angle(response.poles[order]))]))
    values = response(freqs)
    if not np.isfinite(values).all():
        return _finite_norm(float("inf"), "H-infinity")
    best = float(values.max())
    for lo, hi, w, v in _local_peaks(freqs, values, 3):
        best = max(best, _maximize(response, lo, hi, w, v))
    if best == 0.0:
        # an entry of G is p(z) / det(zI - A) with deg p <= n: zero at n + 1 distinct points, zero everywhere
        more = np.linspace(0.0, np.pi, n + 3)[1:-1] + 0.1 / (n + 3)
        more_values = response(more)
        if not more_values.any():
            return 0.0
        best = float(more_values.max())
    if n == 0:
        return _finite_norm(best, "H-infinity")
    best, certified = _two_step(Ac, Bc, Cc, Dc, best, rtol, response,
                                lambda lo, hi, w, v: _maximize(response, lo, hi, w, v))
    if not certified:
        warnings.warn(f"hinf_norm: the pencil test did not certify (a singular pencil, or no convergence), so the "
                      f"value {best:.6g} is a lower bound found by local maximization, not certified to rtol={rtol:g}.",
                      InaccurateSolutionWarning, stacklevel=2)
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
        divided by the largest over the first tenth.

    See Also
    --------
    check_closed_loop_stability : returns one.

    Examples
    --------
    >>> import numpy as np
    >>> import scipy.linalg as la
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
    >>> import scipy.linalg as la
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
    >>> import numpy as np
    >>> import scipy.linalg as la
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
