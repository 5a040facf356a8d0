"""The achievability-and-locality kernel (synthesis/core): its equations against the equations written out here.

Every check evaluates the kernel's ``E v - e`` at random decision vectors and
compares it with the closed-loop maps' equations computed directly with
numpy (state feedback, both output-feedback sides, the IOP images), and the
locality supports with a brute-force graph search (scipy.sparse.csgraph
shortest paths) or plain integer matrix powers.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import shortest_path

from slspy.exceptions import DimensionError
from slspy.mpc import locality_masks
from slspy.mpc.formulation import boolean_power as mpc_boolean_power
from slspy.synthesis.core.achievability import (
    Equation,
    Term,
    VariableLayout,
    build_equations,
    column_equations,
    iop_image_equations,
    output_feedback_equations,
    row_footprint,
    state_feedback_equations,
)
from slspy.synthesis.core.locality import boolean_power, locality_patterns, locality_support


def _maps(masks, v):
    """The maps ``(taps, rows, cols)`` holding ``v`` on their masks (C order, map by map)."""
    out, offset = {}, 0
    for name, mask in masks.items():
        full = np.zeros(mask.size)
        k = int(mask.sum())
        full[np.flatnonzero(mask.ravel())] = v[offset : offset + k]
        out[name] = full.reshape(mask.shape)
        offset += k
    return out


def _plant(rng, n, m, p):
    A = rng.standard_normal((n, n)) * (rng.random((n, n)) < 0.6)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n))


def _masks(rng, T, shapes, proper=()):
    masks = {name: rng.random((T + 1, *shape)) < 0.7 for name, shape in shapes.items()}
    for name in masks:
        if name not in proper:
            masks[name][0] = False
    return masks


def _shift(F, k):
    """``F[tau + k]`` for ``tau = 0..taps-1`` (zero outside)."""
    out = np.zeros_like(F)
    if k >= 0:
        out[: F.shape[0] - k] = F[k:]
    else:
        out[-k:] = F[: F.shape[0] + k]
    return out


@pytest.mark.parametrize("seed", range(4))
def test_state_feedback_equations_are_the_closed_loop_recursion(seed):
    rng = np.random.default_rng(seed)
    n, m, T = 4, 2, 5
    A, B2, _ = _plant(rng, n, m, 1)
    masks = _masks(rng, T, {"x": (n, n), "u": (m, n)})
    eqs = build_equations(VariableLayout.from_masks(masks), state_feedback_equations(A, B2, T))
    v = rng.standard_normal(eqs.E.shape[1])
    P = _maps(masks, v)
    want = _shift(P["x"], 1) - np.einsum("ab,tbj->taj", A, P["x"]) - np.einsum("ab,tbj->taj", B2, P["u"])
    want[0] -= np.eye(n)
    np.testing.assert_allclose(eqs.E @ v - eqs.e, want.ravel(), rtol=0, atol=1e-12)
    # every row's label is its (equation, tau, i, j)
    rows = np.arange(eqs.E.shape[0])
    lab = eqs.labels(rows)
    np.testing.assert_array_equal(lab[:, 1:], np.stack(np.unravel_index(rows, (T + 1, n, n)), axis=1))


@pytest.mark.parametrize("seed", range(4))
def test_output_feedback_equations_are_both_sides(seed):
    rng = np.random.default_rng(10 + seed)
    n, m, p, T = 4, 2, 3, 4
    A, B2, C2 = _plant(rng, n, m, p)
    masks = _masks(rng, T, {"xx": (n, n), "ux": (m, n), "xy": (n, p), "uy": (m, p)}, proper=("uy",))
    eqs = build_equations(VariableLayout.from_masks(masks), output_feedback_equations(A, B2, C2, T))
    v = rng.standard_normal(eqs.E.shape[1])
    P = _maps(masks, v)
    left = lambda M, F: np.einsum("ab,tbj->taj", M, F)  # noqa: E731
    right = lambda F, M: np.einsum("tib,bc->tic", F, M)  # noqa: E731
    want = [
        _shift(P["xx"], 1) - left(A, P["xx"]) - left(B2, P["ux"]),
        _shift(P["xy"], 1) - left(A, P["xy"]) - left(B2, P["uy"]),
        _shift(P["xx"], 1) - right(P["xx"], A) - right(P["xy"], C2),
        _shift(P["ux"], 1) - right(P["ux"], A) - right(P["uy"], C2),
    ]
    want[0][0] -= np.eye(n)
    want[2][0] -= np.eye(n)
    for q in range(4):
        E, e = eqs.part(q)
        np.testing.assert_allclose(E @ v - e, want[q].ravel(), rtol=0, atol=1e-12)
    assert eqs.label(int(eqs.offsets[3]) + 2 * m * n + 1 * n + 3) == (3, 2, 1, 3)


@pytest.mark.parametrize("name", ["X", "W", "Z"])
def test_iop_images_are_the_fir_products(name):
    rng = np.random.default_rng(3)
    L, p, m, T = 3, 2, 3, 4
    G = rng.standard_normal((L, p, m))
    mask = rng.random((T + 1, m, p)) < 0.8
    eq = iop_image_equations(G, T, name)
    eqs = build_equations(VariableLayout.from_masks({"Y": mask}), [eq])
    v = rng.standard_normal(eqs.E.shape[1])
    Y = _maps({"Y": mask}, v)["Y"]

    def conv(F, H):  # the exact FIR product, written out
        out = np.zeros((F.shape[0] + H.shape[0] - 1, F.shape[1], H.shape[2]))
        for a in range(F.shape[0]):
            for b in range(H.shape[0]):
                out[a + b] += F[a] @ H[b]
        return out

    if name == "X":
        want = conv(G, Y)
        want[0] += np.eye(p)
    elif name == "Z":
        want = conv(Y, G)
        want[0] += np.eye(m)
    else:
        want = conv(conv(G, Y), G)
        want[:L] += G
    np.testing.assert_allclose(eqs.E @ v + eqs.e, want.ravel(), rtol=0, atol=1e-12)


def test_a_general_term_with_a_lag_and_a_scale():
    """``2 L Var[tau - 1] R = RHS``: the kernel's general form."""
    rng = np.random.default_rng(5)
    Lm, Rm = rng.standard_normal((3, 2)), rng.standard_normal((4, 2))
    mask = rng.random((4, 2, 4)) < 0.7
    rhs = rng.standard_normal((5, 3, 2)).ravel()
    eqs = build_equations(VariableLayout.from_masks({"V": mask}),
                          [Equation("g", (3, 2), 5, (Term("V", left=Lm, right=Rm, shift=-1, scale=2.0),), rhs)])
    v = rng.standard_normal(eqs.E.shape[1])
    V = _maps({"V": mask}, v)["V"]
    want = np.zeros((5, 3, 2))
    for tau in range(1, 5):
        want[tau] = 2.0 * Lm @ V[tau - 1] @ Rm
    np.testing.assert_allclose(eqs.E @ v - eqs.e, want.ravel() - rhs, rtol=0, atol=1e-12)


