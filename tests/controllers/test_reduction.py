"""Reduced-order controller export: balanced truncation of the controllers' realizations.

References, all computed here and not by slspy: the frequency responses on a
dense grid (``C (zI - A)^{-1} B + D`` solved per frequency), the Gramians from
scipy's Lyapunov solver (slspy sums their series), the small-gain stability margin on the
grid, and a hand-written closed-loop simulation with numpy.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp

import slspy
from slspy import IOP, LTISystem, ResourceLimitError
from slspy.controllers import BalancedTruncation, StateSpaceController, StaticController, balanced_truncation
from slspy.controllers import reduction as reduction_module
from slspy.controllers.sls import SLSStateFeedbackController
from slspy.exceptions import InvalidTypeError, InvalidValueError, NotSupportedError
from slspy.sls import H2, SLS
from slspy.systems import LTIFIRSystem

GRID = np.linspace(0.0, np.pi, 600)


def _unstable_output_feedback_plant():
    """Spectral radius 1.05, 4 states, 2 inputs, 2 measurements (an LQG-weighted generalized plant)."""
    rng = np.random.default_rng(1)
    n, m, p = 4, 2, 2
    A = rng.standard_normal((n, n))
    A *= 1.05 / np.max(np.abs(np.linalg.eigvals(A)))
    return LTISystem.from_plant(A, rng.standard_normal((n, m)), rng.standard_normal((p, n)),
                                R=0.5 * np.eye(m), W=0.2 * np.eye(n), V=0.1 * np.eye(p))


def _random_state_feedback_plant():
    rng = np.random.default_rng(0)
    n, m = 6, 3
    A = rng.standard_normal((n, n))
    A *= 1.1 / np.max(np.abs(np.linalg.eigvals(A)))
    return LTISystem(A=A, B1=np.eye(n), B2=rng.standard_normal((n, m)),
                     C1=np.vstack([np.eye(n), np.zeros((m, n))]), D12=np.vstack([np.zeros((n, m)), np.eye(m)]))


def _designs():
    of = _unstable_output_feedback_plant()
    sf = _random_state_feedback_plant()
    fir = LTIFIRSystem.from_lti(LTISystem(A=0.5 * np.eye(2), B2=np.eye(2), C1=np.vstack([np.eye(2), 0 * np.eye(2)]),
                                          D12=np.vstack([0 * np.eye(2), np.eye(2)]), B1=np.eye(2), C2=np.eye(2),
                                          D21=0.1 * np.eye(2), state_feedback=False), taps=30)
    return {
        "sls_output": (of, (SLS(horizon=30) + H2()).synthesize(of)),
        "sls_state": (sf, (SLS(horizon=20) + H2()).synthesize(sf)),
        "iop": (fir.to_lti(), (IOP(horizon=10) + slspy.iop.H2()).synthesize(fir)),
    }


DESIGNS = _designs()


def _response(A, B, C, D, omega):
    """``C (e^{jw} I - A)^{-1} B + D`` by a linear solve (no slspy code)."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
    z = np.exp(1j * omega)
    if A.shape[0] == 0:
        return D.astype(complex)
    return C @ np.linalg.solve(z * np.eye(A.shape[0]) - A, B) + D


def _fir_response(A, B, C, D, omega=GRID):
    """``K(e^{jw}) = sum_k K_k e^{-jwk}`` from the Markov parameters ``K_0 = D``, ``K_k = C A^{k-1} B``.

    For the large realizations (nilpotent, or stable with a fast decay): the powers are taken until ``A^k B``
    has vanished, which is checked, so the sum is the whole response; much cheaper than a solve per frequency.
    """
    taps, AkB = [np.asarray(D, dtype=float)], np.asarray(B, dtype=float)
    scale = max(np.linalg.norm(AkB), 1.0)
    for _ in range(5000):
        if np.linalg.norm(AkB) <= 1e-17 * scale:
            break
        taps.append(C @ AkB)
        AkB = A @ AkB
    else:
        raise AssertionError("the impulse response did not vanish within 5000 steps")
    phases = np.exp(-1j * np.outer(omega, np.arange(len(taps))))  # (frequencies, taps)
    return np.einsum("wk,kij->wij", phases, np.array(taps))


