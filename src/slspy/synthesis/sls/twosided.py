r"""Output-feedback H2 by its two-sided structure: column and row projections and a conjugate-gradient dual.

The output-feedback SLS problem with one H2 objective is

.. math::

    \min_\Phi \sum_{\tau=0}^{T} \|C_z \Phi[\tau] B_w + D_{11}\delta_\tau\|_F^2
    \quad\text{s.t.}\quad [zI - A,\ -B_2]\,\Phi = [I\ 0],\qquad \Phi \begin{bmatrix} zI - A\\ -C_2\end{bmatrix}
    = \begin{bmatrix} I\\ 0\end{bmatrix},

with ``C_z = [C1 D12]``, ``B_w = [B1; D21]`` and the four maps ``Phi = [[Phi_xx, Phi_xy], [Phi_ux, Phi_uy]]``
FIR of horizon ``T`` (``Phi[0]`` zero except ``Phi_uy[0]``). With ``S_l' S_l = C_z' C_z`` and
``S_r S_r' = B_w B_w'`` (both positive definite), ``Psi = S_l Phi S_r`` turns the objective into
``||Psi - Psi_bar||^2`` (``Psi_bar`` holds ``D11`` at ``tau = 0``): the optimum is the orthogonal
projection of ``Psi_bar`` onto the intersection of two affine sets,

* the **column set** ``{A_c Psi = a}``: the first equation and ``Phi[0]``'s zero rows; it acts on each
  column of the time-stacked ``Psi`` alike (a left multiplication, block bidiagonal in ``tau``);
* the **row set** ``{B_r Psi = b}``: the second equation and ``Phi[0]``'s zero columns; it acts on each
  row alike (a right multiplication).

Projecting onto either set alone is one block-tridiagonal Cholesky solve (``T+2`` blocks of ``n x n``,
shared by all columns, or by all rows). The projection onto the intersection is

.. math::

    \Psi = \Psi_c + P_N B_r^* \mu,\qquad (B_r P_N B_r^*)\,\mu = b - B_r \Psi_c,

with ``Psi_c`` the projection onto the column set and ``P_N`` the projector onto the column equations'
null space. The dual system is solved by conjugate gradients preconditioned with ``(B_r B_r^*)^{-1}``;
its preconditioned spectrum lies in ``(0, 1]`` (squared sines of the angles between the two row spaces),
so a handful of iterations reach machine precision on the problems we have met (8 on the paper's chain).

*Redundancy.* The two equations say the same about ``Phi_xx`` once both hold, so ``B_r P_N B_r^*`` is
singular. The system is consistent whenever the problem is feasible, and conjugate gradients on a
consistent positive-semidefinite system converge to a solution; ``Psi`` does not depend on which one
(the null space of ``B_r P_N B_r^*`` is that of ``P_N B_r^*``). Nothing is eliminated by hand.

*Exactness.* Every iterate lies in the column set and satisfies the optimality conditions exactly
(``Psi - Psi_bar`` is in the range of the adjoints by construction); only the row residual
``b - B_r Psi`` shrinks with the iterations. The stopping rule: relative row residual below ``tol``
(default ``1e-13``), or stagnation. The solution is then checked against both achievability equations
in the original variables, row by row relative to each row's terms; above ``check_tolerance`` the
caller declines (another path runs).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

__all__ = [
    "BandedOperator",
    "TwoSidedPlan",
    "TwoSidedProblem",
    "TwoSidedSolution",
    "check_achievability",
    "kronecker_weights",
    "plan_two_sided",
    "solve_two_sided",
]


class NotPositiveDefinite(Exception):  # noqa: N818 (a signal to the caller, which declines)
    """A Gram matrix the method needs is singular (the caller falls back to a general path)."""


@dataclass
class BandedOperator:
    r"""``X -> [E0 X_0; E1 X_0 + E0 X_1; ...; E1 X_{K-1}]`` on ``X`` of shape ``(K, r, c)``.

    Output block ``k = 0..K`` is ``E1 X_{k-1} + E0 X_k`` (terms outside ``0..K-1`` dropped): block 0 is a
    mask on ``X_0``, blocks ``1..K`` are the equations at ``tau = 0..T`` with ``X_K = 0``. ``E0, E1`` are
    ``q x r``. The Gram matrix ``G = Op Op^*`` is block tridiagonal with ``K + 1`` blocks ``q x q``;
    :meth:`factor` computes its block Cholesky factor once.
    """

    E0: np.ndarray
    E1: np.ndarray
    K: int
    _diag: list = field(default_factory=list, repr=False)
    _sub: list = field(default_factory=list, repr=False)

    def apply(self, X: np.ndarray) -> np.ndarray:
        out = np.empty((self.K + 1, self.E0.shape[0], X.shape[2]))
        out[: self.K] = np.matmul(self.E0, X)
        out[self.K] = 0.0
        out[1:] += np.matmul(self.E1, X)
        return out

    def adjoint(self, Y: np.ndarray) -> np.ndarray:
        return np.matmul(self.E0.T, Y[: self.K]) + np.matmul(self.E1.T, Y[1:])

    def factor(self) -> None:
        """Block Cholesky of ``Op Op^*``; :class:`NotPositiveDefinite` when a pivot block is singular."""
        E0, E1, K = self.E0, self.E1, self.K
        g00, g11, g01 = E0 @ E0.T, E1 @ E1.T, E0 @ E1.T
        scale = max(float(np.trace(g00 + g11)) / max(E0.shape[0], 1), 1e-300)
        diag, sub = [], []
        for k in range(K + 1):
            block = (g00 if k < K else 0.0) + (g11 if k > 0 else 0.0)
            if k > 0:
                lk = sub[-1]
                block = block - lk @ lk.T
            try:
                c = np.linalg.cholesky(block)
            except np.linalg.LinAlgError:
                raise NotPositiveDefinite(f"pivot block {k} of the Gram matrix is not positive definite") from None
            if np.min(np.abs(np.diagonal(c))) ** 2 < 1e-13 * scale:
                raise NotPositiveDefinite(f"pivot block {k} of the Gram matrix is numerically singular")
            inv = np.linalg.inv(c)
            diag.append(inv)  # L_kk^{-1}: the solves below are matrix products
            if k < K:  # L_{k+1,k} = G_{k+1,k} L_kk^{-T},  G_{k+1,k} = E1 E0' = g01'
                sub.append((inv @ g01).T)
        self._diag, self._sub = diag, sub

    def gram_solve(self, Y: np.ndarray) -> np.ndarray:
        """``(Op Op^*)^{-1} Y`` for ``Y`` of shape ``(K+1, q, c)``."""
        diag, sub = self._diag, self._sub
        z = np.empty_like(Y)
        z[0] = diag[0] @ Y[0]
        for k in range(1, self.K + 1):
            z[k] = diag[k] @ (Y[k] - sub[k - 1] @ z[k - 1])
        x = z  # in place: z[k] is not read again once x[k] is written
        x[self.K] = diag[self.K].T @ z[self.K]
        for k in range(self.K - 1, -1, -1):
            x[k] = diag[k].T @ (z[k] - sub[k].T @ x[k + 1])
        return x

    def min_norm(self, Y: np.ndarray) -> np.ndarray:
        """``Op^+ Y``: the least-norm ``X`` with ``Op X = Y`` (``Op`` has full row rank once factored)."""
        return self.adjoint(self.gram_solve(Y))

    def null_project(self, X: np.ndarray) -> np.ndarray:
        """``X`` minus its component in the row space of ``Op``."""
        return X - self.min_norm(self.apply(X))


def kronecker_weights(Cz: np.ndarray, Bw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(S_l, S_r)`` with ``S_l' S_l = Cz' Cz`` and ``S_r S_r' = Bw Bw'``; :class:`NotPositiveDefinite` if singular."""
    import scipy.linalg as sla  # lazily: keeps ``import slspy`` light

    out = []
    for gram, lower, what in ((Cz.T @ Cz, False, "[C1 D12]' [C1 D12]"), (Bw @ Bw.T, True, "[B1; D21] [B1; D21]'")):
        try:
            root = sla.cholesky(gram, lower=lower, check_finite=False)
        except np.linalg.LinAlgError:
            raise NotPositiveDefinite(f"{what} is singular") from None
        d = np.abs(np.diagonal(root))
        if d.min() < 1e-7 * d.max():
            raise NotPositiveDefinite(f"{what} is numerically singular")
        out.append(root)
    return out[0], out[1]


