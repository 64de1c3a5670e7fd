"""Contraction pulses found in measured cell areas or perimeters: a rule-based detector, and the
comparison of its table with a reference table (a hand-picked one).

The paper (Pérez-Verdugo et al. 2022, Sec. V) drives each pulsing cell with a pulse of its
reference perimeter ``P0`` (or area ``A0``),

.. math::

    \\frac{dX_0}{dt} = C_1 X_0(0)\\, s(t), \\qquad
    s(t) = -\\sin\\frac{\\pi (t - t_0)}{d_1} \\;(t_0 \\le t < t_0 + d_1), \\quad
    s(t) = \\frac{d_1}{d_2}\\sin\\frac{\\pi (t - t_0 - d_1)}{d_2}
    \\;(t_0 + d_1 \\le t \\le t_0 + dT),

with ``d1 = fraction * dT`` and ``d2 = dT - d1`` (Eqs. 6-7; the paper's table uses
``fraction = 0.5``, one full sine cycle). Integrated, the reference dips by
``D = 2 C1 X0(0) d1 / pi`` along a raised cosine that starts at ``t0``, is deepest at
``t0 + d1`` and is back at ``t0 + dT``. The authors fixed ``t0`` and ``dT`` of every pulse "by
looking at the experimental curves"; :func:`detect_pulses` writes such a table from the curves
with fixed rules, so that it can be compared with theirs (:func:`compare_tables`) and used as
the starting point of a fit.

The detector, cell by cell
--------------------------
1. **Series.** ``y(t) = log x(t)`` on the frames where ``x`` is finite. Frames with NaN are left
   out of every fit below; the smoother is evaluated at every frame between the first and the
   last finite one, so interior gaps are bridged (interpolated) and nothing is extrapolated
   past the ends. A cell with fewer than :data:`MIN_FRAMES` (8) finite frames, a NaN-only cell
   in particular, is skipped; its entry in the info dict says why. Finite values must be
   positive.
2. **Smoother** (``smooth``, default :data:`DEFAULT_SMOOTH` = 0.3 h). A local-quadratic fit
   with Gaussian weights of standard deviation ``smooth`` (a Savitzky-Golay filter with
   Gaussian weights; it accepts uneven frames and gaps). It gives a smoothed value and a time
   derivative at every frame; ``H`` is its hat matrix at the data frames.
3. **Noise.** ``noise = scale(r) / sqrt(c)`` with ``r = (I - H) y`` the smoothing residual,
   ``scale`` a robust standard deviation (``1.4826 MAD``, refined to the RMS of the residuals
   within 3 of it, divided by 0.9733, its value for normal noise) and ``c`` the median over
   frames of ``sum_k (I - H)_jk**2``, which corrects the residual's smaller scatter to the
   noise of one frame: the frame-to-frame noise of ``y`` in relative units (0.01 = 1 %). It is
   estimated once more without the frames that step 4 masks (the bottoms of deep, sharp dips,
   which the smoother does not follow), and step 4 is redone with it. The smoother passes
   slow changes and most of a pulse, so neither enters ``noise``; slow fluctuations that the
   trend does not remove are not part of it either, which is why real data give spurious
   pulses at low thresholds.
4. **Trend** (``trend``, default :data:`DEFAULT_TREND` = 6 h). A local-linear fit at every frame
   with tricube weights over a window of ``trend`` hours (full width; widened where it would
   hold fewer than 4 usable frames), refitted (up to 8 passes) with the frames of significant
   dips left out: a frame is left out when the smoothed residual ``H (y - trend)`` there is
   below ``-3`` times its own noise (``noise * ||H_j||``). The trend thus passes under the
   dips instead of following them. ``trend="linear"``: one straight line over the whole series,
   with the same masking; ``trend=None``: no trend (the median of ``y`` is removed). The
   detrended series ``d = y - trend`` is the log of the ratio to the trend (``~ x / trend - 1``);
   ``s = H d`` and ``s'`` are its smoothed value and derivative. A pulse longer than about the
   trend window is partly absorbed by the trend: it comes out shorter and shallower, or not at
   all.
5. **Dips.** Every maximal run of frames with ``s < 0`` is a candidate; it is a pulse when its
   minimum ``s(t_min)`` lies below ``-threshold * noise`` (default 3: a dip deeper than three
   times the per-frame noise; the smoothed series is less noisy, about ``noise_smoothed`` in the
   info dict, so 3 is about 5 of its standard deviations: on synthetic noise-only cells of 56
   frames, 8 in 2000 get a spurious pulse). Near the ends of the series, where
   the smoother is noisier, the threshold grows in proportion to ``||H_j||``. One pulse per run:
   two dips not separated by a return to the trend are one pulse.
6. **Start and duration**, ``rule="half-depth"`` (default). ``t_a`` and ``t_b``, the crossings
   of half the depth (``s = s_min / 2``) before and after ``t_min``, interpolated linearly
   between frames. The model's dip (a raised cosine) is at half depth at ``t0 + d1 / 2`` and
   ``t0 + d1 + d2 / 2``, whatever the fraction, so ``dT = 2 (t_b - t_a)`` and
   ``t0 = t_a - fraction (t_b - t_a)``. No recovery to half depth before the series ends (or
   ``duration="symmetric"``): ``dT = 2 (t_min - t_a) / fraction``, ``t0 = 2 t_a - t_min``.
   The series starts inside the descent: ``dT = 2 (t_b - t_min) / (1 - fraction)``,
   ``t0 = t_min - fraction dT``, which may precede the first frame. Half-depth crossings are
   set by the steep part of the dip, where the signal is largest, so they move little with the
   noise.
   ``rule="turn"``: ``t0`` is the last crossing before ``t_min`` of ``s' >= 0`` (the
   derivative turns negative just after it) or of ``s >= 0`` (the series crosses its trend),
   whichever is nearer to ``t_min``; the first frame if there is none. The end is the first
   crossing after ``t_min`` of ``s' <= 0`` (the recovery stops) or ``s >= 0``, and
   ``dT = t_end - t0``; without one (or with ``duration="symmetric"``),
   ``dT = (t_min - t0) / fraction``. The raised cosine starts and ends flat, where noise
   decides the sign of ``s'``: on 300 synthetic pulses 8 noise levels deep (dT 1.2-3 h, frames
   0.2 h apart) its median ``|t0|`` error is 0.14 h against 0.07 h for the half-depth rule,
   and 19 % of its durations are more than 30 % off, against 1 %.
7. **Refinement** (``refine=True``; off by default). A least-squares fit of
   ``log(1 - D g(t; t0, dT))``, ``g`` the model's normalised dip with the given ``fraction``, to
   ``d`` on the frames within ``[t0 - dT/2, t0 + 1.5 dT]``, started from the rule's values and
   bounded to ``t0 +- dT/2`` and ``dT / 2 .. 2 dT``; a fit that fails or ends on a bound of
   ``t0`` or ``dT`` is discarded (the rule's values stay; the info dict says which). On the
   synthetic pulses above it brings every duration within 25 % and 97 % of the starts within
   0.2 h (94 % without).
8. Pulses with ``dT < min_duration`` (default :data:`DEFAULT_MIN_DURATION` = 0.6 h) are
   dropped. The table's ``fraction`` is the ``fraction`` argument (0.5, the paper's), not a
   measured one; the info dict has the measured ``(t_min - t0) / dT`` of the rule.
9. **Amplitude** ``C1`` [1/h], a first-order starting value for a fit, not a fit: if the
   measured ``x`` followed ``X0`` exactly, its depth below the trend would be
   ``D_x = 2 C1 X0(0) fraction dT / pi``, so ``C1 = pi D_x / (2 X0(0) fraction dT)`` with
   ``D_x = (1 - exp(s_min)) * exp(trend(t_min))`` (the fitted depth with ``refine``) and
   ``X0(0)`` the first finite value of ``x`` (the paper's ``A0(0)``, ``P0(0)`` are the first
   frame's measurements). In a tissue a cell follows its reference only partly (its
   neighbours resist, the area's plasticity relaxes ``A0``), so the ``C1`` a model fit needs is
   larger than this estimate: the authors' fitted ``C1`` of the killifish perimeter pulses are
   1 to 3 times it (median 1.9; ``studies/pulse_detection``).

Windows and times are in the units of ``times``: hours for the defaults, which suit frames
about 0.2 h apart and pulses of 1 to 4 h (a 7 h pulse is beyond the trend window). The detector
prints nothing and reads no files.
"""

