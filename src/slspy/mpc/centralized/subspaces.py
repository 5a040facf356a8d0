"""The robust problems' nominal subspaces: the nominal trajectories of localized maps as input constraints."""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import numpy as np
import scipy.sparse as sp

import slspy.mpc.centralized.limits as limits
from slspy.synthesis.core.achievability import Block, Equation, Term, VariableLayout
from slspy.synthesis.core.achievability_dense import dense_equations

__all__: list[str] = []


def _column_responses(A: np.ndarray, B: np.ndarray, inputs: np.ndarray, j: int, T: int) -> list:
    """``[(Y_k, y0_k)]``, ``k = 1..T-1``: column ``j``'s response ``y(k) = Y_k v + y0_k`` to the inputs ``v``.

    The kernel's achievability equations of column ``j`` (:func:`~slspy.synthesis.core.achievability_dense.\
dense_equations`): unknowns ``y(1..T-1)`` (every state) and ``v(0..T-2)`` (the input rows ``inputs``),
    equation block ``k = 0..T-2``: ``y(k+1) - A y(k) - B2 v(k) = delta(k) A e_j`` (``y(0) = e_j``). They are unit
    block-lower-bidiagonal in ``y``, so forward substitution gives ``y`` as an affine function of ``v``.
    """
    n, ni = A.shape[0], inputs.size
    nx, nv = (T - 1) * n, (T - 1) * ni
    ids_x, ids_v = np.arange(nx), np.arange(nx, nx + nv)
    layout = VariableLayout({
        "x": Block("x", (n, 1), T, 1 + ids_x // n, ids_x % n, np.zeros(nx, dtype=np.int64), ids_x),
        "u": Block("u", (ni, 1), T, (ids_v - nx) // max(ni, 1), (ids_v - nx) % max(ni, 1),
                   np.zeros(nv, dtype=np.int64), ids_v),
    }, nx + nv)
    rhs = np.zeros(nx)
    rhs[:n] = A[:, j]
    E, e = dense_equations(layout, [Equation("column", (n, 1), T - 1, (
        Term("x", shift=1), Term("x", left=A, scale=-1.0), Term("u", left=B[:, inputs], scale=-1.0)), rhs)])
    out = []
    for k in range(T - 1):
        r = slice(k * n, (k + 1) * n)
        Bk = np.zeros((n, nv))
        Bk[:, k * ni:(k + 1) * ni] = -E[r, nx + k * ni:nx + (k + 1) * ni]
        if k == 0:
            Y, y0 = Bk, e[r]
        else:  # y(k+1) = -E_k,k y(k) + ...: the block left of the unit diagonal is -A
            Ek = E[r, (k - 1) * n:k * n]
            Y, y0 = -(Ek @ Y) + Bk, -(Ek @ y0)
        out.append((Y, y0))
    return out


class _NominalSubspaces:
    r"""The nominal trajectories ``Phi^{.,0} x(0)`` of localized maps, as input constraints ``C u = C P_u x(0)``.

    Column ``j`` of the maps is a trajectory ``y_j`` from ``e_j`` (``y_j(0) = e_j``,
    ``y_j(k+1) = A y_j(k) + B2 v_j(k)``) with ``y_j(k)`` on column ``j`` of the
    locality support and ``v_j(k)`` on column ``j`` of the input support; its
    inputs ``v_j = (v_j(0), ..., v_j(T-2))`` form an affine set ``p_j + range(V_j)``
    (``p_j`` one of them, ``V_j`` the directions). The columns are independent,
    so the nominal trajectories ``sum_j x0_j y_j`` are exactly the trajectories
    of ``x(k+1) = A x(k) + B2 u(k)`` from ``x(0)`` whose inputs lie in
    ``P_u x(0) + S``, ``P_u = [p_1 ... p_n]``, ``S = sum_{j : x0_j != 0} range(V_j)``
    (a trajectory from ``0`` is determined by its inputs). With ``C`` an
    orthonormal basis of the complement of ``S`` (SVD, relative rank tolerance
    ``1e-10``) that is ``C u = C P_u x(0)``: affine in ``x(0)`` for a fixed set
    of non-zero entries, and no rows at all when the locality does not bind
    (``S`` is every input sequence). When some column has no such trajectory (a
    locality that cannot be met), the maps problem is infeasible for every
    ``x(0)``; :meth:`or_none` then returns ``None`` and the maps are solved.
    ``u = vec(u(0), ..., u(T-2))``, column-major.
    """

    def __init__(self, A: sp.csr_array, B2: sp.csr_array, mask_x: sp.sparray, mask_u: sp.sparray,
                 horizon: int) -> None:
        import scipy.linalg as sla

        A, B = sp.csr_array(A).toarray(), sp.csr_array(B2).toarray()
        n, m, T = A.shape[0], B.shape[1], horizon
        mx, mu = sp.csc_array(mask_x).toarray() != 0, sp.csc_array(mask_u).toarray() != 0
        self.feasible = True
        Pu, directions = np.zeros((m * (T - 1), n)), []
        for j in range(n):
            inputs = np.flatnonzero(mu[:, j])
            nv = inputs.size * (T - 1)
            # y(k) = Y v + y0 for v = (v(0), ..., v(T-2)) on the input support; off the support y(k) = 0
            rows, rhs = [], []
            for Y, y0 in _column_responses(A, B, inputs, j, T):
                rows.append(Y[~mx[:, j]])
                rhs.append(-y0[~mx[:, j]])
            E, f = np.vstack(rows), np.concatenate(rhs)
            if E.shape[0]:
                v, *_ = np.linalg.lstsq(E, f, rcond=None)
                if np.linalg.norm(E @ v - f) > 1e-9 * (1.0 + np.linalg.norm(f)) * (1.0 + np.abs(E).max(initial=0.0)):
                    self.feasible = False
                    return
                N = sla.null_space(E)
            else:
                v, N = np.zeros(nv), np.eye(nv)
            place = (np.arange(T - 1)[:, None] * m + inputs[None, :]).ravel()  # v's entries in vec(u)
            Pu[place, j] = v
            D = np.zeros((m * (T - 1), N.shape[1]))
            D[place] = N
            directions.append(D)
        self.Pu = Pu
        # the state part of P: the trajectories from e_j with the inputs p_j (used when S = {0})
        Px, y = np.zeros((n * (T - 1), n)), np.eye(n)
        for k in range(T - 1):
            y = A @ y + B @ Pu[k * m:(k + 1) * m]
            Px[k * n:(k + 1) * n] = y
        self.Px = Px
        self._directions = directions
        self._generic_rank, self.generic = self._complement(np.ones(n, dtype=bool))
        self._cache: OrderedDict[bytes, tuple[Any, np.ndarray]] = OrderedDict()

    def or_none(self) -> _NominalSubspaces | None:
        return self if self.feasible else None

    def rows(self, C: np.ndarray) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray] | None]:
        """``(C, C P_u, fixed)`` for :class:`_Formulation`; ``fixed = (P_x, P_u)`` when ``S = {0}``."""
        return C, C @ self.Pu, ((self.Px, self.Pu) if C.shape[0] == self.Pu.shape[0] else None)

    def _complement(self, active: np.ndarray) -> tuple[int, np.ndarray]:
        """``(dim S, C)`` for the non-zero entries ``active``: rows of ``C`` span the complement of ``S``."""
        size = self.Pu.shape[0]
        blocks = [d for d, a in zip(self._directions, active) if a and d.shape[1]]
        if not blocks:
            return 0, np.eye(size)
        U, sv, _ = np.linalg.svd(np.hstack(blocks), full_matrices=True)
        rank = int(np.sum(sv > 1e-10 * sv[0])) if sv.size and sv[0] > 0 else 0
        return rank, U[:, rank:].T.copy()

    def basis(self, active: np.ndarray) -> tuple[Any, np.ndarray]:
        """``(key, C)`` for the non-zero entries ``active`` of ``x(0)``; ``key`` names the subspace."""
        token = np.asarray(active, dtype=bool).tobytes()
        if token not in self._cache:
            rank, C = self._complement(active)
            # S(active) lies in the generic S; with its dimension it is the generic S
            self._cache[token] = ("generic", self.generic) if rank == self._generic_rank else (token, C)
            if len(self._cache) > limits._SUBSPACE_CACHE:
                self._cache.popitem(last=False)
        self._cache.move_to_end(token)
        return self._cache[token]
