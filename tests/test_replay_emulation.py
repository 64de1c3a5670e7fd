"""The replay's emulation of the authors' published pulse handling (``pulse_handling =
"authors-code"``, :mod:`vertexpulse.paper.pulse_emulation`): the samples and the held value
against hand computations (no data), the model's use of them on the Euler grid (synthetic tracks),
and the killifish replay against the E1/E2 that the authors' code prints (data)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from vertexpulse import Protocol, SolverOptions, VertexEnergy, VertexModel
from vertexpulse.errors import ParameterError, ReplayError
from vertexpulse.paper import PAPER_PARAMETERS, build_replay, load_killifish, replay
from vertexpulse.paper.pulse_emulation import (
    AuthorsPulseModel,
    AuthorsPulses,
    authors_pulse_rates,
    authors_pulse_samples,
)
from vertexpulse.paper import AUTHORS_CODE_PARAMETERS, replay_options, synthetic_tracks
from vertexpulse.paper.tracks import PULSE_DTYPE
from vertexpulse.physics.activity import Pulse
from vertexpulse.solve import EulerSolver
from vertexpulse.tissue import regular_tissue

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
    _, ds = replay(rep, replay_options("euler", dt=DT, pulse_handling="authors-code"))
    assert ds.attrs["pulse_handling"] == "authors-code"
    assert ds.attrs["solver"] == "euler(dt=0.01,references-first)"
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


# ---------------------------------------------------------------- Euler, references first
def _hand_step(model, seg, t, y, h, references_first):
    """One Euler step written out (EulerSolver's class docstring): the references from
    ``f(t_n, y_n)``; the positions from it too (simultaneous) or from ``f(t_n, r_n,
    y_ref_{n+1})`` (references first); then the sphere's projection."""
    lay = model.layout
    f = model.rhs(t, y, seg)
    z = y.copy()
    for blk in (lay.A0, lay.P0):
        z[blk] = y[blk] + h * f[blk]
    g = model.rhs(t, z, seg) if references_first else f
    z[lay.positions] = y[lay.positions] + h * g[lay.positions]
    return model.project(z) if model.constrained else z


def _solver_step(model, seg, t, y, h, order):
    solver = EulerSolver(SolverOptions(method="euler", dt=h, euler_order=order,
                                       euler_guard=False))
    solver.start(model, seg, t, y, t + h)
    assert solver.step() == t + h
    return solver.y, solver.counters["rhs_evals"]


def _models(synth):
    """A planar periodic tissue with plasticity (A0, P0 states) off its equilibrium, and the
    synthetic spherical replay with the authors' pulses, prescribed border and projection."""
    t = regular_tissue(4, 4, seed=2)
    plane = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.1),
                        Protocol(t_final=2.0, t_relax=0.0, nu_A=1.0, nu_P=0.5, m_A=0.1))
    y = plane.initial_state()
    y[plane.layout.positions] += 0.05 * np.random.default_rng(4).standard_normal(
        plane.layout.positions.stop)
    tracks, table, _ = synth
    rep = build_replay(tracks, PAPER_PARAMETERS, t_final=2.0, pulse_table=table,
                       pulse_handling="authors-code")
    sphere = rep.model
    yield "plane", plane, 0.5, y, 0.01
    # inside the pulse (step 120 of the authors' grid), from the initial (projected) state
    yield "sphere", sphere, 1.2, sphere.project(sphere.initial_state()), DT


def test_references_first_step_is_the_hand_written_one(synth):
    """r_{n+1} = r_n + h f_r(t_n, r_n, y_ref_{n+1}) with y_ref_{n+1} = y_ref_n + h f_ref(t_n,
    y_n), to 1e-14 (two RHS a step); the references agree with plain Euler's bitwise, and the
    positions differ, by h (f_r(t_n, r_n, y_ref_{n+1}) - f_r(t_n, y_n)) before the projection
    (O(h^2) a step)."""
    for name, model, t, y, h in _models(synth):
        assert model.layout.evolve_A0 and model.layout.evolve_P0, name
        seg, y = model.segment(t, t + h, y)
        first, n_first = _solver_step(model, seg, t, y, h, "references-first")
        plain, n_plain = _solver_step(model, seg, t, y, h, "simultaneous")
        assert (n_first, n_plain) == (2, 1), name
        np.testing.assert_allclose(first, _hand_step(model, seg, t, y, h, True), rtol=1e-14,
                                   atol=0, err_msg=name)
        np.testing.assert_allclose(plain, _hand_step(model, seg, t, y, h, False), rtol=1e-14,
                                   atol=0, err_msg=name)
        lay = model.layout
        ref = slice(lay.A0.start, lay.P0.stop)
        assert np.array_equal(first[ref], plain[ref]), name
        moved = np.abs(first[lay.positions] - plain[lay.positions]).max()
        step = np.abs(plain[lay.positions] - y[lay.positions]).max()
        assert moved > 1e-3 * step, (name, moved, step)


def test_references_first_without_reference_states_is_plain_euler():
    """No A0/P0 block (no plasticity, pulse or expansion): the same step, one RHS."""
    t = regular_tissue(4, 4, seed=2)
    m = VertexModel(t, VertexEnergy(t, 1.0, 1.0, 0.1), Protocol(t_final=1.0))
    assert m.layout.size == m.layout.positions.stop
    seg, y = m.segment(0.0, 0.01, m.initial_state())
    first, n_first = _solver_step(m, seg, 0.0, y, 0.01, "references-first")
    plain, n_plain = _solver_step(m, seg, 0.0, y, 0.01, "simultaneous")
    assert np.array_equal(first, plain) and n_first == n_plain == 1


