"""The one driver that owns the time loop.

:func:`integrate` cuts ``[t_start, t_final]`` into smooth segments at every breakpoint of the
model (activity switch, pulse start/kink/end, prescribed-motion frame), restarts the solver at
each, steps it internally, samples the requested output times by interpolation inside the last
step, checks the tissue's health after every accepted step (cheaply, from the last right-hand
side evaluation) and fully at every output, and keeps counters. A failure of any
kind stops the run with a message naming the time and the cell or vertex; what was computed up to
then is returned in the :class:`~vertexpulse.result.Trajectory` (status ``"failed"``).
"""

from __future__ import annotations

import time as _time

import numpy as np

from vertexpulse.errors import SolverError
from vertexpulse.solve.result import Segment, Trajectory
from vertexpulse.solve.options import SolverOptions
from vertexpulse.solve.solvers import make_solver

__all__ = ["integrate"]


def integrate(model, options: SolverOptions, output_times, *, t_start: float = 0.0,
              y0: np.ndarray | None = None, progress: bool = False,
              min_edge: float | None = None) -> Trajectory:
    """Integrate a :class:`~vertexpulse.model.VertexModel`.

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
        g = model.geometry(model.tissue.vertices)
        min_edge = 1e-6 * float(np.mean(g.length))
    solver = make_solver(options)
    bounds = np.concatenate([[t_start], model.breakpoints(t_start, t_final), [t_final]])
    rec_t: list[float] = []
    rec_y: list[np.ndarray] = []
    segments: list[Segment] = []
    k = 0
    while k < outs.size and outs[k] == t_start:
        rec_t.append(t_start)
        rec_y.append(y.copy())
        k += 1
    bar = _progress_bar(t_start, t_final) if progress else None
    status, message = "success", "reached the final time"
    wall0 = _time.perf_counter()
    t = t_start
    seg_start, steps0 = t_start, 0
    try:
        for a, b in zip(bounds[:-1], bounds[1:]):
            y = model.begin_segment(a, b, y)
            seg_start, steps0 = float(a), solver.counters["steps"]
            solver.start(model, a, y, b)
            t = a
            while t < b:
                if solver.counters["steps"] >= options.max_steps:
                    raise SolverError(f"too much work: {options.max_steps} steps reached at "
                                      f"t = {t:.6g} without getting to t = {t_final:g}", time=t)
                t_new = solver.step()
                _raise_callback_error(solver, t)
                if not t_new > t:
                    raise SolverError(f"time stopped advancing at t = {t:.6g}", time=t)
                msg = model.quick_check(t_new, solver.y, min_edge)
                if msg is not None:
                    raise SolverError(msg, time=t_new)
                while k < outs.size and outs[k] <= t_new:
                    y_out = solver.interpolate(float(outs[k]))
                    _raise_callback_error(solver, t_new)
                    msg = model.check_state(float(outs[k]), y_out, min_edge)
                    if msg is not None:
                        raise SolverError(msg, time=float(outs[k]))
                    rec_t.append(float(outs[k]))
                    rec_y.append(y_out)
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


def _raise_callback_error(solver, t):
    if solver.error is not None:
        err = solver.error
        raise SolverError(f"error inside the right-hand side or Jacobian at t = {t:.6g}: "
                          f"{type(err).__name__}: {err}", time=t) from err


def _progress_bar(t0, t1):
    from tqdm.auto import tqdm

    return tqdm(total=t1 - t0, unit="t", bar_format="{l_bar}{bar}| t={n:.3g}/{total:.3g} "
                "[{elapsed}<{remaining}]")
