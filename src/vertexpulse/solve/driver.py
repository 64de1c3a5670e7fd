"""The one driver that owns the time loop.

:func:`integrate` cuts ``[t_start, t_final]`` into smooth segments at every breakpoint of the
model (activity switch, pulse start/kink/end, prescribed-motion frame), asks the model for each
segment's switches and jumped state (:meth:`~vertexpulse.model.SegmentedModel.segment`), restarts
the solver there, steps it internally, samples the requested output times by interpolation inside
the last step, checks the tissue's health after every accepted step (cheaply, from the last
right-hand side evaluation) and fully at every output, and keeps counters. A failure of any kind
stops the run with a message naming the time and the cell or vertex (a solver's own failure gets
the model's :meth:`~vertexpulse.model.VertexModel.locate_failure` at its last state: the most
compressed cell and the fastest vertex); what was computed up to then
is returned in the :class:`~vertexpulse.solve.Trajectory` (status ``"failed"``).

T1 transitions (``t1``, :class:`~vertexpulse.solve.T1Options`; on by default) are terminal events
of the segment: ``g_e = l_e - l_T1`` for every watched edge of the model
(:attr:`~vertexpulse.model.VertexModel.t1_edges`), crossing zero while decreasing. At an event at
``t*`` the driver records the outputs up to ``t*``, swaps the edge
(:func:`~vertexpulse.tissue.t1.t1_swap`: only two vertex rows of the state change, the state keeps
its size), builds the model on the new tissue (:meth:`~vertexpulse.model.VertexModel.with_tissue`)
and restarts the solver at ``t*`` in the same segment (IDA: a consistent initial condition, as at
every segment start; CVODE: a plain restart with a solver rebuilt for the new number of events).
An edge that may not be swapped stops the run at ``t*`` (status "failed", the refusal's message
with the time). A T1 on the edge just created, before it has grown past ``l_new`` (checked at
the end of every step), is a *flip-flop*; a set of four cells that flip-flops more than
``max_flip_flops`` times stops the run (no chattering). A model that is no
:class:`~vertexpulse.model.T1Model` (the sensitivity DAE) has no T1 events.

Observers see the run without subclassing anything (in the spirit of diffrax's
``SaveAt(fn=...)`` and PyBaMM's callbacks): ``on_step`` is called with a :class:`StepInfo` at
every accepted internal step, ``on_output`` with an :class:`OutputInfo` at every recorded output.
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from vertexpulse.errors import SolverError, T1Error
from vertexpulse.model.contract import T1Model
from vertexpulse.solve.result import Segment, T1Event, Trajectory
from vertexpulse.solve.options import SolverOptions, T1Options
from vertexpulse.tissue.t1 import t1_swap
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


class _EdgeEvents:
    """``g_e = l_e - l_T1`` of a model's watched edges (the solvers' ``events``)."""

    def __init__(self, model, l_t1: float):
        self.model, self.l_t1 = model, float(l_t1)
        self.n = len(model.t1_edges)

    def __call__(self, t, y, out):
        self.model.t1_edge_lengths(t, y, out)
        out -= self.l_t1


class _T1Book:
    """The T1s of a run: records, flip-flop counts per set of four cells, fresh edges."""

    def __init__(self, t1: T1Options, scale: float):
        self.opt = t1
        self.l_t1, self.l_new = t1.threshold * scale, t1.new_length * scale
        self.events: list[T1Event] = []
        self.flip_flops: dict[frozenset, int] = {}
        self.n_flip_flops = 0
        #: edges made by a T1 that have not yet grown past l_new: (a, b) -> cells
        self.fresh: dict[tuple[int, int], frozenset] = {}

    def grow(self, model, t, y):
        """Forget the fresh edges that have grown past ``l_new`` at ``(t, y)``."""
        if not self.fresh:
            return
        r = model.positions(t, y)
        edges = model.t1_edges
        lengths = model.t1_edge_lengths(t, y)
        for (a, b) in list(self.fresh):
            hit = np.flatnonzero((edges[:, 0] == min(a, b)) & (edges[:, 1] == max(a, b)))
            ln = float(lengths[hit[0]]) if hit.size else float(np.linalg.norm(r[b] - r[a]))
            if ln > self.l_new * (1.0 + 1e-9):
                del self.fresh[(a, b)]


def _ids(ids, v):
    return int(v if ids is None else ids[v])


def _t1_step(model, book: _T1Book, k: int, t: float, y: np.ndarray):
    """Swap watched edge ``k`` of ``model`` at ``(t, y)``; returns the new model and state.
    Raises SolverError for a refused swap or a chattering edge."""
    a, b = (int(v) for v in model.t1_edges[k])
    key = (min(a, b), max(a, b))
    vid = [_ids(model.vertex_ids, v) for v in key]
    try:
        tissue, r, swap = t1_swap(model.tissue, model.positions(t, y), a, b, book.l_new)
    except T1Error as exc:
        named = "" if model.vertex_ids is None and model.cell_ids is None else (
            f" (model ids; vertices {vid[0]} and {vid[1]} of the tracked tissue)")
        raise SolverError(f"at t = {t:.6g} the edge between vertices {a} and {b} shrank to "
                          f"l_T1 = {book.l_t1:.3g}: {exc}{named}", time=t) from exc
    cells = frozenset(swap.lose + swap.gain)
    flip = book.fresh.pop(key, None) == cells
    if flip:
        n = book.flip_flops.get(cells, 0) + 1
        book.flip_flops[cells] = n
        book.n_flip_flops += 1
        if n > book.opt.max_flip_flops:
            cid = sorted(_ids(model.cell_ids, c) for c in cells)
            raise SolverError(
                f"T1 flip-flop: the edge between vertices {vid[0]} and {vid[1]} (cells "
                f"{', '.join(map(str, cid))}) shrank below l_T1 = {book.l_t1:.3g} again before "
                f"growing past l_new = {book.l_new:.3g}, {n} times (more than max_flip_flops = "
                f"{book.opt.max_flip_flops}) at t = {t:.6g}; a larger t1.new_length keeps the "
                "new edge from chattering", time=t)
    reversal = any(frozenset(e.cells) == cells for e in book.events)
    book.events.append(T1Event(float(t), (a, b), tuple(int(c) for c in swap.lose + swap.gain),
                               reversal, flip))
    book.fresh[key] = cells
    new = model.with_tissue(tissue)
    y = np.array(y, dtype=float)
    new.layout.free_positions(y)[:] = r[model.tissue.free]
    return new, y


def integrate(model, options: SolverOptions, output_times, *, t_start: float = 0.0,
              y0: np.ndarray | None = None, progress: bool = False,
              min_edge: float | None = None, t1: T1Options | None = None,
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
    t1 : T1Options, optional
        T1 transitions (default ``T1Options()``: on, ``l_T1`` = 0.01 and ``l_new`` = 0.015 times
        the mean initial edge); see the module docstring. A keyword of its own rather than a
        field of ``SolverOptions``: it changes the model (its topology), not the method.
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
    t1 = T1Options() if t1 is None else t1
    use_t1 = t1.enabled and isinstance(model, T1Model)
    book = _T1Book(t1, model.mean_edge_length())
    topologies = [(float(t_start), model)]
    rec_topo: list[int] = []

    def events_of(m):
        return _EdgeEvents(m, book.l_t1) if use_t1 else None

    events = events_of(model)
    gamma = stabilisation_rate(options)
    bounds = np.concatenate([[t_start], model.breakpoints(t_start, t_final), [t_final]])
    rec_t: list[float] = []
    rec_y: list[np.ndarray] = []
    segments: list[Segment] = []

    def record(t_out, y_out, seg):
        rec_t.append(t_out)
        rec_y.append(y_out)
        rec_topo.append(len(topologies) - 1)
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
            solver.start(model, seg, a, y, b, events)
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
                if use_t1:
                    book.grow(model, t, solver.y)
                if solver.event is not None:
                    model, y = _t1_step(model, book, solver.event, t, solver.y)
                    topologies.append((float(t), model))
                    events = events_of(model)
                    solver.start(model, seg, t, y, b, events)
            y = solver.y.copy()
            segments.append(Segment(float(a), float(b), solver.counters["steps"] - steps0,
                                    "final" if b == t_final else "breakpoint"))
    except SolverError as exc:
        status, message = "failed", _named(str(exc), model, solver)
        t_fail = exc.time if exc.time is not None else t
        segments.append(Segment(seg_start, float(t_fail), solver.counters["steps"] - steps0,
                                "failed"))
        # keep the solver's last state too when it is later than the last output and healthy
        t_last = solver.t
        if solver.y is not None and np.isfinite(t_last) and (not rec_t or t_last > rec_t[-1]) \
                and solver.model is model and model.check_state(t_last, solver.y, min_edge) is None:
            rec_t.append(float(t_last))
            rec_y.append(solver.y.copy())
            rec_topo.append(len(topologies) - 1)
    finally:
        if bar is not None:
            bar.close()
    wall = _time.perf_counter() - wall0
    counters = dict(solver.counters)
    counters["segments"] = len(segments)
    return Trajectory(model=topologies[0][1], options=options, times=np.asarray(rec_t),
                      states=np.asarray(rec_y).reshape(len(rec_t), model.layout.size),
                      status=status,
                      message=message, counters=counters, segments=segments, wall_time=wall,
                      max_drift=float(solver.max_drift), t1_events=book.events,
                      n_flip_flops=book.n_flip_flops, topologies=topologies,
                      time_topology=np.asarray(rec_topo, dtype=np.int64))


def _named(message: str, model, solver: Solver) -> str:
    """A failure message that names a cell or vertex: the solver's own messages (CVODE, IDA,
    DOP853, Euler's energy guard, too much work) get the model's
    :meth:`~vertexpulse.model.VertexModel.locate_failure` at the solver's last state."""
    if "cell" in message or "vertex" in message or "vertices" in message:
        return message
    locate = getattr(model, "locate_failure", None)
    if locate is None or solver.y is None or solver.model is not model or \
            not np.isfinite(solver.t):
        return message
    try:
        where = locate(float(solver.t), solver.y, solver.seg)
    except (ArithmeticError, ValueError, IndexError):
        return message
    return f"{message}; {where}"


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
