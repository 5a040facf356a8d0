"""Review of the file features (issue 11 items 10, 11, 15, 16, 17): hostile and damaged files, output paths,
concurrent and atomic saves, large sparse results, the python-control view, plots. Each test's docstring holds
the reproduction of the defect it guards against (what happened before the fix)."""

from __future__ import annotations

import json
import os
import sys
import threading
import tracemalloc
import zipfile

import numpy as np
import pytest
import scipy.sparse as sp
from sls_helpers import output_feedback_chain

import slspy
from slspy.controllers.linear import StateSpaceController, StaticController
from slspy.controllers.sls import SLSStateFeedbackController
from slspy.exceptions import DataFileError, OutputPathError
from slspy.fir import SparseFIRMap
from slspy.noise import GaussianNoise
from slspy.persistence import load
from slspy.simulation import SimulationResult
from slspy.sls import H2, SLS, Locality
from slspy.systems import chain


def _simulation(T=10):
    system = chain(n=3)
    return slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system),
                           noise=GaussianNoise(3, rng=4), horizon=T).run()


def _members(path):
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _meta(path):
    return json.loads(str(_members(path)["slspy_metadata"]))


def _npy(header: str, body: bytes) -> bytes:
    """An .npy (version 1.0) with the given header dict text, written by hand (numpy would refuse a lie)."""
    magic = b"\x93NUMPY\x01\x00"
    text = header.encode("latin1")
    text += b" " * (64 - (len(magic) + 2 + len(text) + 1) % 64) + b"\n"
    return magic + len(text).to_bytes(2, "little") + text + body


def _replace_member(src, target, name, data):
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(target, "w") as zout:
        for info in zin.infolist():
            zout.writestr(info.filename, data if info.filename == name else zin.read(info))
    return target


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


# -- damaged and hostile files ------------------------------------------------------------------------------------


@pytest.mark.parametrize("which", ["result", "controller", "simulation"])
def test_huge_declared_shape_is_refused_before_allocating(small_files, tmp_path, which):
    """An array header declaring shape (100000, 100000, 1000) over 64 bytes of data:
    MemoryError('Unable to allocate 72.8 TiB ...') before (numpy allocates what the header says); now
    DataFileError before anything is allocated (the zip's own size of the member is the reference)."""
    loader, path = small_files[which]
    bad = _replace_member(path, tmp_path / "huge.npz", "a0.npy",
                          _npy("{'descr': '<f8', 'fortran_order': False, 'shape': (100000, 100000, 1000), }",
                               b"\0" * 64))
    with zipfile.ZipFile(bad) as archive:
        assert archive.getinfo("a0.npy").file_size < 1000  # the member really holds almost nothing
    tracemalloc.start()
    try:
        with pytest.raises(DataFileError, match=r"member 'a0.npy' declares <f8 \[100000, 100000, 1000\].*"
                                                r"truncated or damaged"):
            loader(bad)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50e6


@pytest.mark.parametrize("which", ["result", "controller", "simulation"])
def test_hostile_json_metadata_is_a_data_file_error(small_files, tmp_path, which):
    """Metadata nested 100000 deep: RecursionError from json before; a 5000-digit integer: ValueError('Exceeds
    the limit (4300 digits) for integer string conversion') before. Now DataFileError (json itself, the
    reference, raises those errors on the same text)."""
    loader, path = small_files[which]
    meta = _meta(path)
    texts = {
        "nested too deeply": "[" * 100000 + "]" * 100000,
        "deep content": json.dumps({**meta, "content": "X"}).replace('"X"', "[" * 50000 + "]" * 50000),
        "digits": json.dumps(meta).replace('"format_version": 1', '"format_version": ' + "1" * 5000),
    }
    for text in texts.values():
        with pytest.raises((RecursionError, ValueError)) as reference:
            json.loads(text)
        assert not isinstance(reference.value, slspy.SLSpyError)
        members = _members(path)
        members["slspy_metadata"] = np.array(text)
        np.savez(tmp_path / "j.npz", **members)
        with pytest.raises(DataFileError, match="invalid JSON metadata"):
            loader(tmp_path / "j.npz")
        with pytest.raises(DataFileError, match="invalid JSON metadata"):
            load(tmp_path / "j.npz")


def test_hostile_json_in_a_legacy_simulation_file(tmp_path):
    """A first-release SimulationResult file (no format member) whose 'metadata' string is nested 100000 deep:
    RecursionError before; DataFileError now."""
    result = _simulation()
    np.savez(tmp_path / "old.npz", **{n: getattr(result, n) for n in "xyzuw"},
             metadata=np.array("[" * 100000 + "]" * 100000))
    with pytest.raises(DataFileError, match="invalid JSON metadata .nested too deeply"):
        SimulationResult.load(tmp_path / "old")


