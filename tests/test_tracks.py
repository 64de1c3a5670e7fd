"""Tracked tissues: the killifish loader, the netCDF tracked-tissue format, goodness of fit."""

import numpy as np
import pytest
import xarray as xr

from vertexpulse.errors import TissueError
from vertexpulse.physics import VertexEnergy
from vertexpulse.space import sphere_geometry
from vertexpulse.tissue import spherical_cap_tissue
from vertexpulse.paper import (
    KILLIFISH_A_BAR,
    KILLIFISH_BORDER_CELLS,
    KILLIFISH_P_BAR,
    KILLIFISH_RADIUS,
    TrackedTissue,
    border_cells_from_edges,
    fan_areas_perimeters,
    goodness_of_fit,
    load_killifish,
    read_tracks,
    validate_tracks,
    write_tracks,
)

#: the data folder comes from the killifish_data fixture (tests/conftest.py), which skips
needs_data = pytest.mark.data

R = 100.0


# ------------------------------------------------------------------------------------------------
# a small synthetic tracked tissue: a hexagon of 6 triangles plus a ring, on a sphere
# ------------------------------------------------------------------------------------------------
def _on_sphere(xy, radius=R):
    xy = np.asarray(xy, float)
    z = np.sqrt(radius**2 - (xy**2).sum(axis=1))
    return np.column_stack([xy, z])


def synthetic(n_frames=3):
    """Centre vertex 0, ring vertices 1..6 (angle increasing = CCW seen from +z, outside)."""
    ang = np.arange(6) * np.pi / 3
    xy = np.vstack([[0, 0], 20 * np.column_stack([np.cos(ang), np.sin(ang)])])
    cells = [np.array([0, 1 + k, 1 + (k + 1) % 6]) for k in range(6)]
    pos0 = _on_sphere(xy)
    frames = [pos0]
    for f in range(1, n_frames):
        frames.append(_on_sphere(xy * (1 + 0.1 * f)))
    positions = np.stack(frames)
    times = 0.2 * np.arange(n_frames)
    prescribed = np.arange(1, 7)
    return times, positions, cells, prescribed


def synthetic_tracked(**kw):
    times, positions, cells, prescribed = synthetic()
    areas, perims = fan_areas_perimeters(positions, cells)
    return validate_tracks(times, positions, cells, prescribed, border_cells=[0, 1], areas=areas,
                           perimeters=perims, **kw)


def assert_same(a: TrackedTissue, b: TrackedTissue):
    np.testing.assert_array_equal(a.times, b.times)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert len(a.cells) == len(b.cells)
    for x, y in zip(a.cells, b.cells):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.prescribed, b.prescribed)
    np.testing.assert_array_equal(a.border_cells, b.border_cells)
    np.testing.assert_array_equal(a.inner_cells, b.inner_cells)
    assert a.radius == b.radius
    np.testing.assert_array_equal(a.areas, b.areas)
    np.testing.assert_array_equal(a.perimeters, b.perimeters)
    assert a.source == b.source


def test_synthetic_round_trip(tmp_path):
    tr = synthetic_tracked()
    path = write_tracks(tr, tmp_path / "tracks.nc")
    back = read_tracks(path)
    assert_same(tr, back)
    ds = xr.open_dataset(path, mask_and_scale=False)
    with ds:
        for name in ("time", "position", "measured_area", "measured_perimeter"):
            assert "units" in ds[name].attrs and "long_name" in ds[name].attrs, name
        for name in ("cell_vertices", "prescribed", "border", "mesh"):      # ids and flags
            assert "units" not in ds[name].attrs and "long_name" in ds[name].attrs, name
        assert ds["measured_area"].attrs["units"] == "um^2"
        assert ds["time"].attrs["units"] == "h" and ds["position"].attrs["units"] == "um"
        assert ds["cell_vertices"].attrs["cf_role"] == "face_node_connectivity"
        assert ds.attrs["Conventions"] == "CF-1.10 UGRID-1.0"
        assert ds.attrs["radius"] == pytest.approx(R)
    assert [p.name for p in tmp_path.iterdir()] == ["tracks.nc"]


