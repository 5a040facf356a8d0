r"""Per-node (distributed) implementation of localized SLS controllers.

A localized SLS controller (designed with :class:`~slspy.sls.Locality`) is
implemented where the plant is: every subsystem runs a small controller that
holds only its own rows of the maps and talks only to the nodes its rows read.
:func:`split` cuts an :class:`~slspy.controllers.SLSStateFeedbackController`
or an :class:`~slspy.controllers.SLSOutputFeedbackController` (``D22 = 0``)
into one :class:`NodeController` per node and states the communication as data
(a :class:`CommunicationPlan` of :class:`Message` streams);
:func:`run_in_process` and :func:`run_in_processes` execute the nodes with
explicit message passing (in this process, or one OS process per node
connected by pipes) and equal the central controller.

Nodes
-----
A node is one state of the plant (``n_states`` nodes). Actuator ``k`` belongs
to the node of the largest ``|B2[i, k]|`` and sensor ``s`` to the node of the
largest ``|C2[s, i]|`` (the first on ties), unless ``actuator_nodes`` /
``sensor_nodes`` say otherwise; in state feedback node ``i`` measures ``x_i``.
Node ``i`` runs rows ``i`` of the central recursion. State feedback:

.. math::

    \hat\delta_i[t] &= x_i[t] - \sum_{\tau=2}^{T} \sum_j \Phi_x[\tau]_{ij}\, \hat\delta_j[t+1-\tau], \\
    u_k[t] &= \sum_{\tau=1}^{T} \sum_j \Phi_u[\tau]_{kj}\, \hat\delta_j[t+1-\tau] \quad (k \text{ at node } i).

Output feedback (the recursion of
:class:`~slspy.controllers.SLSOutputFeedbackController` with ``D22 = 0``):

.. math::

    u_k[t] &= \sum_{\tau=1}^{T} \sum_j \Phi_{ux}[\tau]_{kj}\, \beta_j[t+1-\tau]
              + \sum_{\tau=0}^{T} \sum_s \Phi_{uy}[\tau]_{ks}\, y_s[t-\tau], \\
    \beta_i[t+1] &= -\sum_{\tau=2}^{T} \sum_j \Phi_{xx}[\tau]_{ij}\, \beta_j[t+2-\tau]
                    - \sum_{\tau=1}^{T} \sum_s \Phi_{xy}[\tau]_{is}\, y_s[t+1-\tau].

Messages
--------
A message stream carries one float per step: node ``source`` publishes
``signal[index]`` at every step ``s`` (``"delta"``: ``delta_index[s]``;
``"y"``: the measurement ``y_index[s]``; ``"beta"``: ``beta_index[s + 1]``,
formed at step ``s``). The target first uses the value of step ``s`` at step
``s + delay``: ``delay`` is the smallest lag over the non-zero entries that
read it (``tau - 1`` for ``Phi_x``, ``Phi_u``, ``Phi_xx``, ``Phi_xy``, and
``tau`` for ``Phi_ux``, ``Phi_uy``). The value must be at the target before it
computes step ``s + delay`` (``delay = 0``: within the step, after the source
has formed it and before the target forms ``u[s]``). The runners deliver every
message exactly ``delay`` steps after it was produced, and a node computes only
with what it received.

Locality (the convention of :func:`~slspy.synthesis.sls.constraints.locality_patterns`)
makes ``Phi[tau]_{ij}`` zero unless ``hops(i, j) <= d - 1`` and
``hops(i, j) <= k(tau)``, ``k(tau) = floor(comm_speed (tau - act_delay))``
(the number of hops the information pattern has grown by ``tau``), where
``hops(i, j)`` is the shortest path from node ``i`` to node ``j`` in the
communication graph (``|A| > 0`` or the ``Locality``'s ``graph``). In state
feedback a message of ``delay`` ``D`` over ``h`` hops therefore satisfies
``h <= d - 1`` and ``h <= floor(comm_speed (D + 1 - act_delay))``.
:func:`split` refuses a controller whose maps leave the locality's supports.
"""

from __future__ import annotations

import copy
import multiprocessing
import struct
import traceback
from collections import defaultdict
from multiprocessing.connection import wait
from typing import Any

import numpy as np

from slspy._validation import as_count, as_positive_float, as_signal, readonly
from slspy.codegen._node_plan import (  # noqa: F401 (SIGNALS: re-exported)
    SIGNALS,
    CommunicationPlan,
    DistributedController,
    Message,
    NodeController,
    NodeRun,
)
from slspy.codegen._node_plot import plot_plan
from slspy.codegen._node_split import split
from slspy.exceptions import (
    DimensionError,
    InvalidTypeError,
    InvalidValueError,
    NodeProcessError,
)

