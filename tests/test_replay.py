"""Replays of tracked tissues on the sphere: synthetic tracks made by the model itself (no data
needed), the netCDF tracks route, --only-cell, the CLI, and the real killifish data when present.
"""

import dataclasses

import numpy as np
import pytest
import xarray as xr

from vertexpulse.cli import main
from vertexpulse.errors import SceneError
from vertexpulse.paper import (
    PAPER_PARAMETERS,
    REPLAY_OPTIONS,
    ReplayParameters,
    build_replay,
    replay,
    synthetic_tracks,
)
from vertexpulse.paper import load_killifish, read_tracks, write_tracks

from conftest import KILLIFISH

needs_data = pytest.mark.skipif(not KILLIFISH.is_dir(), reason="killifish data absent")


@pytest.fixture(scope="module")
def synth():
    """48-cell cap, R = 600 um, 3 perimeter pulses, 0..4 h, made with the paper's parameters."""
    return synthetic_tracks(t_final=4.0)


def test_replay_of_own_tracks_is_exact(synth):
    """The model replaying tracks it made itself scores E1 = E2 = 0 (to solver round-off), stays
    on the sphere within the drift target, and a wrong parameter is visible in E1."""
    traj, ds = replay(build_replay(synth, t_final=4.0))
    assert traj.success
    assert ds.attrs["E1"] < 1e-12 and ds.attrs["E2"] < 1e-12
    assert ds.attrs["E_frames"] == "1..20"
    assert ds.attrs["max_constraint_drift"] < 1e-8          # issue target with IDA
    wrong = dataclasses.replace(PAPER_PARAMETERS, K_P=2 * PAPER_PARAMETERS.K_P)
    _, ds2 = replay(build_replay(synth, wrong, t_final=4.0))
    assert ds2.attrs["E1"] > 1e-7 and ds2.attrs["E2"] > 1e-8


def test_replay_dataset_layout(synth):
    rep = build_replay(synth, t_final=4.0)
    _, ds = replay(rep)
    n_t, n_c, n_v = 21, synth.n_cells, synth.n_vertices
    assert ds["position"].shape == (n_t, n_v, 3)
    assert ds["area"].shape == ds["measured_area"].shape == (n_t, n_c)
    # prescribed vertices follow the data exactly; modelled cells carry A0, others NaN
    pv = synth.prescribed
    np.testing.assert_array_equal(ds["position"].values[:, pv], synth.positions[:n_t, pv])
    mod = ds["modelled"].values.astype(bool)
    assert np.isfinite(ds["A0"].values[:, mod]).all() and np.isnan(ds["A0"].values[:, ~mod]).all()
    # A0 grows by m_A A0(0) per hour plus plasticity: never below its start on average
    assert (np.nanmean(ds["A0"].values[-1] / ds["A0"].values[0]) > 1.0)
    assert int(ds["pulsing"].sum()) == 3
    assert set(rep.cells) == set(np.flatnonzero(mod))


def test_tracks_file_route_equals_in_memory(synth, tmp_path):
    path = write_tracks(synth, tmp_path / "synth.nc")
    back = read_tracks(path)
    np.testing.assert_array_equal(back.positions, synth.positions)
    _, a = replay(build_replay(synth, t_final=2.0, pulse_table=synth.pulses["perimeter"]))
    _, b = replay(build_replay(back, t_final=2.0, pulse_table=synth.pulses["perimeter"]))
    np.testing.assert_allclose(b["position"].values, a["position"].values, rtol=0, atol=1e-9)


def test_only_cell_frees_that_cell_alone(synth):
    c = int(synth.pulses["perimeter"]["cell"][0])
    rep = build_replay(synth, t_final=4.0, only_cell=c)
    own = set(synth.cells[c].tolist()) - set(synth.prescribed.tolist())
    assert set(rep.free.tolist()) == own
    # the model holds exactly the cells that touch a free vertex
    touching = {k for k, cyc in enumerate(synth.cells) if own & set(cyc.tolist())}
    assert set(rep.cells.tolist()) == touching
    traj, ds = replay(rep)
    assert traj.success and ds.attrs["E1"] < 1e-6       # the rest follows the data


