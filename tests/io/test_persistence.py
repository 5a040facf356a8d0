"""Saving and loading: results and controllers round-trip exactly, bad output paths, permissions, concurrent and
durable saves, large sparse results, the python-control view of a simulation and the (dim, T) hint.

Damaged and hostile files: tests/io/test_damaged_files.py."""

from __future__ import annotations

import json
import os
import pickle
import re
import sys
import threading
import tracemalloc
import zipfile
from types import MappingProxyType

import numpy as np
import pytest
import scipy.sparse as sp
from sls_helpers import output_feedback_chain, random_plant

import slspy
import slspy.iop
from slspy.controllers.iop import IOPController
from slspy.controllers.linear import StateSpaceController, StaticController
from slspy.controllers.sls import SLSOutputFeedbackController, SLSStateFeedbackController
from slspy.exceptions import DataFileError, OutputPathError
from slspy.fir import SparseFIRMap
from slspy.noise import GaussianNoise
from slspy.persistence import FORMAT_VERSION, file_info, load
from slspy.simulation import SimulationResult
from slspy.sls import H2, SLS, Locality
from slspy.systems import LTIFIRSystem, chain

HORIZON = 25


def _simulation(T=12):
    system = chain(n=3)
    return slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system),
                           noise=GaussianNoise(3, rng=7), horizon=T).run()


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else 0


