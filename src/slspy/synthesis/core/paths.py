"""Solve paths: how a synthesis problem is solved, as objects with a contract.

A solve path is to a synthesis problem what a cvxpy ``Reduction`` is to a
cvxpy problem (``accepts`` / ``apply`` / ``invert``): it says whether it
applies and why not, what it will cost, and solves. The algorithm
(:class:`~slspy.synthesis.core.algorithm.ModularAlgorithm`) owns the choice:

1. every registered path is asked :meth:`SolvePath.accepts` (``None`` or the
   reason it does not apply);
2. each accepting path :meth:`SolvePath.estimate` s its cost (seconds and
   bytes, from the problem's sizes, before anything large is allocated); a
   path that would not fit the machine's memory is refused;
3. ``method="auto"`` runs the cheapest; a path that, having tried, cannot
   certify its answer raises :class:`PathDeclined`, and the next-cheapest runs.

``result.info["path"]`` names the path that ran, ``info["rejected"]`` every
refused one with its reason, ``info["estimates"]`` the estimated seconds.

Adding a solver is one more class: subclass :class:`SolvePath`, implement the
three methods, and register it with ``SLS.register_path(MyPath())`` (or pass
``method=MyPath()`` for one algorithm). Paths hold configuration only: all
per-solve state lives in the :class:`~slspy.synthesis.core.problem.SynthesisProblem`.
"""

from __future__ import annotations

import time
import warnings
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import scipy.sparse as sp

from slspy._lazy import lazy_module
from slspy._validation import available_memory, format_bytes
from slspy.exceptions import InaccurateSolutionWarning, InfeasibleError, ResourceLimitError, SolverError
from slspy.synthesis.core.cvxpy_backend import DEFAULT_SOLVER, solve_cvxpy
from slspy.synthesis.core.equations import equality_residual, equation_column_scaling, stack_equalities
from slspy.synthesis.core.kkt import equations_consistent, solve_equality_qp
from slspy.synthesis.core.modules import Constraint
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.core.quadratic import largest_curvature

spla = lazy_module("scipy.sparse.linalg")

__all__ = ["Cost", "Solution", "PathDeclined", "Refusal", "SolvePath", "SolvePlan", "CvxpyPath", "KKTPath",
           "not_quadratic_reason"]


class Refusal(str):
    """A reason (a ``str``, what ``accepts`` returns and ``plan()`` prints) with a structured ``kind``.

    Code that acts on why something was refused reads ``kind``, never the wording of the text
    (``getattr(reason, "kind", None)`` is ``None`` for a plain string).

    Examples
    --------
    >>> reason = Refusal("B1 B1' is not diagonal", kind="coupled-columns")
    >>> reason.kind, reason == "B1 B1' is not diagonal"
    ('coupled-columns', True)
    """

    kind: str

    def __new__(cls, text: str, *, kind: str) -> Refusal:
        out = super().__new__(cls, text)
        out.kind = str(kind)
        return out

    def __reduce__(self) -> tuple[Any, ...]:
        return (_refusal, (str(self), self.kind))


def _refusal(text: str, kind: str) -> Refusal:
    return Refusal(text, kind=kind)


@dataclass(frozen=True)
class Cost:
    """A path's estimate: ``seconds`` on this kind of machine and peak ``memory`` in bytes."""

    seconds: float
    memory: float


@dataclass
class Solution:
    """What a path returns.

    ``maps`` are the closed-loop maps by name; ``value`` the objective;
    ``solver`` the name reported as ``SynthesisResult.solver``; ``solve_time``
    the seconds of the solve proper and ``built_at`` the ``perf_counter`` at
    which it started (the build time is measured from the start of the
    solve); ``variables``, when the path solved on the problem's variables,
    lets the modules report on the solution.
    """

    maps: dict[str, Any]
    value: float
    solver: str
    solve_time: float
    built_at: float
    status: str = "optimal"
    info: dict[str, Any] = field(default_factory=dict)
    variables: Any = None


