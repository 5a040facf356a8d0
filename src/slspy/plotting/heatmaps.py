"""Log-magnitude heat maps (the paper's figures) and trajectory plots.

matplotlib is imported by the functions that draw, never at import time, so
``import slspy`` stays light.
"""

from __future__ import annotations

import numbers
import os
from collections.abc import Sequence
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np

from slspy._io import atomic_write, check_output_path
from slspy._validation import as_positive_float, as_signal, check_memory
from slspy.exceptions import InvalidTypeError, InvalidValueError
from slspy.simulation.result import SimulationResult

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["heatmap", "plot_heatmaps", "plot_trajectories", "DEFAULT_FLOOR", "LINE_LIMIT"]

#: Magnitudes below this value are drawn as this value (so an exact zero is ``log10 = -12``).
DEFAULT_FLOOR = 1e-12

_SIGNALS = ("x", "y", "z", "u", "w")

#: File formats a ``path`` may ask for, by suffix (case-insensitive).
_FORMATS = MappingProxyType({".png": "png", ".pdf": "pdf", ".svg": "svg"})  # a constant


_MAX_SIDE = 2**16  # pixels: Agg cannot draw a wider or taller canvas


def _figure_size(size: Any, name: str) -> tuple[float, float]:
    """``(width, height)`` in inches, both finite and > 0 (typed errors naming ``name``)."""
    if not isinstance(size, (tuple, list, np.ndarray)) or len(size) != 2:
        raise InvalidTypeError(f"{name} must be a pair (width, height) in inches; got {size!r}.")
    return as_positive_float(size[0], f"{name}[0] (width)"), as_positive_float(size[1], f"{name}[1] (height)")


def _new_figure(figsize: tuple[float, float], dpi: float) -> Figure:
    """A figure on an Agg canvas, after checking its size: typed errors before matplotlib sees bad values."""
    width, height = _figure_size(figsize, "figsize")
    dpi = as_positive_float(dpi, "dpi")
    pixels = (width * dpi, height * dpi)
    if max(pixels) > _MAX_SIDE:
        raise InvalidValueError(f"a figure of {width:g} x {height:g} inches at dpi={dpi:g} is {pixels[0]:.0f} x "
                                f"{pixels[1]:.0f} pixels; at most {_MAX_SIDE} per side can be drawn. Use a smaller "
                                "figsize or dpi.")
    check_memory(4.0 * max(pixels[0], 1.0) * max(pixels[1], 1.0), f"a figure of {pixels[0]:.0f} x {pixels[1]:.0f} "
                 "pixels (its RGBA canvas)", advice="Use a smaller figsize or dpi.")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _file_format(path: str | os.PathLike) -> str:
    """The format named by ``path``'s suffix, after checking that ``path`` can be written.

    Called before anything is drawn: an unknown suffix raises
    :class:`~slspy.InvalidValueError` listing the supported ones; an empty
    path, a folder, a missing or unwritable folder raise
    :class:`~slspy.OutputPathError`.
    """
    path = check_output_path(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in _FORMATS:
        raise InvalidValueError(
            f"cannot tell the file format of {path!r} (suffix {suffix or 'none'!r}); "
            f"end the path with one of {', '.join(_FORMATS)} (supported: PNG, PDF, SVG)."
        )
    return _FORMATS[suffix]


def _colour_limit(value: Any, name: str) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not np.isfinite(value):
        raise InvalidValueError(f"{name} must be a finite number (log10 units) or None; got {value!r}.")
    return float(value)


def _colour_limits(vmin: Any, vmax: Any) -> tuple[float | None, float | None]:
    lo, hi = _colour_limit(vmin, "vmin"), _colour_limit(vmax, "vmax")
    if lo is not None and hi is not None and lo >= hi:
        raise InvalidValueError(f"vmin must be below vmax; got vmin={lo}, vmax={hi}.")
    return lo, hi


#: Line plots leave out values beyond this magnitude: matplotlib's axis limits and ticks overflow float64 near
#: its maximum (1.8e308) and warn; a history this large has diverged (see :func:`plot_trajectories`).
LINE_LIMIT = 1e300


def _drawable(data: np.ndarray) -> tuple[np.ndarray, int | None]:
    """``data`` with its entries that are not finite or beyond :data:`LINE_LIMIT` as NaN, and the first such step.

    NaN is what matplotlib leaves undrawn (a line stops). The step (row) is
    ``None`` when every entry is drawn.
    """
    data = np.asarray(data, dtype=float)
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(data) <= LINE_LIMIT)  # NaN compares False
    if not bad.any():
        return data, None
    rows = np.flatnonzero(bad.reshape(bad.shape[0], -1).any(axis=1)) if bad.ndim > 1 else np.flatnonzero(bad)
    return np.where(bad, np.nan, data), int(rows[0])


