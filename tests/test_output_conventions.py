"""Every output kind holds the conventions of the README's "Output" section.

Each kind is made small (a few seconds) through the command line or the public writers, then
reopened with xarray (decoded and undecoded), cf-xarray and netCDF4 directly. Each test names the
README sentence it checks (``README_SAYS``), and the sentence must be in the README as written,
so a change of either shows here.
"""

from __future__ import annotations

import re
from pathlib import Path

import cf_xarray  # noqa: F401  (registers the .cf accessor)
import netCDF4
import numpy as np
import pytest
import xarray as xr

from vertexpulse.app import expand_grid
from vertexpulse.app.scene import resolve
from vertexpulse.app.sweep import combine, run_point, scene_task
from vertexpulse.cli import main
from vertexpulse.io import read_dataset, read_tissue_netcdf, tissue_from_dataset, write_dataset
from vertexpulse.io import write_tissue_netcdf
from vertexpulse.model import VertexModel
from vertexpulse.paper import build_replay, replay, synthetic_tracks, write_tracks
from vertexpulse.physics import Protocol, Pulse, VertexEnergy
from vertexpulse.solve import SolverOptions, integrate
from vertexpulse.tissue import regular_tissue
from vertexpulse.tracking.fit import fit_dataset
from vertexpulse.tracking.format import read_tracks

from test_own_movie import drawn_movie

