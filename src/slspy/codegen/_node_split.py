"""Cutting a localized SLS controller into node controllers and their communication plan
(:func:`slspy.codegen.nodes.split`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from slspy.codegen._node_plan import SIGNALS, CommunicationPlan, DistributedController, Message, NodeController
from slspy.controllers.sls import SLSOutputFeedbackController, SLSStateFeedbackController
from slspy.exceptions import (
    DimensionError,
    InvalidTypeError,
    InvalidValueError,
    NotSupportedError,
)
from slspy.fir import SparseFIRMap
from slspy.synthesis.sls.constraints import Locality
from slspy.systems.lti import LTISystem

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

    See Also
    --------
    slspy.codegen.nodes.run_in_process : runs the network.
    slspy.codegen.nodes.plot_plan : draws its communication plan.
    slspy.sls.Locality : the constraint the controller was designed with.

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
