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
the one of smaller exact norm (:func:`~slspy.synthesis.sls.hinf_cutting.fir_hinf_peaks`)
is kept. The returned value is that exact norm, the maximum over the modes.

**Lower bound.** For any achievable pair and a unit eigenvector :math:`v_i`,
:math:`\|G\|_\infty \ge \|G v_i\|_\infty \ge \beta\,\|[c_x v_i^T\Phi_x v_i;\ c_u v_i^T\Phi_u v_i]\|_\infty`,
and :math:`(v_i^T \Phi_x v_i, v_i^T \Phi_u v_i)` is an achievable scalar pair of
mode ``i``, so the optimum is at least every mode's scalar optimum; a lower
bound on that comes from the scalar LMI's dual through
:func:`~slspy.synthesis.sls.hinf_fast.toeplitz_dual_bound` (valid whatever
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
import scipy.sparse as sp

from slspy._validation import check_numeric
from slspy.exceptions import InvalidValueError, SolverError
from slspy.synthesis.core.equations import equality_residual
from slspy.synthesis.core.paths import Cost, CvxpyPath, PathDeclined, Solution, SolvePath
from slspy.synthesis.core.problem import SynthesisProblem
from slspy.synthesis.sls.constraints import StateFeedbackAchievability
from slspy.synthesis.sls.hinf_cutting import _hinf_term, _map_size, fir_hinf_peaks
from slspy.synthesis.sls.hinf_fast import HInfCertifiedPath, _ReducedLMI, toeplitz_dual_bound

__all__ = ["HInfModalPath", "HInfDualBarrierPath", "scalar_mode_map", "solve_fir_hinf_lmi"]


def _clarabel_rows(D: int) -> np.ndarray:
    """``perm[k]``: Clarabel's index (upper triangle, column-major) of SCS's svec entry ``k`` (lower, column-major)."""
    a_idx, b_idx = [], []
    for j in range(D):
        a_idx.append(np.arange(j, D))
        b_idx.append(np.full(D - j, j))
    a, b = np.concatenate(a_idx), np.concatenate(b_idx)  # entry (a, b), a >= b, in SCS order
    return a * (a + 1) // 2 + b


def solve_fir_hinf_lmi(J: Any, g0: Any, shape: tuple[int, int, int], *, tol: float = 1e-10
                       ) -> tuple[np.ndarray, np.ndarray, int]:
    r"""Minimize :math:`\|G_y\|_\infty` over ``y`` by the bounded-real LMI on Clarabel (small problems).

    ``vec(G_y) = J y + g0`` (C order over ``(tau, row, col)``, ``shape = (T+1, rows,
    cols)``); the LMI is that of :func:`~slspy.synthesis.sls.norms.fir_hinf_epigraph`
    written in ``y`` directly. Its size is ``(T+1) s + r`` (``s = min(rows, cols)``):
    meant for small maps such as one mode of a decoupled problem.

    Returns
    -------
    y : ndarray
        The minimizer.
    lags : ndarray, shape ``(T+1, s, s)``
        The dual's leading block averaged along its block diagonals: the block
        Toeplitz matrix to pass to :func:`~slspy.synthesis.sls.hinf_fast.toeplitz_dual_bound`.
    iterations : int
        Clarabel's interior-point iterations.

    Raises
    ------
    SolverError
        When Clarabel does not report a solution.

    Examples
    --------
    >>> import numpy as np
    >>> from slspy.synthesis.sls.hinf_exact import solve_fir_hinf_lmi
    >>> # G_y = 1 + y z^-1 (1 x 1): the norm 1 + |y| is smallest at y = 0
    >>> y, _, _ = solve_fir_hinf_lmi(np.array([[0.0], [1.0]]), np.array([1.0, 0.0]), (2, 1, 1))
    >>> abs(float(y[0])) < 1e-6
    True
    """
    import clarabel

    J = sp.csr_array(J, dtype=float)
    g0 = np.asarray(g0, dtype=float)
    lmi = _ReducedLMI(J, g0, shape)
    perm = _clarabel_rows(lmi.D)
    A = sp.csc_matrix(lmi.A)[np.argsort(perm)]
    b = lmi.b[np.argsort(perm)]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = tol
    settings.tol_feas = tol
    n_x = lmi.c.size
    solver = clarabel.DefaultSolver(sp.csc_matrix((n_x, n_x)), lmi.c, sp.csc_matrix(A), b,
                                    [clarabel.PSDTriangleConeT(lmi.D)], settings)
    out = solver.solve()
    status = str(out.status)
    if "Solved" not in status:
        raise SolverError(f"Clarabel did not solve the bounded-real LMI of size {lmi.D} (status {status}).")
    x = np.asarray(out.x)
    z = np.asarray(out.z)[perm]  # back to SCS's order, which _ReducedLMI.dual_lags reads
    return x[1:1 + lmi.p], lmi.dual_lags(z), int(out.iterations)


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


#: the modal path (and the mirror-symmetry check) compare dense n x n matrices: larger plants are not examined
_MODAL_MAX_STATES = 4000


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
        if system.n_states > _MODAL_MAX_STATES:
            return (f"the plant has {system.n_states} states, above {_MODAL_MAX_STATES}: the modal path compares "
                    "dense matrices and diagonalizes A")
        term = _hinf_term(problem)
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
        # The generic cvxpy path's fitted model counts only the map variables, not the LMI's Gram matrix, so it
        # underestimates every HInf problem by orders of magnitude (benchmarks/hinf.py): rank this exact path,
        # which solves LMIs of size T + 3 only, below it.
        seconds = min(seconds, 0.5 * CvxpyPath().estimate(problem).seconds)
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


#: the shifted copies of ``Z^{-1}`` that :meth:`_DualBarrier.logdet_hessian` multiplies are built in chunks of
#: at most this many bytes each
_CHUNK_BYTES = 64e6

#: blocks whose shifted copies and Hessian have at most this many entries use precomputed gathers instead
_GATHER_ENTRIES = 2_000_000


def _barrier_bytes(taps: int, r: int, s: int, p: int) -> float:
    """Peak bytes of one Newton step of :class:`_DualBarrier` (``m`` dual parameters, ``p`` reduced variables)."""
    m = s * (s + 1) / 2 + (taps - 1) * s * s
    n = taps * s * s
    K = taps * s
    # logdet_hessian's shifted copies (three at a time) hold `lags` lags each, at most _CHUNK_BYTES but at least
    # one lag; their products are (lags s^2) x (lags s^2)
    one_lag = 8.0 * taps * taps * s * s
    lags = max(1, min(taps, int(_CHUNK_BYTES // one_lag)))
    chunks = 4.0 * lags * one_lag + 8.0 * 3 * (lags * s * s) ** 2
    return 8.0 * (2 * n * n + 3 * m * m + 3 * m * p + 2 * p * p + 3 * r * taps * K + 4 * K * K) + chunks


def _least_squares(parts: list[tuple[np.ndarray, np.ndarray, float]]) -> tuple[np.ndarray, float, Any]:
    """Minimize ``sum_b (y^T G_b y + 2 b_b^T y + c_b)``: ``(y, value, Cholesky factor of sum_b G_b)``."""
    import scipy.linalg as sla

    gram = sum(part[0] for part in parts)
    lin = sum(part[1] for part in parts)
    const = float(sum(part[2] for part in parts))
    factor = sla.cho_factor(gram)
    y = -sla.cho_solve(factor, lin)
    y -= sla.cho_solve(factor, gram @ y + lin)  # one refinement step
    return y, float(const + 2.0 * lin @ y + y @ gram @ y), factor


def _involution_matching(M: np.ndarray, moved: np.ndarray, axis: int) -> np.ndarray | None:
    """The permutation ``q`` with ``moved`` equal to ``M`` with its rows (``axis=0``) or columns reordered by ``q``.

    ``moved[k] == M[q[k]]`` along ``axis``, matched exactly after rounding to 12 significant digits; ``None``
    when no such involution exists.
    """
    A, B = (M, moved) if axis == 0 else (M.T, moved.T)
    scale = max(float(np.max(np.abs(A), initial=0.0)), 1e-300)
    keys: dict[bytes, list[int]] = {}
    for i, row in enumerate(np.round(A / scale, 12) + 0.0):
        keys.setdefault(row.tobytes(), []).append(i)
    q = np.empty(A.shape[0], dtype=int)
    for k, row in enumerate(np.round(B / scale, 12) + 0.0):
        found = keys.get(row.tobytes())
        if not found:
            return None
        q[k] = found.pop(0)
    return q if np.array_equal(q[q], np.arange(q.size)) else None


def mirror_symmetry(A: Any, B1: Any, B2: Any, C1: Any, D12: Any) -> tuple[np.ndarray, np.ndarray] | None:
    r"""``(pi_z, pi_w)``: the permutations of ``z`` and ``w`` induced by reversing the state order, if it is a symmetry.

    Reversing the states (``P_x``) is a symmetry of the state-feedback map
    ``G = C_1 \Phi_x B_1 + D_{12} \Phi_u B_1`` when ``P_x A P_x^T = A`` and some permutations of the inputs,
    disturbances and regulated outputs satisfy ``P_x B_2 = B_2 P_u``, ``P_x B_1 = B_1 P_w`` and
    ``[C_1 P_x^T,\ D_{12} P_u^T] = P_z [C_1,\ D_{12}]``; they are found by matching columns and rows exactly.
    ``None`` when any match fails. (The caller checks the symmetry again on the constrained maps themselves:
    locality and other supports must respect it too.)

    Examples
    --------
    >>> import numpy as np
    >>> A = np.array([[0.4, 0.1, 0.0], [0.1, 0.3, 0.1], [0.0, 0.1, 0.4]])
    >>> pz, pw = mirror_symmetry(A, np.eye(3), np.eye(3), np.vstack([np.eye(3), np.zeros((3, 3))]),
    ...                          np.vstack([np.zeros((3, 3)), np.eye(3)]))
    >>> pz.tolist(), pw.tolist()
    ([2, 1, 0, 5, 4, 3], [2, 1, 0])
    """
    A, B1, B2, C1, D12 = (np.asarray(m.toarray() if sp.issparse(m) else m, dtype=float) for m in (A, B1, B2, C1, D12))
    n = A.shape[0]
    rev = np.arange(n)[::-1]
    if n < 2 or not np.allclose(A[np.ix_(rev, rev)], A, rtol=0.0, atol=1e-12 * max(1.0, np.abs(A).max())):
        return None
    pu = _involution_matching(B2, B2[rev], axis=1)  # B2[rev][:, k] == B2[:, pu[k]]
    pw = _involution_matching(B1, B1[rev], axis=1)
    if pu is None or pw is None:
        return None
    pz = _involution_matching(np.hstack([C1, D12]), np.hstack([C1[:, rev], D12[:, pu]]), axis=0)
    if pz is None:
        return None
    return pz, pw


def _mirror_basis(perm: np.ndarray) -> tuple[np.ndarray, int]:
    """``(V, k)``: an orthonormal basis whose first ``k`` columns span the +1 eigenspace of the involution ``perm``."""
    n = perm.size
    plus, minus = [], []
    for i in range(n):
        j = int(perm[i])
        if j == i:
            e = np.zeros(n)
            e[i] = 1.0
            plus.append(e)
        elif i < j:
            e = np.zeros(n)
            e[i], e[j] = 1.0, 1.0
            plus.append(e / np.sqrt(2.0))
            f = np.zeros(n)
            f[i], f[j] = 1.0, -1.0
            minus.append(f / np.sqrt(2.0))
    return np.array(plus + minus).T, len(plus)


def _symmetric_blocks(J: sp.csr_array, g0: np.ndarray, shape: tuple[int, int, int], pz: np.ndarray,
                      pw: np.ndarray) -> tuple[list[tuple[Any, np.ndarray, tuple[int, int, int]]], np.ndarray,
                                               np.ndarray] | None:
    r"""The maps of the symmetry-reduced problem, or ``None`` when the achievable set is not invariant.

    ``P`` maps ``G[\tau] \mapsto P_z G[\tau] P_w^T`` (``G[tau][pz, :][:, pw]``). The set
    ``{g_0 + J y}`` is invariant when ``P J = J X`` and ``P g_0 - g_0 = J x_0`` are solvable (checked to
    1e-10 relative); its fixed maps are ``y = x_0 / 2 + N \hat y`` with ``N`` a basis of the +1 eigenspace of
    ``X``. In the symmetry-adapted bases ``V_z``, ``V_w`` of ``P_z``, ``P_w`` a fixed map is block diagonal, so
    its norm is the larger of the norms of its two diagonal blocks. Returns the blocks as ``(J_b, g_b, shape_b)``
    in ``\hat y``, and ``(N, x_0 / 2)``.
    """
    import scipy.linalg as sla

    taps, rows, cols = shape
    idx = np.arange(taps * rows * cols).reshape(taps, rows, cols)
    moved = idx[:, pz][:, :, pw].ravel()  # (P g)[k] = g[moved[k]]
    J = sp.csr_array(J)
    PJ, Pg = J[moved], g0[moved]
    rhs_g = Pg - g0
    scale = max(float(np.abs(PJ.data).max(initial=0.0)), float(np.abs(rhs_g).max(initial=0.0)),
                float(np.abs(g0).max(initial=0.0)), 1e-300)

    def misfit(sol: np.ndarray) -> float:
        return float(np.abs(np.asarray(J @ sol) - np.column_stack([PJ.toarray(), rhs_g])).max())

    # P J = J X, P g0 - g0 = J x0: the normal equations (sparse Gram) first, Householder QR if they are inaccurate
    sol = None
    try:
        factor = sla.cho_factor(np.asarray((J.T @ J).todense()))
        sol = sla.cho_solve(factor, np.column_stack([np.asarray((J.T @ PJ).todense()), J.T @ rhs_g]))
        if misfit(sol) > 1e-10 * scale:
            sol = None
    except np.linalg.LinAlgError:
        sol = None
    if sol is None:
        Q, R = np.linalg.qr(J.toarray())
        sol = sla.solve_triangular(R, Q.T @ np.column_stack([PJ.toarray(), rhs_g]))
        if misfit(sol) > 1e-10 * scale:
            return None
    X, x0 = sol[:, :-1], sol[:, -1]
    # (I + X) / 2 is a projection onto the fixed directions (X is an involution): its range by pivoted QR,
    # whose diagonal separates the rank (entries of order one) from rounding
    Qp, Rp, _ = sla.qr((np.eye(X.shape[0]) + X) / 2.0, pivoting=True, mode="economic")
    diag = np.abs(np.diag(Rp))
    rank = int(np.sum(diag > 1e-8 * max(float(diag[0]) if diag.size else 0.0, 1e-300)))
    N = Qp[:, :rank]
    if N.shape[1] == 0:
        return None
    Vz, kz = _mirror_basis(pz)
    Vw, kw = _mirror_basis(pw)
    Js = np.asarray(J @ N).reshape(taps, rows, cols, -1)
    gs = (g0 + np.asarray(J @ (x0 / 2.0))).reshape(taps, rows, cols)
    Jt = np.tensordot(np.tensordot(Js, Vz, axes=([1], [0])), Vw, axes=([1], [0])).transpose(0, 2, 3, 1)
    gt = np.tensordot(np.tensordot(gs, Vz, axes=([1], [0])), Vw, axes=([1], [0]))
    blocks = []
    for zs, ws in ((slice(0, kz), slice(0, kw)), (slice(kz, rows), slice(kw, cols))):
        Jb, gb = Jt[:, zs, ws], gt[:, zs, ws]
        if Jb.shape[1] and Jb.shape[2]:
            blocks.append((sp.csr_array(Jb.reshape(-1, N.shape[1])), gb.ravel().copy(), gb.shape))
    off = [(slice(0, kz), slice(kw, cols)), (slice(kz, rows), slice(0, kw))]
    leak = max(max(float(np.abs(Jt[:, a, b]).max(initial=0.0)), float(np.abs(gt[:, a, b]).max(initial=0.0)))
               for a, b in off)
    if leak > 1e-9 * max(scale, float(np.abs(Jt).max(initial=0.0))):
        return None
    return blocks, N, x0 / 2.0


class _DualBarrier:
    r"""The concave dual :math:`d(R) = \min_y \operatorname{tr}(H_y Z(R) H_y^\top)` over block Toeplitz ``Z(R)``.

    ``H_y`` is ``r x K`` (``K = (T+1) s``, the map or its transpose, columns
    ``(tau, j)``); the parameters ``theta`` are the upper triangle of ``R_0`` and
    every entry of ``R_1 .. R_T``, with ``Z = sum_a theta_a (U_a + U_a^T)``,
    ``U_a = S_l \otimes e_j e_k^T`` (``S_l`` the ``l``-th block shift).
    """

    def __init__(self, J: sp.csr_array, g0: np.ndarray, shape: tuple[int, int, int]) -> None:
        from slspy.synthesis.sls.hinf_fast import _orientation

        taps, rows, cols = shape
        order, r, s = _orientation(taps, rows, cols)
        self.order, self.r, self.s, self.taps, self.shape = order, r, s, taps, shape
        self.K = taps * s
        self.p = J.shape[1]
        self.Jo = sp.csr_array(sp.csr_array(J)[order])  # rows (i, tau, j)
        self.blocks = [sp.csr_array(self.Jo[i * self.K:(i + 1) * self.K]) for i in range(r)]
        # rows of input j, in (i, tau) order: Jo[(i, tau, j)]
        idx = np.arange(r * self.K).reshape(r, taps, s)
        self.by_input_t = [sp.csr_array(self.Jo[idx[:, :, j].ravel()].T) for j in range(s)]
        # a dense J (the symmetry-adapted maps, or an SVD-reduced one) is multiplied as dense arrays
        self.dense = self.Jo.nnz > 0.25 * max(self.Jo.shape[0] * self.p, 1)
        if self.dense:
            self.J3 = self.Jo.toarray().reshape(r, self.K, self.p)
            self.by_input_t = [np.ascontiguousarray(self.J3[:, :, :].reshape(r, taps, s, self.p)[:, :, j].reshape(
                r * taps, self.p).T) for j in range(s)]
        self.H0 = np.asarray(g0, dtype=float)[order].reshape(r, self.K)
        lag, row, col = np.meshgrid(np.arange(taps), np.arange(s), np.arange(s), indexing="ij")
        self.keep = ((lag > 0) | (row <= col)).ravel()
        self.m = int(self.keep.sum())
        start = np.zeros((taps, s, s))
        start[0] = 2.0 * np.eye(s)  # d(tr R_0) / d theta: the diagonal of R_0 is 2 theta
        self.trace_row = start.ravel()[self.keep]
        self._gathers: tuple[np.ndarray, ...] | None = None  # logdet_hessian's gathers, built on first use

    def start(self) -> np.ndarray:
        full = np.zeros((self.taps, self.s, self.s))
        full[0] = np.eye(self.s) / (2.0 * self.s)  # R_0 = I / s: tr R_0 = 1
        return full.ravel()[self.keep]

    def toeplitz(self, theta: np.ndarray) -> np.ndarray:
        taps, s = self.taps, self.s
        full = np.zeros(taps * s * s)
        full[self.keep] = theta
        R = full.reshape(taps, s, s)
        R[0] = R[0] + R[0].T
        Z = np.zeros((taps, s, taps, s))
        for a in range(taps):
            for b in range(a, taps):
                Z[a, :, b, :] = R[b - a]
                if b > a:
                    Z[b, :, a, :] = R[b - a].T
        return Z.reshape(self.K, self.K)

    def lag_sums(self, F: np.ndarray) -> np.ndarray:
        """``tr(F (U_a + U_a^T)) = 2 sum_tau F[(tau, j), (tau + l, k)]`` for symmetric ``F``."""
        taps, s = self.taps, self.s
        Fb = F.reshape(taps, s, taps, s)
        out = np.zeros((taps, s, s))
        for lag in range(taps):
            a = np.arange(taps - lag)
            out[lag] = 2.0 * Fb[a, :, a + lag, :].sum(axis=0)
        return out.ravel()[self.keep]

    def quadratic(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """``(G, b, c)`` with ``tr(H_y Z H_y^T) = y^T G y + 2 b^T y + c``."""
        p = self.p
        if self.dense:
            ZJ = np.matmul(Z, self.J3)  # (r, K, p): Z J_i for every row i
            flat = self.J3.reshape(-1, p)
            gram = flat.T @ ZJ.reshape(-1, p)
        else:
            gram = np.zeros((p, p))
            for block in self.blocks:  # sum_i J_i' Z J_i, J_i sparse
                if block.nnz:
                    zj = np.asarray(block.T @ Z)  # (Z J_i)' (Z is symmetric)
                    gram += np.asarray(block.T @ zj.T)
        HZ = self.H0 @ Z
        return gram, np.asarray(self.Jo.T @ HZ.ravel()), float(np.sum(HZ * self.H0))

    def response(self, y: np.ndarray) -> np.ndarray:
        """``H_y`` (``r x K``)."""
        return np.asarray(self.Jo @ y).reshape(self.r, self.K) + self.H0

    def inner(self, Z: np.ndarray) -> tuple[np.ndarray, float, Any, np.ndarray]:
        """``(y, d, factor, H)``: the weighted least-squares minimizer, its value, the factor of its Gram, ``H_y``."""
        y, value, factor = _least_squares([self.quadratic(Z)])
        return y, value, factor, self.response(y)

    def mixed(self, H: np.ndarray) -> np.ndarray:
        """``D[:, a] = d/d theta_a`` of the least-squares gradient ``2 sum_i J_i^T Z h_i`` (``p x m``).

        ``d/d theta_a (Z h_i) = (U_a + U_a^T) h_i``: with ``U_a = S_l (x) e_j e_k^T`` the ``(tau, j)``
        entry gets ``h_i[tau + l, k]`` and the ``(tau + l, k)`` entry ``h_i[tau, j]``; all lags at once
        are two Hankel-type gathers of ``H``, then one sparse product per input ``j``.
        """
        r, taps, s = self.r, self.taps, self.s
        hb = H.reshape(r, taps, s)
        pad = np.zeros((r, 3 * taps, s))
        pad[:, taps:2 * taps] = hb
        tau, lag = np.arange(taps)[:, None], np.arange(taps)[None, :]
        ahead = pad[:, taps + tau + lag].reshape(r * taps, taps * s)  # [(i, tau), (lag, k)] = h[i, tau + lag, k]
        behind = pad[:, taps + tau - lag].reshape(r * taps, taps * s)  # h[i, tau - lag, k]
        D = np.zeros((taps, s, s, self.p))
        for j in range(s):
            rows_j = self.by_input_t[j]  # p x (i, tau): J[(i, tau, j), :]^T
            if self.dense or rows_j.nnz:
                D[:, j, :, :] += np.asarray(rows_j @ ahead).reshape(self.p, taps, s).transpose(1, 2, 0)
                D[:, :, j, :] += np.asarray(rows_j @ behind).reshape(self.p, taps, s).transpose(1, 2, 0)
        D *= 2.0
        return D.reshape(taps * s * s, self.p)[self.keep].T

    def logdet_hessian(self, Y: np.ndarray) -> np.ndarray:
        r"""``tr(Y E_a Y E_b)`` for ``Y = Z^{-1}`` (minus the Hessian of ``log det Z``), by matrix products.

        With ``E_a = U_a + U_a^T`` and ``Y`` symmetric, ``tr(Y E_a Y E_b) = 2 tr(Y U_a Y U_b) + 2 tr(Y U_a Y U_b^T)``
        and, for ``a = (l, j, k)``, ``b = (l', j', k')``,
        ``tr(Y U_a Y U_b) = sum_{tau, tau'} S[l, tau, tau', k, j'] S[l', tau', tau, k', j]`` and
        ``tr(Y U_a Y U_b^T) = sum_{tau, sigma} S[l, tau, sigma, k, k'] S^-[l', sigma, tau, j', j]`` with the
        shifted blocks ``S[l, tau, tau'] = Y[tau + l, tau']`` and ``S^-[l, tau, tau'] = Y[tau - l, tau']`` (zero
        outside the horizon): products of ``(T+1) s^2 x (T+1)^2`` matrices, built a few lags at a time so that
        the shifted copies stay within :data:`_CHUNK_BYTES`.
        """
        taps, s = self.taps, self.s
        n = taps * s * s
        width = taps * taps
        if n * width <= _GATHER_ENTRIES and self.m * self.m <= _GATHER_ENTRIES:
            # small blocks: the shifted copies and the reordering of the products as precomputed gathers
            if self._gathers is None:
                self._gathers = self._gather_indices()
            left, right1, right2, out1, out2 = self._gathers
            padded = np.append(Y.ravel(), 0.0)  # index K^2: the zero outside the horizon
            a = padded[left]
            one, two = a @ padded[right1].T, a @ padded[right2].T
            out = one.ravel()[out1]
            out += two.ravel()[out2]
            out *= 2.0
            return out.reshape(self.m, self.m)
        return self._logdet_hessian_chunked(Y)

    def _gather_indices(self) -> tuple[np.ndarray, ...]:
        """The flat indices behind :meth:`_logdet_hessian_chunked` with one chunk, found by running it on labels."""
        K, n = self.K, self.taps * self.s * self.s
        labels = np.arange(1.0, K * K + 1.0).reshape(K, K)  # Y[i, j] -> i K + j + 1; 0 marks the padding
        parts = self._logdet_hessian_chunked(labels, labels_only=True)
        left, right1, right2 = ((part.astype(np.int64) - 1) % (K * K + 1) for part in parts)
        # the products' entries, labelled the same way, through the reordering and the kept parameters
        one = np.arange(n * n, dtype=np.int64).reshape(self.taps, self.s, self.s, self.taps, self.s, self.s)
        full1 = one.transpose(0, 5, 1, 3, 2, 4).reshape(n, n)[np.ix_(self.keep, self.keep)]
        full2 = one.transpose(0, 5, 1, 3, 4, 2).reshape(n, n)[np.ix_(self.keep, self.keep)]
        return left, right1, right2, full1.ravel(), full2.ravel()

    def _logdet_hessian_chunked(self, Y: np.ndarray, *, labels_only: bool = False) -> Any:
        """:meth:`logdet_hessian` by shifted copies built a few lags at a time (``labels_only``: the three
        shifted copies of a single chunk, for :meth:`_gather_indices`)."""
        taps, s = self.taps, self.s
        blocks = Y.reshape(taps, s, taps, s).transpose(0, 2, 1, 3)  # [tau, tau', a, b]
        n = taps * s * s
        width = taps * taps
        step = max(1, min(taps, int(_CHUNK_BYTES // (8.0 * width * s * s))))
        if labels_only:
            step = taps
        chunks = [np.arange(start, min(start + step, taps)) for start in range(0, taps, step)]

        def shifted(lags: np.ndarray, sign: int, swap: bool) -> np.ndarray:
            out = np.zeros((lags.size, taps, taps, s, s))
            for row, lag in enumerate(lags):
                if sign > 0:
                    out[row, :taps - lag] = blocks[lag:]
                else:
                    out[row, lag:] = blocks[:taps - lag]
            axes = (0, 3, 4, 2, 1) if swap else (0, 3, 4, 1, 2)
            return np.ascontiguousarray(out.transpose(axes)).reshape(lags.size * s * s, width)

        if labels_only:
            lags = chunks[0]
            return shifted(lags, +1, False), shifted(lags, +1, True), shifted(lags, -1, True)
        full = np.empty((taps, s, s, taps, s, s))  # [l, j, k, l', j', k']
        for rows_ in chunks:
            left = shifted(rows_, +1, False)  # [(l, k, j'), (tau, tau')]
            for cols_ in chunks:
                one = (left @ shifted(cols_, +1, True).T).reshape(rows_.size, s, s, cols_.size, s, s)
                two = (left @ shifted(cols_, -1, True).T).reshape(rows_.size, s, s, cols_.size, s, s)
                block = one.transpose(0, 5, 1, 3, 2, 4) + two.transpose(0, 5, 1, 3, 4, 2)
                full[rows_[0]:rows_[-1] + 1, :, :, cols_[0]:cols_[-1] + 1] = block
        out = full.reshape(n, n)[np.ix_(self.keep, self.keep)]
        out *= 2.0
        return out

    def map_of(self, H: np.ndarray) -> np.ndarray:
        g = np.zeros(self.order.size)
        g[self.order] = H.ravel()
        return g.reshape(self.shape)


def _trim_taps(J: Any, g0: np.ndarray, shape: tuple[int, int, int]) -> tuple[Any, np.ndarray, tuple[int, int, int]]:
    """Drop the leading and trailing taps that are zero for every ``y``: a delay leaves the norm unchanged.

    (``G[0] = 0`` in every state-feedback map without ``D11``, for example; the dual then has one lag fewer.)
    """
    taps, rows, cols = shape
    J = sp.csr_array(J)
    width = rows * cols
    live_rows = np.zeros(taps * width, dtype=bool)
    live_rows[np.unique(J.nonzero()[0])] = True
    live_rows |= np.asarray(g0) != 0
    live = np.flatnonzero(live_rows.reshape(taps, width).any(axis=1))
    if live.size == 0 or (live[0] == 0 and live[-1] == taps - 1):
        return J, g0, shape
    first, last = int(live[0]), int(live[-1])
    keep = slice(first * width, (last + 1) * width)
    return sp.csr_array(J[keep]), np.asarray(g0)[keep].copy(), (last - first + 1, rows, cols)


def _fraction(value: Any, label: str) -> float:
    """``value`` as a float in the open interval (0, 1), else a typed error naming ``label``."""
    check_numeric(value, label)
    if not isinstance(value, (int, float, np.floating)) or not 0 < float(value) < 1:
        raise InvalidValueError(f"{label} must be a number in (0, 1); got {value!r}.")
    return float(value)


class _Reduced:
    r"""A reduced H-infinity problem: ``v = v_0 + N (W) y``, ``vec G = J y + g_0``, and its Toeplitz dual blocks.

    With the mirror symmetry ``y = y_sym + N_sym \hat y`` and the blocks are in ``\hat y``; :meth:`full` maps
    the blocks' variables back to ``y``, :meth:`map_of` gives the map ``G`` itself.
    """

    def __init__(self, **fields: Any) -> None:
        self.__dict__.update(fields)

    def full(self, yhat: np.ndarray) -> np.ndarray:
        return yhat if self.Nsym is None else self.ysym + self.Nsym @ yhat

    def map_of(self, yhat: np.ndarray) -> np.ndarray:
        return (np.asarray(self.J @ self.full(yhat)) + self.g0).reshape(self.shape)

    def exact_norm(self, yhat: np.ndarray) -> float:
        """``||G||_inf`` of the map of ``yhat``: the largest of its blocks' norms (the blocks are an orthogonal
        change of coordinates of the map, less its zero taps)."""
        return max(fir_hinf_peaks(b.map_of(b.response(yhat)), all_peaks=False)[0] for b in self.blocks)


class HInfDualBarrierPath(SolvePath):
    r"""A single :class:`~slspy.sls.HInf` objective by a barrier method on its block Toeplitz dual (exact, certified).

    With the equalities eliminated (``v = v_0 + N y``, ``vec G_y = J y + g_0``),
    the squared optimum is :math:`\max_R d(R)` over positive semidefinite block
    Toeplitz :math:`Z(R) = [R_{b-a}]` with :math:`\operatorname{tr} R_0 = 1`, where
    :math:`d(R) = \min_y \operatorname{tr}(\mathcal G_y Z \mathcal G_y^\top)` (a weighted
    least-squares problem, one Cholesky factorization; see
    :func:`~slspy.synthesis.sls.hinf_fast.toeplitz_dual_bound`). This path follows
    the central path of :math:`\max_R d(R) + \mu \log\det Z(R)` by Newton's method
    (exact gradient and Hessian in the lag parameters, backtracking line search)
    while ``mu`` falls by ``shrink`` whenever the Newton decrement drops below 1.

    **Why it is exact.** At a centred point the stationarity condition says
    :math:`\lambda E_0 - \mathcal G_y^\top \mathcal G_y - \mu Z^{-1}` is orthogonal
    to every block Toeplitz matrix, i.e. equals :math:`E_1^\top P E_1 - E_2^\top P E_2`
    for some ``P``: the bounded-real certificate of
    :math:`\|G_y\|_\infty^2 \le \lambda = d + \mu (T+1) s`, for the least-squares
    minimizer ``y``. So each iterate gives a primal map (the upper bound: its exact
    norm, :func:`~slspy.synthesis.sls.hinf_cutting.fir_hinf_peaks`) and a dual bound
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

    #: seconds per 1e9 multiply-adds, and Newton steps (benchmarks/hinf.py, 2 shared cores)
    model = (0.12, 35)

    def __init__(self, *, tol: float = 1e-6, max_steps: int = 80, shrink: float = 0.05,
                 max_parameters: int = 6000, symmetry: bool = True) -> None:
        from slspy._validation import as_count, as_flag

        self.symmetry = as_flag(symmetry, "symmetry")

        self.tol, self.shrink = _fraction(tol, "tol"), _fraction(shrink, "shrink")
        self.max_steps = as_count(max_steps, "max_steps", minimum=1)
        self.max_parameters = as_count(max_parameters, "max_parameters", minimum=1)

    def _sizes(self, problem: SynthesisProblem) -> tuple[int, int, int, int]:
        """``(taps, r, s, m)`` of the problem's map, from its declared sizes (nothing built).

        ``m`` counts the dual parameters of the two half-size blocks when the unreduced dual is above
        ``max_parameters``, the halves are not, and the plant has the mirror symmetry (checked on the plant's
        matrices only, so only for such mid-sized maps; if the maps break it, :meth:`_prepare` declines).
        """
        module, _ = _hinf_term(problem)  # type: ignore[misc]
        rows, cols = _map_size(module, problem.system)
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
                plus = int(_mirror_basis(perm)[1])
                m = count(plus) + count(s - plus)
        return T + 1, r, s, m

    @staticmethod
    def _plant_mirror(problem: SynthesisProblem, module: Any) -> tuple[np.ndarray, np.ndarray] | None:
        """:func:`mirror_symmetry` of the state-feedback plant (with the objective's weights), else ``None``.

        Plants above 4000 states are not checked (the check compares dense matrices).
        """
        system = problem.system
        if not getattr(system, "state_feedback", False) or system.n_states > _MODAL_MAX_STATES:
            return None
        weights = getattr(module, "weights", {})
        try:
            mats = [system.dense(k) if weights.get(k) is None else np.asarray(weights[k], dtype=float)
                    for k in ("A", "B1", "B2", "C1", "D12")]
            return mirror_symmetry(*mats)
        except (TypeError, ValueError, IndexError):
            return None

    @classmethod
    def _symmetry(cls, problem: SynthesisProblem, module: Any, J: sp.csr_array, g0: np.ndarray,
                  shape: tuple[int, int, int]) -> Any:
        """The reduced blocks of :func:`_symmetric_blocks` when reversing the states is a symmetry, else ``None``."""
        found = cls._plant_mirror(problem, module)
        if found is None:
            return None
        return _symmetric_blocks(J, g0, shape, *found)

    def accepts(self, problem: SynthesisProblem) -> str | None:
        term = _hinf_term(problem)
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
        # The plain LMI's fitted model ignores its Gram matrix (it underestimates every HInf problem) and the
        # certified SCS path needs thousands of iterations: this path was faster than both on every problem of
        # benchmarks/hinf.py and tests/test_hinf_exact.py, so it ranks below them when it accepts.
        others = (CvxpyPath().estimate(problem).seconds, HInfCertifiedPath().estimate(problem).seconds)
        seconds = min(seconds, 0.8 * min(others))
        memory = _barrier_bytes(taps, r, s, int(p)) + 8.0 * 2.0 * r * K * p  # and J, densified when reduced
        return Cost(seconds=seconds, memory=problem.algorithm.mask_bytes(problem) + memory)

    def _prepare(self, problem: SynthesisProblem, *, symmetry: bool | None = None) -> _Reduced:
        """Eliminate the equalities, keep the directions that move the map, split by the mirror symmetry."""
        from slspy.synthesis.sls.hinf_fast import affine_null_space

        module, alpha = _hinf_term(problem)  # type: ignore[misc]
        phi = problem.variables
        E, e = problem.stacked_equalities()
        v0, N, residual = affine_null_space(E, e, phi.n_variables)
        if residual > 1e-8:
            raise PathDeclined(f"the equations are inconsistent (relative residual {residual:.1e} after "
                               "elimination): the problem is infeasible")
        M, c, (rows, cols) = module.sampled_map(phi)
        M = sp.csr_array(M)
        J = sp.csr_array(M @ N)
        g0 = M @ v0 + np.asarray(c, dtype=float)
        shape = (phi.horizon + 1, rows, cols)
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
        found = self._symmetry(problem, module, J, g0, shape) if use else None
        if found is not None:  # two decoupled Toeplitz blocks in the symmetry-adapted coordinates
            pieces, Nsym, ysym = found
        else:
            pieces, Nsym, ysym = [(J, g0, shape)], None, None
        blocks = [_DualBarrier(*_trim_taps(Jb, gb, sb)) for Jb, gb, sb in pieces]
        if sum(b.m for b in blocks) > self.max_parameters:
            raise PathDeclined(f"the block Toeplitz dual has {sum(b.m for b in blocks)} parameters, above "
                               f"max_parameters={self.max_parameters} (the maps do not have the plant's mirror "
                               "symmetry, which halves it)")
        return _Reduced(module=module, alpha=alpha, E=E, e=e, v0=v0, N=N, W=W, J=J, g0=g0, shape=shape,
                        blocks=blocks, Nsym=Nsym, ysym=ysym, floor=floor)

    def _finish(self, problem: SynthesisProblem, red: _Reduced, best: np.ndarray, upper: float, lower: float,
                started: float, extra: dict[str, Any]) -> Solution:
        """Map the best reduced point back, check the equations, report."""
        phi = problem.variables
        y = red.full(best)
        v = red.v0 + red.N @ (y if red.W is None else red.W @ y)
        if red.E.shape[0] and equality_residual(red.E, red.e, v) > problem.equality_tolerance:
            raise PathDeclined("the eliminated equations do not hold to the problem's tolerance after "
                               "reconstruction (badly scaled equations)")
        phi.set_value(v)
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
        from slspy.synthesis.core.executors import single_threaded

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
            yy, dd, ff = _least_squares([b.quadratic(Z) for b, Z in zip(blocks, Zs)])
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
