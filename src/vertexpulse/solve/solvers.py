"""Time integrators behind one small contract.

Contract of a :class:`Solver` (the driver in :mod:`vertexpulse.solve.driver` owns the loop):

1. ``start(model, seg, t0, y0, t_stop)`` prepares a smooth segment ``[t0, t_stop]`` with the
   segment's switches ``seg`` (:meth:`~vertexpulse.model.SegmentedModel.segment`);
2. ``step()`` advances one internal step, never past ``t_stop``, and returns the new time;
3. ``interpolate(t)`` gives the state at any ``t`` inside the last step;
4. ``y`` and ``t`` are the state and time after the last step; ``counters`` accumulate over
   segments; ``error`` holds an exception caught inside a callback (the driver raises it);
   ``last_drift`` is the drift off the manifold of the last accepted step before any
   projection, ``last_min_area`` / ``last_min_edge`` the smallest cell area and edge of the last
   right-hand side evaluation (the driver's cheap health check);
5. with ``events`` (a callable ``events(t, y, out)`` writing ``g`` of shape ``(events.n,)``,
   given to ``start``), ``event`` after a step is the index of the event at which the step
   ended (``t`` and ``y`` are then the event's), or None. Events are crossings of ``g_i`` from
   positive to negative (direction -1), terminal: CVODE and IDA locate them by rootfinding
   (``eventsfn``; the number of events is fixed when the SUNDIALS solver is built, so a new
   ``events`` rebuilds it), DOP853 detects a sign change at the end of a step and locates it on
   its dense output (Brent's method, as SciPy's ``solve_ivp``), Euler takes the end of the first
   step at which a ``g_i`` has become negative (the most negative one; the peers' scheme: no
   location). A ``g_i`` already negative at the start of a segment is no event for any of them,
   and a ``g_i`` that dips below zero and comes back within one step is none either: the
   driver swaps the first kind before the segment starts and finds the second kind itself
   (:mod:`vertexpulse.solve.driver`).
6. ``close()`` when the run ends: the solver lets go of what it holds (CVODE puts its SUNDIALS
   object back for the next run of the same shape, :class:`_SundialsSolver`); it is not
   stepped again.

Implementers write ``_start(t0, y0)``, ``_step() -> t`` and :meth:`Solver.interpolate`, and
evaluate the model only through the base class's :meth:`Solver._rhs`, :meth:`Solver._residual`,
:meth:`Solver._jacobian` ... which count every call (as SciPy's ``OdeSolver`` counts ``nfev``)
and keep the health of the last evaluation; :meth:`Solver.step` counts the steps and records the
drift. The model is only read (:mod:`vertexpulse.model.contract`): the options that shape the
equations (the Baumgarte rate) travel in the segment's switches.

Implementations: fixed-step explicit Euler (the paper's scheme), SciPy's DOP853, SUNDIALS CVODE
(BDF or Adams) with a sparse direct, GMRES or dense linear solver, and SUNDIALS IDA on the
differential-algebraic form of a constrained model; CVODE and IDA share one build and one start
(:class:`_SundialsSolver`).

Constrained models (``model.constrained``, the sphere) are held to their manifold by each solver
in its own way (``SolverOptions.constraint``): Euler projects after every step (the paper's
scheme); CVODE and DOP853 integrate the constrained ODE and project at segment restarts and at
outputs; IDA solves the DAE with Baumgarte stabilisation (``"stabilise"``) or with the plain
velocity-level constraint and projection at restarts (``"project"``). Every solver records the
largest drift off the manifold seen at its accepted steps before any projection (``max_drift``).
"""

from __future__ import annotations

import functools
import math
import threading
import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
import sksundae
from scipy.optimize import brentq
from sksundae.cvode import CVODEJacTimes, CVODEPrecond

from vertexpulse.errors import ParameterError, SolverError
from vertexpulse.physics.sparse import dense_positions
from vertexpulse.solve.options import SolverOptions

__all__ = ["Solver", "EulerSolver", "CVODESolver", "IDASolver", "ScipySolver",
           "make_solver", "stabilisation_rate", "sundials_blas_single_threaded"]


def stabilisation_rate(options: SolverOptions) -> float:
    """The Baumgarte rate ``gamma`` the options give a constrained model: ``stabilisation``
    when they stabilise, else 0 (the plain velocity-level constraint)."""
    return float(options.stabilisation) if options.drift_control == "stabilise" else 0.0


