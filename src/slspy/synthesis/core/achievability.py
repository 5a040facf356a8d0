r"""The one builder of achievability equations: sparse ``E v = e`` over FIR maps stored on their supports.

Every achievability constraint of the package is a set of matrix equations,
one per tap ``tau = 0..taps-1``,

.. math::

    \sum_k s_k\, L_k\, \mathrm{Var}_k[\tau + \mathrm{shift}_k]\, R_k = \mathrm{RHS}[\tau],

with constant matrices ``L_k``, ``R_k`` (``None``: identity), a scalar ``s_k`` and
a shift (a coefficient ``tau + shift`` outside the map's taps is zero). This
module turns such :class:`Equation` objects into one sparse matrix over a
documented variable layout (:class:`VariableLayout`), with row labels
``(equation, tau, i, j)`` for diagnostics.

**Variable layout.** Each FIR map (a *block*: ``Phi_x``, ``Phi_u``, ``Y``, ...)
keeps only its free entries, listed as ``(tau, row, col)`` with the index of
the unknown that holds each (:class:`Block`). The default order
(:meth:`VariableLayout.from_masks`, :meth:`VariableLayout.from_taps`) is block by
block, tap by tap, row-major within a tap: the order of
:class:`~slspy.synthesis.core.variables.FIRVariables` (C order over
``(tau, row, col)`` of the mask), so ``E`` acts on the solve paths' decision
vector ``v`` unchanged. Any other numbering (a column's unknowns interleaved by
``tau``, as the diagnostics use) is a layout with other indices.

**Rows.** Equation ``q`` of shape ``(R, C)`` over ``taps`` taps owns the rows
``offset_q + tau R C + i C + j`` (C order over ``(tau, i, j)``), equations in the
order given. :class:`AchievabilityEquations` holds all rows (structurally empty
ones too) and can compress to the rows that some unknown or the right-hand side
touches (:meth:`AchievabilityEquations.compressed`).

The users, each with its equations:

* SLS state feedback (:func:`state_feedback_equations`):
  ``Phi_x[tau+1] - A Phi_x[tau] - B2 Phi_u[tau] = delta(tau) I``;
* SLS output feedback (:func:`output_feedback_equations`), both sides:
  ``[zI - A, -B2] Phi = [I 0]`` and ``Phi [zI - A; -C2] = [I; 0]``;
* the column-wise (per column ``j``) SLS problems and their diagnostics: the
  state-feedback equation on an ``(n, 1)`` block with right-hand side ``e_j``
  (:func:`column_equations`); the column solver's row footprint
  (:func:`row_footprint`) is the kernel's per-column entry point: it gives the
  rows each column's unknowns touch without forming ``E`` for the network;
* IOP (:func:`iop_image_equations`): ``X = I + G * Y``, ``Z = I + Y * G``,
  ``W = G + G * Y * G`` are terms ``G[k] Y[tau - k]`` (shift ``-k``) and
  ``G[k] Y[tau - k - l] G[l]``;
* **SLS-MPC**: the horizon-``T`` response ``Phi_x[0] = I``,
  ``Phi_x[k+1] = A Phi_x[k] + B2 Phi_u[k]`` (``k = 0..T-1``) on the supports
  ``mask_x``, ``mask_u`` of :func:`slspy.mpc.locality_masks`. The masked vectors of
  :mod:`slspy.mpc.formulation` (:class:`~slspy.mpc.formulation.Support`) list a tap's entries
  column-major, so the builders take ``VariableLayout.from_taps(..., order="F")``:

  - the centralized full form (``mpc/centralized/achievability.py::_full``): ``Phi_x`` strictly
    proper in the layout (``Phi_x[0] = I`` on the kept columns is the constant ``A Phi_x[0]`` of the
    first tap's right-hand side), one ``"dynamics"`` equation with the terms of
    :func:`state_feedback_equations`, :meth:`AchievabilityEquations.compressed` rows put back in
    column-major order by their :meth:`~AchievabilityEquations.labels`;
  - the centralized condensed form (``_condensed``): the operators of ``A Phi_x`` and ``B2 Phi_u`` on
    one tap (``_step_operators``: the kernel's terms); eliminating ``Phi_x`` tap by tap leaves the
    rows off ``mask_x`` as the constraints;
  - DLMPC (``mpc/dlmpc/columns.py``), column by column on the column's footprint ``R``: the same
    terms with the column's local dense blocks as factors (``S = I[R, M_j]``, ``A[R, M_j]``,
    ``B2[R, U_j]``) through :func:`.achievability_dense.dense_equations`, the per-column entry point (a write plan per
    layout and structure, kept on the layout; as fast as a hand-written dense fill);
  - the robust problems' nominal subspaces (``mpc/centralized/subspaces.py``): each column's
    equations on every state through :func:`.achievability_dense.dense_equations`, solved by forward substitution.

  Their boolean powers come from :mod:`slspy.synthesis.core.locality` (the one boolean matrix power).

Every builder is vectorized over the entries of a block (no per-entry Python
loop): a term expands each entry ``(tau, i, j)`` over column ``i`` of ``L`` and
row ``j`` of ``R``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import DimensionError, InvalidValueError

__all__ = ["Block", "VariableLayout", "Term", "Equation", "AchievabilityEquations", "build_equations",
           "identity_rhs", "state_feedback_equations", "output_feedback_equations", "column_equations",
           "iop_image_equations", "row_footprint"]


def _clean(M: Any, fmt: str) -> sp.sparray:
    out = sp.csc_array(M, dtype=float) if fmt == "csc" else sp.csr_array(M, dtype=float)
    out.sum_duplicates()
    out.eliminate_zeros()
    out.sort_indices()
    return out


def _expand(indptr: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each ``k`` in ``keys`` the positions ``indptr[k]..indptr[k+1]``: ``(owner, position)`` arrays."""
    counts = (indptr[keys + 1] - indptr[keys]).astype(np.int64)
    owner = np.repeat(np.arange(keys.size), counts)
    starts = np.repeat(indptr[keys].astype(np.int64) - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    return owner, starts + np.arange(owner.size)


@dataclass(frozen=True, eq=False)
class Block:
    """The free entries of one FIR map: entry ``k`` is ``Var[tau[k]][row[k], col[k]]``, unknown ``ids[k]``.

    Attributes
    ----------
    name : str
        The map's name (``"x"``, ``"u"``, ``"xx"``, ..., ``"Y"``).
    shape : tuple of int
        ``(rows, cols)`` of one tap.
    taps : int
        Number of coefficients (``tau = 0..taps-1``).
    tau, row, col, ids : ndarray of int64
        The free entries and the unknowns holding them.
    """

    name: str
    shape: tuple[int, int]
    taps: int
    tau: np.ndarray
    row: np.ndarray
    col: np.ndarray
    ids: np.ndarray

    @property
    def size(self) -> int:
        return int(self.ids.size)

    def _dense_taps(self) -> list[int] | None:
        """The taps when the block is full and tap-major on consecutive unknowns (``None`` otherwise; cached).

        Then tap ``taus[k]`` holds every row of the map on the unknowns ``ids[0] + k rows .. + rows - 1``
        in row order: :func:`.achievability_dense.dense_equations` writes each term's whole factor there at once.
        """
        cached = self.__dict__.get("_taps_cache", False)
        if cached is not False:
            return cached
        s0, size, taus = self.shape[0] * self.shape[1], self.size, None
        if (size and s0 and size % s0 == 0 and self.ids[-1] - self.ids[0] == size - 1
                and np.array_equal(self.row * self.shape[1] + self.col, np.arange(size) % s0)
                and np.array_equal(self.tau.reshape(-1, s0), np.repeat(self.tau[::s0, None], s0, axis=1))):
            taus = self.tau[::s0].tolist()
        object.__setattr__(self, "_taps_cache", taus)
        return taus


@dataclass(frozen=True, eq=False)
class VariableLayout:
    """The unknowns of a set of achievability equations: named :class:`Block` objects over ``n_unknowns``."""

    blocks: dict[str, Block]
    n_unknowns: int

    def __getitem__(self, name: str) -> Block:
        try:
            return self.blocks[name]
        except KeyError:
            raise InvalidValueError(f"no map {name!r} in this layout; it has {sorted(self.blocks)}.") from None

    @classmethod
    def from_masks(cls, masks: dict[str, np.ndarray]) -> VariableLayout:
        """Blocks from dense masks ``(taps, rows, cols)``, numbered as :class:`FIRVariables` numbers them.

        Map by map in the dict's order, C order over ``(tau, row, col)`` within a map.
        """
        blocks, offset = {}, 0
        for name, mask in masks.items():
            mask = np.asarray(mask, dtype=bool)
            flat = np.flatnonzero(mask.ravel())
            tau, ij = np.divmod(flat, mask.shape[1] * mask.shape[2])
            i, j = np.divmod(ij, mask.shape[2])
            blocks[name] = Block(name, (int(mask.shape[1]), int(mask.shape[2])), int(mask.shape[0]),
                                 tau.astype(np.int64), i.astype(np.int64), j.astype(np.int64),
                                 offset + np.arange(flat.size, dtype=np.int64))
            offset += flat.size
        return cls(blocks, offset)

    @classmethod
    def from_variables(cls, phi: Any) -> VariableLayout:
        """The layout of a :class:`~slspy.synthesis.core.variables.FIRVariables` (its decision vector ``v``)."""
        cached = getattr(phi, "_achievability_layout", None)
        if cached is None:
            cached = cls.from_masks({name: fmap.mask for name, fmap in phi.maps.items()})
            try:
                phi._achievability_layout = cached
            except AttributeError:  # a read-only user subclass: rebuild next time
                pass
        return cached

    @classmethod
    def from_taps(cls, shapes: dict[str, tuple[int, int]], supports: dict[str, list[Any] | None], *, taps: int,
                  strictly_proper: tuple[str, ...] | None = None, order: str = "C") -> VariableLayout:
        """Blocks from per-tap supports (sparse or dense boolean matrices; ``None``: every entry is free).

        ``supports[name]`` is a list of ``taps`` supports (``None`` or a missing name: unrestricted).
        The maps named in ``strictly_proper`` (default: all but ``"uy"``) have no unknown at ``tau = 0``.
        Unknowns are numbered map by map, tap by tap, and within a tap row-major (``order="C"``) or
        column-major (``order="F"``); equal supports (the same object) are converted once.
        """
        if strictly_proper is None:
            strictly_proper = tuple(name for name in shapes if name != "uy")
        if order not in ("C", "F"):
            raise InvalidValueError(f"order must be 'C' or 'F'; got {order!r}.")
        seen: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        full: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        blocks, count = {}, 0
        for name, (r, c) in shapes.items():
            given = supports.get(name)
            parts_tau, parts_row, parts_col = [], [], []
            first = count
            for tau in range(taps):
                if tau == 0 and name in strictly_proper:
                    continue
                tap = None if given is None else given[tau]
                if tap is None:
                    if (r, c) not in full:
                        grid = np.meshgrid(np.arange(r), np.arange(c), indexing="ij" if order == "C" else "xy")
                        full[(r, c)] = tuple(a.ravel().astype(np.int64) for a in grid)
                    rows, cols = full[(r, c)]
                else:
                    key = id(tap)
                    if key not in seen:
                        m = sp.csr_array(tap, dtype=bool) if order == "C" else sp.csc_array(tap, dtype=bool)
                        m.eliminate_zeros()
                        m.sort_indices()
                        coo = m.tocoo()
                        seen[key] = (coo.row.astype(np.int64), coo.col.astype(np.int64))
                    rows, cols = seen[key]
                if rows.size == 0:
                    continue
                parts_tau.append(np.full(rows.size, tau, dtype=np.int64))
                parts_row.append(rows)
                parts_col.append(cols)
                count += rows.size
            cat = (lambda parts: np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64))
            blocks[name] = Block(name, (int(r), int(c)), int(taps), cat(parts_tau), cat(parts_row), cat(parts_col),
                                 np.arange(first, count, dtype=np.int64))
        return cls(blocks, count)