class PathDeclined(Exception):  # noqa: N818 (a signal between paths and the selection, not an error)
    """Raised by :meth:`SolvePath.solve` when the path, having tried, cannot certify an answer.

    The selection then runs the next-cheapest accepting path and records the
    reason in ``result.info["rejected"]``. ``failed_answer=True`` says that the
    path had an answer (or a solver stopped on one) that failed its checks:
    when no path answers, the solve raises :class:`~slspy.SolverError` rather
    than :class:`~slspy.NotSupportedError`.
    """

    def __init__(self, *args: object, failed_answer: bool = False) -> None:
        super().__init__(*args)
        self.failed_answer = failed_answer


class SolvePath(ABC):
    """Base of the solve paths (see the module docstring).

    Class attributes a subclass sets: ``name`` (unique, what ``method=`` takes),
    ``family`` (``"direct"``: slspy's own linear algebra; ``"cvxpy"``: a conic
    solver through cvxpy; ``method="direct"``/``"cvxpy"`` select a family) and
    ``decomposed`` (solves column by column; ``decomposition=False`` excludes
    it, ``True`` requires it) and ``uses_executor`` (runs its subproblems on
    the algorithm's executor).

    ``method="auto"`` tries the accepting paths in the order of :meth:`ranking`
    (the class attribute ``rank`` unless a path overrides it for a problem),
    then of their estimated seconds: the rank is a declared preference (an
    exact specialized path before the generic one whatever the estimates
    say), the estimate is the path's own prediction of its cost and is never
    derived from another path's.
    """

    name: ClassVar[str] = "path"
    family: ClassVar[str] = "direct"
    decomposed: ClassVar[bool] = False
    #: whether the path runs its subproblems on the algorithm's ``executor`` (and shows its ``progress`` bar);
    #: an executor or progress bar given to an algorithm whose answering path does not is listed in
    #: ``result.info["unused_settings"]``
    uses_executor: ClassVar[bool] = False
    #: the path's tier in ``method="auto"``'s order (lower first; within a tier the estimates decide)
    rank: ClassVar[int] = 0

    def ranking(self, problem: SynthesisProblem) -> float:
        """The tier of this path on ``problem`` (default :attr:`rank`); called only when it accepts."""
        return self.rank

    @abstractmethod
    def accepts(self, problem: SynthesisProblem) -> str | None:
        """``None`` when the path can solve ``problem``, else the reason it cannot (cheap: build nothing large)."""

    @abstractmethod
    def estimate(self, problem: SynthesisProblem) -> Cost:
        """The expected cost of :meth:`solve` (called only when :meth:`accepts` said yes)."""

    @abstractmethod
    def solve(self, problem: SynthesisProblem) -> Solution:
        """Solve; raise slspy's typed errors, or :class:`PathDeclined` to let the next path try."""

    def fit_hint(self, problem: SynthesisProblem, budget: float) -> str | None:
        """What would fit ``budget`` bytes (for example the longest horizon), for a refusal's message; default none."""
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class SolvePlan(tuple):
    """What :meth:`~slspy.synthesis.core.algorithm.ModularAlgorithm.plan` returns: one dict per path, printable.

    A tuple of dicts (iterate, index and filter it as before), each with
    ``path``, ``accepted``, ``reason``, ``seconds``, ``memory``, ``fits``,
    ``in_time`` and ``rank`` (the position in which ``method="auto"`` would try
    an accepting path; ``None`` for the others); its ``repr`` is a table with
    the path ``method="auto"`` would run first marked ``*`` (:attr:`chosen`).

    Examples
    --------
    >>> import slspy
    >>> from slspy.sls import SLS, H2
    >>> plan = (SLS(horizon=10) + H2()).plan(slspy.systems.chain(n=4))
    >>> plan.chosen
    'direct-riccati'
    >>> [row["path"] for row in plan if row["accepted"]][:2]
    ['direct-riccati', 'direct-columns']
    """

    @property
    def chosen(self) -> str | None:
        """The path ``method="auto"`` runs first (the first-ranked accepted one that fits and is in time), or ``None``.

        Rows without a ``rank`` (a plan built by hand) are ordered by their estimated seconds.
        """
        runnable = [row for row in self if row["accepted"] and row["fits"] and row["in_time"]]
        if not runnable:
            return None
        return min(runnable, key=lambda row: (row.get("rank") is None, row.get("rank") or 0, row["seconds"]))["path"]

    def __repr__(self) -> str:
        chosen = self.chosen
        header = ("path", "est. time", "memory", "runs?")
        lines = []
        for row in self:
            if row["accepted"]:
                seconds = f"{row['seconds']:.3g} s"
                memory = format_bytes(row["memory"])
                status = ("first" if row["path"] == chosen else "fallback") if row["fits"] and row["in_time"] else (
                    "no: out of memory" if not row["fits"] else "no: over time_limit")
            else:
                seconds = memory = "-"
                status = f"no: {row['reason']}"
            mark = "*" if row["path"] == chosen else " "
            lines.append((f"{mark} {row['path']}", seconds, memory, status))
        widths = [max(len(header[k]), *(len(line[k]) for line in lines)) if lines else len(header[k])
                  for k in range(3)]

        def fmt(cells: tuple[str, ...]) -> str:
            return "  ".join(c.ljust(w) for c, w in zip(cells[:3], widths)) + "  " + cells[3]

        body = [fmt(("  " + header[0], *header[1:])), *(fmt(line) for line in lines)]
        return "SolvePlan (estimates; * = what method='auto' runs first)\n" + "\n".join(body)

    __str__ = __repr__


