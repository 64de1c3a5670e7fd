"""Tests of vertexpulse.analysis: R and Q against hand computation, the exponential fit, and the
batched fit against the single one (curve_fit)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from vertexpulse.analysis import exponential_fit, exponential_fits, relax_index, response

TARGET = 20


@pytest.fixture(scope="module")
def run(run48):
    return run48


# -- response -------------------------------------------------------------------------------------
@pytest.mark.parametrize("cell, time", [(TARGET, 7.0), (TARGET, 10.0), (3, 2.0), (41, 5.5)])
def test_response_matches_hand_computation(run, cell, time):
    times = run["time"].values
    k = int(np.flatnonzero(np.isclose(times, time, rtol=0, atol=1e-12))[0])
    kr = int(np.flatnonzero(np.isclose(times, 5.0, rtol=0, atol=1e-12))[0])
    area = run["cell_area"].values            # (time, cell)
    q = run["cell_anisotropy"].values
    r_hand = (area[kr, cell] - area[k, cell]) / area[kr, cell]
    q_hand = q[kr, cell] - q[k, cell]

    resp = response(run)
    assert resp["R"].dims == ("time", "cell") and resp["Q"].dims == ("time", "cell")
    assert float(resp["R"].values[k, cell]) == pytest.approx(r_hand, rel=1e-14, abs=1e-16)
    assert float(resp["Q"].values[k, cell]) == pytest.approx(q_hand, rel=1e-14, abs=1e-16)


def test_response_values_of_the_target(run):
    """The contracted target has R > 0 (it shrank) and Q < 0 (perimeter activity makes it more
    isotropic, paper Sec. IV) at the end; both are exactly 0 at t_relax."""
    resp = response(run)
    kr = relax_index(run["time"].values, 5.0)
    assert np.all(resp["R"].values[kr] == 0.0) and np.all(resp["Q"].values[kr] == 0.0)
    r_end = float(resp["R"].isel(time=-1, cell=TARGET))
    q_end = float(resp["Q"].isel(time=-1, cell=TARGET))
    a = run["cell_area"].isel(cell=TARGET).values
    assert r_end == pytest.approx(1 - a[-1] / a[kr], rel=1e-13)
    assert 0.3 < r_end < 0.6 and q_end < -0.05


def test_response_attributes(run):
    resp = response(run)
    for name in ("R", "Q"):
        assert resp[name].attrs["units"] == "1"
        assert resp[name].attrs["long_name"]
        assert resp[name].attrs["location"] == "face"
    assert resp.attrs["t_relax"] == 5.0
    np.testing.assert_array_equal(resp["time"].values, run["time"].values)
    np.testing.assert_array_equal(resp["target"].values, run["target"].values)


def test_response_explicit_t_relax(run):
    resp = response(run, t_relax=3.0)
    k3 = relax_index(run["time"].values, 3.0)
    a = run["cell_area"].values
    np.testing.assert_allclose(resp["R"].values[-1], (a[k3] - a[-1]) / a[k3], rtol=1e-14)
    assert resp.attrs["t_relax"] == pytest.approx(3.0, abs=1e-12)


def test_response_t_relax_tolerance(run):
    # the nearest output time is accepted within 1e-9 ...
    assert response(run, t_relax=5.0 + 5e-10).attrs["t_relax"] == 5.0
    # ... and refused beyond, naming the time
    with pytest.raises(ValueError, match=r"t_relax = 5\.05.*nearest is t = 5\.0"):
        response(run, t_relax=5.05)
    with pytest.raises(ValueError, match="t_relax = 12"):
        response(run, t_relax=12.0)


def test_response_needs_t_relax(run):
    ds = run.copy()
    del ds.attrs["t_relax"]
    with pytest.raises(ValueError, match="t_relax"):
        response(ds)
    assert response(ds, t_relax=5.0).attrs["t_relax"] == 5.0


# -- exponential fit ------------------------------------------------------------------------------
@pytest.mark.parametrize("tau, amplitude, offset", [(0.7, 0.35, 0.01), (0.15, -0.08, 0.0),
                                                    (2.5, 1.2, -0.3)])
def test_exponential_fit_recovers_synthetic(tau, amplitude, offset):
    t = np.linspace(5.0, 10.0, 51)
    x = offset + amplitude * (1 - np.exp(-(t - 5.0) / tau))
    fit = exponential_fit(t, x)
    assert fit["success"] is True
    assert fit["tau"] == pytest.approx(tau, abs=1e-6)
    assert fit["amplitude"] == pytest.approx(amplitude, abs=1e-6)
    assert fit["offset"] == pytest.approx(offset, abs=1e-6)
    assert fit["t0"] == 5.0
    assert fit["rmse"] < 1e-10
    assert fit["r2"] == pytest.approx(1.0, abs=1e-12)


def test_exponential_fit_without_offset():
    t = np.linspace(0.0, 4.0, 41)
    x = 0.4 * (1 - np.exp(-t / 0.6))
    fit = exponential_fit(t, x, fit_offset=False)
    assert fit["success"] is True and fit["offset"] == 0.0
    assert fit["tau"] == pytest.approx(0.6, abs=1e-6)
    assert fit["amplitude"] == pytest.approx(0.4, abs=1e-6)


def test_exponential_fit_noisy_data():
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 5.0, 101)
    x = 0.3 * (1 - np.exp(-t / 0.8)) + 0.003 * rng.standard_normal(t.size)
    fit = exponential_fit(t, x)
    assert fit["success"] is True
    assert fit["tau"] == pytest.approx(0.8, rel=0.05)
    assert fit["amplitude"] == pytest.approx(0.3, rel=0.02)
    assert 0 < fit["tau_stderr"] < 0.05
    assert fit["rmse"] == pytest.approx(0.003, rel=0.2)


@pytest.mark.parametrize("x", [np.full(21, 0.3), np.zeros(21)], ids=["constant", "zero"])
def test_exponential_fit_constant_data_fails_softly(x):
    fit = exponential_fit(np.linspace(0.0, 2.0, 21), x)
    assert fit["success"] is False
    assert math.isnan(fit["tau"]) and math.isnan(fit["amplitude"])
    assert set(fit) >= {"amplitude", "tau", "offset", "rmse", "r2", "success"}


@pytest.mark.parametrize("case", ["step", "linear", "few_points", "all_nan", "noise", "empty"])
def test_exponential_fit_unidentifiable_tau(case):
    t = np.linspace(0.0, 5.0, 51)
    rng = np.random.default_rng(0)
    x = {"step": np.where(t > 0, 1.0, 0.0),                      # faster than the sampling
         "linear": 0.01 * t,                                      # far slower than the window
         "few_points": np.array([0.0, 0.5, 0.7]),
         "all_nan": np.full(t.size, np.nan),
         "noise": rng.standard_normal(t.size),
         "empty": np.zeros(0)}[case]
    tt = t[: x.size]
    fit = exponential_fit(tt, x)
    assert fit["success"] is False
    assert fit["message"] != "ok"


def test_exponential_fit_ignores_nan_points():
    t = np.linspace(0.0, 3.0, 31)
    x = 0.2 * (1 - np.exp(-t / 0.5))
    x[[4, 17]] = np.nan
    fit = exponential_fit(t, x)
    assert fit["success"] is True and fit["tau"] == pytest.approx(0.5, abs=1e-6)


def test_exponential_fit_shape_mismatch_raises():
    with pytest.raises(ValueError, match="equal length"):
        exponential_fit(np.arange(5.0), np.arange(4.0))


def test_exponential_fit_of_the_run(run):
    """tau_R of the target after the contraction starts: a few tenths, and the fit reaches the
    final contraction."""
    resp = response(run).sel(time=slice(5.0, None))
    r = resp["R"].isel(cell=TARGET).values
    fit = exponential_fit(resp["time"].values, r)
    assert fit["success"] is True
    assert 0.05 < fit["tau"] < 1.0
    assert fit["offset"] + fit["amplitude"] == pytest.approx(r[-1], abs=0.02)
    assert fit["r2"] > 0.98


# -- many fits at once ----------------------------------------------------------------------------
FIT_KEYS = ("amplitude", "tau", "offset", "rmse", "r2", "tau_stderr")


def _series(run):
    """R and Q of every cell of the run from t_relax (the target's response and its neighbours'
    small ones), noisy exponentials, and the cases that must be rejected: (times, rows)."""
    resp = response(run).sel(time=slice(5.0, None))
    t = resp["time"].values
    s = t - t[0]
    rng = np.random.default_rng(11)
    rows = [resp["R"].values.T, resp["Q"].values.T]
    noisy = zip(rng.uniform(-0.5, 0.5, 40), np.exp(rng.uniform(-3, 1.5, 40)),
                rng.uniform(-0.05, 0.05, 40))
    rows.append(np.array([a * (1 - np.exp(-s / tau)) + off
                          + 0.01 * abs(a) * rng.standard_normal(s.size) for a, tau, off in noisy]))
    rows.append(np.array([np.where(s > 0, 1.0, 0.0), 0.01 * s, 0.3 + 0.02 * s,   # step, linear
                          np.zeros_like(s), np.full_like(s, 0.2),                # constant
                          rng.standard_normal(s.size)]))                          # noise
    return t, np.concatenate(rows)


@pytest.mark.parametrize("fit_offset", [False, True])
def test_exponential_fits_agree_with_curve_fit(run, fit_offset):
    """The batched fit accepts and rejects exactly the series that curve_fit does, and agrees on
    every estimate to curve_fit's own accuracy (tolerances 1e-14: tau to a few 1e-7)."""
    t, rows = _series(run)
    many = exponential_fits(t, rows, fit_offset=fit_offset)
    one = [exponential_fit(t, r, fit_offset=fit_offset) for r in rows]
    success = np.array([f["success"] for f in one])
    assert 0.5 * len(rows) < success.sum() < len(rows) - 5       # both kinds are exercised
    np.testing.assert_array_equal(many["success"], success)
    for key, rtol in zip(FIT_KEYS, (1e-6, 1e-6, 1e-4, 1e-9, 1e-9, 1e-5)):
        ref = np.array([f[key] for f in one])
        np.testing.assert_allclose(many[key][success], ref[success], rtol=rtol, atol=1e-12,
                                   err_msg=key)
    # the rejected estimates are kept as exponential_fit keeps them (NaN for constant data)
    ref_r2 = np.array([f["r2"] for f in one])
    np.testing.assert_array_equal(np.isnan(many["r2"]), np.isnan(ref_r2))