class Solver:
    """Base class; see the module docstring for the contract."""

    def __init__(self, options: SolverOptions):
        self.options = options
        self.counters: dict[str, int] = {"steps": 0, "rhs_evals": 0, "jac_evals": 0}
        self.error: BaseException | None = None
        self.t = math.nan
        self.y: np.ndarray | None = None
        self.model = None
        self.seg = None
        #: largest drift off the manifold at accepted steps, before projection (constrained)
        self.max_drift = 0.0
        self.last_drift = 0.0
        #: geometry of the last right-hand side evaluation (None before the first)
        self._last_geometry = None
        #: event functions of the segment (see the module docstring) and the event a step ended at
        self.events = None
        self.event: int | None = None
        #: the last right-hand side evaluation ``(t, y, energy state)``, kept when asked
        #: (exact Jacobian-vector products reuse it)
        self._keep_last = False
        self._last = None

    @property
    def last_min_area(self) -> float:
        """Smallest cell area of the last right-hand side evaluation (inf before the first);
        computed when asked: the driver asks once a step, the solver evaluates 1-3 times."""
        g = self._last_geometry
        return math.inf if g is None else float(g.area.min())

    @property
    def last_min_edge(self) -> float:
        """Shortest edge of the last right-hand side evaluation (inf before the first)."""
        g = self._last_geometry
        return math.inf if g is None else float(g.length.min())

    # ------------------------------------------------------------------ counted evaluations
    def _bind_dae(self, model, seg) -> None:
        """Bind the segment's DAE residual and iteration matrix (IDA only; nothing here)."""

    def _rhs(self, t, y, out=None):
        """``f(t, y; seg)`` into ``out`` (a new array when None); returns the energy state
        (by the model's evaluator of the segment, bound at :meth:`start`; the state's arrays
        may be overwritten by the next call)."""
        if out is None:
            out = np.empty(len(y))
        self.counters["rhs_evals"] += 1            # a call that raises counts too
        st = self._evaluate(t, y, out)
        self._last_geometry = st.geometry          # (the health of the last evaluation)
        if self._keep_last:
            self._last = (t, np.array(y), st)
        return st

    def _rhs_array(self, t, y):
        out = np.empty(len(y))
        self._rhs(t, y, out)
        return out

    def _residual(self, t, Y, Yp, out):
        """``F(t, Y, Y'; seg)`` into ``out`` (by the model's residual evaluator of the segment,
        bound at :meth:`start` where it has one); returns the energy state."""
        self.counters["rhs_evals"] += 1
        st = self._evaluate_residual(t, Y, Yp, out)
        self._last_geometry = st.geometry          # (the health of the last evaluation)
        return st

    def _consistent_state(self, t, y):
        Y, Yp, n = self.model.consistent_state(t, y, self.seg)
        self.counters["rhs_evals"] += int(n)
        return Y, Yp

    def _jacobian(self, t, y, out):
        self.counters["jac_evals"] += 1
        return self.model.jacobian(t, y, self.seg, out)

    def _jacobian_matrix(self, t, y):
        self.counters["jac_evals"] += 1
        return self.model.jacobian_matrix(t, y, self.seg)

    def _residual_jacobian(self, t, Y, Yp, cj, out):
        """IDA's iteration matrix into ``out``: its CSC data, or the dense matrix when the
        solver's linear solver is dense (by the model's Jacobian evaluator of the segment,
        bound at :meth:`start`)."""
        self.counters["jac_evals"] += 1
        return self._evaluate_residual_jacobian(t, Y, Yp, cj, out)

    # ------------------------------------------------------------------ constraint
    def _drift(self, y):
        """Record the drift of an accepted state (before any projection)."""
        if self.model.constrained:
            self.last_drift = self.model.drift(y)
            self.max_drift = max(self.max_drift, self.last_drift)

    def _output(self, y):
        """An output state: projected when the options project."""
        if self.model.constrained and self.options.drift_control != "stabilise":
            return self.model.project(y)
        return y

    # ------------------------------------------------------------------ the contract
    def start(self, model, seg, t0: float, y0: np.ndarray, t_stop: float, events=None) -> None:
        """Prepare the segment ``[t0, t_stop]``: a constrained model's start is projected onto
        its manifold unless the options stabilise. ``events``: see the module docstring."""
        self.model, self.seg, self._t_stop = model, seg, float(t_stop)
        # the right-hand side of the segment with what is fixed in it bound once: the model's
        # own ``evaluator`` where it has one (VertexModel; not one reached through a wrapper
        # that delegates its attributes, whose own ``evaluate`` must be called), else
        # ``evaluate`` with the switches
        evaluator = getattr(model, "evaluator", None)
        self._evaluate = evaluator(seg) if getattr(evaluator, "__self__", None) is model else (
            lambda t, y, out: model.evaluate(t, y, seg, out))
        self._bind_dae(model, seg)
        self.events = events if events is not None and events.n else None
        self.event = None
        y0 = np.array(y0, dtype=float)
        if model.constrained and self.options.drift_control != "stabilise":
            y0 = model.project(y0)
        self._start(float(t0), y0)

    def step(self) -> float:
        """One internal step; returns the new time."""
        self.last_drift = 0.0
        self.event = None
        t = self._step()
        self.counters["steps"] += 1
        return t

    def close(self) -> None:
        """The run is over: let go of what the solver holds (nothing here)."""

    def _start(self, t0: float, y0: np.ndarray) -> None:
        raise NotImplementedError

    def _step(self) -> float:
        raise NotImplementedError

    def interpolate(self, t: float) -> np.ndarray:
        raise NotImplementedError


