"""Fitting the replay model to tracked cells, continued (split from tests/test_fit.py so that
the two halves run on different test workers): per-pulse fits, the sensitivity Jacobian and
the fit command line.
"""

import dataclasses
import re

import numpy as np
import pytest

from vertexpulse import io
from vertexpulse.cli import main
from vertexpulse.errors import FitError
from vertexpulse.paper import FitProblem, fit, profile
from vertexpulse.paper import PAPER_FIRST_STAGE, PAPER_PARAMETERS, synthetic_tracks
from vertexpulse.paper import PULSE_DTYPE, write_tracks

# the fits' replays on the compiled kernels (tests/conftest.py: compiled_kernels)
pytestmark = pytest.mark.usefixtures("compiled_kernels")

#: as in tests/test_fit.py: tracks of 0..3 h, 0.5 % area and 0.25 % perimeter noise
T_FINAL = 3.0
TWIN_NOISE = (0.005, 0.0025)
#: relative tolerance of the fitted C1 (measured +0.10 %, standard error 0.39 %)
TOL_C1 = 0.02


# ---------------------------------------------------------------------- per-pulse fits
@pytest.fixture(scope="module")
def one_pulse():
    """One perimeter pulse of C1 = 0.7 /h on an inner cell, 0.5 % / 0.25 % noise."""
    ref = synthetic_tracks(PAPER_FIRST_STAGE, t_final=T_FINAL, n_pulses=1, seed=4)
    table = np.zeros(1, dtype=PULSE_DTYPE)
    table[0] = (int(ref.pulses["perimeter"]["cell"][0]), 0.6, 1.6, True, 0.7, 0.5)
    return synthetic_tracks(PAPER_FIRST_STAGE, t_final=T_FINAL, pulse_table=table,
                            noise=TWIN_NOISE, seed=4)


def test_per_pulse_amplitude_is_recovered(one_pulse):
    """C1 = 0.7 fitted from 0.35 on the pulsing cell alone (its vertices free, 0.5 % / 0.25 %
    noise): measured 0.70071 (+0.10 %) in 11 replays, 95 % interval [0.6954, 0.7061]
    (standard error 0.39 %); tolerance 2 %. The profile (one parameter: the plain cost curve)
    is lowest at the fit."""
    cell = int(one_pulse.pulses["perimeter"]["cell"][0])
    prob = FitProblem(one_pulse, PAPER_FIRST_STAGE, pulse_names=("amplitude",), only_cell=cell)
    assert prob.cells == (cell,) and prob.names == [f"amplitude[cell {cell}]"]
    assert prob.t_final == 11.0
    prob = dataclasses.replace(prob, t_final=T_FINAL)
    res = fit(prob, x0=[0.35])
    assert res.x[0] == pytest.approx(0.7, rel=TOL_C1)
    ci = res.confidence_intervals()
    assert ci[0, 0] <= 0.7 <= ci[0, 1]
    assert res.cost < 0.05 * res.cost0
    x = res.x[0]
    prof = profile(res, 0, [0.9 * x, x, 1.1 * x])
    assert prof[1] == pytest.approx(res.cost, rel=1e-9)
    assert prof[0] > 10 * prof[1] and prof[2] > 10 * prof[1]


@pytest.mark.slow   # ~7 s; quick equivalent: test_per_pulse_amplitude_is_recovered
def test_per_pulse_fit_of_all_pulse_parameters_improves_the_cost(one_pulse):
    cell = int(one_pulse.pulses["perimeter"]["cell"][0])
    names = ("amplitude", "t0", "duration", "fraction")
    pulses = (dataclasses.replace(p, amplitude=0.45, t0=0.75, duration=1.3, fraction=0.6)
              for p in FitProblem(one_pulse, PAPER_FIRST_STAGE, pulse_names=names,
                                  only_cell=cell).pulses)
    prob = FitProblem(one_pulse, PAPER_FIRST_STAGE, pulse_names=names, only_cell=cell,
                      pulses=tuple(pulses), t_final=T_FINAL)
    assert prob.names == [f"{n}[cell {cell}]" for n in names]
    np.testing.assert_allclose(prob.x0(), [0.45, 0.75, 1.3, 0.6])
    res = fit(prob, max_nfev=3)
    assert res.cost < 0.5 * res.cost0
    lo, hi = prob.bounds_arrays()
    assert np.all((lo <= res.x) & (res.x <= hi))
    params, fitted = prob.unpack(res.x)
    assert params == PAPER_FIRST_STAGE and fitted[0].amplitude == res.x[0]


