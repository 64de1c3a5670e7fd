"""Edges of the exponential fits against references written here (mutation-testing survivors).

``analysis.exponential_fits`` solves its least-squares problems with a Levenberg-Marquardt
iteration of its own and hands the series it does not finish to ``exponential_fit``
(``scipy.optimize.curve_fit``), whose result is only a few 1e-8 to 1e-7 of ``tau`` from the
optimum. Tests that accept ``curve_fit``'s accuracy cannot see whether the iteration itself
works, so here the references are:

- the optimum of the least-squares problem found by Newton's method on the exact gradient and
  Hessian of the sum of squares, written out by hand and iterated in extended precision
  (``numpy.longdouble``) from the fit (the iteration's converged rows are within ~1e-12 of it);
- the linear least-squares amplitude (and offset) at ``tau = tau_hi`` by ``numpy.linalg.lstsq``,
  for a series whose ``tau`` runs off (documented: taken to the upper bound ``1e3 (t[-1] - t0)``);
- the invariance of the whole procedure under a scaling of the data (every tolerance and floor
  is relative to ``max |x|``): ``x -> c x`` scales ``amplitude`` and ``offset`` by ``c`` and
  leaves ``tau``, its standard error and ``success`` unchanged;
- ``r2 = 1 - SSR / SST`` computed by hand from the returned parameters;
- the documented start of the fits (``_start``): ``amplitude`` = the total change, or the
  largest change when the total is 0.
"""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.analysis import _start, exponential_fit, exponential_fits

T = np.linspace(0.0, 3.0, 31)
TAUS = np.array([0.2, 0.5, 0.9])
AMPS = np.array([0.3, -0.2, 0.15])


def _noisy(seed=5, noise=0.005):
    rng = np.random.default_rng(seed)
    clean = 0.02 + AMPS[:, None] * (1 - np.exp(-T / TAUS[:, None]))
    return clean + noise * rng.standard_normal(clean.shape)


def _solve(a, b):
    """Gaussian elimination with partial pivoting on Python lists of longdouble scalars
    (``numpy.linalg.solve`` has no extended precision)."""
    n = len(b)
    a = [list(row) for row in a]
    b = list(b)
    for i in range(n):
        p = max(range(i, n), key=lambda k: abs(a[k][i]))
        a[i], a[p], b[i], b[p] = a[p], a[i], b[p], b[i]
        for k in range(i + 1, n):
            f = a[k][i] / a[i][i]
            for j in range(i, n):
                a[k][j] -= f * a[i][j]
            b[k] -= f * b[i]
    x = [np.longdouble(0)] * n
    for i in reversed(range(n)):
        x[i] = (b[i] - sum(a[i][j] * x[j] for j in range(i + 1, n))) / a[i][i]
    return x


def _optimum(t, y, start, fit_offset):
    """The least-squares optimum of ``offset + A (1 - exp(-s / tau))`` near ``start``, by
    Newton's method in extended precision: gradient ``J^T r`` and Hessian
    ``J^T J - sum r d2m/dp2`` with ``d2m/(dA dtau) = -s e / tau^2`` and
    ``d2m/dtau^2 = A s e (2 / tau^3 - s / tau^4)`` (``e = exp(-s / tau)``)."""
    ld = np.longdouble
    s = np.asarray(t, ld) - ld(t[0])
    y = np.asarray(y, ld)
    p = [ld(v) for v in start][: 2 + fit_offset]
    for _ in range(20):
        amp, tau = p[0], p[1]
        off = p[2] if fit_offset else ld(0)
        e = np.exp(-s / tau)
        r = y - off - amp * (1 - e)
        jac = [1 - e, -amp * s * e / tau**2] + ([np.ones_like(s)] if fit_offset else [])
        second = {(0, 1): -s * e / tau**2, (1, 1): amp * s * e * (2 / tau**3 - s / tau**4)}
        k = len(p)
        hess = [[np.sum(jac[i] * jac[j]) - np.sum(r * second.get((min(i, j), max(i, j)), 0 * s))
                 for j in range(k)] for i in range(k)]
        grad = [np.sum(jac[i] * r) for i in range(k)]
        step = _solve(hess, grad)
        p = [p[i] + step[i] for i in range(k)]
    return np.array(p, dtype=float)


def _reference_taus(fits, y, fit_offset):
    return np.array([_optimum(T, y[i], [fits["amplitude"][i], fits["tau"][i],
                                        fits["offset"][i]], fit_offset)[1]
                     for i in range(len(y))])


# ------------------------------------------------------------------------------------------------
def test_batch_fits_reach_the_extended_precision_optimum():
    """Every series of a batch is solved by the iteration itself to ~1e-13 of the optimum
    (checked at 1e-11), far closer than ``curve_fit``'s 1e-10 .. 1e-8 for these series: a broken
    Gauss-Newton matrix or Newton term would leave them to ``curve_fit``."""
    y = _noisy()
    for fit_offset in (True, False):
        fits = exponential_fits(T, y, fit_offset=fit_offset)
        assert fits["success"].all()
        ref = _reference_taus(fits, y, fit_offset)
        np.testing.assert_allclose(fits["tau"], ref, rtol=1e-11, atol=0)


def test_a_single_series_is_solved_by_the_iteration_too():
    """A batch of one series (``x`` of shape (N,)) reaches the same extended-precision optimum
    to 1e-11: the iteration runs for the last (here: only) unfinished row as well."""
    y = _noisy()
    for i in range(len(y)):
        fit = exponential_fits(T, y[i])
        assert fit["tau"].shape == () and bool(fit["success"])
        ref = _optimum(T, y[i], [fit["amplitude"], fit["tau"], fit["offset"]], True)[1]
        assert float(fit["tau"]) == pytest.approx(ref, rel=1e-11, abs=0)


