r"""The numbers of the D-Phi iteration: the robustness matrix, the scaled bound and the D step.

For state-feedback maps :math:`\Phi_x, \Phi_u` and a regulated output
:math:`z = H_x x + H_u u`, the robustness matrix is the entry-wise sum

.. math:: M(\Phi) = \sum_{\tau} \big| H_x \Phi_x[\tau] + H_u \Phi_u[\tau] \big|,

and the robust-stability bound of a positive diagonal scaling :math:`D` is
:math:`\|D M D^{-1}\|` in one of :data:`ROBUSTNESS_NORMS` (see :mod:`slspy.synthesis.sls.robust_dphi`, whose
workflow uses them). Plain numpy and scipy: nothing here builds an SLS problem.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_choice, as_matrix, readonly
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError, SolverError

__all__ = ["ROBUSTNESS_NORMS", "robustness_matrix", "scaled_bound", "d_step", "as_norm", "as_scaling",
           "robustness_weights"]

#: The norms of :math:`D M D^{-1}` the D-Phi iteration knows (SLS-MATLAB's ``StabType.Nu``, ``.L1``, ``.LInf``).
ROBUSTNESS_NORMS = ("nu", "l1", "linf")

# log-scalings are kept in [-_LOG_SCALE_MAX, _LOG_SCALE_MAX]: an acyclic M has its infimum only as D degenerates
_LOG_SCALE_MAX = 30.0


def as_norm(norm: Any) -> str:
    """``norm`` checked to be one of :data:`ROBUSTNESS_NORMS` (:class:`~slspy.InvalidValueError` otherwise)."""
    return as_choice(norm, "norm", ROBUSTNESS_NORMS)


def _as_taps(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InvalidTypeError(f"{name} must be a numeric array (taps, rows, cols); got {type(value).__name__}.") \
            from None
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3:
        raise DimensionError(f"{name} must be an array (taps, rows, cols); got shape {arr.shape}.")
    if not np.all(np.isfinite(arr)):
        raise InvalidValueError(f"{name} contains NaN or infinite entries; every tap must be finite.")
    return arr


def robustness_weights(n: int, m: int, Hx: Any, Hu: Any) -> tuple[np.ndarray, np.ndarray]:
    """``Hx`` (default I) and ``Hu`` checked: ``Hx`` is ``n x n`` (D acts on both sides of M), ``Hu`` is ``n x m``."""
    Hx = np.eye(n) if Hx is None else np.asarray(as_matrix(Hx, "Hx"))
    if Hx.shape != (n, n):
        raise DimensionError(f"Hx must be n_states x n_states = {(n, n)} (D M D^-1 needs a square M); got "
                             f"{Hx.shape}. Pass an Hx with one row per state.")
    if Hu is None:
        raise InvalidValueError("Hu is required (the toolbox's example uses Hu = B2: per-node self uncertainty).")
    Hu = np.asarray(as_matrix(Hu, "Hu"))
    if Hu.shape != (n, m):
        raise DimensionError(f"Hu must be n_states x n_inputs = {(n, m)}; got {Hu.shape}.")
    return Hx, Hu


def robustness_matrix(phi_x: Any, phi_u: Any, *, Hx: Any = None, Hu: Any) -> np.ndarray:
    r"""The robustness matrix :math:`M = \sum_\tau |H_x \Phi_x[\tau] + H_u \Phi_u[\tau]|` (entry-wise).

    Parameters
    ----------
    phi_x, phi_u : array_like
        The maps as ``(taps, n, n)`` and ``(taps, m, n)`` (slspy's ``result.maps["x"]``,
        ``result.maps["u"]``; any tap indexing, the sum runs over all of them).
    Hx : array_like, optional
        ``n x n`` (default the identity).
    Hu : array_like
        ``n x m``.

    Returns
    -------
    ndarray
        ``(n, n)``, non-negative.

    See Also
    --------
    scaled_bound : the bound computed from it.
    ScaledRobustnessBound : the bound as a synthesis constraint.

    Examples
    --------
    >>> import numpy as np
    >>> robustness_matrix(np.array([np.eye(2), -np.eye(2)]), np.zeros((2, 1, 2)), Hu=np.ones((2, 1)))
    array([[2., 0.],
           [0., 2.]])
    """
    px, pu = _as_taps(phi_x, "phi_x"), _as_taps(phi_u, "phi_u")
    if px.shape[1] != px.shape[2] or pu.shape[2] != px.shape[2] or pu.shape[0] != px.shape[0]:
        raise DimensionError(f"phi_x must be (taps, n, n) and phi_u (taps, m, n) with the same taps; got {px.shape} "
                             f"and {pu.shape}.")
    Hx, Hu = robustness_weights(px.shape[1], pu.shape[1], Hx, Hu)
    return np.abs(np.einsum("ij,tjk->tik", Hx, px) + np.einsum("ij,tjk->tik", Hu, pu)).sum(axis=0)


def _as_robustness_matrix(M: Any) -> np.ndarray:
    M = np.asarray(as_matrix(M, "M"))
    if M.shape[0] != M.shape[1]:
        raise DimensionError(f"M must be square (n x n); got {M.shape}.")
    if np.any(M < 0):
        raise InvalidValueError("M must be entry-wise non-negative (a sum of absolute values); got negative "
                                "entries. Build it with robustness_matrix().")
    return M


def as_scaling(scaling: Any, n: int) -> np.ndarray:
    """The diagonal of ``D`` (``None``: ones) checked: ``n`` positive entries."""
    if scaling is None:
        return np.ones(n)
    d = np.asarray(as_matrix(scaling, "scaling")).ravel()
    if d.size != n:
        raise DimensionError(f"scaling must hold the {n} diagonal entries of D; got {d.size}.")
    if np.any(d <= 0):
        raise InvalidValueError("scaling (the diagonal of D) must be positive; got entries <= 0.")
    return d


def scaled_bound(M: Any, scaling: Any = None, *, norm: str) -> float:
    r"""The robust-stability bound :math:`\|D M D^{-1}\|` (SLS-MATLAB's ``get_bound``).

    Parameters
    ----------
    M : array_like
        The ``n x n`` non-negative robustness matrix (:func:`robustness_matrix`).
    scaling : array_like, optional
        The positive diagonal of ``D`` (default ones).
    norm : {"nu", "l1", "linf"}
        Largest entry, largest row sum or largest column sum.

    See Also
    --------
    robustness_matrix : the matrix ``M``.
    d_step : the scaling that minimizes it.

    Examples
    --------
    >>> scaled_bound([[1.0, 4.0], [1.0, 1.0]], [0.5, 1.0], norm="nu")
    2.0
    """
    norm = as_norm(norm)
    M = _as_robustness_matrix(M)
    d = as_scaling(scaling, M.shape[0])
    S = d[:, None] * M / d[None, :]
    if norm == "nu":
        return float(S.max())
    return float(S.sum(axis=1 if norm == "l1" else 0).max())


def _perron_vector(M: np.ndarray) -> np.ndarray:
    """A positive right Perron vector of the non-negative ``M`` (of a slightly perturbed ``M`` if it is reducible)."""
    n = M.shape[0]
    top = float(M.max(initial=0.0))
    if top == 0:
        return np.ones(n)
    for eps in (0.0, 1e-12, 1e-9, 1e-6):
        values, vectors = np.linalg.eig(M + eps * top)
        v = np.abs(np.real(vectors[:, int(np.argmax(np.real(values)))]))
        if v.min() > 1e-12 * v.max():
            return v / v.max()
    return np.ones(n)  # pragma: no cover - eps = 1e-6 makes M positive, whose Perron vector is positive


def _nu_scaling(M: np.ndarray) -> np.ndarray:
    """``argmin_D max_ij d_i M_ij / d_j``: linear programs in ``l = log d`` (the toolbox's geometric program).

    ``min eta`` subject to ``log M_ij + l_i - l_j <= eta`` for ``M_ij > 0``, ``i != j`` (the diagonal is not
    scaled); its optimum is the largest geometric cycle mean of ``M``. The minimizer is not unique (only the
    critical cycles are pinned), so the rest is made as small as possible too, lexicographically: the entries
    whose multiplier is positive are tight in every optimum and are fixed at ``eta``, and the next program
    minimizes the largest of the others, until every entry is fixed. This canonical ``D`` does not depend on
    the LP solver's choice of vertex.
    """
    from scipy.optimize import linprog

    n = M.shape[0]
    top = float(M.max(initial=0.0))
    rows, cols = np.nonzero((M > 1e-14 * top) & ~np.eye(n, dtype=bool))
    if rows.size == 0:
        return np.ones(n)
    logm = np.log(M[rows, cols] / top)  # relative to the largest entry: well scaled
    k = rows.size
    # variables [eta, l_0 .. l_{n-1}]; row r: l_i - l_j - eta <= -log M_ij (eta dropped once the entry is fixed)
    L = sp.csr_array((np.r_[np.ones(k), -np.ones(k)], (np.r_[np.arange(k), np.arange(k)], np.r_[rows, cols] + 1)),
                     shape=(k, n + 1))
    level = np.full(k, np.nan)  # the fixed value of log(d_i M_ij / d_j), once known
    c = np.zeros(n + 1)
    c[0] = 1.0
    bounds = [(None, None)] + [(-_LOG_SCALE_MAX, _LOG_SCALE_MAX)] * n
    x = np.zeros(n + 1)
    for _ in range(k):
        free = np.isnan(level)
        if not free.any():
            break
        eta_col = sp.csr_array((-np.ones(int(free.sum())), (np.flatnonzero(free), np.zeros(int(free.sum()), int))),
                               shape=(k, n + 1))
        b = np.where(free, -logm, level - logm)
        res = linprog(c, A_ub=L + eta_col, b_ub=b, bounds=bounds, method="highs")
        if res.status != 0:  # pragma: no cover - the programs are feasible and bounded
            raise SolverError(f"the Nu D-step linear program failed ({res.message}).")
        x = res.x
        critical = free & (np.abs(res.ineqlin.marginals) > 1e-9)
        if not critical.any():  # pragma: no cover - the multipliers of the free rows sum to one
            critical = free & (L @ x + logm >= x[0] - 1e-9)
        level[critical] = x[0]
    log_d = x[1:] - x[1:].mean()
    return np.exp(log_d)


def d_step(M: Any, *, norm: str) -> tuple[np.ndarray, float]:
    r"""The D step: a positive diagonal ``D`` minimizing :math:`\|D M D^{-1}\|` and the bound it gives.

    ``"nu"``
        exact, by the linear program in :math:`l = \log d` of SLS-MATLAB's
        geometric program (:math:`\min \eta` s.t. :math:`\log M_{ij} + l_i - l_j \le \eta`);
        its optimum is the largest geometric cycle mean of ``M``.
    ``"l1"`` / ``"linf"``
        the Perron vector (right for ``"l1"``: :math:`D = \mathrm{diag}(v)^{-1}`, left for
        ``"linf"``: :math:`D = \mathrm{diag}(w)`), for which every row (column) sum of
        :math:`D M D^{-1}` is the spectral radius :math:`\rho(M)`, the infimum over ``D``.
        A reducible ``M`` has a Perron vector with zeros; then that of
        ``M + eps max(M) 11'`` (smallest ``eps`` in 1e-12, 1e-9, 1e-6 that makes it positive) is used,
        and the bound is at most :math:`\rho(M) + n\,\epsilon \max M`.

    Parameters
    ----------
    M : array_like
        The ``n x n`` non-negative robustness matrix (:func:`robustness_matrix`).
    norm : {"nu", "l1", "linf"}

    Returns
    -------
    scaling : ndarray
        The diagonal of ``D`` (positive, read-only).
    bound : float
        :func:`scaled_bound` of ``M`` with that ``D``.

    See Also
    --------
    scaled_bound : the bound it minimizes.
    dphi_iteration : alternates it with the Phi step.

    Examples
    --------
    >>> d, bound = d_step([[0.0, 4.0], [1.0, 0.0]], norm="l1")
    >>> round(bound, 12)  # the spectral radius
    2.0
    """
    norm = as_norm(norm)
    M = _as_robustness_matrix(M)
    if norm == "nu":
        d = _nu_scaling(M)
    elif norm == "l1":
        d = 1.0 / _perron_vector(M)
    else:
        d = _perron_vector(M.T)
    d = d / d.max()
    return readonly(d), scaled_bound(M, d, norm=norm)

