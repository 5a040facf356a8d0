"""Simulation reliability: bad samples, divergence, memory, malformed user components.

Expected values come from hand computations in plain Python floats (the
overflow step of a geometric sequence, the byte count of the history), never
from the simulator itself.
"""

from __future__ import annotations

import math
import threading
import time
import warnings

import numpy as np
import pytest

import slspy
from slspy import LTISystem, Simulator, StateSpaceController, _validation
from slspy.analysis import check_closed_loop_stability
from slspy.controllers import ControllerModel, StaticController
from slspy.exceptions import (
    DimensionError,
    DivergenceError,
    DivergenceWarning,
    InvalidTypeError,
    InvalidValueError,
    ResourceLimitError,
)
from slspy.noise import FixedNoise, GaussianNoise, ImpulseNoise, NoiseModel, UniformNoise, ZeroNoise
from slspy.sls import H2, SLS
from slspy.systems import SystemModel, chain


def first_overflow_step(step, x0=1.0):
    """The first t at which the sequence x[t+1] = step(x[t]), x[0] = x0, leaves the finite floats (pure Python)."""
    x, t = x0, 0
    while math.isfinite(x):
        x, t = step(x), t + 1
    return t


def run_quietly(sim):
    """``sim.run()`` recording every warning (so a leaked numpy RuntimeWarning would show up)."""
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        result = sim.run()
    return result, record


# -- noise samples are checked at the boundary ---------------------------------------------------------------


class NaNAtStep(NoiseModel):
    """A user noise model whose sample ``w[step]`` is NaN."""

    def __init__(self, n_w, step, value=float("nan")):
        self.n_w, self.step, self.value = n_w, step, value

    def _generate(self, horizon):
        block = np.ones((horizon, self.n_w))
        block[self.step, -1] = self.value
        return block


class CountingSystem(SystemModel):
    """x[t+1] = 0.5 x[t] + w[t] + u[t], y = x, z = x; counts how often the state is advanced."""

    def __init__(self, n=1):
        self.n_states = self.n_inputs = self.n_disturbances = self.n_outputs = self.n_regulated = n
        self.state_feedback = True
        self.steps = 0
        self._x = np.zeros(n)

    def reset(self):
        self._x = np.zeros(self.n_states)
        self.steps = 0

    def outputs(self, u, w):
        return self._x.copy(), self._x.copy()

    def step(self, u, w):
        self.steps += 1
        self._x = 0.5 * self._x + w + u

    @property
    def state(self):
        return self._x.copy()


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_noise_model_returning_nan_at_step_7_is_rejected_at_step_7(value):
    """Reproduction: a NoiseModel whose samples are NaN runs silently to a NaN cost.

        Simulator(system=plant, noise=NaNAtStep(n_w=2, step=7), horizon=20).run()

    must raise InvalidValueError naming the model and step 7, before the sample enters the state.
    """
    plant = CountingSystem(2)
    sim = slspy.Simulator(system=plant, noise=NaNAtStep(2, 7, value), horizon=20)
    with pytest.raises(InvalidValueError, match=r"NaNAtStep .*step 7: w\[7\] .*entries 1"):
        sim.run()
    assert plant.steps == 0  # nothing was simulated with the bad sample


def test_noise_model_overriding_generate_is_still_checked_by_the_simulator():
    """A NoiseModel that overrides generate() itself (bypassing the base-class check) returning NaN at step 3."""

    class RawNoise(NoiseModel):
        n_w = 1

        def _generate(self, horizon):  # pragma: no cover - generate is overridden
            raise AssertionError

        def generate(self, horizon):
            block = np.zeros((horizon, 1))
            block[3] = np.nan
            return block

    with pytest.raises(InvalidValueError, match="RawNoise .*step 3"):
        slspy.Simulator(system=CountingSystem(), noise=RawNoise(), horizon=10).run()


