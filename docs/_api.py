"""The public modules of slspy, their exported objects, and the API pages written from them.

Used by ``docs/conf.py`` (to write ``docs/api/*.rst`` at every build) and by ``tests/test_api_docs.py`` (to
check every exported object's docstring), so both see the same list.

*Exported objects* are the names in ``__all__`` of :mod:`slspy` and of each public module directly under it
(not ``cli``, ``demo_paper``, ``__main__`` nor a private ``_module``), plus :mod:`slspy.codegen.nodes`. An
object exported under several names (``slspy.LTISystem`` is ``slspy.systems.LTISystem``) is documented once,
at its *home*: the exporting module that its ``__module__`` lies in (``slspy.systems`` for
``slspy.systems.lti``), else the first exporting subpackage in :data:`MODULES` order.
"""

from __future__ import annotations

import importlib
import inspect
import os
import pkgutil
from dataclasses import dataclass

import slspy

_NOT_API = {"cli", "demo_paper", "__main__"}
_EXTRA = ["slspy.codegen.nodes"]


def public_modules() -> list[str]:
    """``slspy``, then every public module directly under it, then :data:`_EXTRA`."""
    names = sorted(
        f"slspy.{info.name}"
        for info in pkgutil.iter_modules(slspy.__path__)
        if not info.name.startswith("_") and info.name not in _NOT_API
    )
    return ["slspy", *names, *_EXTRA]


@dataclass
class Exported:
    """One exported object: the object, every public name it has, and where it is documented."""

    obj: object
    names: list[str]  # "module.name", in the order found
    home: str  # the module whose page documents it

    @property
    def qualname(self) -> str:
        """The name the reference documents it under, ``home.name``."""
        short = next(n.rsplit(".", 1)[1] for n in self.names if n.rsplit(".", 1)[0] == self.home)
        return f"{self.home}.{short}"

    @property
    def is_documentable(self) -> bool:
        """A class or a function (constants and version strings carry no numpydoc docstring of their own)."""
        return inspect.isclass(self.obj) or inspect.isroutine(self.obj)


def exported() -> list[Exported]:
    """Every exported object once (by identity), modules themselves left out."""
    found: dict[int, Exported] = {}
    for modname in public_modules():
        module = importlib.import_module(modname)
        for name in getattr(module, "__all__", ()):
            obj = getattr(module, name)
            if inspect.ismodule(obj):
                continue
            key = id(obj)
            if key not in found:
                found[key] = Exported(obj=obj, names=[], home="")
            found[key].names.append(f"{modname}.{name}")
    for entry in found.values():
        modules = [n.rsplit(".", 1)[0] for n in entry.names]
        origin = getattr(entry.obj, "__module__", None) or ""
        inside = [m for m in modules if m != "slspy" and (origin == m or origin.startswith(m + "."))]
        subpackages = [m for m in modules if m != "slspy"]
        entry.home = max(inside, key=len) if inside else (subpackages[0] if subpackages else "slspy")
    return list(found.values())


def _title(text: str) -> str:
    return f"{text}\n{'=' * len(text)}\n"


def write_pages(folder: str) -> list[str]:
    """Write ``index.rst`` and one page per public module into ``folder``; return the module names."""
    os.makedirs(folder, exist_ok=True)
    entries = exported()
    modules = public_modules()
    for modname in modules:
        module = importlib.import_module(modname)
        own, elsewhere = [], []
        for name in getattr(module, "__all__", ()):
            if inspect.ismodule(getattr(module, name)):
                continue
            entry = next(e for e in entries if f"{modname}.{name}" in e.names)
            if entry.home == modname and entry.qualname == f"{modname}.{name}":
                own.append(name)
            elif entry.home == modname:
                pass  # a second name of an object documented on this page (an alias)
            else:
                # relative to the page's module (autosummary refuses the module's own prefix)
                elsewhere.append(entry.qualname[len(modname) + 1:] if modname == "slspy" else entry.qualname)
        lines = [_title(modname), f".. automodule:: {modname}", "   :no-members:", "",
                 f".. currentmodule:: {modname}", ""]
        if own:
            lines += [".. autosummary::", "   :toctree: generated", "   :nosignatures:", ""]
            lines += [f"   {name}" for name in own] + [""]
        if elsewhere:
            lines += ["Also exported here (documented where they live):", "", ".. autosummary::",
                      "   :nosignatures:", ""]
            lines += [f"   ~{name}" for name in elsewhere] + [""]
        _write(os.path.join(folder, f"{modname}.rst"), "\n".join(lines))
    index = [_title("API reference"),
             "Every name in the ``__all__`` of :mod:`slspy` and of its public modules, one page per module.",
             "", ".. toctree::", "   :maxdepth: 1", ""] + [f"   {m}" for m in modules] + [""]
    _write(os.path.join(folder, "index.rst"), "\n".join(index))
    return modules


def _write(path: str, text: str) -> None:
    # rewrite only on change, so that Sphinx's incremental build stays incremental
    if os.path.exists(path):
        with open(path, encoding="utf-8") as handle:
            if handle.read() == text:
                return
    with open(path, "w", encoding="utf-8") as handle:
        handle.write(text)
