"""Tests of vertexpulse.io: JSON and UGRID netCDF round trips, and bad files named in errors."""

from __future__ import annotations

import json
import os
import re

import netCDF4
import numpy as np
import pytest
import xarray as xr

from vertexpulse.tissue import builders
from vertexpulse import io
from vertexpulse.errors import TissueError
from vertexpulse.space import cell_areas, cell_perimeters
from vertexpulse.tissue import Tissue

SQRT3 = np.sqrt(3.0)


# -- tissues --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def periodic():
    return builders.regular_tissue(6, 8, seed=1)


def hexagon_patch() -> Tissue:
    """Seven noisy hexagons (a centre and its ring) on the open plane, border vertices
    prescribed."""
    ang = np.pi / 2 + np.arange(6) * np.pi / 3
    hexa = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    centres = [(0.0, 0.0)] + [(SQRT3 * np.cos(a), SQRT3 * np.sin(a))
                              for a in np.arange(6) * np.pi / 3]
    tissue = builders.from_polygons([np.asarray(c) + hexa for c in centres])
    rng = np.random.default_rng(5)
    verts = tissue.vertices + 0.05 * rng.standard_normal(tissue.vertices.shape)
    border = np.flatnonzero(tissue.topology.vertex_valence < 3)
    return Tissue.from_cells(verts, tissue.topology.cells(), prescribed=border)


@pytest.fixture(scope="module")
def patch():
    return hexagon_patch()


def house() -> Tissue:
    """A square with a triangle on top: cells of different sizes, so the mesh has padding."""
    return Tissue.from_cells([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 1.7]],
                             [[0, 1, 2, 3], [3, 2, 4]])


def shape_numbers(tissue):
    """Areas, perimeters and shape indices Q = P / sqrt(A), each of shape (C,)."""
    p = tissue.corner_positions()
    a = cell_areas(p, tissue.topology)
    per = cell_perimeters(p, tissue.topology)
    return a, per, per / np.sqrt(a)


def assert_same_tissue(t1, t2):
    for x, y in zip(shape_numbers(t1), shape_numbers(t2)):
        np.testing.assert_allclose(y, x, rtol=0, atol=1e-12)
    assert [c.tolist() for c in t1.topology.cells()] == [c.tolist() for c in t2.topology.cells()]
    assert [s.tolist() for s in t1.topology.cell_shifts()] == \
        [s.tolist() for s in t2.topology.cell_shifts()]
    np.testing.assert_array_equal(t2.vertices, t1.vertices)
    np.testing.assert_array_equal(t2.prescribed, t1.prescribed)
    assert t1.space == t2.space


# -- JSON round trip ------------------------------------------------------------------------------
@pytest.mark.parametrize("which", ["periodic", "patch"])
def test_json_round_trip(which, request, tmp_path):
    tissue = request.getfixturevalue(which)
    path = tmp_path / "tissue.json"
    io.write_tissue_json(tissue, path)
    back = io.read_tissue_json(path)
    assert_same_tissue(tissue, back)
    assert os.listdir(tmp_path) == ["tissue.json"]            # no temporary file left


def test_json_round_trip_values(periodic, patch, tmp_path):
    io.write_tissue_json(periodic, tmp_path / "p.json")
    data = json.loads((tmp_path / "p.json").read_text())
    assert data["box"] == [6 * SQRT3, 12.0]
    assert len(data["cells"]) == 48 and len(data["vertices"]) == 96
    assert "prescribed" not in data
    assert sum(abs(s) for cell in data["cell_shifts"] for sh in cell for s in sh) > 0
    io.write_tissue_json(patch, tmp_path / "h.json")
    data = json.loads((tmp_path / "h.json").read_text())
    assert data["box"] is None and "cell_shifts" not in data
    assert len(data["cells"]) == 7 and len(data["vertices"]) == 24
    assert data["prescribed"] == patch.prescribed.tolist() and len(data["prescribed"]) == 18


def test_json_segmented_file_by_hand(tmp_path):
    path = tmp_path / "seg.json"
    path.write_text(json.dumps({"box": None,
                                "vertices": [[0, 0], [1, 0], [2, 0], [2, 1], [1, 1], [0, 1]],
                                "cells": [[0, 1, 4, 5], [1, 2, 3, 4]], "prescribed": [0, 5]}))
    t = io.read_tissue_json(path)
    a, per, _ = shape_numbers(t)
    np.testing.assert_array_equal(a, [1.0, 1.0])
    np.testing.assert_array_equal(per, [4.0, 4.0])
    np.testing.assert_array_equal(t.prescribed, [0, 5])