from __future__ import annotations

import numpy as np

from vertexpulse.errors import ParameterError, check_choice, check_number

__all__ = ["PULSE_DTYPE", "detect_pulses", "compare_tables", "DEFAULT_SMOOTH", "DEFAULT_TREND",
           "DEFAULT_MIN_DURATION", "DEFAULT_FRACTION", "DEFAULT_TOLERANCE", "MIN_FRAMES"]

#: One row of a pulse table: cell id, start t0, duration dT, on flag, amplitude C1 [1/time],
#: contracting fraction of dT (the fields of the killifish ``pulsoPer.txt``).
PULSE_DTYPE = np.dtype([("cell", np.int64), ("t0", float), ("duration", float), ("on", bool),
                        ("amplitude", float), ("fraction", float)])

#: Gaussian standard deviation of the local-quadratic smoother [h].
DEFAULT_SMOOTH = 0.3
#: Full width of the robust local-linear trend window [h].
DEFAULT_TREND = 6.0
#: Shortest pulse kept [h].
DEFAULT_MIN_DURATION = 0.6
#: Contracting fraction of dT assumed by the pulse shape (the paper's).
DEFAULT_FRACTION = 0.5
#: Largest |t0 difference| [h] of a match in :func:`compare_tables`.
DEFAULT_TOLERANCE = 1.0
#: Fewest finite frames a cell needs to be analysed.
MIN_FRAMES = 8

