"""examples/mpc_examples.py: its closed-loop costs against hand-written loops of the cvxpy references."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from mpc_reference import example_args, examples, reference

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.fixture(scope="module")
def script():
    sys.path.insert(0, str(EXAMPLES))
    try:
        import mpc_examples
    finally:
        sys.path.pop(0)
    return mpc_examples


def reference_closed_loop(e: dict) -> float:
    """The data header's closed-loop cost: x'Qx over the held states x(0..steps-1), u'Ru over steps-1 inputs."""
    A, B, Qs, Rs = (np.array(e[k], dtype=float) for k in ("A", "B2", "Q_sqrt", "R_sqrt"))
    w = np.zeros((e["steps"], A.shape[0]))
    if "w" in e:
        w[: len(e["w"])] = np.array(e["w"])[: e["steps"]]
    x, cost = np.array(e["x0"], dtype=float), 0.0
    for t in range(e["steps"] - 1):
        u = reference(A, B, Qs, Rs, e["horizon"], x, **example_args(e))["u0"]
        cost += np.sum((Qs @ x) ** 2) + np.sum((Rs @ u) ** 2)
        x = A @ x + B @ u + w[t]
    return cost + float(np.sum((Qs @ x) ** 2))


@pytest.mark.parametrize("name", ["nominal_coupled_C", "robust_locally_bounded"])
def test_example_closed_loop_cost_matches_the_reference_loop(script, name):
    e = examples()[name]
    res = script.closed_loop(e, solver_options=dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10))
    np.testing.assert_allclose(res["cost"], reference_closed_loop(e), rtol=1e-6)
    assert res["x"].shape == (e["steps"], len(e["x0"]))
    assert res["iterations"] > 0 and res["median_step_s"] > 0


def test_every_example_in_the_data_builds(script):
    data = examples()
    assert set(data) == set(script.load_examples())
    for e in data.values():
        mpc, plant, w = script.build(e)
        assert mpc.horizon == e["horizon"] and mpc.locality == e["locality_d"]
        assert w.shape == (e["steps"], plant.n_states)
        assert (mpc.disturbance is None) == ("disturbance" not in e)
