"""Plant generators against eigenvalues, hand-built matrices and graph connectivity."""

from __future__ import annotations

import time

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from slspy import LTISystem
from slspy.exceptions import InvalidTypeError, InvalidValueError
from slspy.systems import chain, doubly_stochastic_chain, grid_2d, power_grid, random_chain

NAMES = ("A", "B1", "B2", "C1", "D11", "D12", "C2", "D21", "D22")


def radius(A) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(A)))))


def assert_convention(s: LTISystem, n_actuators: int) -> None:
    n = s.n_states
    assert s.state_feedback and s.n_inputs == n_actuators
    np.testing.assert_array_equal(s.dense("B1"), np.eye(n))
    np.testing.assert_array_equal(s.dense("C1"), np.vstack([np.eye(n), np.zeros((n_actuators, n))]))
    np.testing.assert_array_equal(s.dense("D12"), np.vstack([np.zeros((n, n_actuators)), np.eye(n_actuators)]))


def test_chain_is_the_papers_plant():
    A = 0.3 * np.eye(10) + 0.1 * (np.eye(10, k=1) + np.eye(10, k=-1))
    A[0, 0] = A[-1, -1] = 0.4
    s = chain()
    np.testing.assert_array_equal(s.dense("A"), A)
    assert abs(radius(s.dense("A")) - 0.5) < 1e-12
    assert_convention(s, 10)


BUILDERS = {
    "chain": lambda sparse: chain(12, sparse=sparse),
    "doubly_stochastic": lambda sparse: doubly_stochastic_chain(
        15, spectral_radius=0.9, coupling=0.3, actuator_density=0.4, rng=3, sparse=sparse
    ),
    "random_chain": lambda sparse: random_chain(20, rng=4, spectral_radius=1.1, sparse=sparse),
    "grid_2d": lambda sparse: grid_2d(3, 5, sparse=sparse),
    "power_grid": lambda sparse: power_grid(9, rng=5, sparse=sparse),
}


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_sparse_and_dense_agree(name):
    dense, sparse = BUILDERS[name](False), BUILDERS[name](True)
    assert not dense.is_sparse and sparse.is_sparse
    for k in NAMES:
        assert sp.issparse(sparse.matrices()[k]), k
        np.testing.assert_array_equal(sparse.dense(k), dense.dense(k), err_msg=k)
    assert isinstance(dense, LTISystem)


@pytest.mark.parametrize("rho", [0.5, 0.9, 1.3])
@pytest.mark.parametrize("coupling", [0.0, 0.2, 0.5])
def test_doubly_stochastic_sums_and_radius(rho, coupling):
    A = doubly_stochastic_chain(11, spectral_radius=rho, coupling=coupling).dense("A")
    np.testing.assert_allclose(A.sum(axis=0), rho, atol=1e-14)
    np.testing.assert_allclose(A.sum(axis=1), rho, atol=1e-14)
    assert np.all(A >= 0)
    assert np.count_nonzero(np.triu(A, 2)) == 0 and np.count_nonzero(np.tril(A, -2)) == 0
    assert abs(radius(A) - rho) < 1e-12


def test_doubly_stochastic_defaults_reproduce_the_chain():
    np.testing.assert_allclose(doubly_stochastic_chain(10).dense("A"), chain().dense("A"), atol=1e-15)


def test_actuator_placement():
    s = doubly_stochastic_chain(20, actuator_density=0.25, rng=7)
    B2 = s.dense("B2")
    assert B2.shape == (20, 5)
    assert np.all(B2.sum(axis=0) == 1) and set(np.unique(B2)) == {0.0, 1.0}
    nodes = np.argmax(B2, axis=0)
    assert np.all(np.diff(nodes) > 0)  # distinct, sorted
    assert_convention(s, 5)
    again = doubly_stochastic_chain(20, actuator_density=0.25, rng=7).dense("B2")
    np.testing.assert_array_equal(again, B2)
    assert doubly_stochastic_chain(20, actuator_density=0.01, rng=1).n_inputs == 1


def test_random_chain():
    s = random_chain(30, rng=9)
    A = s.dense("A")
    assert np.count_nonzero(np.triu(A, 2)) == 0 and np.count_nonzero(np.tril(A, -2)) == 0
    np.testing.assert_array_equal(A, random_chain(30, rng=9).dense("A"))
    assert not np.array_equal(A, random_chain(30, rng=10).dense("A"))
    for rho in (0.3, 1.0, 2.0):
        assert abs(radius(random_chain(30, rng=9, spectral_radius=rho).dense("A")) - rho) < 1e-12
    assert abs(radius(random_chain(1, rng=2, spectral_radius=0.7).dense("A")) - 0.7) < 1e-12
    assert_convention(s, 30)