_MAD = 1.4826           # MAD -> standard deviation of a normal distribution
_TRIM = 3.0             # the noise is the RMS of the residuals within 3 MAD-sigmas ...
_TRIM_VAR = 0.97334     # ... divided by E[z^2 | |z| < 3] of a standard normal z
_TREND_PASSES = 8       # refits of the trend with the dips masked
_MASK_LEVEL = 3.0       # frames whose smoothed residual is below -3 x its noise are masked
_TREND_CHOICES = ("linear",)
_DURATION_CHOICES = ("recovery", "symmetric")
_RULE_CHOICES = ("half-depth", "turn")


# ------------------------------------------------------------------------------------ smoothers
def _local_poly_hat(t_eval, t, weights, degree):
    """Hat matrices of a weighted local polynomial fit: value and first derivative.

    Parameters
    ----------
    t_eval : ndarray, shape (M,)
    t : ndarray, shape (N,)
    weights : ndarray, shape (M, N)
        Non-negative weights of each data point for each evaluation point.
    degree : int

    Returns
    -------
    value, slope : ndarray, shape (M, N)
        ``value @ y`` and ``slope @ y`` are the fitted value and derivative at ``t_eval``.
    """
    tau = t[None, :] - t_eval[:, None]                                   # (M, N)
    powers = tau[..., None] ** np.arange(degree + 1)                     # (M, N, p)
    wx = weights[..., None] * powers
    normal = np.einsum("mnp,mnq->mpq", wx, powers)                       # (M, p, p)
    coef = np.linalg.pinv(normal) @ np.swapaxes(wx, 1, 2)                # (M, p, N)
    return coef[:, 0, :], coef[:, 1, :]


def _gaussian_smoother(t_eval, t, width):
    w = np.exp(-0.5 * ((t_eval[:, None] - t[None, :]) / width) ** 2)
    return _local_poly_hat(t_eval, t, w, 2)


def _local_linear(t_eval, t, y, weights, window):
    """Local-linear fit with tricube weights over ``window`` (full width; None: one line),
    times ``weights`` (N,); the window is widened where it would hold fewer than 4 frames of
    positive weight."""
    if window is None:
        tricube = np.ones((len(t_eval), len(t)))
    else:
        dist = np.abs(t_eval[:, None] - t[None, :])
        live = np.where(weights > 0, dist, np.inf)
        k = min(3, int((weights > 0).sum()) - 1)
        half = np.maximum(0.5 * window, np.sort(live, axis=1)[:, k] * 1.0001)
        dist = dist / half[:, None]
        tricube = np.where(dist < 1.0, (1.0 - dist ** 3) ** 3, 0.0)
    value, _slope = _local_poly_hat(t_eval, t, tricube * weights[None, :], 1)
    return value @ y