def not_quadratic_reason(problem: SynthesisProblem) -> str | None:
    """Why the direct paths cannot solve ``problem`` (a module that is not quadratic / not an equality)."""
    for module in problem.modules:
        if isinstance(module, Constraint):
            if not module.linear_equality:
                return f"constraint {module!r} is not a linear equality (it adds cvxpy constraints)"
            if not module.quadratic:
                return f"constraint {module!r} adds a non-quadratic term to the objective"
        elif not module.quadratic:
            return f"objective {module!r} is not quadratic (it has no compose_quadratic)"
    return None


def _fitted(path: Any, problem: SynthesisProblem) -> tuple[float, str, float]:
    """``(N, cost profile, seconds)`` from a path's fitted ``models`` and ``localized_model`` (``N`` variables)."""
    n = float(max(problem.n_variables_estimate, 1))
    profile = problem.algorithm.cost_profile(problem)
    overhead, a, b = path.models.get(profile, path.models["state-feedback"])
    seconds = overhead + a * n**b
    if problem.algorithm.is_localized(problem):
        seconds = max(seconds, path.localized_model[0] * n ** path.localized_model[1])
    return n, profile, seconds


def _report(problem: SynthesisProblem, phi: Any) -> dict[str, Any]:
    info: dict[str, Any] = {}
    for module in problem.modules:
        info.update(module.report(phi))
    return info