# ---------------------------------------------------------------------- sensitivities
def test_sensitivity_jacobian_matches_central_differences(one_pulse):
    """Forward sensitivities through the exact DAE Jacobian (globals and a pulse amplitude)
    agree with central differences of whole replays, both at rtol = atol = 1e-7 (measured:
    <= 5e-6 relative per column on the 48-cell cap; tolerance 1e-2). At the replays' default
    rtol 1e-6 a replay's residuals carry ~1e-7 of solver noise, 2 % of the amplitude column's
    central difference at step 1e-4: whether that column passed depended on the step sequence
    (it failed with the compiled kernels, 2.1e-2, and passed with numpy, 6.5e-5)."""
    from vertexpulse.paper import REPLAY_OPTIONS, sensitivity_jacobian

    tracks = one_pulse
    prob = FitProblem(tracks, PAPER_PARAMETERS, global_names=("K_P", "nu_A"),
                      pulse_names=("amplitude",), t_final=2.0,
                      options=dataclasses.replace(REPLAY_OPTIONS, rtol=1e-7, atol=1e-7))
    x = prob.x0()
    r, J, info = sensitivity_jacobian(prob, x)
    assert info["status"] == "success"
    np.testing.assert_allclose(r, prob.residuals(x), rtol=0, atol=1e-3 * np.abs(r).max())
    for j in range(len(x)):
        h = 1e-4 * max(abs(x[j]), 1e-2)
        e = np.eye(len(x))[j] * h
        col = (prob.residuals(x + e) - prob.residuals(x - e)) / (2 * h)
        assert np.abs(J[:, j] - col).max() < 1e-2 * np.abs(col).max()
    with pytest.raises(FitError, match="moves breakpoints"):
        sensitivity_jacobian(FitProblem(tracks, PAPER_PARAMETERS, pulse_names=("t0",),
                                        t_final=2.0), np.array([0.5]))


def test_sensitivities_refuse_a_replay_that_makes_a_t1():
    """Two strong perimeter pulses (C1 = 1 /h, 90 % contracting) on a 40-cell cap shrink an edge
    to the T1 threshold at t ~ 1.15 (the replay swaps it there, as in tests/test_replay_t1.py);
    the sensitivities are not carried through a swap, so they stop there with a FitError that
    names the time, edge and cells and says what to use instead, rather than score a run
    without the T1."""
    from vertexpulse.paper import sensitivity_jacobian

    tracks = synthetic_tracks(t_final=2.0, n_cells=40)
    table = np.zeros(2, dtype=PULSE_DTYPE)
    table[0] = (4, 0.1, 1.8, True, 1.0, 0.9)
    table[1] = (15, 0.1, 1.8, True, 1.0, 0.9)
    strong = dataclasses.replace(tracks, pulses={**tracks.pulses, "perimeter": table})
    prob = FitProblem(strong, PAPER_PARAMETERS, global_names=("K_P",), t_final=1.4)
    with pytest.raises(FitError, match=r"makes a T1 at t = 1\.15\d* on the edge between "
                       r"vertices \d+ and \d+ \(cells .*not carried through a T1.*'fd'"):
        sensitivity_jacobian(prob, prob.x0())


# ---------------------------------------------------------------------- command line
def test_cli_fit_and_resume(tmp_path, capsys, monkeypatch):
    """vertexpulse fit on tracks made with K_P = 5.5 (the others at the paper's values, no
    noise), starting from the paper's K_P = 4.82, on a local cluster of two dask workers: K_P is
    recovered; a rerun with --workers 1 replays nothing and starts no cluster (one worker runs
    the replays in the command's own process: the same evaluations, the same fit, measured
    bit for bit)."""
    truth = dataclasses.replace(PAPER_PARAMETERS, K_P=5.5)
    data = write_tracks(synthetic_tracks(truth, t_final=T_FINAL, seed=5), tmp_path / "synth.nc")
    out = tmp_path / "out"
    argv = ["fit", "--data", str(data), "--global", "K_P", "--t-final", "3", "--out", str(out),
            "--workers", "2"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "E1 + E2" in text and (out / "fit.nc").is_file() and (out / "global.json").is_file()
    runs = int(re.search(r"\((\d+) replays", text).group(1))
    assert runs > 2
    k_p = float(re.search(r"K_P = ([0-9.eE+-]+)", text).group(1))
    assert k_p == pytest.approx(5.5, rel=1e-3)
    back = io.read_dataset(out / "fit.nc")
    assert back["fit"].values[0] == pytest.approx(5.5, rel=1e-4)
    assert back["start"].values[0] == pytest.approx(PAPER_PARAMETERS.K_P)
    stamp = (out / "global_cache.npz").stat().st_mtime_ns

    def no_cluster(*args, **kwargs):
        raise AssertionError("--workers 1 started a dask cluster")

    import vertexpulse.app.sweep as sweep_module
    monkeypatch.setattr(sweep_module, "open_client", no_cluster)
    argv[-1] = "1"
    assert main(argv) == 0
    text2 = capsys.readouterr().out
    assert "(0 replays" in text2
    assert (out / "global_cache.npz").stat().st_mtime_ns == stamp
    assert float(re.search(r"K_P = ([0-9.eE+-]+)", text2).group(1)) == k_p
