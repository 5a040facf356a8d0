r"""Exact H-infinity synthesis with a duality certificate: ``"hinf-modal"`` and ``"hinf-dual-barrier"``.

Both paths solve a single :class:`~slspy.sls.HInf` objective, return the exact
norm of the returned map as the objective value and a lower bound from a dual
certificate, and decline (:class:`~slspy.synthesis.core.paths.PathDeclined`)
when the gap does not close, so that the plain bounded-real LMI runs.
:class:`HInfDualBarrierPath` (any plant, any linear equalities such as
locality; see its docstring) follows the central path of the block Toeplitz
dual. :class:`HInfModalPath`, described here, is for plants that decouple.

For a state-feedback plant whose matrices are all simultaneously diagonal in
the eigenbasis of a symmetric ``A`` (the paper's chain is one), the
H-infinity problem :math:`\min \|(C_1\Phi_x + D_{12}\Phi_u)B_1\|_\infty` over
the achievable FIR maps splits exactly into one scalar problem per mode.

Conditions (checked by :meth:`HInfModalPath.accepts` to ``1e-12`` relative):
``A = A^T`` (``A = V \Lambda V^T``), ``B_2 = b I`` with ``b != 0``,
``B_1 B_1^T = \beta^2 I``, ``C_1^T C_1 = c_x^2 I``, ``D_{12}^T D_{12} = c_u^2 I``,
``C_1^T D_{12} = 0``, ``D_{11} = 0`` (for the weights the objective uses), a
single :class:`~slspy.sls.HInf` objective (possibly scaled) and no constraint
but the built-in state-feedback achievability (no locality, no supports).

**Upper bound.** With :math:`\Phi_x = V \operatorname{diag}(\varphi_i) V^T`,
:math:`\Phi_u = V \operatorname{diag}(\psi_i) V^T`,
:math:`G^H G = \beta^2 V \operatorname{diag}(c_x^2 |\varphi_i|^2 + c_u^2 |\psi_i|^2) V^T`
(the cross terms vanish as :math:`C_1^T D_{12} = 0`), so
:math:`\|G\|_\infty = \beta \max_i \|[c_x \varphi_i;\ c_u \psi_i]\|_\infty`. Each
mode's scalar pair obeys :math:`z\varphi_i = \lambda_i \varphi_i + b\,\psi_i + 1`
(:math:`\varphi_i[0] = \psi_i[0] = 0`, zero beyond ``T``); its free part is
``psi_i[1..T-1]``. Each scalar problem is solved by the bounded-real LMI of
:func:`~slspy.synthesis.sls.norms.fir_hinf_epigraph` (size ``T + 3``) with
Clarabel; of its solution and the deadbeat response (:math:`\varphi_i = z^{-1}`)
the one of smaller exact norm (:func:`~slspy.synthesis.sls.hinf.peaks.fir_hinf_peaks`)
is kept. The returned value is that exact norm, the maximum over the modes.

**Lower bound.** For any achievable pair and a unit eigenvector :math:`v_i`,
:math:`\|G\|_\infty \ge \|G v_i\|_\infty \ge \beta\,\|[c_x v_i^T\Phi_x v_i;\ c_u v_i^T\Phi_u v_i]\|_\infty`,
and :math:`(v_i^T \Phi_x v_i, v_i^T \Phi_u v_i)` is an achievable scalar pair of
mode ``i``, so the optimum is at least every mode's scalar optimum; a lower
bound on that comes from the scalar LMI's dual through
:func:`~slspy.synthesis.sls.hinf.certificate.toeplitz_dual_bound` (valid whatever
the solver's accuracy). The path returns when
``upper - lower <= tol * max(1, lower)`` and declines
(:class:`~slspy.synthesis.core.paths.PathDeclined`) otherwise, or when the
assembled maps miss the problem's own achievability equations.

``result.info`` carries ``hinf_lower_bound``, ``hinf_upper_bound``,
``hinf_gap``, ``hinf_iterations`` (Clarabel's interior-point iterations over
all modes), ``hinf_modes`` (distinct eigenvalues solved) and ``hinf_worst_mode``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from slspy._validation import check_numeric
from slspy.exceptions import InvalidValueError
from slspy.synthesis.core.equations import equality_residual
from slspy.synthesis.core.paths import Cost, PathDeclined, Solution, SolvePath
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.sls.constraints import StateFeedbackAchievability
from slspy.synthesis.sls.hinf.certificate import toeplitz_dual_bound
from slspy.synthesis.sls.hinf.lmi import solve_fir_hinf_lmi
from slspy.synthesis.sls.hinf.peaks import fir_hinf_peaks
from slspy.synthesis.sls.hinf.reduction import MAX_DENSE_STATES, hinf_term

__all__ = ["HInfModalPath", "scalar_mode_map"]


def scalar_mode_map(lam: float, b: float, cx: float, cu: float, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    r"""``(J, g0)`` with ``vec(g) = J q + g0`` the map ``[c_x \varphi; c_u \psi]`` of one mode, ``q = \psi[1..T-1]``.

    :math:`\varphi[0] = \psi[0] = 0`, :math:`\varphi[1] = 1`,
    :math:`\varphi[t+1] = \lambda\varphi[t] + b\,\psi[t]` (``t = 1..T-1``) and
    :math:`\psi[T] = -\lambda\varphi[T] / b`: the scalar achievability
    :math:`z\varphi = \lambda\varphi + b\psi + 1` of FIR maps of horizon ``T``.
    The map has shape ``(T+1, 2, 1)`` (C order).

    Examples
    --------
    >>> J, g0 = scalar_mode_map(0.5, 1.0, 1.0, 1.0, 2)
    >>> g = (J @ [-0.5] + g0).reshape(3, 2)  # the deadbeat response psi[1] = -lambda / b
    >>> g.tolist()
    [[0.0, 0.0], [1.0, -0.5], [0.0, 0.0]]
    """
    from slspy._validation import as_count

    T = as_count(horizon, "horizon", minimum=1)
    for label, value in (("lam", lam), ("b", b), ("cx", cx), ("cu", cu)):
        check_numeric(value, label)
        if not np.isfinite(value):
            raise InvalidValueError(f"{label} must be finite; got {value!r}.")
    if b == 0:
        raise InvalidValueError("b must be non-zero (with B2 = 0 the mode cannot be controlled).")
    q = max(T - 1, 0)
    phi = np.zeros((T + 1, q + 1))  # column q: the constant part
    psi = np.zeros((T + 1, q + 1))
    phi[1, q] = 1.0
    for t in range(1, T):
        psi[t, t - 1] = 1.0
        phi[t + 1] = lam * phi[t] + b * psi[t]
    psi[T] = -lam * phi[T] / b
    g = np.stack([cx * phi, cu * psi], axis=1)  # (T+1, 2, q+1)
    flat = g.reshape(2 * (T + 1), q + 1)
    return flat[:, :q], flat[:, q].copy()


def _scalar(matrix: np.ndarray, target: np.ndarray) -> float | None:
    """``c`` with ``matrix == c * target`` to 1e-12 relative (``target`` a Gram or identity), else ``None``."""
    scale = float(np.max(np.abs(matrix))) if matrix.size else 0.0
    c = float(np.trace(matrix) / np.trace(target)) if target.size else 0.0
    if np.max(np.abs(matrix - c * target), initial=0.0) > 1e-12 * max(scale, 1e-300) and scale > 0:
        return None
    return c



class HInfModalPath(SolvePath):
    r"""A single :class:`~slspy.sls.HInf` objective on a modally decoupled state-feedback plant (see the module).

    Parameters
    ----------
    tol : float, default 1e-7
        Return when ``upper - lower <= tol * max(1, lower)`` (upper: the exact
        norm of the returned map; lower: the scalar duality certificate);
        otherwise decline.
    """

    name = "hinf-modal"
    family = "cvxpy"
    #: first whenever it accepts: exact, and it solves LMIs of size T + 3 only (the generic cvxpy path's fitted
    #: model counts only the map variables, not the LMI's Gram matrix, so it underestimates every HInf problem by
    #: orders of magnitude, benchmarks/hinf.py)
    rank = -40

    #: ``seconds = a + b * N ** 3 + c * n``, ``N = (T + 3)(T + 4) / 2`` the entries of one mode's LMI (of size
    #: ``T + 3``; usually one or two modes are solved), then ``n`` modes are assembled; Clarabel keeps about
    #: ``52 N^2`` bytes for it (measured at T = 40..160, 2 shared cores)
    model = (0.05, 8e-10, 2e-3)

    def __init__(self, *, tol: float = 1e-7) -> None:
        check_numeric(tol, "tol")
        if not isinstance(tol, (int, float, np.floating)) or not 0 < float(tol) < 1:
            raise InvalidValueError(f"tol must be a number in (0, 1); got {tol!r}.")
        self.tol = float(tol)

    def _structure(self, problem: SynthesisProblem) -> dict[str, Any] | str:
        """The scalars of the decoupling, or why the plant does not decouple."""
        system = problem.system
        if not getattr(system, "state_feedback", False):
            return "the modal H-infinity path is for state feedback"
        if system.n_states > MAX_DENSE_STATES:
            return (f"the plant has {system.n_states} states, above {MAX_DENSE_STATES}: the modal path compares "
                    "dense matrices and diagonalizes A")
        term = hinf_term(problem)
        if isinstance(term, str):
            return term
        for con in problem.constraints:
            if not (isinstance(con, StateFeedbackAchievability) and con.column_separable):
                return (f"constraint {con!r} is not the built-in state-feedback achievability (the modes decouple "
                        "only without locality or other supports)")
        module, alpha = term
        weights = getattr(module, "weights", {})
        d = system.dense

        def pick(name: str) -> np.ndarray:
            value = weights.get(name)
            return d(name) if value is None else np.asarray(value, dtype=float)

        try:
            A, B2, B1, C1, D12, D11 = (pick(k) for k in ("A", "B2", "B1", "C1", "D12", "D11"))
        except (TypeError, ValueError):
            return "the objective's weights are not numeric matrices"
        n = A.shape[0]
        if not np.allclose(A, A.T, rtol=0.0, atol=1e-12 * max(1.0, float(np.max(np.abs(A), initial=0.0)))):
            return "A is not symmetric (the modes are the eigenvectors of a symmetric A)"
        eye = np.eye(n)
        if B2.shape != (n, n) or (bb := _scalar(B2, eye)) is None or bb == 0.0:
            return "B2 is not a non-zero multiple of the identity"
        if B1.shape[0] != n or (beta2 := _scalar(B1 @ B1.T, eye)) is None or not beta2 > 0:
            return "B1 B1' is not a positive multiple of the identity"
        if C1.shape[1] != n or D12.shape != (C1.shape[0], n):
            return "C1 and D12 do not have n columns and the same rows"
        cx2, cu2 = _scalar(C1.T @ C1, eye), _scalar(D12.T @ D12, eye)
        if cx2 is None or cu2 is None:
            return "C1' C1 or D12' D12 is not a multiple of the identity"
        if np.max(np.abs(C1.T @ D12), initial=0.0) > 1e-12 * max(1.0, cx2, cu2):
            return "C1' D12 is not zero (state and input penalties are coupled)"
        if D11.size and np.max(np.abs(D11)) > 0:
            return "D11 is not zero"
        return {"A": A, "b": bb, "beta": float(np.sqrt(beta2)), "cx": float(np.sqrt(max(cx2, 0.0))),
                "cu": float(np.sqrt(max(cu2, 0.0))), "alpha": alpha, "n": n, "module": problem.objectives[0]}

    def accepts(self, problem: SynthesisProblem) -> str | None:
        found = self._structure(problem)
        if isinstance(found, str):
            return found
        if problem.solver is not None and problem.solver.upper() != "CLARABEL":
            return f"solver={problem.solver!r} was requested; this path runs Clarabel on one small LMI per mode"
        if problem.solver_options:
            return "solver_options were given; this path sets Clarabel's tolerances itself"
        return None

    def estimate(self, problem: SynthesisProblem) -> Cost:
        a, b, c = self.model
        n = problem.system.n_states
        T = problem.horizon
        entries = (T + 3.0) * (T + 4.0) / 2.0
        seconds = a + b * entries**3 + c * n
        return Cost(seconds=seconds, memory=problem.algorithm.mask_bytes(problem) + 40.0 * problem.n_entries
                    + 8.0 * n * n + 52.0 * entries * entries + 16.0 * (T + 1.0) * n * n)

    def solve(self, problem: SynthesisProblem) -> Solution:
        started = time.perf_counter()
        found = self._structure(problem)
        if isinstance(found, str):  # accepts said yes: only a changed problem gets here
            raise PathDeclined(found)
        T = problem.horizon
        lam, V = np.linalg.eigh((found["A"] + found["A"].T) / 2)
        b, cx, cu, beta = found["b"], found["cx"], found["cu"], found["beta"]
        module = found["module"]
        keys = np.round(lam, 12)
        distinct, inverse = np.unique(keys, return_inverse=True)
        shape = (T + 1, 2, 1)
        maps = [scalar_mode_map(float(value), b, cx, cu, T) for value in distinct]
        chosen = []  # per mode: the free part q of its current response, deadbeat first
        for value, (J, _) in zip(distinct, maps):
            q = np.zeros(J.shape[1])
            if q.size:
                q[0] = -float(value) / b  # psi[1] = -lambda / b: phi = z^-1, psi = -(lambda / b) z^-1
            chosen.append(q)
        norms = np.array([fir_hinf_peaks((J @ q + g0).reshape(shape), all_peaks=False)[0]
                          for (J, g0), q in zip(maps, chosen)])
        solved = np.zeros(distinct.size, dtype=bool)
        lower, worst, iterations = 0.0, int(np.argmax(norms)), 0
        while True:
            # only a mode whose response is above the certified lower bound can hold the gap open
            open_ = np.flatnonzero(~solved & (beta * (norms - lower) > self.tol * max(1.0, beta * lower)))
            if open_.size == 0:
                break
            k = int(open_[np.argmax(norms[open_])])
            solved[k] = True
            J, g0 = maps[k]
            if J.shape[1]:
                y, lags, its = solve_fir_hinf_lmi(J, g0, shape)
                iterations += its
                bound = toeplitz_dual_bound(J, g0, shape, lags)[0]
                norm = fir_hinf_peaks((J @ y + g0).reshape(shape), all_peaks=False)[0]
                if norm < norms[k]:
                    norms[k], chosen[k] = norm, y
            else:  # T = 1: the response is fixed, its norm is its own lower bound
                bound = norms[k]
            if bound > lower:
                lower, worst = bound, k
        upper = float(np.max(norms))
        coef = np.zeros((distinct.size, T + 1, 2))  # per mode: phi, psi themselves (cx or cu may be zero)
        for k, value in enumerate(distinct):
            Ju, gu = scalar_mode_map(float(value), b, 1.0, 1.0, T)
            coef[k] = (Ju @ chosen[k] + gu).reshape(T + 1, 2)
        lower *= beta
        upper *= beta
        if not upper - lower <= self.tol * max(1.0, lower):
            raise PathDeclined(f"the modal certificate did not close (lower {lower:.10g}, upper {upper:.10g})")
        modal = coef[inverse]  # (n, T+1, 2)
        px = np.einsum("ik,kt,jk->tij", V, modal[:, :, 0], V)
        pu = np.einsum("ik,kt,jk->tij", V, modal[:, :, 1], V)
        phi = problem.variables
        v = np.zeros(phi.n_variables)
        for name, full in (("x", px), ("u", pu)):
            fmap = phi[name]
            v[fmap.offset:fmap.offset + fmap.size] = full[fmap.mask]
        E, e = problem.stacked_equalities()
        if E.shape[0] and equality_residual(E, e, v) > problem.equality_tolerance:
            raise PathDeclined("the assembled modal maps miss the problem's achievability equations")
        phi.set_value(v)
        info: dict[str, Any] = {"n_variables": phi.n_variables}
        for mod in problem.modules:
            if mod is not module:
                info.update(mod.report(phi))
        # HInf.report would grid the whole map; its norm is the modes' maximum, computed exactly above
        info["hinf_norm"] = upper
        info.update({"hinf_lower_bound": lower, "hinf_upper_bound": upper, "hinf_gap": upper - lower,
                     "hinf_iterations": iterations, "hinf_modes": int(distinct.size),
                     "hinf_modes_solved": int(solved.sum()),
                     "hinf_worst_mode": float(distinct[worst]), "hinf_tolerance": self.tol})
        return Solution(maps=problem.algorithm.read_maps(phi), value=found["alpha"] * upper,
                        solver="Clarabel-hinf-modal", solve_time=time.perf_counter() - started,
                        built_at=started, info=info, variables=phi)


# -- the dual barrier method (any single HInf objective with linear equalities) ----------------------------


