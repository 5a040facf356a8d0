r"""A certified bracket on the localized H-infinity optimum: a controller, its exact norm, and a lower bound.

The exact H-infinity paths (:mod:`~slspy.synthesis.sls.hinf`, :mod:`~slspy.synthesis.sls.hinf.primal_dual`)
solve the whole semi-infinite problem; on large localized plants they are refused by size. When a relative
gap is enough, :func:`hinf_bracket` returns two numbers instead:

* an **upper bound**: the exact H-infinity norm (:func:`slspy.fir.fir_hinf_norm`, certified to ``rtol``) of
  achievable, localized maps it returns (``vec G_y = J y + g_0`` parametrizes every map that satisfies the
  achievability and locality equations: their null space, eliminated block by block);
* a **lower bound** on the optimum of the same problem, from weak duality with an output-side measure: for any
  positive semidefinite ``M_1 .. M_K`` at frequencies ``w_k``,

.. math::

    \min_y \|G_y\|_\infty^2 \ \ge\ \frac{1}{\sum_k \operatorname{tr} M_k}\,
    \min_y \sum_k \operatorname{tr}\big(G_y(e^{j w_k})^H M_k\, G_y(e^{j w_k})\big),

whose right-hand side is a least-squares problem that splits by the columns of ``G`` (each column of a
column-localized map has its own variables): :class:`~slspy.synthesis.sls.hinf.certificate.RowSideDual`, one
small eigendecomposition per column. The bound holds for every ``M``. Each least-squares minimum is bounded
below rigorously (a ridge of relative size ``1e-12`` keeps it definite, and the excess of the computed minimizer
is bounded by its gradient residual), so only the rounding of two quadratic forms (about ``1e-15`` relative)
is not covered: no conic solver's tolerance enters.

Both come from one iteration, a **smoothed minimization**: the log-sum-exp of every eigenvalue of
``G^H G`` on a frequency grid (:class:`~slspy.synthesis.sls.hinf.smoothing.SmoothedHInf`, at least the largest
``sigma_max^2`` on the grid and at most ``mu log(#eigenvalues)`` above it) is minimized by L-BFGS for a
decreasing ``mu``. Its softmax weights, moved to the output side (``u = G v / sigma``), are the measure ``M`` of
the bound, which tends to the optimal dual as ``mu`` shrinks and the minimization converges; the iterate's
exact norm is the upper bound. After each stage the peaks of the iterate (every local maximum of
``sigma_max`` above the lower bound) join the base grid of ``4 (T + 1) + 1`` frequencies. When reversing the
state order is a symmetry (the chain), the minimization runs over the mirror-invariant maps, which are block
diagonal in the symmetry-adapted coordinates: two half-size eigenproblems per frequency instead of one. The loop
stops when ``U - L <= gap * L``, at ``max_iterations`` stages or at the time limit.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import InvalidTypeError, InvalidValueError, SolverError
from slspy.fir import fir_hinf_norm
from slspy.synthesis.sls.hinf.certificate import RowSideDual
from slspy.synthesis.sls.hinf.mirror import mirror_basis, mirror_symmetry
from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks
from slspy.synthesis.sls.hinf.reduction import affine_null_space
from slspy.synthesis.sls.hinf.smoothing import SmoothedHInf

__all__ = ["HInfBracket", "hinf_bracket"]

_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HInfBracket:
    """The result of :func:`hinf_bracket`.

    Attributes
    ----------
    status : str
        ``"bracketed"`` when ``upper - lower <= gap * lower``, else ``"gap_not_reached"`` (the iteration or
        time limit came first; both numbers are still valid bounds).
    upper : float
        The exact H-infinity norm of ``maps`` (certified to ``rtol``): an upper bound on the optimum.
    lower : float
        A lower bound on the optimum (the best row-side dual bound found).
    gap : float
        ``(upper - lower) / lower``.
    maps : dict of ndarray
        ``"x"`` and ``"u"``: ``Phi_x``, ``Phi_u`` of shape ``(horizon + 1, ., n_states)``, achievable and localized.
    iterations : int
        Smoothing stages run.
    n_frequencies : int
        The base frequency grid (each stage adds the peaks of its iterate).
    seconds : float
        Wall time.
    history : tuple of (float, float)
        ``(lower, upper)`` after each iteration.

    See Also
    --------
    hinf_bracket : returns one.
    HInf : the objective whose optimum it brackets.

    Examples
    --------
    The upper bound is the exact norm of the returned (localized) maps:

    >>> import numpy as np, slspy
    >>> from slspy.fir import fir_hinf_norm
    >>> from slspy.sls import Locality, hinf_bracket
    >>> b = hinf_bracket(slspy.systems.chain(n=4), horizon=2, locality=Locality(d=3, comm_speed=2, act_delay=1))
    >>> closed_loop = np.concatenate([b.maps["x"], b.maps["u"]], axis=1)  # the chain's C1 = [I; 0], D12 = [0; I]
    >>> b.status, bool(np.isclose(b.upper, fir_hinf_norm(closed_loop), rtol=1e-8)), b.lower <= b.upper
    ('bracketed', True, True)
    """

    status: str
    upper: float
    lower: float
    gap: float
    maps: dict[str, np.ndarray]
    iterations: int
    n_frequencies: int
    seconds: float
    history: tuple[tuple[float, float], ...] = field(default=())

    def __post_init__(self) -> None:
        if not self.lower <= self.upper * (1 + 1e-9):
            raise InvalidValueError(f"a bracket needs lower <= upper; got lower={self.lower!r}, upper={self.upper!r}")
        for value in self.maps.values():
            value.setflags(write=False)


def _as_positive(value: Any, name: str, *, below_one: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InvalidTypeError(f"{name} must be a real number; got {type(value).__name__} ({value!r}).")
    value = float(value)
    if not np.isfinite(value) or value <= 0 or (below_one and value >= 1):
        bounds = "in (0, 1)" if below_one else "positive and finite"
        raise InvalidValueError(f"{name} must be {bounds}; got {value!r}. Pass e.g. {name}=1e-3.")
    return value


def _mirror_blocks(system: Any, J: sp.csr_array, g0: np.ndarray, shape: tuple[int, int, int]) -> Any:
    """``(y_s, N_s, blocks, bases)`` for the mirror-fixed maps ``y = y_s + N_s z``, or None when there is no mirror.

    The mirror ``S`` sends ``G[tau]`` to ``P_z G[tau] P_w^T``. It is a symmetry of the feasible set when ``S``
    maps the affine set ``{J y + g0}`` into itself, which is checked here on the constrained maps (locality
    included) by least squares (a sparse factorization of ``J^T J``); then ``S (J y + g0) = J (R y + r) + g0``
    and the fixed maps are ``R y + r = y``. A fixed map is block diagonal in the symmetry-adapted bases
    ``V_z``, ``V_w`` (:func:`~slspy.synthesis.sls.hinf.mirror.mirror_basis`): ``blocks`` are its two diagonal
    blocks ``(J_b, g_b, shape_b)`` in ``z``, ``bases`` the columns of ``V_z`` of each (checked: the off-diagonal
    blocks vanish).
    """
    import scipy.sparse.linalg as spla

    names = ("A", "B1", "B2", "C1", "D12")
    try:
        found = mirror_symmetry(*(system.dense(name) for name in names))
    except (AttributeError, KeyError, ValueError):
        return None
    if found is None:
        return None
    pz, pw = found
    taps, rows, cols = shape
    perm = (np.arange(taps)[:, None, None] * rows * cols + pz[None, :, None] * cols + pw[None, None, :]).ravel()
    SJ = sp.csr_array(J[perm])
    Sg = g0[perm]
    try:
        lu = spla.splu(sp.csc_array(J.T @ J))
        R = lu.solve(np.asarray((J.T @ SJ).toarray()))
        r = lu.solve(J.T @ (Sg - g0))
    except RuntimeError:  # a singular Gram: J has dependent columns
        return None
    probe = np.cos(np.outer(np.arange(R.shape[0]), [1.0, 2.0 ** 0.5, 3.0 ** 0.5]))  # J R = S J, tested on 3 vectors
    miss = max(float(np.abs(J @ (R @ probe) - SJ @ probe).max(initial=0.0)) / np.sqrt(R.shape[0]),
               float(np.abs(J @ r + g0 - Sg).max(initial=0.0)))
    if miss > 1e-9 * max(1.0, float(abs(J).max()) if J.nnz else 0.0, float(np.abs(g0).max(initial=0.0))):
        return None
    fixed = np.eye(R.shape[0]) - R
    fixed[np.abs(fixed) < 1e-12] = 0.0  # R is a signed permutation up to rounding: keep its pattern sparse
    ys, Ns, residual = affine_null_space(sp.csr_array(fixed), r, R.shape[0])
    if residual > 1e-8 or Ns.shape[1] == 0:
        return None
    Jz = sp.csr_array(J @ Ns)
    gz = J @ ys + g0
    Vz, kz = mirror_basis(pz)
    Vw, kw = mirror_basis(pw)
    Vz[np.abs(Vz) < 1e-15] = 0.0
    Vw[np.abs(Vw) < 1e-15] = 0.0
    rotate = sp.kron(sp.identity(taps), sp.kron(sp.csr_array(Vz.T), sp.csr_array(Vw.T)), format="csr")
    Jt, gt = sp.csr_array(rotate @ Jz), rotate @ gz
    idx = np.arange(taps * rows * cols).reshape(taps, rows, cols)
    blocks, bases, scale = [], [], max(float(abs(Jt).max()) if Jt.nnz else 0.0, float(np.abs(gt).max()), 1e-300)
    for zs, ws in ((slice(0, kz), slice(0, kw)), (slice(kz, rows), slice(kw, cols))):
        sel = idx[:, zs, ws]
        if sel.size:
            blocks.append((sp.csr_array(Jt[sel.ravel()]), gt[sel.ravel()], sel.shape))
            bases.append(Vz[:, zs])
    for zs, ws in ((slice(0, kz), slice(kw, cols)), (slice(kz, rows), slice(0, kw))):
        off = idx[:, zs, ws].ravel()
        if off.size and max(float(abs(Jt[off]).max()) if Jt[off].nnz else 0.0,
                            float(np.abs(gt[off]).max())) > 1e-9 * scale:
            return None
    return ys, sp.csr_array(Ns), blocks, bases


class _Deadline(Exception):
    """The time limit passed inside a minimization."""


def _minimize(smooth: SmoothedHInf, z: np.ndarray, mu: float, w: np.ndarray, max_evaluations: int,
              deadline: float | None) -> np.ndarray:
    """L-BFGS on ``f_mu`` from ``z``; the best point evaluated when the deadline passes."""
    from scipy.optimize import minimize

    best = [np.inf, z]

    def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
        if deadline is not None and time.perf_counter() > deadline:
            raise _Deadline
        point = smooth.evaluate(x, mu=mu, w=w)
        if point.value < best[0]:
            best[0], best[1] = point.value, x.copy()
        return point.value, point.gradient

    try:
        minimize(fun, z, jac=True, method="L-BFGS-B",
                 options={"maxiter": max_evaluations, "maxfun": max_evaluations, "maxcor": 30, "gtol": 1e-12,
                          "ftol": 1e-15})
    except _Deadline:
        pass
    return best[1]


def hinf_bracket(system: Any, *, horizon: int, locality: Any = None, gap: float = 1e-3, max_iterations: int = 40,
                 time_limit: float | None = None, rtol: float = 1e-9, symmetry: bool = True,
                 n_frequencies: int | None = None) -> HInfBracket:
    r"""A controller with its exact H-infinity norm and a certified lower bound on the optimum, within ``gap``.

    The problem is the one ``(SLS(horizon=horizon) + HInf() + locality).solve(system)`` solves: minimize
    ``||[C1 D12] [Phi_x; Phi_u] B1||_inf`` over FIR maps that satisfy the state-feedback achievability
    equations and the locality constraint. See the module docstring for the method.

    Parameters
    ----------
    system : LTISystem
        A state-feedback plant.
    horizon : int
        The FIR horizon ``T`` (maps of ``T + 1`` taps, ``Phi_x[0] = 0``).
    locality : Locality or SLSConstraint, optional
        A constraint module on the maps (``slspy.synthesis.sls.Locality(d=..., comm_speed=..., act_delay=...)``).
    gap : float, default 1e-3
        The relative gap to reach: stop once ``upper - lower <= gap * lower``. In ``(0, 1)``.
    max_iterations : int, default 40
        Smoothing stages at most (each a minimization, a dual bound and an exact norm).
    time_limit : float, optional
        Seconds. The minimization under way stops at the limit, and the loop ends with the bounds found so far
        (the last dual bound and exact norm are still computed).
    rtol : float, default 1e-9
        The certified tolerance of the upper bound (:func:`slspy.fir.fir_hinf_norm`).
    symmetry : bool, default True
        When reversing the state order maps the plant and the feasible maps onto themselves (the chain with
        locality), minimize over the mirror-symmetric maps only. No bound is lost: the average of a feasible map
        and its mirror image is feasible with a norm no larger, so the optimum is attained by a symmetric map
        (and the lower bound does not use the restriction). It halves the variables and splits every frequency
        response into two diagonal blocks.
    n_frequencies : int, optional
        The base frequency grid on ``[0, pi]`` (default ``4 (T + 1) + 1``); the peaks of each iterate are added.

    Returns
    -------
    HInfBracket
        ``status == "bracketed"`` when the gap was reached.

    Raises
    ------
    InvalidTypeError, InvalidValueError
        Bad arguments.
    InfeasibleError
        The equations have no solution.
    SolverError
        The map of the problem is empty or constant (nothing to bracket).

    See Also
    --------
    HInfBracket : the result.
    HInf : the objective bracketed.
    slspy.fir.fir_hinf_norm : the exact norm of its upper bound.

    Examples
    --------
    >>> import slspy
    >>> from slspy.synthesis.sls import Locality
    >>> from slspy.synthesis.sls.hinf.bracket import hinf_bracket
    >>> b = hinf_bracket(slspy.systems.chain(n=4), horizon=4, locality=Locality(d=3, comm_speed=2, act_delay=1))
    >>> b.status, b.lower <= b.upper <= b.lower * (1 + 1e-3)
    ('bracketed', True)
    """
    from threadpoolctl import threadpool_limits

    from slspy._validation import as_count, as_flag
    from slspy.exceptions import InfeasibleError
    from slspy.synthesis.core.modules import Constraint
    from slspy.synthesis.sls.algorithm import SLS
    from slspy.synthesis.sls.norms import HInf

    started = time.perf_counter()
    gap = _as_positive(gap, "gap", below_one=True)
    max_iterations = as_count(max_iterations, "max_iterations", minimum=1)
    symmetry = as_flag(symmetry, "symmetry")
    if time_limit is not None:
        time_limit = _as_positive(time_limit, "time_limit")
    rtol = _as_positive(rtol, "rtol", below_one=True)
    if n_frequencies is not None:
        n_frequencies = as_count(n_frequencies, "n_frequencies", minimum=2)
    if locality is not None and not isinstance(locality, Constraint):
        raise InvalidTypeError(f"locality must be a constraint module such as Locality(d=3); got "
                               f"{type(locality).__name__} ({locality!r}).")
    alg = SLS(horizon=horizon) + HInf()
    if locality is not None:
        alg = alg + locality
    problem = alg.make_problem(system)
    phi = problem.variables
    module = problem.objectives[0]
    E, e = problem.stacked_equalities()
    v0, N, residual = affine_null_space(E, e, phi.n_variables)
    if residual > 1e-8:
        raise InfeasibleError(f"the achievability and locality equations have no solution (relative residual "
                              f"{residual:.1e}); relax the locality (larger d or comm_speed) or lengthen the horizon.")
    M, c, (rows, cols) = module.sampled_map(phi)
    M = sp.csr_array(M)
    J = sp.csr_array(M @ N)
    g0 = M @ v0 + np.asarray(c, dtype=float)
    shape = (phi.horizon + 1, rows, cols)
    if rows == 0 or cols == 0 or not np.any(g0) and J.nnz == 0:
        raise SolverError(f"the map from w to z is empty or zero ({rows} x {cols}): its norm is 0 for every design, "
                          "there is nothing to bracket.")
    deadline = None if time_limit is None else started + time_limit
    with threadpool_limits(limits=1):  # many small eigenproblems: threads only add contention
        state = _Search(J, g0, shape, problem.system if symmetry else None, n_frequencies, rtol)
        upper, lower, best, history, iteration = state.run(gap, max_iterations, deadline)
    phi.set_value(v0 + N @ best)
    maps = {name: np.array(value, dtype=float) for name, value in problem.algorithm.read_maps(phi).items()}
    lower = min(lower, upper)  # above it only by rounding; the optimum is at most upper
    status = "bracketed" if upper - lower <= gap * lower else "gap_not_reached"
    return HInfBracket(status=status, upper=float(upper), lower=float(lower), gap=float((upper - lower) / lower),
                       maps=maps, iterations=iteration, n_frequencies=state.n_frequencies,
                       seconds=time.perf_counter() - started, history=tuple(history))


class _Search:
    """The smoothing loop of :func:`hinf_bracket` on ``vec G = J y + g0`` (state kept between stages)."""

    def __init__(self, J: sp.csr_array, g0: np.ndarray, shape: tuple[int, int, int], system: Any,
                 n_frequencies: int | None, rtol: float) -> None:
        self.J, self.g0, self.shape, self.rtol = J, g0, shape, rtol
        taps, rows, _ = shape
        found = None if system is None else _mirror_blocks(system, J, g0, shape)
        if found is None:
            self.ys, self.Ns = np.zeros(J.shape[1]), None
            blocks, bases = [(J, g0, shape)], [np.eye(rows)]
        else:
            self.ys, self.Ns, blocks, bases = found
        self.smooth = SmoothedHInf(blocks)
        self.bases = bases
        self.dual = RowSideDual(J, g0, shape)
        self.base_grid = np.linspace(0.0, np.pi, 3 * taps + 1 if n_frequencies is None else n_frequencies)
        self.n_frequencies = self.base_grid.size

    def full(self, z: np.ndarray) -> np.ndarray:
        """The variables ``y`` of the whole problem for the reduced ``z``."""
        return self.ys + (z if self.Ns is None else self.Ns @ z)

    def peaks(self, z: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """The norm of the map of ``z`` (the largest block norm) with every local peak."""
        found = [fir_hinf_peaks((Jb @ z + gb).reshape(shape), n_grid=max(256, 16 * shape[0]))
                 for Jb, gb, shape in self.smooth.blocks]
        freqs = np.concatenate([f for _, f, _ in found])
        vals = np.concatenate([v for _, _, v in found])
        return max(n for n, _, _ in found), freqs, vals

    def polish(self, z: np.ndarray, mu: float, w: np.ndarray, rounds: int = 3) -> float:
        """The best dual bound from the softmax weights at ``z`` and a few Lawson steps on them.

        Lawson's update for minimax approximation: each weight is multiplied by its term's value at the
        weighted least-squares minimizer, ``p_a <- p_a |u_a^H G_y*(w_a)|^2`` (then normalized), which moves the
        measure to the directions where the minimizer is largest. Every measure tried is a valid dual.
        """
        U, p = self.smooth.row_atoms(self.smooth.evaluate(z, mu=mu, w=w), self.bases)
        phase = np.exp(-1j * np.outer(w, np.arange(self.shape[0])))
        best = 0.0
        for _ in range(rounds):
            M = (U * p[:, None, :]) @ np.conj(U.transpose(0, 2, 1))
            value, y = self.dual.bound(w, M, float(p.sum()))
            best = max(best, value)
            G = (phase @ (self.J @ y + self.g0).reshape(self.shape[0], -1)).reshape(w.size, *self.shape[1:])
            terms = np.sum(np.abs(np.conj(U.transpose(0, 2, 1)) @ G) ** 2, axis=2)
            p = p * terms
            if not p.sum() > 0:
                break
            p = p / p.sum()
        return best

    def run(self, gap: float, max_iterations: int, deadline: float | None) -> tuple[float, float, np.ndarray,
                                                                                      list, int]:
        taps = self.shape[0]
        z = np.zeros(self.smooth.n_variables)
        w = self.base_grid
        estimate, _, _ = self.peaks(z)
        best, best_estimate = z, estimate
        mu = 0.02 * estimate ** 2
        lower, history, iteration = 0.0, [], 0
        while iteration < max_iterations:
            iteration += 1
            z = _minimize(self.smooth, z, mu, w, 40 + 3 * taps, deadline)
            lower = max(lower, self.polish(z, mu, w))
            estimate, freqs, vals = self.peaks(z)
            if estimate < best_estimate:
                best, best_estimate = z, estimate
            history.append((lower, best_estimate))
            _log.debug("hinf bracket: stage %d, mu %.2e, %d frequencies, lower %.10g, upper %.10g", iteration, mu,
                       w.size, lower, best_estimate)
            if best_estimate - lower <= gap * lower or (deadline is not None and time.perf_counter() > deadline):
                break
            w = np.union1d(self.base_grid, freqs[vals >= lower])
            # the smoothing costs at most mu log(#eigenvalues) of sigma^2: shrink it with the gap left
            mu = max(mu / 3.0, 1e-7 * lower ** 2)
        # the map is block diagonal in orthogonal coordinates: its norm is the largest block norm
        upper = max(fir_hinf_norm((Jb @ best + gb).reshape(shape), rtol=self.rtol)
                    for Jb, gb, shape in self.smooth.blocks)
        history[-1] = (history[-1][0], upper)
        return upper, lower, self.full(best), history, iteration
