"""Closed-loop MPC trajectories with the constraint bounds drawn.

matplotlib is imported by the drawing call, never at import time.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.sparse as sp

from slspy.exceptions import DimensionError, InvalidTypeError, InvalidValueError
from slspy.plotting.heatmaps import (
    _check_title,
    _drawable,
    _file_format,
    _integer_ticks,
    _mark_divergence,
    _new_figure,
    _save,
)
from slspy.simulation.result import SimulationResult

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = ["plot_mpc"]


def _rows(constraints: Any, dim: int, name: str) -> list[tuple[np.ndarray, float, float]]:
    """``(k, lower, upper)`` per constraint row (any object with ``K``, ``lower``, ``upper``, e.g. LinearConstraint)."""
    if constraints is None:
        return []
    if not isinstance(constraints, Sequence) or isinstance(constraints, (str, bytes)):
        constraints = [constraints]
    rows = []
    for i, c in enumerate(constraints):
        if not all(hasattr(c, a) for a in ("K", "lower", "upper")):
            raise InvalidTypeError(f"{name}[{i}] must have K, lower and upper (a slspy.mpc.LinearConstraint); got "
                                   f"{type(c).__name__}.")
        try:
            K = c.K.toarray() if sp.issparse(c.K) else np.asarray(c.K, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidValueError(f"{name}[{i}].K must be a numeric matrix; got {type(c.K).__name__} ({exc}).") \
                from None
        if K.ndim != 2 or K.shape[1] != dim:
            raise DimensionError(f"{name}[{i}].K must have {dim} columns (the signal's length); got {K.shape}.")
        bounds = []
        for side in ("lower", "upper"):
            try:
                bound = np.broadcast_to(np.asarray(getattr(c, side), dtype=float), (K.shape[0],))
            except (TypeError, ValueError):
                raise DimensionError(
                    f"{name}[{i}].{side} must be a number or one number per row of K ({K.shape[0]}); got "
                    f"{getattr(c, side)!r}."
                ) from None
            bounds.append(bound)
        for r in range(K.shape[0]):
            rows.append((K[r], float(bounds[0][r]), float(bounds[1][r])))
    return rows


def _indices(indices: Any, size: int, name: str) -> np.ndarray:
    """The components to draw: every one for ``None``, else distinct integers in ``[0, size)``."""
    if indices is None:
        return np.arange(size)
    if isinstance(indices, (str, bytes)):
        raise InvalidTypeError(f"{name} must be a sequence of integers; got {indices!r}.")
    idx = np.asarray(indices)
    if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer) or np.any((idx < 0) | (idx >= size)):
        raise InvalidValueError(f"{name} must be integers in [0, {size - 1}]; got {indices!r}.")
    return idx


def _draw(ax: Any, t: np.ndarray, data: np.ndarray, rows: list, label: str, indices: np.ndarray) -> None:
    """The signal's components, each box bound on a single component as a dashed line of that colour."""
    colours = {}
    shown, diverged = _drawable(data[:, indices])
    for k, i in enumerate(indices):
        (line,) = ax.plot(t, shown[:, k], label=f"{label}[{i}]")
        colours[int(i)] = line.get_color()
    _mark_divergence(ax, diverged)
    for k, lo, hi in rows:
        nz = np.flatnonzero(k)
        if nz.size == 1 and int(nz[0]) in colours:
            scale = k[nz[0]]
            bounds = sorted(b / scale for b in (lo, hi))
            for b in bounds:
                if np.isfinite(b):
                    ax.axhline(b, color=colours[int(nz[0])], linestyle="--", linewidth=1.0)
    ax.set_ylabel(label)
    _integer_ticks(ax, y=False)
    if 0 < len(indices) <= 10:
        ax.legend(loc="best", fontsize="small")