def _same(a, b) -> bool:
    """Deep equality: same types (mapping vs mapping), identical arrays (dtype and bytes), sparse maps tap by tap."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.dtype == b.dtype
                and a.shape == b.shape and a.tobytes() == b.tobytes())
    if isinstance(a, SparseFIRMap) or isinstance(b, SparseFIRMap):
        return (isinstance(a, SparseFIRMap) and isinstance(b, SparseFIRMap) and len(a.taps) == len(b.taps)
                and all(_same_sparse(x, y) for x, y in zip(a.taps, b.taps)))
    if isinstance(a, dict | MappingProxyType):
        return isinstance(b, dict | MappingProxyType) and set(a) == set(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and np.isnan(a):
        return isinstance(b, float) and np.isnan(b)
    return type(a) is type(b) and a == b


def _same_sparse(x, y) -> bool:
    return x.shape == y.shape and all(_same(getattr(x, k), getattr(y, k)) for k in ("data", "indices", "indptr"))


def _assert_read_only(value):
    if isinstance(value, np.ndarray):
        assert not value.flags.writeable
    elif isinstance(value, SparseFIRMap):
        for tap in value.taps:
            assert not any(part.flags.writeable for part in (tap.data, tap.indices, tap.indptr))
    elif isinstance(value, MappingProxyType):
        for item in value.values():
            _assert_read_only(item)
    elif isinstance(value, dict):
        raise AssertionError("a plain (writable) dict inside a read-only result")
    elif isinstance(value, list | tuple):
        for item in value:
            _assert_read_only(item)


def _controller_arrays(controller):
    return {name: getattr(controller, name) for name in type(controller)._readonly_attributes}


# -- designs (module-scoped: one solve each) ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def designs():
    """One result per controller kind, with the plant to simulate it on."""
    sf = chain(n=4)
    of = output_feedback_chain(4)
    out = {
        "lqr": (sf, slspy.LQR().solve(sf)),
        "lqg": (of, slspy.LQG().solve(of)),
        "sls_sf": (sf, (SLS(horizon=8) + H2()).solve(sf)),
        "sls_of": (of, (SLS(horizon=8) + H2()).solve(of)),
    }
    fir = LTIFIRSystem.from_lti(sf, taps=40)
    out["iop"] = (fir, (slspy.IOP(horizon=8) + slspy.iop.H2()).solve(fir))
    return out


@pytest.fixture(scope="module")
def sparse_design():
    """A localized design whose maps are SparseFIRMap (dense maps switched off for this small chain)."""
    from slspy.synthesis.sls import columns

    # the column solver's tunables travel in a ColumnOptions given to SLS: no dense maps
    sparse_maps = columns.ColumnOptions(dense_maps_max_states=0)
    system = chain(n=12)
    result = (SLS(horizon=8, column_options=sparse_maps) + H2() + Locality(d=2)).solve(system)
    assert isinstance(result.maps["x"], SparseFIRMap)
    return system, result


def _run(system, controller, *, T=HORIZON):
    noise = GaussianNoise(system.n_disturbances, rng=3)
    return slspy.Simulator(system=system, controller=controller, noise=noise, horizon=T).run()


# -- SynthesisResult and controllers save and load ------------------------------------------------------


@pytest.mark.parametrize("name", ["lqr", "lqg", "sls_sf", "sls_of", "iop"])
def test_result_round_trip_reproduces_the_simulation_bit_for_bit(designs, tmp_path, name):
    """result.save(p); SynthesisResult.load(p): every field identical and the loaded controller simulates the
    same history to the last bit (Simulator on a small chain, Gaussian noise)."""
    system, result = designs[name]
    path = result.save(tmp_path / name)
    assert path == str(tmp_path / f"{name}.npz") and os.listdir(tmp_path) == [f"{name}.npz"]
    back = slspy.SynthesisResult.load(tmp_path / name)
    assert type(back.controller) is type(result.controller)
    for field in ("status", "objective_value", "build_time", "solve_time", "solver"):
        assert _same(getattr(back, field), getattr(result, field)), field
    for field in ("maps", "info", "values"):
        assert isinstance(getattr(back, field), MappingProxyType)
        assert _same(getattr(back, field), getattr(result, field)), field
        _assert_read_only(getattr(back, field))
    assert _same(_controller_arrays(back.controller), _controller_arrays(result.controller))
    for array in _controller_arrays(back.controller).values():
        _assert_read_only(array)
    original, loaded = _run(system, result.controller), _run(system, back.controller)
    for signal in "xyzuw":
        assert getattr(loaded, signal).tobytes() == getattr(original, signal).tobytes(), signal
    assert np.abs(original.u).max() > 0  # the comparison is not trivially between zeros


def test_sparse_maps_round_trip_without_densifying(sparse_design, tmp_path):
    """A localized design with SparseFIRMap maps: saved tap by tap as CSR members (no dense (T+1, n, n) array in
    the file), loaded as SparseFIRMap with the same arrays, read-only, and the same simulation bit for bit."""
    system, result = sparse_design
    path = result.save(tmp_path / "local")
    n, T1 = system.n_states, result.maps["x"].shape[0]
    arrays = file_info(path)["arrays"].values()
    assert all(len(spec["shape"]) == 1 for spec in arrays)  # only CSR data/indices/indptr vectors
    floats = sum(spec["shape"][0] for spec in arrays if spec["dtype"] == "<f8")
    nnz = result.maps["x"].nnz + result.maps["u"].nnz
    assert floats in (nnz, 2 * nnz)  # the non-zeros (once more if the controller holds copies of the maps)
    assert nnz < 2 * T1 * n * n / 2  # localized: far fewer than the dense entries
    back = slspy.SynthesisResult.load(path)
    for key in ("x", "u"):
        assert isinstance(back.maps[key], SparseFIRMap)
        assert back.maps[key].nnz == result.maps[key].nnz
        assert _same(back.maps[key], result.maps[key])
        _assert_read_only(back.maps[key])
    assert back.controller.sparse and isinstance(back.controller.phi_x, SparseFIRMap)
    _assert_read_only(back.controller.phi_x)
    a, b = _run(system, result.controller), _run(system, back.controller)
    assert a.x.tobytes() == b.x.tobytes() and a.u.tobytes() == b.u.tobytes()


def test_shared_arrays_are_stored_once(designs, tmp_path):
    """maps["x"] is controller.phi_x: the file holds the array once (half the size), and both come back."""
    _, result = designs["sls_sf"]
    controller = result.controller
    shared = slspy.SynthesisResult(status="optimal", objective_value=1.0, controller=controller,
                                   maps={"x": controller.phi_x, "u": controller.phi_u}, build_time=0.0,
                                   solve_time=0.0, solver="x")
    path = shared.save(tmp_path / "r")
    assert len(file_info(path)["arrays"]) == 2  # phi_x and phi_u, not four
    back = slspy.SynthesisResult.load(path)
    assert _same(back.maps["x"], controller.phi_x) and _same(back.controller.phi_x, controller.phi_x)


@pytest.mark.parametrize("make", [
    lambda: slspy.StaticController([[1.0, -2.0], [0.5, 3.0]]),
    lambda: slspy.StateSpaceController(A=[[0.5]], B=[[1.0, 0.0]], C=[[1.0], [2.0]], D=[[0.0, 1.0], [1.0, 0.0]]),
    lambda: SLSStateFeedbackController(phi_x=np.stack([np.zeros((2, 2)), np.eye(2), 0.3 * np.eye(2)]),
                                       phi_u=np.stack([np.zeros((2, 2)), -np.eye(2), 0.1 * np.ones((2, 2))]),
                                       sparse=True),
    lambda: SLSStateFeedbackController(phi_x=[sp.csr_array(np.zeros((2, 2))), sp.eye_array(2, format="csr"),
                                              sp.csr_array(np.diag([0.2, 0.0]))],
                                       phi_u=[sp.csr_array(np.zeros((1, 2))), sp.csr_array([[-1.0, 0.0]]),
                                              sp.csr_array([[0.0, 0.4]])]),
    lambda: IOPController(X=np.stack([np.eye(2), 0.2 * np.ones((2, 2))]), Y=np.stack([0.5 * np.eye(2)] * 3)),
], ids=["static", "statespace", "sls-dense-sparse-flag", "sls-sparsefir", "iop"])
def test_each_controller_saves_and_loads(make, tmp_path):
    """controller.save(p); type(controller).load(p) and ControllerModel.load(p) rebuild the same controller: same
    arrays (dtype and bytes), read-only, and the same outputs on a random measurement sequence."""
    controller = make()
    path = controller.save(tmp_path / "k")
    for loader in (type(controller).load, slspy.ControllerModel.load, load):
        back = loader(path)
        assert type(back) is type(controller)
        assert _same(_controller_arrays(back), _controller_arrays(controller))
        for array in _controller_arrays(back).values():
            _assert_read_only(array)
        ys = np.random.default_rng(0).normal(size=(6, controller.n_measurements))
        for k in (controller, back):
            k.reset()
        for y in ys:
            u1, u2 = controller.output(y), back.output(y)
            assert u1.tobytes() == u2.tobytes()
            controller.update(y, u1)
            back.update(y, u2)


def test_loading_the_wrong_kind_is_refused(designs, tmp_path):
    """StaticController.load on an IOP controller file, SimulationResult.load on a controller file,
    SynthesisResult.load on a simulation file: DataFileError naming what the file holds and how to load it."""
    _, iop = designs["iop"]
    controller_file = iop.controller.save(tmp_path / "iop")
    with pytest.raises(DataFileError, match="holds a IOPController, not a StaticController; load it with"):
        slspy.StaticController.load(controller_file)
    with pytest.raises(DataFileError, match="holds a IOPController, not a SimulationResult"):
        SimulationResult.load(controller_file)
    simulation_file = _simulation().save(tmp_path / "run")
    with pytest.raises(DataFileError, match="holds a SimulationResult, not a SynthesisResult"):
        slspy.SynthesisResult.load(simulation_file)
    with pytest.raises(DataFileError, match="not a ControllerModel"):
        slspy.ControllerModel.load(simulation_file)
    assert isinstance(load(simulation_file), SimulationResult)


def test_user_controllers_and_unsaveable_values_are_refused_before_writing(designs, tmp_path):
    """A user subclass of a built-in controller cannot be saved (NotSupportedError); info holding an object
    cannot be saved (InvalidValueError naming the entry). Nothing is written in either case."""

    class Mine(slspy.StaticController):
        pass

    with pytest.raises(slspy.NotSupportedError, match="Mine is not a built-in controller"):
        Mine([[1.0]]).save(tmp_path / "mine")
    _, result = designs["lqr"]
    odd = slspy.SynthesisResult(status="optimal", objective_value=1.0, controller=result.controller, maps={},
                                build_time=0.0, solve_time=0.0, solver="x", info={"callback": print})
    with pytest.raises(slspy.InvalidValueError, match=r"\['info'\]\['callback'\] is a builtin_function"):
        odd.save(tmp_path / "odd")
    with pytest.raises(slspy.InvalidValueError, match="dtype <U1"):
        SimulationResult(**{n: np.zeros((2, 1)) for n in "xyzuw"}, metadata={"tags": np.array(["a"])}).save(
            tmp_path / "s")
    assert os.listdir(tmp_path) == []


def test_values_of_every_supported_type_round_trip(designs, tmp_path):
    """info/values with nested dicts, tuples, lists, NaN/inf floats, ints, bools, None, complex and int arrays,
    scipy.sparse matrices and keys starting with '$' come back identical (and read-only)."""
    _, result = designs["lqr"]
    values = {"nested": {"a": (1, 2.5, "s", None, True), "$array": [float("nan"), float("inf")]},
              "ints": np.arange(6, dtype=np.int32).reshape(2, 3), "cplx": np.array([1 + 2j]),
              "sparse": sp.csr_array(np.array([[0.0, 1.5], [2.0, 0.0]])), "np_scalar": np.float64(0.25)}
    rich = slspy.SynthesisResult(status="optimal", objective_value=0.5, controller=result.controller,
                                 maps={}, build_time=0.0, solve_time=0.0, solver="x", values=values)
    back = slspy.SynthesisResult.load(rich.save(tmp_path / "rich"))
    assert _same(back.values["nested"], rich.values["nested"])
    assert _same(back.values["ints"], values["ints"]) and _same(back.values["cplx"], values["cplx"])
    assert (back.values["sparse"] != values["sparse"]).nnz == 0 and sp.issparse(back.values["sparse"])
    assert type(back.values["np_scalar"]) is np.float64 and back.values["np_scalar"] == 0.25
    assert back.objective_value == 0.5
    _assert_read_only(back.values)


def test_pickled_results_and_controllers_stay_read_only(designs, sparse_design):
    """pickle.loads(pickle.dumps(result)): result.controller.phi_x (and every controller array, SparseFIRMap taps
    included) was writable after unpickling; now read-only like the original, also for SimulationResult."""
    objects = [r for _, r in designs.values()] + [sparse_design[1]]
    for result in objects:
        for back in (pickle.loads(pickle.dumps(result)), pickle.loads(pickle.dumps(result.controller))):
            controller = back.controller if isinstance(back, slspy.SynthesisResult) else back
            for array in _controller_arrays(controller).values():
                _assert_read_only(array)
                if isinstance(array, np.ndarray):
                    with pytest.raises(ValueError, match="read-only"):
                        array.flat[0] = 1.0
    sim = pickle.loads(pickle.dumps(_simulation()))
    with pytest.raises(ValueError, match="read-only"):
        sim.x[0, 0] = 1.0
    assert isinstance(sim.metadata, MappingProxyType)


def test_failed_synthesis_save_keeps_the_previous_file(designs, tmp_path, monkeypatch):
    """A write that fails half way (disk full) raises OutputPathError and leaves the previous file intact."""
    _, result = designs["sls_sf"]
    target = tmp_path / "r.npz"
    result.save(target)
    before = target.read_bytes()

    def broken(file, **arrays):
        file.write(b"half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(slspy.OutputPathError, match="No space left"):
        result.save(target)
    assert target.read_bytes() == before and os.listdir(tmp_path) == ["r.npz"]


# -- the file format: legacy files, a plain npz with versioned metadata ------------------------------------------


@pytest.fixture
def saved(tmp_path):
    path = _simulation(T=40).save(tmp_path / "run")
    with open(path, "rb") as handle:
        return path, handle.read()


def _rewrite(path, target, *, meta=None, extra=None, drop=()):
    """Copy an slspy file with its metadata replaced (a dict, or raw text) and members added or dropped."""
    with np.load(path, allow_pickle=False) as data:
        members = {k: data[k] for k in data.files if k not in drop}
    if meta is not None:
        members["slspy_metadata"] = np.array(meta if isinstance(meta, str) else json.dumps(meta))
    members.update(extra or {})
    np.savez(target, **members)
    return target


def _meta(path):
    with np.load(path, allow_pickle=False) as data:
        return json.loads(str(data["slspy_metadata"]))


class _Payload:
    """Unpickling it would create a marker file: a loader that unpickles executes code from the file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_legacy_simulation_files_still_load(tmp_path):
    """Files written by the first releases (x, y, z, u, w and a JSON 'metadata' string, no format member)."""
    result = _simulation()
    np.savez(tmp_path / "old.npz", **{n: getattr(result, n) for n in "xyzuw"},
             metadata=np.array(json.dumps({"seed": 1})))
    back = SimulationResult.load(tmp_path / "old")
    assert back == result and dict(back.metadata) == {"seed": 1}
    assert load(tmp_path / "old") == result


