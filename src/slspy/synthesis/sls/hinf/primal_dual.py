r"""Exact H-infinity synthesis by a primal-dual interior-point method on the Toeplitz dual: ``"hinf-primal-dual"``.

The problem is the one :class:`~slspy.synthesis.sls.hinf.dual_barrier.HInfDualBarrierPath`
solves (a single :class:`~slspy.sls.HInf` objective, any linear equalities such
as locality), written as the pair

.. math::

   \text{(P)}\quad \min_{\lambda, y, P} \lambda \quad\text{s.t.}\quad
   S = \lambda E_0 - \mathcal G_y^\top \mathcal G_y - L(P) \succeq 0, \qquad
   \text{(D)}\quad \max_{\theta} d(\theta) \quad\text{s.t.}\quad Z(\theta) \succeq 0,\ \operatorname{tr} R_0 = 1,

with :math:`\mathcal G_y = [G_0 \dots G_T]` (``vec G = J y + g_0``, oriented so that
``s = min(rows, cols)`` is the side of the dual), ``L(P) = E_1^\top P E_1 - E_2^\top P E_2``
the bounded-real multiplier, ``Z(\theta)`` the block Toeplitz matrix of the lags
``R_0 .. R_T`` and :math:`d(\theta) = \min_y \operatorname{tr}(\mathcal G_y Z \mathcal G_y^\top)`.
(P) says :math:`\|G_y\|_\infty^2 \le \lambda`; (D) is its Lagrange dual, and any
positive definite Toeplitz ``Z`` with unit trace certifies :math:`\sqrt{d(\theta)}`
as a lower bound on the optimum.

**Eliminating P.** The block Toeplitz matrices are exactly the orthogonal
complement of the range of ``L``, so the primal equality reads
:math:`T^*(S + \mathcal G_y^\top \mathcal G_y - \lambda E_0) = 0` (``T^*`` the adjoint of
``\theta \mapsto Z(\theta)``, the sums along the block diagonals): the iterate is
``(theta, y, lambda, S)`` with ``S`` a full symmetric matrix and ``P`` never formed.

**The step.** Nesterov-Todd scaling ``W`` (``W Z W = S``) and the linearized
central path ``S + \Delta S + W \Delta Z W = \sigma\mu Z^{-1}`` (Todd, Toh and
Tütüncü's form of the NT direction) give, after eliminating ``\Delta S`` and
``\Delta y``, one dense system in ``\Delta\theta``:

.. math::

   \big(T^*(W \otimes W) T + D^\top (2G)^{-1} D\big)\,\Delta\theta + t\,\Delta\lambda
   = T^*(\sigma\mu Z^{-1} - S) + r_p - D^\top (2G)^{-1} r_y, \qquad t^\top \Delta\theta = 0,

where ``G`` is the least-squares Gram :math:`\sum_i J_i^\top Z J_i`, ``D`` the
derivative of the least-squares gradient in ``theta`` and ``r_p``, ``r_y`` the
primal and stationarity residuals (the method is infeasible-start). Each
iteration takes Mehrotra's predictor (``sigma = 0``), sets
``sigma = (mu_aff / mu)^3`` and solves again with the second-order term
:math:`-\operatorname{sym}(\Delta S_{\mathrm{aff}} \Delta Z_{\mathrm{aff}} Z^{-1})`
on the same factorization; one step length for all variables,
``step_fraction`` of the way to the boundary of either cone.

**Stopping rule and certificate.** The upper bound is the exact norm
(:func:`~slspy.synthesis.sls.hinf.peaks.fir_hinf_peaks`) of the map of the
current ``y``, computed once :math:`\sqrt{\lambda}` is within the tolerance of the lower
bound :math:`\sqrt{d(\theta)}`; the path returns when
``upper - lower <= tol * max(floor, lower)``, so the returned value is the exact norm of the
returned map and within ``tol`` (relative) of the optimum whatever the scale of the map
(``floor``, ``1e-6`` times the largest column of ``J`` and at most 1, only matters for an
optimum near zero). After ``max_iterations``, a step shorter than ``1e-8``, steps
below 0.2 for eight iterations (after the fifteenth; a least-squares Gram that
turns singular at the optimum) or a factorization that fails, it declines
(:class:`~slspy.synthesis.core.paths.PathDeclined`) and the next path answers. A
mirror-reduced solve whose steps stay short (one symmetry block inactive at the
optimum) is restarted once without the reduction (``info["hinf_symmetry_restart"]``).

Cost per iteration: the same products as one Newton step of the dual
barrier (the ``m x m`` system, ``m = s (s+1)/2 + T s^2``), two solves with
its factorization and a few ``K x K`` eigen decompositions (``K = (T+1) s``);
14 iterations on the paper's chain with locality against the barrier's 47 Newton
steps and their line searches.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from slspy._validation import as_count, as_flag
from slspy.synthesis.core.paths import Cost, PathDeclined, Solution
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.sls.hinf.barrier import barrier_bytes
from slspy.synthesis.sls.hinf.dual_barrier import HInfDualBarrierPath
from slspy.synthesis.sls.hinf.mirror import mirror_basis
from slspy.synthesis.sls.hinf.reduction import as_fraction, hinf_term, map_size

__all__ = ["HInfPrimalDualPath"]


def _factors(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(C, C^{-1})`` for the lower Cholesky factor ``C`` of ``X`` (LinAlgError when ``X`` is not definite)."""
    import scipy.linalg as sla

    C = np.linalg.cholesky(X)
    return C, sla.solve_triangular(C, np.eye(X.shape[0]), lower=True, check_finite=False)


