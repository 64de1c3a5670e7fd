"""Every study's --quick variant runs from its README command and writes what it says (all with
--run-slow: ~10-30 s each; each names its quick equivalent)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

STUDIES = Path(__file__).resolve().parents[1] / "studies"


def _run(script, *args):
    res = subprocess.run([sys.executable, str(STUDIES / script), *map(str, args)],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout


# ~15 s; quick equivalents: tests/test_dynamics.py (Euler converges at order one, CVODE lies
# within the Euler error, BDF agrees with Adams: the accuracy this study charts)
@pytest.mark.slow
def test_work_precision_quick(tmp_path):
    _run("work_precision/run.py", "--quick", "--out", tmp_path)
    _run("work_precision/plot.py", tmp_path / "results_quick.nc")
    with xr.open_dataset(tmp_path / "results_quick.nc") as ds:
        assert (ds.status.values == "success").all()
        # the DOP853 cross-check of the reference agrees to far below the errors charted
        assert (ds.reference_dop853_position.values < 1e-8).all()
        euler = np.char.startswith(ds.method.values.astype(str), "euler")
        e = ds.err_position.values[euler]
        assert np.all(np.diff(e[:3]) < 0)            # Euler error falls with dt
    for name in ("wp_medial.png", "wp_perimeter.png", "tables.md"):
        assert (tmp_path / name).stat().st_size > 0


# ~9 s; quick equivalents: tests/test_euler_guard.py (the step limit 2/lambda_max and the warning
# in force during the run)
@pytest.mark.slow
def test_stability_quick(tmp_path):
    _run("stability/run.py", "--quick", "--out", tmp_path)
    _run("stability/plot.py", tmp_path / "results_quick.nc")
    with xr.open_dataset(tmp_path / "results_quick.nc") as ds:
        # the measured limit sits within 10% of 2/lambda_max; it blows up only above it
        assert np.all(np.abs(ds.dt_correct / ds.dt_predicted - 1) < 0.1)
        assert np.all(ds.dt_blowup > ds.dt_correct)
        assert (ds.cvode_status.values == "success").all()
    assert (tmp_path / "stability.png").stat().st_size > 0


@pytest.fixture(scope="module")
def pj_quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("plasticity")
    _run("plasticity/run.py", "--quick", "--out", out)
    return out


# ~28 s with the shared pj_quick sweep; the sweep engine is tested quickly in test_sweep.py
@pytest.mark.slow
def test_nonlinear_quick(pj_quick, tmp_path):
    maps = pj_quick / "sweep" / "maps.nc"
    _run("nonlinear/plot.py", maps, "--out", tmp_path)
    with xr.open_dataset(maps) as m:
        assert dict(m.sizes) == {"tissue": 2, "p": 2, "j": 2, "case": 3, "activity": 2,
                                 "target": 4}
        none = m.sel(tissue="voronoi", case="none", j=0.1)
        assert (none.sel(activity="medial").mean_Q_final > 0).all()      # medial elongates
        assert (none.sel(activity="perimeter").mean_Q_final < 0).all()   # perimeter rounds
        assert (m.degenerate.sel(j=0.0).astype(str) != "").all()         # j = 0 is flagged
        assert (m.degenerate.sel(j=0.1).astype(str) == "").all()
    assert (tmp_path / "nonlinear_voronoi.png").stat().st_size > 0


# shares the ~21 s pj_quick sweep; the sweep engine is tested quickly in test_sweep.py
@pytest.mark.slow
def test_plasticity_quick(pj_quick, tmp_path):
    _run("plasticity/plot.py", "--maps", pj_quick / "sweep" / "maps.nc", "--evolution",
         pj_quick / "evolution.nc", "--out", tmp_path)
    with xr.open_dataset(pj_quick / "evolution.nc") as ev:
        assert (ev.status.values == "success").all()
        r = ev.R.sel(activity="perimeter").isel(point=0)
        # area plasticity increases the perimeter-driven contraction, perimeter plasticity
        # (the active parameter) gives it back
        assert r.sel(case="nu_A").values[-1] > r.sel(case="none").values[-1] > \
            r.sel(case="nu_P").values[-1]
    for name in ("plasticity_maps.png", "plasticity_evolution.png", "tables.md"):
        assert (tmp_path / name).stat().st_size > 0


# ~14 s; quick equivalents: tests/test_sphere_model.py (the same solvers and drift checks)
@pytest.mark.slow
def test_sphere_quick(tmp_path):
    _run("sphere/run.py", "--quick", "--out", tmp_path)
    _run("sphere/plot.py", tmp_path / "results_quick.nc")
    with xr.open_dataset(tmp_path / "results_quick.nc") as ds:
        assert (ds.status.values == "success").all()
        # projecting methods return outputs on the sphere to round-off
        for m in ("ida-project", "cvode-bdf", "euler"):
            if m in ds.method.values:
                assert float(ds.drift_out.sel({"method": m}).max()) < 1e-12
        # every adaptive method keeps the drift before projection near its tolerance
        assert float(ds.max_drift.sel({"method": "ida-stabilise"}).max()) < 1e-5
    for name in ("sphere_work_precision_quick.png", "sphere_time_quick.png"):
        assert (tmp_path / name).stat().st_size > 0


# ~12 s; quick equivalents: tests/test_t1_events.py (the located T1 time converges with rtol,
# Euler's is first order in dt: the claims of this study, on the same kind of scene)
@pytest.mark.slow
def test_t1_quick(tmp_path):
    """The T1 study's planar scene (studies/examples/t1.toml) makes its three T1s at every
    tolerance of the quick ladder; the located first T1 time is closer to the rtol-1e-10
    reference at rtol 1e-7 than at 1e-5 (measured -6.6e-6 and -1.2e-7 for BDF), and Euler's
    first T1 lands within 2 dt of it (a step-end detection)."""
    _run("t1/run.py", "--quick", "--out", tmp_path)
    with xr.open_dataset(tmp_path / "results_quick.nc") as ds:
        assert (ds.n_t1_rtol.values == 3).all()
        err = np.abs(ds.t1_time_rtol.sel(solver_method="cvode-bdf").values[:, 0]
                     - ds.t_ref.values[0])
        assert err[1] < 0.1 * err[0] and err[1] < 1e-6
        for dt in ds.dt.values:
            assert abs(float(ds.t1_time_dt.sel(dt=dt).values[0]) - ds.t_ref.values[0]) < 2 * dt
    assert (tmp_path / "tables_quick.md").stat().st_size > 0