def test_saved_file_is_a_plain_npz_with_versioned_metadata(tmp_path):
    """numpy alone (allow_pickle=False) reads the file; the metadata names format, version, slspy version, kind."""
    result = SimulationResult(**{n: getattr(_simulation(), n) for n in "xyzuw"}, metadata={"dt": 0.1})
    path = result.save(tmp_path / "r")
    meta = _meta(path)
    # written with the oldest version that holds it (version 1 has every tag this file uses)
    assert (meta["format"], meta["format_version"], meta["slspy_version"], meta["kind"]) == (
        "slspy", 1, slspy.__version__, "SimulationResult")
    # a numpy scalar needs the $scalar tag of version 2 (a version-1 reader would misread it as a dict)
    tagged = SimulationResult(**{n: getattr(result, n) for n in "xyzuw"}, metadata={"dt": np.float32(0.1)})
    assert _meta(tagged.save(tmp_path / "r2"))["format_version"] == 2 == FORMAT_VERSION
    # so does sparse data other than float (version-1 readers call it damaged; now they say "upgrade")
    for data, version in ((np.array([[0.0, 1.5]]), 1), (np.array([[0, 1]]), 2)):
        sparse = SimulationResult(**{n: getattr(result, n) for n in "xyzuw"}, metadata={"m": sp.csr_array(data)})
        assert _meta(sparse.save(tmp_path / "r3"))["format_version"] == version
    with np.load(path, allow_pickle=False) as data:
        x_member = meta["content"]["x"]["$array"]
        assert data[x_member].tobytes() == result.x.tobytes()
    with zipfile.ZipFile(path) as archive:
        assert archive.testzip() is None


# -- bad output locations ------------------------------------------------------------------------------


def test_saving_onto_a_folder_or_into_a_missing_folder(tmp_path, designs):
    """save onto a directory (IsADirectoryError before), into a missing folder (FileNotFoundError from tempfile
    before): OutputPathError before anything is written, nothing left behind."""
    _, result = designs["sls_sf"]
    os.mkdir(tmp_path / "dir.npz")
    for obj in (result, result.controller, _simulation()):
        with pytest.raises(slspy.OutputPathError, match="it is a folder"):
            obj.save(tmp_path / "dir.npz")
        with pytest.raises(slspy.OutputPathError, match="does not exist; create it first"):
            obj.save(tmp_path / "missing" / "r")
    assert os.listdir(tmp_path) == ["dir.npz"] and os.listdir(tmp_path / "dir.npz") == []
    (tmp_path / "plain").write_text("")
    with pytest.raises(slspy.OutputPathError, match="'.*plain' is a file, not a folder"):
        _simulation().save(tmp_path / "plain" / "r")
    assert sorted(os.listdir(tmp_path)) == ["dir.npz", "plain"]


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root can write into read-only folders")
def test_saving_into_an_unwritable_folder(tmp_path):
    """A read-only folder: PermissionError from tempfile before; now OutputPathError saying so."""
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(slspy.OutputPathError, match="is not writable"):
            _simulation().save(folder / "r")
        assert os.listdir(folder) == []
    finally:
        folder.chmod(0o755)


# -- the python-control view and the (dim, T) hint ---------------------------------------------------


