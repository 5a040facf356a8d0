"""Figures into files: the format the suffix names, bad locations refused before
drawing, integer node ticks, one shared colour scale across panels, vmin/vmax."""

from __future__ import annotations

import os

import numpy as np
import pytest

import slspy
from slspy.noise import GaussianNoise, ImpulseNoise
from slspy.plotting import DEFAULT_FLOOR, heatmap, plot_heatmaps, plot_trajectories
from slspy.plotting import heatmaps as heatmaps_module
from slspy.simulation import SimulationResult
from slspy.systems import chain

MAGIC = {".png": (b"\x89PNG\r\n\x1a\n",), ".pdf": (b"%PDF",), ".svg": (b"<?xml", b"<svg")}


@pytest.fixture(scope="module")
def result():
    system = chain(n=6)
    return slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system),
                           noise=ImpulseNoise(n_w=6, index=2, magnitude=10), horizon=12).run()


def _log(signal):
    return np.log10(np.clip(np.abs(signal), DEFAULT_FLOOR, None))


@pytest.mark.parametrize("suffix", [".png", ".pdf", ".svg", ".PDF", ".Svg"])
def test_the_file_format_follows_the_suffix(result, tmp_path, suffix):
    """heatmap(..., path="f.pdf") wrote PNG bytes into a .pdf before; every writer now writes the format the
    suffix names (checked by the file's magic bytes)."""
    writers = {
        "heatmap": lambda p: heatmap(result.x, path=p),
        "panels": lambda p: plot_heatmaps(result, ("x", "u"), path=p),
        "lines": lambda p: plot_trajectories(result, "x", path=p),
    }
    for name, write in writers.items():
        path = tmp_path / f"{name}{suffix}"
        write(path)
        head = path.read_bytes()[:64]
        assert head.startswith(MAGIC[suffix.lower()]), (name, head[:16])
    assert sorted(os.listdir(tmp_path)) == sorted(f"{n}{suffix}" for n in writers)


@pytest.mark.parametrize("name", ["f.jpg", "f", "f.npz", "f.png.bak"])
def test_unsupported_suffix_is_refused_before_writing(result, tmp_path, name):
    """Another suffix: InvalidValueError listing the supported ones, raised before anything is drawn or written."""
    for write in (lambda p: heatmap(result.x, path=p), lambda p: plot_heatmaps(result, path=p),
                  lambda p: plot_trajectories(result, path=p)):
        with pytest.raises(slspy.InvalidValueError, match=r"end the path with one of \.png, \.pdf, \.svg"):
            write(tmp_path / name)
    assert os.listdir(tmp_path) == []


def test_bad_locations_are_refused_before_drawing(result, tmp_path, monkeypatch):
    """Plotting onto a directory (IsADirectoryError before), into a missing folder (FileNotFoundError from
    tempfile before), onto an empty path or a trailing separator: OutputPathError before any figure is made,
    nothing left behind (no temporary files)."""
    os.mkdir(tmp_path / "dir.png")

    def no_figure(*args, **kwargs):
        raise AssertionError("a figure was drawn before the path was checked")

    monkeypatch.setattr(heatmaps_module, "_new_figure", no_figure)
    cases = {
        str(tmp_path / "dir.png"): "it is a folder",
        str(tmp_path / "missing" / "h.png"): "does not exist; create it first",
        "": "empty",
        str(tmp_path / "sub") + os.sep: "it is a folder",
    }
    for path, message in cases.items():
        for write in (lambda p: heatmap(result.x, path=p), lambda p: plot_heatmaps(result, path=p),
                      lambda p: plot_trajectories(result, path=p)):
            with pytest.raises(slspy.OutputPathError, match=message):
                write(path)
    assert os.listdir(tmp_path) == ["dir.png"] and os.listdir(tmp_path / "dir.png") == []


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="root can write into read-only folders")
def test_unwritable_folder(result, tmp_path):
    """A read-only folder: PermissionError from tempfile before; OutputPathError now, nothing written."""
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(slspy.OutputPathError, match="is not writable"):
            heatmap(result.x, path=folder / "h.pdf")
        assert os.listdir(folder) == []
    finally:
        folder.chmod(0o755)


def test_node_and_time_axes_have_integer_ticks(result):
    """A 3-node heat map had ticks at 0.5, 1.5, ...: node indices and time steps are labelled at integers only."""
    fig = heatmap(np.ones((4, 3)))
    ax = fig.axes[0]
    for ticks in (ax.get_yticks(), ax.get_xticks()):
        visible = [t for t in ticks if -0.5 <= t <= 3.5]
        assert visible and all(float(t).is_integer() for t in visible)
    fig = plot_trajectories(result, "x")
    assert all(float(t).is_integer() for t in fig.axes[0].get_xticks())
    panels = plot_heatmaps(result, ("x", "u", "z"))
    for ax in panels.axes:
        if ax.images:
            assert all(float(t).is_integer() for t in ax.get_yticks())


