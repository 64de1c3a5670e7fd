"""Sweeps: grids of points, one task and one atomic netCDF per point (on dask, or on the local
pool), resume from disk, failed points recorded, and one combined dataset with the swept keys as
coordinates.

One LocalCluster of 2 single-threaded worker processes, and one LocalPool of 2 workers, are
shared by the module. Task functions used by the workers live at module level here (the workers
import this module by name).
"""

import functools
import os
import signal
import subprocess
import sys
import textwrap
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from vertexpulse.errors import SceneError
from vertexpulse.app import run_scene
from vertexpulse.app import resolve
from vertexpulse.app import (
    Point,
    apply_params,
    combine,
    expand_grid,
    load_sweep,
    run_point,
    run_points,
    scene_task,
)
from vertexpulse.cli import make_parser

HERE = Path(__file__).resolve().parent
BASE = resolve({"tissue": {"kind": "hexagonal", "cells": 48},
                "protocol": {"t_relax": 0.5, "t_final": 1.0, "output_dt": 0.5},
                "activity": {"cells": [3], "alpha_P": 0.5}})
PRODUCT = {"mechanics.K_P": [1.0, 0.5], "mechanics.J": [0.05, 0.1]}
ZIP = {"activity.cells": [3, 10]}
N = 8


# ------------------------------------------------------------------------------------------------
# tasks run by the workers
# ------------------------------------------------------------------------------------------------
def counting_task(point, base_scene, calls, delay=0.0):
    """scene_task, leaving one marker file per call in ``calls`` (and sleeping first)."""
    Path(calls, f"{point.index:05d}-{uuid.uuid4().hex}").touch()
    if delay:
        time.sleep(delay)
    return scene_task(point, base_scene)


def failing_task(point, base_scene, bad):
    if point.index == bad:
        raise RuntimeError("injected failure")
    return scene_task(point, base_scene)


def dying_task(point, base_scene, marker, victim, calls):
    """The worker that first runs point ``victim`` dies in the middle of it."""
    Path(calls, f"{point.index:05d}-{uuid.uuid4().hex}").touch()
    if point.index == victim and not Path(marker).exists():
        Path(marker).touch()
        time.sleep(0.2)
        os._exit(1)
    time.sleep(0.2)
    return scene_task(point, base_scene)


def always_dying_task(point, base_scene, victim):
    """Every worker that runs point ``victim`` dies at once."""
    if point.index == victim:
        os._exit(7)
    return scene_task(point, base_scene)


def _calls(calls) -> dict:
    out: dict = {}
    for f in Path(calls).iterdir():
        i = int(f.name.split("-")[0])
        out[i] = out.get(i, 0) + 1
    return out


def _strip(ds):
    ds = ds.copy()
    ds.attrs = {}
    return ds


def _point_files(folder):
    return sorted(p.name for p in Path(folder).glob("point-*.nc"))


def _temp_files(folder):
    return sorted(p.name for p in Path(folder).iterdir() if p.name.startswith("."))


# ------------------------------------------------------------------------------------------------
# fixtures
# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0") as cluster, Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def pool():
    """A local pool of 2 workers shared by the module's pool tests (warm after the first)."""
    from vertexpulse.app import LocalPool

    with LocalPool(2) as p:
        yield p


@pytest.fixture(scope="module")
def points():
    return expand_grid(PRODUCT, ZIP)


@pytest.fixture(scope="module")
def reference(client, points, tmp_path_factory):
    """The uninterrupted sweep: (folder, combined dataset)."""
    out = tmp_path_factory.mktemp("reference")
    paths = run_points(points, functools.partial(scene_task, base_scene=BASE), out,
                       client=client, progress=False)
    assert [p.name for p in paths] == [p.filename for p in points]
    return out, combine(points, out)