def test_to_control_matches_forced_response_of_the_plant():
    """history.to_control() is python-control's time-last TimeResponseData; control.forced_response of
    system.to_statespace() driven by its inputs [w; u] reproduces its states x and outputs [z; y] (independent)."""
    control = pytest.importorskip("control")
    system = output_feedback_chain(3)
    history = slspy.Simulator(system=system, controller=slspy.LQG().synthesize(system),
                              noise=GaussianNoise(system.n_disturbances, rng=5), horizon=15).run()
    resp = history.to_control()
    assert isinstance(resp, control.TimeResponseData)
    assert resp.states.shape == (3, 15) and resp.inputs.shape == (6 + 3, 15) and resp.outputs.shape == (6 + 3, 15)
    np.testing.assert_array_equal(resp.time, np.arange(15))
    np.testing.assert_array_equal(resp.states, history.x.T)
    np.testing.assert_array_equal(resp.inputs[6:], history.u.T)
    np.testing.assert_array_equal(resp.outputs[6:], history.y.T)
    assert resp.input_labels[0] == "w[0]" and resp.input_labels[6] == "u[0]" and resp.output_labels[-1] == "y[2]"
    reference = control.forced_response(system.to_statespace(), resp.time, resp.inputs, X0=history.x[0])
    np.testing.assert_allclose(reference.states, resp.states, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(reference.outputs, resp.outputs, rtol=1e-12, atol=1e-12)


def test_to_control_time_vector_and_missing_package(monkeypatch):
    """The time vector is t * dt with dt from the argument or metadata["dt"]; a bad dt is refused; without
    python-control, NotSupportedError says how to install it."""
    pytest.importorskip("control")
    sim = _simulation(T=4)
    tagged = SimulationResult(**{n: getattr(sim, n) for n in "xyzuw"}, metadata={"dt": 0.5})
    np.testing.assert_array_equal(tagged.to_control().time, 0.5 * np.arange(4))
    np.testing.assert_array_equal(sim.to_control(dt=0.1).time, 0.1 * np.arange(4))
    for bad in (0.0, -1.0, float("nan"), "1", True):
        with pytest.raises(slspy.InvalidValueError, match="dt must be a finite number > 0"):
            sim.to_control(dt=bad)
    monkeypatch.setitem(sys.modules, "control", None)
    with pytest.raises(slspy.NotSupportedError, match=r"pip install 'slspy\[control\]'"):
        sim.to_control()


def test_transposed_signals_get_a_hint():
    """SimulationResult(x=x.T, ...) with python-control's (dim, T) layout: DimensionError saying to transpose."""
    sim = _simulation(T=30)
    arrays = {n: getattr(sim, n) for n in "xyzuw"}
    with pytest.raises(slspy.DimensionError, match=r"look like \(dim, T\) with T = 30.*transpose them"):
        SimulationResult(**{n: a.T for n, a in arrays.items()})
    with pytest.raises(slspy.DimensionError,
                       match=r"u: got \(dim, T\) = \(3, 30\), expected \(T, dim\) = \(30, 3\): transpose it \(u.T\)"):
        SimulationResult(**{**arrays, "u": arrays["u"].T})
    with pytest.raises(slspy.DimensionError, match="same number of rows") as info:
        SimulationResult(**{**arrays, "u": arrays["u"][:5]})
    assert "transpose" not in str(info.value)  # a plain mismatch gets no false hint


def test_metadata_is_read_only_and_copied():
    """metadata is a read-only copy (a frozen dataclass with a mutable dict was not immutable)."""
    meta = {"a": [1, 2], "arr": np.zeros(2)}
    sim = SimulationResult(**{n: np.zeros((2, 1)) for n in "xyzuw"}, metadata=meta)
    with pytest.raises(TypeError):
        sim.metadata["b"] = 1
    meta["arr"][0] = 5.0
    assert sim.metadata["arr"][0] == 0.0 and not sim.metadata["arr"].flags.writeable
    with pytest.raises(slspy.InvalidValueError, match="metadata must be a mapping"):
        SimulationResult(**{n: np.zeros((2, 1)) for n in "xyzuw"}, metadata=[1])
    assert dict(SimulationResult(**{n: np.zeros((2, 1)) for n in "xyzuw"}, metadata=None).metadata) == {}


def test_loading_leaves_no_file_open(saved, tmp_path):
    """Successful and failed loads close every file handle."""
    path, data = saved
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    fds = _open_fds()
    for _ in range(5):
        SimulationResult.load(path)
        with pytest.raises(DataFileError):
            SimulationResult.load(tmp_path / "cut.npz")
    assert _open_fds() == fds


def test_unwritable_folder_as_seen_by_the_checks(tmp_path, monkeypatch):
    """The same cases when running as root (who may write anywhere): a folder os.access reports unwritable, and a
    file system that refuses the temporary file (read-only mount: PermissionError/OSError from mkstemp before)."""
    import tempfile

    folder = str(tmp_path)
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if os.fspath(p) == folder else real_access(p, mode))
    with pytest.raises(slspy.OutputPathError, match="is not writable; choose another folder"):
        _simulation().save(tmp_path / "r")
    monkeypatch.setattr(os, "access", real_access)

    def read_only_fs(*args, **kwargs):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(tempfile, "mkstemp", read_only_fs)
    with pytest.raises(slspy.OutputPathError, match="no file can be created .*Read-only file system"):
        _simulation().save(tmp_path / "r")
    assert os.listdir(tmp_path) == []


# -- exact round trips: every dtype, shape and layout that save() accepts ----------------------------------------

_DTYPES = [np.bool_, np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64, np.float16,
           np.float32, np.float64, np.longdouble, np.complex64, np.complex128, np.dtype(">f8"), np.dtype(">i4")]
_SPARSE_DTYPES = [np.bool_, np.int8, np.int16, np.int32, np.int64, np.uint8, np.uint16, np.uint32, np.uint64,
                  np.float32, np.float64, np.complex64, np.complex128]


def _values(dtype, shape, rng):
    """Random values of ``dtype`` (NaN, inf and -0.0 included for floats) in ``shape``."""
    dtype = np.dtype(dtype)
    if dtype == np.longdouble and dtype.itemsize > 8:  # x87 extended precision: its padding bytes hold no value
        return _values(np.float64, shape, rng).astype(dtype)
    raw = rng.integers(0, 2 if dtype.kind == "b" else 256, size=int(np.prod(shape)) * dtype.itemsize, dtype=np.uint8)
    out = raw.view(dtype).reshape(shape).copy()  # every bit pattern, NaN payloads included
    if dtype.kind in "fc" and out.size >= 3:
        out.reshape(-1)[:3] = [np.nan, -np.inf, -0.0]
    return out


def _bits(scalar):
    """The bytes that hold a numpy scalar's value (x87 long doubles carry 6 bytes of uninitialized padding)."""
    raw = scalar.tobytes()
    if scalar.dtype.kind in "fc" and np.finfo(scalar.dtype).nmant == 63 and scalar.dtype.itemsize in (16, 32):
        width = scalar.dtype.itemsize // (2 if scalar.dtype.kind == "c" else 1)
        return b"".join(raw[k:k + 10] for k in range(0, len(raw), width))
    return raw


def _layouts(array):
    """``array`` as stored by the caller: C order, Fortran order, a strided (non-contiguous) view."""
    out = {"C": np.array(array, order="C"), "F": np.array(array, order="F")}  # (np.ascontiguousarray makes 0-d 1-D)
    if array.ndim:
        doubled = np.concatenate([array, array], axis=-1) if array.size else array
        out["view"] = doubled[..., ::2] if array.size else array[..., ::-1]
    return out


def _bit_for_bit(back, original):
    assert type(back) is type(original), (type(back), type(original))
    assert back.dtype == original.dtype and back.shape == original.shape
    assert np.ascontiguousarray(back).tobytes() == np.ascontiguousarray(original).tobytes()
    assert np.array_equal(back, original, equal_nan=original.dtype.kind in "fc")


def _metadata_round_trip(metadata, tmp_path, name="m"):
    """``metadata`` saved in a SimulationResult and read back (the file and the loaded metadata)."""
    result = SimulationResult(**{n: np.zeros((2, 1)) for n in "xyzuw"}, metadata=metadata)
    return SimulationResult.load(result.save(tmp_path / name)).metadata


@pytest.mark.parametrize("dtype", _DTYPES, ids=lambda d: np.dtype(d).str)
def test_arrays_round_trip_bit_for_bit_in_every_dtype_shape_and_layout(dtype, tmp_path):
    """0-d (was shape (1,) after np.ascontiguousarray), empty, 1-D to 3-D arrays in C order, Fortran order and as
    strided views; the dtype (byte order included), shape and bytes (NaN payloads included) come back."""
    rng = np.random.default_rng(0)
    originals = {}
    for shape in [(), (0,), (0, 3), (1,), (4,), (2, 3), (2, 0, 3), (3, 2, 4)]:
        for layout, value in _layouts(_values(dtype, shape, rng)).items():
            originals[f"{shape}-{layout}"] = value
    back = _metadata_round_trip({"arrays": originals, "nested": [{"t": tuple(originals.values())}]}, tmp_path)
    for key, value in originals.items():
        _bit_for_bit(back["arrays"][key], value)
    for got, value in zip(back["nested"][0]["t"], originals.values()):
        _bit_for_bit(got, value)
    assert back["arrays"]["()-C"].shape == () and back["arrays"]["(3, 2, 4)-F"].flags.f_contiguous


