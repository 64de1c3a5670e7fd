"""Bounded resources, Voronoi tissues of any size, the embedded default tissue and self-describing
run datasets (issue 15, items 2, 5 and 6; Euler's step at breakpoints, item 4)."""

from __future__ import annotations

import re

import numpy as np
import pytest
import xarray as xr

from vertexpulse.app import build, load_scene, resolve, run_scene, set_keys
from vertexpulse.app.scene import check_output_size, output_size_gib
from vertexpulse.cli import main
from vertexpulse.errors import SceneError
from vertexpulse.io import read_dataset
from vertexpulse.plot.figures import color_label, run_title
from vertexpulse.tissue import (EMBEDDED_CENTRES, builders, disk_diameter, hard_disk_centres,
                                lattice_shape, min_pair_distance, regular_box, voronoi_box,
                                voronoi_tissue)
from vertexpulse.space import cell_areas

HEX_AREA = 1.5 * np.sqrt(3.0)
GIB = 2.0 ** 30


def default():
    return load_scene(None)


# -- bounded resources ----------------------------------------------------------------------------
def test_default_scene_estimate_is_the_formula():
    """T (32 V + 56 C) + 4096 C bytes with T = t_final / output_dt + 2 = 102."""
    gib = output_size_gib(default(), 988, 494)
    assert gib == pytest.approx((102 * (32 * 988 + 56 * 494) + 4096 * 494) / GIB, rel=1e-12)
    assert gib < 0.01


@pytest.mark.parametrize("values, needle", [
    ({"protocol.output_dt": 1e-12}, "1e+13 output times of 988 vertices and 494 cells"),
    ({"protocol.t_final": 1e15}, "1e+16 output times"),
    ({"tissue.kind": "hexagonal", "tissue.cols": 100000, "tissue.rows": 100000},
     "20000000000 vertices and 10000000000 cells"),
    ({"tissue.cells": 10 ** 9}, "2000000000 vertices"),
])
def test_oversized_runs_are_refused_before_anything_is_built(values, needle):
    with pytest.raises(SceneError, match="GiB") as info:
        set_keys(default(), values)
    msg = str(info.value)
    assert needle in msg and "output.max_gib = 4" in msg and "\n" not in msg


def test_the_limit_is_a_scene_key():
    values = {"protocol.output_dt": 2e-4}
    scene = set_keys(default(), values)                         # 2.76 GiB, under 4
    assert output_size_gib(scene, 988, 494) == pytest.approx(
        (50_002 * (32 * 988 + 56 * 494) + 4096 * 494) / GIB, rel=1e-12)
    with pytest.raises(SceneError, match=r"about 2.76 GiB .* output.max_gib = 1; raise"):
        set_keys(default(), {**values, "output.max_gib": 1.0})
    with pytest.raises(SceneError, match="raise output.max_gib"):
        check_output_size(set_keys(scene, {"output.max_gib": 2.7}), 988, 494)


def test_a_tissue_file_is_counted_when_read(tmp_path):
    from vertexpulse.io import write_tissue_json

    path = tmp_path / "t.json"
    write_tissue_json(builders.regular_tissue(6, 8, seed=1), path)
    scene = resolve({"tissue": {"kind": "file", "file": str(path)},
                     "output": {"max_gib": 1e-5}})
    with pytest.raises(SceneError, match="96 vertices and 48 cells"):
        build(scene)


