"""The layering of slspy.mpc: no import cycle between its modules (imports inside functions count) and files that
hold one concern each (under 600 lines)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

MPC = Path(__file__).resolve().parents[2] / "src" / "slspy" / "mpc"
#: files other engineers own (their own limits apply)
OTHERS = {"formulation.py", "tube.py", "qp.py", "paths.py"}


def _module(path: Path) -> str:
    parts = path.relative_to(MPC.parents[1]).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _graph() -> dict[str, set[str]]:
    """``module -> modules of slspy.mpc it imports`` (anywhere in the file, functions included).

    ``from a.b import c`` is an edge to ``a.b.c`` when that is a module, else to ``a.b``; a submodule's
    implicit import of its package is not counted (the package importing its children is no cycle).
    """
    files = {_module(p): p for p in MPC.rglob("*.py")}
    graph: dict[str, set[str]] = {name: set() for name in files}
    for name, path in files.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{alias.name}" if f"{node.module}.{alias.name}" in files else node.module
                           for alias in node.names]
            graph[name].update(t for t in targets if t in files and t != name)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_no_import_cycle_in_mpc():
    graph = _graph()
    assert "slspy.mpc.controller" in graph and "slspy.mpc.dlmpc.robust" in graph
    assert "slspy.mpc.slsmpc" not in graph["slspy.mpc.controller"]  # the controller receives its SLSMPC
    assert "slspy.mpc.dlmpc.robust" not in graph["slspy.mpc.dlmpc.nominal"]  # the factory and registry choose
    assert _cycle(graph) is None, f"import cycle: {' -> '.join(_cycle(graph))}"


@pytest.mark.parametrize("path", sorted(p.relative_to(MPC).as_posix() for p in MPC.rglob("*.py")
                                        if p.name not in OTHERS or p.parent != MPC))
def test_mpc_files_hold_one_concern(path):
    lines = (MPC / path).read_text(encoding="utf-8").count("\n")
    assert lines < 600, f"{path} has {lines} lines; split it by concern"
