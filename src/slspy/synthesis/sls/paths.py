"""The SLS-specific solve paths: the column decomposition and its Riccati special case.

Registered on :class:`~slspy.SLS` next to the core's
:class:`~slspy.synthesis.core.paths.KKTPath` (``"direct-kkt"``) and
:class:`~slspy.synthesis.core.paths.CvxpyPath` (``"cvxpy"``):

``"direct-riccati"`` (:class:`RiccatiPath`)
    State feedback, column-separable quadratic objective, no support
    restriction: one backward Riccati recursion of the terminal-constrained
    LQR and one forward pass for every column at once, ``O(T (n+m)^3)``, any
    horizon. Declines (the next path runs) when it cannot certify its answer.
``"direct-columns"`` (:class:`ColumnsPath`)
    State feedback, column-separable quadratic objective: one banded KKT
    solve per distinct column on its locality footprint.
``"cvxpy-columns"`` (:class:`ConicColumnsPath`)
    The same with element-wise l1 terms: one small cvxpy problem per distinct
    column (``result.solver`` is ``"<SOLVER>-columns"``).
``"direct-twosided"`` (:class:`TwoSidedPath`)
    Output feedback, one H2 objective (any weights with ``[C1 D12]`` of full
    column rank and ``[B1; D21]`` of full row rank), no support restriction:
    the projection onto the row and column achievability sets by a
    preconditioned conjugate-gradient dual whose every step is two
    block-tridiagonal solves (:mod:`slspy.synthesis.sls.twosided`),
    ``O(iterations T (n+m)(n+p) n)``.

See :mod:`slspy.synthesis.sls.columns` for the decomposition itself.
"""

from __future__ import annotations

import time

import numpy as np

from slspy.synthesis.core.blas import single_threaded
from slspy.synthesis.core.cvxpy_backend import DEFAULT_SOLVER
from slspy.synthesis.core.executors import Executor
from slspy.synthesis.core.paths import Cost, CvxpyPath, PathDeclined, Solution, SolvePath
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.sls import columns
from slspy.synthesis.sls.columns.options import ColumnOptions
from slspy.synthesis.sls.columns.plan import ColumnPlan, plan_columns
from slspy.synthesis.sls.twosided import NotPositiveDefinite, TwoSidedPlan, check_achievability, plan_two_sided

__all__ = ["RiccatiPath", "ColumnsPath", "ConicColumnsPath", "TwoSidedPath", "LocalTwoSidedPath", "column_plan",
           "column_options"]


def column_plan(problem: SynthesisProblem) -> ColumnPlan | str:
    """The problem's :class:`~slspy.synthesis.sls.columns.plan.ColumnPlan` (or why there is none), once per solve."""
    return problem.memo("column_plan", lambda: plan_columns(problem))


def column_options(problem: SynthesisProblem) -> ColumnOptions:
    """The algorithm's :class:`~slspy.synthesis.sls.columns.options.ColumnOptions` (the defaults for an
    algorithm without ``column_options``, e.g. a subclass that does not call ``SLS.__init__``)."""
    options = getattr(problem.algorithm, "column_options", None)
    return options if isinstance(options, ColumnOptions) else ColumnOptions()


def _footprint(plan: ColumnPlan, n: int, m: int) -> tuple[float, float]:
    """Free entries per column of ``Phi_x`` and ``Phi_u`` (the widest tap, averaged over columns)."""
    fx = n if plan.px is None else max((p.nnz for p in plan.px), default=0) / max(n, 1)
    fu = m if plan.pu is None else max((p.nnz for p in plan.pu), default=0) / max(n, 1)
    return fx, fu


