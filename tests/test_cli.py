"""The command line: runs write the dataset described in the README; bad input exits 2 and
writes nothing."""

import numpy as np
import pytest
import xarray as xr

from vertexpulse.cli import main
from vertexpulse.errors import SceneWarning

SMALL = """
[tissue]
kind = "hexagonal"
cells = 48
seed = 2
[mechanics]
K_A = 1.0
K_P = 0.5
J = 0.1
[protocol]
t_relax = 1.0
t_final = 2.0
output_dt = 0.25
[activity]
cells = [5]
alpha_P = 0.5
[solver]
rtol = 1e-8
atol = 1e-8
"""


def _scene(tmp_path, text=SMALL, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_run_writes_the_dataset(tmp_path, capsys):
    out = tmp_path / "run.nc"
    assert main(["run", str(_scene(tmp_path)), "-o", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    with xr.open_dataset(out) as ds:
        assert ds.sizes["time"] == 9 and ds.sizes["cell"] == 48 and ds.sizes["vertex"] == 96
        assert ds.attrs["scene_file"] == "scene.toml"          # the run's name in the movies
        for name in ("position", "cell_area", "cell_perimeter", "cell_anisotropy", "A0", "P0",
                     "energy", "mesh", "cell_vertices", "box_size"):
            assert name in ds, name
            assert "long_name" in ds[name].attrs
            # physical variables carry units; the mesh container and ids none
            # (tests/test_output_conventions.py checks every output kind)
            assert ("units" in ds[name].attrs) == (name not in ("mesh", "cell_vertices"))
        assert ds.position.dims == ("time", "vertex", "spatial")
        assert ds.cell_area.dims == ("time", "cell")
        assert ds.attrs["status"] == "success"
        assert "[mechanics]" in ds.attrs["scene"] and ds.attrs["sundials_version"]
        assert ds.attrs["n_steps"] > 0
        # the step activity is visible in P0 of the target only
        p0 = ds.P0.values
        assert np.allclose(p0[-1, 5], 0.5 * p0[0, 5])
        assert np.allclose(np.delete(p0[-1], 5), np.delete(p0[0], 5))
        assert ds.cell_area.values[-1, 5] < ds.cell_area.values[4, 5]


def test_set_overrides_a_key(tmp_path):
    out = tmp_path / "euler.nc"
    with pytest.warns(SceneWarning, match="solver.rtol = 1e-08 applies to method"):
        assert main(["run", str(_scene(tmp_path)), "-o", str(out), "--set",
                     "solver.method='euler'", "--set", "activity.alpha_A=0.5"]) == 0
    with xr.open_dataset(out) as ds:
        assert ds.attrs["solver_method"] == "euler"
        assert np.isclose(ds.A0.values[-1, 5], 0.5 * ds.A0.values[0, 5])


@pytest.mark.parametrize("patch, needle", [
    (("[mechanics]", "[mechanics]\nK_Q = 1.0"), "unknown key 'mechanics.K_Q'"),
    (("[tissue]", "[tisue]"), "unknown table [tisue]"),
    (("K_A = 1.0", "K_A = -1.0"), "mechanics.K_A must be > 0"),
    (("K_P = 0.5", "K_P = 'half'"), "mechanics.K_P must be a number"),
    (("rtol = 1e-8", "rtol = -1e-8"), "solver.rtol must be in [1e-15, 1)"),
    (("atol = 1e-8", "atol = 0"), "solver.atol must be in [1e-15, 1)"),
    (("atol = 1e-8", "atol = 1e300"), "1 or more asks for no accuracy, got 1e+300"),
    (("cells = [5]", "cells = [48]"), "cell 48 is out of range"),
    (("cells = 48", "cells = 48.5"), "tissue.cells must be an integer"),
    (("[solver]", "[solver]\nmethod = 'rk4'"), "solver.method must be one of"),
    (("t_final = 2.0", "t_final = 0.5"), "t_relax (1.0) is after protocol.t_final"),
    (("[activity]", "[activity"), "not valid TOML"),
])
def test_bad_scene_exits_2_and_writes_nothing(tmp_path, capsys, patch, needle):
    scene = _scene(tmp_path, SMALL.replace(*patch, 1))
    out = tmp_path / "out.nc"
    assert main(["run", str(scene), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1
    assert not out.exists() and list(tmp_path.iterdir()) == [scene]


def test_missing_scene_file_and_missing_output_folder(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml: cannot read the scene" in capsys.readouterr().err
    assert main(["run", str(_scene(tmp_path)), "-o", str(tmp_path / "no" / "x.nc")]) == 2


def test_bad_tissue_file_is_named(tmp_path, capsys):
    (tmp_path / "t.json").write_text('{"box": null, "vertices": [[0,0],[1,0],[0,1]], '
                                     '"cells": [[0, 2, 1]]}')
    scene = _scene(tmp_path, SMALL.replace('kind = "hexagonal"\ncells = 48\nseed = 2',
                                'kind = "file"\nfile = "t.json"')
                   .replace("cells = [5]", "cells = [0]"))
    assert main(["run", str(scene), "-o", str(tmp_path / "o.nc")]) == 2
    err = capsys.readouterr().err
    assert "t.json" in err and "cell 0 is clockwise" in err
    assert not (tmp_path / "o.nc").exists()


def test_missing_tissue_file_is_named(tmp_path, capsys):
    text = SMALL.replace('kind = "hexagonal"\ncells = 48\nseed = 2',
                        'kind = "file"\nfile = "gone.json"')
    scene = _scene(tmp_path, text)
    assert main(["run", str(scene), "-o", str(tmp_path / "o.nc")]) == 2
    err = capsys.readouterr().err
    assert "tissue.file" in err and "gone.json does not exist" in err and err.count("\n") == 1
    assert not (tmp_path / "o.nc").exists()


def test_failed_run_exits_1_and_keeps_what_it_computed(tmp_path, capsys):
    """(An adaptive method: a fixed-step run that would exceed max_steps is refused before it
    starts, the next test.)"""
    out = tmp_path / "fail.nc"
    code = main(["run", str(_scene(tmp_path)), "-o", str(out), "--set",
                 "solver.method='cvode-bdf'", "--set", "solver.max_steps=40"])
    assert code == 1
    assert "too much work: 40 steps" in capsys.readouterr().err
    with xr.open_dataset(out) as ds:
        assert ds.attrs["status"] == "failed" and "too much work" in ds.attrs["message"]
        assert 0.0 < ds.time.values[-1] < 2.0 and ds.sizes["time"] < 9
        assert int(ds.attrs["n_steps"]) == 40


def test_a_fixed_step_run_beyond_max_steps_is_refused_before_it_starts(tmp_path, capsys):
    """Euler's steps are known in advance: dt = 1e-7 to t = 2 is 2e7 steps, more than
    max_steps = 1e6; refused at once (exit 2, nothing written) with the estimate and both ways
    out, where it used to compute a million steps and then stop."""
    out = tmp_path / "euler.nc"
    code = main(["run", str(_scene(tmp_path)), "-o", str(out), "--set", "solver.method='euler'",
                 "--set", "solver.dt=1e-7"])
    err = capsys.readouterr().err
    assert code == 2 and not out.exists()
    assert "solver.dt = 1e-07: Euler would take 2e+07 steps from t = 0 to 2, more than " \
           "solver.max_steps = 1000000" in err
    assert "a larger max_steps to run it anyway" in err


def test_plot_and_animate(tmp_path):
    out = tmp_path / "run.nc"
    assert main(["run", str(_scene(tmp_path)), "-o", str(out)]) == 0
    assert main(["plot", str(out), "-o", str(tmp_path / "run.png")]) == 0
    assert (tmp_path / "run.png").stat().st_size > 1000
    assert main(["animate", str(out), "-o", str(tmp_path / "run.gif")]) == 0
    from PIL import Image
    with Image.open(tmp_path / "run.gif") as im:
        assert im.n_frames == 9
    assert main(["plot", str(tmp_path / "missing.nc")]) == 2


@pytest.mark.parametrize("name, quantity", [("perimeter", "P0"), ("medial", "A0")])
def test_example_scenes_run_to_t10(tmp_path, name, quantity):
    from pathlib import Path

    scene = Path(__file__).resolve().parents[1] / "studies" / "examples" / f"{name}.toml"
    out = tmp_path / f"{name}.nc"
    assert main(["run", str(scene), "-o", str(out)]) == 0
    with xr.open_dataset(out) as ds:
        assert ds.time.values[-1] == 10.0 and ds.sizes["cell"] == 494
        ref = ds[quantity].values
        assert np.isclose(ref[-1, 255], 0.5 * ref[0, 255])
        r = 1 - ds.cell_area.values[-1, 255] / ds.cell_area.sel(time=5.0).values[255]
        assert 0.05 < r < 0.6      # the target contracts


#: Imports a command must not pay for: what ``--help`` and ``run`` do not use.
STARTUP = """
import sys
from vertexpulse.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as exc:           # --help
    code = exc.code
print("MODULES", code, " ".join(sorted(m for m in sys.modules if m.split(".")[0] in
      ("xarray", "numba", "scipy", "matplotlib", "dask", "distributed", "skimage", "meshio",
       "pandas") or m.startswith(("vertexpulse.tracking", "vertexpulse.paper",
                                  "vertexpulse.plot", "scipy.stats")))),
      file=sys.stderr)
"""


def _startup_modules(args, cwd, script=STARTUP) -> tuple[int, set]:
    """Run ``script`` (which prints ``MODULES <exit code> <modules>`` on stderr) with ``args``
    in a fresh process; its exit code and modules."""
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-c", script, *args], capture_output=True,
                         text=True, cwd=cwd, timeout=300)
    line = [ln for ln in out.stderr.splitlines() if ln.startswith("MODULES ")]
    assert line, out.stderr
    _, code, *mods = line[-1].split()
    return int(code), set(mods)


def test_help_imports_no_science_and_run_none_of_the_other_commands(tmp_path):
    """Start-up imports only what the command needs (``benchmarks/bench_startup.py`` has the
    times): ``--help`` no numpy-stack library at all; ``run`` neither the tracking, paper and
    plotting layers nor scipy.stats, matplotlib, scikit-image or meshio."""
    code, mods = _startup_modules(["--help"], tmp_path)
    assert code == 0 and mods == set()
    code, mods = _startup_modules(["run", "-o", str(tmp_path / "r.nc"), "--set",
                                   "protocol.t_final=5.5"], tmp_path)
    assert code == 0 and (tmp_path / "r.nc").is_file()
    assert "numba" in mods and "xarray" in mods                 # what run needs: it is seen
    heavy = {m for m in mods if m.startswith(("vertexpulse.tracking", "vertexpulse.paper",
                                               "vertexpulse.plot", "scipy.stats", "matplotlib",
                                               "skimage", "meshio"))}
    assert heavy == set()


#: The console script (what ``vertexpulse`` runs), then the modules it imported (a hidden
#: module, ``None`` in ``sys.modules``, is not imported).
ENTRY_STARTUP = """
import sys
from vertexpulse._entry import main
code = main()
print("MODULES", code, " ".join(sorted(m for m, mod in sys.modules.items() if mod is not None
      and m.split(".")[0] in ("xarray", "numba", "scipy", "matplotlib", "dask", "distributed"))),
      file=sys.stderr)
"""


def test_run_and_replay_as_a_process_import_neither_dask_nor_matplotlib(tmp_path,
                                                                        killifish_data):
    """The console script's ``run`` and ``replay`` hide dask from xarray (which would import
    ``dask.array`` and ``dask.distributed``, 0.6-0.8 s, for datasets of numpy arrays), and
    import no plotting; in-process, :func:`vertexpulse.cli.main` leaves dask alone."""
    code, mods = _startup_modules(["run", "-o", str(tmp_path / "r.nc"), "--set",
                                 "protocol.t_final=5.5"], tmp_path, ENTRY_STARTUP)
    assert code == 0 and (tmp_path / "r.nc").is_file()
    assert {"numba", "xarray"} <= mods
    assert {m for m in mods if m.startswith(("dask", "distributed", "matplotlib",
                                               "scipy.integrate"))} == set()
    code, mods = _startup_modules(["replay", "--data", str(killifish_data), "--t-final", "1",
                                 "-o", str(tmp_path / "p.nc")], tmp_path, ENTRY_STARTUP)
    assert code == 0 and (tmp_path / "p.nc").is_file()
    assert {m for m in mods if m.startswith(("dask", "distributed", "matplotlib"))} == set()


def test_a_run_with_dask_hidden_writes_what_an_in_process_run_writes(tmp_path):
    """The console script's output (dask hidden from xarray) is the in-process output (dask
    seen), every variable, attribute and encoding, but the wall time."""
    import subprocess
    import sys
    args = ["run", str(_scene(tmp_path)), "--set", "protocol.t_final=1.5"]
    entry = "import sys; from vertexpulse._entry import main; sys.exit(main())"
    proc = subprocess.run([sys.executable, "-c", entry, *args, "-o", str(tmp_path / "a.nc")],
                          capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert main([*args, "-o", str(tmp_path / "b.nc")]) == 0
    with xr.open_dataset(tmp_path / "a.nc") as a, xr.open_dataset(tmp_path / "b.nc") as b:
        for ds in (a, b):
            ds.attrs.pop("wall_time_s")
        assert a.identical(b)
        for name in a.variables:
            ea, eb = (dict(ds[name].encoding) for ds in (a, b))
            ea.pop("source", None), eb.pop("source", None)      # the files' own names
            np.testing.assert_equal(ea, eb, err_msg=name)        # (a NaN _FillValue each)


def test_dask_is_hidden_only_before_xarray_is_imported():
    """xarray asks whether dask is installed once, at its import: once it is imported (as in
    this process), :func:`~vertexpulse.cli._hide_dask` changes nothing."""
    import sys
    from vertexpulse.cli import _hide_dask
    before = sys.modules.get("dask", "absent")
    _hide_dask()
    assert sys.modules.get("dask", "absent") is before


def test_a_reference_driven_below_zero_stops_the_run_with_exit_1(tmp_path, capsys):
    """A negative expansion rate drives every P0 through zero (m_P = -2 from t_relax = 1: P0 = 0
    at t = 1.5): the run stops at the first output where one is not positive, naming the cell
    and the time, and keeps what it computed; before, it ended "success"."""
    out = tmp_path / "neg.nc"
    code = main(["run", str(_scene(tmp_path)), "-o", str(out), "--set", "expansion.m_P=-2.0",
                 "--set", "protocol.t_final=2.0"])
    err = capsys.readouterr().err
    assert code == 1
    assert "the reference P0 of cell" in err and "must stay positive" in err
    with xr.open_dataset(out) as ds:
        assert ds.attrs["status"] == "failed"
        assert float(ds["P0"].min()) > 0 and ds.time.values[-1] < 2.0
