"""Damaged and hostile files: every way a file can be broken ends in a typed DataFileError that names the file,
before anything large is allocated and without blocking.

The damaged files are written by the tests themselves (truncated, re-zipped with a changed member or header, a pipe in
place of a file), never produced by the loader under test. Each hostile-file test's docstring holds the reproduction
of the defect it guards against (what happened before the fix).
"""

from __future__ import annotations

import json
import os
import sys
import tracemalloc
import zipfile

import numpy as np
import pytest
import scipy.sparse as sp
from sls_helpers import output_feedback_chain

import slspy
import slspy.iop
from slspy.controllers.sls import SLSStateFeedbackController
from slspy.exceptions import DataFileError, MissingDataFileError
from slspy.noise import GaussianNoise
from slspy.persistence import FORMAT_VERSION, load, write_file
from slspy.simulation import SimulationResult
from slspy.sls import H2, SLS
from slspy.systems import chain

# -- missing, empty, truncated and foreign files, bad metadata and members ---------------------------------------------


def _simulation(T=12):
    system = chain(n=3)
    return slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system),
                           noise=GaussianNoise(3, rng=7), horizon=T).run()


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else 0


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


def test_suffix_rule_is_the_same_in_save_and_load(tmp_path, monkeypatch):
    """save("noext") wrote noext.npz but load("noext") could not find it; save("") wrote a hidden ".npz"."""
    monkeypatch.chdir(tmp_path)
    result = _simulation()
    assert result.save("noext") == "noext.npz"
    assert SimulationResult.load("noext") == result
    assert SimulationResult.load("noext.npz") == result
    assert result.save("UPPER.NPZ") == "UPPER.NPZ" and SimulationResult.load("UPPER.NPZ") == result
    for bad in ("", "   ", "sub" + os.sep):
        with pytest.raises(slspy.OutputPathError):
            result.save(bad)
    assert sorted(os.listdir(tmp_path)) == ["UPPER.NPZ", "noext.npz"]
    with pytest.raises(MissingDataFileError, match="path is empty"):
        SimulationResult.load("")


def test_missing_file(tmp_path):
    """load of a missing file: MissingDataFileError, which is a DataFileError and a FileNotFoundError; a file
    without the suffix is pointed at."""
    with pytest.raises(MissingDataFileError, match="no such file") as info:
        SimulationResult.load(tmp_path / "nothing")
    assert isinstance(info.value, FileNotFoundError) and isinstance(info.value, DataFileError)
    assert isinstance(info.value, slspy.SLSpyError)
    np.savez(tmp_path / "bare.npz", a=np.zeros(1))
    os.rename(tmp_path / "bare.npz", tmp_path / "bare")
    with pytest.raises(MissingDataFileError, match="'.*bare' exists, but slspy files end in .npz: rename it"):
        slspy.SynthesisResult.load(tmp_path / "bare")
    os.mkdir(tmp_path / "folder.npz")
    with pytest.raises(DataFileError, match="is a folder"):
        SimulationResult.load(tmp_path / "folder.npz")


def test_empty_file(tmp_path):
    """An empty file: zipfile.BadZipFile before; now DataFileError saying it is empty."""
    (tmp_path / "e.npz").write_bytes(b"")
    for loader in (SimulationResult.load, slspy.SynthesisResult.load, slspy.ControllerModel.load):
        with pytest.raises(DataFileError, match=r"is empty \(0 bytes\)"):
            loader(tmp_path / "e.npz")


@pytest.mark.parametrize("keep", [0.1, 0.5, 0.9, 0.999])
def test_truncated_file(saved, tmp_path, keep):
    """The first part of a saved file (an interrupted copy): BadZipFile / EOFError / ValueError before; now
    DataFileError, and no file handle is left open."""
    path, data = saved
    cut = tmp_path / "cut.npz"
    cut.write_bytes(data[: int(len(data) * keep)])
    fds = _open_fds()
    with pytest.raises(DataFileError, match="truncated or damaged"):
        SimulationResult.load(cut)
    assert _open_fds() == fds


