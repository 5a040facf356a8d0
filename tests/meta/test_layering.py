"""The import graph of slspy: no cycles, and every top-level package imports only the layers below it.

The graph is built from the source with :mod:`ast`, never by importing: every ``import`` and ``from ... import``
counts, at module level and inside functions alike (a cycle hidden in a function is still a cycle), relative
imports are resolved, ``from package import name`` points at the submodule when ``name`` is one, and the lazy
tables that name modules by strings (``lazy_module("...")``, ``importlib.import_module(...)``, tuples of module
names, ``f"slspy.synthesis.sls.{module}"`` over a table's keys) are edges too. Imports under
``if TYPE_CHECKING:`` never run and are left out.

Importing ``slspy.a.b`` also runs ``slspy/__init__.py`` and ``slspy/a/__init__.py``; those implicit edges to
parent packages are not counted (every module would then sit in one cycle with ``slspy/__init__.py``, which
re-exports the public names). A package's ``__init__`` importing its own submodules is an ordinary edge.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[2] / "src" / "slspy"


# -- the graph ------------------------------------------------------------------------------------------------------


def module_names(root: Path) -> dict[str, Path]:
    """Every module under ``root`` (a package folder) by dotted name; a package is named by its ``__init__``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = [root.name, *path.relative_to(root).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    """ids of the nodes inside ``if TYPE_CHECKING:`` blocks (never run, so never an import edge)."""
    skipped: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else test.attr if isinstance(test, ast.Attribute) else None
            if name == "TYPE_CHECKING":
                for child in node.body:
                    skipped.update(id(n) for n in ast.walk(child))
    return skipped


def _docstring_ids(tree: ast.AST) -> set[int]:
    out = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr) \
                and isinstance(body[0].value, ast.Constant):
            out.add(id(body[0].value))
    return out


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of ``modules`` that module ``name`` (the file ``path``) imports, anywhere in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skipped = _type_checking_nodes(tree)
    is_package = path.name == "__init__.py"
    package = name.split(".") if is_package else name.split(".")[:-1]
    found: set[str] = set()

    def add(target: str) -> None:
        while target and target not in modules:  # `import slspy.a.b.attr` is not a thing, but be safe
            target = target.rpartition(".")[0]
        if target and target != name:
            found.add(target)

    strings: set[str] = set()
    prefixes: set[str] = set()
    docstrings = _docstring_ids(tree)
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in {p.split(".")[0] for p in modules}:
                    add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)] if node.level > 1 else package
                source = ".".join([*base, *(node.module.split(".") if node.module else [])])
            else:
                source = node.module or ""
            if source.split(".")[0] not in {p.split(".")[0] for p in modules}:
                continue
            for alias in node.names:
                sub = f"{source}.{alias.name}"
                add(sub if sub in modules else source)
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in docstrings:
            strings.add(node.value)
        elif isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[0], ast.Constant):
            prefixes.add(str(node.values[0].value))
    for text in strings:  # lazy tables: a string naming a module, or completing an f-string prefix to one
        if "." in text and text in modules:  # the bare package name is also a file format's name
            add(text)
        for prefix in prefixes:
            if prefix + text in modules:
                add(prefix + text)
    return found


def import_graph(root: Path = SRC) -> dict[str, set[str]]:
    """module -> the modules it imports, for every module under ``root``."""
    modules = module_names(root)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components of ``graph`` with more than one node (Tarjan's algorithm, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[frozenset[str]] = []
    counter = 0
    for start in sorted(graph):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.get(start, ()))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            advanced = False
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                    advanced = True
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            if advanced:
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1 or node in graph.get(node, ()):
                    out.append(frozenset(component))
    return sorted(out, key=lambda c: sorted(c))


def a_cycle_through(graph: dict[str, set[str]], component: frozenset[str]) -> list[str]:
    """One closed import path inside ``component`` (for the failure message): a -> b -> ... -> a."""
    start = min(component)
    paths = {start: [start]}
    queue = [start]
    while queue:
        node = queue.pop(0)
        for child in sorted(graph[node] & component):
            if child == start:
                return [*paths[node], start]
            if child not in paths:
                paths[child] = [*paths[node], child]
                queue.append(child)
    return sorted(component)