__all__ = [
    "Message",
    "CommunicationPlan",
    "NodeController",
    "DistributedController",
    "NodeRun",
    "NodeProcessError",
    "split",
    "run_in_process",
    "run_in_processes",
    "plot_plan",
]

# The model (Message ... NodeRun, and SIGNALS, kept here as nodes.SIGNALS), split() and plot_plan() live in
# _node_plan, _node_split and _node_plot; the runners are here, next to NodeProcessError, which they raise.


# -- runners -------------------------------------------------------------------------------------


def _check_run(network: Any, y: Any) -> np.ndarray:
    if not isinstance(network, DistributedController):
        raise InvalidTypeError(f"the runner needs the DistributedController that split() returns; got "
                               f"{type(network).__name__}.")
    y = as_signal(y, "y", vector=False)
    if y.shape[1] != network.n_measurements:
        raise DimensionError(f"y must be (steps, {network.n_measurements}), one measurement (the state in state "
                             f"feedback) per row; got {y.shape}.")
    if not np.isfinite(y).all():
        raise InvalidValueError("y must be finite; it has NaN or inf entries.")
    return y


def run_in_process(network: DistributedController, y: Any) -> NodeRun:
    """Run every node in this process on the measurements ``y``, with explicit, delayed message passing.

    Each step every node advances, receives the messages due (produced ``delay`` steps earlier), publishes
    what it forms from its own measurements (a zero-delay stream is delivered within the step, the others are
    queued), commands its actuators and forms the rest of its state (output feedback's ``beta``), which is
    queued too. A node never sees another node's measurement or state but through messages.

    Parameters
    ----------
    network : DistributedController
        From :func:`split` (left untouched: the runner works on copies of its nodes).
    y : array_like, shape (steps, n_measurements)
        The measurements, one row per step (the state ``x`` for state feedback).

    Returns
    -------
    NodeRun
        ``u`` (steps, n_inputs), equal to the central controller's ``output`` on the same ``y``, and the
        messages delivered per step.

    See Also
    --------
    run_in_processes : one OS process per node.
    split : builds the network.

    Examples
    --------
    >>> import numpy as np, slspy
    >>> from slspy.sls import SLS, H2, Locality
    >>> from slspy.codegen.nodes import split, run_in_process
    >>> plant, locality = slspy.systems.chain(n=6), Locality(d=3, comm_speed=2, act_delay=1)
    >>> result = (SLS(horizon=10) + H2() + locality).solve(plant)
    >>> run = run_in_process(split(result.controller, plant, locality=locality), np.ones((5, 6)))
    >>> run.u.shape, run.delivered.tolist()
    ((5, 6), [0, 18, 18, 18, 18])
    """
    y = _check_run(network, y)
    nodes = [copy.deepcopy(node) for node in network.nodes]
    for node in nodes:
        node.reset()
    outgoing: list[dict[tuple[str, int], list[Message]]] = [defaultdict(list) for _ in nodes]
    for message in network.plan.messages:
        outgoing[message.source][(message.signal, message.index)].append(message)
    queue: dict[int, list[tuple[Message, float]]] = defaultdict(list)  # due step -> messages
    u = np.zeros((y.shape[0], network.n_inputs))
    delivered = np.zeros(y.shape[0], dtype=int)

    def send(node: NodeController, channels: tuple[tuple[str, int], ...], values: np.ndarray, t: int,
             now: list[tuple[Message, float]]) -> None:
        for channel, value in zip(channels, values):
            for message in outgoing[node.node][channel]:
                (now if message.delay == 0 else queue[t + message.delay]).append((message, float(value)))

    def deliver(items: list[tuple[Message, float]], t: int) -> None:
        for message, value in items:
            nodes[message.target].receive((message.signal, message.index), value, message.delay)
            delivered[t] += 1

    for t in range(y.shape[0]):
        for node in nodes:
            node.advance()
        deliver(queue.pop(t, []), t)
        now: list[tuple[Message, float]] = []
        for node in nodes:
            send(node, node.published, node.publish(y[t, list(node.sensors)]), t, now)
        deliver(now, t)
        late: list[tuple[Message, float]] = []
        for node in nodes:
            u[t, list(node.actuators)] = node.control()
            send(node, node.finished, node.finish(), t, late)
        if late:  # split never plans it: what finish() forms is first used a step later
            raise InvalidValueError("the plan has a zero-delay stream of a value formed after the commands "
                                    "(output feedback's beta); use the plan that split() returns.")
    return NodeRun(u=readonly(u), delivered=readonly(delivered))


