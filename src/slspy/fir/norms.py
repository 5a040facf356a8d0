"""FIR norms: H2, l1 (the induced infinity norm) and the frequency-response helpers of the H-infinity norm."""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy._validation import as_real_array
from slspy.exceptions import DimensionError, InvalidValueError
from slspy.fir.maps import SparseFIRMap, _finite

__all__ = ["fir_h2_norm", "fir_l1_norm"]


def _dense_coefficients(coefficients: Any) -> np.ndarray:
    if isinstance(coefficients, SparseFIRMap):
        return coefficients.toarray()
    g = as_real_array(coefficients, "coefficients", what="an FIR array (taps, rows, cols) of numbers")
    if g.ndim != 3:
        raise DimensionError(f"coefficients must have shape (taps, rows, cols); got {g.shape}.")
    if not np.all(np.isfinite(g)):
        raise InvalidValueError("coefficients has NaN or infinite entries.")
    return g


def fir_h2_norm(coefficients: Any) -> float:
    r"""The H2 norm of an FIR map: the root sum of squares of all its coefficients.

    .. math:: \|G\|_{\mathcal H_2} = \Big( \sum_{\tau} \|G[\tau]\|_F^2 \Big)^{1/2}

    (Parseval: the energy of the impulse response).

    Parameters
    ----------
    coefficients : array_like, shape ``(taps, rows, cols)``, or SparseFIRMap

    Returns
    -------
    float

    See Also
    --------
    fir_hinf_norm : the worst-case (frequency-domain) gain instead of the energy.
    fir_l1_norm : the peak-to-peak gain.
    slspy.analysis.h2_norm : the H2 norm of a state-space realization.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.fir import fir_h2_norm
    >>> fir_h2_norm(np.array([[[3.0]], [[4.0]]]))
    5.0
    """
    with np.errstate(over="ignore", invalid="ignore"):
        if isinstance(coefficients, SparseFIRMap):
            value = np.sqrt(sum(float(np.sum(t.data**2)) for t in coefficients.taps))
        else:
            value = np.sqrt(np.sum(_dense_coefficients(coefficients) ** 2))
    return float(_finite(value, "the H2 norm"))


def _fir_response(g: np.ndarray, omegas: np.ndarray) -> np.ndarray:
    """``sigma_max(sum_tau G[tau] e^{-j omega tau})`` at each frequency, in chunks of bounded memory."""
    taps, rows, cols = g.shape
    out = np.empty(omegas.size)
    flat = g.reshape(taps, rows * cols)
    chunk = max(1, int(4e6 // (rows * cols + taps)))
    for start in range(0, omegas.size, chunk):
        w = omegas[start:start + chunk]
        spectrum = (np.exp(-1j * np.outer(w, np.arange(taps))) @ flat).reshape(w.size, rows, cols)
        out[start:start + chunk] = _top_singular(spectrum)
    return out


def _vector_norms(stack: np.ndarray) -> np.ndarray:
    """The Euclidean norm of each ``stack[k]``, scaled so that squares of entries near 1e155 do not overflow."""
    flat = np.abs(stack.reshape(stack.shape[0], -1))
    top = flat.max(axis=1, initial=0.0)
    safe = np.where(top > 0, top, 1.0)
    return top * np.sqrt(np.sum((flat / safe[:, None]) ** 2, axis=1))


def _top_singular(spectrum: np.ndarray) -> np.ndarray:
    """The largest singular value of each matrix of a stack (a vector norm for one row or column)."""
    if min(spectrum.shape[1:]) == 1:
        return _vector_norms(spectrum)
    return np.linalg.svd(spectrum, compute_uv=False)[:, 0]


def fir_l1_norm(coefficients: Any) -> float:
    r"""The l-infinity induced norm of an FIR map (its l1 norm): the largest absolute row sum.

    .. math:: \|G\|_{\ell_1} = \max_i \sum_{\tau} \sum_j |G[\tau]_{ij}|

    the worst-case gain from a bounded input (``max_t |u[t]|_inf <= 1``) to
    the peak of the output.

    Parameters
    ----------
    coefficients : array_like, shape ``(taps, rows, cols)``, or SparseFIRMap

    Returns
    -------
    float
        ``0.0`` for an empty map.

    See Also
    --------
    fir_h2_norm, fir_hinf_norm : the other norms of an FIR map.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.fir import fir_l1_norm
    >>> fir_l1_norm(np.array([[[1.0, -2.0], [0.5, 0.0]], [[0.0, 1.0], [0.0, 0.0]]]))
    4.0
    """
    if isinstance(coefficients, SparseFIRMap):
        rows = coefficients.shape[1]
        if rows == 0:
            return 0.0
        sums = np.zeros(rows)
        with np.errstate(over="ignore", invalid="ignore"):
            for t in coefficients.taps:
                sums += abs(t).sum(axis=1)
        return float(_finite(np.max(sums), "the l1 norm"))
    g = _dense_coefficients(coefficients)
    with np.errstate(over="ignore", invalid="ignore"):
        return float(_finite(np.max(np.abs(g).sum(axis=(0, 2))), "the l1 norm")) if g.size else 0.0