@dataclass(frozen=True, eq=False)
class Term:
    """``scale * left @ Var[tau + shift] @ right`` in an :class:`Equation` (``None``: the identity)."""

    var: str
    left: Any = None
    right: Any = None
    shift: int = 0
    scale: float = 1.0
    _left: Any = field(default=None, init=False, repr=False)
    _right: Any = field(default=None, init=False, repr=False)

    def _factors(self) -> tuple[Any, Any]:
        """``(left, right)`` as cleaned CSC / CSR arrays (``None``: the identity).

        Converted on first use and kept: a term is reused over every tap, block and (in the diagnostics)
        column, and :func:`.achievability_dense.dense_equations` (small dense factors) never needs the sparse form.
        """
        if self._left is None and self.left is not None:
            object.__setattr__(self, "_left", _clean(self.left, "csc"))
        if self._right is None and self.right is not None:
            object.__setattr__(self, "_right", _clean(self.right, "csr"))
        return self._left, self._right


@dataclass(frozen=True, eq=False)
class Equation:
    """``sum(terms) = rhs`` for ``tau = 0..taps-1``, each side ``(rows, cols)`` (``rhs`` ``None``: zero).

    ``rhs`` is an array of ``taps * rows * cols`` values (C order over ``(tau, i, j)``), or ``None``.
    """

    name: str
    shape: tuple[int, int]
    taps: int
    terms: tuple[Term, ...]
    rhs: np.ndarray | None = None

    @property
    def n_rows(self) -> int:
        return self.taps * self.shape[0] * self.shape[1]