class EulerSolver(Solver):
    """Fixed-step explicit Euler, ``y_{n+1} = y_n + h f(t_n, y_n)`` (the paper's scheme), or
    the authors' killifish code's order of updates (``euler_order = "references-first"``).

    Each segment ``[t0, t_stop]`` is cut into ``n = ceil((t_stop - t0) / dt)`` equal steps and
    time is ``t0 + k h`` from the integer step count ``k`` (no accumulated round-off): a step
    never crosses a breakpoint, and a segment shorter than ``dt`` is one step of its own length
    (``h = min(dt, t_stop - t0)`` at most). Output
    between steps is linear interpolation (consistent with first order). On a constrained model
    (the sphere) every step is followed by the radial projection ``r <- R r / |r|`` (the paper's
    scheme; the constrained right-hand side is tangential, so this equals projecting the plain
    gradient step up to O(h^2)).

    With ``euler_guard`` the first start warns when ``dt > 2 / lambda_max`` (a Lanczos estimate
    of the Hessian's largest eigenvalue, not counted as a Jacobian evaluation of the run), and a
    step stops the run when the energy rises in a segment that is a pure gradient flow.

    Order of the updates (``SolverOptions.euler_order``). With the state split by the model's
    layout into the positions ``r`` (``layout.positions``, shape ``(Vf * dim,)``) and the
    references ``y_ref = (A0, P0)`` (``layout.A0``, ``layout.P0``, shape ``(C,)`` each, where
    they are states), "simultaneous" (the default) is plain explicit Euler, both blocks from
    the old state:

    .. math::

        y_{ref,n+1} = y_{ref,n} + h f_{ref}(t_n, r_n, y_{ref,n}), \\qquad
        r_{n+1} = r_n + h f_r(t_n, r_n, y_{ref,n}).

    "references-first" advances the references first and moves the positions with the new
    ones, as the authors' published killifish code does (repository
    FernandaPerezV/Annual-Killifish-Interface, ``classes_and_functions.py``:
    ``Tissue.evol_vertex`` runs ``A0_P0_nuevas_vertex()``, ``A0 += dt (-nu_A (A0 - A) + m_A
    A0(0) + Pulso A0(0))`` with the area ``A`` of the old positions, before
    ``pos_nuevas_vertex()``, whose forces read the new ``A0``/``P0``; then ``colaps()``, the
    radial projection):

    .. math::

        y_{ref,n+1} = y_{ref,n} + h f_{ref}(t_n, r_n, y_{ref,n}), \\qquad
        r_{n+1} = r_n + h f_r(t_n, r_n, y_{ref,n+1}),

    two right-hand side evaluations a step (both at ``t_n``, the second at the state
    ``(r_n, y_{ref,n+1})``; the prescribed vertices at ``t_n`` in both, as their forces use
    the positions before the step). It is first order too, and differs from the simultaneous
    step by ``h^2 (df_r/dy_ref) f_ref`` a step. On a constrained model the projection follows
    the position update as above. A model whose references are not states (no ``A0``/``P0``
    block) takes the plain step either way. It is the replay's emulation of the authors' code
    (:func:`vertexpulse.tracking.replay_options` with ``pulse_handling = "authors-code"``), not a
    better integrator of the model.
    """

    #: relative energy rise tolerated per step before the guard stops the run
    ENERGY_RTOL = 1e-10
    #: and the rise tolerated in any case, relative to the energy's scale
    #: ``(1/2) sum_c (K_A A_c^2 + K_P P_c^2)`` at the segment's first step: the round-off of
    #: a sum of squared residuals whose terms are of that size. Near an exact minimum the energy
    #: itself is round-off (1e-29 on a relaxed tissue without line tension), and a relative test
    #: alone stops a stable run there.
    ENERGY_ROUNDOFF = 1e-13

    def start(self, model, seg, t0, y0, t_stop, events=None):
        # the stability limit at the run's start and again on every new topology (a T1's new
        # edge is short, and a short edge stiffens the tissue): one warning a run, the first
        # time dt exceeds it
        if self.options.euler_guard and model is not getattr(self, "_stability_model", None):
            self._stability_model = model
            self._warn_if_unstable(model, seg, t0, y0)
        super().start(model, seg, t0, y0, t_stop, events)

    def _start(self, t0, y0):
        self._e_prev = math.inf
        self._e_floor = None
        t_stop = self._t_stop
        n = max(1, math.ceil((t_stop - t0) / self.options.dt - 1e-9))
        self._t0, self._n, self._k = t0, n, 0
        self._h = (t_stop - t0) / n
        self.t = t0
        self.y = y0
        self._y_prev, self._t_prev = self.y.copy(), t0
        self._f = np.empty_like(self.y)
        lay = self.model.layout
        self._references_first = (self.options.euler_order == "references-first"
                                  and (lay.evolve_A0 or lay.evolve_P0))
        if self._references_first:
            # the references' block (A0 then P0, contiguous after the positions)
            self._ref = slice(lay.A0.start if lay.evolve_A0 else lay.P0.start,
                              lay.P0.stop if lay.evolve_P0 else lay.A0.stop)
            self._pos = lay.positions
            self._z = np.empty_like(self.y)         # (r_n, y_ref_{n+1})
            self._f_r = np.empty_like(self.y)
        if self.events is not None:
            self._g = np.empty(self.events.n)
            self.events(t0, y0, self._g)

    def _warn_if_unstable(self, model, seg, t0, y0):
        lam = model.max_hessian_eigenvalue(t0, y0, seg)
        self.dt_max = 2.0 / lam if lam > 0 else math.inf
        if self.options.dt > self.dt_max and not getattr(self, "_stability_warned", False):
            self._stability_warned = True
            warnings.warn(
                f"Euler dt = {self.options.dt:g} exceeds the stability limit 2/lambda_max = "
                f"{self.dt_max:.4g} (lambda_max = {lam:.4g} of the Hessian at t = {t0:g}): the "
                "run may blow up or settle into a bounded, wrong oscillation; use a smaller dt or "
                "an adaptive CVODE method", RuntimeWarning, stacklevel=4)

    def _energy_scale(self, st) -> float:
        """``(1/2) sum_c (K_A A_c^2 + K_P P_c^2)`` at ``st`` (0 for a model without moduli)."""
        en = getattr(self.model, "energy", None)
        if en is None or not hasattr(en, "K_A"):
            return 0.0
        g = st.geometry
        return 0.5 * float(np.dot(en.K_A, g.area ** 2) + np.dot(en.K_P, g.perimeter ** 2))

    def _rise_message(self, e: float) -> str:
        dt, dt_max = self.options.dt, getattr(self, "dt_max", math.nan)
        why = (f"dt = {dt:g} is above the stability limit 2/lambda_max = {dt_max:.4g}"
               if dt > dt_max else
               f"dt = {dt:g} was below the stability limit 2/lambda_max = {dt_max:.4g} at the "
               "run's start, so the limit has fallen since (an edge shortening stiffens the "
               "tissue)")
        return (f"Euler: the energy rose from {self._e_prev:.12g} to {e:.12g} at "
                f"t = {self.t:.6g} without any activity: {why}; use a smaller dt or an adaptive "
                "CVODE method")

    def _step(self):
        self._y_prev[:] = self.y
        self._t_prev = self.t
        st = self._rhs(self.t, self.y, self._f)
        if self.options.euler_guard and self.seg.gradient_flow:
            e = st.energy
            if self._e_floor is None:
                self._e_floor = self.ENERGY_ROUNDOFF * self._energy_scale(st)
            if e > self._e_prev + self.ENERGY_RTOL * abs(self._e_prev) + self._e_floor:
                raise SolverError(self._rise_message(e), time=self.t)
            self._e_prev = e
        if self._references_first:
            self._advance_references_first()
        else:
            self.y += self._h * self._f
        if self.model.constrained:
            self._drift(self.y)
            self.y = self.model.project(self.y)
        self._k += 1
        self.t = self._t_stop if self._k == self._n else self._t0 + self._k * self._h
        if self.events is not None:
            g = np.empty(self.events.n)
            self.events(self.t, self.y, g)
            crossed = (self._g >= 0) & (g < 0)
            self._g = g
            if crossed.any():
                self.event = int(np.argmin(np.where(crossed, g, np.inf)))
        return self.t

    def _advance_references_first(self):
        """``y`` to the "references-first" step (class docstring), ``f(t_n, y_n)`` being in
        ``self._f``: the references from it, then the positions' rate at ``(r_n,
        y_ref_{n+1})``."""
        h, ref, pos, z = self._h, self._ref, self._pos, self._z
        z[:] = self.y
        z[ref] += h * self._f[ref]
        self._rhs(self.t, z, self._f_r)
        self.y[ref] = z[ref]
        self.y[pos] += h * self._f_r[pos]

    def interpolate(self, t):
        if self.t == self._t_prev:
            return self.y.copy()
        w = (t - self._t_prev) / (self.t - self._t_prev)
        y = (1.0 - w) * self._y_prev + w * self.y
        return self._output(y)


