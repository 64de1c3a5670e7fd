"""Time integrators behind one small interface.

Contract of a :class:`Solver` (the driver in :mod:`vertexpulse.driver` owns the loop):

1. ``start(model, t0, y0, t_stop)`` prepares a smooth segment ``[t0, t_stop]``;
2. ``step()`` advances one internal step, never past ``t_stop``, and returns the new time;
3. ``interpolate(t)`` gives the state at any ``t`` inside the last step;
4. ``y`` and ``t`` are the state and time after the last step; ``counters`` accumulate over
   segments; ``error`` holds an exception caught inside a callback (the driver raises it).

Implementations: fixed-step explicit Euler (the paper's scheme) and SUNDIALS CVODE (BDF or
Adams) through scikit-sundae with a sparse direct, GMRES or dense linear solver; on the sphere
(:mod:`vertexpulse.sphere_model`) also SUNDIALS IDA on the differential-algebraic form.

Constrained models (``model.constrained``, the sphere) are held to their manifold by each solver
in its own way (``SolverOptions.constraint``): Euler projects after every step (the paper's
scheme); CVODE and DOP853 integrate the constrained ODE and project at segment restarts and at
outputs; IDA solves the DAE with Baumgarte stabilisation (``"stabilise"``) or with the plain
velocity-level constraint and projection at restarts (``"project"``). Every solver records the
largest drift off the manifold seen at its accepted steps before any projection (``max_drift``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from vertexpulse.errors import SolverError
from vertexpulse.solve.options import SolverOptions

__all__ = ["Solver", "EulerSolver", "CVODESolver", "IDASolver", "ScipySolver",
           "make_solver"]

def state_atol(options: SolverOptions, model, layout=None, multipliers: float | None = None):
    """Per-unknown absolute tolerances: ``atol`` on positions, scaled by the mean initial
    ``A0`` / ``P0`` on those blocks, ``multipliers`` on a DAE's multipliers; shape
    (layout.size,) (default layout: the model's)."""
    lay = model.layout if layout is None else layout
    scale_a = float(np.mean(np.abs(model.A0_init))) if lay.evolve_A0 else 1.0
    scale_p = float(np.mean(np.abs(model.P0_init))) if lay.evolve_P0 else 1.0
    return lay.atol(options.atol, options.atol * scale_a, options.atol * scale_p, multipliers)


def prepare_start(options: SolverOptions, model, y0) -> np.ndarray:
    """The state a segment starts from, as ``options`` hold a constrained model on its manifold:
    sets ``model.stabilisation`` (``gamma`` when stabilising, else 0) and projects ``y0``
    unless stabilising. A copy of ``y0`` for an unconstrained model."""
    if not model.constrained:
        return np.array(y0, dtype=float)
    mode = options.drift_control
    model.stabilisation = options.stabilisation if mode == "stabilise" else 0.0
    return np.array(y0, dtype=float) if mode == "stabilise" else model.project(y0)


class Solver:
    """Base class; see the module docstring for the contract."""

    def __init__(self, options: SolverOptions):
        self.options = options
        self.counters: dict[str, int] = {"steps": 0, "rhs_evals": 0, "jac_evals": 0}
        self.error: BaseException | None = None
        self.t = math.nan
        self.y: np.ndarray | None = None
        #: largest drift off the manifold at accepted steps, before projection (constrained)
        self.max_drift = 0.0

    def _prepare_constraint(self, model, y0):
        return prepare_start(self.options, model, y0)

    def _record_drift(self, model, y):
        if model.constrained:
            self.max_drift = max(self.max_drift, model.drift(y))

    def _output(self, model, y):
        """An output state: projected when the options project."""
        if model.constrained and self.options.drift_control != "stabilise":
            return model.project(y)
        return y

    def start(self, model, t0: float, y0: np.ndarray, t_stop: float) -> None:
        raise NotImplementedError

    def step(self) -> float:
        raise NotImplementedError

    def interpolate(self, t: float) -> np.ndarray:
        raise NotImplementedError


class EulerSolver(Solver):
    """Fixed-step explicit Euler, ``y_{n+1} = y_n + h f(t_n, y_n)`` (the paper's scheme).

    Each segment ``[t0, t_stop]`` is cut into ``n = ceil((t_stop - t0) / dt)`` equal steps and
    time is ``t0 + k h`` from the integer step count ``k`` (no accumulated round-off). Output
    between steps is linear interpolation (consistent with first order). On a constrained model
    (the sphere) every step is followed by the radial projection ``r <- R r / |r|`` (the paper's
    scheme; the constrained right-hand side is tangential, so this equals projecting the plain
    gradient step up to O(h^2)).
    """

    #: relative energy rise tolerated per step before the guard stops the run
    ENERGY_RTOL = 1e-10

    def start(self, model, t0, y0, t_stop):
        self.model = model
        if self.options.euler_guard and not getattr(self, "_stability_checked", False):
            self._stability_checked = True
            self._warn_if_unstable(model, t0, y0)
        self._e_prev = math.inf
        n = max(1, math.ceil((t_stop - t0) / self.options.dt - 1e-9))
        self._t0, self._n, self._k = t0, n, 0
        self._h = (t_stop - t0) / n
        self._t_stop = t_stop
        self.t = t0
        self.y = self._prepare_constraint(model, y0)
        self._constrained = model.constrained
        self._y_prev, self._t_prev = self.y.copy(), t0
        self._f = np.empty_like(self.y)

    def _warn_if_unstable(self, model, t0, y0):
        lam = model.max_hessian_eigenvalue(t0, y0)
        self.dt_max = 2.0 / lam if lam > 0 else math.inf
        if self.options.dt > self.dt_max:
            warnings.warn(
                f"Euler dt = {self.options.dt:g} exceeds the stability limit 2/lambda_max = "
                f"{self.dt_max:.4g} (lambda_max = {lam:.4g} of the Hessian at t = {t0:g}): the "
                "run may blow up or settle into a bounded, wrong oscillation; use a smaller dt or "
                "an adaptive CVODE method", RuntimeWarning, stacklevel=4)

    def step(self):
        self._y_prev[:] = self.y
        self._t_prev = self.t
        self.model.rhs(self.t, self.y, self._f)
        self.counters["rhs_evals"] += 1
        if self.options.euler_guard and self.model.gradient_flow:
            e = self.model.last_energy
            if e > self._e_prev + self.ENERGY_RTOL * abs(self._e_prev):
                raise SolverError(
                    f"Euler: the energy rose from {self._e_prev:.12g} to {e:.12g} at "
                    f"t = {self.t:.6g} without any activity: dt = {self.options.dt:g} is above "
                    f"the stability limit (2/lambda_max = {getattr(self, 'dt_max', math.nan):.4g})",
                    time=self.t)
            self._e_prev = e
        self.y += self._h * self._f
        if self._constrained:
            self._record_drift(self.model, self.y)
            self.y = self.model.project(self.y)
        self._k += 1
        self.t = self._t_stop if self._k == self._n else self._t0 + self._k * self._h
        self.counters["steps"] += 1
        return self.t

    def interpolate(self, t):
        if self.t == self._t_prev:
            return self.y.copy()
        w = (t - self._t_prev) / (self.t - self._t_prev)
        y = (1.0 - w) * self._y_prev + w * self.y
        return self._output(self.model, y)


class ScipySolver(Solver):
    """SciPy's ``DOP853`` (explicit Runge-Kutta of order 8 with dense output), used as an
    integrator independent of SUNDIALS to cross-check tight references."""

    def start(self, model, t0, y0, t_stop):
        from scipy.integrate import DOP853

        self.model = model
        y0 = self._prepare_constraint(model, y0)
        self._solver = DOP853(lambda t, y: model.rhs(t, y), t0, y0,
                              t_stop, rtol=self.options.rtol, atol=self.options.atol)
        self._nfev0 = self.counters["rhs_evals"]
        self.t, self.y = t0, y0.copy()

    def step(self):
        msg = self._solver.step()
        if self._solver.status == "failed":
            raise SolverError(f"DOP853 failed at t = {self.t:.6g}: {msg}", time=self.t)
        self.t, self.y = float(self._solver.t), self._solver.y.copy()
        self.counters["steps"] += 1
        self.counters["rhs_evals"] = self._nfev0 + self._solver.nfev
        self._record_drift(self.model, self.y)
        return self.t

    def interpolate(self, t):
        y = self.y.copy() if t == self.t else self._solver.dense_output()(t)
        return self._output(self.model, y)


class _Guard:
    """Runs a callback; an exception is stored (never raised into SUNDIALS) and the output is
    filled with finite zeros (scikit-sundae note: exceptions under the sparse solver can kill the
    process, NaN can stall CVODE)."""

    def __init__(self, solver: Solver):
        self.solver = solver

    def __call__(self, fn, out, *args):
        if self.solver.error is not None:
            out[...] = 0.0
            return
        try:
            fn(*args, out)
        except Exception as exc:  # noqa: BLE001 - re-raised by the driver outside the solver
            self.solver.error = exc
            out[...] = 0.0


class _SundialsSolver(Solver):
    """One-step stepping of a scikit-sundae solver (CVODE or IDA) held in ``self._sun``, with
    ``tstop`` at the segment's end; subclasses build it and map its results to the ODE state
    (:meth:`_state`)."""

    _name = "SUNDIALS"

    def __init__(self, options: SolverOptions):
        super().__init__(options)
        self._sun = None
        self._model = None

    def _check(self, res, t):
        if not res.success:
            raise SolverError(f"{self._name} failed at t = {t:.6g}: {res.message} (status "
                              f"{res.status})", time=t)

    def _sync_counters(self, res):
        # every call of the model's RHS, difference-quotient Jacobian products included (CVODE's
        # own nfev leaves those out)
        self.counters["rhs_evals"] = self._nfev0 + self._model.n_rhs
        if self._njev0 is not None:
            self.counters["jac_evals"] = self._njev0 + int(res.njev)

    def _state(self, res):
        return np.array(res.y[0] if np.ndim(res.y) > 1 else res.y)

    def _call(self, t, method):
        try:
            return self._sun.step(t, method=method, tstop=self._t_stop)
        except (KeyError, RuntimeError, ValueError) as exc:
            # scikit-sundae 1.2 raises KeyError for return codes it does not name
            raise SolverError(f"{self._name} failed at t = {self.t:.6g} ({type(exc).__name__}: "
                              f"{exc}; see SUNDIALS' message above)", time=self.t) from exc

    def step(self):
        for _ in range(2):
            # After an interpolating call, the first one-step call returns the time already
            # reached without stepping; the second call takes the step.
            res = self._call(self._t_stop, "onestep")
            self._sync_counters(res)
            if self.error is None:
                self._check(res, self.t)
            t_new = float(np.ravel(res.t)[0])
            if t_new > self.t or self.error is not None:
                break
        self.t = t_new
        if self.t > self._t_stop or math.isclose(self.t, self._t_stop, rel_tol=1e-14,
                                                   abs_tol=1e-14):
            self.t = self._t_stop
        self.y = self._state(res)
        self.counters["steps"] += 1
        self._record_drift(self._model, self.y)
        return self.t

    def interpolate(self, t):
        if t == self.t:
            return self._output(self._model, self.y.copy())
        res = self._call(t, "normal")
        self._sync_counters(res)
        self._check(res, t)
        return self._output(self._model, self._state(res))


class CVODESolver(_SundialsSolver):
    """SUNDIALS CVODE (variable order, variable step BDF or Adams) via scikit-sundae.

    The solver is rebuilt at every segment start (``init_step``) so that it never steps across a
    breakpoint; ``tstop`` stops it exactly at the segment's end.
    """

    _name = "CVODE"

    def __init__(self, options: SolverOptions):
        super().__init__(options)
        self.counters.update({"prec_setups": 0, "prec_solves": 0, "jtimes": 0})

    def _build(self, model):
        import sksundae

        opt = self.options
        guard = _Guard(self)
        lay = model.layout
        if model.constrained and (
                opt.linear_solver != "gmres" or opt.jtimes == "exact"):
            raise SolverError(f"{type(model).__name__}: CVODE on a constrained model needs "
                              "linear_solver = 'gmres' with jtimes = 'dq' (its Jacobian is not "
                              f"assembled), got {opt.label}; or use method = 'ida'")

        def rhsfn(t, y, yp):
            guard(lambda out: model.rhs(t, y, out), yp)

        kw = dict(method="BDF" if opt.method == "cvode-bdf" else "Adams",
                  rtol=opt.rtol, atol=state_atol(opt, model), max_num_steps=100_000,
                  linsolver=opt.linear_solver)
        if opt.linear_solver == "sparse":
            def jacfn(t, y, yp, JJ):
                guard(lambda out: model.jacobian(t, y, out), JJ)
            kw.update(sparsity=model.jacobian_pattern, jacfn=jacfn)
        elif opt.linear_solver == "dense":
            def jacfn(t, y, yp, JJ):
                guard(lambda out: out.__setitem__(Ellipsis, model.jacobian_matrix(t, y).toarray()),
                      JJ)
            kw.update(jacfn=jacfn)
        else:
            kw.update(krylov_dim=opt.krylov_dim)
            if opt.preconditioner != "none":
                kw.update(precond=self._preconditioner(model, guard))
            if opt.jtimes == "exact":
                kw.update(jactimes=self._jactimes(model, guard))
        self._lay = lay
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Custom sparse Jacobian approximation")
            return sksundae.cvode.CVODE(rhsfn, **kw)

    def _preconditioner(self, model, guard):
        import scipy.sparse as sp
        import scipy.sparse.linalg as sla
        from sksundae.cvode import CVODEPrecond

        state = {"J": None, "solve": None}
        eye = sp.identity(model.layout.size, format="csc")
        kind = self.options.preconditioner
        counters = self.counters

        def setup(t, y, yp, jok, jnew, gamma):
            def work(out):
                if not jok or state["J"] is None:
                    state["J"] = model.jacobian_matrix(t, y)
                    counters["jac_evals"] += 1
                    jnew[0] = 1
                else:
                    jnew[0] = 0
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

    def _jactimes(self, model, guard):
        from sksundae.cvode import CVODEJacTimes

        counters = self.counters
        model.keep_last_state = True

        def setup(t, y, yp):
            guard(lambda out: model.jtimes_setup(t, y), np.zeros(1))

        def solve(t, y, yp, v, Jv):
            def work(out):
                model.jtimes(np.asarray(v), out)
                counters["jtimes"] += 1
            guard(work, Jv)

        return CVODEJacTimes(setup, solve)

    def start(self, model, t0, y0, t_stop):
        if self._sun is None or model is not self._model:
            self._sun = self._build(model)
            self._model = model
        self._nfev0 = self.counters["rhs_evals"] - model.n_rhs
        self._njev0 = self.counters["jac_evals"] if self.options.linear_solver != "gmres" else None
        y0 = self._prepare_constraint(model, y0)
        res = self._sun.init_step(t0, y0)
        self._check(res, t0)
        self._t_stop = t_stop
        self.t = t0
        self.y = y0


class IDASolver(_SundialsSolver):
    """SUNDIALS IDA (variable-order BDF for DAEs) via scikit-sundae, on the differential-algebraic
    form of a constrained model (:class:`~vertexpulse.sphere_model.SphereModel`).

    The unknowns are the model's ``dae_layout`` (the ODE state plus one multiplier per free
    vertex, marked algebraic); ``y`` and :meth:`interpolate` return the ODE part, so the driver
    and the results see the same state as with any other solver. At every segment start the
    initial values are made consistent analytically (:meth:`SphereModel.consistent_state`), so
    IDA's own initial-condition correction is not needed. Linear solvers: "sparse" (SuperLU_MT
    with the exact iteration matrix ``dF/dY + c_j dF/dY'``), "dense" (the same, dense), or
    "gmres" (difference-quotient products, unpreconditioned).
    """

    #: absolute tolerance of the multipliers, relative to ``atol / R`` (a multiplier error
    #: ``d lambda`` moves a vertex at ``R d lambda``)
    MULTIPLIER_ATOL = 1.0

    @classmethod
    def multiplier_atol(cls, options: SolverOptions, model) -> float:
        """Absolute tolerance of the multipliers: ``MULTIPLIER_ATOL * atol / R``, floored at the
        stabilisation term's round-off. That term, ``gamma (|r|^2 - R^2) / 2``, carries
        round-off ~ ``gamma R^2 eps``, i.e. ~ ``gamma eps / 2`` in the multipliers whatever R
        is; below it IDA's error test (which includes algebraic variables) fails on noise
        (R = 1e4, rtol 1e-10: 96 011 steps instead of 854)."""
        return max(cls.MULTIPLIER_ATOL * options.atol / model.radius,
                   10.0 * model.stabilisation * np.finfo(float).eps)

    def _build(self, model):
        import sksundae

        if not model.constrained:
            raise SolverError("method = 'ida' solves the differential-algebraic form of a "
                              "constrained model (a tissue on a sphere); use CVODE in the plane")
        opt = self.options
        guard = _Guard(self)
        dl = model.dae_layout

        def resfn(t, y, yp, res):
            guard(lambda out: model.residual(t, y, yp, out), res)

        atol = state_atol(opt, model, dl, self.multiplier_atol(opt, model))
        kw = dict(rtol=opt.rtol, atol=atol, max_num_steps=100_000, linsolver=opt.linear_solver,
                  algebraic_idx=np.arange(dl.multipliers.start, dl.multipliers.stop))
        if opt.linear_solver == "sparse":
            def jacfn(t, y, yp, res, cj, JJ):
                guard(lambda out: model.residual_jacobian(t, y, yp, cj, out), JJ)
            kw.update(sparsity=model.residual_pattern, jacfn=jacfn)
        elif opt.linear_solver == "dense":
            def jacfn(t, y, yp, res, cj, JJ):
                guard(lambda out: out.__setitem__(
                    Ellipsis, model.residual_jacobian_matrix(t, y, yp, cj).toarray()), JJ)
            kw.update(jacfn=jacfn)
        else:
            kw.update(krylov_dim=opt.krylov_dim)
        self._n = model.layout.size
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="Custom sparse Jacobian approximation")
            return sksundae.ida.IDA(resfn, **kw)

    def start(self, model, t0, y0, t_stop):
        y0 = self._prepare_constraint(model, y0)       # sets the stabilisation _build reads
        if self._sun is None or model is not self._model:
            self._sun = self._build(model)
            self._model = model
        self._nfev0 = self.counters["rhs_evals"] - model.n_rhs
        self._njev0 = self.counters["jac_evals"] if self.options.linear_solver != "gmres" else None
        Y0, Yp0 = model.consistent_state(t0, y0)
        res = self._sun.init_step(t0, Y0, Yp0)
        self._check(res, t0)
        self._t_stop = t_stop
        self.t = t0
        self.y = y0

    _name = "IDA"

    def _state(self, res):
        return super()._state(res)[: self._n]


def make_solver(options: SolverOptions) -> Solver:
    """The solver named by ``options.method``."""
    if options.method == "euler":
        return EulerSolver(options)
    if options.method == "scipy-dop853":
        return ScipySolver(options)
    if options.method == "ida":
        return IDASolver(options)
    return CVODESolver(options)
