"""A lab's own movie end to end: label images on disk -> ``vertexpulse tracks import`` ->
``replay`` -> ``export`` (read back with meshio), and the import's errors.

The images are drawn here from a known vertex tissue (the 19-hexagon patch of
``tests/test_tracking.py``, side 15 px, spreading by 2 % per frame), so every imported vertex can
be checked against the drawn one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tifffile
import xarray as xr

from vertexpulse.cli import main
from vertexpulse.io.vtk import mesh_cells, read_vtk_series
from vertexpulse.tracking.format import read_tracks
from vertexpulse.tracking.movie import UnitsWarning, import_movie, parse_interval
from vertexpulse.tracking.raster import rasterise

from test_tracking import hex_patch

SIDE_PX = 15.0
PIXEL = 0.5          # um per pixel
N_FRAMES = 4
RATE = 0.02          # spreading per frame


def drawn_movie():
    """Positions (F, V, 2) in pixels and label frames (F, H, W) of the spreading patch."""
    x0, cells, _ = hex_patch()
    x0 = x0 * SIDE_PX
    centre = np.array([80.0, 80.0])
    pos = np.stack([centre + x0 * (1 + RATE * f) for f in range(N_FRAMES)])
    frames = np.stack([rasterise(p, cells, (160, 160)) for p in pos])
    return pos, cells, frames


@pytest.fixture(scope="module")
def movie_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("movie")
    pos, cells, frames = drawn_movie()
    tifffile.imwrite(d / "labels.tif", frames.astype(np.uint16), photometric="minisblack")
    return d, pos, cells


def test_import_finds_the_drawn_junctions_with_persistent_ids(movie_dir):
    d, pos, cells = movie_dir
    tr = import_movie([d / "labels.tif"], pixel_size=PIXEL, frame_interval="5min")
    assert tr.space == "plane" and tr.length_units == "um" and tr.time_units == "h"
    np.testing.assert_allclose(tr.times, np.arange(N_FRAMES) / 12.0)
    assert tr.n_cells == 19 and len(tr.inner_cells) == 7 and len(tr.data_t1) == 0
    # every junction of three cells is found, at every frame, within 0.75 px of the drawn one
    inner_vertices = np.unique(np.concatenate([cells[c] for c in range(19)
                                               if len(cells[c]) == 6]))
    found = tr.positions / PIXEL
    for f in range(N_FRAMES):
        d_min = np.min(np.linalg.norm(found[f][:, None] - pos[f][None, inner_vertices], axis=2),
                       axis=0)
        three_fold = [k for k, v in enumerate(inner_vertices)
                      if sum(v in c for c in cells) == 3]
        assert len(three_fold) == 24
        assert d_min[three_fold].max() < 0.75
    # ids persist: the same vertex id is the same junction in every frame (it moves by the
    # spreading only, less than 0.02 * 2 * 15 * 2 px a frame)
    step = np.linalg.norm(np.diff(found, axis=0), axis=2)
    assert np.nanmax(step) < 2.0
    # the inner cells are hexagons whose polygon area is within 4 % of the drawn one (vertices
    # within 0.5 px move the area by about P * 0.5 px / 2 / A = 3.5 % at most), and whose pixel
    # count is within 3 % (a 630-pixel hexagon drawn on the grid: a few boundary pixels either way)
    drawn = 1.5 * np.sqrt(3) * (SIDE_PX * PIXEL) ** 2 * (1 + RATE * np.arange(N_FRAMES)) ** 2
    np.testing.assert_allclose(tr.areas[:, tr.inner_cells], drawn[:, None].repeat(7, 1),
                               rtol=0.04)
    np.testing.assert_allclose(tr.pixel_areas[:, tr.inner_cells],
                               drawn[:, None].repeat(7, 1), rtol=0.03)


def test_import_without_units_warns_and_counts_pixels_and_frames(movie_dir):
    d, _, _ = movie_dir
    with pytest.warns(UnitsWarning):
        tr = import_movie([d / "labels.tif"])
    assert tr.length_units == "px" and tr.time_units == "frame"
    np.testing.assert_array_equal(tr.times, np.arange(N_FRAMES))


def test_frame_interval_units():
    assert parse_interval("5min") == pytest.approx(5 / 60, rel=1e-15)
    assert parse_interval("30s") == pytest.approx(30 / 3600, rel=1e-15)
    assert parse_interval("1.5h") == 1.5
    assert parse_interval("0.25") == 0.25
    assert parse_interval(2) == 2.0
    with pytest.raises(Exception, match="unknown unit 'd'"):
        parse_interval("1d")


def test_cli_import_replay_export(movie_dir, tmp_path, capsys):
    d, _, _ = movie_dir
    tracks = tmp_path / "tracks.nc"
    assert main(["tracks", "import", str(d / "labels.tif"), "-o", str(tracks),
                 "--pixel-size", str(PIXEL), "--frame-interval", "5min"]) == 0
    tr = read_tracks(tracks)
    assert tr.n_cells == 19 and tr.space == "plane"
    rep = tmp_path / "replay.nc"
    code = main(["replay", "--data", str(tracks), "-o", str(rep), "--param", "l0=7.5"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "on the plane" in out.err and "E1 = " in out.out
    with xr.open_dataset(rep) as ds:
        assert ds.attrs["space"] == "plane" and ds["time"].attrs["units"] == "h"
        area = ds["area"].values
        assert ds.attrs["E1"] < 1e-3
    pvd = tmp_path / "replay.pvd"
    assert main(["export", str(rep), "--to", "vtk", "-o", str(pvd)]) == 0
    frames = read_vtk_series(pvd)
    assert [round(t * 12) for t, _ in frames] == list(range(N_FRAMES))
    for f, (_, mesh) in enumerate(frames):
        ids = np.concatenate(mesh.cell_data["cell_id"])
        got = np.concatenate(mesh.cell_data["area"])
        np.testing.assert_allclose(got, area[f, ids], rtol=1e-12)
        assert len(mesh_cells(mesh)) == 19
    # the tracked tissue exports too, with its per-cell fields and T1 flags
    assert main(["export", str(tracks), "--to", "vtk", "-o", str(tmp_path / "tr.pvd")]) == 0
    (t0, m0), = read_vtk_series(tmp_path / "tr.pvd")[:1]
    assert {"measured_area", "pixel_area", "Q", "border", "t1"} <= set(m0.cell_data)
    stem = tmp_path / "tr"
    assert main(["export", str(tracks), "--to", "napari", "-o", str(stem)]) == 0
    assert (tmp_path / "tr_shapes.csv").is_file() and (tmp_path / "tr_tracks.csv").is_file()


@pytest.mark.parametrize("make, match", [
    (lambda: np.zeros((3, 20, 20), np.uint16), "frame 0"),
    (lambda: np.pad(np.ones((2, 10, 10), np.uint16), ((0, 0), (5, 5), (5, 5))), "one cell"),
    (lambda: np.random.default_rng(0).random((2, 20, 20)).astype(np.float32), "integer"),
])
def test_bad_images_exit_2_naming_the_file(tmp_path, capsys, make, match):
    path = tmp_path / "bad.tif"
    tifffile.imwrite(path, make(), photometric="minisblack")
    out = tmp_path / "t.nc"
    assert main(["tracks", "import", str(path), "-o", str(out), "--pixel-size", "1",
                 "--frame-interval", "1", "--kind", "labels"]) == 2
    err = capsys.readouterr().err
    assert "bad.tif" in err and match in err and err.count("\n") == 1
    assert not out.exists()


def test_frames_of_different_shapes_exit_2(tmp_path, capsys):
    a = np.zeros((20, 20), np.uint16)
    a[:, 10:] = 1
    a[:10, :10] = 2
    a[10:, :10] = 3
    np.save(tmp_path / "f0.npy", a)
    np.save(tmp_path / "f1.npy", a[:, :18])
    assert main(["tracks", "import", str(tmp_path / "f0.npy"), str(tmp_path / "f1.npy"),
                 "-o", str(tmp_path / "t.nc"), "--pixel-size", "1",
                 "--frame-interval", "1"]) == 2
    assert "f1.npy" in capsys.readouterr().err


@pytest.mark.parametrize("size", [-0.5, 0.0, float("inf"), float("nan")])
def test_a_bad_pixel_size_is_refused_from_python_too(movie_dir, size):
    d, _, _ = movie_dir
    with pytest.raises(Exception, match="pixel size .* must be positive and finite"):
        import_movie([d / "labels.tif"], pixel_size=size, frame_interval=1.0)


def test_export_of_a_periodic_run_unwraps_its_cells(tmp_path):
    """A run in the periodic box (the golden run) exports with every cell drawn unwrapped: each
    polygon's shoelace area on the written points is the run's cell area."""
    golden = Path(__file__).parent / "data" / "golden_run.nc"
    pvd = tmp_path / "g.pvd"
    assert main(["export", str(golden), "--to", "vtk", "-o", str(pvd)]) == 0
    with xr.open_dataset(golden) as ds:
        areas = ds["cell_area"].values
    frames = read_vtk_series(pvd)
    assert len(frames) == len(areas)
    for f, (_, mesh) in enumerate(frames):
        ids = np.concatenate(mesh.cell_data["cell_id"])
        polys = [c for block in mesh.cells for c in block.data]
        got = [0.5 * abs(np.sum(mesh.points[p, 0] * np.roll(mesh.points[p, 1], -1)
                                - np.roll(mesh.points[p, 0], -1) * mesh.points[p, 1]))
               for p in polys]
        np.testing.assert_allclose(got, areas[f, ids], rtol=1e-9)


@pytest.mark.parametrize("white", [True, False])
def test_cli_imports_a_folder_of_skeleton_pngs(tmp_path, capsys, white):
    """Tissue Analyzer-style skeletons (one-pixel boundaries, white on black or the reverse), one
    PNG per frame in a folder: the command line detects the kind and the polarity, matches the
    cells over frames by overlap, and finds the drawn junctions (within 1.5 px: the skeleton's
    lines are thinned onto one side of each boundary)."""
    import imageio.v3 as iio

    from vertexpulse.tracking.raster import skeleton_image

    pos, cells, frames = drawn_movie()
    folder = tmp_path / "skeletons"
    folder.mkdir()
    for f, lab in enumerate(frames):
        iio.imwrite(folder / f"t{f}.png", skeleton_image(lab, white=white))
    out = tmp_path / "tracks.nc"
    assert main(["tracks", "import", str(folder), "-o", str(out), "--pixel-size", "1",
                 "--frame-interval", "5min"]) == 0
    err = capsys.readouterr().err
    assert "(skeleton)" in err and "matched by overlap" in err
    tr = read_tracks(out)
    assert tr.n_cells == 19 and len(tr.inner_cells) == 7 and len(tr.data_t1) == 0
    three_fold = [v for v in range(pos.shape[1]) if sum(v in c for c in cells) == 3]
    for f in range(N_FRAMES):
        d = np.min(np.linalg.norm(tr.positions[f][:, None] - pos[f][None, three_fold], axis=2),
                   axis=0)
        assert d.max() < 1.5


def test_skeletons_refuse_to_keep_label_ids(tmp_path, capsys):
    """Skeleton frames carry no cell ids: --match labels with them is one error, not ignored."""
    import imageio.v3 as iio

    from vertexpulse.tracking.raster import skeleton_image

    _, _, frames = drawn_movie()
    iio.imwrite(tmp_path / "t0.png", skeleton_image(frames[0]))
    iio.imwrite(tmp_path / "t1.png", skeleton_image(frames[1]))
    assert main(["tracks", "import", str(tmp_path / "t0.png"), str(tmp_path / "t1.png"),
                 "--match", "labels", "-o", str(tmp_path / "t.nc"), "--pixel-size", "1",
                 "--frame-interval", "1"]) == 2
    assert "skeleton frames have none" in capsys.readouterr().err


def test_cli_import_without_units_says_so_in_one_line_each(movie_dir, tmp_path, capsys):
    d, _, _ = movie_dir
    assert main(["tracks", "import", str(d / "labels.tif"), "-o", str(tmp_path / "t.nc")]) == 0
    err = capsys.readouterr().err.splitlines()
    assert [ln.split(":")[1].strip() for ln in err if "UnitsWarning" in ln] == \
        ["warning (UnitsWarning)"] * 2
    assert read_tracks(tmp_path / "t.nc").length_units == "px"