def _grid_error(full, reduced):
    """``max_w ||K(e^{jw}) - K_r(e^{jw})||_2`` on the grid."""
    diff = _fir_response(full.A, full.B, full.C, full.D) - np.array(
        [_response(reduced.A, reduced.B, reduced.C, reduced.D, w) for w in GRID])
    return float(np.max(np.linalg.norm(diff, ord=2, axis=(1, 2))))


def _lyapunov_hsv(A, B, C):
    """Hankel singular values from scipy's Lyapunov solver (slspy sums the Gramians' series instead)."""
    P = la.solve_discrete_lyapunov(A, B @ B.T)
    Q = la.solve_discrete_lyapunov(A.T, C.T @ C)
    return np.sqrt(np.abs(np.sort(np.linalg.eigvals(P @ Q).real)[::-1]))


@pytest.mark.parametrize("name", sorted(DESIGNS))
def test_reduced_frequency_response_is_within_the_bound(name):
    _, controller = DESIGNS[name]
    full = controller.to_statespace()
    hsv = controller.to_statespace(order=1).reduction.hankel_singular_values
    for order in (1, 2, 4, 8):
        reduced = controller.to_statespace(order=order)
        record = reduced.reduction
        assert isinstance(record, BalancedTruncation)
        assert reduced.n_states == record.order <= order
        assert record.full_order == full.n_states
        assert record.error_bound == pytest.approx(2 * hsv[record.order:].sum(), rel=1e-9, abs=1e-300)
        error = _grid_error(full, reduced)
        assert error <= record.error_bound * (1 + 1e-6) + 1e-12, (order, error, record.error_bound)
        # no order-r model gets closer than sigma_{r+1} (the Hankel norm lower bound): the grid sees most of it
        # (checked where sigma_{r+1} is above the rounding level of the computed values, about sqrt(eps) sigma_1)
        if hsv[record.order] > 1e-6 * hsv[0]:
            assert error >= 0.5 * hsv[record.order]
        assert np.max(np.abs(np.linalg.eigvals(reduced.A))) < 1  # balanced truncation keeps stability


@pytest.mark.parametrize("name", sorted(DESIGNS))
def test_hankel_singular_values_match_scipy_lyapunov_gramians(name):
    _, controller = DESIGNS[name]
    full = controller.to_statespace()
    hsv = controller.to_statespace(order=0).reduction.hankel_singular_values
    ref = _lyapunov_hsv(full.A, full.B, full.C)
    keep = ref > 1e-6 * ref[0]  # below that both are at the rounding level (about sqrt(eps) sigma_1)
    assert keep.sum() >= 1
    np.testing.assert_allclose(hsv[keep], ref[keep], rtol=1e-5, atol=1e-9 * ref[0])


def test_nothing_discarded_gives_bound_zero_and_the_same_response():
    _, controller = DESIGNS["sls_output"]
    full = controller.to_statespace()
    same = controller.to_statespace(order=full.n_states)
    assert same.reduction.error_bound == 0.0
    assert same.n_states == full.n_states
    diff = _fir_response(full.A, full.B, full.C, full.D) - _fir_response(same.A, same.B, same.C, same.D)
    assert np.max(np.abs(diff)) <= 1e-12
    # tol larger than everything: order 0 (the feed-through only), with the whole sum as bound
    hsv = same.reduction.hankel_singular_values
    static = controller.to_statespace(tol=10 * hsv.sum())
    assert static.n_states == 0 and static.reduction.error_bound == pytest.approx(2 * hsv.sum())
    np.testing.assert_allclose(static.D, full.D)
    # a tol below each discarded tail keeps more states; the bound never exceeds tol
    for tol in (1e-2, 1e-4, 1e-7):
        reduced = controller.to_statespace(tol=tol)
        assert reduced.reduction.error_bound <= tol
        assert 2 * hsv[reduced.n_states - 1:].sum() > tol  # one state fewer would break tol