# -- bad JSON files -------------------------------------------------------------------------------
GOOD = {"box": None, "vertices": [[0, 0], [1, 0], [2, 0], [2, 1], [1, 1], [0, 1]],
        "cells": [[0, 1, 4, 5], [1, 2, 3, 4]]}


def expect_json_error(tmp_path, text_or_data, pattern):
    """Write a file, read it, and check the error names the file and matches ``pattern``."""
    path = tmp_path / "my.json"
    text = text_or_data if isinstance(text_or_data, str) else json.dumps(text_or_data)
    path.write_text(text)
    with pytest.raises(TissueError, match=pattern) as info:
        io.read_tissue_json(path)
    assert str(info.value).startswith(f"{path}: ")
    return str(info.value)


def with_(**changes):
    data = json.loads(json.dumps(GOOD))
    for key, value in changes.items():
        if value is ...:
            del data[key]
        else:
            data[key] = value
    return data


def test_json_missing_key(tmp_path):
    expect_json_error(tmp_path, with_(cells=...), r"my\.json: missing key 'cells'$")
    expect_json_error(tmp_path, with_(box=...), r"missing key 'box' \(use null")


def test_json_unknown_key(tmp_path):
    expect_json_error(tmp_path, with_(colour="red"), r"my\.json: unknown key 'colour' \(allowed")


def test_json_not_json(tmp_path):
    expect_json_error(tmp_path, '{"box": null, "vertices": [[0, 0]', r"my\.json: not valid JSON")
    expect_json_error(tmp_path, "[1, 2]", r"top level must be a JSON object, got list")


def test_json_wrong_types(tmp_path):
    v = [list(x) for x in GOOD["vertices"]]
    v[3] = ["2", 1]
    expect_json_error(tmp_path, with_(vertices=v), r"vertex 3 must be \[x, y\] with two numbers")
    v[3] = [2, True]
    expect_json_error(tmp_path, with_(vertices=v), r"vertex 3 must be \[x, y\]")
    v[3] = [2]
    expect_json_error(tmp_path, with_(vertices=v), r"vertex 3 must be \[x, y\]")
    expect_json_error(tmp_path, with_(cells=[[0, 1, 4, 5], [1, 2.0, 3, 4]]),
                      r"cell 1 must be a list of integer vertex ids")
    expect_json_error(tmp_path, with_(cells={"a": 1}), r"'cells' must be a list")
    expect_json_error(tmp_path, with_(box=[1, -2]), r"'box' must be null or \[Lx, Ly\]")
    expect_json_error(tmp_path, with_(box="big"), r"'box' must be null or \[Lx, Ly\]")
    expect_json_error(tmp_path, with_(prescribed=[0, "1"]), r"'prescribed' must be a list")


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e999"])
def test_json_non_finite_coordinate(tmp_path, literal):
    text = json.dumps(GOOD).replace("[2, 1]", f"[2, {literal}]")
    assert literal in text
    expect_json_error(tmp_path, text, r"my\.json: vertex 3 has a NaN or infinite coordinate")


def test_json_index_out_of_range(tmp_path):
    expect_json_error(tmp_path, with_(cells=[[0, 1, 4, 5], [1, 2, 9, 4]]),
                      r"my\.json: cell 1 refers to vertex 9, out of range 0\.\.5")
    expect_json_error(tmp_path, with_(cells=[[0, 1, 4, 5], [1, 2, -3, 4]]),
                      r"cell 1 refers to vertex -3")
    expect_json_error(tmp_path, with_(prescribed=[0, 6]),
                      r"prescribed vertex 6 out of range 0\.\.5")


def test_json_two_vertex_cell(tmp_path):
    expect_json_error(tmp_path, with_(cells=[[0, 1, 4, 5], [2, 3]]),
                      r"my\.json: cell 1 has 2 vertices; a cell needs at least 3")


def test_json_clockwise_cell(tmp_path):
    expect_json_error(tmp_path, with_(cells=[[0, 1, 4, 5], [4, 3, 2, 1]]),
                      r"my\.json: cell 1 is clockwise \(signed area -1\)")


def test_json_bow_tie(tmp_path):
    data = {"box": None, "vertices": [[0, 0], [1, 1], [1, 0], [0, 1]], "cells": [[0, 1, 2, 3]]}
    expect_json_error(tmp_path, data, r"my\.json: cell 0 is self-intersecting: its edge from "
                                      r"vertex 0 to 1 meets its edge from vertex 2 to 3")


