"""The conic path's constraint tightenings, one per kind of disturbance set (the sets call them back)."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.mpc.centralized.blocks import _Block, _coupling_components, _negated_rows, _ones, _product_support
from slspy.mpc.formulation import Support, left_map

__all__: list[str] = []


class _Tightenings:
    """The tightening builder of :class:`~slspy.mpc.centralized.formulation._Formulation`.

    :meth:`_tightening` asks the disturbance set (:meth:`DisturbanceSet.conic_tightening`) for the terms of
    each step; the set calls back one of :meth:`norm_tightening`, :meth:`ellipsoid_tightening`,
    :meth:`interval_tightening` or :meth:`dual_tightening` (``intervals``: the set's intervals, or None).
    The formulation provides ``_cp``, ``T``, ``n``, ``_columns``, ``_intervals`` and ``_coupling``.
    """

    @property
    def intervals(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The disturbance set's intervals when it is one (the multipliers are then eliminated)."""
        return self._intervals

    def _tightening(self, cons: list, H: sp.csr_array, kind: str, disturbance: Any, times: Any = None) -> Any:
        """The ``(rows, len(times))`` tightening of ``H z(k) <= h`` over the disturbance responses (``None``: nominal).

        ``times`` defaults to every constrained step: ``x(1..T-1)`` or ``u(0..T-2)``.
        """
        if disturbance is None:
            return None
        cp, T = self._cp, self.T
        if times is None:
            times = range(1, T) if kind == "x" else range(T - 1)
        columns = []
        for k in times:
            blocks = [(self._columns[i][0] if kind == "x" else self._columns[i][1])[k - i] for i in range(1, k + 1)]
            if not blocks:
                columns.append(np.zeros(H.shape[0]))
                continue
            # the set picks its tightening (DisturbanceSet.conic_tightening calls back one method below)
            columns.append(disturbance.conic_tightening(self, cons, H, blocks))
        return cp.vstack(columns).T if columns else None

    def norm_tightening(self, H: sp.csr_array, blocks: list, sigma: float) -> Any:
        r"""``sigma ||H_r [Phi^{k,1}, ..., Phi^{k,k}]||_2`` for every row ``r`` of ``H``, over its reachable entries.

        Only the entries ``(r, j)`` of ``H Phi`` that can be non-zero enter row ``r``'s norm (the others vanish
        structurally), packed into a ``(rows, width)`` matrix, ``width`` the most any row reaches: the size of
        a locality footprint, not of the network (a norm over every column some row reaches would make the
        problem quadratic in the number of states).
        """
        cp = self._cp
        q = H.shape[0]
        # each block's reachable entries as (matrix, variable, constant): entries = matrix @ variable + constant
        pieces, rows = [], []
        for block in blocks:
            sup = Support.of(_product_support(H, block))
            if sup.size == 0:
                continue
            if block.identity:  # Phi = I: constant entries
                pieces.append((None, None, np.asarray(sp.csr_array(H)[sup.rows, sup.cols], dtype=float).ravel()))
            else:
                L = sp.csr_array(left_map(H, block.support)[sup.cols * q + sup.rows])  # the entries: L v
                if block.affine is not None:  # v = M z + c0 for a variable z (condensed blocks), composed here
                    M, z, c0 = block.affine
                    pieces.append((sp.csr_array(L @ M), z, L @ c0))
                else:
                    pieces.append((L, block.expr, np.zeros(L.shape[0])))
            rows.append(sup.rows)
        if not pieces:
            return np.zeros(q)
        row = np.concatenate(rows)
        counts = np.bincount(row, minlength=q)
        order = np.argsort(row, kind="stable")
        pos = np.empty(row.size, dtype=np.int64)
        pos[order] = np.arange(row.size) - np.repeat(np.cumsum(counts) - counts, counts)
        width = int(counts.max())
        place = sp.csc_array((np.ones(row.size), (pos * q + row, np.arange(row.size))), shape=(q * width, row.size))
        # vec of the (rows, width) matrix, one sparse product per variable: cvxpy is not given an hstack of the
        # entries to place (its coefficient tensors for that grew quadratically with the network)
        offset, constant, expr = 0, np.zeros(q * width), None
        for matrix, variable, const in pieces:
            part = place[:, offset:offset + const.size]
            offset += const.size
            constant += part @ const
            if matrix is not None:
                term = sp.csr_array(part @ matrix) @ variable
                expr = term if expr is None else expr + term
        stacked = constant if expr is None else expr + constant
        return sigma * cp.norm(cp.reshape(stacked, (q, width), order="F"), 2, axis=1)

    def ellipsoid_tightening(self, H: sp.csr_array, blocks: list, E: np.ndarray) -> Any:
        r"""``sum_i ||H_r Phi^{k,i} E||_2`` for every row ``r`` of ``H``: one norm per disturbance time.

        A row ``H_s = -H_r`` (both bounds of one constraint) has the same norms: they are made once (one
        second-order cone per pair and disturbance time, not two).
        """
        cp = self._cp
        partner = _negated_rows(H)
        rows = np.arange(H.shape[0])
        keep = np.flatnonzero((partner < 0) | (rows < partner))
        where = np.empty(H.shape[0], dtype=np.int64)
        where[keep] = np.arange(keep.size)
        mirrored = partner >= 0
        where[mirrored & (rows > partner)] = where[partner[mirrored & (rows > partner)]]
        Hk = sp.csr_array(H)[keep]
        total: Any = np.zeros(keep.size)
        for block in blocks:
            term = block.left(cp, Hk) @ E
            if isinstance(term, np.ndarray):  # Phi = I
                total = total + np.linalg.norm(term, axis=1)
            else:
                total = total + cp.norm(term, 2, axis=1)
        if keep.size == H.shape[0]:
            return total
        return total[where]

    def interval_tightening(self, cons: list, H: sp.csr_array, blocks: list, dist: Any) -> Any:
        r"""The dual tightening with ``Xi`` eliminated, for a set of intervals ``lb_j <= w_j <= ub_j``.

        When every row of ``G`` touches one entry of ``w`` the set is a box (the
        intersection of the rows on each entry), and the inner LP
        ``min {xi' g : xi >= 0, xi' Gbar = c}`` of one entry ``c = (H_r Phi)_j`` is
        ``max(c ub_j, c lb_j)``: an epigraph variable ``t >= c ub_j``, ``t >= c lb_j``
        (``c ub_j`` with ``c >= 0`` when only ``ub_j`` is finite, ``c = 0`` when
        neither is). Each entry is a coupling component of its own, so the exact
        multipliers of :meth:`dual_tightening` are the rows on the entries that
        row ``r`` can reach, and the other entries of ``H_r Phi`` vanish: this is
        the same problem. A row ``H_s = -H_r`` (both bounds of one
        constraint) shares the epigraph variables:
        ``max(-c ub, -c lb) = max(c ub, c lb) - c (ub + lb)``.
        """
        cp = self._cp
        lb, ub = self._intervals
        q = H.shape[0]
        partner = _negated_rows(H)
        total: Any = np.zeros(q)  # a vector even when no block reaches a row (cp.vstack needs the row count)
        for block in blocks:
            sup = Support.of(_product_support(H, block))  # the entries (r, j) of H Phi that can be non-zero
            if sup.size == 0:
                continue
            lo, up = lb[sup.cols], ub[sup.cols]
            if block.identity:  # Phi = I: a constant tightening
                c = np.asarray(sp.csr_array(H)[sup.rows, sup.cols]).ravel()
                with np.errstate(invalid="ignore"):
                    worst = np.maximum(c * up, c * lo)
                if not np.isfinite(worst).all():  # unbounded: leave the infeasibility to the general form
                    total = total + self.dual_tightening(cons, H, [block], dist)
                    continue
                total = total + np.bincount(sup.rows, weights=worst, minlength=q)
                continue
            where = sup.cols * q + sup.rows
            L = sp.csr_array(left_map(H, block.support)[where])  # c = L v (v: the block's entries)
            if block.affine is not None:  # v = M z + c0 for a variable z: c = (L M) z + L c0, composed here
                M, z, c0 = block.affine
                L, v, offset = sp.csr_array(L @ M), z, L @ c0
            else:
                v, offset = block.expr, np.zeros(L.shape[0])
            fin_lo, fin_up = np.isfinite(lo), np.isfinite(up)
            both = np.flatnonzero(fin_lo & fin_up)
            if both.size:
                # entries of a negated row reuse the epigraph variable of their partner's entry
                key = {(int(r), int(j)): e for e, (r, j) in enumerate(zip(sup.rows[both], sup.cols[both]))}
                own = np.array([e for e, (r, j) in enumerate(zip(sup.rows[both], sup.cols[both]))
                                if (int(partner[r]), int(j)) not in key or partner[r] > r], dtype=np.int64)
                source = np.array([e if partner[r] < 0 or partner[r] > r else key.get((int(partner[r]), int(j)), e)
                                   for e, (r, j) in enumerate(zip(sup.rows[both], sup.cols[both]))], dtype=np.int64)
                slot = np.full(both.size, -1, dtype=np.int64)
                slot[own] = np.arange(own.size)
                t = cp.Variable(own.size)
                Lo, oo = L[both[own]], offset[both[own]]
                cons.append(sp.csr_array(sp.diags(up[both[own]]) @ Lo) @ v + up[both[own]] * oo <= t)
                cons.append(sp.csr_array(sp.diags(lo[both[own]]) @ Lo) @ v + lo[both[own]] * oo <= t)
                # entry e: t[slot[source[e]]], minus c_e (ub + lb) when it is the negated copy
                shared = (source != np.arange(both.size)) & (up[both] + lo[both] != 0)  # no term for a symmetric box
                pick = sp.csr_array((np.ones(both.size), (sup.rows[both], slot[source])), shape=(q, own.size))
                total = total + pick @ t
                if shared.any():
                    e = both[shared]
                    corr = sp.csr_array((up[e] + lo[e], (sup.rows[e], np.arange(e.size))), shape=(q, e.size))
                    total = total + sp.csr_array(corr @ L[e]) @ v + corr @ offset[e]
            for side, bound, sign in ((fin_up & ~fin_lo, up, 1.0), (fin_lo & ~fin_up, lo, -1.0)):
                e = np.flatnonzero(side)
                if e.size:
                    cons.append(sign * (L[e] @ v + offset[e]) >= 0)
                    weights = sp.csr_array((bound[e], (sup.rows[e], np.arange(e.size))), shape=(q, e.size))
                    total = total + sp.csr_array(weights @ L[e]) @ v + weights @ offset[e]
            e = np.flatnonzero(~fin_lo & ~fin_up)
            if e.size:
                cons.append(L[e] @ v + offset[e] == 0)
        return total

    def dual_tightening(self, cons: list, H: sp.csr_array, blocks: list, dist: Any) -> Any:
        r"""``sum_i Xi_i gbar`` with ``H Phi^{k,i} = Xi_i Gbar``, ``Xi_i >= 0``: the exact support function.

        By LP duality the worst case of ``c' w`` over ``{w : Gbar w <= gbar}`` is
        ``min {xi' gbar : xi >= 0, Gbar' xi = c}``, exact with no sparsity
        restriction on ``xi``. Row ``r``'s ``c = (H_r Phi^{k,i})'`` is
        structurally zero off the entries it can reach, but its optimal ``xi``
        may need rows of ``Gbar`` on other entries (``e_1 = (g_1 + g_2) / 2`` for
        ``G = [[1, 1], [1, -1]]``). The set is the product of its coupling
        components (:func:`_coupling_components`: the entries linked by rows of
        ``G``), and the support function of a product is the sum over its
        factors, zero on a factor where ``c`` vanishes. So ``xi_r`` is a variable
        exactly on the rows of the components that row ``r`` reaches, with the
        equations on those components' entries: exact, and as local as the
        coupling of ``G`` (a ``G`` that links the whole network gives every row
        multipliers on all of it).
        """
        cp = self._cp
        terms = [b.left(cp, H) for b in blocks]  # H Phi^{k,i}, i = 1..k (w(i-1))
        Gbar, gbar = dist.halfspaces()
        q = H.shape[0]
        entry_of, row_of = self._components(Gbar)
        total: Any = np.zeros(q)  # a vector even when no multiplier is allowed (cp.vstack needs the rows)
        for block, term in zip(blocks, terms):
            reach = _product_support(H, block)  # the entries (r, j) of H Phi that can be non-zero
            touched = _ones(reach @ entry_of)  # (rows, components) the row reaches
            allowed = _ones(touched @ row_of.T)  # (rows, rows of Gbar): the usable multipliers
            # the equations: every reachable entry and every entry of a reached component (where xi Gbar must
            # cancel); elsewhere both sides vanish structurally
            seen = Support.of(sp.csc_array(_ones(reach + touched @ entry_of.T)))
            where = seen.cols * q + seen.rows
            support = Support.of(sp.csc_array(allowed))
            if support.size == 0:
                if where.size:
                    cons.append(cp.vec(term, order="F")[where] == 0)
                continue
            xi = _Block(cp, support, nonneg=True)
            xi_mat = cp.reshape(left_map(sp.identity(q, format="csr"), support) @ xi.expr,
                                (q, Gbar.shape[0]), order="F")
            cons.append(cp.vec(term - xi_mat @ Gbar, order="F")[where] == 0)
            total = total + xi_mat @ gbar
        return total

    def _components(self, Gbar: sp.csr_array) -> tuple[sp.csr_array, sp.csr_array]:
        """:func:`_coupling_components` of ``Gbar``, computed once per formulation."""
        if self._coupling is None:
            self._coupling = _coupling_components(Gbar, self.n)
        return self._coupling
