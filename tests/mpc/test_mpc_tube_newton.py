"""The tube engine's Newton steps, zero pairs and certificate (slspy.mpc.tube_newton) against independent references.

- the QP's value Hessian in the tightenings against finite differences of the multipliers (DAQP re-solved);
- the one-gemm stack products against numpy's own ``matmul``;
- binding steps on the box (an l1 support function: its optimal tubes are sparse, the zero pairs) certified and equal
  to the plain cvxpy SOCP of tests/mpc_reference.py, with every zero pair's multiplier inside the norm's subgradient
  ball (recomputed here from the model).
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np
from mpc_reference import robust_tube_reference

from slspy.mpc.batched import bmm, lmul, rmul
from slspy.mpc.plants import mass_spring_chain
from slspy.mpc.qp import CondensedQP
from slspy.mpc.tube import TubeEngine
from slspy.mpc.tube_newton import TubeModel


def _chain(masses=3):
    plant = mass_spring_chain(masses)
    return np.asarray(plant.A), np.asarray(plant.B2)


def test_the_value_hessian_is_the_multipliers_sensitivity():
    """dmu/dbeta on the active rows equals V'' = (G_A H^-1 G_A')^-1: central differences of the QP's multipliers."""
    A, B = _chain()
    n, m = B.shape
    T = 8
    qp = CondensedQP(A, B, np.eye(n), np.eye(m), horizon=T, Hx=np.vstack([np.eye(n), -np.eye(n)]),
                     hx=np.full(2 * n, 4.0), Hu=np.vstack([np.eye(m), -np.eye(m)]), hu=np.full(2 * m, 4.0))
    x0 = np.tile([3.0, 0.0], 3)
    beta = np.full(qp.n_rows, 0.3)

    def stacked_mu(b):
        sol = qp.solve(x0, b)
        return np.concatenate([sol.mu_x[1:].ravel(), sol.mu_u.ravel(), sol.mu_f])

    mu = stacked_mu(beta)
    active = np.flatnonzero(mu > 1e-8)
    assert active.size >= 2
    V2 = qp.value_hessian(active)
    h = 1e-6
    for col, row in enumerate(active):
        e = np.zeros(qp.n_rows)
        e[row] = h
        fd = (stacked_mu(beta + e) - stacked_mu(beta - e))[active] / (2 * h)
        np.testing.assert_allclose(fd, V2[:, col], rtol=1e-5, atol=1e-6 * np.max(np.abs(V2)))


def test_the_stack_products_equal_matmul():
    rng = np.random.default_rng(0)
    H = rng.normal(size=(7, 60))
    X = rng.normal(size=(3, 4, 60, 55))
    np.testing.assert_allclose(lmul(H, X), H @ X, rtol=1e-12, atol=1e-12)
    Y = rng.normal(size=(3, 4, 55, 60))
    A = rng.normal(size=(60, 9))
    np.testing.assert_allclose(rmul(Y, A), Y @ A, rtol=1e-12, atol=1e-12)
    Z = rng.normal(size=(3, 4, 60, 50))
    np.testing.assert_allclose(bmm(Y, Z), Y @ Z, rtol=1e-12, atol=1e-12)
    small = rng.normal(size=(5, 3, 4))
    np.testing.assert_allclose(bmm(small, np.swapaxes(small, 1, 2)), small @ np.swapaxes(small, 1, 2))


def _check_zero_pairs(engine, x0, T):
    """The model at the returned point: its zero pairs are zero and their multipliers are subgradients of the norm
    (``||lambda|| <= mu``); returns how many zero pairs it has."""
    point = engine._point(x0, engine._tubes)
    px = engine.Hx.shape[0]
    mu_x = np.zeros((T, engine.Hlast.shape[0]))
    mu_x[:, :px] = point.sol.mu_x
    mu_x[T - 1, px:] = point.sol.mu_f
    model = TubeModel(engine, point.tubes, point.sol, mu_x)
    if model.zero:
        _dx, _du, lam = model.step(None)
        assert model.zero_size() <= 1e-8
        for (a, _t), value in lam.items():
            assert np.linalg.norm(value) <= model.rows[a][3] * (1.0 + 1e-6) + 1e-9
    return len(model.zero)


def test_binding_steps_are_certified_through_zero_pairs():
    """On the mass-spring chain with a tube cost, the steps next to the constraints bind through tubes whose norm on
    a row is zero at the optimum (a saturated row left out of the tube): the engine certifies them with zero pairs and
    reaches the SOCP's optimum, nominal cost, inputs and tube cost."""
    A, B = _chain()
    n, m = B.shape
    T, E, weight = 8, 0.1 * np.eye(n), 0.05
    engine = TubeEngine(A, B, np.eye(n), np.eye(m), horizon=T, Hx=np.vstack([np.eye(n), -np.eye(n)]),
                        hx=np.full(2 * n, 4.0), Hu=np.vstack([np.eye(m), -np.eye(m)]), hu=np.full(2 * m, 4.0), E=E,
                        tube_weight=weight)
    with_zero = 0
    for start in (2.8, 2.9):  # one engine: each step starts from the last step's tubes
        x0 = np.tile([start, 0.0], 3)
        sol = engine.solve(x0)
        assert sol is not None
        prob, z, v = robust_tube_reference(A, B, T, x0, 4.0, 4.0, E, lambda M: cp.norm(M, 2, axis=1),
                                           tube_weight=weight)
        nominal = float(np.sum(z ** 2) + np.sum(v ** 2))
        cost = float(np.sum(sol.x_pred ** 2) + np.sum(sol.u_pred ** 2))
        assert abs(cost - nominal) <= 1e-6 * (1.0 + nominal)
        np.testing.assert_allclose(sol.u_pred, v, atol=1e-5)
        assert abs(sol.tube_cost - (prob.value - nominal)) <= 1e-6 * (1.0 + prob.value)
        with_zero += _check_zero_pairs(engine, x0, T) > 0
    assert with_zero >= 1


def test_binding_box_steps_are_certified():
    """The box's l1 support function: binding steps (rows bind on the way; the robust optimum is the nominal one)
    certified from the previous step's tubes and equal to the SOCP's optimum."""
    A, B = _chain()
    n, m = B.shape
    T, E = 8, 0.1 * np.eye(n)
    engine = TubeEngine(A, B, np.eye(n), np.eye(m), horizon=T, Hx=np.vstack([np.eye(n), -np.eye(n)]),
                        hx=np.full(2 * n, 4.0), Hu=np.vstack([np.eye(m), -np.eye(m)]), hu=np.full(2 * m, 4.0), E=E,
                        separable=True)
    certified = 0
    for start in (2.5, 2.6, 2.7):  # one engine: each step starts from the last step's tubes
        x0 = np.tile([start, 0.0], 3)
        sol = engine.solve(x0)
        prob, z, v = robust_tube_reference(A, B, T, x0, 4.0, 4.0, E, lambda M: cp.sum(cp.abs(M), axis=1))
        assert prob.status == "optimal"
        if sol is None:
            continue
        certified += 1
        nominal = float(np.sum(z ** 2) + np.sum(v ** 2))
        cost = float(np.sum(sol.x_pred ** 2) + np.sum(sol.u_pred ** 2))
        assert abs(cost - nominal) <= 1e-6 * (1.0 + nominal)
        np.testing.assert_allclose(sol.u_pred, v, atol=1e-5)
        assert sol.iterations > 0  # it had to move the tubes
        _check_zero_pairs(engine, x0, T)
    assert certified >= 2


def test_the_pair_system_is_solved_tube_by_tube():
    """The pair system (block diagonal over the tubes, factorized at once) against each tube's block written densely
    from the formulas of TubeModel.step and solved by numpy, on random data with two tubes sharing rows."""
    from slspy.mpc.tube_newton import _pair_system

    rng = np.random.default_rng(3)
    nA, w, th = 4, 3, 1.0
    Gam = rng.normal(size=(3, nA, nA))
    Gam = Gam @ np.swapaxes(Gam, 1, 2) + np.eye(nA)  # a Gram matrix per tube
    sa, st = np.array([0, 2, 1, 3, 0]), np.array([0, 0, 1, 1, 2])
    za, zt = np.array([1, 3, 2]), np.array([0, 0, 2])
    c = rng.uniform(0.1, 0.5, sa.size)
    U = rng.normal(size=(sa.size, w))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    s0, rc = rng.normal(size=sa.size), rng.normal(size=(za.size, w))
    X = _pair_system(Gam, sa, st, c, U, za, zt, th, w, nA, s0, rc)
    ns = sa.size
    for t in range(3):
        si, zi = np.flatnonzero(st == t), np.flatnonzero(zt == t)
        G = Gam[t]
        Gss = G[np.ix_(sa[si], sa[si])] * (U[si] @ U[si].T)
        Gsc = np.zeros((si.size, zi.size * w))
        for p, a in enumerate(sa[si]):
            for q, b in enumerate(za[zi]):
                Gsc[p, q * w:(q + 1) * w] = G[a, b] * U[si][p]
        Gcc = np.kron(G[np.ix_(za[zi], za[zi])], np.eye(w))
        L = np.block([[np.eye(si.size) - th * Gss * c[si][None, :], Gsc], [-th * Gsc.T * c[si][None, :], Gcc]])
        P = np.zeros((si.size, nA))
        P[np.arange(si.size), sa[si]] = 1.0
        R = np.column_stack([np.concatenate([s0[si], rc[zi].ravel()]), np.vstack([Gss @ P, Gsc.T @ P])])
        expected = np.linalg.solve(L, R)
        zrows = (ns + zi[:, None] * w + np.arange(w)).ravel()
        np.testing.assert_allclose(X[np.concatenate([si, zrows])], expected, rtol=1e-10, atol=1e-12)