@pytest.mark.parametrize("dtype", _DTYPES, ids=lambda d: np.dtype(d).str)
def test_numpy_scalars_keep_their_type_and_bits(dtype, tmp_path):
    """np.float32(x) came back as a Python float, np.int8 as int, a complex scalar as a (1,) array."""
    scalars = list(_values(dtype, (6,), np.random.default_rng(1)))
    assert all(isinstance(s, np.generic) for s in scalars)
    back = _metadata_round_trip({"s": scalars, "one": scalars[0]}, tmp_path)
    for got, value in zip(back["s"] + [back["one"]], scalars + [scalars[0]]):
        assert type(got) is type(value) and got.dtype == value.dtype and _bits(got) == _bits(value)


@pytest.mark.parametrize("dtype", _SPARSE_DTYPES, ids=lambda d: np.dtype(d).str)
def test_sparse_matrices_of_every_dtype_round_trip(dtype, tmp_path):
    """int, bool and complex sparse data was written by save() and called damaged by load()."""
    rng = np.random.default_rng(2)
    dense = np.where(rng.random((4, 5)) < 0.5, _values(dtype, (4, 5), rng), np.zeros((), dtype))
    matrices = {"csr_array": sp.csr_array(dense), "csr_matrix": sp.csr_matrix(dense), "csc": sp.csc_array(dense),
                "coo": sp.coo_array(dense), "empty": sp.csr_array((0, 3), dtype=dtype),
                "all_zero": sp.csr_array((3, 2), dtype=dtype)}
    big = sp.csr_array(dense)
    matrices["int64_indices"] = sp.csr_array((big.data, big.indices.astype(np.int64), big.indptr.astype(np.int64)),
                                             shape=big.shape)
    back = _metadata_round_trip({"m": matrices}, tmp_path)["m"]
    for key, matrix in matrices.items():
        reference = sp.csr_array(matrix)  # the documented conversion: every sparse format comes back as CSR
        got = back[key]
        assert isinstance(got, sp.csr_array) and got.shape == matrix.shape and got.dtype == matrix.dtype
        for part in ("data", "indices", "indptr"):
            _bit_for_bit(getattr(got, part), getattr(reference, part))
        dense_back, dense_ref = got.toarray(), matrix.toarray()
        assert dense_back.dtype == dense_ref.dtype and dense_back.tobytes() == dense_ref.tobytes()


def test_synthesis_results_with_float32_or_integer_maps_round_trip(designs, tmp_path):
    """A result whose maps are float32 or int was saved and then refused as damaged; complex or non-finite maps
    (never a closed-loop map) are refused when the result is built, so no such file is written."""
    _, result = designs["lqr"]
    maps = {"x": np.arange(24, dtype=np.float32).reshape(2, 3, 4), "u": np.arange(6, dtype=np.int16).reshape(3, 1, 2),
            "v": np.asfortranarray(np.ones((2, 2, 2)))}
    made = slspy.SynthesisResult(status="optimal", objective_value=1.0, controller=result.controller, maps=maps,
                                 build_time=0.0, solve_time=0.0, solver="x")
    back = slspy.SynthesisResult.load(made.save(tmp_path / "maps"))
    for key, value in maps.items():
        _bit_for_bit(back.maps[key], value)
    for bad in (np.ones((2, 2, 2), dtype=complex), np.full((2, 2, 2), np.nan), np.ones((2, 2), dtype=bool)):
        with pytest.raises(slspy.InvalidValueError, match=r"maps\['x'\]"):
            slspy.SynthesisResult(status="optimal", objective_value=1.0, controller=result.controller,
                                  maps={"x": bad}, build_time=0.0, solve_time=0.0, solver="x")


@pytest.mark.parametrize("value, match", [
    (np.ma.masked_array([1.0, 2.0], mask=[True, False]), "masked array"),
    (1 + 2j, "is a complex"),
    (__import__("fractions").Fraction(1, 3), "is a Fraction"),
    (10**5000, "more than 4300 digits"),
    (np.array([1, "a"], dtype=object), "dtype object"),
    (np.array(["2026-12-24"], dtype="datetime64[D]"), "dtype datetime64"),
    (np.datetime64("2026-12-24"), "numpy datetime64"),
    (np.zeros(2, dtype=[("a", float)]), "dtype"),
    ({1: "a"}, "key 1"),
    (object(), "is a object"),
], ids=["masked", "complex", "fraction", "huge-int", "object-array", "datetime-array", "datetime-scalar",
        "structured", "int-key", "object"])
def test_what_save_cannot_write_exactly_is_refused_before_a_file_exists(value, match, designs, tmp_path):
    """Anything save() cannot read back exactly raises InvalidValueError naming the entry, and leaves no file."""
    _, lqr = designs["lqr"]
    result = slspy.SynthesisResult(status="optimal", objective_value=1.0, controller=lqr.controller, maps={},
                                   build_time=0.0, solve_time=0.0, solver="x", info={"ok": 1.0, "deep": [value]})
    with pytest.raises(slspy.InvalidValueError, match=match) as caught:
        result.save(tmp_path / "refused")
    assert "['info']['deep'][0]" in str(caught.value)
    assert os.listdir(tmp_path) == []


def test_converted_values_are_documented_conversions(tmp_path):
    """What save() converts instead of refusing: str subclasses to str, int subclasses to int (exact); Python ints
    of any size JSON holds stay exact."""
    import enum

    class Color(enum.IntEnum):
        RED = 3

    back = _metadata_round_trip({"s": np.str_("abc"), "e": Color.RED, "big": 10**300, "neg": -(2**70)}, tmp_path)
    assert type(back["s"]) is str and back["s"] == "abc" and type(back["e"]) is int and back["e"] == 3
    assert back["big"] == 10**300 and back["neg"] == -(2**70)


def test_new_records_are_checked_when_loading(tmp_path):
    """A $scalar record pointing at a non-0-d member, an $object of an unknown kind or a malformed one: damaged."""
    path = SimulationResult(**{n: np.zeros((2, 1)) for n in "xyzuw"}, metadata={"s": np.float32(1.0)}).save(
        tmp_path / "s")
    meta = _meta(path)
    member = meta["content"]["metadata"]["s"]["$scalar"]
    x_member = meta["content"]["x"]["$array"]
    cases = {
        "shape (2, 1)": {**meta, "content": {**meta["content"], "metadata": {"s": {"$scalar": x_member}}}},
        "kind 'Nope'": {**meta, "content": {**meta["content"], "metadata": {
            "s": {"$object": {"kind": "Nope", "fields": {}}}}}},
        "object record is malformed": {**meta, "content": {**meta["content"], "metadata": {
            "s": {"$object": {"kind": "LinearConstraint"}}}}},
        "valid LinearConstraint": {**meta, "content": {**meta["content"], "metadata": {
            "s": {"$object": {"kind": "LinearConstraint", "fields": {"K": {"$array": member}}}}}}},
    }
    for match, changed in cases.items():
        target = _rewrite(path, tmp_path / "bad.npz", meta=changed)
        with pytest.raises(DataFileError, match=re.escape(match)):
            SimulationResult.load(target)


