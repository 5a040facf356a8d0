"""The slspy file format: one ``.npz`` archive of numeric arrays plus one JSON metadata member.

Every object that slspy saves (:class:`~slspy.SimulationResult`,
:class:`~slspy.SynthesisResult`, the built-in controllers) is written by
:func:`write_file` and read by :func:`read_file`:

* The file is a zip archive as written by :func:`numpy.savez`, so
  ``numpy.load(path)`` opens it too. Array members are named ``a0``, ``a1``,
  ...; they hold numbers only (bool, int, float or complex), never Python
  objects, and are read with ``allow_pickle=False``, so loading never
  executes code from the file.
* The member ``slspy_metadata`` is a 0-d string array holding one JSON object::

      {"format": "slspy", "format_version": 2, "slspy_version": "0.1.0",
       "kind": "SynthesisResult", "arrays": {"a0": {"dtype": "<f8", "shape": [21, 10, 10]}, ...},
       "content": {...}}

  ``content`` is the object's tree: numbers, strings, ``null``, lists and
  objects as in JSON, and tagged objects for the rest: ``{"$array": "a0"}``
  (an array member, stored as it is: shape, dtype and bytes), ``{"$scalar":
  "a1"}`` (a numpy scalar, a 0-d member), ``{"$tuple": [...]}``, ``{"$sparse": {...}}`` (a CSR
  matrix as ``data``, ``indices``, ``indptr`` members and its shape),
  ``{"$sparse_fir": [...]}`` (a :class:`~slspy.fir.SparseFIRMap`, one
  ``$sparse`` per tap, never densified), ``{"$controller": {"kind": ...,
  "arguments": {...}}}`` (a built-in controller by its constructor
  arguments), ``{"$object": {"kind": ..., "fields": {...}}}`` (an object of
  a class registered with :func:`register_object`) and ``{"$dict": {...}}``
  (a mapping with a key starting with ``$``).

Paths follow one rule in saving and loading: ``.npz`` is appended when the
path does not end with it (:func:`npz_path`), so ``save("run")`` and
``load("run")`` name the same file ``run.npz``. Writes are atomic
(:func:`slspy._io.files.atomic_write`). Every problem met while reading raises
:class:`~slspy.exceptions.DataFileError` (or its subclass
:class:`~slspy.exceptions.MissingDataFileError` for a missing file) naming
the file and the fix.

Version policy: ``format_version`` grows when the layout changes in a way an
older reader would misread; a reader refuses versions newer than
:data:`FORMAT_VERSION` (upgrade slspy) and reads every older one. A file is
written with the oldest version that holds its content (version 2 added
``$scalar``, ``$object`` and sparse data other than float), so files without
them stay readable by older releases. Everything :func:`write_file` accepts is read back exactly (the
same types, dtypes, shapes and bytes; sparse matrices as ``csr_array``);
what it cannot read back exactly it refuses before the file is created.
``SimulationResult`` files written before the format existed (the five
signals and a ``metadata`` string member) are read as version 0.

Layers: the codec (:mod:`slspy._io.codec`, re-exported here) sits below every
component and imports none of them; each class registers its own kind
(:func:`register_object`, ``register_controller``). This module is the top
layer: :func:`load` picks the reader by the file's kind, and the table below
names the modules that register the built-in kinds, imported on first need.

Examples
--------
>>> import os, tempfile
>>> import slspy
>>> system = slspy.systems.chain(n=3)
>>> result = slspy.LQR().solve(system)
>>> folder = tempfile.mkdtemp()
>>> path = result.save(os.path.join(folder, "lqr"))   # writes lqr.npz
>>> back = slspy.SynthesisResult.load(path)
>>> bool((back.values["P"] == result.values["P"]).all())
True
"""

from __future__ import annotations

from typing import Any

from slspy._io.codec import _Encoder as _Encoder  # re-exported: importable here as before the split
from slspy._io.codec import file_info, read_file, write_file
from slspy._io.frozen import frozen_copy as frozen_copy
from slspy._io.frozen import thawed as thawed
from slspy._io.npz import _META_MEMBER, FORMAT_NAME, FORMAT_VERSION, SUFFIX, _json, _read_members, npz_path
from slspy._io.registry import controller_classes, register_kind_modules, register_object
from slspy.exceptions import DataFileError, MissingDataFileError, OutputPathError

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "SUFFIX", "npz_path", "load", "file_info", "write_file", "read_file",
           "register_object"]

#: The modules whose import registers the built-in kinds of files and records (the codec imports them the first
#: time it meets a kind it does not know). The controllers and SLS-MPC's disturbance sets, systems and terminal
#: ingredients register themselves; MPCController does not yet (its kind is named here).
_KIND_MODULES = ("slspy.controllers.linear", "slspy.controllers.sls", "slspy.controllers.iop", "slspy.mpc.controller")
register_kind_modules(*_KIND_MODULES, controllers={"MPCController": "slspy.mpc.controller"})


def load(path: Any) -> Any:
    """Whatever slspy object the file at ``path`` holds (a result or a controller), read-only.

    The same as ``SimulationResult.load``, ``SynthesisResult.load`` or
    ``ControllerModel.load``, chosen by the file's ``kind``.

    See Also
    --------
    file_info : what a file holds, without loading it.
    slspy.SimulationResult.load, slspy.SynthesisResult.load, slspy.ControllerModel.load : the loaders it picks from.

    Examples
    --------
    >>> import os, tempfile
    >>> import slspy
    >>> from slspy.persistence import load
    >>> path = slspy.StaticController([[2.0]]).save(os.path.join(tempfile.mkdtemp(), "gain"))
    >>> load(path)
    StaticController(n_measurements=1, n_controls=1)
    """
    from slspy.controllers.base import ControllerModel  # the top layer: every reader, imported on first use
    from slspy.simulation.result import SimulationResult
    from slspy.synthesis.result import SynthesisResult

    try:
        target = npz_path(path)
    except OutputPathError as exc:
        raise MissingDataFileError(str(exc)) from None
    members = _read_members(target, only=_META_MEMBER)  # the kind only: the loader below reads the file once
    if _META_MEMBER not in members:  # a first-release SimulationResult file, or a foreign one
        return SimulationResult.load(path)
    raw = members[_META_MEMBER]
    meta = _json(target, str(raw)) if raw.dtype.kind == "U" and raw.ndim == 0 else None
    kind = meta.get("kind") if isinstance(meta, dict) else None
    if not isinstance(kind, str):  # the loader says what is wrong
        return SimulationResult.load(path)
    if kind == "SimulationResult":
        return SimulationResult.load(path)
    if kind == "SynthesisResult":
        return SynthesisResult.load(path)
    if kind in controller_classes():
        return ControllerModel.load(path)
    raise DataFileError(f"{npz_path(path)!r} holds a {kind!r}, which this slspy cannot load; upgrade slspy.")
