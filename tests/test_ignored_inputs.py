"""Inputs that are legal but do nothing get one warning line, and inputs that cannot be what they
claim get one error (issue 23, item 1; the second audit's leftovers): scene keys of another
tissue kind or solver method, ``fit --compare --activity``, pulse-detection windows that cannot
work on the frames, a tracks file's radius attribute that is not its sphere, ``--kind skeleton``
on label images, a dataset whose times do not increase."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
import xarray as xr

from vertexpulse.app.scene import load_scene, scene_notices, set_keys
from vertexpulse.cli import main
from vertexpulse.errors import SceneWarning
from vertexpulse.tracking.format import read_tracks, write_tracks

from test_tracking import planar_tracks


def _notices(**overrides):
    return scene_notices(set_keys(load_scene(None), overrides))


@pytest.mark.parametrize("overrides, needle", [
    ({"tissue.kind": "hexagonal", "tissue.side": 2.0},
     "tissue.side = 2.0 applies to kind = 'hexagon', not 'hexagonal'"),
    ({"tissue.file": "t.json"}, "tissue.file = 't.json' applies to kind = 'file', not 'voronoi'"),
    ({"tissue.kind": "hexagon", "tissue.seed": 7}, "tissue.seed = 7 applies to kind"),
    ({"tissue.kind": "hexagonal", "tissue.phi": 0.5}, "tissue.phi = 0.5 applies to kind = "
                                                      "'voronoi'"),
    ({"tissue.kind": "hexagonal", "tissue.cols": 4, "tissue.rows": 4, "tissue.cells": 30},
     "tissue.cells = 30 is ignored: tissue.cols and tissue.rows give 16 cells"),
    ({"solver.method": "euler", "solver.linear_solver": "dense"},
     "solver.linear_solver = 'dense' applies to method = 'cvode-bdf' or 'cvode-adams', not "
     "'euler'"),
    ({"solver.method": "scipy-dop853", "solver.jtimes": "exact"}, "solver.jtimes = 'exact'"),
    ({"solver.method": "euler", "solver.rtol": 1e-8}, "solver.rtol = 1e-08 applies to method"),
    ({"solver.linear_solver": "dense", "solver.preconditioner": "ilu"},
     "solver.preconditioner = 'ilu' applies to linear_solver = 'gmres', not 'dense'"),
    ({"solver.method": "cvode-bdf", "solver.linear_solver": "sparse", "solver.jtimes": "exact"},
     "solver.jtimes = 'exact' applies to linear_solver = 'gmres', not 'sparse'"),
    # fifth round: the default scene's perimeter activity with no perimeter modulus
    ({"mechanics.K_P": 0.0}, "perimeter P0, so activity.alpha_P does nothing"),
    ({"mechanics.K_P": 0.0, "activity.alpha_P": 0.0, "plasticity.nu_P": 0.1,
      "expansion.m_P": 0.01}, "P0, so plasticity.nu_P, expansion.m_P do nothing"),
])
def test_a_key_that_does_nothing_is_named(overrides, needle):
    notes = _notices(**overrides)
    assert any(needle in n for n in notes), notes


@pytest.mark.parametrize("overrides", [
    {},
    {"tissue.kind": "hexagonal", "tissue.cells": 48, "tissue.noise": 0.2, "tissue.seed": 3},
    {"tissue.kind": "hexagon", "tissue.side": 2.0},
    {"solver.method": "cvode-bdf", "solver.linear_solver": "sparse"},
    {"solver.method": "cvode-adams", "solver.preconditioner": "ilu", "solver.jtimes": "exact"},
    {"solver.method": "euler", "solver.dt": 0.005},
    {"solver.method": "scipy-dop853", "solver.rtol": 1e-9},
    {"mechanics.K_P": 0.0, "activity.alpha_P": 0.0, "activity.alpha_A": 0.3},
])
def test_keys_that_act_give_no_notice(overrides):
    assert _notices(**overrides) == []


def test_fit_compare_alone_says_activity_does_nothing(tmp_path):
    tracks = write_tracks(planar_tracks(n_frames=3), tmp_path / "tracks.nc")
    table = tmp_path / "p.txt"
    table.write_text("# none\n")
    with pytest.warns(SceneWarning, match="--activity medial does nothing with --compare"):
        # (refused afterwards for its empty pulse table: the notice comes first, nothing runs)
        assert main(["fit", "--data", str(tracks), "--pulses", str(table), "--compare",
                     "--activity", "medial", "--out", str(tmp_path / "f")]) == 2


def test_pulse_windows_that_cannot_work_are_named(tmp_path, capsys):
    tr = planar_tracks(n_frames=12, dt=0.5)
    path = write_tracks(tr, tmp_path / "hours.nc")
    with pytest.warns(SceneWarning) as got:
        assert main(["tracks", "pulses", str(path), "-o", str(tmp_path / "p.txt"), "--smooth",
                     "0.1", "--trend", "0.15", "--min-duration", "0.2"]) == 0
    text = " | ".join(str(w.message) for w in got)
    assert "--smooth 0.1 is below half the frame interval (0.5 h)" in text
    assert "--trend 0.15 is not longer than twice --smooth" in text
    assert "--min-duration 0.2 is below the frame interval" in text
    with pytest.warns(SceneWarning) as got:
        assert main(["tracks", "pulses", str(path), "-o", str(tmp_path / "q.txt"),
                     "--min-duration", "100"]) == 0
    text = " | ".join(str(w.message) for w in got)
    assert "--min-duration 100 is longer than the whole series (5.5 h)" in text
    assert "no pulse found in the" in text and "the table written is empty" in text
    assert (tmp_path / "q.txt").read_text().startswith("#")


def test_a_radius_attribute_on_a_planar_file_is_named(tmp_path):
    tr = planar_tracks(n_frames=3)
    path = write_tracks(tr, tmp_path / "plane.nc")
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    ds.attrs["radius"] = 100.0
    ds.to_netcdf(tmp_path / "plane_r.nc")
    with pytest.warns(SceneWarning, match="radius = 100 is ignored: the tissue is planar"):
        read_tracks(tmp_path / "plane_r.nc")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        read_tracks(path)                           # a file as written: silent


def test_a_sphere_file_with_a_wrong_radius_is_named(tmp_path):
    from vertexpulse.tracking.replay import synthetic_tracks

    path = write_tracks(synthetic_tracks(n_cells=30, t_final=2.0, n_pulses=1, seed=2),
                        tmp_path / "s.nc")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        good = read_tracks(path)
    with xr.open_dataset(path) as ds:
        ds = ds.load()
    ds.attrs["radius"] = 0.5 * good.radius
    ds.to_netcdf(tmp_path / "s_r.nc")
    with pytest.warns(SceneWarning, match="is not the sphere the vertices lie on"):
        assert read_tracks(tmp_path / "s_r.nc").radius == pytest.approx(good.radius)


def test_kind_skeleton_on_label_images_says_so(tmp_path, capsys):
    from test_own_movie import drawn_movie

    _, _, frames = drawn_movie()
    names = []
    for i, f in enumerate(frames[:2]):
        np.save(tmp_path / f"f{i}.npy", f)
        names.append(str(tmp_path / f"f{i}.npy"))
    assert main(["tracks", "import", *names, "--kind", "skeleton", "-o",
                 str(tmp_path / "t.nc")]) == 2
    err = capsys.readouterr().err
    assert "f0.npy: kind = 'skeleton', but the frame holds" in err
    assert "it looks like a label image" in err and err.count("\n") == 1
    assert not (tmp_path / "t.nc").exists()


def test_a_run_whose_times_do_not_increase_is_refused(tmp_path, capsys):
    run = tmp_path / "r.nc"
    assert main(["run", "--set", "tissue.kind='hexagonal'", "--set", "tissue.cells=48",
                 "--set", "protocol.t_final=2", "--set", "protocol.t_relax=1", "-o",
                 str(run)]) == 0
    with xr.open_dataset(run) as ds:
        ds = ds.load()
    ds.assign_coords(time=ds.time.values[::-1]).to_netcdf(tmp_path / "rev.nc")
    capsys.readouterr()
    for cmd, out in (("plot", "p.png"), ("animate", "a.gif")):
        assert main([cmd, str(tmp_path / "rev.nc"), "-o", str(tmp_path / out)]) == 2
        err = capsys.readouterr().err
        assert "times do not increase (time[0] = 2, time[1] = 1.9)" in err
        assert not (tmp_path / out).exists()


def test_a_failed_write_names_the_output_not_the_temporary_file(tmp_path):
    import errno

    from vertexpulse.io.formats import atomic_path

    gone = tmp_path / "sub" / "o.nc"
    with pytest.raises(OSError, match=r"o\.nc: could not write it \(its folder .*sub vanished "
                                      r"during the run\); nothing was replaced"):
        with atomic_path(gone):
            pass
    target = tmp_path / "p.png"
    target.write_bytes(b"old")
    with pytest.raises(OSError, match=r"p\.png: could not write it \(No space left on "
                                      r"device\)") as got:
        with atomic_path(target):
            raise OSError(errno.ENOSPC, "No space left on device")
    assert got.value.errno == errno.ENOSPC
    assert target.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == \
        ["p.png"]


def test_replay_default_names_depend_on_the_options():
    from vertexpulse.cli import default_replay_name as name

    assert name("tr_replay", ["replay", "--data", "tr.nc"]) == "tr_replay.nc"
    assert name("tr_replay", ["replay", "--data", "tr.nc", "-o", "x.nc", "--debug"]) == \
        "tr_replay.nc"
    a = name("tr_replay", ["replay", "--data", "tr.nc", "--param", "l0=2"])
    assert a == name("tr_replay", ["--debug", "replay", "--data=tr.nc", "--param", "l0=2"])
    assert a.startswith("tr_replay_opt-") and a != name("tr_replay", ["replay", "--data",
                                                                       "tr.nc", "--param",
                                                                       "l0=3"])
    assert name("killifish_replay", ["killifish", "replay", "--data", "K"]) == \
        "killifish_replay.nc"


def test_a_flag_given_twice_warns_with_the_value_kept(tmp_path):
    run = tmp_path / "r.nc"
    assert main(["run", "--set", "tissue.kind='hexagonal'", "--set", "tissue.cells=48",
                 "--set", "protocol.t_final=1", "--set", "protocol.t_relax=0.5", "-o",
                 str(run)]) == 0
    with pytest.warns(SceneWarning, match=r"--output is given 2 times: the last value, "
                                          r".*b\.png, is used"):
        assert main(["plot", str(run), "-o", str(tmp_path / "a.png"), "-o",
                     str(tmp_path / "b.png")]) == 0
    assert (tmp_path / "b.png").exists() and not (tmp_path / "a.png").exists()


def test_an_empty_sweep_warns(tmp_path):
    from vertexpulse.app.sweep import load_sweep

    f = tmp_path / "s.toml"
    f.write_text('output = "pts"\n[product]\n')
    with pytest.warns(SceneWarning, match=r"no swept key"):
        assert len(load_sweep(f).points) == 1


def test_a_default_output_from_another_scene_is_named_before_it_is_replaced(tmp_path,
                                                                             monkeypatch):
    monkeypatch.chdir(tmp_path)
    for d, t_final in (("a", 2.0), ("b", 3.0)):
        (tmp_path / d).mkdir()
        (tmp_path / d / "x.toml").write_text(
            f'[tissue]\nkind = "hexagonal"\ncells = 48\n[protocol]\nt_relax = 1.0\n'
            f't_final = {t_final}\n')
    assert main(["run", "a/x.toml"]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert main(["run", "a/x.toml"]) == 0            # the same scene again: silent
    with pytest.warns(SceneWarning, match=r"x\.nc was written from another scene"):
        assert main(["run", "b/x.toml"]) == 0
    with xr.open_dataset(tmp_path / "x.nc") as ds:
        assert float(ds.time[-1]) == 3.0


def test_a_pulse_too_short_to_act_is_named():
    from vertexpulse.app.scene import resolve

    def notes(duration):
        data = load_scene(None)
        data["pulses"] = [{"cell": 3, "t0": 5.0, "duration": duration, "amplitude": 1.0}]
        return scene_notices(resolve(data))

    assert any("lasts 1e-12, less than a millionth of the run" in n for n in notes(1e-12))
    assert not any("lasts" in n for n in notes(0.5))


def test_a_fit_cache_of_other_data_is_not_used(tmp_path):
    """Fourth audit: 'fit --out fo' on tracks.nc, then on other data with the same --out,
    printed the first data's numbers (the caches were keyed on the parameters only)."""
    from vertexpulse.paper import PAPER_PARAMETERS
    from vertexpulse.tracking.fit import FitProblem, _Cache, _fit_cell, problem_fingerprint

    a = planar_tracks(n_frames=3)
    b = planar_tracks(n_frames=4)
    pa = FitProblem(a, PAPER_PARAMETERS, global_names=("K_P",), t_final=0.5)
    pb = FitProblem(b, PAPER_PARAMETERS, global_names=("K_P",), t_final=0.5)
    assert problem_fingerprint(pa) == problem_fingerprint(
        FitProblem(planar_tracks(n_frames=3), PAPER_PARAMETERS, global_names=("K_P",),
                   t_final=0.5))
    assert problem_fingerprint(pa) != problem_fingerprint(pb)
    assert problem_fingerprint(pa) != problem_fingerprint(pa, gradient="sensitivity")
    cache = tmp_path / "c.npz"
    store = _Cache(cache, problem_fingerprint(pa))
    store.put([1.0], np.array([0.5]))
    store.save()
    assert _Cache(cache, problem_fingerprint(pa)).get([1.0]) is not None
    with pytest.warns(SceneWarning, match="made for other data or settings"):
        assert _Cache(cache, problem_fingerprint(pb)).get([1.0]) is None