def test_registered_objects_round_trip_and_subclasses_are_refused(tmp_path):
    """A class registered with register_object is saved as {"$object": ...} (format version 2) and rebuilt; its
    subclass (which may hold more state) is not covered: save() refuses it and writes nothing."""
    from slspy.mpc import LinearConstraint, PolytopicDisturbance
    from slspy.persistence import register_object

    class Interval:
        def __init__(self, lower, upper):
            self.lower, self.upper = lower, upper

    register_object(Interval, fields=lambda i: {"lower": i.lower, "upper": i.upper},
                    build=lambda f: Interval(f["lower"], f["upper"]), kind="test.Interval")
    box = PolytopicDisturbance(np.eye(2), lower=-0.5, upper=[0.5, 1.0])
    back = _metadata_round_trip({"i": Interval(np.float32(-1.0), [2, (3,)]), "box": box,
                                 "rows": (LinearConstraint(sp.csr_array(np.eye(3)), upper=1.0),)}, tmp_path)
    assert type(back["i"]) is Interval and type(back["i"].lower) is np.float32 and back["i"].upper == [2, (3,)]
    assert type(back["box"]) is PolytopicDisturbance
    for part in ("G", "lower", "upper"):
        _bit_for_bit(getattr(back["box"], part), getattr(box, part))
    assert sp.issparse(back["rows"][0].K) and np.array_equal(back["rows"][0].K.toarray(), np.eye(3))
    assert _meta(tmp_path / "m.npz")["format_version"] == 2

    class Wider(PolytopicDisturbance):
        pass

    with pytest.raises(slspy.InvalidValueError, match=r"\['box'\] is a Wider.*register_object"):
        SimulationResult(**{n: np.zeros((2, 1)) for n in "xyzuw"},
                         metadata={"box": Wider(np.eye(2), lower=-1, upper=1)}).save(tmp_path / "wider")
    assert sorted(os.listdir(tmp_path)) == ["m.npz"]
    with pytest.raises(slspy.InvalidValueError, match="registered for"):
        register_object(dict, fields=dict, build=dict, kind="test.Interval")


# the property: any value tree of arrays and numpy scalars of any dtype and shape, nested in dicts, lists and tuples

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

_leaf_dtypes = st.sampled_from([np.dtype(d) for d in _DTYPES])


@st.composite
def _leaves(draw):
    dtype = draw(_leaf_dtypes)
    array = draw(hnp.arrays(dtype, hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=4)))
    how = draw(st.sampled_from(["C", "F", "view", "scalar", "sparse"]))
    if how == "scalar":
        return array.reshape(-1)[0] if array.size else array
    if how == "sparse":
        if array.ndim != 2 or dtype.kind == "f" and dtype.itemsize == 2 or dtype == np.longdouble:
            return array
        return sp.csr_array(np.ascontiguousarray(array).astype(dtype.newbyteorder("=")))
    return _layouts(array).get(how, array)


_trees = st.recursive(
    st.one_of(_leaves(), st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=5)),
    lambda kids: st.one_of(st.lists(kids, max_size=3), st.tuples(kids, kids),
                           st.dictionaries(st.text(max_size=4), kids, max_size=3)),
    max_leaves=8,
)


def _same_tree(back, value):
    if isinstance(value, np.generic):
        assert type(back) is type(value) and _bits(back) == _bits(value)
    elif isinstance(value, np.ndarray):
        _bit_for_bit(back, value)
    elif sp.issparse(value):
        assert isinstance(back, sp.csr_array) and back.dtype == value.dtype and back.shape == value.shape
        for part in ("data", "indices", "indptr"):
            _bit_for_bit(getattr(back, part), getattr(value, part))
    elif isinstance(value, dict):
        assert isinstance(back, MappingProxyType | dict) and set(back) == set(value)
        for key in value:
            _same_tree(back[key], value[key])
    elif isinstance(value, list | tuple):
        assert type(back) is type(value) and len(back) == len(value)
        for got, item in zip(back, value):
            _same_tree(got, item)
    elif isinstance(value, float) and np.isnan(value):
        assert isinstance(back, float) and np.isnan(back)
    else:
        assert type(back) is type(value) and back == value


@settings(max_examples=60, deadline=None, database=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture])
@given(tree=_trees)
def test_any_value_tree_round_trips_exactly(tree, tmp_path):
    """Property: save() then load() gives back every leaf with its type, dtype, shape and bytes."""
    for name in os.listdir(tmp_path):
        os.remove(tmp_path / name)
    back = _metadata_round_trip({"tree": tree}, tmp_path)
    _same_tree(back["tree"], tree)


def test_a_fresh_process_loads_a_controller_whose_module_it_never_imported(tmp_path):
    """The codec imports no controller class: the kind's module is imported on the first file that names it.

    ``import slspy`` does not load ``slspy.controllers.sls``; ``ControllerModel.load`` and ``persistence.load`` of
    an SLS controller file (and a result holding one) still rebuild it, equal to what was saved.
    """
    import subprocess

    phi_x = np.stack([np.zeros((2, 2)), np.eye(2), 0.3 * np.eye(2)])
    phi_u = np.stack([np.zeros((2, 2)), -0.5 * np.eye(2), 0.1 * np.eye(2)])
    controller = SLSStateFeedbackController(phi_x=phi_x, phi_u=phi_u)
    path = controller.save(tmp_path / "sls")
    history = _simulation()
    tagged = SimulationResult(**{n: getattr(history, n) for n in "xyzuw"}, metadata={"controller": controller})
    run = tagged.save(tmp_path / "run")
    code = "\n".join([
        "import sys, numpy as np, slspy",
        "before = 'slspy.controllers.sls' in sys.modules",
        f"k = slspy.ControllerModel.load({str(path)!r})",
        f"j = slspy.persistence.load({str(path)!r})",
        f"r = slspy.SimulationResult.load({str(run)!r})",
        "print(before, type(k).__name__, type(j).__name__, type(r.metadata['controller']).__name__)",
        "np.save(sys.stdout.buffer, np.concatenate([k.phi_x.ravel(), k.phi_u.ravel()]))",
    ])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([os.path.dirname(os.path.dirname(slspy.__file__)),
                                         *filter(None, [env.get("PYTHONPATH")])])
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, check=True, env=env)
    first, _, rest = out.stdout.partition(b"\n")
    assert first.decode().split() == ["False", "SLSStateFeedbackController", "SLSStateFeedbackController",
                                      "SLSStateFeedbackController"], out.stderr.decode()
    import io

    values = np.load(io.BytesIO(rest))
    np.testing.assert_array_equal(values, np.concatenate([phi_x.ravel(), phi_u.ravel()]))


# -- a controller record with a bad value ------------------------------------------------------------------------------