def test_json_shifts(tmp_path, periodic):
    data = io.tissue_to_dict(periodic)
    bad = json.loads(json.dumps(data))
    bad["cell_shifts"][3][0] = [0, 0.5]
    expect_json_error(tmp_path, bad, r"cell 3: cell_shifts must be a list of \[sx, sy\] integer")
    bad = json.loads(json.dumps(data))
    bad["cell_shifts"][3] = bad["cell_shifts"][3][:-1]
    expect_json_error(tmp_path, bad, r"cell 3: cell_shifts must have shape \(6, 2\)")
    bad = json.loads(json.dumps(data))
    del bad["cell_shifts"][-1]
    expect_json_error(tmp_path, bad, r"'cell_shifts' has 47 entries but there are 48 cells")
    bad = json.loads(json.dumps(data))
    bad["box"] = None
    expect_json_error(tmp_path, bad, r"cell_shifts are given but there is no periodic box")


def test_json_not_tiling(tmp_path, periodic):
    data = io.tissue_to_dict(periodic)
    n = len(data["vertices"])
    data["vertices"] += [[x + 0.01, y] for x, y in data["vertices"]]
    data["cells"] += [[v + n for v in c] for c in data["cells"]]
    data["cell_shifts"] += data["cell_shifts"]
    expect_json_error(tmp_path, data, r"my\.json: cell areas sum to \S+ but the periodic box has "
                                      r"area \S+: the cells do not tile the box")


def test_json_hole(tmp_path, periodic):
    data = io.tissue_to_dict(periodic)
    del data["cells"][5], data["cell_shifts"][5]
    expect_json_error(tmp_path, data, r"my\.json: edge between vertices \d+ and \d+ borders only "
                                      r"cell \d+")


# -- netCDF round trip and layout -----------------------------------------------------------------
@pytest.mark.parametrize("which", ["periodic", "patch", "house"])
def test_netcdf_round_trip(which, request, tmp_path):
    tissue = house() if which == "house" else request.getfixturevalue(which)
    path = tmp_path / "tissue.nc"
    io.write_tissue_netcdf(tissue, path)
    assert os.listdir(tmp_path) == ["tissue.nc"]
    assert_same_tissue(tissue, io.read_tissue_netcdf(path))
    # xarray's default decoding turns the -1 padding into NaN; the mesh still decodes
    with xr.open_dataset(path, engine="netcdf4") as ds:
        assert_same_tissue(tissue, io.tissue_from_dataset(ds))
    # the in-memory dataset round-trips too
    assert_same_tissue(tissue, io.tissue_from_dataset(io.mesh_dataset(tissue)))


def test_netcdf_layout(periodic, tmp_path):
    path = tmp_path / "p.nc"
    io.write_tissue_netcdf(periodic, path)
    with netCDF4.Dataset(path) as nc:
        mesh = nc["mesh"]
        assert mesh.cf_role == "mesh_topology" and mesh.topology_dimension == 2
        assert mesh.node_coordinates == "node_x node_y"
        assert mesh.face_node_connectivity == "cell_vertices"
        assert mesh.face_dimension == "cell" and mesh.start_index == 0
        assert dict((k, len(v)) for k, v in nc.dimensions.items()) == {
            "vertex": 96, "cell": 48, "max_cell_vertices": 6, "spatial": 2}
        cv = nc["cell_vertices"]
        assert cv.dtype == np.int32 and cv._FillValue == -1
        assert cv.cf_role == "face_node_connectivity" and cv.start_index == 0
        assert nc["cell_shifts"].dtype == np.int32
        assert nc["cell_shifts"].dimensions == ("cell", "max_cell_vertices", "spatial")
        np.testing.assert_array_equal(nc["box_size"][:], [6 * SQRT3, 12.0])
        assert nc["prescribed"].dtype == np.int8
        np.testing.assert_array_equal(nc["prescribed"].flag_values, [0, 1])
        assert nc["prescribed"].flag_meanings == "free prescribed"
        assert list(nc["spatial"][:]) == ["x", "y"]
        for name, var in nc.variables.items():
            assert "long_name" in var.ncattrs() or name == "mesh", name
        # lengths in the model's a_hex (the units system the file declares); ids, flags and
        # shifts without units (tests/test_output_conventions.py checks every output kind)
        for name in ("node_x", "node_y", "box_size"):
            assert nc[name].units == "a_hex", name
        for name in ("cell_vertices", "cell_shifts", "prescribed", "mesh"):
            assert "units" not in nc[name].ncattrs(), name
        assert "a_hex" in nc.units_definitions
        assert "_FillValue" not in nc["node_x"].ncattrs()


