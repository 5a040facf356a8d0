"""Norm objectives (HInf, L1, ElementwiseL1, ActuatorNorm) against numpy references."""

from __future__ import annotations

import numpy as np
import pytest

import slspy
from slspy.analysis import fir_hinf_norm
from slspy.exceptions import NotSupportedError
from slspy.synthesis.sls import (
    H2,
    L1,
    SLS,
    ActuatorNorm,
    ApproximateAchievability,
    Custom,
    ElementwiseL1,
    HInf,
)
from slspy.systems import LTISystem


def _sf_map(system, maps):
    """``G[tau] = (C1 Phi_x[tau] + D12 Phi_u[tau]) B1`` with numpy."""
    d = system.dense
    C1, D12, B1 = d("C1"), d("D12"), d("B1")
    return np.einsum("ij,tjk,kl->til", C1, maps["x"], B1) + np.einsum("ij,tjk,kl->til", D12, maps["u"], B1)


def _of_map(system, maps):
    """The four-block closed-loop map ``[C1 D12] Phi [B1; D21]`` with numpy."""
    d = system.dense
    C1, D12, B1, D21 = d("C1"), d("D12"), d("B1"), d("D21")
    e = np.einsum
    return (
        e("ij,tjk,kl->til", C1, maps["xx"], B1)
        + e("ij,tjk,kl->til", C1, maps["xy"], D21)
        + e("ij,tjk,kl->til", D12, maps["ux"], B1)
        + e("ij,tjk,kl->til", D12, maps["uy"], D21)
    )


def _grid_hinf(g, n_grid=4096):
    """Independent H-infinity evaluation: sum_tau G[tau] e^{-j w tau} on a grid, largest singular value."""
    w = np.linspace(0.0, np.pi, n_grid)
    taps = np.arange(g.shape[0])
    spec = np.einsum("ft,tij->fij", np.exp(-1j * np.outer(w, taps)), g)
    return float(np.max(np.linalg.svd(spec, compute_uv=False)))


def _row_sum(g):
    return float(np.max(np.abs(g).sum(axis=(0, 2))))


def _output_feedback_plant(n=3):
    base = slspy.systems.chain(n=n)
    d = base.dense
    eye, zero = np.eye(n), np.zeros((n, n))
    return LTISystem(
        A=d("A"),
        B1=np.hstack([eye, zero]),
        B2=eye,
        C1=np.vstack([eye, zero]),
        D12=np.vstack([zero, eye]),
        C2=eye,
        D21=np.hstack([zero, 0.5 * eye]),
    )


@pytest.fixture(scope="module")
def chain4():
    return slspy.systems.chain(n=4)


@pytest.fixture(scope="module")
def h2_chain4(chain4):
    return SLS(horizon=6).add(H2()).solve(chain4)


# -- HInf ----------------------------------------------------------------------------


def test_hinf_equals_grid_norm_state_feedback(chain4, h2_chain4):
    res = SLS(horizon=6).add(HInf()).solve(chain4)
    g = _sf_map(chain4, res.maps)
    exact = fir_hinf_norm(g)
    assert res.objective_value == pytest.approx(exact, rel=1e-5)
    assert _grid_hinf(g) == pytest.approx(exact, rel=1e-5)
    assert res.info["hinf_norm"] == pytest.approx(exact, rel=1e-9)
    h2_norm_inf = fir_hinf_norm(_sf_map(chain4, h2_chain4.maps))
    assert res.objective_value <= h2_norm_inf + 1e-7


def test_hinf_strictly_below_h2_design_on_paper_chain():
    plant = slspy.systems.chain(n=10)
    T = 3
    res = SLS(horizon=T).add(HInf()).solve(plant)
    h2 = SLS(horizon=T).add(H2()).solve(plant)
    g, g2 = _sf_map(plant, res.maps), _sf_map(plant, h2.maps)
    assert res.objective_value == pytest.approx(fir_hinf_norm(g), rel=1e-5)
    # The stacked-coefficient proxy of other tools understates the H2 design's norm by > 20 %.
    proxy = np.linalg.norm(np.concatenate(list(g2), axis=1), 2)
    assert proxy < 0.85 * fir_hinf_norm(g2)
    assert res.objective_value < fir_hinf_norm(g2) - 1e-3


def test_hinf_output_feedback():
    plant = _output_feedback_plant(3)
    # The output-feedback equalities are rank deficient; Clarabel's default static
    # regularization (1e-8) is too small for the LMI's KKT system (see HInf's notes).
    res = SLS(horizon=5, solver_options={"static_regularization_constant": 1e-7}).add(HInf()).solve(plant)
    g = _of_map(plant, res.maps)
    assert res.objective_value == pytest.approx(fir_hinf_norm(g), rel=1e-5)
    assert _grid_hinf(g) == pytest.approx(fir_hinf_norm(g), rel=1e-5)
    h2 = SLS(horizon=5).add(H2()).solve(plant)
    assert res.objective_value <= fir_hinf_norm(_of_map(plant, h2.maps)) + 1e-7


