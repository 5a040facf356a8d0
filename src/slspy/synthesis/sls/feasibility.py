r"""The smallest locality ``d`` for which the SLS achievability equations have a solution.

A :class:`~slspy.synthesis.sls.constraints.Locality` restricts the closed-loop
maps to supports; the achievability equations (state feedback:
``[zI - A, -B2] [Phi_x; Phi_u] = I``; output feedback: both affine sets on
``Phi_xx, Phi_ux, Phi_xy, Phi_uy``, see
:class:`~slspy.synthesis.sls.constraints.OutputFeedbackAchievability`) are a
linear system in the entries left free, and the problem is feasible exactly
when that system is consistent. :func:`locality_feasibility` decides it for
each candidate ``d`` without an optimization:

* **state feedback** decomposes by columns: column ``j`` of ``(Phi_x, Phi_u)``
  has its own small system on its footprint. Columns are grouped by their
  local equations (exact bytes of the local matrix and right-hand side), each
  distinct one is tested once by an SVD rank test (singular values under
  ``1e-10`` of the largest are zero; consistent when the part of the
  right-hand side outside the range is at most ``1e-9``, the repo's equality
  tolerance), and the first failing column is named;
* **output feedback** couples rows and columns. Every column of the first
  equation and every row of the second is tested alone first (a necessary
  condition, and it names a column or row), then the coupled system of all
  four equations by a sweep over ``tau`` (:func:`_sweep_consistent`: each
  equation block couples the taps ``tau`` and ``tau + 1`` only, so one tap's
  dense blocks are factorized at a time, by pivoted QR, and a solution found
  is checked row by row against all the equations); the worst equation is
  named. The sweep costs ``O(T k^3)`` for ``k`` free entries per tap (up to
  :data:`SWEEP_MAX_TAP_UNKNOWNS`; beyond, or when the sweep cannot certify
  its answer, the sparse least-squares test :func:`achievability_consistent`
  decides).

A tolerance is unavoidable: on long horizons some localities leave a
least-squares residual of ``1e-9`` or less without an exact solution (the
disturbance decays below it before it reaches the support's edge). Those
count as feasible here, as they do for the solve paths (whose equality
tolerance is the same), so the answer agrees with a solve per ``d``.

The candidates: with a communication graph that has every self-loop (the
default graph ``|A| > 0`` when ``A`` has a non-zero diagonal) the supports
grow with ``d`` (``C^(d-1)`` is contained in ``C^d``), so feasibility is
monotone in ``d``: in state feedback a galloping search (``d = 1, 2, 4,
...``) followed by a bisection finds the smallest ``d`` in ``O(log d)``
tests, the cheap small ``d`` first; in output feedback, where a failing test
stops at its first inconsistent ``tau`` and costs far less than a succeeding
one, an increasing scan (a single success) is cheaper. Beyond ``d = 1 + h`` (``h``: the hops the information travels
by ``tau = T``, at most ``n - 1``) the supports no longer change, so that is
the largest ``d`` ever tested. Without self-loops the supports need not be
nested and every ``d = 1..d_max`` is tested in turn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy._validation import as_count
from slspy.exceptions import DimensionError, InfeasibleError, InvalidTypeError, InvalidValueError, SolverError

spla = lazy_module("scipy.sparse.linalg")
la = lazy_module("scipy.linalg")

__all__ = ["LocalityFailure", "LocalityFeasibility", "locality_feasibility", "smallest_feasible_locality",
           "achievability_consistent", "locality_test"]

#: row-wise relative tolerance of the equations (the one of :func:`slspy.synthesis.core.kkt.solve_equality_qp`)
EQUATION_TOL = 1e-9
#: below this many unknowns a system is tested densely (an SVD)
_DENSE_COUPLED = 600
#: the coupled output-feedback test sweeps over tau with dense factorizations of one tap up to this many unknowns
#: per tap; beyond, the sparse least-squares test of :func:`achievability_consistent` decides
SWEEP_MAX_TAP_UNKNOWNS = 3000

_SIDES = ("column", "row", "coupled")


@dataclass(frozen=True)
class LocalityFailure:
    """Where the achievability equations fail for one locality ``d``.

    Attributes
    ----------
    d : int
        The locality radius that fails.
    side : {"column", "row", "coupled"}
        ``"column"``: column ``index`` of ``(Phi_x, Phi_u)`` (state feedback) or
        of ``[Phi_xx; Phi_ux]`` (output feedback, the first achievability
        equation) has no solution on its support alone. ``"row"``: row ``index``
        of ``[Phi_xx, Phi_xy]`` (output feedback, the second equation) has
        none. ``"coupled"``: every such column and row is feasible alone but
        the coupled output-feedback system is not; ``index`` is then the column
        (first two equations) or row (last two) of an equation that cannot
        hold (the first the sweep over ``tau`` cannot meet, or the worst at the
        least-squares point), as ``equation`` says.
    index : int
        The column or row.
    tau, node : int
        The equation block ``tau`` (``0..T``) and the node (row of the column
        equation, column of the row equation) that cannot hold.
    equation : str
        That equation in words, e.g. ``"Phi_x[3] = A Phi_x[2] + B2 Phi_u[2] at node 4"``.
    output_feedback : bool
        Whether these are the output-feedback equations.
    """

    d: int
    side: str
    index: int
    tau: int
    node: int
    equation: str
    output_feedback: bool

    def __post_init__(self) -> None:
        if self.side not in _SIDES:
            raise InvalidValueError(f"side must be one of {_SIDES}; got {self.side!r}.")

    def describe(self) -> str:
        """One sentence naming the failing column or row and its equation."""
        if self.side == "coupled":
            return (f"with d = {self.d} every column and row is feasible alone, but the coupled output-feedback "
                    f"equations are not ({self.equation} cannot hold)")
        return f"with d = {self.d}, {self.what} has no solution: {self.equation} cannot hold"

    @property
    def what(self) -> str:
        """The failing column or row in words."""
        if self.side == "row":
            return f"row {self.index} of [Phi_xx, Phi_xy] (the second achievability equation)"
        if self.output_feedback:
            return f"column {self.index} of [Phi_xx; Phi_ux] (the first achievability equation)"
        return f"column {self.index} of Phi_x/Phi_u (the response to a disturbance at node {self.index})"


@dataclass(frozen=True)
class LocalityFeasibility:
    """The result of :func:`locality_feasibility`.

    Attributes
    ----------
    d : int
        The smallest feasible locality radius.
    failing_below : LocalityFailure or None
        Why ``d - 1`` fails (``None`` when ``d = 1``).
    tested : tuple of (int, bool)
        Every ``(d, feasible)`` tested, in order.
    saturation : int
        The ``d`` beyond which the supports no longer change (graphs with all
        self-loops; ``d_max`` otherwise).
    search : {"bisection", "scan"}
        Galloping plus bisection (state feedback with nested supports) or an
        increasing scan (output feedback, or supports not nested in ``d``).
    output_feedback : bool
        Whether the output-feedback equations were tested.
    """

    d: int
    failing_below: LocalityFailure | None
    tested: tuple[tuple[int, bool], ...]
    saturation: int
    search: str
    output_feedback: bool

    def __post_init__(self) -> None:
        if self.d < 1 or (self.failing_below is None) != (self.d == 1):
            raise InvalidValueError(f"a LocalityFeasibility needs d >= 1 and a failure below d > 1; got d = {self.d}.")


# -- the equations -------------------------------------------------------------------------------------


def _csc(M: Any) -> sp.csc_array:
    out = sp.csc_array(M, dtype=float)
    out.eliminate_zeros()
    out.sort_indices()
    return out


def _csr(M: Any) -> sp.csr_array:
    out = sp.csr_array(M, dtype=float)
    out.eliminate_zeros()
    out.sort_indices()
    return out


def _expand(indptr: np.ndarray, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each ``k`` in ``keys`` the positions ``indptr[k]..indptr[k+1]``: ``(owner, position)`` arrays."""
    counts = (indptr[keys + 1] - indptr[keys]).astype(np.int64)
    owner = np.repeat(np.arange(keys.size), counts)
    starts = np.repeat(indptr[keys].astype(np.int64) - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts)
    return owner, starts + np.arange(owner.size)


