"""What a user types does not end badly (issue 23, the first items): default run outputs that do
not replace each other, VERTEXPULSE_DEBUG read as a switch, a failed netCDF write named and
harmless, duplicate fit parameters and empty output names refused, a relative tolerance of 1
or more refused, fit's --out not created before its data are read, frames without measurements
left out of E1/E2 and counted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from vertexpulse.cli import default_run_name, main
from vertexpulse.errors import SceneWarning
from vertexpulse.io import write_dataset
from vertexpulse.tracking.format import write_tracks

from test_tracking import PARAMS, planar_tracks


def test_runs_with_overrides_get_their_own_default_file():
    plain = default_run_name(None, {})
    a = default_run_name(None, {"solver.method": "euler"})
    b = default_run_name(None, {"solver.method": "euler"})
    c = default_run_name(None, {"solver.method": "cvode-bdf"})
    assert plain == "vertexpulse_default.nc"
    assert a == b and a != c and plain not in (a, c)
    assert a.startswith("vertexpulse_default_set-") and a.endswith(".nc")
    assert default_run_name("scenes/x.toml", {}) == "x.nc"
    # the order the keys were given in does not matter
    assert default_run_name(None, {"a.b": 1, "c.d": 2}) == default_run_name(None, {"c.d": 2,
                                                                                 "a.b": 1})


@pytest.mark.parametrize("value, traceback", [("false", False), ("OFF", False), ("0", False),
                                              ("no", False), ("1", True), ("yes", True)])
def test_debug_variable_is_a_switch(monkeypatch, capsys, tmp_path, value, traceback):
    monkeypatch.setenv("VERTEXPULSE_DEBUG", value)
    assert main(["run", str(tmp_path / "missing.toml")]) == 2
    err = capsys.readouterr().err
    assert ("Traceback" in err) is traceback


def test_a_failed_netcdf_write_is_named_and_keeps_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "out.nc"
    write_dataset(xr.Dataset({"a": ("x", [1.0, 2.0])}), path)
    before = path.read_bytes()

    def full_disk(self, *a, **k):
        raise RuntimeError("NetCDF: HDF error")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", full_disk)
    with pytest.raises(OSError, match=r"out\.nc: the netCDF library could not write it "
                                      r"\(NetCDF: HDF error\); nothing was replaced"):
        write_dataset(xr.Dataset({"a": ("x", [3.0])}), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.nc"]


@pytest.fixture
def tracks_file(tmp_path):
    return write_tracks(planar_tracks(n_frames=3), tmp_path / "tracks.nc")


def test_duplicate_fit_parameters_are_refused_before_any_work(tracks_file, tmp_path, capsys):
    out = tmp_path / "fit_out"
    assert main(["fit", "--data", str(tracks_file), "--global", "K_P,K_P", "--out",
                 str(out)]) == 2
    assert "K_P given twice" in capsys.readouterr().err
    assert not out.exists()


def test_fit_does_not_create_its_folder_for_bad_data(tmp_path, capsys):
    bad = tmp_path / "bad.nc"
    bad.write_text("not netCDF")
    out = tmp_path / "fit_out"
    assert main(["fit", "--data", str(bad), "--global", "K_P", "--out", str(out)]) == 2
    assert "bad.nc" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("argv", [["run", "-o", ""], ["replay", "--data", "X", "-o", ""],
                                  ["fit", "--data", "X", "--global", "K_P", "--out", ""]])
def test_an_empty_output_name_is_refused(argv, capsys, tracks_file):
    argv = [str(tracks_file) if a == "X" else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "an empty name" in err and err.count("\n") == 1


def test_a_relative_tolerance_of_one_or_more_is_refused(tracks_file, tmp_path, capsys):
    assert main(["replay", "--data", str(tracks_file), "--rtol", "10", "-o",
                 str(tmp_path / "r.nc")]) == 2
    assert "--rtol" in capsys.readouterr().err
    assert not (tmp_path / "r.nc").exists()


def test_frames_without_measurements_are_left_out_and_counted(tmp_path, capsys):
    from dataclasses import replace

    tr = planar_tracks(n_frames=4)
    areas = tr.areas.copy()
    areas[2, tr.inner_cells[0]] = np.nan
    path = write_tracks(replace(tr, areas=areas), tmp_path / "gap.nc")
    out = tmp_path / "r.nc"
    assert main(["replay", "--data", str(path), "-o", str(out), "--param", "l0=1"]) == 0
    err = capsys.readouterr().err
    assert "1 frame(s) left out of E1/E2" in err
    with xr.open_dataset(out) as ds:
        assert ds.attrs["E_frames_skipped"] == 1 and np.isfinite(ds.attrs["E1"])
        assert ds.attrs["E_frames"] == "1..2"


def test_an_empty_pulse_table_replays_without_pulses(tracks_file, tmp_path, capsys):
    """What 'tracks pulses' writes when it finds no pulse (comment lines only) is read as an
    empty table: the README's sequence import -> pulses -> replay goes through."""
    table = tmp_path / "pulses.txt"
    table.write_text("# cell t0 duration on C1 fraction\n")
    out = tmp_path / "r.nc"
    assert main(["replay", "--data", str(tracks_file), "--pulses", str(table), "-o", str(out),
                 "--param", "l0=1"]) == 0
    assert "holds no pulse: replaying without pulses" in capsys.readouterr().err
    with xr.open_dataset(out) as ds:
        assert "pulse_cell" not in ds.variables


