"""The per-node implementation of localized SLS controllers (slspy.codegen.nodes), state and output feedback.

References are independent of the code under test: the central controller
(slspy's FIR realization) on a closed loop simulated here, hop distances from
scipy's breadth-first shortest paths, and the locality counter written out in
this file; the plan is checked against the non-zeros of the solved maps.
"""

from __future__ import annotations

import multiprocessing
import sys
import time

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.sparse.csgraph import shortest_path
from sls_helpers import output_feedback_chain

import slspy
from slspy.codegen import nodes as node_module
from slspy.codegen.nodes import (
    CommunicationPlan,
    DistributedController,
    NodeController,
    NodeProcessError,
    plot_plan,
    run_in_process,
    run_in_processes,
    split,
)
from slspy.controllers.sls import SLSStateFeedbackController
from slspy.fir import SparseFIRMap
from slspy.sls import H2, SLS, Locality

STEPS = 500
# fork starts a node in milliseconds; spawn re-imports slspy in each of the 10 nodes (seconds each on a loaded
# 2-core machine). Python 3.12+ warns about fork in a process with threads, so there the test uses spawn.
START = "fork" if "fork" in multiprocessing.get_all_start_methods() and sys.version_info < (3, 12) else "spawn"

_designs: dict = {}


def design(n=10, d=3, comm_speed=2, act_delay=1, horizon=20, **chain_options):
    """A localized H2 design on the paper's chain (cached: each is solved once per session).

    ``sensor_density`` makes it output feedback (the paper's LQG setup)."""
    key = (n, d, comm_speed, act_delay, horizon, tuple(sorted(chain_options.items())))
    if key not in _designs:
        plant = slspy.systems.chain(n=n, **chain_options)
        locality = Locality(d=d, comm_speed=comm_speed, act_delay=act_delay)
        result = (SLS(horizon=horizon) + H2() + locality).solve(plant)
        _designs[key] = (plant, locality, result)
    return _designs[key]


def closed_loop(plant, controller, steps, seed):
    """The plant driven by Gaussian noise under the central controller: measurements y[t] and commands u[t].

    State feedback measures ``y = x``; output feedback ``y = C2 x + D21 w`` (``D22 = 0``).
    """
    rng = np.random.default_rng(seed)
    A, B1, B2 = (np.asarray(plant.dense(k)) for k in ("A", "B1", "B2"))
    C2, D21 = (np.eye(plant.n_states), None) if plant.state_feedback else (plant.dense("C2"), plant.dense("D21"))
    controller.reset()
    x = np.zeros(plant.n_states)
    ys, us = [], []
    for _ in range(steps):
        w = rng.standard_normal(plant.n_disturbances)
        y = C2 @ x + (0 if D21 is None else D21 @ w)
        u = controller.output(y)
        controller.update(y, u)
        ys.append(y)
        us.append(u)
        x = A @ x + B1 @ w + B2 @ u
    return np.array(ys), np.array(us)


def dense_taps(fir):
    return fir.toarray() if hasattr(fir, "toarray") else np.asarray(fir)


def locality_hops(tau, comm_speed, act_delay):
    """How many hops the information pattern has grown by tap ``tau`` (the counter of the locality convention)."""
    counter, hops = -comm_speed * act_delay, 0
    for _ in range(tau):
        counter += comm_speed
        while counter >= 1:
            hops += 1
            counter -= 1
    return hops


def owners_from_b2(plant):
    return np.argmax(np.abs(np.asarray(plant.dense("B2"))), axis=0)


