"""slspy.testing over every built-in component, and broken components each check must catch."""

from __future__ import annotations

import numpy as np
import pytest

import slspy
from slspy.controllers import ControllerModel, StateSpaceController, StaticController
from slspy.exceptions import ConformanceError
from slspy.noise import (
    FixedNoise,
    GaussianNoise,
    ImpulseNoise,
    NoiseModel,
    UniformNoise,
    ZeroNoise,
    concatenate,
)
from slspy.systems import LTISystem, chain, doubly_stochastic_chain, grid_2d, power_grid, random_chain
from slspy.testing import check_controller, check_noise, check_system


def _output_feedback():
    rng = np.random.default_rng(0)
    return LTISystem(A=0.5 * np.eye(3), B1=rng.standard_normal((3, 2)), B2=rng.standard_normal((3, 1)),
                     C1=np.ones((2, 3)), D12=np.ones((2, 1)), C2=rng.standard_normal((2, 3)),
                     D21=rng.standard_normal((2, 2)), D22=rng.standard_normal((2, 1)), x0=[1.0, -1.0, 2.0])


SYSTEMS = {
    "chain": lambda: chain(),
    "chain_sparse": lambda: chain(50, sparse=True),
    "doubly_stochastic": lambda: doubly_stochastic_chain(12, actuator_density=0.5, rng=1),
    "random_chain": lambda: random_chain(8, rng=2, spectral_radius=0.9, sparse=True),
    "grid_2d": lambda: grid_2d(3, 4),
    "power_grid": lambda: power_grid(6, rng=3),
    "output_feedback": _output_feedback,
}


@pytest.mark.parametrize("name", sorted(SYSTEMS))
def test_builtin_systems_conform(name):
    check_system(SYSTEMS[name]())


def _lqg():
    s = chain()
    plant = LTISystem(A=s.A, B1=np.hstack([s.dense("B1"), np.zeros((10, 10))]), B2=s.B2, C1=s.C1, D12=s.D12,
                      C2=np.eye(10), D21=np.hstack([np.zeros((10, 10)), 0.1 * np.eye(10)]))
    return slspy.LQG().synthesize(plant)


CONTROLLERS = {
    "static": lambda: StaticController(np.arange(6.0).reshape(2, 3)),
    "state_space": lambda: StateSpaceController(A=0.5 * np.eye(2), B=np.ones((2, 3)), C=np.ones((1, 2)),
                                                D=np.ones((1, 3))),
    "lqr": lambda: slspy.LQR().synthesize(chain()),
    "lqg": _lqg,
    "static_as_state_space": lambda: StaticController(np.eye(2)).to_statespace(),
}


@pytest.mark.parametrize("name", sorted(CONTROLLERS))
def test_builtin_controllers_conform(name):
    check_controller(CONTROLLERS[name]())


NOISES = {
    "zero": lambda: ZeroNoise(3),
    "gaussian": lambda: GaussianNoise(3, rng=1),
    "gaussian_cov": lambda: GaussianNoise(covariance=[[2.0, 0.5], [0.5, 1.0]], rng=np.random.default_rng(2)),
    "uniform": lambda: UniformNoise(2, bound=0.5, rng=3),
    "fixed": lambda: FixedNoise(np.arange(20.0).reshape(10, 2)),
    "impulse": lambda: ImpulseNoise(n_w=10, index=5, magnitude=10),
    "sum": lambda: GaussianNoise(2, rng=4) + UniformNoise(2, rng=5),
    "concatenated": lambda: concatenate(ZeroNoise(1), GaussianNoise(2, rng=6)),
}


@pytest.mark.parametrize("name", sorted(NOISES))
def test_builtin_noise_conforms(name):
    check_noise(NOISES[name]())


# -- broken components ------------------------------------------------------------------


class ScalarPlant(slspy.SystemModel):
    """x+ = 0.5 x + w + u, y = x + u (D22 = 1), z = x; the base of the broken variants."""

    n_states = n_inputs = n_disturbances = n_outputs = n_regulated = 1

    def __init__(self):
        self.x = np.zeros(1)

    def reset(self):
        self.x = np.zeros(1)

    def outputs(self, u, w):
        return self.x + u, self.x.copy()

    def step(self, u, w):
        self.x = 0.5 * self.x + w + u

    @property
    def state(self):
        return self.x.copy()


class OutputsChangeState(ScalarPlant):
    def outputs(self, u, w):
        self.x = self.x + 1.0
        return super().outputs(u, w)


