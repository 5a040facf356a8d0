r"""The ``"hinf-dual-barrier"`` path: a barrier method on the block Toeplitz dual (exact, certified).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.synthesis.core.paths import Cost, PathDeclined, Solution, SolvePath
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.sls.hinf.barrier import DualBarrier, ReducedBarrier, barrier_bytes, least_squares
from slspy.synthesis.sls.hinf.mirror import mirror_basis, plant_mirror, symmetric_blocks
from slspy.synthesis.sls.hinf.reduction import HInfReduction, as_fraction, hinf_term, map_size, trim_taps

__all__ = ["HInfDualBarrierPath"]


class HInfDualBarrierPath(SolvePath):
    r"""A single :class:`~slspy.sls.HInf` objective by a barrier method on its block Toeplitz dual (exact, certified).

    With the equalities eliminated (``v = v_0 + N y``, ``vec G_y = J y + g_0``),
    the squared optimum is :math:`\max_R d(R)` over positive semidefinite block
    Toeplitz :math:`Z(R) = [R_{b-a}]` with :math:`\operatorname{tr} R_0 = 1`, where
    :math:`d(R) = \min_y \operatorname{tr}(\mathcal G_y Z \mathcal G_y^\top)` (a weighted
    least-squares problem, one Cholesky factorization; see
    :func:`~slspy.synthesis.sls.hinf.certificate.toeplitz_dual_bound`). This path follows
    the central path of :math:`\max_R d(R) + \mu \log\det Z(R)` by Newton's method
    (exact gradient and Hessian in the lag parameters, backtracking line search)
    while ``mu`` falls by ``shrink`` whenever the Newton decrement drops below 1.

    **Why it is exact.** At a centred point the stationarity condition says
    :math:`\lambda E_0 - \mathcal G_y^\top \mathcal G_y - \mu Z^{-1}` is orthogonal
    to every block Toeplitz matrix, i.e. equals :math:`E_1^\top P E_1 - E_2^\top P E_2`
    for some ``P``: the bounded-real certificate of
    :math:`\|G_y\|_\infty^2 \le \lambda = d + \mu (T+1) s`, for the least-squares
    minimizer ``y``. So each iterate gives a primal map (the upper bound: its exact
    norm, :func:`~slspy.synthesis.sls.hinf.peaks.fir_hinf_peaks`) and a dual bound
    (:math:`\sqrt{d}`, valid for any positive definite ``Z``), and the gap closes as
    ``mu -> 0``. Stopping rule: ``upper - lower <= tol * max(floor, lower)`` (relative whatever the
    scale of the map; ``floor``, ``1e-6`` times the largest column of ``J`` and at most 1, only matters for
    an optimum near zero); after
    ``max_steps`` Newton steps without it the path declines
    (:class:`~slspy.synthesis.core.paths.PathDeclined`).

    Cost per Newton step, with ``m = s (s+1)/2 + T s^2`` dual parameters and ``p``
    reduced variables: a ``p x p`` and an ``m x m`` Cholesky factorization and
    products of order ``m^2 p`` and ``T^2 s^4 T^2``; ``m`` grows with ``s^2``, so the
    path refuses problems with more than ``max_parameters`` dual parameters (the
    50-state chain has 51 275).

    Parameters
    ----------
    tol : float, default 1e-6
        Relative gap at which the path returns.
    max_steps : int, default 80
        Newton steps before it declines.
    shrink : float, default 0.05
        Factor by which ``mu`` falls once a point is centred.
    max_parameters : int, default 6000
        Largest number ``m`` of dual parameters accepted.
    symmetry : bool, default True
        Exploit a mirror symmetry when the plant has one (:func:`mirror_symmetry`: reversing the state
        order maps ``A``, ``B1``, ``B2``, ``C1``, ``D12`` onto themselves, as on the paper's chain) and the
        achievable maps are invariant under it (locality included; checked on the maps). The optimum is then
        attained by an invariant map, which is block diagonal in the symmetry-adapted coordinates, and the
        dual ``Z`` splits into two block Toeplitz matrices of half the size: the Newton system has about half
        the parameters and each step about an eighth of the work. The certificate stays exact
        (``result.info["hinf_symmetry"]`` says whether it was used).
    """

    name = "hinf-dual-barrier"
    family = "direct"
    #: before the conic paths whenever it accepts: it was faster than the plain LMI (whose fitted model ignores
    #: the LMI's Gram matrix) and the certified SCS path (thousands of iterations) on every problem of
    #: benchmarks/hinf.py and tests/synthesis/hinf/test_hinf_exact.py; after the primal-dual path, which shares its dual
    rank = -20

    #: seconds per 1e9 multiply-adds, and Newton steps (benchmarks/hinf.py, 2 shared cores)
    model = (0.12, 35)

    def __init__(self, *, tol: float = 1e-6, max_steps: int = 80, shrink: float = 0.05,
                 max_parameters: int = 6000, symmetry: bool = True) -> None:
        from slspy._validation import as_count, as_flag

        self.symmetry = as_flag(symmetry, "symmetry")

        self.tol, self.shrink = as_fraction(tol, "tol"), as_fraction(shrink, "shrink")
        self.max_steps = as_count(max_steps, "max_steps", minimum=1)
        self.max_parameters = as_count(max_parameters, "max_parameters", minimum=1)

    def _sizes(self, problem: SynthesisProblem) -> tuple[int, int, int, int]:
        """``(taps, r, s, m)`` of the problem's map, from its declared sizes (nothing built).

        ``m`` counts the dual parameters of the two half-size blocks when the unreduced dual is above
        ``max_parameters``, the halves are not, and the plant has the mirror symmetry (checked on the plant's
        matrices only, so only for such mid-sized maps; if the maps break it, :meth:`_prepare` declines).
        """
        module, _ = hinf_term(problem)  # type: ignore[misc]
        rows, cols = map_size(module, problem.system)
        s, r = min(rows, cols), max(rows, cols)
        T = problem.horizon

        def count(side: int) -> int:
            return side * (side + 1) // 2 + T * side * side

        m = count(s)
        halves = count(s // 2) + count(s - s // 2)
        if self.symmetry and halves <= self.max_parameters < m:
            found = self._plant_mirror(problem, module)
            if found is not None:
                pz, pw = found
                perm = pw if cols <= rows else pz
                plus = int(mirror_basis(perm)[1])
                m = count(plus) + count(s - plus)
        return T + 1, r, s, m

    @staticmethod
    def _plant_mirror(problem: SynthesisProblem, module: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """:func:`~slspy.synthesis.sls.hinf.mirror.plant_mirror`: the plant's mirror symmetry, else ``None``."""
        return plant_mirror(problem, module)

    @classmethod
    def _symmetry(cls, problem: SynthesisProblem, module: Any, J: sp.csr_array, g0: np.ndarray,
                  shape: tuple[int, int, int]) -> Any:
        """The reduced blocks of :func:`symmetric_blocks` when reversing the states is a symmetry, else ``None``."""
        found = cls._plant_mirror(problem, module)
        if found is None:
            return None
        return symmetric_blocks(J, g0, shape, *found)

    def accepts(self, problem: SynthesisProblem) -> str | None:
        term = hinf_term(problem)
        if isinstance(term, str):
            return term
        _, _, _, m = self._sizes(problem)
        if m > self.max_parameters:
            return (f"the block Toeplitz dual has {m} parameters, above max_parameters={self.max_parameters} "
                    "(its Newton system is dense m x m)")
        return None

    def estimate(self, problem: SynthesisProblem) -> Cost:
        taps, r, s, m = self._sizes(problem)
        p = float(max(problem.n_variables_estimate, 1)) / 3.0  # about a third survive the elimination
        K = taps * s
        # per Newton step: W^T W and W = c^-T D, the Newton factorization, the Gram and D, log det's Hessian
        flops = m * m * p + p * p * m + m**3 / 3.0 + r * K * p * (K + p) + 4.0 * taps**4 * s**4
        per_gflop, steps = self.model
        seconds = 0.05 + steps * per_gflop * flops / 1e9
        memory = barrier_bytes(taps, r, s, int(p)) + 8.0 * 2.0 * r * K * p  # and J, densified when reduced
        return Cost(seconds=seconds, memory=problem.algorithm.mask_bytes(problem) + memory)

    def _prepare(self, problem: SynthesisProblem, *, symmetry: bool | None = None) -> ReducedBarrier:
        """Eliminate the equalities, keep the directions that move the map, split by the mirror symmetry."""
        base = HInfReduction().apply(problem)
        J, g0, shape = base.J, base.g0, base.shape
        if J.shape[1] == 0:
            raise PathDeclined("no decision variable moves the map: the plain path handles a constant map")
        W = None
        gram = np.asarray((J.T @ J).todense())
        scale = float(np.max(np.diag(gram), initial=0.0))
        # the gap is measured relative to the lower bound, down to a floor far below the map's own scale (the
        # largest column of J) for an exact zero optimum; never above 1, so never looser than tol * max(1, lower)
        floor = min(1.0, 1e-6 * float(np.sqrt(scale)))
        # keep only the directions of y that move the map: the least-squares Gram must be definite
        if not float(np.min(np.linalg.eigvalsh(gram))) > 1e-10 * scale:
            U, sv, Wt = np.linalg.svd(J.toarray(), full_matrices=False)
            rank = int(np.sum(sv > 1e-10 * sv[0])) if sv.size and sv[0] > 0 else 0
            if rank == 0:
                raise PathDeclined("no decision variable moves the map: the plain path handles a constant map")
            W = Wt[:rank].T
            J = sp.csr_array(U[:, :rank] * sv[:rank])
        use = self.symmetry if symmetry is None else symmetry
        found = self._symmetry(problem, base.module, J, g0, shape) if use else None
        if found is not None:  # two decoupled Toeplitz blocks in the symmetry-adapted coordinates
            pieces, Nsym, ysym = found
        else:
            pieces, Nsym, ysym = [(J, g0, shape)], None, None
        blocks = [DualBarrier(*trim_taps(Jb, gb, sb)) for Jb, gb, sb in pieces]
        if sum(b.m for b in blocks) > self.max_parameters:
            raise PathDeclined(f"the block Toeplitz dual has {sum(b.m for b in blocks)} parameters, above "
                               f"max_parameters={self.max_parameters} (the maps do not have the plant's mirror "
                               "symmetry, which halves it)")
        fields = {**vars(base), "W": W, "J": J}
        return ReducedBarrier(**fields, blocks=blocks, Nsym=Nsym, ysym=ysym, floor=floor)

    def _finish(self, problem: SynthesisProblem, red: ReducedBarrier, best: np.ndarray, upper: float, lower: float,
                started: float, extra: dict[str, Any]) -> Solution:
        """Map the best reduced point back, check the equations, report."""
        phi = problem.variables
        HInfReduction.invert(problem, red, red.full(best))
        info: dict[str, Any] = {"n_variables": phi.n_variables, "n_reduced": int(red.J.shape[1]),
                                "n_dual_parameters": int(sum(b.m for b in red.blocks)),
                                "hinf_symmetry": red.Nsym is not None}
        from slspy.synthesis.sls.norms import HInf

        term = problem.objectives[0]
        for mod in problem.modules:
            if mod is term and type(red.module).report is HInf.report:
                info["hinf_norm"] = upper  # computed exactly above; HInf.report would grid the whole map again
                continue
            info.update(mod.report(phi))
        info.update({"hinf_lower_bound": lower, "hinf_upper_bound": upper, "hinf_gap": upper - lower,
                     "hinf_tolerance": self.tol})
        info.update(extra)
        return Solution(maps=problem.algorithm.read_maps(phi), value=red.alpha * upper, solver=self.name,
                        solve_time=time.perf_counter() - started, built_at=started, info=info, variables=phi)

    def solve(self, problem: SynthesisProblem) -> Solution:
        from slspy.synthesis.core.blas import single_threaded

        # many small dense products and factorizations: OpenBLAS's threads cost more than they save
        with single_threaded():
            return self._solve(problem)

    def _solve(self, problem: SynthesisProblem) -> Solution:
        """The barrier's iterations (subclasses replace this, inside :meth:`solve`'s BLAS limit)."""
        import scipy.linalg as sla

        started = time.perf_counter()
        red = self._prepare(problem)
        blocks = red.blocks
        offsets = np.cumsum([0] + [b.m for b in blocks])
        m_total, K_total = int(offsets[-1]), sum(b.K for b in blocks)
        trace_row = np.concatenate([b.trace_row for b in blocks])

        def evaluate(th: np.ndarray) -> tuple[Any, ...]:
            """``(chols, logdet, y, d, factor, Hs)`` at ``th``; LinAlgError when some ``Z_b`` is not definite."""
            Zs = [b.toeplitz(th[offsets[i]:offsets[i + 1]]) for i, b in enumerate(blocks)]
            chols = [sla.cho_factor(Z) for Z in Zs]
            logdet = sum(2.0 * float(np.sum(np.log(np.diag(c[0])))) for c in chols)
            yy, dd, ff = least_squares([b.quadratic(Z) for b, Z in zip(blocks, Zs)])
            return chols, logdet, yy, dd, ff, [b.response(yy) for b in blocks]

        theta = np.concatenate([b.start() for b in blocks]) / len(blocks)  # tr R_0 = 1 over all blocks
        chols, logdet, y, d, factor, Hs = evaluate(theta)
        mu = d / K_total
        lower, upper, best = 0.0, np.inf, y
        steps = 0
        parts: tuple[np.ndarray, ...] | None = None
        moves = 0  # Newton steps taken (the others only lowered mu)
        centred = True  # the starting point's map is checked too
        while steps < self.max_steps:
            steps += 1
            lo = float(np.sqrt(max(d, 0.0)))
            lower = max(lower, lo)
            if centred and np.sqrt(d + mu * K_total) - lo <= 10.0 * self.tol * max(red.floor, lo):
                # the least-squares map of a centred point is near the central path's primal point: its exact
                # norm is the upper bound (off the path the map is poor and its norm is not worth computing)
                norm = red.exact_norm(y)
                if norm < upper:
                    upper, best = norm, y
                if upper - lower <= self.tol * max(red.floor, lower):
                    break
            centred = False
            if parts is None:  # the derivatives at theta; a change of mu alone reuses them
                Ys = [sla.cho_solve(c, np.eye(b.K)) for c, b in zip(chols, blocks)]
                D = np.hstack([b.mixed(H) for b, H in zip(blocks, Hs)])
                # D^T G^-1 D / 2 with G = c^T c (upper Cholesky factor c): c^-T D, then its Gram
                scaled = sla.solve_triangular(factor[0], D, trans="T", lower=factor[1], check_finite=False)
                parts = (np.concatenate([b.lag_sums(H.T @ H) for b, H in zip(blocks, Hs)]),
                         np.concatenate([b.lag_sums(Yb) for b, Yb in zip(blocks, Ys)]),
                         (scaled.T @ scaled) / 2.0,
                         sla.block_diag(*[b.logdet_hessian(Yb) for b, Yb in zip(blocks, Ys)]))
                del scaled, D, Ys
            grad = parts[0] + mu * parts[1]
            newton = parts[2] + mu * parts[3]
            ridge = 1e-14 * float(np.trace(newton)) / m_total
            while True:
                try:
                    nf = sla.cho_factor(newton + ridge * np.eye(m_total))
                    break
                except np.linalg.LinAlgError:
                    ridge *= 100.0
            a, b_ = sla.cho_solve(nf, grad), sla.cho_solve(nf, trace_row)
            step = a - (trace_row @ a) / (trace_row @ b_) * b_  # keeps tr R_0 = 1
            decrement = float(np.sqrt(max(step @ newton @ step, 0.0) / mu))
            if decrement < 1.0:
                centred = True
                mu *= self.shrink
                continue
            moves += 1
            merit = d + mu * logdet
            slope = float(grad @ step)
            t = 1.0
            while t > 1e-10:
                trial = theta + t * step
                try:  # positive definite, or the step left the cone
                    state = evaluate(trial)
                except np.linalg.LinAlgError:
                    state = None
                if state is not None and state[3] + mu * state[1] >= merit + 0.01 * t * slope:
                    break
                t /= 2.0
            else:
                raise PathDeclined(f"the dual barrier line search stalled (lower {lower:.10g}, upper {upper:.10g})")
            theta = trial
            chols, logdet, y, d, factor, Hs = state
            parts = None
        if not upper - lower <= self.tol * max(red.floor, lower):
            raise PathDeclined(f"the dual barrier did not close the gap in {self.max_steps} Newton steps "
                               f"(lower {lower:.10g}, upper {upper:.10g})")
        return self._finish(problem, red, best, upper, lower, started,
                            {"hinf_iterations": steps, "hinf_newton_steps": moves, "hinf_barrier_mu": mu})
