"""The pulse detector (:mod:`vertexpulse.tracking.pulses`) on synthetic cells built here.

Every synthetic pulse is the paper's (Sec. V, Eqs. 6-7), written out below without the package's
``pulse_shape``: the reference grows at the rate ``C1 X0(0) s(t)`` with ``s`` a negative
half-sine for ``fraction * dT`` and a positive one for the rest (their integrals cancel), and the
measured series follows the reference, integrated numerically on a fine grid. On top: a slow
trend (a linear growth and a slow sine) and Gaussian noise of known level ``SIGMA`` (relative to
the first value). Depths are in units of ``SIGMA``.
"""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.errors import ParameterError
from vertexpulse.tracking.pulses import PULSE_DTYPE, compare_tables, detect_pulses

DT = 0.2                                  # frame spacing [h], as in the killifish data
TIMES = np.arange(56) * DT                # 0 .. 11 h
SIGMA = 0.01                              # noise, relative to the first value
X0 = 300.0                                # first value (a perimeter in µm)


def rate(t, t0, duration, fraction):
    """Eqs. 6-7: the pulse rate per unit C1 X0(0)."""
    d1 = fraction * duration
    d2 = duration - d1
    tau = t - t0
    out = np.zeros_like(t)
    down = (tau >= 0) & (tau < d1)
    up = (tau >= d1) & (tau <= duration)
    out[down] = -np.sin(np.pi * tau[down] / d1)
    out[up] = (d1 / d2) * np.sin(np.pi * (tau[up] - d1) / d2)
    return out


def pulse(t, t0, duration, c1, fraction=0.5):
    """The integral of ``c1 * rate`` from t[0] to t (trapezoids on a 20x finer grid)."""
    fine = np.linspace(t[0], t[-1], 20 * (len(t) - 1) + 1)
    r = c1 * rate(fine, t0, duration, fraction)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (r[1:] + r[:-1]) * np.diff(fine))])
    return np.interp(t, fine, cum)


def c1_for_depth(depth, duration, fraction=0.5):
    """The C1 whose dip is ``depth`` (relative) deep: depth = 2 C1 fraction dT / pi."""
    return depth * np.pi / (2.0 * fraction * duration)


def cells_with_pulses(rng, specs):
    """Series (F, C), one column per (t0, dT, depth in SIGMA, fraction) of ``specs``."""
    out = np.empty((len(TIMES), len(specs)))
    for c, (t0, duration, depth, fraction) in enumerate(specs):
        c1 = c1_for_depth(depth * SIGMA, duration, fraction)
        slow = rng.uniform(0.0, 0.03) * TIMES + 0.02 * rng.uniform(-1, 1) * np.sin(
            2 * np.pi * TIMES / 22.0)
        noise = SIGMA * rng.standard_normal(len(TIMES))
        out[:, c] = X0 * (1.0 + slow + pulse(TIMES, t0, duration, c1, fraction) + noise)
    return out


def noise_only(rng, n):
    slow = 0.02 * TIMES[:, None] + 0.01 * np.sin(2 * np.pi * TIMES[:, None] / 22.0)
    return X0 * (1.0 + slow + SIGMA * rng.standard_normal((len(TIMES), n)))


def random_specs(rng, n, depth=(6.0, 10.0)):
    specs = []
    for _ in range(n):
        duration = rng.uniform(1.2, 3.0)
        t0 = rng.uniform(0.4, 10.6 - duration)
        specs.append((t0, duration, rng.uniform(*depth), 0.5))
    return specs


def test_the_hand_written_pulse_is_the_papers_shape():
    # one full sine cycle (fraction 0.5): -sin(2 pi (t - t0) / dT); the dip is 2 C1 d1 / pi
    t = np.linspace(0, 4, 401)
    np.testing.assert_allclose(rate(t, 1.0, 2.0, 0.5),
                               np.where((t >= 1) & (t <= 3), -np.sin(np.pi * (t - 1.0)), 0.0),
                               atol=1e-12)
    x = pulse(t, 1.0, 2.0, 0.3, 0.4)
    assert x.min() == pytest.approx(-2 * 0.3 * 0.8 / np.pi, rel=1e-3)
    assert t[np.argmin(x)] == pytest.approx(1.8, abs=0.011)
    assert abs(x[-1]) < 1e-6


