"""SynthesisResult is read-only and pickles; LQR/LQG.solve against Riccati and closed-loop references; lazy plots."""

from __future__ import annotations

import copy
import os
import pickle
import re
import subprocess
import sys
from types import MappingProxyType

import numpy as np
import pytest
import scipy.linalg as la
from output_feedback_reference import (
    brute_force_impulses,
    lqg_reference,
)
from sls_helpers import LQG_CASES, output_feedback_chain, random_plant

import slspy
import slspy.iop
from slspy.analysis import closed_loop, h2_norm
from slspy.controllers import StaticController
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError
from slspy.noise import ImpulseNoise
from slspy.plotting import heatmap, plot_heatmaps, plot_trajectories
from slspy.sls import H2, SLS
from slspy.synthesis.result import SynthesisResult
from slspy.systems import chain


def _random_plant(seed: int, *, n: int = 4, m: int = 2, p: int = 3, n_w: int = 4, n_z: int = 3) -> slspy.LTISystem:
    """A generic open-loop-unstable plant with every matrix nonzero (D11, D21 and D22 included)."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 1.4 / np.max(np.abs(np.linalg.eigvals(A)))
    return slspy.LTISystem(
        A=A,
        B1=rng.normal(size=(n, n_w)),
        B2=rng.normal(size=(n, m)),
        C1=rng.normal(size=(n_z, n)),
        D11=rng.normal(size=(n_z, n_w)),
        D12=rng.normal(size=(n_z, m)),
        C2=rng.normal(size=(p, n)),
        D21=rng.normal(size=(p, n_w)),
        D22=rng.normal(size=(p, m)),
    )


def _random_state_feedback(seed: int, *, n: int = 5, m: int = 2, n_w: int = 3, n_z: int = 4) -> slspy.LTISystem:
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    A *= 1.3 / np.max(np.abs(np.linalg.eigvals(A)))
    return slspy.LTISystem(
        A=A,
        B1=rng.normal(size=(n, n_w)),
        B2=rng.normal(size=(n, m)),
        C1=rng.normal(size=(n_z, n)),
        D11=rng.normal(size=(n_z, n_w)),
        D12=rng.normal(size=(n_z, m)),
    )


def _simulated_h2_squared(system: slspy.LTISystem, controller, *, horizon: int) -> float:
    """sum_j sum_t ||z[t]||^2 for a unit impulse on each disturbance (brute force)."""
    total = 0.0
    for j in range(system.n_disturbances):
        noise = ImpulseNoise(n_w=system.n_disturbances, index=j)
        total += slspy.Simulator(system=system, controller=controller, noise=noise, horizon=horizon).run().cost()
    return total


# -- LQR / LQG against independent references -------------------------------------------


def test_lqr_solve_is_the_dare_cost_on_the_paper_chain():
    system = chain(n=10)
    result = slspy.LQR().solve(system)
    d = system.dense
    P = la.solve_discrete_are(d("A"), d("B2"), d("C1").T @ d("C1"), d("D12").T @ d("D12"))
    assert result.objective_value == pytest.approx(np.trace(d("B1").T @ P @ d("B1")), rel=1e-13)
    np.testing.assert_allclose(result.values["P"], P, rtol=1e-12, atol=1e-12)
    assert (result.status, result.solver, result.info["path"]) == ("optimal", "scipy-dare", "riccati-dare")
    assert dict(result.maps) == {}
    assert isinstance(result.controller, StaticController)
    np.testing.assert_array_equal(result.values["K"], result.controller.K)
    np.testing.assert_array_equal(slspy.LQR().synthesize(system).K, result.controller.K)
    assert result.build_time >= 0 and result.solve_time >= 0


def test_lqr_objective_is_the_closed_loop_h2_norm_with_feedthrough():
    system = _random_state_feedback(3)
    result = slspy.LQR().solve(system)
    assert result.objective_value == pytest.approx(h2_norm(*closed_loop(system, result.controller)) ** 2, rel=1e-10)


def test_lqg_solve_is_the_closed_loop_h2_cost_on_the_noisy_chain():
    system = output_feedback_chain(10, sigma=1.0)
    result = slspy.LQG().solve(system)
    reference = h2_norm(*closed_loop(system, result.controller)) ** 2
    assert result.objective_value == pytest.approx(reference, rel=1e-12)
    assert result.objective_value == pytest.approx(
        _simulated_h2_squared(system, result.controller, horizon=200), rel=1e-12
    )
    # measurement noise costs something over the full-information LQR cost
    assert result.objective_value > slspy.LQR().solve(chain(n=10)).objective_value + 1e-3
    assert (result.status, result.solver, result.info["path"]) == ("optimal", "scipy-dare", "riccati-dare")
    assert sorted(result.values) == ["F", "F0", "L", "P", "Sigma"]
    d = system.dense
    P = la.solve_discrete_are(d("A"), d("B2"), d("C1").T @ d("C1"), d("D12").T @ d("D12"))
    np.testing.assert_allclose(result.values["P"], P, rtol=1e-12, atol=1e-12)
    W, V, S = d("B1") @ d("B1").T, d("D21") @ d("D21").T, d("B1") @ d("D21").T
    Sigma = la.solve_discrete_are(d("A").T, d("C2").T, W, V, s=S)
    np.testing.assert_allclose(result.values["Sigma"], Sigma, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lqg_solve_is_the_closed_loop_h2_cost_on_a_random_plant(seed):
    system = _random_plant(seed)
    result = slspy.LQG().solve(system)
    reference = h2_norm(*closed_loop(system, result.controller)) ** 2
    assert result.objective_value == pytest.approx(reference, rel=1e-9)
    # the optimal cost does not depend on D22 (the controller cancels it)
    no_d22 = system.with_matrices(D22=np.zeros((system.n_outputs, system.n_inputs)))
    assert slspy.LQG().solve(no_d22).objective_value == pytest.approx(result.objective_value, rel=1e-10)


@pytest.mark.parametrize("algorithm", [slspy.LQR(), slspy.LQG()], ids=["LQR", "LQG"])
def test_check_system_runs_once_per_solve_and_synthesize(algorithm, monkeypatch):
    system = chain(n=4) if isinstance(algorithm, slspy.LQR) else output_feedback_chain(4)
    calls = []
    original = type(algorithm).check_system

    def spy(self, system):
        calls.append(system)
        return original(self, system)

    monkeypatch.setattr(type(algorithm), "check_system", spy)
    algorithm.solve(system)
    assert len(calls) == 1
    algorithm.synthesize(system)
    assert len(calls) == 2


def test_check_system_still_refuses_before_solving():
    output_feedback = output_feedback_chain(3)
    with pytest.raises(slspy.NotSupportedError, match="state-feedback"):
        slspy.LQR().solve(output_feedback)
    with pytest.raises(slspy.InvalidValueError, match="SystemModel"):
        slspy.LQG().solve("not a system")


def test_nothing_is_stored_on_the_instance():
    lqr, lqg = slspy.LQR(), slspy.LQG()
    before = (dict(vars(lqr)), dict(vars(lqg)))
    lqr.solve(chain(n=4))
    lqg.solve(output_feedback_chain(4))
    assert (vars(lqr), vars(lqg)) == before
    with pytest.raises(AttributeError, match=r"values\['P'\]"):
        _ = lqr.P
    with pytest.raises(AttributeError, match=r"values\['Sigma'\]"):
        _ = lqg.Sigma
    assert not hasattr(lqg, "P")


def test_algorithm_reprs_show_the_configuration():
    assert repr(slspy.LQR()) == "LQR()"
    assert repr(slspy.LQR(Q=np.eye(10), R=2.0)) == "LQR(Q=<10x10 ndarray>, R=2.0)"
    assert repr(slspy.LQG(V=[[1.0, 0.0], [0.0, 1.0]])) == "LQG(V=<2x2 list>)"


# -- SynthesisResult: read-only, picklable, short repr ----------------------------------


def _handmade_result() -> tuple[SynthesisResult, dict]:
    sources = {
        "phi": np.arange(12.0).reshape(3, 2, 2),
        "delta": np.ones(3),
        "nested": np.zeros(2),
        "listed": np.zeros(4),
        "P": np.eye(2),
    }
    maps = {"x": sources["phi"]}
    info = {
        "path": "handmade",
        "delta": sources["delta"],
        "nested": {"deep": sources["nested"]},
        "listed": [sources["listed"]],
        "n_columns": 3,
    }
    result = SynthesisResult(
        "optimal", 1.5, StaticController(np.eye(2)), maps, 0.01, 0.0009, "none", info, {"P": sources["P"]}
    )
    return result, {"maps": maps, "info": info}


def _assert_read_only(result: SynthesisResult) -> None:
    assert isinstance(result.maps, MappingProxyType)
    assert isinstance(result.info, MappingProxyType) and isinstance(result.values, MappingProxyType)
    with pytest.raises(TypeError):
        result.maps["x"] = np.zeros(1)
    with pytest.raises(TypeError):
        result.info["path"] = "other"
    with pytest.raises(TypeError):
        result.values["P"] = np.zeros(1)
    with pytest.raises(TypeError):
        del result.info["path"]
    with pytest.raises(AttributeError):
        result.maps = {}
    for mapping in (result.maps, result.info, result.values):
        for value in mapping.values():
            if isinstance(value, np.ndarray):
                assert not value.flags.writeable
                with pytest.raises(ValueError, match="read-only"):
                    value[...] = 0.0


def test_result_mappings_and_arrays_are_read_only():
    result, sources = _handmade_result()
    _assert_read_only(result)
    assert result.phi_x is result.maps["x"]
    with pytest.raises(TypeError):
        result.info["nested"]["deep"] = 1.0
    assert not result.info["nested"]["deep"].flags.writeable
    assert not result.info["listed"][0].flags.writeable
    # the mappings are private copies: changing the caller's dicts changes nothing
    sources["maps"]["u"] = np.zeros(1)
    sources["info"]["path"] = "changed"
    assert list(result.maps) == ["x"] and result.info["path"] == "handmade"
    with pytest.raises(AttributeError, match="phi_u"):
        _ = result.phi_u


def test_solved_results_are_read_only():
    _assert_read_only(slspy.LQR().solve(chain(n=4)))
    lqg = slspy.LQG().solve(output_feedback_chain(4))
    _assert_read_only(lqg)
    with pytest.raises(ValueError, match="read-only"):
        lqg.values["Sigma"][0, 0] = 1.0


def test_existing_construction_still_works():
    by_keyword = SynthesisResult(
        status="optimal",
        objective_value=0.0,
        controller=StaticController(np.eye(1)),
        maps={},
        build_time=0.0,
        solve_time=0.0,
        solver="none",
    )
    assert dict(by_keyword.info) == {} and dict(by_keyword.values) == {}
    with pytest.raises(slspy.InvalidValueError, match="info must be a mapping"):
        SynthesisResult("optimal", 0.0, StaticController(np.eye(1)), {}, 0.0, 0.0, "none", info=[("a", 1)])


@pytest.mark.parametrize("make", ["handmade", "lqg"])
def test_pickle_and_deepcopy_keep_the_result_read_only(make):
    if make == "handmade":
        result = _handmade_result()[0]
    else:
        result = slspy.LQG().solve(output_feedback_chain(4))
    for back in (pickle.loads(pickle.dumps(result)), copy.deepcopy(result)):
        assert type(back) is SynthesisResult
        _assert_read_only(back)
        assert (back.status, back.objective_value, back.solver) == (
            result.status,
            result.objective_value,
            result.solver,
        )
        assert sorted(back.maps) == sorted(result.maps) and sorted(back.values) == sorted(result.values)
        for key in result.values:
            np.testing.assert_array_equal(back.values[key], result.values[key])
        np.testing.assert_array_equal(back.controller.to_statespace().D, result.controller.to_statespace().D)
        assert repr(back) == repr(result)
    if make == "handmade":
        back = pickle.loads(pickle.dumps(result))
        np.testing.assert_array_equal(back.phi_x, result.phi_x)
        assert isinstance(back.info["nested"], MappingProxyType)
        assert not back.info["nested"]["deep"].flags.writeable


def test_result_repr_is_short_and_informative():
    result = slspy.LQR().solve(chain(n=10))
    text = repr(result)
    assert re.fullmatch(
        r"SynthesisResult\(status='optimal', objective=\d+\.\d+, solver='scipy-dare', path='riccati-dare', "
        r"maps=\[\], values=\['P', 'K'\], solve_time=[\d.e+-]+ ms\)",
        text,
    ), text
    assert len(text) < 160
    handmade = repr(_handmade_result()[0])
    assert handmade == (
        "SynthesisResult(status='optimal', objective=1.5, solver='none', path='handmade', "
        "maps=['x'], values=['P'], solve_time=0.9 ms)"
    )


# -- plotting: lazy matplotlib, PDF and SVG by suffix -----------------------------------


def test_importing_slspy_does_not_import_matplotlib():
    code = "import sys, slspy, slspy.plotting; print('matplotlib' in sys.modules)"
    env = {**os.environ, "MPLBACKEND": "Agg"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert out.stdout.strip() == "False"


@pytest.fixture(scope="module")
def simulation():
    system = chain()
    return slspy.Simulator(
        system=system,
        controller=slspy.LQR().synthesize(system),
        noise=ImpulseNoise(n_w=10, index=5, magnitude=10),
        horizon=12,
    ).run()


@pytest.mark.parametrize(
    ("suffix", "magic"),
    [(".pdf", (b"%PDF",)), (".svg", (b"<?xml", b"<svg")), (".PDF", (b"%PDF",)), (".png", (b"\x89PNG",))],
)
def test_path_suffix_picks_the_format(tmp_path, suffix, magic):
    path = tmp_path / f"figure{suffix}"
    heatmap(np.ones((4, 3)), path=path, figsize=(2.0, 2.0), dpi=40)
    assert path.read_bytes().lstrip().startswith(magic)
    assert os.listdir(tmp_path) == [path.name]  # no temporary file left behind


def test_every_plot_writes_pdf_and_svg(simulation, tmp_path):
    plot_heatmaps(simulation, ("x", "u"), path=tmp_path / "maps.svg", panel_size=(2.0, 2.0), dpi=40)
    plot_trajectories(simulation, "x", path=tmp_path / "traj.pdf", figsize=(2.0, 2.0), dpi=40)
    assert (tmp_path / "maps.svg").read_bytes().lstrip().startswith((b"<?xml", b"<svg"))
    assert (tmp_path / "traj.pdf").read_bytes().startswith(b"%PDF")
    assert sorted(os.listdir(tmp_path)) == ["maps.svg", "traj.pdf"]


@pytest.mark.parametrize("name", ["figure.jpg", "figure", "figure.png.bak"])
def test_unknown_suffix_is_refused_and_writes_nothing(simulation, tmp_path, name):
    path = tmp_path / name
    for draw in (
        lambda: heatmap(np.ones((4, 3)), path=path),
        lambda: plot_heatmaps(simulation, path=path),
        lambda: plot_trajectories(simulation, path=path),
    ):
        with pytest.raises(slspy.InvalidValueError, match=r"\.png, \.pdf, \.svg"):
            draw()
    assert os.listdir(tmp_path) == []


# -- LQG: the closed loop's cost, weights and covariances, bad arguments, files ----------------------------------------


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("name", ["uncorrelated, partial sensing", "unstable, D11 and D22",
                                  "tall C2 (1 input, 6 sensors)"])
def test_lqg_controller_closes_the_loop_to_its_reported_cost(name):
    """The LQG controller's loop, built here from its (A, B, C, D) and the plant, has the reported H2 cost."""
    system = random_plant(**LQG_CASES[name])
    result = slspy.LQG().solve(system)
    K = result.controller
    d = system.dense
    A, B1, B2, C1, D11, D12, C2, D21, D22 = (d(k) for k in ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21", "D22"))
    m = B2.shape[1]
    H = np.linalg.inv(np.eye(m) - K.D @ D22)  # u = H (D (C2 x + D21 w) + C xi)
    Ac = np.block([[A + B2 @ H @ K.D @ C2, B2 @ H @ K.C],
                   [K.B @ (C2 + D22 @ H @ K.D @ C2), K.A + K.B @ D22 @ H @ K.C]])
    Bc = np.vstack([B1 + B2 @ H @ K.D @ D21, K.B @ (D21 + D22 @ H @ K.D @ D21)])
    Cc = np.hstack([C1 + D12 @ H @ K.D @ C2, D12 @ H @ K.C])
    Dc = D11 + D12 @ H @ K.D @ D21
    assert max(abs(np.linalg.eigvals(Ac))) < 1
    W = la.solve_discrete_lyapunov(Ac, Bc @ Bc.T)
    cost = float(np.trace(Cc @ W @ Cc.T) + np.sum(Dc**2))
    assert result.objective_value == pytest.approx(cost, rel=1e-10)
    assert cost == pytest.approx(lqg_reference(system), rel=1e-10)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("kwargs, what", [
    (dict(W=-np.eye(3)), r"noise covariance \[\[W, S\], \[S', V\]\] must be positive semidefinite"),
    (dict(V=np.diag([1.0, -0.01])), r"noise covariance .* smallest eigenvalue is -0.01"),
    (dict(S=10 * np.ones((3, 2))), r"noise covariance .* positive semidefinite"),
    (dict(Q=np.diag([1.0, -0.01, 1.0])), r"weights \[\[Q, N\], \[N', R\]\] must be positive semidefinite"),
    (dict(N=10 * np.ones((3, 2))), r"weights .* positive semidefinite"),
    (dict(R=-np.eye(2)), r"weights .* positive semidefinite"),
])
def test_lqg_refuses_weights_that_are_not_positive_semidefinite(kwargs, what):
    """Reproduction::

        plant = ...  # 3 states, 2 inputs, 2 sensors
        slspy.LQG(W=-np.eye(3)).solve(plant)          # objective 2.25, Sigma with eigenvalues -3.9, -1.0, -0.9
        slspy.LQG(N=10 * np.ones((3, 2))).solve(plant)  # objective -589.7: a "squared H2 norm" below zero

    scipy's DARE solves the equation for any symmetric data, so the answer was a meaningless "optimum".
    The joint matrices ``[[Q, N], [N', R]]`` and ``[[W, S], [S', V]]`` are now checked (the reference:
    their eigenvalues computed here are negative).
    """
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    d = system.dense
    Q, R, N = (kwargs.get(k, v) for k, v in (("Q", d("C1").T @ d("C1")), ("R", d("D12").T @ d("D12")),
                                            ("N", d("C1").T @ d("D12"))))
    W, V, S = (kwargs.get(k, v) for k, v in (("W", d("B1") @ d("B1").T), ("V", d("D21") @ d("D21").T),
                                            ("S", d("B1") @ d("D21").T)))
    low = min(np.linalg.eigvalsh(np.block([[Q, N], [N.T, R]]))[0], np.linalg.eigvalsh(np.block([[W, S], [S.T, V]]))[0])
    assert low < 0  # the independent check: these really are not positive semidefinite
    with pytest.raises(InvalidValueError, match=what):
        slspy.LQG(**kwargs).solve(system)
    if set(kwargs) <= {"Q", "R", "N"}:  # LQR shares the weights' check
        state_feedback = slspy.LTISystem(A=d("A"), B1=np.eye(3), B2=d("B2"), C1=d("C1"), D12=d("D12"))
        with pytest.raises(InvalidValueError, match=what):
            slspy.LQR(**kwargs).solve(state_feedback)


@pytest.mark.usefixtures("nothing_printed")
def test_a_non_symmetric_weight_is_named():
    """Reproduction: ``slspy.LQG(Q=np.eye(3) + np.triu(M, 1)).solve(plant)`` raised "the control Riccati
    equation has no stabilizing solution (Matrix q should be symmetric/hermitian.); check
    stabilizability/detectability ...": the advice pointed at the plant, not at ``Q``."""
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    Q = np.eye(3) + np.triu(np.ones((3, 3)), 1)
    with pytest.raises(InvalidValueError, match=r"Q must be symmetric.*\(Q \+ Q'\) / 2") as info:
        slspy.LQG(Q=Q).solve(system)
    assert "stabiliz" not in str(info.value)
    with pytest.raises(InvalidValueError, match="W must be symmetric"):
        slspy.LQG(W=Q).solve(system)
    # the symmetric part is accepted and gives the DARE's answer
    sym = (Q + Q.T) / 2
    d = system.dense
    P = la.solve_discrete_are(d("A"), d("B2"), sym, d("D12").T @ d("D12"))
    assert np.allclose(slspy.LQG(Q=sym).solve(system).values["P"], P, rtol=1e-10, atol=1e-12)


@pytest.mark.usefixtures("nothing_printed")
def test_lqg_accepts_valid_given_weights():
    """Positive semidefinite overrides, a singular V (D21 = 0 plants), sparse weights: solved as scipy does."""
    system = random_plant(3, 2, 2, rho=0.8, seed=1)
    d = system.dense
    result = slspy.LQG(Q=2 * np.eye(3), W=np.eye(3), V=np.eye(2), S=np.zeros((3, 2))).solve(system)
    P = la.solve_discrete_are(d("A"), d("B2"), 2 * np.eye(3), d("D12").T @ d("D12"))
    Sigma = la.solve_discrete_are(d("A").T, d("C2").T, np.eye(3), np.eye(2))
    np.testing.assert_allclose(result.values["P"], P, rtol=1e-10)
    np.testing.assert_allclose(result.values["Sigma"], Sigma, rtol=1e-10)
    no_sensor_noise = system.with_matrices(D21=np.zeros((2, 5)))
    value = slspy.LQG().solve(no_sensor_noise).objective_value
    assert value == pytest.approx((SLS(horizon=60) + H2()).solve(no_sensor_noise).objective_value, rel=1e-9)


@pytest.mark.usefixtures("nothing_printed")
@pytest.mark.parametrize("name", ["Q", "R", "N", "W", "V", "S"])
@pytest.mark.parametrize("bad, error", [
    (np.nan, InvalidValueError), ("x", InvalidTypeError), ([[1, 2], [3]], DimensionError),
    (np.ones((7, 7)), DimensionError), (True, InvalidTypeError), (np.array([[np.inf]]), InvalidValueError),
])
def test_lqg_bad_arguments_are_typed(name, bad, error):
    with pytest.raises(error, match=name):
        slspy.LQG(**{name: bad}).solve(random_plant(3, 2, 2, rho=0.8, seed=1))


@pytest.mark.usefixtures("nothing_printed")
def test_lqg_noise_overrides_design_for_the_given_covariances():
    """Reproduction::

        plant = ...                                   # B1 = [I 0], D21 = [0 0.5 I]
        slspy.LQG(W=2 * np.eye(3)).solve(plant).objective_value           # 6.23
        slspy.LQG().solve(plant.with_matrices(B1=sqrt(2) * B1)).objective_value  # 10.61, the same controller

        slspy.LQG(W=B1c B1c', V=D21c D21c', S=B1c D21c').solve(plant)    # another controller than
        slspy.LQG().solve(plant.with_matrices(B1=B1c, D21=D21c))         # (max |dA| 1.15), cost 8.20 vs 13.72

    The cost used ``trace(B1'PB1)`` with the plant's ``B1`` whatever ``W`` was, and the controller's
    predictor and feed-forward used ``B1 D21'`` instead of the given ``S``. Now a design with overrides is the
    design for a plant with those covariances, checked against the two-DARE reference written here.
    """
    base = random_plant(3, 2, 2, rho=0.8, seed=1)
    d = base.dense
    scaled = base.with_matrices(B1=np.sqrt(2) * d("B1"))
    given = slspy.LQG(W=2 * np.eye(3)).solve(base)
    assert given.objective_value == pytest.approx(lqg_reference(scaled), rel=1e-10)
    correlated = random_plant(3, 2, 2, rho=0.8, seed=1, correlated=True)
    dc = correlated.dense
    same_weights = base.with_matrices(C1=dc("C1"), D12=dc("D12"))
    B1, D21 = dc("B1"), dc("D21")
    given = slspy.LQG(W=B1 @ B1.T, V=D21 @ D21.T, S=B1 @ D21.T).solve(same_weights)
    assert given.objective_value == pytest.approx(lqg_reference(correlated), rel=1e-10)
    # the same controller, so the same loop on the correlated plant
    x1, u1, _ = brute_force_impulses(correlated, given.controller, 30)
    x2, u2, _ = brute_force_impulses(correlated, slspy.LQG().solve(correlated).controller, 30)
    np.testing.assert_allclose(x1, x2, atol=1e-10)
    np.testing.assert_allclose(u1, u2, atol=1e-10)


@pytest.mark.usefixtures("nothing_printed")
def test_lqg_result_save_and_load_keep_it_exactly(tmp_path):
    system = random_plant(**LQG_CASES["unstable, D11 and D22"])
    result = slspy.LQG().solve(system)
    loaded = slspy.SynthesisResult.load(result.save(os.fspath(tmp_path / "lqg")))
    assert loaded.objective_value == result.objective_value
    for key, value in result.values.items():
        assert np.array_equal(loaded.values[key], value)
    x1, u1, _ = brute_force_impulses(system, result.controller, 15)
    x2, u2, _ = brute_force_impulses(system, loaded.controller, 15)
    assert np.array_equal(x1, x2) and np.array_equal(u1, u2)
