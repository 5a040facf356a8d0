"""The H-infinity package (slspy.synthesis.sls.hinf): one-way imports, files of one concern, the reduction object."""

import ast
from pathlib import Path

import numpy as np
import pytest

import slspy
from slspy.sls import SLS, HInf, Locality

HINF = Path(slspy.__file__).parent / "synthesis" / "sls" / "hinf"
PACKAGE = "slspy.synthesis.sls.hinf"


def _edges(root: Path = HINF) -> dict[str, set[str]]:
    """module -> the hinf modules it imports, counting imports written inside functions."""
    edges = {}
    for path in sorted(root.glob("*.py")):
        if path.stem == "__init__":
            continue
        found = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for name in names:
                if name.startswith(PACKAGE + "."):
                    found.add(name[len(PACKAGE) + 1:].split(".")[0])
                elif name == PACKAGE:
                    found.add("__init__")
        edges[path.stem] = found
    return edges


def test_the_hinf_modules_import_one_way_counting_imports_inside_functions():
    edges = _edges()
    assert "__init__" not in set().union(*edges.values()), "a module imports the package itself"
    state: dict[str, int] = {}
    cycles = []

    def visit(node, stack):
        state[node] = 1
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, stack + [nxt])
        state[node] = 2

    for module in edges:
        if module not in state:
            visit(module, [module])
    assert not cycles, cycles


def test_the_cycle_check_sees_an_import_inside_a_function(tmp_path):
    # the checker must notice an import written inside a function
    (tmp_path / "a.py").write_text(f"def f():\n    from {PACKAGE}.b import x\n")
    (tmp_path / "b.py").write_text(f"from {PACKAGE}.a import f\n")
    edges = _edges(tmp_path)
    assert edges == {"a": {"b"}, "b": {"a"}}


def test_every_hinf_module_holds_at_most_600_lines():
    sizes = {p.name: len(p.read_text(encoding="utf-8").splitlines()) for p in HINF.glob("*.py")}
    assert sizes and max(sizes.values()) <= 600, sizes


def test_no_hinf_module_imports_a_private_name_of_another():
    bad = []
    for path in HINF.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("slspy"):
                bad += [f"{path.name}: {node.module}.{a.name}" for a in node.names if a.name.startswith("_")]
    assert not bad, bad


def test_the_reduction_applies_and_inverts_against_an_independent_solve():
    """apply: the reduced map parametrizes the achievable maps; invert: y = 0 gives v_0, which meets E v = e.

    The equations are checked with the problem's own sparse E (not the reduction's), and the map of y = 0 with
    the module's sampled map recomputed here.
    """
    from slspy.synthesis.sls.hinf import HInfReduction

    alg = SLS(horizon=4) + HInf() + Locality(d=2)
    problem = alg.make_problem(slspy.systems.chain(n=5))
    reduction = HInfReduction()
    assert reduction.accepts(problem) is None
    red = reduction.apply(problem)
    E, e = problem.stacked_equalities()
    rng = np.random.default_rng(0)
    y = rng.standard_normal(red.J.shape[1])
    v = red.v0 + red.N @ y
    assert np.abs(E @ v - e).max() <= 1e-9 * max(1.0, np.abs(e).max())
    M, c, _ = problem.objectives[0].sampled_map(problem.variables)
    assert np.allclose(red.J @ y + red.g0, M @ v + c, rtol=1e-12, atol=1e-12)
    reduction.invert(problem, red, y)
    assert np.array_equal(problem.variables.solved_vector, v)
    # the upper bound is the exact norm of that map: a dense frequency grid from below, within 1e-6
    G = (red.J @ y + red.g0).reshape(red.shape)
    w = np.linspace(0.0, np.pi, 20001)
    grid = max(np.linalg.norm(np.tensordot(np.exp(-1j * wk * np.arange(G.shape[0])), G, axes=1), 2) for wk in w)
    assert reduction.upper(red, y) == pytest.approx(grid, rel=1e-6)
    assert reduction.upper(red, y) >= grid * (1 - 1e-12)


def test_the_reduction_refuses_what_it_cannot_reduce():
    from slspy.sls import H2
    from slspy.synthesis.sls.hinf import HInfReduction

    problem = (SLS(horizon=4) + H2()).make_problem(slspy.systems.chain(n=4))
    assert "declares no sampled_map" in HInfReduction().accepts(problem)
