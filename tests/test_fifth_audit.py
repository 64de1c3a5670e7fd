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

from test_cli import SMALL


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




def _bad_run(tmp_path, capsys, text, *sets):
    scene = tmp_path / "s.toml"
    scene.write_text(text)
    out = tmp_path / "r.nc"
    code = main(["run", str(scene), "-o", str(out), *[a for k in sets for a in ("--set", k)]])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists(), err
    assert len(err.strip().splitlines()) == 1 and err.startswith("vertexpulse: error: ")
    return err


def test_scene_values_that_mean_nothing_are_refused_before_any_work(tmp_path, capsys):
    """A t_final of 1e-300 (CVODE's 'invalid input' at t = 0), an absolute tolerance of 1e300
    (the tissue broke, 'inverted'), a pulse whose |C1| dT is 5e307 (P0 overflowed, CVODE
    failed), plasticity at 1e13 per unit time on the default non-stiff Adams (it ran for
    minutes): each is now one line naming the key."""
    err = _bad_run(tmp_path, capsys, SMALL, "protocol.t_final=1e-300", "protocol.t_relax=0",
                   "protocol.output_dt=1e-301")
    assert "protocol.t_final = 1e-300 is below 1e-09" in err
    err = _bad_run(tmp_path, capsys, SMALL, "solver.atol=1e300")
    assert "solver.atol must be in [1e-15, 1)" in err and "1 or more asks for no accuracy" in err
    pulse = SMALL + "[[pulses]]\ncell = 3\nt0 = 1.0\nduration = 0.5\namplitude = 1e308\n"
    err = _bad_run(tmp_path, capsys, pulse)
    assert "pulses[0]: amplitude 1e+308 over duration 0.5 changes the reference P0 by up to " \
        "5e+307 times its size" in err
    err = _bad_run(tmp_path, capsys, SMALL, "plasticity.nu_A=1e13")
    assert "the plasticity rate nu_A from t_relax = 1 is 1e+13, so it would take at least " \
        "5e+12 steps" in err and "solver.method = 'cvode-bdf'" in err
    # the same plasticity on the stiff method is a legal run (checked, not run, here)
    from vertexpulse.app.scene import build, load_scene, set_keys
    scene = tmp_path / "ok.toml"
    scene.write_text(SMALL)
    build(set_keys(load_scene(scene), {"plasticity.nu_A": 1e13, "solver.method": "cvode-bdf"}))


def test_fit_checks_t_final_workers_and_gradient_before_its_folder(plane_tracks, tmp_path,
                                                                    capsys):
    """fit --t-final 1e6 made --out before it failed; --workers 100000 started dask workers
    until the memory ran out; --gradient sensitivity on the plane was an internal error."""
    base = ["fit", "--data", str(plane_tracks), "--param", "l0=10", "--global", "K_P",
            "--out", str(tmp_path / "fo")]
    for extra, said in ((["--t-final", "1e6"], "--t-final 1e+06 h outside the tracked frames"),
                        (["--workers", "100000"], "--workers 100000: more than 8 local worker "
                                                  "processes per core"),
                        (["--gradient", "sensitivity"], "--gradient sensitivity integrates the "
                                                        "sensitivities of the sphere's DAE")):
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err
        assert said in err and "internal" not in err, err
        assert not (tmp_path / "fo").exists()


def test_a_one_frame_movie_is_not_replayed_and_says_why(tmp_path, capsys):
    one = synthetic_tracks(n_cells=30, t_final=1.0, n_pulses=0, seed=3, space="plane")
    from dataclasses import replace
    single = write_tracks(replace(one, times=one.times[:1], positions=one.positions[:1],
                                  areas=one.areas[:1], perimeters=one.perimeters[:1],
                                  frame_cells=None if one.frame_cells is None
                                  else one.frame_cells[:1]), tmp_path / "one.nc")
    code, err, _, out = _replay(single, tmp_path, capsys)
    assert code == 2 and not out.exists()
    assert "the tracks hold one frame (t = 0 h): nothing to replay" in err


def test_a_failed_sweep_point_says_why_on_the_summary_line(tmp_path, capsys):
    """Every point failing printed only 'N of N points failed (see the status and message
    variables)'."""
    (tmp_path / "small.toml").write_text(SMALL)
    sweep = tmp_path / "sw.toml"
    sweep.write_text('scene = "small.toml"\n[product]\n"activity.cells" = [[1000000]]\n')
    assert main(["sweep", str(sweep), "--workers", "1"]) == 1
    err = capsys.readouterr().err
    assert "1 of 1 points failed (see the status and message variables); the first, point 0 " \
        "(activity.cells=[1000000]): SceneError: activity.cells: cell 1000000 is out of range" \
        in err