def test_hinf_wide_map_uses_transpose(chain4):
    # z = x only (4 rows) from w in R^4 plus a measurement-free extra channel: 4 x 8, cols > rows.
    d = chain4.dense
    B1 = np.hstack([np.eye(4), 0.3 * np.ones((4, 4))])
    res = SLS(horizon=5).add(HInf(B1=B1, C1=np.eye(4), D12=np.zeros((4, 4)), D11=np.zeros((4, 8)))).solve(chain4)
    g = np.einsum("tij,jk->tik", res.maps["x"], B1)
    assert res.objective_value == pytest.approx(fir_hinf_norm(g), rel=1e-5)
    del d


def test_weighted_hinf_plus_h2(chain4):
    res = SLS(horizon=6).add(H2()).add(0.5 * HInf()).solve(chain4)
    g = _sf_map(chain4, res.maps)
    assert res.objective_value == pytest.approx(np.sum(g**2) + 0.5 * fir_hinf_norm(g), rel=1e-5)


# -- L1 ------------------------------------------------------------------------------


def test_l1_equals_row_sum(chain4, h2_chain4):
    res = SLS(horizon=6).add(L1()).solve(chain4)
    g = _sf_map(chain4, res.maps)
    assert res.objective_value == pytest.approx(_row_sum(g), rel=1e-6)
    assert res.info["l1_norm"] == pytest.approx(_row_sum(g), rel=1e-9)
    assert res.objective_value <= _row_sum(_sf_map(chain4, h2_chain4.maps)) + 1e-7


def test_l1_output_feedback():
    plant = _output_feedback_plant(3)
    res = SLS(horizon=5).add(L1()).solve(plant)
    g = _of_map(plant, res.maps)
    assert res.objective_value == pytest.approx(_row_sum(g), rel=1e-6)


# -- ElementwiseL1 -------------------------------------------------------------------


def test_elementwise_l1_value(chain4):
    res = SLS(horizon=6).add(ElementwiseL1()).solve(chain4)
    total = sum(np.abs(m).sum() for m in res.maps.values())
    assert res.objective_value == pytest.approx(total, rel=1e-6)


def test_elementwise_l1_one_map_with_weight(chain4):
    w = np.linspace(1.0, 2.0, 7)[:, None, None] * np.ones((7, 4, 4))
    res = SLS(horizon=6).add(H2()).add(ElementwiseL1("u", weight=w)).solve(chain4)
    g = _sf_map(chain4, res.maps)
    expected = np.sum(g**2) + np.sum(w * np.abs(res.maps["u"]))
    assert res.objective_value == pytest.approx(expected, rel=1e-6)


def test_elementwise_l1_output_feedback_covers_all_maps():
    plant = _output_feedback_plant(3)
    res = SLS(horizon=5).add(ElementwiseL1()).solve(plant)
    total = sum(np.abs(res.maps[k]).sum() for k in ("xx", "ux", "xy", "uy"))
    assert res.objective_value == pytest.approx(total, rel=1e-6)


# -- ActuatorNorm --------------------------------------------------------------------


def _group_norms(blocks):
    stacked = np.concatenate(blocks, axis=2)  # (T+1, m, cols)
    return np.linalg.norm(np.moveaxis(stacked, 1, 0).reshape(stacked.shape[1], -1), axis=1)


def test_actuator_norm_switches_off_actuators(chain4):
    weight = np.array([0.01, 100.0, 0.01, 100.0])
    res = SLS(horizon=6).add(H2()).add(ActuatorNorm(weight=weight)).solve(chain4)
    pu = res.maps["u"]
    assert np.max(np.abs(pu[:, [1, 3], :])) < 1e-6
    assert np.max(np.abs(pu[:, [0, 2], :])) > 1e-2
    norms = _group_norms([pu])
    g = _sf_map(chain4, res.maps)
    assert res.objective_value == pytest.approx(np.sum(g**2) + weight @ norms, rel=1e-6)
    np.testing.assert_allclose(res.info["actuator_norms"], norms, atol=1e-12)


def test_actuator_norm_output_feedback_uses_both_maps():
    plant = _output_feedback_plant(3)
    res = SLS(horizon=5).add(H2()).add(ActuatorNorm(weight=0.3)).solve(plant)
    norms = _group_norms([res.maps["ux"], res.maps["uy"]])
    g = _of_map(plant, res.maps)
    assert res.objective_value == pytest.approx(np.sum(g**2) + 0.3 * norms.sum(), rel=1e-6)


# -- settings -----------------------------------------------------------------------


def test_unsupported_objective_on_output_feedback_raises():
    plant = _output_feedback_plant(2)
    with pytest.raises(NotSupportedError):
        SLS(horizon=3).add(Custom(lambda phi, h: h, output_feedback=False)).solve(plant)
    with pytest.raises(NotSupportedError):
        SLS(horizon=3).add(H2()).add(ApproximateAchievability()).solve(plant)


def test_norm_objectives_declare_both_settings():
    for module in (HInf(), L1(), ElementwiseL1(), ActuatorNorm()):
        assert module.supports_state_feedback and module.supports_output_feedback


def test_bad_parameters():
    with pytest.raises(slspy.exceptions.InvalidValueError):
        ActuatorNorm(ord=3)
    with pytest.raises(slspy.exceptions.InvalidValueError):
        ElementwiseL1(weight=-1.0)
    with pytest.raises(slspy.exceptions.InvalidValueError):
        ElementwiseL1(weight=np.ones((2, 2)))