# ------------------------------------------------------------------------------------------------
# grids
# ------------------------------------------------------------------------------------------------
def test_expand_grid_counts_values_and_keys():
    pts = expand_grid({"mechanics.K_P": [0.5, 1.0, 2.0], "mechanics.J": [0.0, 0.1]},
                      {"activity.cells": [3, 10], "tissue.seed": [1, 2]})
    assert len(pts) == 3 * 2 * 2
    assert [p.index for p in pts] == list(range(12))
    # product in key order, last product axis fastest, zipped axes innermost and together
    assert pts[0].params == {"mechanics.K_P": 0.5, "mechanics.J": 0.0, "activity.cells": 3,
                             "tissue.seed": 1}
    assert pts[1].params == {"mechanics.K_P": 0.5, "mechanics.J": 0.0, "activity.cells": 10,
                             "tissue.seed": 2}
    assert pts[2].params["mechanics.J"] == 0.1 and pts[2].params["activity.cells"] == 3
    assert pts[11].params == {"mechanics.K_P": 2.0, "mechanics.J": 0.1, "activity.cells": 10,
                              "tissue.seed": 2}
    assert [p.params["mechanics.K_P"] for p in pts] == [0.5] * 4 + [1.0] * 4 + [2.0] * 4
    assert all(p.zipped == ("activity.cells", "tissue.seed") for p in pts)
    # keys: distinct, stable across processes and versions, independent of key order
    keys = [p.key for p in pts]
    assert len(set(keys)) == 12 and all(len(k) == 12 for k in keys)
    assert Point(0, {"mechanics.K_P": 0.5}).key == "62fbb5536ed1"
    assert Point(7, {"b": 2, "a": [1, 2]}).key == Point(0, {"a": (1, 2), "b": np.int64(2)}).key
    assert Point(0, {"a": 1}).key != Point(0, {"a": 1.5}).key
    assert pts[5].filename == f"point-00005-{pts[5].key}.nc"
    assert len(expand_grid({}, {})) == 1 and expand_grid({}, {})[0].params == {}
    assert [p.params for p in expand_grid({}, {"x": [1, 2]})] == [{"x": 1}, {"x": 2}]


def test_expand_grid_rejects_bad_axes():
    with pytest.raises(ValueError, match=r"same length.*activity\.cells: 2, tissue\.seed: 3"):
        expand_grid({"mechanics.K_P": [1.0]}, {"activity.cells": [3, 10], "tissue.seed": [1, 2, 3]})
    with pytest.raises(ValueError, match="'mechanics.J' has no values"):
        expand_grid({"mechanics.J": []})
    with pytest.raises(ValueError, match="both product and zipped"):
        expand_grid({"a": [1]}, {"a": [1]})
    with pytest.raises(TypeError, match="sweep values"):
        expand_grid({"a": [object()]})
    # fifth audit: both were internal errors at the combine, after every point had run
    with pytest.raises(ValueError, match=r"axis 'tissue.seed' has the value 1 twice"):
        expand_grid({"tissue.seed": [1, 2, 1]})
    with pytest.raises(ValueError, match=r"the zipped axes have the row \{'a': 1, 'b': 3\} "
                                         r"twice"):
        expand_grid({}, {"a": [1, 1], "b": [3, 3]})
    with pytest.raises(ValueError, match=r"axis 'activity.cells' mixes list and number values "
                                         r"\(\[3, \[3, 4\]\]\).*e\.g\. \[3\] for 3"):
        expand_grid({}, {"activity.cells": [3, [3, 4]]})
    assert len(expand_grid({"a": [1, 1.5]}, {"b": [1, 2], "c": [3, 3]})) == 4   # distinct rows