class ScipySolver(Solver):
    """SciPy's ``DOP853`` (explicit Runge-Kutta of order 8 with dense output), used as an
    integrator independent of SUNDIALS to cross-check tight references."""

    def _start(self, t0, y0):
        # imported here: scipy.integrate costs every other method's run 0.05 s at start-up
        from scipy.integrate import DOP853
        self._solver = DOP853(self._rhs_array, t0, y0, self._t_stop, rtol=self.options.rtol,
                              atol=self.options.atol)
        self.t, self.y = t0, y0.copy()
        self._g = None
        if self.events is not None:
            self._g = np.empty(self.events.n)
            self.events(t0, y0, self._g)

    def _g_at(self, t, y):
        g = np.empty(self.events.n)
        self.events(t, y, g)
        return g

    def _step(self):
        msg = self._solver.step()
        if self._solver.status == "failed":
            raise SolverError(f"DOP853 failed at t = {self.t:.6g}: {msg}", time=self.t)
        t_prev = self.t
        self.t, self.y = float(self._solver.t), self._solver.y.copy()
        if self.events is not None:
            g = self._g_at(self.t, self.y)
            crossed = np.flatnonzero((self._g >= 0) & (g < 0))
            self._g = g
            if crossed.size:
                self._locate(t_prev, crossed)
        self._drift(self.y)
        return self.t

    def _locate(self, t_prev, crossed):
        """The earliest root in ``(t_prev, t]`` of the events that changed sign, on the dense
        output; the step is cut there."""
        dense = self._solver.dense_output()
        best = (self.t, int(crossed[0]))
        for i in crossed:
            def gi(s, i=int(i)):
                return self._g_at(s, dense(s))[i]
            if gi(t_prev) < 0:          # round-off at the start of the step: take the start
                best = min(best, (t_prev, int(i)))
                continue
            best = min(best, (brentq(gi, t_prev, self.t, xtol=1e-14, rtol=4 * np.finfo(float).eps),
                              int(i)))
        t_root, self.event = best
        if t_root < self.t:
            self.t, self.y = float(t_root), dense(t_root)

    def interpolate(self, t):
        y = self.y.copy() if t == self.t else self._solver.dense_output()(t)
        return self._output(y)


#: scikit-sundae's name of each linear solver: "dense" is SUNDIALS' LAPACK dense solver
#: (``dgetrf`` of the OpenBLAS bundled in scikit-sundae), not its own unblocked LU ("dense"
#: there): the killifish replay (249 unknowns, 806 factorisations) in 2.6 s against 3.4 s.
_SUNDIALS_LINSOLVER = {"dense": "lapackdense"}
#: the linear solvers that run on that OpenBLAS (SuperLU_MT calls its BLAS too, and its OpenMP)
_SUNDIALS_LINSOLVER_BLAS = ("dense", "sparse")


@functools.cache
def sundials_blas_single_threaded() -> int:
    """Limit the OpenBLAS and the OpenMP runtime bundled in scikit-sundae to one thread, once
    per process; returns the number of libraries limited.

    That copy of OpenBLAS serves only SUNDIALS' LAPACK dense solver and SuperLU_MT, and that
    OpenMP only SuperLU_MT's factorisation (numpy and SciPy carry their own, left alone). At a
    few hundred unknowns their threads cost more than they bring, and when every core runs a
    replay (fits, sweeps, the test run) they wait for each other: two killifish replays at once
    on two cores took 9.9-10.6 s each with LAPACK dense and 6.6 s with SuperLU_MT, against
    3.1 s and 2.5-2.9 s with one thread (2026-12-23, issue 13). A process that forks after
    SuperLU_MT ran with an OpenMP team deadlocks in the child's first factorisation (the
    team's threads are not copied; seen with a process pool of the linear-response study under
    pytest): with one thread there is no team. Uses threadpoolctl, which finds the libraries
    loaded in the process.
    """
    from threadpoolctl import ThreadpoolController

    limited = 0
    for lib in ThreadpoolController().lib_controllers:
        if lib.user_api in ("blas", "openmp") and "scikit_sundae" in str(lib.filepath):
            lib.set_num_threads(1)
            limited += 1
    return limited


#: the former name of :func:`~vertexpulse.physics.sparse.dense_positions` (kept for callers)
_dense_positions = dense_positions


def _scatter_dense(out: np.ndarray, flat: np.ndarray, data: np.ndarray) -> None:
    """The dense Jacobian into ``out`` (n, n) from its CSC values ``data`` at the flat positions
    ``flat`` (:func:`~vertexpulse.physics.sparse.dense_positions`, computed once per solver
    build): no sparse matrix per update."""
    out.fill(0.0)
    np.put(out, flat, data)


class _Guard:
    """Runs a callback; an exception is stored (never raised into SUNDIALS) and the output is
    filled with finite zeros (scikit-sundae note: exceptions under the sparse solver can kill the
    process, NaN can stall CVODE)."""

    def __init__(self, solver: Solver):
        self.solver = solver

    def wrap(self, fn):
        """``fn(t, y, out)`` guarded, as a callback ``(t, y, out)`` (the right-hand side's and
        the events' own: one call, no closure per call)."""
        solver = self.solver

        def guarded(t, y, out):
            if solver.error is not None:
                out[...] = 0.0
                return
            try:
                fn(t, y, out)
            except Exception as exc:  # noqa: BLE001 - re-raised by the driver outside the solver
                solver.error = exc
                out[...] = 0.0
        return guarded

    def wrap_dae(self, fn):
        """``fn(t, y, yp, out)`` guarded, as a callback ``(t, y, yp, out)`` (IDA's residual and
        events; scikit-sundae reads the callbacks' signatures, so no ``*args``)."""
        solver = self.solver

        def guarded(t, y, yp, out):
            if solver.error is not None:
                out[...] = 0.0
                return
            try:
                fn(t, y, yp, out)
            except Exception as exc:  # noqa: BLE001 - re-raised by the driver outside the solver
                solver.error = exc
                out[...] = 0.0
        return guarded

    def wrap_dae_jacobian(self, fn):
        """``fn(t, y, yp, cj, JJ)`` guarded, as IDA's Jacobian callback
        ``(t, y, yp, res, cj, JJ)``."""
        solver = self.solver

        def guarded(t, y, yp, res, cj, JJ):
            if solver.error is not None:
                JJ[...] = 0.0
                return
            try:
                fn(t, y, yp, cj, JJ)
            except Exception as exc:  # noqa: BLE001 - re-raised by the driver outside the solver
                solver.error = exc
                JJ[...] = 0.0
        return guarded

    def __call__(self, fn, out, *args):
        if self.solver.error is not None:
            out[...] = 0.0
            return
        try:
            fn(*args, out)
        except Exception as exc:  # noqa: BLE001 - re-raised by the driver outside the solver
            self.solver.error = exc
            out[...] = 0.0


