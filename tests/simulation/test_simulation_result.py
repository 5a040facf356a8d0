"""SimulationResult: read-only arrays, shapes, exact save/load round trip."""

from __future__ import annotations

import numpy as np
import pytest

import slspy
from slspy.noise import GaussianNoise
from slspy.simulation import SimulationResult
from slspy.systems import chain


@pytest.fixture
def result():
    system = chain()
    return slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system), noise=GaussianNoise(10, rng=1),
                           horizon=17).run()


def test_shapes_follow_the_axis_convention(result):
    assert result.horizon == 17
    assert result.x.shape == (17, 10) and result.y.shape == (17, 10) and result.u.shape == (17, 10)
    assert result.z.shape == (17, 20) and result.w.shape == (17, 10)
    np.testing.assert_array_equal(result.x[0], np.zeros(10))  # row 0 is the initial state
    assert result.cost() == pytest.approx(float(np.sum(result.z**2)), rel=0, abs=0)


def test_arrays_are_read_only_and_fields_frozen(result):
    for name in "xyzuw":
        with pytest.raises(ValueError, match="read-only"):
            getattr(result, name)[0, 0] = 1.0
    with pytest.raises(AttributeError):
        result.x = np.zeros((17, 10))


def test_construction_copies_the_input():
    x = np.zeros((3, 2))
    r = SimulationResult(x=x, y=np.zeros((3, 1)), z=np.zeros((3, 1)), u=np.zeros((3, 1)), w=np.zeros((3, 1)))
    x[0, 0] = 5.0
    assert r.x[0, 0] == 0.0


def test_save_load_round_trip_is_exact(result, tmp_path):
    tagged = SimulationResult(**{n: getattr(result, n) for n in "xyzuw"}, metadata={"case": "lqr", "seed": 1})
    tagged.save(tmp_path / "run")  # the suffix is added
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.npz"]
    back = SimulationResult.load(tmp_path / "run.npz")
    assert back == tagged
    for n in "xyzuw":
        assert getattr(back, n).tobytes() == getattr(tagged, n).tobytes()
        assert not getattr(back, n).flags.writeable
    assert back.metadata == {"case": "lqr", "seed": 1}


def test_equality(result):
    other = SimulationResult(**{n: np.array(getattr(result, n)) for n in "xyzuw"})
    assert other == result
    changed = np.array(result.u)
    changed[3, 3] += 1e-15
    assert SimulationResult(**{**{n: getattr(result, n) for n in "xyzw"}, "u": changed}) != result
    assert result.__eq__(3) is NotImplemented


def test_empty_horizon():
    r = slspy.Simulator(system=chain(), horizon=0).run()
    assert r.horizon == 0 and r.x.shape == (0, 10) and r.cost() == 0.0