class CvxpyPath(SolvePath):
    """Any problem, through cvxpy and a conic solver (Clarabel unless ``solver=`` names another).

    The objective is composed with every module's ``compose``, the
    constraints are the equalities (stacked into one sparse equation) plus
    each module's own cvxpy constraints. The solver sees balanced data: the
    variables scaled by the equilibration of the equations (from the
    variables' sizes in the plant's units,
    :meth:`~slspy.synthesis.core.variables.FIRVariables.unit_scale`), and then
    the objective normalized (:func:`_objective_normalization`). An
    ``optimal`` answer whose equations miss by more than
    ``equality_tolerance`` (row-wise relative) warns and is marked
    ``optimal_inaccurate``.
    """

    name = "cvxpy"
    family = "cvxpy"
    #: the generic path: tier 0, ordered against the others of its tier by the estimates
    rank = 0

    #: ``seconds = overhead + a * N ** b`` (``N`` variables) per cost profile of the algorithm
    #: (:meth:`~slspy.synthesis.core.algorithm.ModularAlgorithm.cost_profile`), fitted to
    #: benchmarks/paths.py on a 2-core machine; and bytes per variable
    models: ClassVar[dict[str, tuple[float, float, float]]] = {
        "state-feedback": (0.02, 1.65e-5, 1.0),
        "output-feedback": (0.02, 5.3e-8, 1.8),
        "dense": (0.05, 1.7e-6, 2.0),
    }
    #: localized (support-restricted) centralized problems grow faster: ``a * N ** b``, a lower bound on the time
    localized_model = (9e-12, 2.43)
    bytes_per_variable = 3000.0
    #: peak bytes of a localized output-feedback problem, ``a * N ** b``: the conic solver's ``L D L'`` (QDLDL, AMD
    #: ordering) fills far less than SuperLU's KKT model there. Fitted to the phase-sensed power grids of 10, 20 and
    #: 100 buses (N = 11258, 29656, 189516: 0.21, 0.62 and 4.9 GB peak resident, Clarabel, 2 cores), with a margin
    #: of 1.3; the SuperLU model said 0.67, 4.8 and 218 GiB
    localized_output_feedback_memory = (8200.0, 1.12)

    def accepts(self, problem: SynthesisProblem) -> str | None:
        return None

    def estimate(self, problem: SynthesisProblem) -> Cost:
        n, profile, seconds = _fitted(self, problem)
        memory = self.bytes_per_variable * n + (16.0 * n * n if profile == "dense" else 0.0)
        if profile == "output-feedback" and problem.algorithm.is_localized(problem):
            a, b = self.localized_output_feedback_memory
            memory = max(memory, a * n**b)
        elif profile == "output-feedback":
            # the conic solver factors a KKT system with the same coupling (and fill) as the direct one
            shape = problem.algorithm.kkt_structure(problem)
            memory += KKTPath.fill_bytes(n, profile, horizon=problem.horizon, rows=n * (1.0 + shape["rows"]),
                                         blocks=shape["blocks"], density=shape["density"])
        for module in problem.modules:  # cones a module adds beyond the map variables (an LMI's Gram matrix)
            extra = getattr(module, "conic_cost", None)
            if callable(extra):
                more_seconds, more_memory = extra(problem)
                seconds, memory = seconds + more_seconds, memory + more_memory
        return Cost(seconds, problem.algorithm.mask_bytes(problem) + memory)

    def solve(self, problem: SynthesisProblem) -> Solution:
        import cvxpy as cp

        phi = problem.variables
        equalities = problem.all_equalities
        structural = problem.structural_equalities
        scale = None
        if equalities:  # stacked once (memoized), for the balancing and for the constraint below
            scale = equation_column_scaling(problem.stacked_equalities()[0], start=phi.unit_scale())
        elif structural:
            scale = equation_column_scaling(stack_equalities(structural, phi.n_variables)[0], start=phi.unit_scale())
        phi.scale_variables(scale)
        if equalities is None and structural:
            # constraints that add their own cvxpy constraints: the structural equations still hold
            phi.add_constraints([phi.expression(E) == e for E, e in structural])
        objective: Any = 0
        for module in problem.modules:
            objective = module.compose(phi, objective)
        cons = []
        for module in problem.constraints:
            if equalities is None or type(module).constraints is not Constraint.constraints:
                cons.extend(module.constraints(phi))
        n = phi.n_variables
        E = e = None
        if equalities:
            E, e = problem.stacked_equalities()
            if E.shape[0]:
                cons = [phi.expression(E) == e, *cons]
        cons.extend(phi.auxiliary_constraints)
        sigma = _objective_normalization(problem, scale, objective)
        cvx = cp.Problem(cp.Minimize(objective if sigma == 1.0 else sigma * objective), cons)
        built_at = time.perf_counter()
        solver, options = problem.solver, problem.solver_options
        if solver is None:
            for module in problem.modules:
                preference = module.preferred_solver(phi)
                if preference is not None:
                    solver, preferred = preference
                    options = {**preferred, **options}
                    break
        try:
            status, compile_time, solver_time = solve_cvxpy(cvx, solver=solver, options=options,
                                                            warn_inaccurate=False)
        except SolverError as exc:
            # the solver failed or stopped without an answer (an iteration limit, numerical trouble on a nearly
            # infeasible problem): let the next path answer, which can prove infeasibility
            raise PathDeclined(str(exc), failed_answer=True) from None
        except InfeasibleError:
            if equalities is not None and E is not None and equations_consistent(E, e, start=phi.unit_scale()):
                raise SolverError(
                    f"{solver or DEFAULT_SOLVER} reported the problem infeasible, but its equations have a "
                    "solution (judged on the balanced equations): the data is too badly scaled for the conic "
                    "solver. Use method='direct', or rescale the plant (for example the units of B2)."
                ) from None
            raise
        value = float(cvx.value) / sigma if cvx.value is not None else 0.0
        v = phi.variable.value[:n] if n else np.zeros(0)
        phi.set_value(v)
        name = solver or DEFAULT_SOLVER
        residual = equality_residual(E, e, v) if E is not None else 0.0
        maps = problem.algorithm.read_maps(phi)
        info = {"n_variables": n, "compile_time": compile_time, "solver_time": solver_time}
        if status != "optimal" or residual > problem.equality_tolerance:
            # A conic solver's "optimal" (or "optimal_inaccurate") within its own tolerances can miss the
            # achievability equations on a nearly infeasible problem, with huge gains and an unstable
            # realized loop: check the answer, decline it when it fails (the next path answers), else warn.
            solution = Solution(maps=maps, value=value, solver=name, solve_time=compile_time + solver_time,
                                built_at=built_at, status="optimal_inaccurate", info=info, variables=phi)
            said = f"status {status!r}"
            defect = problem.algorithm.solution_defect(problem, solution)
            if defect is not None:
                raise PathDeclined(f"{name} returned {said}, but the answer fails its check: {defect}",
                                   failed_answer=True)
            warnings.warn(
                f"{name} returned {said}; the achievability/structure equations hold to a relative residual "
                f"of {residual:.2e} (the answer passed slspy's check of the realized closed loop, but the problem "
                "may be nearly infeasible: try method='direct', tighter solver tolerances, or relaxed "
                "constraints).",
                InaccurateSolutionWarning,
                stacklevel=4,  # solve path -> _solve_checked -> solve -> the caller
            )
            status = "optimal_inaccurate"
        info["equality_residual"] = residual
        info.update(_report(problem, phi))
        return Solution(maps=maps, value=value, solver=name, solve_time=compile_time + solver_time,
                        built_at=built_at, status=status, info=info, variables=phi)