@pytest.mark.parametrize(
    "block, error",
    [
        (lambda T: np.ones((T, 1)) * (1 + 1j), InvalidValueError),  # complex: no ComplexWarning, a typed error
        (lambda T: np.full((T, 1), "a"), InvalidValueError),
        (lambda T: np.ones((T, 1), dtype=bool), InvalidValueError),
        (lambda T: np.array([[None]] * T), InvalidValueError),
        (lambda T: [[1.0]] * (T - 1) + [[1.0, 2.0]], InvalidValueError),  # ragged
        (lambda T: np.ones((T, 2)), DimensionError),
        (lambda T: np.ones(T), DimensionError),
    ],
)
def test_malformed_noise_blocks_are_typed_errors(block, error):
    """A user NoiseModel returning complex, string, boolean, None, ragged or misshaped samples."""

    class Bad(NoiseModel):
        n_w = 1

        def _generate(self, horizon):
            return block(horizon)

    with pytest.raises(error, match="Bad"):
        slspy.Simulator(system=CountingSystem(), noise=Bad(), horizon=5).run()


def test_explicit_sample_array_is_checked_all_at_once():
    """FixedNoise(w) with a NaN anywhere fails at construction, not when the simulation reaches it."""
    w = np.zeros((50, 1))
    w[42, 0] = np.nan
    with pytest.raises(InvalidValueError, match="NaN or infinite"):
        FixedNoise(w)


def test_integer_and_fraction_samples_are_accepted_as_real_numbers():
    from fractions import Fraction

    class Ints(NoiseModel):
        n_w = 1

        def _generate(self, horizon):
            return [[Fraction(1, 2)]] * horizon if horizon % 2 else np.ones((horizon, 1), dtype=int)

    for T in (4, 5):
        result = slspy.Simulator(system=CountingSystem(), noise=Ints(), horizon=T).run()
        expected = 0.5 if T % 2 else 1.0
        # x[t+1] = 0.5 x[t] + c: x[t] = 2c (1 - 0.5^t)
        np.testing.assert_allclose(result.x[:, 0], [2 * expected * (1 - 0.5**t) for t in range(T)], rtol=1e-15)


# -- divergence ------------------------------------------------------------------------------------------------


def unstable_plant():
    return slspy.LTISystem(A=[[10.0]], B2=[[1.0]], C1=[[1.0]], x0=[1.0])


def test_open_loop_unstable_plant_warns_at_the_overflow_step():
    """Reproduction: A = 10 I with a zero controller over 400 steps ends in inf/NaN with numpy RuntimeWarnings.

        Simulator(system=LTISystem(A=10, B2=1, C1=1, x0=1), controller=StaticController([[0]]), horizon=400).run()

    |x[t]| = 10^t overflows float64 at t = 309 (10^308 < 1.8e308 < 10^309).
    """
    k = first_overflow_step(lambda v: 10.0 * v)
    assert k == math.floor(math.log10(np.finfo(float).max)) + 1 == 309
    sim = slspy.Simulator(system=unstable_plant(), controller=StaticController([[0.0]]), horizon=400)
    result, record = run_quietly(sim)
    assert [type(r.message) for r in record] == [DivergenceWarning]  # and no RuntimeWarning
    assert issubclass(DivergenceWarning, slspy.StabilityWarning)
    message = str(record[0].message)
    assert f"step {k} " in message and "x" in message
    assert record[0].filename == __file__  # points at the caller of run()
    # shape kept, rows < k simulated, rows >= k NaN, the noise realization whole
    assert result.x.shape == (400, 1) and result.w.shape == (400, 0)  # this plant has no disturbance
    expected = [1.0]
    for _ in range(k - 1):
        expected.append(10.0 * expected[-1])
    np.testing.assert_array_equal(result.x[:k, 0], expected)
    np.testing.assert_array_equal(result.z[:k, 0], expected)
    assert np.isnan(result.x[k:]).all() and np.isnan(result.u[k:]).all() and np.isnan(result.z[k:]).all()
    assert result.metadata["diverged_at"] == k and result.metadata["diverged_signals"][0] == "x"


def test_on_divergence_raise_raises_divergence_error_with_the_partial_history():
    sim = slspy.Simulator(system=unstable_plant(), horizon=400, on_divergence="raise")
    with pytest.raises(DivergenceError, match="step 309") as info:
        sim.run()
    assert isinstance(info.value, slspy.SLSpyError) and isinstance(info.value, FloatingPointError)
    assert info.value.result.metadata["diverged_at"] == 309
    assert np.isfinite(info.value.result.x[:309]).all()


def test_on_divergence_ignore_is_silent_and_gives_the_same_history():
    warned = slspy.Simulator(system=unstable_plant(), horizon=400)
    with pytest.warns(DivergenceWarning):
        reference = warned.run()
    result, record = run_quietly(slspy.Simulator(system=unstable_plant(), horizon=400, on_divergence="ignore"))
    assert record == []
    np.testing.assert_array_equal(result.x, reference.x)


