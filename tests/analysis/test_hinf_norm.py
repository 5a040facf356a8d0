"""Exact H-infinity norms: ``slspy.analysis.hinf_norm`` (state space) and ``slspy.fir.fir_hinf_norm`` (FIR maps).

Every value is checked against a reference computed here: the closed-form peak of a lightly damped second-order
section, or a dense numpy frequency grid refined around the poles and then maximized with scipy's bounded Brent
method (evaluated through ``np.linalg.solve``, not the code under test's Schur form).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize_scalar

import slspy
from slspy import LQG, LTISystem  # noqa: E402
from slspy.analysis import (
    UNIT_CIRCLE_TOL,
    check_closed_loop_stability,
    closed_loop,  # noqa: E402
    h2_norm,
    hinf_norm,
    is_stable,
)
from slspy.controllers import StaticController
from slspy.exceptions import InaccurateSolutionWarning, InvalidTypeError, InvalidValueError
from slspy.fir import SparseFIRMap, fir_hinf_norm

RTOL = 1e-10  # the default certified tolerance of both functions


def _rotation(radius: float, angle: float) -> np.ndarray:
    return radius * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])


def _gain(A, B, C, D, w: float) -> float:
    return float(_gains(A, B, C, D, np.array([w]))[0])


def _gains(A, B, C, D, ws: np.ndarray) -> np.ndarray:
    """``sigma_max(C (e^{jw} I - A)^{-1} B + D)`` at each frequency, by batched dense solves."""
    n = A.shape[0]
    z = np.exp(1j * np.asarray(ws, dtype=float))
    g = C @ np.linalg.solve(z[:, None, None] * np.eye(n) - A, np.broadcast_to(B, (z.size, *B.shape))) + D
    return np.linalg.svd(g, compute_uv=False)[:, 0]


def _reference_norm(A, B, C, D, *, n_grid: int = 20001) -> float:
    """A uniform grid plus a fine grid around each pole angle, then Brent on the best point's neighbourhood."""
    poles = np.linalg.eigvals(A)
    freqs = [np.linspace(0.0, np.pi, n_grid)]
    for p in poles[np.abs(poles) > 0.99]:  # wider peaks are resolved by the uniform grid and Brent
        width = 50 * max(1.0 - abs(p), 1e-9)
        freqs.append(np.clip(abs(np.angle(p)) + np.linspace(-width, width, 1001), 0.0, np.pi))
    freqs = np.unique(np.concatenate(freqs))
    freqs = freqs[np.concatenate([[True], np.diff(freqs) > 1e-12])]  # a bracket needs distinct neighbours
    values = _gains(A, B, C, D, freqs)
    k = int(np.argmax(values))
    lo, hi = freqs[max(k - 1, 0)], freqs[min(k + 1, freqs.size - 1)]
    res = minimize_scalar(lambda t: -_gain(A, B, C, D, freqs[k] + t), bounds=(lo - freqs[k], hi - freqs[k]),
                          method="bounded", options={"xatol": 1e-15})
    return max(float(values[k]), -float(res.fun))


def _resonance(radius: float, angle: float):
    """``G(z) = r sin(theta) / ((z - r e^{j theta})(z - r e^{-j theta}))`` as a 2-state realization."""
    return _rotation(radius, angle), np.array([[1.0], [0.0]]), np.array([[0.0, 1.0]]), np.zeros((1, 1))


def _resonance_peak(radius: float, angle: float) -> float:
    r"""The closed form: ``|den|^2 = 4 r^2 c^2 - 4 r (1 + r^2) cos(theta) c + const`` in ``c = cos(omega)``, least
    at ``c* = (1 + r^2) cos(theta) / (2 r)`` where ``|den| = sin(theta) (1 - r^2)``: the peak is ``r / (1 - r^2)``
    (when ``|c*| <= 1``)."""
    assert abs((1 + radius**2) * np.cos(angle) / (2 * radius)) <= 1
    return radius / ((1.0 - radius) * (1.0 + radius))


# -- state space: values --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("radius, angle", [(0.9, 0.7), (0.999, 2.5), (0.9999, 1.00003), (0.99999, 0.2),
                                           (0.999999, 3.0)])
def test_a_lightly_damped_resonance_matches_its_closed_form(radius, angle):
    exact = _resonance_peak(radius, angle)
    value = hinf_norm(*_resonance(radius, angle))
    # certified: value <= norm <= (1 + rtol) value; the rest is the rounding of G near a pole (eps / (1 - r))
    assert exact * (1 - RTOL - 1e-9) <= value <= exact * (1 + 1e-9)