def test_direct_function_keeps_d_and_handles_a_diagonal_system():
    # G(z) = sum_i 1/(z - a_i): HSVs of a diagonal SISO system, the error bound against the grid
    a = np.array([0.9, 0.5, 0.01])
    A, B, C, D = np.diag(a), np.ones((3, 1)), np.ones((1, 3)), np.array([[0.3]])
    red = balanced_truncation(A, B, C, D, order=2)
    full = StateSpaceController(A=A, B=B, C=C, D=D)
    assert _grid_error(full, StateSpaceController(A=red.A, B=red.B, C=red.C, D=red.D)) <= red.error_bound
    np.testing.assert_allclose(red.D, D)
    # Gramians of a diagonal system in closed form: P_ij = 1 / (1 - a_i a_j) (B, C all ones)
    P = 1.0 / (1.0 - np.outer(a, a))
    ref = np.sqrt(np.sort(np.linalg.eigvals(P @ P).real)[::-1])
    np.testing.assert_allclose(red.hankel_singular_values, ref, rtol=1e-10)
    with pytest.raises(ValueError):
        red.A[0, 0] = 1.0  # read-only


def test_reduced_controller_keeps_the_loop_stable_within_the_small_gain_margin():
    plant, controller = DESIGNS["sls_output"]
    A, B2, C2 = plant.dense("A"), plant.dense("B2"), plant.dense("C2")
    full = controller.to_statespace()
    # small-gain margin of u = K y, y = P u: an additive controller error Delta is tolerated while
    # ||Delta|| < 1 / ||(I - P K)^{-1} P||_inf (both K and K_r are stable)
    worst = 0.0
    for w, Kw in zip(GRID, _fir_response(full.A, full.B, full.C, full.D)):
        Pw = _response(A, B2, C2, np.zeros((C2.shape[0], B2.shape[1])), w)
        worst = max(worst, np.linalg.norm(np.linalg.solve(np.eye(Pw.shape[0]) - Pw @ Kw, Pw), 2))
    margin = 1.0 / worst
    hsv = controller.to_statespace(order=0).reduction.hankel_singular_values
    order = next(r for r in range(hsv.size) if 2 * hsv[r:].sum() < 0.5 * margin)
    reduced = controller.to_statespace(order=order)
    assert reduced.reduction.error_bound < 0.5 * margin
    assert reduced.n_states < full.n_states / 10
    # the hand-written closed loop from a random initial state: x+ = A x + B2 u, y = C2 x, xi+ = Ak xi + Bk y
    rng = np.random.default_rng(3)
    x, xi = rng.standard_normal(A.shape[0]), np.zeros(reduced.n_states)
    start = np.linalg.norm(x)
    peak = 0.0
    for _ in range(600):
        y = C2 @ x
        u = reduced.C @ xi + reduced.D @ y
        x, xi = A @ x + B2 @ u, reduced.A @ xi + reduced.B @ y
        peak = max(peak, np.linalg.norm(x))
    assert np.linalg.norm(x) < 1e-8 * start
    assert np.isfinite(peak)
    # the open loop diverges from the same start (the plant's spectral radius is 1.05)
    assert np.max(np.abs(np.linalg.eigvals(A))) > 1


def test_to_control_exports_the_reduced_realization():
    control = pytest.importorskip("control")
    plant, controller = DESIGNS["sls_output"]
    reduced = controller.to_statespace(order=4)
    K = controller.to_control(system=plant, order=4)
    assert isinstance(K, control.StateSpace)
    assert K.nstates == reduced.n_states == 4
    for w in GRID[::100]:
        np.testing.assert_allclose(np.asarray(K(np.exp(1j * w))), _response(reduced.A, reduced.B, reduced.C,
                                                                              reduced.D, w), atol=1e-12)
    K_tol = controller.to_control(tol=1e-6)
    assert K_tol.nstates == controller.to_statespace(tol=1e-6).n_states
    # a StateSpaceController reduces itself the same way
    assert reduced.to_control(order=2).nstates == 2


