"""Fitting the replay model to tracked cells (vertexpulse.tracking.fit): twin experiments on
synthetic tracks made by the model itself (known parameters, measurement noise), the
medial/perimeter choice, resuming from the caches, bad input and the fit dataset; per-pulse
fits, the sensitivities and the CLI are in tests/test_fit_pulses.py."""

import dataclasses
import json

import numpy as np
import pytest

from vertexpulse import io
from vertexpulse.errors import FitError
from vertexpulse.paper import FitProblem, compare_activities, fit, fit_cells, fit_dataset, profile
from vertexpulse.paper import PAPER_FIRST_STAGE, synthetic_tracks

# the fits' replays on the compiled kernels (tests/conftest.py: compiled_kernels)
pytestmark = pytest.mark.usefixtures("compiled_kernels")

T_FINAL = 3.0
TWIN_NAMES = ("K_P", "nu_A", "m_A")
#: relative noise (area, perimeter) of the fast twin experiment
TWIN_NOISE = (0.005, 0.0025)
#: starting values: the truth off by +35 %, -35 %, +35 %
TWIN_START = (1.35, 0.65, 1.35)


def _truth(names, params=PAPER_FIRST_STAGE):
    return np.array([getattr(params, n) for n in names])


def _perturbed(params, names, factors):
    return dataclasses.replace(params, **{n: float(getattr(params, n) * f)
                                          for n, f in zip(names, factors)})


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    """Fast twin experiment: 45-cell cap (20 inner cells), 3 perimeter pulses, 0..3 h (16
    frames), made with the paper's first-stage globals, 0.5 % area and 0.25 % perimeter noise;
    K_P, nu_A, m_A fitted from +-35 % off, every evaluation cached."""
    tracked = synthetic_tracks(PAPER_FIRST_STAGE, t_final=T_FINAL, noise=TWIN_NOISE, seed=1)
    start = _perturbed(PAPER_FIRST_STAGE, TWIN_NAMES, TWIN_START)
    prob = FitProblem(tracked, start, global_names=TWIN_NAMES, t_final=T_FINAL)
    cache = tmp_path_factory.mktemp("twin") / "c.npz"
    return prob, fit(prob, cache=cache), cache


@pytest.fixture(scope="module")
def perimeter_tracks():
    """Noise-free tracks made with one perimeter pulse (C1 = 0.4 /h), 0..3 h."""
    return synthetic_tracks(PAPER_FIRST_STAGE, t_final=T_FINAL, n_pulses=1, seed=2)


@pytest.fixture(scope="module")
def compared(perimeter_tracks, tmp_path_factory):
    """compare_activities on the perimeter tracks, written to a cells/ folder."""
    out = tmp_path_factory.mktemp("cells") / "cells"
    rows = compare_activities(perimeter_tracks, PAPER_FIRST_STAGE, t_final=T_FINAL, out_dir=out)
    return rows, out


# ---------------------------------------------------------------------- twin experiments
def test_twin_fit_recovers_the_globals(twin):
    """Globals recovered from +-35 % off (20-28 replays: the round-off of the LU and of the kernels,
    compiled here, takes the optimiser other ways to the same optimum, K_P, nu_A, m_A within
    0.06 %). Measured on this realisation: errors K_P -1.4 %, nu_A +2.7 %, m_A
    -4.0 %; Jacobian standard errors 1.8 %, 3.7 %, 3.8 %; E1 + E2 7.0e-5 -> 4.1e-5 (the noise
    floor). Without noise the same fit is exact (errors < 2e-6). Tolerance 8 %: about twice the
    largest standard error; over 8 other noise realisations (0..4 h tracks, same noise) the
    errors had rms 2.9 %, 3.9 %, 2.8 % and at most 6.0 %, 5.7 %, 6.6 %. The truth lies in this
    realisation's 95 % Jacobian intervals, but those intervals are somewhat narrow: over the 8
    realisations 20 of 24 held the truth, and |error| / standard error had rms 1.4 instead of
    1."""
    prob, res, _ = twin
    truth = _truth(TWIN_NAMES)
    assert res.names == list(TWIN_NAMES)
    np.testing.assert_allclose(res.x0, truth * np.array(TWIN_START))
    rel = (res.x - truth) / truth
    assert np.all(np.abs(rel) < 0.08), rel
    # the fit is as good as the truth or better (it reached the noise floor)
    r_true = prob.residuals(truth)
    assert res.cost <= float(r_true @ r_true) * (1 + 1e-6)
    assert res.cost < 0.7 * res.cost0
    ci = res.confidence_intervals()
    assert ci.shape == (3, 2) and np.all(ci[:, 0] < res.x) and np.all(res.x < ci[:, 1])
    assert np.all((ci[:, 0] <= truth) & (truth <= ci[:, 1])), (ci, truth)
    se = (ci[:, 1] - ci[:, 0]) / (2 * 1.959964) / truth
    assert np.all((se > 0.005) & (se < 0.06)), se
    # a 99 % interval is wider than the 95 % one, around the same centre
    ci99 = res.confidence_intervals(0.99)
    np.testing.assert_allclose(ci99.mean(axis=1), res.x)
    assert np.all(ci99[:, 1] - ci99[:, 0] > ci[:, 1] - ci[:, 0])
    # residual vector: |r|^2 = E1 + E2, n = 2 x frames x cells
    assert res.n == 2 * len(prob.frames) * len(prob.cells) == 2 * 15 * 20
    assert res.cost == pytest.approx(float(res.residuals @ res.residuals), rel=1e-12)
    assert res.jac.shape == (res.n, 3)
    # the E1 + E2 of the replay agrees with |r|^2
    _, ds = prob.simulate(res.x)
    assert ds.attrs["E1"] + ds.attrs["E2"] == pytest.approx(res.cost, rel=1e-9)


