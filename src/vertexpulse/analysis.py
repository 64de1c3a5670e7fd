"""Response of the cells to the activity, and relaxation times: pure functions on run datasets.

:func:`response` turns a run dataset (:meth:`~vertexpulse.solve.result.Trajectory.to_xarray`) into
the
net contraction ``R`` and the change of anisotropy ``Q`` of every cell with respect to the relaxed
state (paper Sec. IV). :func:`exponential_fit` fits a saturating exponential to one such time
series, giving the relaxation times ``tau_R`` and ``tau_Q`` of Sec. IV B.

Nothing here reads or writes files or draws anything.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import xarray as xr
from scipy.optimize import OptimizeWarning, curve_fit

__all__ = ["response", "relax_index", "exponential_fit", "exponential_fits", "TIME_TOL"]

#: Largest distance between ``t_relax`` and the output time taken as the relaxed state.
TIME_TOL = 1e-9

_CELL_ATTRS = {"mesh": "mesh", "location": "face"}


def relax_index(times, t_relax: float, tol: float = TIME_TOL) -> int:
    """Index of the output time nearest to ``t_relax``.

    Parameters
    ----------
    times : array_like of shape (T,)
        Output times.
    t_relax : float
    tol : float
        The nearest output time must lie within ``tol`` of ``t_relax``.

    Returns
    -------
    int

    Raises
    ------
    ValueError
        No output time within ``tol`` of ``t_relax`` (the message names both times).
    """
    times = np.asarray(times, dtype=float)
    t_relax = float(t_relax)
    if times.ndim != 1 or times.size == 0:
        raise ValueError(f"no output times to take the relaxed state t_relax = {t_relax!r} from")
    if not math.isfinite(t_relax):
        raise ValueError(f"t_relax must be finite, got {t_relax!r}")
    k = int(np.argmin(np.abs(times - t_relax)))
    if not abs(times[k] - t_relax) <= tol:
        raise ValueError(f"no output time within {tol:g} of t_relax = {t_relax!r}; the nearest "
                         f"is t = {float(times[k])!r} (add t_relax to the output times)")
    return k


def response(ds: xr.Dataset, t_relax: float | None = None) -> xr.Dataset:
    """Net contraction ``R`` and change of anisotropy ``Q`` of every cell, relative to relaxation.

    Parameters
    ----------
    ds : xarray.Dataset
        A run dataset with ``cell_area`` and ``cell_anisotropy`` (= b/a) of dims (time, cell) and
        the coordinate ``time``.
    t_relax : float, optional
        Time of the relaxed state; default ``ds.attrs["t_relax"]``. The relaxed state is the
        output time nearest to it, which must lie within :data:`TIME_TOL` of it.

    Returns
    -------
    xarray.Dataset
        ``R`` and ``Q`` of dims (time, cell) on the run's time coordinate, ``target`` (cell) if
        the run has it, and the attribute ``t_relax`` (the output time used).

    Raises
    ------
    ValueError
        No ``t_relax`` given nor in the attributes, or no output time within :data:`TIME_TOL`.
    KeyError
        ``cell_area`` or ``cell_anisotropy`` missing.

    Notes
    -----
    Paper Sec. IV, the definitions of the net contraction and the change of anisotropy, taken at
    every output time ``t`` instead of only the final one:

    .. math:: R_c(t) = \\frac{A_c^{(\\text{relax})} - A_c(t)}{A_c^{(\\text{relax})}}, \\qquad
              Q_c(t) = \\frac{b_c^{(\\text{relax})}}{a_c^{(\\text{relax})}}
                       - \\frac{b_c(t)}{a_c(t)},

    with ``a_c >= b_c`` the semi-axes of the ellipse fitted to cell ``c`` (the run's
    ``cell_anisotropy``). ``R > 0`` is a contraction, ``Q > 0`` an elongation. Both vanish at the
    relaxed time.

    References
    ----------
    Pérez-Verdugo, Reig, Cerda, Concha & Soto, arXiv:2106.00824, Sec. IV, equations for
    :math:`R_c` and :math:`Q_c`.
    """
    if t_relax is None:
        if "t_relax" not in ds.attrs:
            raise ValueError("t_relax not given and the dataset has no 't_relax' attribute")
        t_relax = ds.attrs["t_relax"]
    k = relax_index(ds["time"].values, t_relax)
    area = ds["cell_area"].transpose("time", "cell")
    q = ds["cell_anisotropy"].transpose("time", "cell")
    a_relax = area.isel(time=k, drop=True)
    q_relax = q.isel(time=k, drop=True)
    t_used = float(ds["time"].values[k])
    R = ((a_relax - area) / a_relax).transpose("time", "cell").assign_attrs(
        units="1", long_name="net contraction (A_relax - A) / A_relax",
        comment="R_c of arXiv:2106.00824 Sec. IV", **_CELL_ATTRS)
    Q = (q_relax - q).transpose("time", "cell").assign_attrs(
        units="1", long_name="change of anisotropy (b/a)_relax - b/a",
        comment="Q_c of arXiv:2106.00824 Sec. IV", **_CELL_ATTRS)
    out = xr.Dataset({"R": R, "Q": Q})
    if "target" in ds:
        out["target"] = ds["target"]
    out.attrs.update(t_relax=t_used,
                     title="cell response relative to the relaxed state (arXiv:2106.00824 Sec. IV)")
    return out


# ================================================================================================
# exponential relaxation
# ================================================================================================
def _saturating(s, amplitude, tau, offset):
    return offset + amplitude * -np.expm1(-s / tau)


def _saturating_jac(s, amplitude, tau, offset):
    """Derivatives of :func:`_saturating` in (amplitude, tau, offset), stacked on a last axis."""
    e = np.exp(-s / tau)
    return np.stack(np.broadcast_arrays(-np.expm1(-s / tau), -amplitude * s * e / tau**2,
                                        np.ones_like(s)), axis=-1)


def _failed(message: str, t0: float = math.nan, **known) -> dict:
    out = {"amplitude": math.nan, "tau": math.nan, "offset": math.nan, "rmse": math.nan,
           "r2": math.nan, "success": False, "t0": t0, "tau_stderr": math.nan,
           "message": message}
    out.update(known)
    return out


def _start(s, y, fit_offset: bool):
    """Initial guesses and ``tau`` bounds of the fits of the rows ``y`` (m, N) over ``s`` (N,).

    ``offset`` = first value (or 0), ``amplitude`` = total change (or the largest one when the
    total is 0), ``tau`` = the first time that covers ``1 - 1/e`` of it (``span / 3`` if none),
    kept within ``[10 tau_lo, tau_hi / 10]``; ``tau`` in ``[1e-3 dt_min, 1e3 span]``.
    Returns ``amplitude, tau, offset`` (each (m,)) and ``tau_lo, tau_hi``.
    """
    span = float(s[-1])
    off0 = y[:, 0].copy() if fit_offset else np.zeros(len(y))
    amp0 = y[:, -1] - off0
    zero = amp0 == 0.0
    if zero.any():
        k = np.argmax(np.abs(y[zero] - off0[zero, None]), axis=1)
        amp0[zero] = y[zero, k] - off0[zero]
    with np.errstate(all="ignore"):
        hit = (y - off0[:, None]) / amp0[:, None] >= 1 - math.exp(-1)
    first = np.argmax(hit, axis=1)
    crossed = hit[np.arange(len(y)), first] & (s[first] > 0)
    tau0 = np.where(crossed, s[first], span / 3)
    dt_min = float(np.min(np.diff(s)))
    tau_lo, tau_hi = 1e-3 * dt_min, 1e3 * span
    tau0 = np.minimum(np.maximum(tau0, 10 * tau_lo), tau_hi / 10)
    return amp0, tau0, off0, tau_lo, tau_hi


def _statistics(s, y, popt, n_par: int, scale):
    """``rmse``, ``r2`` and the standard error of ``tau`` of the fits ``popt`` (m, 3) (amplitude,
    tau, offset) of the rows ``y`` (m, N); ``scale`` (m,) = ``max |y|`` of each row.

    The standard error is ``sqrt([(J^T J)^-1]_(tau, tau) s^2)`` with ``J`` the Jacobian at the
    optimum (from its untruncated SVD) and the residual variance ``s^2`` floored at
    ``(1e-8 scale)^2``, so that exact data do not make any ``tau`` look identified.
    """
    a, tau, c = popt[:, 0:1], popt[:, 1:2], popt[:, 2:3]
    with np.errstate(all="ignore"):         # overflow here shows up as non-finite values
        resid = y - _saturating(s, a, tau, c)
        ssr = np.sum(resid**2, axis=1)
        rmse = np.sqrt(np.mean(resid**2, axis=1))
        ss_tot = np.sum((y - y.mean(axis=1, keepdims=True)) ** 2, axis=1)
        r2 = np.where(ss_tot > 0, 1.0 - ssr / np.where(ss_tot > 0, ss_tot, 1.0), math.nan)
        jac = _saturating_jac(s, a, tau, c)[..., :n_par]
        try:
            _, sv, vt = np.linalg.svd(jac, full_matrices=False)
            tau_var = np.sum((vt[:, :, 1] / sv) ** 2, axis=1)
        except np.linalg.LinAlgError:
            tau_var = np.full(len(y), math.inf)
        tau_var *= np.maximum(ssr / (s.size - n_par), (1e-8 * scale) ** 2)
        tau_stderr = np.where(np.isfinite(tau_var) & (tau_var >= 0), np.sqrt(tau_var), math.inf)
    return rmse, r2, tau_stderr


#: Why a fit is rejected, by the code :func:`_verdict` gives (0: identified).
_REJECTED = {1: "non-finite fit parameters",
             2: "tau = {tau:g} at its bound [{tau_lo:g}, {tau_hi:g}]: not identifiable",
             3: "tau = {tau:g} is longer than {max_tau_window:g} windows of {span:g}: "
                "not identifiable",
             4: "tau = {tau:g} with standard error {tau_stderr:g}: not identifiable"}


def _verdict(est: dict, tau_lo, tau_hi, span, max_rel_stderr, max_tau_window):
    """0 where the fit ``est`` (arrays) identifies ``tau``, else the :data:`_REJECTED` code."""
    tau, stderr = np.asarray(est["tau"]), np.asarray(est["tau_stderr"])
    finite = np.all([np.isfinite(est[k]) for k in ("amplitude", "tau", "offset", "rmse")],
                    axis=0)
    with np.errstate(invalid="ignore"):
        return np.select([~finite, (tau <= tau_lo * (1 + 1e-6)) | (tau >= tau_hi * (1 - 1e-6)),
                          tau > max_tau_window * span, ~(stderr < max_rel_stderr * tau)],
                         [1, 2, 3, 4], 0)


def exponential_fit(t, x, *, fit_offset: bool = True, max_rel_stderr: float = 0.5,
                    max_tau_window: float = 10.0) -> dict:
    """Fit ``x(t) ≈ offset + amplitude (1 - exp(-(t - t0) / tau))`` from the first time ``t0``.

    Parameters
    ----------
    t : array_like of shape (N,)
        Times, increasing; ``t0 = t[0]``.
    x : array_like of shape (N,)
        Values, e.g. ``R`` or ``Q`` of one cell from ``t_relax`` on. Non-finite points are
        ignored.
    fit_offset : bool
        Fit the value at ``t0`` (``offset``); with False it is fixed at 0, the paper's form
        ``x_inf (1 - exp(-(t - t0) / tau))`` with ``x_inf = amplitude``.
    max_rel_stderr : float
        ``tau`` counts as identified only if its standard error is below this fraction of it.
    max_tau_window : float
        ... and only if it is at most this many times the fitted window ``t[-1] - t0`` (beyond,
        the window sees only the initial, nearly linear, part of the relaxation).

    Returns
    -------
    dict
        ``amplitude`` (``x_inf - offset``), ``tau``, ``offset``, ``rmse``, ``r2``, ``success``
        and also ``t0``, ``tau_stderr`` and ``message``. With ``success = False`` the parameters
        are NaN (or the rejected estimates, with the reason in ``message``).

    Raises
    ------
    ValueError
        Only for unusable arguments: ``t`` and ``x`` not 1-D of the same length. A fit that fails
        or a ``tau`` that the data cannot fix gives ``success = False``, never an exception.

    See Also
    --------
    exponential_fits : the same fit of many series at once (what the sweeps use).

    Notes
    -----
    ``scipy.optimize.curve_fit`` (trust-region reflective, analytic Jacobian) with initial
    guess ``offset = x[0]``, ``amplitude = x[-1] - x[0]`` and ``tau`` the time to cover
    ``1 - 1/e`` of the change, and bounds ``tau`` in ``[1e-3 dt_min, 1e3 (t[-1] - t0)]``. The fit
    is rejected (``success = False``) for constant data, fewer points than parameters plus one,
    a ``tau`` at its bounds, a ``tau`` longer than ``max_tau_window`` windows, or a ``tau``
    whose standard error is not below ``max_rel_stderr * tau`` (e.g. a step faster than the
    sampling). The standard error comes from the Jacobian at the optimum with the residual
    variance floored at ``(1e-8 max|x|)^2``, so that exact data do not pass any ``tau`` as
    identified. The relaxation times ``tau_R`` and ``tau_Q`` of arXiv:2106.00824 Sec. IV B.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.shape != t.shape:
        raise ValueError(f"t and x must be 1-D of equal length, got shapes {t.shape} and {x.shape}")
    if t.size == 0:
        return _failed("no data")
    t0 = float(t[0])
    if not math.isfinite(t0):
        return _failed("the first time is not finite")
    keep = np.isfinite(t) & np.isfinite(x)
    s, y = t[keep] - t0, x[keep]
    n_par = 3 if fit_offset else 2
    if s.size < n_par + 1:
        return _failed(f"{s.size} finite points, need at least {n_par + 1}", t0)
    if np.any(np.diff(s) <= 0):
        return _failed("times are not strictly increasing", t0)
    span = float(s[-1])
    scale = max(float(np.max(np.abs(y))), np.finfo(float).tiny)
    if np.ptp(y) <= 1e-12 * scale or span <= 0:
        return _failed("constant data: tau is not identifiable", t0)

    amp0, tau0, off0, tau_lo, tau_hi = _start(s, y[None], fit_offset)
    if fit_offset:
        f, jac = _saturating, _saturating_jac
        p0 = [float(amp0[0]), float(tau0[0]), float(off0[0])]
        bounds = ([-np.inf, tau_lo, -np.inf], [np.inf, tau_hi, np.inf])
    else:
        def f(s_, amplitude, tau):
            return _saturating(s_, amplitude, tau, 0.0)

        def jac(s_, amplitude, tau):
            return _saturating_jac(s_, amplitude, tau, 0.0)[:, :2]
        p0 = [float(amp0[0]), float(tau0[0])]
        bounds = ([-np.inf, tau_lo], [np.inf, tau_hi])
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("error", OptimizeWarning)
            popt, _ = curve_fit(f, s, y, p0=p0, bounds=bounds, jac=jac, method="trf",
                                x_scale="jac", ftol=1e-14, xtol=1e-14, gtol=1e-14,
                                max_nfev=2000)
    except (RuntimeError, ValueError, OptimizeWarning, np.linalg.LinAlgError) as err:
        return _failed(f"curve_fit failed: {err}", t0)
    amplitude, tau = float(popt[0]), float(popt[1])
    offset = float(popt[2]) if fit_offset else 0.0
    rmse, r2, tau_stderr = _statistics(s, y[None], np.array([[amplitude, tau, offset]]), n_par,
                                       np.array([scale]))
    est = {"amplitude": amplitude, "tau": tau, "offset": offset, "rmse": float(rmse[0]),
           "r2": float(r2[0]), "tau_stderr": float(tau_stderr[0])}
    code = int(_verdict(est, tau_lo, tau_hi, span, max_rel_stderr, max_tau_window))
    if code:
        return _failed(_REJECTED[code].format(tau_lo=tau_lo, tau_hi=tau_hi, span=span,
                                              max_tau_window=max_tau_window, **est), t0, **est)
    return {**est, "success": True, "t0": t0, "message": "ok"}


