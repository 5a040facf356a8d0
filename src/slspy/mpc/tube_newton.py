r"""The tube engine's steps and certificate (private): the tubes' model at one point of the iteration.

The step's optimal cost is a convex function of the tubes,
``F(Phi) = V(beta(Phi)) + eps c(Phi)``: ``V`` the tightened QP's optimal value as a
function of the backoffs ``beta`` (convex, piecewise quadratic; its gradient is the
multipliers ``mu``, its Hessian on the strongly active rows ``A`` is
``(G_A H^{-1} G_A')^{-1}``), ``beta_a = sum_t nu_{a,t}`` the rows' norms
``nu_{a,t} = ||H_r Phi^{k,t}||`` summed over the tubes that reach the row (the
*pairs* ``(a, t)``), ``c`` the tube cost.

**Zero pairs.** A norm is not differentiable at zero, and at the optimum many
are zero (a saturated input is left out of the tubes; a box's l1 norm is
sparse). The pairs of an active row whose norm is below ``1e-3`` of the row's
largest (and that a tube can move at all) are *zero pairs*: the model drops
their norm and asks ``H_r Phi^{k,t} = 0`` instead (``C d = -C Phi``). Its
multiplier ``lambda_{a,t}`` is the pair's dual variable: the point is a KKT point
when the model's step is zero and ``||lambda_{a,t}|| <= mu_a`` (the subgradient
of the norm at zero); a pair whose multiplier is larger leaves the zero pairs.

**The metric.** ``K``: the tubes' LQR with the row weights ``mu_a / nu_{a,t}`` on
the other (smooth) pairs, ``2 eps (Q, R)`` (the majorizer of the norms, tangent at
the current tubes: the fast-SLS step), one Riccati recursion per tube shared by
the tube's columns. The **steepest step** minimizes ``1/2 d' K d + g' d`` (``g`` the
gradient) subject to the zero pairs' equations; it is zero exactly at a KKT point,
so its size is the certificate (see :mod:`slspy.mpc.tube`). The **Newton step**
adds, on the smooth pairs (``s_p = <g_p, d>``, ``g_p = h_r u_p'``, ``u_p = H_r Phi / nu_p``),

.. math::

    \tfrac12 s' D s,\qquad D = -\theta\,\mathrm{diag}(\mu_a / \nu_p) + P' V'' P,

``P`` summing the pairs of a row: ``theta = 1`` makes the norms' curvature exact,
``theta = 0`` keeps the majorizer's. Both steps are the unconstrained minimizer
``d0 = -K^{-1} g`` corrected in the span of the pairs' responses ``K^{-1} g_p`` and
``K^{-1} C'`` (Woodbury): one LQR response per active row and tube (the same for
every column of a tube), and a dense system over the pairs, block diagonal over
the tubes but for ``V''``. The cost is ``O(T^2 (n^3 + m^3))`` (the recursion) plus
``O(T^2 |A| n^2)`` (the responses) plus the pair system.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy.mpc.batched import bmm, lmul, rmul

__all__ = ["TubeModel"]

#: A pair of an active row whose norm is below this fraction of the row's largest, or below ``ZERO_BOUND`` times
#: ``1 + |h_a|`` (the row's bound), is a zero pair (released again when its multiplier says so).
ZERO_FRACTION = 1e-3
ZERO_BOUND = 0.0


def reachable(A: np.ndarray, B: np.ndarray, H: np.ndarray, steps: int) -> np.ndarray:
    """``out[s, r]``: can a tube's inputs move ``H_r x`` ``s`` steps after the tube starts (its state fixed there)?"""
    n = A.shape[0]
    out = np.zeros((steps + 1, H.shape[0]), dtype=bool)
    ctrl = np.zeros((n, 0))
    scale = max(1.0, float(np.max(np.abs(B), initial=0.0)))
    for s in range(1, steps + 1):
        ctrl = np.concatenate([B, A @ ctrl], axis=1)
        Q = np.linalg.svd(ctrl, full_matrices=False)[0] if ctrl.size else ctrl
        rank = int(np.sum(np.linalg.svd(ctrl, compute_uv=False) > 1e-12 * scale))
        out[s] = np.linalg.norm(H @ Q[:, :rank], axis=1) > 1e-10 * np.maximum(np.linalg.norm(H, axis=1), 1e-300)
    return out