def plot_mpc(
    result: SimulationResult,
    *,
    state_constraints: Any = None,
    input_constraints: Any = None,
    path: str | os.PathLike | None = None,
    title: str | None = None,
    indices: Sequence[int] | None = None,
    input_indices: Sequence[int] | None = None,
    figsize: tuple[float, float] = (7.0, 7.0),
    dpi: float = 100.0,
) -> Figure:
    """Closed-loop states and inputs of an MPC run, with the constraint bounds as dashed lines.

    Top: the states ``x[t]``; middle: the inputs ``u[t]``. A constraint row on
    one component (``K`` row with a single non-zero) is drawn as dashed lines
    at its bounds in that component's colour; coupled rows (several non-zeros)
    get a third panel with ``K_r x[t]`` (or ``K_r u[t]``) and its bounds. A
    diverged run is drawn up to its divergence, as in
    :func:`~slspy.plotting.plot_trajectories` ("diverged at t = k" in the panel).

    Parameters
    ----------
    result : SimulationResult
        A run of :class:`slspy.Simulator` with an MPC controller (``x`` and ``u`` are drawn).
    state_constraints, input_constraints : list of LinearConstraint, optional
        Usually ``mpc.state_constraints`` and ``mpc.input_constraints``.
    path : str or PathLike, optional
        Write the figure here (``.png``, ``.pdf`` or ``.svg``, by suffix; atomically); an unknown suffix or a
        bad folder raises before anything is drawn.
    title : str, optional
    indices : sequence of int, optional
        State components to draw (all by default); the bounds of the other
        components are not drawn.
    input_indices : sequence of int, optional
        Input components to draw (all by default), in the same way. Coupled
        rows (third panel) are always drawn in full.
    figsize, dpi :
        Figure size.

    Returns
    -------
    matplotlib.figure.Figure

    See Also
    --------
    slspy.plotting.plot_trajectories : the lines of any simulation.
    slspy.mpc.SLSMPC : the controller whose run it draws.

    Examples
    --------
    >>> import numpy as np, slspy
    >>> from slspy.mpc import SLSMPC, LinearConstraint
    >>> from slspy.plotting import plot_mpc
    >>> plant = slspy.LTISystem(A=[[1.1]], B2=[[1.0]], x0=[1.0])
    >>> box = [LinearConstraint([[1.0]], lower=-0.5, upper=0.5)]
    >>> mpc = SLSMPC(plant, horizon=5, input_constraints=box)
    >>> run = slspy.Simulator(system=plant, controller=mpc.controller(), horizon=6).run()
    >>> fig = plot_mpc(run, input_constraints=box)
    >>> fig = plot_mpc(run, input_constraints=box, indices=[0], input_indices=[0])
    """
    if not isinstance(result, SimulationResult):
        raise InvalidTypeError(f"result must be a SimulationResult; got {type(result).__name__}.")
    n, m = result.x.shape[1], result.u.shape[1]
    x_rows = _rows(state_constraints, n, "state_constraints")
    u_rows = _rows(input_constraints, m, "input_constraints")
    idx = _indices(indices, n, "indices")
    input_idx = _indices(input_indices, m, "input_indices")
    title = _check_title(title)
    if path is not None:
        _file_format(path)
    coupled = [(k, lo, hi, "x") for k, lo, hi in x_rows if np.count_nonzero(k) > 1]
    coupled += [(k, lo, hi, "u") for k, lo, hi in u_rows if np.count_nonzero(k) > 1]
    fig = _new_figure(figsize, dpi)
    panels = 3 if coupled else 2
    axes = [fig.add_subplot(panels, 1, i + 1) for i in range(panels)]
    t = np.arange(result.horizon)
    _draw(axes[0], t, result.x, x_rows, "x", idx)
    _draw(axes[1], t, result.u, u_rows, "u", input_idx)
    if coupled:
        ax = axes[2]
        first = None
        for r, (k, lo, hi, which) in enumerate(coupled[:10]):
            with np.errstate(all="ignore"):  # a diverged history overflows here: those steps are not drawn
                row, step = _drawable((result.x if which == "x" else result.u) @ k)
            if step is not None and (first is None or step < first):
                first = step
            (line,) = ax.plot(t, row, label=f"row {r} ({which})")
            for b in (lo, hi):
                if np.isfinite(b):
                    ax.axhline(b, color=line.get_color(), linestyle="--", linewidth=1.0)
        _mark_divergence(ax, first)
        ax.set_ylabel("coupled rows K v")
        _integer_ticks(ax, y=False)
        ax.legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("time step")
    if title is not None:
        axes[0].set_title(title)
    if path is not None:
        _save(fig, path)
    return fig
