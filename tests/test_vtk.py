"""vertexpulse.io.vtk: ParaView series (.pvd + .vtu through meshio) and napari layer CSVs, read
back and compared with what was written."""

from __future__ import annotations

import csv
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from vertexpulse.errors import OutputError, TissueError
from vertexpulse.io.vtk import (
    mesh_cells,
    read_napari_layers,
    read_vtk_series,
    write_napari_layers,
    write_vtk_series,
)

#: 8 vertices; vertex 7 is absent (NaN) in frame 0, vertex 3 in frame 1
POSITIONS = np.array([
    [[0, 0], [1, 0], [2, 0], [0, 1], [1, 1], [2, 1], [1, 2], [np.nan, np.nan]],
    [[0, 0], [1.1, 0], [2, 0], [np.nan, np.nan], [1, 1.2], [2, 1], [1, 2], [3, 0.5]],
], dtype=float)
TIMES = np.array([0.0, 2.5])
#: frame 0: two squares sharing the edge 1-4; frame 1: a pentagon, a triangle and a square
#: (cell 0 changes shape, cell 1 is absent, cells 2 and 3 appear)
CELLS = [
    [[0, 1, 4, 3], [1, 2, 5, 4]],
    [[0, 1, 5, 6, 4], None, [1, 2, 5], [2, 7, 5, 1]],
]
AREA = np.array([[1.0, 1.0, np.nan, np.nan], [1.9, np.nan, 0.5, 0.8]])
ACTIVITY = np.array([[0.1, 0.2, 0.0, 0.0], [0.3, 0.0, 0.4, 0.6]])


def expected_cells(f: int) -> dict[int, list[int]]:
    return {c: cyc for c, cyc in enumerate(CELLS[f]) if cyc is not None}


@pytest.fixture
def series(tmp_path):
    written = write_vtk_series(
        tmp_path / "run.pvd", TIMES, POSITIONS, CELLS,
        cell_data={"area": AREA, "activity": ACTIVITY},
        point_data={"speed": np.arange(16.0).reshape(2, 8),
                    "velocity": np.arange(32.0).reshape(2, 8, 2)},
        time_units="h", field_data={"K": 1.5, "n_cells": np.array([2, 3])})
    return tmp_path, written


def test_series_files_and_pvd(series):
    tmp_path, written = series
    pvd = tmp_path / "run.pvd"
    assert written == [pvd, tmp_path / "run_vtu" / "run_0000.vtu",
                       tmp_path / "run_vtu" / "run_0001.vtu"]
    assert all(p.is_file() for p in written)
    root = ET.parse(pvd).getroot()
    assert root.tag == "VTKFile" and root.get("type") == "Collection"
    sets = root.find("Collection").findall("DataSet")
    assert [d.get("file") for d in sets] == ["run_vtu/run_0000.vtu", "run_vtu/run_0001.vtu"]
    assert [float(d.get("timestep")) for d in sets] == list(TIMES)
    assert all(d.get("group") == "" and d.get("part") == "0" for d in sets)
    assert "time units: h" in pvd.read_text()
    # the folder holds exactly the written frames (no temporary files left behind)
    assert sorted(p.name for p in (tmp_path / "run_vtu").iterdir()) == ["run_0000.vtu",
                                                                        "run_0001.vtu"]


def test_series_reads_back(series):
    tmp_path, _ = series
    frames = read_vtk_series(tmp_path / "run.pvd")
    assert [t for t, _ in frames] == list(TIMES)
    for f, (_, mesh) in enumerate(frames):
        vid = mesh.point_data["vertex_id"]
        used = sorted({v for cyc in expected_cells(f).values() for v in cyc})
        assert list(vid) == used  # only the frame's vertices, no NaN rows
        np.testing.assert_array_equal(mesh.points[:, :2], POSITIONS[f, vid])
        np.testing.assert_array_equal(mesh.points[:, 2], 0.0)
        assert all(block.type == "polygon" for block in mesh.cells)
        # blocks by number of corners, ascending; cells by id within a block
        sizes = [block.data.shape[1] for block in mesh.cells]
        assert sizes == sorted(set(sizes))
        ids = np.concatenate(mesh.cell_data["cell_id"])
        order = sorted(expected_cells(f), key=lambda c: (len(CELLS[f][c]), c))
        assert list(ids) == order
        assert {c: list(cyc) for c, cyc in mesh_cells(mesh).items()} == expected_cells(f)
        np.testing.assert_array_equal(np.concatenate(mesh.cell_data["area"]), AREA[f, ids])
        np.testing.assert_array_equal(np.concatenate(mesh.cell_data["activity"]),
                                      ACTIVITY[f, ids])
        np.testing.assert_array_equal(mesh.point_data["speed"], np.arange(16.0).reshape(2, 8)[f,
                                                                                              vid])
        np.testing.assert_array_equal(mesh.point_data["velocity"],
                                      np.arange(32.0).reshape(2, 8, 2)[f, vid])
        assert mesh.field_data["TimeValue"].tolist() == [TIMES[f]]
        assert mesh.field_data["K"].tolist() == [1.5]
        assert mesh.field_data["n_cells"].tolist() == [2, 3]


