"""Norms of a stable state-space realization: H2 (controllability Gramian) and H-infinity (grid, then the
Hamiltonian-pencil bisection of the FIR layer)."""

from __future__ import annotations

import warnings

import numpy as np

from slspy._lazy import lazy_module
from slspy._validation import as_count, as_matrix, as_real, check_memory
from slspy.analysis.spectral import UNIT_CIRCLE_TOL, _square, is_stable, spectral_radius
from slspy.exceptions import DimensionError, InaccurateSolutionWarning, InvalidValueError
from slspy.fir import _two_step, _vector_norms

la = lazy_module("scipy.linalg")

__all__ = ["h2_norm", "hinf_norm"]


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
