"""The kinds the slspy file codec knows (private): classes register themselves, so the codec imports none of them.

Two kinds of records name a class in a file:

* ``$object``: an instance of a class registered with :func:`register_object`
  (its ``fields`` and ``build`` functions);
* ``$controller``: a built-in controller registered with
  :func:`register_controller`, saved by its constructor arguments
  (``_init_arguments`` / ``_from_arguments``).

A class registers when its module is imported. A file can name a kind whose
module is not imported yet: the top layer (:mod:`slspy.persistence`) lists the
modules that register the built-in kinds with :func:`register_kind_modules`,
and the codec imports them on the first kind it does not know. That keeps the
import order one-way: the codec sits below every class it reads.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from slspy.exceptions import InvalidTypeError, InvalidValueError

__all__ = ["register_object", "register_controller", "register_controller_base", "register_kind_modules",
           "object_codec", "object_codec_of_kind", "controller_classes", "controller_bases"]


@dataclass(frozen=True)
class ObjectCodec:
    """How instances of ``cls`` are saved: ``fields(obj) -> dict`` and rebuilt: ``build(dict) -> obj``."""

    cls: type
    kind: str
    fields: Callable[[Any], dict[str, Any]]
    build: Callable[[dict[str, Any]], Any]


_CODECS_BY_TYPE: dict[type, ObjectCodec] = {}
_CODECS_BY_KIND: dict[str, ObjectCodec] = {}
_CONTROLLERS: dict[str, type] = {}  # kind (the class name) -> built-in controller class
_CONTROLLER_BASES: list[type] = []  # a subclass of these that is not registered is refused with a clear message
_KIND_MODULES: list[str] = []  # modules whose import registers the built-in kinds (imported on first need)
_PENDING_CONTROLLERS: dict[str, str] = {}  # kind -> module, for built-in controllers that do not register themselves
_loaded = False
#: guards the tables above: threads that load or register kinds at once (the first files a program reads, from
#: several threads) see each entry made once; held only for the tables' updates, never across an import
_LOCK = threading.Lock()


def register_object(cls: type, *, fields: Callable[[Any], dict[str, Any]], build: Callable[[dict[str, Any]], Any],
                    kind: str | None = None) -> None:
    """Make instances of ``cls`` (exactly that class, not its subclasses) savable inside slspy files.

    ``fields(obj)`` returns a dict of str to values that can be saved
    (numbers, arrays, sparse matrices, other registered objects, ...);
    ``build(fields)`` rebuilds the object from that dict read back from a file
    (read-only arrays; its typed errors become
    :class:`~slspy.exceptions.DataFileError`). The file stores
    ``{"$object": {"kind": kind, "fields": {...}}}``; ``kind`` defaults to
    ``cls.__name__`` and names the record in files, so keep it stable.
    A subclass is not covered (it may hold more state): register it too.

    Registering a class again (a re-run notebook cell, a reloaded module:
    same module and name) replaces its entry; another class under a kind
    already taken raises :class:`~slspy.InvalidValueError`.

    See Also
    --------
    write_file : writes the records of registered classes.
    load : reads them back.

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np, slspy
    >>> from slspy.persistence import register_object
    >>> class Box:
    ...     def __init__(self, lower, upper):
    ...         self.lower, self.upper = lower, upper
    >>> register_object(Box, fields=lambda b: {"lower": b.lower, "upper": b.upper},
    ...                 build=lambda f: Box(f["lower"], f["upper"]), kind="doc.Box")
    >>> history = slspy.Simulator(system=slspy.systems.chain(n=2), horizon=3).run()
    >>> tagged = slspy.SimulationResult(**{n: getattr(history, n) for n in "xyzuw"},
    ...                                 metadata={"box": Box(np.zeros(2), np.ones(2))})
    >>> back = slspy.SimulationResult.load(tagged.save(os.path.join(tempfile.mkdtemp(), "run")))
    >>> type(back.metadata["box"]).__name__, back.metadata["box"].upper.tolist()
    ('Box', [1.0, 1.0])
    """
    if not isinstance(cls, type):
        raise InvalidTypeError(f"cls must be a class; got {type(cls).__name__}.")
    kind = cls.__name__ if kind is None else kind
    if not isinstance(kind, str) or not kind:
        raise InvalidTypeError(f"kind must be a non-empty string; got {kind!r}.")
    if not (callable(fields) and callable(build)):
        raise InvalidTypeError("fields and build must be callables: fields(obj) -> dict, build(dict) -> obj.")
    with _LOCK:
        other = _CODECS_BY_KIND.get(kind)
        same = other is not None and (other.cls.__module__, other.cls.__qualname__) == (cls.__module__,
                                                                                      cls.__qualname__)
        if other is not None and not same:
            raise InvalidValueError(f"the kind {kind!r} is registered for {other.cls.__qualname__} already; give "
                                    f"{cls.__qualname__} another kind.")
        codec = ObjectCodec(cls, kind, fields, build)
        if other is not None:
            _CODECS_BY_TYPE.pop(other.cls, None)
        _CODECS_BY_TYPE[cls] = codec
        _CODECS_BY_KIND[kind] = codec


def register_controller(cls: type) -> type:
    """Register a built-in controller class (saved as ``$controller`` by its constructor arguments); returns it.

    The class provides ``_init_arguments()`` (the arguments that rebuild it)
    and ``_from_arguments(arguments)``; its kind in files is its name.
    """
    if not isinstance(cls, type) or not all(hasattr(cls, m) for m in ("_init_arguments", "_from_arguments")):
        raise InvalidTypeError(f"a built-in controller class needs _init_arguments and _from_arguments; got {cls!r}.")
    with _LOCK:
        _CONTROLLERS[cls.__name__] = cls
    return cls


def register_controller_base(cls: type) -> None:
    """Declare the controller base class: an instance of an unregistered subclass is refused by name when saved."""
    with _LOCK:
        if cls not in _CONTROLLER_BASES:
            _CONTROLLER_BASES.append(cls)


def register_kind_modules(*modules: str, controllers: dict[str, str] | None = None) -> None:
    """The modules whose import registers the built-in kinds (imported the first time a kind is not known).

    ``controllers`` maps a built-in controller's kind to its module, for a
    module that does not call :func:`register_controller` itself: the class
    of that name is registered once the module is imported.
    """
    global _loaded
    with _LOCK:
        for module in modules:
            if module not in _KIND_MODULES:
                _KIND_MODULES.append(module)
                _loaded = False
        for kind, module in (controllers or {}).items():
            if kind not in _CONTROLLERS and _PENDING_CONTROLLERS.get(kind) != module:
                _PENDING_CONTROLLERS[kind] = module
                _loaded = False


def _load() -> None:
    global _loaded
    if _loaded:
        return
    # the imports run outside the lock (a module that registers kinds as it is imported, in another thread, takes
    # it); the lock only guards the tables
    for module in list(_KIND_MODULES):
        importlib.import_module(module)
    with _LOCK:
        pending = list(_PENDING_CONTROLLERS.items())
    for kind, module in pending:
        if kind not in _CONTROLLERS:
            register_controller(getattr(importlib.import_module(module), kind))
        with _LOCK:
            _PENDING_CONTROLLERS.pop(kind, None)
    _loaded = True


def object_codec(cls: type) -> ObjectCodec | None:
    """The codec registered for exactly ``cls``, or ``None``."""
    if cls not in _CODECS_BY_TYPE:
        _load()
    return _CODECS_BY_TYPE.get(cls)


def object_codec_of_kind(kind: str) -> ObjectCodec | None:
    """The codec registered under ``kind``, or ``None``."""
    if kind not in _CODECS_BY_KIND:
        _load()
    return _CODECS_BY_KIND.get(kind)


def controller_classes() -> dict[str, type]:
    """Every built-in controller class by kind (after importing the modules that register them)."""
    _load()
    with _LOCK:
        return dict(_CONTROLLERS)


def controller_bases() -> tuple[type, ...]:
    """The registered controller base classes."""
    return tuple(_CONTROLLER_BASES)