def test_padded_cells_round_trip(tmp_path):
    times, positions, cells, prescribed = synthetic()
    # merge two triangles into a quadrilateral: cells of different sizes, padded with -1
    cells = [np.array([0, 1, 2, 3])] + cells[2:]
    tr = validate_tracks(times, positions, cells, prescribed)
    back = read_tracks(write_tracks(tr, tmp_path / "t.nc"))
    assert_same(tr, back)
    assert [len(c) for c in back.cells] == [4, 3, 3, 3, 3]


def test_interpolation_exact_at_frames_and_linear_between():
    tr = synthetic_tracked()
    for f, t in enumerate(tr.times):
        np.testing.assert_array_equal(tr.positions_at(t), tr.positions[f])
    for w in (0.25, 0.5, 0.9):
        t = (1 - w) * tr.times[1] + w * tr.times[2]
        np.testing.assert_allclose(tr.positions_at(t),
                                   (1 - w) * tr.positions[1] + w * tr.positions[2],
                                   rtol=1e-13, atol=1e-12)
    with pytest.raises(ValueError, match="outside"):
        tr.positions_at(tr.times[-1] + 0.1)


def test_synthetic_geometry():
    tr = synthetic_tracked()
    assert tr.radius == pytest.approx(R)
    areas, perims = tr.frame_areas()
    fan, _ = tr.frame_areas(definition="fan")
    # a triangle lies in its plane: projection on the centroid direction shrinks it slightly
    assert np.all(areas > 0) and np.all(areas <= fan * (1 + 1e-12))
    # equilateral-ish triangles: perimeter = 3 chords of the ring spacing at frame 0
    p0 = tr.positions[0]
    side = np.linalg.norm(p0[1] - p0[0]) * 2 + np.linalg.norm(p0[2] - p0[1])
    np.testing.assert_allclose(perims[0, 0], side, rtol=1e-13)
    np.testing.assert_array_equal(tr.inner_cells, [2, 3, 4, 5])


def test_fan_areas_perimeters_are_the_sphere_geometry():
    """The tracks' areas and perimeters are the sphere space's (the model's own measure), and
    both definitions match a cell-by-cell computation of the fan triangles."""
    cap = spherical_cap_tissue(40, radius=50.0, cap_angle=0.8, seed=1)
    topo = cap.topology
    off = topo.cell_offsets
    cells = [topo.corner_vertex[a:b] for a, b in zip(off[:-1], off[1:])]
    rng = np.random.default_rng(3)
    positions = np.stack([cap.vertices + s * rng.standard_normal(cap.vertices.shape)
                          for s in (0.0, 0.3, 1.0)])
    areas, perims = fan_areas_perimeters(positions, cells)
    fan, fan_perims = fan_areas_perimeters(positions, cells, definition="fan")
    energy = VertexEnergy(cap, K_A=1.0, K_P=1.0, J=0.0, kernels="numpy")
    compiled = VertexEnergy(cap, K_A=1.0, K_P=1.0, J=0.0, kernels="numba")
    for f, x in enumerate(positions):
        g = sphere_geometry(x[topo.corner_vertex], topo)
        np.testing.assert_array_equal(areas[f], g.area)
        np.testing.assert_array_equal(perims[f], g.perimeter)
        np.testing.assert_array_equal(fan_perims[f], g.perimeter)
        st = energy.evaluate(x, g.area, g.perimeter)
        np.testing.assert_array_equal(st.geometry.area, areas[f])
        np.testing.assert_array_equal(st.geometry.perimeter, perims[f])
        # the compiled kernels (the default) sum in another order: equal to round-off
        st = compiled.evaluate(x, g.area, g.perimeter)
        np.testing.assert_allclose(st.geometry.area, areas[f], rtol=5e-15, atol=0)
        np.testing.assert_allclose(st.geometry.perimeter, perims[f], rtol=5e-15, atol=0)
        for c, cyc in enumerate(cells):
            p = x[cyc]
            n = p.mean(axis=0) / np.linalg.norm(p.mean(axis=0))
            tri = [0.5 * np.cross(p[i] - p[0], p[i + 1] - p[0]) for i in range(1, len(p) - 1)]
            assert areas[f, c] == pytest.approx(sum(np.dot(t, n) for t in tri), rel=1e-13)
            assert fan[f, c] == pytest.approx(sum(np.linalg.norm(t) for t in tri), rel=1e-13)
            chords = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1).sum()
            assert perims[f, c] == pytest.approx(chords, rel=1e-13)
    assert np.all(areas <= fan * (1 + 1e-13))
    single = fan_areas_perimeters(positions[1], cells)
    np.testing.assert_array_equal(single[0], areas[1])
    with pytest.raises(ValueError, match="definition"):
        fan_areas_perimeters(positions, cells, definition="flat")


