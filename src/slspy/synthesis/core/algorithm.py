"""The modular synthesis algorithm: a module list, solve paths, and the solve workflow.

:class:`ModularAlgorithm` is what :class:`~slspy.SLS` and :class:`~slspy.IOP`
share: objectives and constraints added with ``+=`` / ``+`` and composed in
order, the solve workflow ``solve(system) -> SynthesisResult``, and the solve
paths it tries (:mod:`slspy.synthesis.core.paths`), chosen by
:mod:`slspy.synthesis.core.selection`. A parametrization subclasses it and
provides its variables and paths through documented hooks.
"""

from __future__ import annotations

import contextlib
import inspect
import numbers
import time
import warnings
from collections.abc import Callable
from typing import Any, ClassVar

import numpy as np

from slspy._validation import as_count, available_memory, check_quiet
from slspy.exceptions import (
    DegenerateProblemWarning,
    InfeasibleError,
    InvalidTypeError,
    InvalidValueError,
    NotSupportedError,
    SolverError,
)
from slspy.synthesis.base import SynthesisAlgorithm
from slspy.synthesis.core import selection
from slspy.synthesis.core.blas import single_threaded
from slspy.synthesis.core.cvxpy_backend import check_solver
from slspy.synthesis.core.modules import Constraint, Objective, Weighted, dense_support
from slspy.synthesis.core.paths import Cost, PathDeclined, Solution, SolvePath, SolvePlan
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.result import SynthesisResult

__all__ = ["ModularAlgorithm"]

_FAMILIES = ("auto", "direct", "cvxpy")