# ------------------------------------------------------------------------------------------------
# sweeps on the cluster
# ------------------------------------------------------------------------------------------------
def test_sweep_on_two_workers(client, points, reference):
    assert len(client.scheduler_info()["workers"]) == 2
    out, ds = reference
    assert _point_files(out) == sorted(p.filename for p in points) and _temp_files(out) == []
    assert ds.cell_area.dims == ("mechanics.K_P", "mechanics.J", "zip", "time", "cell")
    assert dict(ds.sizes) == {"mechanics.K_P": 2, "mechanics.J": 2, "zip": 2, "time": 3,
                                   "cell": 48, "vertex": 96, "max_cell_vertices": 6,
                                   "spatial": 2, "segment": 2, "t1": 0, "t1_vertex": 2,
                                   "t1_cell_role": 4,
                                   "topology": 1, "corner": 6}
    assert ds["mechanics.K_P"].values.tolist() == [1.0, 0.5]
    assert ds["mechanics.J"].values.tolist() == [0.05, 0.1]
    assert ds["zip"].values.tolist() == [0, 1]
    assert ds["activity.cells"].dims == ("zip",)
    assert ds["activity.cells"].values.tolist() == [3, 10]
    assert ds["time"].values.tolist() == [0.0, 0.5, 1.0]
    assert (ds.status.values == "success").all()
    assert (ds.message.values == "reached the final time").all()
    assert ds.attrs["sweep_product"] == '["mechanics.K_P", "mechanics.J"]'
    assert ds.attrs["sweep_zip"] == '["activity.cells"]' and ds.attrs["sweep_points"] == 8
    assert ds.attrs["solver"] == "cvode-adams/gmres+none/dq" and "scene" not in ds.attrs
    for p in points:
        sel = {"mechanics.K_P": p.params["mechanics.K_P"], "mechanics.J": p.params["mechanics.J"],
               "zip": ZIP["activity.cells"].index(p.params["activity.cells"])}
        direct = run_scene(apply_params(BASE, p.params))[1]
        assert direct.attrs["status"] == "success"
        np.testing.assert_allclose(ds.cell_area.sel(sel).values, direct.cell_area.values,
                                   rtol=0, atol=1e-12)
        np.testing.assert_array_equal(ds.target.sel(sel).values, direct.target.values)
        # the point file is a run dataset tagged with its point
        with xr.open_dataset(out / p.filename) as f:
            assert float(f["mechanics.K_P"]) == p.params["mechanics.K_P"]
            assert int(f["activity.cells"]) == p.params["activity.cells"]
            assert f.attrs["sweep_point_index"] == p.index and f.attrs["sweep_point_key"] == p.key
    # the combined dataset survives a netCDF round trip (dotted names are valid netCDF names)
    from vertexpulse.io import read_dataset, write_dataset

    back = read_dataset(write_dataset(ds, out.parent / "combined-roundtrip.nc"))
    np.testing.assert_array_equal(back.cell_area.values, ds.cell_area.values)
    assert back["mechanics.K_P"].values.tolist() == [1.0, 0.5]


@pytest.mark.parametrize("bad", [0, 5])
def test_failed_point_is_recorded(client, points, reference, tmp_path, bad):
    task = functools.partial(failing_task, base_scene=BASE, bad=bad)
    run_points(points, task, tmp_path, client=client, progress=False)
    ds = combine(points, tmp_path)
    p = points[bad]
    sel = {"mechanics.K_P": p.params["mechanics.K_P"], "mechanics.J": p.params["mechanics.J"],
           "zip": ZIP["activity.cells"].index(p.params["activity.cells"])}
    assert ds.status.sel(sel).item() == "failed"
    msg = ds.message.sel(sel).item()
    assert msg.startswith("RuntimeError: injected failure (point ")
    assert f"mechanics.K_P={p.params['mechanics.K_P']!r}" in msg and "activity.cells=" in msg
    assert (ds.status.values == "success").sum() == N - 1
    assert np.isnan(ds.cell_area.sel(sel).values).all() and ds.cell_area.sel(sel).size == 3 * 48
    ref = reference[1]
    others = ds.status == "success"
    np.testing.assert_array_equal(ds.cell_area.where(others).values,
                                  ref.cell_area.where(others).values)
    assert ds.cell_area.dims == ref.cell_area.dims
    with xr.open_dataset(tmp_path / p.filename) as f:
        assert "RuntimeError: injected failure" in f.attrs["traceback"]
    # a failed point is on disk: running again recomputes nothing
    before = {f.name: f.stat().st_mtime_ns for f in tmp_path.glob("point-*.nc")}
    run_points(points, task, tmp_path, client=client, progress=False)
    assert {f.name: f.stat().st_mtime_ns for f in tmp_path.glob("point-*.nc")} == before


def test_resume_after_a_partial_run(client, points, reference, tmp_path):
    out, calls = tmp_path / "points", tmp_path / "calls"
    calls.mkdir()
    task = functools.partial(counting_task, base_scene=BASE, calls=str(calls))
    run_points(points[:3], task, out, client=client, progress=False)     # "interrupted" here
    assert _calls(calls) == {0: 1, 1: 1, 2: 1}
    before = {f.name: f.stat().st_mtime_ns for f in out.glob("point-*.nc")}
    assert len(before) == 3
    # what a killed writer leaves: a temporary file; and a file that does not open
    (out / f".{points[4].filename}.abc123.tmp.nc").write_bytes(b"partial")
    (out / points[5].filename).write_bytes(b"not netCDF")
    run_points(points, task, out, client=client, progress=False)
    assert _calls(calls) == {i: 1 for i in range(N)}           # nothing computed twice
    assert all((out / n).stat().st_mtime_ns == t for n, t in before.items())
    assert _point_files(out) == sorted(p.filename for p in points) and _temp_files(out) == []
    xr.testing.assert_identical(_strip(combine(points, out)), _strip(reference[1]))