README = (Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8")

#: The README's sentences these tests check (whitespace-normalised; each must be in the README).
README_SAYS = {
    "units": "every physical variable has `units`; `units = \"1\"` only on true ratios",
    "no_units": "Flags, ids, indices and counts have no `units`; flags have `flag_values` and "
                "`flag_meanings`.",
    "model_units": "its attributes `units_system` and `units_definitions` define them.",
    "data_units": "A replay and a tracked-tissue file are in the data's units: `um` and `h`",
    "coords": "Coordinates have no `_FillValue`.",
    "index": "is int32 with `_FillValue = -1`, and the padding is -1; UGRID connectivities have "
             "`start_index = 0`.",
    "open": "a plain `xr.open_dataset` masks -1 to NaN in float64",
    "dims": "No dimension is named for its size",
    "counts": "`n_t1` is the number of `t1` rows and `n_flip_flops` the number of rows flagged "
              "`t1_flip_flop`.",
    "flagged": "flagged in `measured_area_flag`",
    "old": "Files written before these conventions",
}

#: Connectivity and index variables (README, "Output").
INDEX = ("cell_vertices", "frame_cell_vertices", "topology_cell_vertices", "t1_vertices",
         "t1_cells", "time_topology", "pulse_cell", "data_t1_frame", "data_t1_lost",
         "data_t1_gained", "data_t1_vertices_lost", "data_t1_vertices_gained")
#: True ratios, the only variables with units "1".
DIMENSIONLESS = ("cell_anisotropy", "constraint_drift", "pulse_fraction", "cell_cost",
                 "cell_aic", "cell_bic", "R", "Q", "activity.alpha_A", "activity.alpha_P")
#: Unit symbols udunits knows that the outputs use.
UDUNITS = {"um", "h", "1"}
SIZE_NAMES = {"one", "two", "three", "four", "five", "six", "pair"} - {"pair"}

SCENE = """
[tissue]
kind = "hexagonal"
cells = 48
seed = 2
[protocol]
t_relax = 0.2
t_final = 0.4
output_dt = 0.2
[activity]
cells = [5]
alpha_P = 0.5
"""


def _sentence(key: str) -> str:
    said = " ".join(README_SAYS[key].split())
    assert said in " ".join(README.split()), f"README no longer says: {said}"
    return said


# ------------------------------------------------------------------------------------------------
# every output kind, made once
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """kind -> path of a small file of that kind."""
    d = tmp_path_factory.mktemp("outputs")
    out = {}
    scene = d / "scene.toml"
    scene.write_text(SCENE)
    assert main(["run", str(scene), "-o", str(d / "run.nc")]) == 0
    out["run"] = d / "run.nc"
    # a run with T1s: 16-cell periodic tissue whose junction of cells 5, 6 swaps near t = 0.4
    t = regular_tissue(4, 4, noise=0.0)
    model = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.0),
                        Protocol(t_final=1.0, t_relax=0.0, target_cells=(5, 6), alpha_P=0.9))
    traj = integrate(model, SolverOptions(method="cvode-bdf", rtol=1e-7, atol=1e-7,
                                          linear_solver="sparse"), np.linspace(0, 1, 6))
    assert traj.t1_events
    out["run_t1"] = write_dataset(traj.to_xarray(), d / "run_t1.nc")
    # a sweep's combined dataset (points run here, one after the other, no dask)
    base = resolve({"tissue": {"kind": "hexagonal", "cells": 48},
                    "protocol": {"t_relax": 0.2, "t_final": 0.4, "output_dt": 0.2},
                    "activity": {"cells": [3], "alpha_P": 0.5}})
    points = expand_grid({"mechanics.K_P": [1.0, 0.5]}, {})
    (d / "sweep").mkdir()
    for p in points:
        run_point(lambda q: scene_task(q, base), p, d / "sweep")
    out["sweep"] = write_dataset(combine(points, d / "sweep"), d / "sweep.nc")
    # a tracked-tissue file on the sphere (um, h) and a replay of it with T1s
    tracks = synthetic_tracks(t_final=2.0, n_cells=40)
    out["tracks"] = write_tracks(tracks, d / "tracks.nc")
    from vertexpulse.solve import T1Options
    rep = build_replay(tracks, t_final=1.4, pulses=(Pulse(4, "P", 0.1, 1.8, 1.0, 0.9),
                                                    Pulse(15, "P", 0.1, 1.8, 1.0, 0.9)))
    rtraj, rds = replay(rep, t1=T1Options(threshold=0.05, new_length=0.1))
    assert rtraj.success and rds.sizes["t1"] > 0
    out["replay_t1"] = write_dataset(rds, d / "replay_t1.nc")
    # `tracks import` without calibration (px, frame), then `replay --data` on it
    _, _, frames = drawn_movie()
    npys = []
    for k, f in enumerate(frames):
        np.save(d / f"f{k}.npy", f)
        npys.append(str(d / f"f{k}.npy"))
    assert main(["tracks", "import", *npys, "-o", str(d / "movie.nc")]) == 0   # warns: px
    out["tracks_import"] = d / "movie.nc"
    assert main(["replay", "--data", str(d / "movie.nc"), "-o", str(d / "movie_replay.nc"),
                 "--param", "l0=15"]) == 0
    out["replay_cli"] = d / "movie_replay.nc"
    # `killifish replay` (the same command on a tracked-tissue file, with a pulse table)
    table = d / "pulses.txt"
    np.savetxt(table, np.array([list(r) for r in tracks.pulses["perimeter"].tolist()], float),
               fmt="%g")
    assert main(["killifish", "replay", "--data", str(out["tracks"]), "--pulses", str(table),
                 "--t-final", "0.6", "-o", str(d / "kf_replay.nc")]) == 0
    out["killifish_replay"] = d / "kf_replay.nc"
    # a fit's dataset (cell fits of the stored form, no optimisation needed for the format)
    rows = [{"cell": 3, "perimeter": {"cost": 0.1, "aic": -5.0, "bic": -4.0,
                                      "names": ["amplitude[0]"], "x": [0.4]},
             "medial": {"cost": 0.2, "aic": -3.0, "bic": -2.0, "names": ["amplitude[0]"],
                        "x": [0.3]}, "best": "perimeter"}]
    out["fit"] = write_dataset(fit_dataset(None, rows), d / "fit.nc")
    # tissue netCDF
    write_tissue_netcdf(regular_tissue(6, 8, noise=0.1, seed=1), d / "tissue.nc")
    out["tissue"] = d / "tissue.nc"
    return out


KINDS = ("run", "run_t1", "sweep", "tracks", "replay_t1", "tracks_import", "replay_cli",
         "killifish_replay", "fit", "tissue")


