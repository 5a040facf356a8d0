r"""Per-node (distributed) implementation of localized SLS state-feedback controllers.

A localized SLS controller (designed with :class:`~slspy.sls.Locality`) is
implemented where the plant is: every subsystem runs a small controller that
holds only its own rows of the maps and talks only to the nodes its rows read.
:func:`split` cuts a :class:`~slspy.controllers.SLSStateFeedbackController`
into one :class:`NodeController` per node and states the communication as data
(a :class:`CommunicationPlan` of :class:`Message` streams);
:func:`run_in_process` and :func:`run_in_processes` execute the nodes with
explicit message passing (in this process, or one OS process per node
connected by pipes) and equal the central controller.

Nodes
-----
A node is one state of the plant (``n_states`` nodes, node ``i`` measures
``x_i``). Actuator ``k`` belongs to the node of the largest ``|B2[i, k]|``
(the first on ties) unless ``actuator_nodes`` says otherwise. Node ``i``
computes its disturbance estimate and its actuators' commands,

.. math::

    \hat\delta_i[t] &= x_i[t] - \sum_{\tau=2}^{T} \sum_j \Phi_x[\tau]_{ij}\, \hat\delta_j[t+1-\tau], \\
    u_k[t] &= \sum_{\tau=1}^{T} \sum_j \Phi_u[\tau]_{kj}\, \hat\delta_j[t+1-\tau]
    \quad (k \text{ at node } i),

the rows ``i`` of the central recursion of
:class:`~slspy.controllers.SLSStateFeedbackController`.

Messages
--------
The only signal that travels is ``"delta"``: node ``j`` publishes
``delta_j[s]`` at step ``s``. Node ``i`` needs it from ``j`` when some
``Phi_x[tau][i, j]`` (``tau >= 2``) or ``Phi_u[tau][k, j]`` (``k`` at node
``i``) is non-zero; it first uses ``delta_j[s]`` at step ``s + tau - 1``, so
the stream ``j -> i`` has ``delay = min (tau - 1)`` over those entries: the
value produced at step ``s`` must be at ``i`` before ``i`` computes step
``s + delay`` (``delay = 0``: within the step, after ``j`` has formed
``delta_j[s]`` and before ``i`` forms ``u[s]``). The runners deliver every
message exactly ``delay`` steps after it was produced, and a node computes only
with what it received.

Locality (the convention of :func:`~slspy.synthesis.sls.constraints.locality_patterns`)
makes ``Phi[tau]_{ij}`` zero unless ``hops(i, j) <= d - 1`` and
``hops(i, j) <= k(tau)``, ``k(tau) = floor(comm_speed (tau - act_delay))``
(the number of hops the information pattern has grown by ``tau``), where
``hops(i, j)`` is the shortest path from ``i`` to ``j`` in the communication
graph (``|A| > 0`` or the ``Locality``'s ``graph``). A message of ``delay``
``D`` over ``h`` hops therefore satisfies ``h <= d - 1`` and
``h <= floor(comm_speed (D + 1 - act_delay))``. :func:`split` refuses a
controller whose maps leave the locality's supports.
"""

from __future__ import annotations

import copy
import multiprocessing
import os
import struct
import traceback
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from slspy._io import atomic_write, check_output_path
from slspy._validation import as_count, as_positive_float, as_signal, readonly
from slspy.controllers.sls import SLSOutputFeedbackController, SLSStateFeedbackController
from slspy.exceptions import (
    DimensionError,
    InvalidTypeError,
    InvalidValueError,
    NotSupportedError,
    SLSpyError,
)
from slspy.fir import SparseFIRMap
from slspy.synthesis.sls.constraints import Locality
from slspy.systems.lti import LTISystem

if TYPE_CHECKING:
    from matplotlib.figure import Figure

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

#: The one signal the state-feedback nodes exchange: their disturbance estimate.
DELTA = "delta"


class NodeProcessError(SLSpyError, RuntimeError):
    """A node process failed, stopped answering or could not be started (the message names the node and step)."""