def test_bad_crc_is_detected_even_in_a_lazily_read_member(saved, tmp_path):
    """One flipped byte inside the x array: numpy's lazy NpzFile only noticed (BadZipFile: Bad CRC-32) when x was
    read; load now reads every member and raises DataFileError."""
    path, data = saved
    x = SimulationResult.load(path).x
    start = data.find(x.tobytes()[:64])
    assert start > 0
    damaged = bytearray(data)
    damaged[start + 100] ^= 0xFF
    bad = tmp_path / "crc.npz"
    bad.write_bytes(bytes(damaged))
    with pytest.raises(zipfile.BadZipFile, match="CRC"):  # the independent check: zipfile sees the damage
        with zipfile.ZipFile(bad) as archive:
            for name in archive.namelist():
                archive.read(name)
    with pytest.raises(DataFileError, match="corrupted .*CRC.*save it again"):
        SimulationResult.load(bad)


def test_object_arrays_are_refused_without_unpickling(saved, tmp_path):
    """A member holding Python objects: ValueError('Object arrays cannot be loaded...') before; now DataFileError,
    and the pickled payload is never run (its marker file is not created)."""
    path, _ = saved
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.npz"
    meta = _meta(path)
    meta["arrays"]["a0"]["dtype"] = "|O"
    with np.load(path, allow_pickle=False) as data:
        members = {k: data[k] for k in data.files}
    members["a0"] = np.array([_Payload(str(marker))], dtype=object)
    members["slspy_metadata"] = np.array(json.dumps(meta))
    np.savez(evil, **members)
    with pytest.raises(DataFileError, match="holds Python objects"):
        SimulationResult.load(evil)
    assert not marker.exists()


def test_invalid_or_missing_metadata(saved, tmp_path):
    """Invalid JSON metadata (json.JSONDecodeError before), metadata that is not an object, another format, a
    missing metadata member, an undeclared or missing array: DataFileError each."""
    path, _ = saved
    cases = {
        "invalid JSON": _rewrite(path, tmp_path / "j.npz", meta="{not json"),
        "not a JSON object": _rewrite(path, tmp_path / "l.npz", meta="[1, 2]"),
        "not an slspy file .format 'other'": _rewrite(path, tmp_path / "f.npz", meta={**_meta(path),
                                                                                        "format": "other"}),
        "is not a SimulationResult file: missing": _rewrite(path, tmp_path / "m.npz", drop=("slspy_metadata",)),
        "does not hold the arrays its metadata declares": _rewrite(path, tmp_path / "u.npz",
                                                                   extra={"zz": np.zeros(2)}),
        "incomplete metadata": _rewrite(path, tmp_path / "k.npz",
                                        meta={k: v for k, v in _meta(path).items() if k != "kind"}),
        "invalid format_version": _rewrite(path, tmp_path / "v.npz", meta={**_meta(path), "format_version": "1"}),
    }
    for message, file in cases.items():
        with pytest.raises(DataFileError, match=message):
            SimulationResult.load(file)


def test_newer_format_version_says_upgrade(saved, tmp_path):
    """A file from a future slspy: DataFileError naming both versions and saying to upgrade."""
    path, _ = saved
    future = _rewrite(path, tmp_path / "future.npz", meta={**_meta(path), "format_version": FORMAT_VERSION + 1,
                                                             "slspy_version": "9.0"})
    with pytest.raises(DataFileError, match=rf"newer slspy \(9.0, file format version {FORMAT_VERSION + 1}\).*"
                                            rf"up to {FORMAT_VERSION}: upgrade slspy"):
        SimulationResult.load(future)


def test_wrong_signal_types_and_shapes(saved, tmp_path):
    """Signals of the wrong type in an otherwise valid file (int, string, 1-D, mismatched rows), a member whose
    dtype or shape disagrees with the metadata: DataFileError each (ValueError / silent conversion before)."""
    path, _ = saved
    sig = {n: np.zeros((4, 2)) for n in "xyzuw"}
    files = {
        "signal x is not a 2-D float array": {**sig, "x": np.zeros((4, 2), dtype=np.int64)},
        "signal y is not a 2-D float array": {**sig, "y": np.zeros(4)},
        "invalid SimulationResult: every signal must have the same number of rows": {**sig, "u": np.zeros((3, 2))},
    }
    for k, (message, content) in enumerate(files.items()):
        target = write_file(tmp_path / f"s{k}", kind="SimulationResult", content={**content, "metadata": {}})
        with pytest.raises(DataFileError, match=message):
            SimulationResult.load(target)
    meta = _meta(path)
    meta["arrays"]["a0"]["shape"] = [1, 1]
    with pytest.raises(DataFileError, match="member 'a0' has dtype <f8 and shape .* but the metadata declares"):
        SimulationResult.load(_rewrite(path, tmp_path / "shape.npz", meta=meta))
    strings = _meta(path)
    strings["arrays"]["a0"] = {"dtype": "<U1", "shape": [2]}
    with pytest.raises(DataFileError, match="member 'a0'"):
        SimulationResult.load(_rewrite(path, tmp_path / "str.npz", meta=strings, extra={"a0": np.array(["a", "b"])}))