def _max_step(inv_factor: np.ndarray, dX: np.ndarray) -> float:
    """The largest ``a`` with ``X + a dX`` positive semidefinite, from ``C^{-1}`` of ``X`` (``inf`` if none)."""
    low = float(np.linalg.eigvalsh(inv_factor @ dX @ inv_factor.T)[0])
    return np.inf if low >= 0.0 else -1.0 / low


def _sym(M: np.ndarray) -> np.ndarray:
    return 0.5 * (M + M.T)


class HInfPrimalDualPath(HInfDualBarrierPath):
    r"""A single :class:`~slspy.sls.HInf` objective by a primal-dual interior-point method (exact, certified).

    See the module for the method. It accepts what ``"hinf-dual-barrier"``
    accepts (it shares its reduction, mirror symmetry and size limit) and
    ranks before it.

    Parameters
    ----------
    tol : float, default 1e-6
        Relative gap at which the path returns.
    max_iterations : int, default 60
        Interior-point iterations before it declines.
    step_fraction : float, default 0.95
        Fraction of the way to the boundary of the cones that a step may go.
    max_parameters : int, default 6000
        Largest number ``m`` of dual parameters accepted (the system is dense ``m x m``).
    symmetry : bool, default True
        Exploit the plant's mirror symmetry as ``"hinf-dual-barrier"`` does.
    """

    name = "hinf-primal-dual"
    #: before the dual barrier (same problems, 14 iterations against its 47 Newton steps and their line searches)
    rank = -30

    #: seconds per 1e9 multiply-adds (one thread), and iterations (chains of 4 to 20 states with locality, T = 20)
    model = (0.05, 14)

    def __init__(self, *, tol: float = 1e-6, max_iterations: int = 60, step_fraction: float = 0.95,
                 max_parameters: int = 6000, symmetry: bool = True) -> None:
        self.symmetry = as_flag(symmetry, "symmetry")
        self.tol, self.step_fraction = as_fraction(tol, "tol"), as_fraction(step_fraction, "step_fraction")
        self.max_iterations = as_count(max_iterations, "max_iterations", minimum=1)
        self.max_parameters = as_count(max_parameters, "max_parameters", minimum=1)

    def estimate(self, problem: SynthesisProblem) -> Cost:
        taps, r, s, _ = self._sizes(problem)
        sides = [s]
        rows = [r]
        # the two mirror halves, when the plant has the symmetry (checked on the plant's matrices, small ones only)
        if self.symmetry and s <= 200:
            found = self._plant_mirror(problem, hinf_term(problem)[0])  # type: ignore[index]
            if found is not None:
                pz, pw = found
                rows_, cols_ = map_size(hinf_term(problem)[0], problem.system)  # type: ignore[index]
                side, other = (pw, pz) if cols_ <= rows_ else (pz, pw)
                plus, plus_other = int(mirror_basis(side)[1]), int(mirror_basis(other)[1])
                sides, rows = [plus, s - plus], [plus_other, r - plus_other]
        T = problem.horizon
        m = float(sum(b * (b + 1) / 2 + T * b * b for b in sides if b))
        p = float(max(problem.n_variables_estimate, 1)) / 3.0  # about a third survive the elimination
        pb = p / len(sides)  # the mirror-invariant maps: about half of them
        # per iteration: the Newton factorization and its Schur part, log det's Hessian at W, the Gram and D
        flops = m**3 / 3.0 + pb * pb * m + m * m * pb
        for b, rb in zip(sides, rows):
            K = taps * b
            flops += 2.0 * taps**4 * b**4 + rb * K * K * pb + K * rb * pb * pb + 2.0 * b * pb * rb * taps * K
        per_gflop, iterations = self.model
        seconds = 0.1 + iterations * per_gflop * flops / 1e9 + 2e-9 * p**3  # and the elimination, the symmetry
        # memory: each block's derivatives, the whole m x m system (three copies), the iterate's K x K matrices
        # (S, W, Z^-1, the factors and the steps) and J, densified when reduced
        memory = problem.algorithm.mask_bytes(problem) + 8.0 * 3.0 * m * m + 8.0 * 2.0 * r * taps * s * p
        for b, rb in zip(sides, rows):
            mb = b * (b + 1) / 2 + T * b * b
            memory += barrier_bytes(taps, rb, b, int(pb)) - 8.0 * 3.0 * mb * mb + 8.0 * 14 * (taps * b)**2
        return Cost(seconds=seconds, memory=memory)

    def _solve(self, problem: SynthesisProblem) -> Solution:
        started = time.perf_counter()
        red = self._prepare(problem)
        try:
            return self._iterate(problem, red, started, may_stall=red.Nsym is not None)
        except _Stalled:
            # Seen when one mirror block is inactive at the optimum (its Z tends to zero and the least-squares
            # Gram of the variables only it sees becomes singular): the unreduced problem converges.
            red = self._prepare(problem, symmetry=False)
            return self._iterate(problem, red, started, may_stall=False, extra={"hinf_symmetry_restart": True})

    def _iterate(self, problem: SynthesisProblem, red: Any, started: float, *, may_stall: bool,
                 extra: dict[str, Any] | None = None) -> Solution:
        """The interior-point iterations on a reduced problem; ``_Stalled`` when ``may_stall`` and the steps
        stay short (below 0.2 for five iterations after the tenth), a decline when they stay short for eight
        after the fifteenth."""
        tol = self.tol
        short = 0
        try:
            it = _Iterate.start(red.blocks)
        except np.linalg.LinAlgError as exc:
            raise PathDeclined(f"the primal-dual start is not definite ({exc})") from None
        lower, upper, best, checks, step = 0.0, np.inf, it.y, 0, 1.0
        for iteration in range(1, self.max_iterations + 1):
            try:
                d = it.dual_value()
                lower = max(lower, float(np.sqrt(max(d, 0.0))))
                if np.sqrt(max(it.lam, 0.0)) - lower <= 0.5 * tol * max(red.floor, lower):
                    # the primal objective says the gap is closed: the exact norm of the map decides
                    checks += 1
                    norm = red.exact_norm(it.y)
                    if norm < upper:
                        upper, best = norm, it.y
                    if upper - lower <= tol * max(red.floor, lower):
                        break
                newton = _Newton(it)
            except np.linalg.LinAlgError as exc:
                raise PathDeclined(f"a factorization failed in iteration {iteration} ({exc}; lower {lower:.10g}, "
                                   f"upper {upper:.10g})") from None
            # Mehrotra: the affine step says how far mu can fall; the corrector solves with its second-order term
            affine = newton.direction([-S for S in it.S], self.step_fraction)
            mu_aff = sum(float(np.vdot(S + affine.step * dS, Z + affine.step * dZ))
                         for S, Z, dS, dZ in zip(it.S, it.Z, affine.dS, affine.dZ)) / it.K
            sigma = min(1.0, max(mu_aff, 0.0) / newton.mu) ** 3
            rhs = [sigma * newton.mu * Y - S - _sym(dS @ dZ @ Y)
                   for S, Y, dS, dZ in zip(it.S, newton.Y, affine.dS, affine.dZ)]
            move = newton.direction(rhs, self.step_fraction)
            step = move.step
            if not (np.isfinite(step) and step > 1e-8):
                if may_stall:
                    raise _Stalled
                raise PathDeclined(f"the primal-dual step stalled in iteration {iteration} (lower {lower:.10g}, "
                                   f"upper {upper:.10g})")
            short = short + 1 if step < 0.2 else 0
            if may_stall and iteration > 10 and short >= 5:
                raise _Stalled
            if iteration > 15 and short >= 8:  # a singular Gram at the optimum: the barrier copes better
                raise PathDeclined(f"the primal-dual steps stayed below 0.2 for 8 iterations (lower {lower:.10g}, "
                                   f"upper {upper:.10g})")
            it = it.moved(move)
        else:
            raise PathDeclined(f"the primal-dual method did not close the gap in {self.max_iterations} iterations "
                               f"(lower {lower:.10g}, upper {upper:.10g})")
        return self._finish(problem, red, best, upper, lower, started,
                            {"hinf_iterations": iteration, "hinf_norm_checks": checks, "hinf_last_step": step,
                             "hinf_symmetry_restart": False, **(extra or {})})