class _Equations:
    """``E v = e`` of the achievability equations on given supports, with labels (vectorized assembly).

    Unknowns: the free entries of each map at each tap, numbered map by map,
    tap by tap, row-major within a tap (so within one column they are ordered
    by ``(map, tau, row)``, the same for translated columns). Equations: rows
    ``(eq, tau, i, j)`` of the equation ``eq`` (``0..3``) at tap ``tau``.
    """

    def __init__(self, system: Any, supports: dict[str, list[Any] | None], T: int, *, equations: tuple[int, ...]):
        sf = system.state_feedback
        n, m, p = system.n_states, system.n_inputs, system.n_outputs
        shapes = {"x": (n, n), "u": (m, n)} if sf else {"xx": (n, n), "ux": (m, n), "xy": (n, p), "uy": (m, p)}
        self.shapes = shapes
        # entries of every map at every tap: (map, tau) -> (rows, cols, first id)
        self.entries: dict[tuple[str, int], tuple[np.ndarray, np.ndarray, int]] = {}
        var_map, var_tau, var_row, var_col = [], [], [], []
        count = 0
        seen: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for name, (r, c) in shapes.items():
            taps = supports.get(name)
            for tau in range(T + 1):
                if tau == 0 and name != "uy":
                    continue
                tap = None if taps is None else taps[tau]
                if tap is None:
                    rows, cols = (a.ravel() for a in np.meshgrid(np.arange(r), np.arange(c), indexing="ij"))
                else:
                    key = id(tap)
                    if key not in seen:
                        coo = sp.csr_array(tap, dtype=bool)
                        coo.eliminate_zeros()
                        coo.sort_indices()
                        coo = coo.tocoo()
                        seen[key] = (coo.row.astype(np.int64), coo.col.astype(np.int64))
                    rows, cols = seen[key]
                if rows.size == 0:
                    continue
                self.entries[(name, tau)] = (rows, cols, count)
                var_map.append(np.full(rows.size, list(shapes).index(name)))
                var_tau.append(np.full(rows.size, tau))
                var_row.append(rows)
                var_col.append(cols)
                count += rows.size
        self.n_unknowns = count
        cat = (lambda parts: np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64))
        self.var_map, self.var_tau, self.var_row, self.var_col = (cat(a) for a in
                                                                  (var_map, var_tau, var_row, var_col))
        A, B2 = system.A, system.B2
        if sf:
            plan = {0: ((n, n), [("shift", "x"), ("left", "x", A), ("left", "u", B2)], True)}
        else:
            C2 = system.C2
            plan = {
                0: ((n, n), [("shift", "xx"), ("left", "xx", A), ("left", "ux", B2)], True),
                1: ((n, p), [("shift", "xy"), ("left", "xy", A), ("left", "uy", B2)], False),
                2: ((n, n), [("shift", "xx"), ("right", "xx", A), ("right", "xy", C2)], True),
                3: ((m, n), [("shift", "ux"), ("right", "ux", A), ("right", "uy", C2)], False),
            }
        rows_out, cols_out, vals_out = [], [], []
        self.eq_shape: dict[int, tuple[int, int]] = {}
        offset = 0
        self.eq_offset: dict[int, int] = {}
        rhs_rows = []
        for eq in equations:
            (R, Cc), terms, identity = plan[eq]
            self.eq_shape[eq] = (R, Cc)
            self.eq_offset[eq] = offset
            block = R * Cc
            for term in terms:
                kind, name = term[0], term[1]
                if kind != "shift":  # once per term, not per tap
                    M = _csc(term[2]) if kind == "left" else _csr(term[2])
                for tau in range(T + 1):
                    if kind == "shift":
                        got = self.entries.get((name, tau + 1))
                        if got is None or tau + 1 > T:
                            continue
                        i, j, first = got
                        rows_out.append(offset + tau * block + i * Cc + j)
                        cols_out.append(first + np.arange(i.size))
                        vals_out.append(np.ones(i.size))
                        continue
                    got = self.entries.get((name, tau))
                    if got is None:
                        continue
                    i, j, first = got
                    ids = first + np.arange(i.size)
                    if kind == "left":  # (M X)[a, j] += M[a, i] X[i, j]
                        owner, pos = _expand(M.indptr, i)
                        a, coef = M.indices[pos].astype(np.int64), M.data[pos]
                        rows_out.append(offset + tau * block + a * Cc + j[owner])
                    else:  # (X M)[i, b] += X[i, j] M[j, b]
                        owner, pos = _expand(M.indptr, j)
                        b, coef = M.indices[pos].astype(np.int64), M.data[pos]
                        rows_out.append(offset + tau * block + i[owner] * Cc + b)
                    cols_out.append(ids[owner])
                    vals_out.append(-coef)
            if identity:
                diag = np.arange(min(R, Cc))
                rhs_rows.append(offset + diag * Cc + diag)
            offset += (T + 1) * block
        glob = cat(rows_out)
        rhs_glob = cat(rhs_rows)
        used, inverse = np.unique(np.concatenate([glob, rhs_glob]), return_inverse=True)
        self.row_global = used
        E = sp.csr_array((cat(vals_out), (inverse[: glob.size], cat(cols_out))), shape=(used.size, count))
        E.sum_duplicates()
        E.eliminate_zeros()
        self.E = E
        e = np.zeros(used.size)
        e[inverse[glob.size:]] = 1.0
        self.e = e
        self.T = T

    def row_tau(self) -> np.ndarray:
        """``tau`` of every equation row."""
        g = self.row_global
        out = np.zeros(g.size, dtype=np.int64)
        for eq, off in self.eq_offset.items():
            R, Cc = self.eq_shape[eq]
            here = (g >= off) & (g < off + (self.T + 1) * R * Cc)
            out[here] = (g[here] - off) // (R * Cc)
        return out

    def label(self, k: int) -> tuple[int, int, int, int]:
        """``(eq, tau, i, j)`` of equation row ``k``."""
        g = int(self.row_global[k])
        eq = max(q for q, off in self.eq_offset.items() if off <= g)
        R, Cc = self.eq_shape[eq]
        g -= self.eq_offset[eq]
        tau, rest = divmod(g, R * Cc)
        i, j = divmod(rest, Cc)
        return eq, tau, i, j