def test_the_narrow_peak_a_grid_misses():
    """The reported case: radius 0.9999 between the points of a 4096 grid came out 2.09x too low."""
    A, B, C, D = _resonance(0.9999, np.pi * 1000.5 / 4095)
    exact = _resonance_peak(0.9999, np.pi * 1000.5 / 4095)
    grid = _gains(A, B, C, D, np.linspace(0.0, np.pi, 4096)).max()
    assert grid < 0.6 * exact  # what the old grid-based function returned
    assert hinf_norm(A, B, C, D) == pytest.approx(exact, rel=1e-9)
    assert hinf_norm(A, B, C, D, n_grid=1) == pytest.approx(exact, rel=1e-9)  # the starting grid does not matter


def test_mimo_with_a_feedthrough_against_a_refined_grid():
    rng = np.random.default_rng(11)
    blocks = [_rotation(0.998, 0.9), _rotation(0.97, 2.2), np.array([[0.6]]), np.array([[-0.9]])]
    J = np.zeros((6, 6))
    at = 0
    for b in blocks:
        J[at:at + b.shape[0], at:at + b.shape[0]] = b
        at += b.shape[0]
    T = np.eye(6) + 0.5 * rng.standard_normal((6, 6))  # a non-normal realization of the same poles
    A = T @ J @ np.linalg.inv(T)
    B, C, D = rng.standard_normal((6, 2)), rng.standard_normal((3, 6)), rng.standard_normal((3, 2))
    ref = _reference_norm(A, B, C, D)
    value = hinf_norm(A, B, C, D)
    assert ref * (1 - 1e-12) <= value <= ref * (1 + RTOL + 1e-12)
    # the transpose has the same norm; a wide D dominates a weak dynamic part (the norm is at least sigma_max(D))
    assert hinf_norm(A.T, C.T, B.T, D.T) == pytest.approx(value, rel=1e-9)
    big_D = 100 * D
    assert hinf_norm(A, 1e-3 * B, C, big_D) == pytest.approx(_reference_norm(A, 1e-3 * B, C, big_D), rel=1e-9)
    assert hinf_norm(A, 1e-3 * B, C, big_D) >= np.linalg.norm(big_D, 2)


def test_a_system_large_enough_for_the_schur_path():
    """60 states (above the dense-solve threshold): a random stable system and two resonances."""
    rng = np.random.default_rng(5)
    A = rng.standard_normal((60, 60))
    A[4:, 4:] *= 0.9 / max(abs(np.linalg.eigvals(A[4:, 4:])))
    A[:4, :4] = np.triu(rng.standard_normal((4, 4)), 2)
    A[:2, :2], A[2:4, 2:4] = _rotation(0.9995, 1.3), _rotation(0.999, 0.4)
    A[4:, :4] = 0.0  # block triangular: the two resonances stay eigenvalues
    B, C, D = rng.standard_normal((60, 2)), rng.standard_normal((2, 60)), np.zeros((2, 2))
    ref = _reference_norm(A, B, C, D, n_grid=4001)
    assert ref * (1 - 1e-12) <= hinf_norm(A, B, C, D) <= ref * (1 + RTOL + 1e-12)


def test_trivial_systems():
    D = np.array([[3.0, 4.0]])
    assert hinf_norm(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((1, 0)), D) == pytest.approx(5.0, rel=1e-14)
    assert hinf_norm([[0.5]], [[0.0]], [[1.0]], [[-2.0]]) == pytest.approx(2.0, rel=1e-14)  # no dynamics reach y
    assert hinf_norm(0.5 * np.eye(3), np.zeros((3, 1)), np.ones((1, 3)), [[0.0]]) == 0.0
    assert hinf_norm(0.5 * np.eye(2), np.ones((2, 0)), np.ones((1, 2)), np.zeros((1, 0))) == 0.0
    # 1 / (z - a) peaks at omega = 0 (a > 0) with 1 / (1 - a), at omega = pi (a < 0) with 1 / (1 + a)
    assert hinf_norm([[0.8]], [[1.0]], [[1.0]], [[0.0]]) == pytest.approx(5.0, rel=1e-12)
    assert hinf_norm([[-0.8]], [[1.0]], [[1.0]], [[0.0]]) == pytest.approx(5.0, rel=1e-12)