def test_grid_2d():
    rows, cols, d, c = 4, 6, 0.2, 0.15
    A = grid_2d(rows, cols, diagonal=d, coupling=c).dense("A")
    ref = d * np.eye(rows * cols)
    for i in range(rows):
        for j in range(cols):
            for di, dj in ((0, 1), (1, 0), (0, -1), (-1, 0)):
                if 0 <= i + di < rows and 0 <= j + dj < cols:
                    ref[i * cols + j, (i + di) * cols + j + dj] = c
    np.testing.assert_array_equal(A, ref)
    for rho in (0.5, 0.99):
        scaled = grid_2d(rows, cols, diagonal=-0.1, coupling=0.2, spectral_radius=rho)
        assert abs(radius(scaled.dense("A")) - rho) < 1e-12
    assert abs(radius(grid_2d(1, 1, spectral_radius=0.8).dense("A")) - 0.8) < 1e-12
    assert_convention(grid_2d(2, 3), 6)


def test_power_grid_structure():
    n = 40
    s = power_grid(n, rng=11)
    A, B2 = s.dense("A"), s.dense("B2")
    assert s.n_states == 2 * n and s.n_inputs == n
    theta, omega = np.arange(0, 2 * n, 2), np.arange(1, 2 * n, 2)
    # theta+ = theta + dt omega
    np.testing.assert_allclose(A[np.ix_(theta, theta)], np.eye(n))
    np.testing.assert_allclose(A[np.ix_(theta, omega)], 0.2 * np.eye(n))
    # B2 actuates only frequency states, one bus each
    assert not B2[theta].any() and np.all(np.diag(B2[omega]) > 0)
    np.testing.assert_array_equal(np.count_nonzero(B2, axis=0), np.ones(n))
    # frequency row: -dt/m L theta; L is a Laplacian, so those rows sum to zero and are symmetric up to 1/m
    coupling = A[np.ix_(omega, theta)]
    np.testing.assert_allclose(coupling.sum(axis=1), 0.0, atol=1e-14)
    inv_m = np.diag(B2[omega]) / 0.2
    laplacian = -coupling / (0.2 * inv_m[:, None])
    np.testing.assert_allclose(laplacian, laplacian.T, atol=1e-12)
    adjacency = (np.abs(laplacian) > 0) & ~np.eye(n, dtype=bool)
    n_comp, _ = connected_components(sp.csr_array(adjacency), directed=False)
    assert n_comp == 1
    # the constant angle mode is an eigenvector with eigenvalue 1 (a Laplacian property)
    mode = np.zeros(2 * n)
    mode[theta] = 1.0
    np.testing.assert_allclose(A @ mode, mode, atol=1e-14)
    assert_convention(s, n)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("n", [1, 2, 7, 50])
def test_power_grid_is_always_connected(seed, n):
    s = power_grid(n, rng=seed, edge_probability=0.0, sparse=True)
    A = s.A
    theta, omega = np.arange(0, 2 * n, 2), np.arange(1, 2 * n, 2)
    coupling = A[omega][:, theta]
    adjacency = sp.csr_array(coupling - sp.diags_array(coupling.diagonal()))
    assert connected_components(adjacency, directed=False)[0] == 1
    assert adjacency.nnz == 2 * (n - 1)  # a spanning tree when no extra edges are added


def test_power_grid_seed_and_parameters():
    a, b = power_grid(10, rng=1), power_grid(10, rng=1)
    np.testing.assert_array_equal(a.dense("A"), b.dense("A"))
    s = power_grid(10, rng=2, dt=0.1, inertia=2.0, damping=1.0, susceptance=0.5)
    B2 = s.dense("B2")
    np.testing.assert_allclose(B2[1::2].diagonal(), 0.1 / 2.0)
    A = s.dense("A")
    # omega+ = (1 - dt d / m) omega + ...: with d = 1 and m = 2 the diagonal is 0.95
    np.testing.assert_allclose(np.diag(A)[1::2], 1.0 - 0.1 * 1.0 / 2.0)
    # each line contributes dt k / m = 0.1 * 0.5 / 2 off the diagonal of the omega-theta block
    off = A[1::2, 0::2] - np.diag(np.diag(A[1::2, 0::2]))
    assert set(np.round(np.unique(off), 15)) <= {0.0, 0.025}


