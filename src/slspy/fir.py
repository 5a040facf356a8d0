r"""The neutral FIR layer: finite impulse response maps, their products and norms.

An FIR map of horizon ``T`` is a matrix polynomial in the delay ``z^{-1}``,

.. math::

    G(z) = \sum_{\tau=0}^{T} G[\tau]\, z^{-\tau},

stored as its coefficients: an array of shape ``(taps, rows, cols)`` with
``taps = T + 1`` and ``G[tau]`` the coefficient of ``z^-tau`` (so ``G[0]`` is the
feed-through), or a :class:`SparseFIRMap` (one ``scipy.sparse`` matrix per
coefficient) for large localized maps. In the time domain the map is the
convolution ``y[t] = sum_tau G[tau] u[t - tau]``.

This module sits below systems, controllers and synthesis: it imports only
numpy, scipy, :mod:`warnings`, :mod:`slspy.exceptions` and :mod:`slspy._validation`, so every
layer above can share it.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count, as_matrix, as_real, as_real_array, check_memory, readonly
from slspy.exceptions import DimensionError, InaccurateSolutionWarning, InvalidTypeError, InvalidValueError

__all__ = [
    "fir_array",
    "SparseFIRMap",
    "as_fir",
    "fir_product",
    "stack_taps",
    "markov_parameters",
    "fir_h2_norm",
    "fir_hinf_norm",
    "fir_l1_norm",
]


class SparseFIRMap:
    """An FIR map stored as one ``scipy.sparse`` matrix per coefficient.

    ``taps[tau]`` is ``Phi[tau]`` (CSR, ``rows x cols``) for ``tau = 0..T``.
    Memory is proportional to the non-zeros, so localized designs of very
    large networks fit. ``fir[tau]`` returns a tap and ``fir[tau, i, j]`` an
    entry, :meth:`toarray` (or ``np.asarray(fir)``) the dense
    ``(T+1, rows, cols)`` array (only for small maps); ``shape`` and ``ndim``
    are those of the dense array. Results of networks above
    ``DENSE_MAPS_MAX_STATES`` states hold their maps in this form.

    Parameters
    ----------
    taps : sequence of sparse matrices or array_like
        The ``T + 1 >= 2`` coefficients, all of the same shape; each is
        converted to a float CSR array.

    Raises
    ------
    DimensionError
        Fewer than two coefficients, or coefficients of different shapes.
    InvalidValueError
        NaN or infinite entries.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.fir import SparseFIRMap
    >>> fir = SparseFIRMap([np.eye(3), 0.5 * np.eye(3)])
    >>> fir
    SparseFIRMap(shape=(2, 3, 3), nnz=6)
    >>> fir[1, 0, 0]
    0.5
    """

    def __init__(self, taps: Any) -> None:
        try:
            if isinstance(taps, (str, bytes)):
                raise TypeError
            taps = list(taps)
        except TypeError:
            raise InvalidTypeError(f"taps must be a sequence of matrices (the coefficients); got "
                                   f"{type(taps).__name__}.") from None
        taps = [
            t if isinstance(t, sp.csr_array) and t.dtype == np.float64 else sp.csr_array(
                as_matrix(t, f"taps[{k}]", allow_sparse=True), dtype=float)
            for k, t in enumerate(taps)
        ]
        if len(taps) < 2:
            raise DimensionError(f"an FIR map needs T+1 >= 2 coefficients; got {len(taps)}.")
        shape = taps[0].shape
        for t in taps:
            if t.shape != shape:
                raise DimensionError(f"every coefficient must have shape {shape}; got {t.shape}.")
            if t.nnz and not np.all(np.isfinite(t.data)):
                raise InvalidValueError("the FIR map has NaN or infinite entries.")
        self.taps = taps

    @property
    def shape(self) -> tuple[int, int, int]:
        """``(T+1, rows, cols)``, the shape of the dense array."""
        return (len(self.taps), *self.taps[0].shape)

    @property
    def nnz(self) -> int:
        """The number of stored entries over all coefficients."""
        return int(sum(t.nnz for t in self.taps))

    def __len__(self) -> int:
        return len(self.taps)

    ndim = 3

    def __getitem__(self, key: Any) -> Any:
        """``fir[tau]`` is the sparse tap; ``fir[tau, i, j]`` (or ``fir[tau, i]``) indexes into it."""
        if isinstance(key, tuple):
            if not key or len(key) > 3:
                raise IndexError(f"SparseFIRMap takes 1 to 3 indices (tau, row, col); got {len(key)}.")
            tau, rest = key[0], key[1:]
            if isinstance(tau, slice):
                raise IndexError("slice taus on SparseFIRMap.taps[...]; fir[tau, i, j] needs an integer tau.")
            tap = self.taps[tau]
            if not rest:
                return tap
            if len(rest) == 1:
                return tap[[rest[0]]].toarray()[0] if isinstance(rest[0], (int, np.integer)) else tap[rest[0]]
            out = tap[rest[0], rest[1]]
            return float(out) if np.ndim(out) == 0 else out
        return self.taps[key]

    def toarray(self) -> np.ndarray:
        """The dense ``(T+1, rows, cols)`` array."""
        return np.stack([t.toarray() for t in self.taps])

    def __array__(self, dtype=None, copy=None):
        out = self.toarray()
        return out if dtype is None else out.astype(dtype)

    def __repr__(self) -> str:
        return f"SparseFIRMap(shape={self.shape}, nnz={self.nnz})"


def as_fir(array: Any, name: str, *, min_taps: int = 1) -> np.ndarray:
    """A finite, read-only FIR coefficient array of shape ``(taps, rows, cols)``.

    The boundary check for FIR maps: ``array`` is copied to a float array,
    which must be 3-D with at least ``min_taps`` coefficients and finite.

    Parameters
    ----------
    array : array_like, shape ``(taps, rows, cols)``
    name : str
        The name of the map in error messages.
    min_taps : int, default 1
        The fewest coefficients allowed.

    Returns
    -------
    numpy.ndarray
        A read-only copy.

    Raises
    ------
    DimensionError
        Not 3-D, or fewer than ``min_taps`` coefficients.
    InvalidValueError
        NaN or infinite entries.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.fir import as_fir
    >>> as_fir(np.zeros((3, 2, 1)), "G").shape
    (3, 2, 1)
    """
    min_taps = as_count(min_taps, "min_taps")
    a = as_real_array(array, name, what="an FIR array (taps, rows, cols) of numbers")
    if a.ndim != 3 or a.shape[0] < min_taps:
        raise DimensionError(f"{name} must have shape (taps, rows, cols) with at least {min_taps} taps; got {a.shape}.")
    if not np.all(np.isfinite(a)):
        raise InvalidValueError(f"{name} has NaN or infinite entries.")
    return readonly(a)


def fir_array(value: Any, name: str) -> np.ndarray:
    """A dense ``(taps, rows, cols)`` float array of ``value``; a 2-D matrix is a single coefficient."""
    a = np.asarray(value, dtype=float) if isinstance(value, SparseFIRMap) else as_real_array(
        value, name, what="an FIR array (taps, rows, cols) of numbers")
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3:
        raise DimensionError(f"{name} must be an FIR array (taps, rows, cols); got shape {a.shape}.")
    return a


def fir_product(first: Any, /, *others: Any) -> np.ndarray:
    r"""The exact FIR (polynomial) product of FIR maps, left to right.

    For ``A`` with ``L_A`` coefficients ``(L_A, rows, k)`` and ``B`` with ``L_B``
    coefficients ``(L_B, k, cols)``, ``(A B)(z) = A(z) B(z)`` has the
    ``L_A + L_B - 1`` coefficients

    .. math:: (AB)[\tau] = \sum_{s=\max(0,\,\tau-L_B+1)}^{\min(\tau,\,L_A-1)} A[s]\, B[\tau - s],

    the matrix convolution of the two sequences (no truncation). More factors
    multiply in order: ``fir_product(A, B, C) = (A B) C``.

    Parameters
    ----------
    first, *others : array_like or SparseFIRMap
        FIR arrays ``(taps, rows, cols)``; a 2-D matrix counts as one
        coefficient (a constant map). A :class:`SparseFIRMap` is made dense.

    Returns
    -------
    numpy.ndarray, shape ``(sum of taps - count + 1, rows of first, cols of last)``

    Raises
    ------
    DimensionError
        A factor is not an FIR array, or the inner dimensions do not match.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.fir import fir_product
    >>> a = np.array([[[1.0]], [[1.0]]])  # 1 + z^-1
    >>> fir_product(a, a)[:, 0, 0]  # 1 + 2 z^-1 + z^-2
    array([1., 2., 1.])
    """
    out = fir_array(first, "the first factor")
    for index, factor in enumerate(others, start=2):
        f = fir_array(factor, f"factor {index}")
        if f.shape[1] != out.shape[2]:
            raise DimensionError(
                f"cannot multiply FIR maps: the product so far has {out.shape[2]} columns per coefficient, "
                f"factor {index} has {f.shape[1]} rows; the inner dimensions must agree."
            )
        res = np.zeros((out.shape[0] + f.shape[0] - 1, out.shape[1], f.shape[2]))
        with np.errstate(over="ignore", invalid="ignore"):
            for k in range(f.shape[0]):
                res[k : k + out.shape[0]] += out @ f[k]
        out = _finite(res, "the FIR product")
    return out


def stack_taps(fir: Any, start: int = 0, stop: int | None = None, *, sparse: bool = False) -> Any:
    r"""The coefficients ``F[start], ..., F[stop-1]`` side by side.

    .. math:: \begin{bmatrix} F[\text{start}] & F[\text{start}+1] & \cdots & F[\text{stop}-1] \end{bmatrix}

    a ``rows x ((stop - start) cols)`` matrix: multiplied by the stacked past
    ``[u[t-start]; ...; u[t-stop+1]]`` it gives that part of the convolution.
    Coefficients past the end of the map are zero (an FIR map vanishes after
    its last tap), so ``stop`` may exceed ``taps`` to zero-pad.

    Parameters
    ----------
    fir : array_like or SparseFIRMap, shape ``(taps, rows, cols)``
    start : int, default 0
    stop : int, optional
        One past the last coefficient; ``taps`` when omitted. ``stop >= start``.
    sparse : bool, default False
        Return a ``scipy.sparse`` CSR array instead of a dense one. A
        :class:`SparseFIRMap` is stacked sparsely either way (and made dense
        only when ``sparse`` is false).

    Returns
    -------
    numpy.ndarray or scipy.sparse.csr_array

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.fir import stack_taps
    >>> f = np.arange(8.0).reshape(2, 2, 2)
    >>> stack_taps(f)
    array([[0., 1., 4., 5.],
           [2., 3., 6., 7.]])
    >>> stack_taps(f, 1, 3).shape  # F[1], then a zero block
    (2, 4)
    """
    if not isinstance(sparse, (bool, np.bool_)):
        raise InvalidValueError(f"sparse must be True or False; got {sparse!r}.")
    if isinstance(fir, SparseFIRMap):
        taps, rows, cols = fir.shape
        blocks = list(fir.taps)
    else:
        fir = as_real_array(fir, "fir", what="an FIR array (taps, rows, cols) of numbers")
        if fir.ndim != 3:
            raise DimensionError(f"fir must have shape (taps, rows, cols); got {fir.shape}.")
        taps, rows, cols = fir.shape
        blocks = None
    start = as_count(start, "start")
    stop = taps if stop is None else as_count(stop, "stop")
    if stop < start:
        raise InvalidValueError(f"stop must be >= start; got start={start}, stop={stop}.")
    pad = max(stop - max(start, taps), 0)
    if blocks is not None:
        chosen = blocks[start:stop] + [sp.csr_array((rows, cols))] * pad
        out = sp.csr_array(sp.hstack(chosen, format="csr")) if chosen else sp.csr_array((rows, 0))
        return out if sparse else out.toarray()
    chosen = list(fir[start:stop]) + [np.zeros((rows, cols))] * pad
    out = np.concatenate(chosen, axis=1) if chosen else np.zeros((rows, 0))
    return sp.csr_array(out) if sparse else out


def markov_parameters(A: Any, B: Any, C: Any, D: Any, taps: int) -> np.ndarray:
    r"""The first ``taps`` Markov parameters (impulse-response coefficients) of a state-space system.

    For ``x[t+1] = A x[t] + B u[t]``, ``y[t] = C x[t] + D u[t]``,

    .. math:: G[0] = D, \qquad G[k] = C A^{k-1} B \quad (k \ge 1),

    i.e. ``[D, CB, CAB, CA^2B, ...]``, the FIR truncation of the transfer
    function ``C (zI - A)^{-1} B + D``.

    Parameters
    ----------
    A, B, C, D : array_like or scipy.sparse matrix
        Shapes ``(n, n)``, ``(n, m)``, ``(p, n)``, ``(p, m)``; sparse ``A``
        and ``C`` stay sparse (``B`` is made dense: the products are dense).
    taps : int
        The number of coefficients, ``>= 0``.

    Returns
    -------
    numpy.ndarray, shape ``(taps, p, m)``

    Raises
    ------
    DimensionError
        The matrices do not fit together.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.fir import markov_parameters
    >>> markov_parameters([[0.5]], [[1.0]], [[2.0]], [[0.0]], 4)[:, 0, 0]
    array([0. , 2. , 1. , 0.5])
    """
    taps = as_count(taps, "taps")
    a = as_matrix(A, "A", allow_sparse=True)
    n = a.shape[0]
    if a.shape != (n, n):
        raise DimensionError(f"A must be square; got {a.shape}.")
    d = as_matrix(D, "D")
    p, m = d.shape
    b = as_matrix(B, "B", shape=(n, m))
    c = as_matrix(C, "C", shape=(p, n), allow_sparse=True)
    check_memory(8.0 * taps * p * m, f"{taps} Markov parameters of a {p} x {m} system", advice="Use fewer taps.")
    with np.errstate(over="ignore", invalid="ignore"):
        out = impulse_coefficients(a, b, c, d, taps)
    if not np.isfinite(out).all():
        bad = int(np.argmax(~np.isfinite(out).reshape(taps, -1).all(axis=1)))
        raise InvalidValueError(f"the impulse response overflows floating point by coefficient {bad} (A is unstable "
                                f"or its entries too large); ask for fewer taps than {taps}.")
    return out


def impulse_coefficients(a: Any, b: Any, c: Any, d: np.ndarray, taps: int) -> np.ndarray:
    """``[D, CB, CAB, ...]`` of checked matrices, without the overflow check (callers that refuse it their way)."""
    out = np.zeros((taps, *d.shape))
    if taps:
        out[0] = d
    ab = b
    for k in range(1, taps):
        out[k] = c @ ab
        if k < taps - 1:
            ab = a @ ab
    return out


def _dense_coefficients(coefficients: Any) -> np.ndarray:
    if isinstance(coefficients, SparseFIRMap):
        return coefficients.toarray()
    g = as_real_array(coefficients, "coefficients", what="an FIR array (taps, rows, cols) of numbers")
    if g.ndim != 3:
        raise DimensionError(f"coefficients must have shape (taps, rows, cols); got {g.shape}.")
    if not np.all(np.isfinite(g)):
        raise InvalidValueError("coefficients has NaN or infinite entries.")
    return g


def _finite(value: Any, what: str) -> Any:
    """``value`` if finite; an overflow of finite inputs (entries near the float limit) is a typed error."""
    if not np.all(np.isfinite(value)):
        raise InvalidValueError(f"{what} overflows the float range: its inputs have entries too large (near "
                                f"{np.finfo(float).max:.3g}); rescale them.")
    return value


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
