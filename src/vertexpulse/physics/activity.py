"""Activity protocols: the step activity, plasticity, pulses and expansion.

Everything that changes ``A0`` and ``P0`` in time is described here as data; the right-hand side
that uses it lives in :mod:`vertexpulse.model`. Every time at which the right-hand side or its
derivative is discontinuous is a *breakpoint*; the driver stops there exactly and restarts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vertexpulse.errors import check_choice, check_integer, check_number

__all__ = ["Pulse", "Protocol", "PrescribedMotion", "pulse_shape", "PULSE_QUANTITIES"]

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


@dataclass(frozen=True)
class PrescribedMotion:
    """Trajectories of prescribed vertices, linear in time between frames.

    Parameters
    ----------
    times : ndarray of shape (F,)
        Increasing frame times.
    positions : ndarray of shape (F, Vp, dim)
        Positions of the prescribed vertices (in the order of ``Tissue.prescribed``) per frame.
    """

    times: np.ndarray
    positions: np.ndarray

    def __call__(self, t: float) -> np.ndarray:
        """Positions at time ``t`` (held constant outside the frames), shape (Vp, dim)."""
        ts = self.times
        if t <= ts[0]:
            return self.positions[0]
        if t >= ts[-1]:
            return self.positions[-1]
        k = int(np.searchsorted(ts, t, side="right")) - 1
        w = (t - ts[k]) / (ts[k + 1] - ts[k])
        return (1.0 - w) * self.positions[k] + w * self.positions[k + 1]

    def breakpoints(self) -> np.ndarray:
        return np.asarray(self.times, dtype=float)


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
        for p in self.pulses:
            pts.extend(p.breakpoints())
        pts = np.unique(np.asarray(pts, dtype=float))
        return pts[(pts > t_start) & (pts < self.t_final)]
