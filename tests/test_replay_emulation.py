"""The replay's emulation of the authors' published pulse handling (``pulse_handling =
"authors-code"``, :mod:`vertexpulse.paper.pulse_emulation`): the samples and the held value
against hand computations (no data), the model's use of them on the Euler grid (synthetic tracks),
and the killifish replay against the E1/E2 that the authors' code prints (data)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vertexpulse import VertexModel
from vertexpulse.errors import ReplayError
from vertexpulse.paper import PAPER_PARAMETERS, build_replay, load_killifish, replay
from vertexpulse.paper.pulse_emulation import (
    AuthorsPulseModel,
    AuthorsPulses,
    authors_pulse_rates,
    authors_pulse_samples,
)
from vertexpulse.paper.replay import AUTHORS_CODE_PARAMETERS, replay_options, synthetic_tracks
from vertexpulse.paper.tracks import PULSE_DTYPE
from vertexpulse.physics.activity import Pulse

DT = 0.01
N = 1100                     # 11 h of steps of 0.01 h


def test_extra_sample_and_held_value_by_hand():
    """The pulse of cell 32 of the paper's table (t0 = 2 h, dT = 1.2 h, C1 = 0.43 /h, fraction
    1/2): d1 = (2 + 0.6) - 2 = 0.6000000000000001, so np.arange(0, d1, 0.01) has 61 samples, not
    60; d2 too. The window is steps 200..320; step 320 takes the second half's sample 59, one
    step before its end: H = C1 sin(pi 0.59 / 0.6) = C1 sin(pi / 60), held to 11 h."""
    c3 = authors_pulse_samples(2.0, 1.2, 0.43, 0.5)
    assert len(c3) == 200 + 61 + 61
    H = authors_pulse_rates(2.0, 1.2, 0.43, 0.5, n_steps=N)
    assert H.shape == (N + 1,)
    assert np.all(H[:200] == 0.0)
    # step k uses the sample at the step's end, (k - 200) dt into the pulse
    assert H[230] == pytest.approx(-0.43 * math.sin(math.pi * 0.30 / 0.6), abs=1e-14)
    assert H[230] == pytest.approx(-0.43, abs=1e-14)
    assert H[262] == pytest.approx(0.43 * math.sin(math.pi * 0.01 / 0.6), abs=1e-14)
    held = 0.43 * math.sin(math.pi / 60)          # = 0.0225044612 /h ~ C1 pi dt / d2
    assert held == pytest.approx(0.43 * math.pi * DT / 0.6, rel=5e-4)
    assert np.all(np.abs(H[320:] - held) < 1e-14)
    # P0 gains held * (11 - 3.2) h = 17.55 % of P0(0) after the pulse (nu_P = m_P = 0)
    assert held * (N - 320) * DT == pytest.approx(0.17553, abs=1e-5)


def test_no_extra_sample_no_hold():
    """Cell 25's pulse (t0 = 3.8 h, dT = 2 h, C1 = 0.45 /h): 1.0 / 0.01 = 100 exactly, 100 + 100
    samples after 380 zeros end at step 579, and the window's last step 580 reads the zero
    padding: nothing is held."""
    c3 = authors_pulse_samples(3.8, 2.0, 0.45, 0.5)
    assert len(c3) == 380 + 100 + 100
    H = authors_pulse_rates(3.8, 2.0, 0.45, 0.5, n_steps=N)
    assert np.all(H[580:] == 0.0)
    assert H[430] == pytest.approx(-0.45, abs=1e-14)


def test_extra_sample_in_the_second_half_holds_sin_pi():
    """Cell 37 (t0 = 3.2 h, dT = 1.6 h): d1 = 0.8000000000000003 but 80 samples, d2 gets 81;
    the last window step 480 reads the second half's sample at 0.8 h = d2, C1 sin(pi) ~ 1e-16."""
    H = authors_pulse_rates(3.2, 1.6, 0.75, 0.5, n_steps=N)
    assert len(authors_pulse_samples(3.2, 1.6, 0.75, 0.5)) == 320 + 80 + 81
    assert 0.0 < abs(H[-1]) < 1e-14