@pytest.mark.usefixtures("nothing_printed")
def test_a_controller_record_with_a_bad_value_is_named_a_bad_value(tmp_path):
    """Reproduction (``test_controller_records_save_never_writes_are_refused`` above failed on
    the branch point): a controller file whose ``sparse`` is an array loaded as "record has wrong arguments (sparse
    must be True or False ...)": ``InvalidTypeError`` is also a ``TypeError``, so it was taken for a wrong
    signature. Now a bad value says "does not make a valid controller"; a wrong keyword still "wrong arguments"."""
    from slspy.controllers.sls import SLSStateFeedbackController
    from slspy.exceptions import DataFileError

    controller = (SLS(horizon=4) + H2()).solve(slspy.systems.chain(3)).controller
    arguments = controller._init_arguments()
    with pytest.raises(DataFileError, match="does not make a valid controller .*sparse must be True or False"):
        SLSStateFeedbackController._from_arguments({**arguments, "sparse": np.ones(3)})
    of = (SLS(horizon=4) + H2()).solve(random_plant(3, 2, 2, rho=0.8, seed=1)).controller
    with pytest.raises(DataFileError, match="does not make a valid controller .*D22 contains NaN"):
        SLSOutputFeedbackController._from_arguments({**of._init_arguments(), "D22": np.full((2, 2), np.nan)})
    with pytest.raises(DataFileError, match="wrong arguments"):
        SLSStateFeedbackController._from_arguments({**arguments, "bogus": 1.0})


# -- output paths, permissions, concurrent and durable saves, large sparse results -------------------------------------


def _short_simulation(T=10):
    system = chain(n=3)
    return slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system),
                           noise=GaussianNoise(3, rng=4), horizon=T).run()


def _umask_now() -> int:
    with open("/proc/self/status", encoding="ascii") as status:
        return next(int(line.split()[1], 8) for line in status if line.startswith("Umask:"))


@pytest.fixture(scope="module")
def small_files(tmp_path_factory):
    """A SynthesisResult, its controller and a SimulationResult, saved."""
    folder = tmp_path_factory.mktemp("files")
    system = chain(n=3)
    result = (SLS(horizon=5) + H2()).solve(system)
    history = slspy.Simulator(system=system, controller=result.controller, horizon=6).run()
    return {
        "result": (slspy.SynthesisResult.load, result.save(folder / "r")),
        "controller": (slspy.ControllerModel.load, result.controller.save(folder / "c")),
        "simulation": (SimulationResult.load, history.save(folder / "s")),
    }


def _controller_file(tmp_path, kind, arguments):
    """An slspy controller file holding ``arguments`` (encoded as save() encodes values)."""
    from slspy import __version__
    from slspy.persistence import _Encoder

    encoder = _Encoder("test")
    encoded = {k: encoder.encode(v, k) for k, v in arguments.items()}
    meta = {"format": "slspy", "format_version": 1, "slspy_version": __version__, "kind": kind,
            "arrays": {n: {"dtype": a.dtype.str, "shape": list(a.shape)} for n, a in encoder.arrays.items()},
            "content": {"$controller": {"kind": kind, "arguments": encoded}}}
    path = tmp_path / f"{kind}.npz"
    np.savez(path, **encoder.arrays, slspy_metadata=np.array(json.dumps(meta)))
    return path


def _band(n, k, rng):
    return sp.csr_array(sp.diags([rng.standard_normal(n - abs(o)) * 0.1**k for o in (-2, -1, 0, 1, 2)],
                                 [-2, -1, 0, 1, 2], format="csr"))


def test_controller_records_save_never_writes_are_refused(tmp_path):
    """Controller files with argument values save() never writes:
    sparse=np.ones(3) -> ValueError('The truth value of an array ... is ambiguous') before;
    D22="abc" -> ValueError('could not convert string to float') before;
    K=3 (an int) loaded silently as a 1x1 gain, sparse="abc" silently as True.
    Now DataFileError each; the reference is what save() writes (controller._init_arguments())."""
    system = chain(n=3)
    sf = (SLS(horizon=4) + H2()).solve(system).controller
    of = (SLS(horizon=4) + H2()).solve(output_feedback_chain(3)).controller
    cases = [
        ("SLSStateFeedbackController", {**sf._init_arguments(), "sparse": np.ones(3)}),
        ("SLSStateFeedbackController", {**sf._init_arguments(), "sparse": "abc"}),
        ("SLSOutputFeedbackController", {**of._init_arguments(), "D22": "abc"}),
        ("SLSOutputFeedbackController", {**of._init_arguments(), "D22": [[1.0], [2.0, 3.0]]}),
        ("StaticController", {"K": 3}),
        ("StaticController", {"K": [[1.0, 2.0]]}),
        ("StateSpaceController", {"A": [[0.5]], "B": np.ones((1, 1)), "C": np.ones((1, 1)), "D": np.zeros((1, 1))}),
    ]
    for kind, arguments in cases:
        with pytest.raises(DataFileError, match="valid controller|save\\(\\) never writes"):
            slspy.ControllerModel.load(_controller_file(tmp_path, kind, arguments))
    # what save() writes still loads, for every kind (the reference encoding of the same controllers)
    for controller in (sf, of, StaticController([[1.0, 2.0]]),
                       StateSpaceController(A=[[0.5]], B=[[1.0]], C=[[1.0]], D=[[0.0]])):
        back = slspy.ControllerModel.load(_controller_file(tmp_path, type(controller).__name__,
                                                           controller._init_arguments()))
        assert type(back) is type(controller)