class ModularAlgorithm(SynthesisAlgorithm):
    """Base of the modular synthesis algorithms (SLS, IOP).

    Parameters
    ----------
    horizon : int
        ``T`` >= 1.
    solver : str, optional
        A cvxpy solver for the cvxpy paths (default Clarabel).
    solver_options : dict, optional
        Passed to the cvxpy solver. Both settings are for the cvxpy paths: a
        direct path that ``method="auto"`` picks does not use them, and
        ``result.info["unused_settings"]`` then names them; pass
        ``method="cvxpy"`` to make them apply. Naming a direct path together
        with either is an error.
    method : str or SolvePath, default "auto"
        ``"auto"``: the cheapest path that applies; ``"direct"`` / ``"cvxpy"``:
        the cheapest of that family; a path's name (``"direct-kkt"``, ...) or a
        :class:`~slspy.synthesis.core.paths.SolvePath` instance: that path only.
    memory_limit : float, optional
        Bytes a solve may use (default: the memory available when it starts, read only when a path is
        estimated above :attr:`memory_floor`, 32 MiB: smaller paths are taken to fit).
    time_limit : float or None, default 86400
        Seconds the fastest accepting path may be *estimated* to take; when every
        estimate is longer, :class:`~slspy.ResourceLimitError` is raised before
        anything runs (the estimates are rough: a day is refused only when the
        fastest path is estimated far beyond it). ``None`` runs whatever it takes.

    Hooks for a parametrization (subclass): ``parametrization`` (class
    attribute), :meth:`map_shapes`, :meth:`initial_masks`,
    :meth:`default_modules`, :meth:`build_masks`, :meth:`make_variables`,
    :meth:`count_variables`, :meth:`structural_equalities`, :meth:`read_maps`,
    :meth:`make_controller`, :meth:`postprocess`, and the registered paths.
    """

    #: The parametrization this algorithm's variables belong to (modules must match or be generic).
    parametrization: ClassVar[str] = ""
    #: How a module of another parametrization is described in errors.
    _module_kinds: ClassVar[dict[str, str]] = {
        "sls": "an SLS module (it reads Phi_x, Phi_u, ...); use it with slspy.SLS",
        "iop": "an IOP module (it reads Y); use it with slspy.IOP",
    }
    _paths: ClassVar[tuple[SolvePath, ...]] = ()
    #: plants with at most this many states are post-processed (SLS: the infinite-horizon baseline's Riccati
    #: equation) with one BLAS thread: on such small matrices OpenBLAS's threads cost more than they save, most
    #: on a busy machine (benchmarks/overhead.py), and the work is below its threading thresholds, so the
    #: numbers do not depend on it
    single_thread_states: ClassVar[int] = 256

    def __init__(
        self,
        *,
        horizon: int,
        solver: str | None = None,
        solver_options: dict[str, Any] | None = None,
        method: str | SolvePath = "auto",
        memory_limit: float | None = None,
        time_limit: float | None = 86400.0,
    ) -> None:
        self.horizon = as_count(horizon, "horizon", minimum=1)
        self.solver = check_solver(solver)
        if solver_options is not None and not isinstance(solver_options, dict):
            raise InvalidValueError("solver_options must be a dict.")
        self.solver_options = dict(solver_options or {})
        check_quiet(self.solver_options, "solver_options")
        self.method = self._check_method(method)
        if memory_limit is not None:
            if isinstance(memory_limit, bool) or not isinstance(memory_limit, numbers.Real) or not memory_limit > 0:
                raise InvalidValueError(f"memory_limit must be a positive number of bytes; got {memory_limit!r}.")
            memory_limit = float(memory_limit)
        self.memory_limit = memory_limit
        if time_limit is not None:
            if isinstance(time_limit, bool) or not isinstance(time_limit, numbers.Real) or not time_limit > 0:
                raise InvalidValueError(f"time_limit must be a positive number of seconds or None; got {time_limit!r}.")
            time_limit = float(time_limit)
        self.time_limit = time_limit
        self.modules: list[Objective] = []
        #: Largest accepted row-wise relative residual of the equations on the cvxpy paths.
        self.equality_tolerance = 1e-6

    def _check_method(self, method: Any) -> str | SolvePath:
        """``method`` checked; a direct path (or family) named with ``solver``/``solver_options`` is refused."""
        if not isinstance(method, SolvePath):
            names = [p.name for p in self.solve_paths()]
            if not isinstance(method, str) or (method not in _FAMILIES and method not in names):
                raise InvalidValueError(
                    f"method must be one of {_FAMILIES}, a solve path's name ({names}) or a SolvePath; "
                    f"got {method!r}."
                )
        chosen = method if isinstance(method, SolvePath) else next(
            (p for p in self.solve_paths() if p.name == method), None)
        unused = self.unused_settings(chosen.family if chosen is not None else method)
        if unused:
            label = method if isinstance(method, str) else method.name
            given = f"solver={self.solver!r}" if unused[0] == "solver" else "solver_options"
            raise InvalidValueError(
                f"{given} applies to the cvxpy paths; method={label!r} uses slspy's own solver. Drop one of them."
            )
        return method

    # -- solve paths -------------------------------------------------------------------
    @classmethod
    def solve_paths(cls) -> tuple[SolvePath, ...]:
        """The paths registered for this algorithm class (in order of preference on ties)."""
        return cls._paths

    @classmethod
    def register_path(cls, path: SolvePath, *, replace: bool = False) -> None:
        """Register ``path`` for ``cls`` and its subclasses (``replace`` swaps a path of the same name).

        Registration is configuration: do it at import time, not while other
        threads solve.
        """
        if not isinstance(path, SolvePath):
            raise InvalidValueError(f"register_path needs a SolvePath instance; got {type(path).__name__}.")
        existing = [p for p in cls._paths if p.name == path.name]
        if existing and not replace:
            raise InvalidValueError(f"a path named {path.name!r} is registered already; pass replace=True.")
        cls._paths = (*(p for p in cls._paths if p.name != path.name), path)

    # -- module list ------------------------------------------------------------------
    def add(self, module: Objective) -> ModularAlgorithm:
        """Append a module (in place) and return ``self``."""
        self._refuse_module_class(module)
        if not isinstance(module, Objective):
            raise InvalidValueError(
                f"{type(self).__name__} modules must be objective or constraint modules "
                f"({self._base_names()}); got {type(module).__name__}."
            )
        self.modules.append(module)
        return self

    def _base_names(self) -> str:
        return "Objective or Constraint instances"

    @staticmethod
    def _refuse_module_class(module: object) -> None:
        """A module class where an instance belongs (``SLS(...) + H2``) gets a typed error naming the fix."""
        if isinstance(module, type) and issubclass(module, Objective):
            name = module.__name__
            raise InvalidTypeError(
                f"{name} is a module class, but the algorithm takes module instances: did you mean {name}()? "
                f"(for example SLS(horizon=20) + {name}(...) with its parameters)."
            )

    def __iadd__(self, module: object) -> ModularAlgorithm:
        self._refuse_module_class(module)
        if not isinstance(module, Objective):
            return NotImplemented
        return self.add(module)

    def __add__(self, module: object) -> ModularAlgorithm:
        self._refuse_module_class(module)
        if not isinstance(module, Objective):
            return NotImplemented
        new = self.clone()
        new.modules = [*self.modules, module]
        return new

    def get_params(self) -> dict[str, Any]:
        """The constructor parameters of this instance (as scikit-learn's ``get_params``)."""
        params = {}
        for name, p in inspect.signature(type(self).__init__).parameters.items():
            if name == "self" or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                continue
            if hasattr(self, name):
                params[name] = getattr(self, name)
        return params

    def clone(self) -> ModularAlgorithm:
        """A new algorithm with the same parameters and modules, sharing no mutable option."""
        import copy

        new = copy.copy(self)
        new.solver_options = dict(self.solver_options)
        new.modules = list(self.modules)
        return new

    @property
    def objectives(self) -> list[Objective]:
        return [m for m in self.modules if not isinstance(m, Constraint)]

    @property
    def constraints(self) -> list[Constraint]:
        return [m for m in self.modules if isinstance(m, Constraint)]

    # -- hooks -----------------------------------------------------------------------
    def check_system(self, system: Any) -> None:
        """Reject systems (and module/system combinations) the algorithm cannot handle."""
        super().check_system(system)
        for module in self.modules:
            inner = module.module if isinstance(module, Weighted) else module
            kind = inner.parametrization
            if kind is not None and kind != self.parametrization:
                description = self._module_kinds.get(kind, f"a {kind} module")
                raise NotSupportedError(f"{inner!r} is {description}, not {type(self).__name__}.")

    def map_shapes(self, system: Any) -> dict[str, tuple[int, int]]:
        """``{name: (rows, cols)}`` of the decision maps (override)."""
        raise NotImplementedError

    def map_shapes_of(self, problem: SynthesisProblem) -> dict[str, tuple[int, int, int]]:
        return {name: (self.horizon + 1, r, c) for name, (r, c) in self.map_shapes(problem.system).items()}

    def initial_masks(self, system: Any) -> dict[str, np.ndarray]:
        """Masks before constraints (override)."""
        raise NotImplementedError

    def default_modules(self, system: Any) -> list[Constraint]:
        """Modules added to every problem before the user's (default none)."""
        return []

    def build_masks(self, problem: SynthesisProblem) -> dict[str, np.ndarray]:
        """The dense masks of the decision maps: :meth:`initial_masks` and every constraint's support."""
        masks = self.initial_masks(problem.system)
        for module in problem.constraints:
            extra = dense_support(module, problem.system, self.horizon)
            if extra is not None and not isinstance(extra, dict):
                raise InvalidValueError(f"{module!r}.support must return a dict {{map name: mask}} or None; "
                                        f"got {type(extra).__name__}.")
            for name, mask in (extra or {}).items():
                mask = np.asarray(mask)
                if mask.dtype != bool:
                    raise InvalidValueError(f"{module!r} returned a mask of dtype {mask.dtype} for Phi_{name}; "
                                            "return booleans.")
                if name not in masks:
                    raise InvalidValueError(
                        f"{module!r} constrains Phi_{name}, which this problem does not have "
                        f"(it has {sorted(masks)})."
                    )
                if mask.shape != masks[name].shape:
                    raise InvalidValueError(
                        f"{module!r} returned a mask of shape {mask.shape} for Phi_{name}; "
                        f"expected {masks[name].shape}."
                    )
                masks[name] = masks[name] & mask
        return masks

    def make_variables(self, problem: SynthesisProblem) -> Any:
        """The decision variables on :attr:`problem.masks` (override)."""
        raise NotImplementedError

    def count_variables(self, problem: SynthesisProblem) -> int:
        """How many decision variables the problem will have, without dense masks (default: every entry)."""
        return problem.n_entries

    def cost_profile(self, problem: SynthesisProblem) -> str:
        """Which of the paths' fitted cost models describes ``problem`` (``"state-feedback"``,
        ``"state-feedback-coupled"``, ``"output-feedback"``, ``"dense"``; a path without a model for a
        profile uses its ``"state-feedback"`` one); the default reads ``system.state_feedback``."""
        return "state-feedback" if getattr(problem.system, "state_feedback", True) else "output-feedback"

    def is_localized(self, problem: SynthesisProblem) -> bool:
        """Whether constraints restrict the maps' supports (the paths' cost models differ; default no)."""
        return False

    def mask_bytes(self, problem: SynthesisProblem) -> float:
        """Bytes the dense masks of the centralized paths take (their boolean arrays and index vectors)."""
        return 2.0 * problem.n_entries + 24.0 * problem.n_variables_estimate

    def kkt_structure(self, problem: SynthesisProblem) -> dict[str, float]:
        """The shape of the direct KKT system, for :class:`~slspy.synthesis.core.paths.KKTPath`'s memory model.

        ``blocks``: independent blocks per horizon step (the columns of a
        state-feedback map; 1 when everything couples); ``rows``: equations
        per variable; ``density``: equation entries per variable;
        ``coupling``: objective (Hessian) entries per variable. The default
        (1, 1, the model's reference density, 1) suits a coupled problem
        with sparse equations; a parametrization overrides it (nothing large
        may be built: this runs for every accepting path).
        """
        return {"blocks": 1.0, "rows": 1.0, "density": 2.4, "coupling": 1.0}

    def structural_equalities(self, problem: SynthesisProblem) -> list[Any]:
        """Equalities always part of the problem besides the constraints' (default none)."""
        return []

    def read_maps(self, phi: Any) -> dict[str, np.ndarray]:
        """The solved maps from the variables."""
        return {name: phi.value(name) for name in phi.maps}

    def make_controller(self, system: Any, maps: dict[str, Any]) -> Any:
        """The time-domain controller for the solved maps (override)."""
        raise NotImplementedError

    def postprocess(self, problem: SynthesisProblem, solution: Solution) -> None:
        """Add to ``solution.info`` after the solve (default nothing)."""

    def path_filter(self, path: SolvePath) -> str | None:
        """Why the algorithm's options exclude ``path`` (``None``: allowed)."""
        if isinstance(self.method, SolvePath):
            return None if path is self.method else f"method={self.method.name!r} was requested"
        if self.method in ("direct", "cvxpy"):
            return None if path.family == self.method else f"method={self.method!r} excludes the {path.family} paths"
        if self.method != "auto":
            return None if path.name == self.method else f"method={self.method!r} was requested"
        return None

    def warn_blind_objectives(self, system: Any, reason_of: Callable[[Any, Any], str | None], signals: str) -> None:
        """Warn :class:`~slspy.DegenerateProblemWarning` for each objective ``reason_of(module, system)`` finds
        constant on ``system`` (``signals``: the plant data that would give it something to see)."""
        for module in self.objectives:
            reason = reason_of(module, system)
            if reason is not None:
                warnings.warn(
                    f"{module!r} is identically constant on this system: {reason}. Every achievable controller is "
                    f"then optimal; give the plant disturbances and performance outputs ({signals}), or pass the "
                    "weights to the objective.",
                    DegenerateProblemWarning,
                    stacklevel=4,
                )

    def unused_settings(self, family: str, *, path: SolvePath | None = None) -> list[str]:
        """The settings the user gave that a path of ``family`` does not use (``result.info["unused_settings"]``).

        ``solver=`` and ``solver_options=`` configure the cvxpy paths: they apply when ``method="auto"`` picks
        one, and a direct path (slspy's own linear algebra) that answers instead leaves them unused, which the
        result then records. A direct path named together with them is refused when the algorithm is made.
        A parametrization adds its own settings for the answering ``path`` (SLS: an ``executor`` or
        ``progress`` bar that a path without subproblems does not use).
        """
        if family != "direct":
            return []
        return [name for name, value in (("solver", self.solver), ("solver_options", self.solver_options)) if value]

    # -- the workflow -------------------------------------------------------------------
    def design(self, system: Any) -> Any:
        return self._solve_checked(system).controller

    def solve(self, system: Any) -> SynthesisResult:
        """Build and solve the problem; return the :class:`~slspy.synthesis.result.SynthesisResult`."""
        self.check_system(system)
        return self._solve_checked(system)

    def make_problem(self, system: Any, *, started: float | None = None) -> SynthesisProblem:
        """The :class:`SynthesisProblem` of ``system`` (defaults first, then the user's modules)."""
        modules = [*self.default_modules(system), *self.modules]
        return SynthesisProblem(self, system, modules, started=started)

    def plan(self, system: Any) -> SolvePlan:
        """What ``method="auto"`` would consider for ``system``: one row per path (nothing is solved).

        Each row has ``path``, ``accepted`` (bool), ``reason`` (why not),
        ``seconds`` and ``memory`` (the estimates of accepting paths),
        ``fits`` (whether that memory is available) and ``in_time`` (whether
        ``seconds`` is within ``time_limit``). The rows form a
        :class:`~slspy.synthesis.core.paths.SolvePlan`: a tuple of these dicts
        that prints as a table. A path whose ``accepts`` or ``estimate``
        raises something other than an slspy error is reported as
        :class:`~slspy.SolverError`, as :meth:`solve` does.

        Examples
        --------
        >>> import slspy
        >>> from slspy.sls import SLS, H2, Locality
        >>> plan = (SLS(horizon=10) + H2() + Locality(d=2)).plan(slspy.systems.chain(n=6))
        >>> plan.chosen
        'direct-columns'
        """
        self.check_system(system)
        problem = self.make_problem(system)
        found = selection.verdicts(self, problem, self._candidates())
        return selection.plan_of(problem, found, self._memory_budget(found), self.time_limit)

    #: bytes every path is taken to fit in without reading the free memory (:func:`~slspy._validation.available_memory`
    #: reads five files, a tenth of a small solve's time); above it, or with ``memory_limit``, the budget is checked
    memory_floor: ClassVar[float] = 32.0 * 2**20

    def _memory_budget(self, found: list[selection.Verdict]) -> float:
        """The bytes the paths in ``found`` may use: ``memory_limit``, else the memory available now (read only
        when an accepting path's estimate exceeds :attr:`memory_floor`; below it, the floor)."""
        if self.memory_limit is not None:
            return self.memory_limit
        need = max((v.cost.memory for v in found if v.cost is not None), default=0.0)
        return available_memory() if need > self.memory_floor else self.memory_floor

    def _candidates(self) -> list[SolvePath]:
        if isinstance(self.method, SolvePath):
            return [self.method]
        return list(self.solve_paths())

    def expected_maps(self, system: Any) -> tuple[str, ...]:
        """The names a solution's maps must have (the decision maps by default)."""
        return tuple(self.map_shapes(system))

    #: a path's hook called with its errors reported as the path's (:func:`~slspy.synthesis.core.selection.ask`)
    _ask = staticmethod(selection.ask)

    def _check_solution(self, path: SolvePath, solution: Any, system: Any) -> None:
        if not isinstance(solution, Solution):
            raise InvalidValueError(f"{path!r}.solve must return a Solution; got {type(solution).__name__}.")
        missing = [name for name in self.expected_maps(system) if name not in solution.maps]
        if missing:
            raise InvalidValueError(f"{path!r}.solve returned no map {missing[0]!r}; a solution has "
                                    f"{list(self.expected_maps(system))}.")
        try:
            value = float(solution.value)
        except (TypeError, ValueError):
            value = float("nan")
        if not np.isfinite(value):
            raise InvalidValueError(f"{path!r}.solve returned the objective {solution.value!r}; expected a finite "
                                    "number.")

    def _solve_checked(self, system: Any) -> SynthesisResult:
        t0 = time.perf_counter()
        problem = self.make_problem(system, started=t0)
        found = selection.verdicts(self, problem, self._candidates())
        budget = self._memory_budget(found)
        ranking = selection.rank(problem, found, budget, self.time_limit)
        selection.check_time_limit(ranking, self.time_limit)
        rejected, ranked = ranking.rejected, ranking.ranked
        failed_answers: list[str] = []
        for verdict in ranked:
            path = verdict.path
            try:
                solution = path.solve(problem)
            except PathDeclined as exc:
                rejected[path.name] = f"declined after trying: {exc}"
                if getattr(exc, "failed_answer", False):
                    failed_answers.append(path.name)
                continue
            except InfeasibleError as exc:
                explained = self.explain_infeasible(problem, exc)
                if isinstance(explained, PathDeclined):  # an independent test contradicts the path
                    rejected[path.name] = f"declined after trying: {explained}"
                    continue
                raise explained from None
            self._check_solution(path, solution, system)
            if solution.status != "optimal":  # an inaccurate answer is checked, and declined when it fails
                defect = self.solution_defect(problem, solution)
                if defect is not None:
                    rejected[path.name] = f"declined after trying: it returned {solution.status}, but {defect}"
                    failed_answers.append(path.name)
                    continue
            n = getattr(problem.system, "n_states", np.inf)
            size = n + max(getattr(problem.system, "n_inputs", 0), getattr(problem.system, "n_outputs", 0))
            with single_threaded(size=size) if n <= self.single_thread_states else contextlib.nullcontext():
                self.postprocess(problem, solution)
            info = dict(solution.info)
            info["path"] = path.name
            info["unused_settings"] = self.unused_settings(path.family, path=path)
            info["rejected"] = dict(rejected)
            info["estimates"] = {v.path.name: v.cost.seconds for v in ranked}
            build = solution.built_at - t0
            return self._finish(system, solution.maps, status=solution.status, value=solution.value, build=build,
                                solve_time=solution.solve_time, solver=solution.solver, info=info)
        if failed_answers:  # the paths that ran declined answers that failed their checks: never return those
            reasons = "; ".join(f"{v.path.name}: {rejected[v.path.name]}" for v in ranked)
            raise SolverError(
                f"no solve path could certify an answer ({reasons}). The problem may be (nearly) infeasible: "
                "check it with a direct path (method='direct'), relax the constraints (a larger locality d, "
                "faster comm_speed, a longer horizon), or rescale the plant."
            )
        raise self._no_path_error(rejected, ranking.too_big, budget, ranking.excluded)

    #: an inaccurate answer (a status other than ``"optimal"``) is declined when its equations miss by more than
    #: this (row-wise relative residual, :func:`~slspy.synthesis.core.equations.equality_residual`) or its
    #: objective recomputed from the returned variables differs from the reported one by more than this (relative)
    inaccurate_tolerance: ClassVar[float] = 1e-4

    def solution_defect(self, problem: SynthesisProblem, solution: Solution) -> str | None:
        """Why an inaccurate ``solution`` must not be returned (``None``: it may be, with a warning).

        Called for every solution whose status is not ``"optimal"`` (a conic solver's ``optimal_inaccurate``,
        or an ``optimal`` answer whose equations miss by more than ``equality_tolerance``); a reason makes the
        path decline, so that the next path answers (or, when none does, :class:`~slspy.SolverError`). The
        default checks what the core can: the equations at the returned variables (``inaccurate_tolerance``,
        row-wise relative) and the objective recomputed from them when it is quadratic. A parametrization adds
        the realized closed loop (:meth:`SLS.solution_defect <slspy.synthesis.sls.algorithm.SLS.solution_defect>`).
        """
        from slspy.synthesis.core.equations import equality_residual

        value = float(solution.value)
        if not np.isfinite(value):
            return f"the objective is {value}"
        phi = solution.variables
        if phi is None or not getattr(phi, "n_variables", 0):
            return None
        v = getattr(phi, "solved_vector", None)
        if v is None or not np.all(np.isfinite(v)):
            return "the solver returned no finite values"
        if problem.all_equalities:
            E, e = problem.stacked_equalities()
            residual = equality_residual(E, e, v)
            if residual > self.inaccurate_tolerance:
                return (f"the achievability/structure equations hold only to a relative residual of {residual:.1e} "
                        f"(above {self.inaccurate_tolerance:g}), so the controller would not realize the maps")
        form = problem.quadratic
        if form is not None:
            recomputed = float(form.value(v))
            if abs(recomputed - value) > self.inaccurate_tolerance * max(abs(recomputed), abs(value), 1.0):
                return (f"the objective reported ({value:.6g}) and the one of the returned maps ({recomputed:.6g}) "
                        "differ")
        return None

    def certify_infeasible(self, problem: SynthesisProblem) -> str | None:
        """A cheap structural proof that ``problem``'s equations have no solution (why), or ``None`` (default).

        The direct KKT path asks it before its dense rank-revealing fallback (an SVD of every equation, minutes
        at a few thousand variables), which it then skips when a reason comes back.
        """
        return None

    def explain_infeasible(self, problem: SynthesisProblem, error: InfeasibleError) -> InfeasibleError | PathDeclined:
        """The error to raise when a path proves ``problem`` infeasible (a parametrization says why; default as is).

        Returning a :class:`~slspy.synthesis.core.paths.PathDeclined` instead
        says that an independent test contradicts the path (the problem is
        feasible, the path failed numerically): the next path is tried, and
        the reason is listed among the refused paths.
        """
        return error

    def _no_path_error(self, rejected: dict[str, str], too_big: dict[str, Cost], budget: float,
                       excluded: set[str]) -> Exception:
        """The error when no path could run (:func:`~slspy.synthesis.core.selection.no_path_error`)."""
        return selection.no_path_error(self.method, rejected, too_big, budget, excluded)

    def _finish(self, system, maps, *, status, value, build, solve_time, solver, info) -> SynthesisResult:
        """The :class:`SynthesisResult` of a solved problem, with its time-domain controller."""
        controller = self.make_controller(system, maps)
        if getattr(system, "dt", None) is not None and getattr(controller, "sampling_time", None) is None:
            controller.sampling_time = float(system.dt)  # python-control conversions keep the plant's dt
        return SynthesisResult(
            status=status,
            objective_value=float(value),
            controller=controller,
            maps=maps,
            build_time=build,
            solve_time=solve_time,
            solver=solver,
            info=info,
        )

    def __repr__(self) -> str:
        method = self.method.name if isinstance(self.method, SolvePath) else self.method
        mods = ", ".join(repr(m) for m in self.modules)
        return f"{type(self).__name__}(horizon={self.horizon}, method={method!r}, modules=[{mods}])"
