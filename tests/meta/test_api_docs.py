"""The API reference: every exported object has a numpydoc docstring with Examples and See Also, the See Also
entries name real objects, and every exported name has a place on the API pages (docs/_api.py writes
them); the source files hold no control characters.

The rule: every exported class and function has an ``Examples`` section (run by tests/meta/test_doctests.py) and a
``See Also`` section naming at least one related public object, unless it is listed in :data:`_NO_NEIGHBOUR`
(an object with nothing to point to). Constants and the version string are exported data, not documented
objects, and are not checked.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import os
import re
import sys
from pathlib import Path

import pytest

import slspy  # noqa: E402
from slspy import LTISystem  # noqa: E402

_DOCS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "docs")
_spec = importlib.util.spec_from_file_location("_slspy_docs_api", os.path.join(_DOCS, "_api.py"))
_api = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = _api  # dataclasses look the module up
_spec.loader.exec_module(_api)

# Exported objects with no neighbour worth a See Also (the rule's exception): none so far.
_NO_NEIGHBOUR: set[str] = set()

# Exported objects still without Examples or See Also: none (every exported object is covered). An entry here
# skips the object; test_pending_names_are_still_pending fails when an entry is no longer needed.
_PENDING: set[str] = set()

_SECTION = re.compile(r"^(?P<name>[A-Z][A-Za-z ]+)\n-{3,}$", re.MULTILINE)
_ENTRIES = re.compile(r"^(?P<names>[A-Za-z_~`:.][^\n:]*?)(?:\s+:\s.*)?$")

ENTRIES = sorted((e for e in _api.exported() if e.is_documentable), key=lambda e: e.qualname)
NAMES = [e.qualname for e in ENTRIES]


def _sections(obj) -> dict[str, str]:
    """The numpydoc sections of ``obj``'s docstring: heading -> body (the text before the first heading is
    ``"Summary"``)."""
    doc = inspect.getdoc(obj) or ""
    parts = _SECTION.split(doc)
    sections = {"Summary": parts[0]}
    for heading, body in zip(parts[1::2], parts[2::2]):
        sections[heading.strip()] = body
    return sections


# numpydoc's sections, in numpydoc's order (Attributes and Methods of a class follow Parameters)
_NUMPYDOC_ORDER = ("Parameters", "Attributes", "Methods", "Returns", "Yields", "Receives", "Other Parameters", "Raises",
                   "Warns", "Warnings", "See Also", "Notes", "References", "Examples")


def _headings(obj) -> list[str]:
    return [h.strip() for h in _SECTION.findall(inspect.getdoc(obj) or "")]


def _see_also_names(body: str) -> list[str]:
    """The object names of a See Also body (``name : description`` and ``name1, name2`` lines, unindented)."""
    names = []
    for line in body.splitlines():
        if not line or line[0].isspace():
            continue
        match = _ENTRIES.match(line)
        if match:
            for item in match.group("names").split(","):
                item = re.sub(r"^:\w+:", "", item.strip()).strip("`").lstrip("~")
                if item:
                    names.append(item)
    return names


def _resolve(name: str, home: str) -> object:
    """Import ``name`` (fully qualified, or relative to the module ``home``)."""
    for candidate in (name, f"{home}.{name}", f"slspy.{name}"):
        parts = candidate.split(".")
        for split in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(".".join(parts[:split]))
            except ImportError:
                continue
            try:
                for attribute in parts[split:]:
                    obj = getattr(obj, attribute)
            except AttributeError:
                break
            return obj
    raise LookupError(name)


def _missing(entry) -> list[str]:
    sections = _sections(entry.obj)
    missing = []
    if "Examples" not in sections or ">>>" not in sections["Examples"]:
        missing.append("Examples")
    if entry.qualname not in _NO_NEIGHBOUR and not _see_also_names(sections.get("See Also", "")):
        missing.append("See Also")
    return missing


def test_the_exported_objects_are_found():
    # the count was 127 exported objects once and has grown; a broken discovery would find a handful
    assert len(ENTRIES) > 150
    assert {"slspy.systems.LTISystem", "slspy.iop.H2", "slspy.sls.Locality", "slspy.codegen.to_c"} <= set(NAMES)
    assert len(set(NAMES)) == len(NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_exported_object_has_examples_and_see_also(name):
    entry = ENTRIES[NAMES.index(name)]
    if name in _PENDING:
        pytest.skip("pending: see _PENDING")
    assert entry.obj.__doc__, f"{name} has no docstring; write a numpydoc docstring"
    missing = _missing(entry)
    assert not missing, (f"the docstring of {name} has no {' and no '.join(missing)} section; add one (numpydoc), "
                         f"or list {name} in _NO_NEIGHBOUR if it has no neighbour for See Also")


@pytest.mark.parametrize("name", NAMES)
def test_see_also_names_real_objects(name):
    entry = ENTRIES[NAMES.index(name)]
    for target in _see_also_names(_sections(entry.obj).get("See Also", "")):
        try:
            _resolve(target, entry.home)
        except LookupError:
            pytest.fail(f"See Also of {name} names {target!r}, which does not import; use the full public name")


@pytest.mark.parametrize("name", NAMES)
def test_docstring_sections_are_numpydoc_in_order(name):
    headings = _headings(ENTRIES[NAMES.index(name)].obj)
    unknown = [h for h in headings if h not in _NUMPYDOC_ORDER]
    assert not unknown, f"{name}: {unknown} are not numpydoc sections (one of {_NUMPYDOC_ORDER})"
    assert len(set(headings)) == len(headings), f"{name}: a section appears twice: {headings}"
    ranks = [_NUMPYDOC_ORDER.index(h) for h in headings]
    assert ranks == sorted(ranks), f"{name}: sections {headings} are not in numpydoc's order {_NUMPYDOC_ORDER}"


def test_pending_names_are_still_pending():
    known = set(NAMES)
    assert _PENDING <= known, f"_PENDING names objects that are not exported: {sorted(_PENDING - known)}"
    done = sorted(e.qualname for e in ENTRIES if e.qualname in _PENDING and not _missing(e))
    assert not done, f"these have Examples and See Also now; remove them from _PENDING: {done}"


def test_every_exported_name_is_on_an_api_page(tmp_path):
    modules = _api.write_pages(str(tmp_path))
    pages = {m: (tmp_path / f"{m}.rst").read_text() for m in modules}
    assert all(f"   {m}" in (tmp_path / "index.rst").read_text() for m in modules)
    for entry in _api.exported():
        short = entry.qualname.rsplit(".", 1)[1]
        assert re.search(rf"^   {re.escape(short)}$", pages[entry.home], re.MULTILINE), (
            f"{entry.qualname} is not in the autosummary of {entry.home}'s page")
        for other in entry.names:
            module = other.rsplit(".", 1)[0]
            if module != entry.home:
                assert entry.qualname.removeprefix("slspy.") in pages[module], (
                    f"{other} is not linked from {module}'s page")


def test_doctests_collect_the_split_modules():
    # the Examples are doctest-checked by tests/meta/test_doctests.py, which walks every module of slspy
    doctest_module = importlib.import_module("test_doctests")
    assert {"slspy.codegen._node_plan", "slspy.systems._networks", "slspy.noise.models"} <= set(
        doctest_module.MODULES)


# -- the source files' characters --------------------------------------------------------------------------------------


SRC = Path(slspy.__file__).parent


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