def test_netcdf_padding_is_minus_one(tmp_path):
    path = tmp_path / "house.nc"
    io.write_tissue_netcdf(house(), path)
    with netCDF4.Dataset(path) as nc:
        nc.set_auto_mask(False)
        np.testing.assert_array_equal(nc["cell_vertices"][:], [[0, 1, 2, 3], [3, 2, 4, -1]])
        np.testing.assert_array_equal(nc["cell_shifts"][:], np.zeros((2, 4, 2)))
        assert "box_size" not in nc.variables
    with xr.open_dataset(path, engine="netcdf4", mask_and_scale=False) as ds:
        assert ds["cell_vertices"].dtype == np.int32
        assert ds["cell_vertices"].values[1, 3] == -1


# -- bad netCDF files -----------------------------------------------------------------------------
def expect_nc_error(path, pattern):
    with pytest.raises(TissueError, match=pattern) as info:
        io.read_tissue_netcdf(path)
    assert str(info.value).startswith(f"{path}: ")


def raw_write(ds, path):
    ds.to_netcdf(path, engine="netcdf4")


def test_netcdf_not_netcdf(tmp_path):
    path = tmp_path / "my.nc"
    path.write_text("hello")
    expect_nc_error(path, r"my\.nc: not a readable netCDF file")


def test_netcdf_missing_parts(tmp_path):
    ds = io.mesh_dataset(house())
    path = tmp_path / "a.nc"
    raw_write(ds.drop_vars("node_y"), path)
    expect_nc_error(path, r"a\.nc: missing variable 'node_y'")
    path = tmp_path / "b.nc"
    raw_write(ds.drop_vars("mesh"), path)
    expect_nc_error(path, r"b\.nc: no mesh: no variable has cf_role = 'mesh_topology'")


def test_netcdf_clockwise_and_out_of_range(tmp_path):
    bad = Tissue.from_cells([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 1.7]],
                            [[0, 1, 2, 3], [4, 2, 3]], validate=False)
    path = tmp_path / "cw.nc"
    raw_write(io.mesh_dataset(bad), path)
    expect_nc_error(path, r"cw\.nc: cell 1 is clockwise")
    ds = io.mesh_dataset(house())
    ds["cell_vertices"].values[1, 2] = 7
    path = tmp_path / "range.nc"
    raw_write(ds, path)
    expect_nc_error(path, r"range\.nc: cell 1 refers to vertex 7, out of range 0\.\.4")


def test_netcdf_gap_in_padding(tmp_path):
    ds = io.mesh_dataset(house())
    ds["cell_vertices"].values[1] = [3, -1, 2, 4]
    path = tmp_path / "gap.nc"
    raw_write(ds, path)
    expect_nc_error(path, r"gap\.nc: cell 1: 'cell_vertices' has fill values before its last")


def test_netcdf_two_vertex_cell(tmp_path):
    ds = io.mesh_dataset(house())
    ds["cell_vertices"].values[1] = [3, 2, -1, -1]
    path = tmp_path / "two.nc"
    raw_write(ds, path)
    expect_nc_error(path, r"two\.nc: cell 1 has 2 vertices")


def test_netcdf_nan_coordinate(tmp_path):
    ds = io.mesh_dataset(house())
    ds["node_y"].values[4] = np.nan
    path = tmp_path / "nan.nc"
    raw_write(ds, path)
    expect_nc_error(path, r"nan\.nc: vertex 4 has a NaN or infinite coordinate")


def test_netcdf_not_tiling(tmp_path, periodic):
    ds = io.mesh_dataset(periodic)
    path = tmp_path / "hole.nc"
    raw_write(ds.isel(cell=slice(1, None)), path)
    expect_nc_error(path, r"hole\.nc: edge between vertices \d+ and \d+ borders only cell")


# -- hand-made UGRID files ------------------------------------------------------------------------
def write_hand_made_ugrid(path, cells, start_index, fill=-1):
    """The house (a unit square with a triangle on top) as a UGRID file written with netCDF4
    directly (not with the package's writer): ``cells`` as stored, ``start_index`` on the
    connectivity variable, padding ``fill``."""
    x = [0.0, 1.0, 1.0, 0.0, 0.5]
    y = [0.0, 0.0, 1.0, 1.0, 1.7]
    with netCDF4.Dataset(path, "w", format="NETCDF4") as nc:
        nc.createDimension("vertex", 5)
        nc.createDimension("cell", len(cells))
        nc.createDimension("max_cell_vertices", 4)
        mesh = nc.createVariable("mesh", "i4")
        mesh.setncatts({"cf_role": "mesh_topology", "topology_dimension": np.int32(2),
                        "node_coordinates": "node_x node_y",
                        "face_node_connectivity": "cell_vertices",
                        "face_dimension": "cell", "node_dimension": "vertex"})
        for name, values in (("node_x", x), ("node_y", y)):
            nc.createVariable(name, "f8", ("vertex",))[:] = values
        cv = nc.createVariable("cell_vertices", "i4", ("cell", "max_cell_vertices"),
                               fill_value=np.int32(fill))
        cv.setncatts({"cf_role": "face_node_connectivity", "start_index": np.int32(start_index)})
        cv.set_auto_mask(False)
        cv[:] = np.array(cells, dtype=np.int32)


