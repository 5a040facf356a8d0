"""Controllability of ``(A, B)`` for FIR synthesis: the uncontrollable modes and the deadbeat index.

Numerically stable tests on the controllability staircase (no powers of ``A``
in the range computations), ``O(n^3)`` dense linear algebra. The SLS
diagnostics (:mod:`slspy.synthesis.sls.diagnostics`) use them to explain an
infeasible problem; the duals ``(A', C')`` give observability.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module

la = lazy_module("scipy.linalg")

__all__ = ["uncontrollable_modes", "deadbeat_index"]


def _dense(M: Any) -> np.ndarray:
    return M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float)

def _staircase(A: np.ndarray, B: np.ndarray) -> list[np.ndarray]:
    """Orthonormal blocks ``Q_1, Q_2, ...`` with ``span(Q_1..Q_k) = span(B, AB, ..., A^(k-1) B)``.

    The controllability staircase: each block is ``A`` applied to the last
    block only, orthogonalized (twice) against all earlier ones, its rank
    decided by an SVD relative to ``||A||`` and the unit-normalized columns
    of ``B`` (the range does not depend on their scale). Numerically stable
    (no powers of ``A``) and ``O(n^3)`` in all.
    """
    n = A.shape[0]
    if B.size:  # only the range of B matters: unit columns, so that a B2 of 1e-8 is judged as well as one of 1
        norms = np.linalg.norm(B, axis=0)
        B = B[:, norms > 0] / norms[norms > 0]
    tol = 1e-10 * max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)) if B.size else 0.0)
    blocks: list[np.ndarray] = []
    basis = np.zeros((n, 0))
    new = B
    while basis.shape[1] < n:
        new = new - basis @ (basis.T @ new)
        new = new - basis @ (basis.T @ new)
        if new.size == 0:
            break
        u, sv, _ = np.linalg.svd(new, full_matrices=False)
        block = u[:, sv > tol]
        if block.shape[1] == 0:
            break
        blocks.append(block)
        basis = np.hstack([basis, block])
        new = A @ block
    return blocks

def uncontrollable_modes(A: Any, B: Any) -> list[tuple[complex, np.ndarray]]:
    """The non-zero eigenvalues of ``A`` on the uncontrollable subspace of ``(A, B)``, each with its weight per state.

    The controllable subspace comes from :func:`_staircase`; ``A`` restricted
    to its orthogonal complement carries the uncontrollable modes. Zero
    (nilpotent) modes are harmless for FIR synthesis and left out.

    See Also
    --------
    deadbeat_index : how many steps drive every state to zero.
    slspy.sls.locality_feasibility : explains an infeasible SLS problem with these modes.

    Examples
    --------
    ``B`` reaches only the first state: the mode ``2`` of the second is uncontrollable (and only the second
    state carries it); a ``B`` that reaches both leaves none:

    >>> import numpy as np
    >>> from slspy.analysis import uncontrollable_modes
    >>> A = np.diag([0.5, 2.0])
    >>> [(mode, weight.round(12).tolist()) for mode, weight in uncontrollable_modes(A, [[1.0], [0.0]])]
    [((2+0j), [0.0, 1.0])]
    >>> uncontrollable_modes(A, [[1.0], [1.0]])
    []
    """
    A, B = _dense(A), _dense(B)
    n = A.shape[0]
    blocks = _staircase(A, B)
    Q = np.hstack(blocks) if blocks else np.zeros((n, 0))
    if Q.shape[1] == n:
        return []
    perp = la.null_space(Q.T) if Q.shape[1] else np.eye(n)
    values, vectors = np.linalg.eig(perp.T @ A @ perp)
    scale = max(1.0, float(np.linalg.norm(A, 2)))
    out = []
    for lam, vec in zip(values, vectors.T):
        if abs(lam) > 1e-8 * scale:
            weight = np.abs(perp @ vec)
            out.append((complex(lam), weight / max(weight.max(), 1e-300)))
    return out

def deadbeat_index(A: Any, B: Any, *, limit: int, start: int = 0) -> int | None:
    """The smallest ``k <= limit`` such that every state can be driven to 0 in ``k`` steps, else ``None``.

    With ``start``, ``start`` itself is returned as soon as it suffices (one
    check: "is this horizon long enough?"), and the search runs above it.

    ``k`` steps suffice iff ``range(A^k)`` lies in ``range([B, AB, ..., A^(k-1) B])``
    (the first ``k`` staircase blocks); the property is monotone in ``k``, so
    the smallest ``k`` is found by bisection.

    See Also
    --------
    uncontrollable_modes : the modes that no input reaches (a deadbeat index may then not exist).
    slspy.sls.smallest_feasible_locality : the SLS diagnostics built on it.

    Examples
    --------
    A triple integrator driven at its end needs three steps, as the ranks of its controllability (Krylov)
    matrices tell:

    >>> import numpy as np
    >>> from slspy.analysis import deadbeat_index
    >>> A, B = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]]), np.array([[0.0], [0.0], [1.0]])
    >>> def rank(k):  # of the Krylov matrix [B, AB, ..., A^(k-1) B]
    ...     return int(np.linalg.matrix_rank(np.hstack([np.linalg.matrix_power(A, j) @ B for j in range(k)])))
    >>> [rank(k) for k in (1, 2, 3)], deadbeat_index(A, B, limit=10)
    ([1, 2, 3], 3)
    >>> deadbeat_index(A, B, limit=2) is None
    True
    """
    A, B = _dense(A), _dense(B)
    n = A.shape[0]
    blocks = _staircase(A, B)
    scale = max(1.0, float(np.linalg.norm(A, 2)))
    limit = min(limit, len(blocks) + 1) if len(blocks) and np.hstack(blocks).shape[1] == n else limit

    def enough(k: int) -> bool:
        power = np.linalg.matrix_power(A / scale, k)  # only its range matters
        Q = np.hstack(blocks[:k]) if k and blocks else np.zeros((n, 0))
        leftover = power - Q @ (Q.T @ power)
        return float(np.abs(leftover).max(initial=0.0)) <= 1e-8 * max(float(np.abs(power).max(initial=0.0)), 1e-300)

    if start > 0 and enough(start):
        return start
    if not enough(limit):
        return None
    lo, hi = start, limit  # enough(hi) holds and enough(lo) does not; find the smallest
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if enough(mid):
            hi = mid
        else:
            lo = mid
    return hi