def _variables(path):
    """(name, attrs, dtype, dims, is_coordinate) of every variable, read by netCDF4."""
    with netCDF4.Dataset(path) as nc, xr.open_dataset(path, mask_and_scale=False) as ds:
        coords = set(ds.coords)
        return [(n, {a: v.getncattr(a) for a in v.ncattrs()}, v.dtype, v.dimensions,
                 n in coords) for n, v in nc.variables.items()], dict(nc.__dict__)


def _parse_units(units: str, known: set) -> None:
    """A units string is a product (space) or quotient (/) of known symbols with integer powers
    (``a_hex^2``, ``1/h``, ``um/h``)."""
    for tok in re.split(r"[ /]+", units.strip()):
        m = re.fullmatch(r"([A-Za-z_]+|1)(\^-?\d+)?", tok)
        assert m, f"cannot parse units {units!r}"
        assert m.group(1) in known, f"units {units!r}: {m.group(1)!r} is not defined"


# ------------------------------------------------------------------------------------------------
# the conventions, one test per README sentence
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", KINDS)
def test_every_physical_variable_has_units_and_1_only_on_ratios(outputs, kind):
    _sentence("units")
    _sentence("no_units")
    variables, gattrs = _variables(outputs[kind])
    defined = {line.split(":")[0] for line in gattrs.get("units_definitions", "").splitlines()}
    known = UDUNITS | defined
    for name, attrs, dtype, dims, _ in variables:
        assert "long_name" in attrs or name == "mesh", f"{kind}: {name} has no long_name"
        is_flag = "flag_values" in attrs
        kind_ = "U" if dtype is str else np.dtype(dtype).kind
        is_id = name in INDEX or kind_ in "iuSUO" \
            or name in ("mesh", "cell_shifts", "topology_cell_shifts")
        if is_flag:
            assert "flag_meanings" in attrs, f"{kind}: {name}"
        if is_flag or is_id:
            assert "units" not in attrs, f"{kind}: {name} is a flag, id or count: no units"
            continue
        if "units_metadata" in attrs:          # the fit's mixed parameters: param_units
            continue
        assert "units" in attrs, f"{kind}: {name} has no units"
        u = attrs["units"]
        if u == "1":
            assert name in DIMENSIONLESS, f"{kind}: {name} has units '1' but is not a ratio"
        _parse_units(u, known)


@pytest.mark.parametrize("kind", ("run", "run_t1", "sweep", "tissue"))
def test_nondimensional_outputs_name_their_scales(outputs, kind):
    _sentence("model_units")
    with xr.open_dataset(outputs[kind]) as ds:
        assert ds.attrs["units_system"].startswith("vertex-model units")
        defs = ds.attrs["units_definitions"]
        for sym in ("a_hex: length", "tau: time", "E_hex: energy"):
            assert sym in defs
        assert ds["node_x"].attrs["units"] == "a_hex"
        if kind == "sweep":
            assert ds["mechanics.K_P"].attrs["units"] == "E_hex/a_hex^2"
        if kind != "tissue":
            assert ds["time"].attrs["units"] == "tau"
            assert ds["cell_area"].attrs["units"] == "a_hex^2"
            assert ds["energy"].attrs["units"] == "E_hex"


@pytest.mark.parametrize("kind,lu,tu", [("tracks", "um", "h"), ("replay_t1", "um", "h"),
                                        ("killifish_replay", "um", "h"),
                                        ("tracks_import", "px", "frame"),
                                        ("replay_cli", "px", "frame")])
def test_replays_and_tracks_are_in_the_datas_units(outputs, kind, lu, tu):
    _sentence("data_units")
    with xr.open_dataset(outputs[kind]) as ds:
        assert ds["time"].attrs["units"] == tu and ds["position"].attrs["units"] == lu
        assert ds["measured_area"].attrs["units"] == f"{lu}^2"
        if "node_x" in ds:
            assert ds["node_x"].attrs["units"] == lu        # was "1" though it held um
            assert ds["area"].attrs["units"] == f"{lu}^2"
        if lu == "um":
            assert ds.attrs["units_system"] == "udunits"
        else:
            assert "px: length" in ds.attrs["units_definitions"]
            assert "frame: time" in ds.attrs["units_definitions"]
        # cf-xarray finds the time axis
        assert ds.cf.axes["T"] == ["time"]
        if tu == "h":
            assert ds.cf["time"].name == "time"


