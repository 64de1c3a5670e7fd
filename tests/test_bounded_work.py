"""Bounded work: what would run for hours (or fill memory) is refused before any work, with the
estimate and the way out, exit 2 and nothing written: Euler's fixed steps beyond max_steps (a
scene, a replay; the library's integrate keeps its step budget), Monte Carlo sweeps of a Voronoi tissue beyond 1e8 moves, a
sweep file of more points than its max_points."""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse import SolverOptions, integrate
from vertexpulse.app.scene import MAX_MONTE_CARLO_MOVES, load_scene, set_keys
from vertexpulse.app.sweep import MAX_POINTS, load_sweep
from vertexpulse.cli import main
from vertexpulse.errors import SceneError
from vertexpulse.tracking.format import write_tracks
from vertexpulse.tracking.replay import synthetic_tracks


def test_monte_carlo_sweeps_beyond_the_bound_are_refused(tmp_path, capsys):
    out = tmp_path / "r.nc"
    assert main(["run", "-o", str(out), "--set", "tissue.sweeps=1000000000"]) == 2
    err = capsys.readouterr().err
    assert "tissue.sweeps = 1000000000: 4.94e+11 Monte Carlo moves for 494 cells" in err
    assert f"more than the {MAX_MONTE_CARLO_MOVES:.0e}" in err and not out.exists()
    # the default (1000 sweeps) is far inside the bound
    assert 1000 * 494 < MAX_MONTE_CARLO_MOVES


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
    tracks = write_tracks(synthetic_tracks(n_cells=30, t_final=2.0, n_pulses=1, seed=2),
                          tmp_path / "tracks.nc")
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
