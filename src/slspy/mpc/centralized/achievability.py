"""The centralized solve's achievability equations: one block column of the maps and its dynamics constraints.

The equations come from the kernel, :mod:`slspy.synthesis.core.achievability` (``build_equations`` over the
column-major masked vectors of :mod:`slspy.mpc.formulation`); this module only chooses the supports and turns
the rows into cvxpy constraints.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.mpc.centralized.blocks import _Block, _ones, _pattern, _row_used
from slspy.mpc.formulation import Support
from slspy.synthesis.core.achievability import Equation, Term, VariableLayout, build_equations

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
    LA, LB = _step_operators(A, B2, sx, su)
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

def _step_operators(A: sp.csr_array, B2: sp.csr_array, sx: Support, su: Support) -> tuple[sp.csr_array, sp.csr_array]:
    """``(LA, LB)`` with ``LA v_x + LB v_u = vec(A Phi_x + B2 Phi_u)`` (column-major ``vec``), from the kernel.

    The terms ``A Phi_x[tau]`` and ``B2 Phi_u[tau]`` of the kernel's state-feedback equation on one tap of the
    masked vectors (:class:`~slspy.mpc.formulation.Support`, ``order="F"``), rows put in column-major order.
    """
    n, m = A.shape[0], B2.shape[1]
    layout = VariableLayout.from_taps({"x": (n, n), "u": (m, n)}, {"x": [_pattern(sx)], "u": [_pattern(su)]},
                                      taps=1, strictly_proper=(), order="F")
    eqs = build_equations(layout, [Equation("step", (n, n), 1, (Term("x", left=A), Term("u", left=B2)))])
    f = np.arange(n * n)
    E = sp.csr_array(eqs.E[(f % n) * n + f // n])  # row j n + i of vec(.) is row i n + j of the kernel's C order
    return sp.csr_array(E[:, : sx.size]), sp.csr_array(E[:, sx.size:])


def _full(cp: Any, cons: list, A: sp.csr_array, B2: sp.csr_array, length: int,
          supports: tuple[Support, Support]) -> tuple[list, list]:
    """As :func:`_condensed`, with ``Phi_x`` as variables and the achievability as the kernel's equations.

    ``supports`` (default: the locality supports) may leave out whole columns;
    achievability is column by column, so the other columns are unaffected.
    Each ``Phi_x^{k+1}`` is a variable only where ``A Phi_x^k + B2 Phi_u^k``
    can structurally be non-zero (inside the locality support): the entries
    it cannot reach are zero, and as variables they would only add rows that
    repeat one another (a singular KKT system for the interior-point method).
    The rows are those of :func:`~slspy.synthesis.core.achievability.build_equations` over the masked
    vectors (``Phi_x^0 = I`` on the kept columns is the constant of the first tap), compressed to the rows some
    entry touches, tap by tap in column-major order.
    """
    sup_x, sup_u = supports
    xs = [_Block(cp, sup_x, identity=True)]
    us: list[_Block] = []
    n, m = A.shape[0], B2.shape[1]
    if length == 1:
        return xs, us
    eye_n = sp.identity(n, format="csr")
    mask_x, mask_u = _pattern(sup_x), _pattern(sup_u)
    a_abs, b_abs = _ones(A), _ones(B2)
    reach_u = _ones(b_abs @ mask_u)
    pattern = _ones(mask_x.multiply(eye_n))  # Phi_x^{0} = I on the kept columns
    taps_x: list[Any] = [None]
    for _ in range(length - 1):
        pattern = _ones(mask_x.multiply(_ones(a_abs @ pattern + reach_u)))
        taps_x.append(pattern)
    layout = VariableLayout.from_taps({"x": (n, n), "u": (m, n)},
                                      {"x": taps_x, "u": [mask_u] * (length - 1) + [sp.csr_array((m, n))]},
                                      taps=length, strictly_proper=("x",), order="F")
    kept = np.zeros(n)
    kept[sup_x.rows[sup_x.rows == sup_x.cols]] = 1.0
    rhs = np.zeros((length - 1) * n * n)
    rhs[: n * n] = (A @ sp.diags(kept)).toarray().ravel()  # A Phi_x^0
    dynamics = Equation("dynamics", (n, n), length - 1, (Term("x", shift=1), Term("x", left=A, scale=-1.0),
                                                          Term("u", left=B2, scale=-1.0)), rhs)
    eqs = build_equations(layout, [dynamics])
    E, e, rows = eqs.compressed()
    labels = eqs.labels(rows)
    order = np.lexsort((labels[:, 2], labels[:, 3], labels[:, 1]))  # by tap, then column-major
    E, e, tap = sp.csr_array(E[order]), e[order], labels[order, 1]
    bx, bu = layout["x"], layout["u"]
    for k in range(length - 1):
        xs.append(_Block(cp, Support.of(taps_x[k + 1])))
        us.append(_Block(cp, sup_u))
        here = np.flatnonzero(tap == k)
        Ek = sp.csr_array(E[here])
        sel, LB = Ek[:, bx.ids[bx.tau == k + 1]], -Ek[:, bu.ids[bu.tau == k]]
        if k == 0:
            cons.append(sel @ xs[1].expr - LB @ us[0].expr == e[here])
        else:
            LA = -Ek[:, bx.ids[bx.tau == k]]
            cons.append(sel @ xs[k + 1].expr - LA @ xs[k].expr - LB @ us[k].expr == 0)
    return xs, us