def test_extreme_scales_wide_maps_and_hidden_modes():
    rng = np.random.default_rng(2)
    # G = 1e300 / (z - 0.5) peaks at 2e300 (|G|^2 would overflow), and 1e-300 / (z - 0.5) at 2e-300
    for b in (1e150, 1e-150):
        assert hinf_norm([[0.5]], [[b]], [[b]], [[0.0]]) == pytest.approx(2 * b * b, rel=1e-13)
    # more inputs and outputs than states
    A = 0.5 * np.eye(3) + 0.1 * rng.standard_normal((3, 3))
    B, C, D = rng.standard_normal((3, 10)), rng.standard_normal((10, 3)), rng.standard_normal((10, 10))
    assert hinf_norm(A, B, C, D) == pytest.approx(_reference_norm(A, B, C, D), rel=1e-10)
    # far more outputs (inputs) than states and inputs (outputs): compressed to n + m (n + p), same norm
    A = np.array([[0.9, 0.2], [0.0, -0.7]])
    B, C, D = rng.standard_normal((2, 1)), rng.standard_normal((40, 2)), rng.standard_normal((40, 1))
    assert hinf_norm(A, B, C, D) == pytest.approx(_reference_norm(A, B, C, D), rel=1e-10)
    assert hinf_norm(A.T, C.T, B.T, D.T) == pytest.approx(_reference_norm(A, B, C, D), rel=1e-10)
    # a lightly damped mode the input does not reach: no peak at its frequency
    A = np.zeros((3, 3))
    A[:2, :2], A[2, 2] = _rotation(0.99999, 1.0), 0.5
    assert hinf_norm(A, np.array([[0.0], [0.0], [1.0]]), np.ones((1, 3)), [[0.0]]) == pytest.approx(2.0, rel=1e-13)


# -- state space: poles on the unit circle --------------------------------------------------------------------------


def test_poles_on_or_within_the_tolerance_of_the_unit_circle_give_inf():
    B, C, D = np.array([[1.0], [0.0]]), np.array([[0.0, 1.0]]), np.zeros((1, 1))
    oscillator = _rotation(1.0, 0.3)
    assert np.abs(np.linalg.eigvals(oscillator)).max() <= 1.0  # computed as 1 - 1e-16: the old test passed it
    assert hinf_norm(oscillator, B, C, D) == np.inf
    assert hinf_norm([[-1.0]], [[1.0]], [[1.0]], [[0.0]]) == np.inf  # was 8e15
    assert hinf_norm([[1.0]], [[1.0]], [[1.0]], [[0.0]]) == np.inf
    for radius in (1 - 0.5 * UNIT_CIRCLE_TOL, 1 + 0.5 * UNIT_CIRCLE_TOL):
        assert hinf_norm(_rotation(radius, 1.1), B, C, D) == np.inf
    with pytest.raises(InvalidValueError, match="unstable"):
        hinf_norm(_rotation(1 + 1e-6, 1.1), B, C, D)
    # just outside the tolerance it is a (huge) finite norm, still exact
    radius = 1 - 1e-7
    assert hinf_norm(_rotation(radius, 1.1), B, C, D) == pytest.approx(_resonance_peak(radius, 1.1), rel=1e-7)


def test_the_spectral_tests_share_the_unit_circle_tolerance():
    """At spectral radius 1 - 1e-9 the simulation and the spectral test used to disagree; both say unstable now."""
    for radius, stable in ((1 - 1e-9, False), (0.9, True)):
        A = _rotation(radius, 0.5)
        assert is_stable(A) is stable
        plant = slspy.LTISystem(A=A, B1=np.eye(2), B2=np.eye(2), C1=np.eye(2), C2=np.eye(2))
        none = StaticController(np.zeros((2, 2)))
        spectral = check_closed_loop_stability(plant, none, method="spectral")
        simulated = check_closed_loop_stability(plant, none, method="simulation", horizon=400, rng=0)
        assert spectral.stable is simulated.stable is stable
    with pytest.raises(InvalidValueError, match="unstable"):
        h2_norm(_rotation(1 - 1e-9, 0.5), np.eye(2), np.eye(2), np.zeros((2, 2)))
    # the documented gap: a mode that decays, but by less than tol within the run
    plant = slspy.LTISystem(A=[[0.99]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]], C2=[[1.0]])
    none = StaticController([[0.0]])
    assert check_closed_loop_stability(plant, none, method="spectral").stable
    assert 0.99 > 1e-6 ** (1 / (0.9 * 400))  # slower than the run can resolve: 0.99^360 = 0.027 > tol
    assert not check_closed_loop_stability(plant, none, method="simulation", horizon=400, rng=0).stable
    assert check_closed_loop_stability(plant, none, method="simulation", horizon=4000, rng=0).stable