def _receive(conn: Any, timeout: float, what: str) -> Any:
    if not conn.poll(timeout):
        raise TimeoutError(f"no {what} within {timeout:g} s")
    return conn.recv()


_WIRE = struct.Struct("<qd")  # a message on a pipe: the step that produced the value, and the value


def _node_main(node: NodeController, control: Any, inbox: list[tuple[Message, Any]],
               outbox: list[tuple[Message, Any]], timeout: float) -> None:
    """The loop of one node process: runs the chunks of steps the parent sends, talks to its peers over pipes."""
    delayed = [(m, c) for m, c in inbox if m.delay > 0]
    instant = [(m, c) for m, c in inbox if m.delay == 0]
    links: dict[tuple[str, int], list[Any]] = defaultdict(list)
    for message, conn in outbox:
        links[(message.signal, message.index)].append(conn)

    def read(group: list[tuple[Message, Any]], t: int) -> None:
        for message, conn in group:
            if t < message.delay:
                continue  # nothing was produced before step 0
            if not conn.poll(timeout):
                raise TimeoutError(f"no {message.signal}[{message.index}] from node {message.source} within "
                                   f"{timeout:g} s at step {t}")
            step, value = _WIRE.unpack(conn.recv_bytes())
            if step != t - message.delay:
                raise RuntimeError(f"node {message.source} sent step {step}, expected {t - message.delay}")
            node.receive((message.signal, message.index), value, message.delay)

    def write(channels: tuple[tuple[str, int], ...], values: np.ndarray, t: int) -> None:
        for channel, value in zip(channels, values):
            packet = _WIRE.pack(t, float(value))
            for conn in links[channel]:
                conn.send_bytes(packet)

    try:
        node.reset()
        while True:
            command = _receive(control, timeout, "command from the parent")
            if command[0] == "stop":
                break
            _, first, y_local = command
            u = np.zeros((len(y_local), len(node.actuators)))
            for k, y_t in enumerate(y_local):
                t = first + k
                node.advance()
                read(delayed, t)
                write(node.published, node.publish(y_t), t)
                read(instant, t)
                u[k] = node.control()
                write(node.finished, node.finish(), t)
            control.send(("u", first, u))
    except BaseException:  # report anything to the parent, then exit
        try:
            control.send(("error", node.node, traceback.format_exc(limit=5)))
        except (OSError, EOFError, ValueError):
            pass
    finally:
        for conn in [control, *(c for _, c in outbox), *(c for _, c in inbox)]:
            conn.close()


def _stop(processes: list[Any], parents: list[Any], child_ends: list[Any], *, grace: float) -> None:
    """Ask every node to stop, wait ``grace`` seconds, then terminate or kill each: none outlives the run."""
    for parent in parents:
        try:
            parent.send(("stop",))
        except (OSError, ValueError):
            pass
    for process in processes:
        process.join(timeout=grace)
    for process in processes:
        if process.is_alive():
            process.terminate()
            process.join(timeout=2.0)
        if process.is_alive():
            process.kill()
            process.join()
    for conn in [*parents, *child_ends]:
        conn.close()