def test_compare_without_pulses_is_refused_before_any_work(tracks_file, tmp_path, capsys):
    """It printed 'perimeter activity better in 0 of 0 cells' and wrote an empty fit."""
    table = tmp_path / "pulses.txt"
    table.write_text("# no pulse\n")
    out = tmp_path / "fit_out"
    assert main(["fit", "--data", str(tracks_file), "--pulses", str(table), "--compare",
                 "--out", str(out)]) == 2
    assert "has no pulse switched on" in capsys.readouterr().err
    assert not out.exists()


def test_tracks_pulses_windows(tmp_path, capsys):
    """The detector's windows are flags; on tracks timed in frames the hour defaults are
    refused with what to give."""
    from dataclasses import replace

    tr = planar_tracks(n_frames=12, dt=0.5)
    in_frames = write_tracks(replace(tr, times=np.arange(12.0), time_units="frame"),
                             tmp_path / "frames.nc")
    assert main(["tracks", "pulses", str(in_frames), "-o", str(tmp_path / "p.txt")]) == 2
    assert "give --smooth, --trend and --min-duration" in capsys.readouterr().err
    with pytest.warns(SceneWarning, match="start before the first frame"):
        assert main(["tracks", "pulses", str(in_frames), "-o", str(tmp_path / "p.txt"),
                     "--smooth", "1", "--trend", "8", "--min-duration", "2"]) == 0
    assert (tmp_path / "p.txt").read_text().startswith("# pulses proposed")
    hours = write_tracks(tr, tmp_path / "hours.nc")
    assert main(["tracks", "pulses", str(hours), "-o", str(tmp_path / "q.txt"), "--smooth",
                 "0"]) == 2
    assert "--smooth must be > 0" in capsys.readouterr().err


def test_replay_of_data_in_pixels_and_frames_warns_about_the_parameters(tmp_path, capsys):
    from dataclasses import replace

    tr = planar_tracks(n_frames=3)
    path = write_tracks(replace(tr, time_units="frame", length_units="px"), tmp_path / "px.nc")
    assert main(["replay", "--data", str(path), "-o", str(tmp_path / "r.nc")]) == 0
    assert "set them in the data's units with --param" in capsys.readouterr().err
    assert main(["replay", "--data", str(path), "-o", str(tmp_path / "r2.nc"), "--param",
                 "l0=1"]) == 0
    assert "--param" not in capsys.readouterr().err