class _Binding:
    """The solver and events that the callbacks of a reusable SUNDIALS object call: set when a
    run takes the object (:meth:`_SundialsSolver._take`), cleared when it is put back."""

    __slots__ = ("solver", "events")

    def __init__(self):
        self.solver: Solver | None = None
        self.events = None

    def callbacks(self):
        """The right-hand side and event callbacks ``(t, y, out)``, guarded as
        :meth:`_Guard.wrap` guards them, of whatever solver and events are bound."""
        binding = self

        def rhs(t, y, out):
            solver = binding.solver
            if solver.error is not None:
                out[...] = 0.0
                return
            try:
                solver._rhs(t, y, out)
            except Exception as exc:  # noqa: BLE001 - re-raised by the driver outside the solver
                solver.error = exc
                out[...] = 0.0

        def events(t, y, out):
            solver = binding.solver
            if solver.error is not None:
                out[...] = 0.0
                return
            try:
                binding.events(t, y, out)
            except Exception as exc:  # noqa: BLE001 - re-raised by the driver outside the solver
                solver.error = exc
                out[...] = 0.0

        return rhs, events


#: SUNDIALS objects that finished runs put back, ready for ``init_step`` (the next run of the
#: same shape re-initialises one instead of building its own; :meth:`_SundialsSolver._take`):
#: key -> objects, oldest keys first.
_SPARE: dict = {}
_SPARE_LOCK = threading.Lock()
#: The most objects kept in :data:`_SPARE` (each holds its SUNDIALS memory, ~20 vectors of the
#: state's size); the oldest go first.
SPARE_MAX = 8


class _SundialsSolver(Solver):
    """One-step stepping of a scikit-sundae solver (CVODE or IDA) held in ``self._sun``, with
    ``tstop`` at the segment's end.

    One build (:meth:`_build`: tolerances, the step budget, the linear solver and its Jacobian
    callbacks, from what the subclass names in :meth:`_problem`) and one start (the solver is
    built for a model once and restarted with ``init_step`` at every segment, so that it never
    steps across a breakpoint). ``max_num_steps`` is the run's remaining step budget
    (``SolverOptions.max_steps``; the driver stops the run when the total is reached).

    **Reuse across runs.** Building the SUNDIALS object (scikit-sundae's checks, SUNDIALS'
    memory and linear solver) costs a short run of ~50 steps at 494 cells (a sweep target run)
    0.25-0.5 ms, 1.4-3.8 % of it (``bench_point.py``'s point, 2026-12-25). Where the build
    depends on nothing but the options, the size of the state, the
    number of events and the absolute tolerances (:meth:`_reusable`: CVODE with GMRES,
    difference-quotient products and no preconditioner), its callbacks go through a
    :class:`_Binding`, :meth:`close` puts the object back (:data:`_SPARE`) and a later run, or
    the same run after a T1 transition, of the same shape takes it and restarts it with
    ``init_step`` (``CVodeReInit``), as every segment restarts: the same steps, bit for bit, as
    a new build. An object that located an event (scikit-sundae keeps every event it found, and
    copies them all at every step), that failed or whose callbacks raised is not put back.
    ``max_num_steps`` of a reused object is the whole budget; in the one-step calls the driver
    makes it never binds (the driver counts the budget).
    """

    _name = "SUNDIALS"

    def __init__(self, options: SolverOptions):
        super().__init__(options)
        self._sun = None
        self._built_for = None
        #: the key and binding of ``self._sun`` when it is reusable, whether it is still clean
        self._spare_key = None
        self._binding: _Binding | None = None
        self._clean = False

    # subclasses: the SUNDIALS class, the main callback, the Jacobian callbacks, atol, extras
    def _problem(self, model, guard) -> dict:
        raise NotImplementedError

    def _initial(self, t0, y0) -> tuple:
        raise NotImplementedError

    def _event_state(self, y):
        """The driver's state in the SUNDIALS unknowns (a view)."""
        return y

    def _atol(self, pb) -> float | np.ndarray:
        atol = np.asarray(pb["atol"], dtype=float)
        if atol.ndim and atol.size and (atol == atol[0]).all():
            # one value for every unknown: as a scalar (the same error weights; scikit-sundae
            # checks an array's entries one by one in Python, ~1 ms at 2 000 unknowns)
            atol = float(atol[0])
        return atol

    def _reusable(self) -> bool:
        """Whether the SUNDIALS object's build depends only on the options, the state's size,
        the number of events and atol (class docstring); none here."""
        return False

    def _take(self, model, y0):
        """The SUNDIALS object for ``model`` and ``self.events``: a spare one of the same shape
        (bound to this solver), else a new build."""
        if not self._reusable():
            self._spare_key = self._binding = None
            return self._build(model)
        n_events = 0 if self.events is None else int(self.events.n)
        atol = self._atol({"atol": model.atol(self.options.atol)})
        key = (type(self), self.options, int(np.size(y0)), n_events,
               atol if isinstance(atol, float) else atol.tobytes())
        with _SPARE_LOCK:
            spares = _SPARE.get(key)
            found = spares.pop() if spares else None
            if spares is not None and not spares:
                del _SPARE[key]
        if found is not None:
            sun, binding = found
        else:
            binding = _Binding()
            sun = self._build(model, binding)
        binding.solver, binding.events = self, self.events
        self._spare_key, self._binding, self._clean = key, binding, True
        return sun

    def close(self) -> None:
        """Put the SUNDIALS object back for the next run of the same shape when it is reusable
        and clean (class docstring), and let go of it."""
        sun, key, binding = self._sun, self._spare_key, self._binding
        self._sun = self._built_for = self._spare_key = self._binding = None
        if sun is None or key is None or not self._clean or self.error is not None:
            return
        binding.solver = binding.events = None
        with _SPARE_LOCK:
            _SPARE.setdefault(key, []).append((sun, binding))
            _SPARE[key] = _SPARE.pop(key)               # the newest key last
            while sum(len(v) for v in _SPARE.values()) > SPARE_MAX:
                oldest = next(iter(_SPARE))
                _SPARE[oldest].pop(0)
                if not _SPARE[oldest]:
                    del _SPARE[oldest]

    def _build(self, model, binding: _Binding | None = None):
        """A new SUNDIALS object for ``model`` and ``self.events``; with ``binding``, its
        right-hand side and events are the binding's (a reusable build)."""
        opt = self.options
        guard = _Guard(self)
        pb = self._problem(model, guard)
        if opt.linear_solver in _SUNDIALS_LINSOLVER_BLAS:
            sundials_blas_single_threaded()
        atol = self._atol(pb)
        rhs_b, events_b = binding.callbacks() if binding is not None else (None, None)
        steps = 0 if binding is not None else self.counters["steps"]
        kw = dict(rtol=opt.rtol, atol=atol,
                  max_num_steps=max(1, int(opt.max_steps) - steps),
                  linsolver=_SUNDIALS_LINSOLVER.get(opt.linear_solver, opt.linear_solver),
                  **pb.get("extra", {}))
        events = self.events
        if events is not None:
            state = self._event_state
            if pb["cls"] is sksundae.ida.IDA:
                fn = guard.wrap_dae(lambda t, y, yp, g: events(t, state(y), g))
            elif events_b is not None:
                fn = events_b
            else:                       # CVODE: its unknowns are the driver's state
                fn = guard.wrap(events)
            fn.terminal = [True] * events.n
            fn.direction = [-1] * events.n
            kw.update(eventsfn=fn, num_events=events.n)
        if opt.linear_solver == "sparse":
            kw.update(sparsity=pb["pattern"], jacfn=pb["sparse_jac"])
        elif opt.linear_solver == "dense":
            kw.update(jacfn=pb["dense_jac"])
        else:
            kw.update(krylov_dim=opt.krylov_dim, **pb.get("krylov", {}))
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Custom sparse Jacobian approximation")
            return pb["cls"](rhs_b or pb["fn"], **kw)

    def _start(self, t0, y0):
        key = (self.model, self.events)
        if self._sun is None or self._built_for is None or any(
                a is not b for a, b in zip(key, self._built_for)):
            self.close()                # the previous model's object: back, when reusable
            self._sun = self._take(self.model, y0)
            self._built_for = key
        res = self._sun.init_step(t0, *self._initial(t0, y0))
        self._check(res, t0)
        self.t = t0
        self.y = y0

    def _check(self, res, t):
        if not res.success:
            self._clean = False
            raise SolverError(f"{self._name} failed at t = {t:.6g}: {res.message} (status "
                              f"{res.status})", time=t)

    def _state(self, res):
        return np.array(res.y[0] if np.ndim(res.y) > 1 else res.y)

    def _call(self, t, method):
        try:
            return self._sun.step(t, method=method, tstop=self._t_stop)
        except (KeyError, RuntimeError, ValueError) as exc:
            self._clean = False
            # scikit-sundae 1.2 raises KeyError for return codes it does not name
            raise SolverError(f"{self._name} failed at t = {self.t:.6g} ({type(exc).__name__}: "
                              f"{exc}; see SUNDIALS' message above)", time=self.t) from exc

    def _step(self):
        for _ in range(2):
            # After an interpolating call, the first one-step call returns the time already
            # reached without stepping; the second call takes the step.
            res = self._call(self._t_stop, "onestep")
            if self.error is None:
                self._check(res, self.t)
            t_new = float(np.ravel(res.t)[0])
            if t_new > self.t or self.error is not None:
                break
        self.t = t_new
        if res.i_events is not None:
            self._clean = False         # it keeps (and copies at every step) what it found
        if res.status == 2 and self.error is None and res.i_events is not None:
            # a located event (sksundae accumulates the events of the run: the last one)
            self.event = int(np.flatnonzero(np.ravel(res.i_events[-1]) != 0)[0])
        elif self.t > self._t_stop or math.isclose(self.t, self._t_stop, rel_tol=1e-14,
                                                     abs_tol=1e-14):
            self.t = self._t_stop
        self.y = self._state(res)
        self._drift(self.y)
        return self.t

    def interpolate(self, t):
        if t == self.t:
            return self._output(self.y.copy())
        res = self._call(t, "normal")
        self._check(res, t)
        return self._output(self._state(res))