class ResetForgets(ScalarPlant):
    def reset(self):
        pass


class WrongYShape(ScalarPlant):
    def outputs(self, u, w):
        return np.zeros(2), self.x.copy()


class MutatesInput(ScalarPlant):
    def step(self, u, w):
        super().step(u, w)
        u *= 0.0


class FloatDimension(ScalarPlant):
    n_states = 1.0


class WrongFeedthrough(ScalarPlant):
    @property
    def input_feedthrough(self):
        return np.array([[2.0]])


class RaisesInStep(ScalarPlant):
    def step(self, u, w):
        raise RuntimeError("boom")


@pytest.mark.parametrize(
    ("cls", "check"),
    [
        (OutputsChangeState, "outputs does not change the state"),
        (ResetForgets, "reset restores the start"),
        (WrongYShape, "run"),
        (MutatesInput, "inputs are not mutated"),
        (FloatDimension, "dimensions"),
        (WrongFeedthrough, "input feedthrough"),
        (RaisesInStep, "run"),
    ],
)
def test_broken_systems_are_caught(cls, check):
    with pytest.raises(ConformanceError, match=rf"system {cls.__name__} failed check '{check}'"):
        check_system(cls())


def test_good_scalar_plant_passes_and_non_systems_fail():
    check_system(ScalarPlant())
    with pytest.raises(ConformanceError, match="system ndarray failed check 'type'"):
        check_system(np.eye(2))
    with pytest.raises(AssertionError):  # ConformanceError is an AssertionError too
        check_system(ResetForgets())


class Integrator(ControllerModel):
    """u = s + y, s+ = s + y; the base of the broken controllers."""

    n_measurements = n_controls = 1

    def __init__(self):
        self.s = np.zeros(1)

    def reset(self):
        self.s = np.zeros(1)

    def output(self, y):
        return self.s + y

    def update(self, y, u):
        self.s = self.s + y


class OutputAdvances(Integrator):
    def output(self, y):
        self.s = self.s + 1.0
        return self.s + y


class ResetKeeps(Integrator):
    def reset(self):
        pass


class WrongUSize(Integrator):
    def output(self, y):
        return np.zeros(3)


class MutatesY(Integrator):
    def output(self, y):
        u = self.s + y
        y[0] = 99.0
        return u


class LiesAboutFeedthrough(Integrator):
    @property
    def feedthrough(self):
        return np.array([[3.0]])


class NegativeDimension(Integrator):
    n_controls = -1


@pytest.mark.parametrize(
    ("cls", "check"),
    [
        (OutputAdvances, "output does not change the state"),
        (ResetKeeps, "reset restores the start"),
        (WrongUSize, "run"),
        (MutatesY, "inputs are not mutated"),
        (LiesAboutFeedthrough, "feedthrough"),
        (NegativeDimension, "dimensions"),
    ],
)
def test_broken_controllers_are_caught(cls, check):
    with pytest.raises(ConformanceError, match=rf"controller {cls.__name__} failed check '{check}'"):
        check_controller(cls())


def test_good_integrator_passes():
    check_controller(Integrator())


class Unseeded(NoiseModel):
    """Draws from a generator it never rewinds: a different realization every call."""

    n_w = 2

    def __init__(self):
        self.gen = np.random.default_rng(0)

    def _generate(self, horizon):
        return self.gen.standard_normal((horizon, self.n_w))


class WrongNoiseShape(NoiseModel):
    n_w = 2

    def _generate(self, horizon):
        return np.zeros((horizon, 3))


class NaNNoise(NoiseModel):
    n_w = 1

    def generate(self, horizon):  # bypasses the base-class validation on purpose
        return np.full((horizon, 1), np.nan)

    def _generate(self, horizon):
        return np.zeros((horizon, 1))


@pytest.mark.parametrize(
    ("cls", "check"), [(Unseeded, "determinism"), (WrongNoiseShape, "generate"), (NaNNoise, "generate")]
)
def test_broken_noise_is_caught(cls, check):
    with pytest.raises(ConformanceError, match=rf"noise {cls.__name__} failed check '{check}'"):
        check_noise(cls())


def test_fixed_noise_too_short_is_reported():
    with pytest.raises(ConformanceError, match=r"generate\(6\) raised DimensionError: FixedNoise holds 3 samples"):
        check_noise(FixedNoise(np.zeros((3, 1))))