def run_in_processes(network: DistributedController, y: Any, *, start_method: str = "spawn",
                     timeout: float = 30.0, chunk: int = 256) -> NodeRun:
    """Run every node in its own OS process, the nodes connected by pipes as the plan says.

    One :func:`multiprocessing.Pipe` per message stream links two node processes directly; the parent only
    hands each node its measurements (``chunk`` steps at a time) and collects its commands.
    Within a chunk the nodes run on their own, each blocking only on the messages it needs, so a node can run
    at most ``chunk`` steps ahead of another: a stream never holds more than ``chunk + delay`` messages of 16
    bytes, which stay below a pipe's buffer, so no send blocks and the network cannot deadlock. A message
    carries its production step, and a node reads a stream of delay ``D`` at step ``t`` for the value of step
    ``t - D`` only, so a late or out-of-order message is an error, not a silent change. The processes are
    daemons and are always joined (terminated, then killed, if they do not stop): none outlives the call, also
    when it raises. A node whose parent vanished gives up after ``timeout`` seconds.

    Parameters
    ----------
    network : DistributedController
        From :func:`split`.
    y : array_like, shape (steps, n_measurements)
        The measurements, one row per step (the state ``x`` for state feedback).
    start_method : {"spawn", "forkserver", "fork"}, default "spawn"
        How the processes start (see :mod:`multiprocessing`). ``"spawn"`` re-imports slspy in every node
        (seconds each); ``"fork"`` is fast where it is safe (a process without threads).
    timeout : float, default 30
        Seconds any process waits for a message before it gives up.
    chunk : int, default 256
        Steps the parent hands out at once (at most 2048).

    Returns
    -------
    NodeRun
        As :func:`run_in_process` (``delivered`` counted from the streams the processes read).

    Raises
    ------
    NodeProcessError
        A node failed (its traceback is in the message), stopped answering within ``timeout``, or died.

    See Also
    --------
    run_in_process : the same run in this process (same results).
    NodeProcessError : raised when a node fails.

    Examples
    --------
    >>> import numpy as np, slspy
    >>> from slspy.sls import SLS, H2, Locality
    >>> from slspy.codegen.nodes import split, run_in_process, run_in_processes
    >>> plant, locality = slspy.systems.chain(n=4), Locality(d=2, comm_speed=1, act_delay=0)
    >>> network = split((SLS(horizon=8) + H2() + locality).solve(plant).controller, plant, locality=locality)
    >>> x = np.random.default_rng(0).standard_normal((50, 4))
    >>> run = run_in_processes(network, x)  # doctest: +SKIP
    >>> bool(np.allclose(run.u, run_in_process(network, x).u, rtol=1e-12))  # doctest: +SKIP
    True
    """
    y = _check_run(network, y)
    timeout = as_positive_float(timeout, "timeout")
    chunk = as_count(chunk, "chunk", minimum=1)
    if chunk > 2048:  # 2048 + T messages of 16 bytes (plus headers) stay below Linux's 64 KiB pipe buffer
        raise InvalidValueError(f"chunk must be at most 2048 steps (so that no pipe fills up); got {chunk}.")
    methods = multiprocessing.get_all_start_methods()
    if start_method not in methods:
        raise InvalidValueError(f"start_method must be one of {methods}; got {start_method!r}.")
    ctx = multiprocessing.get_context(start_method)
    n, steps = len(network.nodes), y.shape[0]
    inbox: list[list[tuple[Message, Any]]] = [[] for _ in range(n)]
    outbox: list[list[tuple[Message, Any]]] = [[] for _ in range(n)]
    child_ends: list[Any] = []
    parents: list[Any] = []
    processes: list[Any] = []
    delivered = np.zeros(steps, dtype=int)
    finished = False
    try:
        for message in network.plan.messages:
            reader, writer = ctx.Pipe(duplex=False)
            inbox[message.target].append((message, reader))
            outbox[message.source].append((message, writer))
            child_ends += [reader, writer]
            delivered[message.delay:] += 1  # the node reads this stream at every step from t = delay on
        for i, node in enumerate(network.nodes):
            parent, child = ctx.Pipe()
            parents.append(parent)
            child_ends.append(child)
            process = ctx.Process(target=_node_main, args=(node, child, inbox[i], outbox[i], timeout),
                                  name=f"slspy-node-{i}", daemon=True)
            process.start()
            processes.append(process)
        for conn in child_ends:  # the children hold their own copies now
            conn.close()
        u = np.zeros((steps, network.n_inputs))
        for first in range(0, steps, chunk):
            last = min(first + chunk, steps)
            for i, parent in enumerate(parents):
                parent.send(("run", first, y[first:last, list(network.nodes[i].sensors)].copy()))
            waiting = dict(zip(parents, range(n)))
            while waiting:  # answers in any order, so that the first failure is reported at once
                ready = wait(list(waiting), timeout)
                if not ready:
                    late = sorted(waiting.values())
                    state = ", ".join(f"{i} ({'running' if processes[i].is_alive() else 'died'})" for i in late)
                    raise NodeProcessError(
                        f"nodes {state} did not answer for steps {first}..{last - 1} within {timeout:g} s; "
                        "increase timeout, or check the nodes' errors."
                    )
                for conn in ready:
                    i = waiting.pop(conn)
                    try:
                        reply = conn.recv()
                    except (EOFError, OSError) as exc:
                        raise NodeProcessError(f"node {i} died during steps {first}..{last - 1} "
                                               f"({exc or type(exc).__name__}).") from None
                    if reply[0] == "error":
                        raise NodeProcessError(
                            f"node {reply[1]} failed in steps {first}..{last - 1}:\n{reply[2]}")
                    u[first:last, list(network.nodes[i].actuators)] = reply[2]
        finished = True
        return NodeRun(u=readonly(u), delivered=readonly(delivered))
    finally:
        # after a failure the other nodes may wait for a message that never comes: stop them at once
        _stop(processes, parents, child_ends, grace=min(timeout, 5.0) if finished else 0.0)