@pytest.mark.parametrize("kind", KINDS)
def test_coordinates_have_no_fill_value(outputs, kind):
    _sentence("coords")
    variables, _ = _variables(outputs[kind])
    for name, attrs, _, _, is_coord in variables:
        if is_coord:
            assert "_FillValue" not in attrs, f"{kind}: coordinate {name}"
    with xr.open_dataset(outputs[kind]) as ds:
        for c in ds.coords:
            assert "_FillValue" not in ds[c].encoding, f"{kind}: {c}"


@pytest.mark.parametrize("kind", KINDS)
def test_connectivity_is_int32_with_fill_value_minus_one(outputs, kind):
    _sentence("index")
    _sentence("open")
    variables, _ = _variables(outputs[kind])
    seen = 0
    for name, attrs, dtype, _, _ in variables:
        if name not in INDEX:
            continue
        seen += 1
        assert dtype == np.int32, f"{kind}: {name} is {dtype}"
        assert attrs["_FillValue"] == -1, f"{kind}: {name}"
        if name in ("cell_vertices", "frame_cell_vertices"):
            assert attrs["start_index"] == 0
    undecoded = read_dataset(outputs[kind])
    with xr.open_dataset(outputs[kind]) as decoded:
        for name in INDEX:
            if name in undecoded and undecoded[name].size:
                v = undecoded[name].values
                assert v.dtype == np.int32 and v.min() >= -1
                pad = v == -1
                assert decoded[name].dtype == np.float64
                np.testing.assert_array_equal(np.isnan(decoded[name].values), pad)
    if kind != "fit":
        assert seen, f"{kind} has no connectivity"
    if kind in ("run", "run_t1", "tissue", "tracks", "replay_t1"):
        with xr.open_dataset(outputs[kind]) as ds:
            assert ds.cf.cf_roles["mesh_topology"] == ["mesh"]


@pytest.mark.parametrize("kind", KINDS)
def test_no_dimension_is_named_for_its_size(outputs, kind):
    _sentence("dims")
    with netCDF4.Dataset(outputs[kind]) as nc:
        assert not set(nc.dimensions) & SIZE_NAMES, f"{kind}: {set(nc.dimensions)}"
        if "t1_vertices" in nc.variables:
            assert nc["t1_vertices"].dimensions[-2:] == ("t1", "t1_vertex")
            assert nc["t1_cells"].dimensions[-2:] == ("t1", "t1_cell_role")


@pytest.mark.parametrize("kind", ("run", "run_t1", "replay_t1", "replay_cli",
                                  "killifish_replay"))
def test_counts_match_their_rows(outputs, kind):
    _sentence("counts")
    ds = read_dataset(outputs[kind])
    assert ds.attrs["n_t1"] == ds.sizes["t1"]
    assert ds.attrs["n_flip_flops"] == int(ds["t1_flip_flop"].sum())
    if kind in ("run_t1", "replay_t1"):
        assert ds.sizes["t1"] > 0 and ds.sizes["topology"] == ds.sizes["t1"] + 1


def test_not_positive_measured_areas_are_flagged(outputs, killifish_data, tmp_path):
    """The killifish data: 158 (frame, cell) areas of border cells 58, 60-63 are negative."""
    _sentence("flagged")
    from vertexpulse.paper import load_killifish

    tracked = load_killifish(killifish_data)
    path = write_tracks(tracked, tmp_path / "killifish.nc")
    with xr.open_dataset(path) as ds:
        flag = ds["measured_area_flag"]
        assert ds["measured_area"].attrs["ancillary_variables"] == "measured_area_flag"
        assert flag.attrs["flag_meanings"] == "positive not_positive"
        bad = ds["measured_area"].values <= 0
        assert bad.sum() > 0
        np.testing.assert_array_equal(flag.values.astype(bool), bad)
        assert ds.attrs["n_measured_area_not_positive"] == int(bad.sum())
        cells = np.flatnonzero(bad.any(axis=0))
        assert set(cells) <= set(np.flatnonzero(ds["border"].values))
    np.testing.assert_array_equal(read_tracks(path).areas, tracked.areas)   # kept as given
    # synthetic tracks have none, and say so
    with xr.open_dataset(outputs["tracks"]) as ds:
        assert int(ds["measured_area_flag"].sum()) == 0