# -- the plan -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Message:
    """One message stream of a :class:`CommunicationPlan`: ``source`` sends ``signal`` to ``target`` every step.

    Attributes
    ----------
    source, target : int
        The sending and the receiving node (``source != target``).
    signal : str
        What is sent: ``"delta"``, the source's disturbance estimate ``delta_source[s]`` (one float).
    delay : int
        Steps between producing the value (step ``s``) and its first use by ``target`` (step ``s + delay``);
        the value must arrive before ``target`` computes that step.
    hops : int
        Length of the shortest path from ``target`` to ``source`` in the communication graph.
    """

    source: int
    target: int
    signal: str
    delay: int
    hops: int


@dataclass(frozen=True)
class CommunicationPlan:
    """Who sends what to whom, with which delay: the communication of a :class:`DistributedController`.

    Attributes
    ----------
    n_nodes : int
        Number of nodes (the plant's states).
    messages : tuple of Message
        One stream per (source, target) pair, sorted by target then source. Each stream carries one float per
        step, so :attr:`messages_per_step` messages cross the network at every step in steady state.
    actuator_nodes : tuple of int
        The node that owns each actuator.
    d, comm_speed, act_delay : float
        The parameters of the :class:`~slspy.sls.Locality` the plan was checked against.
    """

    n_nodes: int
    messages: tuple[Message, ...]
    actuator_nodes: tuple[int, ...]
    d: int
    comm_speed: float
    act_delay: float

    @property
    def messages_per_step(self) -> int:
        """Messages (one float each) sent at every step: one per stream."""
        return len(self.messages)

    def incoming(self, node: int) -> tuple[Message, ...]:
        """The streams ``node`` receives."""
        return tuple(m for m in self.messages if m.target == node)

    def outgoing(self, node: int) -> tuple[Message, ...]:
        """The streams ``node`` sends."""
        return tuple(m for m in self.messages if m.source == node)

    def delivered_per_step(self, steps: int) -> np.ndarray:
        """Messages delivered at each step ``t = 0..steps-1`` (a stream of delay ``D`` delivers from ``t = D`` on)."""
        t = np.arange(int(steps))
        return np.array([sum(1 for m in self.messages if m.delay <= k) for k in t], dtype=int)

    def counts(self) -> dict[str, Any]:
        """Message counts: ``"per_step"``, ``"sent"`` / ``"received"`` per node (arrays), ``"by_delay"``, ``"by_hops"``."""
        sent = np.zeros(self.n_nodes, dtype=int)
        received = np.zeros(self.n_nodes, dtype=int)
        by_delay: dict[int, int] = defaultdict(int)
        by_hops: dict[int, int] = defaultdict(int)
        for m in self.messages:
            sent[m.source] += 1
            received[m.target] += 1
            by_delay[m.delay] += 1
            by_hops[m.hops] += 1
        return {"per_step": self.messages_per_step, "sent": sent, "received": received,
                "by_delay": dict(sorted(by_delay.items())), "by_hops": dict(sorted(by_hops.items()))}


# -- one node ------------------------------------------------------------------------------------