def used_entries(plant, controller):
    """Every non-zero entry a node reads, from the maps and the controller equations of the module docstring.

    Yields ``(target node, source node, signal, index, lag, tau)``: the target reads ``signal[index]``,
    produced at the source, ``lag`` steps after it was produced, through an entry of tap ``tau``.
    """
    act = owners_from_b2(plant)
    if plant.state_feedback:
        phi_x, phi_u = dense_taps(controller.phi_x), dense_taps(controller.phi_u)
        T = phi_x.shape[0] - 1
        for tau in range(1, T + 1):
            if tau >= 2:
                for i, j in zip(*np.nonzero(phi_x[tau])):
                    yield int(i), int(j), "delta", int(j), tau - 1, tau
            for k, j in zip(*np.nonzero(phi_u[tau])):
                yield int(act[k]), int(j), "delta", int(j), tau - 1, tau
        return
    sens = np.argmax(np.abs(np.asarray(plant.dense("C2"))), axis=1)
    xx, ux, xy, uy = (dense_taps(getattr(controller, k)) for k in ("phi_xx", "phi_ux", "phi_xy", "phi_uy"))
    T = xx.shape[0] - 1
    for tau in range(0, T + 1):
        for k, s in zip(*np.nonzero(uy[tau])):
            yield int(act[k]), int(sens[s]), "y", int(s), tau, tau
        if tau >= 1:
            for k, j in zip(*np.nonzero(ux[tau])):
                yield int(act[k]), int(j), "beta", int(j), tau, tau
            for i, s in zip(*np.nonzero(xy[tau])):
                yield int(i), int(sens[s]), "y", int(s), tau - 1, tau
        if tau >= 2:
            for i, j in zip(*np.nonzero(xx[tau])):
                yield int(i), int(j), "beta", int(j), tau - 1, tau


OUTPUT = dict(d=6, comm_speed=2, act_delay=1, horizon=15, sensor_density=1.0)  # the paper's LQG chain

CASES = [
    dict(d=3, comm_speed=2, act_delay=1),  # the paper's chain: every message one step late
    dict(d=3, comm_speed=2, act_delay=0),  # zero-delay messages (within the step) for the first tap of Phi_u
    dict(d=3, comm_speed=1, act_delay=0, n=12),
    dict(d=5, comm_speed=1.5, act_delay=0, n=12, actuator_density=0.5),  # fewer actuators than nodes
    OUTPUT,
]


def _relative_error(a, b):
    return np.abs(a - b).max() / np.abs(b).max()


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(f"{k}{v}" for k, v in c.items()))
def test_in_process_runner_equals_the_central_controller(case):
    plant, locality, result = design(**case)
    network = split(result.controller, plant, locality=locality)
    x, u = closed_loop(plant, result.controller, STEPS, seed=1)
    run = run_in_process(network, x)
    assert run.u.shape == u.shape
    assert _relative_error(run.u, u) < 1e-12
    # the runner delivered what the plan says: every stream once per step from its delay on
    expected = [sum(m.delay <= t for m in network.plan.messages) for t in range(STEPS)]
    np.testing.assert_array_equal(run.delivered, expected)
    # and the split is untouched: a second run gives the same
    np.testing.assert_array_equal(run_in_process(network, x).u, run.u)


def test_sparse_maps_split_like_dense_ones():
    plant, locality, result = design(n=30, sparse=True)
    stored = SLSStateFeedbackController(phi_x=[sp.csr_array(t) for t in dense_taps(result.controller.phi_x)],
                                        phi_u=[sp.csr_array(t) for t in dense_taps(result.controller.phi_u)])
    assert isinstance(stored.phi_x, SparseFIRMap)
    network = split(stored, plant, locality=locality)
    x, u = closed_loop(plant, result.controller, 200, seed=2)
    assert _relative_error(run_in_process(network, x).u, u) < 1e-12
    dense = split(result.controller, plant, locality=locality)
    assert network.plan == dense.plan


def test_process_runner_equals_the_central_controller():
    plant, locality, result = design()
    network = split(result.controller, plant, locality=locality)
    x, u = closed_loop(plant, result.controller, STEPS, seed=3)
    run = run_in_processes(network, x, start_method=START, chunk=128)
    assert _relative_error(run.u, u) < 1e-12
    np.testing.assert_array_equal(run.delivered, network.plan.delivered_per_step(STEPS))
    assert multiprocessing.active_children() == []


def test_process_runner_equals_the_central_output_feedback_controller():
    plant, locality, result = design(**OUTPUT)
    network = split(result.controller, plant, locality=locality)
    y, u = closed_loop(plant, result.controller, STEPS, seed=5)
    run = run_in_processes(network, y, start_method=START)
    assert _relative_error(run.u, u) < 1e-12
    assert multiprocessing.active_children() == []


