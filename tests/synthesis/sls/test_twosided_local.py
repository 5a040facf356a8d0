"""The localized output-feedback path (``direct-twosided-local``): its streamed, chunked line assembly against a
least-norm solve of the achievability equations written here densely, on homogeneous and heterogeneous chains
(lines of several footprints, many small chunks), and its controller against simulation."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import scipy.linalg as la
import scipy.sparse as sp
from sls_helpers import assert_output_feedback_realization

import slspy
import slspy.synthesis.sls.twosided_local as twosided_local
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.sls.paths import two_sided_plan


def heterogeneous_chain(n: int, *, sensors=None, sigma: float = 0.5, seed: int = 0) -> slspy.LTISystem:
    """A chain with random couplings, actuator gains and diagonal weights; ``y = C2 x + sigma v`` on ``sensors``."""
    rng = np.random.default_rng(seed)
    A = (np.diag(rng.uniform(0.6, 1.2, n)) + np.diag(rng.uniform(0.1, 0.5, n - 1), 1)
         + np.diag(rng.uniform(0.1, 0.5, n - 1), -1))
    rows = np.arange(n) if sensors is None else np.asarray(sensors)
    p = rows.size
    C2 = np.zeros((p, n))
    C2[np.arange(p), rows] = rng.uniform(0.5, 1.5, p)
    return slspy.LTISystem(
        A=A, B2=np.diag(rng.uniform(0.5, 1.5, n)), C2=C2,
        B1=np.hstack([np.eye(n), np.zeros((n, p))]), D21=np.hstack([np.zeros((p, n)), sigma * np.eye(p)]),
        C1=np.vstack([np.diag(rng.uniform(0.5, 2.0, n)), np.zeros((n, n))]),
        D12=np.vstack([np.zeros((n, n)), np.diag(rng.uniform(0.5, 2.0, n))]), state_feedback=False)


def paper_chain(n: int, *, sigma: float = 0.5) -> slspy.LTISystem:
    base = slspy.systems.chain(n)
    eye, zero = np.eye(n), np.zeros((n, n))
    return slspy.LTISystem(A=base.A, B2=eye, C2=eye, B1=np.hstack([eye, zero]), D21=np.hstack([zero, sigma * eye]),
                           C1=np.vstack([eye, zero]), D12=np.vstack([zero, eye]), state_feedback=False)


def least_norm_reference(system: slspy.LTISystem, horizon: int, locality: dict) -> dict[str, np.ndarray]:
    """The localized H2 optimum by one dense minimum-norm solve (``numpy.linalg.lstsq``).

    Unknowns: the entries of ``Phi[t] = [[Phi_xx, Phi_xy], [Phi_ux, Phi_uy]]`` on the locality's supports
    (at ``t = 0`` only ``Phi_uy``). Equations, for ``t = 0..T`` with ``Phi[T+1] = 0``:
    ``[I 0] Phi[t+1] - [A B2] Phi[t] = [I 0] delta_t`` and ``Phi[t+1] [I; 0] - Phi[t] [A; C2] = [I; 0] delta_t``.
    With diagonal weights the objective is ``sum (sl_i Phi[t]_ij sr_j)^2``: the least-norm solution in the
    scaled entries.
    """
    d = system.dense
    A, B2, C2 = d("A"), d("B2"), d("C2")
    n, m, p = A.shape[0], B2.shape[1], C2.shape[0]
    N1, N2, T = n + m, n + p, horizon
    Cz, Bw = np.hstack([d("C1"), d("D12")]), np.vstack([d("B1"), d("D21")])
    sl, sr = np.sqrt(np.diag(Cz.T @ Cz)), np.sqrt(np.diag(Bw @ Bw.T))
    problem = (SLS(horizon=T) + H2() + Locality(**locality)).make_problem(system)
    supports = two_sided_plan(problem).supports
    index = {}
    for t in range(T + 1):
        mask = np.zeros((N1, N2), dtype=bool)
        for key, (rs, cs) in {"xx": (slice(0, n), slice(0, n)), "xy": (slice(0, n), slice(n, N2)),
                              "ux": (slice(n, N1), slice(0, n)), "uy": (slice(n, N1), slice(n, N2))}.items():
            if t > 0 or key == "uy":
                mask[rs, cs] = sp.csr_array(supports[key][t]).toarray() != 0
        for i, j in zip(*np.nonzero(mask)):
            index[(t, int(i), int(j))] = len(index)
    left, right = np.hstack([A, B2]), np.vstack([A, C2])
    n_eq = n * N2 + N1 * n  # per t: the column equations (k, c), then the row equations (r, k)
    M = np.zeros(((T + 1) * n_eq, len(index)))
    b = np.zeros((T + 1) * n_eq)
    for (t, i, j), at in index.items():
        if t <= T:  # -[A B2] Phi[t] in the column equations at t, -Phi[t] [A; C2] in the row equations at t
            M[t * n_eq + np.arange(n) * N2 + j, at] -= left[:, i]
            M[t * n_eq + n * N2 + i * n + np.arange(n), at] -= right[j, :]
        if t >= 1:  # [I 0] Phi[t] in the column equations at t - 1, Phi[t] [I; 0] in the row equations
            if i < n:
                M[(t - 1) * n_eq + i * N2 + j, at] += 1.0
            if j < n:
                M[(t - 1) * n_eq + n * N2 + i * n + j, at] += 1.0
    b[np.arange(n) * N2 + np.arange(n)] = 1.0
    b[n * N2 + np.arange(n) * n + np.arange(n)] = 1.0
    scale = np.array([sl[i] * sr[j] for (_, i, j) in index])
    M /= scale[None, :]
    scaled = la.lstsq(M, b, cond=1e-10, lapack_driver="gelsy")[0]  # the minimum-norm solution (M has dependent rows)
    assert np.max(np.abs(M @ scaled - b)) < 1e-10  # the localized problem is feasible
    phi = np.zeros((T + 1, N1, N2))
    for (t, i, j), at in index.items():
        phi[t, i, j] = scaled[at] / scale[at]
    return {"xx": phi[:, :n, :n], "xy": phi[:, :n, n:], "ux": phi[:, n:, :n], "uy": phi[:, n:, n:],
            "value": float(np.sum(scaled**2))}


CASES = {
    "paper chain 8": (lambda: paper_chain(8), 8, dict(d=4, comm_speed=2, act_delay=0)),
    "heterogeneous chain 8, every state sensed": (lambda: heterogeneous_chain(8, seed=1), 8, dict(d=4, comm_speed=2)),
    "heterogeneous chain 8, half sensed": (lambda: heterogeneous_chain(8, sensors=[0, 2, 3, 5, 7], seed=2), 8,
                                           dict(d=6, comm_speed=3)),
}


@functools.cache
def _reference(name: str) -> dict[str, np.ndarray]:
    make, horizon, locality = CASES[name]
    return least_norm_reference(make(), horizon, locality)


@pytest.mark.parametrize("chunk_lines", [3, 2048])
@pytest.mark.parametrize("name", list(CASES))
def test_streamed_line_assembly_equals_the_dense_least_norm_solve(name, chunk_lines, monkeypatch):
    """Chunks of 3 lines (a chunk holds lines of several footprints at the ends; many chunks are streamed) and
    one chunk give the same maps, equal to the reference."""
    make, horizon, locality = CASES[name]
    system = make()
    reference = _reference(name)
    monkeypatch.setattr(twosided_local, "CHUNK_LINES", chunk_lines)
    result = (SLS(horizon=horizon, method="direct-twosided-local") + H2() + Locality(**locality)).solve(system)
    assert result.objective_value == pytest.approx(reference["value"], rel=1e-10)
    for key in ("xx", "xy", "ux", "uy"):
        got = np.asarray(result.maps[key])
        scale = max(float(np.max(np.abs(reference[key]))), 1.0)
        np.testing.assert_allclose(got, reference[key], rtol=0, atol=1e-10 * scale)


def test_chunking_does_not_change_the_answer(monkeypatch):
    system = heterogeneous_chain(12, sensors=[0, 1, 3, 6, 7, 10, 11], seed=4)
    algorithm = SLS(horizon=10, method="direct-twosided-local") + H2() + Locality(d=6, comm_speed=3)
    monkeypatch.setattr(twosided_local, "CHUNK_LINES", 2048)
    whole = algorithm.solve(system)
    monkeypatch.setattr(twosided_local, "CHUNK_LINES", 5)
    chunked = algorithm.solve(system)
    assert chunked.objective_value == pytest.approx(whole.objective_value, rel=1e-12)
    for key in ("xx", "xy", "ux", "uy"):
        np.testing.assert_allclose(chunked.maps[key], whole.maps[key], rtol=0, atol=1e-11)


def test_streamed_heterogeneous_design_is_realized_by_its_controller(monkeypatch):
    """The controller of a many-chunk design, simulated on impulses of every disturbance, reproduces the maps."""
    monkeypatch.setattr(twosided_local, "CHUNK_LINES", 4)
    sigma, T = 0.5, 10
    system = heterogeneous_chain(10, sensors=[0, 2, 3, 5, 7, 9], sigma=sigma, seed=3)
    result = (SLS(horizon=T, method="direct-twosided-local") + H2() + Locality(d=6, comm_speed=3)).solve(system)
    assert result.info["path"] == "direct-twosided-local"
    assert_output_feedback_realization(system, result, sigma=sigma, horizon=T + 4)


def test_memory_estimate_follows_the_support_entries():
    """plan() reports the path's estimate: linear in the support entries beyond one chunk's setup."""
    from slspy.synthesis.sls.paths import LocalTwoSidedPath

    path = LocalTwoSidedPath()
    estimates = {}
    for n in (40, 80):
        plan = (SLS(horizon=10) + H2() + Locality(d=4, comm_speed=2)).plan(paper_chain(n))
        row = next(r for r in plan if r["path"] == "direct-twosided-local")
        problem = (SLS(horizon=10) + H2() + Locality(d=4, comm_speed=2)).make_problem(paper_chain(n))
        n_var = problem.n_variables_estimate
        assert row["memory"] == pytest.approx((path.bytes_per_variable + path.setup_bytes_per_variable) * n_var)
        estimates[n] = row["memory"]
    assert estimates[80] > 1.9 * estimates[40]