@dataclass
class TwoSidedProblem:
    """The data: the plant's ``A, B2, C2`` (dense), the H2 weights ``Cz = [C1 D12]``, ``Bw = [B1; D21]``, ``D11``."""

    A: np.ndarray
    B2: np.ndarray
    C2: np.ndarray
    Cz: np.ndarray
    Bw: np.ndarray
    D11: np.ndarray
    horizon: int
    alpha: float = 1.0


@dataclass
class TwoSidedSolution:
    """``phi``: ``(T+1, n+m, n+p)`` (blocks ``[[xx, xy], [ux, uy]]``); ``value``; solver report in ``info``."""

    phi: np.ndarray
    value: float
    info: dict[str, Any]


def check_achievability(phi: np.ndarray, A: np.ndarray, B2: np.ndarray, C2: np.ndarray) -> float:
    """The largest residual of both achievability equations, relative to the largest term of its equation."""
    K, N1, N2 = phi.shape
    n = A.shape[0]
    xx, xy, ux, uy = phi[:, :n, :n], phi[:, :n, n:], phi[:, n:, :n], phi[:, n:, n:]
    nxt = lambda X: np.concatenate([X[1:], np.zeros_like(X[:1])])  # noqa: E731 (X[tau+1], zero beyond T)
    delta = np.zeros((K, n, n))
    delta[0] = np.eye(n)
    worst = 0.0
    for lhs_terms in (
        (nxt(xx), -A @ xx, -B2 @ ux, -delta),
        (nxt(xy), -A @ xy, -B2 @ uy),
        (nxt(xx), -xx @ A, -xy @ C2, -delta),
        (nxt(ux), -ux @ A, -uy @ C2),
    ):
        total = sum(lhs_terms)
        size = max(float(np.max(np.abs(t))) for t in lhs_terms)
        worst = max(worst, float(np.max(np.abs(total))) / max(size, 1e-300))
    worst = max(worst, float(np.max(np.abs(phi[0, :n]))), float(np.max(np.abs(phi[0, :, :n]))))
    return worst


