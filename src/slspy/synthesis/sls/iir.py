r"""Localized infinite-horizon (IIR) H2 state feedback, solved column by column.

SLS-MATLAB's ``h2_sls.m`` (Yu, Wang & Anderson, "Localized and distributed H2 state feedback control",
arXiv 2010.02440, eq. (14)), with its boundary treatment made exact.

The problem
-----------
For ``x[t+1] = A x[t] + B_2 u[t] + w[t]`` the closed-loop maps ``Phi_x``, ``Phi_u`` (``Phi_x[1] = I``) have the
squared H2 cost :math:`\sum_{t \ge 1} \|Q^{1/2} \Phi_x[t]\|_F^2 + \|R^{1/2} \Phi_u[t]\|_F^2`, a sum over the
columns. Column ``j`` is the response to an impulse in state ``j``: :math:`x(1) = e_j`,
:math:`x(t+1) = A x(t) + B_2 u(t)`. Locality ``d`` (the convention of
:func:`~slspy.synthesis.core.locality.locality_patterns`, ``L = C^(d-1)`` with ``C = |A| > 0``) keeps
:math:`x(t)` on the patch :math:`S_j = \{i : L_{ij}\}` and :math:`u(t)` on the actuators of the patch,
:math:`U_j = \{k : (|B_2|^\top L)_{kj}\}`, for *every* ``t`` (no FIR truncation). With ``O`` the states outside
the patch, the column problem is

.. math::

    J_j = \min_{u} \sum_{t \ge 1} \|Q^{1/2}_{:,S} x(t)\|^2 + \|R^{1/2}_{:,U} u(t)\|^2 \quad\text{s.t.}\quad
    x(t+1) = A_{SS} x(t) + B_{SU} u(t),\quad
    \underbrace{A_{OS} x(t) + B_{OU} u(t)}_{\text{leakage across the boundary}} = 0,\quad
    x(1) = e_j,\quad x \in \ell_2,

an LQR problem on the patch with an output-zeroing constraint ``C x + D u = 0`` (``C = A_OS``, ``D = B_OU``).
The toolbox lets ``u`` also use the actuators of the states ``d`` hops away (the boundary ring ``b``) and
cancels the leakage with ``u = -pinv(B_b) A_bn x``, which is exact only when ``B_b`` has full row rank (every
ring state actuated); otherwise its columns leak out of their patch. Here ``u`` stays on the actuators of the
patch (the convention of :class:`~slspy.synthesis.sls.constraints.Locality`) and the constraint is handled
exactly in every case, by geometric control:

1. **Output-nulling subspace.** The states from which the leakage can be kept at zero forever form the largest
   subspace :math:`\mathcal V^*` with, for each :math:`x \in \mathcal V^*`, some ``u`` such that
   :math:`A_{SS} x + B_{SU} u \in \mathcal V^*` and :math:`C x + D u = 0`; it is the limit of
   :math:`\mathcal V_0 = \mathbb R^{|S|}`,
   :math:`\mathcal V_{k+1} = \{x : \exists u,\ A_{SS} x + B_{SU} u \in \mathcal V_k,\ C x + D u = 0\}`
   (at most ``|S|`` steps). With an orthonormal basis ``W`` of :math:`\mathcal V^*`, a *friend* ``F``
   (``u = F z`` for ``x = W z`` keeps the state in :math:`\mathcal V^*` with zero leakage) and a basis ``N`` of
   the free inputs :math:`\{u : B_{SU} u \in \mathcal V^*,\ D u = 0\}`, every admissible input is
   :math:`u = F z + N v`, and the admissible trajectories are exactly those of the reduced system
   :math:`z(t+1) = A_r z + B_r v`, :math:`A_r = W^\top (A_{SS} W + B_{SU} F)`, :math:`B_r = W^\top B_{SU} N`.
   If :math:`e_j \notin \mathcal V^*` no input keeps column ``j`` on its patch: :class:`InfeasibleError`.
2. **Stability.** SLS maps must be stable. An :math:`\ell_2` trajectory from ``z(1)`` exists iff ``z(1)`` lies in
   the stabilizable subspace of :math:`(A_r, B_r)` (its controllable subspace plus the modal subspace of the
   eigenvalues strictly inside the unit circle), which is :math:`A_r`-invariant and contains the range of
   :math:`B_r`. Otherwise (an unstable invariant zero of the patch is excited) the column has no stable
   localized response: :class:`InfeasibleError`. The problem is restricted to that subspace (basis ``Y``).
3. **Riccati.** On ``y = Y^T z`` the cost is :math:`y^\top Q_r y + 2 y^\top S_r v + v^\top R_r v` with
   :math:`Q_r = Y^\top(W^\top Q_{SS} W + F^\top R_{UU} F)Y`, :math:`S_r = Y^\top F^\top R_{UU} N`,
   :math:`R_r = N^\top R_{UU} N` (``Q_SS``, ``R_UU`` the weights on the patch). The stabilizing solution ``P``
   of the discrete algebraic Riccati equation with cross term (``scipy.linalg.solve_discrete_are``; the
   Lyapunov equation when no input is free) gives :math:`J_j = y(1)^\top P\, y(1)` and the optimal law
   :math:`v = -K y`, i.e. ``u = G x`` on the patch with :math:`G = (F - N K Y^\top) W^\top`.

The total :math:`\sum_j J_j` is the optimal squared H2 norm of the localized IIR problem. Every FIR localized
solution with the same supports is feasible here (its tail is zero), so the FIR localized H2 at any horizon is
an upper bound that approaches :math:`\sum_j J_j` as the horizon grows (when the reduced closed loops can be
brought to rest in finite time, e.g. controllable reduced systems); it stays infeasible when a column's reduced
system has an uncontrollable stable mode that cannot reach zero in finite time, while the IIR problem is fine.
The IIR value is never below the centralized LQR cost ``trace(P_lqr)``.

``R^{1/2}`` must have full column rank on the free inputs (``R_r > 0``), otherwise the column LQR is singular
and :class:`InvalidValueError` says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as la

from slspy._validation import as_count, as_matrix, readonly
from slspy.exceptions import DimensionError, InfeasibleError, InvalidValueError, SolverError
from slspy.synthesis.core.locality import locality_patterns

__all__ = ["IIRColumn", "LocalizedIIRResult", "column_iir_lqr", "localized_iir_h2"]

#: relative tolerance of the subspace computations (ranks, memberships)
_TOL = 1e-9


@dataclass(frozen=True)
class IIRColumn:
    """The infinite-horizon LQR solution of one localized column.

    Attributes
    ----------
    index : int
        The column ``j`` (0-based): the response to an impulse in state ``j``.
    states : numpy.ndarray
        The patch ``S_j`` (0-based state indices, increasing).
    inputs : numpy.ndarray
        The patch actuators ``U_j`` (0-based input indices, increasing).
    cost : float
        :math:`J_j = \\sum_{t \\ge 1} \\|Q^{1/2} x(t)\\|^2 + \\|R^{1/2} u(t)\\|^2` of the optimal column.
    gain : numpy.ndarray
        ``G`` (``len(inputs) x len(states)``): the optimal input is ``u_U(t) = G x_S(t)``.
    basis : numpy.ndarray
        Orthonormal basis (``len(states) x r``) of the subspace the optimal patch state lives in (the
        stabilizable part of the output-nulling subspace).
    riccati : numpy.ndarray
        ``P`` (``r x r``), the stabilizing Riccati solution in the coordinates of ``basis``.
    reduced_closed_loop : numpy.ndarray
        ``A_s - B_s K`` (``r x r``, Schur stable): the optimal patch state is ``x_S(t) = basis @ y(t)`` with
        ``y(t+1) = reduced_closed_loop @ y(t)``, ``y(1) = basis.T @ e_j``.
    input_map : numpy.ndarray
        ``len(inputs) x r``: the optimal input is ``u_U(t) = input_map @ y(t)``.
    free_inputs : int
        The number of input directions left after the leakage is cancelled (``0``: the column's response is
        fixed by locality alone).

    See Also
    --------
    column_iir_lqr : returns one.
    LocalizedIIRResult : holds one per state.

    Examples
    --------
    The column's cost is that of the gain run on the patch (a simulation of ``x_S`` from ``e_0``):

    >>> import numpy as np
    >>> from slspy.sls import column_iir_lqr
    >>> A = np.array([[0.5, 1.0, 0.0], [1.0, 0.5, 1.0], [0.0, 1.0, 0.5]])
    >>> col = column_iir_lqr(A, np.eye(3), Q_sqrt=np.eye(3), R_sqrt=np.eye(3), states=[0, 1], inputs=[0, 1], index=0)
    >>> x, cost = np.array([1.0, 0.0]), 0.0  # x_S(1) = e_0, simulated with u_U = G x_S on the patch
    >>> for _ in range(400):
    ...     u = col.gain @ x
    ...     cost += x @ x + u @ u
    ...     x = A[:2, :2] @ x + u
    >>> bool(np.isclose(cost, col.cost, rtol=1e-8))
    True
    """

    index: int
    states: np.ndarray
    inputs: np.ndarray
    cost: float
    gain: np.ndarray
    basis: np.ndarray
    riccati: np.ndarray
    reduced_closed_loop: np.ndarray
    input_map: np.ndarray
    free_inputs: int

    def __post_init__(self) -> None:
        for name in ("states", "inputs", "gain", "basis", "riccati", "reduced_closed_loop", "input_map"):
            readonly(getattr(self, name))
        if self.gain.shape != (self.inputs.size, self.states.size):
            raise DimensionError(f"gain must be {self.inputs.size} x {self.states.size}; got {self.gain.shape}.")
        if not np.isfinite(self.cost) or self.cost < -1e-9:
            raise InvalidValueError(f"cost must be finite and >= 0; got {self.cost}.")

    def response(self, A: Any, B2: Any, *, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Columns ``j`` of ``Phi_x[1..steps]`` and ``Phi_u[1..steps]`` on the full plant.

        Iterates the reduced closed loop (``y(t+1) = reduced_closed_loop @ y(t)``) and places
        ``x_S = basis @ y`` and ``u_U = input_map @ y`` in the full vectors (zero elsewhere, exactly): on the
        full plant, round-off outside the patch would grow with the open-loop ``A``. ``A`` and ``B2`` give the
        sizes ``n`` and ``m``. Returns arrays of shapes ``(steps, n)`` and ``(steps, m)``; row ``t - 1`` is time
        ``t``.
        """
        n, m = np.shape(B2)
        steps = as_count(steps, "steps", minimum=1)
        xs, us = np.zeros((steps, n)), np.zeros((steps, m))
        e = np.zeros(self.states.size)
        e[np.searchsorted(self.states, self.index)] = 1.0
        y = self.basis.T @ e
        for t in range(steps):
            xs[t, self.states] = self.basis @ y
            us[t, self.inputs] = self.input_map @ y
            y = self.reduced_closed_loop @ y
        return xs, us


