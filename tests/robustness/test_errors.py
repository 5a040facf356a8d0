"""Malformed input of every kind: exact exception type, a message that names the problem, no output."""

from __future__ import annotations

import contextlib
import io
import os
import tempfile
import time
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

import slspy
import slspy.iop
import slspy.sls as S
from slspy import analysis, persistence, plotting
from slspy import fir as F
from slspy.controllers import ControllerModel, StateSpaceController, StaticController
from slspy.exceptions import (
    ConvergenceError,
    DimensionError,
    InvalidTypeError,
    InvalidValueError,
    ResourceLimitError,
    SLSpyError,
)
from slspy.mpc import SLSMPC, LinearConstraint, MPCController, MPCResult, TerminalSet, locality_masks
from slspy.noise import FixedNoise, GaussianNoise, ImpulseNoise, UniformNoise, ZeroNoise
from slspy.simulation import SimulationResult, Simulator
from slspy.systems import LTISystem, chain, doubly_stochastic_chain, grid_2d, power_grid, random_chain
from slspy.testing import check_controller, check_system


@pytest.fixture(autouse=True)
def nothing_printed(request):
    if "capfd" in request.fixturenames:  # the test checks the file descriptors itself (capfd excludes capsys)
        yield
        return
    capsys = request.getfixturevalue("capsys")
    yield
    out, err = capsys.readouterr()
    assert out == "" and err == "", f"the library printed: {out!r} {err!r}"


# shapes that fit n_x=3, n_w=2, n_u=1, n_z=4, n_y=2
GOOD = dict(
    A=np.eye(3) * 0.5, B1=np.ones((3, 2)), B2=np.ones((3, 1)), C1=np.ones((4, 3)), D11=np.ones((4, 2)),
    D12=np.ones((4, 1)), C2=np.ones((2, 3)), D21=np.ones((2, 2)), D22=np.ones((2, 1)),
)
WRONG = dict(
    B1=np.ones((2, 2)), B2=np.ones((4, 1)), C1=np.ones((4, 2)), D11=np.ones((4, 3)), D12=np.ones((4, 2)),
    C2=np.ones((2, 4)), D21=np.ones((2, 3)), D22=np.ones((2, 2)),
)


def test_good_system_builds():
    s = LTISystem(**GOOD)
    assert (s.n_states, s.n_disturbances, s.n_inputs, s.n_regulated, s.n_outputs) == (3, 2, 1, 4, 2)


@pytest.mark.parametrize("name", sorted(WRONG))
def test_wrong_shape_names_the_matrix(name):
    with pytest.raises(DimensionError, match=rf"^{name} must have shape"):
        LTISystem(**{**GOOD, name: WRONG[name]})


def test_non_square_A():
    with pytest.raises(DimensionError, match=r"A must be square; got shape \(3, 2\)"):
        LTISystem(A=np.ones((3, 2)))


def test_three_dimensional_matrix():
    with pytest.raises(DimensionError, match="B1 must be a 2-D matrix"):
        LTISystem(A=np.eye(2), B1=np.ones((2, 2, 2)))


