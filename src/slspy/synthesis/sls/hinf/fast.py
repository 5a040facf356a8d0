r"""H-infinity synthesis on the reduced bounded-real LMI with an exact duality certificate.

The path :class:`HInfCertifiedPath` (``"scs-hinf-certified"``) solves a
single :class:`~slspy.sls.HInf` objective in three steps.

1. **Eliminate the equalities.** The achievability (and any other linear)
   equations ``E v = e`` are replaced by ``v = v_0 + N y`` with ``N`` a null-space
   basis built block by block: the equations split into independent groups
   of variables (in state feedback one group per column of the maps, as the
   equations are column-separable), and each group gets a dense SVD of its own
   small block. The closed-loop map becomes ``vec(G) = J y + g_0``.
2. **Solve the bounded-real LMI** of :func:`~slspy.synthesis.sls.norms.fir_hinf_epigraph`
   in ``y`` with SCS (called directly, no cvxpy canonicalization), at a
   moderate tolerance first.
3. **Certify.** The upper bound is the exact norm of the returned map
   (:func:`~slspy.synthesis.sls.hinf.peaks.fir_hinf_peaks`). The lower bound
   comes from the dual: for every real symmetric positive semidefinite block
   Toeplitz matrix :math:`R = [R_{b-a}]_{a,b=0}^{T}` (``s x s`` blocks; a moment
   sequence of a matrix measure on the circle, by the matrix Caratheodory-Toeplitz
   theorem),

   .. math:: \|G\|_\infty^2 \;\ge\; \frac{\operatorname{tr}(\mathcal G R \mathcal G^\top)}{\operatorname{tr} R_0},
             \qquad \mathcal G = [G_0\ G_1 \cdots G_T],

   so :math:`\min_y \operatorname{tr}(\mathcal G_y R \mathcal G_y^\top) / \operatorname{tr} R_0`
   (a least-squares problem in ``y``, one dense Cholesky factorization) bounds the
   optimum from below. ``R`` is SCS's dual of the LMI's leading block, averaged
   along its block diagonals and shifted to be positive semidefinite, so the bound
   is valid whatever SCS's accuracy. When ``upper - lower <= tol * max(floor, lower)``
   the answer is returned; otherwise SCS runs again (warm-started) with a 100 times
   tighter tolerance, up to ``max_rounds`` times, and then the path declines
   (:class:`~slspy.synthesis.core.paths.PathDeclined`) so that the plain LMI runs.

The returned value is the exact norm of the returned map, and the certificate
says it is within ``tol`` of the optimum: ``result.info`` carries
``hinf_lower_bound``, ``hinf_upper_bound``, ``hinf_gap``, ``hinf_rounds``
and ``scs_iterations``.

Cost: SCS's iterations each take one eigendecomposition of the
``((T+1) s + r)``-square LMI (``s = min(rows, cols)``, ``r = max(rows, cols)``)
and one solve with a sparse factorization; the Gram variable of the LMI has
``T s (T s + 1) / 2`` entries whatever the elimination does, and SCS needs
thousands of iterations for the certificate to close. ``method="auto"`` ranks
this path below the plain LMI only for LMIs up to
``HInf.max_interior_point_lmi`` (where that path runs Clarabel and this one
was measured faster); above it, SCS on the unreduced LMI was faster. See
``benchmarks/hinf.py``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from slspy._validation import as_count
from slspy.exceptions import InvalidValueError
from slspy.synthesis.core.paths import Cost, PathDeclined, Solution, SolvePath
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.sls.hinf.lmi import ReducedLMI
from slspy.synthesis.sls.hinf.reduction import HInfReduction, gap_floor, hinf_term, map_size

__all__ = ["HInfCertifiedPath"]


class HInfCertifiedPath(SolvePath):
    r"""A single :class:`~slspy.sls.HInf` objective: the reduced LMI on SCS plus an exact duality certificate.

    See the module docstring for the method.

    Parameters
    ----------
    tol : float, default 1e-7
        Stop when ``upper - lower <= tol * max(floor, lower)`` (upper: exact norm of
        the returned map; lower: the Toeplitz dual bound).
    eps : float, default 1e-7
        SCS's ``eps_abs = eps_rel`` in the first round; each further round divides it by 100.
    max_rounds : int, default 3
        SCS solves before the path declines (the plain LMI then runs).
    max_iters : int, default 100000
        SCS's iteration limit per round.

    Accepts state and output feedback under the same conditions as
    :class:`~slspy.synthesis.sls.hinf.cutting.HInfCuttingPlanePath` (one HInf
    objective, possibly weighted, constraints that are supports or linear equalities).
    """

    name = "scs-hinf-certified"
    family = "cvxpy"
    #: see :meth:`ranking`: before the plain LMI up to ``HInf.max_interior_point_lmi``, after it above
    rank = -10

    #: ``seconds = a * L ** b`` with ``L = (T+1) s + r`` the LMI size (benchmarks/hinf.py, 2 shared cores)
    model = (2e-6, 3.0)

    def __init__(self, *, tol: float = 1e-7, eps: float = 1e-7, max_rounds: int = 3,
                 max_iters: int = 100_000) -> None:
        for name, value in (("tol", tol), ("eps", eps)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < 1:
                raise InvalidValueError(f"{name} must be a number in (0, 1); got {value!r}.")
        self.tol, self.eps = float(tol), float(eps)
        self.max_rounds = as_count(max_rounds, "max_rounds", minimum=1)
        self.max_iters = as_count(max_iters, "max_iters", minimum=1)

    def accepts(self, problem: SynthesisProblem) -> str | None:
        term = hinf_term(problem)
        if isinstance(term, str):
            return term
        if problem.solver is not None and problem.solver.upper() != "SCS":
            return f"solver={problem.solver!r} was requested; this path runs SCS"
        if problem.solver_options:
            return ("solver_options were given; this path sets SCS's tolerances itself (pass "
                    "HInfCertifiedPath(eps=..., max_iters=...) as method= instead)")
        return None

    def _lmi_size(self, problem: SynthesisProblem) -> int:
        module, _ = hinf_term(problem)  # type: ignore[misc]
        rows, cols = map_size(module, problem.system)
        return problem.horizon * min(rows, cols) + rows + cols

    def ranking(self, problem: SynthesisProblem) -> float:
        """Before the plain ``"cvxpy"`` LMI up to ``HInf.max_interior_point_lmi`` rows of the LMI, after it above.

        The plain path solves the same LMI unreduced: on Clarabel up to that size, where this path was measured
        faster (benchmarks/hinf.py), and on SCS at 1e-9 above it, where SCS converged in fewer iterations on the
        unreduced LMI than here. (The plain path's fitted model counts only the map variables, not the LMI's Gram
        matrix, so the estimates alone cannot order the two.)
        """
        limit = getattr(hinf_term(problem)[0], "max_interior_point_lmi", 100)
        return self.rank if self._lmi_size(problem) <= limit else -self.rank

    def estimate(self, problem: SynthesisProblem) -> Cost:
        size = float(self._lmi_size(problem))
        a, b = self.model
        n = float(max(problem.n_variables_estimate, 1))
        gram = size * size / 2.0
        seconds = 0.05 + a * size**b
        return Cost(seconds=seconds, memory=problem.algorithm.mask_bytes(problem) + 400.0 * (gram + n)
                    + 16.0 * size * size)

    def solve(self, problem: SynthesisProblem) -> Solution:
        import scs

        reduction = HInfReduction()
        started = time.perf_counter()
        phi = problem.variables
        n = phi.n_variables
        red = reduction.apply(problem)
        J, g0, shape = red.J, red.g0, red.shape
        lmi = ReducedLMI(J, g0, shape)
        reduced = time.perf_counter()
        data = {"A": lmi.A, "b": lmi.b, "c": lmi.c}
        cone = {"s": [lmi.D]}
        eps = self.eps
        warm: dict[str, np.ndarray] | None = None
        lower, upper, best = 0.0, np.inf, None
        floor = gap_floor(J)
        iterations = 0
        solver_time = 0.0
        rounds = 0
        for _ in range(self.max_rounds):
            rounds += 1
            solver = scs.SCS(data, cone, eps_abs=eps, eps_rel=eps, max_iters=self.max_iters, verbose=False)
            out = solver.solve(warm_start=warm is not None, **(warm or {}))
            info = out["info"]
            iterations += int(info["iter"])
            solver_time += float(info["solve_time"] + info["setup_time"]) / 1000.0
            if not np.all(np.isfinite(out["x"])) or not np.all(np.isfinite(out["y"])):
                raise PathDeclined(f"SCS returned non-finite values (status {info['status']!r})")
            warm = {"x": out["x"], "y": out["y"], "s": out["s"]}
            y = out["x"][1:1 + lmi.p]
            norm = reduction.upper(red, y)
            if norm < upper:
                upper, best = norm, y
            bound = reduction.bound(red, lmi.dual_lags(out["y"]))
            lower = max(lower, bound)
            if upper - lower <= self.tol * max(floor, lower):
                break
            eps /= 100.0
        else:
            raise PathDeclined(f"the certificate did not close after {self.max_rounds} SCS rounds "
                               f"(lower {lower:.10g}, upper {upper:.10g})")
        reduction.invert(problem, red, best)
        info_out: dict[str, Any] = {"n_variables": n, "n_reduced": int(red.N.shape[1]), "lmi_size": lmi.D,
                                    "reduce_time": reduced - started, "solver_time": solver_time}
        for mod in problem.modules:
            info_out.update(mod.report(phi))
        info_out.update({"hinf_lower_bound": lower, "hinf_upper_bound": upper, "hinf_gap": upper - lower,
                         "hinf_rounds": rounds, "scs_iterations": iterations, "hinf_tolerance": self.tol})
        return Solution(maps=problem.algorithm.read_maps(phi), value=red.alpha * upper, solver="SCS-hinf-certified",
                        solve_time=time.perf_counter() - started, built_at=started, info=info_out, variables=phi)
