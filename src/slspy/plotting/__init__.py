"""Figures: the paper's log-magnitude heat maps, plain trajectories and MPC closed loops.

Everything draws on a :class:`matplotlib.figure.Figure` with the Agg canvas
(no pyplot global state), so nothing ever opens a window. matplotlib is
imported on the first drawing call, not by ``import slspy``. A ``path`` writes
PNG, PDF or SVG by its suffix.

A diverged simulation (``Simulator(on_divergence="ignore")``) is drawn up to its
divergence, quietly: line plots leave out values that are not finite or beyond
:data:`LINE_LIMIT` (1e300), heat maps leave NaN cells blank, and the axes say
"diverged at t = k". No warning is issued (the simulator warns, unless told not to).
"""

from slspy.plotting.heatmaps import DEFAULT_FLOOR, LINE_LIMIT, heatmap, plot_heatmaps, plot_trajectories
from slspy.plotting.mpc import plot_mpc

__all__ = ["heatmap", "plot_heatmaps", "plot_trajectories", "plot_mpc", "DEFAULT_FLOOR", "LINE_LIMIT"]