class NodeController:
    """The controller of one node: its row of ``Phi_x``, its actuators' rows of ``Phi_u``, and its inbox.

    Built by :func:`split`; a runner drives it. Per step ``t`` the runner calls,
    in this order: :meth:`advance` (a new step begins), :meth:`receive` for every
    message due at ``t`` with a delay of at least one step, :meth:`estimate` with
    the local measurement ``x_node[t]`` (it returns ``delta_node[t]``, the value
    to publish), :meth:`receive` for the zero-delay messages of step ``t``, and
    :meth:`control`, which returns the commands of the node's actuators.

    Attributes
    ----------
    node : int
        The node (state) index.
    actuators : tuple of int
        The actuators this node commands (global indices).
    sources : tuple of int
        The nodes whose ``delta`` this node reads, itself included (sorted).
    delays : tuple of int
        The delay of each source's stream (``0`` for the node itself).
    phi_x_row : ndarray, shape (T+1, len(sources))
        ``Phi_x[tau][node, sources]`` (read-only).
    phi_u_rows : ndarray, shape (T+1, len(actuators), len(sources))
        ``Phi_u[tau][actuators, sources]`` (read-only).
    """

    def __init__(self, *, node: int, actuators: Sequence[int], sources: Sequence[int], delays: Sequence[int],
                 phi_x_row: np.ndarray, phi_u_rows: np.ndarray) -> None:
        self.node = int(node)
        self.actuators = tuple(int(k) for k in actuators)
        self.sources = tuple(int(j) for j in sources)
        self.delays = tuple(int(v) for v in delays)
        self.phi_x_row = readonly(np.array(phi_x_row, dtype=float))
        self.phi_u_rows = readonly(np.array(phi_u_rows, dtype=float))
        self.horizon = self.phi_x_row.shape[0] - 1
        self._column = {j: c for c, j in enumerate(self.sources)}
        self._self = self._column[self.node]
        self.reset()

    def reset(self) -> None:
        """Forget the past: every estimate before step 0 is zero."""
        # _hist[l, c] = delta_{sources[c]}[t - l] at the current step t
        self._hist = np.zeros((max(self.horizon, 1), len(self.sources)))

    def advance(self) -> None:
        """Begin a new step: every stored estimate gets one step older."""
        self._hist[1:] = self._hist[:-1]
        self._hist[0] = 0.0

    def receive(self, source: int, value: float, delay: int) -> None:
        """Store ``delta_source[t - delay]``, received at step ``t``."""
        self._hist[delay, self._column[source]] = value

    def estimate(self, x: float) -> float:
        """``delta_node[t]`` from the local measurement ``x_node[t]`` and the received past estimates."""
        T = self.horizon
        value = float(x) - float(np.sum(self.phi_x_row[2:] * self._hist[1:T]))
        self._hist[0, self._self] = value
        return value

    def control(self) -> np.ndarray:
        """``u[t]`` of the node's actuators (call after the zero-delay messages of the step arrived)."""
        T = self.horizon
        return np.einsum("tms,ts->m", self.phi_u_rows[1:], self._hist[:T])

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(node={self.node}, actuators={list(self.actuators)}, "
                f"sources={list(self.sources)}, T={self.horizon})")


@dataclass(frozen=True)
class DistributedController:
    """A localized SLS controller cut into one :class:`NodeController` per node, and its :class:`CommunicationPlan`.

    Attributes
    ----------
    nodes : tuple of NodeController
        ``nodes[i]`` is the controller of node (state) ``i``; the runners copy them, so they stay untouched.
    plan : CommunicationPlan
        The message streams between the nodes.
    n_states, n_inputs, horizon : int
        The plant's states and inputs, and the FIR horizon ``T``.
    """

    nodes: tuple[NodeController, ...]
    plan: CommunicationPlan
    n_states: int
    n_inputs: int
    horizon: int


@dataclass(frozen=True)
class NodeRun:
    """What a runner returns.

    Attributes
    ----------
    u : ndarray, shape (steps, n_inputs)
        The commands, one row per step (read-only).
    delivered : ndarray, shape (steps,)
        Messages delivered between nodes at each step (counted by the runner, not taken from the plan).
    """

    u: np.ndarray
    delivered: np.ndarray = field(repr=False)


# -- split ---------------------------------------------------------------------------------------


def _taps(fir: Any) -> list[sp.coo_array]:
    """Every tap of a dense or sparse FIR map as a COO array (explicit zeros dropped)."""
    taps = fir.taps if isinstance(fir, SparseFIRMap) else [fir[t] for t in range(fir.shape[0])]
    out = []
    for tap in taps:
        coo = sp.coo_array(tap)
        coo.eliminate_zeros()
        out.append(coo)
    return out