def _err(match, *args, **kw):
    return pytest.raises(TissueError, match=match)


def test_bad_vertex_off_sphere():
    times, pos, cells, pre = synthetic()
    pos[0, 3] *= 1.05
    with pytest.raises(TissueError, match=r"vertex 3 is not on the sphere"):
        validate_tracks(times, pos, cells, pre)


def test_bad_nan():
    times, pos, cells, pre = synthetic()
    pos[2, 4, 1] = np.nan
    with pytest.raises(TissueError, match=r"vertex 4 has a non-finite coordinate at frame 2"):
        validate_tracks(times, pos, cells, pre)


def test_bad_unknown_vertex():
    times, pos, cells, pre = synthetic()
    cells[3] = np.array([0, 4, 9])
    with pytest.raises(TissueError, match=r"cell 3 refers to unknown vertex 9"):
        validate_tracks(times, pos, cells, pre)


def test_bad_clockwise_cell():
    times, pos, cells, pre = synthetic()
    cells[2] = cells[2][::-1]
    with pytest.raises(TissueError, match=r"cell 2 is not counter-clockwise"):
        validate_tracks(times, pos, cells, pre)


def test_bad_missing_frame_shape():
    times, pos, cells, pre = synthetic()
    with pytest.raises(TissueError, match=r"position must have shape \(time=3"):
        validate_tracks(times, pos[:2], cells, pre)
    with pytest.raises(TissueError, match="frame 2 .* follows"):
        validate_tracks(np.array([0.0, 0.2, 0.2]), pos, cells, pre)


def test_read_tracks_validates(tmp_path):
    """The netCDF reader goes through the same validation and names the file."""
    tr = synthetic_tracked()
    path = write_tracks(tr, tmp_path / "t.nc")
    ds = xr.open_dataset(path, mask_and_scale=False).load()
    ds.close()
    pos = ds["position"].values.copy()
    pos[0, 5] *= 1.1
    ds["position"].values = pos
    bad = tmp_path / "bad.nc"
    ds.to_netcdf(bad)
    with pytest.raises(TissueError, match=r"bad\.nc: cell \d+: vertex 5 is not on the sphere"):
        read_tracks(bad)
    with pytest.raises(TissueError, match="missing file"):
        read_tracks(tmp_path / "nope.nc")


def test_write_invalid_leaves_no_file(tmp_path):
    tr = synthetic_tracked()
    tr.cells[1] = tr.cells[1][::-1]
    with pytest.raises(TissueError, match="cell 1 is not counter-clockwise"):
        write_tracks(tr, tmp_path / "t.nc")
    assert list(tmp_path.iterdir()) == []


def test_border_from_edges_synthetic():
    _, _, cells, _ = synthetic()
    border, verts = border_cells_from_edges(cells)
    np.testing.assert_array_equal(border, np.arange(6))  # every triangle has a ring edge
    np.testing.assert_array_equal(verts, np.arange(1, 7))


def test_goodness_of_fit_synthetic_hand_computation():
    tr = synthetic_tracked()
    sim_a = tr.areas.copy()
    sim_p = tr.perimeters.copy()
    sim_a[1, 3] += 5.0
    sim_p[2, 4] -= 2.0
    e1, e2 = goodness_of_fit(sim_a, sim_p, tr, frames=range(1, 4))
    a_bar, p_bar = tr.areas[0].mean(), tr.perimeters[0].mean()
    assert e1 == pytest.approx(25.0 / (3 * 4 * a_bar**2), rel=1e-12)
    assert e2 == pytest.approx(4.0 / (3 * 4 * p_bar**2), rel=1e-12)