class _ColumnPath(SolvePath):
    decomposed = True

    def _plan(self, problem: SynthesisProblem) -> ColumnPlan | str:
        alg = problem.algorithm
        if getattr(alg, "overrides_initial_masks", False):
            return (f"{type(alg).__name__} overrides initial_masks, which the column decomposition cannot honour; "
                    "express the supports as a SupportMask module or use decomposition='auto'/False")
        return column_plan(problem)

    def _map_bytes(self, problem: SynthesisProblem, plan: ColumnPlan) -> float:
        n, T = problem.system.n_states, problem.horizon
        m = problem.system.n_inputs
        fx, fu = _footprint(plan, n, m)
        maps = 16.0 * T * n * (fx + fu) * 3 + 8.0 * n * (fx + fu) * 64
        if n <= column_options(problem).dense_maps_max_states:
            # dense maps (T+1, n, n) and (T+1, m, n), held twice at the end: the result's and the
            # controller's copy (which stacks its taps only when it first runs, after the solve)
            maps = max(maps, 2.0 * 8.0 * (T + 1) * n * (n + m))
        return maps


class RiccatiPath(_ColumnPath):
    """No locality: every column shares one KKT matrix; one Riccati recursion solves them all.

    See Also
    --------
    ColumnsPath : the path for localized maps.
    ConicColumnsPath : the path for conic (l1) column problems.
    SLS : ``method=`` selects a path.

    Examples
    --------
    Without locality the shared recursion runs, and agrees with one centralized KKT solve:

    >>> import numpy as np, slspy
    >>> from slspy.sls import H2, SLS, RiccatiPath
    >>> plant = slspy.systems.chain(4)
    >>> shared = (SLS(horizon=6, method=RiccatiPath()) + H2()).solve(plant)
    >>> kkt = (SLS(horizon=6, method="direct-kkt") + H2()).solve(plant)  # one centralized KKT system
    >>> shared.info["path"], bool(np.isclose(shared.objective_value, kkt.objective_value, rtol=1e-9))
    ('direct-riccati', True)
    """

    name = "direct-riccati"
    family = "direct"
    #: tier 0: against the other direct paths by the estimates (fitted to benchmarks/paths.py)
    rank = 0

    def accepts(self, problem: SynthesisProblem) -> str | None:
        plan = self._plan(problem)
        if isinstance(plan, str):
            return plan
        if plan.conic:
            return "an ElementwiseL1 term makes the problem conic"
        if plan.restricted:
            return "a locality or support constraint restricts the maps (the shared recursion needs full supports)"
        return None

    def estimate(self, problem: SynthesisProblem) -> Cost:
        n, m, T = problem.system.n_states, problem.system.n_inputs, problem.horizon
        # per tap: a dozen small numpy calls (about 50 us) and the O((n+m)^3) products
        seconds = 3e-4 + T * (5e-5 + 1e-9 * float(n + m) ** 3)
        # the cost-to-go [P_t, G_t] (2 n^2; the small plants' augmented recursion holds [[P, G], [G', H]]_t
        # doubled, 4 n^2), [K_t L_t] (2 mn), the responses [u; x; nu] ((m + 2n) n) and their copy in the maps
        # (n + m) n; and the residual check's dozen temporaries, on blocks of at most 2.5e5 entries
        # (columns.riccati); tracemalloc: 1.3 to 1.5 times the peak on the paper's chain at T = 3000 to 20000
        cost_to_go = 4 * n * n if 2 * n + m <= columns.riccati.FUSED_MAX_SIZE else 2 * n * n
        memory = 8.0 * (T + 2) * (cost_to_go + 2 * m * n + (m + 2 * n) * n + (n + m) * n) \
            + 8.0 * 12 * min(float(T) * (n + m) * n, 2.5e5)
        return Cost(seconds, memory)

    def solve(self, problem: SynthesisProblem) -> Solution:
        plan = column_plan(problem)
        started = time.perf_counter()
        system = problem.system
        with single_threaded(size=system.n_states + system.n_inputs):
            out = columns.solve_shared_columns(problem.system, problem.horizon, plan)
        if out is None:
            raise PathDeclined(
                "the shared recursion cannot certify its answer (a column without weight, a singular "
                "D12'D12 + B'PB, an ill-conditioned terminal constraint, or a KKT residual above 1e-9 of its own terms)"
            )
        maps, value, info = out
        return Solution(maps=maps, value=value, solver=self.name, solve_time=time.perf_counter() - started,
                        built_at=started, info=info)