def _objective_normalization(problem: SynthesisProblem, scale: np.ndarray | None, objective: Any) -> float:
    """The factor (a power of two) that makes the objective on balanced variables of size about 1.

    Balancing the variables of a plant with ``B2 = 1e-8 I`` makes the input
    maps' weights ``1e16`` times larger; a conic solver then sees huge
    multipliers and may call the problem infeasible. A positive factor leaves
    the minimizer alone. The size is the largest curvature of a quadratic
    objective on the balanced variables, else the objective's value at the
    least-norm solution of the balanced equations. ``1.0`` when the variables
    are not balanced, the size cannot be read (auxiliary variables) or it is
    already moderate.
    """
    if scale is None:
        return 1.0
    phi = problem.variables
    form = problem.quadratic
    if form is not None:
        top = largest_curvature(form, phi.n_variables, scale)
    elif problem.all_equalities:
        E, e = problem.stacked_equalities()
        Es = sp.csr_array(E @ sp.diags_array(scale))
        y = spla.lsqr(Es, e, atol=1e-10, btol=1e-10, iter_lim=20 * max(Es.shape[0], 1))[0]
        top = phi.objective_size(objective, scale * y)
    else:
        return 1.0
    if top is None or not np.isfinite(top) or top <= 0 or 2.0**-10 <= top <= 2.0**10:
        return 1.0
    return float(np.exp2(-np.round(np.log2(top))))