def _describe(eq: int, tau: int, i: int, j: int, T: int, *, state_feedback: bool) -> tuple[str, str, int, int]:
    """``(side, text, index, node)`` of equation ``(eq, tau, i, j)``."""
    if state_feedback:
        x, u, left = "x", "u", True
    else:
        x, u, left = {0: ("xx", "ux", True), 1: ("xy", "uy", True), 2: ("xx", "xy", False),
                      3: ("ux", "uy", False)}[eq]
    if left:
        side, index, node = "column", j, i
        if tau == 0:
            text = (f"Phi_{x}[1] = I" if eq == 0 else f"Phi_{x}[1] = B2 Phi_{u}[0]") + f" at node {node}"
        elif tau == T:
            text = f"A Phi_{x}[{T}] + B2 Phi_{u}[{T}] = 0 (the FIR end) at node {node}"
        else:
            text = f"Phi_{x}[{tau + 1}] = A Phi_{x}[{tau}] + B2 Phi_{u}[{tau}] at node {node}"
        text = f"{text} (column {j})" if not state_feedback else text
    else:
        side, index, node = "row", i, j
        if tau == 0:
            text = (f"Phi_{x}[1] = I" if eq == 2 else f"Phi_{x}[1] = Phi_{u}[0] C2") + f" at node {node}"
        elif tau == T:
            text = f"Phi_{x}[{T}] A + Phi_{u}[{T}] C2 = 0 (the FIR end) at node {node}"
        else:
            text = f"Phi_{x}[{tau + 1}] = Phi_{x}[{tau}] A + Phi_{u}[{tau}] C2 at node {node}"
        text = f"{text} (row {i})"
    return side, text, index, node


# -- consistency ---------------------------------------------------------------------------------------


