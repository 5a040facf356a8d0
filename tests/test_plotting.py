"""Figures: PNGs written atomically with the requested pixel size, the right data, no window."""

from __future__ import annotations

import os
import sys

import matplotlib.image as mpimg
import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import slspy
from slspy.noise import ImpulseNoise
from slspy.plotting import DEFAULT_FLOOR, heatmap, plot_heatmaps, plot_trajectories
from slspy.systems import chain


@pytest.fixture(scope="module")
def result():
    system = chain()
    return slspy.Simulator(system=system, controller=slspy.LQR().synthesize(system),
                           noise=ImpulseNoise(n_w=10, index=5, magnitude=10), horizon=30).run()


def _no_pyplot_figures():
    plt = sys.modules.get("matplotlib.pyplot")
    return plt is None or plt.get_fignums() == []


def test_heatmap_data_is_log10_magnitude_transposed(tmp_path):
    signal = np.array([[0.0, 1.0, -100.0], [1e-3, -1e-20, 5.0]])  # (horizon=2, dim=3)
    fig = heatmap(signal, title="s")
    assert isinstance(fig, Figure) and isinstance(fig.canvas, FigureCanvasAgg)
    image = fig.axes[0].images[0].get_array()
    expected = np.log10(np.clip(np.abs(signal), DEFAULT_FLOOR, None)).T
    np.testing.assert_allclose(np.asarray(image), expected)
    assert image.shape == (3, 2)  # one row per node, one column per time step
    assert np.asarray(image)[0, 0] == -12.0  # the documented floor for zeros
    assert len(fig.axes) == 2  # the colour bar
    assert fig.axes[0].get_title() == "s"
    assert _no_pyplot_figures()


def test_heatmap_png_has_the_requested_size(tmp_path):
    path = tmp_path / "h.png"
    heatmap(np.ones((30, 10)), path=path, figsize=(4.0, 3.0), dpi=50)
    img = mpimg.imread(path)
    assert img.shape[:2] == (150, 200)
    assert path.stat().st_size > 1000
    assert os.listdir(tmp_path) == ["h.png"]  # no temporary file left behind


def test_heatmap_into_given_axes():
    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    assert heatmap(np.ones((4, 2)), ax=ax, colorbar=False, floor=1e-3) is fig
    assert len(fig.axes) == 1


def test_plot_heatmaps_panels_and_size(result, tmp_path):
    path = tmp_path / "x_u.png"
    fig = plot_heatmaps(result, ("x", "u", "z"), path=path, title="LQR", panel_size=(3.0, 2.0), dpi=60)
    img = mpimg.imread(path)
    assert img.shape[:2] == (120, 540)
    images = [ax.images[0] for ax in fig.axes if ax.images]
    assert len(images) == 3
    np.testing.assert_allclose(np.asarray(images[1].get_array()),
                               np.log10(np.clip(np.abs(result.u), 1e-12, None)).T)
    assert np.asarray(images[2].get_array()).shape == (20, 30)
    assert _no_pyplot_figures()


def test_plot_trajectories(result, tmp_path):
    path = tmp_path / "traj.png"
    fig = plot_trajectories(result, "x", path=path, figsize=(5.0, 3.0), dpi=40)
    assert mpimg.imread(path).shape[:2] == (120, 200)
    lines = fig.axes[0].get_lines()
    assert len(lines) == 10
    np.testing.assert_array_equal(lines[5].get_ydata(), result.x[:, 5])
    few = plot_trajectories(result, "u", indices=[4, 5])
    assert len(few.axes[0].get_lines()) == 2


def test_overwrite_is_atomic_and_failure_leaves_nothing(tmp_path, monkeypatch):
    path = tmp_path / "h.png"
    heatmap(np.ones((3, 3)), path=path)
    before = path.read_bytes()

    def broken(self, *args, **kwargs):
        raise RuntimeError("renderer exploded")

    monkeypatch.setattr(Figure, "savefig", broken)
    with pytest.raises(RuntimeError, match="renderer exploded"):
        heatmap(np.zeros((5, 5)), path=path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["h.png"]
    with pytest.raises(FileNotFoundError):
        heatmap(np.ones((2, 2)), path=tmp_path / "missing" / "h.png")
