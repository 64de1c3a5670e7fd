"""Bounded work: what would run for hours (or fill memory) is refused before any work, with the
estimate and the way out, exit 2 and nothing written: Euler's fixed steps beyond max_steps (a
scene, a replay; the library's integrate keeps its step budget), Monte Carlo sweeps of a Voronoi tissue beyond 1e8 moves, a
sweep file of more points than its max_points."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from vertexpulse import SolverOptions, integrate
from vertexpulse.app.scene import MAX_MONTE_CARLO_MOVES, load_scene, set_keys
from vertexpulse.app.sweep import MAX_POINTS, load_sweep
from vertexpulse.cli import main
from vertexpulse.errors import SceneError, SceneWarning
from vertexpulse.tracking.format import write_tracks
from vertexpulse.tracking.replay import synthetic_tracks


def _small_tracks(folder):
    """A 30-cell synthetic tracked tissue to 2 h, written in ``folder``."""
    return write_tracks(synthetic_tracks(n_cells=30, t_final=2.0, n_pulses=1, seed=2),
                        folder / "tracks.nc")


def _said(seen) -> str:
    return " ".join(str(w.message) for w in seen)


def test_monte_carlo_sweeps_beyond_the_bound_are_refused(tmp_path, capsys):
    out = tmp_path / "r.nc"
    assert main(["run", "-o", str(out), "--set", "tissue.sweeps=1000000000"]) == 2
    err = capsys.readouterr().err
    assert "tissue.sweeps = 1000000000: 4.94e+11 Monte Carlo moves for 494 cells" in err
    assert f"more than the {MAX_MONTE_CARLO_MOVES:.0e}" in err and not out.exists()
    # the default (1000 sweeps) is far inside the bound
    assert 1000 * 494 < MAX_MONTE_CARLO_MOVES


def test_a_long_voronoi_build_says_how_long_before_it_starts(monkeypatch):
    """Fifth audit: 20 000 cells (2e7 moves, inside the bound) built for minutes in silence. Above
    NOTICE_MONTE_CARLO_MOVES the build first warns with its estimate; the default does not."""
    import vertexpulse.app.scene as scene_module
    built = []
    monkeypatch.setattr(scene_module, "voronoi_tissue", lambda *a, **k: built.append(a) or "T")
    spec = {"kind": "voronoi", "cells": 20000, "box": [], "phi": 0.71, "seed": 1, "sweeps": 1000}
    monkeypatch.delenv("VERTEXPULSE_KERNELS", raising=False)
    with pytest.warns(SceneWarning, match=r"20000 cells: 2e\+07 Monte Carlo moves .* at least "
                      r"0\.2 min here; build it once"):       # the compiled moves, 0.6 us each
        assert scene_module.build_tissue(spec) == "T"
    monkeypatch.setenv("VERTEXPULSE_KERNELS", "numpy")        # the numpy moves, 6.5 us each
    with pytest.warns(SceneWarning, match=r"at least 2\.2 min here"):
        scene_module.build_tissue(spec)
    monkeypatch.delenv("VERTEXPULSE_KERNELS")
    assert 20000 * 1000 > scene_module.NOTICE_MONTE_CARLO_MOVES >= 494 * 1000 and built
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        scene_module.build_tissue({**spec, "cells": 494})


def test_a_sweep_of_more_points_than_max_points_is_refused_before_they_are_built(tmp_path):
    values = ", ".join(f"{0.1 + 1e-4 * i:.4f}" for i in range(400))
    grid = f'[product]\n"mechanics.K_P" = [{values}]\n"mechanics.J" = [{values}]\n'
    path = tmp_path / "big.toml"
    path.write_text(grid)
    with pytest.raises(SceneError, match=rf"1\.6e\+05 points \(400 x 400\), more than "
                                         rf"max_points = {MAX_POINTS}"):
        load_sweep(path)
    path.write_text("max_points = 0\n" + grid)
    with pytest.raises(SceneError, match="max_points must be a positive integer"):
        load_sweep(path)
    # a small sweep passes, and a larger max_points lets a big one through the count
    path.write_text('max_points = 4\n[product]\n"mechanics.K_P" = [0.5, 1.0]\n'
                    '"mechanics.J" = [0.05, 0.1]\n')
    assert len(load_sweep(path).points) == 4


def test_an_euler_replay_beyond_max_steps_is_refused_naming_the_flag(tmp_path, capsys):
    tracks = _small_tracks(tmp_path)
    out = tmp_path / "rep.nc"
    code = main(["replay", "--data", str(tracks), "-o", str(out), "--method", "euler",
                 "--dt", "1e-7"])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert err.startswith("vertexpulse: error: --dt 1e-07: Euler would take 2e+07 steps")
    assert "a shorter --t-final" in err


def test_the_library_keeps_its_step_budget():
    """``integrate`` itself is not refused: a run stops at max_steps keeping what it computed
    (a budget a library user may want; tests/test_responses.py relies on it), and a run at the
    limit runs."""
    from vertexpulse.app.scene import build

    model = build(set_keys(load_scene(None), {"tissue.kind": "hexagonal",
                                              "tissue.cells": 48})).model
    tr = integrate(model, SolverOptions(method="euler", dt=1e-6, max_steps=50), [1.0])
    assert tr.status == "failed" and "too much work: 50 steps" in tr.message
    tr = integrate(model, SolverOptions(method="euler", dt=0.1, max_steps=10), [1.0])
    assert tr.success and tr.counters["steps"] == 10


# -- found by the audit of 2026-12-25 (134 fresh malformed inputs, 91.8 % clean before these) ----
def test_a_stiff_tissue_on_a_non_stiff_method_is_refused_with_the_estimate(tmp_path, capsys):
    """K_A = 1e6 on the default cvode-adams: lambda_max ~1e7, at least ~5e7 steps: refused, with
    the stiff method named; K_A = 1e308 overflows the Hessian and is refused on any method (it
    hung past 60 s on cvode-adams and on cvode-bdf)."""
    small = ["--set", "tissue.kind='hexagonal'", "--set", "tissue.cells=48"]
    out = tmp_path / "r.nc"
    assert main(["run", "-o", str(out), *small, "--set", "mechanics.K_A=1e6"]) == 2
    err = capsys.readouterr().err
    assert "'cvode-adams' is a non-stiff method and this tissue is stiff" in err
    assert "use solver.method = 'cvode-bdf'" in err
    for method in ("cvode-adams", "cvode-bdf"):
        assert main(["run", "-o", str(out), *small, "--set", "mechanics.K_A=1e308",
                     "--set", f"solver.method='{method}'"]) == 2
        assert "overflows" in capsys.readouterr().err and not out.exists()
    # the default scene's own estimate is far inside the budget (13.9 x 10 / 2 = 70 steps)
    assert main(["run", "-o", str(out), *small]) == 0


def test_a_non_stiff_run_of_more_than_1e5_estimated_steps_is_refused_by_default(tmp_path,
                                                                               capsys):
    """Fifth round: a DOP853 run estimated at 7e5 steps only warned, then ran for many minutes.
    With the default solver.max_steps a non-stiff estimate above 1e5 is refused with the
    estimate and the way to run it anyway (a solver.max_steps above the estimate), which is
    then a warning, not a refusal (checked on the scene, not run)."""
    from vertexpulse.app import scene as sc

    small = ["--set", "tissue.kind='hexagonal'", "--set", "tissue.cells=48"]
    out = tmp_path / "r.nc"
    for method in ("scipy-dop853", "cvode-adams"):
        assert main(["run", "-o", str(out), *small, "--set", "mechanics.K_A=5000",
                     "--set", f"solver.method='{method}'"]) == 2
        err = capsys.readouterr().err
        assert f"'{method}' is a non-stiff method and this tissue is stiff" in err
        assert "more than 1e+05 (a non-stiff run's limit" in err and not out.exists()
    keys = {"tissue.kind": "hexagonal", "tissue.cells": 48, "mechanics.K_A": 5000.0,
            "solver.method": "scipy-dop853"}
    import warnings

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        sc.build(set_keys(load_scene(None), {**keys, "solver.max_steps": 5_000_000}))
    assert any("at least" in str(w.message) and "steps" in str(w.message) for w in seen)
    # a stiff method is never refused for stiffness alone
    sc.build(set_keys(load_scene(None), {**keys, "solver.method": "cvode-bdf"}))


def test_no_op_inputs_warn(tmp_path, capsys):
    out = tmp_path / "r.nc"
    small = ["--set", "tissue.kind='hexagonal'", "--set", "tissue.cells=48", "--set",
             "protocol.t_final=5.5"]
    import warnings

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert main(["run", "-o", str(out), *small, "--set", "solver.dt=0.5", "--set",
                     "activity.cells=[3]", "--set", "activity.alpha_P=0.0", "--set",
                     "activity.alpha_A=0.0"]) == 0
    said = _said(seen)
    assert "solver.dt = 0.5 is the Euler step; method 'cvode-adams'" in said
    assert "activity.cells = [3] but alpha_A = alpha_P = 0" in said
    tracks = _small_tracks(tmp_path)
    late = tmp_path / "late.txt"
    late.write_text("3 50 1.0 1 0.5 0.5\n")          # cell t0 dT C1 factor fraction
    assert main(["replay", "--data", str(tracks), "-o", str(tmp_path / "rep.nc"), "--method",
                 "cvode-bdf", "--dt", "0.5", "--pulses", str(late)]) == 0
    err = capsys.readouterr().err
    assert "--dt 0.5 is the Euler step; method cvode-bdf" in err
    assert "1 pulse(s) start at or after the end" in err


def test_drawing_an_empty_or_nan_run_and_importing_empty_images_are_bad_input(tmp_path, capsys):
    import xarray as xr

    out = tmp_path / "run.nc"
    assert main(["run", "-o", str(out), "--set", "tissue.kind='hexagonal'", "--set",
                 "tissue.cells=48", "--set", "protocol.t_final=5.5"]) == 0
    capsys.readouterr()
    with xr.open_dataset(out) as ds:
        bad = ds.load()
    for v in bad.variables.values():
        v.encoding = {}
    bad["position"][:] = float("nan")
    bad.to_netcdf(tmp_path / "nan.nc")
    assert main(["plot", str(tmp_path / "nan.nc"), "-o", str(tmp_path / "p.png")]) == 2
    assert "every position of the run dataset is NaN" in capsys.readouterr().err
    bad.isel(time=slice(0, 0)).to_netcdf(tmp_path / "empty.nc")
    assert main(["animate", str(tmp_path / "empty.nc"), "-o", str(tmp_path / "a.gif")]) == 2
    assert "has no output times" in capsys.readouterr().err
    # (the second audit) areas that are not numbers, vertex ids beyond the vertices
    with xr.open_dataset(out) as ds:
        good = ds.load()
    for v in good.variables.values():
        v.encoding = {}
    strs = good.copy()
    strs["cell_area"] = strs["cell_area"].astype(str)
    strs.to_netcdf(tmp_path / "str.nc")
    assert main(["plot", str(tmp_path / "str.nc"), "-o", str(tmp_path / "p.png")]) == 2
    assert "variable 'cell_area' holds <U" in capsys.readouterr().err
    far = good.copy()
    far["cell_vertices"] = far["cell_vertices"] + 100000
    far.to_netcdf(tmp_path / "far.nc")
    assert main(["plot", str(tmp_path / "far.nc"), "-o", str(tmp_path / "p.png")]) == 2
    assert "names vertex 1000" in capsys.readouterr().err
    assert main(["plot", str(out), "-o", str(tmp_path / "p.png"), "--times", "1", "1"]) == 2
    assert "a time is given twice" in capsys.readouterr().err
    many = [str(float(t)) for t in range(13)]
    assert main(["plot", str(out), "-o", str(tmp_path / "p.png"), "--times", *many]) == 2
    assert "more than the 12 tissue panels" in capsys.readouterr().err
    import numpy as np

    np.save(tmp_path / "e.npy", np.zeros((0, 0), dtype=np.int32))
    assert main(["tracks", "import", str(tmp_path / "e.npy"), str(tmp_path / "e.npy"), "-o",
                 str(tmp_path / "t.nc")]) == 2
    assert "0 x 0 pixels is too small" in capsys.readouterr().err
    assert not any((tmp_path / n).exists() for n in ("p.png", "a.gif", "t.nc"))


def test_a_key_set_twice_warns_which_value_is_used(tmp_path):
    import warnings

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert main(["run", "-o", str(tmp_path / "r.nc"), "--set", "tissue.kind='hexagonal'",
                     "--set", "tissue.cells=48", "--set", "protocol.t_final=5.5", "--set",
                     "protocol.t_final=6"]) == 0
    assert any("--set protocol.t_final is given twice: the last value, 6, is used"
               in str(w.message) for w in seen)


def test_second_audit_no_ops_warn_and_an_empty_fit_name_is_refused(tmp_path, capsys):
    import warnings

    small = ["--set", "tissue.kind='hexagonal'", "--set", "tissue.cells=48", "--set",
             "protocol.t_final=5.5"]
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert main(["run", "-o", str(tmp_path / "r.nc"), *small, "--set", "t1.enabled=false",
                     "--set", "t1.max_flip_flops=9", "--set", "activity.cells=[3, 3]"]) == 0
    said = _said(seen)
    assert "t1.enabled = false: the other [t1] keys do nothing" in said
    assert "activity.cells = [3, 3] names a cell more than once" in said
    tracks = _small_tracks(tmp_path)
    off = tmp_path / "off.txt"
    off.write_text("3 0.2 1.0 0 0.05 0.5\n")
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        assert main(["replay", "--data", str(tracks), "-o", str(tmp_path / "rep.nc"),
                     "--pulses", str(off), "--param", "K_P=1", "--param", "K_P=2"]) == 0
    assert "every pulse of" in capsys.readouterr().err
    assert any("--param K_P is given twice" in str(w.message) for w in seen)
    assert main(["fit", "--data", str(tracks), "--global", "K_P,", "--out",
                 str(tmp_path / "fit")]) == 2
    assert "an empty name between commas" in capsys.readouterr().err
    assert not (tmp_path / "fit").exists()