def test_information_criteria_and_dict(twin):
    prob, res, _ = twin
    n, k = res.n, res.k
    aic, bic = res.information_criteria()
    assert aic == pytest.approx(n * np.log(res.cost / n) + 2 * k)
    assert bic == pytest.approx(n * np.log(res.cost / n) + k * np.log(n))
    assert bic - aic == pytest.approx(k * (np.log(n) - 2))
    d = json.loads(json.dumps(res.to_dict()))
    assert d["names"] == list(TWIN_NAMES) and d["n"] == n and d["k"] == k
    assert d["x"] == pytest.approx(res.x.tolist(), rel=0, abs=0)
    assert d["aic"] == pytest.approx(aic) and d["activity"] == "perimeter"
    assert d["cells"] == list(prob.cells) and d["t_final"] == T_FINAL
    assert [row["name"] for row in d["table"]] == list(TWIN_NAMES)
    assert d["base"]["K_P"] == pytest.approx(PAPER_FIRST_STAGE.K_P * 1.35)


@pytest.mark.slow
def test_twin_fit_of_all_six_globals_at_the_data_noise():
    """All six globals of the first-stage fit, at the killifish data's noise (2.4 % area,
    1.1 % perimeter), 96-cell cap (60 inner cells), 6 pulses, 0..6 h (31 frames), started
    30-40 % off.

    Measured (this seed; 35 replays): relative errors K_A_l0sq +6.9 %, K_P +10.3 %,
    nu_A +21.2 %, nu_P +9.5 %, m_A -4.9 %, m_P -1.6 %; Jacobian standard errors 6.8 %, 9.0 %,
    10.0 %, 11.3 %, 4.1 %, 6.6 %. The issue's target (every global within 5 %) does NOT hold at
    this noise on this tissue: the standard errors themselves exceed 5 % for five of the six.
    nu_A's error is 2.1 standard errors, outside its 95 % interval. What is asserted: every
    global within 25 %, the truth inside the 99 % Jacobian interval, and a fit at least as good
    as the truth.
    """
    names = ("K_A_l0sq", "K_P", "nu_A", "nu_P", "m_A", "m_P")
    truth = _truth(names)
    tracked = synthetic_tracks(PAPER_FIRST_STAGE, n_cells=120, cap_angle=0.6, t_final=6.0,
                               n_pulses=6, noise=(0.024, 0.011), seed=3)
    assert len(tracked.inner_cells) == 60
    start = _perturbed(PAPER_FIRST_STAGE, names, (1.3, 0.7, 1.35, 0.7, 1.3, 1.4))
    prob = FitProblem(tracked, start, global_names=names, t_final=6.0)
    res = fit(prob, max_nfev=100)
    rel = (res.x - truth) / truth
    assert np.all(np.abs(rel) < 0.25), rel
    ci = res.confidence_intervals(0.99)
    assert np.all((ci[:, 0] <= truth) & (truth <= ci[:, 1])), (ci, truth)
    r_true = prob.residuals(truth)
    assert res.cost <= float(r_true @ r_true) * (1 + 1e-6) and res.cost < res.cost0


# ---------------------------------------------------------------------- medial or perimeter
def test_perimeter_pulses_choose_perimeter(compared, perimeter_tracks):
    rows, _ = compared
    cells = sorted(int(c) for c in perimeter_tracks.pulses["perimeter"]["cell"])
    assert [r["cell"] for r in rows] == cells
    for r in rows:
        assert r["best"] == "perimeter"
        per, med = r["perimeter"], r["medial"]
        assert per["status"] == med["status"] == "success"
        # the generating model replays its own tracks almost exactly, the other one does not
        assert per["cost"] < 1e-5 and med["cost"] > 100 * per["cost"]
        assert per["aic"] < med["aic"]
        assert per["names"] == [f"amplitude[cell {r['cell']}]"]
        assert per["x"][0] == pytest.approx(0.4, rel=5e-3)      # measured 0.40024