@dataclass(frozen=True)
class LocalizedIIRResult:
    """The localized infinite-horizon H2 design.

    Attributes
    ----------
    cost : float
        The optimal squared H2 norm :math:`\\sum_j J_j` (the sum of the column costs; the same scale as
        ``SynthesisResult.objective_value`` of an FIR :class:`~slspy.synthesis.sls.objectives.H2` design).
    columns : tuple of IIRColumn
        One per state.
    d : int
        The locality radius used.

    See Also
    --------
    localized_iir_h2 : returns one.
    IIRColumn : one column.

    Examples
    --------
    A patch covering the network gives the centralized LQR, whose cost is ``trace(P)`` of the Riccati solution:

    >>> import numpy as np, scipy.linalg as la
    >>> from slspy.sls import localized_iir_h2
    >>> A = np.diag([0.5] * 4) + np.diag([1.0] * 3, 1) + np.diag([1.0] * 3, -1)
    >>> res = localized_iir_h2(A, np.eye(4), d=4)  # a patch as large as the network: no locality
    >>> P = la.solve_discrete_are(A, np.eye(4), np.eye(4), np.eye(4))
    >>> bool(np.isclose(res.cost, np.trace(P), rtol=1e-8)), len(res.columns)
    (True, 4)
    """

    cost: float
    columns: tuple[IIRColumn, ...]
    d: int

    def __post_init__(self) -> None:
        if not all(isinstance(c, IIRColumn) for c in self.columns):
            raise InvalidValueError("columns must be IIRColumn objects.")
        if not np.isclose(self.cost, sum(c.cost for c in self.columns), rtol=1e-12, atol=1e-12):
            raise InvalidValueError("cost must be the sum of the column costs.")

    @property
    def h2_norm(self) -> float:
        """The H2 norm itself, ``sqrt(cost)``."""
        return float(np.sqrt(self.cost))

    def response(self, A: Any, B2: Any, *, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """``Phi_x[1..steps]`` and ``Phi_u[1..steps]`` (shapes ``(steps, n, n)``, ``(steps, m, n)``)."""
        parts = [c.response(A, B2, steps=steps) for c in self.columns]
        return np.stack([p[0] for p in parts], axis=2), np.stack([p[1] for p in parts], axis=2)


def _orth(M: np.ndarray, scale: float) -> np.ndarray:
    """Orthonormal basis of the range of ``M`` (relative tolerance on ``scale``)."""
    if M.size == 0:
        return np.zeros((M.shape[0], 0))
    U, s, _ = la.svd(M, full_matrices=False)
    return U[:, s > _TOL * max(scale, 1.0)]


def _null(M: np.ndarray, scale: float) -> np.ndarray:
    """Orthonormal basis of the null space of ``M`` (``M`` may have no rows)."""
    cols = M.shape[1]
    if M.shape[0] == 0:
        return np.eye(cols)
    _, s, Vt = la.svd(M, full_matrices=True)
    rank = int(np.sum(s > _TOL * max(scale, 1.0)))
    return Vt[rank:].T.copy()


def _output_nulling_subspace(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, scale: float):
    """Basis ``W`` of the largest output-nulling controlled invariant subspace of ``(A, B, C, D)``."""
    n, m = B.shape
    W = np.eye(n)
    while True:
        P = np.eye(n) - W @ W.T  # projector onto the complement of V_k
        M = np.block([[P @ A, P @ B], [C, D]])
        nxt = _orth(_null(M, scale)[:n], 1.0)
        if nxt.shape[1] == W.shape[1]:
            return W
        W = nxt
        if W.shape[1] == 0:
            return W


def _stable_subspace(A: np.ndarray, B: np.ndarray, scale: float) -> np.ndarray:
    """Controllable subspace of ``(A, B)`` plus the modal subspace of the eigenvalues with ``|lambda| < 1``."""
    r = A.shape[0]
    K = _orth(B, scale)
    while K.shape[1] < r:
        nxt = _orth(np.hstack([K, A @ K]), 1.0)
        if nxt.shape[1] == K.shape[1]:
            break
        K = nxt
    if r == 0:
        return np.zeros((0, 0))
    T, Z, sdim = la.schur(A, output="real", sort=lambda re, im: re * re + im * im < (1.0 - 1e-9) ** 2)
    return _orth(np.hstack([K, Z[:, :sdim]]), 1.0)


def column_iir_lqr(
    A: Any, B2: Any, *, Q_sqrt: Any, R_sqrt: Any, states: Any, inputs: Any, index: int
) -> IIRColumn:
    """The infinite-horizon LQR of one column kept on a patch (see the module docstring for the math).

    Parameters
    ----------
    A, B2 : array_like
        The plant (``n x n`` and ``n x m``).
    Q_sqrt, R_sqrt : array_like
        Cost factors (``p x n`` and ``q x m``): the cost is ``||Q_sqrt x||^2 + ||R_sqrt u||^2``.
    states, inputs : array_like of int
        The patch ``S`` (must contain ``index``) and its actuators ``U`` (0-based).
    index : int
        The column ``j``: ``x(1) = e_j``.

    Returns
    -------
    IIRColumn

    Raises
    ------
    InfeasibleError
        When no stable input sequence on ``U`` keeps the response on ``S``.
    InvalidValueError
        For bad indices or a singular input weight on the free inputs.

    See Also
    --------
    IIRColumn : the result.
    localized_iir_h2 : every column of a network.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[0.5, 1.0, 0.0], [1.0, 0.5, 1.0], [0.0, 1.0, 0.5]])
    >>> col = column_iir_lqr(A, np.eye(3), Q_sqrt=np.eye(3), R_sqrt=np.eye(3), states=[0, 1], inputs=[0, 1],
    ...                      index=0)
    >>> bool(col.cost > 1.0)
    True
    """
    A, B2, Q_sqrt, R_sqrt = _check_plant(A, B2, Q_sqrt, R_sqrt)
    n, m = B2.shape
    S = _indices(states, "states", n)
    U = _indices(inputs, "inputs", m)
    index = as_count(index, "index")
    if index not in S:
        raise InvalidValueError(f"index {index} must be one of the patch states {S.tolist()}; add it to states.")
    return _solve_column(A, B2, Q_sqrt.T @ Q_sqrt, R_sqrt.T @ R_sqrt, S, U, index)


def localized_iir_h2(A: Any, B2: Any, *, Q_sqrt: Any = None, R_sqrt: Any = None, d: int,
                     graph: Any = None) -> LocalizedIIRResult:
    """Localized infinite-horizon H2 (LQR) state feedback by columns (SLS-MATLAB's ``h2_sls``, exact).

    Column ``j`` of ``(Phi_x, Phi_u)`` lives on the states within ``d - 1`` hops of ``j`` and the actuators of
    those states, for all time; each column is the LQR problem on its patch with zero leakage across the
    boundary, solved exactly through the output-nulling subspace and a Riccati equation (module docstring).

    Parameters
    ----------
    A, B2 : array_like
        The plant ``x[t+1] = A x[t] + B2 u[t] + w[t]`` (``n x n``, ``n x m``).
    Q_sqrt, R_sqrt : array_like, optional
        Cost factors (``p x n``, ``q x m``; default identities): ``||Q_sqrt x||^2 + ||R_sqrt u||^2``.
    d : int
        Locality radius (``>= 1``), the convention of :class:`~slspy.synthesis.sls.constraints.Locality`.
    graph : array_like, optional
        The communication graph (default ``|A| > 0``).

    Returns
    -------
    LocalizedIIRResult

    Raises
    ------
    InfeasibleError
        When some column has no stable response on its patch (the message names the column and why).
    DimensionError, InvalidTypeError, InvalidValueError
        For malformed input.

    See Also
    --------
    LocalizedIIRResult : the result.
    column_iir_lqr : one column.
    Locality : the FIR counterpart of its locality.

    Examples
    --------
    >>> import numpy as np
    >>> A = np.diag([0.5] * 4) + np.diag([1.0] * 3, 1) + np.diag([1.0] * 3, -1)
    >>> res = localized_iir_h2(A, np.eye(4), d=2)
    >>> len(res.columns), bool(res.cost > 4.0)
    (4, True)
    """
    A = as_matrix(A, "A")
    B2 = as_matrix(B2, "B2", shape=(A.shape[0], None))
    A, B2, Q_sqrt, R_sqrt = _check_plant(A, B2, np.eye(A.shape[0]) if Q_sqrt is None else Q_sqrt,
                                         np.eye(B2.shape[1]) if R_sqrt is None else R_sqrt)
    n = A.shape[0]
    d = as_count(d, "d", minimum=1)
    adjacency = np.abs(A) > 0 if graph is None else graph
    # the one locality kernel: at tau = 1 with d - 1 hops of information the support is exactly L = C^(d-1)
    px, pu = locality_patterns(adjacency, B2, horizon=1, d=d, comm_speed=max(d - 1.0, 0.5), act_delay=0.0)
    px, pu = px[0].toarray(), pu[0].toarray()
    Q, R = Q_sqrt.T @ Q_sqrt, R_sqrt.T @ R_sqrt
    columns = []
    for j in range(n):
        S, U = np.flatnonzero(px[:, j]), np.flatnonzero(pu[:, j])
        if j not in S:
            raise InfeasibleError(f"column {j} is not on its own locality pattern (C^(d-1) has no ({j}, {j}) "
                                  "entry because the graph has no self-loop there); add self-loops to graph.")
        columns.append(_solve_column(A, B2, Q, R, S, U, j))
    return LocalizedIIRResult(cost=float(sum(c.cost for c in columns)), columns=tuple(columns), d=d)


def _check_plant(A: Any, B2: Any, Q_sqrt: Any, R_sqrt: Any):
    A = as_matrix(A, "A")
    if A.shape[0] != A.shape[1]:
        raise DimensionError(f"A must be square (n x n); got {A.shape}. Pass the state matrix.")
    n = A.shape[0]
    B2 = as_matrix(B2, "B2", shape=(n, None))
    Q_sqrt = as_matrix(Q_sqrt, "Q_sqrt", shape=(None, n))
    R_sqrt = as_matrix(R_sqrt, "R_sqrt", shape=(None, B2.shape[1]))
    return A, B2, Q_sqrt, R_sqrt


def _indices(value: Any, name: str, size: int) -> np.ndarray:
    arr = np.asarray(value)
    if arr.ndim != 1 or arr.size == 0 or arr.dtype.kind not in "iu":
        raise InvalidValueError(f"{name} must be a non-empty 1-D list of integer indices; got {value!r}.")
    if arr.min() < 0 or arr.max() >= size or np.unique(arr).size != arr.size:
        raise InvalidValueError(f"{name} must be distinct indices in 0..{size - 1}; got {arr.tolist()}.")
    return np.sort(arr)


def _riccati(A, B, Q, R, S, j):
    """Stabilizing DARE solution with cross term ``S``, polished by Hewer's iteration, and its gain.

    scipy's balanced solver can return a solution with a visible residual (1e-3) when the pair has an
    uncontrollable (stable) mode; Hewer's iteration from its gain (each step the exact cost of the current law,
    a Lyapunov equation) converges quadratically to the stabilizing solution, so the cost reported is the cost
    of the law returned.
    """
    try:
        P = la.solve_discrete_are(A, B, Q, R, s=S)
    except (np.linalg.LinAlgError, ValueError):
        try:
            P = la.solve_discrete_are(A, B, Q, R, s=S, balanced=False)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise SolverError(f"column {j}: the patch Riccati equation has no stabilizing solution ({exc}); "
                              "Q_sqrt may leave a mode on the unit circle unobserved. Use a positive Q.") from None
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A + S.T)
    for _ in range(50):
        Acl = A - B @ K
        if A.size and np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0:
            raise SolverError(f"column {j}: the patch Riccati gain does not stabilize the patch (spectral radius "
                              f"{np.max(np.abs(np.linalg.eigvals(Acl))):.6g}); Q_sqrt may leave a mode on the unit "
                              "circle unobserved. Use a positive Q.")
        Qcl = Q - S @ K - K.T @ S.T + K.T @ R @ K
        P_new = la.solve_discrete_lyapunov(Acl.T, (Qcl + Qcl.T) / 2)
        K = np.linalg.solve(R + B.T @ P_new @ B, B.T @ P_new @ A + S.T)
        done = np.abs(P_new - P).max() <= 1e-14 * max(1.0, np.abs(P_new).max())
        P = P_new
        if done:
            break
    # the cost of the law returned: P is the Lyapunov solution of the last gain before its update
    Acl = A - B @ K
    Qcl = Q - S @ K - K.T @ S.T + K.T @ R @ K
    P = la.solve_discrete_lyapunov(Acl.T, (Qcl + Qcl.T) / 2)
    return P, K