class CVODESolver(_SundialsSolver):
    """SUNDIALS CVODE (variable order, variable step BDF or Adams) via scikit-sundae, on a
    :class:`~vertexpulse.model.ODEModel`.

    On a constrained model the Jacobian of the constrained ODE is not assembled: CVODE needs
    GMRES with difference-quotient products there.

    Lagged Jacobian (``jtimes = "lagged"``, ``preconditioner = "block-jacobi"``): the sparse
    ``J = df/dy`` (:meth:`~vertexpulse.model.ODEModel.jacobian_matrix`) is assembled only at a
    Jacobian update and reused until the next one, as a modified Newton method would; the
    products are ``J_lag v`` (one sparse product, counted in ``jtimes``; assemblies in
    ``jac_evals``, product setups in ``jtimes_setups``). A Jacobian update is the first product
    setup of a segment, every :attr:`LAG_SETUPS`-th product setup after it, and, with a
    preconditioner, its setup with ``jok`` false (one ``J`` shared by both). CVODE tells the
    product setup neither ``jok`` nor ``gamma`` (it is called at every Newton solve, one or two
    per step), and its own Jacobian updates (``jok`` false, at most every 51 steps) were too
    rare for the products on the 494-cell protocol: error / (atol + rtol |y|) 28.7 with an
    update every 50 setups, 3.5 every 20, 0.6 every 10 (the default solver: 0.5), at the same
    wall time, hence 10. Block-Jacobi: ``P = blockdiag(I - gamma J_lag)``, one ``dim x dim``
    block per free vertex and ``1 - gamma J_ii`` for every other state (``A0``, ``P0``),
    inverted once per preconditioner setup and applied as one batched product (left
    preconditioning, as ILU/LU).
    """

    _name = "CVODE"

    #: product setups between two assemblies of the lagged Jacobian without a preconditioner
    LAG_SETUPS = 10

    def __init__(self, options: SolverOptions):
        super().__init__(options)
        self.counters.update({"prec_setups": 0, "prec_solves": 0, "jtimes": 0})
        if options.jtimes == "lagged" and options.linear_solver == "gmres":
            self.counters["jtimes_setups"] = 0
        self._lag = {"J": None, "setups": 0, "blocks": None}

    def _check_lagged(self, model):
        opt = self.options
        uses = [f"{k} = {getattr(opt, k)!r}" for k, v in (("jtimes", "lagged"),
                                                           ("preconditioner", "block-jacobi"))
                if getattr(opt, k) == v]
        if uses and model.constrained:
            raise ParameterError(
                f"{type(model).__name__}: {' and '.join(uses)} need the assembled Jacobian of "
                "a planar tissue; on a constrained model (the sphere) CVODE allows "
                "linear_solver = 'gmres', preconditioner = 'none', jtimes = 'dq' (or method = "
                "'ida')")

    def _problem(self, model, guard):
        opt = self.options
        if opt.linear_solver == "gmres":
            self._check_lagged(model)
        if model.constrained and (opt.linear_solver != "gmres" or opt.jtimes == "exact"):
            raise SolverError(f"{type(model).__name__}: CVODE on a constrained model needs "
                              "linear_solver = 'gmres' with jtimes = 'dq' (its Jacobian is not "
                              f"assembled), got {opt.label}; or use method = 'ida'")

        rhsfn = guard.wrap(self._rhs)

        def sparse_jac(t, y, yp, JJ):
            guard(lambda out: self._jacobian(t, y, out), JJ)

        flat = data = None
        if opt.linear_solver == "dense":
            flat = dense_positions(model.jacobian_pattern)
            data = np.empty(len(flat))

        def dense_jac(t, y, yp, JJ):
            guard(lambda out: _scatter_dense(out, flat, self._jacobian(t, y, data)), JJ)

        krylov = {}
        if opt.linear_solver == "gmres":
            if opt.preconditioner != "none":
                krylov["precond"] = self._preconditioner(model, guard)
            if opt.jtimes == "exact":
                krylov["jactimes"] = self._jactimes(model, guard)
            elif opt.jtimes == "lagged":
                krylov["jactimes"] = self._lagged_jactimes(guard)
        self._keep_last = opt.linear_solver == "gmres" and opt.jtimes == "exact"
        return dict(cls=sksundae.cvode.CVODE, fn=rhsfn, atol=model.atol(opt.atol),
                    pattern=model.jacobian_pattern if opt.linear_solver == "sparse" else None,
                    sparse_jac=sparse_jac, dense_jac=dense_jac, krylov=krylov,
                    extra=dict(method="BDF" if opt.method == "cvode-bdf" else "Adams"))

    def _initial(self, t0, y0):
        return (y0,)

    def _reusable(self) -> bool:
        """GMRES with difference-quotient products and no preconditioner: every callback goes
        through this solver (the others hold the model's Jacobian pattern or blocks)."""
        opt = self.options
        return (opt.linear_solver == "gmres" and opt.preconditioner == "none"
                and opt.jtimes == "dq")

    def _start(self, t0, y0):
        if self.options.jtimes == "lagged":
            # a new segment (new switches): the lagged Jacobian is assembled again
            self._lag.update(J=None, setups=0, blocks=None)
        super()._start(t0, y0)

    def _preconditioner(self, model, guard):
        lagged = self.options.jtimes == "lagged"
        # shared with the lagged products when both are on (one assembly for both)
        state = self._lag if lagged else {"J": None}
        eye = sp.identity(model.layout.size, format="csc")
        kind = self.options.preconditioner
        counters = self.counters

        def setup(t, y, yp, jok, jnew, gamma):
            def work(out):
                if not jok or state["J"] is None:
                    state["J"] = self._jacobian_matrix(t, y)
                    state["blocks"] = None
                    jnew[0] = 1
                else:
                    jnew[0] = 0
                if kind == "block-jacobi":
                    state["solve"] = self._block_jacobi(model, state, gamma)
                    counters["prec_setups"] += 1
                    return
                m = (eye - gamma * state["J"]).tocsc()
                if kind == "lu":
                    state["solve"] = sla.splu(m).solve
                else:
                    state["solve"] = sla.spilu(m, drop_tol=1e-4, fill_factor=4).solve
                counters["prec_setups"] += 1
            guard(lambda out: work(out), np.zeros(1))

        def solve(t, y, yp, rvec, zvec, gamma, delta, lr):
            def work(out):
                out[:] = state["solve"](np.asarray(rvec))
                counters["prec_solves"] += 1
            guard(work, zvec)

        return CVODEPrecond(setup, solve, side="left")

    @staticmethod
    def block_indices(layout):
        """The state indices of each free vertex's block, shape (n_blocks, dim), and of every
        other state (``A0``, ``P0``, a partly prescribed vertex's free dof), shape (n_rest,)."""
        dof = np.asarray(layout.vertex_dof).reshape(-1, layout.dim)
        blocks = dof[(dof >= 0).all(axis=1)]
        rest = np.setdiff1d(np.arange(layout.size), blocks.ravel())
        return blocks, rest

    def _block_jacobi(self, model, state, gamma):
        """The block-Jacobi solve ``z = P^-1 r`` with ``P = blockdiag(I - gamma J_lag)``
        (see the class docstring); the blocks of ``J_lag`` are gathered once per assembly."""
        if state["blocks"] is None:
            blocks, rest = self.block_indices(model.layout)
            d = blocks.shape[1]
            J = state["J"].tocsr()
            rows = np.repeat(blocks, d, axis=1).ravel()            # (n, a, b) -> blocks[n, a]
            cols = np.tile(blocks, (1, d)).ravel()                 # (n, a, b) -> blocks[n, b]
            jb = np.asarray(J[rows, cols]).reshape(len(blocks), d, d)
            state["blocks"] = (blocks, rest, jb, J.diagonal()[rest])
        blocks, rest, jb, jdiag = state["blocks"]
        inv = np.linalg.inv(np.eye(blocks.shape[1]) - gamma * jb)   # (n_blocks, dim, dim)
        drest = 1.0 / (1.0 - gamma * jdiag)

        def solve(r):
            z = np.empty_like(r)
            z[blocks] = np.einsum("nij,nj->ni", inv, r[blocks])
            z[rest] = drest * r[rest]
            return z
        return solve

    def _lagged_jactimes(self, guard):
        """Lagged products ``J_lag v`` (see the class docstring): ``J_lag`` assembled here every
        :attr:`LAG_SETUPS` setups, or by the preconditioner's setup in between."""
        counters = self.counters
        lag = self._lag

        def setup(t, y, yp):
            def work(out):
                counters["jtimes_setups"] += 1
                if lag["J"] is None or lag["setups"] % self.LAG_SETUPS == 0:
                    lag["J"] = self._jacobian_matrix(t, y)
                    lag["blocks"] = None
                lag["setups"] += 1
            guard(work, np.zeros(1))

        def solve(t, y, yp, v, Jv):
            def work(out):
                out[:] = lag["J"] @ np.asarray(v)
                counters["jtimes"] += 1
            guard(work, Jv)

        return CVODEJacTimes(setup, solve)

    def _jactimes(self, model, guard):
        """Exact products: the coefficients at the state CVODE asks for, from the last
        right-hand side's energy state when it was at that state (kept by the solver)."""
        counters = self.counters
        coef = {}

        def setup(t, y, yp):
            def work(out):
                last = self._last
                st = last[2] if last is not None and last[0] == t and \
                    np.array_equal(last[1], y) else None
                coef["jv"] = model.jtimes_setup(t, y, self.seg, st)
            guard(work, np.zeros(1))

        def solve(t, y, yp, v, Jv):
            def work(out):
                model.jtimes(coef["jv"], np.asarray(v), out)
                counters["jtimes"] += 1
            guard(work, Jv)

        return CVODEJacTimes(setup, solve)


