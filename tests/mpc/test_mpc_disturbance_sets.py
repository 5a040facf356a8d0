"""The disturbance-set interface (slspy.mpc.disturbances.DisturbanceSet) against independent references.

Support functions: closed forms (box, ball, ellipsoid with its maximizer) and an LP solved here with
scipy.optimize.linprog (polytope); projections: QPs / SOCPs written here with cvxpy; the engines through the
interface alone (a set of a class the engines have never seen, solved like the equivalent built-in one).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from slspy.exceptions import (
    DimensionError,
    InvalidTypeError,
    InvalidValueError,
)
from slspy.mpc import (
    SLSMPC,
    DisturbanceSet,
    EllipsoidalDisturbance,
    LinearConstraint,
    LocallyBoundedDisturbance,
    PolytopicDisturbance,
)
from slspy.mpc.disturbances import as_disturbance_set

RNG = np.random.default_rng(7)
TIGHT = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
H = RNG.normal(size=(6, 3))
H[2] = 0.0  # a zero row: support 0


def test_support_of_a_box_is_its_closed_form():
    box = PolytopicDisturbance(np.diag([2.0, -1.0, 1.0]), lower=[-0.2, -0.3, 0.0], upper=[0.4, 0.3, 0.5])
    lb, ub = np.array([-0.1, -0.3, 0.0]), np.array([0.2, 0.3, 0.5])  # 2 w0 in [-0.2, 0.4]; -w1 in [-0.3, 0.3]
    np.testing.assert_allclose(box.intervals(3)[0], lb)
    np.testing.assert_allclose(box.intervals(3)[1], ub)
    want = np.sum(np.maximum(H * ub, H * lb), axis=1)
    np.testing.assert_allclose(box.support(H), want, rtol=1e-9, atol=1e-12)


def test_support_of_a_polytope_is_the_lp_optimum():
    from scipy.optimize import linprog

    G = np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]])
    lower, upper = np.array([-0.2, -0.1, -0.3, -0.5]), np.array([0.2, 0.1, 0.3, np.inf])
    W = PolytopicDisturbance(sp.csr_array(G), lower=lower, upper=upper)
    got = W.support(H)
    for h, value in zip(H, got):
        fin_u, fin_l = np.isfinite(upper), np.isfinite(lower)
        res = linprog(-h, A_ub=np.vstack([G[fin_u], -G[fin_l]]), b_ub=np.concatenate([upper[fin_u], -lower[fin_l]]),
                      bounds=(None, None), method="highs")
        assert res.status == 0
        assert value == pytest.approx(-res.fun, rel=1e-9, abs=1e-12)
    with pytest.raises(InvalidValueError, match="unbounded"):
        PolytopicDisturbance(np.array([[1.0, 0.0]]), lower=-1, upper=1).support([[0.0, 1.0]])


def test_support_of_a_ball_and_an_ellipsoid_and_their_maximizers():
    ball = LocallyBoundedDisturbance(sigma=0.4)
    np.testing.assert_allclose(ball.support(H), 0.4 * np.sqrt(np.sum(H * H, axis=1)), rtol=1e-12)
    E = np.array([[1.0, 0.5], [0.0, 2.0], [1.0, 0.0]])  # a flat ellipsoid in R^3
    W = EllipsoidalDisturbance(E)
    got = W.support(H)
    for h, value in zip(H, got):
        g = E.T @ h
        if not np.any(g):
            assert value == 0.0
            continue
        w_star = E @ (g / np.linalg.norm(g))  # attains h' w over {E e : ||e|| <= 1}
        assert value == pytest.approx(h @ w_star, rel=1e-12)
        e = RNG.normal(size=(2000, 2))
        e /= np.linalg.norm(e, axis=1, keepdims=True)
        assert np.max((E @ e.T).T @ h) <= value + 1e-12  # no point of the set does better
    with pytest.raises(DimensionError, match="columns"):
        W.support(np.ones((1, 2)))


def _cvxpy_projection(w, constraint):
    cp = pytest.importorskip("cvxpy")
    v = cp.Variable(w.size)
    extra = constraint(cp, v)
    cp.Problem(cp.Minimize(cp.sum_squares(v - w)), extra).solve(solver=cp.CLARABEL, **TIGHT)
    return v.value


@pytest.mark.parametrize("point", [np.array([0.5, -0.4, 0.05]), np.array([0.01, 0.02, -0.03]),
                                   np.array([3.0, 1.0, -2.0])])
def test_projections_are_the_nearest_points(point):
    G = np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    lower, upper = np.array([-0.2, -0.1, -0.3]), np.array([0.2, 0.1, 0.3])
    poly = PolytopicDisturbance(G, lower=lower, upper=upper)
    want = _cvxpy_projection(point, lambda cp, v: [G @ v <= upper, G @ v >= lower])
    np.testing.assert_allclose(poly.project(point), want, atol=1e-6)
    box = PolytopicDisturbance(np.eye(3), lower=-0.1, upper=[0.1, 0.2, 0.3])
    want = _cvxpy_projection(point, lambda cp, v: [v <= [0.1, 0.2, 0.3], v >= -0.1])
    np.testing.assert_allclose(box.project(point), want, atol=1e-6)
    ball = LocallyBoundedDisturbance(sigma=0.3)
    want = _cvxpy_projection(point, lambda cp, v: [cp.norm(v, 2) <= 0.3])
    np.testing.assert_allclose(ball.project(point), want, atol=1e-6)
    E = np.array([[1.0, 0.5], [0.0, 2.0], [1.0, 0.0]]) * 0.2
    ell = EllipsoidalDisturbance(E)
    cp = pytest.importorskip("cvxpy")
    e = cp.Variable(2)
    cp.Problem(cp.Minimize(cp.sum_squares(E @ e - point)), [cp.norm(e, 2) <= 1]).solve(solver=cp.CLARABEL, **TIGHT)
    np.testing.assert_allclose(ell.project(point), E @ e.value, atol=1e-6)
    rows = np.vstack([point, 0.5 * point])  # one point per row
    np.testing.assert_allclose(ball.project(rows)[1], ball.project(0.5 * point))


def test_bad_sets_keep_their_typed_errors():
    with pytest.raises(InvalidValueError, match="finite"):
        EllipsoidalDisturbance(np.array([[1.0, np.inf]]))
    with pytest.raises(DimensionError):
        EllipsoidalDisturbance(np.zeros((0, 2)))
    with pytest.raises(InvalidValueError, match="empty"):
        PolytopicDisturbance(np.vstack([np.eye(2), -np.eye(2)]), upper=-1.0)
    with pytest.raises(InvalidValueError, match="no finite bound"):
        PolytopicDisturbance(np.eye(2))
    with pytest.raises(InvalidValueError, match="sigma"):
        LocallyBoundedDisturbance(sigma=-1.0)
    with pytest.raises(DimensionError, match="plant has 3"):
        as_disturbance_set(PolytopicDisturbance(np.eye(2), lower=-1, upper=1), 3)
    with pytest.raises(InvalidTypeError, match="DisturbanceSet"):
        as_disturbance_set("box", 2)
    with pytest.raises(DimensionError, match="entries"):
        LocallyBoundedDisturbance(sigma=1.0).project(np.ones((2, 2, 2)))
    with pytest.raises(InvalidValueError, match="non-finite"):
        LocallyBoundedDisturbance(sigma=1.0).project([np.nan, 0.0])
    with pytest.raises(TypeError):
        DisturbanceSet()  # abstract


class _Box(DisturbanceSet):
    """A box the engines have never seen: only the interface methods, no built-in class behind it."""

    def __init__(self, radius):
        self.radius = np.asarray(radius, dtype=float)

    @property
    def n_states(self):
        return self.radius.size

    def support(self, H):
        return np.abs(self._rows(H)) @ self.radius

    def project(self, w):
        return np.clip(w, -self.radius, self.radius)

    def conic_tightening(self, builder, cons, H, blocks):
        return builder.dual_tightening(cons, H, blocks, self)

    def halfspaces(self):
        n = self.radius.size
        return sp.csr_array(np.vstack([np.eye(n), -np.eye(n)])), np.concatenate([self.radius, self.radius])


def test_the_engines_use_the_interface_alone():
    from slspy.mpc.plants import pendulum_chain
    from slspy.mpc.terminal import _support

    plant = pendulum_chain(3)
    n, m = plant.B2.shape
    x0 = 0.4 * np.sin(np.arange(n) + 1.0)
    rows = [LinearConstraint(np.eye(n), lower=-1.0, upper=1.0)]

    def solve(dist, method):
        return SLSMPC(plant, horizon=4, locality=3, state_constraints=rows, disturbance=dist,
                      method=method).solve(x0)

    builtin = PolytopicDisturbance(np.eye(n), lower=-0.03, upper=0.03)
    custom = _Box(np.full(n, 0.03))
    for method, tol in (("centralized", 1e-6), ("admm", 1e-3)):  # ADMM: both within its tolerance of the optimum
        a, b = solve(builtin, method), solve(custom, method)
        np.testing.assert_allclose(b.u_pred, a.u_pred, atol=tol)
        assert b.objective_value == pytest.approx(a.objective_value, rel=tol)
    np.testing.assert_allclose(_support(custom, H[:, :1].repeat(n, axis=1)), _support(builtin, H[:, :1].repeat(n, 1)),
                               rtol=1e-9)


# -- empty and degenerate polytopes ------------------------------------------------------------------------------------


@pytest.mark.parametrize("G,lower,upper", [
    (np.vstack([np.eye(2), -np.eye(2)]), None, [-1.0, -1.0, -1.0, -1.0]),  # w >= 1 and w <= -1
    (np.vstack([np.eye(2), np.eye(2)]), [0.1, 0.1, -1, -1], [1, 1, 0, 0]),  # [0.1, 1] and [-1, 0]
    (np.array([[1.0, 1.0], [-1.0, -1.0]]), None, [-1.0, -1.0]),  # coupled rows: w0 + w1 <= -1 and >= 1 (an LP)
    (np.array([[0.0, 0.0], [1.0, 0.0]]), [0.5, -1], [1.0, 1]),  # a zero row that excludes 0
])
def test_empty_polytopic_disturbance_is_refused(G, lower, upper):
    """PolytopicDisturbance(vstack([I, -I]), upper=-1) (an empty set) was accepted, and robust to an empty set
    made every constraint vacuous: SLSMPC(..., state |x| <= 1).solve([10, 0]) returned "optimal" with x = 10."""
    with pytest.raises(InvalidValueError, match="empty"):
        PolytopicDisturbance(G, lower=lower, upper=upper)


def test_degenerate_but_nonempty_disturbance_sets_are_accepted():
    """A point (lower = upper) and a coupled set that is not empty stay allowed."""
    PolytopicDisturbance(np.eye(2), lower=0.01, upper=0.01)
    PolytopicDisturbance(np.array([[1.0, 1.0], [1.0, -1.0]]), lower=[-0.1, 0.0], upper=[0.1, 0.0])
