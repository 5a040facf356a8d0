"""The certified localized H-infinity bracket (the toolbox's localized H-infinity example).

References: the exact H-infinity paths (the primal-dual Toeplitz dual that ``"auto"`` picks, and the plain
bounded-real LMI on Clarabel), the deadbeat closed form ``sqrt(1 + ||A||^2)`` of the unlocalized chain, a dense
frequency grid, and the achievability equations and locality masks written out here.
"""

from __future__ import annotations

import numpy as np
import pytest
from sls_helpers import assert_achievable_and_localized

import slspy
from slspy.exceptions import InfeasibleError, InvalidTypeError, InvalidValueError
from slspy.fir import fir_hinf_norm
from slspy.synthesis.core.paths import CvxpyPath
from slspy.synthesis.sls import SLS, HInf, Locality
from slspy.synthesis.sls.hinf.bracket import HInfBracket, hinf_bracket

LOC = dict(d=3, comm_speed=2, act_delay=1)


def _stacked(b: HInfBracket) -> np.ndarray:
    """``[Phi_x; Phi_u]``: the chain's map from w to z (C1 = [I; 0], D12 = [0; I], B1 = I)."""
    return np.concatenate([b.maps["x"], b.maps["u"]], axis=1)


def _dense_grid_peak(g: np.ndarray, n: int = 8192) -> float:
    w = np.linspace(0.0, np.pi, n)
    spectrum = np.einsum("ft,tij->fij", np.exp(-1j * np.outer(w, np.arange(g.shape[0]))), g)
    return float(np.linalg.svd(spectrum, compute_uv=False)[:, 0].max())


@pytest.fixture(scope="module")
def chain4():
    return slspy.systems.chain(n=4)


@pytest.fixture(scope="module")
def bracket4(chain4):
    return hinf_bracket(chain4, horizon=4, locality=Locality(**LOC), gap=1e-3)


def test_the_bracket_reaches_the_gap_and_contains_the_lmi_optimum(chain4, bracket4):
    lmi = (SLS(horizon=4, method=CvxpyPath()) + HInf() + Locality(**LOC)).solve(chain4).objective_value
    b = bracket4
    assert b.status == "bracketed"
    assert b.upper - b.lower <= 1e-3 * b.lower
    assert b.gap == pytest.approx((b.upper - b.lower) / b.lower)
    assert b.lower <= lmi * (1 + 1e-7)
    assert b.upper >= lmi * (1 - 1e-7)


def test_the_upper_bound_is_the_exact_norm_of_the_returned_maps(bracket4):
    g = _stacked(bracket4)
    assert bracket4.upper == pytest.approx(fir_hinf_norm(g, n_grid=1 << 14), rel=1e-8)
    peak = _dense_grid_peak(g)
    assert peak <= bracket4.upper * (1 + 1e-9)
    assert peak >= bracket4.upper * (1 - 1e-5)


def test_the_returned_maps_are_achievable_and_localized(chain4, bracket4):
    assert_achievable_and_localized(chain4, bracket4.maps, Locality(**LOC), atol=1e-8)
    px = bracket4.maps["x"]
    with pytest.raises(ValueError):
        px[1, 0, 0] = 2.0  # read-only result


def test_the_bracket_contains_the_exact_optimum_of_the_10_state_chain_with_locality():
    """The paper's chain with Locality(d=3, comm_speed=2, act_delay=1) at T = 6, where the exact path is quick."""
    plant = slspy.systems.chain(n=10)
    exact = (SLS(horizon=6) + HInf() + Locality(**LOC)).solve(plant)
    b = hinf_bracket(plant, horizon=6, locality=Locality(**LOC), gap=1e-3, max_iterations=2)
    assert exact.info["hinf_lower_bound"] >= b.lower * (1 - 1e-7)
    assert exact.objective_value <= b.upper * (1 + 1e-7)
    assert b.upper == pytest.approx(fir_hinf_norm(_stacked(b), n_grid=1 << 13), rel=1e-8)
    lowers = [lo for lo, _ in b.history]
    assert all(lo <= up for lo, up in b.history)
    assert lowers == sorted(lowers)  # the best bound so far
    assert b.status == ("bracketed" if b.gap <= 1e-3 else "gap_not_reached")