# ------------------------------------------------------------------------------------------------
# killifish text-file errors, on a tiny fake data directory written into tmp_path
# ------------------------------------------------------------------------------------------------
def _write_fake_dir(tmp_path, *, drop_row=None, dup_row=False, bad_cell_vertex=False,
                    off_sphere=False, nan=False):
    times, pos, cells, _ = synthetic()
    lines = []
    for f in range(len(times)):
        for v in range(pos.shape[1]):
            x, y, z = (float(q) for q in pos[f, v])
            if off_sphere and f == 0 and v == 2:
                x, y, z = 1.2 * x, 1.2 * y, 1.2 * z
            if nan and f == 1 and v == 3:
                x = float("nan")
            lines.append(f"{v + 1} {f + 1} {x!r} {y!r} {-z!r}")
    if dup_row:
        lines.append(lines[5])
    if drop_row is not None:
        del lines[drop_row]
    (tmp_path / "pos_time_sindrift_esfera.txt").write_text("\n".join(lines) + "\n")
    rows = []
    for c, cyc in enumerate(cells):
        stored = np.roll(cyc[::-1], 1)  # clockwise as stored, same first vertex
        for v in stored:
            rows.append(f"{c + 1} {v + 1 if not (bad_cell_vertex and c == 4) else 99}")
    (tmp_path / "celdas_mauricio").write_text("\n".join(rows) + "\n")
    return tmp_path


@pytest.mark.parametrize("kw, match", [
    ({"drop_row": 10}, r"pos_time_sindrift_esfera\.txt: vertex 4 has no row for frame 2"),
    ({"dup_row": True}, r"pos_time_sindrift_esfera\.txt line 22: duplicate row for vertex 6 "
                        r"frame 1"),
    ({"bad_cell_vertex": True}, r"celdas_mauricio line 13: cell 5 refers to unknown vertex id 99"),
    ({"off_sphere": True}, r"pos_time_sindrift_esfera\.txt line 3: vertex 3 .* not on the sphere "
                           r"at frame 1"),
    ({"nan": True}, r"pos_time_sindrift_esfera\.txt line 11: vertex 4 frame 2 has a non-finite"),
])
def test_killifish_bad_files(tmp_path, kw, match):
    root = _write_fake_dir(tmp_path, **kw)
    with pytest.raises(TissueError, match=match):
        load_killifish(root)


def test_killifish_missing_file(tmp_path):
    with pytest.raises(TissueError, match="missing"):
        load_killifish(tmp_path / "absent")
    (tmp_path / "celdas_mauricio").write_text("1 1\n")
    with pytest.raises(TissueError, match=r"pos_time_sindrift_esfera\.txt: missing file"):
        load_killifish(tmp_path)


def test_killifish_ids_not_contiguous(tmp_path):
    root = _write_fake_dir(tmp_path)
    p = root / "pos_time_sindrift_esfera.txt"
    lines = [ln for ln in p.read_text().splitlines() if not ln.startswith("3 ")]
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(TissueError, match=r"vertex ids are not 1\.\.7: vertex 3 is missing"):
        load_killifish(root)


# ------------------------------------------------------------------------------------------------
# the real data
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def killifish(killifish_data):
    return load_killifish(killifish_data)


@needs_data
def test_killifish_shapes(killifish, killifish_data):
    tr = killifish
    assert tr.positions.shape == (145, 134, 3)
    assert tr.n_cells == 68
    np.testing.assert_allclose(np.diff(tr.times), 0.2, rtol=0, atol=1e-12)
    assert tr.times[0] == 0.0
    assert tr.radius == pytest.approx(KILLIFISH_RADIUS, rel=1e-8)
    # z is un-negated: the stored file has -z
    first = np.loadtxt(killifish_data / "pos0", max_rows=1)
    np.testing.assert_array_equal(tr.positions[0, 0], [first[2], first[3], -first[4]])
    assert len(tr.pulses["perimeter"]) == 15 and tr.pulses["perimeter"]["on"].all()
    assert len(tr.pulses["area"]) == 15 and not tr.pulses["area"]["on"].any()
    assert tr.pulses["perimeter"][0]["cell"] == 37
    assert tr.pulses["perimeter"][0]["amplitude"] == pytest.approx(0.75)


