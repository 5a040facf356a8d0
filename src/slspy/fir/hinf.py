"""The H-infinity norm of an FIR map: a frequency grid, branch and bound, and the pencil certificate."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from slspy._validation import as_count, as_real, check_memory
from slspy.exceptions import InaccurateSolutionWarning, InvalidValueError
from slspy.fir.maps import _finite
from slspy.fir.norms import _dense_coefficients, _fir_response, _top_singular

__all__ = ["fir_hinf_norm", "FIR_PENCIL_STATES"]


# -- the certificate of an H-infinity norm: unit-circle eigenvalues of a symplectic pencil --------------------------

# pencil eigenvalues this close to the unit circle are taken as crossings: a generous band, since a spurious one
# only adds a frequency to evaluate, while a crossing missed would miss a peak
_CROSSING_BAND = 1e-5


class _SingularPencil(Exception):
    """Every shift tried is an eigenvalue of the pencil (a degenerate realization): no certificate."""


def _circle_crossings(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, gamma: float) -> np.ndarray:
    r"""Frequencies in ``[0, pi]`` at which ``gamma`` is a singular value of ``G(e^{j omega}) = C (zI - A)^{-1} B + D``.

    ``gamma`` is a singular value at ``z = e^{j omega}``, with ``G v = gamma u`` and ``G^* u = gamma v``, exactly
    when ``z`` is a generalized eigenvalue of the symplectic pencil ``z E - F`` in ``(x, y, u, v)``:

    .. math::

        z x = A x + B v, \quad z (A^T y + C^T u) = y, \quad 0 = C x + D v - \gamma u, \quad
        0 = B^T y + D^T u - \gamma v

    (``x = (zI - A)^{-1} B v`` and ``y = (z^{-1} I - A^T)^{-1} C^T u``, using ``G(z)^* = G(1/z)^T`` on the
    circle). A QZ step on this pencil costs about 7 times a standard eigenvalue problem, so it is shifted and
    inverted: with a real ``alpha`` that is not an eigenvalue, ``mu = 1 / (z - alpha)`` are the eigenvalues of
    ``(F - alpha E)^{-1} E``, whose non-zero ones are those of the ``2n x 2n`` block ``E_top (F - alpha
    E)^{-1}[:, :2n]`` (``E`` is zero below its first ``2n`` rows). ``alpha`` is the first of a few values off
    the circle whose shifted matrix is well conditioned.
    """
    from scipy import linalg

    n = A.shape[0]
    p, m = D.shape
    size = 2 * n + p + m
    i_x, i_y, i_u, i_v = slice(0, n), slice(n, 2 * n), slice(2 * n, 2 * n + p), slice(2 * n + p, size)
    best = None
    for alpha in (2.0, -2.0, 0.5, -0.5, 3.0, -3.0):
        K = np.zeros((size, size))
        K[i_x, i_x] = A - alpha * np.eye(n)
        K[i_x, i_v] = B
        K[i_y, i_y] = np.eye(n) - alpha * A.T
        K[i_y, i_u] = -alpha * C.T
        K[i_u, i_x] = C
        K[i_u, i_u] = -gamma * np.eye(p)
        K[i_u, i_v] = D
        K[i_v, i_y] = B.T
        K[i_v, i_u] = D.T
        K[i_v, i_v] = -gamma * np.eye(m)
        lu, piv, info = linalg.lapack.dgetrf(K)
        rcond = linalg.lapack.dgecon(lu, np.linalg.norm(K, 1), norm="1")[0] if info == 0 else 0.0
        if best is None or rcond > best[0]:
            best = (rcond, alpha, lu, piv)
        if rcond > 1e-8:
            break
    rcond, alpha, lu, piv = best
    if not rcond > 0.0:
        raise _SingularPencil
    rhs = np.zeros((size, 2 * n))
    rhs[: 2 * n] = np.eye(2 * n)
    X = linalg.lapack.dgetrs(lu, piv, rhs)[0]
    N = np.vstack([X[i_x], A.T @ X[i_y] + C.T @ X[i_u]])
    mu = linalg.eigvals(N, check_finite=False)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        z = alpha + 1.0 / mu
        near = np.abs(np.abs(z) - 1.0) <= _CROSSING_BAND
    return np.sort(np.abs(np.angle(z[near & np.isfinite(z)])))


def _two_step(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, best: float, rtol: float,
              response: Any, refine: Any) -> tuple[float, bool]:
    r"""Raise the lower bound ``best > 0`` of ``||C (zI - A)^{-1} B + D||_inf`` until ``(1 + rtol) best`` is certified.

    The two-step iteration of Boyd–Balakrishnan and Bruinsma–Steinbuch, for discrete time: at ``gamma =
    (1 + rtol) best`` the crossings (:func:`_circle_crossings`, with ``0`` and ``pi``) cut ``[0, pi]`` into
    cells on each of which ``sigma_max - gamma`` has one sign, so the cells where ``sigma_max > gamma`` are
    found by evaluating every cell's midpoint. None: ``gamma`` bounds the norm. Else the best midpoint is
    refined and the test repeats (the convergence is quadratic). ``response(omegas)`` gives
    ``sigma_max`` at frequencies; ``refine(lo, hi, omega, value)`` a local maximum on ``[lo, hi]`` of at least
    ``value``. Returns ``(best, certified)``; ``certified`` is false for a singular pencil (or no
    convergence in 100 steps).
    """
    scale = best  # posed for G / scale, whose norm is about 1, with B and C balanced by a scaling of the state
    C, D = C / scale, D / scale
    norm_b, norm_c = np.linalg.norm(B, np.inf), np.linalg.norm(C, np.inf)
    if norm_b > 0 and norm_c > 0:
        t = np.sqrt(norm_c / norm_b)
        B, C = B * t, C / t
    for _ in range(100):
        gamma = best * (1.0 + rtol)
        try:
            crossings = _circle_crossings(A, B, C, D, gamma / scale)
        except _SingularPencil:
            return best, False
        if crossings.size == 0:
            return best, True
        cuts = np.unique(np.concatenate([[0.0], crossings, [np.pi]]))
        candidates = np.concatenate([0.5 * (cuts[:-1] + cuts[1:]), crossings])
        values = response(candidates)
        k = int(np.argmax(values))
        if not values[k] > gamma:
            return best, True  # sigma_max <= gamma in every cell
        j = int(np.searchsorted(cuts, candidates[k], side="right"))
        best = refine(cuts[max(j - 1, 0)], cuts[min(j, cuts.size - 1)], float(candidates[k]), float(values[k]))
    return best, False


_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


#: Above this many states (taps times the smaller side of the map), :func:`fir_hinf_norm` does not try the pencil
#: test on a map too flat for its branch and bound.
FIR_PENCIL_STATES = 1500


def _golden(g: np.ndarray, a: float, b: float, best: float) -> float:
    """Golden-section search for a local maximum on ``[a, b]``: the largest value seen, at least ``best``."""
    x1, x2 = b - _GOLDEN * (b - a), a + _GOLDEN * (b - a)
    f1, f2 = _fir_response(g, np.array([x1, x2]))
    for _ in range(60):
        if f1 < f2:
            a, x1, f1 = x1, x2, f2
            x2 = a + _GOLDEN * (b - a)
            f2 = _fir_response(g, np.array([x2]))[0]
        else:
            b, x2, f2 = x2, x1, f1
            x1 = b - _GOLDEN * (b - a)
            f1 = _fir_response(g, np.array([x1]))[0]
    return max(best, float(f1), float(f2))


def _certify_flat(g: np.ndarray, best: float, rtol: float, reached: float) -> tuple[float, float | None]:
    """The pencil test (:func:`_two_step`) on the shift-register realization of ``g``, if it is small enough.

    Returns the value and ``None`` once certified, else ``best`` and the tolerance ``reached`` before.
    """
    taps, rows, cols = g.shape
    if cols > rows:  # sigma(G) = sigma(G^T): the realization of the narrower side
        g = np.transpose(g, (0, 2, 1))
        rows, cols = cols, rows
    n = (taps - 1) * cols
    if n > FIR_PENCIL_STATES:
        return best, reached
    A = np.eye(n, k=-cols)  # x[t] = (u[t-1], ..., u[t-T]): y = G[0] u + sum_tau G[tau] u[t - tau]
    B = np.zeros((n, cols))
    B[:cols] = np.eye(cols)
    C = np.concatenate(list(g[1:]), axis=1)
    value, certified = _two_step(A, B, C, g[0], best, rtol, lambda w: _fir_response(g, w),
                                 lambda lo, hi, w, v: _golden(g, lo, hi, v))
    return (value, None) if certified else (value, reached)



def fir_hinf_norm(coefficients: Any, *, n_grid: int | None = None, rtol: float = 1e-10) -> float:
    r"""The H-infinity norm of an FIR map ``sum_tau G[tau] z^-tau``, to a certified relative tolerance.

    .. math::

        \|G\|_{\mathcal H_\infty}
        = \max_{\omega \in [0, \pi]} \sigma_{\max}\Big(\sum_{\tau} G[\tau]\, e^{-j\omega\tau}\Big)

    (for real coefficients the spectrum on ``[pi, 2 pi]`` mirrors ``[0, pi]``). The response is evaluated
    at the ``N + 1`` frequencies ``omega = k pi / N`` with one real FFT along the taps, then a branch and
    bound refines the cells that can still hold the peak. The bound: let the norm ``M`` be attained at
    ``omega_0`` with singular vectors ``u, v``; ``p(omega) = |u^* G(e^{j omega}) v|^2`` is a non-negative
    trigonometric polynomial of degree ``d`` (the spread of the non-zero taps) with ``p <= M^2``, so by
    Szegő's form of Bernstein's inequality, ``p'^2 + d^2 p^2 <= d^2 M^4``,

    .. math:: \sigma_{\max}(\omega)^2 \ge p(\omega) \ge M^2 \cos\big(d\,|\omega - \omega_0|\big)
              \qquad (d\,|\omega - \omega_0| \le \pi).

    A cell of width ``h`` whose end values are ``a, b`` therefore holds the peak only if
    ``M <= max(a, b) / sqrt(cos(d h / 2))``; cells whose bound is below ``(1 + rtol)`` times the best value
    found are dropped, the others halved, until none is left. The best cell is finally refined by a golden
    section search. A map too flat for this (``sigma_max`` within ``rtol`` of its peak over wide bands, as
    H-infinity optimal designs are) goes, after ``4 N`` frequencies, to the symplectic pencil test of
    :func:`slspy.analysis.hinf_norm` on its shift-register realization (``d min(rows, cols)`` states, up to
    :data:`FIR_PENCIL_STATES`). The returned value is a response actually attained, and

    .. math:: \text{value} \le \|G\|_{\mathcal H_\infty} \le (1 + \text{rtol})\,\text{value}

    up to the rounding of the response (about ``1e-15`` of ``sum_tau ||G[tau]||``).

    Parameters
    ----------
    coefficients : array_like, shape ``(taps, rows, cols)``, or SparseFIRMap
        A sparse map is made dense.
    n_grid : int, optional
        ``N``, the starting grid: default ``max(1024, 8 d)``; at least ``4 d`` is used (the bound needs
        ``d h < pi``), and at least ``taps / 2`` so that the FFT cuts no coefficient off.
    rtol : float, default 1e-10
        The certified relative tolerance, in ``[1e-13, 1)``.

    Returns
    -------
    float

    Warns
    -----
    InaccurateSolutionWarning
        A map too flat for the branch and bound (within about ``2e8`` multiply-adds) and too large for the
        pencil test: the message gives the tolerance that was certified.

    See Also
    --------
    fir_h2_norm : the energy of the impulse response.
    slspy.analysis.hinf_norm : the H-infinity norm of a state-space realization.
    slspy.sls.fir_hinf_epigraph : the norm as a convex constraint in a synthesis.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.fir import fir_hinf_norm
    >>> round(fir_hinf_norm(np.array([[[1.0]], [[0.5]]])), 12)  # |1 + 0.5 z^-1| at z = 1
    1.5
    """
    if n_grid is not None:
        n_grid = as_count(n_grid, "n_grid", minimum=1)
    rtol = as_real(rtol, "rtol")
    if not 1e-13 <= rtol < 1:
        raise InvalidValueError(f"rtol must be in [1e-13, 1); got {rtol!r}. The certificate cannot be finer than "
                                "rounding; pass e.g. 1e-10.")
    g = _dense_coefficients(coefficients)
    if g.size == 0:
        return 0.0
    live = np.flatnonzero(np.any(g != 0, axis=(1, 2)))
    if live.size == 0:
        return 0.0
    g = g[live[0]: live[-1] + 1]  # a common delay z^-k does not change the magnitude
    d = g.shape[0] - 1
    with np.errstate(over="ignore", invalid="ignore"):
        if d == 0:  # one tap: the response is flat
            return float(_finite(_top_singular(g)[0], "the H-infinity norm"))
        N = max(1024 if n_grid is None else n_grid, 8 * d if n_grid is None else 4 * d, -(-g.shape[0] // 2))
        check_memory(32.0 * (N + 1) * g.shape[1] * g.shape[2], f"the spectrum of fir_hinf_norm (n_grid={N})",
                     advice="Use a smaller n_grid.")
        s = _top_singular(np.fft.rfft(g, n=2 * N, axis=0))
        if not np.all(np.isfinite(s)):
            return float(_finite(np.inf, "the H-infinity norm"))
        grid = np.arange(N + 1) * (np.pi / N)
        k = int(np.argmax(s))
        best, best_w = float(s[k]), float(grid[k])
        lo, hi, s_lo, s_hi = grid[:-1], grid[1:], s[:-1], s[1:]
        h = np.pi / N
        rows, cols = g.shape[1:]
        # the cells the branch and bound may evaluate before a flat map goes to the pencil test (or, for a map
        # too large for that, about 2e8 multiply-adds)
        small = d * min(rows, cols) <= FIR_PENCIL_STATES
        budget, spent = 4 * N if small else max(4 * N, int(2e8 // (rows * cols * (g.shape[0] + min(rows, cols))))), 0
        flat = None  # the tolerance reached when the budget ran out
        while True:
            half = 0.5 * d * h
            bound = np.maximum(s_lo, s_hi) / np.sqrt(np.cos(half)) if half < np.pi / 2 else np.full(lo.size, np.inf)
            keep = bound > best * (1.0 + rtol)
            if not keep.any():
                break
            if spent + int(keep.sum()) > budget:
                flat = float(bound[keep].max() / best - 1.0)
                break
            lo, hi, s_lo, s_hi = lo[keep], hi[keep], s_lo[keep], s_hi[keep]
            mid = 0.5 * (lo + hi)
            s_mid = _fir_response(g, mid)
            spent += mid.size
            if not np.all(np.isfinite(s_mid)):
                return float(_finite(np.inf, "the H-infinity norm"))
            j = int(np.argmax(s_mid))
            if s_mid[j] > best:
                best, best_w = float(s_mid[j]), float(mid[j])
            lo, hi = np.concatenate([lo, mid]), np.concatenate([mid, hi])
            s_lo, s_hi = np.concatenate([s_lo, s_mid]), np.concatenate([s_mid, s_hi])
            h *= 0.5
        best = _golden(g, max(best_w - h, 0.0), min(best_w + h, np.pi), best)
        if flat is not None:
            best, flat = _certify_flat(g, best, rtol, flat)
        if flat is not None:
            warnings.warn(f"fir_hinf_norm: the map is too flat to certify rtol={rtol:g} with {budget} frequencies, "
                          f"and its pencil test was not possible (more than FIR_PENCIL_STATES={FIR_PENCIL_STATES} "
                          f"states, or a singular pencil); the value is certified to rtol={flat:.3g}. Pass a larger "
                          "rtol.", InaccurateSolutionWarning, stacklevel=2)
    return float(_finite(best, "the H-infinity norm"))