@pytest.mark.parametrize("decoded", [False, True], ids=["integers", "xarray-decoded"])
def test_netcdf_one_based_ugrid_file(tmp_path, decoded):
    """A UGRID file with ``start_index = 1`` (vertex ids 1..5, padding -1) reads as the house
    with 0-based cycles [0, 1, 2, 3] and [3, 2, 4]: areas 1 and 0.35. Read as 0-based it would
    name a vertex 5 that does not exist."""
    path = tmp_path / "one_based.nc"
    write_hand_made_ugrid(path, [[1, 2, 3, 4], [4, 3, 5, -1]], start_index=1)
    if decoded:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            t = io.tissue_from_dataset(ds.load())
    else:
        t = io.read_tissue_netcdf(path)
    assert [c.tolist() for c in t.topology.cells()] == [[0, 1, 2, 3], [3, 2, 4]]
    np.testing.assert_array_equal(t.vertices, house().vertices)
    np.testing.assert_allclose(cell_areas(t.corner_positions(), t.topology), [1.0, 0.35],
                               rtol=1e-14)
    assert t.space == house().space and t.prescribed.size == 0


def test_netcdf_zero_based_hand_made_file_and_a_one_based_one_agree(tmp_path):
    zero, one = tmp_path / "zero.nc", tmp_path / "one.nc"
    write_hand_made_ugrid(zero, [[0, 1, 2, 3], [3, 2, 4, -1]], start_index=0)
    write_hand_made_ugrid(one, [[1, 2, 3, 4], [4, 3, 5, -1]], start_index=1)
    assert_same_tissue(io.read_tissue_netcdf(zero), io.read_tissue_netcdf(one))
    assert_same_tissue(house(), io.read_tissue_netcdf(one))


# -- failed writes leave nothing behind -----------------------------------------------------------
def clockwise_tissue():
    return Tissue.from_cells([[0, 0], [1, 0], [1, 1], [0, 1]], [[3, 2, 1, 0]], validate=False)


@pytest.mark.parametrize("writer", [io.write_tissue_json, io.write_tissue_netcdf])
def test_invalid_tissue_is_not_written(writer, tmp_path):
    with pytest.raises(TissueError, match=r"cell 0 is clockwise"):
        writer(clockwise_tissue(), tmp_path / "out")
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("writer", [io.write_tissue_json, io.write_tissue_netcdf])
def test_invalid_tissue_keeps_existing_file(writer, tmp_path):
    path = tmp_path / "out"
    writer(house(), path)
    before = path.read_bytes()
    with pytest.raises(TissueError):
        writer(clockwise_tissue(), path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == ["out"]


def test_json_write_failing_midway_leaves_nothing(tmp_path, monkeypatch):
    def broken_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        io.write_tissue_json(house(), tmp_path / "t.json")
    assert os.listdir(tmp_path) == []


def test_netcdf_write_failing_midway_leaves_nothing(tmp_path, monkeypatch):
    def broken_to_netcdf(self, path, *args, **kwargs):
        with open(path, "wb") as fh:
            fh.write(b"\x89HDF partial")
        raise OSError("disk full")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", broken_to_netcdf)
    with pytest.raises(OSError, match="disk full"):
        io.write_tissue_netcdf(house(), tmp_path / "t.nc")
    assert os.listdir(tmp_path) == []


def test_json_full_precision(tmp_path):
    v = np.array([[0.1, 0.2], [1 / 3, 1e-17], [np.pi, np.e], [-2.0 / 7, 5.0]])
    t = Tissue.from_cells(v, [[0, 1, 2, 3]], validate=False)
    if cell_areas(t.corner_positions(), t.topology)[0] <= 0:
        t = Tissue.from_cells(v, [[3, 2, 1, 0]])
    path = tmp_path / "p.json"
    io.write_tissue_json(t, path)
    assert re.search(r"0\.3333333333333333", path.read_text())
    np.testing.assert_array_equal(io.read_tissue_json(path).vertices, v)