@pytest.mark.parametrize(
    "build",
    [lambda: chain(100_000, sparse=True), lambda: doubly_stochastic_chain(100_000, actuator_density=0.5, rng=0,
                                                                          sparse=True),
     lambda: random_chain(100_000, rng=0, spectral_radius=0.9, sparse=True), lambda: grid_2d(316, 317, sparse=True),
     lambda: power_grid(50_000, rng=0, sparse=True)],
)
def test_large_sparse_builds_fast_and_stays_sparse(build):
    start = time.perf_counter()
    s = build()
    elapsed = time.perf_counter() - start
    assert s.n_states >= 100_000 and s.is_sparse
    for k, m in s.matrices().items():
        assert sp.issparse(m), k
        assert m.nnz <= 6 * max(m.shape), k  # O(n) storage
    assert elapsed < 1.0, f"took {elapsed:.2f} s"


# -- partial actuation and sensing ----------------------------------------------------------------


def pbh_ok(A, B) -> bool:
    """Popov-Belevitch-Hautus: rank [A - lambda I, B] = n at every eigenvalue of A."""
    n = A.shape[0]
    return all(np.linalg.matrix_rank(np.hstack([A - lam * np.eye(n), B]), tol=1e-9) == n
               for lam in np.linalg.eigvals(A))


def selection(n, nodes):
    S = np.zeros((n, len(nodes)))
    S[nodes, np.arange(len(nodes))] = 1.0
    return S


def test_the_defaults_are_unchanged():
    """The new arguments at their defaults give exactly the old plants."""
    for a, b in [(chain(10), chain(10, actuator_density=1.0, process_noise=1.0, placement="even")),
                 (grid_2d(3, 4), grid_2d(3, 4, actuator_density=1.0)),
                 (power_grid(9, rng=4), power_grid(9, rng=4, sensors=None, process_noise=1.0))]:
        assert a.state_feedback and b.state_feedback
        for k in NAMES:
            np.testing.assert_array_equal(a.dense(k), b.dense(k), err_msg=k)


@pytest.mark.parametrize("act, sens", [(0.5, 0.5), (0.3, 1.0), (1.0, 0.2), (0.25, None)])
def test_chain_partial_actuation_and_sensing(act, sens):
    n, sigma, w = 12, 0.1, 0.5
    kw = {} if sens is None else dict(sensor_density=sens, measurement_noise=sigma)
    s = chain(n, actuator_density=act, process_noise=w, **kw)
    m = max(1, round(act * n))
    actuated = np.round(np.linspace(0, n - 1, m)).astype(int) if m < n else np.arange(n)
    np.testing.assert_array_equal(s.dense("A"), chain(n).dense("A"))
    np.testing.assert_array_equal(s.dense("B2"), selection(n, actuated))
    np.testing.assert_array_equal(s.dense("C1"), np.vstack([np.eye(n), np.zeros((m, n))]))
    np.testing.assert_array_equal(s.dense("D12"), np.vstack([np.zeros((n, m)), np.eye(m)]))
    assert pbh_ok(s.dense("A"), s.dense("B2"))  # node 0 is always actuated: controllable
    if sens is None:
        assert s.state_feedback
        np.testing.assert_array_equal(s.dense("B1"), w * np.eye(n))
        return
    p = max(1, round(sens * n))
    sensed = np.round(np.linspace(0, n - 1, p)).astype(int) if p < n else np.arange(n)
    assert not s.state_feedback and s.n_outputs == p and s.n_disturbances == n + p
    np.testing.assert_array_equal(s.dense("C2"), selection(n, sensed).T)
    np.testing.assert_array_equal(s.dense("B1"), np.hstack([w * np.eye(n), np.zeros((n, p))]))
    np.testing.assert_array_equal(s.dense("D21"), np.hstack([np.zeros((p, n)), sigma * np.eye(p)]))
    np.testing.assert_array_equal(s.dense("D22"), np.zeros((p, m)))
    assert pbh_ok(s.dense("A").T, s.dense("C2").T)  # observable from node 0
    # sparse and dense agree
    t = chain(n, actuator_density=act, process_noise=w, sparse=True, **kw)
    for k in NAMES:
        assert sp.issparse(t.matrices()[k])
        np.testing.assert_array_equal(t.dense(k), s.dense(k), err_msg=k)