def test_a_truncated_tiff_is_one_line_with_what_tifffile_said(tmp_path, capsys):
    """tifffile logs a corrupt page on its logger: that was a stray line before ours."""
    import tifffile
    labels = np.zeros((3, 80, 80), dtype=np.uint16)
    for k in range(3):
        labels[k, :, :40], labels[k, :, 40:] = 1, 2
    tifffile.imwrite(tmp_path / "m.tif", labels, photometric="minisblack")
    data = (tmp_path / "m.tif").read_bytes()
    (tmp_path / "cut.tif").write_bytes(data[: len(data) // 2])
    out = tmp_path / "t.nc"
    code = main(["tracks", "import", str(tmp_path / "cut.tif"), "-o", str(out),
                 "--pixel-size", "0.5", "--frame-interval", "10min"])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert err.count("\n") == 1 and err.startswith("vertexpulse: error: ") and "cut.tif" in err


def _quick_run(tmp_path, out_arg, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL.replace("t_final = 2.0", "t_final = 1.5"))
    code = main(["run", str(scene), "-o", out_arg])
    return code, capsys.readouterr().err


def test_output_names_checked_before_the_run(tmp_path, capsys):
    """A symbolic link is written through (the link stays, its target gets the run), a link into
    a missing folder, a name too long for the file system (it failed at the write, losing the
    run) and 'out.nc/.' (a directory, which pathlib reads as out.nc) are refused first."""
    (tmp_path / "keep").mkdir()
    real = tmp_path / "keep" / "real.nc"
    real.write_bytes(b"old")
    link = tmp_path / "link.nc"
    link.symlink_to(real)
    code, err = _quick_run(tmp_path, str(link), capsys)
    assert code == 0 and link.is_symlink() and real.stat().st_size > 3
    with xr.open_dataset(link) as ds:
        assert ds.sizes["cell"] == 48
    dangling = tmp_path / "dangling.nc"
    dangling.symlink_to(tmp_path / "nowhere" / "x.nc")
    code, err = _quick_run(tmp_path, str(dangling), capsys)
    assert code == 2 and dangling.is_symlink() and not (tmp_path / "nowhere").exists()
    assert f"the folder {tmp_path / 'nowhere'} (the target of the symbolic link" in err
    for bad, said in (("n" * 300 + ".nc", "the file name is 303 bytes long; this file system "
                                          "allows 255"),
                      ("d" * 300 + "/x.nc", "the folder name dddddddddddddddddddd... is 300 "
                                            "bytes long"),
                      ("out.nc/.", "names a directory ('.')")):
        code, err = _quick_run(tmp_path, f"{tmp_path}/{bad}", capsys)      # (as typed)
        assert code == 2 and said in err and err.count("\n") == 1, err
    assert not (tmp_path / "out.nc").exists()


def test_the_lock_removes_what_its_own_interrupted_write_left(tmp_path):
    """An interrupted sweep's workers, terminated mid-write, left their temporary files until
    the next sweep: the output lock now removes them when it is released too."""
    from vertexpulse.io.locks import output_lock
    folder = tmp_path / "points"
    folder.mkdir()
    with output_lock(folder, folder=True):
        stray = folder / ".point-00000-abc.nc.k3j4h5g6.tmp.nc"
        stray.write_bytes(b"half")
        (folder / "point-00001.nc").write_bytes(b"kept")
    assert not stray.exists() and (folder / "point-00001.nc").exists()


def test_two_labels_without_background_are_labels_not_a_skeleton():
    """Frames of the two values 1 and 2 were read as a boundary skeleton ('every pixel is
    background 0'); a skeleton is 0 and one other value."""
    from vertexpulse.tracking.movie import detect_kind
    two = np.ones((20, 20), dtype=np.uint8)
    two[:, 10:] = 2
    assert detect_kind([two, two]) == "labels"
    assert detect_kind([(two == 2).astype(np.uint8) * 255]) == "skeleton"
    assert detect_kind([two == 2]) == "skeleton"


def test_drawing_and_exporting_a_foreign_dataset_is_one_line(tmp_path, capsys):
    """A netCDF of another program with only position(time, vertex, spatial), and a run whose
    position lacks its spatial dimension, were internal errors (KeyError, ValueError)."""
    foreign = tmp_path / "foreign.nc"
    xr.Dataset({"position": (("time", "vertex", "spatial"), np.zeros((2, 4, 2)))},
               coords={"time": [0.0, 1.0]}).to_netcdf(foreign)
    assert main(["export", str(foreign), "--to", "vtk", "-o", str(tmp_path / "f.pvd")]) == 2
    err = capsys.readouterr().err
    assert "foreign.nc: no variable 'cell_vertices'" in err and not (tmp_path / "f.pvd").exists()
    run = tmp_path / "r.nc"
    assert _quick_run(tmp_path, str(run), capsys)[0] == 0
    with xr.open_dataset(run) as ds:
        bad = ds.load().assign(position=ds.position.isel(spatial=0))
    bad.to_netcdf(tmp_path / "bad.nc")
    assert main(["plot", str(tmp_path / "bad.nc"), "-o", str(tmp_path / "p.png")]) == 2
    err = capsys.readouterr().err
    assert "bad.nc: the positions have dimensions ('time', 'vertex')" in err
    assert not (tmp_path / "p.png").exists()


@pytest.mark.parametrize("change, said", [
    (lambda ds: ds.assign(cell_area=ds.cell_area * np.nan),
     "variable 'cell_area' is not finite everywhere"),
    (lambda ds: ds.drop_vars("target"), "no variable 'target'"),
])
def test_plot_refuses_a_run_it_cannot_draw(tmp_path, capsys, change, said):
    """All-NaN areas drew an empty figure and exit 0; no 'target' drew no R(t), Q(t)."""
    run = tmp_path / "r.nc"
    assert _quick_run(tmp_path, str(run), capsys)[0] == 0
    with xr.open_dataset(run) as ds:
        change(ds.load()).to_netcdf(tmp_path / "bad.nc")
    assert main(["plot", str(tmp_path / "bad.nc"), "-o", str(tmp_path / "p.png")]) == 2
    err = capsys.readouterr().err
    assert said in err and not (tmp_path / "p.png").exists()


def test_a_zero_periodic_box_is_refused_by_plot(tmp_path, capsys):
    scene = tmp_path / "box.toml"
    scene.write_text(SMALL.replace('kind = "hexagonal"\ncells = 48', 'kind = "voronoi"\ncells = 30')
                     .replace("seed = 2", "seed = 2\nsweeps = 20").replace("cells = [5]",
                                                                            "cells = [3]"))
    run = tmp_path / "r.nc"
    assert main(["run", str(scene), "-o", str(run)]) == 0
    with xr.open_dataset(run) as ds:
        assert "box_size" in ds
        ds.load().assign(box_size=ds.box_size * 0).to_netcdf(tmp_path / "bad.nc")
    capsys.readouterr()
    assert main(["plot", str(tmp_path / "bad.nc"), "-o", str(tmp_path / "p.png")]) == 2
    assert "variable 'box_size' is [0.0, 0.0]" in capsys.readouterr().err


def test_one_value_written_as_int_and_float_is_one_sweep_point():
    from vertexpulse.app.sweep import expand_grid
    with pytest.raises(ValueError, match=r"axis 'mechanics.K_P' has the value 1.0 twice"):
        expand_grid({"mechanics.K_P": [1, 1.0]})


def test_a_failure_after_a_signal_is_reported_as_the_signal(tmp_path, capsys, monkeypatch):
    """SIGTERM to the process group reached fit's dask workers first: their futures were
    cancelled and the command ended 'internal error: FutureCancelledError' (exit 1). An error
    after a signal (errors.RECEIVED_SIGNALS, filled by the console script's handler) is now the
    signal's line and code; a bad input (exit 2) stays what it is."""
    import vertexpulse.errors as errors
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL)
    out = tmp_path / "r.nc"

    def cancelled(*a, **k):
        raise RuntimeError("evaluate_residuals cancelled for reason: lost dependencies")
    import vertexpulse.app.runner as runner     # cmd_run imports run_built from it
    monkeypatch.setattr(runner, "run_built", cancelled)
    code = main(["run", str(scene), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and "internal error: RuntimeError: evaluate_residuals cancelled" in err
    monkeypatch.setattr(errors, "RECEIVED_SIGNALS", [15])
    assert main(["run", str(scene), "-o", str(out)]) == 143
    assert capsys.readouterr().err.splitlines()[-1] == "vertexpulse: terminated"
    assert main(["run", str(scene), "-o", str(out), "--set", "solver.atol=2"]) == 2
    assert not out.exists()


def test_an_unwritable_stderr_keeps_the_exit_code(tmp_path, monkeypatch):
    """Sixth audit: with 2>/dev/full the error line cannot be written, and the OSError of the
    print made a bad input exit 1 instead of 2."""
    import io
    import sys

    class Full(io.StringIO):
        def write(self, text):
            raise OSError(28, "No space left on device")
    monkeypatch.setattr(sys, "stderr", Full())
    scene = tmp_path / "s.toml"
    scene.write_text(SMALL)
    assert main(["run", str(scene), "-o", str(tmp_path / "r.nc"), "--set",
                 "mechanics.K_A=-1"]) == 2
    assert not (tmp_path / "r.nc").exists()