def exponential_fits(t, x, *, fit_offset: bool = True, max_rel_stderr: float = 0.5,
                     max_tau_window: float = 10.0, max_iter: int = 400) -> dict:
    """:func:`exponential_fit` of many series at once.

    Parameters
    ----------
    t : array_like of shape (N,)
        Times, strictly increasing and finite; ``t0 = t[0]``.
    x : array_like of shape (..., N)
        One series per leading index.
    fit_offset, max_rel_stderr, max_tau_window
        As in :func:`exponential_fit`.
    max_iter : int
        Levenberg-Marquardt iterations; a series not converged by then is fitted by
        :func:`exponential_fit`.

    Returns
    -------
    dict
        ``amplitude``, ``tau``, ``offset``, ``rmse``, ``r2``, ``tau_stderr`` (float arrays) and
        ``success`` (bool array), each of shape ``x.shape[:-1]``, with the meaning and the
        acceptance rules of :func:`exponential_fit`. Where ``success`` is False the entries are
        the rejected estimates, NaN where there are none (constant data); ask
        :func:`exponential_fit` for the reason.

    Raises
    ------
    ValueError
        ``t`` not 1-D, or the last axis of ``x`` not of its length.

    Notes
    -----
    The same least-squares problem, initial guess, bounds and acceptance rules as
    :func:`exponential_fit`, solved for all fully finite series together in ``(amplitude,
    log tau[, offset])`` by a vectorised Levenberg-Marquardt iteration (damped Gauss-Newton
    steps into the optimum's basin, then damped Newton steps), with ``log tau`` kept within the
    bounds. The two accept and reject the same series and agree on ``tau`` to ``curve_fit``'s
    own accuracy, a few 1e-7 of it and about 1e-6 of its standard error (tested on sweep
    series). A series whose ``tau`` passes ``10 max_tau_window`` windows on the way is taken to
    the upper bound of ``tau``, with the amplitude (and offset) that fit best there, and rejected
    at that bound: where ``curve_fit`` ends such valleys, after hundreds of steps. Series with
    non-finite values, and series not converged in ``max_iter`` iterations, go through
    :func:`exponential_fit` one by one. On the sweeps' series: about 70 us a series, against
    about 5 ms through ``curve_fit``.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.ndim < 1 or x.shape[-1] != t.size:
        raise ValueError(f"t must be 1-D and the last axis of x of its length, got shapes "
                         f"{t.shape} and {x.shape}")
    shape = x.shape[:-1]
    y = x.reshape(math.prod(shape), t.size)
    keys = ("amplitude", "tau", "offset", "rmse", "r2", "tau_stderr")
    out = {k: np.full(len(y), math.nan) for k in keys}
    out["success"] = np.zeros(len(y), dtype=bool)
    n_par = 3 if fit_offset else 2
    s = t - t[0] if t.size else t
    regular = (t.size >= n_par + 1 and bool(np.isfinite(t).all())
               and bool(np.all(np.diff(s) > 0)))
    finite = np.isfinite(y).all(axis=1) if regular else np.zeros(len(y), dtype=bool)
    with np.errstate(invalid="ignore"):
        scale = np.maximum(np.max(np.abs(y), axis=1, initial=0.0), np.finfo(float).tiny)
        constant = finite & (np.ptp(y, axis=1) <= 1e-12 * scale) if t.size else finite
    batch = np.flatnonzero(finite & ~constant)
    one_by_one = list(np.flatnonzero(~finite))
    if batch.size:
        span = float(s[-1])
        yb = y[batch]
        amp0, tau0, off0, tau_lo, tau_hi = _start(s, yb, fit_offset)
        q0 = np.stack([amp0, np.log(tau0), off0], axis=1)[:, :n_par]
        q, converged, beyond = _levenberg_marquardt(
            s, yb, scale[batch], q0, math.log(tau_lo), math.log(tau_hi),
            math.log(10 * max_tau_window * span), max_iter)
        popt = np.stack([q[:, 0], np.exp(q[:, 1]),
                         q[:, 2] if fit_offset else np.zeros(len(q))], axis=1)
        if beyond.any():
            popt[beyond] = _at_upper_bound(s, yb[beyond], tau_hi, fit_offset)
        rmse, r2, tau_stderr = _statistics(s, yb, popt, n_par, scale[batch])
        est = {"amplitude": popt[:, 0], "tau": popt[:, 1], "offset": popt[:, 2], "rmse": rmse,
               "r2": r2, "tau_stderr": tau_stderr}
        ended = converged | beyond
        for k in keys:
            out[k][batch[ended]] = est[k][ended]
        out["success"][batch] = converged & (_verdict(est, tau_lo, tau_hi, span, max_rel_stderr,
                                                      max_tau_window) == 0)
        one_by_one += list(batch[~ended])
    for i in one_by_one:
        fit = exponential_fit(t, y[i], fit_offset=fit_offset, max_rel_stderr=max_rel_stderr,
                              max_tau_window=max_tau_window)
        for k in keys + ("success",):
            out[k][i] = fit[k]
    return {k: v.reshape(shape) for k, v in out.items()}


def _at_upper_bound(s, y, tau_hi: float, fit_offset: bool):
    """Where ``curve_fit`` ends the fits that follow a valley toward ``tau`` to infinity:
    ``tau = tau_hi`` and the linear least-squares amplitude (and offset) there, (m, 3)."""
    phi = -np.expm1(-s / tau_hi)
    if fit_offset:
        gram = np.array([[phi @ phi, phi.sum()], [phi.sum(), float(s.size)]])
        amp, off = np.linalg.solve(gram, np.stack([y @ phi, y.sum(axis=1)]))
    else:
        amp, off = (y @ phi) / (phi @ phi), np.zeros(len(y))
    return np.stack([amp, np.full(len(y), tau_hi), off], axis=1)


def _solve_each(a, b):
    """``a[i] x[i] = b[i]`` for a stack (m, k, k), (m, k); NaN rows where ``a[i]`` is singular."""
    try:
        return np.linalg.solve(a, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        x = np.full(b.shape, math.nan)
        for i in range(len(a)):
            try:
                x[i] = np.linalg.solve(a[i], b[i])
            except np.linalg.LinAlgError:
                pass
        return x


def _levenberg_marquardt(s, y, scale, q, log_lo: float, log_hi: float, log_beyond: float,
                         max_iter: int):
    """Least squares of the rows ``y`` (m, N) against ``q[:, 0] (1 - exp(-s / exp(q[:, 1])))``
    (plus ``q[:, 2]`` when ``q`` has three columns), all rows at once from the start ``q`` (m, k);
    ``scale`` (m,) is ``max |y|`` of each row.

    Gauss-Newton steps, damped as Levenberg-Marquardt with Marquardt's diagonal, shortened to
    change ``log tau`` by at most 1, and taken only where they lower the sum of squares, until a
    nearly undamped step predicts a decrease below 1e-8 of the sum (the row is in its optimum's
    basin, the one that ``curve_fit`` finds from the same start); then Newton steps (the
    residuals' second-derivative term added, so that the convergence is quadratic where the
    residuals are large), damped and accepted alike, except that a step predicting less than
    1e-12 of the sum is taken unless it raises the sum by more than that (round-off). A row has
    converged when its nearly undamped Newton step predicts a decrease below 1e-20 of its sum of
    squares (plus a round-off floor), or when no step lowers the sum any more (damping above
    1e16); rows with a non-finite step have not. A row whose ``log tau`` passes ``log_beyond``
    is stopped there (``beyond``): its sum of squares falls along a valley toward ``tau`` to
    infinity, which takes ``curve_fit`` and this iteration hundreds of slow steps to the bound.

    Returns
    -------
    q : ndarray of shape (m, k)
    converged, beyond : ndarray of shape (m,), bool
    """
    k = q.shape[1]
    q = q.copy()
    floor = (1e-16 * scale) ** 2 * s.size

    def residual(q, rows, with_jac):
        z = s / np.exp(q[:, 1:2])
        phi = -np.expm1(-z)
        r = y[rows] - q[:, 0:1] * phi
        if k == 3:
            r -= q[:, 2:3]
        if not with_jac:
            return r
        ze = z * np.exp(-z)
        return r, [phi, -q[:, 0:1] * ze, np.ones_like(phi)][:k], z, ze

    with np.errstate(all="ignore"):
        cost = np.sum(residual(q, slice(None), False) ** 2, axis=1)
        lam = np.full(len(q), 1e-3)
        done = np.zeros(len(q), dtype=bool)
        failed = np.zeros(len(q), dtype=bool)
        newton = np.zeros(len(q), dtype=bool)
        beyond = np.zeros(len(q), dtype=bool)
        eye = np.eye(k)
        for _ in range(max_iter):
            rows = np.flatnonzero(~done)
            if rows.size == 0:
                break
            r, cols, z, ze = residual(q[rows], rows, True)
            h = np.empty((rows.size, k, k))
            for a in range(k):
                for b in range(a + 1):
                    h[:, a, b] = h[:, b, a] = np.sum(cols[a] * cols[b], axis=1)
            gauss = np.diagonal(h, axis1=1, axis2=2).copy()     # Marquardt's scaling: J^T J
            # - sum r d2m/dq2: d2m/(dA dlog tau) = -z e^-z, d2m/dlog tau^2 = A z e^-z (1 - z)
            # (rows in the optimum's basin only: from afar, Gauss-Newton picks the basin)
            near = newton[rows]
            h[near, 0, 1] += np.sum(r[near] * ze[near], axis=1)
            h[near, 1, 0] = h[near, 0, 1]
            h[near, 1, 1] -= q[rows[near], 0] * np.sum(r[near] * ze[near] * (1 - z[near]),
                                                       axis=1)
            g = np.stack([np.sum(c * r, axis=1) for c in cols], axis=1)
            damped = h + lam[rows, None, None] * eye * gauss[:, None, :]
            step = _solve_each(damped, g)
            # at most a factor e on tau per step, as a trust region would: a first step from a
            # crude start must not jump into another basin (a step faster than the sampling)
            step *= np.minimum(1.0, 1.0 / np.abs(step[:, 1:2]))
            bad = ~np.isfinite(step).all(axis=1)
            pred = np.sum(step * g, axis=1)      # the decrease the (damped) model predicts
            undamped = (lam[rows] <= 1e-4) & (pred >= 0)
            close = near & undamped & (pred <= 1e-20 * cost[rows] + floor[rows])
            failed[rows[bad]] = True
            done[rows[bad | close]] = True
            newton[rows[undamped & (pred <= 1e-8 * cost[rows])]] = True
            trial = q[rows] + step
            trial[:, 1] = np.clip(trial[:, 1], log_lo, log_hi)
            new = np.sum(residual(trial, rows, False) ** 2, axis=1)
            # below 1e-12 of the sum of squares the comparison is round-off: a Newton step
            # that small is taken unless it raises the sum by more than that
            tiny = near & undamped & (pred <= 1e-12 * cost[rows])
            better = ((new < cost[rows]) | (tiny & (new <= cost[rows] * (1 + 1e-12)))) & ~close
            acc = rows[better]
            q[acc], cost[acc] = trial[better], new[better]
            lam[acc] = np.maximum(lam[acc] / 10, 1e-12)
            lam[rows[~better]] *= 10
            beyond[acc[q[acc, 1] > log_beyond]] = True
            done[rows[(lam[rows] > 1e16) | beyond[rows]]] = True
    return q, done & ~failed & ~beyond, beyond