def test_column_equations_are_the_columns_of_the_state_feedback_equations():
    rng = np.random.default_rng(7)
    n, m, T = 5, 2, 4
    A, B2, _ = _plant(rng, n, m, 1)
    masks = _masks(rng, T, {"x": (n, n), "u": (m, n)})
    full = build_equations(VariableLayout.from_masks(masks), state_feedback_equations(A, B2, T))
    x_pattern = sp.csc_array(masks["x"].any(axis=0).astype(float))
    u_pattern = sp.csc_array(masks["u"].any(axis=0).astype(float))
    footprint = row_footprint(sp.csr_array(A), sp.csr_array(B2), x_pattern, u_pattern)
    v = rng.standard_normal(full.E.shape[1])
    P = _maps(masks, v)
    for j in range(n):
        sx = [np.flatnonzero(masks["x"][t][:, j]) for t in range(T + 1)]
        su = [np.flatnonzero(masks["u"][t][:, j]) for t in range(T + 1)]
        E, e, labels = column_equations(A, B2, sx, su, j, T)
        # the column's unknowns interleaved by tau: x[1], u[1], x[2], ...
        vj = np.concatenate([np.concatenate([P["x"][t][sx[t], j], P["u"][t][su[t], j]]) for t in range(1, T + 1)])
        residual = (full.E @ v - full.e).reshape(T + 1, n, n)[:, :, j]
        np.testing.assert_allclose(E @ vj - e, [residual[tau, node] for tau, node in labels], rtol=0, atol=1e-12)
        # the rows left out are structurally empty, and all rows touched lie in the column's footprint
        kept = {(tau, node) for tau, node in labels}
        for tau in range(T + 1):
            for node in range(n):
                if (tau, node) not in kept:
                    assert residual[tau, node] == 0.0
        nodes = {node for _, node in labels}
        assert nodes <= set(footprint.indices[footprint.indptr[j] : footprint.indptr[j + 1]].tolist())