def _mark_divergence(ax: Axes, step: int | None, *, image: bool = False) -> None:
    """Say in the axes that the history diverged at ``step`` and what is not drawn (nothing when ``None``)."""
    if step is None:
        return
    what = "NaN cells are blank" if image else f"values not finite or beyond {LINE_LIMIT:.0e} are not drawn"
    ax.text(0.01, 0.99, f"diverged at t = {step}: {what}", transform=ax.transAxes,
            ha="left", va="top", fontsize="small", color="tab:red")


def _integer_ticks(ax: Axes, *, x: bool = True, y: bool = True) -> None:
    """Ticks only at integers (node indices, time steps), never at 2.5.

    ``min_n_ticks=1``: with the default 2, a one-node or one-step axis (limits
    -0.5 to 0.5, a single integer) falls back to ticks at -0.5, -0.4, ...
    """
    from matplotlib.ticker import MaxNLocator

    if x:
        ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    if y:
        ax.yaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))


def _image(arr: np.ndarray, floor: float) -> np.ndarray:
    """The picture of a ``(horizon, dim)`` signal: ``log10 |s|`` transposed (a flat floor image when empty).

    ``inf`` is drawn at the top of the scale (``log10`` of the largest float); NaN stays NaN (a blank cell).
    """
    horizon, dim = arr.shape
    if arr.size:
        return _log_magnitude(arr, floor).T
    return np.full((max(dim, 1), max(horizon, 1)), np.log10(floor))


def _nan_step(arr: np.ndarray) -> int | None:
    """The first time step (row) of ``arr`` with a NaN, or ``None``."""
    rows = np.flatnonzero(np.isnan(arr).any(axis=1)) if arr.size else np.zeros(0, dtype=int)
    return int(rows[0]) if rows.size else None


def _draw(ax: Axes, image: np.ndarray, *, title: str | None, cmap: str, norm: Any) -> Any:
    im = ax.imshow(
        image,
        aspect="auto",
        origin="upper",
        interpolation="nearest",
        cmap=cmap,
        norm=norm,
        extent=(-0.5, image.shape[1] - 0.5, image.shape[0] - 0.5, -0.5),
    )
    ax.set_xlabel("time step")
    ax.set_ylabel("node")
    _integer_ticks(ax)
    if title is not None:
        ax.set_title(title)
    return im


def _norm(images: Sequence[np.ndarray], vmin: float | None, vmax: float | None) -> Any:
    """One colour scale for ``images``: the given limits, else their joint finite range."""
    from matplotlib.colors import Normalize

    values = np.concatenate([im[np.isfinite(im)].ravel() for im in images])
    lo = vmin if vmin is not None else (float(values.min()) if values.size else 0.0)
    hi = vmax if vmax is not None else (float(values.max()) if values.size else 1.0)
    if hi <= lo:  # a constant picture, or one limit beyond the data: widen so that the scale is not degenerate
        if vmin is None and vmax is None:
            lo, hi = lo - 0.5, lo + 0.5
        elif vmin is None:
            lo = hi - 1.0
        else:
            hi = lo + 1.0
    return Normalize(vmin=lo, vmax=hi)


def _save(fig: Figure, path: str | os.PathLike) -> None:
    """Write ``fig`` in the format of ``path``'s suffix, atomically (complete or absent, usual permissions)."""
    fmt = _file_format(path)
    atomic_write(path, lambda handle: fig.savefig(handle, format=fmt, dpi=fig.dpi), binary=True)


def _check_cmap(cmap: Any) -> Any:
    """``cmap`` if matplotlib knows it (a registered name or a Colormap); :class:`~slspy.InvalidValueError` otherwise.

    Checked before anything is drawn, so a typo costs no figure and writes no file.
    """
    import matplotlib
    from matplotlib.colors import Colormap

    if isinstance(cmap, Colormap):
        return cmap
    if not isinstance(cmap, str) or cmap not in matplotlib.colormaps:
        raise InvalidValueError(
            f"unknown colour map {cmap!r}; give a matplotlib colour map name such as 'viridis', 'magma' or "
            "'Greys' (the names are in matplotlib.colormaps), or a matplotlib Colormap."
        )
    return cmap