def pcg(operator, preconditioner, rhs, *, scale: float, tol: float, max_iterations: int, max_restarts: int = 3,
        patience: int = 25, window: int | None = None):
    """Preconditioned conjugate gradients on a consistent semidefinite system, restarted from the true residual.

    Stops when the relative residual ``||rhs - operator(x)|| / scale`` is at most ``tol``. The residual of
    conjugate gradients is not monotone, so a run keeps its best iterate and ends when the residual
    reaches ``tol``, when it has not improved on its best for ``patience`` iterations, or when the
    curvature is not positive (rounding on a singular system); the true residual of the best iterate is
    then recomputed and, if still above ``tol``, the recursion restarts from it (at most
    ``max_restarts`` times).

    With ``window`` (an iteration count) a run ignores ``patience``: on an ill-conditioned system the
    residual stays flat for hundreds of iterations and then falls, and a restart would throw the Krylov
    space away. Instead, every ``window`` iterations from the second window on, the run compares its best
    residual with its best at half its length and extrapolates that rate geometrically; it stops
    (``"projected"``) when the best did not improve over that half, or when the extrapolation needs more
    than three times the iterations left of ``max_iterations`` (lenient: the rate of conjugate gradients
    tends to grow as a run goes on).

    Returns ``(x, iterations, restarts, relative residual history, reason)``: the history holds the true
    residual at the start and after each run; ``reason`` is ``"converged"``, ``"stagnated"`` (patience),
    ``"projected"`` (window), ``"curvature"`` or ``"max_iterations"``.
    """
    scale = max(scale, 1e-300)
    x = np.zeros_like(rhs)
    residual = rhs.copy()
    true_norm = float(np.linalg.norm(residual)) / scale
    history = [true_norm]
    iterations = restarts = 0
    reason = "converged"
    while true_norm > tol and iterations < max_iterations:
        start = x.copy()
        best, best_norm, since = x.copy(), true_norm, 0
        bests = [best_norm]  # the run's best residual after each of its iterations
        reason = "max_iterations"
        z = preconditioner(residual)
        direction = z.copy()
        rz = float(np.vdot(residual, z))
        while iterations < max_iterations:
            iterations += 1
            image = operator(direction)
            curvature = float(np.vdot(direction, image))
            if not curvature > 0:
                reason = "curvature"
                break
            step = rz / curvature
            _axpy(step, direction, x)
            _axpy(-step, image, residual)
            del image
            norm = float(np.linalg.norm(residual)) / scale
            if norm < best_norm:
                np.copyto(best, x)
                best_norm, since = norm, 0
            else:
                since += 1
            if norm <= tol:
                reason = "converged"
                break
            if window is None:
                if since >= patience:
                    reason = "stagnated"
                    break
            else:
                bests.append(best_norm)
                run = len(bests) - 1
                if run % window == 0 and run >= 2 * window and _hopeless(bests, tol, max_iterations - iterations):
                    reason = "projected"
                    break
            z = preconditioner(residual)
            rz_new = float(np.vdot(residual, z))
            direction *= rz_new / rz
            direction += z
            del z
            rz = rz_new
        x = best
        residual = rhs - operator(x)
        true_norm = float(np.linalg.norm(residual)) / scale
        history.append(true_norm)
        if true_norm <= tol:
            reason = "converged"
        if true_norm <= tol or reason == "projected" or restarts >= max_restarts or np.array_equal(x, start):
            break
        restarts += 1
    return x, iterations, restarts, history, reason