def _hops_by(tau, comm_speed, act_delay):
    return max(0, int(np.floor(comm_speed * (tau - act_delay) + 1e-9)))


@pytest.mark.parametrize("d", [1, 2, 3, 5])
@pytest.mark.parametrize("comm_speed,act_delay", [(1.0, 0.0), (2.0, 0.0), (0.5, 0.0), (1.0, 2.0), (2.0, 1.0)])
def test_locality_patterns_are_graph_distances(d, comm_speed, act_delay):
    rng = np.random.default_rng(d)
    n, m, T = 12, 3, 8
    C = (rng.random((n, n)) < 0.15) | np.eye(n, dtype=bool)  # self-loops: walks of length <= k
    B2 = (rng.random((n, m)) < 0.3).astype(float)
    dist = shortest_path(sp.csr_array(C.astype(float)), directed=True, unweighted=True)
    px, pu = locality_patterns(C, B2, horizon=T, d=d, comm_speed=comm_speed, act_delay=act_delay)
    for tau in range(1, T + 1):
        want_x = (dist <= _hops_by(tau, comm_speed, act_delay)) & (dist <= d - 1)
        np.testing.assert_array_equal(px[tau - 1].toarray(), want_x)
        np.testing.assert_array_equal(pu[tau - 1].toarray(), (B2.T != 0).astype(int) @ want_x > 0)


@pytest.mark.parametrize("power", [0, 1, 2, 5, 11, 40, 10**6])
def test_the_boolean_power_is_the_integer_power(power):
    """Without self-loops powers shrink or cycle (no fixed point to stop at): the integer walk counts decide."""
    rng = np.random.default_rng(power % 97)
    n = 9
    C = rng.random((n, n)) < 0.2
    want, base, k = np.eye(n, dtype=bool), C.copy(), power
    while k:  # dense integer products, clipped to 0/1: binary exponentiation
        if k & 1:
            want = (want.astype(np.int64) @ base.astype(np.int64)) > 0
        base = (base.astype(np.int64) @ base.astype(np.int64)) > 0
        k >>= 1
    if power <= 40:  # and walk by walk for the small powers
        walk = np.eye(n, dtype=bool)
        for _ in range(power):
            walk = (walk.astype(np.int64) @ C.astype(np.int64)) > 0
        np.testing.assert_array_equal(walk, want)
    np.testing.assert_array_equal(boolean_power(C, power).toarray(), want)


@pytest.mark.parametrize("d", [1, 2, 3, 4, 10**6])
def test_mpc_masks_are_the_toolbox_pattern_with_self_loops(d):
    """locality_masks (d-hop, (|A|+I)^(d-1)) = the toolbox support on |A| + I once information has covered it."""
    rng = np.random.default_rng(1)
    n, m = 10, 3
    A = rng.standard_normal((n, n)) * (rng.random((n, n)) < 0.2)
    B2 = rng.standard_normal((n, m)) * (rng.random((n, m)) < 0.4)
    mask_x, mask_u = locality_masks(A, B2, d)
    dist = shortest_path(sp.csr_array((A != 0).astype(float)), directed=True, unweighted=True)
    np.testing.assert_array_equal(mask_x.toarray() != 0, dist <= d - 1)
    np.testing.assert_array_equal(mask_u.toarray() != 0, (B2.T != 0).astype(int) @ (dist <= d - 1) > 0)
    T = min(d, n + 1)
    px, pu = locality_patterns(abs(A) + np.eye(n), B2, horizon=T, d=d, comm_speed=1.0, act_delay=0.0)
    np.testing.assert_array_equal(px[-1].toarray(), mask_x.toarray() != 0)
    np.testing.assert_array_equal(pu[-1].toarray(), mask_u.toarray() != 0)
    np.testing.assert_array_equal(locality_support(A, d, self_loops=True).toarray(), mask_x.toarray() != 0)
    forwarded = mpc_boolean_power(sp.csr_array(abs(A) + np.eye(n)), d - 1)
    assert forwarded.dtype == np.float64 and set(np.unique(forwarded.data)) <= {1.0}
    np.testing.assert_array_equal(forwarded.toarray() != 0, dist <= d - 1)