def _masked_trend(t_eval, t, y, window, smoother, noise_s):
    """Trend that passes under the dips: refit with the frames of significant dips left out.

    Parameters
    ----------
    t_eval : ndarray, shape (M,); t, y : ndarray, shape (N,)
    window : float or None
    smoother : ndarray, shape (N, N)
        Hat matrix of the smoother at the data frames.
    noise_s : ndarray, shape (N,)
        Noise level of the smoothed series at each data frame.

    Returns
    -------
    trend_eval : ndarray, shape (M,)
    trend_data : ndarray, shape (N,)
    masked : ndarray of bool, shape (N,)
        Frames left out of the last fit.
    """
    keep = np.ones(len(t), dtype=bool)
    for _ in range(_TREND_PASSES):
        fit = _local_linear(t, t, y, keep.astype(float), window)
        new = smoother @ (y - fit) >= -_MASK_LEVEL * noise_s
        if new.sum() < 4:                 # nothing left to fit: keep the last mask
            break
        if np.array_equal(new, keep):
            break
        keep = new
    return (_local_linear(t_eval, t, y, keep.astype(float), window),
            _local_linear(t, t, y, keep.astype(float), window), ~keep)


def _robust_scale(r):
    """Standard deviation of ``r`` robust to outliers: ``1.4826 MAD``, then refined to the
    root mean square of the values within :data:`_TRIM` of those from the median, divided by
    its value for a normal distribution (``_TRIM_VAR``)."""
    centre = float(np.median(r))
    dev = r - centre
    mad = _MAD * float(np.median(np.abs(dev)))
    if not mad > 0:
        return mad
    inner = dev[np.abs(dev) < _TRIM * mad]
    return float(np.sqrt(np.mean(inner ** 2) / _TRIM_VAR))


# ------------------------------------------------------------------------------------ crossings
def _crossing(t, s, ds, start, step, stop_slope):
    """First frame from ``start`` in direction ``step`` where ``s >= 0`` or the slope meets
    ``stop_slope`` (``ds >= 0`` going back, ``ds <= 0`` going forward); the time of the
    crossing, interpolated between that frame and the one before it, or None."""
    n = len(t)
    prev = start
    k = start + step
    while 0 <= k < n:
        slope_hit = ds[k] >= 0 if stop_slope > 0 else ds[k] <= 0
        level_hit = s[k] >= 0
        if slope_hit or level_hit:
            cands = []
            if level_hit:
                cands.append(_interp_zero(t[prev], t[k], s[prev], s[k]))
            if slope_hit:
                cands.append(_interp_zero(t[prev], t[k], ds[prev], ds[k]))
            # the crossing nearest to the minimum
            return max(cands) if step < 0 else min(cands)
        prev = k
        k += step
    return None


def _interp_zero(ta, tb, fa, fb):
    """Where the line through (ta, fa), (tb, fb) is zero, clipped to [ta, tb] (either order)."""
    if fa == fb:
        return tb
    w = fa / (fa - fb)
    w = min(max(w, 0.0), 1.0)
    return float(ta + w * (tb - ta))


def _level(t, s, start, step, level):
    """First crossing of ``s >= level`` from ``start`` in direction ``step``, interpolated
    between that frame and the one before it; None if the span ends first."""
    prev, k = start, start + step
    while 0 <= k < len(t):
        if s[k] >= level:
            return _interp_zero(t[prev], t[k], s[prev] - level, s[k] - level)
        prev, k = k, k + step
    return None


def _half_depth(t, s, i_min, fraction, duration):
    """Start, duration and end rule from the half-depth crossings (module docstring, step 6)."""
    t_min = float(t[i_min])
    half = 0.5 * s[i_min]
    t_a = _level(t, s, i_min, -1, half)
    t_b = _level(t, s, i_min, +1, half) if duration == "recovery" else None
    if t_a is None:                       # the series starts inside the descent
        t_a = float(t[0])
        if t_b is None:
            return float(t[0]), (t_min - float(t[0])) / fraction, "no descent or recovery seen"
        d2 = 2.0 * (t_b - t_min)
        dT = d2 / (1.0 - fraction)
        return t_min - fraction * dT, dT, "recovery (no descent seen)"
    if t_b is not None:
        dT = 2.0 * (t_b - t_a)
        return t_a - fraction * (t_b - t_a), dT, "recovery"
    dT = 2.0 * (t_min - t_a) / fraction
    return 2.0 * t_a - t_min, dT, ("symmetric" if duration == "symmetric" else
                                   "no recovery seen")


def _turn(t, s, ds, i_min, fraction, duration):
    """Start, duration and end rule from the turns of the derivative (module docstring, step 6)."""
    t_min = float(t[i_min])
    t0 = _crossing(t, s, ds, i_min, -1, +1)
    if t0 is None:
        t0 = float(t[0])
    t_end = _crossing(t, s, ds, i_min, +1, -1) if duration == "recovery" else None
    if t_end is not None:
        return t0, t_end - t0, "recovery"
    return t0, (t_min - t0) / fraction, ("symmetric" if duration == "symmetric" else
                                         "no recovery seen")