def check_random_pulses(seed, n=40):
    """Detect ``n`` random pulses 6-10 SIGMA deep; the fractions of good starts and durations."""
    rng = np.random.default_rng(seed)
    specs = random_specs(rng, n)
    table, info = detect_pulses(TIMES, cells_with_pulses(rng, specs))
    counts = np.bincount(table["cell"], minlength=n)
    errors, rel = [], []
    for c, (t0, duration, _depth, _fraction) in enumerate(specs):
        rows = table[table["cell"] == c]
        if len(rows):
            row = rows[np.argmin(np.abs(rows["t0"] - t0))]
            errors.append(row["t0"] - t0)
            rel.append(row["duration"] / duration - 1.0)
    return table, info, counts, np.abs(errors), np.abs(rel)


def test_every_pulse_deeper_than_6_sigma_is_found_with_its_start_and_duration():
    table, info, counts, errors, rel = check_random_pulses(11)
    assert table.dtype == PULSE_DTYPE and table["on"].all()
    assert (counts >= 1).all(), f"missed cells {np.flatnonzero(counts == 0)}"
    assert counts.sum() <= len(counts) + 2                     # at most two spurious dips
    # The start is noise-limited: the Cramer-Rao bound of t0 for a 2 h pulse 6 SIGMA deep at
    # 0.2 h frames is 0.12 h (0.15 h at 3 h), so "within one frame" cannot hold for every
    # pulse; it holds for about 90 % of them (8 % of 300 pulses miss it on average).
    assert np.mean(errors <= DT + 1e-9) >= 0.8, errors
    assert np.mean(errors <= 2 * DT + 1e-9) >= 0.95, errors
    assert np.median(errors) <= DT / 2, errors
    assert np.mean(rel <= 0.3) >= 0.9 and np.median(rel) <= 0.1, rel
    # the noise is estimated per cell: relative to the trend, which grows by up to a third,
    # it is 0.75-1 SIGMA; the estimate from 56 frames scatters by about 10 %
    noise = np.array([info["cells"][c]["noise"] for c in range(len(counts))]) / SIGMA
    assert 0.8 < np.median(noise) < 1.0 and noise.min() > 0.6 and noise.max() < 1.3, noise


def test_deep_pulses_one_by_one_and_their_amplitude():
    rng = np.random.default_rng(5)
    specs = [(1.0, 1.6, 10.0, 0.5), (3.5, 2.0, 12.0, 0.5), (6.0, 2.5, 10.0, 0.5),
             (2.0, 3.0, 15.0, 0.5), (7.5, 1.8, 12.0, 0.5), (4.0, 2.4, 12.0, 0.4)]
    series = cells_with_pulses(rng, specs)
    for c, (t0, duration, depth, fraction) in enumerate(specs):
        table, info = detect_pulses(TIMES, series, cells=[c], fraction=fraction)
        assert len(table) == 1, (c, table)
        assert table["cell"][0] == c
        assert table["t0"][0] == pytest.approx(t0, abs=DT), (c, table)
        assert table["duration"][0] == pytest.approx(duration, rel=0.3), (c, table)
        assert table["fraction"][0] == fraction
        # first-order amplitude: the measured series follows the reference here, so the
        # estimate is the C1 that made it (within the noise, the trend and the smoothing)
        c1 = c1_for_depth(depth * SIGMA, duration, fraction)
        assert table["amplitude"][0] == pytest.approx(c1, rel=0.3), (c, table, c1)
        assert info["pulses"][0]["significance"] > 3.0
        assert info["pulses"][0]["end"] == "recovery"