def identity_rhs(taps: int, rows: int, cols: int, *, at: int = 0, column: int | None = None) -> np.ndarray:
    """The right-hand side ``delta(tau - at) I`` (or ``delta(tau - at) e_column`` for a one-column equation)."""
    out = np.zeros((taps, rows, cols))
    if column is None:
        out[at] = np.eye(rows, cols)
    else:
        out[at, column, 0] = 1.0
    return out.ravel()


@dataclass(frozen=True, eq=False)
class AchievabilityEquations:
    """``E v = e`` with every row of every equation, and the labels of the rows.

    Attributes
    ----------
    E : scipy.sparse.csr_array
        ``(sum of the equations' rows, n_unknowns)``, duplicates summed, explicit zeros dropped.
    e : ndarray
        The right-hand side.
    touched : ndarray of bool
        Rows that some term reaches (before cancellations) or whose right-hand side is non-zero.
    equations : tuple of Equation
        In row order; equation ``q`` starts at row ``offsets[q]``.
    """

    E: sp.csr_array
    e: np.ndarray
    touched: np.ndarray
    equations: tuple[Equation, ...]
    offsets: np.ndarray

    def part(self, q: int) -> tuple[sp.csr_array, np.ndarray]:
        """``(E_q, e_q)``: the rows of equation ``q`` alone."""
        a, b = int(self.offsets[q]), int(self.offsets[q + 1])
        return sp.csr_array(self.E[a:b]), self.e[a:b]

    def compressed(self) -> tuple[sp.csr_array, np.ndarray, np.ndarray]:
        """``(E, e, rows)`` restricted to the touched rows; ``rows`` are their global indices."""
        rows = np.flatnonzero(self.touched)
        return sp.csr_array(self.E[rows]), self.e[rows], rows

    def labels(self, rows: np.ndarray) -> np.ndarray:
        """``(len(rows), 4)`` int array of ``(equation, tau, i, j)`` for global row indices ``rows``."""
        rows = np.asarray(rows, dtype=np.int64)
        q = np.searchsorted(self.offsets, rows, side="right") - 1
        out = np.zeros((rows.size, 4), dtype=np.int64)
        out[:, 0] = q
        for k, eq in enumerate(self.equations):
            here = q == k
            R, C = eq.shape
            tau, rest = np.divmod(rows[here] - self.offsets[k], R * C)
            out[here, 1] = tau
            out[here, 2], out[here, 3] = np.divmod(rest, C)
        return out

    def label(self, row: int) -> tuple[int, int, int, int]:
        """``(equation, tau, i, j)`` of global row ``row``."""
        q, tau, i, j = (int(v) for v in self.labels(np.array([row]))[0])
        return q, tau, i, j