def _holds(E: sp.csr_array, e: np.ndarray, v: np.ndarray) -> tuple[bool, int]:
    """Whether each row of ``E v = e`` holds to :data:`EQUATION_TOL` of its own terms; else the worst row.

    Row-wise as in :func:`slspy.synthesis.core.kkt.solve_equality_qp`; the
    absolute floor is relative to the data (``E``, ``e``), not to ``v``, so
    that a huge ``v`` cannot pass for a solution.
    """
    r = np.abs(E @ v - e)
    scale = abs(E) @ np.abs(v) + np.abs(e)
    floor = 1e-12 * max(1.0, float(np.abs(e).max(initial=0.0)), float(abs(E).max()) if E.nnz else 0.0)
    ok = r <= EQUATION_TOL * scale + floor
    if np.all(ok):
        return True, -1
    return False, int(np.argmax(r / (scale + floor)))


#: singular values below this fraction of the largest are treated as zero (directions that would need
#: coefficients ``1e10`` times the data: no solver returns them as a solution)
RANK_RTOL = 1e-10
#: a right-hand side is in the range when its component outside is at most this fraction of the data
RANGE_TOL = EQUATION_TOL


def _dense_consistent(E: np.ndarray, e: np.ndarray) -> tuple[bool, int]:
    """Rank-revealing (SVD) test of ``E v = e`` on a small dense system: ``(True, -1)`` or ``(False, worst row)``."""
    if E.shape[1] == 0:
        bad = np.flatnonzero(np.abs(e) > 0)
        return (True, -1) if bad.size == 0 else (False, int(bad[0]))
    u, s, _ = np.linalg.svd(E, full_matrices=False)
    rank = int(np.sum(s > RANK_RTOL * max(float(s.max(initial=0.0)), 1e-300)))
    Q = u[:, :rank]
    leftover = e - Q @ (Q.T @ e)
    if float(np.abs(leftover).max(initial=0.0)) <= RANGE_TOL * max(1.0, float(np.abs(e).max(initial=0.0))):
        return True, -1
    return False, int(np.argmax(np.abs(leftover)))


def achievability_consistent(E: Any, e: np.ndarray) -> tuple[bool, int]:
    """Whether the sparse system ``E v = e`` has a solution; else also the worst row at the least-squares point.

    Returns ``(True, -1)`` or ``(False, row)``. Small systems (up to 600
    unknowns): an SVD rank test on the balanced equations (Ruiz, rows and
    columns).
    Larger ones: the least-squares residual ``r`` from the regularized
    augmented system ``[[I, E], [E', -delta I]] [r; v] = [e; 0]`` (sparse LU,
    iterative refinement on the unregularized system); consistent when every
    row holds to ``1e-9`` of its own terms, inconsistent when ``r`` is a
    certificate (``||E' r||`` at most ``1e-9`` of ``|E|' |r|``, so that no
    solution exists by the Fredholm alternative). A case that is neither
    raises :class:`~slspy.SolverError`.
    """
    from slspy.synthesis.core.equations import equilibrate

    E = sp.csr_array(E, dtype=float)
    e = np.asarray(e, dtype=float)
    k = E.shape[1]
    if E.shape[0] == 0:
        return True, -1
    if k == 0:
        bad = np.flatnonzero(e != 0)
        return (True, -1) if bad.size == 0 else (False, int(bad[0]))
    # judged on the balanced equations (rows and columns, powers of two): relative to the data
    balance = equilibrate(E)
    Es = E
    if balance is not None:
        Es, e = sp.csr_array(sp.diags_array(balance[0]) @ E @ sp.diags_array(balance[1])), balance[0] * e
    if k <= _DENSE_COUPLED:
        return _dense_consistent(Es.toarray(), e)
    rows = Es.shape[0]
    scale = max(1.0, float(abs(Es).max()))
    delta = 1e-10 * scale
    eye = sp.identity(rows, format="csc")
    K_true = sp.csr_array(sp.bmat([[eye, Es], [Es.T, None]], format="csr"))
    K_reg = sp.bmat([[eye, Es], [Es.T, -delta * sp.identity(k)]], format="csc")
    rhs = np.concatenate([e, np.zeros(k)])
    try:
        lu = spla.splu(K_reg, permc_spec="MMD_AT_PLUS_A")
    except RuntimeError as exc:
        raise SolverError(f"the feasibility test could not factorize its augmented system ({exc}).") from None
    sol = lu.solve(rhs)
    for _ in range(30):
        res = rhs - K_true @ sol
        if np.linalg.norm(res) <= 1e-15 * (1.0 + np.linalg.norm(rhs)):
            break
        sol = sol + lu.solve(res)
    r, y = sol[:rows], sol[rows:]
    ok, worst = _holds(Es, e, y)
    if ok:
        return True, -1
    # the residual of the least-squares point: a certificate when E' r = 0 (to the tolerance) and r != 0
    r = e - Es @ y
    Etr = np.abs(Es.T @ r)
    size = abs(Es).T @ np.abs(r)
    if np.all(Etr <= EQUATION_TOL * (size + 1e-300)) or float(np.abs(Etr).max()) <= 1e-13 * float(r @ r):
        return False, worst
    raise SolverError(
        f"the feasibility test is inconclusive on {rows} equations in {k} unknowns (neither a solution nor "
        "a certificate of infeasibility to 1e-9): the equations are too ill-conditioned. Rescale the plant (the "
        "units of its states and inputs, so that A and B2 have entries of similar size), or test one locality "
        "by solving with it: (SLS(horizon=T, method='cvxpy') + H2() + Locality(d=d)).solve(system)."
    )


def _pivoted_rank(R: np.ndarray, tol: float) -> int:
    """Numerical rank from the diagonal of a column-pivoted QR factor (non-increasing in magnitude)."""
    diag = np.abs(np.diagonal(R)) if R.size else np.zeros(0)
    return int(np.sum(diag > tol))


