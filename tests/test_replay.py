"""Replays of tracked tissues on the sphere: synthetic tracks made by the model itself (no data
needed; a determinism check), tracks made by explicit Euler with another K_P (a score that is not
zero and converges as Euler's dt is refined), the netCDF tracks route, --only-cell, the CLI, and
the real killifish data when present (the ``killifish_data`` fixture of conftest.py).
"""

import dataclasses

import numpy as np
import pytest
import xarray as xr

from vertexpulse.cli import main
from vertexpulse.errors import ReplayError
from vertexpulse.paper import (
    PAPER_PARAMETERS,
    REPLAY_OPTIONS,
    ReplayParameters,
    build_replay,
    replay,
    synthetic_tracks,
)
from vertexpulse.paper import load_killifish, read_tracks, write_tracks
from vertexpulse.solve import SolverOptions

from conftest import DATA_ENV, killifish_lookup, repository_root


@pytest.fixture(scope="module")
def synth():
    """48-cell cap, R = 600 um, 3 perimeter pulses, 0..4 h, made with the paper's parameters."""
    return synthetic_tracks(t_final=4.0)


def test_replay_of_own_tracks_is_deterministic(synth):
    """Determinism check: the replay of tracks made by the same model, parameters and integrator
    (IDA, :data:`REPLAY_OPTIONS`) repeats the generating run, so E1 = E2 = 0 to round-off. It
    fails only if a replay is not reproducible or builds another model than the generating one;
    it says nothing about accuracy (see the Euler tracks below). The run stays on the sphere
    within the drift target, and a wrong parameter is visible in E1."""
    traj, ds = replay(build_replay(synth, t_final=4.0))
    assert traj.success
    assert ds.attrs["E1"] < 1e-12 and ds.attrs["E2"] < 1e-12
    assert ds.attrs["E_frames"] == "1..20"
    assert ds.attrs["max_constraint_drift"] < 1e-8          # issue target with IDA
    wrong = dataclasses.replace(PAPER_PARAMETERS, K_P=2 * PAPER_PARAMETERS.K_P)
    _, ds2 = replay(build_replay(synth, wrong, t_final=4.0))
    assert ds2.attrs["E1"] > 1e-7 and ds2.attrs["E2"] > 1e-8


# ------------------------------------------------------------------------------------------------
# tracks made by another integrator and other parameters: a replay score that is not zero by
# construction, and converges as the tracks' integrator is refined
# ------------------------------------------------------------------------------------------------
#: parameters the tracks below are made with: the replay's (the paper's) but K_P 20 % higher
EULER_TRUTH = dataclasses.replace(PAPER_PARAMETERS, K_P=1.2 * PAPER_PARAMETERS.K_P)
#: tight reference for the tracks: SciPy's DOP853 (independent of SUNDIALS) at rtol 1e-10; IDA at
#: rtol 1e-8 and 1e-9 gives the same E1 to 1e-7 relative on the fast case
REFERENCE_OPTIONS = SolverOptions(method="scipy-dop853", rtol=1e-10, atol=1e-10)


def _scores_of_tracks(dts, *, n_cells, t_final):
    """Replay scores of tracks that another integrator made with other parameters.

    Tracks are made by :func:`synthetic_tracks` (same cap, pulses and border motion for every
    run: seed 0) with :data:`EULER_TRUTH`, by explicit Euler at each ``dt`` (projected onto the
    sphere after every step) and by :data:`REFERENCE_OPTIONS`; each is replayed with the
    default IDA (:data:`REPLAY_OPTIONS`) and :data:`PAPER_PARAMETERS`.

    Returns
    -------
    euler : ndarray, shape (len(dts), 2)
        ``(E1, E2)`` of the replays of the Euler tracks, in the order of ``dts``.
    reference : ndarray, shape (2,)
        ``(E1, E2)`` of the replay of the reference tracks.
    """
    def score(options):
        tracks = synthetic_tracks(EULER_TRUTH, n_cells=n_cells, t_final=t_final, options=options)
        traj, ds = replay(build_replay(tracks, t_final=t_final))
        assert traj.success, traj.message
        return ds.attrs["E1"], ds.attrs["E2"]

    euler = np.array([score(SolverOptions(method="euler", dt=dt)) for dt in dts])
    return euler, np.array(score(REFERENCE_OPTIONS))