def test_panels_share_one_colour_scale_and_one_colour_bar(result):
    """plot_heatmaps gave each panel its own colour range (equal colours meant different magnitudes): by default
    every panel now uses the joint range of all panels (computed here independently) and there is one colour bar."""
    fig = plot_heatmaps(result, ("x", "u", "w"))
    images = [ax.images[0] for ax in fig.axes if ax.images]
    assert len(images) == 3
    joint = np.concatenate([_log(getattr(result, s)).ravel() for s in "xuw"])
    for im in images:
        assert im.get_clim() == pytest.approx((joint.min(), joint.max()), rel=0, abs=0)
    assert len(fig.axes) == 3 + 1  # three panels, one colour bar
    separate = plot_heatmaps(result, ("x", "u"), share_scale=False)
    images = [ax.images[0] for ax in separate.axes if ax.images]
    for im, name in zip(images, "xu"):
        own = _log(getattr(result, name))
        assert im.get_clim() == pytest.approx((own.min(), own.max()), rel=0, abs=0)
    assert len(separate.axes) == 2 + 2


def test_vmin_vmax_set_the_colour_limits(result):
    """vmin/vmax (log10 units) fix the scale of every panel and of a single heat map; bad limits are refused."""
    fig = plot_heatmaps(result, ("x", "u"), vmin=-6.0, vmax=1.0)
    assert [ax.images[0].get_clim() for ax in fig.axes if ax.images] == [(-6.0, 1.0), (-6.0, 1.0)]
    fig = plot_heatmaps(result, ("x", "u"), vmin=-6.0, share_scale=False)
    for ax, name in zip([a for a in fig.axes if a.images], "xu"):
        assert ax.images[0].get_clim() == (-6.0, pytest.approx(_log(getattr(result, name)).max()))
    assert heatmap(result.x, vmin=-3.0, vmax=0.5).axes[0].images[0].get_clim() == (-3.0, 0.5)
    for bad in ({"vmin": 1.0, "vmax": 1.0}, {"vmin": 2.0, "vmax": 1.0}, {"vmin": float("nan")},
                {"vmax": "high"}, {"vmin": True}):
        with pytest.raises(slspy.InvalidValueError, match="vmin|vmax"):
            plot_heatmaps(result, **bad)
        with pytest.raises(slspy.InvalidValueError, match="vmin|vmax"):
            heatmap(result.x, **bad)
    with pytest.raises(slspy.InvalidValueError, match="share_scale must be True or False"):
        plot_heatmaps(result, share_scale="yes")


def test_constant_signal_still_gets_a_usable_scale(tmp_path):
    """All-zero signals (every pixel at the floor): a non-degenerate colour range around log10(floor)."""
    zero = slspy.Simulator(system=chain(n=3), horizon=5).run()
    fig = plot_heatmaps(zero, ("x", "u"), path=tmp_path / "z.svg")
    lo, hi = fig.axes[0].images[0].get_clim()
    assert lo < np.log10(DEFAULT_FLOOR) < hi
    assert (tmp_path / "z.svg").read_bytes().lstrip()[:5] in (b"<?xml", b"<svg ")


# -- colour maps, heatmap values, ticks, MPC bounds, titles ------------------------------------------------------------


def _short_simulation(T=10):
    system = chain(n=3)
    return slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system),
                           noise=GaussianNoise(3, rng=4), horizon=T).run()


def _visible_ticks(axis, limits):
    return [t for t in axis.get_ticklocs() if min(limits) <= t <= max(limits)]


def test_unknown_colour_map_is_refused_before_drawing(tmp_path):
    """heatmap(x, cmap="nope", path=...) raised matplotlib's ValueError after building the figure; now
    InvalidValueError before anything is drawn (matplotlib.colormaps, the reference, does not know the name) and
    no file is written."""
    import matplotlib

    result = _short_simulation()
    for cmap in ("nope", 3):
        assert not (isinstance(cmap, str) and cmap in matplotlib.colormaps)
        with pytest.raises(slspy.InvalidValueError, match="unknown colour map"):
            slspy.plotting.heatmap(result.x, cmap=cmap, path=tmp_path / "h.png")
        with pytest.raises(slspy.InvalidValueError, match="unknown colour map"):
            slspy.plotting.plot_heatmaps(result, cmap=cmap, path=tmp_path / "p.png")
    assert os.listdir(tmp_path) == []
    fig = slspy.plotting.heatmap(result.x, cmap=matplotlib.colormaps["magma"])  # a Colormap object is fine
    assert fig.axes[0].images[0].get_cmap().name == "magma"