# ~25 s (real processes, waits for workers to exit); quick equivalent:
# test_resume_after_a_partial_run
@pytest.mark.slow
def test_resume_after_killing_the_process(client, points, reference, tmp_path):
    import psutil

    out, calls = tmp_path / "points", tmp_path / "calls"
    calls.mkdir()
    code = textwrap.dedent(f"""
        import functools, sys
        sys.path.insert(0, {str(HERE)!r})
        from test_sweep import BASE, PRODUCT, ZIP, counting_task
        from vertexpulse.app import expand_grid, run_points
        if __name__ == "__main__":
            task = functools.partial(counting_task, base_scene=BASE, calls={str(calls)!r},
                                     delay=0.6)
            run_points(expand_grid(PRODUCT, ZIP), task, {str(out)!r}, n_workers=2,
                       progress=False)
            print("finished")
    """)
    log = open(tmp_path / "child.log", "w")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 60
        while not (out.exists() and _point_files(out)):
            assert proc.poll() is None, (tmp_path / "child.log").read_text()
            assert time.monotonic() < deadline, "no point written within 60 s"
            time.sleep(0.02)
        family = psutil.Process(proc.pid).children(recursive=True)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        # the worker processes notice their parent is gone and exit by themselves
        _, alive = psutil.wait_procs(family, timeout=20)
        assert alive == [], alive
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
    assert "finished" not in (tmp_path / "child.log").read_text()
    written = {f.name: f.stat().st_mtime_ns for f in out.glob("point-*.nc")}
    assert 1 <= len(written) < N, written
    calls_before = _calls(calls)
    run_points(points, functools.partial(counting_task, base_scene=BASE, calls=str(calls)), out,
               client=client, progress=False)
    after = _calls(calls)
    for p in points:
        if p.filename in written:   # already on disk: not run again, file untouched
            assert after[p.index] == calls_before[p.index]
            assert (out / p.filename).stat().st_mtime_ns == written[p.filename]
        else:
            assert after[p.index] == calls_before.get(p.index, 0) + 1
    assert _point_files(out) == sorted(p.filename for p in points) and _temp_files(out) == []
    xr.testing.assert_identical(_strip(combine(points, out)), _strip(reference[1]))


# ~7 s (a dask nanny restarts the worker); quick equivalent: the local pool's
# test_pool_worker_death_mid_task_is_retried, the same dying task
@pytest.mark.slow
def test_worker_death_mid_task_is_retried(client, points, reference, tmp_path):
    out, calls, marker = tmp_path / "points", tmp_path / "calls", tmp_path / "died"
    calls.mkdir()
    victim = 2
    task = functools.partial(dying_task, base_scene=BASE, marker=str(marker), victim=victim,
                             calls=str(calls))
    try:
        run_points(points, task, out, client=client, progress=False)
    finally:
        client.wait_for_workers(2, timeout=60)   # the nanny restarts the dead worker
    assert marker.exists()                       # the worker did die in the middle of the point
    n = _calls(calls)
    assert n[victim] == 2 and all(n[i] >= 1 for i in range(N))
    ds = combine(points, out)
    assert (ds.status.values == "success").all()
    assert _point_files(out) == sorted(p.filename for p in points) and _temp_files(out) == []
    xr.testing.assert_identical(_strip(ds), _strip(reference[1]))


# ------------------------------------------------------------------------------------------------
# sweeps on the local pool (the default without a client or a scheduler)
# ------------------------------------------------------------------------------------------------
# ~7 s (a pool of its own, every point file compared); quick equivalent: the pool tests below
# (test_pool_resume_after_a_partial_run: the pool's combined output identical to the cluster's)
@pytest.mark.slow
def test_pool_gives_what_the_cluster_gives(points, reference, tmp_path):
    """Without a client or a scheduler, a pool of its own (started and closed here)."""
    out = tmp_path / "points"
    paths = run_points(points, functools.partial(scene_task, base_scene=BASE), out,
                       n_workers=2, progress=False)
    assert [p.name for p in paths] == [p.filename for p in points]
    assert _point_files(out) == sorted(p.filename for p in points) and _temp_files(out) == []
    for p in points:      # every point file as the cluster wrote it (its data bit for bit)
        with xr.open_dataset(out / p.filename) as a, \
                xr.open_dataset(reference[0] / p.filename) as b:
            xr.testing.assert_identical(_strip(a.load()), _strip(b.load()))
    xr.testing.assert_identical(_strip(combine(points, out)), _strip(reference[1]))