class _Stalled(Exception):
    """The steps of a symmetry-reduced solve stay short: retry without the reduction."""


class _Iterate:
    """One primal-dual point ``(theta, y, lambda, S)`` and what follows from ``theta`` (``Z``, the least squares)."""

    def __init__(self, blocks: list[Any], theta: np.ndarray, y: np.ndarray, lam: float, S: list[np.ndarray]) -> None:
        import scipy.linalg as sla

        self.blocks, self.theta, self.y, self.lam, self.S = blocks, theta, y, lam, S
        self.offsets = np.cumsum([0] + [b.m for b in blocks])
        self.K = sum(b.K for b in blocks)
        self.Z = [b.toeplitz(x) for b, x in zip(blocks, self.split(theta))]
        parts = [b.quadratic(Z) for b, Z in zip(blocks, self.Z)]
        self.gram = sum(p[0] for p in parts)
        self.lin = sum(p[1] for p in parts)
        self.const = float(sum(p[2] for p in parts))
        self.gram_factor = sla.cho_factor(self.gram, check_finite=False)

    @classmethod
    def start(cls, blocks: list[Any]) -> _Iterate:
        """``R_0 = I / s`` shared by the blocks, ``y`` its least-squares minimizer, ``S = mu Z^{-1}``."""
        theta = np.concatenate([b.start() for b in blocks]) / len(blocks)  # tr R_0 = 1 over all blocks
        first = cls(blocks, theta, np.zeros(blocks[0].p), 0.0, [])
        y = first.least_squares()
        d = first.dual_value()
        mu = max(d, 1e-300) / first.K
        return cls(blocks, theta, y, d + mu * first.K, [mu * np.linalg.inv(Z) for Z in first.Z])

    def split(self, theta: np.ndarray) -> list[np.ndarray]:
        return [theta[self.offsets[i]:self.offsets[i + 1]] for i in range(len(self.blocks))]

    def least_squares(self) -> np.ndarray:
        import scipy.linalg as sla

        return -sla.cho_solve(self.gram_factor, self.lin, check_finite=False)

    def dual_value(self) -> float:
        """``d(theta)``, the least-squares value: a lower bound on the squared optimum (``Z`` definite)."""
        return float(self.const + self.lin @ self.least_squares())

    def moved(self, move: _Direction) -> _Iterate:
        a = move.step
        return _Iterate(self.blocks, self.theta + a * move.dtheta, self.y + a * move.dy, self.lam + a * move.dlam,
                        [S + a * dS for S, dS in zip(self.S, move.dS)])