def test_bad_arguments_are_typed_errors():
    sys = ([[0.5]], [[1.0]], [[1.0]], [[0.0]])
    with pytest.raises(InvalidValueError, match="rtol"):
        hinf_norm(*sys, rtol=0.0)
    with pytest.raises(InvalidValueError, match="rtol"):
        hinf_norm(*sys, rtol=1.5)
    with pytest.raises(InvalidTypeError):
        hinf_norm(*sys, rtol="x")
    with pytest.raises(InvalidValueError):
        hinf_norm(*sys, n_grid=0)
    with pytest.raises(InvalidValueError, match="rtol"):
        fir_hinf_norm(np.ones((2, 1, 1)), rtol=1e-20)
    with pytest.raises(InvalidTypeError):
        fir_hinf_norm(np.ones((2, 1, 1)), rtol="x")
    with pytest.raises(InvalidValueError):
        fir_hinf_norm(np.ones((2, 1, 1)), n_grid=0)


@settings(max_examples=25, deadline=None, database=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8), p=st.integers(1, 3), m=st.integers(1, 3),
       radius=st.floats(0.3, 0.9999))
def test_random_stable_systems_are_at_least_the_grid_and_within_tolerance(seed, n, p, m, radius):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= radius / max(abs(np.linalg.eigvals(A)))
    B, C, D = rng.standard_normal((n, m)), rng.standard_normal((p, n)), rng.standard_normal((p, m))
    value = hinf_norm(A, B, C, D)
    ref = _reference_norm(A, B, C, D, n_grid=2001)
    grid = _gains(A, B, C, D, np.linspace(0.0, np.pi, 2001)).max()
    assert value >= grid * (1 - 1e-12)
    assert ref * (1 - 1e-11) <= value <= ref * (1 + RTOL + 1e-11)


# -- FIR maps ---------------------------------------------------------------------------------------------------------


def _fir_gain(g: np.ndarray, w: float) -> float:
    return float(np.linalg.norm(np.tensordot(np.exp(-1j * w * np.arange(g.shape[0])), g, axes=1), 2))


def _fir_reference(g: np.ndarray, n_grid: int) -> float:
    """The response on ``n_grid + 1`` points by FFT, then Brent around the grid maximum."""
    spectrum = np.fft.rfft(g, n=2 * n_grid, axis=0)
    s = np.abs(spectrum[:, 0, 0]) if g.shape[1:] == (1, 1) else np.linalg.svd(spectrum, compute_uv=False)[:, 0]
    k = int(np.argmax(s))
    w, h = k * np.pi / n_grid, np.pi / n_grid
    res = minimize_scalar(lambda t: -_fir_gain(g, w + t), bounds=(max(-h, -w), min(h, np.pi - w)),
                          method="bounded", options={"xatol": 1e-15})
    return max(float(s[k]), -float(res.fun))


def test_fir_map_with_a_narrow_peak():
    """The truncated impulse response of a resonance of radius 0.9998: a peak 2e-4 wide, between grid points."""
    k = np.arange(20000)
    g = (0.9998**k * np.sin(np.pi * 1000.5 / 8192 * (k + 1)))[:, None, None]
    ref = _fir_reference(g, 1 << 20)
    value = fir_hinf_norm(g)
    assert ref * (1 - 1e-13) <= value <= ref * (1 + RTOL + 1e-13)
    old_grid = float(np.abs(np.fft.rfft(g[:, 0, 0], n=2 * 8192)).max())  # the former default grid
    assert old_grid < ref * (1 - 1e-2)
    # the state-space route agrees: the first 201 taps as a shift register x[t] = (u[t-1], ..., u[t-200])
    A, Bm = np.eye(200, k=-1), np.eye(200, 1)
    assert slspy.analysis.hinf_norm(A, Bm, g[1:201, :, 0].T, g[0]) == pytest.approx(_fir_reference(g[:201], 1 << 16),
                                                                                   rel=1e-9)


def test_fir_mimo_maps_against_a_refined_fft_grid():
    rng = np.random.default_rng(3)
    for taps, rows, cols in ((2, 1, 1), (6, 3, 2), (25, 4, 4), (40, 2, 5)):
        g = rng.standard_normal((taps, rows, cols))
        ref = _fir_reference(g, 1 << 16)
        value = fir_hinf_norm(g)
        assert ref * (1 - 1e-13) <= value <= ref * (1 + RTOL + 1e-13)
        assert fir_hinf_norm(SparseFIRMap(list(g))) == value
        assert fir_hinf_norm(g, n_grid=1) == pytest.approx(value, rel=RTOL + 1e-13)
    # a common delay does not change the norm; a single tap is flat at sigma_max
    g = rng.standard_normal((5, 2, 3))
    delayed = np.concatenate([np.zeros((4, 2, 3)), g, np.zeros((2, 2, 3))])
    assert fir_hinf_norm(delayed) == pytest.approx(fir_hinf_norm(g), rel=1e-13)
    one = np.zeros((3, 2, 2))
    one[1] = [[1.0, 2.0], [0.0, 1.0]]
    assert fir_hinf_norm(one) == pytest.approx(np.linalg.norm(one[1], 2), rel=1e-14)
    assert fir_hinf_norm(np.zeros((3, 2, 2))) == 0.0


