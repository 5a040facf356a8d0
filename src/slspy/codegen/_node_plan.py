"""The per-node data model: the message streams, the communication plan, one node's controller and a run.

The public names live in :mod:`slspy.codegen.nodes` (see its docstring for the recursions).
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from slspy._validation import readonly

#: The signals the nodes exchange: state feedback's disturbance estimate; output feedback's measurement and state.
SIGNALS = ("delta", "y", "beta")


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

    See Also
    --------
    CommunicationPlan : every stream of a network.
    slspy.codegen.nodes.split : builds them.

    Examples
    --------
    Every stream respects the locality: ``hops <= d - 1`` and
    ``hops <= floor(comm_speed (delay + 1 - act_delay))`` (state feedback):

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2, Locality
    >>> from slspy.codegen.nodes import split, run_in_process
    >>> plant = slspy.systems.chain(6)
    >>> locality = Locality(d=3, comm_speed=2, act_delay=1)
    >>> result = (SLS(horizon=8) + H2() + locality).solve(plant)
    >>> network = split(result.controller, plant, locality=locality)
    >>> all(m.hops <= 2 and m.hops <= np.floor(2 * (m.delay + 1 - 1)) for m in network.plan.messages)
    True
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

    See Also
    --------
    Message : one stream.
    slspy.codegen.nodes.plot_plan : draws a plan.

    Examples
    --------
    >>> import slspy
    >>> from slspy.sls import SLS, H2, Locality
    >>> from slspy.codegen.nodes import split, run_in_process
    >>> plant = slspy.systems.chain(6)
    >>> locality = Locality(d=3, comm_speed=2, act_delay=1)
    >>> result = (SLS(horizon=8) + H2() + locality).solve(plant)
    >>> network = split(result.controller, plant, locality=locality)
    >>> plan = network.plan
    >>> plan.messages_per_step == len(plan.messages), all(m.target == 0 for m in plan.incoming(0))
    (True, True)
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

    See Also
    --------
    DistributedController : the nodes of a network and their plan.
    slspy.codegen.nodes.run_in_processes : runs each node in its own process.

    Examples
    --------
    >>> import slspy
    >>> from slspy.sls import SLS, H2, Locality
    >>> from slspy.codegen.nodes import split, run_in_process
    >>> plant = slspy.systems.chain(6)
    >>> locality = Locality(d=3, comm_speed=2, act_delay=1)
    >>> result = (SLS(horizon=8) + H2() + locality).solve(plant)
    >>> network = split(result.controller, plant, locality=locality)
    >>> len(network.nodes), network.nodes[0].horizon
    (6, 8)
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

    See Also
    --------
    slspy.codegen.nodes.split : builds one.
    slspy.codegen.nodes.run_in_process : runs it.

    Examples
    --------
    The nodes, exchanging messages, compute what the central controller computes:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2, Locality
    >>> from slspy.codegen.nodes import split, run_in_process
    >>> plant = slspy.systems.chain(6)
    >>> locality = Locality(d=3, comm_speed=2, act_delay=1)
    >>> result = (SLS(horizon=8) + H2() + locality).solve(plant)
    >>> network = split(result.controller, plant, locality=locality)
    >>> y = np.random.default_rng(0).standard_normal((5, 6))
    >>> central = result.controller
    >>> central.reset()
    >>> u = []
    >>> for y_t in y:
    ...     u.append(central.output(y_t))
    ...     central.update(y_t, u[-1])
    >>> bool(np.allclose(run_in_process(network, y).u, u, atol=1e-12))
    True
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

    See Also
    --------
    slspy.codegen.nodes.run_in_process : returns one (one process).
    slspy.codegen.nodes.run_in_processes : returns one (a process per node).

    Examples
    --------
    The runner's count of delivered messages equals the plan's:

    >>> import numpy as np
    >>> import slspy
    >>> from slspy.sls import SLS, H2, Locality
    >>> from slspy.codegen.nodes import split, run_in_process
    >>> plant = slspy.systems.chain(6)
    >>> locality = Locality(d=3, comm_speed=2, act_delay=1)
    >>> result = (SLS(horizon=8) + H2() + locality).solve(plant)
    >>> network = split(result.controller, plant, locality=locality)
    >>> run = run_in_process(network, np.ones((5, 6)))
    >>> run.u.shape, bool(np.array_equal(run.delivered, network.plan.delivered_per_step(5)))
    ((5, 6), True)
    """

    u: np.ndarray
    delivered: np.ndarray = field(repr=False)