def test_content_nested_deeper_than_python_recursion(small_files, tmp_path):
    """Content nested 900 lists deep (json parses it) inside 'info': the decoder recursed past the interpreter's
    limit (RecursionError) depending on the stack; now a DataFileError or a faithful load, never a crash."""
    _, path = small_files["result"]
    meta = _meta(path)
    meta["content"]["info"] = {"deep": "X"}
    text = json.dumps(meta).replace('"X"', "[" * 900 + "]" * 900)
    members = _members(path)
    members["slspy_metadata"] = np.array(text)
    np.savez(tmp_path / "d.npz", **members)
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(400)  # the reference: Python cannot walk 900 levels at this limit
    try:
        with pytest.raises(DataFileError, match="nested too deeply"):
            slspy.SynthesisResult.load(tmp_path / "d.npz")
    finally:
        sys.setrecursionlimit(limit)


@pytest.mark.parametrize("which", ["result", "controller", "simulation"])
def test_every_byte_of_an_array_header_damaged(small_files, tmp_path, which):
    """Flipping any byte of an array member's header gave, for some bytes, tokenize.TokenError('EOF in
    multi-line statement') out of numpy's header parser once members are streamed; every flip is now a
    DataFileError (zipfile's CRC check, the reference, sees each damaged file)."""
    loader, path = small_files[which]
    with open(path, "rb") as handle:
        data = handle.read()
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo("a0.npy")
    local = data[info.header_offset:info.header_offset + 30]  # the local file header gives the data offset
    start = info.header_offset + 30 + int.from_bytes(local[26:28], "little") + int.from_bytes(local[28:30], "little")
    assert data[start:start + 6] == b"\x93NUMPY"
    for offset in range(start, start + 128):
        damaged = bytearray(data)
        damaged[offset] ^= 0x04
        bad = tmp_path / "flip.npz"
        bad.write_bytes(bytes(damaged))
        with pytest.raises(zipfile.BadZipFile):  # independent: the damage is real
            with zipfile.ZipFile(bad) as archive:
                archive.read("a0.npy")
        with pytest.raises(DataFileError):
            loader(bad)


def test_a_pipe_is_refused_instead_of_blocking(tmp_path):
    """load("p") where p.npz is a named pipe: open() blocked forever waiting for a writer; now DataFileError
    at once (os.stat, the reference, says it is not a regular file)."""
    if not hasattr(os, "mkfifo"):
        pytest.skip("no named pipes here")
    os.mkfifo(tmp_path / "p.npz")
    assert not os.path.isfile(tmp_path / "p.npz")
    for loader in (SimulationResult.load, slspy.SynthesisResult.load, slspy.ControllerModel.load, load):
        with pytest.raises(DataFileError, match="not a regular file"):
            loader(tmp_path / "p")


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


# -- output paths -------------------------------------------------------------------------------------------------