class ColumnsPath(_ColumnPath):
    """One banded KKT solve per distinct column on its locality footprint (quadratic objectives).

    See Also
    --------
    RiccatiPath : the shared recursion without locality.
    ConicColumnsPath : the same decomposition for conic column problems.
    Locality : the footprints of the columns.

    Examples
    --------
    With locality each column is solved on its footprint; the centralized KKT solve agrees:

    >>> import numpy as np, slspy
    >>> from slspy.sls import H2, SLS, ColumnsPath, Locality
    >>> plant = slspy.systems.chain(4)
    >>> local = (SLS(horizon=6, method=ColumnsPath()) + H2() + Locality(d=2)).solve(plant)
    >>> kkt = (SLS(horizon=6, method="direct-kkt") + H2() + Locality(d=2)).solve(plant)
    >>> local.info["path"], bool(np.isclose(local.objective_value, kkt.objective_value, rtol=1e-9))
    ('direct-columns', True)
    """

    name = "direct-columns"
    family = "direct"
    #: tier 0: against the other direct paths by the estimates (fitted to benchmarks/paths.py)
    rank = 0
    uses_executor = True

    def accepts(self, problem: SynthesisProblem) -> str | None:
        plan = self._plan(problem)
        if isinstance(plan, str):
            return plan
        if plan.conic:
            if problem.algorithm.method == "direct":
                return ("method='direct' solves quadratic problems only, but an ElementwiseL1 term makes the column "
                        "subproblems conic: use method='auto' or 'cvxpy'")
            return "an ElementwiseL1 term makes the column subproblems conic (the cvxpy-columns path solves them)"
        return None

    def estimate(self, problem: SynthesisProblem) -> Cost:
        plan = column_plan(problem)
        n, T = problem.system.n_states, problem.horizon
        fx, fu = _footprint(plan, n, problem.system.n_inputs)
        k = 3.0 * fx + fu  # footprint states, inputs and equation rows
        seconds = 4e-3 + 2e-9 * n * T * k**3 + 2e-6 * n * T
        if not plan.restricted:
            # every column is the whole network: a fallback for when the Riccati path declines, kept behind
            # the centralized KKT (whose rank-revealing fallback decides ill-posed cases)
            seconds *= 10.0
        # per worker, a batch of the distinct local problems of one footprint shape: per problem its banded
        # KKT matrix, factorized in place (N rows, 3b+1 diagonals, b = N / T the block of one tap), and the
        # triplets that assemble it (about five arrays of T (f+u)^2 entries); a batch holds one problem
        # without locality (every column shares it) and about two on localized chains. Measured
        # (tracemalloc): 1.1 to 1.9 times the peak on chains of 10 to 30 states at T = 400 to 3000
        blk = 3.0 * fx + fu  # as k above
        N = T * blk
        batch = 2.0 if plan.restricted else 1.0
        working = batch * (8.0 * N * (3.0 * blk + 2.0) + 50.0 * T * (fx + fu) ** 2)
        workers = float(getattr(problem.algorithm.executor, "workers", 1) or 1)
        return Cost(seconds, self._map_bytes(problem, plan) + workers * working)

    def solve(self, problem: SynthesisProblem) -> Solution:
        plan = column_plan(problem)
        alg = problem.algorithm
        started = time.perf_counter()
        maps, value, info = columns.solve_columns(problem.system, problem.horizon, plan, executor=alg.executor,
                                                  progress=alg.progress, options=column_options(problem))
        info.update(_executor_info(alg.executor))
        status = info.pop("status", "optimal")
        return Solution(maps=maps, value=value, solver=self.name, solve_time=time.perf_counter() - started,
                        built_at=started, status=status, info=info)