class KKTPath(SolvePath):
    """Quadratic objectives with linear equalities, by one sparse KKT solve (``"direct-kkt"``).

    See :func:`~slspy.synthesis.core.kkt.solve_equality_qp`: regularized
    sparse LU with iterative refinement, row-wise residual checks, and a
    rank-revealing fallback before infeasibility is declared.

    Memory: the estimate counts the setup (masks, the equations and the
    quadratic form, per variable, denser equations and objectives cost more),
    SuperLU's fill (the non-zeros of ``L`` and ``U``, from :attr:`fill_models`)
    and its work arrays per row of the KKT matrix; see :meth:`memory_bytes`.
    A problem over the budget is refused with the longest horizon that fits,
    and an allocation failure inside the factorization is raised as
    :class:`~slspy.ResourceLimitError` with the same advice.
    """

    name = "direct-kkt"
    family = "direct"
    #: tier 0: against the column paths and cvxpy by the estimates (all fitted to benchmarks/paths.py)
    rank = 0

    #: ``seconds = overhead + a * N ** b`` per cost profile, fitted to benchmarks/paths.py: output feedback
    #: couples rows and columns, and SuperLU's fill grows much faster there
    models: ClassVar[dict[str, tuple[float, float, float]]] = {
        "state-feedback": (2e-3, 6.5e-6, 1.08),
        # an objective that couples the columns (H2 with B1 B1' not diagonal): about 3x the fill
        "state-feedback-coupled": (2e-3, 2.0e-5, 1.08),
        "output-feedback": (2e-3, 1.3e-7, 2.0),
        "dense": (2e-3, 1e-8, 3.0),
    }
    #: localized (support-restricted) problems: SuperLU's fill on the locality pattern, ``a * N ** b``
    localized_model = (4.5e-12, 2.5)
    #: SuperLU's fill per cost profile: ``nnz(L) + nnz(U) = c * N * w ** p * T ** q * max(1, rho / rho0) ** 0.5``
    #: with ``N`` variables, ``T`` the horizon, ``w`` the KKT rows per horizon step and block
    #: (:meth:`~slspy.synthesis.core.algorithm.ModularAlgorithm.kkt_structure`) and ``rho`` the equation entries
    #: per variable (``rho0`` that of the chains measured): ``(c, p, q, rho0)``. Fitted to chains of 4 to 20
    #: states (T = 20..6400; the fill is linear in T in state feedback, slightly faster in output feedback) and
    #: dense random plants of 6 to 20 states: the model is 1.0-1.9 times the real fill
    #: (tests/synthesis/sls/test_diagnostics.py
    #: checks it against SuperLU's); ``"dense"`` (a dense Hessian) counts every pair of rows.
    fill_models: ClassVar[dict[str, tuple[float, float, float, float]]] = {
        "state-feedback": (3.0, 0.67, 0.0, 2.4),
        "state-feedback-coupled": (4.6, 0.67, 0.0, 2.4),
        "output-feedback": (1.05, 1.06, 0.15, 4.8),
    }
    #: measured peak bytes: per L/U non-zero (value, index and SuperLU's growth slack), per KKT row (work
    #: arrays), and the setup ``a + b * rho + c * coupling`` per variable before the factorization
    bytes_per_fill = 16.0
    bytes_per_row = 320.0
    setup_bytes = (155.0, 160.0, 95.0)
    #: a margin on the whole estimate: with it, the estimate was 1.13-1.21 times the measured peak memory on 2-D
    #: grids of 16-36 states (not in the fit) and 1.2-1.9 times on the plants fitted (2 cores, SciPy 1.x SuperLU)
    safety = 1.1

    def accepts(self, problem: SynthesisProblem) -> str | None:
        return not_quadratic_reason(problem)

    def estimate(self, problem: SynthesisProblem) -> Cost:
        _, _, seconds = _fitted(self, problem)
        return Cost(seconds, self.memory_bytes(problem))

    def memory_bytes(self, problem: SynthesisProblem, *, horizon: int | None = None) -> float:
        """Peak bytes of the solve of ``problem`` (at ``horizon`` instead of the problem's, scaling its variables)."""
        T = problem.horizon
        scale = 1.0 if horizon is None else horizon / T
        T = T if horizon is None else horizon
        n = float(max(problem.n_variables_estimate, 1)) * scale
        profile = problem.algorithm.cost_profile(problem)
        shape = problem.algorithm.kkt_structure(problem)
        rows = n * (1.0 + shape["rows"])
        a, b, c = self.setup_bytes
        setup = n * (a + b * shape["density"] + c * shape["coupling"])
        return self.safety * (problem.algorithm.mask_bytes(problem) * scale + setup + self.fill_bytes(
            n, profile, horizon=T, rows=rows, blocks=shape["blocks"], density=shape["density"]))

    @classmethod
    def fill_nonzeros(cls, n: float, profile: str, *, horizon: int = 1, rows: float | None = None,
                      blocks: float = 1.0, density: float | None = None) -> float:
        """``nnz(L) + nnz(U)`` of SuperLU's factorization of a KKT system with ``n`` variables and ``rows`` rows.

        From :attr:`fill_models` (``rows`` defaults to ``2 n``); a profile
        without a model (a dense Hessian) fills every pair of rows.
        """
        rows = 2.0 * n if rows is None else rows
        if profile not in cls.fill_models:
            return rows * rows / 2.0
        c, p, q, rho0 = cls.fill_models[profile]
        width = rows / (max(horizon, 1) * max(blocks, 1.0))
        rho = rho0 if density is None else density
        return c * n * width**p * max(horizon, 1) ** q * max(1.0, rho / rho0) ** 0.5

    @classmethod
    def fill_bytes(cls, n: float, profile: str, *, horizon: int = 1, rows: float | None = None, blocks: float = 1.0,
                   density: float | None = None) -> float:
        """Bytes of the sparse LU (:meth:`fill_nonzeros`) and of SuperLU's work arrays per row."""
        rows = 2.0 * n if rows is None else rows
        fill = cls.fill_nonzeros(n, profile, horizon=horizon, rows=rows, blocks=blocks, density=density)
        return cls.bytes_per_fill * fill + cls.bytes_per_row * rows

    def fitting_horizon(self, problem: SynthesisProblem, budget: float) -> int:
        """The longest horizon whose :meth:`memory_bytes` is within ``budget`` (0 if none)."""
        lo, hi = 0, int(problem.horizon)
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if self.memory_bytes(problem, horizon=mid) <= budget:
                lo = mid
            else:
                hi = mid - 1
        return lo

    def fit_hint(self, problem: SynthesisProblem, budget: float) -> str | None:
        fits = self.fitting_horizon(problem, budget)
        if fits < 1:
            return None
        return f"the longest horizon that fits this path is about {fits}"

    def solve(self, problem: SynthesisProblem) -> Solution:
        form = problem.quadratic
        if form is None:
            raise PathDeclined("a module's compose_quadratic returned None")
        phi = problem.variables
        E, e = problem.stacked_equalities()
        built_at = time.perf_counter()
        try:
            check = getattr(problem.algorithm, "certify_infeasible", None)
            v, value = solve_equality_qp(form, E, e, n=phi.n_variables, start=phi.unit_scale(),
                                         infeasibility_check=None if check is None else (lambda: check(problem)))
        except MemoryError as exc:  # the estimate let it through, but an allocation (SuperLU's) failed
            limit = getattr(problem.algorithm, "memory_limit", None)
            budget = limit if limit is not None else available_memory()
            # the model was short by an unknown factor: advise what it says fits half the budget
            hint = self.fit_hint(problem, min(budget, self.memory_bytes(problem)) / 2.0)
            raise ResourceLimitError(
                f"the direct KKT solve at horizon {problem.horizon} ran out of memory ({exc or 'MemoryError'}; "
                f"estimated {format_bytes(self.memory_bytes(problem))}, {format_bytes(budget)} available). Use "
                "a shorter horizon" + (f" ({hint})" if hint else "") + ", another solve path (method='auto'), "
                "or a locality constraint."
            ) from None
        solve_time = time.perf_counter() - built_at
        phi.set_value(v)
        info = {"n_variables": phi.n_variables}
        info.update(_report(problem, phi))
        return Solution(maps=problem.algorithm.read_maps(phi), value=value, solver=self.name,
                        solve_time=solve_time, built_at=built_at, info=info, variables=phi)