def vtu_array(path: Path, name: str) -> np.ndarray:
    """Decode one zlib-compressed base64 DataArray of a .vtu (VTK's layout, UInt32 header)."""
    import base64
    import zlib

    root = ET.parse(path).getroot()
    assert root.get("compressor") == "vtkZLibDataCompressor"
    element = next(e for e in root.iter("DataArray") if e.get("Name") == name)
    text = element.text.strip()
    n_blocks = int(np.frombuffer(base64.b64decode(text[:8])[:4], "<u4")[0])
    header_chars = -(-4 * (3 + n_blocks) // 3) * 4
    sizes = np.frombuffer(base64.b64decode(text[:header_chars]), "<u4")[3:3 + n_blocks]
    payload = base64.b64decode(text[header_chars:])
    offsets = [0, *np.cumsum(sizes).tolist()]
    raw = b"".join(zlib.decompress(payload[a:b]) for a, b in zip(offsets[:-1], offsets[1:]))
    dtype = {"UInt8": "<u1", "Int64": "<i8", "Float64": "<f8"}[element.get("type")]
    return np.frombuffer(raw, dtype)


def test_polygons_are_vtk_polygon_cells(series):
    """Every cell of the file, triangle and square included, is VTK_POLYGON (7)."""
    tmp_path, _ = series
    for f in range(2):
        path = tmp_path / "run_vtu" / f"run_000{f}.vtu"
        types = vtu_array(path, "types")
        assert types.tolist() == [7] * len(expected_cells(f))
        offsets = vtu_array(path, "offsets")
        sizes = np.diff(np.concatenate([[0], offsets]))
        assert sizes.tolist() == sorted(len(c) for c in expected_cells(f).values())


def test_shared_topology_and_3d_positions(tmp_path):
    pos = np.zeros((3, 4, 3))
    pos[:, :, :2] = [[0, 0], [1, 0], [1, 1], [0, 1]]
    pos[:, :, 2] = np.arange(3)[:, None]
    written = write_vtk_series(tmp_path / "box.pvd", [0, 1, 2], pos, [[0, 1, 2, 3]])
    frames = read_vtk_series(written[0])
    assert len(frames) == 3
    for f, (t, mesh) in enumerate(frames):
        assert t == f
        np.testing.assert_array_equal(mesh.points, pos[f])
        assert list(mesh.cell_data["cell_id"][0]) == [0]


def test_rewrite_shorter_series_removes_stale_frames(tmp_path):
    pos = np.tile(np.array([[0, 0], [1, 0], [0, 1.0]]), (3, 1, 1))
    write_vtk_series(tmp_path / "s.pvd", [0, 1, 2], pos, [[0, 1, 2]])
    write_vtk_series(tmp_path / "s.pvd", [0, 1], pos[:2], [[0, 1, 2]])
    assert sorted(p.name for p in (tmp_path / "s_vtu").iterdir()) == ["s_0000.vtu",
                                                                      "s_0001.vtu"]
    assert len(read_vtk_series(tmp_path / "s.pvd")) == 2


def test_non_pvd_path_refused(tmp_path):
    for name in ("run.vtu", "run"):
        with pytest.raises(OutputError, match=rf"{name}: a ParaView series is written to a "
                                              rf"\.pvd file"):
            write_vtk_series(tmp_path / name, TIMES, POSITIONS, CELLS)
    assert list(tmp_path.iterdir()) == []


def test_missing_folder_refused(tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        write_vtk_series(tmp_path / "nope" / "run.pvd", TIMES, POSITIONS, CELLS)


def test_bad_data_refused_before_writing(tmp_path):
    bad = [[[0, 1, 4, 3], [1, 2, 5, 4]], [[0, 1, 4, 3]]]  # frame 1 uses vertex 3, NaN there
    with pytest.raises(TissueError, match=r"frame 1: cell 0 uses vertex 3, whose position is "
                                          r"not finite"):
        write_vtk_series(tmp_path / "run.pvd", TIMES, POSITIONS, bad)
    with pytest.raises(TissueError, match=r"frame 0: cell 0 names vertex 9"):
        write_vtk_series(tmp_path / "run.pvd", TIMES, POSITIONS, [[0, 1, 9]])
    with pytest.raises(TissueError, match=r"cell_data 'area' must have shape \(2, 4\)"):
        write_vtk_series(tmp_path / "run.pvd", TIMES, POSITIONS, CELLS,
                         cell_data={"area": AREA[:, :2]})
    with pytest.raises(TissueError, match=r"reserved"):
        write_vtk_series(tmp_path / "run.pvd", TIMES, POSITIONS, CELLS,
                         cell_data={"cell_id": AREA})
    assert list(tmp_path.iterdir()) == []


def test_read_missing_frame_file(series):
    tmp_path, written = series
    written[2].unlink()
    with pytest.raises(TissueError, match=r"run\.pvd: DataSet 1 \(time 2\.5\) names .*"
                                          r"run_0001\.vtu, which does not exist"):
        read_vtk_series(tmp_path / "run.pvd")


# ----------------------------------------------------------------------------------------------
# napari
# ----------------------------------------------------------------------------------------------
def test_napari_layers_read_back(tmp_path):
    paths = write_napari_layers(tmp_path / "run", TIMES, POSITIONS, CELLS,
                                cell_data={"area": AREA})
    assert paths == [tmp_path / "run_shapes.csv", tmp_path / "run_tracks.csv"]
    with open(paths[0], newline="") as stream:
        header = next(csv.reader(stream))
    assert header == ["index", "shape-type", "vertex-index", "axis-0", "axis-1", "axis-2",
                      "cell_id", "frame", "time", "area"]
    shapes, tracks = read_napari_layers(tmp_path / "run")
    data, meta, kind = shapes
    assert kind == "shapes" and meta["shape_type"] == "polygon" and meta["name"] == "run cells"
    expected = [(f, c, cyc) for f in range(2) for c, cyc in expected_cells(f).items()]
    assert len(data) == len(expected)
    for s, (f, c, cyc) in enumerate(expected):
        # axis-0 = frame, axis-1 = y (row), axis-2 = x (column)
        np.testing.assert_array_equal(data[s][:, 0], f)
        np.testing.assert_array_equal(data[s][:, 1:], POSITIONS[f, cyc][:, ::-1])
        assert meta["properties"]["cell_id"][s] == c
        assert meta["properties"]["frame"][s] == f
        assert meta["properties"]["time"][s] == TIMES[f]
        assert meta["properties"]["area"][s] == AREA[f, c]
    array, tmeta, kind = tracks
    assert kind == "tracks" and array.shape[1] == 4
    rows = [(v, f) for v in range(8) for f in range(2)
            if any(v in cyc for cyc in expected_cells(f).values())]
    np.testing.assert_array_equal(array[:, :2], rows)
    for (v, f), row, time in zip(rows, array, tmeta["properties"]["time"]):
        np.testing.assert_array_equal(row[2:], POSITIONS[f, v][::-1])
        assert time == TIMES[f]


def test_napari_shapes_csv_matches_napari_reader_rules(tmp_path):
    """What napari's CSV reader requires: shape indices 0..S-1 in contiguous rows, the type in
    column 1, the coordinates in the axis-* columns."""
    write_napari_layers(tmp_path / "run", TIMES, POSITIONS, CELLS)
    with open(tmp_path / "run_shapes.csv", newline="") as stream:
        rows = list(csv.reader(stream))
    header, body = rows[0], rows[1:]
    index = np.array([int(r[0]) for r in body])
    starts = np.flatnonzero(np.diff(index, prepend=-1))
    assert list(index[starts]) == list(range(index.max() + 1))
    assert {r[1] for r in body} == {"polygon"}
    assert [h for h in header if h.startswith("axis-")] == ["axis-0", "axis-1", "axis-2"]


def test_napari_missing_file(tmp_path):
    with pytest.raises(TissueError, match=r"nope_shapes\.csv: no such file"):
        read_napari_layers(tmp_path / "nope")


def test_napari_missing_folder(tmp_path):
    with pytest.raises(OutputError, match="does not exist"):
        write_napari_layers(Path(tmp_path / "no" / "run"), TIMES, POSITIONS, CELLS)


# ----------------------------------------------------------------------------------------------
# units (fifth round: the exports said nothing of their units but the pvd's time comment)
# ----------------------------------------------------------------------------------------------
def _array_units(vtu: Path) -> dict:
    """Each DataArray's UNITS_LABEL information key (VTK's XML information format)."""
    out = {}
    for da in ET.parse(vtu).getroot().iter("DataArray"):
        keys = [k for k in da.findall("InformationKey") if k.get("name") == "UNITS_LABEL"
                and k.get("location") == "vtkDataArray"]
        out[da.get("Name")] = keys[0].text if keys else None
    return out


def test_vtk_arrays_carry_their_units_and_read_back_unchanged(tmp_path):
    plain = write_vtk_series(tmp_path / "a.pvd", TIMES, POSITIONS, CELLS,
                             cell_data={"area": AREA, "activity": ACTIVITY})
    with_units = write_vtk_series(tmp_path / "b.pvd", TIMES, POSITIONS, CELLS,
                                  cell_data={"area": AREA, "activity": ACTIVITY},
                                  time_units="h", length_units="um",
                                  units={"area": "um^2", "activity": "1"})
    for f in (1, 2):
        units = _array_units(with_units[f])
        assert units["Points"] == "um" and units["TimeValue"] == "h"
        assert units["area"] == "um^2" and units["activity"] == "1"
        assert units["cell_id"] == "1" and units["vertex_id"] == "1"
        assert units["connectivity"] is None                 # (not a field: no unit)
        assert set(_array_units(plain[f]).values()) == {None}
    # the key sits after the data, which every reader reads as before
    (ta, a), (tb, b) = read_vtk_series(tmp_path / "a.pvd")[1], read_vtk_series(
        tmp_path / "b.pvd")[1]
    assert ta == tb
    np.testing.assert_array_equal(a.points, b.points)
    for name in ("area", "activity", "cell_id"):
        for x, y in zip(a.cell_data[name], b.cell_data[name]):
            np.testing.assert_array_equal(x, y)
    comments = (tmp_path / "b.pvd").read_text()
    assert "<!-- units: time h; coordinates um; area um^2, activity 1 -->" in comments


def test_napari_units_file(tmp_path):
    assert len(write_napari_layers(tmp_path / "p", TIMES, POSITIONS, CELLS,
                                   cell_data={"area": AREA})) == 2     # no unit: no third file
    paths = write_napari_layers(tmp_path / "run", TIMES, POSITIONS, CELLS,
                                cell_data={"area": AREA, "activity": ACTIVITY},
                                time_units="h", length_units="um",
                                units={"area": "um^2", "activity": "1"})
    assert paths[2] == tmp_path / "run_units.csv"
    with open(paths[2], newline="") as stream:
        rows = list(csv.reader(stream))
    assert rows[0] == ["file", "column", "units"]
    got = {(f, c): u for f, c, u in rows[1:]}
    assert got == {("run_shapes.csv", "axis-1"): "um", ("run_shapes.csv", "axis-2"): "um",
                   ("run_shapes.csv", "time"): "h", ("run_tracks.csv", "y"): "um",
                   ("run_tracks.csv", "x"): "um", ("run_tracks.csv", "time"): "h",
                   ("run_shapes.csv", "area"): "um^2", ("run_shapes.csv", "activity"): "1"}
    # every column named exists in its file
    for (name, column) in got:
        with open(tmp_path / name, newline="") as stream:
            assert column in next(csv.reader(stream))
    read_napari_layers(tmp_path / "run")                 # the layers still read
