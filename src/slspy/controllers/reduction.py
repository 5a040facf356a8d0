r"""Balanced truncation of a stable discrete-time realization (square-root method; numpy only, no slycot).

For a realization ``(A, B, C, D)`` with ``A`` Schur stable (every eigenvalue
inside the unit circle), the controllability and observability Gramians solve

.. math::

    P = A P A^\top + B B^\top, \qquad Q = A^\top Q A + C^\top C,

and the Hankel singular values are ``sigma_i = sqrt(lambda_i(P Q))``, in
decreasing order. Keeping the ``r`` states of a balanced realization with the
largest ``sigma_i`` gives a stable reduced model ``G_r`` with

.. math::

    \| G - G_r \|_\infty \le 2 \sum_{i > r} \sigma_i

in discrete time as in continuous time (Enns 1984; Al-Saggaf and Franklin
1987). The sum runs over the discarded values counted with multiplicity, an
upper bound of the sharper sum over distinct values.

The Gramians are summed by squared Smith iteration
(``P <- P + A_j P A_j'``, ``A_j <- A_j^2``), whose termination certifies
stability. The square-root method never forms the balancing transformation from ``P Q``:
with factors ``P = L_c L_c^T`` and ``Q = L_o L_o^T`` and the SVD
``L_o^T L_c = U \Sigma V^T``, the projections are
``T_r = L_c V_r \Sigma_r^{-1/2}`` and ``W_r = \Sigma_r^{-1/2} U_r^T L_o^T``
(``W_r T_r = I``), and ``(A_r, B_r, C_r, D) = (W_r A T_r, W_r B, C T_r, D)``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from slspy import _validation
from slspy._validation import as_count, as_matrix, as_positive_float, check_memory, readonly
from slspy.exceptions import DimensionError, InvalidValueError, NotSupportedError

__all__ = ["BalancedTruncation", "balanced_truncation", "reduction_memory_estimate"]

#: Dense ``k x k`` float arrays alive at the peak of a reduction of ``k`` states: the state matrix and its
#: square, both Gramians with their products' temporaries, the two factors, their product and the SVD's factors.
_COPIES = 16
#: Squarings of A in the Gramian iteration: A^(2^64) of a matrix with spectral radius 1 - 1e-18 has decayed.
_MAX_SQUARINGS = 64


def reduction_memory_estimate(n_states: int, n_inputs: int, n_outputs: int) -> float:
    """Bytes a balanced truncation of an ``n_states``-state realization needs at its peak.

    ``8 (16 k^2 + 4 k (n_inputs + n_outputs))`` for ``k = n_states``: sixteen
    dense ``k x k`` arrays (the state matrix and its squares, the two Gramians
    and their temporaries, their factors, the SVD's factors) and the
    input and output matrices with their transformed copies. The work grows as
    ``k^3`` (a few tens of ``k^3`` flops).
    """
    k = float(n_states)
    return 8.0 * (_COPIES * k * k + 4.0 * k * (n_inputs + n_outputs))


def check_reduction_memory(what: str, *, n_states: int, n_inputs: int, n_outputs: int,
                           max_bytes: float | None) -> None:
    """Raise :class:`~slspy.ResourceLimitError` before a reduction that would not fit in ``max_bytes``."""
    needed = reduction_memory_estimate(n_states, n_inputs, n_outputs)
    limit = None if max_bytes is None else as_positive_float(max_bytes, "max_bytes")
    available = _validation.available_memory() if limit is None else limit
    fit = int(math.sqrt(max(available, 0.0) / (8.0 * _COPIES))) if math.isfinite(available) else n_states
    check_memory(
        needed,
        f"balanced truncation of {what} ({n_states} states; dense Gramians of {n_states} x {n_states})",
        limit=limit,
        advice=(
            f"About {fit} states fit. Reduce a smaller realization (a shorter horizon, a smaller plant), or pass "
            "max_bytes= if that memory really is there."
        ),
    )


@dataclasses.dataclass(frozen=True)
class BalancedTruncation:
    """A reduced realization from :func:`balanced_truncation` and what it discarded.

    Attributes
    ----------
    A, B, C, D : ndarray
        The reduced realization (``order`` states; ``D`` unchanged), read-only.
    hankel_singular_values : ndarray, shape ``(full_order,)``
        Every Hankel singular value of the full realization, in decreasing order (read-only).
    order : int
        Number of states kept.
    error_bound : float
        ``2 * sum(hankel_singular_values[order:])``, a bound on the H-infinity norm
        ``max_w ||G(e^{jw}) - G_r(e^{jw})||_2`` of the error; 0 when nothing was discarded.

    See Also
    --------
    balanced_truncation : computes one.
    slspy.controllers.StateSpaceController : its ``reduction`` attribute holds one.

    Examples
    --------
    The bound is twice the sum of the discarded Hankel singular values:

    >>> import numpy as np
    >>> import slspy
    >>> reduced = slspy.balanced_truncation(np.diag([0.5, 0.1, 0.01]), np.ones((3, 1)), np.ones((1, 3)), order=1)
    >>> reduced.A.shape, bool(np.isclose(reduced.error_bound, 2 * reduced.hankel_singular_values[1:].sum()))
    ((1, 1), True)
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    hankel_singular_values: np.ndarray
    order: int
    error_bound: float

    def __post_init__(self) -> None:
        r = self.order
        if self.A.shape != (r, r) or self.B.shape[0] != r or self.C.shape[1] != r:
            raise DimensionError(
                f"a reduced realization of order {r} needs A ({r}, {r}), B ({r}, .) and C (., {r}); got "
                f"{self.A.shape}, {self.B.shape} and {self.C.shape}."
            )
        if not (0 <= r <= self.hankel_singular_values.size):
            raise InvalidValueError(f"order {r} is not between 0 and {self.hankel_singular_values.size}.")
        if not (math.isfinite(self.error_bound) and self.error_bound >= 0):
            raise InvalidValueError(f"error_bound must be finite and >= 0; got {self.error_bound}.")
        for name in ("A", "B", "C", "D", "hankel_singular_values"):
            readonly(getattr(self, name))

    @property
    def full_order(self) -> int:
        """Number of states of the realization that was reduced."""
        return int(self.hankel_singular_values.size)


def _psd_factor(gramian: np.ndarray, name: str) -> np.ndarray:
    """A square factor ``L`` with ``L L^T = gramian`` (eigen-decomposition: the Gramian may be singular).

    A Gramian with a clearly negative eigenvalue means the realization is not
    stable (Lyapunov's theorem: a reachable or observable mode outside the unit
    circle makes the solution indefinite).
    """
    sym = 0.5 * (gramian + gramian.T)
    values, vectors = np.linalg.eigh(sym)
    scale = float(np.max(np.abs(values))) if values.size else 0.0
    if values.size and values[0] < -1e-7 * max(scale, np.finfo(float).tiny):
        raise NotSupportedError(
            f"the {name} Gramian of the realization is indefinite (eigenvalue {values[0]:.3g} against "
            f"{scale:.3g}): the state matrix A has an eigenvalue on or outside the unit circle, and balanced "
            "truncation needs a stable realization. Reduce a stable controller (check the closed loop design), "
            "or export the full realization (order=None, tol=None)."
        )
    return vectors * np.sqrt(np.clip(values, 0.0, None))


def _gramians(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``P = sum_k A^k B B' A'^k`` and ``Q = sum_k A'^k C' C A^k`` by squared Smith iteration, stability checked.

    ``P_{j+1} = P_j + A_j P_j A_j'`` with ``A_{j+1} = A_j^2`` sums the first
    ``2^(j+1)`` terms; it stops when ``||A^(2^j)||_F <= 1e-9`` (what is left is
    below ``1e-18`` of the sum). That this happens is the stability test, with
    no eigenvalue computation: a nilpotent realization (the FIR controllers')
    ends after ``log2`` of its nilpotency index, whatever its computed
    eigenvalues say, and ``||A^(2^j)||`` cannot fall below ``rho(A)^(2^j)``, so
    an eigenvalue on or outside the unit circle never ends it.
    """
    P, Q, Ak = B @ B.T, C.T @ C, A.copy()
    for j in range(_MAX_SQUARINGS):
        with np.errstate(over="ignore", invalid="ignore"):  # an unstable A overflows: refused below
            P = P + Ak @ P @ Ak.T
            Q = Q + Ak.T @ Q @ Ak
            Ak = Ak @ Ak
            size = float(np.linalg.norm(Ak))
        if size <= 1e-9 and np.isfinite(P).all() and np.isfinite(Q).all():
            return P, Q
        if not np.isfinite(size) or size > 1e100 or (j >= 30 and size >= 1.0):
            break
    raise NotSupportedError(
        f"the state matrix A is not stable: ||A^k|| does not decay (||A^(2^{j + 1})|| = {size:.3g}), so it has an "
        "eigenvalue on, outside or within about 1e-9 of the unit circle, and balanced truncation needs a stable "
        "realization. Reduce a stable controller, or export the full realization (order=None, tol=None)."
    )


def _choose_order(sigma: np.ndarray, order: int | None, tol: float | None, rank: int) -> int:
    """The number of states to keep; ``sigma.size`` means "the realization unchanged"."""
    k = sigma.size
    tails = 2.0 * np.concatenate([np.cumsum(sigma[::-1])[::-1], [0.0]])  # tails[r] = 2 sum_{i >= r} sigma_i
    if order is not None:
        r = order
    elif tol is None:
        r = rank
    else:
        r = int(np.flatnonzero(tails <= tol)[0])
    if r < k:
        # a state with a numerically zero Hankel singular value cannot be balanced (its scaling is 1/sqrt(0))
        r = min(r, rank)
        if tol is not None and tails[r] > tol:
            r = k
    return r


def balanced_truncation(
    A: Any,
    B: Any,
    C: Any,
    D: Any = None,
    *,
    order: int | None = None,
    tol: float | None = None,
    max_bytes: float | None = None,
) -> BalancedTruncation:
    r"""Reduce the stable realization ``(A, B, C, D)`` by balanced truncation (square-root method).

    The Gramians are the sums ``sum_k A^k B B' A'^k`` and ``sum_k A'^k C' C A^k``,
    by squared Smith iteration (a few dense products; its termination is the
    stability test, see below), their square factors come from a symmetric eigen-decomposition (a Gramian of a
    non-minimal realization is singular, so Cholesky would fail), and the
    Hankel singular values from the SVD of the product of the factors (see
    :mod:`slspy.controllers.reduction`). The reduced model is stable, and
    ``result.error_bound = 2 * sum(discarded Hankel singular values)`` bounds
    ``max_w ||G(e^{jw}) - G_r(e^{jw})||_2``.

    Parameters
    ----------
    A, B, C : array_like
        ``(k, k)``, ``(k, n_in)`` and ``(n_out, k)``; ``A`` must be Schur stable.
    D : array_like, optional
        ``(n_out, n_in)``, kept as it is; default zero.
    order : int, optional
        Number of states to keep, ``0 <= order <= k``. ``order = k`` returns the
        realization unchanged with bound 0.
    tol : float, optional
        Keep the fewest states whose bound ``2 sum_{i > r} sigma_i`` is at most
        ``tol`` (``tol >= 0``). Pass ``order`` or ``tol``, not both; with
        neither, the states whose Hankel singular value is numerically zero
        (at most ``k * eps * sigma_1``: unreachable or unobservable) are dropped.
        The computed values below about ``1e-8 sigma_1`` are at the rounding
        level of the Gramians, so a ``tol`` below that keeps states that carry
        only rounding.
    max_bytes : float, optional
        Memory allowed (default: what the machine has available now); the dense
        Gramians and factors need about ``8 * 16 k^2`` bytes
        (:func:`reduction_memory_estimate`), checked before anything is allocated.

    Returns
    -------
    BalancedTruncation
        The reduced ``A, B, C, D``, all the Hankel singular values, the order kept and the error bound.
        When ``order`` asks for more states than have a numerically non-zero
        Hankel singular value (but fewer than ``k``), only those are kept
        (the others carry nothing of ``G``; their values still count in the bound).

    Raises
    ------
    InvalidTypeError, InvalidValueError
        ``order`` is not an integer in ``[0, k]``, ``tol`` is not a finite number ``>= 0``, both are given,
        or a matrix has NaN entries.
    DimensionError
        The matrices do not fit together.
    NotSupportedError
        ``A`` is not stable: ``||A^k||`` does not decay. Computed eigenvalues are
        not used for this: those of a large nilpotent matrix are spread by rounding.
    ResourceLimitError
        The dense Gramians would not fit in ``max_bytes``.

    See Also
    --------
    BalancedTruncation : the result.
    slspy.controllers.StateSpaceController : ``to_statespace(order=...)`` of a controller reduces with it.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.controllers import balanced_truncation
    >>> A = np.diag([0.9, 0.5, 0.01])
    >>> B = np.ones((3, 1)); C = np.ones((1, 3))
    >>> red = balanced_truncation(A, B, C, order=2)
    >>> red.order, red.A.shape, round(red.error_bound, 3)  # 2 * (the third Hankel singular value)
    (2, (2, 2), 0.192)
    """
    a = as_matrix(A, "A")
    k = a.shape[0]
    if a.shape != (k, k):
        raise DimensionError(f"A must be square; got {a.shape}.")
    b = as_matrix(B, "B")
    c = as_matrix(C, "C")
    if b.shape[0] != k or c.shape[1] != k:
        raise DimensionError(
            f"B must have {k} rows and C {k} columns (the states of A); got B {b.shape} and C {c.shape}."
        )
    n_in, n_out = b.shape[1], c.shape[0]
    d = np.zeros((n_out, n_in)) if D is None else as_matrix(D, "D", shape=(n_out, n_in))
    order, tol = check_order_arguments(order, tol, k)
    check_reduction_memory("a realization", n_states=k, n_inputs=n_in, n_outputs=n_out, max_bytes=max_bytes)
    if k == 0:
        return BalancedTruncation(A=np.array(a), B=np.array(b), C=np.array(c), D=np.array(d),
                                  hankel_singular_values=np.zeros(0), order=0, error_bound=0.0)
    P, Q = _gramians(a, b, c)
    Lc = _psd_factor(P, "controllability")
    Lo = _psd_factor(Q, "observability")
    U, sigma, Vt = np.linalg.svd(Lo.T @ Lc)
    rank = int(np.count_nonzero(sigma > k * np.finfo(float).eps * sigma[0])) if sigma[0] > 0 else 0
    r = _choose_order(sigma, order, tol, rank)
    if r == k:  # nothing discarded: the realization itself, exactly
        return BalancedTruncation(A=np.array(a), B=np.array(b), C=np.array(c), D=np.array(d),
                                  hankel_singular_values=sigma, order=k, error_bound=0.0)
    scale = 1.0 / np.sqrt(sigma[:r])
    T = (Lc @ Vt[:r].T) * scale  # k x r
    W = (U[:, :r].T @ Lo.T) * scale[:, None]  # r x k
    bound = float(2.0 * np.sum(sigma[r:]))
    return BalancedTruncation(A=W @ a @ T, B=W @ b, C=c @ T, D=np.array(d), hankel_singular_values=sigma,
                              order=r, error_bound=bound)


def check_order_arguments(order: Any, tol: Any, n_states: int) -> tuple[int | None, float | None]:
    """``(order, tol)`` checked against a realization of ``n_states`` states (typed errors before anything is built)."""
    if order is not None and tol is not None:
        raise InvalidValueError(
            f"pass order= or tol=, not both; got order={order!r} and tol={tol!r}. order fixes the number of "
            "states, tol the largest error bound allowed."
        )
    if order is not None:
        order = as_count(order, "order")
        if order > n_states:
            raise InvalidValueError(
                f"order={order} is more than the {n_states} states of the realization; pass an order between 0 "
                f"and {n_states} (or tol= for an error bound)."
            )
    if tol is not None:
        tol = as_positive_float(tol, "tol", allow_zero=True)
    return order, tol