class IDASolver(_SundialsSolver):
    """SUNDIALS IDA (variable-order BDF for DAEs) via scikit-sundae, on a
    :class:`~vertexpulse.model.DAEModel` (a constrained model's differential-algebraic form, or
    the forward-sensitivity system of a replay).

    The unknowns are the model's DAE unknowns (for the sphere: the ODE state plus one multiplier
    per free vertex, marked algebraic); ``y`` and :meth:`interpolate` return the driver's state
    (:meth:`~vertexpulse.model.DAEModel.ode_state`), so the driver and the results see the same
    state as with any other solver. At every segment start the initial values are made
    consistent by the model (:meth:`~vertexpulse.model.DAEModel.consistent_state`), so IDA's own
    initial-condition correction is not needed. Linear solvers: "sparse" (SuperLU_MT with the
    exact iteration matrix ``dF/dY + c_j dF/dY'``), "dense" (the same, dense), or "gmres"
    (difference-quotient products, unpreconditioned).

    The residual and the iteration matrix are the model's evaluators of the segment, bound at
    every segment start (:meth:`_bind_dae`; on a
    :class:`~vertexpulse.model.VertexModel` with the compiled kernels one pass each,
    :meth:`~vertexpulse.model.VertexModel.residual_evaluator`,
    :meth:`~vertexpulse.model.VertexModel.residual_jacobian_evaluator`, the dense matrix
    written in place): the same numbers as ``evaluate_residual`` and ``residual_jacobian``. On
    the killifish replay to 11 h (cubic border, pulses integrated through: 2 218 steps, 3 214
    residuals, 259 matrices) one residual went from 75-85 to 18-33 us and one dense matrix
    from 300-365 to 99-150 us, the integration from 1.2-2.4 s to 0.52-1.1 s in interleaved
    runs on a shared 2-core machine (``benchmarks/bench_replay.py --baseline``), the steps and
    E1/E2 to the bit; with "sparse" instead of "dense" the steps differ by round-off (2 187,
    E1 -5e-6 relative) and it was 10-20 % faster again.
    """

    _name = "IDA"

    def _problem(self, model, guard):
        if not model.constrained:
            raise SolverError("method = 'ida' solves the differential-algebraic form of a "
                              "constrained model (a tissue on a sphere); use CVODE in the plane")
        opt = self.options
        # one guarded call each, no closure per call; the Jacobian writes the dense matrix or
        # the CSC data itself (the evaluator bound at every segment start, :meth:`_bind_dae`)
        jac = guard.wrap_dae_jacobian(self._residual_jacobian)
        return dict(cls=sksundae.ida.IDA, fn=guard.wrap_dae(self._residual),
                    atol=model.dae_atol(opt.atol, stabilisation_rate(opt)),
                    pattern=model.residual_pattern if opt.linear_solver == "sparse" else None,
                    sparse_jac=jac, dense_jac=jac,
                    extra=dict(algebraic_idx=model.algebraic_indices))

    def _bind_dae(self, model, seg):
        """The residual and the iteration matrix of segment ``seg``: the model's own evaluators
        where it has them (:meth:`~vertexpulse.model.VertexModel.residual_evaluator`,
        :meth:`~vertexpulse.model.VertexModel.residual_jacobian_evaluator`; not reached through
        a wrapper that delegates its attributes), else its ``evaluate_residual`` and
        ``residual_jacobian`` with the switches (the CSC data scattered into the dense matrix
        for the dense solver)."""
        if not model.constrained:
            return                      # (refused when the solver is built, :meth:`_problem`)
        dense = self.options.linear_solver == "dense"
        F = getattr(model, "residual_evaluator", None)
        self._evaluate_residual = F(seg) if getattr(F, "__self__", None) is model else (
            lambda t, Y, Yp, out: model.evaluate_residual(t, Y, Yp, seg, out))
        if self.options.linear_solver not in ("dense", "sparse"):
            return
        J = getattr(model, "residual_jacobian_evaluator", None)
        if getattr(J, "__self__", None) is model:
            self._evaluate_residual_jacobian = J(seg, dense=dense)
        elif dense:
            if getattr(self, "_scatter_for", (None,))[0] is not model:
                flat = dense_positions(model.residual_pattern)
                self._scatter_for = (model, flat, np.empty(len(flat)))
            _, flat, data = self._scatter_for

            def dense_jacobian(t, Y, Yp, cj, out):
                _scatter_dense(out, flat, model.residual_jacobian(t, Y, Yp, cj, seg, data))
                return out
            self._evaluate_residual_jacobian = dense_jacobian
        else:
            self._evaluate_residual_jacobian = (
                lambda t, Y, Yp, cj, out: model.residual_jacobian(t, Y, Yp, cj, seg, out))

    def _initial(self, t0, y0):
        return self._consistent_state(t0, y0)

    def _event_state(self, y):
        return y[: self.model.layout.size]

    def _state(self, res):
        return self.model.ode_state(super()._state(res))


def make_solver(options: SolverOptions) -> Solver:
    """The solver named by ``options.method``."""
    if options.method == "euler":
        return EulerSolver(options)
    if options.method == "scipy-dop853":
        return ScipySolver(options)
    if options.method == "ida":
        return IDASolver(options)
    return CVODESolver(options)
