r"""The H-infinity reduction: one objective, the equalities eliminated, the map affine in the reduced variables.

Every H-infinity path of :mod:`slspy.synthesis.sls.hinf` works on the same reduced problem, as cvxpy's
``Reduction`` objects do (``accepts`` / ``apply`` / ``invert``): :class:`HInfReduction`

* ``accepts(problem)``: the problem's single frequency-sampleable objective (:func:`hinf_term`), or why not;
* ``apply(problem)``: the reduced problem :class:`ReducedHInf`, with the equalities ``E v = e`` replaced by
  ``v = v_0 + N y`` (:func:`affine_null_space`) and the closed-loop map ``vec G_y = J y + g_0``;
* ``bound(reduced, R)``: the certified lower bound of a block Toeplitz dual
  (:func:`~slspy.synthesis.sls.hinf.certificate.toeplitz_dual_bound`); ``upper(reduced, y)``: the exact norm of
  the map of ``y`` (:func:`~slspy.synthesis.sls.hinf.peaks.fir_hinf_peaks`), the upper bound;
* ``invert(problem, reduced, y)``: the variables ``v`` of ``y``, checked against the problem's own equations and
  stored in ``problem.variables``.

Each path then solves only the reduced problem (an LMI on SCS or Clarabel, a barrier or primal-dual method on
the Toeplitz dual, one scalar LMI per mode).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import check_numeric
from slspy.exceptions import InvalidValueError
from slspy.synthesis.core.equations import equality_residual
from slspy.synthesis.core.modules import Constraint, Weighted
from slspy.synthesis.core.paths import PathDeclined
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.sls.hinf.certificate import toeplitz_dual_bound
from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks

__all__ = ["HInfReduction", "ReducedHInf", "hinf_term", "map_size", "gap_floor", "affine_null_space", "trim_taps",
           "as_fraction", "MAX_DENSE_STATES"]

#: the modal path and the mirror-symmetry check compare dense n x n matrices: larger plants are not examined
MAX_DENSE_STATES = 4000


def declares_sampled_map(module: Any) -> bool:
    """Whether ``module`` declares ``sampled_map`` at or below the class that defines its ``compose``."""
    def owner(name: str) -> type | None:
        for klass in type(module).__mro__:
            if name in klass.__dict__:
                return klass
        return None

    hook, compose = owner("sampled_map"), owner("compose")
    return hook is not None and compose is not None and issubclass(hook, compose)


def map_size(module: Any, system: Any) -> tuple[int, int]:
    """``(rows, cols)`` of the map ``w -> z`` that ``module`` bounds, from declared sizes (nothing is built).

    The system's ``n_regulated`` and ``n_disturbances``, or the rows of the
    module's ``C1`` and the columns of its ``B1`` weights when given. Only an
    estimate: weights of the wrong shape are reported when the map is built.
    """
    weights = getattr(module, "weights", None)
    weights = weights if isinstance(weights, dict) else {}
    rows, cols = system.n_regulated, system.n_disturbances
    try:
        if weights.get("C1") is not None:
            rows = int(np.shape(weights["C1"])[0])
        if weights.get("B1") is not None:
            cols = int(np.shape(weights["B1"])[1])
    except (ValueError, TypeError, IndexError):
        pass
    return int(rows), int(cols)


def gap_floor(J: Any) -> float:
    """Below this lower bound the certified gap stops being relative: ``1e-6`` times the largest column of ``J``.

    ``J`` maps the decision variables to the map's coefficients, so its column norms are the map's own scale;
    the floor is at most 1, so ``tol * max(floor, lower)`` is never looser than ``tol * max(1, lower)``, and only
    an optimum near zero (relative to that scale) meets it.
    """
    J = sp.csr_array(J)
    if J.nnz == 0:
        return 1.0
    columns = np.sqrt(np.asarray(J.multiply(J).sum(axis=0)).ravel())
    return min(1.0, 1e-6 * float(columns.max()))


def hinf_term(problem: SynthesisProblem) -> tuple[Any, float] | str:
    """``(module, weight)`` of the problem's one frequency-sampleable objective, or why there is none.

    An empty map (no performance output ``z`` or no disturbance ``w``) is
    declined too: its norm is 0 whatever the design, the specialized paths
    have nothing to bound (their LMIs would have size 0), and the plain
    ``"cvxpy"`` path solves the feasibility problem that remains
    (:class:`~slspy.synthesis.sls.norms.HInf` composes to 0 there).
    """
    objectives = problem.objectives
    if len(objectives) != 1:
        return (f"the cutting-plane H-infinity path solves a single HInf objective; the problem has "
                f"{len(objectives)} objective modules ({objectives!r})")
    module, alpha = objectives[0], 1.0
    if isinstance(module, Weighted):
        module, alpha = module.module, module.alpha
    if not declares_sampled_map(module):
        return f"objective {module!r} declares no sampled_map (only HInf-like objectives are frequency-sampled)"
    if alpha <= 0:
        return "the H-infinity term has weight 0"
    rows, cols = map_size(module, problem.system)
    if rows == 0 or cols == 0:
        return (f"the closed-loop map from w to z is empty ({rows} x {cols}: no "
                f"{'performance outputs z' if rows == 0 else 'disturbances w'}), so its H-infinity norm is 0 for "
                "every design; the plain 'cvxpy' path solves the feasibility problem that is left")
    for con in problem.constraints:
        if type(con).compose is not Constraint.compose:
            return f"constraint {con!r} adds a term to the objective"
        if not con.linear_equality:
            return f"constraint {con!r} is not a linear equality (it adds cvxpy constraints)"
    return module, float(alpha)



def affine_null_space(E: Any, e: Any, n: int, *, rtol: float = 1e-10) -> tuple[np.ndarray, sp.csr_array, float]:
    r"""All solutions of ``E v = e`` as ``v = v_0 + N y``, block by block.

    The variables are split into the connected components of the equations'
    bipartite graph (variables and equations that share a non-zero); each
    component gets one dense SVD of its rows, after scaling every row to unit
    norm. Variables in no equation are free (identity columns).

    Parameters
    ----------
    E : sparse matrix, shape ``(m, n)``
    e : array_like, shape ``(m,)``
    n : int
        Number of variables.
    rtol : float, default 1e-10
        Singular values below ``rtol`` times a block's largest are treated as zero.

    Returns
    -------
    v0 : ndarray, shape ``(n,)``
        The least-squares (minimum-norm per block) particular solution.
    N : scipy.sparse.csr_array, shape ``(n, k)``
        Orthonormal columns spanning the null space of ``E``.
    residual : float
        ``max |E v0 - e|`` relative to each row's norm and right-hand side
        (large: the equations are inconsistent).

    Examples
    --------
    >>> import numpy as np, scipy.sparse as sp
    >>> v0, N, res = affine_null_space(sp.csr_array(np.array([[1.0, 1.0, 0.0]])), np.array([2.0]), 3)
    >>> N.shape, bool(np.allclose(v0[:2], 1.0)), res < 1e-12
    ((3, 2), True, True)
    """
    import scipy.linalg as sla  # lazily: keeps ``import slspy`` light

    E = sp.csr_array(E, dtype=float)
    e = np.asarray(e, dtype=float)
    m = E.shape[0]
    if m == 0:
        return np.zeros(n), sp.identity(n, format="csr"), 0.0
    norms = np.sqrt(np.asarray(E.multiply(E).sum(axis=1)).ravel())
    norms[norms == 0] = 1.0
    Es = sp.csr_array(sp.diags(1.0 / norms) @ E)
    es = e / norms
    graph = sp.bmat([[None, Es], [Es.T, None]], format="csr")
    import scipy.sparse.csgraph as csgraph  # lazily: keeps ``import slspy`` light

    _, label = csgraph.connected_components(graph, directed=False)
    eq_label, var_label = label[:m], label[m:]
    eq_order = np.argsort(eq_label, kind="stable")
    var_order = np.argsort(var_label, kind="stable")
    eq_bounds = np.searchsorted(eq_label[eq_order], np.unique(var_label), side="left")
    eq_ends = np.searchsorted(eq_label[eq_order], np.unique(var_label), side="right")
    var_bounds = np.searchsorted(var_label[var_order], np.unique(var_label), side="left")
    var_ends = np.searchsorted(var_label[var_order], np.unique(var_label), side="right")
    Ec = sp.csc_array(Es)
    v0 = np.zeros(n)
    rows, cols, vals = [], [], []
    k = 0
    worst = 0.0
    from threadpoolctl import threadpool_limits  # lazily: keeps ``import slspy`` light

    # one small SVD per block: threaded BLAS only adds contention (10-100x slower on a loaded machine)
    with threadpool_limits(limits=1):
        for a0, a1, b0, b1 in zip(eq_bounds, eq_ends, var_bounds, var_ends):
            vi = var_order[b0:b1]
            ei = eq_order[a0:a1]
            if ei.size == 0:
                basis = np.eye(vi.size)
            else:
                block = Ec[:, vi].tocsr()[ei].toarray()
                try:  # divide and conquer: several times faster than gesvd with full matrices
                    U, sv, Vt = sla.svd(block, full_matrices=True, lapack_driver="gesdd")
                except np.linalg.LinAlgError:  # gesdd did not converge (rare): the QR-iteration driver
                    U, sv, Vt = sla.svd(block, full_matrices=True, lapack_driver="gesvd")
                rank = int(np.sum(sv > rtol * sv[0])) if sv.size and sv[0] > 0 else 0
                x = Vt[:rank].T @ ((U[:, :rank].T @ es[ei]) / sv[:rank])
                v0[vi] = x
                worst = max(worst, float(np.max(np.abs(block @ x - es[ei]) / np.maximum(1.0, np.abs(es[ei])))))
                basis = Vt[rank:].T
            if basis.shape[1]:
                r_, c_ = np.nonzero(basis)
                rows.append(vi[r_])
                cols.append(c_ + k)
                vals.append(basis[r_, c_])
                k += basis.shape[1]
    if k == 0:
        return v0, sp.csr_array((n, 0)), worst
    N = sp.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, k))
    return v0, N, worst



def trim_taps(J: Any, g0: np.ndarray, shape: tuple[int, int, int]) -> tuple[Any, np.ndarray, tuple[int, int, int]]:
    """Drop the leading and trailing taps that are zero for every ``y``: a delay leaves the norm unchanged.

    (``G[0] = 0`` in every state-feedback map without ``D11``, for example; the dual then has one lag fewer.)
    """
    taps, rows, cols = shape
    J = sp.csr_array(J)
    width = rows * cols
    live_rows = np.zeros(taps * width, dtype=bool)
    live_rows[np.unique(J.nonzero()[0])] = True
    live_rows |= np.asarray(g0) != 0
    live = np.flatnonzero(live_rows.reshape(taps, width).any(axis=1))
    if live.size == 0 or (live[0] == 0 and live[-1] == taps - 1):
        return J, g0, shape
    first, last = int(live[0]), int(live[-1])
    keep = slice(first * width, (last + 1) * width)
    return sp.csr_array(J[keep]), np.asarray(g0)[keep].copy(), (last - first + 1, rows, cols)


def as_fraction(value: Any, label: str) -> float:
    """``value`` as a float in the open interval (0, 1), else a typed error naming ``label``."""
    check_numeric(value, label)
    if not isinstance(value, (int, float, np.floating)) or not 0 < float(value) < 1:
        raise InvalidValueError(f"{label} must be a number in (0, 1); got {value!r}.")
    return float(value)


class ReducedHInf:
    r"""The reduced problem of :meth:`HInfReduction.apply`: ``v = v_0 + N (W) y`` and ``vec G_y = J y + g_0``.

    Attributes: ``module`` and ``alpha`` (the objective and its weight), ``E``, ``e`` (the stacked equalities),
    ``v0``, ``N`` (their general solution), ``W`` (``None``, or the directions of ``y`` that move the map, when
    a path keeps only those), ``J``, ``g0`` and ``shape = (T+1, rows, cols)`` (the map, C order).
    """

    def __init__(self, **fields: Any) -> None:
        self.__dict__.update(fields)


class HInfReduction:
    """The H-infinity reduction shared by the H-infinity paths (see the module docstring)."""

    def accepts(self, problem: SynthesisProblem) -> str | None:
        """``None`` when the problem has one H-infinity objective and only linear equalities, else why not."""
        term = hinf_term(problem)
        return term if isinstance(term, str) else None

    def apply(self, problem: SynthesisProblem) -> ReducedHInf:
        """Eliminate the equalities and sample the map: the :class:`ReducedHInf` of ``problem``.

        Raises :class:`~slspy.synthesis.core.paths.PathDeclined` when the equations are inconsistent.
        """
        module, alpha = hinf_term(problem)  # type: ignore[misc]
        phi = problem.variables
        E, e = problem.stacked_equalities()
        v0, N, residual = affine_null_space(E, e, phi.n_variables)
        if residual > 1e-8:
            raise PathDeclined(f"the equations are inconsistent (relative residual {residual:.1e} after "
                               "elimination): the problem is infeasible")
        M, c, (rows, cols) = module.sampled_map(phi)
        M = sp.csr_array(M)
        J = sp.csr_array(M @ N)
        g0 = M @ v0 + np.asarray(c, dtype=float)
        return ReducedHInf(module=module, alpha=alpha, E=E, e=e, v0=v0, N=N, W=None, J=J, g0=g0,
                           shape=(phi.horizon + 1, rows, cols))

    @staticmethod
    def bound(reduced: ReducedHInf, R: Any) -> float:
        """The certified lower bound on the optimum from the block Toeplitz lags ``R`` (a dual)."""
        return toeplitz_dual_bound(reduced.J, reduced.g0, reduced.shape, R)[0]

    @staticmethod
    def upper(reduced: ReducedHInf, y: np.ndarray) -> float:
        """The exact norm of the map of ``y`` (an upper bound on the optimum: the map is achievable)."""
        return fir_hinf_peaks((reduced.J @ y + reduced.g0).reshape(reduced.shape))[0]

    @staticmethod
    def invert(problem: SynthesisProblem, reduced: ReducedHInf, y: np.ndarray) -> None:
        """Store the variables of ``y`` in ``problem.variables`` after checking the problem's equations.

        Raises :class:`~slspy.synthesis.core.paths.PathDeclined` when the equations miss by more than the
        problem's ``equality_tolerance`` (badly scaled equations).
        """
        v = reduced.v0 + reduced.N @ (y if reduced.W is None else reduced.W @ y)
        if reduced.E.shape[0] and equality_residual(reduced.E, reduced.e, v) > problem.equality_tolerance:
            raise PathDeclined("the eliminated equations do not hold to the problem's tolerance after "
                               "reconstruction (badly scaled equations)")
        problem.variables.set_value(v)