class ConicColumnsPath(_ColumnPath):
    """One small cvxpy problem per distinct column (element-wise l1 terms, localized).

    See Also
    --------
    ColumnsPath : the direct path for quadratic column problems.
    ElementwiseL1 : the term that makes the columns conic.

    Examples
    --------
    An element-wise l1 term makes each column a small conic problem; one cvxpy problem over all columns agrees:

    >>> import numpy as np, slspy
    >>> from slspy.sls import H2, SLS, ConicColumnsPath, ElementwiseL1, Locality
    >>> from slspy.synthesis.core.paths import CvxpyPath
    >>> plant = slspy.systems.chain(4)
    >>> def design(path):
    ...     return (SLS(horizon=6, method=path) + H2() + ElementwiseL1(weight=0.1) + Locality(d=2)).solve(plant)
    >>> by_columns, whole = design(ConicColumnsPath()), design(CvxpyPath())  # whole: one cvxpy problem
    >>> by_columns.info["path"], bool(np.isclose(by_columns.objective_value, whole.objective_value, rtol=1e-5))
    ('cvxpy-columns', True)
    """

    name = "cvxpy-columns"
    family = "cvxpy"
    uses_executor = True
    #: localized: before the centralized cvxpy path (small independent problems instead of one coupled one)
    rank = -10

    def ranking(self, problem: SynthesisProblem) -> float:
        """Before the centralized path when the columns are localized; else in its tier, by the estimates."""
        plan = column_plan(problem)
        return self.rank if not isinstance(plan, str) and plan.restricted else 0

    def accepts(self, problem: SynthesisProblem) -> str | None:
        plan = self._plan(problem)
        if isinstance(plan, str):
            return plan
        if not plan.conic:
            return "the objective is quadratic (the direct column paths solve it)"
        return None

    def estimate(self, problem: SynthesisProblem) -> Cost:
        plan = column_plan(problem)
        n, T = problem.system.n_states, problem.horizon
        if not plan.restricted:
            # every column is the whole network: n problems as large as the centralized one
            return Cost(n * CvxpyPath().estimate(problem).seconds, self._map_bytes(problem, plan))
        fx, fu = _footprint(plan, n, problem.system.n_inputs)
        per_column = 2e-3 + 2e-6 * (T * (fx + fu)) ** 1.5
        # columns with the same local data share one solve: interior columns of a regular network do
        distinct = min(n, 10.0 * np.sqrt(n))
        return Cost(distinct * per_column + 0.02, self._map_bytes(problem, plan))

    def solve(self, problem: SynthesisProblem) -> Solution:
        plan = column_plan(problem)
        alg = problem.algorithm
        started = time.perf_counter()
        maps, value, info = columns.solve_columns(
            problem.system, problem.horizon, plan, executor=alg.executor, progress=alg.progress,
            solver=problem.solver, solver_options=problem.solver_options,
            equality_tolerance=problem.equality_tolerance, options=column_options(problem))
        info.update(_executor_info(alg.executor))
        status = info.pop("status", "optimal")
        return Solution(maps=maps, value=value, solver=f"{problem.solver or DEFAULT_SOLVER}-columns",
                        solve_time=time.perf_counter() - started, built_at=started, status=status, info=info)




def two_sided_plan(problem: SynthesisProblem) -> TwoSidedPlan | str:
    """The problem's :class:`~slspy.synthesis.sls.twosided.TwoSidedPlan` (once per solve) or why it does not apply."""
    return problem.memo("two_sided_plan", lambda: plan_two_sided(problem))


