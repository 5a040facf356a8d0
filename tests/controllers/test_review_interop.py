"""Review of the python-control interop, the simulator and the CLI (issue 11, items 5, 6, 13, 14, 18).

Each test reproduces one defect found in review (the reproduction is in its
docstring) and checks the fix against an independent reference: python-control
(``forced_response``, ``lft``, ``dlqr``, ``dlqe``), a serial run, or a value
computed by hand.
"""

from __future__ import annotations

import os
import re
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest

control = pytest.importorskip("control")

import slspy  # noqa: E402
from slspy import IOP, LQG, LQR, LTISystem, Simulator, StateSpaceController  # noqa: E402
from slspy.analysis import closed_loop, hinf_norm  # noqa: E402
from slspy.cli import main  # noqa: E402
from slspy.controllers.base import ControllerModel  # noqa: E402
from slspy.exceptions import (  # noqa: E402
    DimensionError,
    DivergenceWarning,
    InvalidTypeError,
    InvalidValueError,
)
from slspy.noise import FixedNoise, GaussianNoise, ImpulseNoise  # noqa: E402
from slspy.sls import H2, SLS, HorizonWarning  # noqa: E402
from slspy.systems import LTIFIRSystem, chain  # noqa: E402

SRC = Path(slspy.__file__).parent


def _plant(dt=0.1, D=None):
    """A 2-state output-feedback plant with LQG weights, open-loop unstable (eigenvalue 1.1)."""
    A = np.array([[1.1, 0.3], [0.0, 0.8]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[1.0, 0.0]])
    return LTISystem.from_plant(A, B, C, D, Q=np.diag([2.0, 1.0]), R=[[0.5]], W=0.1 * np.eye(2), V=[[0.01]], dt=dt)


# -- docstrings ---------------------------------------------------------------------------------------------------


def test_source_files_hold_no_control_characters():
    """Reproduction: ``help(LTISystem.from_plant)`` showed ``\\lim_{T<TAB>o\\infty} <FF>rac{1}{T}`` and
    ``<BS>egin{bmatrix}``: the LaTeX had been written through a non-raw string, so ``\\t``, ``\\f`` and ``\\b``
    became a tab, a form feed and a backspace in the file, and ``\\\\`` line breaks became ``\\``.
    """
    bad = {str(p.relative_to(SRC)): sorted({hex(ord(c)) for c in re.findall(r"[\x00-\x08\x0b\x0c\x0e-\x1f]", text)})
           for p in SRC.rglob("*.py") for text in [p.read_text(encoding="utf-8")]
           if re.search(r"[\x00-\x08\x0b\x0c\x0e-\x1f]", text)}
    assert bad == {}
    doc = LTISystem.from_plant.__doc__
    assert r"\lim_{T \to \infty} \frac{1}{T}" in doc
    assert doc.count(r"\begin{bmatrix}") == 2 and r"Q^{1/2} \\ 0 \end{bmatrix}" in doc
    assert r"N(0, W) \\" in doc  # the math lines end with a LaTeX line break


# -- python-control: sampling time --------------------------------------------------------------------------------


def _designs(plant):
    sf = chain(3).with_matrices(dt=plant.dt)
    fir = LTIFIRSystem.from_lti(LTISystem.from_plant(0.5 * np.eye(2), np.eye(2), np.eye(2)), taps=30)
    iop = (IOP(horizon=6) + slspy.iop.H2()).synthesize(fir)
    iop.sampling_time = plant.dt  # LTIFIRSystem has no dt (see the review report): set it by hand
    with pytest.warns(HorizonWarning, match="times the infinite-horizon LQG optimum"):  # T = 6 is short on it
        output_feedback = (SLS(horizon=6) + H2()).synthesize(plant)
    return {
        "static (LQR)": LQR().synthesize(sf),
        "SLS state feedback": (SLS(horizon=6) + H2()).synthesize(sf),
        "SLS output feedback": output_feedback,
        "LQG": LQG().synthesize(plant),
        "IOP": iop,
    }


@pytest.mark.parametrize("name", list(_designs(_plant())))
def test_to_statespace_keeps_the_plants_sampling_time(name, tmp_path):
    """Reproduction: ``c = (SLS(horizon=6) + H2()).synthesize(plant_with_dt_0_1)``; ``c.to_control().dt`` is 0.1
    but ``c.to_statespace().to_control().dt`` was ``True`` (and ``c.to_statespace().save(...)`` lost the dt): the
    realization did not carry the controller's ``sampling_time``.
    """
    plant = _plant(dt=0.1)
    controller = _designs(plant)[name]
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


# -- python-control: independent references that hold -------------------------------------------------------------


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


# -- simulator ------------------------------------------------------------------------------------------------------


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


class _Overflowing(ControllerModel):
    """``u = 0.1 tanh(y) + 0 * s`` with an internal state ``s -> 3 s + 1`` that overflows; declares no feedthrough."""

    n_measurements = n_controls = 1

    def reset(self):
        self.s = 0.0

    def output(self, y):
        return 0.1 * np.tanh(np.asarray(y)) + 0.0 * self.s

    def update(self, y, u):
        self.s = 3.0 * self.s + 1.0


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


# -- analysis ---------------------------------------------------------------------------------------------------------