@pytest.mark.parametrize("kw, match", [
    (dict(only_cell=10_000), "no such cell"),
    (dict(t_final=99.0), "outside the tracked frames"),
    (dict(free="everything"), "free must be one of"),
])
def test_bad_replay_requests(synth, kw, match):
    with pytest.raises(SceneError, match=match):
        build_replay(synth, **{"t_final": 4.0, **kw})


def test_only_cell_on_a_border_cell_is_refused(synth):
    c = int(synth.border_cells[0])
    with pytest.raises(SceneError, match="border cell"):
        build_replay(synth, t_final=4.0, only_cell=c)


def test_bad_parameters():
    with pytest.raises(SceneError, match="K_P"):
        ReplayParameters(K_P=-1.0)
    with pytest.raises(SceneError, match="activity"):
        ReplayParameters(activity="apical")


def test_medial_activity_differs_from_perimeter(synth):
    """The same pulse table driving A0 instead of P0 gives another (worse) replay of tracks made
    with perimeter pulses."""
    med = dataclasses.replace(PAPER_PARAMETERS, activity="medial")
    _, ds = replay(build_replay(synth, med, t_final=4.0))
    assert ds.attrs["E1"] + ds.attrs["E2"] > 1e-6


def test_cli_replay_and_plot(synth, tmp_path, capsys):
    tracks = write_tracks(synth, tmp_path / "synth.nc")
    table = tmp_path / "pulses.txt"
    np.savetxt(table, np.array([list(r) for r in synth.pulses["perimeter"].tolist()], float),
               fmt="%g")
    out = tmp_path / "replay.nc"
    rc = main(["killifish", "replay", "--data", str(tracks), "--pulses", str(table),
               "--t-final", "4", "-o", str(out)])
    text = capsys.readouterr().out
    assert rc == 0 and "E1 = " in text and "E2 = " in text
    with xr.open_dataset(out) as ds:
        assert ds.attrs["E1"] < 1e-12 and ds.attrs["status"] == "success"
    assert main(["killifish", "plot", str(out), "-o", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 10_000


def test_cli_bad_data_one_error_no_output(tmp_path, capsys):
    out = tmp_path / "x.nc"
    rc = main(["killifish", "replay", "--data", str(tmp_path / "nowhere"), "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "nowhere" in err
    assert not out.exists()
    rc = main(["killifish", "plot", str(tmp_path / "missing.nc")])
    assert rc == 2


@needs_data
def test_killifish_replays():
    """Real data: the paper's final model with every inner vertex free collapses the edge between
    vertices 21 and 0 of cell 7 at t = 7.13 h (no T1 transitions in the model); E1, E2 are then
    scored on frames 1..36. With the pulsing cells' vertices following the data (the paper's
    first-stage setup) it runs to 11 h."""
    tracked = load_killifish(KILLIFISH)
    traj, ds = replay(build_replay(tracked))
    assert traj.status == "failed" and "cell 7" in traj.message
    assert abs(traj.times[-1] - 7.1) < 0.2
    assert ds.attrs["E_frames"] == "1..36"
    assert 0.005 < ds.attrs["E1"] < 0.02 and 0.001 < ds.attrs["E2"] < 0.004
    assert ds.attrs["max_constraint_drift"] < 2e-8
    traj, ds = replay(build_replay(tracked, free="passive"), REPLAY_OPTIONS)
    assert traj.success and ds.attrs["E_frames"] == "1..55"
    np.testing.assert_allclose([ds.attrs["E1"], ds.attrs["E2"]], [4.0824e-3, 6.588e-4],
                               rtol=1e-3)