def _range_of(M: np.ndarray, tol: float, svd: bool) -> tuple[np.ndarray, Any]:
    """An orthonormal basis of ``range(M)`` and a solver ``rhs -> z`` with ``M z = rhs`` on that range."""
    rows, cols = M.shape
    if M.size == 0:
        return np.zeros((rows, 0)), lambda rhs: np.zeros(cols)
    if svd:
        u, sv, vt = np.linalg.svd(M, full_matrices=False)
        rank = int(np.sum(sv > tol))
        U, V, S = u[:, :rank], vt[:rank].T, sv[:rank]
        return U, lambda rhs: V @ ((U.T @ rhs) / S)
    Q, R, piv = la.qr(M, mode="economic", pivoting=True, check_finite=False)
    rank = _pivoted_rank(R, tol)
    U, R11 = Q[:, :rank], R[:rank, :rank]

    def solve(rhs: np.ndarray) -> np.ndarray:
        z = np.zeros(cols)
        if rank:
            z[piv[:rank]] = la.solve_triangular(R11, U.T @ rhs, check_finite=False)
        return z

    return U, solve


def _affine_factor(M: np.ndarray, tol: float, svd: bool):
    """``(N, solve)`` for ``M v = rhs``: ``N`` orthonormal, spanning ``null(M)``; ``solve(rhs) = (x, leftover, rows)``.

    ``x`` is the solution in the row space when ``rhs`` is in the range;
    ``leftover`` the part of ``rhs`` that no ``v`` meets and ``rows`` the
    equation each of its entries belongs to.
    """
    rows, cols = M.shape
    if rows == 0:
        empty = (np.zeros(0), np.zeros(0, dtype=np.int64))
        return np.eye(cols), lambda rhs: (np.zeros(cols), *empty)
    if svd:
        u, sv, vt = np.linalg.svd(M, full_matrices=True)
        rank = int(np.sum(sv > tol))
        U, V, S = u[:, :rank], vt[:rank].T, sv[:rank]
        every = np.arange(rows)
        return vt[rank:].T, lambda rhs: (V @ ((U.T @ rhs) / S), rhs - U @ (U.T @ rhs), every)
    # M' Pi = Q R, so M = Pi R' Q' and M v = rhs  <=>  R11' w = c[:rank], R12' w = c[rank:] (c = Pi' rhs, w = Q_r' v)
    Q, R, piv = la.qr(M.T, mode="full", pivoting=True, check_finite=False)
    rank = _pivoted_rank(R, tol)
    Qr, R11t, R12t = Q[:, :rank], R[:rank, :rank].T, R[:rank, rank:].T

    def solve(rhs: np.ndarray):
        c = rhs[piv]
        w = la.solve_triangular(R11t, c[:rank], lower=True, check_finite=False) if rank else np.zeros(0)
        return Qr @ w, c[rank:] - R12t @ w, piv[rank:]

    return Q[:, rank:], solve


def _sweep_consistent(eqs: _Equations, *, svd: bool = False) -> tuple[bool | None, int]:
    """Consistency of the time-banded equations by a forward sweep over ``tau``; ``None`` when undecided.

    Equation block ``tau`` couples the unknowns of taps ``tau`` and ``tau + 1``
    only: ``F_tau v_tau + G_tau v_{tau+1} = e_tau``. The sweep keeps the
    affine set ``S_tau = x_tau + range(N_tau)`` (``N_tau`` orthonormal) of the
    ``v_tau`` that satisfy blocks ``0..tau-1`` and passes it on by orthogonal
    projections: ``S_{tau+1} = {v : P G_tau v = P (e_tau - F_tau x_tau)}`` with
    ``P`` the projector onto the complement of ``range(F_tau N_tau)``. Ranks
    come from column-pivoted QR factorizations of one tap's blocks (or SVDs,
    ``svd=True``; pivots or singular values under ``1e-10`` of the data's
    scale count as zero); a block whose projected right-hand side cannot be
    met to ``1e-9`` of the data is inconsistent. When every block is
    consistent a solution is built backwards, refined (up to three times, with
    the same factorizations) and checked row by row against ``E v = e``
    (``None`` if that check fails).
    """
    E, e, T = eqs.E, eqs.e, eqs.T
    row_tau = eqs.row_tau()
    Ec = sp.csr_array(E)
    rows_at = [np.flatnonzero(row_tau == t) for t in range(T + 1)]
    vars_at = [np.flatnonzero(eqs.var_tau == t) for t in range(T + 2)]
    scale = max(1.0, float(abs(E).max()) if E.nnz else 1.0)
    tol = RANK_RTOL * scale
    blocks, factors, points = [], [], []
    N = np.eye(vars_at[0].size)
    x = np.zeros(vars_at[0].size)
    for t in range(T + 1):  # factorize tap by tap and sweep e at once: an inconsistent block stops it early
        sub = sp.csc_array(Ec[rows_at[t]]) if rows_at[t].size else sp.csc_array((0, E.shape[1]))
        F = sub[:, vars_at[t]].toarray()
        G = sub[:, vars_at[t + 1]].toarray() if t < T else np.zeros((rows_at[t].size, 0))
        U1, solve1 = _range_of(F @ N, tol, svd)
        N_next, solve2 = _affine_factor(G - U1 @ (U1.T @ G), tol, svd)
        blocks.append((F, G))
        factors.append((N, U1, solve1, solve2))
        N = N_next
        points.append(x)
        b = e[rows_at[t]] - F @ x
        x, leftover, where = solve2(b - U1 @ (U1.T @ b))
        if leftover.size:
            size = max(1.0, float(np.abs(e[rows_at[t]]).max(initial=0.0)),
                       scale * float(np.abs(points[-1]).max(initial=0.0)))
            if float(np.abs(leftover).max()) > RANGE_TOL * size:
                return False, int(rows_at[t][where[int(np.argmax(np.abs(leftover)))]])

    def forward(rhs: np.ndarray) -> list[np.ndarray]:
        """The particular points ``x_tau`` for another right-hand side (the same factorizations)."""
        x = np.zeros(vars_at[0].size)
        out = []
        for t in range(T + 1):
            (F, _), (_, U1, _, solve2) = blocks[t], factors[t]
            out.append(x)
            b = rhs[rows_at[t]] - F @ x
            x = solve2(b - U1 @ (U1.T @ b))[0]
        return out

    def backward(points: list[np.ndarray], rhs: np.ndarray) -> np.ndarray:
        """A solution: ``v_T`` in ``S_T``, then ``v_tau`` in ``S_tau`` with ``F v_tau = rhs_tau - G v_{tau+1}``."""
        v = np.zeros(E.shape[1])
        following = np.zeros(0)
        for t in range(T, -1, -1):
            (F, G), (N, _, solve1, _) = blocks[t], factors[t]
            x = points[t]
            here = x + N @ solve1(rhs[rows_at[t]] - F @ x - (G @ following if following.size else 0.0))
            v[vars_at[t]] = here
            following = here
        return v

    v = backward(points, e)
    ok, worst = _holds(E, e, v)
    for _ in range(3):
        if ok:
            break
        residual = e - E @ v
        v = v + backward(forward(residual), residual)
        ok, worst = _holds(E, e, v)
    return (True, -1) if ok else (None, worst)