class TwoSidedPath(SolvePath):
    """Output-feedback H2 without locality: the two-sided projection (see :mod:`slspy.synthesis.sls.twosided`)."""

    name = "direct-twosided"
    family = "direct"
    #: tier 0: against the other direct paths by the estimates
    rank = 0

    #: residual of the achievability equations (relative to each equation's largest term) above which the
    #: path declines; the solver stops at a relative row residual of 1e-13
    check_tolerance = 1e-9

    def accepts(self, problem: SynthesisProblem) -> str | None:
        plan = two_sided_plan(problem)
        if isinstance(plan, str):
            return plan
        if plan.supports:
            return "a locality or support constraint restricts the maps (the shared projections need full supports)"
        return None

    def estimate(self, problem: SynthesisProblem) -> Cost:
        s, T = problem.system, problem.horizon
        n, m, p = s.n_states, s.n_inputs, s.n_outputs
        # Per step: the block-tridiagonal recursions' small matrix products (about 2 factorizations and 16
        # solves at 8 iterations) cost a fixed 0.1-0.5 ms of numpy calls on top of their flops; without that
        # term long horizons on small plants were underestimated ~300-fold (T = 10^6, n = 3: 1 s vs 6 min).
        per_step = 2e-4 + 2.5e-8 * (n + m) * (n + p) * max(n, m, p)
        seconds = 2e-3 + float(T + 1) * per_step
        # the maps and work arrays, plus the block Cholesky factors: one small array (and its ~100-byte
        # header) per step and list, which dominates on small plants (n = 3: 25% above the rest)
        q = n + max(m, p)
        memory = 8.0 * (T + 2) * ((n + m) * (n + p) * 12 + n * n * 6 + 96 + 2 * q * q)
        return Cost(seconds, memory)

    def solve(self, problem: SynthesisProblem) -> Solution:
        from slspy.synthesis.sls.twosided import solve_two_sided

        plan = two_sided_plan(problem)
        started = time.perf_counter()
        data = plan.dense_data()
        try:
            with single_threaded():
                out = solve_two_sided(data)
        except NotPositiveDefinite as exc:
            raise PathDeclined(f"the two-sided projection does not apply: {exc}") from None
        residual = check_achievability(out.phi, data.A, data.B2, data.C2)
        if not residual <= self.check_tolerance:
            raise PathDeclined(
                f"the two-sided projection stopped after {out.info['iterations']} iterations with an "
                f"achievability residual of {residual:.1e} (above {self.check_tolerance:.0e})"
            )
        n = data.A.shape[0]
        phi = out.phi
        maps = {"xx": phi[:, :n, :n].copy(), "xy": phi[:, :n, n:].copy(),
                "ux": phi[:, n:, :n].copy(), "uy": phi[:, n:, n:].copy()}
        info = {"iterations": out.info["iterations"], "row_residual": out.info["row_residual"],
                "achievability_residual": residual}
        return Solution(maps=maps, value=out.value, solver=self.name, solve_time=time.perf_counter() - started,
                        built_at=started, info=info)


