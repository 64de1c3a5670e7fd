"""The prescribed border between frames (issue 22): linear (the paper's authors) or the C2 cubic
spline through the frames, and the pulses' breakpoints integrated through.

The spline passes through every frame, is C2 across an interior frame (finite differences of
the velocity and the acceleration on both sides), is the linear motion for two frames and for
data on a straight line at constant speed, and drops the interior frames from the breakpoints,
so the driver does not restart there. A replay of synthetic tracks with either border, and with
the pulses integrated through, gives E1/E2 within a stated tolerance of the linear replay, with
fewer steps and segments.
"""

import numpy as np
import pytest
import xarray as xr

from vertexpulse.cli import main
from vertexpulse.errors import ParameterError, ReplayError
from vertexpulse.paper import build_replay, replay, synthetic_tracks, write_tracks
from vertexpulse.physics import PrescribedMotion, Protocol, Pulse

#: uneven frame times and a smooth, curved path of three vertices in 3-D (shape (F, 3, 3))
TIMES = np.array([0.0, 0.2, 0.45, 0.6, 0.8, 1.1, 1.3])


def _path(t):
    t = np.asarray(t, dtype=float)[:, None, None]
    base = np.arange(9.0).reshape(1, 3, 3)
    return base + np.sin(3.0 * t + base) + 0.5 * t ** 2


@pytest.fixture(scope="module")
def motions():
    pos = _path(TIMES)
    return (PrescribedMotion(TIMES, pos), PrescribedMotion(TIMES, pos, interpolation="cubic"))


def test_cubic_passes_through_every_frame(motions):
    lin, cub = motions
    for k, t in enumerate(TIMES):
        np.testing.assert_array_equal(cub(t), lin.positions[k])
        np.testing.assert_array_equal(lin(t), lin.positions[k])
    # held at the end frames outside them, as the linear motion
    np.testing.assert_array_equal(cub(-1.0), lin.positions[0])
    np.testing.assert_array_equal(cub(5.0), lin.positions[-1])


def _one_sided(m, t, side, d):
    """Velocity and acceleration at ``t`` from ``side`` (+1 / -1): finite differences on three
    points ``t + side * (d, 2 d, 3 d)``, extrapolated to ``t`` (second order in ``d``)."""
    r = [m(t + side * j * d) for j in (1, 2, 3)]
    rt = m(t)
    vel = side * (-3 * rt + 4 * r[0] - r[1]) / (2 * d)
    acc = (2 * rt - 5 * r[0] + 4 * r[1] - r[2]) / d ** 2
    return vel, acc


def test_cubic_is_c2_across_a_frame_and_linear_is_not(motions):
    """Velocity and acceleration from the left and the right of the interior frame t = 0.6
    agree to the finite differences' error for the spline (rel. 1e-5); the linear motion's
    velocity jumps there by O(1)."""
    lin, cub = motions
    t, d = TIMES[3], 1e-4
    vl, al = _one_sided(cub, t, -1, d)
    vr, ar = _one_sided(cub, t, +1, d)
    scale_v, scale_a = np.abs(vl).max(), np.abs(al).max()
    assert scale_v > 0.1 and scale_a > 0.1
    assert np.abs(vl - vr).max() < 1e-6 * scale_v
    assert np.abs(al - ar).max() < 1e-4 * scale_a
    wl, _ = _one_sided(lin, t, -1, d)
    wr, _ = _one_sided(lin, t, +1, d)
    assert np.abs(wl - wr).max() > 0.1 * np.abs(wl).max()


def test_cubic_equals_linear_on_two_frames_and_on_linear_data():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
    ts = np.array([0.0, 0.3, 0.35, 1.0, 1.7])
    pos = a[None] + ts[:, None, None] * b[None]
    probe = np.linspace(-0.2, 1.9, 97)
    for t_, p_ in ((ts, pos), (ts[[0, 3]], rng.normal(size=(2, 4, 3)))):
        lin = PrescribedMotion(t_, p_)
        cub = PrescribedMotion(t_, p_, interpolation="cubic")
        for t in probe:
            np.testing.assert_allclose(cub(t), lin(t), rtol=0, atol=1e-12)


def test_breakpoints_drop_the_interior_frames(motions):
    lin, cub = motions
    np.testing.assert_array_equal(lin.breakpoints(), TIMES)
    np.testing.assert_array_equal(cub.breakpoints(), TIMES[[0, -1]])
    assert cub.smooth and not lin.smooth
    with pytest.raises(ParameterError, match="interpolation"):
        PrescribedMotion(TIMES, _path(TIMES), interpolation="quadratic")
    with pytest.raises(ParameterError, match="shape"):
        PrescribedMotion(TIMES, _path(TIMES)[:-1])


