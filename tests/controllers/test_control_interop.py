"""python-control interop: controllers and models as control.StateSpace, dt kept, the feedback sign, signal names.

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
from slspy import IOP, LQG, LQR, LTISystem, Simulator, StateSpaceController  # noqa: E402
from slspy.analysis import closed_loop  # noqa: E402
from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError, NotSupportedError  # noqa: E402
from slspy.noise import FixedNoise, GaussianNoise  # noqa: E402
from slspy.sls import H2, SLS, HorizonWarning, Locality  # noqa: E402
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

    Reproduction: ``control.feedback(P, K)`` with the default sign gives an unstable loop; slspy applies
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


# -- sampling times, LQG against dlqr and dlqe, memory limits, signal names --------------------------------------------


def _plant(dt=0.1, D=None):
    """A 2-state output-feedback plant with LQG weights, open-loop unstable (eigenvalue 1.1)."""
    A = np.array([[1.1, 0.3], [0.0, 0.8]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    return LTISystem.from_plant(A, B, C, D, Q=np.diag([2.0, 1.0]), R=[[0.5]], W=0.1 * np.eye(2), V=[[0.01]], dt=dt)


def _designs_with_dt(plant):
    sf = chain(3).with_matrices(dt=plant.dt)
    fir = LTIFIRSystem.from_lti(LTISystem.from_plant(0.5 * np.eye(2), np.eye(2), np.eye(2)), taps=30)
    iop = (IOP(horizon=6) + slspy.iop.H2()).synthesize(fir)
    iop.sampling_time = plant.dt  # LTIFIRSystem has no dt: set it by hand
    with pytest.warns(HorizonWarning, match="times the infinite-horizon LQG optimum"):  # T = 6 is short on it
        output_feedback = (SLS(horizon=6) + H2()).synthesize(plant)
    return {
        "static (LQR)": LQR().synthesize(sf),
        "SLS state feedback": (SLS(horizon=6) + H2()).synthesize(sf),
        "SLS output feedback": output_feedback,
        "LQG": LQG().synthesize(plant),
        "IOP": iop,
    }


@pytest.mark.parametrize("name", list(_designs_with_dt(_plant())))
def test_to_statespace_keeps_the_plants_sampling_time(name, tmp_path):
    """Reproduction: ``c = (SLS(horizon=6) + H2()).synthesize(plant_with_dt_0_1)``; ``c.to_control().dt`` is 0.1
    but ``c.to_statespace().to_control().dt`` was ``True`` (and ``c.to_statespace().save(...)`` lost the dt): the
    realization did not carry the controller's ``sampling_time``.
    """
    plant = _plant(dt=0.1)
    controller = _designs_with_dt(plant)[name]
    assert controller.sampling_time == plant.dt
    realization = controller.to_statespace()
    assert realization.sampling_time == plant.dt
    assert realization.to_control().dt == plant.dt == controller.to_control().dt
    back = StateSpaceController.load(realization.save(tmp_path / "k"))
    assert back.to_control().dt == plant.dt


def test_history_to_control_follows_the_docs_for_a_plant_with_dt():
    """Reproduction (docs/files.md, literally, with a plant of ``dt=0.1``)::

        history = Simulator(system=system, controller=LQG().synthesize(system), noise=..., horizon=30).run()
        resp = history.to_control()
        ref = control.forced_response(system.to_statespace(), resp.time, resp.inputs)

    ``resp.time`` was ``0, 1, 2, ...`` (the Simulator kept no ``dt``) while the plant's python-control model has
    ``dt = 0.1``; python-control then returned states off by 1e12 instead of raising. The history now records the
    plant's ``dt`` in ``metadata``.
    """
    system = _plant(dt=0.1)
    noise = GaussianNoise(n_w=system.n_disturbances, rng=0)
    history = Simulator(system=system, controller=LQG().synthesize(system), noise=noise, horizon=30).run()
    assert history.metadata["dt"] == 0.1
    resp = history.to_control()
    np.testing.assert_allclose(resp.time, 0.1 * np.arange(30), rtol=0, atol=1e-15)
    ref = control.forced_response(system.to_statespace(), resp.time, resp.inputs)
    scale = np.abs(resp.states).max()
    np.testing.assert_allclose(ref.states, resp.states, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(ref.outputs, resp.outputs, rtol=0, atol=1e-12 * scale)
    # without a dt: integer steps, and python-control's dt=True model accepts them
    plain = _plant(dt=None)
    history = Simulator(system=plain, controller=LQG().synthesize(plain), noise=noise, horizon=30).run()
    assert "dt" not in history.metadata
    resp = history.to_control()
    ref = control.forced_response(plain.to_statespace(), resp.time, resp.inputs)
    np.testing.assert_allclose(ref.states, resp.states, rtol=0, atol=1e-12 * np.abs(resp.states).max())


def test_lqg_closed_loop_has_the_dlqr_and_dlqe_poles_and_lft_matches_the_simulation():
    """Not a defect, a cross-check: the LQG loop's poles are python-control's ``dlqr`` poles and ``dlqe`` poles
    (separation principle), for ``D22 = 0`` and ``D22 != 0``; the loop ``P.lft(K)`` (Skogestad's lower LFT,
    ``u = K y``) reproduces slspy's simulated ``z`` for every unit impulse.
    """
    A, B, C = np.array([[1.1, 0.3], [0.0, 0.8]]), np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]])
    _, _, reg_poles = control.dlqr(A, B, np.diag([2.0, 1.0]), [[0.5]])
    _, _, est_poles = control.dlqe(A, np.eye(2), C, 0.1 * np.eye(2), [[0.01]])
    expected = np.sort_complex(np.concatenate([reg_poles, est_poles]))
    T = 20
    for D in (None, [[0.7]]):
        plant = _plant(dt=0.1, D=D)
        K = LQG().synthesize(plant)
        Kc = K.to_control(system=plant)
        P_uy = control.ss(plant.A, plant.B2, plant.C2, plant.D22, dt=plant.dt)
        np.testing.assert_allclose(np.sort_complex(control.feedback(P_uy, Kc, sign=+1).poles()), expected, atol=1e-9)
        loop = plant.to_control().lft(Kc, ny=plant.n_outputs, nu=plant.n_inputs)
        for j in range(plant.n_disturbances):
            w = np.zeros((T, plant.n_disturbances))
            w[0, j] = 1.0
            sim = Simulator(system=plant, controller=K, noise=FixedNoise(w), horizon=T).run()
            ref = control.forced_response(loop, 0.1 * np.arange(T), w.T)
            np.testing.assert_allclose(ref.outputs, sim.z.T, rtol=0, atol=1e-12)


def test_plant_to_control_refuses_a_dense_copy_that_does_not_fit():
    """Reproduction: ``chain(20000, sparse=True).to_control()`` densified A, [B1 B2], [C1; C2] (about 70 GiB) with
    no estimate: a MemoryError or the OOM killer, where a controller's ``to_control`` raises ResourceLimitError.
    """
    import tracemalloc

    plant = chain(3000, sparse=True)
    tracemalloc.start()
    try:
        with pytest.raises(slspy.ResourceLimitError, match="dense python-control StateSpace of this plant"):
            plant.to_control(max_bytes=1e6)
        with pytest.raises(slspy.ResourceLimitError):
            plant.to_statespace(max_bytes=1e6)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 5e6  # refused before the 3000 x 9000 blocks were formed
    small = chain(4, sparse=True)
    ss = small.to_control()
    rows, cols = ss.nstates + ss.noutputs, ss.nstates + ss.ninputs
    assert sum(np.asarray(m).nbytes for m in (ss.A, ss.B, ss.C, ss.D)) <= 16 * rows * cols  # the estimate bounds it
    ref = chain(4).to_control()
    for name in "ABCD":
        np.testing.assert_array_equal(getattr(ss, name), getattr(ref, name))


def test_statespace_controller_honours_max_bytes_with_a_system():
    """Reproduction: ``StateSpaceController(A=eye(300), ...).to_control(system=plant, max_bytes=1000)`` returned the
    300-state StateSpace (``max_bytes`` was dropped when ``system`` was given); without ``system`` it raised.
    """
    k = StateSpaceController(A=0.5 * np.eye(300), B=np.ones((300, 1)), C=np.ones((1, 300)), D=[[0.0]])
    plant = LTISystem(A=[[0.5]], B2=[[1.0]], C1=[[1.0]], C2=[[1.0]], dt=0.1)
    for kwargs in ({}, {"system": plant}):
        with pytest.raises(slspy.ResourceLimitError, match="300 states"):
            k.to_control(max_bytes=1000, **kwargs)
    assert k.to_control(system=plant, max_bytes=1e7).dt == 0.1


def test_python_control_models_name_the_signals_as_slspy_does():
    """Reproduction: ``plant.to_control().input_labels`` was ``['u[0]', 'u[1]', 'u[2]', 'u[3]']`` for inputs
    ``[w0, w1, w2, u0]`` (python-control's defaults), so the disturbances were called ``u`` while
    ``history.to_control()`` calls them ``w[i]`` and the control ``u[0]``; and the controller's input was ``u[0]``
    (it reads ``y``). Now the plant has ``w, u -> z, y``, the controller ``y -> u``, and
    ``control.interconnect`` joins them by name into the loop ``P.lft(K)`` (u = K y) gives.
    """
    plant = _plant(dt=0.1)
    P = plant.to_control()
    assert P.input_labels == ["w[0]", "w[1]", "w[2]", "u[0]"]
    assert P.output_labels == ["z[0]", "z[1]", "z[2]", "y[0]"] and P.state_labels == ["x[0]", "x[1]"]
    controller = LQG().synthesize(plant)
    K = controller.to_control(system=plant)
    assert K.input_labels == ["y[0]"] and K.output_labels == ["u[0]"]
    history = Simulator(system=plant, controller=controller, noise=GaussianNoise(n_w=3, rng=1), horizon=5).run()
    resp = history.to_control()
    assert resp.input_labels == P.input_labels and resp.output_labels == P.output_labels
    w, z = P.input_labels[:3], P.output_labels[:3]
    by_name = control.interconnect([P, K], inplist=w, outlist=z)
    ref = P.lft(K, ny=1, nu=1)
    t = 0.1 * np.arange(25)
    np.testing.assert_allclose(control.impulse_response(by_name, t).outputs, control.impulse_response(ref, t).outputs,
                               rtol=0, atol=1e-12)


@pytest.mark.parametrize("flag", ["abc", "False", 1, None])
def test_sls_controller_sparse_flag_must_be_a_boolean(flag):
    """``SLSStateFeedbackController(phi_x=..., phi_u=..., sparse="abc")`` built a sparse controller
    (``bool("abc")``); ``sparse="False"`` did too. The flag must be ``True`` or ``False``, like every other flag.

    Reference: with ``sparse=True`` and ``sparse=False`` the controller's outputs on a random state sequence equal
    the class docstring's recursion run by hand, ``d[t] = x[t] - sum_{tau>=2} phi_x[tau] d[t+1-tau]``,
    ``u[t] = sum_{tau>=1} phi_u[tau] d[t+1-tau]``.
    """
    from slspy.controllers.sls import SLSStateFeedbackController

    rng = np.random.default_rng(3)
    taps, n, m = 4, 3, 2
    phi_x = rng.standard_normal((taps, n, n))
    phi_x[0] = 0.0
    phi_x[1] = np.eye(n)
    phi_u = rng.standard_normal((taps, m, n))
    phi_u[0] = 0.0
    with pytest.raises(InvalidTypeError, match="sparse must be True or False"):
        SLSStateFeedbackController(phi_x=phi_x, phi_u=phi_u, sparse=flag)
    xs = rng.standard_normal((7, n))
    d: list[np.ndarray] = []
    want = []
    def past(t: int, tau: int) -> np.ndarray:
        return d[t + 1 - tau] if t + 1 - tau >= 0 else np.zeros(n)

    for t, x in enumerate(xs):
        d.append(x - sum((phi_x[tau] @ past(t, tau) for tau in range(2, taps)), np.zeros(n)))
        want.append(sum((phi_u[tau] @ past(t, tau) for tau in range(1, taps)), np.zeros(m)))
    for sparse in (True, False):
        c = SLSStateFeedbackController(phi_x=phi_x, phi_u=phi_u, sparse=sparse)
        assert c.sparse is sparse
        c.reset()
        got = []
        for x in xs:
            u = c.output(x)
            c.update(x, u)
            got.append(u)
        np.testing.assert_allclose(np.array(got), np.array(want), rtol=1e-12, atol=1e-12)


def test_fir_models_and_iop_designs_keep_the_plants_sampling_time():
    """``LTIFIRSystem`` had no ``dt``: ``LTIFIRSystem.from_lti(plant_with_dt_0_2, taps=40)`` and its ``to_lti()``
    lost it, so ``(IOP(horizon=10) + H2()).synthesize(fir).sampling_time`` was ``None`` and python-control
    models of IOP controllers came back with ``dt=True``.

    Reference: the user's ``dt``; and python-control's response of ``fir.to_lti()`` to a unit pulse (at
    ``t = k dt``) equals the FIR coefficients ``C A^{k-1} B`` computed by hand from the plant.
    """
    control = pytest.importorskip("control")
    import slspy.iop

    A = np.array([[0.5, 0.1], [0.0, 0.4]])
    plant = LTISystem.from_plant(A, np.eye(2), np.eye(2), dt=0.2)
    fir = LTIFIRSystem.from_lti(plant, taps=40)
    assert fir.dt == 0.2 and fir.to_lti().dt == 0.2
    controller = (IOP(horizon=10) + slspy.iop.H2()).synthesize(fir)
    assert controller.sampling_time == 0.2 and controller.to_control().dt == 0.2
    ss = fir.to_lti().to_control()
    pulse = np.zeros((plant.n_disturbances + plant.n_inputs, 6))
    pulse[plant.n_disturbances, 0] = 1.0  # a unit pulse on the first control input at t = 0
    resp = control.forced_response(ss, T=0.2 * np.arange(6), U=pulse)
    d = plant.dense
    for k in range(1, 6):  # y = C2 x, input u enters through B2: G[k] = C2 A^{k-1} B2
        want = d("C2") @ np.linalg.matrix_power(d("A"), k - 1) @ d("B2")[:, 0]
        np.testing.assert_allclose(resp.outputs[plant.n_regulated:, k], want, atol=1e-12)
    with pytest.raises(InvalidValueError, match="dt must be finite and > 0"):
        LTIFIRSystem(G=np.ones((2, 1, 1)), dt=-1.0)
    assert LTIFIRSystem(G=np.ones((2, 1, 1)), dt=True).dt is None
