"""System Level Synthesis as a SynthesisAlgorithm."""

from __future__ import annotations

import copy
import time
import warnings
from typing import Any

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

from slspy._validation import as_count
from slspy.controllers.sls import SLSOutputFeedbackController, SLSStateFeedbackController, SparseFIRMap
from slspy.exceptions import (
    InaccurateSolutionWarning,
    InfeasibleError,
    InvalidValueError,
    NotSupportedError,
    SolverError,
    UnboundedError,
)
from slspy.synthesis.base import SynthesisAlgorithm
from slspy.synthesis.result import SynthesisResult
from slspy.synthesis.sls.columns import plan_columns, solve_columns, solve_shared_columns
from slspy.synthesis.sls.columns import require as require_columns
from slspy.synthesis.sls.constraints import (
    Achievability,
    OutputFeedbackAchievability,
    StateFeedbackAchievability,
)
from slspy.synthesis.sls.direct import solve_equality_qp
from slspy.synthesis.sls.executors import make_executor, single_threaded
from slspy.synthesis.sls.maps import SLSVariables
from slspy.synthesis.sls.modules import QuadraticForm, SLSConstraint, SLSObjective, Weighted
from slspy.systems.lti import LTISystem

__all__ = ["SLS", "solve_cvxpy"]

_METHODS = ("auto", "cvxpy", "direct")


def equality_residual(E, e: np.ndarray, v: np.ndarray) -> float:
    """Residual of ``E v = e``: ``max_i |E v - e|_i`` over the size of the largest term (at least 1).

    The size is ``max(1, max_i (sum_j |E_ij v_j| + |e_i|))``: relative for
    large problems, absolute when every term is small (the achievability
    equations' natural unit is the identity on their right-hand side), and
    comparable to a solver's feasibility tolerance.
    """
    if E.shape[0] == 0:
        return 0.0
    r = np.abs(E @ v - e)
    scale = max(1.0, float((abs(E) @ np.abs(v) + np.abs(e)).max(initial=0.0)))
    return float(r.max(initial=0.0) / scale)