def test_pulse_breakpoints_can_be_left_out():
    pulse = Pulse(0, "P", t0=0.3, duration=1.0, amplitude=0.4, fraction=0.3)
    on = Protocol(t_final=2.0, t_relax=0.1, nu_A=1.0, pulses=(pulse,))
    off = Protocol(t_final=2.0, t_relax=0.1, nu_A=1.0, pulses=(pulse,), pulse_breakpoints=False)
    np.testing.assert_allclose(on.breakpoints(), [0.1, 0.3, 0.6, 1.3])
    np.testing.assert_allclose(off.breakpoints(), [0.1])


# ------------------------------------------------------------------------------------------------
# replays of synthetic tracks
# ------------------------------------------------------------------------------------------------
#: |E1(option) - E1(linear)| and the same for E2 on noise-free synthetic tracks (the linear
#: replay repeats the generating run: E ~ 1e-22). Measured: cubic 1.0e-13 (E1), 3.3e-14 (E2);
#: cubic with the pulses through 2.4e-13, 7.7e-14; a 20 % wrong K_P gives E1 > 1e-7.
E_TOL = 1e-11


@pytest.fixture(scope="module")
def small():
    """22 modelled cells of a 30-cell cap, 3 perimeter pulses, frames every 0.2 h to 2.4 h."""
    return synthetic_tracks(n_cells=30, t_final=2.4)


@pytest.fixture(scope="module")
def linear_run(small):
    return replay(build_replay(small, t_final=2.4))


@pytest.mark.parametrize("kinks", ["restart", "through"])
def test_cubic_border_replay_scores_as_linear(small, linear_run, kinks):
    """The cubic border moves E1/E2 by less than :data:`E_TOL` on smooth synthetic tracks, with
    fewer steps (measured 695 -> 483 restarting at the pulses, 361 through them) and segments
    (21 -> 10 and 1)."""
    lt, lds = linear_run
    rep = build_replay(small, t_final=2.4, border="cubic", pulse_kinks=kinks)
    assert rep.model.motion.smooth
    traj, ds = replay(rep)
    assert traj.success and lt.success
    assert abs(ds.attrs["E1"] - lds.attrs["E1"]) < E_TOL
    assert abs(ds.attrs["E2"] - lds.attrs["E2"]) < E_TOL
    assert ds.attrs["border_interpolation"] == "cubic" and ds.attrs["pulse_kinks"] == kinks
    assert lds.attrs["border_interpolation"] == "linear"
    assert lds.attrs["pulse_kinks"] == "restart"
    assert traj.counters["steps"] < 0.8 * lt.counters["steps"]
    n_seg = {"restart": 10, "through": 1}[kinks]
    assert len(traj.segments) == n_seg < len(lt.segments) == 21
    # the prescribed vertices are still the data at every frame
    pv = small.prescribed
    np.testing.assert_allclose(ds["position"].values[:, pv], small.positions[:, pv], rtol=0,
                               atol=1e-9)


def test_pulses_through_on_the_linear_border(small, linear_run):
    lt, lds = linear_run
    traj, ds = replay(build_replay(small, t_final=2.4, pulse_kinks="through"))
    assert traj.success
    assert abs(ds.attrs["E1"] - lds.attrs["E1"]) < E_TOL
    assert len(traj.segments) == 12              # the 12 frame intervals only


def test_bad_border_requests(small):
    with pytest.raises(ReplayError, match="border must be one of"):
        build_replay(small, t_final=2.4, border="spline")
    with pytest.raises(ReplayError, match="pulse_kinks must be one of"):
        build_replay(small, t_final=2.4, pulse_kinks="skip")


def test_cli_border_flags(small, tmp_path, capsys):
    tracks = write_tracks(small, tmp_path / "small.nc")
    out = tmp_path / "replay.nc"
    rc = main(["replay", "--data", str(tracks), "--border", "cubic", "--pulse-kinks", "through",
               "-o", str(out)])
    assert rc == 0 and "E1 = " in capsys.readouterr().out
    with xr.open_dataset(out) as ds:
        assert ds.attrs["border_interpolation"] == "cubic"
        assert ds.attrs["pulse_kinks"] == "through"
        assert ds.attrs["E1"] < E_TOL
    with pytest.raises(SystemExit):
        main(["replay", "--data", str(tracks), "--border", "quintic", "-o", str(out)])
