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

#: The signals the nodes exchange: state feedback's disturbance estimate; output feedback's measurement and state.
SIGNALS = ("delta", "y", "beta")


class NodeProcessError(SLSpyError, RuntimeError):
    """A node process failed, stopped answering or could not be started (the message names the node and step)."""


# -- the plan -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Message:
    """One message stream of a :class:`CommunicationPlan`: ``source`` sends ``signal[index]`` to ``target`` each step.

    Attributes
    ----------
    source, target : int
        The sending and the receiving node (``source != target``).
    signal : str
        What is sent (one float): ``"delta"`` (state feedback's disturbance estimate of state ``index``),
        ``"y"`` (measurement ``index``) or ``"beta"`` (output feedback's internal state ``index``).
    index : int
        Which state or sensor the value belongs to (the source's own).
    delay : int
        Steps between producing the value (step ``s``) and its first use by ``target`` (step ``s + delay``);
        the value must arrive before ``target`` computes that step.
    hops : int
        Length of the shortest path from ``target`` to ``source`` in the communication graph.
    """

    source: int
    target: int
    signal: str
    index: int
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
        One stream per (source, target, signal, index), sorted by target, then source. Each stream carries
        one float per step, so :attr:`messages_per_step` messages cross the network at every step.
    actuator_nodes, sensor_nodes : tuple of int
        The node that owns each actuator and each sensor (state feedback: sensor ``i`` is state ``i``).
    d, comm_speed, act_delay : float
        The parameters of the :class:`~slspy.sls.Locality` the plan was checked against.
    """

    n_nodes: int
    messages: tuple[Message, ...]
    actuator_nodes: tuple[int, ...]
    sensor_nodes: tuple[int, ...]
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
        return np.array([sum(1 for m in self.messages if m.delay <= t) for t in range(int(steps))], dtype=int)

    def counts(self) -> dict[str, Any]:
        """Message counts per step: in all, per node and per signal, delay and hops.

        Returns ``{"per_step": int, "sent": array, "received": array (per node), "by_signal": dict,
        "by_delay": dict, "by_hops": dict}``.
        """
        sent = np.zeros(self.n_nodes, dtype=int)
        received = np.zeros(self.n_nodes, dtype=int)
        by: dict[str, dict[Any, int]] = {"signal": defaultdict(int), "delay": defaultdict(int),
                                         "hops": defaultdict(int)}
        for m in self.messages:
            sent[m.source] += 1
            received[m.target] += 1
            by["signal"][m.signal] += 1
            by["delay"][m.delay] += 1
            by["hops"][m.hops] += 1
        return {"per_step": self.messages_per_step, "sent": sent, "received": received,
                **{f"by_{k}": dict(sorted(v.items())) for k, v in by.items()}}


# -- one node ------------------------------------------------------------------------------------


class NodeController:
    r"""The controller of one node: its own rows of the maps, on the channels it reads, and its inbox.

    Built by :func:`split`; a runner drives it. A *channel* is one signal of
    one node, ``(signal, index)``; the node keeps the last ``T + 1`` values of
    every channel it reads, ``h[l, c]`` = channel ``c`` produced ``l`` steps
    ago. Per step ``t`` the runner calls, in this order:

    1. :meth:`advance` (every stored value gets one step older);
    2. :meth:`receive` for every message due at ``t`` with a delay of at least one step;
    3. :meth:`publish` with the node's measurements (``x_i`` in state feedback, its sensors' ``y`` in output
       feedback): forms ``v = W y_local + sum_{l,c} P[:, l, c] h[l, c]`` (``delta_i[t]``, or the
       measurements themselves) and returns it, to be sent on the node's streams;
    4. :meth:`receive` for the zero-delay messages of step ``t``;
    5. :meth:`control`: ``u = sum_{l,c} U[:, l, c] h[l, c]``, the node's actuators' commands;
    6. :meth:`finish`: ``q = sum_{l,c} Q[:, l, c] h[l, c]`` (output feedback's ``beta_i[t+1]``; nothing in
       state feedback), also to be sent.

    Attributes
    ----------
    node : int
        The node (state) index.
    actuators, sensors : tuple of int
        The actuators it commands and the measurements it reads (global indices).
    channels : tuple of (str, int)
        The channels it stores, ``(signal, index)``; :attr:`sources` and :attr:`delays` align with them
        (the node itself, delay 0, for its own channels).
    published, finished : tuple of (str, int)
        The channels :meth:`publish` and :meth:`finish` produce.
    measurement_weights, publish_weights, control_weights, finish_weights : ndarray
        ``W`` (published, sensors), ``P`` (published, T+1, channels), ``U`` (actuators, T+1, channels),
        ``Q`` (finished, T+1, channels); read-only. They hold the node's rows of the maps and nothing else.
    """

    def __init__(self, *, node: int, actuators: Sequence[int], sensors: Sequence[int],
                 channels: Sequence[tuple[str, int]], sources: Sequence[int], delays: Sequence[int],
                 published: Sequence[tuple[str, int]], finished: Sequence[tuple[str, int]],
                 measurement_weights: np.ndarray, publish_weights: np.ndarray, control_weights: np.ndarray,
                 finish_weights: np.ndarray) -> None:
        self.node = int(node)
        self.actuators = tuple(int(k) for k in actuators)
        self.sensors = tuple(int(k) for k in sensors)
        self.channels = tuple((str(a), int(b)) for a, b in channels)
        self.sources = tuple(int(j) for j in sources)
        self.delays = tuple(int(v) for v in delays)
        self.published = tuple((str(a), int(b)) for a, b in published)
        self.finished = tuple((str(a), int(b)) for a, b in finished)
        self.measurement_weights = readonly(np.array(measurement_weights, dtype=float))
        self.publish_weights = readonly(np.array(publish_weights, dtype=float))
        self.control_weights = readonly(np.array(control_weights, dtype=float))
        self.finish_weights = readonly(np.array(finish_weights, dtype=float))
        self._column = {c: k for k, c in enumerate(self.channels)}
        self._published = [self._column[c] for c in self.published]
        self._finished = [self._column[c] for c in self.finished]
        self.reset()

    @property
    def horizon(self) -> int:
        """The FIR horizon ``T`` (the node keeps ``T + 1`` lags)."""
        return self.control_weights.shape[1] - 1

    def reset(self) -> None:
        """Forget the past: every value before step 0 is zero."""
        self._hist = np.zeros((self.horizon + 1, len(self.channels)))

    def advance(self) -> None:
        """Begin a new step: every stored value gets one step older."""
        self._hist[1:] = self._hist[:-1]
        self._hist[0] = 0.0

    def receive(self, channel: tuple[str, int], value: float, delay: int) -> None:
        """Store ``value``, the channel's value produced ``delay`` steps ago, received now."""
        self._hist[delay, self._column[channel]] = value

    def _combine(self, weights: np.ndarray) -> np.ndarray:
        return np.einsum("rlc,lc->r", weights, self._hist)

    def publish(self, measurements: Any) -> np.ndarray:
        """The values of :attr:`published` at this step, from the local measurements (stored and returned)."""
        values = self.measurement_weights @ np.asarray(measurements, dtype=float) + self._combine(self.publish_weights)
        self._hist[0, self._published] = values
        return values

    def control(self) -> np.ndarray:
        """``u[t]`` of the node's actuators (after the zero-delay messages of the step arrived)."""
        return self._combine(self.control_weights)

    def finish(self) -> np.ndarray:
        """The values of :attr:`finished` at this step (stored and returned)."""
        values = self._combine(self.finish_weights)
        self._hist[0, self._finished] = values
        return values

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(node={self.node}, actuators={list(self.actuators)}, "
                f"sensors={list(self.sensors)}, channels={len(self.channels)}, T={self.horizon})")


