"""Figures into files (issue 11, items 11 and 17): the format the suffix names, bad locations refused before
drawing, integer node ticks, one shared colour scale across panels, vmin/vmax."""

from __future__ import annotations

import os

import numpy as np
import pytest

import slspy
from slspy.noise import ImpulseNoise
from slspy.plotting import DEFAULT_FLOOR, heatmap, plot_heatmaps, plot_trajectories
from slspy.plotting import heatmaps as heatmaps_module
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