class _Direction:
    def __init__(self, dtheta: np.ndarray, dy: np.ndarray, dlam: float, dZ: list[np.ndarray], dS: list[np.ndarray],
                 step: float) -> None:
        self.dtheta, self.dy, self.dlam, self.dZ, self.dS, self.step = dtheta, dy, dlam, dZ, dS, step


class _Newton:
    """The linearization at an iterate: NT scaling, the residuals and the factored system in ``Delta theta``."""

    def __init__(self, it: _Iterate) -> None:
        import scipy.linalg as sla

        self.it = it
        blocks = it.blocks
        H = [b.response(it.y) for b in blocks]
        self.r_y = 2.0 * (it.gram @ it.y + it.lin)
        e0 = [_first_block(b.K, b.s) for b in blocks]
        self.r_p = np.concatenate([b.lag_sums(S + h.T @ h - it.lam * e) for b, S, h, e in zip(blocks, it.S, H, e0)])
        self.mu = sum(float(np.vdot(S, Z)) for S, Z in zip(it.S, it.Z)) / it.K
        fz = [_factors(Z) for Z in it.Z]
        self.inv_z = [f[1] for f in fz]
        self.inv_s = [_factors(S)[1] for S in it.S]
        self.Y, self.W = [], []
        for S, (c, ci) in zip(it.S, fz):  # Z = c c^T
            ev, V = np.linalg.eigh(_sym(c.T @ S @ c))
            root = (V * np.sqrt(np.maximum(ev, 0.0))) @ V.T
            self.W.append(_sym(ci.T @ root @ ci))  # the NT scaling point: W Z W = S
            self.Y.append(ci.T @ ci)
        self.D = np.hstack([b.mixed(h) for b, h in zip(blocks, H)])
        gf = it.gram_factor
        scaled = sla.solve_triangular(gf[0], self.D, trans="T", lower=gf[1], check_finite=False)
        system = sla.block_diag(*[b.logdet_hessian(W) for b, W in zip(blocks, self.W)])
        system += (scaled.T @ scaled) / 2.0
        del scaled
        self.factor = sla.cho_factor(system, check_finite=False)
        del system
        self.trace_row = np.concatenate([b.trace_row for b in blocks])
        self.n_trace = sla.cho_solve(self.factor, self.trace_row, check_finite=False)
        self.ry_term = self.D.T @ sla.cho_solve(gf, self.r_y, check_finite=False) / 2.0

    def direction(self, rhs: list[np.ndarray], fraction: float) -> _Direction:
        """The step for the complementarity right-hand sides ``rhs`` (one per block), and its length."""
        import scipy.linalg as sla

        it = self.it
        rho = np.concatenate([b.lag_sums(R) for b, R in zip(it.blocks, rhs)]) + self.r_p - self.ry_term
        nr = sla.cho_solve(self.factor, rho, check_finite=False)
        dlam = float(self.trace_row @ nr + (self.trace_row @ it.theta - 1.0)) / float(self.trace_row @ self.n_trace)
        dtheta = nr - dlam * self.n_trace
        dy = -sla.cho_solve(it.gram_factor, self.r_y + self.D @ dtheta, check_finite=False) / 2.0
        dZ = [b.toeplitz(x) for b, x in zip(it.blocks, it.split(dtheta))]
        dS = [R - W @ dz @ W for R, W, dz in zip(rhs, self.W, dZ)]
        reach = min(min(_max_step(c, dz) for c, dz in zip(self.inv_z, dZ)),
                    min(_max_step(c, ds) for c, ds in zip(self.inv_s, dS)))
        return _Direction(dtheta, dy, dlam, dZ, dS, min(1.0, fraction * reach))


def _first_block(K: int, s: int) -> np.ndarray:
    """``E_0``: the identity on the first ``s`` coordinates of a ``K x K`` matrix."""
    e0 = np.zeros((K, K))
    e0[np.arange(s), np.arange(s)] = 1.0
    return e0