@dataclass(frozen=True)
class DistributedController:
    """A localized SLS controller cut into one :class:`NodeController` per node, and its :class:`CommunicationPlan`.

    Attributes
    ----------
    nodes : tuple of NodeController
        ``nodes[i]`` is the controller of node (state) ``i``; the runners copy them, so they stay untouched.
    plan : CommunicationPlan
        The message streams between the nodes.
    n_measurements, n_inputs, horizon : int
        Length of the measurement (the state in state feedback) and of ``u``, and the FIR horizon ``T``.
    """

    nodes: tuple[NodeController, ...]
    plan: CommunicationPlan
    n_measurements: int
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
    reach = sp.csr_array(sp.identity(n, dtype=bool, format="csr"))
    k = 0
    while (hops < 0).any() and k < n:
        k += 1
        grown = sp.csr_array((reach + reach @ C) != 0, dtype=bool)
        if grown.nnz == reach.nnz:
            break  # nothing new is reachable
        coo = grown.tocoo()
        new = np.isin(keys, coo.row.astype(np.int64) * n + coo.col) & (hops < 0)
        hops[new] = k
        reach = grown
    return hops


def _owners(matrix: Any, given: Any, *, axis: int, n_nodes: int, name: str, what: str) -> np.ndarray:
    """The node of each column (``axis=0``, actuators of B2) or row (``axis=1``, sensors of C2)."""
    size = matrix.shape[1 - axis]
    if given is None:
        dense = np.abs(np.asarray(matrix.toarray() if sp.issparse(matrix) else matrix, dtype=float))
        return np.argmax(dense, axis=axis).astype(int) if size else np.zeros(0, dtype=int)
    try:
        owners = np.asarray(given)
    except (TypeError, ValueError):
        owners = np.array([None])
    if owners.shape != (size,) or owners.dtype.kind not in "iu" or (size and (owners.min() < 0 or
                                                                             owners.max() >= n_nodes)):
        raise InvalidValueError(
            f"{name} must give, for each of the {size} {what}, the node (0..{n_nodes - 1}) that owns it; got "
            f"{given!r}. Pass a sequence of {size} integers, or None to use the largest entry of "
            f"{'B2' if axis == 0 else 'C2'}."
        )
    return owners.astype(int)