def _check_title(title: Any, name: str = "title") -> str | None:
    """``title`` as text (``None`` stays ``None``), refused before drawing when matplotlib could not draw it.

    Text with an even number of unescaped ``$`` is mathtext for matplotlib,
    which parses it only while saving: ``"$x^$"`` raised its ValueError from
    ``savefig``, after the whole figure was drawn.
    """
    if title is None:
        return None
    text = str(title)
    dollars = text.count("$") - text.count(r"\$")
    if dollars > 0 and dollars % 2 == 0:
        from matplotlib.mathtext import MathTextParser

        try:
            MathTextParser("path").parse(text, dpi=72)
        except ValueError as exc:
            reason = str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
            raise InvalidValueError(
                f"{name} {text!r} is not valid matplotlib mathtext ({reason}); fix the expression between the $ "
                r"signs, or write \$ for a literal dollar sign."
            ) from None
    return text


def _as_signal(signal: Any, name: str) -> np.ndarray:
    return as_signal(signal, name, hint=f" Pass np.abs({name}) for its magnitude.")


def _log_magnitude(arr: np.ndarray, floor: float) -> np.ndarray:
    finite_max = np.finfo(float).max
    return np.log10(np.clip(np.abs(arr), floor, finite_max))  # NaN passes through clip and log10 quietly


def _check_result(result: Any) -> SimulationResult:
    if not isinstance(result, SimulationResult):
        raise InvalidValueError(f"result must be a SimulationResult; got {type(result).__name__}.")
    return result


def _check_signal_name(name: Any) -> str:
    if not isinstance(name, str) or name not in _SIGNALS:
        raise InvalidValueError(f"unknown signal {name!r}; choose from {_SIGNALS}.")
    return name


def heatmap(
    signal: Any,
    *,
    title: str | None = None,
    ax: Axes | None = None,
    path: str | os.PathLike | None = None,
    floor: float = DEFAULT_FLOOR,
    vmin: float | None = None,
    vmax: float | None = None,
    cmap: str = "viridis",
    colorbar: bool = True,
    figsize: tuple[float, float] = (6.0, 4.0),
    dpi: float = 100.0,
) -> Figure:
    r"""The paper's heat map: :math:`\log_{10} |s_i[t]|`, one row per node, one column per time step.

    Parameters
    ----------
    signal : array_like, shape (horizon, dim)
        A signal in the :class:`~slspy.SimulationResult` convention (row ``t`` is
        time ``t``); it is transposed for the picture, so node ``i`` is row ``i``
        of the image and time runs left to right. ``inf`` is drawn at the top
        of the scale; NaN cells (the rows of a diverged simulation after its
        divergence) are left blank and the axes say "diverged at t = k".
    title : str, optional
        Axes title.
    ax : matplotlib Axes, optional
        Draw into this axes (its figure is returned); a new Agg figure otherwise.
    path : str or PathLike, optional
        Also write the figure here, in the format of the suffix: ``.png``, ``.pdf``
        or ``.svg`` (another suffix raises :class:`~slspy.InvalidValueError`
        before anything is drawn; an empty path, a folder, a missing or
        unwritable folder raise :class:`~slspy.OutputPathError`, also before
        anything is drawn). The write is atomic: temporary file, then rename.
    floor : float, default 1e-12
        Magnitudes are clipped below at ``floor`` before the logarithm, so exact
        zeros appear as ``log10(floor)`` instead of ``-inf``.
    vmin, vmax : float, optional
        Colour limits in log10 units (default: the data range); finite, with
        ``vmin < vmax`` when both are given (:class:`~slspy.InvalidValueError`
        otherwise). Use the same limits on several heat maps to compare them.
    cmap : str, default "viridis"
    colorbar : bool, default True
        Add a colour bar labelled ``log10 |.|``.
    figsize, dpi :
        Size of a new figure (ignored with ``ax``); a PNG is
        ``figsize * dpi`` pixels.

    Returns
    -------
    matplotlib.figure.Figure

    See Also
    --------
    plot_heatmaps : several signals of a run side by side.
    plot_trajectories : the same signal as lines.

    Examples
    --------
    >>> import slspy
    >>> plant = slspy.systems.chain(4)
    >>> noise = slspy.noise.ImpulseNoise(n_w=4, index=1)
    >>> run = slspy.Simulator(system=plant, controller=slspy.LQR().synthesize(plant), noise=noise, horizon=10).run()
    >>> figure = slspy.plotting.heatmap(run.x, title="x")
    >>> type(figure).__name__
    'Figure'
    """
    arr = _as_signal(signal, "signal")
    floor = as_positive_float(floor, "floor")
    lo, hi = _colour_limits(vmin, vmax)
    cmap = _check_cmap(cmap)
    title = _check_title(title)
    if path is not None:
        _file_format(path)
    if ax is not None and not hasattr(ax, "figure"):
        raise InvalidTypeError(f"ax must be a matplotlib Axes or None; got {type(ax).__name__}.")
    fig = _new_figure(figsize, dpi) if ax is None else ax.figure
    if ax is None:
        ax = fig.add_subplot(1, 1, 1)
    image = _image(arr, floor)
    im = _draw(ax, image, title=title, cmap=cmap, norm=_norm([image], lo, hi))
    _mark_divergence(ax, _nan_step(arr), image=True)
    if colorbar:
        fig.colorbar(im, ax=ax, label="log10 |.|")
    if path is not None:
        _save(fig, path)
    return fig


