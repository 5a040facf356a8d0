"""The centralized solve's achievability equations: one block column of the maps and its dynamics constraints."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.mpc.centralized.blocks import _Block, _ones, _pattern, _row_used
from slspy.mpc.formulation import Support, left_map

__all__: list[str] = []


def _achievability(cp: Any, cons: list, A: sp.csr_array, B2: sp.csr_array, length: int,
                   supports: tuple[Support, Support], *, condensed: bool) -> tuple[list, list]:
    r"""Blocks ``Phi_x^{0..length-1}``, ``Phi_u^{0..length-2}`` of one block column, with their achievability.

    The centralized engine's one construction of the achievability equations ``Phi_x^{0} = I``,
    ``Phi_x^{k+1} = A Phi_x^{k} + B2 Phi_u^{k}`` (``k = 0..length-2``) on the locality ``supports =
    (support of Phi_x, support of Phi_u)`` (:class:`~slspy.mpc.formulation.Support`, column-major entries of an
    ``n x n`` / ``m x n`` matrix; a support may leave out whole columns: achievability is column-separable).
    The constraints are appended to ``cons``; returns the lists of :class:`_Block` ``(xs, us)``, ``xs[0]``
    the constant identity.

    ``condensed=True``: the variables are the entries of ``Phi_u`` and every ``Phi_x^{k+1}`` is an affine
    expression of them (entries off the support constrained to zero); ``condensed=False``: ``Phi_x`` are
    variables too, and the equations are explicit rows (what the robust problems' nominal column needs).
    """
    if condensed:
        return _condensed(cp, cons, A, B2, length, supports)
    return _full(cp, cons, A, B2, length, supports)


def _condensed(cp: Any, cons: list, A: sp.csr_array, B2: sp.csr_array, length: int,
               supports: tuple[Support, Support]) -> tuple[list, list]:
    """Blocks ``Phi_x^{0..length-1}``, ``Phi_u^{0..length-2}`` of one block column, with achievability.

    Condensed: the variables are the entries of ``Phi_u^{0..length-2}``; each
    ``Phi_x^{k+1} = A Phi_x^k + B2 Phi_u^k`` is an affine expression of them on
    its support, and its entries off the support are constrained to zero.
    A block's support is the part of the locality support that the expression
    can reach.
    """
    sx, su = supports
    n = A.shape[0]
    xs = [_Block(cp, sx, identity=True)]
    us: list[_Block] = []
    if length == 1:
        return xs, us
    nu = su.size
    psi = cp.Variable((length - 1) * nu)
    inside = sx.cols * n + sx.rows  # vec positions of the support (column-major)
    pick = sp.csr_array((np.ones(sx.size), (np.arange(sx.size), inside)), shape=(sx.size, n * n))
    is_inside = np.zeros(n * n, dtype=bool)
    is_inside[inside] = True
    LA, LB = left_map(A, sx), left_map(B2, su)
    M = sp.csr_array((sx.size, 0))  # Phi_x^k on its support = M psi[:k nu] + c
    c = sx.identity_values()
    for k in range(length - 1):
        full_M = sp.csr_array(sp.hstack([LA @ M, LB], format="csr"))
        full_c = LA @ c
        used = _row_used(full_M) | (full_c != 0)
        off = np.flatnonzero(used & ~is_inside)
        head = psi[: (k + 1) * nu]
        if off.size:
            cons.append(full_M[off] @ head + full_c[off] == 0)
        M, c = sp.csr_array(pick @ full_M), pick @ full_c
        us.append(_Block(cp, su, expr=psi[k * nu:(k + 1) * nu]))
        eff = np.flatnonzero(_row_used(M) | (c != 0))
        support = Support(shape=sx.shape, rows=sx.rows[eff], cols=sx.cols[eff])
        xs.append(_Block(cp, support, expr=M[eff] @ head + c[eff],
                         affine=(sp.csr_array(sp.hstack([M[eff], sp.csr_array((eff.size, psi.size - head.size))])),
                                 psi, c[eff])))
    return xs, us

def _full(cp: Any, cons: list, A: sp.csr_array, B2: sp.csr_array, length: int,
          supports: tuple[Support, Support]) -> tuple[list, list]:
    """As :func:`_condensed`, with ``Phi_x`` as variables and the achievability as equations.

    ``supports`` (default: the locality supports) may leave out whole columns;
    achievability is column by column, so the other columns are unaffected.
    Each ``Phi_x^{k+1}`` is a variable only where ``A Phi_x^k + B2 Phi_u^k``
    can structurally be non-zero (inside the locality support): the entries
    it cannot reach are zero, and as variables they would only add rows that
    repeat one another (a singular KKT system for the interior-point method).
    """
    sup_x, sup_u = supports
    xs = [_Block(cp, sup_x, identity=True)]
    us: list[_Block] = []
    n = A.shape[0]
    eye_n = sp.identity(n, format="csr")
    mask_x, mask_u = _pattern(sup_x), _pattern(sup_u)
    a_abs, b_abs = _ones(A), _ones(B2)
    LB = left_map(B2, sup_u)
    reach_u = _ones(b_abs @ mask_u)
    pattern = _ones(mask_x.multiply(eye_n))  # Phi_x^{0} = I on the kept columns
    previous = sup_x
    for k in range(length - 1):
        pattern = _ones(mask_x.multiply(_ones(a_abs @ pattern + reach_u)))
        support = Support.of(pattern)
        us.append(_Block(cp, sup_u))
        xs.append(_Block(cp, support))
        sel = left_map(eye_n, support)
        used = _row_used(sel) | _row_used(LB)
        if k == 0:
            rhs_const = left_map(A, sup_x) @ sup_x.identity_values()
            rows = np.flatnonzero(used | (rhs_const != 0))
            cons.append(sel[rows] @ xs[k + 1].expr - LB[rows] @ us[k].expr == rhs_const[rows])
        else:
            LA = left_map(A, previous)
            rows = np.flatnonzero(used | _row_used(LA))
            cons.append(sel[rows] @ xs[k + 1].expr - LA[rows] @ xs[k].expr - LB[rows] @ us[k].expr == 0)
        previous = support
    return xs, us