def test_the_mpc_response_equations_on_column_major_supports():
    """The recipe of the module docstring for SLS-MPC: Phi_x[0] = I, Phi_x[k+1] = A Phi_x[k] + B2 Phi_u[k]."""
    from slspy.mpc.formulation import Support

    rng = np.random.default_rng(0)
    n, m, T = 5, 2, 4
    A = rng.standard_normal((n, n)) * (rng.random((n, n)) < 0.4) + np.eye(n)
    B2 = rng.standard_normal((n, m))
    mask_x, mask_u = locality_masks(A, B2, 2)
    layout = VariableLayout.from_taps({"x": (n, n), "u": (m, n)}, {"x": [mask_x] * (T + 1), "u": [mask_u] * (T + 1)},
                                      taps=T + 1, strictly_proper=(), order="F")
    sx = Support.of(mask_x)  # MPC's masked vector: a tap's entries column-major
    np.testing.assert_array_equal(layout["x"].row[: sx.size], sx.rows)
    np.testing.assert_array_equal(layout["x"].col[: sx.size], sx.cols)
    eqs = build_equations(layout, [
        Equation("x0", (n, n), 1, (Term("x"),), np.eye(n).ravel()),
        Equation("dynamics", (n, n), T, (Term("x", shift=1), Term("x", left=A, scale=-1.0),
                                         Term("u", left=B2, scale=-1.0))),
    ])
    v = rng.standard_normal(layout.n_unknowns)
    X, U = np.zeros((T + 1, n, n)), np.zeros((T + 1, m, n))
    X[layout["x"].tau, layout["x"].row, layout["x"].col] = v[layout["x"].ids]
    U[layout["u"].tau, layout["u"].row, layout["u"].col] = v[layout["u"].ids]
    residual = eqs.E @ v - eqs.e
    np.testing.assert_allclose(residual[: n * n], (X[0] - np.eye(n)).ravel(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(residual[n * n:], (X[1:] - A @ X[:-1] - B2 @ U[:-1]).ravel(), rtol=0, atol=1e-12)
    assert np.all(mask_x.toarray()[X[2] != 0])  # the unknowns sit on the support only


# -- the dense per-column entry point and the MPC builders on the kernel ------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dense_equations_equal_the_sparse_assembly_and_the_equations_written_out(seed):
    """dense_equations (small local systems) = build_equations, and E v - e is the equation evaluated by numpy."""
    from slspy.synthesis.core.achievability import Block
    from slspy.synthesis.core.achievability_dense import dense_equations

    rng = np.random.default_rng(seed)
    n, m, T = 5, 2, 4
    A, B2, _ = _plant(rng, n, m, 1)
    R = rng.standard_normal((n, 3))
    # a sparse column map (generic path), a full tap-major column map (the one-block-per-tap path) and a
    # (m, n) map with a right factor
    masks = {"x": rng.random((T + 1, n, 1)) < 0.7, "u": rng.random((T + 1, m, n)) < 0.7}
    layout = VariableLayout.from_masks(masks)
    full = Block("f", (n, 1), T + 1, np.repeat(np.arange(1, T + 1), n), np.tile(np.arange(n), T),
                 np.zeros(n * T, dtype=np.int64), layout.n_unknowns + np.arange(n * T))
    layout = VariableLayout({**layout.blocks, "f": full}, layout.n_unknowns + n * T)
    eqs = [Equation("col", (n, 1), T, (Term("x", shift=1), Term("x", left=A, scale=-1.0),
                                       Term("f", left=A, shift=2, scale=0.5), Term("f", left=sp.csr_array(B2 @ B2.T))),
                    rng.standard_normal(T * n)),
           Equation("right", (m, 3), T + 1, (Term("u", right=R, shift=-1, scale=2.0),
                                             Term("u", left=B2.T @ B2, right=R)))]
    E, e = dense_equations(layout, eqs)
    sparse = build_equations(layout, eqs)
    np.testing.assert_allclose(E, sparse.E.toarray(), rtol=1e-15, atol=0)
    np.testing.assert_array_equal(e, sparse.e)
    v = rng.standard_normal(layout.n_unknowns)
    maps = {}
    for name, block in layout.blocks.items():
        F = np.zeros((block.taps, *block.shape))
        F[block.tau, block.row, block.col] = v[block.ids]
        maps[name] = F
    X, F, U = maps["x"], maps["f"], maps["u"]
    want0 = (_shift(X, 1) - A @ X + 0.5 * A @ _shift(F, 2) + (B2 @ B2.T) @ F)[:T].ravel() - eqs[0].rhs
    want1 = (2.0 * _shift(U, -1) @ R + (B2.T @ B2) @ U @ R).ravel()
    np.testing.assert_allclose(E @ v - e, np.concatenate([want0, want1]), rtol=0, atol=1e-12)
    with pytest.raises(DimensionError, match="left factor"):
        dense_equations(layout, [Equation("bad", (n, 1), T, (Term("u", left=A),))])


def test_dlmpc_column_system_is_the_column_recursion_on_its_footprint():
    """column_system: E y - b is X_{k+1} - A X_k - B2 U_k (X_1 = e_j) on the rows R, written out with numpy."""
    from slspy.mpc.dlmpc.columns import ColumnData, _supports
    from slspy.mpc.plants import pendulum_chain

    plant = pendulum_chain(6)
    A, B2 = plant.A.toarray() if sp.issparse(plant.A) else np.asarray(plant.A), np.asarray(
        plant.B2.toarray() if sp.issparse(plant.B2) else plant.B2)
    M, Mu = _supports(sp.csr_array(A), sp.csr_array(B2), 2)
    data = ColumnData(sp.csc_array(M), sp.csc_array(Mu), sp.csc_array(A), sp.csc_array(B2))
    rng = np.random.default_rng(3)
    n = A.shape[0]
    for T in (2, 3, 5):
        for j in (0, 5, n - 1):
            E, b, Mj, Uj = data.system(j, T)
            rows = data.local(j)[2]
            y = rng.standard_normal(E.shape[1])
            X = [np.eye(n)[:, j]] + [np.zeros(n) for _ in range(T - 1)]
            U = [np.zeros(B2.shape[1]) for _ in range(T - 1)]
            for k in range(T - 1):
                X[k + 1][Mj] = y[k * Mj.size:(k + 1) * Mj.size]
                U[k][Uj] = y[(T - 1) * Mj.size + k * Uj.size:(T - 1) * Mj.size + (k + 1) * Uj.size]
            want = np.concatenate([(X[k + 1] - A @ X[k] - B2 @ U[k])[rows] for k in range(T - 1)])
            np.testing.assert_allclose(E @ y - b, want, rtol=0, atol=1e-12)


# -- one kernel: the MPC builders call it, nobody else assembles the rows or powers a boolean matrix ---------------

_SRC = Path(__file__).resolve().parents[3] / "src" / "slspy"
_KERNEL_ENTRIES = {"build_equations", "dense_equations", "state_feedback_equations", "column_equations"}
#: every builder of MPC's achievability equations, and the kernel entry point it reaches
_MPC_BUILDERS = [
    ("mpc/dlmpc/columns.py", "_column_achievability"),  # DLMPC, nominal and robust: one column on its footprint
    ("mpc/centralized/achievability.py", "_full"),  # centralized, Phi_x as variables
    ("mpc/centralized/achievability.py", "_condensed"),  # centralized, Phi_x eliminated (through _step_operators)
    ("mpc/centralized/subspaces.py", "_NominalSubspaces"),  # the robust problems' nominal column, per column
]
#: the names the A and B2 blocks of the dynamics go by in the MPC modules
_DYNAMICS = {"A", "B", "B2", "A_RM", "B_RU", "Acsc", "Bcsc", "LA", "LB"}


def _tree(rel):
    return ast.parse((_SRC / rel).read_text(encoding="utf-8"))


def _calls(node):
    out = set()
    for sub in ast.walk(node):
        if isinstance(sub, ast.Call):
            f = sub.func
            out.add(f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else "")
    return out


def _reaches_kernel(tree, name, seen=None):
    """Whether the function or class ``name`` of the module calls a kernel entry, directly or via a local helper."""
    seen = set() if seen is None else seen
    seen.add(name)
    defs = {d.name: d for d in tree.body if isinstance(d, (ast.FunctionDef, ast.ClassDef))}
    called = _calls(defs[name])
    return bool(called & _KERNEL_ENTRIES) or any(_reaches_kernel(tree, c, seen) for c in called
                                                 if c in defs and c not in seen)


@pytest.mark.parametrize("rel,name", _MPC_BUILDERS)
def test_the_mpc_achievability_builders_call_the_kernel(rel, name):
    assert _reaches_kernel(_tree(rel), name), f"{rel}::{name} builds achievability equations without the kernel"


def _own_assembly(tree):
    """Lines that assemble dynamics rows by hand: ``E[...] = -A_RM`` (dense blocks) or ``left_map(A, ...)``."""
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Subscript) for t in node.targets):
            v = node.value
            if isinstance(v, ast.UnaryOp) and isinstance(v.op, ast.USub) and isinstance(v.operand, ast.Name) \
                    and v.operand.id in _DYNAMICS:
                bad.append(node.lineno)
        if isinstance(node, ast.Call) and _calls(node) & {"left_map"} and node.args:
            first = node.args[0]
            if isinstance(first, ast.Name) and first.id in _DYNAMICS:
                bad.append(node.lineno)
    return bad