def _solve_column(A, B2, Q, R, S, U, j) -> IIRColumn:
    n = A.shape[0]
    outside = np.setdiff1d(np.arange(n), S)
    A_ss, B_su = A[np.ix_(S, S)], B2[np.ix_(S, U)]
    C, D = A[np.ix_(outside, S)], B2[np.ix_(outside, U)]
    scale = max(1.0, float(np.abs(A).max(initial=0.0)), float(np.abs(B2).max(initial=0.0)))
    ns, nu = S.size, U.size
    e = np.zeros(ns)
    e[np.searchsorted(S, j)] = 1.0

    W = _output_nulling_subspace(A_ss, B_su, C, D, scale)
    if np.linalg.norm(e - W @ (W.T @ e)) > 1e-7:
        raise InfeasibleError(
            f"column {j}: no input on actuators {U.tolist()} keeps the response to an impulse in state {j} on "
            f"its patch {S.tolist()}: the leakage across the boundary cannot be cancelled (the output-nulling "
            f"subspace has dimension {W.shape[1]} and does not contain e_{j}). Increase d or add actuators.")
    # friend F (u = F z for x = W z) and free inputs N: [P B; D] u = -[P A; C] W z
    P = np.eye(ns) - W @ W.T
    lhs = np.vstack([P @ B_su, D])
    rhs = -np.vstack([P @ A_ss, C]) @ W
    F = np.linalg.lstsq(lhs, rhs, rcond=None)[0] if nu else np.zeros((0, W.shape[1]))
    if rhs.size and np.linalg.norm(lhs @ F - rhs) > 1e-7 * scale:
        raise SolverError(f"column {j}: the output-nulling friend has residual {np.linalg.norm(lhs @ F - rhs):.3g};"
                          " the subspace computation is ill-conditioned. Rescale the plant.")
    N = _null(lhs, scale) if nu else np.zeros((0, 0))
    A_r = W.T @ (A_ss @ W + B_su @ F)
    B_r = W.T @ B_su @ N

    Y = _stable_subspace(A_r, B_r, scale)
    z0 = W.T @ e
    if np.linalg.norm(z0 - Y @ (Y.T @ z0)) > 1e-7:
        eig = np.linalg.eigvals(A_r) if A_r.size else np.zeros(0)
        raise InfeasibleError(
            f"column {j}: the response can be kept on its patch {S.tolist()} only through a mode that cannot be "
            f"stabilized (eigenvalues of the leakage-free patch dynamics: "
            f"{np.round(eig, 4).tolist()}); no stable localized column exists. Increase d or add actuators.")
    A_s, B_s = Y.T @ A_r @ Y, Y.T @ B_r
    Q_x = W.T @ Q[np.ix_(S, S)] @ W
    R_u = R[np.ix_(U, U)]
    Q_s = Y.T @ (Q_x + F.T @ R_u @ F) @ Y
    Q_s = (Q_s + Q_s.T) / 2
    y0 = Y.T @ z0
    if N.shape[1] == 0:
        Pr = la.solve_discrete_lyapunov(A_s.T, Q_s)
        K = np.zeros((0, Y.shape[1]))
    else:
        S_s = Y.T @ F.T @ R_u @ N
        R_s = N.T @ R_u @ N
        R_s = (R_s + R_s.T) / 2
        if np.linalg.eigvalsh(R_s).min() <= 1e-12 * max(1.0, np.abs(R_s).max()):
            raise InvalidValueError(
                f"column {j}: R_sqrt is singular on the free inputs of the patch (the column LQR is singular). "
                "Pass an R_sqrt of full column rank.")
        Pr, K = _riccati(A_s, B_s, Q_s, R_s, S_s, j)
    Pr = (Pr + Pr.T) / 2
    basis = W @ Y
    input_map = (F @ Y - N @ K) if nu else np.zeros((0, Y.shape[1]))
    return IIRColumn(index=int(j), states=S.copy(), inputs=U.copy(), cost=float(y0 @ Pr @ y0),
                     gain=input_map @ basis.T, basis=basis, riccati=Pr, reduced_closed_loop=A_s - B_s @ K,
                     input_map=input_map, free_inputs=int(N.shape[1]))