def test_largest_first_order(points, tmp_path):
    """``cost`` orders the points to run (stable), after those on disk are left out."""
    class Recorder:
        def run(self, todo, task, out_dir, retries, bar):
            self.order = [p.index for p in todo]

    rec = Recorder()
    run_points(points, None, tmp_path, pool=rec, progress=False, cost=lambda p: p.index % 3)
    assert rec.order == [2, 5, 1, 4, 7, 0, 3, 6]            # cost 2, then 1, then 0
    run_points(points, None, tmp_path, pool=rec, progress=False)
    assert rec.order == list(range(N))


@pytest.mark.parametrize("bad", [0, 5])
def test_pool_failed_point_is_recorded(pool, points, reference, tmp_path, bad):
    task = functools.partial(failing_task, base_scene=BASE, bad=bad)
    run_points(points, task, tmp_path, pool=pool, progress=False)
    ds = combine(points, tmp_path)
    p = points[bad]
    sel = {"mechanics.K_P": p.params["mechanics.K_P"], "mechanics.J": p.params["mechanics.J"],
           "zip": ZIP["activity.cells"].index(p.params["activity.cells"])}
    assert ds.status.sel(sel).item() == "failed"
    assert ds.message.sel(sel).item().startswith("RuntimeError: injected failure (point ")
    assert (ds.status.values == "success").sum() == N - 1
    others = ds.status == "success"
    np.testing.assert_array_equal(ds.cell_area.where(others).values,
                                  reference[1].cell_area.where(others).values)


def test_pool_resume_after_a_partial_run(pool, points, reference, tmp_path):
    out, calls = tmp_path / "points", tmp_path / "calls"
    calls.mkdir()
    task = functools.partial(counting_task, base_scene=BASE, calls=str(calls))
    run_points(points[:3], task, out, pool=pool, progress=False)
    before = {f.name: f.stat().st_mtime_ns for f in out.glob("point-*.nc")}
    (out / f".{points[4].filename}.abc123.tmp.nc").write_bytes(b"partial")
    (out / points[5].filename).write_bytes(b"not netCDF")
    run_points(points, task, out, pool=pool, progress=False)
    assert _calls(calls) == {i: 1 for i in range(N)}
    assert all((out / n).stat().st_mtime_ns == t for n, t in before.items())
    assert _point_files(out) == sorted(p.filename for p in points) and _temp_files(out) == []
    xr.testing.assert_identical(_strip(combine(points, out)), _strip(reference[1]))


def test_pool_worker_death_mid_task_is_retried(pool, points, reference, tmp_path):
    out, calls, marker = tmp_path / "points", tmp_path / "calls", tmp_path / "died"
    calls.mkdir()
    victim = 2
    task = functools.partial(dying_task, base_scene=BASE, marker=str(marker), victim=victim,
                             calls=str(calls))
    run_points(points, task, out, pool=pool, progress=False)
    assert marker.exists()
    n = _calls(calls)
    assert n[victim] == 2 and all(n[i] == 1 for i in range(N) if i != victim)
    ds = combine(points, out)
    assert (ds.status.values == "success").all()
    assert _point_files(out) == sorted(p.filename for p in points) and _temp_files(out) == []
    xr.testing.assert_identical(_strip(ds), _strip(reference[1]))


def test_pool_gives_up_on_a_point_that_kills_every_worker(pool, points, tmp_path):
    from vertexpulse.app.sweep import ALLOWED_FAILURES

    victim = 6
    task = functools.partial(always_dying_task, base_scene=BASE, victim=victim)
    run_points(points, task, tmp_path, pool=pool, progress=False)
    ds = combine(points, tmp_path)
    p = points[victim]
    sel = {"mechanics.K_P": p.params["mechanics.K_P"], "mechanics.J": p.params["mechanics.J"],
           "zip": ZIP["activity.cells"].index(p.params["activity.cells"])}
    assert ds.status.sel(sel).item() == "failed"
    assert ds.message.sel(sel).item().startswith(
        f"KilledWorker: the worker process running the point died {ALLOWED_FAILURES + 1} "
        "times (exit code 7 the last time) (point 6: ")
    assert (ds.status.values == "success").sum() == N - 1


