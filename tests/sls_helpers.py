"""Shared fixtures for the SLS tests: the paper's plants and independent references."""

from __future__ import annotations

import numpy as np
import scipy.linalg as la

import slspy
from slspy.analysis import closed_loop, h2_norm


def paper_chain(n: int = 10) -> slspy.LTISystem:
    return slspy.systems.chain(n)


def output_feedback_chain(n: int = 10, *, sigma: float = 1.0, D22=None) -> slspy.LTISystem:
    """The paper's LQG setup: B1 = [I 0], D21 = [0 sigma I], C2 = I."""
    base = slspy.systems.chain(n)
    eye, zero = np.eye(n), np.zeros((n, n))
    return slspy.LTISystem(
        A=base.A, B1=np.hstack([eye, zero]), B2=eye, C1=np.vstack([eye, zero]), D12=np.vstack([zero, eye]),
        C2=eye, D21=np.hstack([zero, sigma * eye]), D22=D22,
    )


def lqr_cost(system: slspy.LTISystem) -> float:
    """trace(B1' P B1) with P from scipy's DARE (Q = C1'C1, R = D12'D12)."""
    d = system.dense
    P = la.solve_discrete_are(d("A"), d("B2"), d("C1").T @ d("C1"), d("D12").T @ d("D12"))
    return float(np.trace(d("B1").T @ P @ d("B1")))


def lqg_cost(system: slspy.LTISystem) -> float:
    """Squared H2 norm of the current-measurement LQG loop (Lyapunov equation)."""
    controller = slspy.LQG().synthesize(system)
    return h2_norm(*closed_loop(system, controller)) ** 2


def impulse_responses(system, controller, *, horizon: int, scale: float = 1.0):
    """Simulate unit impulses on every disturbance; returns x, u as (horizon, n_dist, dim)."""
    xs, us = [], []
    for j in range(system.n_disturbances):
        noise = slspy.noise.ImpulseNoise(n_w=system.n_disturbances, index=j, magnitude=scale)
        res = slspy.Simulator(system=system, controller=controller, noise=noise, horizon=horizon).run()
        xs.append(res.x)
        us.append(res.u)
    return np.stack(xs, axis=1), np.stack(us, axis=1)


def conv(a, b):
    """Reference FIR product by the double loop (independent of the library)."""
    out = np.zeros((a.shape[0] + b.shape[0] - 1, a.shape[1], b.shape[2]))
    for i in range(a.shape[0]):
        for j in range(b.shape[0]):
            out[i + j] += a[i] @ b[j]
    return out


def assert_output_feedback_realization(system, result, *, sigma: float, horizon: int, atol: float = 1e-8):
    """Simulate impulses on every disturbance of a ``B1 = [I 0]``, ``D21 = [0 sigma I]`` plant and compare
    with the designed maps: process noise gives ``x = Phi_xx e_j``, ``u = Phi_ux e_j``; measurement noise
    ``x = sigma Phi_xy e_j``, ``u = sigma Phi_uy e_j`` (zero beyond the FIR horizon)."""
    n = system.n_states
    x, u = impulse_responses(system, result.controller, horizon=horizon)
    maps = {}
    for k, v in result.maps.items():
        v = np.asarray(v)
        maps[k] = np.zeros((horizon, *v.shape[1:]))
        maps[k][: v.shape[0]] = v
    np.testing.assert_allclose(x[:, :n], np.transpose(maps["xx"], (0, 2, 1)), atol=atol)
    np.testing.assert_allclose(u[:, :n], np.transpose(maps["ux"], (0, 2, 1)), atol=atol)
    np.testing.assert_allclose(x[:, n:], sigma * np.transpose(maps["xy"], (0, 2, 1)), atol=atol)
    np.testing.assert_allclose(u[:, n:], sigma * np.transpose(maps["uy"], (0, 2, 1)), atol=atol)


def random_plant(n, m, p, *, rho, seed, sigma=0.5, correlated=False, D22=False, D11=False):
    """``B1 = [I 0]``, ``D21 = [0 sigma I]``, diagonal Q and R (or perturbed, correlated weights)."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= rho / max(abs(np.linalg.eigvals(A)))
    B2, C2 = rng.normal(size=(n, m)), rng.normal(size=(p, n))
    B1 = np.hstack([np.eye(n), np.zeros((n, p))])
    D21 = np.hstack([np.zeros((p, n)), sigma * np.eye(p)])
    C1 = np.vstack([np.diag(rng.uniform(0.7, 1.5, n)), np.zeros((m, n))])
    D12 = np.vstack([np.zeros((n, m)), np.diag(rng.uniform(0.7, 1.5, m))])
    if correlated:
        C1, D12 = C1 + 0.3 * rng.normal(size=C1.shape), D12 + 0.2 * rng.normal(size=D12.shape)
        B1, D21 = B1 + 0.3 * rng.normal(size=B1.shape), D21 + 0.2 * rng.normal(size=D21.shape)
    extra = {}
    if D22:
        extra["D22"] = rng.normal(size=(p, m))
    if D11:
        extra["D11"] = 0.1 * rng.normal(size=(C1.shape[0], B1.shape[1]))
    return slspy.LTISystem(A=A, B1=B1, B2=B2, C1=C1, D12=D12, C2=C2, D21=D21, state_feedback=False, **extra)


#: random output-feedback plants (:func:`random_plant`'s arguments) for the LQG references
LQG_CASES = {
    "uncorrelated, partial sensing": dict(n=4, m=2, p=3, rho=0.9, seed=1),
    "correlated weights and noises": dict(n=4, m=2, p=3, rho=0.9, seed=1, correlated=True),
    "unstable, D11 and D22": dict(n=5, m=2, p=2, rho=1.1, seed=2, correlated=True, D22=True, D11=True),
    "SISO": dict(n=3, m=1, p=1, rho=0.5, seed=3),
    "wide B2 (5 inputs, 1 sensor)": dict(n=3, m=5, p=1, rho=0.8, seed=4, D22=True),
    "tall C2 (1 input, 6 sensors)": dict(n=3, m=1, p=6, rho=0.8, seed=5, D22=True),
    "square, unstable, correlated": dict(n=6, m=6, p=6, rho=1.3, seed=6, correlated=True),
}


def assert_achievable_and_localized(system, maps, locality, *, atol: float):
    """State-feedback maps ``maps["x"], maps["u"]`` meet ``Phi_x[1] = I``, ``Phi_x[t+1] = A Phi_x[t] + B2 Phi_u[t]``,
    the FIR end ``A Phi_x[T] + B2 Phi_u[T] = 0`` (to ``atol``; ``Phi_x[0] = 0`` to ``atol / 10``) and vanish off
    ``locality``'s supports."""
    A, B2 = system.dense("A"), system.dense("B2")
    px, pu = maps["x"], maps["u"]
    T = px.shape[0] - 1
    np.testing.assert_allclose(px[0], 0.0, atol=atol / 10)
    np.testing.assert_allclose(px[1], np.eye(system.n_states), atol=atol)
    for t in range(1, T):
        np.testing.assert_allclose(px[t + 1], A @ px[t] + B2 @ pu[t], atol=atol)
    np.testing.assert_allclose(A @ px[T] + B2 @ pu[T], 0.0, atol=atol)
    masks = locality.support(system, T)
    assert np.all(px[~masks["x"]] == 0) and np.all(pu[~masks["u"]] == 0)