def test_no_mpc_module_assembles_the_achievability_rows_itself():
    """No ``Phi[k+1] - A Phi[k] - B2 Phi_u[k]`` rows written by hand under mpc/: dense blocks or A/B2 operators.

    (Trajectory simulations and response recursions -- ``x(k+1) = A x(k) + B2 u(k)``, the tubes, the terminal
    set's closed-loop powers -- are not equations and are not policed here.) The checker is checked on the
    two hand assemblies it replaced.
    """
    offenders = {}
    for path in sorted((_SRC / "mpc").rglob("*.py")):
        rel = path.relative_to(_SRC).as_posix()
        lines = _own_assembly(_tree(rel))
        if lines:
            offenders[rel] = lines
    assert not offenders, f"assemble these rows with slspy.synthesis.core.achievability instead: {offenders}"
    old_dense = "E = np.zeros((9, 6))\nfor k in range(3):\n    E[r, k:k + 2] = -A_RM\n"
    old_sparse = "LA, LB = left_map(A, sx), left_map(B2, su)\n"
    assert _own_assembly(ast.parse(old_dense)) == [3] and _own_assembly(ast.parse(old_sparse)) == [1, 1]


#: names of boolean-power helpers (a second copy of synthesis/core/locality.py's)
_POWER_NAME = re.compile(r"bool\w*pow|pow\w*bool|^_?hops$|^_?reach$")
#: functions that repeat boolean products but are not a locality support, each with its reason
_POWER_ALLOWED = {
    # shortest-path lengths per entry (a breadth-first search on the graph), not a support; see the report of
    # the kernel wiring: it could be written on boolean_hops one hop at a time
    ("codegen/_node_split.py", "_hops"),
}


