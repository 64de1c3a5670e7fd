"""Activity protocols: the step activity, plasticity, pulses and expansion.

Everything that changes ``A0`` and ``P0`` in time is described here as data; the right-hand side
that uses it lives in :mod:`vertexpulse.model`. Every time at which the right-hand side or its
derivative is discontinuous is a *breakpoint*; the driver stops there exactly and restarts.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from vertexpulse.errors import ParameterError, check_choice, check_integer, check_number

__all__ = ["Pulse", "Protocol", "PrescribedMotion", "pulse_shape", "PULSE_QUANTITIES",
           "MOTION_INTERPOLATIONS"]

#: What a pulse drives: the reference area (medial, "A") or perimeter ("P").
PULSE_QUANTITIES = ("A", "P")


def pulse_shape(t, t0, duration, fraction=0.5):
    """Dimensionless pulse shape ``s(t)``; the pulse rate is ``f(t) = C1 X0 s(t)``.

    Parameters
    ----------
    t : float or ndarray
    t0, duration, fraction : float or ndarray
        Start ``t0``, total duration ``dT`` and contracting fraction ``phi`` (broadcast with t).

    Returns
    -------
    ndarray
        ``s(t)``.

    Notes
    -----
    Two sine half-cycles (paper Sec. V, Eqs. 6-7; model note "Pulse"), with
    ``d1 = phi dT`` and ``d2 = dT - d1``:

    .. math::

        s(t) = -\\sin(\\pi (t - t_0) / d_1)                 \\quad t_0 \\le t < t_0 + d_1, \\\\
        s(t) = (d_1 / d_2) \\sin(\\pi (t - t_0 - d_1) / d_2) \\quad t_0 + d_1 \\le t \\le t_0 + dT,

    and zero elsewhere; its integral is zero. ``phi = 0.5`` gives ``-sin(2 pi (t - t0) / dT)``.
    """
    t = np.asarray(t, dtype=float)
    d1 = fraction * duration
    d2 = duration - d1
    tau = t - t0
    first = (tau >= 0) & (tau < d1)
    second = (tau >= d1) & (tau <= duration)
    with np.errstate(divide="ignore", invalid="ignore"):
        s1 = -np.sin(np.pi * tau / d1)
        s2 = (d1 / d2) * np.sin(np.pi * (tau - d1) / d2)
    return np.where(first, s1, np.where(second, s2, 0.0))


@dataclass(frozen=True)
class Pulse:
    """One contraction pulse on one cell.

    Parameters
    ----------
    cell : int
    quantity : {"A", "P"}
        Medial (``A0``) or perimeter (``P0``) pulse (:data:`PULSE_QUANTITIES`).
    t0 : float
        Start time.
    duration : float
        Total duration ``dT``.
    amplitude : float
        ``C1``, a rate relative to the cell's initial ``A0`` or ``P0``.
    fraction : float
        Fraction ``phi`` of ``dT`` spent contracting, in (0, 1).

    Raises
    ------
    ParameterError
        A quantity other than "A" or "P", a negative cell, a non-finite time or amplitude, a
        duration <= 0 or a fraction outside (0, 1) (the message names the field).
    """

    cell: int
    quantity: str
    t0: float
    duration: float
    amplitude: float
    fraction: float = 0.5

    def __post_init__(self):
        check_integer("pulse.cell", self.cell, "nonnegative")
        check_choice("pulse.quantity", self.quantity, PULSE_QUANTITIES)
        check_number("pulse.t0", self.t0)
        check_number("pulse.duration", self.duration, "positive")
        check_number("pulse.amplitude", self.amplitude)
        check_number("pulse.fraction", self.fraction, "open_fraction")

    def breakpoints(self) -> tuple[float, float, float]:
        """Start, kink and end of the pulse."""
        return (self.t0, self.t0 + self.fraction * self.duration, self.t0 + self.duration)


#: How :class:`PrescribedMotion` interpolates between frames.
MOTION_INTERPOLATIONS = ("linear", "cubic")


@dataclass(frozen=True, eq=False)
class PrescribedMotion:
    """Trajectories of prescribed vertices through their frames, linear or a C2 cubic spline in
    time.

    Parameters
    ----------
    times : ndarray of shape (F,)
        Increasing frame times.
    positions : ndarray of shape (F, Vp, dim)
        Positions of the prescribed vertices (in the order of ``Tissue.prescribed``) per frame.
    interpolation : {"linear", "cubic"}
        ``"linear"`` (default; what the paper's authors do): straight between frames, so the
        velocity jumps at every frame and every interior frame is a breakpoint (the driver
        restarts there). ``"cubic"``: the C2 cubic spline through the frames, componentwise in
        the coordinates (not-a-knot ends, :class:`scipy.interpolate.CubicSpline`): position,
        velocity and acceleration are continuous through the interior frames, which are then no
        breakpoints (the solver keeps its step and order across them). With two frames (or
        frames on a straight line at constant speed) it is the linear motion; with three, one
        parabola.

    Raises
    ------
    ParameterError
        An unknown ``interpolation``, fewer than 1 frame, times not increasing, or positions
        whose first axis is not the frames'.

    Notes
    -----
    Linear, on frame interval ``[t_k, t_{k+1}]`` with ``w = (t - t_k) / (t_{k+1} - t_k)``:
    ``r(t) = (1 - w) r_k + w r_{k+1}``. Cubic: ``r(t) = sum_j c_{j,k} (t - t_k)^(3-j)``, the
    coefficients ``c`` of the spline with ``r(t_k) = r_k`` and continuous ``r'``, ``r''`` at
    every interior frame (de Boor, *A Practical Guide to Splines*, 2001, ch. IV). The spline is
    global: a frame moves the curve on its neighbouring intervals too (decaying by about 1/3.7
    per interval), where the linear path is local.

    Either way the interpolation is in the embedding coordinates: on a sphere the points between
    two frames leave the sphere by about ``d^2 / (8 R)`` (a chord's sag; ``d`` the distance moved
    between frames) for the linear path, and by the same order for the spline (killifish border
    to 11 h, R = 594 µm: at most 0.11 µm linear, 0.18 µm cubic, 2-3e-4 R). Only the free
    vertices are held on the sphere (their multipliers); prescribed vertices enter the energy
    only, and lie on the sphere at the frames either way.

    Outside ``[times[0], times[-1]]`` the positions are held at the end frames (so the end
    frames stay breakpoints).
    """

    times: np.ndarray
    positions: np.ndarray
    interpolation: str = "linear"
    _coef: np.ndarray | None = field(default=None, init=False, repr=False)
    #: the last evaluation ``[t, positions]``: a solver asks for one time several times over
    #: (Newton iterations, the event function, the T1 track; 3 of 4 calls on the killifish
    #: replay)
    _last: list = field(default_factory=lambda: [None, None], init=False, repr=False)
    #: the frame times as a list of floats (for ``bisect``)
    _times: list = field(default_factory=list, init=False, repr=False)

    def __post_init__(self):
        check_choice("motion.interpolation", self.interpolation, MOTION_INTERPOLATIONS)
        ts = np.asarray(self.times, dtype=float)
        pos = np.ascontiguousarray(self.positions, dtype=float)
        if ts.ndim != 1 or ts.size < 1 or np.any(np.diff(ts) <= 0):
            raise ParameterError("motion.times must be a non-empty increasing 1-D array")
        if pos.ndim != 3 or pos.shape[0] != ts.size:
            raise ParameterError(f"motion.positions must have shape (F, Vp, dim) with F = "
                                 f"{ts.size} frames, got {pos.shape}")
        object.__setattr__(self, "times", ts)
        object.__setattr__(self, "positions", pos)
        object.__setattr__(self, "_times", ts.tolist())
        if self.interpolation == "cubic" and ts.size >= 2:
            from scipy.interpolate import CubicSpline

            # c[j, k] multiplies (t - t_k)**(3 - j) on interval k; shape (4, F - 1, Vp, dim)
            coef = CubicSpline(ts, pos, axis=0, bc_type="not-a-knot").c
            object.__setattr__(self, "_coef", np.ascontiguousarray(coef))

    def __call__(self, t: float) -> np.ndarray:
        """Positions at time ``t`` (held constant outside the frames), shape (Vp, dim); read
        only (a frame's own array or the cached last evaluation: copy it to change it)."""
        ts = self.times
        if t <= ts[0]:
            return self.positions[0]
        if t >= ts[-1]:
            return self.positions[-1]
        last = self._last
        if last[0] == t:
            return last[1]
        k = bisect.bisect_right(self._times, t) - 1        # (np.searchsorted's k, faster)
        if self._coef is not None:
            c = self._coef[:, k]
            h = t - ts[k]
            # Horner, ((c0 h + c1) h + c2) h + c3, in place on one array
            r = np.multiply(c[0], h)
            r += c[1]
            r *= h
            r += c[2]
            r *= h
            r += c[3]
        else:
            w = (t - ts[k]) / (ts[k + 1] - ts[k])
            r = (1.0 - w) * self.positions[k]
            r += w * self.positions[k + 1]
        r.flags.writeable = False
        last[0], last[1] = t, r
        return r

    @property
    def smooth(self) -> bool:
        """Whether position, velocity and acceleration are continuous through the interior
        frames (``"cubic"``)."""
        return self.interpolation == "cubic"

    def breakpoints(self) -> np.ndarray:
        """The times at which the motion's velocity jumps: every frame (linear), the first and
        last frame only (cubic: the hold outside the frames), shape (F,) or (<= 2,)."""
        ts = np.asarray(self.times, dtype=float)
        return ts[[0, -1]] if self.smooth and ts.size > 2 else ts


@dataclass(frozen=True)
class Protocol:
    """What happens to ``A0`` and ``P0``, and when.

    Parameters
    ----------
    t_final : float
    t_relax : float
        Time of the step activity; plasticity and expansion act from ``t_relax`` on.
    target_cells : tuple of int
        Cells that receive the step activity.
    alpha_A, alpha_P : float
        Step activity: ``A0 <- (1 - alpha_A) A0(0)``, ``P0 <- (1 - alpha_P) P0(0)`` (paper Sec. II).
    nu_A, nu_P : float
        Plasticity rates (paper Eqs. 4-5), on every cell.
    m_A, m_P : float
        Expansion rates (paper Eqs. 6-7), on every cell.
    pulses : tuple of Pulse
    pulse_breakpoints : bool
        Whether the pulses' start, kink and end times are breakpoints (default True: the driver
        restarts the solver there). False: the solver integrates through them, relying on its
        error test. The pulse rate ``f(t) = C1 X0 s(t)`` is continuous there (``s`` is zero at
        both ends of the window and at the kink, :func:`pulse_shape`); only its time derivative
        jumps (at the kink not at all when ``fraction = 0.5``), so the right-hand side stays
        continuous and an adaptive solver steps through with a few shorter steps instead of a
        restart's ramp from a tiny first step.
    """

    t_final: float
    t_relax: float = 0.0
    target_cells: tuple[int, ...] = ()
    alpha_A: float = 0.0
    alpha_P: float = 0.0
    nu_A: float = 0.0
    nu_P: float = 0.0
    m_A: float = 0.0
    m_P: float = 0.0
    pulses: tuple[Pulse, ...] = field(default_factory=tuple)
    pulse_breakpoints: bool = True

    @property
    def evolve_A0(self) -> bool:
        """Whether ``A0`` must be a state (plasticity, expansion or a medial pulse)."""
        return bool(self.nu_A or self.m_A or any(p.quantity == "A" for p in self.pulses))

    @property
    def evolve_P0(self) -> bool:
        return bool(self.nu_P or self.m_P or any(p.quantity == "P" for p in self.pulses))

    @property
    def has_step(self) -> bool:
        return bool(self.target_cells) and bool(self.alpha_A or self.alpha_P)

    def breakpoints(self, t_start: float = 0.0) -> np.ndarray:
        """Sorted times strictly inside ``(t_start, t_final)`` where the right-hand side or its
        derivative jumps."""
        pts = [self.t_relax] if (self.has_step or self.nu_A or self.nu_P or self.m_A or self.m_P) \
            else []
        for p in self.pulses if self.pulse_breakpoints else ():
            pts.extend(p.breakpoints())
        pts = np.unique(np.asarray(pts, dtype=float))
        return pts[(pts > t_start) & (pts < self.t_final)]
