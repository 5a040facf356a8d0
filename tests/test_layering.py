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

SRC = Path(__file__).resolve().parents[1] / "src" / "slspy"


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


if __name__ == "__main__":  # a map of the cycles, for whoever breaks them
    g = import_graph()
    for comp in cycles(g):
        print(len(comp), " -> ".join(a_cycle_through(g, comp)))
        print("   ", sorted(comp))
