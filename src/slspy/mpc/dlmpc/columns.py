"""DLMPC's column agents: the achievability equations of one column on its locality footprint and their projections.

Column ``j`` of the maps holds ``y = [X_2..X_T on M[:, j], U_1..U_{T-1} on Mu[:, j]]`` with ``X_1 = e_j`` and
``X_{k+1} = A X_k + B2 U_k`` on the rows the column can reach. :func:`column_system` is DLMPC's one way to these
equations (nominal and robust); they are built by the kernel's per-column entry point
(:func:`slspy.synthesis.core.achievability_dense.dense_equations`) on the column's local blocks. :func:`_column_classes`
groups the columns of identical local data into classes that share one null-space basis (the column phase is then
one matrix product per class).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import InfeasibleError
from slspy.mpc.formulation import locality_masks
from slspy.synthesis.core.achievability import Block, Equation, Term, VariableLayout
from slspy.synthesis.core.achievability_dense import dense_equations

__all__ = ["column_system", "ColumnData"]


class ColumnData:
    """The local blocks of every column, built lazily once per solver and shared by every horizon.

    ``column_system(j, h)`` is needed for each block column of robust DLMPC (horizons ``T, T-1, ..., 2``) and
    again for its cold start; the footprint rows and the dense blocks of ``A`` and ``B2`` on them do not depend on
    the horizon, so they are computed once per column here (``keep=False``: not kept, for a solver that needs
    each column once). The systems themselves are assembled on each call (cheap copies; keeping them would
    hold a dense matrix per column and horizon).
    """

    def __init__(self, Mc: sp.csc_array, Muc: sp.csc_array, Acsc: sp.csc_array, Bcsc: sp.csc_array, *,
                 keep: bool = True) -> None:
        self.Mc, self.Muc, self.Acsc, self.Bcsc = Mc, Muc, Acsc, Bcsc
        self._local: dict[int, tuple] | None = {} if keep else None
        self._layouts: dict[tuple[int, int, int], VariableLayout] = {}  # per (horizon, |Mj|, |Uj|)
        self._terms: dict[int, tuple[Term, ...]] = {}  # the kernel terms of each column (with ``keep``)

    def local(self, j: int) -> tuple:
        """``(Mj, Uj, rows, A_RM, B_RU, a_j, S)`` of column ``j`` (cached)."""
        got = None if self._local is None else self._local.get(j)
        if got is None:
            Mc, Muc, Acsc, Bcsc = self.Mc, self.Muc, self.Acsc, self.Bcsc
            Mj = Mc.indices[Mc.indptr[j]:Mc.indptr[j + 1]]
            Uj = Muc.indices[Muc.indptr[j]:Muc.indptr[j + 1]]
            parts = [Mj, Acsc.indices[Acsc.indptr[j]:Acsc.indptr[j + 1]]]
            parts += [Acsc.indices[Acsc.indptr[c]:Acsc.indptr[c + 1]] for c in Mj]
            parts += [Bcsc.indices[Bcsc.indptr[c]:Bcsc.indptr[c + 1]] for c in Uj]
            rows = np.unique(np.concatenate(parts))
            S = np.zeros((rows.size, Mj.size))
            S[np.searchsorted(rows, Mj), np.arange(Mj.size)] = 1.0
            got = (Mj, Uj, rows, _dense_block(Acsc, rows, Mj), _dense_block(Bcsc, rows, Uj),
                   _dense_block(Acsc, rows, np.array([j]))[:, 0], S)
            if self._local is not None:
                self._local[j] = got
        return got

    def system(self, j: int, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`column_system` of column ``j`` at ``horizon``."""
        local = self.local(j)
        terms = None if self._local is None else self._terms.get(j)
        if terms is None:
            terms = _column_terms(local)
            if self._local is not None:
                self._terms[j] = terms
        return _column_achievability(local, horizon, self._layouts, terms)


def _supports(A: sp.csr_array, B2: sp.csr_array, locality: int) -> tuple[sp.csr_array, sp.csr_array]:
    """The locality supports ``(M, Mu)`` of ``Phi_x[k]`` and ``Phi_u[k]`` as CSR patterns with sorted indices.

    :func:`slspy.mpc.formulation.locality_masks` (``M = (I | (A != 0))^(d-1)``, ``Mu = |B2|' M``): the one
    locality convention of slspy.mpc.
    """
    mask_x, mask_u = locality_masks(A, B2, locality)
    M, Mu = sp.csr_array(mask_x), sp.csr_array(mask_u)
    M.sort_indices()
    Mu.sort_indices()
    return M, Mu