@pytest.mark.parametrize("bad", ["Warn", "stop", None, True, 1])
def test_on_divergence_must_be_a_known_mode(bad):
    with pytest.raises(InvalidValueError, match="on_divergence"):
        slspy.Simulator(system=unstable_plant(), horizon=3, on_divergence=bad)


def test_unstable_closed_loop_warns_at_the_hand_computed_step():
    """x[t+1] = 2 x + u with u = +x: x[t] = 3^t, the step where 3^t overflows is computed in plain floats."""
    plant = slspy.LTISystem(A=[[2.0]], B2=[[1.0]], C1=[[1.0]], x0=[1.0])
    k = first_overflow_step(lambda v: 2.0 * v + v)
    assert k == math.floor(math.log(np.finfo(float).max) / math.log(3.0)) + 1
    result, record = run_quietly(slspy.Simulator(system=plant, controller=StaticController([[1.0]]), horizon=1000))
    assert [type(r.message) for r in record] == [DivergenceWarning]
    assert result.metadata["diverged_at"] == k


def test_diverging_controller_state_is_a_divergence_not_a_broken_controller():
    """A stable plant (y = x = 1 for ever) and an unstable controller xi[t+1] = 10 xi[t] + y, u = xi.

    u overflows while y stays finite; that is a divergence of u at the step computed in plain floats.
    """
    plant = slspy.LTISystem(A=[[1.0]], B2=[[0.0]], C1=[[1.0]], x0=[1.0])
    controller = StateSpaceController(A=[[10.0]], B=[[1.0]], C=[[1.0]], D=[[0.0]])
    k = first_overflow_step(lambda v: 10.0 * v + 1.0, x0=0.0)
    result, record = run_quietly(slspy.Simulator(system=plant, controller=controller, horizon=400))
    assert [type(r.message) for r in record] == [DivergenceWarning]
    # z = C1 x + D12 u with D12 = 0 also turns NaN (0 * inf); the plant's x and y stay finite
    assert result.metadata["diverged_at"] == k
    assert "u" in result.metadata["diverged_signals"] and not {"x", "y"} & set(result.metadata["diverged_signals"])
    assert "u[" in str(record[0].message)


def test_cost_of_an_overflowing_history_is_inf_without_warnings():
    """z[t] = 10^t for t < 200: finite, but sum z^2 overflows (10^398); the cost is inf and nothing warns."""
    result, record = run_quietly(slspy.Simulator(system=unstable_plant(), horizon=200))
    assert record == [] and np.isfinite(result.z).all()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert result.cost() == math.inf == sum(v * v for v in result.z[:, 0].tolist())


