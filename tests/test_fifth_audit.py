"""The fifth audit's findings (a fresh set of malformed inputs), each at the command line: what the
user typed or gave, and the one line or warning it now gets."""

from __future__ import annotations

import netCDF4
import numpy as np
import pytest
import xarray as xr

from vertexpulse.cli import main
from vertexpulse.errors import SceneWarning
from vertexpulse.tracking.format import write_tracks
from vertexpulse.tracking.replay import synthetic_tracks


@pytest.fixture(scope="module")
def plane_tracks(tmp_path_factory):
    """A planar synthetic tracked tissue (30 cells, 0 .. 1 h) as a netCDF file."""
    folder = tmp_path_factory.mktemp("tracks")
    tracked = synthetic_tracks(n_cells=30, t_final=1.0, n_pulses=0, seed=3, space="plane")
    return write_tracks(tracked, folder / "tracks.nc")


def _mutated(plane_tracks, tmp_path, fn, engine="xarray"):
    out = tmp_path / "tracks.nc"
    if engine == "xarray":
        with xr.open_dataset(plane_tracks, decode_cf=False) as ds:
            ds = fn(ds.load())
        ds.to_netcdf(out)
    else:
        out.write_bytes(plane_tracks.read_bytes())
        with netCDF4.Dataset(out, "a") as nc:
            fn(nc)
    return out


def _replay(data, tmp_path, capsys, *extra):
    out = tmp_path / "rep.nc"
    code = main(["replay", "--data", str(data), "--param", "l0=10", "-o", str(out), *extra])
    cap = capsys.readouterr()
    return code, cap.err, cap.out, out


def test_times_as_strings_and_a_string_start_index_are_named(plane_tracks, tmp_path, capsys):
    """Both were internal errors (ValueError from a float or int conversion)."""
    strings = _mutated(plane_tracks, tmp_path, lambda ds: ds.assign_coords(
        time=[f"t{i}" for i in range(ds.sizes["time"])]))
    code, err, _, out = _replay(strings, tmp_path, capsys)
    assert code == 2 and not out.exists()
    assert "tracks.nc: 'time' must hold numbers, got <U" in err and "internal" not in err
    start = _mutated(plane_tracks, tmp_path,
                     lambda nc: nc["cell_vertices"].setncattr("start_index", "one"), "nc")
    code, err, _, out = _replay(start, tmp_path, capsys)
    assert code == 2 and not out.exists()
    assert "attribute start_index of 'cell_vertices' must be an integer, got 'one'" in err


def test_a_cf_calendar_time_is_read_as_durations_in_its_unit(plane_tracks, tmp_path, capsys):
    """``hours since 2020-01-01`` was decoded to dates (the replay ran to t = 1.6e18 and failed);
    now the numbers are hours, as the file's time_units say, and a unit that is not the file's
    is refused."""
    base_code, _, base_out, _ = _replay(plane_tracks, tmp_path, capsys)
    since = _mutated(plane_tracks, tmp_path, lambda ds: ds.assign(time=ds.time.assign_attrs(
        units="hours since 2020-01-01")))
    code, _, stdout, out = _replay(since, tmp_path, capsys)
    assert base_code == 0 and code == 0 and stdout.split("\n")[0] == base_out.split("\n")[0]
    days = _mutated(plane_tracks, tmp_path, lambda ds: ds.assign(time=ds.time.assign_attrs(
        units="days since 2020-01-01")))
    out.unlink()
    code, err, _, out = _replay(days, tmp_path, capsys)
    assert code == 2 and not out.exists()
    assert "'time' has units 'days since 2020-01-01' but the file's time_units attribute is 'h'" \
        in err


def test_no_measured_perimeter_warns_before_the_replay(plane_tracks, tmp_path, capsys):
    """Every perimeter NaN: the replay runs (its positions are still a result) but says before
    any work that E1 and E2 cannot be scored, and the score line says no frame was scored."""
    def blank(ds):
        ds["measured_perimeter"][:] = np.nan
        return ds
    data = _mutated(plane_tracks, tmp_path, blank)
    with pytest.warns(SceneWarning, match=r"^measured_perimeter is missing \(NaN\) in every "
                      r"frame to t_final for inner cell \d+ and \d+ more: E1 and E2 will be NaN$"):
        code, err, stdout, out = _replay(data, tmp_path, capsys)
    assert code == 0 and out.exists()
    assert "E1 = nan  E2 = nan  (no frame scored)" in stdout


def test_overlapping_cells_in_planar_tracks_are_refused(plane_tracks, tmp_path, capsys):
    """A vertex of frame 0 moved across its neighbour: the tissue-file rule (simple cells, no
    overlap) now holds for planar tracks too, naming the frame and the cell."""
    with xr.open_dataset(plane_tracks) as ds:
        free = int(np.flatnonzero(ds["prescribed"].values == 0)[0])
        pos = ds["position"].values
    centre = pos[0].mean(axis=0)
    far = 2.5 * (pos[0, free] - centre) + centre

    def fold(ds):
        ds["position"][0, free] = far[: ds.sizes["spatial"]]
        return ds
    data = _mutated(plane_tracks, tmp_path, fold)
    code, err, _, out = _replay(data, tmp_path, capsys)
    assert code == 2 and not out.exists()
    assert "tracks.nc: at frame 0: " in err and ("self-intersecting" in err or "overlap" in err
                                                 or "counter-clockwise" in err)