def _check_arguments(controller: Any, system: Any, locality: Any) -> bool:
    """Typed errors for what cannot be split; returns whether it is state feedback."""
    state = isinstance(controller, SLSStateFeedbackController)
    if not state and not isinstance(controller, SLSOutputFeedbackController):
        raise InvalidTypeError(
            f"split needs an SLSStateFeedbackController or SLSOutputFeedbackController (result.controller of a "
            f"localized SLS design); got {type(controller).__name__}. Only the FIR realization of SLS maps can be "
            "cut into node rows."
        )
    if not isinstance(system, LTISystem):
        raise InvalidTypeError(f"system must be the LTISystem the controller was designed for; got "
                               f"{type(system).__name__}.")
    if state != bool(system.state_feedback):
        plant, ours = ("an output-feedback", "state") if state else ("a state-feedback", "output")
        raise InvalidValueError(f"system is {plant} plant, but the controller is {ours} feedback; pass the plant "
                                "it was designed for.")
    if state:
        ours = (controller.n_measurements, controller.n_controls)
        theirs, names = (system.n_states, system.n_inputs), ("n_states", "n_inputs")
    else:
        ours = (controller.n_states_plant, controller.n_measurements, controller.n_controls)
        theirs, names = (system.n_states, system.n_outputs, system.n_inputs), ("n_states", "n_outputs", "n_inputs")
    if ours != theirs:
        raise DimensionError(
            f"the controller is built for {', '.join(f'{k}={v}' for k, v in zip(names, ours))}, but the system "
            f"has {', '.join(f'{k}={v}' for k, v in zip(names, theirs))}; pass the system it was designed for."
        )
    if not state and (sp.csr_array(controller.D22).count_nonzero() or np.any(np.asarray(system.dense("D22")))):
        raise NotSupportedError(
            "split handles output feedback with D22 = 0 only: with D22 != 0 every command depends on every "
            "other through (I + Phi_uy[0] D22)^-1, which no node can form alone."
        )
    if not isinstance(locality, Locality):
        raise InvalidTypeError(f"locality must be the slspy.sls.Locality of the design; got "
                               f"{type(locality).__name__}.")
    return state