def _assert_first_order(euler, reference, *, error_ratio, difference_ratio, richardson_rtol):
    """The scores of Euler tracks at ``dt`` halved down the rows converge at first order to the
    reference: ``E(dt) = E* + a dt + b dt**2 + O(dt**3)`` (Euler's global error is ``O(dt)`` and
    E1, E2 are quadratic in it), so each halving of ``dt`` halves the distance to ``E*`` and the
    successive differences, and the two-step Richardson extrapolation of the last three,
    ``R1(h) = 2 E(h) - E(2h)``, ``R2 = (4 R1(h) - R1(2h)) / 3``, leaves ``O(dt**3)``."""
    error = reference - euler                                   # (n_dt, 2)
    ratios = error[:-1] / error[1:]
    assert np.all((error_ratio[0] < ratios) & (ratios < error_ratio[1])), ratios
    diff = np.diff(euler, axis=0)
    d_ratios = diff[:-1] / diff[1:]
    assert np.all((difference_ratio[0] < d_ratios) & (d_ratios < difference_ratio[1])), d_ratios
    r1_h, r1_2h = 2 * euler[-1] - euler[-2], 2 * euler[-2] - euler[-3]
    r2 = (4 * r1_h - r1_2h) / 3
    np.testing.assert_allclose(r2, reference, rtol=richardson_rtol, atol=0)


@pytest.fixture(scope="module")
def euler_scores():
    """Fast case (about 12 s): a cap of 40 seeds (30 cells, 15 inner; R = 600 um), 3 perimeter
    pulses from t = 0.2 h, 0..2 h (11 frames); Euler dt = 0.005, 0.0025, 0.00125 h (the stability
    limit 2/lambda_max is 0.029 h; at dt = 0.01, 0.02 h the scores are not yet asymptotic)."""
    return _scores_of_tracks((0.005, 0.0025, 0.00125), n_cells=40, t_final=2.0)


def test_replay_of_euler_tracks_scores_above_zero(euler_scores):
    """Tracks made by another integrator with another K_P score well above round-off (the
    determinism check's bound is 1e-12): measured E1 = 1.80e-5, 1.87e-5, 1.91e-5 (Euler, dt
    halved), 1.955e-5 (DOP853); E2 = 2.21e-6, 2.35e-6, 2.42e-6, 2.502e-6."""
    euler, reference = euler_scores
    assert np.all(euler[:, 0] > 1e-6) and np.all(euler[:, 1] > 1e-7), euler
    assert reference[0] > 1e-6 and reference[1] > 1e-7, reference


def test_replay_of_euler_tracks_converges_at_first_order(euler_scores):
    """E1, E2 of the Euler tracks converge at first order in dt to those of the DOP853 tracks.

    Measured: distance to the reference halves per halving of dt, ratios 1.90, 1.95 (E1), 1.89,
    1.95 (E2), asserted in (1.8, 2.2); successive differences shrink by 1.85 (E1), 1.83 (E2),
    asserted in (1.6, 2.4); first-order Richardson misses the reference by 1.0e-3 (E1), 1.7e-3
    (E2) relative, second-order by 1.1e-6 and 1.2e-6, asserted below 2e-5.
    """
    _assert_first_order(*euler_scores, error_ratio=(1.8, 2.2), difference_ratio=(1.6, 2.4),
                        richardson_rtol=2e-5)