def _column_blocks(eqs: _Equations) -> tuple[dict[bytes, list[int]], dict[int, tuple[Any, Any, Any]]]:
    """State-feedback-like equations split by column: ``(columns grouped by their local equations, local systems)``.

    ``local[j] = (E_j, e_j, rows_j)`` for the first column ``j`` of each group,
    with ``rows_j`` the positions of its equations in ``eqs.E``.
    """
    E, e = eqs.E, eqs.e
    n_cols = next(iter(eqs.eq_shape.values()))[1]
    row_col = (eqs.row_global - next(iter(eqs.eq_offset.values()))) % n_cols
    var_col = eqs.var_col
    row_order = np.argsort(row_col, kind="stable")  # within a column: (tau, node) order
    var_order = np.argsort(var_col, kind="stable")  # within a column: (map, tau, node) order
    row_ptr = np.searchsorted(row_col[row_order], np.arange(n_cols + 1))
    var_ptr = np.searchsorted(var_col[var_order], np.arange(n_cols + 1))
    Ep = sp.csr_array(E[row_order][:, var_order])
    ep = e[row_order]
    groups: dict[bytes, list[int]] = {}
    local: dict[int, tuple[Any, Any]] = {}
    for j in range(n_cols):
        r0, r1, v0, v1 = row_ptr[j], row_ptr[j + 1], var_ptr[j], var_ptr[j + 1]
        a, b = Ep.indptr[r0], Ep.indptr[r1]
        indptr = Ep.indptr[r0 : r1 + 1] - a
        indices = Ep.indices[a:b] - v0
        data = Ep.data[a:b]
        rhs = ep[r0:r1]
        key = b"".join([np.int64(v1 - v0).tobytes(), indptr.astype(np.int64).tobytes(),
                        indices.astype(np.int64).tobytes(), data.tobytes(), rhs.tobytes()])
        if key not in groups:
            groups[key] = []
            local[j] = (sp.csr_array((data, indices, indptr), shape=(r1 - r0, v1 - v0)), rhs,
                        row_order[r0:r1])
        groups[key].append(j)
    return groups, local


def _first_failing_column(eqs: _Equations) -> tuple[int, int] | None:
    """The first column whose local equations are inconsistent and its worst (global) equation row, else ``None``."""
    groups, local = _column_blocks(eqs)
    for members in groups.values():  # in the order of their first column: the first failure is the lowest column
        E, e, rows = local[members[0]]
        ok, worst = achievability_consistent(E, e)
        if not ok:
            return members[0], int(rows[worst])
    return None


def _transpose_system(system: Any):
    """The row equations of output feedback as column equations: ``(A', C2')`` with ``Phi_xx'``, ``Phi_xy'``."""
    from slspy.systems.lti import LTISystem

    return LTISystem(A=sp.csr_array(system.A).T.tocsr(), B2=sp.csr_array(system.C2).T.tocsr())


def _transposed(taps: list[Any] | None) -> list[Any] | None:
    if taps is None:
        return None
    cache: dict[int, Any] = {}
    out = []
    for t in taps:
        if id(t) not in cache:
            cache[id(t)] = sp.csr_array(sp.csr_array(t).T)
        out.append(cache[id(t)])
    return out


