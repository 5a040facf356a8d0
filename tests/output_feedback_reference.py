"""Independent references for the output-feedback tests (SLS, IOP and LQG), written from the math.

The LQG cost from scipy's two DAREs and a Lyapunov equation (general weights and noises, ``D11`` and ``D22``), a
brute-force simulation of the plant equations, the designed closed-loop impulse responses, Markov parameters of a
state-space model, and a plain cvxpy formulation of localized output-feedback H2 SLS. Nothing here uses slspy's
synthesis code.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as la

import slspy


def lqg_reference(system: slspy.LTISystem) -> float:
    """``||T_zw||_2^2`` of the current-measurement LQG loop, general weights and noises.

    Control DARE with cross term ``N = C1'D12``; full-information feed-forward ``F0`` on ``w``; predictor DARE
    with ``W = B1B1'``, ``V = D21D21'``, ``S = B1D21'``; the filter ``x[t|t] = x[t|t-1] + Lx e``,
    ``w[t|t] = Lw e`` with ``e = y - D22 u - C2 x[t|t-1]``; ``u = F x[t|t] + F0 w[t|t]``. The closed loop in
    the state ``[x; x[t|t-1]]`` (``D22`` cancels in ``e``) and its Gramian from a Lyapunov equation.
    """
    d = system.dense
    A, B1, B2, C1, D11, D12, C2, D21 = (d(k) for k in ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21"))
    Q, R, N = C1.T @ C1, D12.T @ D12, C1.T @ D12
    P = la.solve_discrete_are(A, B2, Q, R, s=N)
    RP = R + B2.T @ P @ B2
    F = -np.linalg.solve(RP, B2.T @ P @ A + N.T)
    F0 = -np.linalg.solve(RP, B2.T @ P @ B1 + D12.T @ D11)
    Sigma = la.solve_discrete_are(A.T, C2.T, B1 @ B1.T, D21 @ D21.T, s=B1 @ D21.T)
    Minv = np.linalg.inv(C2 @ Sigma @ C2.T + D21 @ D21.T)
    Lx, Lw = Sigma @ C2.T @ Minv, D21.T @ Minv
    G = F @ Lx + F0 @ Lw  # u = F x_pred + G e
    J = A @ Lx + B1 @ Lw  # x_pred+ = A x_pred + B2 u + J e
    Ac = np.block([[A + B2 @ G @ C2, B2 @ (F - G @ C2)], [J @ C2 + B2 @ G @ C2, A - J @ C2 + B2 @ (F - G @ C2)]])
    Bc = np.vstack([B1 + B2 @ G @ D21, J @ D21 + B2 @ G @ D21])
    Cc = np.hstack([C1 + D12 @ G @ C2, D12 @ (F - G @ C2)])
    Dc = D11 + D12 @ G @ D21
    Wc = la.solve_discrete_lyapunov(Ac, Bc @ Bc.T)
    return float(np.trace(Cc @ Wc @ Cc.T) + np.sum(Dc**2))


def brute_force_impulses(system: slspy.LTISystem, controller, horizon: int):
    """``x[t]``, ``u[t]``, ``y[t]`` for ``w[0] = e_j`` (every ``j``), by the plant equations written out here.

    The loop ``u = K0 y + r``, ``y = C2 x + D21 w + D22 u`` is solved at each step with the controller's
    feed-through ``K0``; returns arrays ``(horizon, dim, n_w)``.
    """
    d = system.dense
    A, B1, B2, C2, D21, D22 = (d(k) for k in ("A", "B1", "B2", "C2", "D21", "D22"))
    n, n_w = B1.shape
    m, p = B2.shape[1], C2.shape[0]
    X, U, Y = np.zeros((horizon, n, n_w)), np.zeros((horizon, m, n_w)), np.zeros((horizon, p, n_w))
    for j in range(n_w):
        controller.reset()
        x = np.zeros(n)
        for t in range(horizon):
            w = np.zeros(n_w)
            w[j] = 1.0 if t == 0 else 0.0
            K0 = controller.feedthrough
            y_open = C2 @ x + D21 @ w
            rest = controller.output(y_open) - K0 @ y_open
            u = np.linalg.solve(np.eye(m) - K0 @ D22, K0 @ y_open + rest)
            y = y_open + D22 @ u
            controller.update(y, u)
            X[t, :, j], U[t, :, j], Y[t, :, j] = x, u, y
            x = A @ x + B1 @ w + B2 @ u
    return X, U, Y


def padded(a, taps: int) -> np.ndarray:
    a = np.asarray(a.toarray() if hasattr(a, "toarray") else a)
    out = np.zeros((taps, *a.shape[1:]))
    k = min(taps, a.shape[0])
    out[:k] = a[:k]
    return out


def designed_impulses(system: slspy.LTISystem, maps, horizon: int):
    """``x = Phi_xx B1 + Phi_xy D21``, ``u = Phi_ux B1 + Phi_uy D21`` (coefficient ``t`` at time ``t``)."""
    d = system.dense
    B1, D21 = d("B1"), d("D21")
    x = padded(maps["xx"], horizon) @ B1 + padded(maps["xy"], horizon) @ D21
    u = padded(maps["ux"], horizon) @ B1 + padded(maps["uy"], horizon) @ D21
    return x, u


def markov(A, B, C, D, taps: int) -> np.ndarray:
    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    out, power = [D], np.eye(A.shape[0])
    for _ in range(1, taps):
        out.append(C @ power @ B)
        power = A @ power
    return np.array(out)


def cvxpy_output_feedback_h2(system: slspy.LTISystem, horizon: int, masks: dict[str, np.ndarray]):
    """Output-feedback H2 SLS written directly in cvxpy: both achievability equations, support masks.

    ``Phi_xx[t+1] = A Phi_xx[t] + B2 Phi_ux[t] = Phi_xx[t] A + Phi_xy[t] C2`` (plus ``I`` at ``t = 0``), and
    likewise for the other maps; ``Phi_xx[0] = Phi_ux[0] = Phi_xy[0] = 0``, every map zero beyond ``T``;
    objective ``sum_t ||[C1 D12] Phi[t] [B1; D21] + D11 delta_t||_F^2``.
    """
    import cvxpy as cp

    d = system.dense
    A, B1, B2, C1, D11, D12, C2, D21 = (d(k) for k in ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21"))
    n, m, p, T = A.shape[0], B2.shape[1], C2.shape[0], horizon
    shapes = {"xx": (n, n), "ux": (m, n), "xy": (n, p), "uy": (m, p)}
    phi = {k: [cp.Variable(s) for _ in range(T + 2)] for k, s in shapes.items()}
    cons = [phi[k][T + 1] == 0 for k in shapes]
    cons += [phi[k][0] == 0 for k in ("xx", "ux", "xy")]
    for k, mask in masks.items():
        for t in range(T + 1):
            off = ~mask[t]
            if off.any():
                cons.append(cp.multiply(off.astype(float), phi[k][t]) == 0)
    xx, ux, xy, uy = (phi[k] for k in ("xx", "ux", "xy", "uy"))
    for t in range(T + 1):
        eye = np.eye(n) if t == 0 else np.zeros((n, n))
        cons += [xx[t + 1] == A @ xx[t] + B2 @ ux[t] + eye, xy[t + 1] == A @ xy[t] + B2 @ uy[t],
                 xx[t + 1] == xx[t] @ A + xy[t] @ C2 + eye, ux[t + 1] == ux[t] @ A + uy[t] @ C2]
    cost = 0
    for t in range(T + 1):
        z = C1 @ (xx[t] @ B1 + xy[t] @ D21) + D12 @ (ux[t] @ B1 + uy[t] @ D21) + (D11 if t == 0 else 0)
        cost = cost + cp.sum_squares(z)
    problem = cp.Problem(cp.Minimize(cost), cons)
    problem.solve(solver="CLARABEL")
    return problem.value, {k: np.array([v.value for v in phi[k][: T + 1]]) for k in shapes}