@pytest.mark.slow
def test_replay_of_euler_tracks_converges_at_first_order_long():
    """The same on the default cap of 60 seeds (48 cells, 25 inner), 3 pulses, 0..4 h, Euler
    dt = 0.005 .. 0.000625 h (25-45 s).

    Measured: E1 = 2.21e-6 .. 2.389e-6 (Euler), 2.417e-6 (DOP853); E2 = 4.16e-7 .. 4.64e-7,
    4.715e-7; distance ratios 1.89, 1.95, 1.97 (E1), 1.88, 1.94, 1.97 (E2); difference ratios
    1.83, 1.92 (E1), 1.81, 1.92 (E2); second-order Richardson -2.8e-5 (E1), -3.3e-5 (E2)
    relative (first-order -3.2e-4, -4.7e-4), asserted below 1e-4.
    """
    _assert_first_order(*_scores_of_tracks((0.005, 0.0025, 0.00125, 0.000625), n_cells=60,
                                           t_final=4.0),
                        error_ratio=(1.8, 2.2), difference_ratio=(1.6, 2.4), richardson_rtol=1e-4)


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
    with pytest.raises(ReplayError, match=match):
        build_replay(synth, **{"t_final": 4.0, **kw})


def test_only_cell_on_a_border_cell_is_refused(synth):
    c = int(synth.border_cells[0])
    with pytest.raises(ReplayError, match="border cell"):
        build_replay(synth, t_final=4.0, only_cell=c)


def test_bad_parameters():
    with pytest.raises(ReplayError, match="K_P"):
        ReplayParameters(K_P=-1.0)
    with pytest.raises(ReplayError, match="activity"):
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


def test_killifish_lookup_rules(tmp_path):
    """The data lookup of conftest.py: the environment variable wins (a missing folder is a
    usage error, an empty value means no data), else ../shared/data/killifish beside the root."""
    root = tmp_path / "checkout"
    root.mkdir()
    default = tmp_path / "shared" / "data" / "killifish"
    assert killifish_lookup({}, root)[0] is None                       # absent: skip
    default.mkdir(parents=True)
    assert killifish_lookup({}, root)[0] == default
    assert killifish_lookup({DATA_ENV: ""}, root)[0] is None           # "" = no data
    other = tmp_path / "elsewhere"
    other.mkdir()
    assert killifish_lookup({DATA_ENV: str(other)}, root)[0] == other
    with pytest.raises(pytest.UsageError, match="no such folder"):
        killifish_lookup({DATA_ENV: str(tmp_path / "nowhere")}, root)
    # this checkout: the repository root holds pyproject.toml
    assert (repository_root() / "pyproject.toml").is_file()


@pytest.mark.data
def test_killifish_replays(killifish_data):
    """Real data: the paper's final model with every inner vertex free swaps the edge between
    vertices 21 and 0 (cells 7 and 14 lose it, 8 and 17 gain it) at t = 7.09 h, a T1 located by
    IDA, and runs to 11 h (without T1s it stopped there: the edge collapsed). With the pulsing
    cells' vertices following the data (the paper's first-stage setup) it runs to 11 h."""
    tracked = load_killifish(killifish_data)
    traj, ds = replay(build_replay(tracked))
    assert traj.success, traj.message
    m = traj.model
    (ev,) = [e.named(m.vertex_ids, m.cell_ids) for e in traj.t1_events]
    assert set(ev.vertices) == {21, 0}
    assert set(ev.cells[:2]) == {7, 14} and set(ev.cells[2:]) == {8, 17}
    assert abs(ev.time - 7.09) < 0.05
    assert ds.attrs["E_frames"] == "1..55"
    assert ds.attrs["max_constraint_drift"] < 2e-8
    traj, ds = replay(build_replay(tracked, free="passive"), REPLAY_OPTIONS)
    assert traj.success and ds.attrs["E_frames"] == "1..55"
    np.testing.assert_allclose([ds.attrs["E1"], ds.attrs["E2"]], [4.0824e-3, 6.588e-4],
                               rtol=1e-3)