def test_rate_on_the_step_grid():
    ap = AuthorsPulses.from_pulses([Pulse(1, "P", 2.0, 1.2, 0.43)], 11.0)
    H = authors_pulse_rates(2.0, 1.2, 0.43, 0.5, n_steps=N)
    # the step from 2.29 to 2.30 is step 230: at its start (also a hair before, round-off), inside
    for t in (2.29, 2.29 - 1e-12, 2.295):
        assert ap.rate(t, "P", 3)[1] == H[230]
    assert ap.rate(2.30, "P", 3)[1] == H[231]
    assert np.all(ap.rate(10.0, "P", 3) == [0.0, H[-1], 0.0])
    assert np.all(ap.rate(-1.0, "P", 3) == 0.0)
    assert np.all(ap.rate(5.0, "A", 3) == 0.0)


def test_one_pulse_per_cell():
    with pytest.raises(ReplayError, match="one P pulse"):
        AuthorsPulses.from_pulses([Pulse(1, "P", 2.0, 1.2, 0.4), Pulse(1, "P", 5.0, 1.2, 0.4)],
                                  11.0)


@pytest.fixture(scope="module")
def synth():
    table = np.zeros(1, dtype=PULSE_DTYPE)
    tracks = synthetic_tracks(n_cells=30, t_final=2.0, n_pulses=1, seed=3)
    cell = int(tracks.pulses["perimeter"][0]["cell"])
    table[0] = (cell, 0.2, 1.2, True, 0.43, 0.5)
    return tracks, table, cell


def test_euler_on_the_grid_uses_the_authors_rates(synth):
    """With nu_P = m_P = 0, P0 of the pulsing cell after Euler at dt = 0.01 is P0(0) (1 + dt sum
    of H_k): the model takes step k's rate at the step's start (0.2 h start:
    d1 = 0.6000000000000001, an extra sample, so the held value shows by 2 h)."""
    tracks, table, cell = synth
    rep = build_replay(tracks, PAPER_PARAMETERS, t_final=2.0, pulse_table=table,
                       pulse_handling="authors-code")
    assert isinstance(rep.model, AuthorsPulseModel)
    _, ds = replay(rep, replay_options("euler", dt=DT))
    assert ds.attrs["pulse_handling"] == "authors-code"
    H = authors_pulse_rates(0.2, 1.2, 0.43, 0.5, n_steps=200)
    assert H[-1] > 0.02
    P0 = ds["P0"].values[:, cell]
    assert P0[-1] / P0[0] - 1 == pytest.approx(DT * H[1:].sum(), rel=1e-10)
    # the paper's pulse: the default, a plain VertexModel, and no net change of P0
    rep_p = build_replay(tracks, PAPER_PARAMETERS, t_final=2.0, pulse_table=table)
    assert type(rep_p.model) is VertexModel and rep_p.pulse_handling == "paper"
    _, ds_p = replay(rep_p, replay_options("euler", dt=DT))
    assert abs(ds_p["P0"].values[-1, cell] / ds_p["P0"].values[0, cell] - 1) < 1e-3
    with pytest.raises(ReplayError, match="pulse_handling"):
        build_replay(tracks, PAPER_PARAMETERS, t_final=2.0, pulse_handling="authors")


# What the authors' published code prints: MainFile.py of FernandaPerezV/Annual-Killifish-
# Interface (commit 0648ac48), run once, unchanged but for the working folder, on the files of
# ../shared/data/killifish (Euler dt = 0.01, m_A = 0.051, 11 h), 52 s: "E1 E2" =
AUTHORS_E1, AUTHORS_E2 = 0.019742511478884926, 0.0030896812637374997
# and the P0(11 h)/P0(0) - 1 of its pulsing cells, from its resultados/55_celulas.txt (column 3
# over APinicial_m_3.txt); the other nine pulsing cells stay at 0.
AUTHORS_P0_DRIFT = {22: 0.08403, 29: 0.01791, 30: 0.12333, 32: 0.17553, 33: 0.03998, 44: 0.02862}