def test_damaged_controller_records(tmp_path):
    """A controller file whose arrays make no valid controller (K with NaN, int dtype, broken sparse indices):
    DataFileError, not the constructor's error or an IndexError."""
    nan_file = slspy.StaticController([[1.0]]).save(tmp_path / "nan")
    meta = _meta(nan_file)
    with np.load(nan_file) as data:
        k_member = next(k for k in data.files if k != "slspy_metadata")
    with pytest.raises(DataFileError, match="does not make a valid controller"):
        slspy.StaticController.load(_rewrite(nan_file, tmp_path / "n.npz", extra={k_member: np.array([[np.nan]])}))
    meta["arrays"][k_member]["dtype"] = "<i8"
    with pytest.raises(DataFileError, match="argument K has dtype int64, expected float"):
        slspy.StaticController.load(_rewrite(nan_file, tmp_path / "i.npz", meta=meta,
                                             extra={k_member: np.array([[1]], dtype=np.int64)}))
    sparse_file = SLSStateFeedbackController(
        phi_x=[sp.csr_array(np.zeros((2, 2))), sp.eye_array(2, format="csr")],
        phi_u=[sp.csr_array(np.zeros((1, 2))), sp.csr_array([[1.0, 0.0]])]).save(tmp_path / "sp")
    meta = _meta(sparse_file)
    tap = meta["content"]["$controller"]["arguments"]["phi_x"]["$sparse_fir"][1]
    with np.load(sparse_file) as data:
        indices = np.array(data[tap["indices"]])
    indices[0] = 99  # column out of range
    with pytest.raises(DataFileError, match="sparse matrix is inconsistent"):
        SLSStateFeedbackController.load(_rewrite(sparse_file, tmp_path / "bad_idx.npz",
                                                 extra={tap["indices"]: indices}))


def test_foreign_and_non_zip_files(tmp_path):
    """A text file, a single-array .npy renamed .npz, an npz without slspy metadata: DataFileError (still an
    InvalidValueError, as before) saying it is not an slspy file of that kind."""
    (tmp_path / "text.npz").write_text("hello")
    np.save(tmp_path / "single.npy", np.zeros(3))
    os.rename(tmp_path / "single.npy", tmp_path / "single.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    for name in ("text", "single", "other"):
        with pytest.raises(DataFileError, match="is not a SynthesisResult file") as info:
            slspy.SynthesisResult.load(tmp_path / name)
        assert isinstance(info.value, slspy.InvalidValueError)


# -- hostile headers and metadata, deep content, pipes, every offset and every byte ------------------------------------


def _short_simulation(T=10):
    system = chain(n=3)
    return slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system),
                           noise=GaussianNoise(3, rng=4), horizon=T).run()


def _members(path):
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def _metadata_of(path):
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


def _content_nodes(tree, where=()):
    yield where
    if isinstance(tree, dict):
        for key, item in tree.items():
            yield from _content_nodes(item, (*where, key))
    elif isinstance(tree, list):
        for k, item in enumerate(tree):
            yield from _content_nodes(item, (*where, k))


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
    meta = _metadata_of(path)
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
    result = _short_simulation()
    np.savez(tmp_path / "old.npz", **{n: getattr(result, n) for n in "xyzuw"},
             metadata=np.array("[" * 100000 + "]" * 100000))
    with pytest.raises(DataFileError, match="invalid JSON metadata .nested too deeply"):
        SimulationResult.load(tmp_path / "old")


def test_content_nested_deeper_than_python_recursion(small_files, tmp_path):
    """Content nested 900 lists deep (json parses it) inside 'info': the decoder recursed past the interpreter's
    limit (RecursionError) depending on the stack; now a DataFileError or a faithful load, never a crash."""
    _, path = small_files["result"]
    meta = _metadata_of(path)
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
        members, meta = _members(path), _metadata_of(path)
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