def _column_layout(T: int, nxj: int, nuj: int) -> VariableLayout:
    """The kernel layout of one column's unknowns ``[X_2..X_T (nxj rows each), U_1..U_{T-1} (nuj rows each)]``."""
    nx = (T - 1) * nxj
    ids_x, ids_u = np.arange(nx), np.arange(nx, nx + (T - 1) * nuj)
    return VariableLayout({
        "x": Block("x", (nxj, 1), T + 1, 2 + ids_x // max(nxj, 1), ids_x % max(nxj, 1),
                   np.zeros(nx, dtype=np.int64), ids_x),
        "u": Block("u", (nuj, 1), T + 1, 1 + (ids_u - nx) // max(nuj, 1), (ids_u - nx) % max(nuj, 1),
                   np.zeros(ids_u.size, dtype=np.int64), ids_u),
    }, nx + ids_u.size)


def _column_terms(local: tuple) -> tuple[Term, ...]:
    """The kernel's state-feedback terms ``X[tau+1] - A X[tau] - B2 U[tau]`` on the column's local blocks.

    ``X`` and ``U`` are indexed from 1 here (``X_1 = e_j`` is the constant), so equation block ``k`` holds
    ``S X_{k+2} - A_RM X_{k+1} - B_RU U_{k+1}``: shifts 2, 1, 1.
    """
    _, _, _, A_RM, B_RU, _, S = local
    return (Term("x", left=S, shift=2), Term("x", left=A_RM, shift=1, scale=-1.0),
            Term("u", left=B_RU, shift=1, scale=-1.0))