def plot_heatmaps(
    result: SimulationResult,
    signals: Sequence[str] = ("x", "u"),
    *,
    path: str | os.PathLike | None = None,
    title: str | None = None,
    floor: float = DEFAULT_FLOOR,
    vmin: float | None = None,
    vmax: float | None = None,
    share_scale: bool = True,
    cmap: str = "viridis",
    panel_size: tuple[float, float] = (5.0, 4.0),
    dpi: float = 100.0,
) -> Figure:
    """One heat map panel per signal of ``result``, side by side (as in the paper's figures).

    By default every panel uses one colour scale (the joint range of all
    panels, or ``vmin``/``vmax``) and the figure has one colour bar, so equal
    colours mean equal magnitudes across panels. A diverged history
    (``Simulator(on_divergence="ignore")``) is drawn up to its divergence: NaN
    cells are blank and each panel concerned says "diverged at t = k".

    Parameters
    ----------
    result : SimulationResult
    signals : sequence of {"x", "y", "z", "u", "w"}, default ("x", "u")
    path : str or PathLike, optional
        Write the figure here (``.png``, ``.pdf`` or ``.svg``, by suffix; atomically); checked as in
        :func:`heatmap` before anything is drawn.
    title : str, optional
        Figure title (``suptitle``).
    floor : float, default 1e-12
        See :func:`heatmap`.
    vmin, vmax : float, optional
        Colour limits in log10 units; by default the joint data range of the
        panels (``share_scale=True``) or of each panel.
    share_scale : bool, default True
        One colour scale and one colour bar for all panels; ``False`` gives each
        panel its own scale and colour bar (``vmin``/``vmax`` still apply to all).
    cmap : str, default "viridis"
    panel_size : (float, float), default (5, 4)
        Inches per panel; the figure is ``(len(signals) * width, height)``.
    dpi : float, default 100

    Returns
    -------
    matplotlib.figure.Figure

    See Also
    --------
    heatmap : one signal.
    slspy.simulation.SimulationResult : the run it draws.

    Examples
    --------
    Two panels (``x`` and ``u``) and one shared colour bar:

    >>> import slspy
    >>> plant = slspy.systems.chain(4)
    >>> noise = slspy.noise.ImpulseNoise(n_w=4, index=1)
    >>> run = slspy.Simulator(system=plant, controller=slspy.LQR().synthesize(plant), noise=noise, horizon=10).run()
    >>> figure = slspy.plotting.plot_heatmaps(run, ("x", "u"))
    >>> len(figure.axes)
    3
    """
    result = _check_result(result)
    if isinstance(signals, str):
        signals = (signals,)
    if not isinstance(signals, Sequence):
        raise InvalidTypeError(f"signals must be a signal name or a sequence of them (of 'x', 'y', 'z', 'u', 'w'); "
                               f"got {type(signals).__name__}.")
    signals = tuple(_check_signal_name(s) for s in signals)
    if not signals:
        raise InvalidValueError("signals must name at least one signal.")
    floor = as_positive_float(floor, "floor")
    lo, hi = _colour_limits(vmin, vmax)
    if not isinstance(share_scale, (bool, np.bool_)):
        raise InvalidValueError(f"share_scale must be True or False; got {share_scale!r}.")
    cmap = _check_cmap(cmap)
    title = _check_title(title)
    if path is not None:
        _file_format(path)
    width, height = _figure_size(panel_size, "panel_size")
    fig = _new_figure((width * len(signals), height), dpi)
    data = [np.asarray(getattr(result, name), dtype=float) for name in signals]
    pictures = [_image(d, floor) for d in data]
    shared = _norm(pictures, lo, hi) if share_scale else None
    axes, drawn = [], []
    for k, (name, picture) in enumerate(zip(signals, pictures)):
        ax = fig.add_subplot(1, len(signals), k + 1)
        norm = shared if shared is not None else _norm([picture], lo, hi)
        drawn.append(_draw(ax, picture, title=f"log10 |{name}|", cmap=cmap, norm=norm))
        _mark_divergence(ax, _nan_step(data[k]), image=True)
        axes.append(ax)
        if shared is None:
            fig.colorbar(drawn[-1], ax=ax, label="log10 |.|")
    if shared is not None:
        fig.colorbar(drawn[-1], ax=axes, label="log10 |.|")
    if title is not None:
        fig.suptitle(title)
    if path is not None:
        _save(fig, path)
    return fig