# -- fifth round: contradicting replay flags -------------------------------------------------------
def test_only_cell_with_free_passive_is_refused_before_any_work(tmp_path, capsys):
    """``--free passive`` was silently ignored beside ``--only-cell``; now the pair is refused
    (exit 2, nothing written), and so is the library call."""
    from vertexpulse.errors import ReplayError
    from vertexpulse.paper import PAPER_PARAMETERS
    from vertexpulse.tracking.replay import build_replay

    tracks = write_tracks(planar_tracks(n_frames=3), tmp_path / "tracks.nc")
    out = tmp_path / "r.nc"
    assert main(["replay", "--data", str(tracks), "--only-cell", "0", "--free", "passive",
                 "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--only-cell 0 frees only that cell's vertices" in err
    assert not out.exists()
    with pytest.raises(ReplayError, match="only_cell = 0 frees only"):
        build_replay(read_tracks(tracks), PAPER_PARAMETERS, t_final=0.5, only_cell=0,
                     free="passive")


def test_no_t1_with_t1_lengths_warns_and_runs(tmp_path, capsys):
    """``--no-t1 --t1-threshold 0.02`` was refused because the threshold exceeded the default new
    length, a check of lengths that are never used; now one warning says they do nothing, and
    the replay runs without T1s."""
    tracks = write_tracks(planar_tracks(n_frames=3), tmp_path / "tracks.nc")
    out = tmp_path / "r.nc"
    assert main(["replay", "--data", str(tracks), "--no-t1", "--t1-threshold", "0.02",
                 "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert ("warning: --t1-threshold sets a T1 length, and --no-t1 turns T1s off: it does "
            "nothing") in err
    assert xr.open_dataset(out).attrs["t1_enabled"] == 0
    # without --no-t1 the same pair of lengths is still refused
    assert main(["replay", "--data", str(tracks), "--t1-threshold", "0.02",
                 "-o", str(tmp_path / "s.nc")]) == 2
    assert "must exceed t1.threshold" in capsys.readouterr().err


def test_figures_and_imports_with_other_options_or_inputs_get_their_own_default_name():
    """Fifth round: ``plot run.nc --times 0.5`` then ``--times 1.5`` (and ``animate``, and
    ``tracks import`` of another movie) replaced the first file. Without ``-o`` the name now
    carries a hash of the options as typed, the inputs left out, and ``tracks import`` is named
    after its first frame (or folder)."""
    from vertexpulse.cli import default_output_name as name

    assert name("run", ["plot", "run.nc"], ".png", drop=["run.nc"]) == "run.png"
    a = name("run", ["plot", "run.nc", "--times", "0.5"], ".png", drop=["run.nc"])
    b = name("run", ["plot", "run.nc", "--times", "1.5"], ".png", drop=["run.nc"])
    assert a.startswith("run_opt-") and a.endswith(".png") and a != b
    assert a == name("run", ["plot", "--times", "0.5", "run.nc", "-o", "x.png"], ".png",
                     drop=["run.nc"])
    assert name("m00_tracks", ["tracks", "import", "m00.npy", "m01.npy"],
                drop=["m00.npy", "m01.npy"]) == "m00_tracks.nc"
    c = name("m00_tracks", ["tracks", "import", "--pixel-size", "0.7", "m00.npy"],
             drop=["m00.npy"])
    assert c == name("m00_tracks", ["tracks", "import", "m00.npy", "--pixel-size", "0.7"],
                     drop=["m00.npy"]) and c.startswith("m00_tracks_opt-")


def test_two_movies_imported_without_o_keep_both_files(tmp_path, monkeypatch, capsys):
    from test_own_movie import drawn_movie

    monkeypatch.chdir(tmp_path)
    _, _, frames = drawn_movie()
    for k, f in enumerate(frames[:4]):
        np.save(tmp_path / f"f{k}.npy", f)
    assert main(["tracks", "import", "f0.npy", "f1.npy"]) == 0
    assert main(["tracks", "import", "f2.npy", "f3.npy"]) == 0
    assert (tmp_path / "f0_tracks.nc").is_file() and (tmp_path / "f2_tracks.nc").is_file()
    with xr.open_dataset(tmp_path / "f0_tracks.nc") as a, \
            xr.open_dataset(tmp_path / "f2_tracks.nc") as b:
        assert not np.array_equal(a["position"].values, b["position"].values)