def test_stability_check_by_simulation_of_a_diverging_loop_is_quiet():
    plant = slspy.LTISystem(A=[[3.0]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        report = check_closed_loop_stability(plant, StaticController([[0.0]]), method="simulation", horizon=1000, rng=0)
    assert report.stable is False


# -- memory is estimated before anything is allocated ----------------------------------------------------------


def history_bytes(system, horizon):
    """Working arrays x, y, z, u, w plus the SimulationResult copies of them, 8 bytes a float."""
    width = system.n_states + system.n_outputs + system.n_regulated + system.n_inputs + system.n_disturbances
    return 2 * 8 * horizon * width


def test_huge_horizon_fails_immediately_with_a_typed_error():
    """Reproduction: Simulator(system=chain(), horizon=10**10) ends in MemoryError (745 GiB) after a long wait."""
    start = time.perf_counter()
    with pytest.raises(ResourceLimitError, match="longest horizon that fits") as info:
        slspy.Simulator(system=chain(), horizon=10**10)
    assert time.perf_counter() - start < 1.0
    assert isinstance(info.value, MemoryError)
    assert str(history_bytes(chain(), 10**10)) in str(info.value)


def test_memory_limit_gives_the_longest_horizon_that_fits():
    system = chain(3)
    limit = history_bytes(system, 100) + 5  # 100 steps fit, 101 do not
    with pytest.raises(ResourceLimitError, match=r"longest horizon that fits is 100 "):
        slspy.Simulator(system=system, horizon=101, memory_limit=limit)
    result = slspy.Simulator(system=system, horizon=100, memory_limit=limit).run()
    assert result.horizon == 100


def test_available_memory_is_asked_at_construction_and_again_at_run(monkeypatch):
    system = chain(2)
    sim = slspy.Simulator(system=system, horizon=50)
    monkeypatch.setattr(_validation, "available_memory", lambda: float(history_bytes(system, 10)))
    with pytest.raises(ResourceLimitError, match=r"available memory.*longest horizon that fits is 10 "):
        sim.run()
    with pytest.raises(ResourceLimitError):
        slspy.Simulator(system=system, horizon=11)
    assert slspy.Simulator(system=system, horizon=10).run().horizon == 10


@pytest.mark.parametrize("bad", [0.0, -1, "1e9", True, float("nan")])
def test_memory_limit_is_validated(bad):
    with pytest.raises(InvalidValueError, match="memory_limit"):
        slspy.Simulator(system=chain(2), horizon=5, memory_limit=bad)


@pytest.mark.parametrize("bad", [True, False, 3.5, 3.0, "10", None, -1, 1j, [3]])
def test_horizon_must_be_an_integer(bad):
    with pytest.raises(InvalidValueError, match="horizon"):
        slspy.Simulator(system=chain(2), horizon=bad)


def test_numpy_integer_horizon_is_accepted():
    assert slspy.Simulator(system=chain(2), horizon=np.int64(4)).run().horizon == 4


# -- malformed user components: shapes and types checked each step -----------------------------------------------------


class Misbehaving(CountingSystem):
    """CountingSystem that returns ``bad`` for ``signal`` from step ``at`` on."""

    def __init__(self, signal, bad, at=0):
        super().__init__(2)
        self.signal, self.bad, self.at = signal, bad, at

    def outputs(self, u, w):
        y, z = super().outputs(u, w)
        if self.steps >= self.at:
            if self.signal == "y":
                y = self.bad
            if self.signal == "z":
                z = self.bad
        return y, z

    @property
    def state(self):
        return self.bad if self.signal == "x" and self.steps >= self.at else self._x.copy()


@pytest.mark.parametrize("signal", ["x", "y", "z"])
def test_system_returning_a_signal_of_the_wrong_length_is_a_dimension_error(signal):
    """Reproduction: a custom system whose z (or state) has the wrong length gives an untyped broadcast error.

    The error names the component, the signal, the step and the expected vs got shape.
    """
    system = Misbehaving(signal, np.zeros(3), at=4)
    name = "state" if signal == "x" else signal
    with pytest.raises(DimensionError, match=rf"Misbehaving returned {name} of shape \(3,\) at step 4; "
                                             r"expected \(2,\)"):
        slspy.Simulator(system=system, controller=StaticController(np.zeros((2, 2))), horizon=10).run()


@pytest.mark.parametrize("bad", [np.zeros((2, 1)), 0.0, np.zeros(1)])
def test_broadcastable_but_wrong_shapes_are_refused(bad):
    """A (2, 1) column, a scalar or a length-1 vector would broadcast into a row of length 2; they are refused."""
    with pytest.raises(DimensionError, match="returned z"):
        slspy.Simulator(system=Misbehaving("z", bad), horizon=3).run()


@pytest.mark.parametrize("bad", [np.array(["a", "b"]), np.array([1 + 1j, 0]), None, [[1.0], [2.0, 3.0]], "xy"])
def test_system_returning_non_numeric_signals_is_an_invalid_value_error(bad):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a complex z must not become a ComplexWarning
        with pytest.raises(InvalidValueError, match=r"Misbehaving\.outputs returned z that is not a real vector"):
            slspy.Simulator(system=Misbehaving("z", bad), horizon=3).run()


def test_outputs_must_return_a_pair():
    class Single(CountingSystem):
        def outputs(self, u, w):
            return self._x.copy()

    # measure() unpacks outputs() itself; override it so only the z path sees the single array
    class SingleMeasured(Single):
        def measure(self, u, w):
            return self._x.copy()

    with pytest.raises(InvalidValueError, match="must return a pair"):
        slspy.Simulator(system=SingleMeasured(), horizon=2).run()


class WrongLengthController(ControllerModel):
    """u of length 3 instead of 1, from step 3 on."""

    def __init__(self):
        self.n_measurements = self.n_controls = 1
        self.t = 0

    def reset(self):
        self.t = 0

    def output(self, y):
        return np.zeros(3) if self.t >= 3 else np.zeros(1)

    def update(self, y, u):
        self.t += 1


def test_controller_returning_u_of_the_wrong_length_names_the_step():
    pattern = r"WrongLengthController\.output returned u of shape \(3,\); expected \(1,\) \(at step 3\)"
    with pytest.raises(DimensionError, match=pattern):
        slspy.Simulator(system=CountingSystem(), controller=WrongLengthController(), horizon=6).run()


@pytest.mark.parametrize("attribute", ["n_states", "n_inputs", "n_disturbances", "n_outputs", "n_regulated"])
def test_system_without_declared_dimensions_is_a_typed_error(attribute):
    class Undeclared(CountingSystem):
        pass

    system = Undeclared()
    delattr(system, attribute)
    with pytest.raises(InvalidValueError, match=f"does not declare {attribute}"):
        slspy.Simulator(system=system, horizon=3)


@pytest.mark.parametrize("value", [-1, 1.5, "2", None, True])
def test_declared_dimensions_must_be_counts(value):
    system = CountingSystem()
    system.n_regulated = value
    with pytest.raises(InvalidValueError, match="n_regulated"):
        slspy.Simulator(system=system, horizon=3)


def test_noise_without_n_w_is_a_typed_error():
    class NoDim(NoiseModel):
        def _generate(self, horizon):
            return np.zeros((horizon, 1))

    with pytest.raises(InvalidValueError, match="does not declare n_w"):
        slspy.Simulator(system=CountingSystem(), noise=NoDim(), horizon=3)


def test_checks_do_not_change_a_correct_simulation():
    """A random stable LTI loop against a hand-written numpy loop (the checks must not alter any value)."""
    rng = np.random.default_rng(11)
    A = 0.4 * rng.standard_normal((3, 3)) / np.sqrt(3)
    B1, B2, C1 = rng.standard_normal((3, 2)), rng.standard_normal((3, 1)), rng.standard_normal((2, 3))
    K = rng.standard_normal((1, 3)) * 0.1
    T = 40
    noise = GaussianNoise(2, rng=5)
    w = noise.generate(T)
    x, xs = np.zeros(3), []
    for t in range(T):
        xs.append(x)
        x = A @ x + B1 @ w[t] + B2 @ (K @ x)
    plant = slspy.LTISystem(A=A, B1=B1, B2=B2, C1=C1)
    result, record = run_quietly(slspy.Simulator(system=plant, controller=StaticController(K), noise=noise, horizon=T))
    assert record == []
    np.testing.assert_allclose(result.x, np.array(xs), rtol=1e-13, atol=1e-14)
    assert "diverged_at" not in result.metadata


def test_impulse_noise_paper_setup_still_runs():
    system = chain()
    result = slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system),
                             noise=ImpulseNoise(n_w=10, index=5, magnitude=10), horizon=30).run()
    assert result.w[0, 5] == 10.0 and np.isfinite(result.x).all()