@pytest.mark.parametrize("fit_offset", [True, False])
def test_runaway_series_end_at_the_upper_bound_with_the_linear_least_squares_fit(fit_offset):
    """A straight line has no finite ``tau``: with ``max_tau_window = 1`` its ``tau`` passes
    10 windows early and the series is taken to ``tau_hi = 1e3 (t[-1] - t0)`` exactly (not
    just near it, as ``curve_fit``'s interior-point iterates would end), with the amplitude (and
    offset) of linear least squares in ``1 - exp(-s / tau_hi)`` (and 1) by ``numpy.linalg.lstsq``,
    and rejected."""
    t = np.linspace(0.0, 2.0, 21)
    x = 0.01 * t
    fit = exponential_fits(t, np.stack([x, 2 * x]), fit_offset=fit_offset, max_tau_window=1.0)
    tau_hi = 1e3 * 2.0
    assert not fit["success"].any()
    assert fit["tau"].tolist() == [tau_hi, tau_hi]
    phi = -np.expm1(-t / tau_hi)
    design = np.stack([phi, np.ones_like(t)], axis=1) if fit_offset else phi[:, None]
    for row, c in ((0, 1.0), (1, 2.0)):
        coef = np.linalg.lstsq(design, c * x, rcond=None)[0]
        assert fit["amplitude"][row] == pytest.approx(coef[0], rel=1e-9)
        assert fit["offset"][row] == pytest.approx(coef[1] if fit_offset else 0.0,
                                                   abs=1e-12 * c * x.max())
    one = exponential_fits(t, x, fit_offset=fit_offset, max_tau_window=1.0)
    assert float(one["tau"]) == tau_hi


@pytest.mark.parametrize("fit_offset", [True, False])
@pytest.mark.parametrize("c", [1e-6, 1e6])
def test_batch_fits_are_invariant_under_scaling_the_data(c, fit_offset):
    """``x -> c x``: ``tau`` (to 1e-12), ``amplitude / c`` and ``offset / c`` unchanged, the
    standard error of ``tau`` (to 1e-8; its floor is relative to max |x|) and ``success`` too.
    Exact data are included: their fit is decided by the floors alone, and a nearly constant
    series of small values must not be taken for constant data (ptp <= 1e-12 max |x|)."""
    clean = 0.02 + 0.3 * (1 - np.exp(-T / 0.5))
    y = np.vstack([_noisy(), clean, clean + 0.1 * np.sin(4 * T)])
    ref = exponential_fits(T, y, fit_offset=fit_offset)
    got = exponential_fits(T, c * y, fit_offset=fit_offset)
    assert ref["success"].all()
    assert got["success"].tolist() == ref["success"].tolist()
    np.testing.assert_allclose(got["tau"], ref["tau"], rtol=1e-12)
    np.testing.assert_allclose(got["amplitude"] / c, ref["amplitude"], rtol=1e-12)
    np.testing.assert_allclose(got["offset"] / c, ref["offset"], rtol=1e-10, atol=1e-15)
    np.testing.assert_allclose(got["tau_stderr"], ref["tau_stderr"], rtol=1e-8)
    np.testing.assert_allclose(got["r2"], ref["r2"], rtol=1e-12)


def test_r2_is_one_minus_ssr_over_sst():
    """``r2 = 1 - SSR / SST`` with ``SSR`` the sum of squared residuals at the returned
    parameters and ``SST = sum (x - mean x)^2``, by hand, for both fits (to 1e-9)."""
    y = _noisy(seed=11, noise=0.02)
    fits = exponential_fits(T, y)
    for i in range(len(y)):
        one = exponential_fit(T, y[i])
        for f in (one, {k: v[i] for k, v in fits.items()}):
            model = f["offset"] + f["amplitude"] * (1 - np.exp(-T / f["tau"]))
            r2 = 1 - np.sum((y[i] - model) ** 2) / np.sum((y[i] - y[i].mean()) ** 2)
            assert 0.5 < r2 < 0.999
            assert float(f["r2"]) == pytest.approx(r2, rel=1e-9)


def test_start_uses_the_largest_change_when_the_total_change_is_zero():
    """The documented start: ``offset`` = first value, ``amplitude`` = last - first, or, when
    that is 0, the largest deviation from the first value (with its sign); ``tau`` = the first
    time where the change covers ``1 - 1/e`` of the amplitude. Hand values for rows that end
    where they start, and for one whose total change is exactly 1 with a larger overshoot
    (which must keep amplitude 1)."""
    s = np.arange(6.0)
    y = np.array([[0.0, 0.5, 2.0, 1.0, 0.5, 0.0],      # total 0, largest +2 at s = 2
                  [1.0, 0.8, -2.0, 0.0, 0.5, 1.0],     # total 0, largest -3 at s = 2
                  [0.0, 0.5, 1.5, 1.2, 1.1, 1.0]])     # total 1, overshoot 1.5 at s = 2
    amp, tau, off, tau_lo, tau_hi = _start(s, y, True)
    np.testing.assert_array_equal(off, [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(amp, [2.0, -3.0, 1.0])
    # first time covering 1 - 1/e = 0.632 of the amplitude: s = 2 (2.0 / 2), s = 2 (-3 / -3),
    # s = 2 (1.5 / 1 >= 0.632; 0.5 / 1 at s = 1 is not)
    np.testing.assert_array_equal(tau, [2.0, 2.0, 2.0])
    assert (tau_lo, tau_hi) == (1e-3, 5e3)
    amp2, _, off2, _, _ = _start(s, y[:1], False)
    assert amp2.tolist() == [2.0] and off2.tolist() == [0.0]
