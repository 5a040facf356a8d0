"""Reliability: hangs, NaN at the boundary, large sparse closed loops, and everyday-use details."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
import scipy.sparse as sp

import slspy
from slspy import LQR  # noqa: E402
from slspy.analysis import closed_loop  # noqa: E402
from slspy.sls import H2, SLS, Locality, SupportMask, locality_patterns
from slspy.systems import chain  # noqa: E402


def _naive_patterns(A, B2, *, horizon, d, comm_speed, act_delay):
    """The locality convention step by step, dense, as docs/sls.md states it (the independent reference)."""
    C = np.abs(np.asarray(A)) > 0
    n = C.shape[0]
    L = np.eye(n, dtype=bool)
    for _ in range(d - 1):
        L = (L.astype(int) @ C.astype(int)) > 0
    info, counter, px, pu = np.eye(n, dtype=bool), -comm_speed * act_delay, [], []
    absBt = (np.abs(np.asarray(B2)) > 0).T
    for _ in range(horizon):
        counter += comm_speed
        while counter >= 1 - 1e-12:
            info = (C.astype(int) @ info.astype(int)) > 0
            counter -= 1
        px.append(info & L)
        pu.append((absBt.astype(int) @ px[-1].astype(int)) > 0)
    return px, pu


@pytest.mark.parametrize("graph", ["chain", "cycle without self-loops"])
def test_huge_locality_parameters_do_not_hang_and_match_the_convention(graph):
    """Reproduction: Locality(d=10**7) or comm_speed=1e7 looped for minutes on a 6-state plant."""
    n = 6
    if graph == "chain":
        A = slspy.systems.chain(n).dense("A")
    else:  # a directed cycle: powers of C permute, never saturate
        A = np.roll(np.eye(n), 1, axis=1)
    B2 = np.eye(n)
    for d, speed, delay in [(10**7, 1.0, 0.0), (3, 1e7, 0.0), (10**7, 1e7, 2.0), (4, 2.5, 1.5), (7, 13.0, 0.0)]:
        t = time.perf_counter()
        px, pu = locality_patterns(A, B2, horizon=9, d=d, comm_speed=speed, act_delay=delay)
        assert time.perf_counter() - t < 5.0
        if d <= 10 and speed <= 20:
            want_x, want_u = _naive_patterns(A, B2, horizon=9, d=d, comm_speed=speed, act_delay=delay)
            for a, b in zip(px, want_x):
                assert np.array_equal(a.toarray(), b)
            for a, b in zip(pu, want_u):
                assert np.array_equal(a.toarray(), b)
    # huge d equals d = n (the pattern is the whole reachable set), on the chain
    if graph == "chain":
        system = slspy.systems.chain(n)
        big = (SLS(horizon=8) + H2() + Locality(d=10**7)).solve(system)
        ref = (SLS(horizon=8) + H2() + Locality(d=n)).solve(system)
        assert big.objective_value == ref.objective_value


def test_non_finite_locality_graphs_and_masks_are_refused():
    """Reproduction: a NaN in Locality(graph=...) counted as an edge on one path and no edge on another."""
    graph = np.eye(4)
    graph[0, 1] = np.nan
    with pytest.raises(slspy.InvalidValueError, match="graph"):
        Locality(d=2, graph=graph)
    with pytest.raises(slspy.InvalidValueError, match="graph"):
        Locality(d=2, graph="ring")
    mask = np.ones((4, 4))
    mask[1, 2] = np.nan
    with pytest.raises(slspy.InvalidValueError, match="NaN"):
        SupportMask({"x": mask})
    with pytest.raises(slspy.InvalidValueError, match="booleans or numbers"):
        SupportMask({"x": np.array([["a"]])})
    # a sparse graph is fine and equals its dense version
    system = slspy.systems.chain(5)
    g = system.dense("A") != 0
    a = (SLS(horizon=6) + H2() + Locality(d=2, graph=sp.csr_array(g.astype(float)))).solve(system)
    b = (SLS(horizon=6) + H2() + Locality(d=2, graph=g.astype(float))).solve(system)
    assert a.objective_value == b.objective_value


def test_cli_has_a_version():
    out = subprocess.run([sys.executable, "-m", "slspy.cli", "--version"], capture_output=True, text=True)
    if out.returncode != 0:  # the module may not be runnable with -m: call main directly
        with pytest.raises(SystemExit) as exit_info:
            slspy.cli.main(["--version"])
        assert exit_info.value.code == 0
        return
    assert out.stdout.strip() == f"slspy {slspy.__version__}"


# -- large sparse closed loops -----------------------------------------------------------------------------------------


def test_closed_loop_of_a_large_sparse_plant_is_refused_before_densifying():
    """Reproduction: ``closed_loop(chain(20000, sparse=True), LQR().synthesize(...))`` (or
    ``check_closed_loop_stability(..., method="spectral")``) densified the plant and formed a 20000 x 20000 ``Ac``
    with no memory estimate. It now raises ResourceLimitError first; ``method="auto"`` falls back to the simulation,
    whose verdict matches the spectral one on a plant small enough for both.
    """
    import tracemalloc

    from slspy.analysis import check_closed_loop_stability, spectral_radius

    plant = chain(150, sparse=True)
    controller = LQR().synthesize(plant)
    tracemalloc.start()
    try:
        with pytest.raises(slspy.ResourceLimitError, match="dense closed loop of a 150-state plant"):
            closed_loop(plant, controller, max_bytes=1e6)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1.5 * controller.K.nbytes + 1e5  # the static gain's realization only: no dense plant, no Ac
    Ac = closed_loop(plant, controller)[0]
    K = controller.K
    assert spectral_radius(Ac) == pytest.approx(spectral_radius(plant.dense("A") + plant.dense("B2") @ K), rel=1e-12)
    report = check_closed_loop_stability(plant, controller, method="simulation", rng=0, horizon=200)
    assert report.stable == (spectral_radius(Ac) < 1)