@pytest.fixture(scope="module")
def tracked(killifish_data):
    return load_killifish(killifish_data)


def _score(tracked, dt, pulse_handling="authors-code", params=AUTHORS_CODE_PARAMETERS):
    rep = build_replay(tracked, params, t_final=11.0, pulse_handling=pulse_handling)
    traj, ds = replay(rep, replay_options("euler", dt=dt))
    assert traj.success and ds.attrs["E_frames"] == "1..55"
    return ds


def test_killifish_emulation_against_the_authors_code(tracked):
    """Euler dt = 0.01 with the emulated pulses: P0 drifts exactly as in the authors' code, and
    E1/E2 come within 0.7 % / 2.1 % of what it prints (our Euler takes positions and references
    from the same state; theirs advances A0/P0 first, and the held pulses leave cells 22, 30, 32,
    40 sensitive to that: their areas differ by up to 15 % at 11 h); at dt = 0.005 (same
    0.01-step samples) the gap is 0.02 % / 0.16 %."""
    ds = _score(tracked, 0.01)
    assert ds.attrs["E1"] == pytest.approx(0.0198799, rel=1e-4)
    assert ds.attrs["E2"] == pytest.approx(0.00302644, rel=1e-4)
    assert ds.attrs["E1"] / AUTHORS_E1 - 1 == pytest.approx(0.0070, abs=5e-4)
    assert ds.attrs["E2"] / AUTHORS_E2 - 1 == pytest.approx(-0.0205, abs=5e-4)
    P0 = ds["P0"].values
    pulsing = np.flatnonzero(ds["pulsing"].values)
    drift = P0[-1, pulsing] / P0[0, pulsing] - 1
    for c, d in zip(pulsing, drift):
        assert d == pytest.approx(AUTHORS_P0_DRIFT.get(int(c), 0.0), abs=1e-5), c
    fine = _score(tracked, 0.005)
    assert abs(fine.attrs["E1"] / AUTHORS_E1 - 1) < 5e-4
    assert abs(fine.attrs["E2"] / AUTHORS_E2 - 1) < 2e-3
    # the paper's pulses, same scheme and parameters: 11.4 % / 11.9 % below the authors' print
    paper = _score(tracked, 0.01, "paper")
    assert paper.attrs["E1"] == pytest.approx(0.0175000, rel=1e-4)
    assert paper.attrs["E2"] == pytest.approx(0.00272104, rel=1e-4)
    assert np.allclose(paper["P0"].values[-1, pulsing], paper["P0"].values[0, pulsing],
                       rtol=2e-3)


def test_cli_pulse_handling_flag(killifish_data, tmp_path, capsys):
    """`killifish replay --pulse-handling authors-code --method euler --dt 0.01` is the API's
    emulated replay with the authors' m_A (the same E1 as the API test above)."""
    from vertexpulse.cli import main

    out = tmp_path / "authors.nc"
    assert main(["killifish", "replay", "--data", str(killifish_data), "--pulse-handling",
                 "authors-code", "--method", "euler", "--dt", "0.01", "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert "m_A = 0.051" in cap.err
    e1 = float(cap.out.split("E1 = ")[1].split()[0])
    assert e1 / AUTHORS_E1 - 1 == pytest.approx(0.0070, abs=5e-4)
    with pytest.raises(SystemExit) as exc:          # argparse's own choice check: exit 2
        main(["killifish", "replay", "--data", str(killifish_data), "--pulse-handling",
              "colour", "-o", str(tmp_path / "x.nc")])
    assert exc.value.code == 2
    assert not (tmp_path / "x.nc").exists()