def test_saving_onto_dot_or_an_existing_folder_is_refused(tmp_path, monkeypatch):
    """save(".") wrote "..npz", save("..") wrote "...npz", and save(folder) for an existing folder wrote
    "folder.npz" beside it: OutputPathError now, and nothing written (the folder listing is the reference)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").mkdir()
    result, gain = _simulation(), StaticController([[1.0]])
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
    result = _simulation()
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


# -- saving: permissions, concurrency, durability ----------------------------------------------------------------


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
    path = _simulation().save(tmp_path / "r")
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
    _simulation().save(tmp_path / "r")
    assert events == ["fsync", "replace"]


# -- large sparse results, one read ------------------------------------------------------------------------------


def _band(n, k, rng):
    return sp.csr_array(sp.diags([rng.standard_normal(n - abs(o)) * 0.1**k for o in (-2, -1, 0, 1, 2)],
                                 [-2, -1, 0, 1, 2], format="csr"))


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


# -- the python-control view --------------------------------------------------------------------------------------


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


# -- plots --------------------------------------------------------------------------------------------------------


def test_unknown_colour_map_is_refused_before_drawing(tmp_path):
    """heatmap(x, cmap="nope", path=...) raised matplotlib's ValueError after building the figure; now
    InvalidValueError before anything is drawn (matplotlib.colormaps, the reference, does not know the name) and
    no file is written."""
    import matplotlib

    result = _simulation()
    for cmap in ("nope", 3):
        assert not (isinstance(cmap, str) and cmap in matplotlib.colormaps)
        with pytest.raises(slspy.InvalidValueError, match="unknown colour map"):
            slspy.plotting.heatmap(result.x, cmap=cmap, path=tmp_path / "h.png")
        with pytest.raises(slspy.InvalidValueError, match="unknown colour map"):
            slspy.plotting.plot_heatmaps(result, cmap=cmap, path=tmp_path / "p.png")
    assert os.listdir(tmp_path) == []
    fig = slspy.plotting.heatmap(result.x, cmap=matplotlib.colormaps["magma"])  # a Colormap object is fine
    assert fig.axes[0].images[0].get_cmap().name == "magma"


def test_heatmap_of_complex_or_text_is_a_typed_error():
    """heatmap of a complex signal warned ComplexWarning (an error under filterwarnings) and dropped the
    imaginary part; of text it raised ValueError('could not convert string to float'). InvalidValueError now."""
    with pytest.raises(slspy.InvalidValueError, match=r"must be real.*np.abs"):
        slspy.plotting.heatmap(np.ones((3, 2)) * (1 + 1j))
    with pytest.raises(slspy.InvalidValueError, match="numeric"):
        slspy.plotting.heatmap([["a", "b"]])


def _visible_ticks(axis, limits):
    return [t for t in axis.get_ticklocs() if min(limits) <= t <= max(limits)]


def test_one_node_and_one_step_axes_get_integer_ticks():
    """A one-node heat map (limits -0.5..0.5 hold one integer) got ticks at -0.5, -0.4, ..., 0.5:
    MaxNLocator(integer=True) falls back to fractions when it cannot find two integers. Now every visible tick
    is an integer (np.round is the reference)."""
    one = SimulationResult(*(np.ones((1, 1)),) * 5)
    figures = [slspy.plotting.heatmap(np.ones((1, 1))), slspy.plotting.heatmap(np.ones((5, 1))),
               slspy.plotting.plot_heatmaps(one, ("x", "u")), slspy.plotting.plot_trajectories(one),
               slspy.plotting.plot_mpc(one)]
    for fig in figures:
        fig.canvas.draw()
        for ax in fig.axes:
            if ax.get_label() == "<colorbar>":
                continue
            axes = [(ax.xaxis, ax.get_xlim())] + ([(ax.yaxis, ax.get_ylim())] if ax.images else [])
            for axis, limits in axes:
                ticks = _visible_ticks(axis, limits)
                assert ticks and np.array_equal(ticks, np.round(ticks)), ticks


def test_mpc_plot_with_scalar_or_mismatched_bounds():
    """A constraint object (K, lower, upper) with scalar bounds: TypeError("'float' object is not subscriptable");
    with too few bounds: IndexError; with a ragged K: ValueError. Scalar bounds are now broadcast (dashed lines
    at -1 and 1, the reference), too few bounds raise DimensionError and a ragged K InvalidValueError."""
    result = _simulation()

    class Box:
        def __init__(self, K, lower, upper):
            self.K, self.lower, self.upper = K, lower, upper

    fig = slspy.plotting.plot_mpc(result, input_constraints=[Box(np.eye(3), -1.0, 1.0)])
    levels = sorted({line.get_ydata()[0] for line in fig.axes[1].lines if line.get_linestyle() == "--"})
    assert levels == [-1.0, 1.0]
    with pytest.raises(slspy.DimensionError, match=r"lower must be a number or one number per row of K \(3\)"):
        slspy.plotting.plot_mpc(result, input_constraints=[Box(np.eye(3), [-1.0, -1.0], [1.0, 1.0])])
    with pytest.raises(slspy.InvalidValueError, match="K must be a numeric matrix"):
        slspy.plotting.plot_mpc(result, input_constraints=[Box([[1.0, 0.0], [1.0]], [-1.0, -1.0], [1.0, 1.0])])


def test_bad_mathtext_title_is_refused_before_drawing(tmp_path):
    """heatmap(x, title="$x^$", path="t.png") drew the whole figure, then savefig raised matplotlib's ValueError
    (ParseSyntaxException); the same from plot_heatmaps, plot_trajectories and plot_mpc. Now InvalidValueError
    before drawing (matplotlib's own mathtext parser, the reference, refuses the text), nothing written; valid
    mathtext and a lone dollar sign still draw."""
    from matplotlib.mathtext import MathTextParser

    result = _simulation()
    writers = [lambda t, p: slspy.plotting.heatmap(result.x, title=t, path=p),
               lambda t, p: slspy.plotting.plot_heatmaps(result, title=t, path=p),
               lambda t, p: slspy.plotting.plot_trajectories(result, title=t, path=p),
               lambda t, p: slspy.plotting.plot_mpc(result, title=t, path=p)]
    for bad in ("$x^$", r"$\foo$"):
        with pytest.raises(ValueError):
            MathTextParser("path").parse(bad, dpi=72)
        for write in writers:
            with pytest.raises(slspy.InvalidValueError, match="not valid matplotlib mathtext"):
                write(bad, tmp_path / "t.png")
    assert os.listdir(tmp_path) == []
    for k, good in enumerate((r"$\log_{10} |x|$", "cost in $", r"\$5 and \$6")):
        for j, write in enumerate(writers):
            write(good, tmp_path / f"g{k}{j}.svg")
    assert len(os.listdir(tmp_path)) == 12


def _content_nodes(tree, where=()):
    yield where
    if isinstance(tree, dict):
        for key, item in tree.items():
            yield from _content_nodes(item, (*where, key))
    elif isinstance(tree, list):
        for k, item in enumerate(tree):
            yield from _content_nodes(item, (*where, k))


def test_mutated_content_trees_only_raise_data_file_errors(tmp_path):
    """A controller record whose kind is an object ({"kind": {}}) raised TypeError('unhashable type: dict') from
    the decoder. Seeded fuzz: 150 files per design with one or two content nodes replaced by values of the wrong
    shape (None, strings, numbers, lists, dangling or malformed tagged records): each one loads or raises
    DataFileError, never another exception, and prints nothing."""
    import contextlib
    import copy
    import io
    import random

    designs = {"lqg": slspy.LQG().solve(output_feedback_chain(3)),
               "sls": (SLS(horizon=4) + H2()).solve(chain(n=3))}
    replacements = [None, "x", 1, -1, 1.5, float("nan"), True, [], {}, [1, 2], {"$array": "zz"}, {"$array": 3},
                    {"$array": "a0"}, {"$tuple": 3}, {"$dict": []}, {"$dict": {"$x": 1}}, {"$sparse_fir": 5},
                    {"$sparse": {"shape": [2, 2], "data": "a0", "indices": "a0", "indptr": "a0"}},
                    {"$controller": {"kind": {}, "arguments": {}}}, {"$controller": 3},
                    {"$controller": {"kind": "StaticController", "arguments": {"K": {"$array": "a0"}}}}]
    rng = random.Random(11)
    for name, result in designs.items():
        path = result.save(tmp_path / name)
        members, meta = _members(path), _meta(path)
        where = list(_content_nodes(meta["content"]))
        for k in range(150):
            content = copy.deepcopy(meta["content"])
            for _ in range(rng.randint(1, 2)):
                target = rng.choice(where)
                node = content
                try:
                    for step in target[:-1]:
                        node = node[step]
                    if target:
                        node[target[-1]] = copy.deepcopy(rng.choice(replacements))
                except (KeyError, IndexError, TypeError):  # an earlier replacement removed that node
                    pass
            members["slspy_metadata"] = np.array(json.dumps({**meta, "content": content}))
            np.savez(tmp_path / "m.npz", **members)
            printed = io.StringIO()
            with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
                try:
                    slspy.SynthesisResult.load(tmp_path / "m.npz")
                except DataFileError:
                    pass
            assert printed.getvalue() == "", (name, k)


def test_a_controller_file_truncated_at_every_offset(small_files, tmp_path):
    """Not a defect, a check of the streamed reader: a controller file cut at every byte offset is a
    DataFileError for ControllerModel.load and slspy.persistence.load, and leaves no file handle open."""
    _, path = small_files["controller"]
    with open(path, "rb") as handle:
        data = handle.read()
    cut = tmp_path / "cut.npz"
    fds = len(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else None
    for keep in range(len(data)):
        cut.write_bytes(data[:keep])
        for loader in (slspy.ControllerModel.load, load):
            with pytest.raises(DataFileError):
                loader(cut)
    if fds is not None:
        assert len(os.listdir("/proc/self/fd")) == fds


def test_simulation_load_errors_name_the_file_read(tmp_path):
    """SimulationResult.load("run") of a damaged run.npz said "'run' is damaged", naming a file that does not
    exist; it now names 'run.npz' (the file os.path.exists, the reference, finds)."""
    from slspy.persistence import write_file

    write_file(tmp_path / "run", kind="SimulationResult", content={**{n: np.zeros((3, 2)) for n in "xyzu"},
                                                                   "w": np.zeros(3), "metadata": {}})
    assert os.path.exists(tmp_path / "run.npz") and not os.path.exists(tmp_path / "run")
    with pytest.raises(DataFileError, match=r"run\.npz' is damaged: signal w"):
        SimulationResult.load(tmp_path / "run")