def test_files_written_before_still_read(outputs, tmp_path):
    """tests/data/golden_run.nc is of the old form (units "1" on every variable, int64 T1
    ids): it reads, its mesh rebuilds, it plots."""
    _sentence("old")
    gold = Path(__file__).resolve().parent / "data" / "golden_run.nc"
    ds = read_dataset(gold)
    assert ds["cell_area"].attrs["units"] == "1" and ds["node_x"].attrs["units"] == "1"
    tissue = tissue_from_dataset(ds)
    assert tissue.n_cells == 48
    assert main(["plot", str(gold), "-o", str(tmp_path / "gold.png")]) == 0
    # and today's files read back through the same readers
    assert read_tissue_netcdf(outputs["tissue"]).n_cells == 48
    assert tissue_from_dataset(read_dataset(outputs["run"])).n_cells == 48
    with xr.open_dataset(outputs["tracks"]) as ds:
        assert read_tracks(outputs["tracks"]).n_cells == ds.sizes["cell"]
    assert main(["export", str(outputs["replay_t1"]), "--to", "vtk",
                 "-o", str(tmp_path / "r.pvd")]) == 0


@pytest.mark.parametrize("kind", ["run_t1", "replay_t1", "tracks", "tracks_import"])
def test_exports_name_the_unit_of_every_field(outputs, kind, tmp_path):
    """Fifth round: the VTK and napari exports said nothing of their units. Every field array of
    a ``.vtu`` (and its coordinates and time) carries VTK's UNITS_LABEL key with the source's
    unit, and the napari export's ``_units.csv`` names the unit of every coordinate, time and
    field column; the units are those of the netCDF source (checked against its variables)."""
    import csv
    import xml.etree.ElementTree as ET

    src = outputs[kind]
    assert main(["export", str(src), "--to", "vtk", "-o", str(tmp_path / "e.pvd")]) == 0
    vtu = sorted((tmp_path / "e_vtu").glob("*.vtu"))[0]
    units = {}
    for da in ET.parse(vtu).getroot().iter("DataArray"):
        key = da.find("InformationKey[@name='UNITS_LABEL']")
        units[da.get("Name")] = None if key is None else key.text
    structural = {"connectivity", "offsets", "types"}
    assert {n for n, u in units.items() if not u} == structural
    with xr.open_dataset(src) as ds:
        length, time = ds["position"].attrs["units"], ds["time"].attrs["units"]
        assert units["Points"] == length and units["TimeValue"] == time
        for name, var in (("area", ("area", "cell_area")), ("A0", ("A0",))):
            have = [v for v in var if v in ds.variables]
            if have and name in units:
                assert units[name] == ds[have[0]].attrs["units"]
    for name in ("perimeter", "measured_perimeter"):
        if name in units:
            assert units[name] == length
    assert units.get("Q") == "1"
    assert main(["export", str(src), "--to", "napari", "-o", str(tmp_path / "n")]) == 0
    with open(tmp_path / "n_units.csv", newline="") as stream:
        rows = {(f, c): u for f, c, u in list(csv.reader(stream))[1:]}
    with open(tmp_path / "n_shapes.csv", newline="") as stream:
        header = next(csv.reader(stream))
    named = {c for f, c in rows if f == "n_shapes.csv"}
    assert set(header) - named == {"index", "shape-type", "vertex-index", "axis-0", "cell_id",
                                   "frame"}
    assert rows[("n_shapes.csv", "axis-1")] == length and rows[("n_tracks.csv", "time")] == time
