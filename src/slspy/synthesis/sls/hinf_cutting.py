r"""H-infinity synthesis by frequency-sampled cutting planes (the ``"cvxpy-hinf-cuts"`` path).

The exact H-infinity objective (:class:`~slspy.synthesis.sls.norms.HInf`) is a
semi-infinite constraint, :math:`\sigma_{\max}(G(e^{j\omega})) \le t` for every
:math:`\omega \in [0, \pi]`. The exact LMI of
:func:`~slspy.synthesis.sls.norms.fir_hinf_epigraph` encodes all of it at once;
this path instead solves a sequence of relaxations that impose it at a
growing working set of ``(frequency, direction)`` pairs, each a small
second-order cone:

.. math::

    \min_{v, t}\ t \quad \text{s.t.}\quad E v = e,\quad
    \|u_k^H G(e^{j\omega_k})\|_2 \le t \ (k = 1..K),\quad
    \|\mathrm{vec}\, G\|_2 \le \sqrt{\min(\text{rows}, \text{cols})}\; t ,

where :math:`u_k` is the top left singular vector of the current map at
:math:`\omega_k` (the right one when the map is wide). Every constraint is
implied by :math:`\|G\|_\infty \le t` (the last one because
:math:`\sum_\tau \|G[\tau]\|_F^2 = \frac{1}{\pi}\int_0^\pi \|G\|_F^2 \le
\min(\text{rows}, \text{cols})\, \|G\|_\infty^2`; it keeps the relaxations
bounded), so the relaxation's optimum ``t`` is a **lower bound** of the H-infinity
optimum. After each solve the exact norm of the current map is computed by
:func:`fir_hinf_peaks` (an **upper bound**: the map is achievable); every
local maximum above ``t`` enters the working set with its singular direction.
The loop stops when ``upper - lower <= tol * max(floor, lower)`` (:func:`gap_floor`: relative whatever the
scale of the map).

The returned map is the last relaxation's, its objective value is the exact
norm of that map (an upper bound), and ``result.info`` carries
``hinf_lower_bound``, ``hinf_upper_bound``, ``hinf_gap``,
``hinf_iterations`` and ``hinf_working_set``: the lower bound certifies
optimality to the tolerance (up to the conic solver's own accuracy, about
1e-8 relative with Clarabel's defaults). A loop that does not close the gap
within ``max_iterations`` (or ``time_limit`` seconds) raises
:class:`~slspy.synthesis.core.paths.PathDeclined`, and the exact LMI (the
``"cvxpy"`` path) runs instead.

When the optimum is flat in frequency (an "all-pass" closed loop, common for
H-infinity optima) many cuts are needed; see ``benchmarks/hinf.py`` for the
measured iteration counts and times against the exact LMI.
"""

from __future__ import annotations

import logging
import time
import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count, as_flag
from slspy.exceptions import DimensionError, InaccurateSolutionWarning, InvalidValueError
from slspy.synthesis.core.cvxpy_backend import DEFAULT_SOLVER, solve_cvxpy
from slspy.synthesis.core.equations import equality_residual
from slspy.synthesis.core.modules import Constraint, Weighted
from slspy.synthesis.core.paths import Cost, PathDeclined, Solution, SolvePath
from slspy.synthesis.core.problem import SynthesisProblem

__all__ = ["fir_hinf_peaks", "HInfCuttingPlanePath"]

_log = logging.getLogger(__name__)
_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


