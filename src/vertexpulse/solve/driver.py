"""The one driver that owns the time loop.

:func:`integrate` cuts ``[t_start, t_final]`` into smooth segments at every breakpoint of the
model (activity switch, pulse start/kink/end, prescribed-motion frame), asks the model for each
segment's switches and jumped state (:meth:`~vertexpulse.model.SegmentedModel.segment`), restarts
the solver there, steps it internally, samples the requested output times by interpolation inside
the last step, checks the tissue's health after every accepted step (cheaply, from the last
right-hand side evaluation) and fully at every output, and keeps counters. A failure of any kind
stops the run with a message naming the time and the cell or vertex; what was computed up to then
is returned in the :class:`~vertexpulse.solve.Trajectory` (status ``"failed"``).

Observers see the run without subclassing anything (in the spirit of diffrax's
``SaveAt(fn=...)`` and PyBaMM's callbacks): ``on_step`` is called with a :class:`StepInfo` at
every accepted internal step, ``on_output`` with an :class:`OutputInfo` at every recorded output.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from vertexpulse.errors import SolverError
from vertexpulse.solve.result import Segment, Trajectory
from vertexpulse.solve.options import SolverOptions
from vertexpulse.solve.solvers import Solver, make_solver, stabilisation_rate

__all__ = ["integrate", "StepInfo", "OutputInfo"]


@dataclass(frozen=True, eq=False)
class StepInfo:
    """What an ``on_step`` observer sees after an accepted internal step (before the health
    check of that step).

    Attributes
    ----------
    t : float
    y : ndarray of shape (size,)
        The state after the step (after Euler's projection), read-only; copy it to keep it.
    drift : float
        Drift off the manifold of the step before any projection (0 when unconstrained).
    seg : Switches
        The segment's switches.
    """

    t: float
    y: np.ndarray
    drift: float
    seg: Any


@dataclass(frozen=True, eq=False)
class OutputInfo:
    """What an ``on_output`` observer sees at a recorded output.

    Attributes
    ----------
    t : float
    y : ndarray of shape (size,)
        The recorded state, read-only.
    seg : Switches
        The switches of the segment the output was computed in (of the first segment for outputs
        at ``t_start``): ``model.rhs(t, y, seg)`` is the rate there.
    """

    t: float
    y: np.ndarray
    seg: Any


def _readonly(y):
    v = y.view()
    v.flags.writeable = False
    return v


def integrate(model, options: SolverOptions, output_times, *, t_start: float = 0.0,
              y0: np.ndarray | None = None, progress: bool = False,
              min_edge: float | None = None,
              on_step: Callable[[StepInfo], None] | None = None,
              on_output: Callable[[OutputInfo], None] | None = None) -> Trajectory:
    """Integrate a model (a :class:`~vertexpulse.model.SegmentedModel` the solver of
    ``options`` can integrate: a :class:`~vertexpulse.model.VertexModel`, or the DAE of
    :mod:`vertexpulse.paper.sensitivity` with IDA).

    Parameters
    ----------
    model : VertexModel
    options : SolverOptions
    output_times : array_like of shape (T,)
        Increasing times at which the state is recorded; the last one is the final time.
    t_start : float
    y0 : ndarray, optional
        Initial state (default ``model.initial_state()``).
    progress : bool
        Show a tqdm progress bar (only when asked; the CLI asks on a terminal).
    min_edge : float, optional
        An edge shorter than this stops the run (default ``1e-6`` times the mean initial edge).
    on_step : callable, optional
        Called with a :class:`StepInfo` after every accepted internal step.
    on_output : callable, optional
        Called with an :class:`OutputInfo` at every recorded output (the initial one included).

    Returns
    -------
    Trajectory
    """
    outs = np.asarray(output_times, dtype=float)
    if outs.ndim != 1 or outs.size == 0 or np.any(np.diff(outs) <= 0) or outs[0] < t_start:
        raise ValueError("output_times must be a non-empty increasing array starting at or after "
                         "t_start")
    t_final = float(outs[-1])
    y = model.initial_state() if y0 is None else np.array(y0, dtype=float)
    if min_edge is None:
        min_edge = 1e-6 * model.mean_edge_length()
    solver = make_solver(options)
    gamma = stabilisation_rate(options)
    bounds = np.concatenate([[t_start], model.breakpoints(t_start, t_final), [t_final]])
    rec_t: list[float] = []
    rec_y: list[np.ndarray] = []
    segments: list[Segment] = []

    def record(t_out, y_out, seg):
        rec_t.append(t_out)
        rec_y.append(y_out)
        if on_output is not None:
            on_output(OutputInfo(t_out, _readonly(y_out), seg))

    k = 0
    if k < outs.size and outs[k] == t_start:
        seg0 = model.segment(bounds[0], bounds[1], y, gamma)[0] if on_output is not None \
            else None
        while k < outs.size and outs[k] == t_start:
            record(t_start, y.copy(), seg0)
            k += 1
    bar = _progress_bar(t_start, t_final) if progress else None
    status, message = "success", "reached the final time"
    wall0 = _time.perf_counter()
    t = t_start
    seg_start, steps0 = t_start, 0
    try:
        for a, b in zip(bounds[:-1], bounds[1:]):
            seg, y = model.segment(a, b, y, gamma)
            seg_start, steps0 = float(a), solver.counters["steps"]
            solver.start(model, seg, a, y, b)
            t = a
            while t < b:
                if solver.counters["steps"] >= options.max_steps:
                    raise SolverError(f"too much work: {options.max_steps} steps reached at "
                                      f"t = {t:.6g} without getting to t = {t_final:g}", time=t)
                t_new = solver.step()
                _raise_callback_error(solver, t)
                if not t_new > t:
                    raise SolverError(f"time stopped advancing at t = {t:.6g}", time=t)
                if on_step is not None:
                    on_step(StepInfo(t_new, _readonly(solver.y), solver.last_drift, seg))
                msg = _quick_check(model, solver, t_new, min_edge)
                if msg is not None:
                    raise SolverError(msg, time=t_new)
                while k < outs.size and outs[k] <= t_new:
                    y_out = solver.interpolate(float(outs[k]))
                    _raise_callback_error(solver, t_new)
                    msg = model.check_state(float(outs[k]), y_out, min_edge)
                    if msg is not None:
                        raise SolverError(msg, time=float(outs[k]))
                    record(float(outs[k]), y_out, seg)
                    k += 1
                if bar is not None:
                    bar.update(t_new - t)
                t = t_new
            y = solver.y.copy()
            segments.append(Segment(float(a), float(b), solver.counters["steps"] - steps0,
                                    "final" if b == t_final else "breakpoint"))
    except SolverError as exc:
        status, message = "failed", str(exc)
        t_fail = exc.time if exc.time is not None else t
        segments.append(Segment(seg_start, float(t_fail), solver.counters["steps"] - steps0,
                                "failed"))
        # keep the solver's last state too when it is later than the last output and healthy
        t_last = solver.t
        if solver.y is not None and np.isfinite(t_last) and (not rec_t or t_last > rec_t[-1]) \
                and model.check_state(t_last, solver.y, min_edge) is None:
            rec_t.append(float(t_last))
            rec_y.append(solver.y.copy())
    finally:
        if bar is not None:
            bar.close()
    wall = _time.perf_counter() - wall0
    counters = dict(solver.counters)
    counters["segments"] = len(segments)
    return Trajectory(model=model, options=options, times=np.asarray(rec_t),
                      states=np.asarray(rec_y).reshape(len(rec_t), model.layout.size),
                      status=status,
                      message=message, counters=counters, segments=segments, wall_time=wall,
                      max_drift=float(solver.max_drift))


def _quick_check(model, solver: Solver, t: float, min_edge: float) -> str | None:
    """Cheap health check after an accepted step: non-finite state, or the solver's last
    right-hand side evaluation (at a state within one step of ``y``) saw an inverted cell or a
    collapsing edge; then ``model.check_state`` names the cell or edge at ``(t, y)``."""
    y = solver.y
    if not np.all(np.isfinite(y)) or solver.last_min_area <= 0 or \
            solver.last_min_edge < min_edge:
        return model.check_state(t, y, min_edge) or (
            f"the tissue broke between two steps near t = {t:.6g} (an inverted cell or a "
            "collapsing edge at a trial state)")
    return None


def _raise_callback_error(solver, t):
    if solver.error is not None:
        err = solver.error
        raise SolverError(f"error inside the right-hand side or Jacobian at t = {t:.6g}: "
                          f"{type(err).__name__}: {err}", time=t) from err


def _progress_bar(t0, t1):
    from tqdm.auto import tqdm

    return tqdm(total=t1 - t0, unit="t", bar_format="{l_bar}{bar}| t={n:.3g}/{total:.3g} "
                "[{elapsed}<{remaining}]")