@pytest.mark.slow   # ~7 s; the other way round (test_perimeter_pulses_choose_perimeter) is quick
def test_medial_pulses_choose_medial():
    medial = dataclasses.replace(PAPER_FIRST_STAGE, activity="medial")
    tracked = synthetic_tracks(medial, t_final=T_FINAL, n_pulses=1, seed=2)
    assert set(tracked.pulses) == {"perimeter", "area"}
    rows = compare_activities(tracked, PAPER_FIRST_STAGE, t_final=T_FINAL)
    assert [r["cell"] for r in rows] == [int(tracked.pulses["area"]["cell"][0])]
    for r in rows:
        assert r["best"] == "medial", r
        assert r["medial"]["cost"] < 1e-5
        assert r["perimeter"]["cost"] > 100 * r["medial"]["cost"]
        assert r["medial"]["x"][0] == pytest.approx(0.4, rel=5e-3)   # measured 0.40050
        assert r["medial"]["activity"] == "medial"


# ---------------------------------------------------------------------- resume
# ~7 s; quick equivalent: the one-parameter profile of test_per_pulse_amplitude_is_recovered
# (the refit of the other parameters at each profile point runs with --run-slow only)
@pytest.mark.slow
def test_profile_refits_the_others_and_returns_them(twin):
    """A profile point of three globals at the optimum gives back the optimum's cost and
    parameters; one 10 % off holds that value, refits the other two (they move) and costs
    more, by less than the plain cost curve there."""
    _, res, _ = twin
    v = res.x[0]
    costs, xs = profile(res, 0, [v, 1.1 * v], max_nfev=2, return_x=True)
    assert xs.shape == (2, 3)
    assert costs[0] == pytest.approx(res.cost, rel=1e-3)
    np.testing.assert_allclose(xs[0], res.x, rtol=1e-3)
    assert xs[1, 0] == 1.1 * v and np.all(xs[1, 1:] != res.x[1:])
    plain = res.problem.residuals(np.r_[1.1 * v, res.x[1:]])
    assert res.cost < costs[1] <= plain @ plain


def test_fit_resumes_from_its_cache(twin):
    prob, res, cache = twin
    assert cache.is_file() and res.n_evaluations > 5
    with np.load(cache) as z:
        assert len(z.files) == res.n_evaluations + 1          # + the problem's fingerprint
        assert "__problem__" in z.files
    again = fit(prob, cache=cache)
    assert again.n_evaluations == 0
    np.testing.assert_array_equal(again.x, res.x)
    np.testing.assert_array_equal(again.jac, res.jac)
    assert again.cost == res.cost and again.cost0 == res.cost0


def test_fit_cells_resume_reads_the_json_back(compared, perimeter_tracks):
    rows, out = compared
    files = sorted(out.glob("cell*.json"))
    cells = [r["cell"] for r in rows]
    assert [f.name for f in files] == sorted(f"cell{c:03d}_{a}.json" for c in cells
                                             for a in ("perimeter", "medial"))
    stamps = {f: f.stat().st_mtime_ns for f in files}
    again = compare_activities(perimeter_tracks, PAPER_FIRST_STAGE, t_final=T_FINAL,
                               out_dir=out)
    assert {f: f.stat().st_mtime_ns for f in files} == stamps        # nothing rewritten
    assert json.loads(json.dumps(again)) == json.loads(json.dumps(rows))
    # a removed file is refitted, and only that one
    gone = next(f for f in files if f.name.endswith("_perimeter.json"))
    gone.unlink()
    third = compare_activities(perimeter_tracks, PAPER_FIRST_STAGE, t_final=T_FINAL,
                               out_dir=out)
    assert gone.is_file()
    assert {f: f.stat().st_mtime_ns for f in files if f != gone} == \
        {f: stamps[f] for f in files if f != gone}
    assert [r["best"] for r in third] == [r["best"] for r in rows]
    # fit_cells with one activity reads the same files back, without a verdict
    single = fit_cells(perimeter_tracks, PAPER_FIRST_STAGE, activities=("perimeter",),
                       t_final=T_FINAL, out_dir=out)
    assert [sorted(r) for r in single] == [["cell", "perimeter"]] * len(rows)
    assert [r["perimeter"]["x"] for r in single] == [r["perimeter"]["x"] for r in third]


