"""The standard error of tau from the exponential fits against a formula written here (issue 24).

``analysis.exponential_fit`` (one series) and ``analysis.exponential_fits`` (many) share their
statistics code, so comparing them with each other cannot find an error in it. Here the
standard error is computed from its definition for ordinary least squares,

    se(tau) = sqrt( s^2 [(J^T J)^-1]_(tau, tau) ),   s^2 = SSR / (N - p),

with ``J`` the Jacobian of ``offset + amplitude (1 - exp(-t / tau))`` written out by hand at the
optimum (found by MINPACK's Levenberg-Marquardt, ``least_squares(method="lm")``), ``N`` the
number of points and ``p`` the number of fitted parameters (3 with the offset, 2 without), and
checked against ``scipy.optimize.curve_fit``'s covariance (``absolute_sigma=False``, which
scales by ``SSR / (N - p)``). At 12 points leaving out the ``N - p`` correction makes the
standard error sqrt(9/12) = 0.866 times the right one (13 % low).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import curve_fit, least_squares

from vertexpulse.analysis import exponential_fit, exponential_fits

N = 12
T = np.linspace(0.0, 2.2, N)


def _series(seed: int, tau=0.6, amplitude=0.3, offset=0.05, noise=0.01):
    rng = np.random.default_rng(seed)
    return offset + amplitude * (1 - np.exp(-T / tau)) + noise * rng.standard_normal(N)


def _model(t, amplitude, tau, offset=0.0):
    return offset + amplitude * (1 - np.exp(-t / tau))


def _jacobian(t, amplitude, tau, with_offset):
    """d model / d (amplitude, tau[, offset]), by hand, shape (N, p)."""
    e = np.exp(-t / tau)
    cols = [1 - e, -amplitude * t * e / tau ** 2]
    if with_offset:
        cols.append(np.ones_like(t))
    return np.stack(cols, axis=1)


def _stderr_by_hand(y, with_offset):
    """The optimum (Levenberg-Marquardt from the truth) and se(tau) from the definition."""
    p0 = [0.3, 0.6, 0.05][: 2 + with_offset]

    def resid(p):
        return _model(T, *p) - y
    opt = least_squares(resid, p0, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15).x
    J = _jacobian(T, opt[0], opt[1], with_offset)
    n_par = J.shape[1]
    s2 = np.sum(resid(opt) ** 2) / (N - n_par)
    cov = s2 * np.linalg.inv(J.T @ J)
    return opt, float(np.sqrt(cov[1, 1]))


@pytest.mark.parametrize("with_offset", [True, False])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tau_standard_error_is_the_least_squares_formula(seed, with_offset):
    y = _series(seed) if with_offset else _series(seed, offset=0.0)
    opt, se = _stderr_by_hand(y, with_offset)
    # scipy's covariance, an independent implementation of the same definition
    f = _model if with_offset else (lambda t, a, tau: _model(t, a, tau))
    popt, pcov = curve_fit(f, T, y, p0=opt, absolute_sigma=False)
    assert np.sqrt(pcov[1, 1]) == pytest.approx(se, rel=1e-6)
    one = exponential_fit(T, y, fit_offset=with_offset)
    assert one["success"], one["message"]
    assert one["tau"] == pytest.approx(opt[1], rel=1e-7)
    assert one["tau_stderr"] == pytest.approx(se, rel=1e-6)
    many = exponential_fits(T, np.stack([y, y]), fit_offset=with_offset)
    assert many["success"].all()
    np.testing.assert_allclose(many["tau_stderr"], se, rtol=1e-6)
    # the N - p correction is large enough at 12 points to be seen at rel = 1e-6
    n_par = 2 + with_offset
    assert abs(np.sqrt((N - n_par) / N) - 1) > 0.05


def test_standard_error_scales_with_the_noise_and_is_floored_for_exact_data():
    """Doubling the residuals (noise) doubles se(tau); exact data get the floor
    sqrt([(J^T J)^-1]_(tau, tau)) * 1e-8 max|y| (documented), not zero."""
    clean = _model(T, 0.3, 0.6, 0.05)
    y = _series(4)
    twice = clean + 2 * (y - clean)
    a, b = exponential_fit(T, y), exponential_fit(T, twice)
    _, se_a = _stderr_by_hand(y, True)
    _, se_b = _stderr_by_hand(twice, True)
    assert a["tau_stderr"] == pytest.approx(se_a, rel=1e-6)
    assert b["tau_stderr"] == pytest.approx(se_b, rel=1e-6)
    assert se_b == pytest.approx(2 * se_a, rel=0.05)
    exact = exponential_fit(T, clean)
    J = _jacobian(T, 0.3, 0.6, True)
    floor = np.sqrt(np.linalg.inv(J.T @ J)[1, 1]) * 1e-8 * np.abs(clean).max()
    assert exact["tau_stderr"] == pytest.approx(floor, rel=1e-4)


def _fell_back(monkeypatch, t, x, **kw):
    """Whether exponential_fits handed the series to the one-by-one curve_fit fallback (its
    batched iteration did not converge within ``max_iter``)."""
    import importlib

    mod = importlib.import_module("vertexpulse.analysis")
    calls = []
    real = mod.exponential_fit

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(mod, "exponential_fit", spy)
    out = mod.exponential_fits(t, x, **kw)
    return bool(calls), out


def test_batched_fit_converges_like_newton_on_a_large_residual_series(monkeypatch):
    """Near its optimum the batched iteration takes Newton steps with the residuals'
    second-derivative term (d2m/dlog tau^2 = A z e^-z (1 - z)); on this noisy series (noise
    1.5x the signal) it converges in 7 iterations. With that term wrong (1 - z -> 2 - z) it
    needed 43 and fell back to curve_fit at max_iter = 10 (the mutant analysis.py:508)."""
    t = np.linspace(0, 3, 31)
    rng = np.random.default_rng(7)
    series = [0.2 * (1 - np.exp(-t / 0.5)) + s * rng.standard_normal(t.size)
              for s in (0.05, 0.1, 0.2, 0.3, 0.5) for _ in range(6)]
    x = series[22]                     # noise 0.3, the fifth draw
    fell, out = _fell_back(monkeypatch, t, x[None], fit_offset=True, max_iter=10)
    assert not fell
    # and where it stopped is a stationary point of the sum of squares (central differences in
    # amplitude, log tau, offset; a rejected fit, in a basin of its own: the scalar fit's
    # curve_fit ends in another one)
    q = np.array([out["amplitude"][0], np.log(out["tau"][0]), out["offset"][0]])

    def ssr(q):
        return np.sum((x - q[0] * (1 - np.exp(-t / np.exp(q[1]))) - q[2]) ** 2)

    h = 1e-6
    grad = [(ssr(q + h * e) - ssr(q - h * e)) / (2 * h) for e in np.eye(3)]
    assert np.max(np.abs(grad)) < 1e-6 * ssr(q)
