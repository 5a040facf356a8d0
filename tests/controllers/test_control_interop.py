"""python-control interop (issue 11, item 13): controllers as control.StateSpace, dt kept, the feedback sign.

The references are python-control's own interconnection (``control.feedback``)
and slspy's Simulator (a brute-force time-domain run), never the converted
matrices themselves.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

control = pytest.importorskip("control")

import slspy  # noqa: E402
from slspy import IOP, LQG, LQR, LTISystem, Simulator  # noqa: E402
from slspy.analysis import closed_loop  # noqa: E402
from slspy.exceptions import DimensionError, InvalidTypeError, NotSupportedError  # noqa: E402
from slspy.noise import FixedNoise  # noqa: E402
from slspy.sls import H2, SLS, Locality  # noqa: E402
from slspy.systems import LTIFIRSystem, chain  # noqa: E402


def _unstable_output_feedback_plant(dt=0.1):
    """An open-loop unstable plant (spectral radius 1.05) with LQG weights."""
    rng = np.random.default_rng(1)
    n, m, p = 4, 2, 2
    A = rng.standard_normal((n, n))
    A *= 1.05 / np.max(np.abs(np.linalg.eigvals(A)))
    return LTISystem.from_plant(A, rng.standard_normal((n, m)), rng.standard_normal((p, n)),
                                R=0.5 * np.eye(m), W=0.2 * np.eye(n), V=0.1 * np.eye(p), dt=dt)


def _p_uy(plant):
    """The plant's u -> y channel as python-control sees it."""
    d = plant.dense
    return control.ss(d("A"), d("B2"), d("C2"), d("D22"), dt=True if plant.dt is None else plant.dt)


def _designs():
    sf = chain(5)
    of = _unstable_output_feedback_plant()
    fir = LTIFIRSystem.from_lti(LTISystem(A=0.5 * np.eye(2), B2=np.eye(2), C1=np.vstack([np.eye(2), 0 * np.eye(2)]),
                                          D12=np.vstack([0 * np.eye(2), np.eye(2)]), B1=np.eye(2), C2=np.eye(2),
                                          D21=0.1 * np.eye(2), state_feedback=False), taps=30)
    return {
        "lqr": (sf, LQR().synthesize(sf)),
        "sls_state": (sf, (SLS(horizon=12) + H2()).synthesize(sf)),
        "sls_localized": (sf, (SLS(horizon=12) + H2() + Locality(d=2)).synthesize(sf)),
        "lqg": (of, LQG().synthesize(of)),
        "sls_output": (of, (SLS(horizon=30) + H2()).synthesize(of)),
        "iop": (fir.to_lti(), (IOP(horizon=10) + slspy.iop.H2()).synthesize(fir)),
    }


DESIGNS = _designs()


@pytest.mark.parametrize("name", sorted(DESIGNS))
def test_to_control_closes_the_loop_with_positive_feedback(name):
    """``control.feedback(P, K, sign=+1)`` has the spectrum of slspy's own closed loop (analysis.closed_loop).

    Reproduction (issue): ``control.feedback(P, K)`` with the default sign gives an unstable loop; slspy applies
    ``u = K y``, which python-control calls positive feedback.
    """
    plant, controller = DESIGNS[name]
    K = controller.to_control(system=plant)
    assert isinstance(K, control.StateSpace)
    assert (K.ninputs, K.noutputs) == (plant.n_outputs, plant.n_inputs)
    loop = control.feedback(_p_uy(plant), K, sign=+1)
    ours = closed_loop(plant, controller)[0]
    theirs = np.asarray(loop.A)
    assert theirs.shape == ours.shape
    # Same spectrum, compared through the similarity invariants trace(A^k) = sum_i lambda_i^k: the FIR
    # controllers' nilpotent blocks make individual eigenvalues ill-conditioned, the power sums are not.
    a, b = np.eye(len(ours)), np.eye(len(ours))
    for k in range(1, 12):
        a, b = a @ ours, b @ theirs
        assert np.trace(b) == pytest.approx(np.trace(a), rel=1e-8, abs=1e-9), k
    assert np.max(np.abs(loop.poles())) < 1


def test_default_sign_is_the_wrong_loop():
    """On the open-loop unstable plant, python-control's default sign (u = -K y) is unstable; sign=+1 is stable."""
    plant, controller = DESIGNS["lqg"]
    K = controller.to_control(system=plant)
    assert np.max(np.abs(control.feedback(_p_uy(plant), K).poles())) > 1
    assert np.max(np.abs(control.feedback(_p_uy(plant), K, sign=+1).poles())) < 1


@pytest.mark.parametrize("name", ["sls_output", "lqg", "sls_state"])
def test_python_control_impulse_response_equals_slspy_simulation(name):
    """The w -> z impulse response of the python-control loop equals slspy's Simulator run (brute force)."""
    plant, controller = DESIGNS[name]
    n_w, n_z, n_u, n_y = plant.n_disturbances, plant.n_regulated, plant.n_inputs, plant.n_outputs
    P = plant.to_control()
    Kss = controller.to_control(system=plant)
    # K_ext maps [z; y] to [w; u]: zero except y -> u, which is K
    k_ext = control.ss(Kss.A, np.hstack([np.zeros((Kss.nstates, n_z)), Kss.B]),
                       np.vstack([np.zeros((n_w, Kss.nstates)), Kss.C]),
                       np.block([[np.zeros((n_w, n_z)), np.zeros((n_w, n_y))], [np.zeros((n_u, n_z)), Kss.D]]),
                       dt=Kss.dt)
    loop = control.feedback(P, k_ext, sign=+1)
    T = 25
    for j in range(n_w):
        w = np.zeros((T, n_w))
        w[0, j] = 1.0
        ours = Simulator(system=plant, controller=controller, noise=FixedNoise(w), horizon=T).run().z
        u_in = np.zeros((n_w + n_u, T))
        u_in[j, 0] = 1.0
        theirs = control.forced_response(loop, T=np.arange(T) * (loop.dt if loop.dt is not True else 1), U=u_in)
        np.testing.assert_allclose(np.asarray(theirs.outputs)[:n_z].T, ours, atol=1e-9, rtol=1e-9)