@needs_data
def test_killifish_border_cells(killifish):
    tr = killifish
    assert tuple(tr.border_cells.tolist()) == KILLIFISH_BORDER_CELLS
    assert len(tr.inner_cells) == 39
    np.testing.assert_array_equal(
        tr.prescribed, np.unique(np.concatenate([tr.cells[c] for c in tr.border_cells])))
    derived, _ = border_cells_from_edges(tr.cells)
    # the mesh border gives 26 of the README's 29; 60, 62 and 63 have no border edge
    assert set(KILLIFISH_BORDER_CELLS) - set(derived.tolist()) == {60, 62, 63}
    assert set(derived.tolist()) <= set(KILLIFISH_BORDER_CELLS)


@needs_data
def test_killifish_ccw(killifish):
    areas, _ = killifish.frame_areas()
    assert np.all(areas[0] > 0)
    # first vertex kept: cell 0 starts at the stored first vertex (id 8, 1-based)
    assert killifish.cells[0][0] == 7


@needs_data
def test_killifish_frame1_areas_perimeters(killifish, killifish_data):
    tr = killifish
    fan, perims = tr.frame_areas(definition="fan")
    ap = np.loadtxt(killifish_data / "APinicial_m_3.txt")
    # the files print 6 decimals: relative agreement 2.1e-10 (areas), 2.1e-9 (perimeters)
    np.testing.assert_allclose(fan[0], ap[:, 1], rtol=1e-9)
    np.testing.assert_allclose(perims[0], ap[:, 2], rtol=1e-8)
    np.testing.assert_allclose(tr.areas[0], ap[:, 1], rtol=1e-12)


@needs_data
def test_killifish_later_frames_projected(killifish):
    """Frames 2..56 of the files are the projected fan areas (inner cells)."""
    tr = killifish
    proj, perims = tr.frame_areas(definition="projected")
    i = tr.inner_cells
    np.testing.assert_allclose(proj[1:56][:, i], tr.areas[1:56][:, i], rtol=1e-8)
    np.testing.assert_allclose(perims[:56][:, i], tr.perimeters[:56][:, i], rtol=1e-8)


@needs_data
def test_killifish_goodness_of_fit(killifish):
    tr = killifish
    assert tr.areas[0].mean() == pytest.approx(KILLIFISH_A_BAR, rel=1e-8)
    assert tr.perimeters[0].mean() == pytest.approx(KILLIFISH_P_BAR, rel=1e-4)
    assert goodness_of_fit(tr.areas, tr.perimeters, tr) == (0.0, 0.0)
    sim_a, sim_p = tr.areas.copy(), tr.perimeters.copy()
    rng = np.random.default_rng(1)
    da = rng.normal(0, 50, sim_a.shape)
    dp = rng.normal(0, 5, sim_p.shape)
    sim_a += da
    sim_p += dp
    e1, e2 = goodness_of_fit(sim_a, sim_p, tr)
    inner = [c for c in range(68) if c not in KILLIFISH_BORDER_CELLS]
    h1 = sum(da[f - 1, c] ** 2 for f in range(1, 56) for c in inner) / (
        55 * 39 * np.mean(tr.areas[0]) ** 2)
    h2 = sum(dp[f - 1, c] ** 2 for f in range(1, 56) for c in inner) / (
        55 * 39 * np.mean(tr.perimeters[0]) ** 2)
    assert e1 == pytest.approx(h1, rel=1e-10)
    assert e2 == pytest.approx(h2, rel=1e-10)
    # border cells do not count
    sim_a[:, 0] += 1e6
    assert goodness_of_fit(sim_a, sim_p, tr)[0] == pytest.approx(e1, rel=1e-12)


@needs_data
def test_killifish_netcdf_round_trip(killifish, tmp_path):
    back = read_tracks(write_tracks(killifish, tmp_path / "killifish.nc"))
    assert_same(killifish, back)


def test_text_table_with_bad_bytes_is_a_tissue_error(tmp_path):
    """A pulse table (any whitespace table of the tracks format) with bytes that are not UTF-8
    is one TissueError naming the file, the byte and its offset (not a UnicodeDecodeError)."""
    from vertexpulse.paper import read_pulse_table

    path = tmp_path / "pulsoPer.txt"
    path.write_bytes(b"1 2.0 3.0 0.5 0.5\n\xff 1\n")
    with pytest.raises(TissueError, match=r"pulsoPer\.txt: not utf-8 text: byte 0xff at offset 18"):
        read_pulse_table(path, 10)
