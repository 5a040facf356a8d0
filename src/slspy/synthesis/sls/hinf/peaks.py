r"""The exact H-infinity norm of an FIR map and its peaks: the upper bound of every H-infinity path.

:func:`fir_hinf_peaks` grids the unit circle, refines each local maximum of the largest singular value by
golden-section search and returns the norm with every peak (the cutting-plane and bracket methods add the
peaks to their working sets).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy._validation import as_count, as_flag
from slspy.exceptions import DimensionError, InvalidValueError

__all__ = ["fir_hinf_peaks", "frequency_response"]

_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def frequency_response(g: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``G(e^{j w_k}) = sum_tau G[tau] e^{-j w_k tau}`` for each frequency, shape ``(len(w), rows, cols)``."""
    phase = np.exp(-1j * np.outer(w, np.arange(g.shape[0])))
    return np.einsum("ft,tij->fij", phase, g)


def _top_singular(spectrum: np.ndarray) -> np.ndarray:
    """Largest singular value of each ``spectrum[k]`` (a vector norm when the matrices have one row or column)."""
    if min(spectrum.shape[1:]) == 1:
        return np.linalg.norm(spectrum.reshape(spectrum.shape[0], -1), axis=1)
    return np.linalg.svd(spectrum, compute_uv=False)[:, 0]


def _sigma_max(g: np.ndarray, w: np.ndarray) -> np.ndarray:
    return _top_singular(frequency_response(g, w))


def fir_hinf_peaks(coefficients: Any, *, n_grid: int | None = None, refine: int = 60,
                   all_peaks: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    r"""The H-infinity norm of an FIR map with every local peak located to machine precision.

    .. math:: \|G\|_\infty = \max_{\omega\in[0,\pi]} \sigma_{\max}\Big(\sum_{\tau=0}^{T} G[\tau] e^{-j\omega\tau}\Big)

    :math:`\sigma_{\max}` is evaluated on a grid of ``n_grid + 1`` frequencies
    (default ``max(1024, 64 (T+1))``, fine against the map's bandwidth of
    ``T`` oscillations over the circle) with one FFT, and every grid local
    maximum is refined by ``refine`` golden-section steps on its two
    neighbouring cells, so the norm is not a grid value (a lower bound) but
    the peak itself, to about ``1e-12`` relative.

    Parameters
    ----------
    coefficients : array_like, shape ``(T+1, rows, cols)``
    n_grid : int, optional
    refine : int, default 60
    all_peaks : bool, default True
        ``False`` refines only the grid maxima that can hold the global one:
        if :math:`\sigma_{\max}^2` (a trigonometric polynomial of degree ``T``
        along any fixed direction) peaks at ``M`` then within ``delta`` of the peak
        it is at least :math:`M \cos(T \delta)` (``T delta <= pi``), so a grid
        point of the peak's cell has :math:`\sigma^2 \ge M \cos(T h / 2)`
        (``h`` the grid step) and cells below :math:`\max_{\text{grid}} \sigma^2 \cos(T h / 2)`
        are skipped. Much faster on flat maps, where every grid point is a local maximum.

    Returns
    -------
    norm : float
    frequencies : ndarray
        The refined local maxima, largest value first.
    values : ndarray
        :math:`\sigma_{\max}` at ``frequencies``.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks
    >>> norm, w, _ = fir_hinf_peaks(np.array([[[1.0]], [[-0.5]]]))  # |1 - 0.5 z^-1|, largest at z = -1
    >>> round(norm, 12), round(float(w[0]), 12)
    (1.5, 3.14159265359)
    """
    g = np.asarray(coefficients, dtype=float)
    if g.ndim != 3:
        raise DimensionError(f"coefficients must have shape (taps, rows, cols); got {g.shape}.")
    if not np.all(np.isfinite(g)):
        raise InvalidValueError("coefficients must be finite (no NaN or inf).")
    if g.size == 0:
        return 0.0, np.zeros(1), np.zeros(1)
    live = np.flatnonzero(np.any(g != 0, axis=(1, 2)))
    if live.size <= 1:  # one tap G[k] z^-k: |e^{-j w k}| = 1, the response is flat at sigma_max(G[k])
        top = float(np.linalg.svd(g[live[0]], compute_uv=False)[0]) if live.size else 0.0
        return top, np.zeros(1), np.array([top])
    n = max(1024, 64 * g.shape[0]) if n_grid is None else as_count(n_grid, "n_grid", minimum=2)
    refine = as_count(refine, "refine", minimum=0)
    all_peaks = as_flag(all_peaks, "all_peaks")
    spectrum = np.fft.rfft(g, n=max(2 * n, g.shape[0]), axis=0)
    n = spectrum.shape[0] - 1
    s = _top_singular(spectrum)
    grid = np.arange(n + 1) * (np.pi / n)
    left = np.concatenate([[-np.inf], s[:-1]])
    right = np.concatenate([s[1:], [-np.inf]])
    k = np.flatnonzero((s >= left) & (s >= right))
    if not all_peaks:
        half_step = (g.shape[0] - 1) * np.pi / (2 * n)
        # the factor 0.999 leaves room for rounding; below pi/2 the bound is void and every cell is kept
        floor = np.max(s) * np.sqrt(max(np.cos(half_step), 0.0)) * 0.999 if half_step < np.pi / 2 else -np.inf
        k = k[s[k] >= floor]
    lo = np.maximum(grid[k] - np.pi / n, 0.0)
    hi = np.minimum(grid[k] + np.pi / n, np.pi)
    # batched golden-section search over every bracket at once
    x1, x2 = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
    f1, f2 = _sigma_max(g, x1), _sigma_max(g, x2)
    for _ in range(refine):
        up = f1 < f2
        lo = np.where(up, x1, lo)
        hi = np.where(up, hi, x2)
        x1n = np.where(up, x2, hi - _GOLDEN * (hi - lo))
        x2n = np.where(up, lo + _GOLDEN * (hi - lo), x1)
        f1n = np.where(up, f2, 0.0)
        f2n = np.where(up, 0.0, f1)
        fresh = np.where(up, x2n, x1n)
        val = _sigma_max(g, fresh)
        f1 = np.where(up, f1n, val)
        f2 = np.where(up, val, f2n)
        x1, x2 = x1n, x2n
    cand_w = np.stack([grid[k], x1, x2, lo, hi])
    cand_f = np.stack([s[k], f1, f2, _sigma_max(g, lo), _sigma_max(g, hi)])
    best = np.argmax(cand_f, axis=0)
    cols = np.arange(k.size)
    freqs, vals = cand_w[best, cols], cand_f[best, cols]
    order = np.argsort(-vals)
    return float(vals[order[0]]), freqs[order], vals[order]