# -- noise: memory and degenerate bounds -------------------------------------------------------------------------------


def test_noise_block_too_big_fails_before_generating():
    """Reproduction: ZeroNoise(2).generate(10**13) (or ZeroNoise(10**13).generate(6)) ends in an untyped MemoryError."""
    for model, horizon in ((ZeroNoise(2), 10**13), (ZeroNoise(10**13), 6), (GaussianNoise(3, rng=0), 2**50)):
        start = time.perf_counter()
        with pytest.raises(ResourceLimitError, match=rf"{type(model).__name__}\.generate"):
            model.generate(horizon)
        assert time.perf_counter() - start < 1.0


def test_noise_memory_message_gives_the_longest_horizon(monkeypatch):
    monkeypatch.setattr(_validation, "available_memory", lambda: float(2 * 8 * 3 * 50))  # block + copy, n_w = 3
    with pytest.raises(ResourceLimitError, match="longest horizon that fits is 50"):
        GaussianNoise(3, rng=0).generate(51)
    assert GaussianNoise(3, rng=0).generate(50).shape == (50, 3)


def test_uniform_noise_with_a_zero_width_bound_samples_the_bound():
    """Reproduction: UniformNoise(2, bound=-0.0).generate(3) raised numpy's untyped 'high - low < 0'."""
    np.testing.assert_array_equal(UniformNoise(2, bound=-0.0, rng=0).generate(3), np.zeros((3, 2)))
    np.testing.assert_array_equal(UniformNoise(1, low=2.5, high=2.5, rng=0).generate(4), np.full((4, 1), 2.5))


