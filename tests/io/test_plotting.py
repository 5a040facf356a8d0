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


def _diverged_result():
    """An unstable plant left open loop: x[0] grows 10x per step up to ~1e308, then the simulator's NaN rows."""
    system = slspy.LTISystem(A=np.diag([10.0, 2.0]), B2=np.eye(2), B1=np.eye(2), C1=np.eye(2), x0=[1.0, 1.0])
    controller = slspy.StaticController(np.zeros((2, 2)))
    return slspy.Simulator(system=system, controller=controller, horizon=400, on_divergence="ignore").run()


def _texts(fig):
    return [t.get_text() for ax in fig.axes for t in ax.texts]


def test_plotting_a_diverged_history_is_quiet_and_says_so(tmp_path):
    """Reproduction: ``plot_trajectories`` on a SimulationResult whose states reached ~1e308 (an unstable plant,
    ``Simulator(on_divergence='ignore')``) emitted 16 numpy "overflow encountered in multiply" RuntimeWarnings
    from matplotlib's tick code (so did ``plot_mpc``). Every plotting function now draws the history up to its
    divergence without a warning (pytest turns any into an error here) and says "diverged at t = k" in the axes."""
    from slspy.mpc import LinearConstraint
    from slspy.plotting import LINE_LIMIT, plot_mpc

    result = _diverged_result()
    x = result.x
    # independent: 10 ** t passes 1e300 at t = 300, and the simulator NaNs every row from its divergence on
    assert np.max(np.abs(x[np.isfinite(x)])) > 1e307
    first_big = int(np.flatnonzero(~(np.abs(x[:, 0]) <= 1e300))[0])
    first_nan = int(np.flatnonzero(np.isnan(x).any(axis=1))[0])
    assert first_big in (300, 301) and first_nan > first_big and LINE_LIMIT == 1e300  # 10.0 ** 300 rounds up

    fig = plot_trajectories(result, "x", path=tmp_path / "x.png")
    lines = fig.axes[0].get_lines()
    np.testing.assert_array_equal(lines[0].get_ydata()[:first_big], x[:first_big, 0])
    assert np.all(np.isnan(lines[0].get_ydata()[first_big:]))
    np.testing.assert_array_equal(lines[1].get_ydata()[:first_nan], x[:first_nan, 1])
    assert _texts(fig) == [f"diverged at t = {first_big}: values not finite or beyond 1e+300 are not drawn"]
    assert _texts(plot_trajectories(result, "x", indices=[1])) == [
        f"diverged at t = {first_nan}: values not finite or beyond 1e+300 are not drawn"]

    box = [LinearConstraint([[1.0, 1.0]], lower=-1.0, upper=1.0)]  # a coupled row: a third panel
    fig = plot_mpc(result, state_constraints=box, path=tmp_path / "mpc.png")
    assert sum(f"diverged at t = {first_big}" in text for text in _texts(fig)) == 2  # x and K x

    for fig in (plot_heatmaps(result, ("x", "u"), path=tmp_path / "h.png"), heatmap(result.x)):
        assert f"diverged at t = {first_nan}: NaN cells are blank" in _texts(fig)
        image = np.asarray(fig.axes[0].images[0].get_array())
        np.testing.assert_allclose(image[0, :first_nan], np.log10(np.abs(x[:first_nan, 0])))
    assert sorted(os.listdir(tmp_path)) == ["h.png", "mpc.png", "x.png"]


def test_a_finite_history_gets_no_divergence_note(result):
    assert _texts(plot_trajectories(result)) == [] and _texts(plot_heatmaps(result)) == []


def test_plot_mpc_indices_select_states_and_input_indices_select_inputs(result):
    from slspy.exceptions import InvalidTypeError, InvalidValueError
    from slspy.mpc import LinearConstraint
    from slspy.plotting import plot_mpc

    n, m = result.x.shape[1], result.u.shape[1]
    assert m >= 3
    inputs = [LinearConstraint(np.eye(m), lower=-1.0, upper=1.0)]
    fig = plot_mpc(result, input_constraints=inputs, indices=[0, 2], input_indices=[1])
    x_lines, u_lines = fig.axes[0].get_lines(), fig.axes[1].get_lines()
    drawn_x = [line for line in x_lines if line.get_label() in ("x[0]", "x[2]")]
    np.testing.assert_array_equal(drawn_x[1].get_ydata(), result.x[:, 2])
    u_traces = [line for line in u_lines if line.get_label().startswith("u[")]
    assert [line.get_label() for line in u_traces] == ["u[1]"]
    np.testing.assert_array_equal(u_traces[0].get_ydata(), result.u[:, 1])
    assert len(u_lines) == 3  # u[1] and its two dashed bounds; the other inputs' bounds are not drawn
    assert len([line for line in plot_mpc(result).axes[1].get_lines()]) == m  # default: every input
    with pytest.raises(InvalidValueError, match="input_indices"):
        plot_mpc(result, input_indices=[m])
    with pytest.raises(InvalidTypeError, match="input_indices"):
        plot_mpc(result, input_indices="01")
    with pytest.raises(InvalidValueError, match="indices"):
        plot_mpc(result, indices=[n])
