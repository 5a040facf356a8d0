"""LTIFIRSystem: coefficients, time-domain step, truncation warnings, realization."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import slspy
from slspy.exceptions import DimensionError, TruncationWarning
from slspy.systems import LTIFIRSystem, LTISystem, chain
from slspy.testing import check_system


def _random_plant(rng, n=4, m=2, nw=3, p=3, nz=2, rho=0.6):
    A = rng.standard_normal((n, n))
    A *= rho / np.max(np.abs(np.linalg.eigvals(A)))
    mats = {k: rng.standard_normal(s) for k, s in dict(
        B1=(n, nw), B2=(n, m), C1=(nz, n), D11=(nz, nw), D12=(nz, m), C2=(p, n), D21=(p, nw), D22=(p, m)).items()}
    return LTISystem(A=A, **mats)


def test_from_lti_coefficients_are_the_markov_parameters():
    rng = np.random.default_rng(0)
    s = _random_plant(rng)
    f = LTIFIRSystem.from_lti(s, taps=60)
    d = s.dense
    for k in range(60):
        Ak = np.linalg.matrix_power(d("A"), max(k - 1, 0))
        for name, (C, B, D) in dict(G=("C2", "B2", "D22"), P_yw=("C2", "B1", "D21"),
                                    P_zu=("C1", "B2", "D12"), P_zw=("C1", "B1", "D11")).items():
            want = d(D) if k == 0 else d(C) @ Ak @ d(B)
            np.testing.assert_allclose(getattr(f, name)[k], want, atol=1e-12)


def test_step_matches_the_state_space_plant_and_a_numpy_convolution():
    rng = np.random.default_rng(1)
    s = _random_plant(rng)
    f = LTIFIRSystem.from_lti(s, taps=80)
    T = 30
    u = rng.standard_normal((T, s.n_inputs))
    w = rng.standard_normal((T, s.n_disturbances))
    s.reset()
    f.reset()
    for t in range(T):
        y_fir, z_fir = f.outputs(u[t], w[t])
        y_ss, z_ss = s.outputs(u[t], w[t])
        # independent reference: the convolution sum written out
        y_ref = sum(f.G[k] @ u[t - k] + f.P_yw[k] @ w[t - k] for k in range(min(t + 1, f.taps)))
        np.testing.assert_allclose(y_fir, y_ref, atol=1e-12)
        np.testing.assert_allclose(y_fir, y_ss, atol=1e-9)
        np.testing.assert_allclose(z_fir, z_ss, atol=1e-9)
        f.step(u[t], w[t])
        s.step(u[t], w[t])
    f.reset()
    assert np.all(f.state == 0)
    np.testing.assert_allclose(f.outputs(u[0], w[0])[0], f.G[0] @ u[0] + f.P_yw[0] @ w[0])


def test_conformance_and_shift_register_realization():
    f = LTIFIRSystem.from_lti(chain(n=4), taps=30)
    check_system(f)
    lti = f.to_lti()
    check_system(lti)
    rng = np.random.default_rng(2)
    f.reset()
    lti.reset()
    for _ in range(20):
        u, w = rng.standard_normal(4), rng.standard_normal(4)
        np.testing.assert_allclose(f.outputs(u, w)[0], lti.outputs(u, w)[0], atol=1e-12)
        np.testing.assert_allclose(f.outputs(u, w)[1], lti.outputs(u, w)[1], atol=1e-12)
        np.testing.assert_allclose(f.state, lti.state, atol=1e-12)
        f.step(u, w)
        lti.step(u, w)


def test_truncation_warns_with_the_size_of_the_tail():
    s = chain()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        LTIFIRSystem.from_lti(s, taps=40)  # decayed: no warning
    with pytest.warns(TruncationWarning, match=r"tail has energy [0-9.e-]+"):
        LTIFIRSystem.from_lti(s, taps=4)
    slow = s.with_matrices(A=s.dense("A") * 1.9)  # spectral radius 0.95
    with pytest.warns(TruncationWarning, match="tail"):
        LTIFIRSystem.from_lti(slow, taps=40)
    unstable = s.with_matrices(A=s.dense("A") * 2.4)
    with pytest.warns(TruncationWarning, match="does not decay"):
        f = LTIFIRSystem.from_lti(unstable, taps=10)
    assert f.source_spectral_radius == pytest.approx(1.2)


def test_bad_coefficients_are_rejected_by_name():
    with pytest.raises(DimensionError, match="P_yw"):
        LTIFIRSystem(G=np.zeros((3, 2, 2)), P_yw=np.zeros((3, 3, 1)))
    assert slspy.LTIFIRSystem is LTIFIRSystem
