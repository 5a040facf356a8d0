"""LTISystem <-> python-control StateSpace, and open-loop responses against python-control."""

from __future__ import annotations

import numpy as np
import pytest

control = pytest.importorskip("control")

import slspy  # noqa: E402
from slspy.noise import FixedNoise  # noqa: E402
from slspy.systems import LTISystem, chain  # noqa: E402

NAMES = ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21", "D22")


def random_plant(seed=0):
    rng = np.random.default_rng(seed)
    n, nw, nu, nz, ny = 5, 3, 2, 4, 3
    return LTISystem(
        A=0.6 * rng.standard_normal((n, n)) / np.sqrt(n), B1=rng.standard_normal((n, nw)),
        B2=rng.standard_normal((n, nu)), C1=rng.standard_normal((nz, n)), D11=rng.standard_normal((nz, nw)),
        D12=rng.standard_normal((nz, nu)), C2=rng.standard_normal((ny, n)), D21=rng.standard_normal((ny, nw)),
        D22=rng.standard_normal((ny, nu)),
    )


def test_round_trip_output_feedback():
    plant = random_plant()
    ss = plant.to_statespace()
    assert ss.ninputs == plant.n_disturbances + plant.n_inputs
    assert ss.noutputs == plant.n_regulated + plant.n_outputs
    assert ss.isdtime(strict=True)
    back = LTISystem.from_statespace(ss, nmeas=plant.n_outputs, ncon=plant.n_inputs)
    for k in NAMES:
        np.testing.assert_array_equal(back.dense(k), plant.dense(k), err_msg=k)
    assert not back.state_feedback


def test_round_trip_state_feedback_chain():
    plant = chain()
    back = LTISystem.from_statespace(plant.to_statespace(), nmeas=10, ncon=10, state_feedback=True)
    for k in NAMES:
        np.testing.assert_array_equal(back.dense(k), plant.dense(k), err_msg=k)
    assert back.state_feedback


def test_from_statespace_partition_errors():
    ss = random_plant().to_statespace()
    with pytest.raises(slspy.DimensionError, match="ncon=9 and nmeas=1 do not fit"):
        LTISystem.from_statespace(ss, nmeas=1, ncon=9)
    with pytest.raises(slspy.InvalidValueError, match="nmeas must be a non-negative integer"):
        LTISystem.from_statespace(ss, nmeas=-1, ncon=1)
    with pytest.raises(slspy.InvalidValueError, match="discrete-time"):
        LTISystem.from_statespace(control.ss(-1.0, 1.0, 1.0, 0.0), nmeas=1, ncon=0)
    with pytest.raises(slspy.InvalidValueError, match="python-control StateSpace"):
        LTISystem.from_statespace(np.eye(2), nmeas=1, ncon=1)


def test_open_loop_response_matches_python_control():
    plant = random_plant(1)
    T = 40
    w = np.random.default_rng(2).standard_normal((T, plant.n_disturbances))
    ours = slspy.Simulator(system=plant, noise=FixedNoise(w), horizon=T).run()
    U = np.vstack([w.T, np.zeros((plant.n_inputs, T))])
    theirs = control.forced_response(plant.to_statespace(), T=np.arange(T), U=U, return_x=True)
    outputs = np.asarray(theirs.outputs)
    np.testing.assert_allclose(ours.z, outputs[: plant.n_regulated].T, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ours.y, outputs[plant.n_regulated:].T, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ours.x, np.asarray(theirs.states).T, rtol=1e-10, atol=1e-12)


def test_chain_impulse_matches_python_control():
    plant = chain()
    T = 25
    ours = slspy.Simulator(system=plant, noise=slspy.noise.ImpulseNoise(n_w=10, index=5, magnitude=10), horizon=T).run()
    theirs = control.impulse_response(plant.to_statespace(), T=np.arange(T), input=5)
    # python-control's discrete impulse is a unit pulse at t = 0 on input 5; outputs are [z; y]
    outputs = np.asarray(theirs.outputs).reshape(30, T)  # (outputs, [one input,] time)
    np.testing.assert_allclose(ours.z, 10 * outputs[:20].T, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ours.y, 10 * outputs[20:].T, rtol=1e-10, atol=1e-12)