def _hops(graph: Any, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Shortest-path length from ``rows[k]`` to ``cols[k]`` in the graph ``graph != 0`` (-1: unreachable)."""
    n = graph.shape[0]
    C = sp.csr_array(sp.csr_array(graph) != 0, dtype=bool)
    keys = rows.astype(np.int64) * n + cols
    hops = np.where(rows == cols, 0, -1)
    reach = sp.identity(n, dtype=bool, format="csr")
    k = 0
    while (hops < 0).any() and k < n:
        k += 1
        grown = sp.csr_array((reach + reach @ C) != 0, dtype=bool)
        if grown.nnz == reach.nnz:
            break  # nothing new is reachable
        reach = grown.tocoo()
        new = np.isin(keys, reach.row.astype(np.int64) * n + reach.col) & (hops < 0)
        hops[new] = k
        reach = grown
    return hops


def _actuator_nodes(system: LTISystem, actuator_nodes: Any) -> np.ndarray:
    n, m = system.n_states, system.n_inputs
    if actuator_nodes is None:
        B2 = np.abs(system.dense("B2")) if not system.is_sparse else abs(sp.csc_array(system.B2))
        if sp.issparse(B2):
            return np.array([int(B2[:, [k]].toarray().argmax()) for k in range(m)], dtype=int)
        return np.argmax(B2, axis=0).astype(int)
    try:
        owners = np.asarray(actuator_nodes)
    except (TypeError, ValueError):
        owners = np.array([None])
    if owners.shape != (m,) or owners.dtype.kind not in "iu" or (m and (owners.min() < 0 or owners.max() >= n)):
        raise InvalidValueError(
            f"actuator_nodes must give, for each of the {m} actuators, the node (0..{n - 1}) that commands it; "
            f"got {actuator_nodes!r}. Pass a sequence of {m} integers, or None to use the largest |B2| entry."
        )
    return owners.astype(int)


def _check_arguments(controller: Any, system: Any, locality: Any) -> None:
    if isinstance(controller, SLSOutputFeedbackController):
        raise NotSupportedError(
            "split handles SLS state-feedback controllers; an SLSOutputFeedbackController cannot be split yet. "
            "Design a state-feedback controller (a plant with state_feedback=True) to split it."
        )
    if not isinstance(controller, SLSStateFeedbackController):
        raise InvalidTypeError(
            f"split needs an SLSStateFeedbackController (result.controller of a localized SLS design); got "
            f"{type(controller).__name__}. Only the FIR realization of SLS maps can be cut into node rows."
        )
    if not isinstance(system, LTISystem):
        raise InvalidTypeError(f"system must be the LTISystem the controller was designed for; got "
                               f"{type(system).__name__}.")
    if not system.state_feedback:
        raise InvalidValueError("system is an output-feedback plant, but the controller is state feedback; pass "
                                "the state-feedback plant it was designed for.")
    if (system.n_states, system.n_inputs) != (controller.n_measurements, controller.n_controls):
        raise DimensionError(
            f"the controller reads {controller.n_measurements} states and commands {controller.n_controls} "
            f"inputs, but the system has n_states={system.n_states} and n_inputs={system.n_inputs}; pass the "
            "system the controller was designed for."
        )
    if not isinstance(locality, Locality):
        raise InvalidTypeError(f"locality must be the slspy.sls.Locality of the design; got "
                               f"{type(locality).__name__}.")


def _check_localized(name: str, taps: list[sp.coo_array], support: list[Any], locality: Locality) -> None:
    """Raise when a tap has a non-zero entry outside the locality's support (taps 1..T)."""
    for tau in range(1, len(taps)):
        coo = taps[tau]
        if coo.nnz == 0:
            continue
        allowed = sp.csr_array(support[tau])
        inside = np.asarray(allowed[coo.row, coo.col]).ravel().astype(bool)
        if not inside.all():
            k = int(np.flatnonzero(~inside)[0])
            raise InvalidValueError(
                f"the controller is not localized by {locality!r}: {name}[{tau}][{coo.row[k]}, {coo.col[k]}] = "
                f"{coo.data[k]:.3g} lies outside the locality's support ({int((~inside).sum())} such entries in "
                f"this tap). Split the controller of a design solved with this Locality, or pass the Locality it "
                "was designed with."
            )


def split(controller: Any, system: Any, *, locality: Any, actuator_nodes: Any = None) -> DistributedController:
    """Cut a localized SLS state-feedback controller into one controller per node, with its communication plan.

    Parameters
    ----------
    controller : SLSStateFeedbackController
        The controller of a design solved with ``locality`` (``result.controller``); dense or sparse maps.
    system : LTISystem
        The state-feedback plant it was designed for; its states are the nodes.
    locality : slspy.sls.Locality
        The design's locality. Every non-zero of ``Phi_x[tau]``, ``Phi_u[tau]`` (``tau >= 1``) must lie in
        its supports, so that every message follows ``d``, ``comm_speed`` and ``act_delay``.
    actuator_nodes : sequence of int, optional
        The node that commands each actuator; default: the state with the largest ``|B2[:, k]|``.

    Returns
    -------
    DistributedController
        The nodes (each holding only its own rows of the maps, on the columns it reads) and the plan.

    Raises
    ------
    InvalidTypeError
        ``controller`` is not an SLS state-feedback controller, ``system`` not an LTISystem, ``locality``
        not a Locality.
    NotSupportedError
        An SLS output-feedback controller (not implemented).
    DimensionError
        The system's sizes do not match the controller's.
    InvalidValueError
        The maps leave the locality's supports (the controller is not localized by it), the system is output
        feedback, or ``actuator_nodes`` is malformed.

    Examples
    --------
    >>> import slspy
    >>> from slspy.sls import SLS, H2, Locality
    >>> from slspy.codegen.nodes import split, run_in_process
    >>> plant = slspy.systems.chain(n=10)
    >>> locality = Locality(d=3, comm_speed=2, act_delay=1)
    >>> result = (SLS(horizon=20) + H2() + locality).solve(plant)
    >>> network = split(result.controller, plant, locality=locality)
    >>> network.plan.messages_per_step
    34
    >>> run_in_process(network, [[1.0] * 10]).u.shape
    (1, 10)
    """
    _check_arguments(controller, system, locality)
    n, m, T = system.n_states, system.n_inputs, controller.horizon
    owners = _actuator_nodes(system, actuator_nodes)
    support = locality.sparse_support(system, T)
    tx, tu = _taps(controller.phi_x), _taps(controller.phi_u)
    _check_localized("Phi_x", tx, support["x"], locality)
    _check_localized("Phi_u", tu, support["u"], locality)
    # every entry a node uses: (node, column, tau, kind, local row) with kind 0 = Phi_x row, 1 = Phi_u row
    node_of, col_of, tau_of, kind_of, row_of, val_of = [], [], [], [], [], []
    for kind, taps, first in ((0, tx, 2), (1, tu, 1)):
        for tau in range(first, T + 1):
            coo = taps[tau]
            rows = coo.row.astype(int)
            node_of.append(rows if kind == 0 else owners[rows])
            col_of.append(coo.col.astype(int))
            tau_of.append(np.full(coo.nnz, tau))
            kind_of.append(np.full(coo.nnz, kind))
            row_of.append(rows)
            val_of.append(coo.data.astype(float))
    cat = (lambda parts, dtype: np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype))  # noqa: E731
    node_a, col_a, tau_a = cat(node_of, int), cat(col_of, int), cat(tau_of, int)
    kind_a, row_a, val_a = cat(kind_of, int), cat(row_of, int), cat(val_of, float)
    graph = system.A if locality.graph is None else locality.graph
    order = np.lexsort((tau_a, col_a, node_a))
    node_a, col_a, tau_a, kind_a, row_a, val_a = (a[order] for a in (node_a, col_a, tau_a, kind_a, row_a, val_a))
    bounds = np.searchsorted(node_a, np.arange(n + 1))
    actuators_of = [np.flatnonzero(owners == i) for i in range(n)]
    nodes, streams = [], []
    for i in range(n):
        lo, hi = bounds[i], bounds[i + 1]
        cols, taus = col_a[lo:hi], tau_a[lo:hi]
        sources = np.union1d(cols, [i]).astype(int)
        delays = np.zeros(len(sources), dtype=int)
        for c, j in enumerate(sources):
            if j != i:
                delays[c] = int(taus[cols == j].min()) - 1
        position = {int(j): c for c, j in enumerate(sources)}
        acts = actuators_of[i]
        act_pos = {int(k): r for r, k in enumerate(acts)}
        fx = np.zeros((T + 1, len(sources)))
        fu = np.zeros((T + 1, len(acts), len(sources)))
        for c, t, kd, r, v in zip(cols, taus, kind_a[lo:hi], row_a[lo:hi], val_a[lo:hi]):
            if kd == 0:
                fx[t, position[int(c)]] = v
            else:
                fu[t, act_pos[int(r)], position[int(c)]] = v
        nodes.append(NodeController(node=i, actuators=acts, sources=sources, delays=delays, phi_x_row=fx,
                                    phi_u_rows=fu))
        streams.extend((int(j), i, int(delays[c])) for c, j in enumerate(sources) if j != i)
    src = np.array([s[0] for s in streams], dtype=int)
    dst = np.array([s[1] for s in streams], dtype=int)
    hops = _hops(graph, dst, src)
    messages = tuple(Message(source=s, target=t, signal=DELTA, delay=dl, hops=int(h))
                     for (s, t, dl), h in zip(streams, hops))
    plan = CommunicationPlan(n_nodes=n, messages=messages, actuator_nodes=tuple(int(k) for k in owners),
                             d=locality.d, comm_speed=locality.comm_speed, act_delay=locality.act_delay)
    return DistributedController(nodes=tuple(nodes), plan=plan, n_states=n, n_inputs=m, horizon=T)