def test_short_pulses_come_out_longer_and_shallower():
    # the smoother (0.3 h) widens a 1.2 h pulse: documented in the module, measured here
    # without noise; a 3 h pulse is not biased
    out = {}
    for duration in (1.2, 3.0):
        c1 = c1_for_depth(0.1, duration)
        x = X0 * (1.0 + 0.02 * TIMES + pulse(TIMES, 3.1, duration, c1))
        x *= 1.0 + 1e-4 * np.random.default_rng(0).standard_normal(len(TIMES))
        table, _info = detect_pulses(TIMES, x[:, None])
        row = table[np.argmax(table["amplitude"])]     # (and dips of the 1e-4 noise)
        out[duration] = (row["t0"] - 3.1, row["duration"] / duration - 1,
                         row["amplitude"] / c1 - 1)
    dt0, ddur, damp = out[1.2]
    assert -0.2 < dt0 < -0.05 and 0.1 < ddur < 0.3 and -0.4 < damp < -0.2, out
    assert np.abs(out[3.0]).max() < 0.03, out


@pytest.mark.parametrize("trend", [6.0, 4.0, "linear"])
def test_pure_noise_gives_no_pulse_at_threshold_3(trend):
    rng = np.random.default_rng(3)
    table, info = detect_pulses(TIMES, noise_only(rng, 20), trend=trend)
    assert len(table) <= 1, table
    assert all(e["skipped"] is None for e in info["cells"].values())


def test_a_lower_threshold_finds_more_in_noise():
    series = noise_only(np.random.default_rng(4), 20)
    n = [len(detect_pulses(TIMES, series, threshold=k)[0]) for k in (1.0, 2.0, 4.0)]
    assert n[0] > n[1] >= n[2] and n[2] == 0, n


def test_the_turn_rule_and_the_refinement_also_find_deep_pulses():
    rng = np.random.default_rng(8)
    specs = [(2.0, 2.0, 12.0, 0.5), (6.0, 2.5, 12.0, 0.5)]
    series = cells_with_pulses(rng, specs)
    for kw in ({"rule": "turn"}, {"refine": True}, {"duration": "symmetric"}):
        table, info = detect_pulses(TIMES, series, **kw)
        assert len(table) == 2, (kw, table)
        np.testing.assert_allclose(table["t0"], [2.0, 6.0], atol=2 * DT, err_msg=str(kw))
        np.testing.assert_allclose(table["duration"], [2.0, 2.5], rtol=0.4, err_msg=str(kw))
        assert info["settings"][next(iter(kw))] == next(iter(kw.values()))


def test_nan_frames_cells_and_ends():
    rng = np.random.default_rng(2)
    specs = [(4.0, 2.0, 12.0, 0.5)] * 4
    series = cells_with_pulses(rng, specs)
    series[:, 0] = np.nan                                   # NaN-only: skipped
    series[[10, 20, 22, 23], 1] = np.nan                    # interior gaps, one in the dip
    series[:5, 2] = np.nan                                  # leading and trailing NaN
    series[48:, 2] = np.nan
    series[5:, 3] = np.nan                                  # too few frames
    table, info = detect_pulses(TIMES, series)
    assert info["cells"][0]["skipped"] == "no finite value"
    assert "fewer than" in info["cells"][3]["skipped"]
    assert info["cells"][1]["gaps"] == 4 and info["cells"][1]["skipped"] is None
    assert info["cells"][2]["frames"] == 43 and info["cells"][2]["gaps"] == 0
    assert sorted(table["cell"].tolist()) == [1, 2]
    np.testing.assert_allclose(table["t0"], 4.0, atol=DT)
    np.testing.assert_allclose(table["duration"], 2.0, rtol=0.3)
    assert np.isfinite(table["amplitude"]).all()
    # an all-NaN input gives an empty table of the right dtype
    empty, info = detect_pulses(TIMES, np.full((56, 3), np.nan))
    assert empty.dtype == PULSE_DTYPE and len(empty) == 0 and len(info["cells"]) == 3