@pytest.mark.parametrize("case", CASES, ids=lambda c: "-".join(f"{k}{v}" for k, v in c.items()))
def test_every_message_follows_the_locality_and_the_maps(case):
    plant, locality, result = design(**case)
    network = split(result.controller, plant, locality=locality)
    graph = sp.csr_array(np.abs(np.asarray(plant.dense("A"))) > 0).astype(float)
    distance = shortest_path(graph, unweighted=True, directed=True)
    needs: dict[tuple[int, int, str, int], int] = {}  # stream -> first lag of use, from the maps
    for target, source, signal, index, lag, tau in used_entries(plant, result.controller):
        hops = distance[target, source]
        # the solved maps against the Locality's parameters: no entry reads beyond d hops, nor faster than
        # the information pattern (comm_speed hops per step, after act_delay) has grown by its tap
        assert hops <= locality.d - 1, f"node {target} reads node {source}, {hops} hops away, beyond d"
        assert hops <= locality_hops(tau, locality.comm_speed, locality.act_delay), (
            f"{signal}[{index}] from {source} to {target} at tap {tau}: {hops} hops is faster than comm_speed")
        if target != source:
            key = (source, target, signal, index)
            needs[key] = min(needs.get(key, lag), lag)
    got = {(m.source, m.target, m.signal, m.index): m for m in network.plan.messages}
    assert len(got) == len(network.plan.messages)  # one stream per channel and target
    assert set(got) == set(needs), "the plan's streams are not the maps' off-node non-zeros"
    for key, message in got.items():
        assert message.delay == needs[key]  # delivered no later than the first use, and not needlessly early
        assert message.hops == distance[message.target, message.source]
        if plant.state_feedback:  # the stated rule: h <= d - 1 and h <= floor(comm_speed (D + 1 - act_delay))
            assert message.hops <= locality_hops(message.delay + 1, locality.comm_speed, locality.act_delay)


@pytest.mark.parametrize("case", [CASES[0], CASES[3], OUTPUT], ids=["state", "state-few-actuators", "output"])
def test_each_node_holds_only_its_own_rows(case):
    plant, locality, result = design(**case)
    network = split(result.controller, plant, locality=locality)
    act = owners_from_b2(plant)
    # rebuild every map from the nodes' weights alone: it must give the central maps back exactly
    K = result.controller
    if plant.state_feedback:
        phi_x, phi_u = dense_taps(K.phi_x), dense_taps(K.phi_u)
        rebuilt_x, rebuilt_u = np.zeros_like(phi_x), np.zeros_like(phi_u)
        for node in network.nodes:
            assert list(node.actuators) == list(np.flatnonzero(act == node.node))
            for c, (_signal, j) in enumerate(node.channels):
                rebuilt_x[2:, node.node, j] = -node.publish_weights[0, 1:, c][: phi_x.shape[0] - 2]
                rebuilt_u[1:, list(node.actuators), j] = node.control_weights[:, : phi_u.shape[0] - 1, c].T
        np.testing.assert_array_equal(rebuilt_x[2:], phi_x[2:])
        np.testing.assert_array_equal(rebuilt_u[1:], phi_u[1:])
        return
    xx, ux, xy, uy = (dense_taps(getattr(K, k)) for k in ("phi_xx", "phi_ux", "phi_xy", "phi_uy"))
    r_xx, r_ux, r_xy, r_uy = (np.zeros_like(a) for a in (xx, ux, xy, uy))
    T = xx.shape[0] - 1
    for node in network.nodes:
        acts, i = list(node.actuators), node.node
        for c, (signal, j) in enumerate(node.channels):
            if signal == "beta":
                r_ux[1:, acts, j] = node.control_weights[:, 1:, c].T
                r_xx[2:, i, j] = -node.finish_weights[0, 1:T, c]
            else:
                r_uy[:, acts, j] = node.control_weights[:, :, c].T
                r_xy[1:, i, j] = -node.finish_weights[0, :T, c]
    for rebuilt, central, first in ((r_xx, xx, 2), (r_ux, ux, 1), (r_xy, xy, 1), (r_uy, uy, 0)):
        np.testing.assert_array_equal(rebuilt[first:], central[first:])