def test_saving_onto_dot_or_an_existing_folder_is_refused(tmp_path, monkeypatch):
    """save(".") wrote "..npz", save("..") wrote "...npz", and save(folder) for an existing folder wrote
    "folder.npz" beside it: OutputPathError now, and nothing written (the folder listing is the reference)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    result, gain = _short_simulation(), StaticController([[1.0]])
    for obj in (result, gain):
        for bad in (".", "..", "runs", tmp_path / "runs", os.path.join("runs", ".")):
            with pytest.raises(OutputPathError, match="folder"):
                obj.save(bad)
    assert sorted(os.listdir(tmp_path)) == ["runs"] and os.listdir(tmp_path / "runs") == []
    assert gain.save("runs.npz") == "runs.npz"  # an explicit suffix still writes beside it


def test_nul_and_overlong_names_are_refused_before_anything_is_done(tmp_path):
    """save("a\\0b") raised ValueError('embedded null byte') from os.replace; a 300-byte file name was refused
    only after encoding (saves) or drawing (figures). Now OutputPathError up front (os.pathconf NAME_MAX is the
    reference for the limit) and nothing written."""
    result = _short_simulation()
    longest = os.pathconf(tmp_path, "PC_NAME_MAX")
    long_name = "a" * (longest + 1)
    writers = [result.save, StaticController([[1.0]]).save,
               lambda p: slspy.plotting.heatmap(result.x, path=f"{p}.png"),
               lambda p: slspy.plotting.plot_trajectories(result, path=f"{p}.svg")]
    for write in writers:
        with pytest.raises(OutputPathError, match="NUL"):
            write(str(tmp_path / "a\0b"))
        with pytest.raises(OutputPathError, match=rf"allows at most {longest}; choose a shorter name"):
            write(str(tmp_path / long_name))
    assert os.listdir(tmp_path) == []


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads the umask from /proc")
def test_saving_never_touches_the_process_umask(tmp_path, monkeypatch):
    """Every save read the umask with os.umask(0); os.umask(mask): two saves in two threads could interleave
    so that one read 0 (file mode 0o666, world-writable) and the process umask was left at 0 for good (4
    threads x 20000 reads left it at 0 three runs out of three). Now no save calls os.umask; the files get
    0o666 less the umask and the umask (read from /proc, the reference) is unchanged."""
    calls = []
    real_umask = os.umask
    monkeypatch.setattr(os, "umask", lambda mask: calls.append(mask) or real_umask(mask))
    before = _umask_now()
    path = _short_simulation().save(tmp_path / "r")
    assert calls == [] and _umask_now() == before
    assert os.stat(path).st_mode & 0o777 == 0o666 & ~before


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads the umask from /proc")
def test_concurrent_saves_to_one_path_leave_one_complete_file(tmp_path):
    """Eight threads saving eight different results to one path, 40 times each: the final file is one of them,
    complete (it loads and equals the result its metadata names), no temporary file is left, every write had
    the usual mode, and the umask is unchanged."""
    results = [SimulationResult(*(np.full((30, 2), float(k)) + np.arange(2) for _ in range(5)), metadata={"k": k})
               for k in range(8)]
    before = _umask_now()
    target = tmp_path / "same"
    barrier = threading.Barrier(len(results))
    errors = []
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)

    def work(result):
        try:
            barrier.wait()
            for _ in range(40):
                result.save(target)
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    try:
        threads = [threading.Thread(target=work, args=(r,)) for r in results]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    finally:
        sys.setswitchinterval(interval)
    assert errors == []
    back = SimulationResult.load(target)
    assert back == results[back.metadata["k"]]
    assert os.listdir(tmp_path) == ["same.npz"]
    assert _umask_now() == before and os.stat(tmp_path / "same.npz").st_mode & 0o777 == 0o666 & ~before


def test_the_data_reaches_the_disk_before_the_rename(tmp_path, monkeypatch):
    """The temporary file was renamed over the target without fsync: after a crash the target could be empty
    (the rename can reach the disk before the data). Now fsync runs on the temporary file before os.replace."""
    events = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: events.append("fsync") or real_fsync(fd))
    monkeypatch.setattr(os, "replace", lambda a, b: events.append("replace") or real_replace(a, b))
    _short_simulation().save(tmp_path / "r")
    assert events == ["fsync", "replace"]


def test_a_2000_state_localized_result_round_trips_in_bounded_memory(tmp_path):
    """A SynthesisResult of a 2000-state localized design (SparseFIRMap taps, T = 20, banded): save and load
    never densify (a dense map would be 2000 x 2000 x 21 x 8 bytes = 672 MB), loading peaks below 3x the file
    (17 MB for a 5 MB file before: every member was read into bytes, parsed, then copied), and the loaded
    controller's outputs equal the original's bit for bit."""
    n, T = 2000, 20
    rng = np.random.default_rng(0)
    phi_x = SparseFIRMap([sp.csr_array((n, n)), sp.eye_array(n, format="csr")]
                         + [_band(n, k, rng) for k in range(2, T + 1)])
    phi_u = SparseFIRMap([sp.csr_array((n, n))] + [_band(n, k, rng) for k in range(1, T + 1)])
    controller = SLSStateFeedbackController(phi_x=phi_x, phi_u=phi_u)
    result = slspy.SynthesisResult(status="optimal", objective_value=1.0, controller=controller,
                                   maps={"x": phi_x, "u": phi_u}, build_time=0.0, solve_time=0.0, solver="none")
    path = result.save(tmp_path / "big")
    size = os.path.getsize(path)
    assert size < 20e6
    tracemalloc.start()
    try:
        back = slspy.SynthesisResult.load(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 3 * size
    assert isinstance(back.maps["x"], SparseFIRMap) and isinstance(back.controller.phi_x, SparseFIRMap)
    for mine, theirs in zip(phi_x.taps, back.maps["x"].taps):
        assert (mine != theirs).nnz == 0
    y = rng.standard_normal((5, n))
    outputs = []
    for c in (controller, back.controller):
        c.reset()
        run = []
        for t in range(5):
            u = c.output(y[t])
            c.update(y[t], u)
            run.append(u)
        outputs.append(np.array(run))
    assert outputs[0].tobytes() == outputs[1].tobytes()


def test_generic_load_reads_each_member_once(small_files, monkeypatch):
    """slspy.persistence.load read the whole file three times (a check, file_info, then the loader): now the
    metadata member once to learn the kind, then every member once (zipfile's member list is the reference)."""
    from slspy._io import npz as persistence  # the container reader, where _read_array lives

    reads = []
    real = persistence._read_array
    monkeypatch.setattr(persistence, "_read_array", lambda stream, info, shown: reads.append(info.filename)
                        or real(stream, info, shown))
    for _, path in small_files.values():
        reads.clear()
        load(path)
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
        assert sorted(reads) == sorted([*names, "slspy_metadata.npy"])


def test_localized_and_state_space_designs_round_trip_bit_for_bit(tmp_path):
    """Not a defect, a check: a localized SLS design (dense maps, Locality d=2) and a StateSpaceController with a
    sampling time load back to controllers that simulate the same history to the last bit."""
    system = chain(n=6)
    localized = (SLS(horizon=6) + H2() + Locality(d=2)).solve(system)
    back = slspy.SynthesisResult.load(localized.save(tmp_path / "loc"))
    noise = GaussianNoise(system.n_disturbances, rng=2)
    runs = [slspy.Simulator(system=system, controller=r.controller, noise=noise, horizon=20).run()
            for r in (localized, back)]
    assert all(getattr(runs[0], s).tobytes() == getattr(runs[1], s).tobytes() for s in "xyzuw")
    plant = chain(n=2)
    ss = StateSpaceController(A=[[0.5, 0.1], [0.0, 0.3]], B=np.eye(2), C=-0.2 * np.eye(2), D=-0.1 * np.eye(2))
    ss.sampling_time = 0.25
    ss_back = slspy.ControllerModel.load(ss.save(tmp_path / "ss"))
    assert ss_back.sampling_time == 0.25
    runs = [slspy.Simulator(system=plant, controller=c, noise=GaussianNoise(2, rng=1), horizon=15).run()
            for c in (ss, ss_back)]
    assert runs[0].x.tobytes() == runs[1].x.tobytes()


def test_to_control_takes_the_plants_sampling_time():
    """A plant with dt = 0.1 (and non-zero D11, D12, D21, D22): history.to_control() has time 0, 1, 2, ... and
    control.forced_response(plant.to_statespace(), resp.time, resp.inputs) silently answers another response
    (states off by about 4). to_control(system=plant) now takes dt from the plant, so forced_response (the
    independent reference) reproduces the history; another plant is refused."""
    control = pytest.importorskip("control")
    base = output_feedback_chain(3)
    plant = slspy.LTISystem(A=base.A, B1=base.B1, B2=base.B2, C1=base.C1, C2=base.C2, D11=base.D11 + 0.3,
                            D12=base.D12 + 0.2, D21=base.D21 + 0.1, D22=base.D22 + 0.05, dt=0.1, x0=np.ones(3))
    history = slspy.Simulator(system=plant, controller=slspy.LQG().synthesize(plant),
                              noise=GaussianNoise(plant.n_disturbances, rng=5), horizon=15).run()
    resp = history.to_control(system=plant)
    np.testing.assert_allclose(resp.time, 0.1 * np.arange(15), rtol=0, atol=1e-15)
    reference = control.forced_response(plant.to_statespace(), resp.time, resp.inputs, X0=history.x[0])
    np.testing.assert_allclose(reference.states, resp.states, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(reference.outputs, resp.outputs, rtol=1e-12, atol=1e-12)
    assert np.array_equal(history.to_control(system=plant, dt=0.5).time, 0.5 * np.arange(15))
    with pytest.raises(slspy.DimensionError, match="n_states = 4; pass the plant that was simulated"):
        history.to_control(system=chain(n=4))
