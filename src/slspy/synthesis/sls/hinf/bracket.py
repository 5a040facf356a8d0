r"""A certified bracket on the localized H-infinity optimum: a controller, its exact norm, and a lower bound.

The exact H-infinity paths (:mod:`~slspy.synthesis.sls.hinf`, :mod:`~slspy.synthesis.sls.hinf.primal_dual`)
solve the whole semi-infinite problem; on large localized plants they are refused by size. When a relative
gap is enough, :func:`hinf_bracket` returns two numbers instead:

* an **upper bound**: the exact H-infinity norm (:func:`slspy.fir.fir_hinf_norm`, certified to ``rtol``) of
  achievable, localized maps it returns;
* a **lower bound** on the optimum of the same problem, from a relaxation that imposes the norm bound only at a
  finite working set of ``(frequency, direction)`` pairs (fewer constraints, so a smaller optimum):

.. math::

    L = \min_{y, t}\ t \quad\text{s.t.}\quad
    \|u_k^H G_y(e^{j\omega_k})\|_2 \le t,\ \ \|G_y(e^{j\omega_k}) v_k\|_2 \le t\ (k = 1..K),\quad
    \|\mathrm{vec}\,G_y\|_2 \le \sqrt{\min(\text{rows}, \text{cols})}\; t,

where ``vec G_y = J y + g_0`` parametrizes every map that satisfies the achievability and locality equations
(their null space, eliminated block by block: each column of a column-localized map has its own block). Each
constraint is implied by ``||G_y||_inf <= t`` (unit ``u_k, v_k``; the last by Parseval), so ``L`` is at most the
optimum. The relaxation is one sparse second-order cone program solved by Clarabel directly (no modelling layer).

Between relaxations a **level step** (the level bundle method) picks the next candidate: the point of the
working set's level set ``{y : every cut <= L + theta (U - L)}`` nearest the best map so far, which does not
jump across the feasible set as the relaxation's own minimizer does. Each candidate's peaks (every local maximum
of ``sigma_max`` above the level, with its top left and right singular vectors, and the next ones where the top
singular value is multiple) join the working set. The loop stops when ``U - L <= gap * L``.

The lower bound is the relaxation's optimum as Clarabel reports it (the smaller of its primal and dual
objectives, which agree to about ``1e-8``): it is certified up to the conic solver's accuracy.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import InvalidTypeError, InvalidValueError, SolverError
from slspy.synthesis.sls.hinf.mirror import mirror_symmetry
from slspy.synthesis.sls.hinf.reduction import affine_null_space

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
        A lower bound on the optimum (the last relaxation's value).
    gap : float
        ``(upper - lower) / lower``.
    maps : dict of ndarray
        ``"x"`` and ``"u"``: ``Phi_x``, ``Phi_u`` of shape ``(horizon + 1, ., n_states)``, achievable and localized.
    iterations : int
        Relaxations solved.
    n_cuts : int
        Size of the working set.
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
    n_cuts: int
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


class _Relaxation:
    """The working set as sparse cone rows over ``x = (y, t)``, solved by Clarabel."""

    def __init__(self, J: sp.csr_array, g0: np.ndarray, shape: tuple[int, int, int]) -> None:
        self.J, self.g0, self.shape = J, g0, shape
        self.k = J.shape[1]
        taps, rows, cols = shape
        idx = np.arange(taps * rows * cols)
        self.tau, rem = np.divmod(idx, rows * cols)
        self.i, self.j = np.divmod(rem, cols)
        self.idx = idx
        # the Parseval cone keeps every relaxation bounded
        self.blocks: list[tuple[sp.csr_array, np.ndarray, float]] = [(J, g0, np.sqrt(min(rows, cols)))]
        self.n_cuts = 0
        self.deadline: float | None = None  # perf_counter() seconds after which Clarabel stops

    def add(self, w: float, u: np.ndarray, v: np.ndarray) -> None:
        """Cuts ``||u^H G(w)|| <= t`` and ``||G(w) v|| <= t`` (unit ``u``, ``v``)."""
        taps, rows, cols = self.shape
        phase = np.exp(-1j * w * self.tau)
        for weight, out, size in ((phase * np.conj(u)[self.i], self.j, cols), (phase * v[self.j], self.i, rows)):
            K = sp.csr_array((weight, (out, self.idx)), shape=(size, self.idx.size))
            L = K @ self.J
            ell = K @ self.g0
            A = sp.csr_array(sp.vstack([L.real, L.imag]))
            A.eliminate_zeros()
            self.blocks.append((A, np.concatenate([ell.real, ell.imag]), 1.0))
            self.n_cuts += 1

    def _cones(self, level: float | None) -> tuple[sp.csc_array, np.ndarray, list[int]]:
        """Rows of ``A x + s = b``, ``s`` in SOC((scale t or level), A_k y + b_k) for every block."""
        A_rows, b_rows, dims = [], [], []
        for Ak, bk, scale in self.blocks:
            m = Ak.shape[0]
            if level is None:  # s_0 = scale * t
                head = sp.csr_array(([-scale], ([0], [self.k])), shape=(1, self.k + 1))
                b_head = 0.0
            else:  # s_0 = scale * level (t unused: fixed)
                head = sp.csr_array((1, self.k + 1))
                b_head = scale * level
            body = sp.hstack([-Ak, sp.csr_array((m, 1))])
            A_rows += [head, body]
            b_rows += [np.array([b_head]), bk]
            dims.append(m + 1)
        return sp.csc_array(sp.vstack(A_rows)), np.concatenate(b_rows), dims

    def _solve(self, P: sp.csc_array, q: np.ndarray, level: float | None) -> tuple[str, Any]:
        """Clarabel on the cones; a relaxation it calls inaccurate (degenerate near the optimum, with many
        nearly active cuts) is solved again with regularization, then with shorter steps."""
        import clarabel

        A, b, dims = self._cones(level)
        cones = [clarabel.SecondOrderConeT(d) for d in dims]
        for extra in ({}, {"static_regularization_constant": 1e-7}, {"max_step_fraction": 0.9}):
            settings = clarabel.DefaultSettings()
            settings.verbose = False
            if self.deadline is not None:  # a relaxation cut off by the time limit certifies nothing new
                settings.time_limit = max(1.0, self.deadline - time.perf_counter())
            for key, value in extra.items():
                setattr(settings, key, value)
            sol = clarabel.DefaultSolver(sp.triu(P, format="csc"), q, A, b, cones, settings).solve()
            if str(sol.status) in ("Solved", "MaxTime"):
                break
        return str(sol.status), sol

    def lower(self) -> tuple[float | None, np.ndarray | None]:
        """The relaxation's optimum (None unless Clarabel solved it) and minimizer (None unless almost solved)."""
        q = np.zeros(self.k + 1)
        q[-1] = 1.0
        status, sol = self._solve(sp.csc_array((self.k + 1, self.k + 1)), q, None)
        x = np.asarray(sol.x)[: self.k] if status in ("Solved", "AlmostSolved") else None
        if status != "Solved":
            _log.debug("hinf bracket: relaxation %s", status)
            return None, x
        return min(float(sol.obj_val), float(sol.obj_val_dual)), x

    def project(self, y: np.ndarray, level: float) -> np.ndarray | None:
        """The point of ``{every cut <= level}`` nearest ``y`` (None when Clarabel does not solve it)."""
        diag = np.ones(self.k + 1)
        diag[-1] = 1e-12  # t is not used
        P = sp.diags_array(diag, format="csc")
        q = np.concatenate([-y, [0.0]])
        status, sol = self._solve(P, q, level)
        if status not in ("Solved", "AlmostSolved"):
            return None
        return np.asarray(sol.x)[: self.k]