def _dip_shape(t, t0, duration, fraction):
    """The normalised dip of the integrated pulse: 0 outside [t0, t0 + dT], 1 at t0 + d1."""
    d1 = fraction * duration
    d2 = duration - d1
    tau = np.asarray(t, dtype=float) - t0
    down = (tau >= 0) & (tau < d1)
    up = (tau >= d1) & (tau <= duration)
    with np.errstate(divide="ignore", invalid="ignore"):
        g1 = 0.5 * (1.0 - np.cos(np.pi * tau / d1))
        g2 = 0.5 * (1.0 + np.cos(np.pi * (tau - d1) / d2))
    return np.where(down, g1, np.where(up, g2, 0.0))


def _refine(t, d, t0, duration, depth, fraction, min_duration):
    """Least-squares fit of ``log(1 - D g(t; t0, dT))`` to the detrended frames around a dip,
    from the rule's values; None when the fit fails or runs to a bound."""
    from scipy.optimize import least_squares

    near = (t >= t0 - 0.5 * duration) & (t <= t0 + 1.5 * duration)
    if near.sum() < 5:
        return None
    tt, dd = t[near], d[near]

    def resid(p):
        return np.log1p(-p[2] * _dip_shape(tt, p[0], p[1], fraction)) - dd

    lo = [t0 - 0.5 * duration, max(min_duration, 0.5 * duration, 1e-9), 1e-9]
    hi = [t0 + 0.5 * duration, 2.0 * duration, 0.99]
    start = [t0, duration, min(max(depth, 2e-9), 0.98)]
    try:
        res = least_squares(resid, start, bounds=(lo, hi), diff_step=1e-3)
    except (ValueError, np.linalg.LinAlgError):
        return None
    if not res.success:
        return None
    t0_f, dT_f, depth_f = (float(v) for v in res.x)
    at_bound = np.isclose(res.x, lo, rtol=0, atol=1e-6) | np.isclose(res.x, hi, rtol=0,
                                                                     atol=1e-6)
    if at_bound[:2].any():
        return None
    return t0_f, dT_f, depth_f


# ------------------------------------------------------------------------------------ detector
def _check_window(name, value):
    check_number(name, value, "positive")
    return float(value)