def plot_trajectories(
    result: SimulationResult,
    signal: str = "x",
    *,
    path: str | os.PathLike | None = None,
    title: str | None = None,
    indices: Sequence[int] | None = None,
    figsize: tuple[float, float] = (6.0, 4.0),
    dpi: float = 100.0,
) -> Figure:
    """One line per component of a signal against time.

    A diverged history (``Simulator(on_divergence="ignore")``: values that
    overflowed to inf or NaN, or grew past :data:`LINE_LIMIT`, 1e300) is drawn
    up to its divergence, and the axes say "diverged at t = k"; values that
    are not finite or beyond the limit are not drawn (matplotlib's axis code
    would overflow on them). Nothing is warned: the simulator already did,
    unless asked not to.

    Parameters
    ----------
    result : SimulationResult
    signal : {"x", "y", "z", "u", "w"}, default "x"
    path : str or PathLike, optional
        Write the figure here (``.png``, ``.pdf`` or ``.svg``, by suffix; atomically); checked as in
        :func:`heatmap` before anything is drawn.
    title : str, optional
    indices : sequence of int, optional
        Components to draw (all by default; pass a few for large systems).
    figsize, dpi :
        Figure size; a PNG is ``figsize * dpi`` pixels.

    Returns
    -------
    matplotlib.figure.Figure

    See Also
    --------
    heatmap : the paper's picture of the same signal.
    slspy.plotting.plot_mpc : the trajectories of an MPC run.

    Examples
    --------
    One line per state:

    >>> import slspy
    >>> plant = slspy.systems.chain(4)
    >>> noise = slspy.noise.ImpulseNoise(n_w=4, index=1)
    >>> run = slspy.Simulator(system=plant, controller=slspy.LQR().synthesize(plant), noise=noise, horizon=10).run()
    >>> figure = slspy.plotting.plot_trajectories(run, "x")
    >>> len(figure.axes[0].lines)
    4
    """
    result = _check_result(result)
    data = getattr(result, _check_signal_name(signal))
    dim = data.shape[1]
    if indices is None:
        idx = np.arange(dim)
    else:
        idx = np.asarray(indices)
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer) or np.any((idx < 0) | (idx >= dim)):
            raise InvalidValueError(f"indices must be integers in [0, {dim - 1}]; got {indices!r}.")
    title = _check_title(title)
    if path is not None:
        _file_format(path)
    fig = _new_figure(figsize, dpi)
    ax = fig.add_subplot(1, 1, 1)
    t = np.arange(result.horizon)
    shown, diverged = _drawable(data[:, idx])
    for k, i in enumerate(idx):
        ax.plot(t, shown[:, k], label=f"{signal}[{i}]")
    _mark_divergence(ax, diverged)
    ax.set_xlabel("time step")
    ax.set_ylabel(signal)
    _integer_ticks(ax, y=False)
    if 0 < idx.size <= 10:
        ax.legend(loc="best", fontsize="small")
    if title is not None:
        ax.set_title(title)
    if path is not None:
        _save(fig, path)
    return fig