@pytest.mark.parametrize("setting", ["protocol.output_dt=1e-12", "protocol.t_final=1e15"])
def test_cli_refuses_an_oversized_run_with_exit_2(tmp_path, capsys, setting):
    out = tmp_path / "x.nc"
    assert main(["run", "-o", str(out), "--set", setting]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "GiB" in err[0] and "output.max_gib" in err[0]
    assert not out.exists()


def test_cli_refuses_lattice_keys_for_a_voronoi_tissue(tmp_path, capsys):
    assert main(["run", "-o", str(tmp_path / "x.nc"), "--set", "tissue.cols=100000",
                 "--set", "tissue.rows=100000"]) == 2
    assert "tissue.cols applies to kind = 'hexagonal'" in capsys.readouterr().err


# -- Voronoi tissues of any size ----------------------------------------------------------------
def test_voronoi_box_keeps_the_paper_boxes_and_the_mean_cell_area():
    assert voronoi_box(48) == regular_box(6, 8)
    assert voronoi_box(494) == regular_box(19, 26)
    assert voronoi_box(100) == regular_box(10, 10)             # aspect 1.155
    lx, ly = voronoi_box(101)                                   # prime: the square
    assert lx == ly and lx * ly == pytest.approx(101 * HEX_AREA, rel=1e-14)
    for n in (7, 48, 100, 101, 494, 1000):
        lx, ly = voronoi_box(n)
        assert lx * ly / n == pytest.approx(HEX_AREA, rel=1e-14)
        assert disk_diameter(n, (lx, ly)) == pytest.approx(1.5325342066318892, rel=1e-12)


def test_lattice_shape_and_hexagonal_scenes_of_any_size():
    assert [lattice_shape(n) for n in (48, 494, 100, 12, 24)] == [
        (6, 8), (19, 26), (10, 10), (3, 4), (4, 6)]
    assert lattice_shape(101) is None and lattice_shape(1000) is None   # 25 x 40: aspect 0.72
    tissue = build(set_keys(default(), {"tissue.kind": "hexagonal", "tissue.cells": 100})).tissue
    assert tissue.n_cells == 100
    np.testing.assert_allclose(tissue.box, regular_box(10, 10), rtol=0, atol=0)
    with pytest.raises(SceneError, match="tissue.cells = 101: no hexagonal lattice"):
        build(set_keys(default(), {"tissue.kind": "hexagonal", "tissue.cells": 101}))


def test_scene_with_100_voronoi_cells_runs():
    scene = set_keys(default(), {"tissue.cells": 100, "protocol.t_final": 1.0,
                                 "protocol.t_relax": 0.5})
    traj, ds, built = run_scene(scene)
    assert traj.success and built.tissue.n_cells == 100 and built.tissue.n_vertices == 200
    areas = cell_areas(built.tissue.corner_positions(), built.tissue.topology)
    assert areas.sum() == pytest.approx(100 * HEX_AREA, rel=1e-9)


def test_scene_box_key():
    scene = set_keys(default(), {"tissue.cells": 50, "tissue.box": [12, 10]})
    assert scene["tissue"]["box"] == [12.0, 10.0]
    tissue = build(scene).tissue
    np.testing.assert_array_equal(tissue.box, [12.0, 10.0])
    for box, needle in (([12], "two positive lengths"), ([12, -1], "two positive lengths"),
                        (["a", 2], "two positive lengths")):
        with pytest.raises(SceneError, match=needle):
            set_keys(default(), {"tissue.box": box})
    with pytest.raises(SceneError, match="tissue.box applies to kind = 'voronoi'"):
        set_keys(default(), {"tissue.kind": "hexagon", "tissue.box": [3, 3]})


@pytest.mark.parametrize("values, needle", [
    ({"tissue.cells": 2}, "shorter than two disk diameters"),
    ({"tissue.cells": 48, "tissue.box": [3, 100]}, "shorter than two disk diameters"),
])
def test_too_small_voronoi_tissues_are_clean_scene_errors(values, needle):
    with pytest.raises(SceneError, match=needle):
        build(set_keys(default(), values))


# -- the embedded default tissue ----------------------------------------------------------------
def test_default_tissue_comes_from_the_package(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("the embedded centres should be used")

    monkeypatch.setattr(builders, "hard_disk_centres", forbidden)
    tissue = build(default()).tissue
    assert (tissue.n_cells, tissue.n_vertices) == (494, 988)
    np.testing.assert_array_equal(tissue.topology.vertex_valence, 3)
    with pytest.raises(AssertionError):
        voronoi_tissue(494, seed=2)             # anything else is computed


def test_embedded_centres_are_an_equilibrated_hard_disk_fluid():
    """Quick invariants: no two disks closer than sigma (minimum image), inside the box."""
    for n, box, phi, seed, sweeps in EMBEDDED_CENTRES:
        key = builders.embedded_centres_key(n, box, phi, seed, sweeps)
        c = builders._embedded_centres(key)
        assert c.shape == (n, 2) and np.all((c >= 0) & (c < np.asarray(box)))
        assert min_pair_distance(c, box) >= disk_diameter(n, box, phi)


#: How close a fresh run of the hard-disk sampler comes to the shipped centres. Bit for bit on
#: the CPU that made them; numpy's SIMD code paths differ between CPUs in the last bits (an AMD
#: EPYC without AVX-512: 2.8e-13 at 48 cells, 1.4e-9 at 494, on boxes of 12 and 39), which the
#: 1000 sweeps carry along. A change of the sampler, its seed or its sweeps moves a centre by
#: the order of a disk diameter (~1.6). The shipped centres are what every machine uses.
CENTRES_ATOL = 1e-7


def test_embedded_48_cell_centres_regenerate():
    key = (48, regular_box(6, 8), 0.71, 1, 1000)
    fresh = hard_disk_centres(48, key[1], phi=0.71, rng=np.random.default_rng(1), sweeps=1000)
    np.testing.assert_allclose(fresh, builders._embedded_centres(key), rtol=0,
                               atol=CENTRES_ATOL)


@pytest.mark.slow
def test_embedded_494_cell_centres_regenerate():
    """About 4 s: the default scene's centres are those hard_disk_centres computes."""
    key = (494, regular_box(19, 26), 0.71, 1, 1000)
    fresh = hard_disk_centres(494, key[1], phi=0.71, rng=np.random.default_rng(1), sweeps=1000)
    np.testing.assert_allclose(fresh, builders._embedded_centres(key), rtol=0,
                               atol=CENTRES_ATOL)


def test_a_generator_seed_is_never_embedded():
    assert builders.embedded_centres_key(48, regular_box(6, 8), 0.71, 1, 1000) is not None
    assert builders.embedded_centres_key(48, regular_box(6, 8), 0.71,
                                         np.random.default_rng(1), 1000) is None
    assert builders.embedded_centres_key(48, regular_box(6, 8), 0.71, 1, 999) is None


# -- self-describing outputs ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    scene = set_keys(default(), {"tissue.cells": 48, "protocol.t_final": 2.0,
                                 "protocol.t_relax": 1.0, "protocol.output_dt": 0.5})
    traj, ds, built = run_scene(scene)
    path = tmp_path_factory.mktemp("run") / "run.nc"
    ds.to_netcdf(path)
    return path, ds, built


