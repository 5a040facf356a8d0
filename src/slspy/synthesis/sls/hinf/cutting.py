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

from slspy._validation import as_count
from slspy.exceptions import InaccurateSolutionWarning, InvalidValueError
from slspy.synthesis.core.cvxpy_backend import DEFAULT_SOLVER, solve_cvxpy
from slspy.synthesis.core.equations import equality_residual
from slspy.synthesis.core.paths import Cost, PathDeclined, Solution, SolvePath
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks, frequency_response
from slspy.synthesis.sls.hinf.reduction import gap_floor, hinf_term

__all__ = ["HInfCuttingPlanePath"]

_log = logging.getLogger(__name__)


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
    #: tier 0, with the plain LMI: ordered against it by the estimates (it was slower on every measured problem)
    rank = 0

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
        term = hinf_term(problem)
        return term if isinstance(term, str) else None

    def estimate(self, problem: SynthesisProblem) -> Cost:
        n = float(max(problem.n_variables_estimate, 1))
        a, b = self.model
        return Cost(seconds=0.05 + a * n**b, memory=problem.algorithm.mask_bytes(problem) + 4000.0 * n)

    def solve(self, problem: SynthesisProblem) -> Solution:
        import cvxpy as cp

        module, alpha = hinf_term(problem)  # type: ignore[misc]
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
            U, _, Vh = np.linalg.svd(frequency_response(g, np.array([w]))[0])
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
