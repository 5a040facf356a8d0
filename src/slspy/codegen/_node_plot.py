"""The figure of a communication plan (:func:`slspy.codegen.nodes.plot_plan`).
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

import numpy as np

from slspy._io import atomic_write, check_output_path
from slspy._validation import as_positive_float
from slspy.codegen._node_plan import SIGNALS, CommunicationPlan
from slspy.exceptions import (
    InvalidTypeError,
    InvalidValueError,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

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

    See Also
    --------
    slspy.codegen.nodes.CommunicationPlan : what it draws.
    slspy.plotting.heatmap : the figures of a simulation.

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