def _check_localized(name: str, taps: list[sp.coo_array], support: list[Any], locality: Locality) -> None:
    """Raise when a tap has a non-zero entry outside the locality's support."""
    for tau, coo in enumerate(taps):
        if coo.nnz == 0:
            continue
        inside = np.asarray(sp.csr_array(support[tau])[coo.row, coo.col]).ravel().astype(bool)
        if not inside.all():
            k = int(np.flatnonzero(~inside)[0])
            raise InvalidValueError(
                f"the controller is not localized by {locality!r}: {name}[{tau}][{coo.row[k]}, {coo.col[k]}] = "
                f"{coo.data[k]:.3g} lies outside the locality's support ({int((~inside).sum())} such entries in "
                f"this tap). Split the controller of a design solved with this Locality, or pass the Locality it "
                "was designed with."
            )


def _state_feedback_terms(controller: Any, owners: np.ndarray):
    """(target, kind, row, signal, index, lag, coefficient) of every entry a node uses, state feedback."""
    tx, tu = _taps(controller.phi_x), _taps(controller.phi_u)
    T = controller.horizon
    for tau in range(2, T + 1):  # delta_i[t] = x_i[t] - sum Phi_x[tau] delta[t+1-tau]
        c = tx[tau]
        yield c.row, "publish", np.zeros_like(c.row), "delta", c.col, tau - 1, -c.data
    for tau in range(1, T + 1):  # u[t] = sum Phi_u[tau] delta[t+1-tau]
        c = tu[tau]
        yield owners[c.row], "control", c.row, "delta", c.col, tau - 1, c.data


def _output_feedback_terms(controller: Any, owners: np.ndarray):
    """The same for output feedback (D22 = 0)."""
    txx, tux, txy, tuy = (_taps(getattr(controller, k)) for k in ("phi_xx", "phi_ux", "phi_xy", "phi_uy"))
    T = controller.horizon
    for tau in range(1, T + 1):  # u[t] = sum Phi_ux[tau] beta[t+1-tau] (beta[t+1-tau] formed at step t-tau)
        c = tux[tau]
        yield owners[c.row], "control", c.row, "beta", c.col, tau, c.data
    for tau in range(0, T + 1):  # + sum Phi_uy[tau] y[t-tau]
        c = tuy[tau]
        yield owners[c.row], "control", c.row, "y", c.col, tau, c.data
    for tau in range(2, T + 1):  # beta_i[t+1] = -sum Phi_xx[tau] beta[t+2-tau] (formed at step t+1-tau)
        c = txx[tau]
        yield c.row, "finish", np.zeros_like(c.row), "beta", c.col, tau - 1, -c.data
    for tau in range(1, T + 1):  # - sum Phi_xy[tau] y[t+1-tau]
        c = txy[tau]
        yield c.row, "finish", np.zeros_like(c.row), "y", c.col, tau - 1, -c.data