def detect_pulses(times, series, *, cells=None, smooth=DEFAULT_SMOOTH, trend=DEFAULT_TREND,
                  threshold=3.0, min_duration=DEFAULT_MIN_DURATION, fraction=DEFAULT_FRACTION,
                  duration="recovery", rule="half-depth", refine=False,
                  quantity="perimeter"):
    """Find contraction pulses in cell areas or perimeters (the rules: module docstring).

    Parameters
    ----------
    times : array_like, shape (F,)
        Frame times, strictly increasing (hours for the default windows).
    series : array_like, shape (F, C)
        Area or perimeter of each cell (column) at each frame; NaN where not measured.
        Finite values must be positive.
    cells : array_like of int, shape (K,), optional
        Columns of ``series`` to analyse (the table's ``cell`` is the column index); default all.
    smooth : float
        Standard deviation [h] of the Gaussian weights of the local-quadratic smoother.
    trend : float, "linear" or None
        Full width [h] of the local-linear trend window (refitted with the dips masked);
        ``"linear"``: one straight line, masked likewise; None: no trend (the median of
        ``log x`` is removed).
    threshold : float
        A dip is a pulse when the smoothed detrended series goes below ``-threshold * noise``
        (``noise``: the cell's per-frame noise level in relative units; raised near the ends).
    min_duration : float
        Pulses with a duration shorter than this [h] are dropped.
    fraction : float in (0, 1)
        Contracting fraction of ``dT`` assumed by the pulse shape (in the start and duration
        rules, the refinement, the amplitude and the table's ``fraction``).
    duration : {"recovery", "symmetric"}
        ``dT`` from the recovery after the minimum, or from the descent alone with the
        assumed ``fraction``.
    rule : {"half-depth", "turn"}
        How ``t0`` and the end are placed: from the half-depth crossings and the model's shape,
        or from the turns of the smoothed derivative / crossings of the trend.
    refine : bool
        Refine ``t0``, ``dT`` and the depth by a least-squares fit of the model's dip.
    quantity : {"perimeter", "area"}
        What ``series`` holds; recorded in the info dict (the rules are the same).

    Returns
    -------
    table : structured ndarray of :data:`PULSE_DTYPE`, shape (P,)
        One row per pulse, sorted by cell then ``t0``; ``on`` is True.
    info : dict
        ``"settings"``: the arguments above (windows in hours) and the fixed constants;
        ``"cells"``: per requested cell (int key) ``noise`` (per-frame, relative),
        ``noise_smoothed`` (median over frames of the smoothed series' noise), ``frames``
        (finite frames used), ``gaps`` (NaN frames bridged inside the span), ``masked`` (frames
        left out of the last trend fit), ``pulses`` (count) and ``skipped`` (None, or why the
        cell was skipped); ``"pulses"``: a list aligned with ``table`` of ``cell``, ``t_min``,
        ``depth`` (relative depth below the trend), ``significance`` (``-s_min / noise``),
        ``measured_fraction``, ``end`` (how the end was found: ``"recovery"``, ``"symmetric"``,
        ``"no recovery seen"``, ...) and ``refined`` (the refinement's values were kept).

    Raises
    ------
    ParameterError
        Bad shapes, times not strictly increasing, a non-positive or infinite value (naming the
        cell and frame), an unknown cell column, a setting out of range.
    """
    t_all = np.asarray(times, dtype=float)
    x_all = np.asarray(series, dtype=float)
    if t_all.ndim != 1 or len(t_all) < 2:
        raise ParameterError(f"times must have shape (F,) with F >= 2, got {t_all.shape}")
    if not np.all(np.isfinite(t_all)) or np.any(np.diff(t_all) <= 0):
        raise ParameterError("times must be finite and strictly increasing")
    if x_all.ndim == 1:
        x_all = x_all[:, None]
    if x_all.ndim != 2 or x_all.shape[0] != len(t_all):
        raise ParameterError(f"series must have shape (F={len(t_all)}, C), got "
                             f"{np.shape(series)}")
    smooth = _check_window("smooth", smooth)
    if trend is not None and not (isinstance(trend, str)):
        trend = _check_window("trend", trend)
    elif isinstance(trend, str):
        check_choice("trend", trend, _TREND_CHOICES)
    check_number("threshold", threshold, "positive")
    check_number("min_duration", min_duration, "nonnegative")
    check_number("fraction", fraction, "open_fraction")
    check_choice("duration", duration, _DURATION_CHOICES)
    check_choice("rule", rule, _RULE_CHOICES)
    check_choice("quantity", quantity, ("perimeter", "area"))
    n_cols = x_all.shape[1]
    if cells is None:
        cells = np.arange(n_cols)
    else:
        cells = np.asarray(cells).ravel()
        if cells.size and not np.issubdtype(cells.dtype, np.integer):
            raise ParameterError(f"cells must be integer column indices, got {cells.dtype}")
        bad = cells[(cells < 0) | (cells >= n_cols)]
        if bad.size:
            raise ParameterError(f"cell {int(bad[0])} is not a column of series "
                                 f"(0..{n_cols - 1})")
    bad = ~np.isnan(x_all[:, cells]) & ~(np.isfinite(x_all[:, cells]) & (x_all[:, cells] > 0))
    if bad.any():
        f, k = (int(i) for i in np.argwhere(bad)[0])
        raise ParameterError(f"series of cell {int(cells[k])} at frame {f} is "
                             f"{x_all[f, cells[k]]!r}: values must be positive and finite "
                             "(NaN for a missing measurement)")

    settings = {"smooth": smooth, "trend": trend, "threshold": float(threshold),
                "min_duration": float(min_duration), "fraction": float(fraction),
                "duration": duration, "rule": rule, "refine": bool(refine),
                "quantity": quantity, "min_frames": MIN_FRAMES,
                "trend_passes": _TREND_PASSES, "mask_level": _MASK_LEVEL,
                "series": "log x, minus the trend"}
    rows, extra, per_cell = [], [], {}
    for c in (int(c) for c in cells):
        x = x_all[:, c]
        ok = np.isfinite(x)
        entry = {"noise": None, "noise_smoothed": None, "frames": int(ok.sum()), "gaps": 0,
                 "masked": 0, "pulses": 0, "skipped": None}
        per_cell[c] = entry
        if ok.sum() < MIN_FRAMES:
            entry["skipped"] = (f"{int(ok.sum())} finite frames, fewer than {MIN_FRAMES}"
                                if ok.any() else "no finite value")
            continue
        first, last = np.flatnonzero(ok)[[0, -1]]
        span = slice(first, last + 1)
        t_ev = t_all[span]
        entry["gaps"] = int((~ok[span]).sum())
        t = t_all[ok]
        y = np.log(x[ok])
        at_data = ok[span]
        h_ev, dh_ev = _gaussian_smoother(t_ev, t, smooth)
        h_dat = h_ev[at_data]
        # noise: MAD of the smoothing residual of y (the trend passes the smoother), corrected
        # from the residual's scatter to the per-frame noise; estimated again without the
        # frames of the significant dips, whose sharp bottoms the smoother does not follow
        resid_op = np.eye(len(t)) - h_dat
        resid = resid_op @ y
        c_row = np.sum(resid_op ** 2, axis=1)
        gain = np.linalg.norm(h_ev, axis=1)          # smoothed noise / per-frame noise
        gain_dat = gain[at_data]
        window = None if trend in (None, "linear") else trend
        keep = np.ones(len(t), dtype=bool)
        for _ in range(2):
            noise = _robust_scale(resid[keep]) / np.sqrt(float(np.median(c_row[keep])))
            if not noise > 0:
                break
            if trend is None:
                tr_ev = np.full(len(t_ev), np.median(y))
                tr_dat = np.full(len(t), np.median(y))
                masked = h_dat @ (y - tr_dat) < -_MASK_LEVEL * noise * gain_dat
            else:
                tr_ev, tr_dat, masked = _masked_trend(t_ev, t, y, window, h_dat,
                                                      noise * gain_dat)
            if (~masked).sum() < MIN_FRAMES or np.array_equal(~masked, keep):
                break
            keep = ~masked
        entry["noise"] = float(noise)
        if not noise > 0:
            entry["skipped"] = "no noise (a constant series): significance undefined"
            continue
        entry["noise_smoothed"] = float(noise * np.median(gain))
        # the threshold grows where the smoother is noisier than usual (the series' ends)
        level = -threshold * noise * np.maximum(1.0, gain / np.median(gain))
        entry["masked"] = int(masked.sum())
        d = y - tr_dat
        s = h_ev @ d
        ds = dh_ev @ d
        x_ref = float(x[first])
        found = 0
        neg = s < 0
        k = 0
        while k < len(s):
            if not neg[k]:
                k += 1
                continue
            j = k
            while j + 1 < len(s) and neg[j + 1]:
                j += 1
            i_min = k + int(np.argmin(s[k:j + 1]))
            k = j + 1
            s_min = float(s[i_min])
            if not s_min < level[i_min]:
                continue
            t_min = float(t_ev[i_min])
            if rule == "half-depth":
                t0, dT, end = _half_depth(t_ev, s, i_min, fraction, duration)
            else:
                t0, dT, end = _turn(t_ev, s, ds, i_min, fraction, duration)
            if not dT > 0 or dT < min_duration:
                continue
            depth = 1.0 - np.exp(s_min)
            measured_fraction = (t_min - t0) / dT
            refined = None
            if refine:
                refined = _refine(t, d, t0, dT, depth, fraction, min_duration)
                if refined is not None:
                    t0, dT, depth = refined
            drop = depth * np.exp(tr_ev[i_min])
            amplitude = np.pi * drop / (2.0 * x_ref * fraction * dT)
            rows.append((c, t0, dT, True, amplitude, fraction))
            extra.append({"cell": c, "t_min": t_min, "depth": float(depth),
                          "significance": float(-s_min / noise),
                          "measured_fraction": float(measured_fraction), "end": end,
                          "refined": refined is not None})
            found += 1
        entry["pulses"] = found
    table = np.array(rows, dtype=PULSE_DTYPE)
    order = np.lexsort((table["t0"], table["cell"])) if len(table) else np.arange(0)
    info = {"settings": settings, "cells": per_cell, "pulses": [extra[i] for i in order]}
    return table[order], info