def test_plan_counts_of_the_paper_chain():
    plant, locality, result = design()
    plan = split(result.controller, plant, locality=locality).plan
    phi_x, phi_u = dense_taps(result.controller.phi_x), dense_taps(result.controller.phi_u)
    # streams = pairs (i, j), i != j, that a node's rows touch; B2 = I so Phi_u's rows are the nodes' own
    touched = (np.abs(phi_x[2:]).sum(axis=0) + np.abs(phi_u[1:]).sum(axis=0)) > 0
    np.fill_diagonal(touched, False)
    assert plan.messages_per_step == touched.sum()
    counts = plan.counts()
    np.testing.assert_array_equal(counts["sent"], touched.sum(axis=0))
    np.testing.assert_array_equal(counts["received"], touched.sum(axis=1))
    assert sum(counts["by_delay"].values()) == sum(counts["by_hops"].values()) == plan.messages_per_step
    assert counts["by_signal"] == {"delta": plan.messages_per_step}
    np.testing.assert_array_equal(plan.delivered_per_step(3), [sum(m.delay <= t for m in plan.messages)
                                                               for t in range(3)])


def test_plot_plan_writes_a_png(tmp_path):
    plant, locality, result = design()
    plan = split(result.controller, plant, locality=locality).plan
    path = tmp_path / "plan.png"
    fig = plot_plan(plan, path=path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(fig.axes) == 2
    with pytest.raises(slspy.InvalidValueError, match="suffix|format"):
        plot_plan(plan, path=tmp_path / "plan.bmp")
    assert not (tmp_path / "plan.bmp").exists()
    with pytest.raises(slspy.OutputPathError):
        plot_plan(plan, path=tmp_path / "missing" / "plan.png")
    with pytest.raises(slspy.InvalidTypeError, match="CommunicationPlan"):
        plot_plan("plan")


# -- bad input ---------------------------------------------------------------------------------


def test_a_controller_that_is_not_localized_is_refused():
    plant, locality, _ = design()
    central = (SLS(horizon=20) + H2()).solve(plant).controller
    with pytest.raises(slspy.InvalidValueError, match="not localized"):
        split(central, plant, locality=locality)
    # a looser design does not fit a tighter locality either
    _, _, loose = design(d=4, comm_speed=2, act_delay=1)
    with pytest.raises(slspy.InvalidValueError, match="not localized"):
        split(loose.controller, plant, locality=locality)


def test_a_controller_that_is_not_sls_is_refused():
    plant, locality, _ = design()
    with pytest.raises(slspy.InvalidTypeError, match="SLSStateFeedbackController"):
        split(slspy.LQR().synthesize(plant), plant, locality=locality)
    with pytest.raises(slspy.InvalidTypeError):
        split("controller", plant, locality=locality)
    # output feedback with D22 != 0 couples every command through (I + Phi_uy[0] D22)^-1
    coupled = output_feedback_chain(6, D22=0.1 * np.eye(6))
    output = (SLS(horizon=8) + H2()).solve(coupled).controller
    with pytest.raises(slspy.NotSupportedError, match="D22"):
        split(output, coupled, locality=Locality(d=6))
    # a central output-feedback design is not localized
    output_plant, output_locality, _ = design(**OUTPUT)
    central = (SLS(horizon=15) + H2()).solve(output_plant).controller
    with pytest.raises(slspy.InvalidValueError, match="not localized"):
        split(central, output_plant, locality=output_locality)


def test_a_wrong_system_or_locality_is_refused():
    plant, locality, result = design()
    with pytest.raises(slspy.DimensionError, match="n_states=8"):
        split(result.controller, slspy.systems.chain(n=8), locality=locality)
    with pytest.raises(slspy.InvalidTypeError, match="LTISystem"):
        split(result.controller, "chain", locality=locality)
    output_plant, output_locality, output = design(**OUTPUT)
    with pytest.raises(slspy.InvalidValueError, match="output-feedback plant"):
        split(result.controller, output_plant, locality=locality)
    with pytest.raises(slspy.InvalidValueError, match="state-feedback plant"):
        split(output.controller, plant, locality=output_locality)
    with pytest.raises(slspy.DimensionError, match="n_outputs"):
        split(output.controller, slspy.systems.chain(n=10, sensor_density=0.5), locality=output_locality)
    for owners in ([0] * 9, [0] * 9 + [10]):
        with pytest.raises(slspy.InvalidValueError, match="sensor_nodes"):
            split(output.controller, output_plant, locality=output_locality, sensor_nodes=owners)
    with pytest.raises(slspy.InvalidValueError, match="sensor_nodes"):
        split(result.controller, plant, locality=locality, sensor_nodes=list(range(10)))
    with pytest.raises(slspy.InvalidTypeError, match="Locality"):
        split(result.controller, plant, locality={"d": 3})
    with pytest.raises(TypeError):
        split(result.controller, plant)  # the locality is required
    for owners in ([0] * 9, [0] * 9 + [10], "nodes", [0.5] * 10):
        with pytest.raises(slspy.InvalidValueError, match="actuator_nodes"):
            split(result.controller, plant, locality=locality, actuator_nodes=owners)


def test_runners_refuse_bad_signals():
    plant, locality, result = design()
    network = split(result.controller, plant, locality=locality)
    for runner in (run_in_process, run_in_processes):
        with pytest.raises(slspy.DimensionError, match=r"\(steps, 10\)"):
            runner(network, np.zeros((5, 9)))
        with pytest.raises(slspy.InvalidValueError, match="finite"):
            runner(network, np.full((5, 10), np.nan))
        with pytest.raises(slspy.InvalidTypeError, match="DistributedController"):
            runner(result.controller, np.zeros((5, 10)))
    with pytest.raises(slspy.InvalidValueError, match="start_method"):
        run_in_processes(network, np.zeros((5, 10)), start_method="thread")
    with pytest.raises(slspy.InvalidValueError, match="chunk"):
        run_in_processes(network, np.zeros((5, 10)), chunk=10**6)
    assert multiprocessing.active_children() == []


# -- failures in the node processes --------------------------------------------------------------

pytestmark_fork = pytest.mark.skipif(START != "fork", reason="the failing node is patched in the parent; "
                                     "only a forked child inherits the patch")


@pytestmark_fork
def test_a_failing_node_raises_and_leaves_no_process(monkeypatch):
    plant, locality, result = design()
    network = split(result.controller, plant, locality=locality)
    original = NodeController.publish

    def publish(self, measurements):
        if self.node == 4 and np.any(measurements):
            raise ArithmeticError("sensor 4 is broken")
        return original(self, measurements)

    monkeypatch.setattr(NodeController, "publish", publish)
    x = np.ones((50, 10))
    with pytest.raises(NodeProcessError, match="sensor 4 is broken"):
        run_in_processes(network, x, start_method="fork", timeout=5.0)
    assert multiprocessing.active_children() == []


@pytestmark_fork
def test_a_hanging_node_times_out_and_is_terminated(monkeypatch):
    plant, locality, result = design()
    network = split(result.controller, plant, locality=locality)
    original = NodeController.control

    def control(self):
        if self.node == 7:
            time.sleep(60)
        return original(self)

    monkeypatch.setattr(NodeController, "control", control)
    start = time.perf_counter()
    with pytest.raises(NodeProcessError, match="did not answer|failed"):
        run_in_processes(network, np.ones((5, 10)), start_method="fork", timeout=0.5)
    assert time.perf_counter() - start < 15.0
    assert multiprocessing.active_children() == []


def test_the_module_names_its_public_objects():
    assert set(node_module.__all__) >= {"split", "run_in_process", "run_in_processes", "plot_plan",
                                        "CommunicationPlan", "DistributedController", "NodeController"}
    assert issubclass(NodeProcessError, slspy.SLSpyError) and issubclass(NodeProcessError, RuntimeError)
    assert CommunicationPlan.__dataclass_params__.frozen and DistributedController.__dataclass_params__.frozen


def test_process_runner_with_spawned_nodes():
    # the default start method: every node a fresh interpreter (small, since each re-imports slspy)
    plant, locality, result = design(n=3, d=2, comm_speed=1, act_delay=0, horizon=6)
    network = split(result.controller, plant, locality=locality)
    x, u = closed_loop(plant, result.controller, 60, seed=4)
    run = run_in_processes(network, x, chunk=16)
    assert _relative_error(run.u, u) < 1e-12
    assert multiprocessing.active_children() == []
