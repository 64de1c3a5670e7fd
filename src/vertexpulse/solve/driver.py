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
the end of every step), is a *flip-flop*: the first one of a run warns
(:class:`~vertexpulse.errors.T1Warning` when the run ends, and ``Trajectory.warnings``, the
dataset's ``warnings`` attribute), and a set of four cells that flip-flops more than
``max_flip_flops`` times stops the run (no chattering). A model that is no
:class:`~vertexpulse.model.T1Model` (the sensitivity DAE) has no T1 events.

Two kinds of T1 no solver reports are the driver's own (model note, "T1 transitions"), the same
for Euler, CVODE, IDA and DOP853:

- **Edges at or below l_T1 when a segment starts** (at ``t_start``, at every breakpoint and
  after every swap: a second junction that closed at the same located time, or in the same
  Euler step) have no positive ``g_e`` to cross from; they are swapped before the segment
  starts, shortest first (:func:`_swap_due`), and recorded at that time.
- **An edge that goes through l_T1 inside a step** and ends it longer (shrinks and reverses
  within one Euler step, or dips between the ends of an adaptive step) is found on the straight
  path between the step's ends and located on the solver's interpolant; the step ends there, as
  at a located event (:class:`_EdgeTrack`).

Observers see the run without subclassing anything (in the spirit of diffrax's
``SaveAt(fn=...)`` and PyBaMM's callbacks): ``on_step`` is called with a :class:`StepInfo` at
every accepted internal step, ``on_output`` with an :class:`OutputInfo` at every recorded output.
"""

from __future__ import annotations

import math
import time as _time
import warnings
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from vertexpulse.errors import SolverError, T1Error, T1Warning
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
        #: what the run warns about (the first flip-flop), in the order said
        self.warnings: list[str] = []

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


def _t1_step(model, book: _T1Book, k: int, t: float, y: np.ndarray, note: str = ""):
    """Swap watched edge ``k`` of ``model`` at ``(t, y)``; returns the new model and state.
    Raises SolverError for a refused swap (its message ends with ``note``) or a chattering
    edge."""
    a, b = (int(v) for v in model.t1_edges[k])
    key = (min(a, b), max(a, b))
    vid = [_ids(model.vertex_ids, v) for v in key]
    try:
        # an edge that crossed l_T1 unseen within a step (``note``) is swapped only as the
        # rule places the new edge: the step may have been unstable, the geometry garbage
        tissue, r, swap = t1_swap(model.tissue, model.positions(t, y), a, b, book.l_new,
                                  across=not note)
    except T1Error as exc:
        named = "" if model.vertex_ids is None and model.cell_ids is None else (
            f" (model ids; vertices {vid[0]} and {vid[1]} of the tracked tissue)")
        raise SolverError(f"at t = {t:.6g} the edge between vertices {a} and {b} shrank to "
                          f"l_T1 = {book.l_t1:.3g}: {exc}{named}{note}", time=t) from exc
    cells = frozenset(swap.lose + swap.gain)
    flip = book.fresh.pop(key, None) == cells
    if flip:
        n = book.flip_flops.get(cells, 0) + 1
        cid = sorted(_ids(model.cell_ids, c) for c in cells)
        if n > book.opt.max_flip_flops:
            raise SolverError(
                f"T1 flip-flop: the edge between vertices {vid[0]} and {vid[1]} (cells "
                f"{', '.join(map(str, cid))}) shrank below l_T1 = {book.l_t1:.3g} again before "
                f"growing past l_new = {book.l_new:.3g}, {n} times (more than max_flip_flops = "
                f"{book.opt.max_flip_flops}) at t = {t:.6g}: where the four cells rearrange "
                f"back and forth for real (a fluid tissue, shape index above ~3.81) a larger "
                f"t1.max_flip_flops lets the run go on; where the new edge only chatters, a "
                f"larger t1.new_length (now {book.opt.new_length:g} of the mean initial edge) "
                "holds it apart longer", time=t)
        book.flip_flops[cells] = n
        book.n_flip_flops += 1
        if book.n_flip_flops == 1:
            msg = (f"T1 flip-flop at t = {t:.6g}: the edge between vertices {vid[0]} and "
                   f"{vid[1]} (cells {', '.join(map(str, cid))}) was swapped back before it grew "
                   f"past l_new = {book.l_new:.3g}; the run goes on (it stops after "
                   f"max_flip_flops = {book.opt.max_flip_flops} on one set of cells), and the "
                   "dataset flags every flip-flop (t1_flip_flop)")
            book.warnings.append(msg)
    reversal = any(frozenset(e.cells) == cells for e in book.events)
    book.events.append(T1Event(float(t), (a, b), tuple(int(c) for c in swap.lose + swap.gain),
                               reversal, flip))
    book.fresh[key] = cells
    new = model.with_tissue(tissue)
    y = np.array(y, dtype=float)
    new.layout.free_positions(y)[:] = r[model.tissue.free]
    return new, y


#: an edge within this relative distance above ``l_T1`` at a segment start counts as at it: a
#: located root leaves a second edge that closes at the same time within the root tolerance of
#: ``l_T1`` on either side, where a solver's rootfinding would not reliably see it again
DUE_RTOL = 1e-9


def _swap_due(model, book: _T1Book, t: float, y: np.ndarray, topologies: list):
    """Swap, shortest first, every watched edge of ``model`` at or below ``l_T1`` at ``(t, y)``
    (``DUE_RTOL``): at the start of a run, at every restart and after every swap. Such an edge
    is no event of the segment that starts there (its ``g_e`` is not positive, so no solver
    would see it cross), so it is swapped before the segment starts; each swap is recorded like
    a located one (and counted as a flip-flop when it undoes a fresh edge). Returns the model
    and the state. Raises SolverError for a refused swap, or when the swaps do not end."""
    for _ in range(len(model.t1_edges) + 1):
        lengths = model.t1_edge_lengths(t, y)
        due = lengths <= book.l_t1 * (1.0 + DUE_RTOL)
        if not due.any():
            return model, y
        k = int(np.argmin(np.where(due, lengths, np.inf)))
        model, y = _t1_step(model, book, k, t, y)
        topologies.append((float(t), model))
    raise SolverError(f"at t = {t:.6g} the swaps of the edges at or below l_T1 = "
                      f"{book.l_t1:.3g} did not end ({len(model.t1_edges) + 1} swaps)", time=t)


class _EdgeTrack:
    """The watched edges between two step ends: finds an edge that went through ``l_T1``
    within a step without ending below it, which no solver reports (``g_e`` is positive at both
    ends): an edge that shrinks past the threshold and grows again, or reverses, within one
    Euler step, or dips between the two ends of an adaptive step.

    **The rule.** With ``v0``, ``v1`` the edge's vectors at the step's two ends, the step missed
    a T1 on the edge when the straight path ``v0 + w (v1 - v0)``, ``0 <= w <= 1`` (Euler's own
    path) comes within ``l_T1`` of zero, or when the edge reversed (``v0 . v1 < 0``: it turned
    by more than a right angle in one step, as an edge does when it passes through zero between
    two step ends). Either way the edge's length along its direction at the step's start,
    ``s(t) = v(t) . v0 / |v0|``, is above ``l_T1`` at the start and at or below it at the end
    (``s <= |v|``; it is linear in ``w`` on the path), so the crossing is located on the solver's
    own interpolant (linear for Euler, the dense output otherwise) as the first root of
    ``s(t) = l_T1`` (Brent's method), and the step ends there as at a located event. On a
    shrinking edge that keeps its direction, ``s`` is the edge's length.

    The test runs only on the edges that the bounds ``|v(w)| >= (l0 + l1)/2 - d`` and
    ``|v1 - v0| <= 2 d`` (``d`` the largest vertex displacement of the step; a reversal needs
    ``|v1 - v0| > l0``) do not clear, so a step without a short edge costs a length sweep and a
    displacement sweep, and one far from any (a lower bound of the lengths, carried from step to
    step, clears ``l_T1``: :meth:`advance`) a displacement sweep alone."""

    def __init__(self, l_t1: float):
        self.l_t1 = float(l_t1)

    def reset(self, model, t: float, y: np.ndarray) -> None:
        """Start from the state ``(t, y)`` of ``model`` (a segment start, a restart)."""
        self.model = model
        self.t, self.y = t, np.array(y, dtype=float)
        self.r = np.array(model.positions(t, y), dtype=float)
        self.lengths = np.array(model.t1_edge_lengths(t, y), dtype=float)
        #: a lower bound of the watched edges' lengths at ``(self.t, self.y)`` (their minimum
        #: when ``self.lengths`` is there, i.e. not None)
        self.bound = float(self.lengths.min()) if len(self.lengths) else math.inf

    #: the margin, relative to the lengths, by which a step must clear the bounds to be passed
    #: without measuring the edges (far beyond any round-off of the lengths and displacements)
    MARGIN = 1e-9

    def advance(self, solver: Solver, t_prev: float, t_new: float, y_new: np.ndarray):
        """Check the step ``(t_prev, t_new]`` that ended at ``y_new``; returns
        ``(t*, k, y*, note)`` for the earliest missed crossing (watched edge ``k`` at
        ``s = l_T1`` at ``t*``, the state ``y*`` there, a note for a refusal's message), or None
        (the track then moves on to ``(t_new, y_new)``).

        The common step, far from any T1, costs one displacement sweep and no length: with
        ``lb`` a lower bound of every watched length at the step's start and ``b >= d`` (the
        largest change of a coordinate times sqrt(dim)), each length at the end is at least
        ``lb - 2 b`` (an edge's length changes by at most ``2 d``), so no edge is near (the
        bounds of the class docstring) when ``lb - 2 b > l_T1`` (with a margin of
        :attr:`MARGIN`); the bound moves on to ``lb - 2 b`` and the lengths are measured only
        at the first step that does not clear it (those at its start from the state kept),
        where the bound starts again from their minimum."""
        model, l_t1 = self.model, self.l_t1
        r1 = np.array(model.positions(t_new, y_new), dtype=float)
        dr = r1 - self.r
        found = None
        if dr.size:
            np.abs(dr, out=dr)
            b = float(dr.max()) * math.sqrt(dr.shape[1]) * (1.0 + 1e-12)
            lb = self.bound - 2.0 * b
            if lb * (1.0 - self.MARGIN) > l_t1:
                self.t, self.y = t_new, np.array(y_new, dtype=float)
                self.r, self.lengths, self.bound = r1, None, lb
                return None
        if self.lengths is None:
            self.lengths = np.array(model.t1_edge_lengths(self.t, self.y), dtype=float)
        l1 = np.array(model.t1_edge_lengths(t_new, y_new), dtype=float)
        dr = r1 - self.r
        d = float(np.sqrt(np.max(np.einsum("ij,ij->i", dr, dr), initial=0.0)))
        if np.isfinite(d):
            l0 = self.lengths
            near = np.flatnonzero(((0.5 * (l0 + l1) - d <= l_t1) | (l0 <= 2.0 * d))
                                  & (l1 > l_t1))
            if near.size:
                v0 = model.t1_edge_vectors(self.r, near)
                dv = model.t1_edge_vectors(r1, near) - v0
                dd = np.einsum("ij,ij->i", dv, dv)
                w = np.clip(-np.einsum("ij,ij->i", v0, dv) / np.where(dd > 0, dd, 1.0), 0, 1)
                dip = np.linalg.norm(v0 + w[:, None] * dv, axis=1) <= l_t1
                turn = np.einsum("ij,ij->i", v0, v0 + dv) < 0
                for k, u, rev in zip(near[dip | turn], v0[dip | turn], turn[dip | turn]):
                    hit = self._locate(solver, int(k), u / np.linalg.norm(u), t_prev, t_new)
                    if hit is not None and (found is None or hit[0] < found[0]):
                        how = "reversed" if rev else "went through l_T1 and grew again"
                        found = (*hit, f"; the edge {how} within the solver's step from "
                                 f"t = {t_prev:.6g} to {t_new:.6g} (for explicit Euler: a dt "
                                 "too long for the motion, above its stability limit?)")
        if found is None:
            self.t, self.y = t_new, np.array(y_new, dtype=float)
            self.r, self.lengths = r1, l1
            self.bound = float(l1.min()) if len(l1) else math.inf
        return found

    def _locate(self, solver, k, u, t_prev, t_new):
        """The first root of ``s(t) = v(t) . u = l_T1`` in ``(t_prev, t_new]`` on the solver's
        interpolant; None when the interpolant does not bracket one."""
        model, idx = self.model, np.array([k])

        def g(s):
            y = solver.interpolate(float(s))
            return float(model.t1_edge_vectors(model.positions(s, y), idx)[0] @ u) - self.l_t1

        if not (g(t_prev) > 0 and g(t_new) <= 0):
            return None
        # imported here: scipy.optimize costs ~0.2 s at start-up, and most runs locate no T1
        from scipy.optimize import brentq

        t_star = brentq(g, t_prev, t_new, xtol=1e-14, rtol=4 * np.finfo(float).eps)
        return float(t_star), k, solver.interpolate(float(t_star))


def integrate(model, options: SolverOptions, output_times, *, t_start: float = 0.0,
              y0: np.ndarray | None = None, progress: bool = False,
              min_edge: float | None = None, t1: T1Options | None = None,
              on_step: Callable[[StepInfo], None] | None = None,
              on_output: Callable[[OutputInfo], None] | None = None) -> Trajectory:
    """Integrate a model (a :class:`~vertexpulse.model.SegmentedModel` the solver of
    ``options`` can integrate: a :class:`~vertexpulse.model.VertexModel`, or the DAE of
    :mod:`vertexpulse.tracking.sensitivity` with IDA).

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

    Raises
    ------
    ValueError
        Output times not increasing from ``t_start``.

    Notes
    -----
    A run stops at ``options.max_steps`` steps ("too much work"), keeping what it computed: a
    step budget a library user may want. The command line refuses a fixed-step run beyond it
    before it starts (:func:`~vertexpulse.solve.options.check_fixed_steps`).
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
        # the same events object for the same model (the segments' restarts): a solver restarted
        # with it keeps its build (scikit-sundae's CVODE/IDA are built once per model and
        # events, then re-initialised with init_step); a new one after a T1 (a new model)
        if not use_t1:
            return None
        return events if events is not None and events.model is m else _EdgeEvents(m, book.l_t1)

    events = _EdgeEvents(model, book.l_t1) if use_t1 else None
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
    track = _EdgeTrack(book.l_t1)

    def restart(m, seg, t0, y0, b):
        """Swap the edges at or below l_T1, then start the solver at ``t0``; returns the model
        and its events."""
        if use_t1:
            m, y0 = _swap_due(m, book, t0, y0, topologies)
        ev = events_of(m)
        solver.start(m, seg, t0, y0, b, ev)
        if use_t1:
            track.reset(m, t0, solver.y)
        return m, ev

    try:
        for a, b in zip(bounds[:-1], bounds[1:]):
            seg, y = model.segment(a, b, y, gamma)
            seg_start, steps0 = float(a), solver.counters["steps"]
            model, events = restart(model, seg, a, y, b)
            t = a
            while t < b:
                if solver.counters["steps"] >= options.max_steps:
                    raise SolverError(f"too much work: {options.max_steps} steps reached at "
                                      f"t = {t:.6g} without getting to t = {t_final:g}", time=t)
                t_new = solver.step()
                _raise_callback_error(solver, t)
                if not t_new > t:
                    raise SolverError(f"time stopped advancing at t = {t:.6g}", time=t)
                event, y_new, note = solver.event, solver.y, ""
                missed = track.advance(solver, t, t_new, y_new) if use_t1 else None
                if missed is not None:
                    # an edge went through l_T1 inside the step: the step ends there
                    t_new, event, y_new, note = missed
                    _raise_callback_error(solver, t_new)
                if on_step is not None:
                    on_step(StepInfo(t_new, _readonly(y_new), solver.last_drift, seg))
                msg = _quick_check(model, solver, t_new, min_edge) if missed is None else \
                    model.check_state(t_new, y_new, min_edge)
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
                    book.grow(model, t, y_new)
                if event is not None:
                    model, y = _t1_step(model, book, event, t, y_new, note)
                    topologies.append((float(t), model))
                    model, events = restart(model, seg, t, y, b)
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
                and t_last <= t_fail and solver.model is model \
                and model.check_state(t_last, solver.y, min_edge) is None:
            rec_t.append(float(t_last))
            rec_y.append(solver.y.copy())
            rec_topo.append(len(topologies) - 1)
    finally:
        if bar is not None:
            bar.close()
        solver.close()      # (a SUNDIALS object goes back for the next run of the same shape)
    wall = _time.perf_counter() - wall0
    for msg in book.warnings:
        warnings.warn(msg, T1Warning, stacklevel=2)
    counters = dict(solver.counters)
    counters["segments"] = len(segments)
    return Trajectory(model=topologies[0][1], options=options, times=np.asarray(rec_t),
                      states=np.asarray(rec_y).reshape(len(rec_t), model.layout.size),
                      status=status,
                      message=message, counters=counters, segments=segments, wall_time=wall,
                      max_drift=float(solver.max_drift), t1_events=book.events,
                      n_flip_flops=book.n_flip_flops, topologies=topologies,
                      warnings=list(book.warnings),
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
    # a finite sum means every entry is finite (NaN and inf propagate); only a sum that is not
    # (overflow included) is looked at entry by entry
    finite = math.isfinite(float(np.add.reduce(y))) or bool(np.all(np.isfinite(y)))
    if not finite or solver.last_min_area <= 0 or solver.last_min_edge < min_edge:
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