def _response(g: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``G(e^{j w_k}) = sum_tau G[tau] e^{-j w_k tau}`` for each frequency, shape ``(len(w), rows, cols)``."""
    phase = np.exp(-1j * np.outer(w, np.arange(g.shape[0])))
    return np.einsum("ft,tij->fij", phase, g)


def _top_singular(spectrum: np.ndarray) -> np.ndarray:
    """Largest singular value of each ``spectrum[k]`` (a vector norm when the matrices have one row or column)."""
    if min(spectrum.shape[1:]) == 1:
        return np.linalg.norm(spectrum.reshape(spectrum.shape[0], -1), axis=1)
    return np.linalg.svd(spectrum, compute_uv=False)[:, 0]


def _sigma_max(g: np.ndarray, w: np.ndarray) -> np.ndarray:
    return _top_singular(_response(g, w))


def fir_hinf_peaks(coefficients: Any, *, n_grid: int | None = None, refine: int = 60,
                   all_peaks: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    r"""The H-infinity norm of an FIR map with every local peak located to machine precision.

    .. math:: \|G\|_\infty = \max_{\omega\in[0,\pi]} \sigma_{\max}\Big(\sum_{\tau=0}^{T} G[\tau] e^{-j\omega\tau}\Big)

    :math:`\sigma_{\max}` is evaluated on a grid of ``n_grid + 1`` frequencies
    (default ``max(1024, 64 (T+1))``, fine against the map's bandwidth of
    ``T`` oscillations over the circle) with one FFT, and every grid local
    maximum is refined by ``refine`` golden-section steps on its two
    neighbouring cells, so the norm is not a grid value (a lower bound) but
    the peak itself, to about ``1e-12`` relative.

    Parameters
    ----------
    coefficients : array_like, shape ``(T+1, rows, cols)``
    n_grid : int, optional
    refine : int, default 60
    all_peaks : bool, default True
        ``False`` refines only the grid maxima that can hold the global one:
        if :math:`\sigma_{\max}^2` (a trigonometric polynomial of degree ``T``
        along any fixed direction) peaks at ``M`` then within ``delta`` of the peak
        it is at least :math:`M \cos(T \delta)` (``T delta <= pi``), so a grid
        point of the peak's cell has :math:`\sigma^2 \ge M \cos(T h / 2)`
        (``h`` the grid step) and cells below :math:`\max_{\text{grid}} \sigma^2 \cos(T h / 2)`
        are skipped. Much faster on flat maps, where every grid point is a local maximum.

    Returns
    -------
    norm : float
    frequencies : ndarray
        The refined local maxima, largest value first.
    values : ndarray
        :math:`\sigma_{\max}` at ``frequencies``.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.synthesis.sls.hinf_cutting import fir_hinf_peaks
    >>> norm, w, _ = fir_hinf_peaks(np.array([[[1.0]], [[-0.5]]]))  # |1 - 0.5 z^-1|, largest at z = -1
    >>> round(norm, 12), round(float(w[0]), 12)
    (1.5, 3.14159265359)
    """
    g = np.asarray(coefficients, dtype=float)
    if g.ndim != 3:
        raise DimensionError(f"coefficients must have shape (taps, rows, cols); got {g.shape}.")
    if not np.all(np.isfinite(g)):
        raise InvalidValueError("coefficients must be finite (no NaN or inf).")
    if g.size == 0:
        return 0.0, np.zeros(1), np.zeros(1)
    live = np.flatnonzero(np.any(g != 0, axis=(1, 2)))
    if live.size <= 1:  # one tap G[k] z^-k: |e^{-j w k}| = 1, the response is flat at sigma_max(G[k])
        top = float(np.linalg.svd(g[live[0]], compute_uv=False)[0]) if live.size else 0.0
        return top, np.zeros(1), np.array([top])
    n = max(1024, 64 * g.shape[0]) if n_grid is None else as_count(n_grid, "n_grid", minimum=2)
    refine = as_count(refine, "refine", minimum=0)
    all_peaks = as_flag(all_peaks, "all_peaks")
    spectrum = np.fft.rfft(g, n=max(2 * n, g.shape[0]), axis=0)
    n = spectrum.shape[0] - 1
    s = _top_singular(spectrum)
    grid = np.arange(n + 1) * (np.pi / n)
    left = np.concatenate([[-np.inf], s[:-1]])
    right = np.concatenate([s[1:], [-np.inf]])
    k = np.flatnonzero((s >= left) & (s >= right))
    if not all_peaks:
        half_step = (g.shape[0] - 1) * np.pi / (2 * n)
        # the factor 0.999 leaves room for rounding; below pi/2 the bound is void and every cell is kept
        floor = np.max(s) * np.sqrt(max(np.cos(half_step), 0.0)) * 0.999 if half_step < np.pi / 2 else -np.inf
        k = k[s[k] >= floor]
    lo = np.maximum(grid[k] - np.pi / n, 0.0)
    hi = np.minimum(grid[k] + np.pi / n, np.pi)
    # batched golden-section search over every bracket at once
    x1, x2 = hi - _GOLDEN * (hi - lo), lo + _GOLDEN * (hi - lo)
    f1, f2 = _sigma_max(g, x1), _sigma_max(g, x2)
    for _ in range(refine):
        up = f1 < f2
        lo = np.where(up, x1, lo)
        hi = np.where(up, hi, x2)
        x1n = np.where(up, x2, hi - _GOLDEN * (hi - lo))
        x2n = np.where(up, lo + _GOLDEN * (hi - lo), x1)
        f1n = np.where(up, f2, 0.0)
        f2n = np.where(up, 0.0, f1)
        fresh = np.where(up, x2n, x1n)
        val = _sigma_max(g, fresh)
        f1 = np.where(up, f1n, val)
        f2 = np.where(up, val, f2n)
        x1, x2 = x1n, x2n
    cand_w = np.stack([grid[k], x1, x2, lo, hi])
    cand_f = np.stack([s[k], f1, f2, _sigma_max(g, lo), _sigma_max(g, hi)])
    best = np.argmax(cand_f, axis=0)
    cols = np.arange(k.size)
    freqs, vals = cand_w[best, cols], cand_f[best, cols]
    order = np.argsort(-vals)
    return float(vals[order[0]]), freqs[order], vals[order]


def _declares_sampled_map(module: Any) -> bool:
    """Whether ``module`` declares ``sampled_map`` at or below the class that defines its ``compose``."""
    def owner(name: str) -> type | None:
        for klass in type(module).__mro__:
            if name in klass.__dict__:
                return klass
        return None

    hook, compose = owner("sampled_map"), owner("compose")
    return hook is not None and compose is not None and issubclass(hook, compose)


def _map_size(module: Any, system: Any) -> tuple[int, int]:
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


def _hinf_term(problem: SynthesisProblem) -> tuple[Any, float] | str:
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
    if not _declares_sampled_map(module):
        return f"objective {module!r} declares no sampled_map (only HInf-like objectives are frequency-sampled)"
    if alpha <= 0:
        return "the H-infinity term has weight 0"
    rows, cols = _map_size(module, problem.system)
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


class HInfCuttingPlanePath(SolvePath):
    r"""A single :class:`~slspy.sls.HInf` objective by frequency-sampled cutting planes (see the module docstring).

    Parameters
    ----------
    tol : float, default 1e-7
        Stop when ``upper - lower <= tol * max(floor, lower)`` (:func:`gap_floor`).
    max_iterations : int, default 60
        Relaxations solved before the path declines (the exact LMI runs).
    time_limit : float, optional
        Seconds after which the path declines.
    max_new : int, default 8
        Local maxima added to the working set per iteration (the largest first).
    max_lmi : int, default 16
        Maps with ``rows + cols <= max_lmi`` get the whole frequency constraint
        :math:`\sigma_{\max}(G(e^{j\omega_k})) \le t` (an LMI of size
        ``2 (rows + cols)`` in real form) per sampled frequency; larger maps get the
        second-order cone along the top singular direction.

    Accepts state and output feedback when the only objective is an HInf
    (possibly weighted, ``alpha * HInf()``, or a subclass that keeps its
    ``sampled_map``) and every constraint is a support or linear equality.
    """

    name = "cvxpy-hinf-cuts"
    family = "cvxpy"

    #: ``seconds = a * N ** b`` (``N`` variables), fitted on 2 shared cores to the test problems (72 and 192
    #: variables: 1-3 s and 6 s) and benchmarks/hinf.py (the 10-state chain at T = 20, 4000 variables, did not
    #: finish in 400 s): every cut couples all variables, so each relaxation is a dense factorization
    model = (4.6e-4, 1.8)

    def __init__(self, *, tol: float = 1e-7, max_iterations: int = 60, time_limit: float | None = None,
                 max_new: int = 8, max_lmi: int = 16) -> None:
        self.max_lmi = as_count(max_lmi, "max_lmi", minimum=0)
        if isinstance(tol, bool) or not isinstance(tol, (int, float)) or not 0 < tol < 1:
            raise InvalidValueError(f"tol must be a number in (0, 1); got {tol!r}.")
        self.tol = float(tol)
        self.max_iterations = as_count(max_iterations, "max_iterations", minimum=1)
        if time_limit is not None and (isinstance(time_limit, bool) or not isinstance(time_limit, (int, float))
                                       or not time_limit > 0):
            raise InvalidValueError(f"time_limit must be a positive number of seconds or None; got {time_limit!r}.")
        self.time_limit = None if time_limit is None else float(time_limit)
        self.max_new = as_count(max_new, "max_new", minimum=1)

    def accepts(self, problem: SynthesisProblem) -> str | None:
        term = _hinf_term(problem)
        return term if isinstance(term, str) else None

    def estimate(self, problem: SynthesisProblem) -> Cost:
        n = float(max(problem.n_variables_estimate, 1))
        a, b = self.model
        return Cost(seconds=0.05 + a * n**b, memory=problem.algorithm.mask_bytes(problem) + 4000.0 * n)

    def solve(self, problem: SynthesisProblem) -> Solution:
        import cvxpy as cp

        module, alpha = _hinf_term(problem)  # type: ignore[misc]
        phi = problem.variables
        E, e = problem.stacked_equalities()
        M, c, (rows, cols) = module.sampled_map(phi)
        M = sp.csr_array(M)
        c = np.asarray(c, dtype=float)
        taps = phi.horizon + 1
        v = phi.variable
        t = cp.Variable(name="hinf_t", nonneg=True)
        base = [cp.SOC(np.sqrt(min(rows, cols)) * t, phi.expression(M, c))]
        if E.shape[0]:
            base.insert(0, phi.expression(E) == e)
        tall = rows >= cols
        # index (tau, i, j) of the C-order vec(G)
        tau_i_j = np.arange(taps * rows * cols)
        tau_of, rem = np.divmod(tau_i_j, rows * cols)
        i_of, j_of = np.divmod(rem, cols)

        full = rows + cols <= self.max_lmi

        def cut(g: np.ndarray, w: float) -> Any:
            phase = np.exp(-1j * w * tau_of)
            if full:  # sigma_max(G(w)) <= t as the real form of [[t I, G], [G^H, t I]] >= 0
                P = sp.csr_array((phase, (tau_i_j % (rows * cols), tau_i_j)), shape=(rows * cols, tau_i_j.size))
                L, ell = P @ M, P @ c
                gr = cp.reshape(phi.expression(sp.csr_array(L.real), ell.real), (rows, cols), order="C")
                gi = cp.reshape(phi.expression(sp.csr_array(L.imag), ell.imag), (rows, cols), order="C")
                R = cp.bmat([[gr, -gi], [gi, gr]])
                return cp.bmat([[t * np.eye(2 * rows), R], [R.T, t * np.eye(2 * cols)]]) >> 0
            U, _, Vh = np.linalg.svd(_response(g, np.array([w]))[0])
            if tall:  # u^H G(w): one entry per column j
                weight, out, size = phase * np.conj(U[:, 0])[i_of], j_of, cols
            else:  # G(w) v: one entry per row i
                weight, out, size = phase * Vh[0].conj()[j_of], i_of, rows
            K = sp.csr_array((weight, (out, tau_i_j)), shape=(size, tau_i_j.size))
            L, ell = K @ M, K @ c
            A = sp.csr_array(sp.vstack([L.real, L.imag]))
            return cp.SOC(t, phi.expression(A, np.concatenate([ell.real, ell.imag])))

        solver, options = problem.solver or DEFAULT_SOLVER, problem.solver_options
        started = time.perf_counter()
        cuts: list[Any] = []
        lower, upper = 0.0, np.inf
        best: np.ndarray | None = None
        compile_time = solver_time = 0.0
        # Relaxations near the optimum are degenerate (many nearly active cuts): when Clarabel, run with its
        # defaults, calls one inaccurate, it is solved again with regularization and shorter steps.
        retries: tuple[dict[str, Any], ...] = ({},)
        if not options and str(solver).upper() == "CLARABEL":
            retries = ({}, dict(static_regularization_constant=1e-7), dict(max_step_fraction=0.9))
        stalled = 0
        floor = gap_floor(M)
        for iteration in range(1, self.max_iterations + 1):
            cvx = cp.Problem(cp.Minimize(t), base + cuts)
            for extra in retries:
                with warnings.catch_warnings():
                    # an inaccurate relaxation only loses its lower bound; its map is still checked below
                    warnings.simplefilter("ignore", InaccurateSolutionWarning)
                    status, ct, st = solve_cvxpy(cvx, solver=solver, options={**options, **extra})
                compile_time, solver_time = compile_time + ct, solver_time + st
                if status == "optimal":
                    break
            x = np.asarray(v.value[: phi.n_variables] if phi.n_variables else np.zeros(0), dtype=float)
            g = (M @ x + c).reshape(taps, rows, cols)
            if status == "optimal":
                lower = max(lower, float(t.value))  # the working set only grows: the bounds only rise
            norm, freqs, vals = fir_hinf_peaks(g)
            achievable = not E.shape[0] or equality_residual(E, e, x) <= problem.equality_tolerance
            if achievable and norm < upper:
                upper, best = norm, x
            _log.debug("hinf cuts: relaxation %d (%s), %d cuts, lower %.12g, upper %.12g", iteration, status,
                       len(cuts), lower, upper)
            if upper - lower <= self.tol * max(floor, lower):
                break
            if iteration == 1:
                # the first relaxation (the Frobenius bound alone) is the minimum-energy map: sample it
                # uniformly, then follow the peaks of each new map
                freqs = np.concatenate([freqs, np.linspace(0.0, np.pi, 2 * taps)])
                vals = np.concatenate([vals, np.full(2 * taps, np.inf)])
            new = freqs[vals > float(t.value)]
            if iteration > 1:
                new = new[: self.max_new]
            # a relaxation that adds no cut and certifies nothing new would be solved again unchanged
            stalled = stalled + 1 if new.size == 0 and status != "optimal" else 0
            if stalled >= 2:
                raise PathDeclined(f"the cutting planes stalled: the solver returns {status} relaxations that "
                                   f"add no cut (lower {lower:.10g}, upper {upper:.10g} after {iteration} "
                                   "relaxations)")
            cuts.extend(cut(g, float(w)) for w in new)
            if self.time_limit is not None and time.perf_counter() - started > self.time_limit:
                raise PathDeclined(f"the cutting planes did not close the gap within {self.time_limit:g} s "
                                   f"(lower {lower:.10g}, upper {upper:.10g} after {iteration} relaxations)")
        else:
            raise PathDeclined(f"the cutting planes did not close the gap in {self.max_iterations} relaxations "
                               f"(lower {lower:.10g}, upper {upper:.10g})")
        x = best
        phi.set_value(x)
        info: dict[str, Any] = {"n_variables": phi.n_variables, "compile_time": compile_time,
                                "solver_time": solver_time}
        for mod in problem.modules:
            info.update(mod.report(phi))
        info.update({"hinf_lower_bound": lower, "hinf_upper_bound": upper, "hinf_gap": upper - lower,
                     "hinf_iterations": iteration, "hinf_working_set": len(cuts), "hinf_tolerance": self.tol})
        return Solution(maps=problem.algorithm.read_maps(phi), value=alpha * upper, solver=f"{solver}-hinf-cuts",
                        solve_time=time.perf_counter() - started, built_at=started, info=info,
                        variables=phi)