def test_random_placement_is_reproducible_and_distinct():
    a = chain(20, actuator_density=0.3, sensor_density=0.4, placement="random", rng=5)
    b = chain(20, actuator_density=0.3, sensor_density=0.4, placement="random", rng=5)
    c = chain(20, actuator_density=0.3, sensor_density=0.4, placement="random", rng=6)
    for k in NAMES:
        np.testing.assert_array_equal(a.dense(k), b.dense(k))
    assert not np.array_equal(a.dense("B2"), c.dense("B2")) or not np.array_equal(a.dense("C2"), c.dense("C2"))
    nodes = np.argmax(a.dense("B2"), axis=0)
    assert nodes.size == 6 and np.all(np.diff(nodes) > 0)
    assert np.array_equal(a.dense("B2").sum(axis=0), np.ones(6))
    sensed = np.argmax(a.dense("C2"), axis=1)
    assert sensed.size == 8 and np.all(np.diff(sensed) > 0)


def test_grid_2d_partial_sensing():
    s = grid_2d(3, 3, actuator_density=0.5, sensor_density=0.5, measurement_noise=0.2)
    assert (s.n_states, s.n_inputs, s.n_outputs) == (9, 4, 4) and not s.state_feedback
    np.testing.assert_array_equal(s.dense("A"), grid_2d(3, 3).dense("A"))
    np.testing.assert_array_equal(s.dense("D21")[:, 9:], 0.2 * np.eye(4))


@pytest.mark.parametrize("sensors", ["phase", "frequency", "all"])
def test_power_grid_sensors(sensors):
    n = 6
    base = power_grid(n, rng=3)
    s = power_grid(n, rng=3, sensors=sensors, measurement_noise=0.05, process_noise=2.0)
    for k in ("A", "B2", "C1", "D12"):
        np.testing.assert_array_equal(s.dense(k), base.dense(k), err_msg=k)
    measured = {"phase": np.arange(0, 2 * n, 2), "frequency": np.arange(1, 2 * n, 2), "all": np.arange(2 * n)}[sensors]
    p = measured.size
    assert not s.state_feedback and s.n_outputs == p
    np.testing.assert_array_equal(s.dense("C2"), selection(2 * n, measured).T)
    np.testing.assert_array_equal(s.dense("B1"), np.hstack([2.0 * np.eye(2 * n), np.zeros((2 * n, p))]))
    np.testing.assert_array_equal(s.dense("D21"), np.hstack([np.zeros((p, 2 * n)), 0.05 * np.eye(p)]))
    A, C2 = s.dense("A"), s.dense("C2")
    if sensors == "frequency":
        # the common angle mode (eigenvalue 1) is invisible to frequency sensors
        mode = np.zeros(2 * n)
        mode[0::2] = 1.0
        np.testing.assert_allclose(A @ mode, mode, atol=1e-14)
        np.testing.assert_array_equal(C2 @ mode, 0.0)
        assert not pbh_ok(A.T, C2.T)
    else:
        assert pbh_ok(A.T, C2.T)  # phase angles give the frequencies through two consecutive samples
    sparse = power_grid(n, rng=3, sensors=sensors, measurement_noise=0.05, process_noise=2.0, sparse=True)
    for k in NAMES:
        np.testing.assert_array_equal(sparse.dense(k), s.dense(k), err_msg=k)


@pytest.mark.parametrize(
    "build, error, match",
    [
        (lambda: chain(5, actuator_density=0.0), InvalidValueError, "actuator_density"),
        (lambda: chain(5, actuator_density=1.5), InvalidValueError, "actuator_density"),
        (lambda: chain(5, actuator_density="half"), InvalidTypeError, "actuator_density"),
        (lambda: chain(5, sensor_density=-0.1), InvalidValueError, "sensor_density"),
        (lambda: chain(5, placement="middle"), InvalidValueError, "placement"),
        (lambda: chain(5, placement=3), InvalidTypeError, "placement"),
        (lambda: chain(5, measurement_noise=0.1), InvalidValueError, "sensor_density"),
        (lambda: chain(5, sensor_density=0.5, measurement_noise=-1.0), InvalidValueError, "measurement_noise"),
        (lambda: chain(5, process_noise=float("nan")), InvalidValueError, "process_noise"),
        (lambda: chain(5, actuator_density=0.5, placement="random", rng="seed"), InvalidValueError, "rng"),
        (lambda: grid_2d(2, 2, sensor_density=2.0), InvalidValueError, "sensor_density"),
        (lambda: power_grid(4, rng=0, sensors="voltage"), InvalidValueError, "sensors"),
        (lambda: power_grid(4, rng=0, sensors=["phase"]), InvalidTypeError, "sensors"),
        (lambda: power_grid(4, rng=0, measurement_noise=0.1), InvalidValueError, "sensors"),
        (lambda: power_grid(4, rng=0, sensors="phase", process_noise=-2), InvalidValueError, "process_noise"),
    ],
)
def test_partial_sensing_bad_input(build, error, match):
    with pytest.raises(error, match=match):
        build()