def unit(module: str) -> str:
    """The top-level package (or module) of ``module``: ``slspy.synthesis.sls.norms`` -> ``synthesis``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


# -- the rules ------------------------------------------------------------------------------------------------------
# Each top-level unit of src/slspy may import only the units listed (besides itself), from the target tree of
# /work/shared/STYLE.md, bottom to top. No unit imports the root package ``slspy`` (its __init__ re-exports
# everything, so that would be a cycle). A new top-level module needs an entry: the test says so.

_NEUTRAL = {"exceptions", "_version", "_lazy", "_validation"}
_BELOW_COMPONENTS = _NEUTRAL | {"fir", "_io"}
_COMPONENTS = {"systems", "noise", "controllers", "simulation"}

ALLOWED: dict[str, set[str]] = {
    # the neutral layers: errors, the version, lazy modules, validation
    "exceptions": set(),
    "_version": set(),
    "_lazy": set(),
    "_validation": {"exceptions"},
    # the FIR layer: the only place for FIR math, under systems, controllers and synthesis
    "fir": {"exceptions", "_validation", "_lazy"},
    # files: paths, atomic writes, the npz/JSON codec and the kind registry; the codec knows the FIR map type (as
    # it knows ndarray) and no class it saves: they register themselves
    "_io": {"exceptions", "_version", "_validation", "_lazy", "fir"},
    # the paper's components
    "systems": {"exceptions", "_validation", "_lazy", "fir"},
    "noise": {"exceptions", "_validation"},
    "controllers": _BELOW_COMPONENTS | {"systems"},
    "simulation": _BELOW_COMPONENTS | {"systems", "noise", "controllers"},
    # closed-loop analysis runs the simulator
    "analysis": _BELOW_COMPONENTS | _COMPONENTS,
    # synthesis designs controllers; it never runs the simulator (nor the analysis built on it)
    "synthesis": _BELOW_COMPONENTS | {"systems", "noise", "controllers"},
    # SLS-MPC on synthesis/core; mpc/controller.py registers its records with the codec (_io)
    "mpc": _BELOW_COMPONENTS | _COMPONENTS | {"analysis", "synthesis"},
    # the top layer of files: load() picks the reader by kind, so it may import every component that saves
    "persistence": _BELOW_COMPONENTS | _COMPONENTS | {"analysis", "synthesis", "mpc"},
    # tools on top of the components and the synthesis
    "testing": _BELOW_COMPONENTS | _COMPONENTS | {"analysis", "synthesis", "mpc"},
    "plotting": _BELOW_COMPONENTS | _COMPONENTS | {"analysis", "synthesis", "mpc"},
    "codegen": _BELOW_COMPONENTS | {"systems", "controllers", "synthesis", "plotting"},
    # the public aliases slspy.sls and slspy.iop of the synthesis packages
    "sls": _NEUTRAL | {"synthesis"},
    "iop": _NEUTRAL | {"synthesis"},
    # the paper's demo, the command line and ``python -m slspy``
    "demo_paper": _BELOW_COMPONENTS | _COMPONENTS | {"analysis", "synthesis", "mpc", "sls", "iop"},
    "cli": _BELOW_COMPONENTS | _COMPONENTS | {"analysis", "synthesis", "mpc", "persistence", "plotting", "codegen",
                                              "sls", "iop", "demo_paper"},
    "__main__": {"cli"},
    # the package itself: the curated public names
    "slspy": _BELOW_COMPONENTS | _COMPONENTS | {"analysis", "synthesis", "mpc", "persistence", "testing",
                                                "plotting", "codegen", "sls", "iop"},
}

# Inside synthesis: sls/ and iop/ are siblings on core/; core/ and the shared base know neither.
_SYNTHESIS_SIBLINGS = ("slspy.synthesis.sls", "slspy.synthesis.iop")
_SYNTHESIS_SHARED = ("slspy.synthesis.core", "slspy.synthesis.base", "slspy.synthesis.result")

#: Strongly connected components that other branches are breaking right now (by module names). The lead empties
#: this after merging them; a cycle that is not listed here, or that grew, fails the test.
_KNOWN_CYCLES: list[frozenset[str]] = []

#: Layer violations owned by other branches, as (importer, imported) modules; emptied by the lead after merging.
_KNOWN_VIOLATIONS: set[tuple[str, str]] = set()


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph()


def test_the_import_graph_has_no_cycle(graph):
    """No cycle, counting imports inside functions and lazy tables; the cycles other branches own are listed."""
    found = cycles(graph)
    new = [c for c in found if c not in _KNOWN_CYCLES]
    message = "\n".join(f"  {' -> '.join(a_cycle_through(graph, c))}   (component: {sorted(c)})" for c in new)
    assert not new, f"import cycles (break them; a lazy import inside a function is still an edge):\n{message}"


def test_the_known_cycles_are_still_there(graph):
    """A known cycle that is gone must leave the allow-list, so that it cannot come back unnoticed."""
    found = cycles(graph)
    gone = [sorted(c) for c in _KNOWN_CYCLES if c not in found]
    assert not gone, f"these cycles are broken now: remove them from _KNOWN_CYCLES: {gone}"


def test_every_unit_imports_only_the_layers_below_it(graph):
    units = {unit(m) for m in graph}
    assert units <= set(ALLOWED), f"give the new top-level modules a rule in ALLOWED: {sorted(units - set(ALLOWED))}"
    problems = []
    for module, imported in sorted(graph.items()):
        for target in sorted(imported):
            if unit(target) == unit(module) and target != "slspy":
                continue
            if unit(target) not in ALLOWED[unit(module)] and (module, target) not in _KNOWN_VIOLATIONS:
                problems.append(f"  {module} imports {target} ({unit(module)} may import "
                                f"{sorted(ALLOWED[unit(module)]) or 'nothing of slspy'})")
    assert not problems, "import order violated:\n" + "\n".join(problems)


def test_synthesis_siblings_do_not_import_each_other(graph):
    problems = []
    for module, imported in sorted(graph.items()):
        for target in imported:
            for a in _SYNTHESIS_SIBLINGS:
                if module.startswith(a) and any(target.startswith(b) for b in _SYNTHESIS_SIBLINGS if b != a):
                    problems.append(f"  {module} imports its sibling's {target}")
                if module.startswith(_SYNTHESIS_SHARED) and target.startswith(a):
                    problems.append(f"  {module} (shared synthesis layer) imports {target}")
    assert not problems, "synthesis layering violated:\n" + "\n".join(problems)


def test_the_known_violations_are_still_there(graph):
    gone = sorted(pair for pair in _KNOWN_VIOLATIONS if pair[1] not in graph.get(pair[0], ()))
    assert not gone, f"these imports are gone: remove them from _KNOWN_VIOLATIONS: {gone}"


#: Error and warning classes still defined outside slspy/exceptions.py by files other branches own (module, class);
#: each file should import the class from slspy.exceptions instead (one line), then the lead empties this.
_KNOWN_STRAY_EXCEPTIONS: set[tuple[str, str]] = set()


def test_every_error_and_warning_class_lives_in_slspy_exceptions():
    """Public ``...Error`` / ``...Warning`` classes live in one hierarchy; internal signals (``PathDeclined``,
    ``_Stalled``, ...) that never reach a user stay with the code that raises and catches them."""
    import slspy.exceptions

    hierarchy = {name for name in slspy.exceptions.__all__}
    stray = set()
    for name, path in module_names(SRC).items():
        if name == "slspy.exceptions":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ClassDef) and node.name.endswith(("Error", "Warning")):
                bases = {b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases}
                if bases & (hierarchy | {"Exception", "Warning", "UserWarning", "ValueError", "RuntimeError"}):
                    stray.add((name, node.name))
    assert stray == _KNOWN_STRAY_EXCEPTIONS, f"define these in slspy/exceptions.py: {sorted(stray)}"
    for name in ("LocalityWarning", "HorizonWarning", "NodeProcessError"):
        assert name in hierarchy
    from slspy.synthesis.sls import HorizonWarning

    assert HorizonWarning is slspy.exceptions.HorizonWarning  # re-exported where it was
    assert issubclass(slspy.exceptions.NodeProcessError, (slspy.exceptions.SLSpyError, RuntimeError))
    assert issubclass(slspy.exceptions.LocalityWarning, slspy.exceptions.DegenerateProblemWarning)
    assert issubclass(HorizonWarning, slspy.exceptions.TruncationWarning)


# -- the checker checks itself -------------------------------------------------------------------------------------


def test_the_cycle_finder_on_a_small_graph():
    tiny = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": {"e"}, "e": {"d"}, "f": {"a"}, "g": {"g"}, "h": set()}
    assert cycles(tiny) == [frozenset("abc"), frozenset("de"), frozenset("g")]
    path = a_cycle_through(tiny, frozenset("abc"))
    assert path[0] == path[-1] == "a" and set(path) == set("abc")
    assert all(b in tiny[a] for a, b in zip(path, path[1:]))
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []  # a chain is no cycle
    # a long chain closed at its end: the iterative search needs no recursion
    chain = {str(k): {str(k + 1)} for k in range(5000)}
    chain["5000"] = {"0"}
    assert cycles(chain) == [frozenset(chain)]


def test_the_graph_builder_sees_every_kind_of_import(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "from pkg import top as top\n",
        "top.py": "def f():\n    from pkg.sub import leaf\n",  # inside a function: `leaf` is a submodule
        "low.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import pkg.top\nX = 1\n",
        "lazy.py": "import importlib\nT = {'leaf': 1}\nM = ('pkg.low',)\n"
                   "def g(n):\n    return importlib.import_module(f'pkg.sub.{n}')\n",
        "sub/__init__.py": "from .leaf import VALUE\n",  # relative, to a name inside a submodule
        "sub/leaf.py": "from .. import low\nfrom ..low import X\nimport pkg.sub\n",
    }
    for name, text in files.items():
        (pkg / name).write_text(text)
    g = import_graph(pkg)
    assert g["pkg"] == {"pkg.top"}
    assert g["pkg.top"] == {"pkg.sub.leaf"}
    assert g["pkg.low"] == set()  # under TYPE_CHECKING: never runs
    assert g["pkg.lazy"] == {"pkg.low", "pkg.sub.leaf"}  # a tuple of module names, an f-string over a table's keys
    assert g["pkg.sub"] == {"pkg.sub.leaf"}
    assert g["pkg.sub.leaf"] == {"pkg.low", "pkg.sub"}
    assert cycles(g) == [frozenset({"pkg.sub", "pkg.sub.leaf"})]


def test_the_graph_of_slspy_holds_known_edges(graph):
    """Edges that exist in the source, of each kind (moved from tests/meta/test_framework.py and extended)."""
    assert unit("slspy.exceptions") in {unit(m) for m in graph["slspy.systems.lti"]}
    assert "simulation" not in {unit(m) for m in graph["slspy.systems.lti"]}
    assert {unit(m) for m in graph["slspy.simulation.simulator"]} >= {"controllers", "noise", "systems"}
    assert "slspy._validation" in graph["slspy.controllers.base"]  # `from slspy import _validation`
    assert "slspy.synthesis.sls.two_blend" in graph["slspy.sls"]  # the lazy workflow table
    assert "slspy.mpc.controller" in graph["slspy.persistence"]  # the kind modules, imported on first need
    assert "slspy._io.codec" in graph["slspy.controllers.base"]  # save() imports the codec inside the method


def test_import_slspy_loads_no_heavy_dependency():
    """cvxpy, matplotlib, dask and clarabel load on first use, never with ``import slspy``."""
    code = ("import sys, slspy; heavy = ('cvxpy', 'matplotlib', 'dask', 'clarabel'); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=_subprocess_env())
    assert out.stdout.strip() == "[]", out.stdout + out.stderr


def _subprocess_env() -> dict[str, str]:
    import os

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(SRC.parent), *filter(None, [env.get("PYTHONPATH")])])
    return env


if __name__ == "__main__":  # a map of the cycles, for whoever breaks them
    g = import_graph()
    for comp in cycles(g):
        print(len(comp), " -> ".join(a_cycle_through(g, comp)))
        print("   ", sorted(comp))