class LocalTwoSidedPath(SolvePath):
    """Localized output-feedback H2: the two-sided projection line by line on the supports.

    See :mod:`slspy.synthesis.sls.twosided_local`: diagonal H2 weights, supports on all four maps
    (a :class:`~slspy.sls.Locality`); every column and every row of the maps is a small problem on its
    footprint, factored in batches on the algorithm's executor. The batches are streamed: each keeps only
    its operator rows and block-Cholesky pieces without padding, so the memory grows with the number of
    support entries (about 240 bytes each, plus one batch's transient), not with the widest line.
    """

    name = "direct-twosided-local"
    family = "direct"
    #: tier 0: against the other direct paths by the estimates
    rank = 0
    decomposed = True
    uses_executor = True
    check_tolerance = 1e-9
    #: ``seconds = overhead + a * variables`` (fitted to ``benchmarks/output_feedback.py --frontier``: 5.2 s at
    #: 5.5e5 variables, 62 s at 5.5e6, on 2 busy cores)
    overhead = 0.25
    seconds_per_variable = 1.1e-5
    #: peak bytes ``= bytes_per_variable * variables + setup``: the kept operator rows and line factors of both
    #: sides and the conjugate-gradient vectors grow with the variables (1.47e9 bytes at 5.5e6 variables); the
    #: setup's transient (one chunk of padded line blocks, ``setup_bytes_per_variable`` up to
    #: ``setup_variables``) does not
    bytes_per_variable = 240.0
    setup_bytes_per_variable = 150.0
    setup_variables = 1.1e6

    def accepts(self, problem: SynthesisProblem) -> str | None:
        plan = two_sided_plan(problem)
        if isinstance(plan, str):
            return plan
        if not plan.supports:
            return "no locality or support constraint (the shared projections apply)"
        missing = sorted({"xx", "ux", "xy", "uy"} - set(plan.supports))
        if missing:
            return f"no support restricts Phi_{missing[0]} (the line problems need supports on all four maps)"
        return self._weights(problem) if isinstance(self._weights(problem), str) else None

    @staticmethod
    def _weights(problem: SynthesisProblem):
        from slspy.synthesis.sls.twosided_local import diagonal_weights

        def build():
            plan = two_sided_plan(problem)
            return diagonal_weights(plan.Cz, plan.Bw)

        return problem.memo("two_sided_local_weights", build)

    def estimate(self, problem: SynthesisProblem) -> Cost:
        n_var = float(max(problem.n_variables_estimate, 1))
        memory = self.bytes_per_variable * n_var + self.setup_bytes_per_variable * min(n_var, self.setup_variables)
        return Cost(self.overhead + self.seconds_per_variable * n_var, memory)

    def solve(self, problem: SynthesisProblem) -> Solution:
        import scipy.sparse as sp

        from slspy.exceptions import InfeasibleError
        from slspy.fir import SparseFIRMap
        from slspy.synthesis.sls.twosided_local import LocalInfeasible, LocalTwoSidedProblem, solve_local_two_sided

        plan = two_sided_plan(problem)
        data, supports = plan, plan.supports
        system = problem.system
        n, m, p = system.n_states, system.n_inputs, system.n_outputs
        sl, sr = self._weights(problem)
        taps, combined = [], {}
        for t in range(problem.horizon + 1):
            xx, xy, ux, uy = (supports[k][t] for k in ("xx", "xy", "ux", "uy"))
            if t == 0:  # only Phi_uy[0] is free
                xx, xy, ux = sp.csr_array((n, n)), sp.csr_array((n, p)), sp.csr_array((m, n))
            key = (id(xx), id(xy), id(ux), id(uy))
            if t == 0 or key not in combined:
                combined[key] = sp.csc_array(sp.block_array([[xx, xy], [ux, uy]], format="csc") != 0)
            taps.append(combined[key])
        Cz, Bw = sp.csr_array(data.Cz), sp.csr_array(data.Bw)
        D11 = sp.csr_array(data.D11)
        shift = None
        if D11.count_nonzero():
            shift = sp.diags_array(1.0 / sl) @ Cz.T @ D11 @ Bw.T @ sp.diags_array(1.0 / sr)
        local = LocalTwoSidedProblem(A=system.A, B2=system.B2, C2=system.C2, sl=sl, sr=sr, supports=taps,
                                     shift=shift)
        started = time.perf_counter()
        try:
            with single_threaded():
                out = solve_local_two_sided(local, executor=problem.algorithm.executor)
        except LocalInfeasible as exc:
            what = "column" if exc.side == "columns" else "row"
            raise InfeasibleError(
                f"the locality makes the achievability equations infeasible: {what} {exc.line} of Phi "
                f"(equation at tau = {exc.tau}, state {exc.row}) touches no entry of the support; "
                "enlarge d, speed up communication, reduce the actuation delay or lengthen the horizon."
            ) from None
        phi = out["taps"]
        value = 0.0
        for t, tap in enumerate(phi):
            G = sp.csr_array(Cz @ tap @ Bw + D11 if t == 0 else Cz @ tap @ Bw)
            value += float(np.sum(G.data**2))
        value *= data.alpha
        info = dict(out["info"])
        residual = max(info["column_residual_abs"], info["row_residual_abs"])
        if not residual <= self.check_tolerance * max(1.0, float(np.max(sl)) * float(np.max(sr))):
            raise PathDeclined(
                f"the localized two-sided projection stopped after {info['iterations']} iterations with an "
                f"achievability residual of {residual:.1e}"
            )
        blocks = {"xx": (slice(0, n), slice(0, n)), "xy": (slice(0, n), slice(n, n + p)),
                  "ux": (slice(n, n + m), slice(0, n)), "uy": (slice(n, n + m), slice(n, n + p))}
        dense = n <= column_options(problem).dense_maps_max_states
        maps = {}
        for name, (rs, cs) in blocks.items():
            parts = [sp.csr_array(tap[rs, cs]) for tap in phi]
            maps[name] = np.stack([a.toarray() for a in parts]) if dense else SparseFIRMap(parts)
        return Solution(maps=maps, value=value, solver=self.name, solve_time=time.perf_counter() - started,
                        built_at=started, info=info)


def _executor_info(executor: Executor) -> dict[str, str]:
    """What a column path reports of its executor: its name, and what ``"auto"`` chose for this solve."""
    info = {"executor": executor.name}
    choice = getattr(executor, "last_choice", None)
    if choice is not None:
        info["executor_choice"] = choice
    return info