def test_pool_refuses_a_task_it_cannot_send(points, tmp_path):
    import pickle

    with pytest.raises((pickle.PicklingError, AttributeError, TypeError)):
        run_points(points, lambda p: scene_task(p, BASE), tmp_path, n_workers=2,
                   progress=False)
    assert _point_files(tmp_path) == []
    with pytest.raises(ValueError, match="local must be"):
        run_points(points, functools.partial(scene_task, base_scene=BASE), tmp_path,
                   local="threads")


# ------------------------------------------------------------------------------------------------
# combining without a cluster
# ------------------------------------------------------------------------------------------------
def test_combine_pads_ragged_points(tmp_path):
    """Points with different output times and segment counts are joined outer (NaN padding)."""
    pts = expand_grid({"protocol.t_relax": [0.5, 0.0, 0.25]})
    task = functools.partial(scene_task, base_scene=BASE)
    for p in pts:
        run_point(task, p, str(tmp_path))
    ds = combine(pts, tmp_path)
    assert ds["protocol.t_relax"].values.tolist() == [0.5, 0.0, 0.25]
    assert ds.time.values.tolist() == [0.0, 0.25, 0.5, 1.0]
    assert ds.sizes["segment"] == 2 and "segment" not in ds.coords
    steps = ds.segment_steps.values
    assert np.isnan(steps[1, 1]) and not np.isnan(steps[[0, 2]]).any()
    area = ds.cell_area.sel(time=0.25).values
    assert np.isnan(area[:2]).all() and not np.isnan(area[2]).any()
    direct = run_scene(apply_params(BASE, pts[2].params))[1]
    np.testing.assert_allclose(ds.cell_area.isel({"protocol.t_relax": 2}).values,
                               direct.cell_area.values, rtol=0, atol=1e-12)
    with pytest.raises(FileNotFoundError, match="has no file"):
        combine(expand_grid({"protocol.t_relax": [0.5, 0.75]}), tmp_path)
    with pytest.raises(ValueError, match="complete grid"):
        combine(pts[:1] + pts[:1], tmp_path)


# ------------------------------------------------------------------------------------------------
# scene sweep files and the command line
# ------------------------------------------------------------------------------------------------
BASE_TOML = """
[tissue]
kind = "hexagonal"
cells = 48
[protocol]
t_relax = 0.5
t_final = 1.0
output_dt = 0.5
"""
SWEEP_TOML = """
scene = "base.toml"
[base]
activity = {cells = [3], alpha_P = 0.5}
[product]
mechanics.K_P = [1.0, 0.5]
"mechanics.J" = [0.05, 0.1]
[zip]
"activity.cells" = [3, 10]
"""


def _parser():
    return make_parser()


def test_cli_sweep_runs_resumes_and_combines(client, reference, tmp_path, capsys):
    (tmp_path / "base.toml").write_text(BASE_TOML)
    (tmp_path / "study.toml").write_text(SWEEP_TOML)
    sweep = load_sweep(tmp_path / "study.toml")
    assert sweep.base == BASE and len(sweep.points) == N
    assert sweep.output == tmp_path / "study_points" and sweep.combined == tmp_path / "study.nc"
    argv = ["sweep", str(tmp_path / "study.toml"), "--scheduler", client.scheduler.address]
    args = _parser().parse_args(argv)
    assert args.func(args) == 0
    out = capsys.readouterr()
    assert f"wrote {(tmp_path / 'study.nc').resolve()}" in out.out
    assert "8 points, 0 already" in out.err
    with xr.open_dataset(tmp_path / "study.nc") as ds:
        assert ds.cell_area.dims == ("mechanics.K_P", "mechanics.J", "zip", "time", "cell")
        np.testing.assert_array_equal(ds.cell_area.values, reference[1].cell_area.values)
        assert (ds.status.values == "success").all()
    before = {f.name: f.stat().st_mtime_ns for f in (tmp_path / "study_points").glob("*.nc")}
    args = _parser().parse_args(argv + ["--no-combine"])
    assert args.func(args) == 0
    assert "8 points, 8 already" in capsys.readouterr().err
    assert {f.name: f.stat().st_mtime_ns
            for f in (tmp_path / "study_points").glob("*.nc")} == before
    # the output folder remembers its base scene: another base is refused, not mixed in
    (tmp_path / "base.toml").write_text(BASE_TOML.replace("t_final = 1.0", "t_final = 1.5"))
    args = _parser().parse_args(argv)
    with pytest.raises(SceneError, match="another base scene"):
        args.func(args)


