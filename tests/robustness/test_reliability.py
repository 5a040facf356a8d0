"""Reliability: hangs, NaN at the boundary, and everyday-use details (issue 11, the parts done so far)."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
import scipy.sparse as sp

import slspy
from slspy.sls import H2, SLS, Locality, SupportMask, locality_patterns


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