@pytest.mark.parametrize("fit_offset", [False, True])
def test_exponential_fits_reach_the_optimum_of_an_independent_solver(run, fit_offset):
    """MINPACK's Levenberg-Marquardt (scipy least_squares, method "lm", tolerances 1e-15)
    started from each accepted batched fit moves tau by less than 1e-5 of its standard error."""
    t, rows = _series(run)
    s = t - t[0]
    fits = exponential_fits(t, rows, fit_offset=fit_offset)
    worst = 0.0
    for i in np.flatnonzero(fits["success"]):
        def resid(p, y=rows[i]):
            return y - (p[2] if fit_offset else 0.0) - p[0] * -np.expm1(-s / p[1])
        p0 = [fits["amplitude"][i], fits["tau"][i], fits["offset"][i]][:2 + fit_offset]
        polished = least_squares(resid, p0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15)
        worst = max(worst, abs(polished.x[1] - fits["tau"][i]) / fits["tau_stderr"][i])
    assert worst < 1e-5


def test_exponential_fits_recover_exact_data_and_keep_shape():
    t = np.linspace(5.0, 10.0, 51)
    taus = np.array([[0.05, 0.3, 1.0], [2.0, 4.0, 0.7]])
    amps = np.array([[0.4, -0.2, 0.1], [1.5, 0.05, -0.8]])
    x = 0.02 + amps[..., None] * (1 - np.exp(-(t - 5.0) / taus[..., None]))
    fits = exponential_fits(t, x)
    assert fits["tau"].shape == (2, 3) and fits["success"].all()
    np.testing.assert_allclose(fits["tau"], taus, rtol=1e-10)
    np.testing.assert_allclose(fits["amplitude"], amps, rtol=1e-10)
    np.testing.assert_allclose(fits["offset"], 0.02, rtol=1e-10)


def test_exponential_fits_take_series_with_gaps_one_by_one():
    t = np.linspace(0.0, 3.0, 31)
    x = np.tile(0.2 * (1 - np.exp(-t / 0.5)), (3, 1))
    x[1, [4, 17]] = np.nan
    x[2] = np.nan
    fits = exponential_fits(t, x)
    assert fits["success"].tolist() == [True, True, False]
    np.testing.assert_allclose(fits["tau"][:2], 0.5, rtol=1e-8)
    assert fits["tau"][1] == exponential_fit(t, x[1])["tau"]


def test_exponential_fits_shape_mismatch_raises():
    with pytest.raises(ValueError, match="last axis"):
        exponential_fits(np.arange(5.0), np.zeros((3, 4)))