def test_the_unlocalized_chain_is_bracketed_around_the_deadbeat_closed_form():
    """Without locality the deadbeat response is optimal: ``sqrt(1 + ||A||^2)`` (the modal path's closed form)."""
    plant = slspy.systems.chain(n=3)
    closed = np.sqrt(1.0 + np.linalg.norm(plant.dense("A"), 2) ** 2)
    b = hinf_bracket(plant, horizon=3, gap=1e-4)
    assert b.status == "bracketed"
    assert b.lower <= closed * (1 + 1e-7) <= b.upper * (1 + 2e-7)
    assert b.upper <= closed * (1 + 1e-4)


def test_the_mirror_restriction_loses_no_bound(chain4, bracket4):
    """Restricted to mirror-symmetric maps (the default on the chain) or not, both brackets hold the LMI optimum;
    the symmetric design is its own mirror image (reversed states, inputs and outputs)."""
    lmi = (SLS(horizon=4, method=CvxpyPath()) + HInf() + Locality(**LOC)).solve(chain4).objective_value
    plain = hinf_bracket(chain4, horizon=4, locality=Locality(**LOC), gap=1e-3, symmetry=False)
    for b in (plain, bracket4):
        assert b.status == "bracketed"
        assert b.lower <= lmi * (1 + 1e-7) and b.upper >= lmi * (1 - 1e-7)
    for name in ("x", "u"):
        np.testing.assert_allclose(bracket4.maps[name][:, ::-1, ::-1], bracket4.maps[name], atol=1e-8)


def test_a_time_limit_still_returns_valid_bounds(chain4, bracket4):
    b = hinf_bracket(chain4, horizon=4, locality=Locality(**LOC), gap=1e-6, time_limit=1e-6)
    assert b.status == "gap_not_reached" and b.iterations == 1
    assert b.lower <= bracket4.upper * (1 + 1e-7)
    assert b.upper >= bracket4.lower * (1 - 1e-7)


@pytest.mark.parametrize("kwargs, error", [
    (dict(horizon=4, gap=0.0), InvalidValueError),
    (dict(horizon=4, gap=1.5), InvalidValueError),
    (dict(horizon=4, gap="1e-3"), InvalidTypeError),
    (dict(horizon=4, gap=True), InvalidTypeError),
    (dict(horizon=4, n_frequencies=1), InvalidValueError),
    (dict(horizon=4, rtol=0.0), InvalidValueError),
    (dict(horizon=4, time_limit=-1.0), InvalidValueError),
    (dict(horizon=4, max_iterations=0), InvalidValueError),
    (dict(horizon=4, symmetry="yes"), InvalidTypeError),
    (dict(horizon=0), InvalidValueError),
    (dict(horizon=2.5), InvalidTypeError),
    (dict(horizon=4, locality=3), InvalidTypeError),
    (dict(horizon=4, locality=Locality(d=1, comm_speed=0.5, act_delay=1)), InfeasibleError),
])
def test_bad_input_is_a_typed_error(chain4, kwargs, error):
    with pytest.raises(error):
        hinf_bracket(chain4, **kwargs)


def test_a_bracket_with_lower_above_upper_is_refused():
    with pytest.raises(InvalidValueError, match="lower <= upper"):
        HInfBracket(status="bracketed", upper=1.0, lower=2.0, gap=-0.5, maps={}, iterations=1, n_frequencies=0,
                    seconds=0.0)


def test_the_example_returns_the_json_contract_on_a_small_chain():
    import importlib.util
    import json
    from pathlib import Path

    path = Path(__file__).resolve().parents[3] / "examples" / "toolbox_hinf.py"
    spec = importlib.util.spec_from_file_location("toolbox_hinf", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = module.run(n_states=4, horizon=4, time_limit=30.0)
    part = json.loads(json.dumps(out))["hinf_local_50"]
    assert {"upper", "lower", "seconds", "status"} <= set(part)
    assert part["lower"] <= part["upper"] and part["seconds"] > 0
    assert part["status"] == "bracketed" and part["upper"] - part["lower"] <= 1e-3 * part["lower"]