def test_uniform_noise_draws_are_numpys_uniform_draws():
    """The samples are exactly low + (high - low) * U[0, 1) of the same bit generator, as Generator.uniform gives."""
    low, high = np.array([-1.0, 0.0, 2.0]), np.array([1.0, 5.0, 2.5])
    reference = np.random.default_rng(7).uniform(low, high, size=(50, 3))
    np.testing.assert_array_equal(UniformNoise(3, low=low, high=high, rng=7).generate(50), reference)


def test_uniform_noise_whose_width_overflows_is_a_typed_error():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InvalidValueError, match="high - low overflows"):
            UniformNoise(1, low=-1e308, high=1e308, rng=0).generate(2)


def test_non_finite_values_at_the_first_step_are_a_broken_component_not_a_divergence():
    """A user system whose state is NaN from the start: nothing can have overflowed at step 0."""

    class NaNStart(CountingSystem):
        def reset(self):
            super().reset()
            self._x = np.full(self.n_states, np.nan)

    for mode in ("warn", "raise", "ignore"):
        with pytest.raises(InvalidValueError, match="NaNStart returned non-finite values at step 0"):
            slspy.Simulator(system=NaNStart(), horizon=5, on_divergence=mode).run()


# -- shared components in threads, malformed feed-throughs, overflowing and broken controllers -------------------------


class _Declared(ControllerModel):
    """A static controller ``u = 0.1 y`` that declares ``feedthrough`` as given."""

    n_measurements = n_controls = 1

    def __init__(self, declared):
        self.declared = declared

    def reset(self):
        pass

    def output(self, y):
        return 0.1 * np.asarray(y)

    def update(self, y, u):
        pass

    @property
    def feedthrough(self):
        return self.declared


class _DeclaredSystem(LTISystem):
    """An LTISystem whose ``input_feedthrough`` is replaced by ``declared``."""

    declared = None

    @property
    def input_feedthrough(self):
        return self.declared


def _d22_plant():
    return LTISystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]], C2=[[1.0]], D22=[[0.5]])


class _Overflowing(ControllerModel):
    """``u = 0.1 tanh(y) + 0 * s`` with an internal state ``s -> 3 s + 1`` that overflows; declares no feedthrough."""

    n_measurements = n_controls = 1

    def reset(self):
        self.s = 0.0

    def output(self, y):
        return 0.1 * np.tanh(np.asarray(y)) + 0.0 * self.s

    def update(self, y, u):
        self.s = 3.0 * self.s + 1.0


class _NaNAtStart(_Declared):
    """Declares ``feedthrough = [[0.1]]`` but returns NaN: a broken controller."""

    def output(self, y):
        return np.array([np.nan])