# ---------------------------------------------------------------------- bad input
def test_bad_fit_problems(perimeter_tracks):
    with pytest.raises(FitError, match=r"unknown fit parameter\(s\) \['K_Q'\]"):
        FitProblem(perimeter_tracks, global_names=("K_Q",))
    with pytest.raises(FitError, match=r"unknown fit parameter\(s\) \['width'\]"):
        FitProblem(perimeter_tracks, pulse_names=("width",))
    with pytest.raises(FitError, match="nothing to fit"):
        FitProblem(perimeter_tracks)
    with pytest.raises(FitError, match="free must be one of 'inner', 'passive', got 'all'"):
        FitProblem(perimeter_tracks, global_names=("K_P",), free="all")
    with pytest.raises(FitError, match="gradient must be one of 'fd', 'sensitivity'"):
        fit(FitProblem(perimeter_tracks, global_names=("K_P",)), gradient="exact")
    bare = dataclasses.replace(perimeter_tracks, areas=None, perimeters=None)
    with pytest.raises(FitError, match="no measured areas/perimeters"):
        FitProblem(bare, global_names=("K_P",))
    no_pulse = int(sorted(set(perimeter_tracks.inner_cells.tolist())
                          - set(perimeter_tracks.pulses["perimeter"]["cell"].tolist()))[0])
    with pytest.raises(FitError, match="no pulse on the fitted cells"):
        FitProblem(perimeter_tracks, pulse_names=("amplitude",), only_cell=no_pulse)


def test_fit_problem_with_the_authors_pulse_handling(perimeter_tracks):
    """``pulse_handling`` reaches the replay (residuals equal to those of a replay built with
    it, and different from the paper's: the held last sample changes P0 after each pulse); a
    bad value and sensitivities with the emulation are refused before any replay."""
    from vertexpulse import SolverOptions
    from vertexpulse.paper import build_replay, replay

    with pytest.raises(FitError, match="pulse_handling must be one of 'paper', 'authors-code'"):
        FitProblem(perimeter_tracks, global_names=("K_P",), pulse_handling="authors")
    euler = SolverOptions(method="euler", dt=0.01)
    kw = dict(global_names=("K_P",), t_final=T_FINAL, options=euler)
    authors = FitProblem(perimeter_tracks, PAPER_FIRST_STAGE, pulse_handling="authors-code",
                         **kw)
    with pytest.raises(FitError, match="gradient='sensitivity' needs pulse_handling='paper'"):
        fit(authors, gradient="sensitivity")
    paper = FitProblem(perimeter_tracks, PAPER_FIRST_STAGE, **kw)
    r_authors, r_paper = authors.residuals(authors.x0()), paper.residuals(paper.x0())
    rep = build_replay(perimeter_tracks, PAPER_FIRST_STAGE, t_final=T_FINAL,
                       pulse_handling="authors-code")
    _, ds = replay(rep, euler, frames=authors.frames)
    np.testing.assert_array_equal(r_authors, authors.residuals_of(ds))
    assert np.abs(r_authors - r_paper).max() > 1e-4


# ---------------------------------------------------------------------- dataset and CLI
def test_fit_dataset_round_trip(twin, compared, tmp_path):
    _, res, _ = twin
    rows, _ = compared
    path = io.write_dataset(fit_dataset(res, rows), tmp_path / "fit.nc")
    back = io.read_dataset(path)
    assert [str(p) for p in back["param"].values] == list(TWIN_NAMES)
    np.testing.assert_array_equal(back["fit"].values, res.x)
    np.testing.assert_array_equal(back["start"].values, res.x0)
    ci = res.confidence_intervals()
    np.testing.assert_array_equal(back["ci_low"].values, ci[:, 0])
    np.testing.assert_array_equal(back["ci_high"].values, ci[:, 1])
    assert back.attrs["cost"] == res.cost and back.attrs["n_residuals"] == res.n
    assert back.attrs["aic"] == pytest.approx(res.information_criteria()[0])
    assert list(back["cell"].values) == [r["cell"] for r in rows]
    assert [str(a) for a in back["activity"].values] == ["perimeter", "medial"]
    np.testing.assert_array_equal(back["cell_cost"].values,
                                  [[r["perimeter"]["cost"], r["medial"]["cost"]] for r in rows])
    np.testing.assert_array_equal(back["cell_amplitude"].values,
                                  [[r["perimeter"]["x"][0], r["medial"]["x"][0]] for r in rows])
    assert [str(b) for b in back["best"].values] == ["perimeter"] * len(rows)
    # only one part of the results
    only = fit_dataset(None, rows)
    assert "fit" not in only and "cell_aic" in only
    assert "cell" not in fit_dataset(res, None).dims