class TubeModel:
    """The model of the tubes at ``tubes`` with the QP's solution ``sol`` (see the module docstring).

    ``gamma`` (stacked like the QP's rows) adds guard weights ``gamma_a / nu`` on rows without a multiplier;
    ``released`` lists the pairs ``(a, t)`` kept out of the zero pairs.
    """

    def __init__(self, engine: Any, tubes: Any, sol: Any, mu_x: np.ndarray, *, gamma: np.ndarray | None = None,
                 released: frozenset = frozenset()) -> None:
        self.engine, self.tubes, self.sol, self.mu_x, self.released = engine, tubes, sol, mu_x, released
        nb = engine._nb
        big = max(1.0, float(np.max(mu_x, initial=0.0)), float(np.max(sol.mu_u, initial=0.0)))
        self.rows = _active_rows(engine, mu_x, sol.mu_u, 1e-10 * big)
        scale_x, scale_u = engine._FLOOR_X, engine._FLOOR_U
        eta_x = mu_x[:, None, :] / np.maximum(tubes.nx, scale_x)
        eta_u = sol.mu_u[:, None, :] / np.maximum(tubes.nu, scale_u)
        if gamma is not None and gamma.any():
            gx, gu = engine._unstack(gamma)
            eta_x = eta_x + gx[:, None, :] / np.maximum(tubes.nx, scale_x)
            eta_u = eta_u + gu[:, None, :] / np.maximum(tubes.nu, scale_u)
        # the pairs: smooth (a norm to model) and zero (an equation); a state row is moved by the tubes started
        # before it, an input row by those started at or before it
        smooth, zero = [], []
        for a, (kind, k, r, mu, i) in enumerate(self.rows):
            reach = (k - 1) * nb if kind == 0 else k * nb
            if reach <= 0:
                continue
            nu = tubes.nx[k, :reach, r] if kind == 0 else tubes.nu[k, :reach, r]
            top = max(ZERO_FRACTION * float(np.max(nu, initial=0.0)), ZERO_BOUND * (1.0 + abs(engine.qp_h[i])))
            for t in range(reach):
                movable = kind == 1 or engine._reach[k - t // nb - 1, r]
                if movable and nu[t] <= top and (a, t) not in released:
                    zero.append((a, t))
                    (eta_x if kind == 0 else eta_u)[k, t, r] = 0.0
                elif nu[t] > 0.0:
                    smooth.append((a, t, mu / nu[t]))
        self.zero = zero
        self.smooth = smooth
        self.gains, self.Sinv = engine._riccati(eta_x, eta_u)
        self.grad = _gradient(engine, tubes, mu_x, sol.mu_u, zero, self.rows)
        self.d0 = _affine(engine, self.gains, self.Sinv, -self.grad[0], -self.grad[1])
        self._Z: tuple[np.ndarray, np.ndarray] | None = None
        self._Gam: np.ndarray | None = None
        self._rows_arr: tuple | None = None

    @property
    def Zx(self) -> np.ndarray:
        """The responses of every tube to the active rows (made on first need)."""
        if self._Z is None:
            self._Z = _responses(self.engine, self.gains, self.Sinv, self.rows)
        return self._Z[0]

    @property
    def Zu(self) -> np.ndarray:
        self.Zx  # noqa: B018 - makes both
        return self._Z[1]

    # -- the pieces of the pair system ------------------------------------------------
    def _row_vector(self, a: int) -> np.ndarray:
        kind, k, r, _mu, _i = self.rows[a]
        e = self.engine
        return (e.Hlast[r] if k == e.T - 1 else e.Hx[r]) if kind == 0 else e.Hu[r]

    def _functionals(self) -> np.ndarray:
        """``Gamma[t, a, b]``: row ``b``'s functional on the response of tube ``t`` to row ``a``."""
        nA = len(self.rows)
        ntubes = self.Zx.shape[1]
        Gam = np.zeros((ntubes, nA, nA))
        for b, (kind, k, _r, _mu, _i) in enumerate(self.rows):
            Gam[:, :, b] = (self.Zx[k] if kind == 0 else self.Zu[k]) @ self._row_vector(b)
        return Gam

    def _row_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per active row: its kind, step, and its vector ``h_a`` on the states (zero for an input row) and inputs."""
        if self._rows_arr is None:
            e, nA = self.engine, len(self.rows)
            kind = np.asarray([row[0] for row in self.rows], dtype=int).reshape(nA)
            step = np.asarray([row[1] for row in self.rows], dtype=int).reshape(nA)
            hx, hu = np.zeros((nA, e.n)), np.zeros((nA, e.m))
            for a in range(nA):
                (hx if kind[a] == 0 else hu)[a] = self._row_vector(a)
            self._rows_arr = (kind, step, hx, hu)
        return self._rows_arr

    def _pairs_at(self, a: np.ndarray, t: np.ndarray, Phi: np.ndarray, Psi: np.ndarray) -> np.ndarray:
        """``H_r X^{k,t}`` of the pairs ``(a[p], t[p])`` on the tube arrays ``Phi``/``Psi``: ``(pairs, w)``."""
        kind, step, hx, hu = self._row_arrays()
        out = np.zeros((a.size, Phi.shape[3]))
        xs = kind[a] == 0
        if xs.any():
            out[xs] = np.einsum("pn,pnw->pw", hx[a[xs]], Phi[step[a[xs]], t[xs]])
        if (~xs).any():
            us = ~xs
            out[us] = np.einsum("pm,pmw->pw", hu[a[us]], Psi[step[a[us]], t[us]])
        return out

    def step(self, theta: float | None) -> tuple[np.ndarray, np.ndarray, dict] | None:
        """The steepest step (``theta=None``) or a Newton step; with the zero pairs' multipliers ``{(a, t): lam}``.

        ``None`` when the pair system has no solution.
        """
        tubes = self.tubes
        d0x, d0u = self.d0
        w = tubes.Phi.shape[3]
        use_smooth = theta is not None and bool(self.smooth)
        sm = self.smooth if use_smooth else []
        ns, nz = len(sm), len(self.zero)
        if ns + nz == 0:
            return d0x, d0u, {}
        if self._Gam is None:
            self._Gam = self._functionals()
        Gam = self._Gam
        sa = np.asarray([p[0] for p in sm], dtype=int)
        st = np.asarray([p[1] for p in sm], dtype=int)
        c = np.asarray([p[2] for p in sm], dtype=float)
        za = np.asarray([p[0] for p in self.zero], dtype=int)
        zt = np.asarray([p[1] for p in self.zero], dtype=int)
        nA = len(self.rows)
        # unit directions of the smooth pairs, the unconstrained step's changes along them, and the zero pairs'
        # equations H_r (Phi + d)^{k,t} = 0 (one per column)
        U = self._pairs_at(sa, st, tubes.Phi, tubes.Psi)
        U /= np.linalg.norm(U, axis=1, keepdims=True)
        s0 = np.einsum("pw,pw->p", self._pairs_at(sa, st, d0x, d0u), U)
        rc = self._pairs_at(za, zt, d0x, d0u) + self._pairs_at(za, zt, tubes.Phi, tubes.Psi)
        # With e = G_s d (the smooth pairs' changes) and rho = V'' P' e, the system is, per tube t,
        #   [I - theta M_ss C, M_sc; -theta M_cs C, M_cc] [e; lam] = [s0; rc] - [M_ss P; M_cs P] rho
        # (M_ss[(a,t),(b,t)] = Gamma_t[a,b] u_a'u_b, M_sc = Gamma_t[a,b] u_a', M_cc = Gamma_t[a,b] I), block diagonal
        # over the tubes: one sparse factorization for the right-hand side and the columns of rho, then
        # (I + V'' P' X_e) rho = V'' P' e_0.
        th = 0.0 if theta is None else float(theta)
        X = _pair_system(Gam, sa, st, c, U, za, zt, th, w, nA, s0, rc)
        e0, Xe = X[:ns, 0], X[:ns, 1:]
        lam0, Xl = X[ns:, 0].reshape(nz, w), X[ns:, 1:].reshape(nz, w, nA)
        y, lam = np.zeros(0), lam0
        if ns:
            V2 = self.engine.qp.value_hessian(np.asarray([row[4] for row in self.rows]))
            P = np.zeros((ns, nA))
            P[np.arange(ns), sa] = 1.0
            try:
                rho = np.linalg.solve(np.eye(nA) + V2 @ (P.T @ Xe), V2 @ (P.T @ e0))
            except np.linalg.LinAlgError:
                return None
            e = e0 - Xe @ rho
            lam = lam0 - Xl @ rho
            y = P @ rho - th * c * e
        if not (np.isfinite(y).all() and np.isfinite(lam).all()):
            return None
        # d = d0 - sum_p y_p Z_{a_p,t_p} u_p' - sum_q Z_{a_q,t_q} lam_q'
        Wt = np.zeros((self.Zx.shape[1], nA, w))
        if ns:
            np.add.at(Wt, (st, sa), y[:, None] * U)
        if nz:
            np.add.at(Wt, (zt, za), lam)
        dx = d0x - bmm(np.swapaxes(self.Zx, 2, 3), np.broadcast_to(Wt[None], (self.Zx.shape[0],) + Wt.shape))
        du = d0u - bmm(np.swapaxes(self.Zu, 2, 3), np.broadcast_to(Wt[None], (self.Zu.shape[0],) + Wt.shape))
        return dx, du, {pair: lam[q] for q, pair in enumerate(self.zero)}

    def dual_violations(self, lam: dict) -> list:
        """The zero pairs whose multiplier is outside the norm's subgradient ball ``||lam|| <= mu``."""
        return [pair for pair, v in lam.items()
                if np.linalg.norm(v) > self.rows[pair[0]][3] * (1.0 + 1e-9) + 1e-12]

    def zero_size(self) -> float:
        """The largest norm of a zero pair relative to its row's bound (zero at a KKT point)."""
        if not self.zero:
            return 0.0
        za = np.asarray([p[0] for p in self.zero], dtype=int)
        zt = np.asarray([p[1] for p in self.zero], dtype=int)
        bound = 1.0 + np.abs(self.engine.qp_h[np.asarray([row[4] for row in self.rows], dtype=int)[za]])
        return float(np.max(np.linalg.norm(self._pairs_at(za, zt, self.tubes.Phi, self.tubes.Psi), axis=1) / bound))


def _active_rows(engine: Any, mu_x: np.ndarray, mu_u: np.ndarray,
                 threshold: float) -> list[tuple[int, int, int, float, int]]:
    """The strongly active rows ``(kind, k, r, mu, QP index)``: kind 0 a state row (``r >= px``: terminal), 1 input."""
    T, px, pu = engine.T, engine.Hx.shape[0], engine.Hu.shape[0]
    N = T - 1
    rows = []
    for k, r in zip(*np.nonzero(mu_x[1:] > threshold)):
        k, r = int(k) + 1, int(r)
        index = (k - 1) * px + r if r < px else N * (px + pu) + (r - px)
        rows.append((0, k, r, float(mu_x[k, r]), index))
    for k, r in zip(*np.nonzero(mu_u > threshold)):
        rows.append((1, int(k), int(r), float(mu_u[k, r]), N * px + int(k) * pu + int(r)))
    return rows


def _affine(engine: Any, gains: np.ndarray, Sinv: np.ndarray, fx: np.ndarray,
            fu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The minimizer of ``1/2 d' K d - <f, d>`` over the tubes' directions (``d`` zero where a tube starts).

    ``fx`` ``(T, tubes, n, w)`` and ``fu`` ``(T-1, tubes, m, w)``: the linear terms on the states and inputs.
    """
    A, B, T, nb = engine.A, engine.B, engine.T, engine._nb
    ntubes = (T - 1) * nb
    w = fx.shape[3]
    p = -np.swapaxes(fx[T - 1], 1, 2).copy()  # row form: p[t] is (w, n), one adjoint per column of a tube
    kappa = np.zeros((T - 1, ntubes, w, engine.m))
    for k in range(T - 2, 0, -1):
        act = k * nb
        p = p[:act]
        fuk = np.swapaxes(fu[k, :act], 1, 2)
        Bp = rmul(p, B)
        kappa[k, :act] = bmm(fuk - Bp, np.swapaxes(Sinv[k, :act], 1, 2))
        p = -np.swapaxes(fx[k, :act], 1, 2) + rmul(p, A) + bmm(Bp - fuk, gains[k, :act])
    dx = np.zeros((T, ntubes, w, engine.n))
    du = np.zeros((T - 1, ntubes, w, engine.m))
    for k in range(1, T - 1):
        act = slice(0, k * nb)
        du[k, act] = bmm(dx[k, act], np.swapaxes(gains[k, act], 1, 2)) + kappa[k, act]
        dx[k + 1, act] = rmul(dx[k, act], A.T) + rmul(du[k, act], B.T)
    return np.swapaxes(dx, 2, 3), np.swapaxes(du, 2, 3)


def _gradient(engine: Any, tubes: Any, mu_x: np.ndarray, mu_u: np.ndarray, zero: list,
              rows: list) -> tuple[np.ndarray, np.ndarray]:
    """The gradient of the step's cost in the tubes with the zero pairs' norms left out: ``sum_r mu_r H_r' u_r'``
    per tube and time plus the tube cost's ``2 eps (Q Phi, R Psi)``."""
    T = engine.T
    cx = mu_x[:, None, :] / np.where(tubes.nx > 0, tubes.nx, np.inf)
    cu = mu_u[:, None, :] / np.where(tubes.nu > 0, tubes.nu, np.inf)
    for a, t in zero:
        kind, k, r, _mu, _i = rows[a]
        (cx if kind == 0 else cu)[k, t, r] = 0.0
    gx = np.zeros_like(tubes.Phi)
    px = engine.Hx.shape[0]
    gx[1:T - 1] = lmul(engine.Hx.T, cx[1:T - 1, :, :px, None] * lmul(engine.Hx, tubes.Phi[1:T - 1]))
    gx[T - 1] = lmul(engine.Hlast.T, cx[T - 1, :, :, None] * lmul(engine.Hlast, tubes.Phi[T - 1]))
    gu = np.zeros_like(tubes.Psi)
    gu[1:] = lmul(engine.Hu.T, cu[1:, :, :, None] * lmul(engine.Hu, tubes.Psi[1:]))
    gx += lmul(engine._Wx0, tubes.Phi)
    gu += lmul(engine._Wu0, tubes.Psi)
    return gx, gu


def _responses(engine: Any, gains: np.ndarray, Sinv: np.ndarray, rows: list) -> tuple[np.ndarray, np.ndarray]:
    """``Z[a]`` of every tube: the minimizer of ``1/2 d' K d - <h_a, d(k_a)>`` over the tube's directions.

    Returns ``Zx`` ``(T, tubes, |A|, n)`` and ``Zu`` ``(T-1, tubes, |A|, m)`` (zero before a tube starts).
    """
    T = engine.T
    ntubes, nA = (T - 1) * engine._nb, len(rows)
    fx = np.zeros((T, ntubes, engine.n, nA))
    fu = np.zeros((T - 1, ntubes, engine.m, nA))
    for a, (kind, k, r, _mu, _i) in enumerate(rows):
        if kind == 0:
            fx[k, :, :, a] = engine.Hlast[r] if k == T - 1 else engine.Hx[r]
        else:
            fu[k, :, :, a] = engine.Hu[r]
    Zx, Zu = _affine(engine, gains, Sinv, fx, fu)
    return np.swapaxes(Zx, 2, 3), np.swapaxes(Zu, 2, 3)


def _same_group(groups: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every ordered pair ``(i, j)`` of indices with ``groups[i] == groups[j]`` (``i == j`` included)."""
    order = np.argsort(groups, kind="stable")
    g = groups[order]
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]]) if g.size else np.zeros(0, dtype=int)
    sizes = np.diff(np.r_[starts, g.size])
    size_of, start_of = np.repeat(sizes, sizes), np.repeat(starts, sizes)
    i = np.repeat(np.arange(g.size), size_of)
    offset = np.arange(i.size) - np.repeat(np.cumsum(size_of) - size_of, size_of)
    return order[i], order[start_of[i] + offset]


def _pair_system(Gam: np.ndarray, sa: np.ndarray, st: np.ndarray, c: np.ndarray, U: np.ndarray, za: np.ndarray,
                 zt: np.ndarray, th: float, w: int, nA: int, s0: np.ndarray, rc: np.ndarray) -> np.ndarray:
    """Solve the pair system of :meth:`TubeModel.step` for its right-hand side and the columns of ``rho``.

    Unknowns: the smooth pairs' ``e`` (``ns``) and the zero pairs' ``lam`` (``nz * w``, pair-major); the matrix is
    block diagonal over the tubes and is factorized at once (sparse LU); a singular block gets its least-squares
    solution (tube by tube). Returns ``X`` ``(ns + nz w, 1 + nA)``.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    ns, nz = sa.size, za.size
    N = ns + nz * w
    i, j = _same_group(np.concatenate([st, zt]))
    cols = np.arange(w)
    rows_l, cols_l, vals_l = [], [], []
    R = np.zeros((N, 1 + nA))
    R[:ns, 0] = s0
    R[ns:, 0] = rc.ravel()
    # smooth-smooth: delta - theta Gamma[a_i, a_j] u_i'u_j c_j; rho's columns: Gamma[a_i, a_j] u_i'u_j at row a_j
    m = (i < ns) & (j < ns)
    p, q = i[m], j[m]
    g = Gam[st[p], sa[p], sa[q]] * np.einsum("pw,pw->p", U[p], U[q])
    rows_l.append(p), cols_l.append(q), vals_l.append((p == q) - th * g * c[q])
    np.add.at(R, (p, 1 + sa[q]), g)
    # smooth-zero: Gamma[a_p, a_q] u_p[col] at (p, q col); zero-smooth: -theta c_p times it at (q col, p); rho's
    # columns of the zero rows: Gamma[a_p, a_q] u_p[col] at row a_p
    m = (i < ns) & (j >= ns)
    p, q = i[m], j[m] - ns
    g = (Gam[st[p], sa[p], za[q]][:, None] * U[p]).ravel()
    pr, qc = np.repeat(p, w), (ns + q[:, None] * w + cols).ravel()
    rows_l += [pr, qc]
    cols_l += [qc, pr]
    vals_l += [g, -th * g * np.repeat(c[p], w)]
    np.add.at(R, (qc, 1 + np.repeat(sa[p], w)), g)
    # zero-zero: Gamma[a_q, a_r] on the diagonal of the columns
    m = (i >= ns) & (j >= ns)
    q, r = i[m] - ns, j[m] - ns
    g = np.repeat(Gam[zt[q], za[q], za[r]], w)
    rows_l.append((ns + q[:, None] * w + cols).ravel())
    cols_l.append((ns + r[:, None] * w + cols).ravel())
    vals_l.append(g)
    L = sp.csc_array((np.concatenate(vals_l), (np.concatenate(rows_l), np.concatenate(cols_l))), shape=(N, N))
    try:
        X = spla.splu(L).solve(R)
        if np.isfinite(X).all():
            return X
    except RuntimeError:  # an exactly singular block
        pass
    X = np.zeros((N, 1 + nA))
    tube_of = np.concatenate([st, np.repeat(zt, w)])
    Ld = L.tocsr()
    for t in np.unique(tube_of):
        idx = np.flatnonzero(tube_of == t)
        X[idx] = np.linalg.lstsq(Ld[idx][:, idx].toarray(), R[idx], rcond=None)[0]
    return X