@pytest.mark.parametrize("text, match", [
    ('[product]\n"mechanics.KP" = [1.0, 2.0]\n', r"point 0 \(mechanics.KP=1.0\).*unknown key "
                                                  r"'mechanics.KP'"),
    ('[product]\n"mechanics.K_P" = [1.0, -2.0]\n', r"point 1 .*mechanics.K_P must be >= 0"),
    ('[zip]\n"mechanics.J" = [0.1, 0.2]\n"tissue.seed" = [1]\n',
     r"same length.*mechanics.J: 2, tissue.seed: 1"),
    ('[product]\n"mechanics.J" = 0.1\n', r"\[product\] mechanics.J must be a non-empty list"),
    ('[product]\n"pulses.amplitude" = [1.0]\n', r"expected TABLE.KEY"),
    ('scenes = "x.toml"\n', r"unknown key\(s\) scenes"),
    ('scene = "missing.toml"\n', r"cannot read the scene"),
    ('[base]\nmechanics = {K_Q = 1.0}\n', r"\[base\]: unknown key 'mechanics.K_Q'"),
])
def test_bad_sweep_files_fail_before_running(tmp_path, text, match):
    (tmp_path / "bad.toml").write_text(text)
    args = _parser().parse_args(["sweep", str(tmp_path / "bad.toml"), "--workers", "1"])
    with pytest.raises(SceneError, match=match):
        args.func(args)
    assert not (tmp_path / "bad_points").exists()


def test_unreachable_scheduler_is_a_scene_error(tmp_path):
    import dask

    (tmp_path / "s.toml").write_text('[base]\ntissue = {kind = "hexagon"}\n'
                                     '[product]\n"mechanics.J" = [0.1]\n')
    args = _parser().parse_args(["sweep", str(tmp_path / "s.toml"),
                                 "--scheduler", "tcp://127.0.0.1:9"])
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        with pytest.raises(SceneError, match="--scheduler tcp://127.0.0.1:9: cannot connect"):
            args.func(args)


def test_cli_sweep_records_a_point_that_fails_in_its_scene(client, tmp_path, capsys):
    """Target cell 100 does not exist in a 48-cell tissue: those points fail inside their task
    (the tissue is built there), are recorded, and the sweep exits 1 with everything written."""
    (tmp_path / "s.toml").write_text(
        '[base]\ntissue = {kind = "hexagonal", cells = 48}\n'
        'protocol = {t_relax = 0.5, t_final = 1.0, output_dt = 0.5}\n'
        'activity = {alpha_P = 0.5}\n'
        '[product]\n"mechanics.K_P" = [1.0, 0.5]\n[zip]\n"activity.cells" = [3, 100]\n')
    args = _parser().parse_args(["sweep", str(tmp_path / "s.toml"),
                                 "--scheduler", client.scheduler.address])
    assert args.func(args) == 1
    assert "2 of 4 points failed" in capsys.readouterr().err
    with xr.open_dataset(tmp_path / "s.nc") as ds:
        assert ds.status.values.tolist() == [["success", "failed"], ["success", "failed"]]
        msg = ds.message.values[1, 1]
        assert msg.startswith("SceneError: activity.cells: cell 100 is out of range")
        assert "mechanics.K_P=0.5, activity.cells=100" in msg
        assert np.isnan(ds.cell_area.isel(zip=1).values).all()
        sweep = load_sweep(tmp_path / "s.toml")
        for i, kp in enumerate([1.0, 0.5]):
            direct = run_scene(apply_params(sweep.base, {"mechanics.K_P": kp,
                                                         "activity.cells": 3}))[1]
            np.testing.assert_allclose(ds.cell_area.isel({"mechanics.K_P": i, "zip": 0}).values,
                                       direct.cell_area.values, rtol=0, atol=1e-12)