def test_bad_input_is_refused_with_a_message():
    series = noise_only(np.random.default_rng(0), 3)
    with pytest.raises(ParameterError, match="shape"):
        detect_pulses(TIMES[:-1], series)
    with pytest.raises(ParameterError, match="increasing"):
        detect_pulses(TIMES[::-1], series)
    bad = series.copy()
    bad[7, 2] = -1.0
    with pytest.raises(ParameterError, match="cell 2 at frame 7"):
        detect_pulses(TIMES, bad)
    with pytest.raises(ParameterError, match="cell 5"):
        detect_pulses(TIMES, series, cells=[5])
    with pytest.raises(ParameterError, match="smooth"):
        detect_pulses(TIMES, series, smooth=0)
    with pytest.raises(ParameterError, match="trend"):
        detect_pulses(TIMES, series, trend="quadratic")
    with pytest.raises(ParameterError, match="fraction"):
        detect_pulses(TIMES, series, fraction=1.0)
    with pytest.raises(ParameterError, match="quantity"):
        detect_pulses(TIMES, series, quantity="volume")
    # a negative value in a column that is not analysed does not matter
    detect_pulses(TIMES, bad, cells=[0, 1])


def table_of(rows):
    return np.array([(c, t0, d, True, 0.1, 0.5) for c, t0, d in rows], dtype=PULSE_DTYPE)


def test_compare_tables_counts_and_errors():
    reference = table_of([(1, 2.0, 2.0), (1, 6.0, 1.5), (2, 3.0, 2.0), (4, 0.0, 1.0)])
    found = table_of([(1, 2.2, 2.5),        # matches (1, 2.0)
                      (1, 6.1, 1.2),        # matches (1, 6.0)
                      (1, 9.0, 1.0),        # spurious: no reference near
                      (2, 4.5, 2.0),        # too far from (2, 3.0): spurious, and that one missed
                      (3, 1.0, 1.0)])       # spurious: a cell without reference pulses
    res = compare_tables(found, reference, tolerance=1.0)
    assert (res["found"], res["missed"], res["spurious"]) == (2, 2, 3)
    assert (res["n_found"], res["n_reference"]) == (5, 4)
    np.testing.assert_allclose(res["t0_errors"], [0.2, 0.1])
    np.testing.assert_allclose(res["duration_errors"], [0.5, -0.3])
    assert res["t0_error"] == pytest.approx(0.15)
    assert res["duration_error"] == pytest.approx(0.4)
    np.testing.assert_allclose(res["duration_relative_errors"], [0.25, -0.2])
    assert res["amplitude_ratios"] == [1.0, 1.0]
    assert {(p["cell"], p["t0"]) for p in res["missed_pulses"]} == {(2, 3.0), (4, 0.0)}
    assert {(p["cell"], p["t0"]) for p in res["spurious_pulses"]} == {(1, 9.0), (2, 4.5),
                                                                      (3, 1.0)}
    # a wider tolerance matches (2, 4.5) with (2, 3.0)
    wide = compare_tables(found, reference, tolerance=2.0)
    assert (wide["found"], wide["missed"], wide["spurious"]) == (3, 1, 2)
    # restricted to some cells
    only = compare_tables(found, reference, cells=[1])
    assert (only["found"], only["missed"], only["spurious"]) == (2, 0, 1)


def test_compare_tables_matches_one_to_one_nearest_first():
    reference = table_of([(0, 2.0, 1.0), (0, 2.6, 1.0)])
    found = table_of([(0, 2.5, 1.0)])
    res = compare_tables(found, reference)
    assert (res["found"], res["missed"], res["spurious"]) == (1, 1, 0)
    assert res["matches"][0]["t0_reference"] == 2.6
    none = compare_tables(table_of([]), reference)
    assert (none["found"], none["missed"], none["t0_error"]) == (0, 2, None)
    with pytest.raises(ParameterError, match="field"):
        compare_tables(np.zeros(3), reference)
