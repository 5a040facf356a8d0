"""Bound, NormBound and ApproximateAchievability against numpy references."""

from __future__ import annotations

import numpy as np
import pytest

import slspy
from slspy.analysis import closed_loop, fir_hinf_norm, spectral_radius
from slspy.exceptions import InfeasibleError, InvalidValueError
from slspy.noise import ImpulseNoise
from slspy.synthesis.sls import (
    H2,
    SLS,
    Achievability,
    ApproximateAchievability,
    Bound,
    HInf,
    Locality,
    MapBound,
    NormBound,
)


@pytest.fixture(scope="module")
def chain4():
    return slspy.systems.chain(n=4)


def _sf_map(system, maps):
    d = system.dense
    C1, D12, B1 = d("C1"), d("D12"), d("B1")
    return np.einsum("ij,tjk,kl->til", C1, maps["x"], B1) + np.einsum("ij,tjk,kl->til", D12, maps["u"], B1)


def _residual(system, maps):
    """``Phi_x[tau+1] - A Phi_x[tau] - B2 Phi_u[tau]`` for ``tau = 1..T`` with numpy (row 0 is zero)."""
    d = system.dense
    A, B2 = d("A"), d("B2")
    px, pu = maps["x"], maps["u"]
    out = np.zeros_like(px)
    for tau in range(1, px.shape[0]):
        nxt = px[tau + 1] if tau + 1 < px.shape[0] else 0.0
        out[tau] = nxt - A @ px[tau] - B2 @ pu[tau]
    return out


# -- Bound ---------------------------------------------------------------------------


def test_bound_holds_and_is_active(chain4):
    free = SLS(horizon=6).add(H2()).solve(chain4)
    assert np.max(np.abs(free.maps["u"])) > 0.15
    res = SLS(horizon=6).add(H2()).add(Bound("u", upper=0.1, lower=-0.1)).solve(chain4)
    pu = res.maps["u"]
    assert np.all(pu <= 0.1 + 1e-7) and np.all(pu >= -0.1 - 1e-7)
    assert np.max(np.abs(pu)) == pytest.approx(0.1, abs=1e-6)
    assert res.objective_value >= free.objective_value - 1e-8
    np.testing.assert_allclose(_residual(chain4, res.maps), 0.0, atol=1e-7)


def test_bound_array_broadcast(chain4):
    upper = np.full((4, 4), np.inf)
    upper[0, 0] = -0.35  # Phi_x[tau][0, 0] <= -0.35 would contradict Phi_x[1] = I ...
    with pytest.raises(InfeasibleError):
        # ... and at tau = 0 the entry is structurally zero, so this is caught before solving.
        SLS(horizon=4).add(H2()).add(MapBound("x", upper=upper)).solve(chain4)
    lower = np.zeros((5, 4, 4))
    res = SLS(horizon=4).add(H2()).add(Bound("x", lower=lower)).solve(chain4)
    assert np.all(res.maps["x"] >= -1e-7)


def test_bound_needs_a_bound():
    with pytest.raises(InvalidValueError):
        Bound("u")


# -- NormBound -----------------------------------------------------------------------


def test_norm_bound_keeps_hinf_below(chain4):
    T = 6
    h2 = SLS(horizon=T).add(H2()).solve(chain4)
    h2_inf = fir_hinf_norm(_sf_map(chain4, h2.maps))
    gamma_max = 1.2  # between the H-inf optimum (~1.118) and the H2 design's 1.35
    assert h2_inf > gamma_max
    res = SLS(horizon=T).add(H2()).add(NormBound(HInf(), gamma_max)).solve(chain4)
    g = _sf_map(chain4, res.maps)
    assert fir_hinf_norm(g) <= gamma_max * (1 + 1e-6)
    assert fir_hinf_norm(g) == pytest.approx(gamma_max, rel=1e-4)  # active
    assert res.objective_value == pytest.approx(np.sum(g**2), rel=1e-6)
    assert res.objective_value > h2.objective_value


# -- ApproximateAchievability --------------------------------------------------------


