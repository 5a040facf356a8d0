"""The localized output-feedback path on stiff plants: power grids with phase-only sensing (``A`` close to the
identity, actuation on the frequencies, sensing on the angles), whose dual needs hundreds of conjugate-gradient
iterations. Checked against the problem written plainly in cvxpy, by simulating the controller, by the path that
``plan()`` chooses, and by the fallback when the iteration cannot reach its tolerance; the conjugate-gradient
stopping rules against ``numpy.linalg.solve`` on diagonal systems of known spectrum; the regrouped row side
(column equations moved onto groups of row lines) against the plain split and against ``numpy.linalg.solve``."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.sparse as sp
from output_feedback_reference import cvxpy_output_feedback_h2, padded
from sls_helpers import assert_output_feedback_realization

import slspy
import slspy.synthesis.sls.twosided_local as twosided_local
from slspy.exceptions import NotSupportedError
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.sls.twosided import _axpy, pcg
from slspy.synthesis.sls.twosided_local_groups import GroupedSide

#: (buses, seed, horizon, locality): power grids with ``sensors="phase"`` (``B1 = [I 0]``, ``D21 = [0 I]``)
GRIDS = {
    "10 buses, T = 20, d = 6": (10, 0, 20, dict(d=6, comm_speed=2, act_delay=0)),
    "8 buses, T = 12, d = 6": (8, 1, 12, dict(d=6, comm_speed=2, act_delay=0)),
    "5 buses, T = 20, d = 6": (5, 0, 20, dict(d=6, comm_speed=2, act_delay=0)),
    "20 buses, T = 20, d = 6": (20, 0, 20, dict(d=6, comm_speed=2, act_delay=0)),
}


def grid(name: str) -> slspy.LTISystem:
    buses, seed, _, _ = GRIDS[name]
    return slspy.systems.power_grid(buses, rng=seed, sensors="phase")


def algorithm(name: str, method: str = "auto"):
    _, _, horizon, locality = GRIDS[name]
    return SLS(horizon=horizon, method=method) + H2() + Locality(**locality)


@functools.cache
def _cvxpy(name: str):
    _, _, horizon, locality = GRIDS[name]
    system = grid(name)
    return cvxpy_output_feedback_h2(system, horizon, Locality(**locality).support(system, horizon))


def test_plan_chooses_the_localized_path_and_auto_runs_it():
    name = "10 buses, T = 20, d = 6"
    plan = algorithm(name).plan(grid(name))
    assert plan.chosen == "direct-twosided-local"
    result = algorithm(name).solve(grid(name))
    assert result.info["path"] == "direct-twosided-local" and result.info["stop_reason"] == "converged"


#: The grids small enough for the cvxpy reference in the suite (20 buses: about 6 minutes and 5 GB for cvxpy; its
#: agreement, 1.4e-11, is in benchmarks/results/output_feedback_stiff.json).
CVXPY_GRIDS = [name for name in GRIDS if GRIDS[name][0] <= 10]


@pytest.mark.parametrize("name", CVXPY_GRIDS)
def test_phase_sensed_grid_localized_path_equals_cvxpy(name):
    system = grid(name)
    (row,) = [r for r in algorithm(name).plan(system) if r["path"] == "direct-twosided-local"]
    assert row["accepted"] and row["fits"]
    result = algorithm(name, "direct-twosided-local").solve(system)
    info = result.info
    assert info["stop_reason"] == "converged" and info["row_residual"] <= 1e-11
    assert info["iterations"] > 25  # stiff: the old patience rule (25 iterations) stopped these runs on a plateau
    assert info["moved_equations"] > 0  # the angle rows' column equations joined the row side
    value, _ = _cvxpy(name)  # its maps are accurate to ~1e-4 only: the optimum is flat along the stiff directions
    assert result.objective_value == pytest.approx(value, rel=1e-7)
    _assert_local_and_achievable(name, system, result)


def test_twenty_buses_take_the_localized_path_to_an_achievable_optimum():
    """20 buses (once beyond the dual's reach): the localized path converges with its row residual at rounding level
    and returns maps that meet both achievability equations and the locality exactly."""
    name = "20 buses, T = 20, d = 6"
    system = grid(name)
    result = algorithm(name).solve(system)
    info = result.info
    assert info["path"] == "direct-twosided-local" and info["stop_reason"] == "converged"
    assert info["row_residual"] <= 1e-11 and info["moved_equations"] > 0
    _assert_local_and_achievable(name, system, result)


def _assert_local_and_achievable(name: str, system: slspy.LTISystem, result) -> None:
    """The maps are zero outside the locality's support and meet both achievability equations."""
    horizon = GRIDS[name][2]
    masks = Locality(**GRIDS[name][3]).support(system, horizon)
    maps = {key: padded(np.asarray(result.maps[key]), horizon + 1) for key in ("xx", "ux", "xy", "uy")}
    for key, got in maps.items():
        assert np.all(got[~masks[key]] == 0.0)
    assert achievability_residual(system, maps) < 1e-9


def achievability_residual(system: slspy.LTISystem, maps: dict[str, np.ndarray]) -> float:
    """The largest violation of both achievability equations (``Phi[T+1] = 0``, ``Phi[0]`` zero but ``Phi_uy``)."""
    A, B2, C2 = system.dense("A"), system.dense("B2"), system.dense("C2")
    xx, ux, xy, uy = (np.concatenate([maps[k], np.zeros_like(maps[k][:1])]) for k in ("xx", "ux", "xy", "uy"))
    worst = max(float(np.max(np.abs(xx[0]))), float(np.max(np.abs(ux[0]))), float(np.max(np.abs(xy[0]))))
    for t in range(xx.shape[0] - 1):
        eye = np.eye(A.shape[0]) if t == 0 else 0.0
        for lhs, rhs in ((xx[t + 1], A @ xx[t] + B2 @ ux[t] + eye), (xy[t + 1], A @ xy[t] + B2 @ uy[t]),
                         (xx[t + 1], xx[t] @ A + xy[t] @ C2 + eye), (ux[t + 1], ux[t] @ A + uy[t] @ C2)):
            worst = max(worst, float(np.max(np.abs(lhs - rhs))))
    return worst


@pytest.mark.parametrize("name", list(GRIDS))
def test_phase_sensed_grid_controller_realizes_the_designed_maps(name):
    result = algorithm(name, "direct-twosided-local").solve(grid(name))
    assert_output_feedback_realization(grid(name), result, sigma=1.0, horizon=GRIDS[name][2] + 4, atol=1e-7)


def test_unreached_tolerance_declines_and_falls_back_to_cvxpy(monkeypatch):
    """Capped at 50 iterations the dual cannot reach its tolerance: the path declines, ``auto`` falls back."""
    name = "8 buses, T = 12, d = 6"
    capped = functools.partial(twosided_local.solve_local_two_sided, max_iterations=50)
    monkeypatch.setattr(twosided_local, "solve_local_two_sided", capped)
    with pytest.raises(NotSupportedError, match="achievability residual"):
        algorithm(name, "direct-twosided-local").solve(grid(name))
    result = algorithm(name).solve(grid(name))
    assert result.info["path"] != "direct-twosided-local"
    assert result.objective_value == pytest.approx(_cvxpy(name)[0], rel=1e-6)


def _diagonal(spectrum, seed=0):
    rhs = np.random.default_rng(seed).standard_normal(spectrum.size)
    return (lambda v: spectrum * v), rhs


def test_progress_window_converges_through_plateaus():
    """Condition 1e4: the residual stays above its start for ~100 iterations. The patience rule stops there; the
    windowed run reaches ``tol``, with the solution of ``numpy.linalg.solve``."""
    spectrum = np.logspace(-4, 0, 3000)
    operator, rhs = _diagonal(spectrum)
    *_, reason = pcg(operator, lambda r: r, rhs, scale=float(np.linalg.norm(rhs)), tol=1e-11, max_iterations=20000)
    assert reason == "stagnated"
    x, iterations, restarts, history, reason = pcg(operator, lambda r: r, rhs, scale=float(np.linalg.norm(rhs)),
                                                   tol=1e-11, max_iterations=20000, window=100)
    assert reason == "converged" and history[-1] <= 1e-11
    assert np.linalg.norm(operator(x) - rhs) <= 1e-11 * np.linalg.norm(rhs)
    np.testing.assert_allclose(x, np.linalg.solve(np.diag(spectrum), rhs), rtol=1e-6)


@pytest.mark.parametrize("shape, dtype, step", [((7,), np.float64, 1), ((3, 4), np.float64, 1), ((6,), np.float32, 1),
                                                ((8,), np.float64, 2)])
def test_axpy_updates_in_place_as_numpy_does(shape, dtype, step):
    """The conjugate-gradient update ``y += a x`` (BLAS on contiguous float vectors, numpy otherwise, as on a strided
    view): the same values as numpy's, in ``y`` itself."""
    rng = np.random.default_rng(1)
    base = rng.standard_normal(shape).astype(dtype)
    y = base[::step]
    x = rng.standard_normal(y.shape).astype(dtype)
    expected = y + dtype(-0.7) * x
    _axpy(-0.7, x, y)
    np.testing.assert_allclose(y, expected, rtol=1e-6)
    np.testing.assert_allclose(base[::step], expected, rtol=1e-6)


def test_progress_window_stops_early_when_the_tolerance_is_out_of_reach():
    """Condition 1e12 and a budget of 1000 iterations: the run stops at a window check, well before the budget."""
    operator, rhs = _diagonal(np.logspace(-12, 0, 3000))
    _, iterations, _, history, reason = pcg(operator, lambda r: r, rhs, scale=float(np.linalg.norm(rhs)), tol=1e-13,
                                            max_iterations=1000, window=50)
    assert reason == "projected" and iterations < 1000 and iterations % 50 == 0
    assert history[-1] > 1e-13


def test_regrouped_row_side_keeps_the_optimum_in_fewer_iterations(monkeypatch):
    """The same equations split differently: the plain split and the regrouped one reach one optimum (cvxpy's),
    the regrouped one in fewer iterations (its smallest principal angles are larger)."""
    name = "10 buses, T = 20, d = 6"
    system = grid(name)
    regrouped = algorithm(name, "direct-twosided-local").solve(system)
    monkeypatch.setattr(twosided_local, "REGROUP", False)
    plain = algorithm(name, "direct-twosided-local").solve(system)
    assert regrouped.info["moved_equations"] > 0 and regrouped.info["row_groups"] < system.n_states + system.n_inputs
    assert plain.info["moved_equations"] == 0 and plain.info["stop_reason"] == "converged"
    value, _ = _cvxpy(name)
    assert regrouped.objective_value == pytest.approx(value, rel=1e-7)
    assert plain.objective_value == pytest.approx(regrouped.objective_value, rel=1e-9)
    assert regrouped.info["iterations"] < plain.info["iterations"] / 2


def test_chain_is_not_regrouped():
    """On the paper's chain every column equation touches three rows: no group forms and the row side is the
    plain one (the localized path is unchanged there)."""
    eye, zero = np.eye(12), np.zeros((12, 12))
    system = slspy.LTISystem(A=slspy.systems.chain(12).A, B1=np.hstack([eye, zero]), B2=eye, C1=np.vstack([eye, zero]),
                             D12=np.vstack([zero, eye]), C2=eye, D21=np.hstack([zero, 0.5 * eye]))
    alg = SLS(horizon=20, method="direct-twosided-local") + H2() + Locality(d=4, comm_speed=2, act_delay=0)
    result = alg.solve(system)
    assert result.info["moved_equations"] == 0 and result.info["stop_reason"] == "converged"


def _grouped_problem(seed=0, groups=3, K=4, per=3, width=5):
    """A random side with the layout GroupedSide expects: group g's equations at tau touch its entries at tau and
    tau + 1 only; one equation per group repeats another (a redundancy the factorization must drop)."""
    rng = np.random.default_rng(seed)
    n_var = groups * K * width
    var = lambda g, t: g * K * width + t * width + np.arange(width)  # noqa: E731
    rows, group, tau = [], [], []
    for g in range(groups):
        for t in range(K):
            for _ in range(per):
                row = np.zeros(n_var)
                row[var(g, t)] = rng.standard_normal(width)
                if t + 1 < K:
                    row[var(g, t + 1)[:2]] = rng.standard_normal(2)
                rows.append(row)
                group.append(g)
                tau.append(t)
        rows.append(2.0 * rows[-1] - 0.5 * rows[-2])  # dependent on two equations at the same tau
        group.append(g)
        tau.append(K - 1)
    op = sp.csr_array(np.array(rows))
    return op, np.array(group), np.array(tau), K


def test_grouped_side_gram_solve_equals_numpy_and_drops_the_repeated_equations():
    op, group, tau, K = _grouped_problem()
    rhs = op @ np.random.default_rng(1).standard_normal(op.shape[1])  # consistent
    side = GroupedSide("rows", op, group, tau, rhs, np.zeros(group.size, dtype=np.int8), K, factorization="blocks")
    kept = np.diff(side.op.indptr) > 0
    assert side.dropped[0].shape[0] == 3 and np.count_nonzero(kept) == op.shape[0] - 3
    dense = side.op.toarray()[kept]
    y = np.zeros(side.op.shape[0])
    y[kept] = np.random.default_rng(2).standard_normal(np.count_nonzero(kept))
    np.testing.assert_allclose(side.gram_solve(y)[kept], np.linalg.solve(dense @ dense.T, y[kept]), rtol=1e-9,
                               atol=1e-12)
    psi = np.linalg.lstsq(dense, side.rhs[kept], rcond=None)[0]  # solves the kept rows: the dropped ones follow
    own, _ = side.residuals(psi)
    assert own < 1e-10


def test_grouped_side_rejects_groups_that_share_an_entry():
    op, group, tau, K = _grouped_problem()
    group = group.copy()
    group[0] = 1  # an equation of group 0's entries filed under group 1
    with pytest.raises(ValueError, match="share an entry"):
        GroupedSide("rows", op, group, tau, np.zeros(group.size), np.zeros(group.size, dtype=np.int8), K,
                    factorization="blocks")


def test_grouped_side_sparse_factorization_is_a_shifted_gram_solve():
    """The default (sparse) factorization: ``(G + SHIFT diag(G))^{-1}``, by ``numpy.linalg.solve``; nothing dropped."""
    from slspy.synthesis.sls.twosided_local_groups import SHIFT

    op, group, tau, K = _grouped_problem(seed=3)
    side = GroupedSide("rows", op, group, tau, np.zeros(group.size), np.zeros(group.size, dtype=np.int8), K,
                       factorization="sparse")
    assert side.dropped[0].shape[0] == 0 and side.op.shape == op.shape
    dense = side.op.toarray()
    gram = dense @ dense.T
    y = np.random.default_rng(4).standard_normal(gram.shape[0])
    np.testing.assert_allclose(side.gram_solve(y), np.linalg.solve(gram + SHIFT * np.diag(np.diag(gram)), y),
                               rtol=1e-6)


def _problem_with_fixed_entries(seed=5):
    """:func:`_grouped_problem` plus equations that fix entries: single-entry ones (two on one entry), one that
    touches two entries and fixes the second once the first is fixed, and one that the fixed entries empty."""
    op, group, tau, K = _grouped_problem(seed=seed)
    rng = np.random.default_rng(seed)
    n_var = op.shape[1]
    extra = []
    for e in (0, 1, 7, 20, 41):  # single-entry equations (entry 7 twice)
        extra.append((group[0] if e < 20 else group[-1], 0, {e: rng.uniform(0.5, 2.0)}))
    extra.append((group[0], 0, {7: -0.3}))
    extra.append((group[0], 1, {1: 0.7, 3: -1.2}))  # fixes entry 3 once entry 1 is fixed
    extra.append((group[0], 1, {0: 1.5, 3: 0.4}))  # nothing left once entries 0 and 3 are fixed
    rows = np.zeros((len(extra), n_var))
    for r, (_, _, entries) in enumerate(extra):
        rows[r, list(entries)] = list(entries.values())
    op = sp.csr_array(sp.vstack([op, sp.csr_array(rows)]))
    group = np.concatenate([group, [g for g, _, _ in extra]])
    tau = np.concatenate([tau, [t for _, t, _ in extra]])
    return op, group, tau, K


def test_eliminate_fixed_keeps_the_row_space_and_the_solutions():
    """The recombined equations span the given rows and have the same solutions (numpy's least-norm solution)."""
    from slspy.synthesis.sls.twosided_local_groups import eliminate_fixed

    op, _, _, _ = _problem_with_fixed_entries()
    x_true = np.random.default_rng(6).standard_normal(op.shape[1])
    rhs = op @ x_true
    entry, value, pivot, reduced, red_op, red_rhs, dropped = eliminate_fixed(op, rhs)
    assert set(entry) == {0, 1, 3, 7, 20, 41} and dropped.size == 2  # the second equation on 7, the emptied one
    assert np.sort(np.concatenate([pivot, reduced, dropped])).tolist() == list(range(op.shape[0]))
    np.testing.assert_allclose(value, x_true[entry], rtol=1e-12)
    new = np.vstack([np.eye(op.shape[1])[entry], red_op.toarray()])
    dense = op.toarray()
    rank = np.linalg.matrix_rank(dense)
    assert np.linalg.matrix_rank(new) == rank == np.linalg.matrix_rank(np.vstack([dense, new]))
    new_rhs = np.concatenate([value, red_rhs])
    np.testing.assert_allclose(np.linalg.lstsq(new, new_rhs, rcond=None)[0], np.linalg.lstsq(dense, rhs, rcond=None)[0],
                               rtol=1e-9, atol=1e-11)


@pytest.mark.parametrize("chunk_rows", [20_000, 5])
def test_grouped_side_eliminates_fixed_entries_before_its_shifted_gram_solve(monkeypatch, chunk_rows):
    """The default side on equations that fix entries: its rows are the recombined ones, its Gram solve is the
    identity on the fixing rows and the shifted solve on the others (``numpy.linalg.solve``; factored at once, or
    by runs of groups), and its residuals are those of the equations as given."""
    import slspy.synthesis.sls.twosided_local_groups as groups
    from slspy.synthesis.sls.twosided_local_groups import SHIFT

    monkeypatch.setattr(groups, "GRAM_CHUNK_ROWS", chunk_rows)
    op, group, tau, K = _problem_with_fixed_entries()
    x_true = np.random.default_rng(7).standard_normal(op.shape[1])
    side = GroupedSide("rows", op, group, tau, op @ x_true, np.zeros(group.size, dtype=np.int8), K,
                       factorization="sparse")
    assert side.op.shape[0] + side.dropped[0].shape[0] == op.shape[0] and side.dropped[0].shape[0] == 2
    assert len(side._lu) == (1 if chunk_rows > op.shape[0] else 3)  # one factorization per group of 3
    dense = side.op.toarray()
    fixing = np.flatnonzero(np.count_nonzero(dense, axis=1) == 1)[:6]
    assert fixing.tolist() == list(range(6))
    gram = dense @ dense.T
    np.testing.assert_allclose(gram[:6], np.eye(gram.shape[0])[:6], atol=0)  # orthonormal, orthogonal to the rest
    shifted = gram + SHIFT * np.diag(np.r_[np.zeros(6), np.diag(gram)[6:]])
    y = np.random.default_rng(8).standard_normal(gram.shape[0])
    np.testing.assert_allclose(side.gram_solve(y), np.linalg.solve(shifted, y), rtol=1e-7)
    assert max(side.residuals(x_true)) < 1e-12
    assert np.linalg.norm(side.apply(x_true) - side.rhs) < 1e-12 * np.linalg.norm(side.rhs)
    x_other = x_true.copy()
    x_other[7] += 1e-3  # an entry fixed twice: the equations as given are violated
    assert max(side.residuals(x_other)) > 1e-4


_PEAK_CODE = r'''
import json, resource, warnings
import slspy
from slspy.sls import H2, SLS, Locality

def algorithm():
    return SLS(horizon=20, method="cvxpy") + H2() + Locality(d=6, comm_speed=2, act_delay=0)

with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    algorithm().solve(slspy.systems.power_grid(5, rng=0, sparse=True, sensors="phase"))  # imports, first calls
    system = slspy.systems.power_grid(20, rng=0, sparse=True, sensors="phase")
    (row,) = [r for r in algorithm().plan(system) if r["path"] == "cvxpy"]
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    algorithm().solve(system)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"estimate": row["memory"], "fits": row["fits"], "growth": peak - base, "peak": peak}))
'''


def test_cvxpy_memory_estimate_on_a_localized_grid_covers_its_peak():
    """Reproduction: on the 100-bus grid ``method="cvxpy"`` was refused (its estimate: 218 GiB), yet it solves in
    4.9 GB; the estimate used SuperLU's KKT fill, where the conic solver's ``L D L'`` fills far less. On 20 buses
    (0.62 GB, estimated 4.8 GiB) the estimate now covers the growth of the resident memory over a warmed-up process
    and is at most three times the whole peak."""
    import json
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", _PEAK_CODE], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["fits"]
    assert out["growth"] <= out["estimate"] <= 3 * out["peak"], out


def test_regrouped_side_with_a_feedthrough_equals_cvxpy():
    """``D11 != 0`` shifts the ``tau = 0`` target of the two-sided projection; with the regrouped (and renumbered)
    row side the optimum still equals cvxpy's on the same problem."""
    import warnings

    base = slspy.systems.power_grid(5, rng=0, sensors="phase")
    d = base.dense
    nz, nw = d("C1").shape[0], d("B1").shape[1]
    k = min(nz, nw)
    D11 = np.zeros((nz, nw))
    D11[np.arange(k), np.arange(k)] = np.random.default_rng(0).uniform(0.1, 0.5, k)
    system = slspy.LTISystem(A=d("A"), B1=d("B1"), B2=d("B2"), C1=d("C1"), D11=D11, D12=d("D12"), C2=d("C2"),
                             D21=d("D21"), state_feedback=False)
    locality = Locality(d=6, comm_speed=2, act_delay=0)
    local = (SLS(horizon=20, method="direct-twosided-local") + H2() + locality).solve(system)
    assert local.info["moved_equations"] > 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reference = (SLS(horizon=20, method="cvxpy") + H2() + locality).solve(system)
    assert local.objective_value == pytest.approx(reference.objective_value, rel=1e-9)