# -- runners -------------------------------------------------------------------------------------


def _check_run(network: Any, x: Any) -> np.ndarray:
    if not isinstance(network, DistributedController):
        raise InvalidTypeError(f"the runner needs the DistributedController that split() returns; got "
                               f"{type(network).__name__}.")
    x = as_signal(x, "x", vector=False)
    if x.shape[1] != network.n_states:
        raise DimensionError(f"x must be (steps, {network.n_states}), one state vector per row; got {x.shape}.")
    if not np.isfinite(x).all():
        raise InvalidValueError("x must be finite; it has NaN or inf entries.")
    return x


def run_in_process(network: DistributedController, x: Any) -> NodeRun:
    """Run every node in this process on the state trajectory ``x``, with explicit, delayed message passing.

    Each step, every node advances, receives the messages due (produced ``delay`` steps earlier), forms its
    estimate from its own measurement ``x[t, node]``, publishes it on its outgoing streams (a zero-delay
    stream is delivered within the step, the others are queued), and commands its actuators. A node never
    sees another node's state.

    Parameters
    ----------
    network : DistributedController
        From :func:`split` (left untouched: the runner works on copies of its nodes).
    x : array_like, shape (steps, n_states)
        The measured states, one row per step.

    Returns
    -------
    NodeRun
        ``u`` (steps, n_inputs), equal to the central controller's ``output`` on the same ``x``, and the
        messages delivered per step.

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
    x = _check_run(network, x)
    nodes = [copy.deepcopy(node) for node in network.nodes]
    for node in nodes:
        node.reset()
    outgoing = [network.plan.outgoing(i) for i in range(network.n_states)]
    queue: dict[int, list[tuple[int, int, int, float]]] = defaultdict(list)  # due step -> messages
    u = np.zeros((x.shape[0], network.n_inputs))
    delivered = np.zeros(x.shape[0], dtype=int)
    for t in range(x.shape[0]):
        for node in nodes:
            node.advance()
        for target, source, delay, value in queue.pop(t, []):
            nodes[target].receive(source, value, delay)
            delivered[t] += 1
        now = []
        for node in nodes:
            value = node.estimate(x[t, node.node])
            for message in outgoing[node.node]:
                item = (message.target, message.source, message.delay, value)
                (now if message.delay == 0 else queue[t + message.delay]).append(item)
        for target, source, delay, value in now:
            nodes[target].receive(source, value, delay)
            delivered[t] += 1
        for node in nodes:
            u[t, list(node.actuators)] = node.control()
    return NodeRun(u=readonly(u), delivered=readonly(delivered))


def _receive(conn: Any, timeout: float, what: str) -> Any:
    if not conn.poll(timeout):
        raise TimeoutError(f"no {what} within {timeout:g} s")
    return conn.recv()


_WIRE = struct.Struct("<qd")  # a message on a pipe: the step that produced the value, and the value


def _node_main(node: NodeController, control: Any, inbox: list[tuple[int, int, Any]],
               outbox: list[Any], timeout: float) -> None:
    """The loop of one node process: runs the chunks of steps the parent sends, talks to its peers over pipes."""
    delayed = [(s, d, c) for s, d, c in inbox if d > 0]
    instant = [(s, d, c) for s, d, c in inbox if d == 0]

    def read(group: list[tuple[int, int, Any]], t: int) -> None:
        for source, delay, conn in group:
            if t < delay:
                continue  # nothing was produced before step 0
            if not conn.poll(timeout):
                raise TimeoutError(f"no message from node {source} within {timeout:g} s at step {t}")
            step, value = _WIRE.unpack(conn.recv_bytes())
            if step != t - delay:
                raise RuntimeError(f"node {source} sent step {step}, expected {t - delay}")
            node.receive(source, value, delay)

    try:
        node.reset()
        while True:
            command = _receive(control, timeout, "command from the parent")
            if command[0] == "stop":
                break
            _, first, x_local = command
            u = np.zeros((len(x_local), len(node.actuators)))
            for k, x_t in enumerate(x_local):
                t = first + k
                node.advance()
                read(delayed, t)
                packet = _WIRE.pack(t, node.estimate(x_t))
                for conn in outbox:
                    conn.send_bytes(packet)
                read(instant, t)
                u[k] = node.control()
            control.send(("u", first, u))
    except BaseException:  # report anything to the parent, then exit
        try:
            control.send(("error", node.node, traceback.format_exc(limit=5)))
        except (OSError, EOFError, ValueError):
            pass
    finally:
        for conn in [control, *outbox, *(c for _, _, c in inbox)]:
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


def run_in_processes(network: DistributedController, x: Any, *, start_method: str = "spawn",
                     timeout: float = 30.0, chunk: int = 256) -> NodeRun:
    """Run every node in its own OS process, the nodes connected by pipes as the plan says.

    One :func:`multiprocessing.Pipe` per message stream links two node processes directly; the parent only
    hands each node its measurements ``x[t, node]`` (``chunk`` steps at a time) and collects its commands.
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
    x : array_like, shape (steps, n_states)
        The measured states, one row per step.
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
    """
    x = _check_run(network, x)
    timeout = as_positive_float(timeout, "timeout")
    chunk = as_count(chunk, "chunk", minimum=1)
    if chunk > 2048:  # 2048 + T messages of 16 bytes (plus headers) stay below Linux's 64 KiB pipe buffer
        raise InvalidValueError(f"chunk must be at most 2048 steps (so that no pipe fills up); got {chunk}.")
    methods = multiprocessing.get_all_start_methods()
    if start_method not in methods:
        raise InvalidValueError(f"start_method must be one of {methods}; got {start_method!r}.")
    ctx = multiprocessing.get_context(start_method)
    n, steps = network.n_states, x.shape[0]
    inbox: list[list[tuple[int, int, Any]]] = [[] for _ in range(n)]
    outbox: list[list[Any]] = [[] for _ in range(n)]
    child_ends: list[Any] = []
    parents: list[Any] = []
    processes: list[Any] = []
    delivered = np.zeros(steps, dtype=int)
    finished = False
    try:
        for message in network.plan.messages:
            reader, writer = ctx.Pipe(duplex=False)
            inbox[message.target].append((message.source, message.delay, reader))
            outbox[message.source].append(writer)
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
                parent.send(("run", first, x[first:last, i].copy()))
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


# -- figure --------------------------------------------------------------------------------------

_FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}


def plot_plan(plan: CommunicationPlan, *, path: str | os.PathLike | None = None,
              figsize: tuple[float, float] = (9.0, 5.0), dpi: float = 120.0) -> Figure:
    """Draw a :class:`CommunicationPlan`: the nodes on a line, every stream an arc, and the counts per node.

    Top: nodes ``0..n-1`` left to right (actuated nodes filled); a stream from ``source`` to ``target`` is an
    arrow above the line when it goes right, below when it goes left, coloured by its delay. Bottom: the
    messages each node sends and receives per step. matplotlib is imported here, and the figure uses the Agg
    canvas (no window, no pyplot state), as :mod:`slspy.plotting` does.

    Parameters
    ----------
    plan : CommunicationPlan
        From ``split(...).plan``.
    path : str or PathLike, optional
        Write the figure there (PNG, PDF or SVG by the suffix), complete or not at all.
    figsize, dpi : optional
        Figure size in inches and resolution.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if not isinstance(plan, CommunicationPlan):
        raise InvalidTypeError(f"plot_plan needs a CommunicationPlan (split(...).plan); got {type(plan).__name__}.")
    fmt = None
    if path is not None:
        path = check_output_path(path)
        fmt = _FORMATS.get(os.path.splitext(path)[1].lower())
        if fmt is None:
            raise InvalidValueError(f"cannot tell the file format of {path!r}; end the path with one of "
                                    f"{', '.join(_FORMATS)}.")
    if not isinstance(figsize, (tuple, list)) or len(figsize) != 2:
        raise InvalidTypeError(f"figsize must be a pair (width, height) in inches; got {figsize!r}.")
    width, height = (as_positive_float(v, "figsize") for v in figsize)
    dpi = as_positive_float(dpi, "dpi")
    from matplotlib import colormaps
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import FancyArrowPatch

    fig = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    top, bottom = fig.subplots(2, 1, height_ratios=[3, 2])
    n = plan.n_nodes
    delays = sorted({m.delay for m in plan.messages})
    cmap = colormaps["viridis"]
    colour = {d: cmap(k / max(len(delays) - 1, 1)) for k, d in enumerate(delays)}
    reach = max([abs(m.source - m.target) for m in plan.messages], default=1)
    for m in plan.messages:
        arc = FancyArrowPatch((m.source, 0.0), (m.target, 0.0), arrowstyle="-|>", mutation_scale=8,
                              connectionstyle="arc3,rad=-0.5", color=colour[m.delay],
                              linewidth=0.9, alpha=0.8, shrinkA=7, shrinkB=7)
        top.add_patch(arc)
    actuated = set(plan.actuator_nodes)
    for i in range(n):
        top.plot([i], [0.0], "o", markersize=13, markeredgecolor="black",
                 markerfacecolor="tab:orange" if i in actuated else "white", zorder=3)
        top.text(i, 0.0, str(i), ha="center", va="center", fontsize="x-small", zorder=4)
    for d in delays:
        top.plot([], [], color=colour[d], label=f"delay {d}")
    span = 0.25 * reach + 0.4  # an arc3 arc with rad 0.5 rises a quarter of its length
    top.set_xlim(-0.7, n - 0.3)
    top.set_ylim(-span, span)
    top.set_yticks([])
    top.set_xlabel("node")
    if delays:
        top.legend(loc="upper right", fontsize="small", frameon=False)
    top.set_title(f"per-node plan: {plan.messages_per_step} messages per step (d={plan.d}, "
                  f"comm_speed={plan.comm_speed:g}, act_delay={plan.act_delay:g}); above: to the right, "
                  "below: to the left", fontsize="small")
    counts = plan.counts()
    index = np.arange(n)
    bottom.bar(index - 0.2, counts["sent"], width=0.4, label="sent", color="tab:blue")
    bottom.bar(index + 0.2, counts["received"], width=0.4, label="received", color="tab:green")
    bottom.set_xlim(-0.7, n - 0.3)
    bottom.set_xlabel("node")
    bottom.set_ylabel("messages per step")
    bottom.legend(loc="upper right", fontsize="small", frameon=False)
    from matplotlib.ticker import MaxNLocator

    for ax in (top, bottom):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    bottom.yaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    if path is not None:
        atomic_write(path, lambda handle: fig.savefig(handle, format=fmt, dpi=fig.dpi), binary=True)
    return fig