def test_approximate_replaces_exact():
    assert issubclass(ApproximateAchievability, Achievability)
    with pytest.raises(InvalidValueError):
        ApproximateAchievability(norm="nuclear")


@pytest.mark.parametrize("norm", ["l1", "fro", "hinf"])
def test_approximate_sls_where_exact_is_infeasible(norm):
    plant = slspy.systems.chain(n=6)
    T = 6
    with pytest.raises(InfeasibleError):
        SLS(horizon=T).add(H2()).add(Locality(d=1)).solve(plant)
    approx = ApproximateAchievability(penalty=10.0, norm=norm)
    res = SLS(horizon=T).add(H2()).add(Locality(d=1)).add(approx).solve(plant)
    maps = res.maps
    np.testing.assert_allclose(maps["x"][1], np.eye(6), atol=1e-8)
    # Locality holds: d = 1 means diagonal maps.
    off = ~np.eye(6, dtype=bool)
    assert np.all(maps["x"][:, off] == 0) and np.all(maps["u"][:, off] == 0)
    delta = _residual(plant, maps)
    np.testing.assert_allclose(res.info["delta"], delta, atol=1e-10)
    assert res.info["delta_norm"] == pytest.approx(fir_hinf_norm(delta), rel=1e-9)
    assert res.info["delta_norm_l1"] == pytest.approx(np.max(np.abs(delta).sum(axis=(0, 2))), rel=1e-9)
    assert res.info["delta_norm"] > 1e-3  # the exact problem is infeasible, so Delta != 0
    # The objective is H2 + penalty * the chosen norm of Delta.
    penal = {"l1": res.info["delta_norm_l1"], "hinf": res.info["delta_norm"], "fro": np.linalg.norm(delta)}[norm]
    assert res.info["delta_penalty_norm"] == pytest.approx(penal, rel=1e-9)
    g = _sf_map(plant, maps)
    assert res.objective_value == pytest.approx(np.sum(g**2) + 10.0 * penal, rel=1e-5)
    assert res.info["certified"] is True
    Ac, *_ = closed_loop(plant, res.controller)
    assert spectral_radius(Ac) < 1.0


def test_certified_design_is_stable_in_simulation():
    plant = slspy.systems.chain(n=6)
    res = SLS(horizon=5).add(H2()).add(Locality(d=1)).add(ApproximateAchievability(penalty=5.0)).solve(plant)
    assert res.info["certified"]
    sim = slspy.Simulator(
        system=plant, controller=res.controller, noise=ImpulseNoise(n_w=6, index=2, magnitude=10.0), horizon=400
    )
    x = np.asarray(sim.run().x)
    assert np.all(np.isfinite(x))
    assert np.max(np.abs(x[-50:])) < 1e-6 * np.max(np.abs(x))


def test_approximate_penalty_trades_residual():
    plant = slspy.systems.chain(n=6)
    base = SLS(horizon=5).add(H2()).add(Locality(d=1))
    small = (base + ApproximateAchievability(penalty=0.1)).solve(plant)
    large = (base + ApproximateAchievability(penalty=20.0)).solve(plant)
    assert large.info["delta_norm_l1"] <= small.info["delta_norm_l1"] + 1e-7


@pytest.mark.parametrize(
    "locality", [Locality(d=3, comm_speed=0.5), Locality(d=2, act_delay=1)], ids=["slow-comm", "act-delay"]
)
def test_approximate_sls_slow_communication(locality):
    plant = slspy.systems.chain(n=6)
    with pytest.raises(InfeasibleError):
        SLS(horizon=6).add(H2()).add(locality).solve(plant)
    res = SLS(horizon=6).add(H2()).add(locality).add(ApproximateAchievability(penalty=10.0)).solve(plant)
    delta = _residual(plant, res.maps)
    assert res.info["delta_norm"] == pytest.approx(fir_hinf_norm(delta), rel=1e-9)
    assert res.info["certified"] is True
    assert spectral_radius(closed_loop(plant, res.controller)[0]) < 1.0