def _check_factors(block: Block, term: Term, eq: Equation, L: Any, Rm: Any) -> None:
    """Raise :class:`DimensionError` unless ``L @ block @ Rm`` has the equation's shape."""
    R, C = eq.shape
    if (L is None and block.shape[0] != R) or (L is not None and (L.shape[1] != block.shape[0] or L.shape[0] != R)):
        raise DimensionError(f"equation {eq.name!r} is {R}x{C}, but its term on {term.var!r} maps a "
                             f"{block.shape[0]}x{block.shape[1]} map by a left factor of shape "
                             f"{None if L is None else L.shape}: fix the factor or the equation's shape.")
    if (Rm is None and block.shape[1] != C) or (Rm is not None and (Rm.shape[0] != block.shape[1]
                                                                    or Rm.shape[1] != C)):
        raise DimensionError(f"equation {eq.name!r} is {R}x{C}, but its term on {term.var!r} maps a "
                             f"{block.shape[0]}x{block.shape[1]} map by a right factor of shape "
                             f"{None if Rm is None else Rm.shape}: fix the factor or the equation's shape.")


def _term_entries(block: Block, term: Term, eq: Equation) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(row within the equation, unknown, value)`` of one term, for every entry of its block."""
    R, C = eq.shape
    L, Rm = term._factors()
    _check_factors(block, term, eq, L, Rm)
    out_tau = block.tau - term.shift
    keep = (out_tau >= 0) & (out_tau < eq.taps)
    ids, i, j, out_tau = block.ids[keep], block.row[keep], block.col[keep], out_tau[keep]
    value = np.full(ids.size, float(term.scale))
    if L is not None:  # (L X)[a, j] += L[a, i] X[i, j]
        owner, pos = _expand(L.indptr, i)
        ids, j, out_tau = ids[owner], j[owner], out_tau[owner]
        i, value = L.indices[pos].astype(np.int64), value[owner] * L.data[pos]
    if Rm is not None:  # (X R)[i, b] += X[i, j] R[j, b]
        owner, pos = _expand(Rm.indptr, j)
        ids, i, out_tau = ids[owner], i[owner], out_tau[owner]
        j, value = Rm.indices[pos].astype(np.int64), value[owner] * Rm.data[pos]
    return out_tau * (R * C) + i * C + j, ids, value


def build_equations(layout: VariableLayout, equations: list[Equation] | tuple[Equation, ...]
                    ) -> AchievabilityEquations:
    """Assemble ``E v = e`` for ``equations`` over ``layout`` (see the module docstring for the conventions).

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.synthesis.core.achievability import VariableLayout, build_equations, state_feedback_equations
    >>> masks = {"x": np.ones((3, 1, 1), bool), "u": np.ones((3, 1, 1), bool)}
    >>> masks["x"][0] = masks["u"][0] = False
    >>> eqs = build_equations(VariableLayout.from_masks(masks), state_feedback_equations(np.array([[2.0]]),
    ...                                                                                   np.array([[1.0]]), 2))
    >>> eqs.E.toarray().tolist(), eqs.e.tolist()
    ([[1.0, 0.0, 0.0, 0.0], [-2.0, 1.0, -1.0, 0.0], [0.0, -2.0, 0.0, -1.0]], [1.0, 0.0, 0.0])
    """
    equations = tuple(equations)
    sizes = np.array([eq.n_rows for eq in equations], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    rows, cols, vals = [], [], []
    e = np.zeros(int(offsets[-1]))
    for q, eq in enumerate(equations):
        for term in eq.terms:
            r, c, v = _term_entries(layout[term.var], term, eq)
            rows.append(offsets[q] + r)
            cols.append(c)
            vals.append(v)
        if eq.rhs is not None:
            rhs = np.asarray(eq.rhs, dtype=float).ravel()
            if rhs.size != eq.n_rows:
                raise DimensionError(f"the right-hand side of equation {eq.name!r} must hold {eq.n_rows} values "
                                     f"({eq.taps} taps of {eq.shape}); got {rhs.size}.")
            e[offsets[q] : offsets[q + 1]] = rhs
    cat = (lambda parts, dt: np.concatenate(parts) if parts else np.zeros(0, dtype=dt))
    r, c, v = cat(rows, np.int64), cat(cols, np.int64), cat(vals, float)
    E = sp.csr_array((v, (r, c)), shape=(int(offsets[-1]), layout.n_unknowns))
    E.sum_duplicates()
    E.eliminate_zeros()
    E.sort_indices()
    touched = e != 0
    touched[r] = True
    return AchievabilityEquations(E, e, touched, equations, offsets)


def state_feedback_equations(A: Any, B2: Any, horizon: int) -> list[Equation]:
    """``Phi_x[tau+1] - A Phi_x[tau] - B2 Phi_u[tau] = delta(tau) I``, ``tau = 0..T`` (maps ``"x"``, ``"u"``)."""
    n = A.shape[0]
    terms = (Term("x", shift=1), Term("x", left=A, scale=-1.0), Term("u", left=B2, scale=-1.0))
    return [Equation("state", (n, n), horizon + 1, terms, identity_rhs(horizon + 1, n, n))]


def output_feedback_equations(A: Any, B2: Any, C2: Any, horizon: int) -> list[Equation]:
    """Both output-feedback affine sets, four equations (maps ``"xx"``, ``"ux"``, ``"xy"``, ``"uy"``).

    ``[zI - A, -B2] Phi = [I 0]`` (equations 0: ``Phi_xx``, 1: ``Phi_xy``) and
    ``Phi [zI - A; -C2] = [I; 0]`` (equations 2: ``Phi_xx``, 3: ``Phi_ux``), ``tau = 0..T``.
    """
    n, m, p, taps = A.shape[0], B2.shape[1], C2.shape[0], horizon + 1
    return [
        Equation("xx_left", (n, n), taps, (Term("xx", shift=1), Term("xx", left=A, scale=-1.0),
                                           Term("ux", left=B2, scale=-1.0)), identity_rhs(taps, n, n)),
        Equation("xy_left", (n, p), taps, (Term("xy", shift=1), Term("xy", left=A, scale=-1.0),
                                           Term("uy", left=B2, scale=-1.0))),
        Equation("xx_right", (n, n), taps, (Term("xx", shift=1), Term("xx", right=A, scale=-1.0),
                                            Term("xy", right=C2, scale=-1.0)), identity_rhs(taps, n, n)),
        Equation("ux_right", (m, n), taps, (Term("ux", shift=1), Term("ux", right=A, scale=-1.0),
                                            Term("uy", right=C2, scale=-1.0))),
    ]


def column_equations(A: Any, B: Any, sx: list[np.ndarray], su: list[np.ndarray], j: int | None, T: int,
                     *, terms: tuple[Term, ...] | None = None) -> tuple[sp.csr_array, np.ndarray, list]:
    """One column of ``[zI - A, -B] [X; U] = [e_j]`` on the supports ``sx[tau]``, ``su[tau]`` (per-column entry).

    Unknowns: ``X[tau]`` on the rows ``sx[tau]`` and ``U[tau]`` on ``su[tau]``, ``tau = 1..T``,
    interleaved by tau (``X[1], U[1], X[2], ...``). Equation block ``tau = 0..T`` is
    ``X[tau+1] - A X[tau] - B U[tau] = delta(tau) e_j`` with ``X[0] = X[T+1] = 0``
    (``j = None``: right-hand side zero). Returns ``(E, e, labels)`` on the rows
    that an unknown or the right-hand side touches; ``labels[k] = (tau, node)``.
    ``terms`` (from :func:`state_feedback_equations` ``[0].terms``) saves converting ``A`` and ``B``
    once per column.
    """
    if terms is None:
        terms = state_feedback_equations(A, B, T)[0].terms
    n = terms[1]._factors()[0].shape[0]
    m = terms[2]._factors()[0].shape[1]
    tx, rx, ux_t, ru, ids_x, ids_u = [], [], [], [], [], []
    offset = 0
    for tau in range(1, T + 1):
        ids_x.append(offset + np.arange(sx[tau].size))
        offset += sx[tau].size
        ids_u.append(offset + np.arange(su[tau].size))
        offset += su[tau].size
        tx.append(np.full(sx[tau].size, tau))
        rx.append(sx[tau])
        ux_t.append(np.full(su[tau].size, tau))
        ru.append(su[tau])
    cat = (lambda parts: np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64))
    blocks = {
        "x": Block("x", (n, 1), T + 1, cat(tx), cat(rx), np.zeros(cat(rx).size, dtype=np.int64), cat(ids_x)),
        "u": Block("u", (m, 1), T + 1, cat(ux_t), cat(ru), np.zeros(cat(ru).size, dtype=np.int64), cat(ids_u)),
    }
    rhs = None if j is None else identity_rhs(T + 1, n, 1, column=j)
    eqs = build_equations(VariableLayout(blocks, offset), [Equation("column", (n, 1), T + 1, terms, rhs)])
    E, e, used = eqs.compressed()
    labels = [(int(k // n), int(k % n)) for k in used]
    return E, e, labels


def row_footprint(A: Any, B2: Any, state_pattern: Any, input_pattern: Any) -> sp.csc_array:
    """The equation rows each column's unknowns touch: ``S_x + |A| S_x + |B2| S_u + I`` (CSC, float).

    The per-column entry point of the kernel for the column solver: column ``j`` of the
    state-feedback equations ``Phi_x[tau+1] - A Phi_x[tau] - B2 Phi_u[tau] = delta(tau) I``
    has unknowns on the union patterns ``S_x`` (``n x n``) and ``S_u`` (``m x n``) and equations on
    the rows of column ``j`` of the result (the identity: its right-hand side ``e_j``).
    """
    n = state_pattern.shape[0]
    out = sp.csc_array(
        state_pattern + (abs(A) @ state_pattern) + (abs(B2) @ input_pattern) + sp.identity(n, format="csc"),
        dtype=float,
    )
    out.sum_duplicates()
    out.sort_indices()
    return out


def iop_image_equations(G: np.ndarray, horizon: int, name: str) -> Equation:
    """The IOP map ``name`` as an image of ``Y``: ``X = I + G*Y``, ``Z = I + Y*G``, ``W = G + G*Y*G`` (exact).

    The equation reads ``sum_terms = name - constant`` tap by tap: its terms are
    ``G[k] Y[tau - k]`` (``X``), ``Y[tau - k] G[k]`` (``Z``) or ``G[k] Y[tau - k - l] G[l]`` (``W``),
    its right-hand side the constant part (``I`` at ``tau = 0``, or ``G`` for ``W``), over the full
    product length (``T + L`` taps, ``T + 2L - 1`` for ``W``, with ``L = len(G)``).
    """
    L, p, m = G.shape
    if name == "X":
        taps = horizon + L
        terms = tuple(Term("Y", left=G[k], shift=-k) for k in range(L) if np.any(G[k]))
        return Equation("X", (p, p), taps, terms, identity_rhs(taps, p, p))
    if name == "Z":
        taps = horizon + L
        terms = tuple(Term("Y", right=G[k], shift=-k) for k in range(L) if np.any(G[k]))
        return Equation("Z", (m, m), taps, terms, identity_rhs(taps, m, m))
    if name == "W":
        taps = horizon + 2 * L - 1
        terms = tuple(Term("Y", left=G[k], right=G[k2], shift=-(k + k2)) for k in range(L) for k2 in range(L)
                      if np.any(G[k]) and np.any(G[k2]))
        rhs = np.zeros((taps, p, m))
        rhs[:L] = G
        return Equation("W", (p, m), taps, terms, rhs.ravel())
    raise InvalidValueError(f"no IOP image {name!r}; use 'X', 'W' or 'Z'.")