def split(controller: Any, system: Any, *, locality: Any, actuator_nodes: Any = None,
          sensor_nodes: Any = None) -> DistributedController:
    """Cut a localized SLS controller into one controller per node, with its communication plan.

    Parameters
    ----------
    controller : SLSStateFeedbackController or SLSOutputFeedbackController
        The controller of a design solved with ``locality`` (``result.controller``); dense or sparse maps.
        Output feedback needs ``D22 = 0``.
    system : LTISystem
        The plant it was designed for; its states are the nodes.
    locality : slspy.sls.Locality
        The design's locality. Every non-zero of the maps must lie in its supports, so that every message
        follows ``d``, ``comm_speed`` and ``act_delay``.
    actuator_nodes, sensor_nodes : sequence of int, optional
        The node that owns each actuator (sensor); default: the state with the largest ``|B2[:, k]|``
        (``|C2[s, :]|``). In state feedback node ``i`` measures state ``i``.

    Returns
    -------
    DistributedController
        The nodes (each holding only its own rows of the maps, on the channels it reads) and the plan.

    Raises
    ------
    InvalidTypeError
        ``controller`` is not an SLS controller, ``system`` not an LTISystem, ``locality`` not a Locality.
    NotSupportedError
        Output feedback with ``D22 != 0``.
    DimensionError
        The system's sizes do not match the controller's.
    InvalidValueError
        The maps leave the locality's supports (the controller is not localized by it), the plant is of the
        other kind (state / output feedback), or ``actuator_nodes`` / ``sensor_nodes`` is malformed.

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
    >>> [(m.source, m.signal, m.delay, m.hops) for m in network.plan.incoming(0)]
    [(1, 'delta', 1, 1), (2, 'delta', 1, 2)]
    >>> run_in_process(network, [[1.0] * 10]).u.shape
    (1, 10)
    """
    state = _check_arguments(controller, system, locality)
    n, m, T = system.n_states, system.n_inputs, controller.horizon
    act_owner = _owners(system.B2, actuator_nodes, axis=0, n_nodes=n, name="actuator_nodes", what="actuators")
    support = locality.sparse_support(system, T)
    if state:
        if sensor_nodes is not None:
            raise InvalidValueError("sensor_nodes is for output feedback; in state feedback node i measures x_i.")
        sens_owner = np.arange(n)
        names = {"x": "phi_x", "u": "phi_u"}
    else:
        sens_owner = _owners(system.C2, sensor_nodes, axis=1, n_nodes=n, name="sensor_nodes", what="sensors")
        names = {"xx": "phi_xx", "ux": "phi_ux", "xy": "phi_xy", "uy": "phi_uy"}
    for key, attribute in names.items():
        _check_localized(f"Phi_{key}", _taps(getattr(controller, attribute)), support[key], locality)
    # the node that produces each channel: delta_j and beta_j at node j, y_s at the sensor's node
    producer = {"delta": np.arange(n), "beta": np.arange(n), "y": sens_owner}
    terms = _state_feedback_terms(controller, act_owner) if state else _output_feedback_terms(controller, act_owner)
    parts = [tuple(np.broadcast_to(np.asarray(a), np.shape(term[0])) for a in term) for term in terms]
    columns = list(zip(*parts)) if parts else [[] for _ in range(7)]
    target, kind, row, signal, index, lag, value = (np.concatenate(c) if len(c) else np.zeros(0) for c in columns)
    target, row, index, lag = (np.asarray(a, dtype=int) for a in (target, row, index, lag))
    value = np.asarray(value, dtype=float)
    published_signal = "delta" if state else "y"

    def groups(owner: np.ndarray) -> list[np.ndarray]:
        """``groups(owner)[i]`` = the positions whose owner is node ``i`` (one sort, not a scan per node)."""
        order = np.argsort(owner, kind="stable")
        return np.split(order, np.searchsorted(owner[order], np.arange(1, n)))

    nodes, streams = [], {}
    entries_of, actuators_of = groups(target), groups(act_owner)
    sensors_of = [np.array([i]) for i in range(n)] if state else groups(sens_owner)
    for i in range(n):
        mine, acts, sensors = entries_of[i], actuators_of[i], sensors_of[i]
        own_pub = [(published_signal, i)] if state else [("y", int(s)) for s in sensors]
        own_fin = [] if state else [("beta", i)]
        needed: dict[tuple[str, int], int] = {}
        for k in mine:
            channel = (str(signal[k]), int(index[k]))
            needed[channel] = min(needed.get(channel, T + 1), int(lag[k]))
        channels = sorted(set(own_pub) | set(own_fin) | set(needed))
        col = {c: k for k, c in enumerate(channels)}
        sources = [int(producer[c[0]][c[1]]) for c in channels]
        delays = [0 if sources[k] == i else needed[c] for k, c in enumerate(channels)]
        act_row = {int(a): r for r, a in enumerate(acts)}
        W = np.zeros((len(own_pub), len(sensors)))
        if not state:
            W[np.arange(len(sensors)), np.arange(len(sensors))] = 1.0  # y is published as measured
        else:
            W[0, 0] = 1.0
        P = np.zeros((len(own_pub), T + 1, len(channels)))
        U = np.zeros((len(acts), T + 1, len(channels)))
        Q = np.zeros((len(own_fin), T + 1, len(channels)))
        for k in mine:
            c = col[(str(signal[k]), int(index[k]))]
            if kind[k] == "publish":
                P[0, lag[k], c] += value[k]
            elif kind[k] == "control":
                U[act_row[int(row[k])], lag[k], c] += value[k]
            else:
                Q[0, lag[k], c] += value[k]
        nodes.append(NodeController(node=i, actuators=acts, sensors=sensors, channels=channels, sources=sources,
                                    delays=delays, published=own_pub, finished=own_fin, measurement_weights=W,
                                    publish_weights=P, control_weights=U, finish_weights=Q))
        for k, c in enumerate(channels):
            if sources[k] != i:
                streams[(sources[k], i, c[0], c[1])] = delays[k]
    keys = sorted(streams, key=lambda s: (s[1], s[0], SIGNALS.index(s[2]), s[3]))
    graph = system.A if locality.graph is None else locality.graph
    hops = _hops(graph, np.array([s[1] for s in keys], dtype=int), np.array([s[0] for s in keys], dtype=int))
    messages = tuple(Message(source=s, target=t, signal=g, index=x, delay=streams[(s, t, g, x)], hops=int(h))
                     for (s, t, g, x), h in zip(keys, hops))
    plan = CommunicationPlan(n_nodes=n, messages=messages, actuator_nodes=tuple(int(k) for k in act_owner),
                             sensor_nodes=tuple(int(k) for k in sens_owner), d=locality.d,
                             comm_speed=locality.comm_speed, act_delay=locality.act_delay)
    n_measurements = n if state else system.n_outputs
    return DistributedController(nodes=tuple(nodes), plan=plan, n_measurements=n_measurements, n_inputs=m,
                                 horizon=T)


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


