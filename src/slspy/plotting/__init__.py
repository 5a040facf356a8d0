"""Figures: the paper's log-magnitude heat maps and plain trajectories.

Everything draws on a :class:`matplotlib.figure.Figure` with the Agg canvas
(no pyplot global state), so nothing ever opens a window.
"""

from slspy.plotting.heatmaps import DEFAULT_FLOOR, heatmap, plot_heatmaps, plot_trajectories

__all__ = ["heatmap", "plot_heatmaps", "plot_trajectories", "DEFAULT_FLOOR"]
