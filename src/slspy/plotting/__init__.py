"""Figures: the paper's log-magnitude heat maps, plain trajectories and MPC closed loops.

Everything draws on a :class:`matplotlib.figure.Figure` with the Agg canvas
(no pyplot global state), so nothing ever opens a window. matplotlib is
imported on the first drawing call, not by ``import slspy``. A ``path`` writes
PNG, PDF or SVG by its suffix.
"""

from slspy.plotting.heatmaps import DEFAULT_FLOOR, heatmap, plot_heatmaps, plot_trajectories
from slspy.plotting.mpc import plot_mpc

__all__ = ["heatmap", "plot_heatmaps", "plot_trajectories", "plot_mpc", "DEFAULT_FLOOR"]