def test_cell_vertices_are_int32_padded_with_the_fill_value(small_run):
    """int32 with ``_FillValue = -1`` (README, "Output"): read undecoded (``read_dataset``,
    ``mask_and_scale=False``) the padding is -1; a plain ``xr.open_dataset`` masks it to NaN, as
    CF decoding does for every integer variable with a ``_FillValue``."""
    path, _, built = small_run
    topo = built.tissue.topology
    cv = read_dataset(path)["cell_vertices"]
    assert cv.dtype == np.int32 and cv.attrs["_FillValue"] == -1
    kmax = cv.shape[1]
    assert int((cv.values == -1).sum()) == int(np.sum(kmax - topo.cell_sizes))
    for c in (0, 17, 47):
        k = int(topo.cell_sizes[c])
        np.testing.assert_array_equal(cv.values[c, :k], topo.cells()[c])
    with xr.open_dataset(path) as ds:
        assert int(ds["cell_vertices"].isnull().sum()) == int(np.sum(kmax - topo.cell_sizes))


def test_units_are_stated(small_run):
    path, _, _ = small_run
    with xr.open_dataset(path) as ds:
        assert "side of the regular hexagon" in ds.attrs["length_unit"]
        assert "3 sqrt(3)/2 a^2" in ds.attrs["length_unit"]
        assert ds.attrs["time_unit"].startswith("tau = 1/(mu k a^2)")
        assert ds["time"].attrs["units"] == "tau"
        assert ds["cell_area"].attrs["units"] == "a_hex^2"
        assert ds["position"].attrs["units"] == "a_hex"
        assert ds.attrs["units_system"].startswith("vertex-model units")
        for sym in ("a_hex:", "tau:", "E_hex:"):
            assert sym in ds.attrs["units_definitions"]


def test_plot_title_and_colour_bar_name_the_scene_and_baseline(small_run):
    _, ds, built = small_run
    title = run_title(ds)
    target = built.scene["activity"]["cells"][0]
    assert title == (f"vertexpulse run: voronoi tissue of 48 cells (seed 1); alpha_P = 0.5 on "
                     f"cell {target} from t = 1 (success)")
    assert color_label(ds, "area_change").endswith("t$_0$ = 0 (first output)")
    assert color_label(ds, "Q").endswith("t = t$_{relax}$ = 1")


# -- Euler steps to every breakpoint ---------------------------------------------------------------
@pytest.mark.filterwarnings("ignore:Euler dt = 5 exceeds the stability limit")
def test_euler_with_dt_longer_than_a_segment_steps_to_its_end():
    """Each segment gets ceil(length / dt) equal steps: with dt = 5 the segments [0, 1] and
    [1, 2] get one step each, ending exactly at the breakpoints."""
    scene = resolve({"tissue": {"kind": "hexagon"}, "protocol": {"t_relax": 1.0, "t_final": 2.0,
                                                                  "output_dt": 0.5},
                     "activity": {"alpha_P": 0.1},
                     "solver": {"method": "euler", "dt": 5.0}})
    traj, ds, _ = run_scene(scene)
    np.testing.assert_array_equal(ds["segment_start"].values, [0.0, 1.0])
    np.testing.assert_array_equal(ds["segment_end"].values, [1.0, 2.0])
    np.testing.assert_array_equal(ds["segment_steps"].values, [1, 1])


# -- planar failures name the cell and the vertex ---------------------------------------------
def test_solver_failure_names_the_cell_and_the_vertex():
    scene = set_keys(default(), {"tissue.cells": 48, "solver.max_steps": 3})
    traj, ds, built = run_scene(scene)
    assert not traj.success
    msg = traj.message
    assert msg.startswith("too much work: 3 steps reached at t = ")
    m = re.search(r"; cell (\d+) is the most compressed \(area/A0 = ([\d.]+)\), "
                  r"vertex (\d+) the fastest \(\|dr/dt\| = ([\d.e+-]+)\) at t = ", msg)
    assert m, msg
    t = traj.times[-1]
    model = built.model
    y = traj.states[-1]
    g = model.geometry(model.positions(t, y))
    A0, _ = model.references(y, model.segment(0.0, 5.0, y, 0.0)[0])
    assert int(m.group(1)) == int(np.argmin(g.area / A0))
    assert float(m.group(2)) == pytest.approx(float(np.min(g.area / A0)), abs=1e-3)


def test_non_finite_state_names_the_vertex():
    built = build(set_keys(default(), {"tissue.cells": 48}))
    y = built.model.initial_state()
    y[2 * 7 + 1] = np.nan
    assert built.model.check_state(0.0, y, 1e-9) == (
        "coordinate y of vertex 7 (state entry 15) became NaN or infinite at t = 0")