def test_reduced_controller_keeps_sampling_time_and_saves(tmp_path):
    plant = _unstable_output_feedback_plant().with_matrices(dt=0.1)
    controller = (SLS(horizon=30) + H2()).synthesize(plant)
    reduced = controller.to_statespace(order=4)
    assert reduced.sampling_time == 0.1
    loaded = StateSpaceController.load(reduced.save(tmp_path / "reduced"))
    np.testing.assert_array_equal(loaded.A, reduced.A)
    assert loaded.reduction is None  # the file holds the matrices, not the reduction record


def test_static_controller_has_nothing_to_reduce():
    static = StaticController([[1.0, 2.0]])
    out = static.to_statespace(order=0)
    assert out.n_states == 0 and out.reduction.error_bound == 0.0
    with pytest.raises(InvalidValueError, match="order=1"):
        static.to_statespace(order=1)


@pytest.mark.parametrize(
    ("options", "error"),
    [
        ({"order": -1}, InvalidValueError),
        ({"order": 1.5}, InvalidTypeError),
        ({"order": True}, InvalidTypeError),
        ({"order": "2"}, InvalidTypeError),
        ({"order": 10**6}, InvalidValueError),
        ({"tol": -1.0}, InvalidValueError),
        ({"tol": float("nan")}, InvalidValueError),
        ({"tol": "small"}, InvalidTypeError),
        ({"order": 2, "tol": 1e-3}, InvalidValueError),
    ],
)
def test_bad_order_and_tol_are_typed_errors(options, error):
    _, controller = DESIGNS["sls_state"]
    with pytest.raises(error):
        controller.to_statespace(**options)
    full = controller.to_statespace()
    with pytest.raises(error):
        balanced_truncation(full.A, full.B, full.C, full.D, **options)
    with pytest.raises(error):
        full.to_statespace(**options)


def test_unstable_realization_is_refused():
    B, C = np.ones((2, 1)), np.ones((1, 2))
    with pytest.raises(NotSupportedError, match="stable"):
        balanced_truncation(np.diag([1.2, 0.5]), B, C, order=1)
    with pytest.raises(NotSupportedError, match="stable"):
        balanced_truncation(np.diag([1.0, 0.5]), B, C, order=1)
    with pytest.raises(NotSupportedError, match="stable"):
        StateSpaceController(A=np.diag([-1.5, 0.2]), B=B, C=C, D=[[0.0]]).to_statespace(order=1)


def test_dimension_mismatch_is_refused():
    with pytest.raises(slspy.DimensionError):
        balanced_truncation(np.eye(2) * 0.5, np.ones((3, 1)), np.ones((1, 2)))


def test_huge_reduction_is_refused_before_anything_is_built(monkeypatch):
    # a sparse state-feedback controller with 10^4 realization states (n = 1000, T = 11)
    n, T = 1000, 11
    eye = sp.identity(n, format="csr")
    taps = [sp.csr_array((n, n))] + [eye] + [0.5 ** k * eye for k in range(1, T)]
    controller = SLSStateFeedbackController(phi_x=taps, phi_u=taps)
    k = (T - 1) * n
    needed = reduction_module.reduction_memory_estimate(k, n, n)
    assert needed > 8 * 16 * k * k  # at least sixteen dense k x k arrays
    called = []
    monkeypatch.setattr(controller._recursion, "realization", lambda: called.append(1))
    # the full realization (about 2 k^2 doubles) would fit in 4 GB, the reduction (16 k^2) would not
    with pytest.raises(ResourceLimitError, match="balanced truncation"):
        controller.to_statespace(order=10, max_bytes=4e9)
    assert not called
    small = 300  # the function itself checks too: 16 * 300^2 doubles are 11.5 MB
    with pytest.raises(ResourceLimitError, match="balanced truncation"):
        balanced_truncation(0.5 * np.eye(small), np.ones((small, 1)), np.ones((1, small)), order=1, max_bytes=1e6)
