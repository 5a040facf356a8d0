"""Malformed input of every kind: exact exception type, a message that names the problem, no output."""

from __future__ import annotations

import os

import numpy as np
import pytest

import slspy
from slspy.controllers import ControllerModel, StateSpaceController, StaticController
from slspy.exceptions import ConvergenceError, DimensionError, InvalidValueError, SLSpyError
from slspy.noise import FixedNoise, GaussianNoise, ImpulseNoise, UniformNoise, ZeroNoise
from slspy.simulation import SimulationResult, Simulator
from slspy.systems import LTISystem, chain, doubly_stochastic_chain, grid_2d, power_grid, random_chain


@pytest.fixture(autouse=True)
def nothing_printed(capsys):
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


def test_review_regressions(tmp_path):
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