def _repeated_boolean_products(fn):
    """Whether ``fn`` has a loop with a matrix product turned boolean (``(X @ C) != 0``, ``> 0``, ``dtype=bool``)."""
    for loop in ast.walk(fn):
        if not isinstance(loop, (ast.For, ast.While)):
            continue
        for node in ast.walk(loop):
            has_product = any(isinstance(s, ast.BinOp) and isinstance(s.op, ast.MatMult) for s in ast.walk(node))
            if not has_product:
                continue
            if isinstance(node, ast.Compare) and isinstance(node.left, ast.BinOp) \
                    and any(isinstance(op, (ast.NotEq, ast.Gt)) for op in node.ops) \
                    and all(isinstance(c, ast.Constant) and c.value == 0 for c in node.comparators):
                return True
            if isinstance(node, ast.Call) and any(k.arg == "dtype" and isinstance(k.value, ast.Name)
                                                  and k.value.id == "bool" for k in node.keywords):
                return True
    return False


def test_the_only_boolean_matrix_power_is_the_kernels():
    found = []
    for path in sorted(_SRC.rglob("*.py")):
        rel = path.relative_to(_SRC).as_posix()
        if rel == "synthesis/core/locality.py":
            continue
        for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)) or (rel, fn.name) in _POWER_ALLOWED:
                continue
            forward = "_kernel_power" in _calls(fn)  # slspy.mpc.formulation.boolean_power forwards to the kernel
            if (_POWER_NAME.search(fn.name) and not forward) or _repeated_boolean_products(fn):
                found.append(f"{rel}::{fn.name}")
    assert not found, f"use slspy.synthesis.core.locality (boolean_power, boolean_hops) instead of: {found}"
    copy = "def reach(C, d):\n    P = C\n    for _ in range(d):\n        P = (P @ C) != 0\n    return P\n"
    assert _repeated_boolean_products(ast.parse(copy).body[0])