def test_shared_components_in_threads_give_the_serial_histories():
    """Reproduction: six threads each run ``Simulator(system=plant, controller=c, noise=FixedNoise(w_i))`` with the
    same ``plant`` and ``c``: the histories differed from the serial ones by O(1) (each run reset and stepped the
    state the others were using). Runs sharing a component now take turns.
    """
    plant = chain(6)
    controller = (SLS(horizon=10) + H2()).synthesize(plant)
    rng = np.random.default_rng(0)
    blocks = [rng.standard_normal((300, plant.n_disturbances)) for _ in range(6)]

    def run(w):
        return Simulator(system=plant, controller=controller, noise=FixedNoise(w), horizon=300).run()

    serial = [run(w).x for w in blocks]
    out = [None] * len(blocks)

    def job(i):
        out[i] = run(blocks[i]).x

    threads = [threading.Thread(target=job, args=(i,)) for i in range(len(blocks))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for got, want in zip(out, serial):
        np.testing.assert_array_equal(got, want)
    from slspy.simulation import simulator

    assert simulator._COMPONENT_LOCKS == {}  # nothing kept once the runs are over


@pytest.mark.parametrize(
    ("declared", "error", "match"),
    [
        (np.zeros((2, 2)), DimensionError, r"_Declared\.feedthrough has shape \(2, 2\); expected \(1, 1\)"),
        (np.array([[np.nan]]), InvalidValueError, r"_Declared\.feedthrough has NaN"),
        ("abc", InvalidTypeError, r"_Declared\.feedthrough is not a real matrix"),
    ],
)
def test_a_malformed_controller_feedthrough_is_a_typed_error_naming_it(declared, error, match):
    """Reproduction: a custom controller whose ``feedthrough`` is (2, 2) for a 1 x 1 loop raised numpy's
    ``ValueError: matmul: Input operand 1 has a mismatch``; a string raised ``UFuncTypeError``; a NaN ``K0`` was
    reported as "LTISystem returned non-finite values at step 0" (the wrong component).
    """
    with pytest.raises(error, match=match):
        Simulator(system=_d22_plant(), controller=_Declared(declared), horizon=3).run()
    from slspy.simulation import simulator

    assert simulator._COMPONENT_LOCKS == {}  # a failed run releases its components


def test_a_malformed_system_input_feedthrough_is_a_typed_error_naming_it():
    """Reproduction: a system whose ``input_feedthrough`` is (3, 3) for one output and one input raised numpy's
    ``ValueError: matmul: ... mismatch`` from inside the loop solver.
    """
    system = _DeclaredSystem(A=[[0.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]], C2=[[1.0]], D22=[[0.5]])
    system.declared = np.full((3, 3), 0.5)
    with pytest.raises(DimensionError, match=r"_DeclaredSystem\.input_feedthrough has shape \(3, 3\)"):
        Simulator(system=system, controller=_Declared(np.array([[0.1]])), horizon=3).run()
    # a correct declaration still gives the exact loop: u = 0.1 (x + 0.5 u), so u = 0.1 x / 0.95
    system.declared = np.array([[0.5]])
    run = Simulator(system=system, controller=_Declared(np.array([[0.1]])), noise=FixedNoise(np.ones((4, 1))),
                    horizon=4).run()
    np.testing.assert_allclose(run.u[:, 0], 0.1 * run.x[:, 0] / 0.95, rtol=1e-15, atol=0)


def test_a_controller_whose_state_overflows_in_the_iterated_loop_is_a_divergence():
    """Reproduction: with ``D22 != 0`` and a controller without ``feedthrough`` (the fixed-point loop), a
    controller whose own state overflowed gave ``ConvergenceError: the algebraic loop ... did not converge`` instead
    of the documented ``DivergenceWarning`` at the step where ``u`` became NaN.
    """
    s, k = 0.0, 0
    with np.errstate(over="ignore"):
        while np.isfinite(s):  # the hand-computed step: s after k updates is (3^k - 1) / 2 in float64
            s, k = 3.0 * s + 1.0, k + 1
    with pytest.warns(DivergenceWarning, match=rf"diverged at step {k} of 1000") as record:
        run = Simulator(system=_d22_plant(), controller=_Overflowing(), noise=ImpulseNoise(n_w=1, index=0),
                        horizon=1000).run()
    assert run.metadata["diverged_at"] == k and "u" in run.metadata["diverged_signals"]
    assert np.isfinite(run.u[:k]).all() and np.isnan(run.u[k:]).all()
    assert record[0].filename == __file__  # the warning points at the caller of run()


def test_numpy_warnings_never_leak_from_a_diverging_run():
    """Not a defect: an exploding closed loop (D22 != 0, exact loop solve) warns DivergenceWarning only."""
    k = StateSpaceController(A=[[1.2]], B=[[1.0]], C=[[1.0]], D=[[0.3]])
    plant = LTISystem(A=[[1.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]], C2=[[1.0]], D22=[[0.5]])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run = Simulator(system=plant, controller=k, noise=ImpulseNoise(n_w=1, index=0), horizon=3000).run()
    assert [w.category for w in caught] == [DivergenceWarning]
    assert run.metadata["diverged_at"] > 0


def test_a_broken_controller_in_the_exact_loop_is_named_at_step_0():
    """Reproduction: with ``D22 != 0`` and a declared ``feedthrough`` (the exact loop solve), a controller returning
    NaN for a finite measurement at step 0 was reported as "LTISystem returned non-finite values at step 0 (y, z,
    u ...)": the NaN reached ``y`` through ``D22`` and the system was blamed.
    """
    with pytest.raises(InvalidValueError, match=r"_NaNAtStart\.output returned non-finite values .* at step 0"):
        Simulator(system=_d22_plant(), controller=_NaNAtStart(np.array([[0.1]])), horizon=3).run()