def test_a_flat_fir_map_is_certified_or_warns(monkeypatch):
    """``sigma_max`` constant over the circle: no cell bound can drop a cell, the pencil test certifies it."""
    # diag(1, z^-1) and 12 delays on a 12 x 12 diagonal: sigma_max = 1 at every frequency
    small = np.zeros((2, 2, 2))
    small[0, 0, 0] = small[1, 1, 1] = 1.0
    wide = np.zeros((12, 12, 12))
    wide[np.arange(12), np.arange(12), np.arange(12)] = 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert fir_hinf_norm(small) == pytest.approx(1.0, rel=1e-14)
        assert fir_hinf_norm(wide) == pytest.approx(1.0, rel=1e-14)
    # with the pencil test out of reach it says what the branch and bound certified instead
    monkeypatch.setattr(slspy.fir.hinf, "FIR_PENCIL_STATES", 10)  # where fir_hinf_norm reads it
    with pytest.warns(InaccurateSolutionWarning, match="certified to rtol"):
        value = fir_hinf_norm(wide, rtol=1e-13)
    assert value == pytest.approx(1.0, rel=1e-14)


@settings(max_examples=25, deadline=None, database=None, derandomize=True)
@given(seed=st.integers(0, 2**32 - 1), taps=st.integers(2, 30), rows=st.integers(1, 3), cols=st.integers(1, 3))
def test_random_fir_maps_are_at_least_the_grid_and_within_tolerance(seed, taps, rows, cols):
    g = np.random.default_rng(seed).standard_normal((taps, rows, cols))
    value = fir_hinf_norm(g)
    ref = _fir_reference(g, 1 << 14)
    assert value >= ref * (1 - 1e-13)
    assert value <= ref * (1 + RTOL + 1e-13)


# -- poles on the grid and unstable systems ----------------------------------------------------------------------------


control = pytest.importorskip("control")


def _plant(dt=0.1, D=None):
    """A 2-state output-feedback plant with LQG weights, open-loop unstable (eigenvalue 1.1)."""
    A = np.array([[1.1, 0.3], [0.0, 0.8]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    return LTISystem.from_plant(A, B, C, D, Q=np.diag([2.0, 1.0]), R=[[0.5]], W=0.1 * np.eye(2), V=[[0.01]], dt=dt)


def test_hinf_norm_of_a_pole_on_the_grid_or_an_unstable_system():
    """Reproduction: ``hinf_norm(1, 1, 1, 0)`` (the integrator ``1/(z - 1)``) raised numpy's ``LinAlgError:
    Singular matrix``; ``hinf_norm(2, 1, 1, 0)`` returned 1.0 (the peak on the unit circle) for a system whose
    H-infinity norm is infinite.
    """
    one = np.eye(1)
    assert hinf_norm(one, one, one, 0 * one) == np.inf
    with pytest.raises(InvalidValueError, match="unstable"):
        hinf_norm(2 * one, one, one, 0 * one)
    # closed form for 1 / (z - a), 0 < a < 1: the peak is at omega = 0, 1 / (1 - a)
    assert hinf_norm(0.5 * one, one, one, 0 * one) == pytest.approx(2.0, rel=1e-12)
    plant = _plant()
    loop = closed_loop(plant, LQG().synthesize(plant))
    w = np.linspace(0, np.pi, 4096)
    gains = [np.linalg.norm(control.ss(*loop, dt=True)(np.exp(1j * x)), 2) for x in w]  # python-control's evaluation
    top = w[int(np.argmax(gains))]  # and on a fine grid around its maximum (a grid value is a lower bound)
    fine = np.linspace(max(top - w[1], 0.0), min(top + w[1], np.pi), 4001)
    ref = max(np.linalg.norm(control.ss(*loop, dt=True)(np.exp(1j * x)), 2) for x in fine)
    assert hinf_norm(*loop) >= max(gains)
    assert hinf_norm(*loop) == pytest.approx(ref, rel=1e-9)