def solve_cvxpy(problem: cp.Problem, *, solver: str | None, options: dict[str, Any]) -> tuple[str, float, float]:
    """Solve ``problem`` and map cvxpy's status to slspy's errors.

    Returns ``(status, compile_time, solve_time)``: cvxpy's canonicalization
    time and the solver's own time, measured separately.
    """
    kwargs = dict(options)
    if solver is None:
        solver = cp.CLARABEL
    try:
        with warnings.catch_warnings():
            # cvxpy's own "may be inaccurate" warning is replaced by ours below.
            warnings.filterwarnings("ignore", message="Solution may be inaccurate", category=UserWarning)
            start = time.perf_counter()
            # get_problem_data / solve_via_data / unpack_results is cvxpy's documented
            # split of Problem.solve: it lets us time canonicalization and the solver apart.
            data, chain, inverse_data = problem.get_problem_data(solver, solver_opts=kwargs)
            mid = time.perf_counter()
            raw = chain.solve_via_data(problem, data, solver_opts=kwargs)
            problem.unpack_results(raw, chain, inverse_data)
            end = time.perf_counter()
    except cp.error.DCPError as exc:
        raise InvalidValueError(
            f"the composed objective or a constraint is not convex under cvxpy's DCP rules ({exc}); "
            "a Custom module must return a convex expression."
        ) from None
    except cp.error.SolverError as exc:
        raise SolverError(f"solver {solver} failed: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise InvalidValueError(f"bad solver or solver options for {solver}: {exc}") from None
    compile_time, elapsed = mid - start, end - mid
    status = problem.status
    if status == cp.OPTIMAL:
        return "optimal", compile_time, float(elapsed)
    if status == cp.OPTIMAL_INACCURATE:
        warnings.warn(
            f"{solver} returned an inaccurate solution (optimal_inaccurate); check the result or tighten "
            "the solver tolerances.",
            InaccurateSolutionWarning,
            stacklevel=3,
        )
        return "optimal_inaccurate", compile_time, float(elapsed)
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        raise InfeasibleError(
            f"the synthesis problem is infeasible ({status} from {solver}): relax the constraints "
            "(larger locality d, faster comm_speed, smaller act_delay, longer horizon)."
        )
    if status in (cp.UNBOUNDED, cp.UNBOUNDED_INACCURATE):
        raise UnboundedError(f"the synthesis problem is unbounded ({status} from {solver}).")
    raise SolverError(
        f"{solver} stopped with status {status!r} (for example an iteration or time limit); the result "
        "is not optimal. Raise the solver's limits or try another solver."
    )


class SLS(SynthesisAlgorithm):
    r"""System Level Synthesis with FIR closed-loop maps of horizon ``T``.

    Modules (objectives and constraints) are added with ``+=`` or ``+``; the
    objective is composed in the order they were added,
    ``g = g_k(Phi, ... g_2(Phi, g_1(Phi, 0)))``. The achievability constraints
    of the system's kind (state or output feedback, from
    ``system.state_feedback``) are added automatically unless an
    :class:`~slspy.synthesis.sls.constraints.Achievability` module is present.

    Parameters
    ----------
    horizon : int
        ``T`` >= 1: maps have coefficients ``tau = 0..T`` and vanish beyond.
    solver : str, optional
        Any installed cvxpy solver (default Clarabel).
    solver_options : dict, optional
        Passed to ``cvxpy.Problem.solve``.
    method : {"auto", "cvxpy", "direct"}
        ``"direct"`` solves quadratic, equality-constrained problems through a
        sparse KKT system; ``"auto"`` uses it when every module supports it.
    decomposition : {"auto", True, False}
        Solve one small problem per column of ``Phi`` on its locality footprint
        (see :mod:`slspy.synthesis.sls.columns`). ``"auto"`` does so when the
        problem is column-separable: state feedback; objectives made of H2
        terms with diagonal ``B1 B1'`` and element-wise l1 terms
        (:class:`~slspy.synthesis.sls.norms.ElementwiseL1`), weighted or
        scaled; only achievability/:class:`Locality`/:class:`SupportMask`
        constraints. Quadratic problems are solved by banded KKT solves
        (``"direct-columns"``), problems with l1 terms by one small conic
        problem per distinct column (``"<SOLVER>-columns"``). Without locality
        or support constraints all columns share one KKT matrix and a single
        Riccati recursion solves them (``"direct-riccati"``); with l1 terms and
        no locality the problem is solved centrally. ``True`` forces it
        (:class:`~slspy.NotSupportedError` when it does not apply), ``False``
        always solves centrally. Both give the same answer.
        Large networks get sparse maps
        (:class:`~slspy.controllers.sls.SparseFIRMap`) in the result.
    executor : {"serial", "processes"}, dask.distributed.Client or address, optional
        Where the column subproblems run (see :mod:`slspy.synthesis.sls.executors`);
        the result does not depend on it.
    progress : bool, default False
        Show a tqdm progress bar over the column subproblems.

    Hooks for subclasses: :meth:`initial_masks`, :meth:`default_modules`,
    :meth:`make_controller`.
    """

    def __init__(
        self,
        *,
        horizon: int,
        solver: str | None = None,
        solver_options: dict[str, Any] | None = None,
        method: str = "auto",
        decomposition: str | bool = "auto",
        executor: Any = "serial",
        progress: bool = False,
    ) -> None:
        self.horizon = as_count(horizon, "horizon", minimum=1)
        if decomposition not in ("auto", True, False) or isinstance(decomposition, (int, float)) and not isinstance(
            decomposition, bool
        ):
            raise InvalidValueError(f"decomposition must be 'auto', True or False; got {decomposition!r}.")
        self.decomposition = decomposition
        self.executor = make_executor(executor)
        self.progress = bool(progress)
        if solver is not None and solver not in cp.installed_solvers():
            raise InvalidValueError(f"solver {solver!r} is not installed; installed: {cp.installed_solvers()}.")
        self.solver = solver
        if solver_options is not None and not isinstance(solver_options, dict):
            raise InvalidValueError("solver_options must be a dict.")
        self.solver_options = dict(solver_options or {})
        if method not in _METHODS:
            raise InvalidValueError(f"method must be one of {_METHODS}; got {method!r}.")
        self.method = method
        if method == "direct" and solver is not None:
            raise InvalidValueError(
                f"solver={solver!r} applies to the cvxpy path; method='direct' uses slspy's own KKT solver. "
                "Drop one of them."
            )
        self.modules: list[SLSObjective] = []
        #: Largest accepted row-wise relative residual of the equations on the cvxpy path.
        self.equality_tolerance = 1e-6

    # -- module list ---------------------------------------------------------------
    def add(self, module: SLSObjective) -> SLS:
        """Append a module (in place) and return ``self``."""
        if not isinstance(module, SLSObjective):
            raise InvalidValueError(
                f"SLS modules must be SLSObjective or SLSConstraint instances; got {type(module).__name__}."
            )
        self.modules.append(module)
        return self

    def __iadd__(self, module: object) -> SLS:
        if not isinstance(module, SLSObjective):
            return NotImplemented
        return self.add(module)

    def __add__(self, module: object) -> SLS:
        if not isinstance(module, SLSObjective):
            return NotImplemented
        new = copy.copy(self)
        new.modules = [*self.modules, module]
        return new

    @property
    def objectives(self) -> list[SLSObjective]:
        return [m for m in self.modules if not isinstance(m, SLSConstraint)]

    @property
    def constraints(self) -> list[SLSConstraint]:
        return [m for m in self.modules if isinstance(m, SLSConstraint)]

    # -- hooks -------------------------------------------------------------------
    def check_system(self, system: Any) -> None:
        super().check_system(system)
        if not isinstance(system, LTISystem):
            raise NotSupportedError(f"SLS needs an LTISystem; got {type(system).__name__}.")
        if system.n_inputs == 0:
            raise InvalidValueError("the system has no control inputs (B2 is empty); there is nothing to design.")
        for module in self.modules:
            inner = module.module if isinstance(module, Weighted) else module
            if type(self) is SLS and type(inner).__module__.startswith("slspy.synthesis.iop"):
                raise NotSupportedError(f"{inner!r} is an IOP module (it reads Y); use it with slspy.IOP, not SLS.")
            ok = module.supports_state_feedback if system.state_feedback else module.supports_output_feedback
            if not ok:
                kind = "state" if system.state_feedback else "output"
                raise NotSupportedError(f"{module!r} does not support {kind}-feedback systems.")

    def map_shapes(self, system: LTISystem) -> dict[str, tuple[int, int]]:
        n, m, p = system.n_states, system.n_inputs, system.n_outputs
        if system.state_feedback:
            return {"x": (n, n), "u": (m, n)}
        return {"xx": (n, n), "ux": (m, n), "xy": (n, p), "uy": (m, p)}

    def initial_masks(self, system: LTISystem) -> dict[str, np.ndarray]:
        """Masks before constraints: all entries free except ``tau = 0`` of strictly proper maps."""
        T = self.horizon
        masks = {}
        for name, (r, c) in self.map_shapes(system).items():
            mask = np.ones((T + 1, r, c), dtype=bool)
            if name != "uy":
                mask[0] = False
            masks[name] = mask
        return masks

    def default_modules(self, system: LTISystem) -> list[SLSConstraint]:
        """Modules added to every problem: the achievability constraints unless replaced."""
        if any(isinstance(m, Achievability) for m in self.modules):
            return []
        return [StateFeedbackAchievability() if system.state_feedback else OutputFeedbackAchievability()]

    def make_controller(self, system: LTISystem, maps: dict[str, np.ndarray]):
        """The time-domain controller for the solved maps."""
        if system.state_feedback:
            sparse = isinstance(maps["x"], SparseFIRMap)
            return SLSStateFeedbackController(phi_x=maps["x"], phi_u=maps["u"], sparse=sparse)
        return SLSOutputFeedbackController(
            phi_xx=maps["xx"], phi_ux=maps["ux"], phi_xy=maps["xy"], phi_uy=maps["uy"], D22=system.dense("D22")
        )

    # -- the workflow --------------------------------------------------------------
    def design(self, system: LTISystem):
        return self.solve(system).controller

    def solve(self, system: LTISystem) -> SynthesisResult:
        """Build and solve the problem; return the :class:`~slspy.synthesis.result.SynthesisResult`."""
        self.check_system(system)
        t0 = time.perf_counter()
        modules = [*self.default_modules(system), *self.modules]
        if self.decomposition is not False:
            result = self._solve_by_columns(system, modules, t0)
            if result is not None:
                return result
        masks = self.initial_masks(system)
        for module in modules:
            if isinstance(module, SLSConstraint):
                extra = module.support(system, self.horizon)
                for name, mask in (extra or {}).items():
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
        phi = SLSVariables(system, self.horizon, masks)
        constraints = [m for m in modules if isinstance(m, SLSConstraint)]
        equalities = self._collect_equalities(phi, constraints)
        use_direct = self.method == "direct" or (self.method == "auto" and equalities is not None)
        form = self._quadratic_form(phi, modules) if use_direct and equalities is not None else None
        if self.method == "direct" and form is None:
            raise NotSupportedError(
                "method='direct' needs quadratic objectives and equality constraints only; "
                "use method='cvxpy' (or 'auto') for these modules."
            )
        info: dict[str, Any] = {"n_variables": phi.n_variables}
        if form is not None:
            E, e = self._stack(equalities, phi.n_variables)
            build = time.perf_counter() - t0
            t1 = time.perf_counter()
            v, value = solve_equality_qp(form, E, e, n=phi.n_variables)
            solve_time = time.perf_counter() - t1
            status, solver = "optimal", "direct-kkt"
            phi.set_value(v)
        else:
            status, value, built_at, timing, solver = self._solve_conic(phi, modules, constraints, equalities)
            build, solve_time = built_at - t0, timing["compile_time"] + timing["solver_time"]
            info.update(timing)
        maps = {name: phi.value(name) for name in phi.maps}
        for module in modules:
            info.update(module.report(phi))
        return self._finish(
            system, maps, status=status, value=value, build=build, solve_time=solve_time, solver=solver, info=info
        )

    def _solve_by_columns(self, system: LTISystem, modules: list[SLSObjective], t0: float):
        """The column decomposition's result, or ``None`` when it does not apply (``"auto"``).

        Without locality or support constraints every column shares one KKT
        matrix, and one Riccati recursion solves them all
        (:func:`~slspy.synthesis.sls.columns.solve_shared_columns`); when it
        cannot certify its answer, ``"auto"`` falls back to the centralized
        problem and ``True`` to the per-column solver.

        A non-quadratic but column-separable objective (an
        :class:`~slspy.ElementwiseL1` term) makes each column a small conic
        problem for ``solver`` (solver name ``"<SOLVER>-columns"``); ``"auto"``
        uses it when a locality or support constraint makes the columns small.
        """
        if type(self).initial_masks is not SLS.initial_masks:
            # A subclass restricts the supports itself: only the centralized problem sees that.
            if self.decomposition is True:
                raise NotSupportedError(
                    f"{type(self).__name__} overrides initial_masks, which the column decomposition cannot "
                    "honour; express the supports as a SupportMask module or use decomposition='auto'/False."
                )
            return None
        plan = plan_columns(system, self.horizon, modules)
        if self.decomposition is True:
            plan = require_columns(plan)
            if plan.conic and self.method == "direct":
                raise NotSupportedError(
                    "method='direct' solves quadratic problems only, but an ElementwiseL1 term makes the column "
                    "subproblems conic: use method='auto' or 'cvxpy'."
                )
        elif isinstance(plan, str):
            return None
        elif plan.conic:
            if self.method == "direct" or not (plan.locality or plan.masks):
                return None  # without locality every column is the whole network: solve centrally
        elif self.method == "cvxpy":
            return None
        t1 = time.perf_counter()
        build = t1 - t0
        out, solver = None, "direct-columns"
        if plan.conic:
            out = solve_columns(system, self.horizon, plan, executor=self.executor, progress=self.progress,
                                solver=self.solver, solver_options=self.solver_options,
                                equality_tolerance=self.equality_tolerance)
            out[2]["executor"] = self.executor.name
            solver = f"{self.solver or cp.CLARABEL}-columns"
        elif not (plan.locality or plan.masks):
            with single_threaded():
                out = solve_shared_columns(system, self.horizon, plan)
            if out is not None:
                solver = "direct-riccati"
            elif self.decomposition is not True:
                return None
        if out is None:
            out = solve_columns(system, self.horizon, plan, executor=self.executor, progress=self.progress)
            out[2]["executor"] = self.executor.name
        maps, value, info = out
        status = info.pop("status", "optimal")
        solve_time = time.perf_counter() - t1
        return self._finish(
            system, maps, status=status, value=value, build=build, solve_time=solve_time, solver=solver, info=info
        )

    def _finish(self, system, maps, *, status, value, build, solve_time, solver, info) -> SynthesisResult:
        """The :class:`SynthesisResult` of a solved problem, with its time-domain controller."""
        return SynthesisResult(
            status=status,
            objective_value=float(value),
            controller=self.make_controller(system, maps),
            maps=maps,
            build_time=build,
            solve_time=solve_time,
            solver=solver,
            info=info,
        )

    def _solve_conic(self, phi: SLSVariables, modules: list[SLSObjective], constraints: list[SLSConstraint],
                     equalities: list | None):
        """The cvxpy path: compose the objective, gather the constraints, solve, store ``v`` in ``phi``.

        ``equalities`` are all constraints' ``E v = e`` (or ``None`` when some
        constraint is not an equality; each module then adds its own). Returns
        ``(status, objective_value, built_at, timing, solver)``: ``built_at`` is
        the ``time.perf_counter()`` at which the cvxpy problem was built, and
        ``timing`` holds cvxpy's canonicalization (``compile_time``) and the
        solver's own time (``solver_time``); ``solve_time`` is their sum.
        """
        objective: Any = 0
        for module in modules:
            objective = module.compose(phi, objective)
        cons = []
        for module in constraints:
            if equalities is None or type(module).constraints is not SLSConstraint.constraints:
                cons.extend(module.constraints(phi))
        if equalities:
            E, e = self._stack(equalities, phi.n_variables)
            if E.shape[0]:
                cons = [phi.expression(E) == e, *cons]
        cons.extend(phi.auxiliary_constraints)
        problem = cp.Problem(cp.Minimize(objective), cons)
        built_at = time.perf_counter()
        solver, options = self.solver, self.solver_options
        if solver is None:
            for module in modules:
                preference = module.preferred_solver(phi)
                if preference is not None:
                    solver, preferred = preference
                    options = {**preferred, **options}
                    break
        status, compile_time, solve_time = solve_cvxpy(problem, solver=solver, options=options)
        value = float(problem.value) if problem.value is not None else 0.0
        n = phi.n_variables
        v = phi.variable.value[:n] if n else np.zeros(0)
        phi.set_value(v)
        if equalities and status == "optimal":
            E, e = self._stack(equalities, n)
            residual = equality_residual(E, e, v)
            if residual > self.equality_tolerance:
                # A conic solver's "optimal" within its own tolerances can still miss the
                # achievability equations on a nearly infeasible problem: say so.
                warnings.warn(
                    f"{solver or cp.CLARABEL} reported optimal, but the achievability/structure equations "
                    f"hold only to a relative residual of {residual:.2e}; the problem may be nearly infeasible "
                    "(try method='direct', tighter solver tolerances, or relaxed constraints).",
                    InaccurateSolutionWarning,
                    stacklevel=3,
                )
                status = "optimal_inaccurate"
        timing = {"compile_time": compile_time, "solver_time": solve_time}
        return status, value, built_at, timing, solver or cp.CLARABEL

    @staticmethod
    def _collect_equalities(phi: SLSVariables, constraints: list[SLSConstraint]):
        """All constraints' equalities, or ``None`` if some constraint is not an equality."""
        out = []
        for module in constraints:
            eqs = module.equalities(phi)
            if eqs is None:
                return None
            out.extend(eqs)
        return out

    @staticmethod
    def _quadratic_form(phi: SLSVariables, modules: list[SLSObjective]) -> QuadraticForm | None:
        form = QuadraticForm()
        for module in modules:
            form = module.compose_quadratic(phi, form)
            if form is None:
                return None
        return form

    @staticmethod
    def _stack(equalities, n: int) -> tuple[sp.csr_array, np.ndarray]:
        """Stack ``E v = e`` and drop structurally empty rows (proving infeasibility if one has e != 0)."""
        if not equalities:
            return sp.csr_array((0, n)), np.zeros(0)
        E = sp.csr_array(sp.vstack([E for E, _ in equalities], format="csr"))
        e = np.concatenate([np.asarray(rhs, dtype=float) for _, rhs in equalities])
        E.eliminate_zeros()
        empty = np.diff(E.indptr) == 0
        if np.any(empty & (np.abs(e) > 0)):
            raise InfeasibleError(
                "the support constraints remove every variable from an achievability equation with a "
                "non-zero right-hand side (for example Phi_x[1] = I needs the diagonal): relax the "
                "locality/support."
            )
        keep = ~empty
        return sp.csr_array(E[keep]), e[keep]
