"""Tests of vertexpulse.plot.figures: the drawn polygons are the cells, and files are written
whole."""

from __future__ import annotations

import os

import matplotlib
import numpy as np
import pytest
import xarray as xr
from matplotlib.collections import PolyCollection
from matplotlib.lines import Line2D
from PIL import Image

from vertexpulse import io
from vertexpulse.plot import figures as plotting
from vertexpulse.analysis import response
from vertexpulse.tissue import from_polygons

matplotlib.use("Agg")

TARGET = 20
SQRT3 = np.sqrt(3.0)


@pytest.fixture(scope="module")
def run(run48):
    return run48


def shoelace(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def path_corners(path) -> np.ndarray:
    """Corners of a closed path without the repeated closing point."""
    v = np.asarray(path.vertices)
    return v[:-1] if len(v) > 1 and np.allclose(v[0], v[-1]) else v


def open_patch_dataset() -> xr.Dataset:
    """Seven hexagons on the open plane, one output time, built by hand."""
    ang = np.pi / 2 + np.arange(6) * np.pi / 3
    hexa = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    centres = [(0.0, 0.0)] + [(SQRT3 * np.cos(a), SQRT3 * np.sin(a))
                              for a in np.arange(6) * np.pi / 3]
    tissue = from_polygons([np.asarray(c) + hexa for c in centres])
    ds = io.mesh_dataset(tissue)
    pos = tissue.vertices + 0.05 * np.random.default_rng(2).standard_normal(tissue.vertices.shape)
    cells = tissue.topology.cells()
    area = np.array([shoelace(pos[list(c)]) for c in cells])
    ds = ds.assign_coords(time=("time", [0.0]))
    ds["position"] = (("time", "vertex", "spatial"), pos[None])
    ds["cell_area"] = (("time", "cell"), area[None])
    ds["target"] = ("cell", np.array([1, 0, 0, 0, 0, 0, 0], dtype=np.int8))
    return ds


#: The resolved scene of the run48 fixture, as ``vertexpulse run`` stores it (abridged).
SCENE = """[tissue]\nkind = "hexagonal"\nseed = 1\n[mechanics]\nK_A = 1.0\nK_P = 0.5\nJ = 0.1
[activity]\ncells = [20]\nalpha_A = 0.0\nalpha_P = 0.5\n"""


# -- plot_tissue ----------------------------------------------------------------------------------
@pytest.mark.parametrize("time", [0.0, 5.0, 7.3, 10.0])
def test_plot_tissue_polygons_are_the_cells(run, time):
    pc = plotting.plot_tissue(run, time)
    assert isinstance(pc, PolyCollection)
    k = int(np.argmin(np.abs(run["time"].values - time)))
    paths = pc.get_paths()
    assert len(paths) == run.sizes["cell"]
    areas = np.array([shoelace(path_corners(p)) for p in paths])
    np.testing.assert_allclose(areas, run["cell_area"].values[k], rtol=0, atol=1e-9)
    a = run["cell_area"].values
    np.testing.assert_allclose(pc.get_array(), a[k] / a[0] - 1.0, rtol=0, atol=1e-15)
    # the right number of corners per cell
    n_corners = (run["cell_vertices"].values >= 0).sum(axis=1)
    assert [len(path_corners(p)) for p in paths] == list(n_corners)


def test_plot_tissue_wraps_whole_cells_into_the_box(run):
    """Each cell is contiguous (no edge spans the box: no slivers across the border) and its
    vertex centroid lies in the box."""
    box = run["box_size"].values
    pc = plotting.plot_tissue(run, 10.0)
    for p in pc.get_paths():
        xy = path_corners(p)
        edges = np.linalg.norm(np.roll(xy, -1, axis=0) - xy, axis=1)
        assert edges.max() < 3.0                        # unit hexagons; the box is 10 x 12
        c = xy.mean(axis=0)
        assert np.all(c >= 0) and np.all(c < box)


def test_plot_tissue_box_shift_changes_nothing(run):
    """Unwrapped positions moved by box vectors draw the same picture."""
    box = run["box_size"].values
    moved = run.copy()
    moved["position"] = run["position"] + xr.DataArray(np.array([2.0, -3.0]) * box,
                                                       dims="spatial")
    a = plotting.plot_tissue(run, 5.0).get_paths()
    b = plotting.plot_tissue(moved, 5.0).get_paths()
    for pa, pb in zip(a, b):
        np.testing.assert_allclose(pa.vertices, pb.vertices, rtol=0, atol=1e-9)


def test_plot_tissue_colour_scale_targets_box_and_colorbar(run):
    pc = plotting.plot_tissue(run, 10.0)
    ax = pc.axes
    values = run["cell_area"].values / run["cell_area"].values[0] - 1.0
    others = np.delete(np.abs(values).max(axis=0), TARGET)        # each non-target's largest
    half = np.percentile(others, 98.0)
    assert 0 < half < np.abs(values[:, TARGET]).max() / 5          # not set by the target
    assert pc.norm.vmin == pytest.approx(-half) and pc.norm.vmax == pytest.approx(half)
    assert pc.norm(0.0) == pytest.approx(0.5)                      # diverging, centred at 0
    outline = [c for c in ax.collections if c.get_gid() == "vertexpulse-targets"]
    assert len(outline) == 1 and len(outline[0].get_paths()) == 1
    np.testing.assert_allclose(outline[0].get_paths()[0].vertices,
                               pc.get_paths()[TARGET].vertices)
    assert outline[0].get_linewidths()[0] > 2 * pc.get_linewidths()[0]
    boxes = [p for p in ax.patches if p.get_gid() == "vertexpulse-box"]
    assert len(boxes) == 1
    assert (boxes[0].get_width(), boxes[0].get_height()) == tuple(run["box_size"].values)
    assert len(ax.figure.axes) == 2                                # the axes and its colour bar


def test_plot_tissue_on_given_axes_and_other_colours(run):
    from matplotlib.figure import Figure

    fig = Figure()
    ax = fig.add_subplot()
    pc = plotting.plot_tissue(run, 7.0, ax=ax, color="area_strain", colorbar=False,
                              show_targets=False, vlim=0.5)
    assert pc.axes is ax and len(fig.axes) == 1
    assert [c for c in ax.collections if c.get_gid() == "vertexpulse-targets"] == []
    k = 70
    np.testing.assert_allclose(pc.get_array(),
                               run["cell_area"].values[k] / run["A0"].values[k] - 1, atol=1e-15)
    assert pc.norm.vmax == 0.5
    r = plotting.plot_tissue(run, 7.0, color="R")
    np.testing.assert_allclose(r.get_array(), response(run)["R"].values[k], atol=1e-15)
    vals = np.arange(run.sizes["cell"], dtype=float) - 10
    pc = plotting.plot_tissue(run, 7.0, color=vals)
    np.testing.assert_array_equal(pc.get_array(), vals)
    with pytest.raises(ValueError, match="shape"):
        plotting.plot_tissue(run, 7.0, color=vals[:-1])
    with pytest.raises(ValueError, match="unknown colour quantity"):
        plotting.plot_tissue(run, 7.0, color="pressure")


def test_plot_tissue_open_plane():
    ds = open_patch_dataset()
    pc = plotting.plot_tissue(ds, 0.0)
    pos = ds["position"].values[0]
    cv = ds["cell_vertices"].values
    for p, row in zip(pc.get_paths(), cv):
        np.testing.assert_array_equal(path_corners(p), pos[row[row >= 0]])   # not moved
    areas = [shoelace(path_corners(p)) for p in pc.get_paths()]
    np.testing.assert_allclose(areas, ds["cell_area"].values[0], atol=1e-12)
    assert [p for p in pc.axes.patches if p.get_gid() == "vertexpulse-box"] == []
    np.testing.assert_array_equal(pc.get_array(), np.zeros(7))


def test_plot_tissue_reads_decoded_connectivity(run):
    """A run read back from netCDF with masking has NaN-padded float connectivity."""
    ds = run.copy()
    cv = ds["cell_vertices"].values.astype(float)
    cv[cv < 0] = np.nan
    ds["cell_vertices"] = (("cell", "max_cell_vertices"), cv)
    a = plotting.plot_tissue(run, 5.0).get_paths()
    b = plotting.plot_tissue(ds, 5.0).get_paths()
    for pa, pb in zip(a, b):
        np.testing.assert_array_equal(pa.vertices, pb.vertices)


def test_plot_tissue_legend_and_colour_bar_say_what_is_drawn(run):
    """Every mark is in the legend; the colour bar names the quantity, its baseline and the
    clipped scale, with triangles at the ends the data pass."""
    pc = plotting.plot_tissue(run.assign_attrs(scene=SCENE), 10.0)
    ax = pc.axes
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["target cell (alpha_P = 0.5 from t = 5 τ)", "periodic box 10.4 a × 12 a"]
    (cbar_ax,) = [a for a in ax.figure.axes if a is not ax]
    label = cbar_ax.get_ylabel()
    assert label.startswith("relative area change A(t) / A(t$_0$) − 1")
    assert "98th percentile of the non-target cells' largest |value|" in label
    values = run["cell_area"].values / run["cell_area"].values[0] - 1.0
    assert f"the targets reach {values[:, TARGET].min():.2g}" in label
    others = np.delete(values, TARGET, axis=1)
    assert values[:, TARGET].min() < pc.norm.vmin
    assert pc.colorbar.extend == ("both" if others.max() > pc.norm.vmax else "min")
    assert ax.get_title() == "t = 10 τ"
    pc = plotting.plot_tissue(run, 10.0, vlim=1.0, legend=False)   # an explicit scale
    assert pc.axes.get_legend() is None and pc.colorbar.extend == "neither"


def test_color_half_range_percentile_of_the_other_cells():
    values = np.zeros((3, 101))
    values[2, :100] = np.linspace(-1.0, 1.0, 100) * 0.01            # 100 neighbours
    values[2, 100] = -0.5                                           # the target
    expected = np.percentile(np.abs(values[:, :100]).max(axis=0), 98.0)
    assert plotting.color_half_range(values, [100]) == pytest.approx(expected)
    assert plotting.color_half_range(values) == pytest.approx(
        np.percentile(np.abs(values).max(axis=0), 98.0))
    assert plotting.color_half_range(values[:, 100:], [0]) == pytest.approx(0.5)  # only targets
    assert plotting.color_half_range(np.zeros((2, 4))) == 1e-3
    nan = np.full((2, 3), np.nan)
    assert plotting.color_half_range(nan) == 1e-3


def test_run_figure_defines_r_and_q(run):
    caption = plotting.response_caption(run)
    assert "R = (A$_{relax}$ − A) / A$_{relax}$" in caption and "t$_{relax}$ = 5 τ" in caption
    assert "Q = (b/a)$_{relax}$ − b/a" in caption and "a ≥ b the semi-axes" in caption
    lines = plotting.plot_response(run, quantity="Q")
    assert lines[0].axes.get_ylabel() == "change of anisotropy Q = (b/a)$_{relax}$ − b/a"
    assert lines[0].axes.get_xlabel() == "time t [τ = 1/(μ k a²)]"
    assert lines[0].axes.get_legend().get_title().get_text() == "target cells"


def test_animation_frames_show_time_unit_and_run(run):
    fig, frames, draw = plotting._animation(run.assign_attrs(scene=SCENE), max_frames=3,
                                            name="scene.toml")
    assert list(frames) == [0, 50, 100]
    (ax,) = [a for a in fig.axes if a.get_legend() is not None]
    for i, t in enumerate(["0", "5", "10"]):
        draw(i)
        assert ax.get_title() == f"t = {t} τ"
    title = fig.get_suptitle().replace("\n", " ")
    assert title.startswith("scene.toml: vertexpulse run: hexagonal tissue of 48 cells")
    assert "alpha_P = 0.5 on cell 20 from t = 5" in title and title.endswith("K_P = 0.5, J = 0.1")
    assert [t.get_text() for t in ax.get_legend().get_texts()][0].startswith("target cell")


# -- plot_response --------------------------------------------------------------------------------
@pytest.mark.parametrize("quantity", ["R", "Q"])
def test_plot_response_lines(run, quantity):
    lines = plotting.plot_response(run, quantity=quantity)
    assert isinstance(lines, list) and len(lines) == 1 and isinstance(lines[0], Line2D)
    resp = response(run)
    np.testing.assert_array_equal(lines[0].get_xdata(), run["time"].values)
    np.testing.assert_array_equal(lines[0].get_ydata(), resp[quantity].values[:, TARGET])
    ax = lines[0].axes
    marks = [ln for ln in ax.lines if ln is not lines[0]
             and np.allclose(ln.get_xdata(), 5.0)]
    assert len(marks) == 1                                            # t_relax marked


def test_plot_response_cells_and_bad_quantity(run):
    lines = plotting.plot_response(run, quantity="R", cells=[0, 3, 5])
    assert [ln.get_label() for ln in lines] == ["cell 0", "cell 3", "cell 5"]
    with pytest.raises(ValueError, match="'R' or 'Q'"):
        plotting.plot_response(run, quantity="A")


# -- files ----------------------------------------------------------------------------------------
def test_save_run_figure_png(run, tmp_path):
    out = tmp_path / "run.png"
    plotting.save_run_figure(run, out, dpi=60)
    with Image.open(out) as im:
        assert im.format == "PNG"
        assert getattr(im, "n_frames", 1) == 1
        assert im.size == (round(13.0 * 60), round(8.5 * 60))
    assert os.listdir(tmp_path) == ["run.png"]


def test_save_run_figure_of_a_run_stopped_before_t_relax(run, tmp_path):
    out = tmp_path / "stopped.png"
    plotting.save_run_figure(run.isel(time=slice(0, 30)), out, dpi=40)
    with Image.open(out) as im:
        assert im.format == "PNG" and im.size == (round(13.0 * 40), round(8.5 * 40))


def test_save_run_figure_format_from_suffix(run, tmp_path):
    out = tmp_path / "run.pdf"
    plotting.save_run_figure(run, out, times=[0.0, 10.0])
    assert out.read_bytes()[:5] == b"%PDF-"
    with pytest.raises(ValueError, match="suffix"):
        plotting.save_run_figure(run, tmp_path / "run.nope")
    with pytest.raises(ValueError, match="suffix"):
        plotting.save_run_figure(run, tmp_path / "run")
    assert sorted(os.listdir(tmp_path)) == ["run.pdf"]


def test_save_animation_frames(run, tmp_path):
    out = tmp_path / "run.gif"
    n = plotting.save_animation(run, out, fps=20, max_frames=7, dpi=40)
    assert n == 7
    with Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames == 7
        assert im.info["duration"] == 50
    assert os.listdir(tmp_path) == ["run.gif"]


def test_save_animation_fewer_times_than_frames(run, tmp_path):
    out = tmp_path / "short.gif"
    assert plotting.save_animation(run.isel(time=slice(0, 5)), out, max_frames=200, dpi=40) == 5
    with Image.open(out) as im:
        assert im.n_frames == 5
    with pytest.raises(ValueError, match=".gif"):
        plotting.save_animation(run, tmp_path / "run.mp4")
    with pytest.raises(ValueError, match="fps"):
        plotting.save_animation(run, tmp_path / "run.gif", fps=0)
    assert os.listdir(tmp_path) == ["short.gif"]


def test_failed_writes_leave_nothing(run, tmp_path):
    missing = tmp_path / "no" / "such" / "folder"
    with pytest.raises(OSError):
        plotting.save_run_figure(run, missing / "run.png")
    with pytest.raises(OSError):
        plotting.save_animation(run, missing / "run.gif", max_frames=3)
    assert not (tmp_path / "no").exists()
    assert os.listdir(tmp_path) == []


def test_failure_while_writing_keeps_the_old_file(run, tmp_path, monkeypatch):
    from matplotlib.animation import PillowWriter
    from matplotlib.figure import Figure

    png, gif = tmp_path / "run.png", tmp_path / "run.gif"
    png.write_bytes(b"old png")
    gif.write_bytes(b"old gif")

    def broken_savefig(self, fname, *args, **kwargs):
        with open(fname, "wb") as fh:
            fh.write(b"partial")
        raise RuntimeError("disk full")

    with monkeypatch.context() as mp:
        mp.setattr(Figure, "savefig", broken_savefig)
        with pytest.raises(RuntimeError, match="disk full"):
            plotting.save_run_figure(run, png)

    calls = []
    original = PillowWriter.grab_frame

    def broken_grab(self, **kwargs):
        calls.append(1)
        if len(calls) > 2:
            raise RuntimeError("out of memory")
        return original(self, **kwargs)

    with monkeypatch.context() as mp:
        mp.setattr(PillowWriter, "grab_frame", broken_grab)
        with pytest.raises(RuntimeError, match="out of memory"):
            plotting.save_animation(run, gif, max_frames=5, dpi=40)

    assert png.read_bytes() == b"old png" and gif.read_bytes() == b"old gif"
    assert sorted(os.listdir(tmp_path)) == ["run.gif", "run.png"]


# -- fifth round: a run that stopped at t_relax, and a run of one cell ---------------------------
def _drawn_figure(monkeypatch, ds, tmp_path, **kwargs):
    """The figure :func:`save_run_figure` draws for ``ds`` (written at a low dpi)."""
    made = []
    new = plotting._new_figure
    monkeypatch.setattr(plotting, "_new_figure", lambda **kw: made.append(new(**kw)) or made[-1])
    plotting.save_run_figure(ds, tmp_path / "f.png", dpi=30, **kwargs)
    return made[0]


def _tissue_axes(fig):
    return [ax for ax in fig.axes if ax.get_title().startswith("t = ")]


def test_a_run_that_stopped_at_t_relax_draws_each_output_once(run, monkeypatch, tmp_path):
    """The default panels are the first output, t_relax and the last: a run whose last output
    is t_relax drew the same state twice; duplicate --times are drawn once too."""
    stopped = run.isel(time=slice(0, 51))                 # 0 .. t_relax = 5
    fig = _drawn_figure(monkeypatch, stopped, tmp_path)
    assert [ax.get_title() for ax in _tissue_axes(fig)] == ["t = 0 τ", "t = 5 τ"]
    fig = _drawn_figure(monkeypatch, run, tmp_path, times=[1.0, 1.02, 3.0, 1.0])
    assert [ax.get_title() for ax in _tissue_axes(fig)] == ["t = 1 τ", "t = 3 τ"]


def test_one_cell_run_panels_share_their_frame_and_say_every_cell_is_a_target(monkeypatch,
                                                                            tmp_path):
    """A single contracting hexagon: each panel autoscaled to the cell, so it seemed not to
    shrink; the colour note spoke of non-target cells there are none of; Q (zero to round-off)
    filled its axis with noise."""
    from vertexpulse.app.runner import run_scene
    from vertexpulse.app.scene import load_scene, set_keys

    _, ds, _ = run_scene(set_keys(load_scene(None), {"tissue.kind": "hexagon",
                                                     "protocol.t_final": 1.0,
                                                     "protocol.t_relax": 0.5}))
    fig = _drawn_figure(monkeypatch, ds, tmp_path)
    axes = _tissue_axes(fig)
    assert len(axes) == 3
    assert len({ax.get_xlim() for ax in axes}) == 1 and len({ax.get_ylim() for ax in axes}) == 1
    # the frame holds the largest state, the first: the last is visibly smaller in it
    first, last = (ax.collections[0].get_paths()[0].vertices for ax in (axes[0], axes[-1]))
    assert np.ptp(last[:, 1]) < 0.8 * np.ptp(first[:, 1])
    assert np.ptp(axes[-1].get_ylim()) > 1.2 * np.ptp(last[:, 1])
    assert any("every cell is a target" in ax.get_ylabel() for ax in fig.axes)   # colour bar
    assert "hexagon tissue of 1 cell (seed" in fig.get_suptitle()
    q_ax = next(ax for ax in fig.axes if ax.get_ylabel().startswith("change of anisotropy"))
    assert q_ax.get_ylim() == (-1e-9, 1e-9)
    assert any("zero to round-off" in t.get_text() for t in q_ax.texts)
