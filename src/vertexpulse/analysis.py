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

__all__ = ["response", "relax_index", "exponential_fit", "TIME_TOL"]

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
    e = np.exp(-s / tau)
    return np.stack([-np.expm1(-s / tau), -amplitude * s * e / tau**2, np.ones_like(s)], axis=1)


def _failed(message: str, t0: float = math.nan, **known) -> dict:
    out = {"amplitude": math.nan, "tau": math.nan, "offset": math.nan, "rmse": math.nan,
           "r2": math.nan, "success": False, "t0": t0, "tau_stderr": math.nan,
           "message": message}
    out.update(known)
    return out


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

    # initial guess: offset = first value, amplitude = total change, tau = 1 - 1/e crossing
    off0 = float(y[0]) if fit_offset else 0.0
    amp0 = float(y[-1]) - off0
    if amp0 == 0.0:
        amp0 = float(y[np.argmax(np.abs(y - off0))]) - off0
    frac = (y - off0) / amp0
    crossed = np.flatnonzero(frac >= 1 - math.exp(-1))
    tau0 = float(s[crossed[0]]) if crossed.size and s[crossed[0]] > 0 else span / 3
    dt_min = float(np.min(np.diff(s)))
    tau_lo, tau_hi = 1e-3 * dt_min, 1e3 * span
    tau0 = min(max(tau0, 10 * tau_lo), tau_hi / 10)

    if fit_offset:
        f, jac = _saturating, _saturating_jac
        p0 = [amp0, tau0, off0]
        bounds = ([-np.inf, tau_lo, -np.inf], [np.inf, tau_hi, np.inf])
    else:
        def f(s_, amplitude, tau):
            return _saturating(s_, amplitude, tau, 0.0)

        def jac(s_, amplitude, tau):
            return _saturating_jac(s_, amplitude, tau, 0.0)[:, :2]
        p0 = [amp0, tau0]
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
    with np.errstate(all="ignore"):         # overflow here shows up as non-finite values
        resid = y - f(s, *popt)
        rmse = float(np.sqrt(np.mean(resid**2)))
        ss_tot = float(np.sum((y - y.mean()) ** 2))
        r2 = float(1.0 - np.sum(resid**2) / ss_tot) if ss_tot > 0 else math.nan
        # standard error of tau from the Jacobian at the optimum, with the residual variance
        # floored at a relative 1e-8 of the data so that exact data do not make any tau look
        # identified; [(J^T J)^-1]_(tau, tau) from the untruncated SVD of J
        s_sq = float(np.sum(resid**2)) / (s.size - n_par)
        try:
            _, sv, vt = np.linalg.svd(jac(s, *popt), full_matrices=False)
            tau_var = float(np.sum((vt[:, 1] / sv) ** 2))
        except np.linalg.LinAlgError:
            tau_var = math.inf
        tau_var *= max(s_sq, (1e-8 * scale) ** 2)
    tau_stderr = math.sqrt(tau_var) if math.isfinite(tau_var) and tau_var >= 0 else math.inf
    est = {"amplitude": amplitude, "tau": tau, "offset": offset, "rmse": rmse, "r2": r2,
           "tau_stderr": tau_stderr}
    if not all(math.isfinite(v) for v in (amplitude, tau, offset, rmse)):
        return _failed("non-finite fit parameters", t0, **est)
    if tau <= tau_lo * (1 + 1e-6) or tau >= tau_hi * (1 - 1e-6):
        return _failed(f"tau = {tau:g} at its bound [{tau_lo:g}, {tau_hi:g}]: not identifiable",
                       t0, **est)
    if tau > max_tau_window * span:
        return _failed(f"tau = {tau:g} is longer than {max_tau_window:g} windows of {span:g}: "
                       "not identifiable", t0, **est)
    if not tau_stderr < max_rel_stderr * tau:
        return _failed(f"tau = {tau:g} with standard error {tau_stderr:g}: not identifiable", t0,
                       **est)
    return {**est, "success": True, "t0": t0, "message": "ok"}