def _symmetric_subspace(system: Any, J: sp.csr_array, g0: np.ndarray,
                        shape: tuple[int, int, int]) -> tuple[np.ndarray, sp.csr_array] | None:
    """``(y_s, N_s)`` with ``y = y_s + N_s z`` the maps fixed by the mirror, or None when it is no symmetry.

    The mirror ``S`` sends ``G[tau]`` to ``P_z G[tau] P_w^T``. It is a symmetry of the feasible set when ``S``
    maps the affine set ``{J y + g0}`` into itself, which is checked here on the constrained maps (locality
    included) by least squares; then ``S (J y + g0) = J (R y + r) + g0`` and the fixed maps are ``R y + r = y``.
    """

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
    gram = (J.T @ J).toarray()
    try:
        R = np.linalg.solve(gram, (J.T @ SJ).toarray())
        r = np.linalg.solve(gram, J.T @ (Sg - g0))
    except np.linalg.LinAlgError:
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
    return ys, sp.csr_array(Ns)


def _response(g: np.ndarray, w: float) -> np.ndarray:
    return np.tensordot(np.exp(-1j * w * np.arange(g.shape[0])), g, axes=1)


def hinf_bracket(system: Any, *, horizon: int, locality: Any = None, gap: float = 1e-3, level: float = 0.3,
                 max_iterations: int = 60, time_limit: float | None = None, rtol: float = 1e-9,
                 symmetry: bool = True) -> HInfBracket:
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
    level : float, default 0.3
        The level step's ``theta`` in ``(0, 1)``.
    max_iterations : int, default 60
        Relaxations at most.
    time_limit : float, optional
        Seconds. Every relaxation after the first is stopped at the limit (Clarabel's own time limit; at least
        one second each), and the loop ends there with the bounds found so far.
    rtol : float, default 1e-9
        The certified tolerance of the upper bound (:func:`slspy.fir.fir_hinf_norm`).
    symmetry : bool, default True
        When reversing the state order maps the plant and the feasible maps onto themselves (the chain with
        locality), search only the mirror-symmetric maps. No bound is lost: the average of a feasible map and its
        mirror image is feasible with a norm no larger, so the optimum is attained by a symmetric map, and the
        relaxation restricted to symmetric maps is still at most the optimum. It halves the variables.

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
        Clarabel did not solve the first relaxation.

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
    from slspy._validation import as_count, as_flag
    from slspy.exceptions import InfeasibleError
    from slspy.fir import fir_hinf_norm
    from slspy.synthesis.core.modules import Constraint
    from slspy.synthesis.sls.algorithm import SLS
    from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks
    from slspy.synthesis.sls.norms import HInf

    started = time.perf_counter()
    gap = _as_positive(gap, "gap", below_one=True)
    level = _as_positive(level, "level", below_one=True)
    max_iterations = as_count(max_iterations, "max_iterations", minimum=1)
    symmetry = as_flag(symmetry, "symmetry")
    if time_limit is not None:
        time_limit = _as_positive(time_limit, "time_limit")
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
    y_shift, Ns = np.zeros(J.shape[1]), None
    if symmetry:
        found = _symmetric_subspace(problem.system, J, g0, shape)
        if found is not None:
            y_shift, Ns = found
            g0 = J @ y_shift + g0
            J = sp.csr_array(J @ Ns)
    relax = _Relaxation(J, g0, shape)

    def norm_of(y: np.ndarray) -> tuple[float, np.ndarray]:
        g = (J @ y + g0).reshape(shape)
        return fir_hinf_norm(g, rtol=rtol), g

    def add_peaks(g: np.ndarray, above: float) -> None:
        _, freqs, vals = fir_hinf_peaks(g)
        for w in freqs[vals > above][:8]:
            U, s, Vh = np.linalg.svd(_response(g, float(w)))
            for r in range(min(3, s.size)):  # the top pair, and the next ones of a (nearly) multiple top value
                if r and s[r] < s[0] * (1 - 1e-3):
                    break
                relax.add(float(w), U[:, r], Vh[r].conj())

    # start: a uniform sample of the minimum-energy map's spectrum
    lower, y = relax.lower()
    if lower is None or y is None:
        raise SolverError("Clarabel did not solve the first (Parseval) relaxation; the problem may be badly scaled.")
    upper, g = norm_of(y)
    best = y
    for w in np.linspace(0.0, np.pi, 2 * shape[0]):
        U, s, Vh = np.linalg.svd(_response(g, float(w)))
        relax.add(float(w), U[:, 0], Vh[0].conj())
    add_peaks(g, lower)
    if time_limit is not None:
        relax.deadline = started + time_limit
    history = [(lower, upper)]
    iteration = 1
    while upper - lower > gap * lower and iteration < max_iterations:
        if time_limit is not None and time.perf_counter() - started > time_limit:
            break
        iteration += 1
        cuts_before = relax.n_cuts
        value, y = relax.lower()
        if value is not None:
            lower = max(lower, value)
        if y is not None:
            val, g = norm_of(y)
            if val < upper:
                upper, best = val, y
            add_peaks(g, lower)
        late = time_limit is not None and time.perf_counter() - started > time_limit
        if upper - lower > gap * lower and not late:
            target = lower + level * (upper - lower)
            y = relax.project(best, target)
            if y is not None:
                val, g = norm_of(y)
                if val < upper:
                    upper, best = val, y
                add_peaks(g, target)
        history.append((lower, upper))
        if relax.n_cuts == cuts_before and not late:  # nothing new to cut: the next relaxation would be the same
            break
        _log.debug("hinf bracket: iteration %d, %d cuts, lower %.10g, upper %.10g", iteration, relax.n_cuts,
                   lower, upper)
    y_full = y_shift + (best if Ns is None else Ns @ best)
    phi.set_value(v0 + N @ y_full)
    maps = {name: np.array(value, dtype=float) for name, value in problem.algorithm.read_maps(phi).items()}
    lower = min(lower, upper)  # above it only by the solver's rounding; the optimum is at most upper
    status = "bracketed" if upper - lower <= gap * lower else "gap_not_reached"
    return HInfBracket(status=status, upper=float(upper), lower=float(lower), gap=float((upper - lower) / lower),
                       maps=maps, iterations=iteration, n_cuts=relax.n_cuts, seconds=time.perf_counter() - started,
                       history=tuple(history))
