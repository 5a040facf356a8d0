"""Results hold finite numbers: MPCResult, SynthesisResult and SimulationResult (except a diverged run's tail)."""

from __future__ import annotations

import pickle
import warnings

import numpy as np
import pytest

import slspy
from slspy.mpc import SLSMPC, LinearConstraint, MPCResult
from slspy.persistence import write_file
from slspy.simulation import SimulationResult

NAN, INF = float("nan"), float("inf")


def _step(**changes):
    fields = dict(u=np.zeros(1), objective_value=0.0, x_pred=np.zeros((3, 2)), u_pred=np.zeros((2, 1)),
                  status="optimal", iterations=4, solve_time=0.01)
    fields.update(changes)
    return MPCResult(**fields)


def _with(array, index, value):
    out = np.array(array, dtype=float)
    out[index] = value
    return out


@pytest.mark.parametrize("changes, match", [
    ({"u": np.array([NAN]), "u_pred": _with(np.zeros((2, 1)), (0, 0), NAN)}, "u must be finite"),
    ({"x_pred": _with(np.zeros((3, 2)), (2, 1), INF)}, "x_pred must be finite"),
    ({"u_pred": _with(np.zeros((2, 1)), (1, 0), -INF)}, "u_pred must be finite"),
    ({"objective_value": NAN}, "objective_value must be finite"),
    ({"objective_value": INF}, "objective_value must be finite"),
    ({"solve_time": NAN}, "solve_time must be finite"),
    ({"max_slack": -1.0}, "max_slack must be finite and >= 0"),
    ({"primal_residual": INF}, "primal_residual must be finite"),
    ({"iterations": -1}, "iterations must be an integer >= 0"),
])
def test_mpc_results_refuse_non_finite_numbers(changes, match):
    """MPCResult(u=NaN, ..., status="optimal") was accepted."""
    with pytest.raises(slspy.InvalidValueError, match=match):
        _step(**changes)
    with pytest.raises(slspy.InvalidTypeError, match="status and method must be strings"):
        _step(status=None)
    ok = _step(primal_residual=1e-7, dual_residual=0, iterations=np.int64(3))
    assert ok.primal_residual == 1e-7 and ok.dual_residual == 0.0 and type(ok.iterations) is int


def test_a_solved_mpc_step_is_finite_and_matches_the_constraints():
    """A real solve passes the checks: its predictions obey x(k+1) = A x(k) + B2 u(k) (checked here) and the input
    box."""
    plant = slspy.LTISystem(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])
    step = SLSMPC(plant, horizon=5, input_constraints=[LinearConstraint([[1.0]], lower=-1, upper=1)]).solve(
        [0.5, 0.0])
    A, B2 = plant.dense("A"), plant.dense("B2")
    np.testing.assert_allclose(step.x_pred[1:], step.x_pred[:-1] @ A.T + step.u_pred @ B2.T, atol=1e-7)
    assert np.all(np.abs(step.u_pred) <= 1 + 1e-7) and np.isfinite(step.objective_value)


def _design():
    return slspy.LQR().solve(slspy.systems.chain(n=3))


@pytest.mark.parametrize("changes, match", [
    ({"objective_value": NAN}, "objective_value must be a finite number"),
    ({"objective_value": -INF}, "objective_value must be a finite number"),
    ({"build_time": INF}, "build_time must be a finite number >= 0"),
    ({"solve_time": -1.0}, "solve_time must be a finite number >= 0"),
    ({"maps": {"x": np.full((2, 3, 3), NAN)}}, r"maps\['x'\] has 18 non-finite entries"),
    ({"maps": {"x": _with(np.zeros((2, 3, 3)), (1, 2, 0), INF)}}, r"first at index \(1, 2, 0\)"),
    ({"maps": {"x": np.zeros((3, 3))}}, "must be a real .T\\+1, rows, cols. array"),
    ({"maps": {"x": [[[0.0]]]}}, "got a list"),
])
def test_synthesis_results_refuse_non_finite_numbers_and_leave_the_maps_writable(changes, match):
    """NaN objective or maps with status "optimal" were accepted; a refused result marks nothing read-only."""
    lqr = _design()
    fields = dict(status="optimal", objective_value=1.0, controller=lqr.controller, maps={}, build_time=0.0,
                  solve_time=0.0, solver="x")
    fields.update(changes)
    with pytest.raises(slspy.InvalidValueError, match=match):
        slspy.SynthesisResult(**fields)
    for value in fields["maps"].values():
        assert not isinstance(value, np.ndarray) or value.flags.writeable


def test_a_file_with_a_non_finite_map_is_damaged(tmp_path):
    """The loader applies the constructor's rule: a NaN map in a file is a DataFileError."""
    lqr = _design()
    content = dict(status="optimal", objective_value=1.0, controller=lqr.controller,
                   maps={"x": np.full((2, 3, 3), NAN)}, build_time=0.0, solve_time=0.0, solver="x", info={},
                   values={})
    path = write_file(tmp_path / "nan", kind="SynthesisResult", content=content)
    with pytest.raises(slspy.DataFileError, match=r"holds an invalid SynthesisResult.*non-finite"):
        slspy.SynthesisResult.load(path)


def _signals(T=4):
    rng = np.random.default_rng(0)
    return {n: rng.standard_normal((T, 2)) for n in "xyzuw"}


def test_simulation_results_refuse_non_finite_signals_outside_a_divergence():
    signals = _signals()
    for name in "xyzuw":
        bad = {**signals, name: _with(signals[name], (2, 1), NAN)}
        with pytest.raises(slspy.InvalidValueError, match=f"signal {name} holds nan at row 2, entry 1"):
            SimulationResult(**bad)
    # a diverged run: rows k onwards of x, y, z, u may be non-finite, rows before k and w may not
    tail = {**signals, **{n: _with(signals[n], slice(2, None), NAN) for n in "xyzu"}}
    SimulationResult(**tail, metadata={"diverged_at": 2})
    with pytest.raises(slspy.InvalidValueError, match="rows before metadata\\['diverged_at'\\] = 3"):
        SimulationResult(**tail, metadata={"diverged_at": 3})
    with pytest.raises(slspy.InvalidValueError, match="signal w holds inf"):
        SimulationResult(**{**tail, "w": _with(signals["w"], (3, 0), INF)}, metadata={"diverged_at": 2})
    for k in (-1, 5, 2.0, True, "2"):
        with pytest.raises(slspy.InvalidValueError, match="diverged_at'\\] must be the step"):
            SimulationResult(**signals, metadata={"diverged_at": k})


def test_a_diverged_simulation_keeps_its_nan_rows_through_save_load_and_pickle(tmp_path):
    """The documented behaviour stays: Simulator(on_divergence="ignore") on an unstable loop returns NaN rows from
    the divergence step, and that history saves, loads and pickles."""
    plant = slspy.LTISystem(A=[[1e200]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]], x0=[1.0])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        history = slspy.Simulator(system=plant, controller=slspy.StaticController([[0.0]]), horizon=6,
                                  on_divergence="ignore").run()
    k = history.metadata["diverged_at"]
    assert 0 < k < 6 and np.isnan(history.x[k:]).all() and np.isfinite(history.x[:k]).all()
    assert history.x[k - 1, 0] == pytest.approx(1e200 ** (k - 1), rel=1e-12)  # x(t) = a^t x0 before it overflows
    back = SimulationResult.load(history.save(tmp_path / "diverged"))
    for name in "xyzuw":
        assert getattr(back, name).tobytes() == getattr(history, name).tobytes()
    assert pickle.loads(pickle.dumps(history)).metadata["diverged_at"] == k