def _test(system: Any, supports: dict[str, list[Any] | None], T: int, d: int) -> LocalityFailure | None:
    """``None`` when the achievability equations hold on ``supports``, else where they fail."""
    sf = system.state_feedback
    if sf:
        eqs = _Equations(system, {"x": supports.get("x"), "u": supports.get("u")}, T, equations=(0,))
        found = _first_failing_column(eqs)
        if found is None:
            return None
        j, row = found
        _, tau, i, jj = eqs.label(row)
        side, text, index, node = _describe(0, tau, i, jj, T, state_feedback=True)
        return LocalityFailure(d=d, side="column", index=j, tau=tau, node=node, equation=text, output_feedback=False)
    # output feedback: each column of the first equation alone, then each row of the second alone
    from slspy.systems.lti import LTISystem

    first = LTISystem(A=sp.csr_array(system.A), B2=sp.csr_array(system.B2))
    eqs = _Equations(first, {"x": supports.get("xx"), "u": supports.get("ux")}, T, equations=(0,))
    found = _first_failing_column(eqs)
    if found is not None:
        j, row = found
        _, tau, i, jj = eqs.label(row)
        _, text, _, node = _describe(0, tau, i, jj, T, state_feedback=False)
        return LocalityFailure(d=d, side="column", index=j, tau=tau, node=node, equation=text, output_feedback=True)
    dual = _transpose_system(system)
    eqs = _Equations(dual, {"x": _transposed(supports.get("xx")), "u": _transposed(supports.get("xy"))}, T,
                     equations=(0,))
    found = _first_failing_column(eqs)
    if found is not None:
        j, row = found
        _, tau, i, jj = eqs.label(row)
        # transposed back: row j of the second equation, node i
        _, text, _, node = _describe(2, tau, jj, i, T, state_feedback=False)
        return LocalityFailure(d=d, side="row", index=j, tau=tau, node=node, equation=text, output_feedback=True)
    eqs = _Equations(system, supports, T, equations=(0, 1, 2, 3))
    per_tap = int(np.bincount(eqs.var_tau, minlength=T + 1).max(initial=0)) if eqs.n_unknowns else 0
    ok = None
    if per_tap <= SWEEP_MAX_TAP_UNKNOWNS:
        ok, worst = _sweep_consistent(eqs)
        if ok is None:  # the pivoted QR could not certify its answer: SVDs, then the sparse least-squares test
            ok, worst = _sweep_consistent(eqs, svd=True)
    if ok is None:
        ok, worst = achievability_consistent(eqs.E, eqs.e)
    if ok:
        return None
    eq, tau, i, j = eqs.label(worst)
    side, text, index, node = _describe(eq, tau, i, j, T, state_feedback=False)
    return LocalityFailure(d=d, side="coupled", index=index, tau=tau, node=node, equation=text, output_feedback=True)


def locality_test(system: Any, supports: dict[str, list[Any] | None], horizon: int) -> LocalityFailure | None:
    """Whether the achievability equations of ``system`` hold on ``supports`` (``None`` if so, else where not).

    ``supports`` maps map names (``"x"``, ``"u"``; or ``"xx"``, ``"ux"``,
    ``"xy"``, ``"uy"``) to ``T + 1`` sparse boolean taps (absent or ``None``:
    unrestricted); the strictly proper maps' ``tau = 0`` tap is ignored. The
    returned failure's ``d`` is 0 (no locality named).
    """
    return _test(system, supports, horizon, 0)


# -- the search -----------------------------------------------------------------------------------------


def _total_hops(horizon: int, comm_speed: float, act_delay: float) -> int:
    """Hops the information pattern makes by ``tau = T`` (the counter of :func:`locality_patterns`)."""
    total = comm_speed * horizon - comm_speed * act_delay
    return max(0, int(math.floor(total + 1e-12)))


def _check_system(system: Any) -> None:
    from slspy.systems.lti import LTISystem

    if not isinstance(system, LTISystem):
        raise InvalidTypeError(f"system must be an LTISystem; got {type(system).__name__}.")
    if system.n_inputs == 0:
        raise InvalidValueError("the system has no control inputs (B2 is empty); no locality can be feasible.")


def _why_none(system: Any, horizon: int, loc: Any, upper: int, saturation: int, failure: LocalityFailure,
              nested: bool) -> str:
    """The reason no ``d <= upper`` works: modes, horizon, the communication pattern, or ``d_max``."""
    from slspy.synthesis.sls.diagnose import (
        DENSE_MAX_STATES,
        _dense,
        _modes_message,
        deadbeat_index,
        uncontrollable_modes,
    )

    n, sf = system.n_states, system.state_feedback
    if n <= DENSE_MAX_STATES:
        A, B2 = _dense(system.A), _dense(system.B2)
        modes = uncontrollable_modes(A, B2)
        if modes:
            return _modes_message(modes, "uncontrollable", "B2")
        if not sf:
            modes = uncontrollable_modes(A.T, _dense(system.C2).T)
            if modes:
                return _modes_message(modes, "unobservable", "C2")
        need = deadbeat_index(A, B2, limit=n + 1, start=horizon)
        if not sf:
            need_o = deadbeat_index(A.T, _dense(system.C2).T, limit=n + 1, start=horizon)
            need = None if need is None or need_o is None else max(need, need_o)
        if need is not None and horizon < need:
            return (f"the horizon T = {horizon} is too short: this plant needs at least T = {need} steps to bring "
                    f"every state to 0 (its deadbeat index), with any locality; use horizon >= {need}.")
    where = failure.describe()
    if not nested:
        return (f"no d <= d_max = {upper} works ({where}); the communication graph lacks self-loops, so the supports "
                "are not nested in d and a larger d_max may still help.")
    if upper < saturation:
        return (f"no d <= d_max = {upper} works ({where}); the supports keep growing up to d = {saturation}: "
                f"raise d_max.")
    return (f"with comm_speed={loc.comm_speed:g} and act_delay={loc.act_delay:g} even d = {upper} (where the "
            f"information pattern, not d, limits the supports) is infeasible ({where}): communicate faster, "
            f"reduce the actuation delay or lengthen the horizon.")