def _axpy(a: float, x: np.ndarray, y: np.ndarray) -> None:
    """``y += a x`` in place, without a temporary (BLAS ``daxpy`` on contiguous float vectors)."""
    if (y.dtype == np.float64 and x.dtype == np.float64 and x.shape == y.shape and x.flags.c_contiguous
            and y.flags.c_contiguous):
        from scipy.linalg.blas import daxpy

        daxpy(x.reshape(-1), y.reshape(-1), a=a)  # views of contiguous arrays: y changes in place
    else:
        y += a * x


def _hopeless(bests: list[float], tol: float, left: int) -> bool:
    """Whether the best residual's geometric rate over the second half of the run needs over ``3 left`` steps."""
    run = len(bests) - 1
    then, now = bests[run // 2], bests[run]
    if not now < then:
        return True
    rate = np.log(then / now) / (run - run // 2)  # per iteration
    return bool(np.log(now / tol) / rate > 3 * left)


def solve_two_sided(data: TwoSidedProblem, *, tol: float = 1e-13, max_iterations: int = 500) -> TwoSidedSolution:
    """The H2-optimal output-feedback maps (see the module docstring); raises :class:`NotPositiveDefinite`."""
    A, B2, C2 = data.A, data.B2, data.C2
    n, m, p, T = A.shape[0], B2.shape[1], C2.shape[0], data.horizon
    K, N1, N2 = T + 1, n + m, n + p
    Sl, Sr = kronecker_weights(data.Cz, data.Bw)
    import scipy.linalg as sla

    Sli = sla.solve_triangular(Sl, np.eye(N1), lower=False, check_finite=False)
    Sri = sla.solve_triangular(Sr, np.eye(N2), lower=True, check_finite=False)
    top = np.eye(n, N1)  # [I 0]: the x rows of Phi
    left = np.eye(N2, n)  # [I; 0]: the x columns of Phi
    col = BandedOperator(top @ Sli, np.hstack([-A, -B2]) @ Sli, K)
    row = BandedOperator((Sri @ left).T, (Sri @ np.vstack([-A, -C2])).T, K)  # on Psi transposed
    col.factor()
    row.factor()
    a = np.zeros((K + 1, n, N2))
    a[1] = np.eye(n, N2) @ Sr
    b = np.zeros((K + 1, n, N1))  # transposed: (B_r Psi)' blocks
    b[1] = (Sl @ np.eye(N1, n)).T
    # the target: ||U Psi V + D11||^2 = ||Psi + U'D11V'||^2 + const with U = Cz Sl^{-1}, V = Sr^{-1} Bw
    U, V = data.Cz @ Sli, Sri @ data.Bw
    shift = U.T @ data.D11 @ V.T
    target = np.zeros((K, N1, N2))
    target[0] = -shift
    constant = float(np.sum(data.D11**2) - np.sum(shift**2))

    T_ = lambda X: np.ascontiguousarray(np.swapaxes(X, 1, 2))  # noqa: E731
    psi_c = target + col.min_norm(a - col.apply(target))
    def schur(mu):  # B_r P_N B_r^* mu
        return row.apply(T_(col.null_project(T_(row.adjoint(mu)))))

    rhs = b - row.apply(T_(psi_c))
    mu, iterations, restarts, history, _ = pcg(schur, row.gram_solve, rhs, scale=float(np.linalg.norm(b)), tol=tol,
                                               max_iterations=max_iterations)
    psi = psi_c + col.null_project(T_(row.adjoint(mu)))
    phi = np.matmul(np.matmul(Sli, psi), Sri)
    phi[0, :n] = 0.0
    phi[0, :, :n] = 0.0
    G = np.matmul(np.matmul(data.Cz, phi), data.Bw)
    G[0] += data.D11
    value = data.alpha * float(np.sum(G**2))
    info = {
        "iterations": iterations,
        "restarts": restarts,
        "row_residual": history[-1],
        "residual_history": history,
        "projection_value": data.alpha * (float(np.sum((psi - target) ** 2)) + constant),
    }
    return TwoSidedSolution(phi=phi, value=value, info=info)


# -- the problem as the solve path sees it -------------------------------------------------------


@dataclass
class TwoSidedPlan:
    """What :func:`plan_two_sided` found: the H2 weights (sparse stays sparse) and the supports, if any.

    ``Cz = [C1 D12]``, ``Bw = [B1; D21]``, ``D11`` (dense), ``alpha`` the summed weight; :meth:`dense_data`
    gives the centralized solver's dense :class:`TwoSidedProblem`.
    """

    system: Any
    horizon: int
    Cz: Any
    Bw: Any
    D11: Any
    alpha: float
    supports: dict[str, list[Any]]

    def dense_data(self) -> TwoSidedProblem:
        s = self.system
        return TwoSidedProblem(A=_dense(s.A), B2=_dense(s.B2), C2=_dense(s.C2), Cz=_dense(self.Cz),
                               Bw=_dense(self.Bw), D11=_dense(self.D11), horizon=self.horizon, alpha=self.alpha)


def _dense(matrix: Any) -> np.ndarray:
    return matrix.toarray() if hasattr(matrix, "toarray") else np.asarray(matrix, dtype=float)


def _as_matrix(matrix: Any) -> Any:
    return sp.csr_array(matrix, dtype=float) if sp.issparse(matrix) else np.asarray(matrix, dtype=float)


def _same(a: Any, b: Any) -> bool:
    if a is b:
        return True
    if a.shape != b.shape:
        return False
    diff = a - b
    return (sp.csr_array(diff).count_nonzero() == 0) if sp.issparse(diff) else not np.any(diff)


def plan_two_sided(problem: Any) -> TwoSidedPlan | str:
    """The :class:`TwoSidedPlan` of an output-feedback problem with one H2 objective, or why it does not apply.

    Applies when the system is output feedback, the constraints are the built-in output-feedback
    achievability and support-only constraints (such as :class:`~slspy.sls.Locality`), and the
    objectives compose (``compose_columns``) to H2 terms that all share one set of weights.
    Positive definiteness of the weights is checked by the solver (it declines otherwise).
    """
    from slspy.synthesis.sls.columns.plan import compose_objective
    from slspy.synthesis.sls.constraints import OutputFeedbackAchievability
    from slspy.synthesis.sls.objectives import fitted_d11

    system, horizon = problem.system, problem.horizon
    if system.state_feedback:
        return "the system is state feedback (the two-sided path is for output feedback)"
    if problem.algorithm.overrides_initial_masks:
        return "a subclass restricts the supports in initial_masks"

    def constraint_reason(module):
        if (isinstance(module, OutputFeedbackAchievability) and module.two_sided) or module.support_only:
            return None
        return f"constraint {module!r} is neither the output-feedback achievability nor a support"

    acc = compose_objective(problem, constraint_reason)
    if isinstance(acc, str):
        return acc
    if acc.l1:
        return "an ElementwiseL1 term makes the problem conic"
    if not acc.h2:
        return "there is no H2 objective"
    given = system.matrices()
    names = ("C1", "D12", "B1", "D21", "D11")
    first = None
    alpha = 0.0
    for weight, w in acc.h2:
        mats = tuple(_as_matrix(given[k] if w.get(k) is None else w[k]) for k in names)
        if first is None:
            first = mats
        elif any(not _same(a, b) for a, b in zip(first, mats)):
            return "the H2 terms have different weights (their sum is not one Kronecker product)"
        alpha += float(weight)
    if alpha <= 0:
        return "the H2 terms' weights do not sum to a positive number"
    C1, D12, B1, D21, D11 = first
    D11 = fitted_d11(D11, C1.shape[0], B1.shape[1], given=acc.h2[0][1].get("D11") is not None)
    n, m, p = system.n_states, system.n_inputs, system.n_outputs
    if C1.shape[1] != n or D12.shape != (C1.shape[0], m) or B1.shape[0] != n or D21.shape != (p, B1.shape[1]):
        return "the H2 weights do not fit the system"
    if D11.shape != (C1.shape[0], B1.shape[1]):
        return "D11 does not fit the H2 weights"
    if any(sp.issparse(a) for a in (C1, D12, B1, D21)):
        Cz, Bw = sp.csr_array(sp.hstack([C1, D12])), sp.csr_array(sp.vstack([B1, D21]))
    else:
        Cz, Bw = np.hstack([C1, D12]), np.vstack([B1, D21])
    return TwoSidedPlan(system=system, horizon=horizon, Cz=Cz, Bw=Bw, D11=_as_matrix(D11), alpha=alpha,
                        supports=problem.algorithm.sparse_supports(problem))
