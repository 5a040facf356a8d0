r"""Locality supports and the one boolean matrix power (shared by SLS, IOP codegen and SLS-MPC).

Two conventions of the literature are one computation here:

* the **toolbox convention** (the MATLAB SLS toolbox, :class:`~slspy.sls.Locality`):
  with a communication graph ``C`` (boolean adjacency), the locality pattern is
  ``L = C^(d-1)`` (boolean powers; ``d = 1`` is the diagonal). The information
  pattern starts at ``I``; a counter starts at ``-comm_speed * act_delay`` and
  grows by ``comm_speed`` at each ``tau = 1..T``; every time it reaches 1 the
  pattern is multiplied by ``C`` and the counter drops by 1. Then
  ``supp Phi_x[tau] = info AND L`` and ``supp Phi_u[tau] = (|B2|' supp Phi_x[tau] > 0)``
  (:func:`locality_patterns`);
* the **d-hop convention** of SLS-MPC (:func:`slspy.mpc.locality_masks`): one
  support for every tap, ``mask_x = (|A| > 0 or I)^(d-1)`` and
  ``mask_u = |B2|' mask_x``. It is the toolbox's pattern ``L``
  (:func:`locality_support`) on the graph ``|A| + I`` (``self_loops=True``), which is
  also the toolbox's support at every ``tau >= d - 1`` with ``comm_speed = 1`` and
  ``act_delay = 0`` (the information pattern has then covered ``L``);
  ``tests/synthesis/core/test_achievability_kernel.py`` checks that the two agree.

Both go through :func:`boolean_power` / :func:`boolean_hops` (the one boolean matrix
power: repeated products that stop at a fixed point, or repeated squaring) and
:func:`actuator_support`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count, as_matrix, as_real, check_memory
from slspy.exceptions import DimensionError, InvalidValueError

__all__ = ["boolean_matmul", "boolean_power", "boolean_hops", "locality_support", "actuator_support",
           "locality_patterns", "same_pattern", "total_hops"]

#: Below this many states :func:`locality_patterns` steps in dense boolean algebra (the same result).
DENSE_STEPS_MAX_STATES = 400


def _identity_pattern(a: Any) -> bool:
    """``a`` is a sparse (CSR or CSC) matrix whose stored entries are exactly a non-zero diagonal."""
    n = a.shape[0]
    return (a.format in ("csr", "csc") and a.shape[1] == n and a.nnz == n
            and np.array_equal(a.indptr, np.arange(n + 1)) and np.array_equal(a.indices, np.arange(n))
            and bool(np.all(a.data != 0)))


def boolean_matmul(a: Any, b: Any) -> Any:
    """Boolean matrix product (dense ndarray or sparse CSR, as given)."""
    if sp.issparse(a):
        if sp.issparse(b) and _identity_pattern(a):
            # the product's pattern is b's (fully actuated networks: |B2|' = I): no product to form
            out = sp.csr_array(b, dtype=bool, copy=True)
            out.eliminate_zeros()
            return out
        out = sp.csr_array(a.astype(np.int64) @ b.astype(np.int64))
        out.data[:] = 1
        out.eliminate_zeros()
        return sp.csr_array(out, dtype=bool)
    return (a.astype(np.float64) @ b.astype(np.float64)) > 0  # BLAS; exact counts up to 2^53


def _same(a: Any, b: Any) -> bool:
    if sp.issparse(a):
        return (a != b).nnz == 0
    return bool(np.array_equal(a, b))


def same_pattern(a: sp.csr_array, b: sp.csr_array) -> bool:
    """Whether two CSR arrays with sorted indices and no explicit zeros have the same sparsity pattern."""
    return a.nnz == b.nnz and np.array_equal(a.indptr, b.indptr) and np.array_equal(a.indices, b.indices)


def _squared_power(C: Any, k: int) -> Any:
    """``C^k`` in boolean algebra by repeated squaring (``k >= 1``)."""
    result, base = None, C
    while k:
        if k & 1:
            result = base if result is None else boolean_matmul(result, base)
        k >>= 1
        if k:
            base = boolean_matmul(base, base)
    return result


def boolean_hops(C: Any, pattern: Any, hops: int, *, monotone: bool) -> tuple[Any, bool]:
    """``C^hops pattern`` (boolean) without more work than the answer needs; also whether it changed.

    With self-loops (``monotone``) the sequence only grows, so it stops at its
    fixed point (at most the graph's diameter steps); otherwise more hops than
    states go by repeated squaring. Either way ``d = 10**7`` or
    ``comm_speed = 1e7`` costs a few products, not millions. ``C`` and
    ``pattern`` are both dense boolean arrays or both sparse boolean CSR arrays.
    """
    if hops <= 0:
        return pattern, False
    n = C.shape[0]
    if monotone or hops <= n:
        changed = False
        for _ in range(hops):
            nxt = boolean_matmul(C, pattern)
            if monotone and _same(nxt, pattern):
                break  # a fixed point: more hops change nothing
            pattern, changed = nxt, True
        return pattern, changed
    return boolean_matmul(_squared_power(C, hops), pattern), True


def _graph(adjacency: Any, *, self_loops: bool) -> sp.csr_array:
    """The boolean CSR graph ``|adjacency| > 0`` (with every self-loop added when asked)."""
    C = sp.csr_array(sp.csr_array(adjacency) != 0, dtype=bool)
    if self_loops:
        C = sp.csr_array(C + sp.identity(C.shape[0], format="csr", dtype=bool), dtype=bool)
    C.eliminate_zeros()
    C.sort_indices()
    return C


def boolean_power(adjacency: Any, power: int, *, self_loops: bool = False) -> sp.csr_array:
    """``(|adjacency| > 0)^power`` in boolean algebra, as a boolean CSR array (``power = 0``: the identity).

    The one boolean matrix power of the package: the toolbox locality pattern
    ``C^(d-1)`` (:func:`locality_support`), SLS-MPC's ``(|A| + I)^(d-1)``
    (``self_loops=True``) and the forwards ``slspy.mpc.formulation.boolean_power``
    all call it. It stops at a fixed point, so a huge ``power`` costs at most
    ``n`` products (or ``O(log power)`` squarings without self-loops).

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.synthesis.core.locality import boolean_power
    >>> chain = np.eye(4, k=1)
    >>> boolean_power(chain, 2, self_loops=True).toarray().astype(int)[0].tolist()
    [1, 1, 1, 0]
    """
    C = _graph(adjacency, self_loops=self_loops)
    n = C.shape[0]
    eye = sp.csr_array(sp.identity(n, format="csr"), dtype=bool)
    out = boolean_hops(C, eye, int(power), monotone=bool(np.all(C.diagonal())))[0]
    out = sp.csr_array(out, dtype=bool)
    out.eliminate_zeros()
    out.sort_indices()
    return out


def locality_support(adjacency: Any, d: int, *, self_loops: bool = False) -> sp.csr_array:
    """The ``d``-hop locality pattern ``L = C^(d-1)`` of the graph ``C = |adjacency| > 0`` (boolean CSR).

    ``d = 1`` is the diagonal. ``self_loops=True`` adds ``I`` to ``C`` first: SLS-MPC's
    ``(|A| > 0 or I)^(d-1)``, which always holds ``Phi_x[1] = I``.
    """
    return boolean_power(adjacency, max(int(d) - 1, 0), self_loops=self_loops)


def actuator_support(B2: Any, state_support: Any) -> sp.csr_array:
    """``|B2|' S > 0`` (boolean CSR): the actuators that may act where the state map ``S`` is allowed."""
    absBt = sp.csr_array(sp.csr_array(B2) != 0, dtype=bool).T
    out = sp.csr_array(boolean_matmul(sp.csr_array(absBt), sp.csr_array(state_support, dtype=bool)), dtype=bool)
    out.sort_indices()
    return out


def _locality_steps(C, absBt, *, horizon: int, d: int, comm_speed: float, act_delay: float):
    """The distinct (px, pu) supports and, for each tau = 1..T, the index of its pair."""
    n = C.shape[0]
    eye = sp.csr_array(sp.identity(n, format="csr"), dtype=bool) if sp.issparse(C) else np.eye(n, dtype=bool)
    # With self-loops in C the information pattern only grows, so once it covers
    # L more hops change nothing; without them powers of C can shrink or cycle.
    diag = C.diagonal()
    monotone = bool(np.all(diag))
    L = eye if d <= 1 else boolean_hops(C, eye, d - 1, monotone=monotone)[0]
    info = eye
    counter = -comm_speed * act_delay
    pairs: list = []
    index: list[int] = []
    saturated = False
    changed = True
    for _tau in range(1, horizon + 1):
        counter += comm_speed
        if counter >= 1 - 1e-12:
            hops = int(np.floor(counter + 1e-12))
            counter -= hops  # exact: an integer off a float >= 1
            if not saturated:
                info, moved = boolean_hops(C, info, hops, monotone=monotone)
                changed = changed or moved
        if changed:
            px = info.multiply(L) if sp.issparse(info) else info & L
            px = sp.csr_array(px, dtype=bool) if sp.issparse(px) else px
            pairs.append((px, boolean_matmul(absBt, px)))
            diff = (px != L)
            saturated = monotone and ((diff.nnz == 0) if sp.issparse(diff) else not diff.any())
            changed = False
        index.append(len(pairs) - 1)
    return pairs, index


def total_hops(horizon: int, comm_speed: float, act_delay: float) -> int:
    """Hops the information pattern makes by ``tau = T`` (the counter of :func:`locality_patterns`)."""
    total = comm_speed * horizon - comm_speed * act_delay
    return max(0, int(math.floor(total + 1e-12)))


def locality_patterns(
    adjacency: Any, B2: Any, *, horizon: int, d: int, comm_speed: float, act_delay: float
) -> tuple[list[sp.csr_array], list[sp.csr_array]]:
    """Supports of ``Phi_x[tau]`` and ``Phi_u[tau]`` for ``tau = 1..T`` (the toolbox convention).

    With the communication graph ``C`` (boolean ``adjacency``), the locality pattern is
    ``L = C^(d-1)`` (boolean powers; ``d = 1`` is the diagonal). The information
    pattern starts at ``I``; a counter starts at ``-comm_speed * act_delay`` and
    grows by ``comm_speed`` at each ``tau = 1..T``; every time it reaches 1 the
    pattern is multiplied by ``C`` and the counter drops by 1. Then
    ``supp Phi_x[tau] = info AND L`` and ``supp Phi_u[tau] = (|B2|' supp Phi_x[tau] > 0)``.
    Returned as two lists of sparse boolean matrices (index 0 is ``tau = 1``);
    equal supports are the same object.

    See Also
    --------
    Locality : the constraint built on these supports.
    slspy.mpc.locality_masks : the d-hop supports of DLMPC, from the same kernel.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.sls import locality_patterns
    >>> A = np.eye(3) + np.eye(3, k=1) + np.eye(3, k=-1)
    >>> px, pu = locality_patterns(A, np.eye(3), horizon=3, d=2, comm_speed=1.0, act_delay=1.0)
    >>> px[0].toarray().astype(int).tolist(), px[2].toarray().astype(int)[0].tolist()
    ([[1, 0, 0], [0, 1, 0], [0, 0, 1]], [1, 1, 0])
    """
    adjacency = as_matrix(adjacency, "adjacency", allow_sparse=True, allow_bool=True)
    B2 = as_matrix(B2, "B2", allow_sparse=True, allow_bool=True)
    if adjacency.shape[0] != adjacency.shape[1] or B2.shape[0] != adjacency.shape[0]:
        raise DimensionError(f"adjacency must be square (n x n) and B2 must have n rows; got {adjacency.shape} and "
                             f"{B2.shape}.")
    horizon = as_count(horizon, "horizon", minimum=1)
    d = as_count(d, "d", minimum=1)
    comm_speed = as_real(comm_speed, "comm_speed", minimum=0.0)
    act_delay = as_real(act_delay, "act_delay", minimum=0.0)
    if comm_speed == 0:
        raise InvalidValueError("comm_speed must be > 0 (information must travel).")
    # one list entry per tau (and a pattern per distinct support): refuse a horizon no list can hold, before the loop
    check_memory(100.0 * horizon, f"the locality patterns of horizon {horizon}", advice="Use a shorter horizon.")
    C = sp.csr_array(sp.csr_array(adjacency) != 0, dtype=bool)
    absBt = sp.csr_array(sp.csr_array(B2) != 0, dtype=bool).T
    if C.shape[0] <= DENSE_STEPS_MAX_STATES:
        # small networks: the same steps in dense boolean algebra (scipy.sparse's per-call cost dominates there)
        pairs, index = _locality_steps(
            C.toarray(), absBt.toarray(), horizon=horizon, d=d, comm_speed=comm_speed, act_delay=act_delay
        )
        pairs = [(sp.csr_array(px), sp.csr_array(pu)) for px, pu in pairs]
    else:
        pairs, index = _locality_steps(
            C, sp.csr_array(absBt), horizon=horizon, d=d, comm_speed=comm_speed, act_delay=act_delay
        )
    return [pairs[i][0] for i in index], [pairs[i][1] for i in index]