# -- figure --------------------------------------------------------------------------------------

_FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}


def plot_plan(plan: CommunicationPlan, *, path: str | os.PathLike | None = None,
              figsize: tuple[float, float] = (9.0, 5.0), dpi: float = 120.0) -> Figure:
    """Draw a :class:`CommunicationPlan`: the nodes on a line, every stream an arc, and the counts per node.

    Top: nodes ``0..n-1`` left to right (actuated nodes filled); a stream from ``source`` to ``target`` is an
    arrow above the line when it goes right, below when it goes left, coloured by its delay (measurements
    ``y`` dashed). Bottom: the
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

    Examples
    --------
    >>> import slspy
    >>> from slspy.sls import SLS, H2, Locality
    >>> from slspy.codegen.nodes import split, plot_plan
    >>> plant, locality = slspy.systems.chain(n=10), Locality(d=3, comm_speed=2, act_delay=1)
    >>> network = split((SLS(horizon=20) + H2() + locality).solve(plant).controller, plant, locality=locality)
    >>> fig = plot_plan(network.plan)  # or path="plan.png"
    >>> len(fig.axes)
    2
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
    style = {"delta": "-", "beta": "-", "y": "--"}  # measurements dashed, internal state solid
    for m in plan.messages:
        arc = FancyArrowPatch((m.source, 0.0), (m.target, 0.0), arrowstyle="-|>", mutation_scale=8,
                              connectionstyle=f"arc3,rad={-0.42 if m.signal == 'y' else -0.5}",
                              color=colour[m.delay], linestyle=style[m.signal],
                              linewidth=0.9, alpha=0.8, shrinkA=7, shrinkB=7)
        top.add_patch(arc)
    actuated = set(plan.actuator_nodes)
    for i in range(n):
        top.plot([i], [0.0], "o", markersize=13, markeredgecolor="black",
                 markerfacecolor="tab:orange" if i in actuated else "white", zorder=3)
        top.text(i, 0.0, str(i), ha="center", va="center", fontsize="x-small", zorder=4)
    for d in delays:
        top.plot([], [], color=colour[d], label=f"delay {d}")
    for signal in sorted({m.signal for m in plan.messages}, key=SIGNALS.index):
        top.plot([], [], color="grey", linestyle=style[signal], label=f"signal {signal}")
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

