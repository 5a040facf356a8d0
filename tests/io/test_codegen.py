"""C code generation (``slspy.codegen.to_c``): the compiled C step equals the Python controller's step.

Every generated pair is compiled with the system C compiler (``cc -O2 -std=c99 -shared -fPIC``, warnings
as errors), loaded with ctypes and driven with the same measurements as the Python controller, which is
driven as ``slspy.Simulator`` drives it (``u = output(y)``, then ``update(y, u)``). The measurements come
from a closed-loop simulation of the plant the controller was designed for (bounded signals), so they
excite the whole recursion.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

import slspy
import slspy.iop
from slspy.codegen import to_c
from slspy.controllers import ControllerModel, StateSpaceController, StaticController
from slspy.controllers.iop import IOPController
from slspy.controllers.sls import SLSOutputFeedbackController
from slspy.exceptions import InvalidTypeError, InvalidValueError, NotSupportedError, OutputPathError
from slspy.fir import SparseFIRMap
from slspy.noise import GaussianNoise
from slspy.sls import H2, SLS, Locality

CC = shutil.which("cc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler: `cc` is not on the PATH")
STEPS = 1000
_ARRAY = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")


def compile_controller(controller, directory, name="ctrl"):
    """Generate, compile and load ``controller``; returns the ctypes library."""
    h_path, c_path = to_c(controller, name=name, directory=directory)
    assert {os.path.basename(h_path), os.path.basename(c_path)} == {f"{name}.h", f"{name}.c"}
    library = os.path.join(directory, f"lib{name}.so")
    run = subprocess.run([CC, "-O2", "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC",
                          "-o", library, c_path], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    lib = ctypes.CDLL(library)
    for suffix in ("step", "output"):
        getattr(lib, f"{name}_{suffix}").argtypes = [_ARRAY, _ARRAY]
    getattr(lib, f"{name}_update").argtypes = [_ARRAY, _ARRAY]
    for suffix in ("step", "output", "update", "reset"):
        getattr(lib, f"{name}_{suffix}").restype = None
    return lib


def closed_loop_measurements(system, controller, steps=STEPS, seed=0):
    """``y[t]`` of a simulation of the loop with Gaussian noise (also runs the Python controller once)."""
    noise = GaussianNoise(system.n_disturbances, rng=seed)
    run = slspy.Simulator(system=system, controller=controller, noise=noise, horizon=steps).run()
    assert np.all(np.isfinite(run.y))
    return np.ascontiguousarray(run.y)


def assert_c_equals_python(controller, lib, ys, name="ctrl", *, rtol=1e-12):
    """Drive both with ``ys``; the largest deviation of u over all steps, relative to the largest |u|."""
    step = getattr(lib, f"{name}_step")
    assert getattr(lib, f"{name}_n_y")() == controller.n_measurements == ys.shape[1]
    assert getattr(lib, f"{name}_n_u")() == controller.n_controls
    controller.reset()
    getattr(lib, f"{name}_reset")()
    u_py = np.empty((ys.shape[0], controller.n_controls))
    u_c = np.empty_like(u_py)
    out = np.zeros(controller.n_controls)
    for t, y in enumerate(ys):
        u_py[t] = controller.output(y)  # as Simulator: output, then update with the settled y and u
        controller.update(y, u_py[t])
        step(y, out)
        u_c[t] = out
    scale = np.max(np.abs(u_py))
    assert scale > 0
    error = np.max(np.abs(u_c - u_py)) / scale
    assert error < rtol, f"relative error {error:.3g}"
    return error


def output_feedback_plant(base, *, sigma=0.5, D22=None, sparse=False):
    """``base``'s A, B2 with B1 = [I 0], y = x + sigma v, diagonal weights (the paper's LQG setup)."""
    n, m = base.n_states, base.n_inputs
    mats = dict(
        A=sp.csr_array(base.A), B2=sp.csr_array(base.B2),
        B1=sp.hstack([sp.eye_array(n), sp.csr_array((n, n))]).tocsr(),
        D21=sp.hstack([sp.csr_array((n, n)), sigma * sp.eye_array(n)]).tocsr(),
        C1=sp.vstack([sp.eye_array(n), sp.csr_array((m, n))]).tocsr(),
        D12=sp.vstack([sp.csr_array((n, m)), sp.eye_array(m)]).tocsr(), C2=sp.eye_array(n).tocsr(),
    )
    if not sparse:
        mats = {k: v.toarray() for k, v in mats.items()}
    return slspy.LTISystem(state_feedback=False, D22=D22, **mats)


# -- every controller kind: 1000 steps, C against Python ----------------------------------------------------


@needs_cc
@pytest.mark.parametrize("n", [8, 10])  # rows a multiple of the four-row blocks of the dense product, and not
def test_sls_state_feedback_centralized(tmp_path, n):
    system = slspy.systems.chain(n)
    controller = (SLS(horizon=15) + H2()).synthesize(system)
    assert not controller.sparse
    lib = compile_controller(controller, tmp_path)
    assert_c_equals_python(controller, lib, closed_loop_measurements(system, controller))


@needs_cc
@pytest.mark.parametrize("n", [30, 1200])  # dense arrays with zeros (emitted as CSR), and a SparseFIRMap design
def test_sls_state_feedback_localized(tmp_path, n):
    system = slspy.systems.chain(n, sparse=n > 300)
    controller = (SLS(horizon=10) + H2() + Locality(d=3, comm_speed=2, act_delay=1)).synthesize(system)
    assert controller.sparse == (n > 300)
    lib = compile_controller(controller, tmp_path)
    source = (tmp_path / "ctrl.c").read_text()
    assert "CSR" in source and "ctrl_dense_mv" not in source  # the localized maps are stored sparse in C
    assert_c_equals_python(controller, lib, closed_loop_measurements(system, controller))


@needs_cc
@pytest.mark.parametrize("storage", ["dense", "sparse"])
def test_sls_output_feedback_with_d22(tmp_path, storage):
    n = 6
    D22 = 0.3 * np.random.default_rng(3).standard_normal((n, n))
    system = output_feedback_plant(slspy.systems.chain(n), D22=D22)
    controller = (SLS(horizon=12) + H2()).synthesize(system)
    np.testing.assert_array_equal(controller.D22, D22)
    assert np.any(controller.phi_uy[0])  # the loop through D22 (the Mi factor) is exercised
    if storage == "sparse":  # the same design stored as SparseFIRMaps: the sparse path, with its Mi
        maps = {k: SparseFIRMap(list(getattr(controller, k))) for k in ("phi_xx", "phi_ux", "phi_xy", "phi_uy")}
        controller = SLSOutputFeedbackController(**maps, D22=D22)
        assert controller.sparse
    lib = compile_controller(controller, tmp_path)
    assert "ctrl_Mi" in (tmp_path / "ctrl.c").read_text()
    assert_c_equals_python(controller, lib, closed_loop_measurements(system, controller))


@needs_cc
def test_iop_controller(tmp_path):
    plant = slspy.systems.LTIFIRSystem.from_lti(slspy.systems.chain(4), taps=40)  # the paper's IOP setup
    controller = (slspy.IOP(horizon=10) + slspy.iop.H2()).synthesize(plant)
    assert controller.X.shape[0] != controller.Y.shape[0]  # X and Y of different lengths: zero-padded
    lib = compile_controller(controller, tmp_path)
    assert_c_equals_python(controller, lib, closed_loop_measurements(plant, controller))


@needs_cc
def test_iop_controller_with_a_general_leading_coefficient(tmp_path):
    # X[0] != I and Y[0] != 0: the product with X[0]^{-1} and the feed-through are exercised
    rng = np.random.default_rng(4)
    p, m = 3, 2
    X = 0.1 * rng.standard_normal((4, p, p))
    X[0] += 2.0 * np.eye(p)  # X(z) close to 2 I: a stable inverse, bounded signals for random y
    controller = IOPController(X=X, Y=rng.standard_normal((6, m, p)))
    lib = compile_controller(controller, tmp_path)
    assert "M0inv" in (tmp_path / "ctrl.c").read_text()
    assert_c_equals_python(controller, lib, rng.standard_normal((STEPS, p)))


@needs_cc
def test_static_controller(tmp_path):
    rng = np.random.default_rng(5)
    controller = StaticController(rng.standard_normal((3, 4)))
    lib = compile_controller(controller, tmp_path)
    assert_c_equals_python(controller, lib, rng.standard_normal((STEPS, 4)))


@needs_cc
@pytest.mark.parametrize("density", [1.0, 0.2])  # dense storage, and the CSR form of a mostly-zero realization
def test_state_space_controller(tmp_path, density):
    rng = np.random.default_rng(7)
    k, p, m = 12, 3, 2
    A = rng.standard_normal((k, k)) * (rng.uniform(size=(k, k)) < density)
    A *= 0.9 / max(np.max(np.abs(np.linalg.eigvals(A))), 1e-3)  # stable: bounded state for random y
    controller = StateSpaceController(A=A, B=rng.standard_normal((k, p)), C=rng.standard_normal((m, k)),
                                      D=rng.standard_normal((m, p)))
    lib = compile_controller(controller, tmp_path)
    assert_c_equals_python(controller, lib, rng.standard_normal((STEPS, p)))


@needs_cc
def test_exported_statespace_of_an_sls_controller(tmp_path):
    # the dense realization of an SLS controller is a second, independent route to the same u
    system = slspy.systems.chain(5)
    sls = (SLS(horizon=8) + H2()).synthesize(system)
    lib = compile_controller(sls.to_statespace(), tmp_path)
    ys = closed_loop_measurements(system, sls)
    assert_c_equals_python(sls, lib, ys, rtol=1e-9)  # a different realization: only rounding differs


@needs_cc
def test_localized_output_feedback_of_1000_states(tmp_path):
    n, T = 1000, 6
    system = output_feedback_plant(slspy.systems.chain(n, sparse=True), sparse=True)
    controller = (SLS(horizon=T) + H2() + Locality(d=4, comm_speed=2)).synthesize(system)
    assert controller.sparse and controller.n_states_plant == n
    lib = compile_controller(controller, tmp_path)
    assert_c_equals_python(controller, lib, closed_loop_measurements(system, controller))


@needs_cc
def test_output_and_update_halves_equal_step(tmp_path):
    # <name>_output changes nothing; output then update is step (the loop a plant with D22 needs)
    system = output_feedback_plant(slspy.systems.chain(4), D22=0.2 * np.eye(4))
    controller = (SLS(horizon=6) + H2()).synthesize(system)
    lib = compile_controller(controller, tmp_path)
    ys = closed_loop_measurements(system, controller, steps=50)
    controller.reset()
    u, again = np.zeros(4), np.zeros(4)
    for y in ys:
        want = controller.output(y)
        lib.ctrl_output(y, u)
        lib.ctrl_output(y, again)
        np.testing.assert_array_equal(u, again)
        np.testing.assert_allclose(u, want, rtol=1e-12, atol=1e-14 * np.max(np.abs(ys)))
        controller.update(y, want)
        lib.ctrl_update(y, u)
    lib.ctrl_reset()  # after reset the C controller starts again from zero
    first = np.zeros(4)
    lib.ctrl_step(ys[0], first)
    controller.reset()
    np.testing.assert_allclose(first, controller.output(ys[0]), rtol=1e-12)


@needs_cc
def test_doubles_round_trip_exactly(tmp_path):
    # %.17g: the C data is the same double; u = K e_j is the column K[:, j], bit for bit
    K = np.array([[0.1, 1.0 / 3.0, -0.0, 5e-324, 1e308],
                  [-2.5e-300, np.pi, 1e16 + 2.0, -7.0, np.nextafter(1.0, 2.0)]])
    lib = compile_controller(StaticController(K), tmp_path)
    u = np.zeros(2)
    for j in range(K.shape[1]):
        lib.ctrl_step(np.ascontiguousarray(np.eye(K.shape[1])[j]), u)
        np.testing.assert_array_equal(u, K[:, j])


@needs_cc
def test_generated_names_are_prefixed(tmp_path):
    # two controllers in one program: every external symbol carries the name
    one = compile_controller(StaticController([[2.0]]), tmp_path, name="left")
    two = compile_controller(StaticController([[3.0]]), tmp_path, name="right")
    out = np.zeros(1)
    one.left_step(np.array([1.0]), out)
    assert out[0] == 2.0
    two.right_step(np.array([1.0]), out)
    assert out[0] == 3.0
    nm = shutil.which("nm")
    if nm:
        symbols = subprocess.run([nm, "-g", "--defined-only", str(tmp_path / "libleft.so")], capture_output=True,
                                 text=True).stdout.split()
        exported = {s for s in symbols if s.startswith("left_") or s in ("step", "reset")}
        assert exported == {f"left_{s}" for s in ("reset", "step", "output", "update", "n_y", "n_u")}


@needs_cc
def test_deploying_worked_example(tmp_path, monkeypatch):
    """docs/deploying.md, run as written: Python blocks in order, main.c, the cc command, the loop."""
    import re

    text = (Path(__file__).resolve().parents[2] / "docs" / "deploying.md").read_text()
    example = text[text.index("## Worked example"):]
    example = example[: example.index("\n## ", 1)]
    blocks = re.findall(r"```(\w+)\n(.*?)```", example, flags=re.S)
    assert [kind for kind, _ in blocks] == ["python", "c", "sh", "python"]
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(blocks[0][1], "deploying.md (design)", "exec"), namespace)
    (tmp_path / "main.c").write_text(blocks[1][1])
    for command in blocks[2][1].strip().splitlines():
        args = command.split()
        if args[0] == "cc":
            args = [CC, *args[1:], "-Werror", "-pedantic"]
        run = subprocess.run(args, capture_output=True, text=True, cwd=tmp_path)
        assert run.returncode == 0, run.stderr
    exec(compile(blocks[3][1].replace("print(", "str("), "deploying.md (compare)", "exec"), namespace)
    assert namespace["error"] < 1e-12  # against the Simulator's trajectory, not against the C code itself
    assert np.max(np.abs(namespace["reference"].x)) > 0.1


# -- bad input: typed errors, nothing left behind -----------------------------------------------------------


@pytest.mark.parametrize("name", ["", "1ctrl", "ctrl-x", "ctrl x", "ctrl.h", "int", "while", "_Bool", "__ctrl",
                                  "_Ctrl", "contr\u00f4le"])
def test_a_name_that_is_not_a_c_identifier_is_refused(tmp_path, name):
    with pytest.raises(InvalidValueError, match="name"):
        to_c(StaticController([[1.0]]), name=name, directory=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_a_name_that_is_not_a_string_is_refused(tmp_path):
    with pytest.raises(InvalidTypeError, match="name must be a string"):
        to_c(StaticController([[1.0]]), name=3, directory=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_a_missing_or_file_directory_is_refused(tmp_path):
    with pytest.raises(OutputPathError, match="does not exist"):
        to_c(StaticController([[1.0]]), directory=tmp_path / "missing")
    (tmp_path / "file").write_text("x")
    with pytest.raises(OutputPathError, match="is a file"):
        to_c(StaticController([[1.0]]), directory=tmp_path / "file")
    with pytest.raises(InvalidTypeError, match="directory"):
        to_c(StaticController([[1.0]]), directory=3.5)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="uses /proc, where nobody can create files")
def test_an_unwritable_directory_is_refused():
    before = set(os.listdir("/proc"))
    with pytest.raises(OutputPathError):
        to_c(StaticController([[1.0]]), name="ctrl", directory="/proc")
    assert "ctrl.h" not in os.listdir("/proc") and "ctrl.c" not in set(os.listdir("/proc")) - before


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_directory_is_refused(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        with pytest.raises(OutputPathError, match="not writable"):
            to_c(StaticController([[1.0]]), directory=folder)
        assert list(folder.iterdir()) == []
    finally:
        folder.chmod(0o700)


def test_a_failing_second_write_leaves_no_file(tmp_path, monkeypatch):
    import slspy.codegen.c as generator

    real = generator.atomic_write

    def failing(path, write, *, binary):
        if str(path).endswith(".c"):
            raise OutputPathError(f"could not write {path!r}: disk full (simulated)")
        return real(path, write, binary=binary)

    monkeypatch.setattr(generator, "atomic_write", failing)
    with pytest.raises(OutputPathError, match="disk full"):
        to_c(StaticController([[1.0]]), name="ctrl", directory=tmp_path)
    assert list(tmp_path.iterdir()) == []
    # a header from an earlier run is put back unchanged
    (tmp_path / "ctrl.h").write_text("/* earlier */\n")
    with pytest.raises(OutputPathError):
        to_c(StaticController([[1.0]]), name="ctrl", directory=tmp_path)
    assert [p.name for p in tmp_path.iterdir()] == ["ctrl.h"]
    assert (tmp_path / "ctrl.h").read_text() == "/* earlier */\n"


class _Doubling(StaticController):
    def output(self, y):
        return 2.0 * super().output(y)


class _Custom(ControllerModel):
    n_measurements = n_controls = 1

    def reset(self):
        pass

    def output(self, y):
        return np.tanh(np.asarray(y, dtype=float))

    def update(self, y, u):
        pass


def test_controllers_that_cannot_be_generated_are_refused(tmp_path):
    from slspy.mpc import SLSMPC

    mpc = SLSMPC(slspy.LTISystem(A=[[1.0, 0.1], [0.0, 1.0]], B2=[[0.0], [0.1]]), horizon=3).controller()
    for controller, match in ((mpc, "MPCController"), (_Custom(), "_Custom"), (_Doubling([[1.0]]), "overrides output")):
        with pytest.raises(NotSupportedError, match=match):
            to_c(controller, directory=tmp_path)
    with pytest.raises(InvalidTypeError, match="ControllerModel"):
        to_c(np.eye(2), directory=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_subclass_that_keeps_the_recursion_is_generated(tmp_path):
    class Named(StaticController):
        label = "plant 1"

    h_path, c_path = to_c(Named([[1.0, 2.0]]), name="named", directory=tmp_path)
    assert "named_step" in Path(c_path).read_text() and os.path.exists(h_path)