def test_hinf_norm_of_a_pole_on_the_grid_or_an_unstable_system():
    """Reproduction: ``hinf_norm(1, 1, 1, 0)`` (the integrator ``1/(z - 1)``) raised numpy's ``LinAlgError:
    Singular matrix``; ``hinf_norm(2, 1, 1, 0)`` returned 1.0 (the peak on the unit circle) for a system whose
    H-infinity norm is infinite.
    """
    one = np.eye(1)
    assert hinf_norm(one, one, one, 0 * one) == np.inf
    with pytest.raises(InvalidValueError, match="unstable"):
        hinf_norm(2 * one, one, one, 0 * one)
    # closed form for 1 / (z - a), 0 < a < 1: the peak is at omega = 0, 1 / (1 - a)
    assert hinf_norm(0.5 * one, one, one, 0 * one) == pytest.approx(2.0, rel=1e-12)
    plant = _plant()
    loop = closed_loop(plant, LQG().synthesize(plant))
    w = np.linspace(0, np.pi, 4096)
    gains = [np.linalg.norm(control.ss(*loop, dt=True)(np.exp(1j * x)), 2) for x in w]  # python-control's evaluation
    top = w[int(np.argmax(gains))]  # and on a fine grid around its maximum (a grid value is a lower bound)
    fine = np.linspace(max(top - w[1], 0.0), min(top + w[1], np.pi), 4001)
    ref = max(np.linalg.norm(control.ss(*loop, dt=True)(np.exp(1j * x)), 2) for x in fine)
    assert hinf_norm(*loop) >= max(gains)
    assert hinf_norm(*loop) == pytest.approx(ref, rel=1e-9)


# -- CLI ----------------------------------------------------------------------------------------------------------


def test_demo_with_a_refused_horizon_leaves_no_folder(tmp_path, capsys):
    """Reproduction: ``slspy demo --out new --horizon 99999999999999`` printed the ResourceLimitError and exited 1,
    but left an empty folder ``new`` behind (it was created before anything was computed).
    """
    out = tmp_path / "new"
    assert main(["demo", "--out", str(out), "--horizon", "99999999999999"]) == 1
    assert "longest horizon that fits" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("kind", ["empty", "file", "below a file"])
def test_demo_out_that_cannot_be_a_folder_is_a_clear_error(tmp_path, capsys, kind):
    """Reproduction: ``slspy demo --out ''`` said ``[Errno 2] No such file or directory: ''`` and ``slspy demo
    --out afile`` said ``[Errno 17] File exists: 'afile'``, both after the syntheses had run.
    """
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    out = {"empty": "", "file": str(afile), "below a file": str(afile / "sub")}[kind]
    assert main(["demo", "--out", out]) == 1
    err = capsys.readouterr().err
    assert err.startswith("slspy demo: error: ") and "Errno" not in err
    assert ("empty" in err) if kind == "empty" else ("is a file" in err)
    assert afile.read_text() == "keep me" and os.listdir(tmp_path) == ["afile"]


def test_version_and_help_list_what_exists(capsys):
    """Not a defect: ``--version`` prints the package version; ``--help`` names exactly the commands argparse knows."""
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"slspy {slspy.__version__}"
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    assert re.findall(r"^    (\w+)\s", text, re.M) == ["demo"]


def test_numpy_warnings_never_leak_from_a_diverging_run():
    """Not a defect: an exploding closed loop (D22 != 0, exact loop solve) warns DivergenceWarning only."""
    k = StateSpaceController(A=[[1.2]], B=[[1.0]], C=[[1.0]], D=[[0.3]])
    plant = LTISystem(A=[[1.5]], B1=[[1.0]], B2=[[1.0]], C1=[[1.0]], C2=[[1.0]], D22=[[0.5]])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run = Simulator(system=plant, controller=k, noise=ImpulseNoise(n_w=1, index=0), horizon=3000).run()
    assert [w.category for w in caught] == [DivergenceWarning]
    assert run.metadata["diverged_at"] > 0


# -- memory of the python-control conversions ---------------------------------------------------------------------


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


# -- signal names -----------------------------------------------------------------------------------------------------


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


class _NaNAtStart(_Declared):
    """Declares ``feedthrough = [[0.1]]`` but returns NaN: a broken controller."""

    def output(self, y):
        return np.array([np.nan])


def test_a_broken_controller_in_the_exact_loop_is_named_at_step_0():
    """Reproduction: with ``D22 != 0`` and a declared ``feedthrough`` (the exact loop solve), a controller returning
    NaN for a finite measurement at step 0 was reported as "LTISystem returned non-finite values at step 0 (y, z,
    u ...)": the NaN reached ``y`` through ``D22`` and the system was blamed.
    """
    with pytest.raises(InvalidValueError, match=r"_NaNAtStart\.output returned non-finite values .* at step 0"):
        Simulator(system=_d22_plant(), controller=_NaNAtStart(np.array([[0.1]])), horizon=3).run()


def test_closed_loop_of_a_large_sparse_plant_is_refused_before_densifying():
    """Reproduction: ``closed_loop(chain(20000, sparse=True), LQR().synthesize(...))`` (or
    ``check_closed_loop_stability(..., method="spectral")``) densified the plant and formed a 20000 x 20000 ``Ac``
    with no memory estimate. It now raises ResourceLimitError first; ``method="auto"`` falls back to the simulation,
    whose verdict matches the spectral one on a plant small enough for both.
    """
    import tracemalloc

    from slspy.analysis import check_closed_loop_stability, spectral_radius

    plant = chain(150, sparse=True)
    controller = LQR().synthesize(plant)
    tracemalloc.start()
    try:
        with pytest.raises(slspy.ResourceLimitError, match="dense closed loop of a 150-state plant"):
            closed_loop(plant, controller, max_bytes=1e6)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1.5 * controller.K.nbytes + 1e5  # the static gain's realization only: no dense plant, no Ac
    Ac = closed_loop(plant, controller)[0]
    K = controller.K
    assert spectral_radius(Ac) == pytest.approx(spectral_radius(plant.dense("A") + plant.dense("B2") @ K), rel=1e-12)
    report = check_closed_loop_stability(plant, controller, method="simulation", rng=0, horizon=200)
    assert report.stable == (spectral_radius(Ac) < 1)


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