def test_dt_is_kept_through_the_round_trip():
    """Reproduction: a plant with ``dt=0.1`` came back from ``to_statespace()`` with ``dt=True``."""
    ss = control.ss(0.5 * np.eye(2), np.hstack([np.eye(2), np.eye(2)]), np.vstack([np.eye(2), np.eye(2), np.eye(2)]),
                    np.vstack([np.zeros((2, 4)), np.hstack([np.zeros((2, 2)), np.eye(2)]), np.zeros((2, 4))]),
                    dt=0.1)
    plant = LTISystem.from_statespace(ss, nmeas=2, ncon=2)
    assert plant.dt == 0.1
    assert plant.to_statespace().dt == 0.1 and plant.to_control().dt == 0.1
    assert LTISystem.from_control(plant.to_control(), nmeas=2, ncon=2).dt == 0.1
    assert plant.with_matrices(x0=[1.0, 0.0]).dt == 0.1
    controller = (SLS(horizon=10) + H2()).synthesize(plant)
    assert controller.to_control(system=plant).dt == 0.1
    assert controller.to_control(dt=0.25).dt == 0.25
    # the controller remembers the plant it was designed for (solve() and synthesize(), SLS and classical)
    assert controller.sampling_time == 0.1 and controller.to_control().dt == 0.1
    assert (SLS(horizon=10) + H2()).solve(plant).controller.to_control().dt == 0.1
    assert slspy.LQG().synthesize(plant).to_control().dt == 0.1
    assert (SLS(horizon=5) + H2()).synthesize(chain(3)).to_control().dt is True  # unknown sampling time
    assert chain(3).to_control().dt is True  # a plant without dt
    assert LTISystem.from_control(chain(3).to_control(), nmeas=3, ncon=3, state_feedback=True).dt is None


def test_sampling_time_survives_save_and_load(tmp_path):
    """A saved controller keeps the plant's dt; a damaged sampling_time in the file is a DataFileError."""
    import json

    plant = _unstable_output_feedback_plant(dt=0.1)
    controller = slspy.LQG().synthesize(plant)
    path = controller.save(tmp_path / "k")
    back = slspy.ControllerModel.load(path)
    assert back.sampling_time == 0.1 and back.to_control().dt == 0.1
    np.testing.assert_array_equal(back.to_control().A, controller.to_control().A)
    # the same file with its sampling_time set to a negative number
    from slspy.persistence import _META_MEMBER

    with np.load(path, allow_pickle=False) as data:
        arrays = {name: data[name] for name in data.files}
    meta = json.loads(str(arrays[_META_MEMBER]))
    assert meta["content"]["$controller"]["sampling_time"] == 0.1
    meta["content"]["$controller"]["sampling_time"] = -1.0
    arrays[_META_MEMBER] = np.array(json.dumps(meta))
    broken = tmp_path / "broken.npz"
    np.savez(broken, **arrays)
    with pytest.raises(slspy.DataFileError, match="sampling_time"):
        slspy.ControllerModel.load(broken)


def test_dt_validation():
    with pytest.raises(slspy.InvalidValueError, match="dt"):
        LTISystem(A=[[0.5]], dt=-0.1)
    with pytest.raises(InvalidTypeError, match="dt"):
        LTISystem(A=[[0.5]], dt="0.1")
    with pytest.raises(InvalidTypeError, match="dt"):
        LQR().synthesize(chain(2)).to_control(dt="fast")


def test_to_control_with_another_plant_is_a_dimension_error():
    controller = LQR().synthesize(chain(5))
    with pytest.raises(DimensionError, match="5 measurements but the system has 4"):
        controller.to_control(system=chain(4))


def test_to_control_without_python_control_says_how_to_install(monkeypatch):
    """With python-control missing, a NotSupportedError tells ``pip install 'slspy[control]'``."""
    monkeypatch.setitem(sys.modules, "control", None)  # makes `import control` raise ImportError
    with pytest.raises(NotSupportedError, match=r"pip install 'slspy\[control\]'"):
        LQR().synthesize(chain(2)).to_control()
    with pytest.raises(NotSupportedError, match="pip install"):
        chain(2).to_control()


def test_static_and_statespace_controllers_convert_exactly():
    """A StateSpaceController's python-control model has the same matrices (K(z) from y to u)."""
    plant, controller = DESIGNS["lqg"]
    K = controller.to_control()
    for ours, theirs in ((controller.A, K.A), (controller.B, K.B), (controller.C, K.C), (controller.D, K.D)):
        np.testing.assert_array_equal(ours, theirs)
    static = LQR().synthesize(chain(3)).to_control()
    assert static.nstates == 0
    np.testing.assert_array_equal(static.D, LQR().synthesize(chain(3)).K)