@pytest.mark.parametrize("name", ["A", "B2", "C1", "D22"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_entries(name, bad):
    m = np.array(GOOD[name], dtype=float)
    m.flat[0] = bad
    with pytest.raises(InvalidValueError, match=rf"{name} contains NaN or infinite"):
        LTISystem(**{**GOOD, name: m})


@pytest.mark.parametrize("value", ["abc", [["a", "b"]], {"x": 1}])
def test_strings_and_junk(value):
    with pytest.raises(InvalidValueError, match="B2 must be a numeric matrix"):
        LTISystem(A=np.eye(2), B2=value)


def test_state_feedback_conflicts_with_C2():
    with pytest.raises(DimensionError, match="state_feedback=True means y = x with 3 entries"):
        LTISystem(A=np.eye(3), C2=np.ones((2, 3)), state_feedback=True)
    with pytest.raises(InvalidValueError, match="C2 must be the identity"):
        LTISystem(A=np.eye(3), C2=2 * np.eye(3), state_feedback=True)
    with pytest.raises(InvalidValueError, match="state_feedback must be True or False"):
        LTISystem(A=np.eye(3), state_feedback="yes")


def test_bad_x0():
    with pytest.raises(DimensionError, match="x0 must be a vector of length 3"):
        LTISystem(A=np.eye(3), x0=[1.0, 2.0])


def test_failed_with_matrices_leaves_the_system_unchanged():
    s = LTISystem(**GOOD)
    before = {k: np.array(v) for k, v in s.matrices().items()}
    with pytest.raises(DimensionError, match="B2 must have shape"):
        s.with_matrices(B2=np.ones((5, 1)))
    with pytest.raises(InvalidValueError, match=r"unknown matrix name\(s\) \['B3'\]"):
        s.with_matrices(B3=np.ones((3, 1)))
    with pytest.raises(InvalidValueError, match="A contains NaN"):
        s.with_matrices(A=np.full((3, 3), np.nan))
    for k, v in s.matrices().items():
        np.testing.assert_array_equal(v, before[k])
    assert s.n_inputs == 1 and s.n_states == 3
    with pytest.raises(ValueError, match="read-only"):
        s.A[0, 0] = 5.0


@pytest.mark.parametrize(
    ("horizon", "pattern"),
    [(-1, "horizon must be an integer >= 0; got -1"), (2.5, r"horizon must be an integer >= 0; got 2.5 \(float\)"),
     (True, r"horizon must be an integer >= 0; got True \(bool\)"), ("10", "horizon must be an integer")],
)
def test_bad_horizon(horizon, pattern):
    with pytest.raises(InvalidValueError, match=pattern):
        Simulator(system=chain(), horizon=horizon)


class WrongSize(ControllerModel):
    """Declares 10 controls but returns 3."""

    n_measurements = 10
    n_controls = 10

    def reset(self):
        pass

    def output(self, y):
        return np.zeros(3)

    def update(self, y, u):
        pass


def test_controller_output_of_the_wrong_size():
    sim = Simulator(system=chain(), controller=WrongSize(), horizon=3)
    with pytest.raises(DimensionError, match=r"WrongSize.output returned u of shape \(3,\); expected \(10,\)"):
        sim.run()


def test_controller_declared_dimensions_must_match():
    with pytest.raises(DimensionError, match="the controller produces 2 controls but the system takes 10"):
        Simulator(system=chain(), controller=StaticController(np.ones((2, 10))), horizon=3)
    with pytest.raises(DimensionError, match="the controller reads 4 measurements but the system produces 10"):
        Simulator(system=chain(), controller=StaticController(np.ones((10, 4))), horizon=3)
    with pytest.raises(InvalidValueError, match="controller must be a ControllerModel"):
        Simulator(system=chain(), controller=np.eye(10), horizon=3)
    with pytest.raises(InvalidValueError, match="system must be a SystemModel"):
        Simulator(system=np.eye(10), horizon=3)


def test_noise_of_the_wrong_dimension():
    with pytest.raises(DimensionError, match=r"noise produces w of length 3 .* 10 disturbances"):
        Simulator(system=chain(), noise=GaussianNoise(3, rng=0), horizon=3)
    with pytest.raises(InvalidValueError, match="noise must be a NoiseModel"):
        Simulator(system=chain(), noise=np.zeros((3, 10)), horizon=3)


def test_fixed_noise_shorter_than_the_horizon():
    sim = Simulator(system=chain(), noise=FixedNoise(np.zeros((5, 10))), horizon=6)
    with pytest.raises(DimensionError, match="FixedNoise holds 5 samples but the simulation needs 6"):
        sim.run()


@pytest.mark.parametrize(
    ("kwargs", "exc", "pattern"),
    [
        (dict(n_w=10, index=10), DimensionError, r"index must be in \[0, 9\]; got 10"),
        (dict(n_w=10, index=-1), InvalidValueError, "index must be an integer >= 0; got -1"),
        (dict(n_w=10, index=1.0), InvalidValueError, "index must be an integer"),
        (dict(n_w=0, index=0), InvalidValueError, "n_w must be an integer >= 1"),
        (dict(n_w=3, index=0, magnitude=np.nan), InvalidValueError, "magnitude must be a finite number"),
    ],
)
def test_bad_impulse(kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        ImpulseNoise(**kwargs)


def test_bad_gaussian_covariance():
    with pytest.raises(InvalidValueError, match="covariance must be positive semidefinite; its smallest eigenvalue"):
        GaussianNoise(covariance=[[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(InvalidValueError, match="covariance must be symmetric"):
        GaussianNoise(covariance=[[1.0, 0.5], [0.0, 1.0]])
    with pytest.raises(DimensionError, match=r"covariance must have shape \(3, 3\)"):
        GaussianNoise(3, covariance=np.eye(2))
    with pytest.raises(InvalidValueError, match="covariance contains NaN"):
        GaussianNoise(covariance=[[np.nan, 0.0], [0.0, 1.0]])
    with pytest.raises(InvalidValueError, match="std must be finite and non-negative"):
        GaussianNoise(2, std=-1.0)
    with pytest.raises(InvalidValueError, match="give std or covariance, not both"):
        GaussianNoise(2, std=1.0, covariance=np.eye(2))


@pytest.mark.parametrize("rng", ["seed", 1.5, True, [1, 2]])
def test_bad_rng(rng):
    with pytest.raises(InvalidValueError, match="rng must be None, an integer seed, a SeedSequence or a numpy Gen"):
        GaussianNoise(2, rng=rng)
    with pytest.raises(InvalidValueError, match="rng must be None, an integer seed"):
        UniformNoise(2, rng=rng)
    with pytest.raises(InvalidValueError, match="rng must be None, an integer seed"):
        random_chain(4, rng=rng)
    with pytest.raises(InvalidValueError, match="rng must be None, an integer seed"):
        power_grid(4, rng=rng)


def test_bad_uniform_bounds():
    with pytest.raises(InvalidValueError, match="low <= high"):
        UniformNoise(2, low=1.0, high=0.0)


@pytest.mark.parametrize(
    ("call", "exc", "pattern"),
    [
        (lambda: chain(0), InvalidValueError, "n must be an integer >= 1; got 0"),
        (lambda: doubly_stochastic_chain(5, coupling=0.7), InvalidValueError, r"coupling must be in \[0, 0.5\]"),
        (lambda: doubly_stochastic_chain(5, spectral_radius=-1), InvalidValueError, "spectral_radius must be finite"),
        (lambda: doubly_stochastic_chain(5, actuator_density=0.0), InvalidValueError, r"actuator_density must be in"),
        (lambda: doubly_stochastic_chain(5, sparse="yes"), InvalidValueError, "sparse must be True or False"),
        (lambda: random_chain(3.0, rng=0), InvalidValueError, "n must be an integer"),
        (lambda: grid_2d(0, 3), InvalidValueError, "rows must be an integer >= 1"),
        (lambda: grid_2d(2, 3, coupling=np.inf), InvalidValueError, "coupling must be a finite real"),
        (lambda: power_grid(3, rng=0, dt=0.0), InvalidValueError, "dt must be finite and > 0"),
        (lambda: power_grid(3, rng=0, inertia=(2.0, 1.0)), InvalidValueError, "inertia must satisfy low <= high"),
        (lambda: power_grid(3, rng=0, damping="x"), InvalidValueError, "damping must be a positive number or a pair"),
        (lambda: power_grid(3, rng=0, edge_probability=1.5), InvalidValueError, r"edge_probability must be in"),
    ],
)
def test_bad_generator_arguments(call, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call()


def test_statespace_controller_shapes():
    with pytest.raises(DimensionError, match=r"B must have shape \(2, 1\)"):
        StateSpaceController(A=np.eye(2), B=np.ones((3, 1)), C=np.ones((1, 2)), D=np.ones((1, 1)))


def _result(T=4):
    rng = np.random.default_rng(0)
    return SimulationResult(**{k: rng.standard_normal((T, d)) for k, d in zip("xyzuw", (3, 2, 4, 1, 2))})


def test_result_invariants():
    with pytest.raises(DimensionError, match="same number of rows"):
        SimulationResult(x=np.zeros((3, 2)), y=np.zeros((4, 2)), z=np.zeros((3, 1)), u=np.zeros((3, 1)),
                         w=np.zeros((3, 1)))
    with pytest.raises(DimensionError, match=r"signal x must be 2-D"):
        SimulationResult(x=np.zeros(3), y=np.zeros((3, 2)), z=np.zeros((3, 1)), u=np.zeros((3, 1)),
                         w=np.zeros((3, 1)))


def _broken_savez(file, **arrays):
    """np.savez that writes part of a file, then fails (as a full disk would)."""
    if hasattr(file, "write"):
        file.write(b"half a file")
    else:
        with open(file, "wb") as handle:
            handle.write(b"half a file")
    raise OSError("disk full")


def test_failed_save_leaves_no_file(tmp_path, monkeypatch):
    result = SimulationResult(**{k: getattr(_result(), k) for k in "xyzuw"}, metadata={"bad": object()})
    target = tmp_path / "run.npz"
    with pytest.raises(InvalidValueError, match="metadata must be JSON-serializable"):
        result.save(target)
    assert os.listdir(tmp_path) == []

    monkeypatch.setattr(np, "savez", _broken_savez)
    with pytest.raises(OSError, match="disk full"):
        _result().save(target)
    assert os.listdir(tmp_path) == []


def test_failed_save_keeps_the_previous_file(tmp_path, monkeypatch):
    target = tmp_path / "run.npz"
    first = _result()
    first.save(target)

    monkeypatch.setattr(np, "savez", _broken_savez)
    with pytest.raises(OSError):
        _result(T=7).save(target)
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path)) == ["run.npz"]
    assert SimulationResult.load(target) == first


def test_load_rejects_foreign_files(tmp_path):
    path = tmp_path / "other.npz"
    np.savez(path, a=np.zeros(3))
    with pytest.raises(InvalidValueError, match="is not a SimulationResult file: missing"):
        SimulationResult.load(path)


def test_plotting_rejects_bad_input(tmp_path):
    from slspy.plotting import heatmap, plot_heatmaps, plot_trajectories

    with pytest.raises(InvalidValueError, match="unknown signal 'q'"):
        plot_heatmaps(_result(), ("x", "q"))
    with pytest.raises(InvalidValueError, match="result must be a SimulationResult"):
        plot_trajectories(np.zeros((3, 3)))
    with pytest.raises(DimensionError, match=r"signal must be 2-D \(horizon, dim\)"):
        heatmap(np.zeros((2, 2, 2)))
    with pytest.raises(InvalidValueError, match="floor must be finite and > 0"):
        heatmap(np.ones((3, 3)), floor=0.0)
    with pytest.raises(InvalidValueError, match=r"indices must be integers in \[0, 2\]"):
        plot_trajectories(_result(), "x", indices=[5])
    assert os.listdir(tmp_path) == []


def test_every_error_is_an_slspy_error():
    for exc in (DimensionError, InvalidValueError, ConvergenceError, slspy.ConformanceError):
        assert issubclass(exc, SLSpyError)
    assert issubclass(DimensionError, ValueError) and issubclass(slspy.ConformanceError, AssertionError)


def test_zero_noise_dimension_validated():
    with pytest.raises(InvalidValueError, match="n_w must be an integer >= 0; got -2"):
        ZeroNoise(-2)


def test_complex_or_missing_matrices_foreign_files_and_missing_folders_are_typed(tmp_path):
    import os

    import slspy
    from slspy.noise import GaussianNoise

    with pytest.raises(slspy.InvalidValueError, match="real"):
        slspy.LTISystem(A=1j * np.eye(3))
    with pytest.raises(slspy.InvalidValueError, match="A is required"):
        slspy.LTISystem(A=None)
    with pytest.raises(slspy.DimensionError, match="std"):
        GaussianNoise(n_w=3, std=[1, 2])
    bogus = tmp_path / "not.npz"
    bogus.write_text("hello")
    with pytest.raises(slspy.InvalidValueError, match="not a SimulationResult"):
        slspy.SimulationResult.load(bogus)
    result = slspy.Simulator(system=slspy.systems.chain(2), horizon=3).run()
    with pytest.raises(slspy.OutputPathError, match="does not exist"):
        result.save(tmp_path / "missing" / "r.npz")
    assert not os.path.exists(tmp_path / "missing")
    written = result.save(tmp_path / "r")
    assert written.endswith("r.npz")
    assert os.stat(written).st_mode & 0o777 == 0o666 & ~_umask()


def _umask():
    import os

    mask = os.umask(0)
    os.umask(mask)
    return mask


# -- advice a user can follow ------------------------------------------------------------------------------------


def test_a_module_class_instead_of_an_instance_says_did_you_mean():
    from slspy.exceptions import InvalidTypeError
    from slspy.sls import H2, SLS, Locality

    for combine in (lambda a: a + H2, lambda a: a.add(H2), lambda a: a.__iadd__(Locality)):
        with pytest.raises(InvalidTypeError, match=r"did you mean (H2|Locality)\(\)\?"):
            combine(SLS(horizon=5))
    with pytest.raises(TypeError):  # other operands still get Python's own TypeError (NotImplemented)
        SLS(horizon=5) + 3


def test_a_python_control_statespace_names_the_constructors():
    import control

    from slspy.sls import H2, SLS

    plant = control.ss(0.5 * np.eye(2), np.eye(2), np.eye(2), 0, dt=1)
    with pytest.raises(InvalidValueError, match=r"LTISystem\.from_control\(plant, nmeas=\.\.\., ncon=\.\.\.\)") as info:
        (SLS(horizon=5) + H2()).solve(plant)
    assert "LTISystem.from_plant(" in str(info.value)
    # and the conversion it names works: the LQ plant of (A, B) with unit weights
    system = LTISystem.from_plant(plant.A, plant.B, Q=np.eye(2), R=np.eye(2), W=np.eye(2), dt=plant.dt)
    assert (SLS(horizon=5) + H2()).solve(system).status == "optimal"
    with pytest.raises(InvalidValueError, match=r"LTISystem\(A="):
        (SLS(horizon=5) + H2()).solve(np.eye(2))


# -- regressions of the property-based suite (test_properties.py): typed errors, nothing printed, written or warned ----
# Each docstring holds the reproduction as it was before the fix (what the call raised, warned or printed). Every
# case must now give the typed slspy.SLSpyError named in the test, with nothing printed, nothing written to the
# working directory and no warning (the harness ``attempt`` below checks all three).


_TWO = slspy.LTISystem(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]])


_BOX = [LinearConstraint(np.eye(2), lower=-1, upper=1)]


_STABLE = ([[0.5]], [[1.0]], [[1.0]], [[0.0]])


def attempt(call):
    """``call()`` in an empty temporary directory with stdout/stderr captured and every warning recorded.

    Returns the typed slspy error (``None`` on success); asserts nothing was printed, written or warned.
    """
    out, err = io.StringIO(), io.StringIO()
    old = os.getcwd()
    with tempfile.TemporaryDirectory() as tmp:
        os.chdir(tmp)
        try:
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
                    warnings.catch_warnings(record=True) as record:
                warnings.simplefilter("always")
                try:
                    call()
                    error = None
                except SLSpyError as exc:
                    error = exc
            left = os.listdir(tmp)
        finally:
            os.chdir(old)
    assert out.getvalue() == "" and err.getvalue() == "", f"printed: {out.getvalue()!r} {err.getvalue()!r}"
    assert left == [], f"left on disk: {left}"
    assert not record, [f"{w.category.__name__}: {w.message}" for w in record]
    return error


def _capfd_quiet(capfd, call):
    """Also the file descriptors: Clarabel prints from native code, past sys.stdout."""
    error = attempt(call)
    captured = capfd.readouterr()
    assert captured.out == "" and captured.err == "", captured
    return error


#: name -> (call, expected error type); the comment above each group is the reproduction before the fix
CASES = {
    # slspy.mpc.locality_masks(A, B2, d) converted A and B2 with sp.csr_array only:
    # locality_masks(nan, eye, 2) -> ValueError "scipy sparse array classes do not support instantiation from a
    # scalar"; locality_masks(None, ...) -> TypeError; a 1-D B2 -> IndexError
    "locality_masks(A=nan)": (lambda: locality_masks(np.nan, np.eye(2), 2), InvalidValueError),
    "locality_masks(A=None)": (lambda: locality_masks(None, np.eye(2), 2), InvalidValueError),
    "locality_masks(B2='x')": (lambda: locality_masks(np.eye(2), "x", 2), InvalidTypeError),
    # MPCController(nan) -> AttributeError: 'float' object has no attribute 'n_states'
    "MPCController(nan)": (lambda: MPCController(float("nan")), InvalidTypeError),
    # SLSMPC(...).solve([1e155, 0]) -> RuntimeWarning: overflow encountered in square (the cost of the prediction)
    "SLSMPC.solve(x=1e155)": (lambda: SLSMPC(_TWO, horizon=3).solve([1e155, 0.0]), InvalidValueError),
    # TerminalSet.maximal(A, B2, None, Q_sqrt=0, R_sqrt=0) -> numpy LinAlgError: Singular matrix (the LQR gain);
    # Q_sqrt=1e300 I -> RuntimeWarning: overflow encountered in matmul
    "TerminalSet.maximal(R_sqrt=0)": (lambda: TerminalSet.maximal(
        _TWO.dense("A"), _TWO.dense("B2"), None, state_constraints=_BOX, Q_sqrt=np.zeros((2, 2)),
        R_sqrt=np.zeros((1, 1))), InvalidValueError),
    "TerminalSet.maximal(Q_sqrt=1e300)": (lambda: TerminalSet.maximal(
        _TWO.dense("A"), _TWO.dense("B2"), None, state_constraints=_BOX, Q_sqrt=1e300 * np.eye(2)),
        InvalidValueError),
    # TerminalSet(F, f, A_cl, K, disturbance="x") and steps=-3 were accepted
    "TerminalSet(disturbance='x')": (lambda: TerminalSet(np.eye(2), np.ones(2), 0.5 * np.eye(2), np.zeros((1, 2)),
                                                         disturbance="x"), InvalidTypeError),
    "TerminalSet(steps=-3)": (lambda: TerminalSet(np.eye(2), np.ones(2), 0.5 * np.eye(2), np.zeros((1, 2)),
                                                  steps=-3), InvalidValueError),
    # MPCResult(u='x', ...) -> ValueError: could not convert string to float; objective_value='x' was accepted
    "MPCResult(u='x')": (lambda: MPCResult(u="x", objective_value=0.0, x_pred=np.zeros((3, 2)),
                                           u_pred=np.zeros((2, 1)), status="optimal", iterations=1, solve_time=0.0),
                         InvalidTypeError),
    "MPCResult(objective_value='x')": (lambda: MPCResult(u=np.zeros(1), objective_value="x", x_pred=np.zeros((3, 2)),
                                                         u_pred=np.zeros((2, 1)), status="optimal", iterations=1,
                                                         solve_time=0.0), InvalidTypeError),
    # SLSMPC(...).cost([[1, 2], [3]], ...) -> ValueError: inhomogeneous shape (np.size on a ragged list)
    "SLSMPC.cost(ragged)": (lambda: SLSMPC(_TWO, horizon=3).cost([[1, 2], [3]], np.zeros((2, 1))), DimensionError),
    # slspy.analysis: no argument checks. h2_norm('x', 1, 1, 1) -> ValueError; h2_norm([[nan]], ...) -> LinAlgError;
    # h2_norm(eye(2)/2, ones((3, 1)), ...) -> ValueError: incompatible shapes; h2_norm(.5, 1e300, 1e300, 0) ->
    # AttributeError: 'list' object has no attribute 'T'; hinf_norm(.5, 1e300, 1e300, 0) -> RuntimeWarning overflow;
    # hinf_norm(n_grid='x') -> TypeError; n_grid=10**13 -> MemoryError (72.8 TiB); spectral_radius('x') ->
    # ValueError; spectral_radius(zeros((2, 3))) -> LinAlgError; spectral_radius(csr eye) -> ValueError (a wrong
    # conversion; now 1.0); is_stable(A, margin='x') -> TypeError
    "h2_norm('x')": (lambda: analysis.h2_norm("x", 1, 1, 1), InvalidTypeError),
    "h2_norm(nan)": (lambda: analysis.h2_norm([[np.nan]], [[1.0]], [[1.0]], [[0.0]]), InvalidValueError),
    "h2_norm(shapes)": (lambda: analysis.h2_norm(0.5 * np.eye(2), np.ones((3, 1)), [[1.0]], [[0.0]]), DimensionError),
    "h2_norm(1e300)": (lambda: analysis.h2_norm([[0.5]], [[1e300]], [[1e300]], [[0.0]]), InvalidValueError),
    "hinf_norm(1e300)": (lambda: analysis.hinf_norm([[0.5]], [[1e300]], [[1e300]], [[0.0]]), InvalidValueError),
    "hinf_norm(n_grid='x')": (lambda: analysis.hinf_norm(*_STABLE, n_grid="x"), InvalidTypeError),
    "hinf_norm(n_grid=10**13)": (lambda: analysis.hinf_norm(*_STABLE, n_grid=10**13), ResourceLimitError),
    "spectral_radius('x')": (lambda: analysis.spectral_radius("x"), InvalidTypeError),
    "spectral_radius(2x3)": (lambda: analysis.spectral_radius(np.zeros((2, 3))), DimensionError),
    "is_stable(margin='x')": (lambda: analysis.is_stable(np.eye(2), margin="x"), InvalidTypeError),
    # check_closed_loop_stability(system='x', ...) -> AttributeError; rng='x' -> TypeError (SeedSequence);
    # horizon=10**13 -> MemoryError (146 TiB); margin='x' -> TypeError; tol=nan was accepted
    "check_closed_loop_stability(system='x')": (lambda: analysis.check_closed_loop_stability(
        "x", slspy.StaticController(np.zeros((2, 2)))), InvalidTypeError),
    "check_closed_loop_stability(rng='x')": (lambda: analysis.check_closed_loop_stability(
        chain(2), slspy.StaticController(np.zeros((2, 2))), method="simulation", rng="x"), InvalidTypeError),
    "check_closed_loop_stability(horizon=10**13)": (lambda: analysis.check_closed_loop_stability(
        chain(2), slspy.StaticController(np.zeros((2, 2))), method="simulation", horizon=10**13),
        ResourceLimitError),
    "check_closed_loop_stability(margin='x')": (lambda: analysis.check_closed_loop_stability(
        chain(2), slspy.StaticController(np.zeros((2, 2))), margin="x"), InvalidTypeError),
    "check_closed_loop_stability(tol=nan)": (lambda: analysis.check_closed_loop_stability(
        chain(2), slspy.StaticController(np.zeros((2, 2))), tol=np.nan), InvalidValueError),
    # slspy.fir: fir_h2_norm('x') / fir_hinf_norm('x') -> ValueError; complex coefficients -> ComplexWarning;
    # entries near 1e308 -> RuntimeWarning overflow (fir_h2_norm, fir_l1_norm, fir_hinf_norm, fir_product);
    # SparseFIRMap('x') -> ValueError, SparseFIRMap(array(0.)) -> TypeError; as_fir(min_taps='x') -> TypeError;
    # stack_taps('x') -> ValueError; markov_parameters(taps=10**13) -> MemoryError; markov_parameters of A = 10
    # with 400 taps -> RuntimeWarning overflow
    "fir_h2_norm('x')": (lambda: F.fir_h2_norm("x"), InvalidTypeError),
    "fir_hinf_norm(complex)": (lambda: F.fir_hinf_norm(1j * np.ones((2, 2, 2))), InvalidTypeError),
    "fir_h2_norm(1e308)": (lambda: F.fir_h2_norm(np.full((2, 2, 2), 1e308)), InvalidValueError),
    "fir_l1_norm(1e308)": (lambda: F.fir_l1_norm(np.full((2, 2, 2), 1e308)), InvalidValueError),
    "fir_hinf_norm(1e308)": (lambda: F.fir_hinf_norm(np.full((2, 2, 2), 1e308)), InvalidValueError),
    "fir_product(1e308)": (lambda: F.fir_product(np.full((2, 2, 2), 1e308), np.full((2, 2, 2), 1e308)),
                           InvalidValueError),
    "SparseFIRMap('x')": (lambda: F.SparseFIRMap("x"), InvalidTypeError),
    "SparseFIRMap(array(0.))": (lambda: F.SparseFIRMap(np.array(0.0)), InvalidTypeError),
    "as_fir(min_taps='x')": (lambda: F.as_fir(np.ones((2, 2, 2)), "G", min_taps="x"), InvalidTypeError),
    "stack_taps('x')": (lambda: F.stack_taps("x"), InvalidTypeError),
    "markov_parameters(taps=10**13)": (lambda: F.markov_parameters(*_STABLE, 10**13), ResourceLimitError),
    "markov_parameters(A=10, taps=400)": (lambda: F.markov_parameters([[10.0]], [[1.0]], [[1.0]], [[0.0]], 400),
                                          InvalidValueError),
    # persistence.read_file(path, kinds=3, ...) -> TypeError: argument of type 'int' is not iterable;
    # write_file(path, kind=3, ...) wrote a file that no loader reads
    "read_file(kinds=3)": (lambda: persistence.read_file("a.npz", kinds=3, expected="x"), InvalidTypeError),
    "write_file(kind=3)": (lambda: persistence.write_file("a.npz", kind=3, content={}), InvalidTypeError),
    # slspy.plotting: heatmap(s, ax='x') -> AttributeError: 'str' object has no attribute 'figure';
    # plot_heatmaps(result, signals=3) -> TypeError: 'int' object is not iterable;
    # heatmap([[1, 2], [3]]) -> ValueError: inhomogeneous shape
    "heatmap(ax='x')": (lambda: plotting.heatmap(np.ones((3, 2)), ax="x"), InvalidTypeError),
    "plot_heatmaps(signals=3)": (lambda: plotting.plot_heatmaps(
        slspy.Simulator(system=chain(2), horizon=3).run(), signals=3), InvalidTypeError),
    "heatmap(ragged)": (lambda: plotting.heatmap([[1, 2], [3]]), DimensionError),
    # LTISystem.dense('Q') -> KeyError: 'Q'
    "LTISystem.dense('Q')": (lambda: chain(2).dense("Q"), InvalidValueError),
    # slspy.iop.achievability_residual(G, {}) -> KeyError: 'X'; a map of the wrong shape -> ValueError (matmul)
    "iop.achievability_residual(maps={})": (lambda: slspy.iop.achievability_residual(np.ones((2, 2, 2)), {}),
                                            InvalidValueError),
    "iop.achievability_residual(X shape)": (lambda: slspy.iop.achievability_residual(
        np.ones((2, 2, 1)), {"X": np.ones((2, 3, 3)), "W": np.ones((2, 2, 1)), "Y": np.ones((2, 1, 2)),
                             "Z": np.ones((2, 1, 1))}), DimensionError),
    # SynthesisResult(controller='x', objective_value='x', ...) was accepted (a result with no controller)
    "SynthesisResult(controller='x')": (lambda: slspy.SynthesisResult(
        status="optimal", objective_value=0.0, controller="x", maps={}, build_time=0.0, solve_time=0.0, solver="x"),
        InvalidTypeError),
    "SynthesisResult(objective_value='x')": (lambda: slspy.SynthesisResult(
        status="optimal", objective_value="x", controller=slspy.StaticController([[1.0]]), maps={}, build_time=0.0,
        solve_time=0.0, solver="x"), InvalidTypeError),
    # SimulationResult(x=[[1, 2], [3]], ...) -> ValueError: inhomogeneous shape (np.iscomplexobj on a ragged list)
    "SimulationResult(x=ragged)": (lambda: SimulationResult(x=[[1, 2], [3]], y=np.zeros((3, 2)), z=np.zeros((3, 2)),
                                                            u=np.zeros((3, 2)), w=np.zeros((3, 2))), DimensionError),
    # sls.locality_patterns('x', ...) -> ValueError (sp.csr_array of a string); d=-1 was accepted (patterns returned)
    "locality_patterns(adjacency='x')": (lambda: S.locality_patterns("x", np.eye(2), horizon=3, d=1, comm_speed=1.0,
                                                                     act_delay=0.0), InvalidTypeError),
    "locality_patterns(d=-1)": (lambda: S.locality_patterns(np.eye(2), np.eye(2), horizon=3, d=-1, comm_speed=1.0,
                                                            act_delay=0.0), InvalidValueError),
}


def _step_components():
    """One of each built-in component whose step methods take vectors, with a plain numpy model of them."""
    A, B1, B2 = np.array([[0.5, 0.1], [0.0, 0.4]]), np.array([[1.0], [0.5]]), np.array([[0.0], [1.0]])
    C1, C2 = np.eye(2), np.array([[1.0, -1.0]])
    plant = slspy.LTISystem(A=A, B1=B1, B2=B2, C1=C1, C2=C2, x0=[1.0, -2.0])
    fir_plant = slspy.LTIFIRSystem(G=np.array([[[0.0]], [[1.0]], [[0.5]]]))
    gain = slspy.StaticController([[2.0]])
    dynamic = slspy.StateSpaceController(A=[[0.5]], B=[[1.0]], C=[[2.0]], D=[[0.25]])
    return plant, fir_plant, gain, dynamic, (A, B1, B2, C2)


@pytest.mark.parametrize("name", sorted(CASES))
def test_typed_error(name):
    call, expected = CASES[name]
    error = attempt(call)
    assert isinstance(error, expected), f"{name}: {error!r}"


@pytest.mark.parametrize("build", ["mpc", "sls", "iop"])
def test_verbose_solver_options_are_refused(build, capfd):
    """solver_options={"verbose": True} printed the solver's log to the terminal (Clarabel from native code):

    SLSMPC(plant, horizon=3, solver_options={"verbose": True}).solve([0.5, 0]) printed Clarabel's banner and
    iterations; (SLS(horizon=3, method="cvxpy", solver_options={"verbose": True}) + H2()).solve(chain(2)) and the
    IOP equivalent printed cvxpy's and Clarabel's logs. slspy never prints: the setting is refused when the
    algorithm is made (a false value is still accepted).
    """
    fir = slspy.LTIFIRSystem.from_lti(chain(2), taps=2, tol=1.0)
    calls = {
        "mpc": lambda options: SLSMPC(_TWO, horizon=3, solver_options=options).solve([0.5, 0.0]),
        "sls": lambda options: (S.SLS(horizon=3, method="cvxpy", solver_options=options) + S.H2()).solve(chain(2)),
        "iop": lambda options: (slspy.IOP(horizon=3, method="cvxpy", solver_options=options)
                                + slspy.iop.H2()).solve(fir),
    }
    error = _capfd_quiet(capfd, lambda: calls[build]({"verbose": True}))
    assert isinstance(error, InvalidValueError) and "verbose" in str(error)
    assert _capfd_quiet(capfd, lambda: calls[build]({"verbose": False})) is None


@pytest.mark.parametrize("check", ["system", "controller"])
def test_conformance_checks_refuse_huge_step_counts_at_once(check):
    """check_system(chain(2), n_steps=10**13) ran until the machine killed it (a list of 10**13 random inputs,
    out of memory after minutes); the same for check_controller. The step count is checked against the memory
    it needs before anything is drawn."""
    call = {"system": lambda: check_system(chain(2), n_steps=10**13),
            "controller": lambda: check_controller(slspy.StaticController(np.eye(2)), n_steps=10**13)}[check]
    start = time.perf_counter()
    error = attempt(call)
    assert isinstance(error, ResourceLimitError)
    assert time.perf_counter() - start < 5.0


def test_locality_feasibility_refuses_a_huge_horizon_at_once():
    """slspy.sls.locality_feasibility(chain(2), horizon=10**13) hung (one support pattern per tau, built in a
    Python loop before anything was checked; killed after 10 minutes). The patterns' memory is checked first."""
    start = time.perf_counter()
    error = attempt(lambda: S.locality_feasibility(chain(2), horizon=10**13))
    assert isinstance(error, ResourceLimitError)
    assert time.perf_counter() - start < 5.0


def test_to_control_takes_a_huge_integer_dt():
    """SimulationResult.to_control(dt=2**64) -> TypeError: ufunc 'isfinite' not supported for the input types (a
    Python int past int64). It is a valid (finite, positive) sample time: the time axis is t * dt."""
    history = slspy.Simulator(system=chain(2), horizon=3).run()
    error = attempt(lambda: history.to_control(dt=2**64))
    assert error is None
    np.testing.assert_array_equal(history.to_control(dt=2**64).time, [0.0, 2.0**64, 2.0**65])


def test_results_of_fixed_functions_are_still_correct():
    """The fixed functions on valid input, against independent references (not the code under test)."""
    # h2 of G(z) = 1/(z - 0.5): sum_k 0.25^k = 4/3
    assert analysis.h2_norm(*_STABLE) == pytest.approx(np.sqrt(4.0 / 3.0), rel=1e-12)
    # hinf of the same at omega = 0: 1 / (1 - 0.5) = 2 (the grid contains omega = 0)
    assert analysis.hinf_norm(*_STABLE) == pytest.approx(2.0, rel=1e-12)
    assert analysis.spectral_radius(sp.csr_array(np.diag([0.5, -0.7]))) == pytest.approx(0.7)
    np.testing.assert_allclose(F.markov_parameters([[0.5]], [[1.0]], [[2.0]], [[0.0]], 4)[:, 0, 0],
                               [0.0, 2.0, 1.0, 0.5])
    assert F.fir_h2_norm(np.array([[[3.0]], [[4.0]]])) == 5.0
    fir = F.SparseFIRMap([sp.csr_array(np.eye(2)), 0.5 * np.eye(2)])
    assert F.fir_l1_norm(fir) == pytest.approx(1.5)
    mx, mu = locality_masks(sp.csr_array(np.eye(3) + np.eye(3, k=1)), np.eye(3)[:, :1], 2)
    np.testing.assert_array_equal(mx.toarray() != 0, (np.eye(3) + np.eye(3, k=1)) != 0)
    np.testing.assert_array_equal(mu.toarray() != 0, [[True, True, False]])
    # SLSMPC on a moderate state still solves; its unconstrained cost is the finite-horizon Riccati value
    A, B = _TWO.dense("A"), _TWO.dense("B2")
    P = np.eye(2)
    for _ in range(2):
        P = np.eye(2) + A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(np.eye(1) + B.T @ P @ B, B.T @ P @ A)
    x0 = np.array([1e3, -2e2])
    assert SLSMPC(_TWO, horizon=3).solve(x0).objective_value == pytest.approx(x0 @ P @ x0, rel=1e-6)


def test_polytopic_disturbance_with_a_tiny_coefficient():
    """PolytopicDisturbance(2.8e-307, lower=-0.01, upper=51.0) -> RuntimeWarning: overflow encountered in divide
    (the emptiness check divides the bounds by the coefficient: 51 / 2.8e-307 is past the float range). That bound
    is +inf in floats, which is what the check needs; the set is valid and kept as given."""
    from slspy.mpc import PolytopicDisturbance

    error = attempt(lambda: PolytopicDisturbance(2.8054787724031196e-307, lower=-0.01, upper=51.0))
    assert error is None
    dist = PolytopicDisturbance(2.8054787724031196e-307, lower=-0.01, upper=51.0)
    np.testing.assert_array_equal(dist.dense_G(), [[2.8054787724031196e-307]])
    assert dist.lower.tolist() == [-0.01] and dist.upper.tolist() == [51.0]


def test_gaussian_noise_near_the_float_limit():
    """GaussianNoise(2, std=1.3786e308, rng=0).generate(6) -> RuntimeWarning: overflow encountered in matmul (the
    samples overflow before generate()'s finiteness check could refuse them). Now that check's typed error only;
    the covariance of std = 1e200 is inf in floats, without a warning."""
    from slspy.noise import GaussianNoise

    error = attempt(lambda: GaussianNoise(2, mean=0.0, std=1.378598982090456e308, rng=0).generate(6))
    assert isinstance(error, InvalidValueError)
    error = attempt(lambda: GaussianNoise(2, std=1e200, rng=0).covariance)
    assert error is None
    assert np.isinf(GaussianNoise(2, std=1e200, rng=0).covariance[0, 0])
    np.testing.assert_allclose(GaussianNoise(2, std=3.0, rng=0).covariance, 9.0 * np.eye(2))


@pytest.mark.parametrize("bad, error", [("x", InvalidValueError), (None, InvalidValueError),
                                        ([1.0, 2.0, 3.0], DimensionError), ([float("nan")], InvalidValueError)])
def test_step_methods_of_the_built_in_components_check_their_vectors(bad, error):
    """The hot-path methods took anything numpy would multiply: ``StaticController([[2.]]).output("x")``
    raised numpy's ``UFuncTypeError``, ``LTISystem.step([1, 2, 3], w)`` a broadcast ``ValueError``, and a
    NaN measurement gave a NaN input silently. They now check a vector that is not already a float array
    of the right length (what the Simulator passes, unchanged and unchecked) and name it."""
    plant, fir_plant, gain, dynamic, _ = _step_components()
    u, w, w0 = np.zeros(1), np.zeros(1), np.zeros(fir_plant.n_disturbances)
    calls = [
        (lambda: gain.output(bad), "y"), (lambda: gain.update(bad, u), "y"),
        (lambda: dynamic.output(bad), "y"), (lambda: dynamic.update(bad, u), "y"),
        (lambda: plant.outputs(bad, w), "u"), (lambda: plant.step(u, bad), "w"),
        (lambda: fir_plant.outputs(bad, w0), "u"), (lambda: fir_plant.step(bad, w0), "u"),
    ]
    for call, name in calls:
        raised = attempt(call)
        assert isinstance(raised, error), (name, raised)
        assert str(raised).startswith(f"{name} "), str(raised)


def test_step_methods_take_lists_and_give_the_numpy_model():
    """Lists and ints are converted, and the results equal the matrices applied by hand."""
    plant, fir_plant, gain, dynamic, (A, B1, B2, C2) = _step_components()
    assert gain.output([3]) == pytest.approx([6.0])
    dynamic.update([1], [0.0])  # xi = 0.5 * 0 + 1 * 1
    assert dynamic.output([2]) == pytest.approx([2.0 * 1.0 + 0.25 * 2.0])
    x0 = np.array([1.0, -2.0])
    y, _ = plant.outputs([1], [2])
    assert y == pytest.approx(C2 @ x0)
    plant.step([1], [2])
    assert plant.state == pytest.approx(A @ x0 + B1 @ [2.0] + B2 @ [1.0])
    fir_plant.step([1], [])
    y, _ = fir_plant.outputs([0], [])
    assert y == pytest.approx([1.0])  # G[1] u[t-1]
