"""The certified localized H-infinity bracket: smoothed norm, row-side dual bound, and the bracket itself.

References: the exact H-infinity path (``SLS(...) + HInf()`` with its own certified lower bound), the achievability
equations and locality masks written out here, a dense least-squares problem for the dual bound, finite
differences for the gradient, and dense frequency grids for the norms.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from sls_helpers import assert_achievable_and_localized

import slspy
from slspy.fir import fir_hinf_norm
from slspy.synthesis.sls import SLS, HInf, Locality
from slspy.synthesis.sls.hinf.bracket import hinf_bracket
from slspy.synthesis.sls.hinf.certificate import RowSideDual
from slspy.synthesis.sls.hinf.reduction import HInfReduction
from slspy.synthesis.sls.hinf.smoothing import SmoothedHInf

LOC = dict(d=3, comm_speed=2, act_delay=1)


def _response(g: np.ndarray, w: np.ndarray) -> np.ndarray:
    return np.einsum("ft,tij->fij", np.exp(-1j * np.outer(w, np.arange(g.shape[0]))), g)


@pytest.fixture(scope="module")
def chain10():
    return slspy.systems.chain(n=10)


@pytest.fixture(scope="module")
def exact10(chain10):
    return (SLS(horizon=6) + HInf() + Locality(**LOC)).solve(chain10)


@pytest.fixture(scope="module")
def bracket10(chain10):
    return hinf_bracket(chain10, horizon=6, locality=Locality(**LOC), gap=1e-3)


@pytest.fixture(scope="module")
def reduced10(chain10):
    problem = (SLS(horizon=6) + HInf() + Locality(**LOC)).make_problem(chain10)
    return HInfReduction().apply(problem)


def test_the_bracket_contains_the_exact_optimum_of_the_10_state_chain(exact10, bracket10):
    b = bracket10
    assert b.status == "bracketed"
    assert b.upper - b.lower <= 1e-3 * b.lower
    assert b.gap == pytest.approx((b.upper - b.lower) / b.lower)
    # the optimum lies in [exact lower bound, exact value]: both brackets must overlap it
    assert b.lower <= exact10.objective_value * (1 + 1e-9)
    assert b.upper >= exact10.info["hinf_lower_bound"] * (1 - 1e-9)
    lowers = [lo for lo, _ in b.history]
    assert lowers == sorted(lowers) and all(lo <= up * (1 + 1e-9) for lo, up in b.history)


def test_the_upper_bound_is_the_exact_norm_of_maps_that_are_achievable_and_localized(chain10, bracket10):
    assert_achievable_and_localized(chain10, bracket10.maps, Locality(**LOC), atol=1e-9)
    px, pu = bracket10.maps["x"], bracket10.maps["u"]
    g = np.concatenate([px, pu], axis=1)  # C1 = [I; 0], D12 = [0; I], B1 = I
    assert bracket10.upper == pytest.approx(fir_hinf_norm(g, n_grid=1 << 13), rel=1e-8)
    peak = float(np.linalg.svd(_response(g, np.linspace(0.0, np.pi, 8192)), compute_uv=False)[:, 0].max())
    assert peak <= bracket10.upper * (1 + 1e-9) and peak >= bracket10.upper * (1 - 1e-5)


def test_the_row_side_dual_equals_a_dense_weighted_least_squares(reduced10):
    """``min_y sum_k tr(G_y(w_k)^H M_k G_y(w_k)) / sum_k tr M_k`` solved densely over all of ``y`` at once."""
    J, g0, shape = reduced10.J, reduced10.g0, reduced10.shape
    taps, rows, cols = shape
    rng = np.random.default_rng(3)
    w = np.sort(rng.uniform(0.0, np.pi, 7))
    B = rng.standard_normal((w.size, rows, 3)) + 1j * rng.standard_normal((w.size, rows, 3))
    M = B @ np.conj(B.transpose(0, 2, 1))
    bound, y = RowSideDual(J, g0, shape).bound(w, M)
    # reference: rows sqrt(M_k) F_k (J y + g0), stacked over k, real and imaginary parts
    Jd = J.toarray().reshape(taps, rows, cols, -1)
    g = g0.reshape(taps, rows, cols)
    blocks, rhs = [], []
    for k, wk in enumerate(w):
        phase = np.exp(-1j * wk * np.arange(taps))
        root = np.conj(B[k].T)  # M_k = B B^H: tr(G^H M G) = ||B^H G||_F^2
        Ak = np.einsum("ri,tijp,t->rjp", root, Jd, phase).reshape(-1, J.shape[1])
        bk = np.einsum("ri,tij,t->rj", root, g, phase).ravel()
        blocks += [Ak.real, Ak.imag]
        rhs += [bk.real, bk.imag]
    A, b = np.vstack(blocks), np.concatenate(rhs)
    y_ref = np.linalg.lstsq(A, -b, rcond=None)[0]
    value = np.sum((A @ y_ref + b) ** 2) / np.real(np.trace(M, axis1=1, axis2=2)).sum()
    assert bound == pytest.approx(np.sqrt(value), rel=1e-9)
    assert np.sum((A @ y + b) ** 2) == pytest.approx(np.sum((A @ y_ref + b) ** 2), rel=1e-9)


def test_every_row_side_dual_is_below_the_exact_optimum(reduced10, exact10):
    J, g0, shape = reduced10.J, reduced10.g0, reduced10.shape
    rng = np.random.default_rng(5)
    dual = RowSideDual(J, g0, shape)
    for _ in range(3):
        w = rng.uniform(0.0, np.pi, 5)
        B = rng.standard_normal((5, shape[1], 2)) + 1j * rng.standard_normal((5, shape[1], 2))
        assert dual.bound(w, B @ np.conj(B.transpose(0, 2, 1)))[0] <= exact10.objective_value * (1 + 1e-9)


def test_the_smoothed_norm_bounds_the_grid_norm_and_has_the_gradient_of_finite_differences(reduced10):
    J, g0, shape = reduced10.J, reduced10.g0, reduced10.shape
    smooth = SmoothedHInf([(J, g0, shape)])
    rng = np.random.default_rng(0)
    z = 0.1 * rng.standard_normal(J.shape[1])
    w = np.linspace(0.0, np.pi, 17)
    mu = 0.05
    point = smooth.evaluate(z, mu=mu, w=w)
    sv = np.linalg.svd(_response((J @ z + g0).reshape(shape), w), compute_uv=False)
    top = float(sv[:, 0].max()) ** 2
    assert top <= point.value <= top + mu * np.log(sv.size) + 1e-12
    direction = rng.standard_normal(J.shape[1])
    h = 1e-6
    fd = (smooth.evaluate(z + h * direction, mu=mu, w=w).value
          - smooth.evaluate(z - h * direction, mu=mu, w=w).value) / (2 * h)
    assert point.gradient @ direction == pytest.approx(fd, rel=1e-6)


def test_the_smoothed_weights_give_a_valid_bound(reduced10, exact10):
    J, g0, shape = reduced10.J, reduced10.g0, reduced10.shape
    smooth = SmoothedHInf([(J, g0, shape)])
    w = np.linspace(0.0, np.pi, 29)
    point = smooth.evaluate(np.zeros(J.shape[1]), mu=0.01, w=w)
    M, trace = smooth.row_weights(point, [np.eye(shape[1])])
    assert trace == pytest.approx(np.real(np.trace(M, axis1=1, axis2=2)).sum(), rel=1e-9)
    assert np.all(np.linalg.eigvalsh(M) >= -1e-12)
    assert RowSideDual(J, g0, shape).bound(w, M, trace)[0] <= exact10.objective_value * (1 + 1e-9)


def test_the_mirror_blocks_change_nothing_but_the_speed(chain10, bracket10, exact10):
    plain = hinf_bracket(chain10, horizon=6, locality=Locality(**LOC), gap=1e-3, symmetry=False)
    assert plain.status == "bracketed"
    assert plain.lower <= exact10.objective_value * (1 + 1e-9)
    assert plain.upper >= exact10.info["hinf_lower_bound"] * (1 - 1e-9)
    for name in ("x", "u"):  # the symmetric design is its own mirror image
        np.testing.assert_allclose(bracket10.maps[name][:, ::-1, ::-1], bracket10.maps[name], atol=1e-8)


def test_a_time_limit_still_returns_valid_bounds(chain10, exact10):
    b = hinf_bracket(chain10, horizon=6, locality=Locality(**LOC), gap=1e-6, time_limit=1e-6)
    assert b.status == "gap_not_reached" and b.iterations == 1
    assert b.lower <= exact10.objective_value * (1 + 1e-9)
    assert b.upper >= exact10.info["hinf_lower_bound"] * (1 - 1e-9)


def test_a_row_side_dual_of_the_wrong_shape_is_refused(reduced10):
    from slspy.exceptions import DimensionError

    dual = RowSideDual(reduced10.J, reduced10.g0, reduced10.shape)
    with pytest.raises(DimensionError, match="M must have shape"):
        dual.bound(np.zeros(2), np.zeros((3, 4, 4)))
    with pytest.raises(DimensionError, match="J must have"):
        RowSideDual(sp.csr_array((3, 1)), np.zeros(3), (1, 2, 2))


def test_a_rank_one_measure_gives_singular_least_squares_and_still_a_valid_bound(reduced10, exact10):
    """One direction at one frequency: most columns' problems are singular. The ridge (the uniform measure with
    weight ``eps = 1e-12 tr M / min(rows, cols)``) keeps them definite; the reference solves the same ridged
    problem densely."""
    J, g0, shape = reduced10.J, reduced10.g0, reduced10.shape
    taps, rows, cols = shape
    u = np.random.default_rng(8).standard_normal(rows) + 0j
    u /= np.linalg.norm(u)
    bound, _ = RowSideDual(J, g0, shape).bound(np.array([0.7]), np.outer(u, np.conj(u))[None])
    phase = np.exp(-0.7j * np.arange(taps))
    A = np.einsum("i,tijp,t->jp", np.conj(u), J.toarray().reshape(taps, rows, cols, -1), phase)
    b = np.einsum("i,tij,t->j", np.conj(u), g0.reshape(taps, rows, cols), phase)
    eps = 1e-12 / min(rows, cols)
    Ar = np.vstack([A.real, A.imag, np.sqrt(eps) * J.toarray()])
    br = np.concatenate([b.real, b.imag, np.sqrt(eps) * g0])
    minimum = np.sum((Ar @ np.linalg.lstsq(Ar, -br, rcond=None)[0] + br) ** 2)
    reference = np.sqrt(minimum / (1.0 + eps * min(rows, cols)))
    # the minimum is about 1e-12 (one direction can be met exactly): both agree to the rounding of ||b||^2 ~ 1
    assert bound ** 2 == pytest.approx(reference ** 2, abs=1e-15)
    assert bound <= exact10.objective_value