def test_euler_order_option_and_label():
    o = SolverOptions(method="euler", dt=0.01, euler_order="references-first")
    assert o.label == "euler(dt=0.01,references-first)"
    assert SolverOptions.from_label(o.label) == o
    assert SolverOptions(method="euler", dt=0.01).label == "euler(dt=0.01)"
    assert replay_options("euler", dt=0.01).euler_order == "simultaneous"
    assert replay_options("euler", pulse_handling="authors-code").euler_order == \
        "references-first"
    # the emulated pulses with an adaptive method keep its own scheme
    assert replay_options("ida", pulse_handling="authors-code") == replay_options("ida")
    with pytest.raises(ParameterError, match="euler_order must be one of"):
        SolverOptions.from_label("euler(dt=0.01,backwards)")
    with pytest.raises(ReplayError, match="pulse_handling"):
        replay_options("euler", pulse_handling="authors")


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


def _score(tracked, dt, pulse_handling="authors-code", params=AUTHORS_CODE_PARAMETERS, *,
           euler_order=None):
    rep = build_replay(tracked, params, t_final=11.0, pulse_handling=pulse_handling)
    options = replay_options("euler", dt=dt, pulse_handling=pulse_handling)
    if euler_order is not None:
        options = replace(options, euler_order=euler_order)
    traj, ds = replay(rep, options)
    assert traj.success and ds.attrs["E_frames"] == "1..55" and ds.attrs["n_t1"] == 0
    return ds


# E1, E2 of our emulation (Euler dt = 0.01, references first), and their gaps to the print
EMULATED_E1, EMULATED_E2 = 0.0197592, 0.00309107
EMULATED_GAPS = (0.00084, 0.00045)


def test_killifish_emulation_against_the_authors_code(tracked):
    """Euler dt = 0.01 with the emulated pulses and the authors' order (A0/P0 first): P0 drifts
    exactly as in the authors' code, and E1/E2 come within +0.08 % / +0.05 % of what it prints
    (what is left: their unconstrained 3-D step before the projection, their area force
    without the normal's derivative, their file A0(0) and P-bar; tables_authors_code.md).
    Plain Euler's order (both from the old state) is 0.70 % / 2.05 % off: the held pulses leave
    cells 22, 30, 32, 40 sensitive to it."""
    ds = _score(tracked, 0.01)
    assert ds.attrs["solver"] == "euler(dt=0.01,references-first)"
    assert ds.attrs["E1"] == pytest.approx(EMULATED_E1, rel=1e-5)
    assert ds.attrs["E2"] == pytest.approx(EMULATED_E2, rel=1e-5)
    gaps = (ds.attrs["E1"] / AUTHORS_E1 - 1, ds.attrs["E2"] / AUTHORS_E2 - 1)
    assert gaps == pytest.approx(EMULATED_GAPS, abs=5e-5)
    assert max(map(abs, gaps)) < 1e-3
    P0 = ds["P0"].values
    pulsing = np.flatnonzero(ds["pulsing"].values)
    drift = P0[-1, pulsing] / P0[0, pulsing] - 1
    for c, d in zip(pulsing, drift):
        assert d == pytest.approx(AUTHORS_P0_DRIFT.get(int(c), 0.0), abs=1e-5), c
    # plain Euler's order on the same emulated pulses
    plain = _score(tracked, 0.01, euler_order="simultaneous")
    assert plain.attrs["E1"] == pytest.approx(0.0198799, rel=1e-4)
    assert plain.attrs["E2"] == pytest.approx(0.00302644, rel=1e-4)
    assert plain.attrs["E1"] / AUTHORS_E1 - 1 == pytest.approx(0.0070, abs=5e-4)
    assert plain.attrs["E2"] / AUTHORS_E2 - 1 == pytest.approx(-0.0205, abs=5e-4)
    # the paper's pulses, plain Euler and the same parameters: 11.4 % / 11.9 % below the print
    paper = _score(tracked, 0.01, "paper")
    assert paper.attrs["solver"] == "euler(dt=0.01)"
    assert paper.attrs["E1"] == pytest.approx(0.0175000, rel=1e-4)
    assert paper.attrs["E2"] == pytest.approx(0.00272104, rel=1e-4)
    assert np.allclose(paper["P0"].values[-1, pulsing], paper["P0"].values[0, pulsing],
                       rtol=2e-3)


def test_cli_pulse_handling_flag(killifish_data, tmp_path, capsys):
    """`killifish replay --pulse-handling authors-code --method euler --dt 0.01` is the API's
    emulated replay with the authors' m_A and Euler order (the same E1/E2 as the API test
    above)."""
    from vertexpulse.cli import main

    out = tmp_path / "authors.nc"
    assert main(["killifish", "replay", "--data", str(killifish_data), "--pulse-handling",
                 "authors-code", "--method", "euler", "--dt", "0.01", "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert "m_A = 0.051" in cap.err and "A0/P0 advanced before the vertices" in cap.err
    assert "solver euler(dt=0.01,references-first)" in cap.err
    e1 = float(cap.out.split("E1 = ")[1].split()[0])
    e2 = float(cap.out.split("E2 = ")[1].split()[0])
    assert (e1, e2) == pytest.approx((EMULATED_E1, EMULATED_E2), rel=1e-5)
    assert (e1 / AUTHORS_E1 - 1, e2 / AUTHORS_E2 - 1) == pytest.approx(EMULATED_GAPS, abs=5e-5)
    with pytest.raises(SystemExit) as exc:          # argparse's own choice check: exit 2
        main(["killifish", "replay", "--data", str(killifish_data), "--pulse-handling",
              "colour", "-o", str(tmp_path / "x.nc")])
    assert exc.value.code == 2
    assert not (tmp_path / "x.nc").exists()
