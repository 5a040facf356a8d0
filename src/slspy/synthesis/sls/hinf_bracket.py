r"""A certified bracket on the localized H-infinity optimum: a controller, its exact norm, and a lower bound.

The exact H-infinity paths (:mod:`~slspy.synthesis.sls.hinf_exact`, :mod:`~slspy.synthesis.sls.hinf_primal_dual`)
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
        import clarabel

        A, b, dims = self._cones(level)
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        solver = clarabel.DefaultSolver(sp.triu(P, format="csc"), q, A, b,
                                        [clarabel.SecondOrderConeT(d) for d in dims], settings)
        sol = solver.solve()
        return str(sol.status), sol

    def lower(self) -> tuple[float, np.ndarray] | None:
        """The relaxation's optimum and minimizer, or None when Clarabel is not (almost) solved."""
        q = np.zeros(self.k + 1)
        q[-1] = 1.0
        status, sol = self._solve(sp.csc_array((self.k + 1, self.k + 1)), q, None)
        if status != "Solved":
            _log.debug("hinf bracket: relaxation %s", status)
            return None
        x = np.asarray(sol.x)
        return min(float(sol.obj_val), float(sol.obj_val_dual)), x[: self.k]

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


def _response(g: np.ndarray, w: float) -> np.ndarray:
    return np.tensordot(np.exp(-1j * w * np.arange(g.shape[0])), g, axes=1)


def hinf_bracket(system: Any, *, horizon: int, locality: Any = None, gap: float = 1e-3, level: float = 0.3,
                 max_iterations: int = 60, time_limit: float | None = None, rtol: float = 1e-9) -> HInfBracket:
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
        Seconds; the loop stops after the iteration that passes it.
    rtol : float, default 1e-9
        The certified tolerance of the upper bound (:func:`slspy.fir.fir_hinf_norm`).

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

    Examples
    --------
    >>> import slspy
    >>> from slspy.synthesis.sls import Locality
    >>> from slspy.synthesis.sls.hinf_bracket import hinf_bracket
    >>> b = hinf_bracket(slspy.systems.chain(n=4), horizon=4, locality=Locality(d=3, comm_speed=2, act_delay=1))
    >>> b.status, b.lower <= b.upper <= b.lower * (1 + 1e-3)
    ('bracketed', True)
    """
    from slspy._validation import as_count
    from slspy.exceptions import InfeasibleError
    from slspy.fir import fir_hinf_norm
    from slspy.synthesis.core.modules import Constraint
    from slspy.synthesis.sls import SLS, HInf
    from slspy.synthesis.sls.hinf_cutting import fir_hinf_peaks
    from slspy.synthesis.sls.hinf_fast import affine_null_space

    started = time.perf_counter()
    gap = _as_positive(gap, "gap", below_one=True)
    level = _as_positive(level, "level", below_one=True)
    max_iterations = as_count(max_iterations, "max_iterations", minimum=1)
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
    first = relax.lower()
    if first is None:
        raise SolverError("Clarabel did not solve the first (Parseval) relaxation; the problem may be badly scaled.")
    lower, y = first
    upper, g = norm_of(y)
    best = y
    for w in np.linspace(0.0, np.pi, 2 * shape[0]):
        U, s, Vh = np.linalg.svd(_response(g, float(w)))
        relax.add(float(w), U[:, 0], Vh[0].conj())
    add_peaks(g, lower)
    history = [(lower, upper)]
    iteration = 1
    while upper - lower > gap * lower and iteration < max_iterations:
        if time_limit is not None and time.perf_counter() - started > time_limit:
            break
        iteration += 1
        out = relax.lower()
        if out is not None:
            lower = max(lower, out[0])
            val, g = norm_of(out[1])
            if val < upper:
                upper, best = val, out[1]
            add_peaks(g, lower)
        if upper - lower > gap * lower:
            target = lower + level * (upper - lower)
            y = relax.project(best, target)
            if y is not None:
                val, g = norm_of(y)
                if val < upper:
                    upper, best = val, y
                add_peaks(g, target)
        history.append((lower, upper))
        _log.debug("hinf bracket: iteration %d, %d cuts, lower %.10g, upper %.10g", iteration, relax.n_cuts,
                   lower, upper)
    phi.set_value(v0 + N @ best)
    maps = {name: np.array(value, dtype=float) for name, value in problem.algorithm.read_maps(phi).items()}
    status = "bracketed" if upper - lower <= gap * lower else "gap_not_reached"
    return HInfBracket(status=status, upper=float(upper), lower=float(lower), gap=float((upper - lower) / lower),
                       maps=maps, iterations=iteration, n_cuts=relax.n_cuts, seconds=time.perf_counter() - started,
                       history=tuple(history))