def test_heatmap_of_complex_or_text_is_a_typed_error():
    """heatmap of a complex signal warned ComplexWarning (an error under filterwarnings) and dropped the
    imaginary part; of text it raised ValueError('could not convert string to float'). InvalidValueError now."""
    with pytest.raises(slspy.InvalidValueError, match=r"must be real.*np.abs"):
        slspy.plotting.heatmap(np.ones((3, 2)) * (1 + 1j))
    with pytest.raises(slspy.InvalidValueError, match="numeric"):
        slspy.plotting.heatmap([["a", "b"]])


def test_one_node_and_one_step_axes_get_integer_ticks():
    """A one-node heat map (limits -0.5..0.5 hold one integer) got ticks at -0.5, -0.4, ..., 0.5:
    MaxNLocator(integer=True) falls back to fractions when it cannot find two integers. Now every visible tick
    is an integer (np.round is the reference)."""
    one = SimulationResult(*(np.ones((1, 1)),) * 5)
    figures = [slspy.plotting.heatmap(np.ones((1, 1))), slspy.plotting.heatmap(np.ones((5, 1))),
               slspy.plotting.plot_heatmaps(one, ("x", "u")), slspy.plotting.plot_trajectories(one),
               slspy.plotting.plot_mpc(one)]
    for fig in figures:
        fig.canvas.draw()
        for ax in fig.axes:
            if ax.get_label() == "<colorbar>":
                continue
            axes = [(ax.xaxis, ax.get_xlim())] + ([(ax.yaxis, ax.get_ylim())] if ax.images else [])
            for axis, limits in axes:
                ticks = _visible_ticks(axis, limits)
                assert ticks and np.array_equal(ticks, np.round(ticks)), ticks


def test_mpc_plot_with_scalar_or_mismatched_bounds():
    """A constraint object (K, lower, upper) with scalar bounds: TypeError("'float' object is not subscriptable");
    with too few bounds: IndexError; with a ragged K: ValueError. Scalar bounds are now broadcast (dashed lines
    at -1 and 1, the reference), too few bounds raise DimensionError and a ragged K InvalidValueError."""
    result = _short_simulation()

    class Box:
        def __init__(self, K, lower, upper):
            self.K, self.lower, self.upper = K, lower, upper

    fig = slspy.plotting.plot_mpc(result, input_constraints=[Box(np.eye(3), -1.0, 1.0)])
    levels = sorted({line.get_ydata()[0] for line in fig.axes[1].lines if line.get_linestyle() == "--"})
    assert levels == [-1.0, 1.0]
    with pytest.raises(slspy.DimensionError, match=r"lower must be a number or one number per row of K \(3\)"):
        slspy.plotting.plot_mpc(result, input_constraints=[Box(np.eye(3), [-1.0, -1.0], [1.0, 1.0])])
    with pytest.raises(slspy.InvalidValueError, match="K must be a numeric matrix"):
        slspy.plotting.plot_mpc(result, input_constraints=[Box([[1.0, 0.0], [1.0]], [-1.0, -1.0], [1.0, 1.0])])


def test_bad_mathtext_title_is_refused_before_drawing(tmp_path):
    """heatmap(x, title="$x^$", path="t.png") drew the whole figure, then savefig raised matplotlib's ValueError
    (ParseSyntaxException); the same from plot_heatmaps, plot_trajectories and plot_mpc. Now InvalidValueError
    before drawing (matplotlib's own mathtext parser, the reference, refuses the text), nothing written; valid
    mathtext and a lone dollar sign still draw."""
    from matplotlib.mathtext import MathTextParser

    result = _short_simulation()
    writers = [lambda t, p: slspy.plotting.heatmap(result.x, title=t, path=p),
               lambda t, p: slspy.plotting.plot_heatmaps(result, title=t, path=p),
               lambda t, p: slspy.plotting.plot_trajectories(result, title=t, path=p),
               lambda t, p: slspy.plotting.plot_mpc(result, title=t, path=p)]
    for bad in ("$x^$", r"$\foo$"):
        with pytest.raises(ValueError):
            MathTextParser("path").parse(bad, dpi=72)
        for write in writers:
            with pytest.raises(slspy.InvalidValueError, match="not valid matplotlib mathtext"):
                write(bad, tmp_path / "t.png")
    assert os.listdir(tmp_path) == []
    for k, good in enumerate((r"$\log_{10} |x|$", "cost in $", r"\$5 and \$6")):
        for j, write in enumerate(writers):
            write(good, tmp_path / f"g{k}{j}.svg")
    assert len(os.listdir(tmp_path)) == 12