# ------------------------------------------------------------------------------------ comparison
def compare_tables(found, reference, *, tolerance=DEFAULT_TOLERANCE, cells=None):
    """Match detected pulses with reference pulses, cell by cell, by their start times.

    On each cell, pairs (detected, reference) are matched one to one, the closest ``|t0|``
    difference first, as long as it is within ``tolerance``. Every row counts, whatever its
    ``on`` flag (a reference table of switched-off pulses, such as the killifish ``pulso.txt``,
    is still a list of pulses).

    Parameters
    ----------
    found, reference : structured ndarray of :data:`PULSE_DTYPE`, shape (P,) and (R,)
        Any array with fields ``cell``, ``t0`` and ``duration`` will do.
    tolerance : float
        Largest ``|t0_found - t0_reference|`` of a match [h].
    cells : array_like of int, optional
        Only rows of these cells count (default: every row of both tables).

    Returns
    -------
    dict
        ``n_found`` / ``n_reference`` (rows compared), ``found`` (matched reference pulses),
        ``missed`` (reference pulses without a match), ``spurious`` (detected pulses without a
        match), ``t0_error`` and ``duration_error`` (mean absolute differences over the
        matches, None without a match), ``t0_errors`` and ``duration_errors`` (signed
        differences found - reference, lists in the order of ``matches``),
        ``duration_relative_errors``, ``amplitude_ratios`` (found / reference ``amplitude``,
        None where the reference's is not positive or a table has no ``amplitude``),
        ``matches`` (list of dicts: cell, t0 and duration of both), ``missed_pulses`` and
        ``spurious_pulses`` (lists of dicts: cell, t0, duration).
        Plain Python types (JSON-able).

    Raises
    ------
    ParameterError
        A table without the fields ``cell``, ``t0``, ``duration``; a bad tolerance.
    """
    check_number("tolerance", tolerance, "nonnegative")
    tabs = []
    for name, tab in (("found", found), ("reference", reference)):
        tab = np.asarray(tab)
        names = tab.dtype.names or ()
        missing = [f for f in ("cell", "t0", "duration") if f not in names]
        if missing:
            raise ParameterError(f"{name} table has no field(s) {missing}")
        tab = tab.ravel()
        if cells is not None:
            tab = tab[np.isin(tab["cell"], np.asarray(cells).ravel())]
        tabs.append(tab)
    found, reference = tabs

    def row(r):
        return {"cell": int(r["cell"]), "t0": float(r["t0"]), "duration": float(r["duration"])}

    matches, used_f, used_r = [], set(), set()
    for c in sorted(set(found["cell"].tolist()) | set(reference["cell"].tolist())):
        fi = np.flatnonzero(found["cell"] == c)
        ri = np.flatnonzero(reference["cell"] == c)
        pairs = sorted((abs(float(found["t0"][i]) - float(reference["t0"][j])), i, j)
                       for i in fi for j in ri)
        for gap, i, j in pairs:
            if gap > tolerance or i in used_f or j in used_r:
                continue
            used_f.add(i)
            used_r.add(j)
            matches.append((j, i))
    matches.sort(key=lambda m: (int(reference["cell"][m[0]]), float(reference["t0"][m[0]])))
    dt0 = [float(found["t0"][i] - reference["t0"][j]) for j, i in matches]
    ddur = [float(found["duration"][i] - reference["duration"][j]) for j, i in matches]
    rel = [float((found["duration"][i] - reference["duration"][j]) / reference["duration"][j])
           if reference["duration"][j] != 0 else None for j, i in matches]
    has_amp = all("amplitude" in (tab.dtype.names or ()) for tab in (found, reference))
    amp = [float(found["amplitude"][i] / reference["amplitude"][j])
           if has_amp and reference["amplitude"][j] > 0 else None for j, i in matches]
    return {
        "n_found": int(len(found)), "n_reference": int(len(reference)),
        "found": len(matches), "missed": int(len(reference) - len(used_r)),
        "spurious": int(len(found) - len(used_f)),
        "tolerance": float(tolerance),
        "t0_error": float(np.mean(np.abs(dt0))) if dt0 else None,
        "duration_error": float(np.mean(np.abs(ddur))) if ddur else None,
        "t0_errors": dt0, "duration_errors": ddur, "duration_relative_errors": rel,
        "amplitude_ratios": amp,
        "matches": [{"cell": int(reference["cell"][j]),
                     "t0_reference": float(reference["t0"][j]), "t0_found": float(found["t0"][i]),
                     "duration_reference": float(reference["duration"][j]),
                     "duration_found": float(found["duration"][i])} for j, i in matches],
        "missed_pulses": [row(reference[j]) for j in range(len(reference)) if j not in used_r],
        "spurious_pulses": [row(found[i]) for i in range(len(found)) if i not in used_f],
    }