def locality_feasibility(
    system: Any,
    *,
    horizon: int,
    comm_speed: float = 1.0,
    act_delay: float = 0.0,
    d_max: int | None = None,
    graph: Any = None,
) -> LocalityFeasibility:
    """The smallest ``d`` for which SLS with ``Locality(d=d, ...)`` is feasible, and why ``d - 1`` is not.

    State and output feedback (from ``system.state_feedback``). The test is
    a consistency test of the achievability equations on the locality's
    supports (see the module docstring), never an optimization, so it
    ignores objectives and other constraints: a problem with more
    constraints may need more.

    Parameters
    ----------
    system : LTISystem
        The plant.
    horizon : int
        The FIR horizon ``T >= 1``.
    comm_speed, act_delay : float
        As in :class:`~slspy.synthesis.sls.constraints.Locality`.
    d_max : int, optional
        The largest ``d`` to try. Default: the ``d`` beyond which the supports
        no longer change (``1 + min(h, n - 1)``, ``h`` the hops of the
        information pattern by ``tau = T``) when the communication graph has
        every self-loop, else ``n``.
    graph : array_like, optional
        The communication graph (default ``|A| > 0``).

    Returns
    -------
    LocalityFeasibility

    Raises
    ------
    InfeasibleError
        No ``d <= d_max`` is feasible; the message says why (an
        uncontrollable or unobservable mode, too short a horizon, the
        communication speed or delay, or ``d_max``) and names the failing
        column or row; the error's ``failure`` attribute holds the
        :class:`LocalityFailure` at the largest ``d`` tested.

    Examples
    --------
    >>> import slspy
    >>> from slspy.sls import locality_feasibility
    >>> result = locality_feasibility(slspy.systems.chain(10), horizon=10, comm_speed=2, act_delay=1)
    >>> result.d, result.failing_below.side
    (3, 'column')
    """
    from slspy.synthesis.sls.constraints import Locality

    _check_system(system)
    horizon = as_count(horizon, "horizon", minimum=1)
    base = Locality(d=1, comm_speed=comm_speed, act_delay=act_delay, graph=graph)
    if d_max is not None:
        d_max = as_count(d_max, "d_max", minimum=1)
    n = system.n_states
    C = sp.csr_array(system.A if base.graph is None else base.graph)
    if C.shape != (n, n):
        raise DimensionError(f"graph must be {n}x{n} (n_states x n_states); got {C.shape}.")
    nested = bool(np.all(C.diagonal() != 0))
    if nested:
        saturation = 1 + min(_total_hops(horizon, base.comm_speed, base.act_delay), n - 1)
        upper = saturation if d_max is None else min(d_max, saturation)
    else:
        saturation = n if d_max is None else d_max
        upper = saturation
    tested: list[tuple[int, bool]] = []
    failures: dict[int, LocalityFailure] = {}

    def feasible(d: int) -> bool:
        loc = Locality(d=d, comm_speed=base.comm_speed, act_delay=base.act_delay, graph=base.graph)
        failure = _test(system, loc.sparse_support(system, horizon), horizon, d)
        tested.append((d, failure is None))
        if failure is not None:
            failures[d] = failure
        return failure is None

    found = None
    # Output feedback: a test that fails stops early (at the first inconsistent tau) and costs little next to one
    # that succeeds, so an increasing scan (one success) beats a bisection (several). State feedback: every test
    # costs about the same, so gallop and bisect.
    if nested and system.state_feedback:
        lo, d = 0, 1  # feasible(lo) is False (lo = 0 is no d at all)
        while True:
            if feasible(d):
                hi = d
                break
            lo = d
            if d == upper:
                hi = None
                break
            d = min(2 * d, upper)
        if hi is not None:
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if feasible(mid):
                    hi = mid
                else:
                    lo = mid
            found = hi
        search = "bisection"
    else:  # with nested supports the first feasible d is the smallest; without, every d is tried in turn
        for d in range(1, upper + 1):
            if feasible(d):
                found = d
                break
        search = "scan"
    if found is None:
        failure = failures[upper]
        error = InfeasibleError(
            f"no locality d <= {upper} is feasible at horizon {horizon}: "
            f"{_why_none(system, horizon, base, upper, saturation, failure, nested)}"
        )
        error.failure = failure
        raise error
    return LocalityFeasibility(d=found, failing_below=failures.get(found - 1), tested=tuple(tested),
                               saturation=saturation, search=search, output_feedback=not system.state_feedback)


def smallest_feasible_locality(
    system: Any,
    *,
    horizon: int,
    comm_speed: float = 1.0,
    act_delay: float = 0.0,
    d_max: int | None = None,
    graph: Any = None,
) -> int:
    """The smallest ``d`` for which SLS with ``Locality(d=d, comm_speed=..., act_delay=...)`` is feasible.

    A shortcut for ``locality_feasibility(...).d``; see
    :func:`locality_feasibility` for the method, the parameters and the
    :class:`~slspy.InfeasibleError` raised when no ``d <= d_max`` works.

    Examples
    --------
    >>> import slspy
    >>> from slspy.sls import smallest_feasible_locality
    >>> smallest_feasible_locality(slspy.systems.chain(10), horizon=10, comm_speed=2, act_delay=1)
    3
    """
    return locality_feasibility(system, horizon=horizon, comm_speed=comm_speed, act_delay=act_delay,
                                d_max=d_max, graph=graph).d