def _column_achievability(local: tuple, horizon: int, layouts: dict | None = None,
                          terms: tuple[Term, ...] | None = None
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """DLMPC's achievability equations of a column, from the kernel (:func:`~slspy.synthesis.core.achievability_dense.\
dense_equations`): ``(E, b, Mj, Uj)``.

    ``local = (Mj, Uj, rows, A_RM, B_RU, a_j, S)`` is :meth:`ColumnData.local` of column ``j``: its state rows
    ``Mj = M[:, j]`` and input rows ``Uj = Mu[:, j]``, the rows ``R`` it can reach, the dense blocks
    ``A[R, Mj]``, ``B2[R, Uj]``, ``A[R, j]`` and the selector ``S = I[R, Mj]``. Unknowns
    ``y = [X_2..X_T on Mj, U_1..U_{T-1} on Uj]`` (``T = horizon``; maps ``"x"``, ``"u"`` of one column on the
    footprint); the kernel's state-feedback terms on the local blocks give, block ``k = 0..T-2`` of ``|R|``
    rows, ``S X_{k+2} - A_RM X_{k+1} - B_RU U_{k+1} = 0`` with ``X_1 = e_j`` (so ``b = A[R, j]`` in block 0).
    """
    Mj, Uj, rows, A_RM, B_RU, a_j, S = local
    T = horizon
    nr, nxj, nuj = rows.size, Mj.size, Uj.size
    layout = None if layouts is None else layouts.get((T, nxj, nuj))
    if layout is None:
        layout = _column_layout(T, nxj, nuj)
        if layouts is not None:
            layouts[(T, nxj, nuj)] = layout
    rhs = np.zeros((T - 1) * nr)
    rhs[:nr] = a_j
    if terms is None:
        terms = _column_terms(local)
    E, b = dense_equations(layout, [Equation("column", (nr, 1), T - 1, terms, rhs)])
    return E, b, Mj, Uj


def _col_chunk(item: tuple) -> np.ndarray:
    """Column phase on one chunk of columns: project the averaged copies onto the achievability set."""
    static, vbar = item
    out = np.empty_like(vbar)
    for cls in static["classes"]:
        lo, hi = cls["slice"]
        y0 = vbar[lo:hi].reshape(-1, cls["p"])
        sqrtw = cls["sqrtw"]
        if sqrtw is not None:
            y0 = y0 * sqrtw
        if "Pi" in cls:  # entries without copies (weight 0): the oblique projection y = Pi v + off
            Pi = cls["Pi"]
            y = y0 @ Pi.T if Pi.ndim == 2 else np.einsum("cpq,cq->cp", Pi, y0)
            y += cls["off"]
            out[lo:hi] = y.ravel()
            continue
        N = cls["N"]
        if N.ndim == 2:
            y = (y0 @ N) @ N.T
        else:
            y = np.einsum("cpr,cr->cp", N, np.einsum("cpr,cp->cr", N, y0))
        y += cls["yb"]
        if sqrtw is not None:
            y /= sqrtw
        out[lo:hi] = y.ravel()
    return out


def column_system(j: int, horizon: int, Mc: sp.csc_array, Muc: sp.csc_array, Acsc: sp.csc_array,
                  Bcsc: sp.csc_array) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The achievability ``E y = b`` of column ``j`` on its footprint, and its state and input rows ``Mj, Uj``.

    DLMPC's achievability equations (nominal and robust, every block column) are built by
    :func:`_column_achievability`; the solvers reach it through :class:`ColumnData`, which caches the
    horizon-independent blocks.

    Layout: ``y = [X_2..X_T on Mj, U_1..U_{T-1} on Uj]`` (``T = horizon``; ``X_k`` is column ``j`` of
    ``Phi_x[k]`` on the rows ``Mj = M[:, j]``, ``U_k`` of ``Phi_u[k]`` on ``Uj = Mu[:, j]``), ``X_1 = e_j``,
    and the equations ``X_{k+1} = A X_k + B2 U_k`` (``k = 1..T-1``) on the rows ``R`` the column can reach
    (``Mj`` and the rows of ``A[:, Mj]``, ``A[:, j]``, ``B2[:, Uj]``): ``E`` has ``(T - 1) |R|`` rows, one
    block of ``|R|`` per ``k``, and ``b`` is ``A[R, j]`` in the first block, 0 elsewhere.
    """
    return ColumnData(Mc, Muc, Acsc, Bcsc, keep=False).system(j, horizon)


def _column_classes(columns: Any, horizon: int, data: ColumnData, count_x: np.ndarray, count_u: np.ndarray,
                    cache: dict, locality: int) -> list[dict]:
    """The column projections of ``columns``, grouped into classes (shared basis or batched).

    Column ``j``'s entries are ``[X_2..X_T on M[:, j], U_1..U_{T-1} on Mu[:, j]]`` (``T = horizon``), with
    ``X_1 = I``, ``X_{k+1} = A X_k + B2 U_k``; ``count_x[i]`` (``count_u[i]``) copies of state (input) row
    ``i`` weigh its entries in the projection; a zero count leaves the entry free (it has no copy, and the
    projection is the oblique one of :func:`_oblique_projection`). ``cache`` shares the bases between calls
    (key: the local system's bytes, so columns of identical local structure share one basis).
    """
    T = horizon
    patterns: dict[tuple, list] = {}
    oblique: dict[tuple, list] = {}
    for j in columns:
        E, b, Mj, Uj = data.system(j, T)
        pj = E.shape[1]
        sqrtw = np.sqrt(np.concatenate([np.tile(count_x[Mj], T - 1), np.tile(count_u[Uj], T - 1)]))
        if not np.all(sqrtw > 0):
            key = ("oblique", E.shape, E.tobytes(), b.tobytes(), sqrtw.tobytes())
            got = cache.get(key)
            if got is None:
                got = _oblique_projection(E, b, sqrtw, j, locality)
                cache[key] = got
            oblique.setdefault((pj, id(got[0])), []).append((j, got))
            continue
        F = E / sqrtw
        key = (F.shape, F.tobytes(), b.tobytes())
        got = cache.get(key)
        if got is None:
            got = _nullspace(F, b, j, locality)
            cache[key] = got
        patterns.setdefault((pj, got[0].shape[1], id(got[0])), []).append((j, got, sqrtw))
    unit = all(bool(np.all(w == 1.0)) for members in patterns.values() for _, _, w in members)
    classes = []
    batched: dict[tuple[int, int], list] = {}
    for (pj, rk, _), members in patterns.items():
        if len(members) >= 8:
            N, yb = members[0][1]
            classes.append({"cols": np.array([j for j, _, _ in members]), "p": pj,
                            "sqrtw": members[0][2], "N": N, "yb": yb})
        else:
            batched.setdefault((pj, rk), []).extend(members)
    for (pj, _rk), members in batched.items():
        classes.append({"cols": np.array([j for j, _, _ in members]), "p": pj,
                        "sqrtw": np.array([w for _, _, w in members]),
                        "N": np.array([g[0] for _, g, _ in members]),
                        "yb": np.array([g[1] for _, g, _ in members])})
    if unit:  # every entry is copied once: no weighting
        for cls in classes:
            cls["sqrtw"] = None
    stacked: dict[int, list] = {}
    for (pj, _), members in oblique.items():
        if len(members) >= 8:
            classes.append({"cols": np.array([j for j, _ in members]), "p": pj, "sqrtw": None,
                            "Pi": members[0][1][0], "off": members[0][1][1]})
        else:
            stacked.setdefault(pj, []).extend(members)
    for pj, members in stacked.items():
        classes.append({"cols": np.array([j for j, _ in members]), "p": pj, "sqrtw": None,
                        "Pi": np.array([g[0] for _, g in members]), "off": np.array([g[1] for _, g in members])})
    return classes


def _oblique_projection(E: np.ndarray, b: np.ndarray, sqrtw: np.ndarray, j: int,
                        locality: int) -> tuple[np.ndarray, np.ndarray]:
    """``argmin_y ||W^(1/2) (y - v)||^2`` s.t. ``E y = b`` for weights ``W`` with zeros, as ``y = Pi v + off``.

    With ``y = yb + N z`` (``N`` a null-space basis of ``E``), ``z = pinv(W^(1/2) N) W^(1/2) (v - yb)``: the
    weighted entries are determined, the free ones take the minimum-norm ``z``.
    """
    N, yb = _nullspace(E, b, j, locality)
    WN = sqrtw[:, None] * N
    Pi = N @ np.linalg.pinv(WN, rcond=1e-12) * sqrtw[None, :]
    return np.ascontiguousarray(Pi), yb - Pi @ yb


def _nullspace(F: np.ndarray, b: np.ndarray, j: int, locality: int) -> tuple[np.ndarray, np.ndarray]:
    """A null-space basis of ``F`` and the minimum-norm solution of ``F y = b`` (column ``j``)."""
    U, s, Vt = np.linalg.svd(F, full_matrices=True)
    tol = max(F.shape) * np.finfo(float).eps * (s[0] if s.size else 0.0)
    rank = int((s > tol).sum())
    yb = Vt[:rank].T @ ((U[:, :rank].T @ b) / s[:rank])
    if np.linalg.norm(F @ yb - b) > 1e-8 * (1.0 + np.linalg.norm(b)):
        raise InfeasibleError(
            f"locality d = {locality} is too small: column {j} of the closed-loop maps has no "
            "response satisfying the dynamics inside its locality footprint. Increase locality."
        )
    return np.ascontiguousarray(Vt[rank:].T), yb



def _dense_block(Acsc: sp.csc_array, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``A[rows][:, cols]`` as a dense block; every nonzero of ``A[:, cols]`` must lie in ``rows`` (sorted)."""
    out = np.zeros((rows.size, cols.size))
    for k, j in enumerate(cols):
        s, e = Acsc.indptr[j], Acsc.indptr[j + 1]
        out[np.searchsorted(rows, Acsc.indices[s:e]), k] = Acsc.data[s:e]
    return out




def _affine_chunk(item: tuple) -> np.ndarray:
    """Column phase on one chunk: its projections as one block-diagonal affine map ``y = Op v + off``."""
    static, vbar = item
    return static["op"] @ vbar + static["off"]


def _class_operators(cls: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """The dense affine map ``(Op, off)`` of every column of one class of :func:`_column_classes`."""
    count = cls["cols"].size
    out = []
    for c in range(count):
        if "Pi" in cls:
            Pi = cls["Pi"] if cls["Pi"].ndim == 2 else cls["Pi"][c]
            off = cls["off"] if cls["off"].ndim == 1 else cls["off"][c]
            out.append((Pi, off))
            continue
        N = cls["N"] if cls["N"].ndim == 2 else cls["N"][c]
        yb = cls["yb"] if cls["yb"].ndim == 1 else cls["yb"][c]
        w = cls["sqrtw"]
        if w is None:
            out.append((N @ N.T, yb))
        else:
            w = w if w.ndim == 1 else w[c]
            out.append(((N @ N.T) * (w[None, :] / w[:, None]), yb / w))
    return out


def _block_diagonal(blocks: list[np.ndarray]) -> sp.csr_array:
    """``scipy.sparse.block_diag(blocks, format="csr")`` for dense square blocks, vectorized per run of equal sizes.

    The same matrix without its explicit zeros (which scipy keeps): each row's non-zeros in column order, so a
    product with it adds the same terms in the same order. Consecutive blocks of one size (a column class) are
    converted together, in order, so the entries come out row-major with no sort.
    """
    sizes = np.array([b.shape[0] for b in blocks], dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    total = int(starts[-1])
    if not blocks:
        return sp.csr_array((0, 0))
    cuts = np.concatenate([[0], np.flatnonzero(np.diff(sizes)) + 1, [sizes.size]])
    counts = np.zeros(total, dtype=np.int64)
    cols, vals = [], []
    for lo, hi in zip(cuts[:-1], cuts[1:]):
        size = int(sizes[lo])
        stack = np.stack(blocks[lo:hi])  # (k, s, s), one run of equal sizes
        keep = stack != 0
        base = starts[lo:hi][:, None, None]
        cols.append(np.broadcast_to(base + np.arange(size)[None, None, :], stack.shape)[keep])
        vals.append(stack[keep])
        counts[starts[lo]:starts[hi]] = keep.sum(axis=2).ravel()
    indptr = np.concatenate([[0], np.cumsum(counts)])
    return sp.csr_array((np.concatenate(vals), np.concatenate(cols), indptr), shape=(total, total))
