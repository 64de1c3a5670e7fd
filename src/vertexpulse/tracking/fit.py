"""Fitting the vertex model to tracked cells, and choosing medial or perimeter activity
(paper Sec. V).

A fit minimises the paper's goodness of fit over chosen parameters,

.. math::

    E_1 + E_2 = \\sum_{f, c} \\frac{(A^{sim}_{fc} - A^{exp}_{fc})^2}{N_f N_c \\bar A^2}
              + \\sum_{f, c} \\frac{(P^{sim}_{fc} - P^{exp}_{fc})^2}{N_f N_c \\bar P^2},

(data README; ``f`` the scored frames, ``c`` the scored cells) by bounded nonlinear least
squares (``scipy.optimize.least_squares``, trust-region reflective) on the residual vector
``r = [(A_sim - A_exp) / (A_bar sqrt(N)), (P_sim - P_exp) / (P_bar sqrt(N))]``, so that
``|r|^2 = E1 + E2``. Every residual evaluation is one replay (:mod:`vertexpulse.tracking.replay`). The
Jacobian is by forward differences, its columns computed in parallel on a dask client when one
is given. Evaluations are cached on disk (``cache``), so an interrupted fit resumes where it
stopped: the optimiser is deterministic and finds its earlier evaluations in the cache.

A replay that stops early (a collapsing edge) holds its last simulated frame for the frames it
did not reach, so the residual stays finite and the optimiser sees the failure as a bad fit.

Uncertainties (:meth:`FitResult.confidence_intervals`): with ``n`` residuals, ``k`` parameters
and ``s^2 = |r|^2 / (n - k)``, ``cov = s^2 (J^T J)^{-1}``; 95 % intervals ``theta +- 1.96
sqrt(diag cov)``. Profiles (:func:`profile`) refit the other parameters with one held fixed.
Model comparison (:func:`compare_activities`): ``AIC = n ln(|r|^2 / n) + 2 k``, ``BIC = n ln(|r|^2
/ n) + k ln n`` per cell and summed over cells.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import xarray as xr
from scipy.special import ndtri

from vertexpulse.errors import FitError, SceneWarning, check_choice, check_integer, check_number
from vertexpulse.io.formats import atomic_path
from vertexpulse.io.locks import check_output, output_lock
from vertexpulse.solve.options import SolverOptions
from vertexpulse.tracking.replay import (
    FREE_MODES,
    REPLAY_OPTIONS,
    ReplayParameters,
    build_replay,
    pulse_handling_named,
    pulse_handlings,
    pulses_from_table,
    replay,
)
from vertexpulse.tracking.sensitivity import sensitivity_jacobian
from vertexpulse.tracking.tissue import TrackedTissue

__all__ = ["GLOBAL_NAMES", "PULSE_NAMES", "GRADIENTS", "FitProblem", "FitResult", "fit",
           "evaluate_residuals", "profile", "compare_activities", "fit_cells", "DEFAULT_BOUNDS",
           "fit_dataset", "param_units", "problem_fingerprint"]

#: Global parameters a fit can free (fields of ReplayParameters).
GLOBAL_NAMES = ("K_A_l0sq", "K_P", "nu_A", "nu_P", "m_A", "m_P", "J")
#: Per-pulse parameters a fit can free (fields of Pulse).
PULSE_NAMES = ("amplitude", "t0", "duration", "fraction")
#: How :func:`fit` computes the Jacobian: forward differences or forward sensitivities.
GRADIENTS = ("fd", "sensitivity")
#: Bounds of each parameter (rates in 1/h, times in h, J in um/h).
DEFAULT_BOUNDS = {"K_A_l0sq": (0.0, 100.0), "K_P": (0.0, 100.0), "nu_A": (0.0, 50.0),
                  "nu_P": (0.0, 50.0), "m_A": (0.0, 1.0), "m_P": (0.0, 1.0), "J": (0.0, 1e3),
                  "amplitude": (0.0, 5.0), "t0": (-1e3, 1e3), "duration": (0.05, 1e3),
                  "fraction": (0.05, 0.95)}


@dataclass(frozen=True)
class FitProblem:
    """What to fit, to what, and how each evaluation is run.

    Parameters
    ----------
    tracked : TrackedTissue
        With measured areas and perimeters.
    base : ReplayParameters
        Starting and fixed values of the global parameters (and the activity).
    global_names : tuple of str
        Globals to fit (subset of :data:`GLOBAL_NAMES`).
    pulse_names : tuple of str
        Per-pulse parameters to fit (subset of :data:`PULSE_NAMES`), for every pulse on a
        scored cell (``pulse_cells`` restricts them).
    pulses : tuple of Pulse, optional
        Starting pulses (tracked cell ids, quantity set from ``base.activity``); default: the
        tracked tissue's perimeter table.
    pulse_cells : tuple of int, optional
        Cells whose pulses are fitted (default: every pulse's cell among ``cells``).
    cells : tuple of int, optional
        Scored cells (default: the inner cells).
    only_cell : int, optional
        Free only this cell's vertices (the paper's cell-by-cell fits).
    free : {"inner", "passive"}
    t_final : float
    options : SolverOptions
    bounds : dict, optional
        Overrides of :data:`DEFAULT_BOUNDS`.
    pulse_handling : {"paper", "authors-code"}
        Of :func:`~vertexpulse.tracking.replay.build_replay`: the paper's pulses (default) or the
        emulation of the authors' published code (``studies/killifish_fit/scheme.py``: is the
        paper's set an optimum of its own scheme?).

    Raises
    ------
    FitError
        Unknown parameter names, nothing to fit, an unknown ``free`` or ``pulse_handling``, no
        measured areas/perimeters, no pulse on the fitted cells.
    """

    tracked: TrackedTissue
    base: ReplayParameters = field(default_factory=ReplayParameters)
    global_names: tuple = ()
    pulse_names: tuple = ()
    pulses: tuple | None = None
    pulse_cells: tuple | None = None
    cells: tuple | None = None
    only_cell: int | None = None
    free: str = "inner"
    t_final: float = 11.0
    options: SolverOptions = REPLAY_OPTIONS
    bounds: dict = field(default_factory=dict)
    pulse_handling: str = "paper"

    def __post_init__(self):
        bad = [n for n in self.global_names if n not in GLOBAL_NAMES]
        bad += [n for n in self.pulse_names if n not in PULSE_NAMES]
        if bad:
            raise FitError(f"unknown fit parameter(s) {bad}; globals: {list(GLOBAL_NAMES)}, "
                             f"per pulse: {list(PULSE_NAMES)}")
        check_choice("free", self.free, FREE_MODES, FitError)
        check_choice("pulse_handling", self.pulse_handling, pulse_handlings(), FitError)
        if self.tracked.areas is None or self.tracked.perimeters is None:
            raise FitError("the tracked tissue has no measured areas/perimeters to fit")
        q = "P" if self.base.activity == "perimeter" else "A"
        pulses = self.pulses
        if pulses is None:
            pulses = pulses_from_table(self.tracked, self.base.activity)
        pulses = tuple(replace(p, quantity=q) for p in pulses)
        object.__setattr__(self, "pulses", pulses)
        cells = self.cells
        if cells is None:
            cells = tuple(int(c) for c in (self.tracked.inner_cells if self.only_cell is None
                                           else [self.only_cell]))
        object.__setattr__(self, "cells", tuple(int(c) for c in cells))
        pc = self.pulse_cells
        if pc is None:
            pc = tuple(sorted({p.cell for p in pulses if p.cell in self.cells}))
        object.__setattr__(self, "pulse_cells", tuple(int(c) for c in pc))
        if not (self.global_names or self.pulse_names):
            raise FitError("nothing to fit: name global and/or per-pulse parameters")
        if self.pulse_names and not self.fitted_pulses:
            raise FitError(f"no pulse on the fitted cells {list(self.pulse_cells)}")

    # ------------------------------------------------------------------ parameter vector
    @property
    def fitted_pulses(self) -> list[int]:
        """Indices into ``pulses`` of the pulses whose parameters are fitted."""
        return [i for i, p in enumerate(self.pulses) if p.cell in self.pulse_cells]

    @property
    def names(self) -> list[str]:
        """Labels of the parameter vector: globals, then ``"<name>[cell <c>]"`` per pulse."""
        out = list(self.global_names)
        for i in self.fitted_pulses:
            out += [f"{n}[cell {self.pulses[i].cell}]" for n in self.pulse_names]
        return out

    def x0(self) -> np.ndarray:
        x = [float(getattr(self.base, n)) for n in self.global_names]
        for i in self.fitted_pulses:
            x += [float(getattr(self.pulses[i], n)) for n in self.pulse_names]
        return np.array(x)

    def bounds_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        b = {**DEFAULT_BOUNDS, **self.bounds}
        lo, hi = [], []
        for n in self.names:
            key = n.split("[")[0]
            lo.append(b[key][0])
            hi.append(b[key][1])
        return np.array(lo, float), np.array(hi, float)

    def unpack(self, x) -> tuple[ReplayParameters, tuple]:
        """Global parameters and pulses of parameter vector ``x``."""
        x = np.asarray(x, dtype=float)
        ng = len(self.global_names)
        params = replace(self.base, **{n: float(v) for n, v in zip(self.global_names, x[:ng])})
        pulses = list(self.pulses)
        k = ng
        for i in self.fitted_pulses:
            vals = {n: float(x[k + j]) for j, n in enumerate(self.pulse_names)}
            pulses[i] = replace(pulses[i], **vals)
            k += len(self.pulse_names)
        return params, tuple(pulses)

    # ------------------------------------------------------------------ residuals
    @property
    def frames(self) -> list[int]:
        """1-based scored frames: those before ``t_final`` (the paper: 1..55 for 11 h)."""
        n = int(np.sum(self.tracked.times <= self.t_final + 1e-9))
        return list(range(1, n))

    def simulate(self, x):
        """The replay at parameter vector ``x``: (trajectory, dataset)."""
        params, pulses = self.unpack(x)
        rep = build_replay(self.tracked, params, t_final=self.t_final, only_cell=self.only_cell,
                           free=self.free, pulses=pulses, pulse_handling=self.pulse_handling)
        return replay(rep, self.options, frames=self.frames)

    def residuals(self, x) -> np.ndarray:
        """The residual vector (module docstring) at ``x``, shape (2 N_f N_c,)."""
        _, ds = self.simulate(x)
        return self.residuals_of(ds)

    def residuals_of(self, ds) -> np.ndarray:
        """Residuals of a replay dataset (its ``area`` and ``perimeter``)."""
        return self.residuals_from(ds["area"].values, ds["perimeter"].values)

    def scales(self) -> tuple[np.ndarray, np.ndarray, float, float]:
        """0-based scored frames, scored cells, and the divisors ``A_bar sqrt(N)``,
        ``P_bar sqrt(N)`` of the area and perimeter residuals."""
        tr = self.tracked
        f = np.asarray(self.frames) - 1
        c = np.asarray(self.cells)
        root_n = np.sqrt(len(f) * len(c))
        return (f, c, float(np.mean(tr.areas[0])) * root_n,
                float(np.mean(tr.perimeters[0])) * root_n)

    def residuals_from(self, areas, perimeters) -> np.ndarray:
        """Residuals of simulated areas and perimeters (frames, cells) of the tracked tissue; a
        run that stopped early holds its last frame."""
        tr = self.tracked
        f, c, sa, sp = self.scales()
        out = []
        for sim, exp, scale in ((areas, tr.areas, sa), (perimeters, tr.perimeters, sp)):
            sim = np.asarray(sim, dtype=float)
            if sim.shape[0] < f.max() + 1:          # stopped early: hold the last frame
                sim = np.concatenate([sim, np.repeat(sim[-1:], f.max() + 1 - sim.shape[0], 0)])
            d = (sim[np.ix_(f, c)] - exp[np.ix_(f, c)]) / scale
            out.append(np.nan_to_num(d.ravel(), nan=0.0))
        return np.concatenate(out)


def evaluate_residuals(problem: FitProblem, x) -> np.ndarray:
    """``problem.residuals(x)`` as a module-level (picklable) function, the task a dask worker
    runs for one replay of a fit."""
    return problem.residuals(x)


def problem_fingerprint(problem: "FitProblem", gradient: str = "") -> str:
    """A SHA-256 of everything an evaluation of ``problem`` depends on: the tracked tissue's
    times, positions, measurements and pulse tables, and the problem's base parameters, names,
    cells, freedom, end time, solver options, bounds and pulse handling (``gradient`` too).
    The on-disk caches of :func:`fit` and :func:`fit_cells` carry it, so that an ``--out``
    folder reused for other data or options starts over instead of returning their numbers."""
    h = hashlib.sha256()
    tr = problem.tracked
    for a in (tr.times, tr.positions, tr.areas, tr.perimeters):
        if a is None:
            h.update(b"none")
        else:
            a = np.ascontiguousarray(a)
            h.update(repr((a.shape, a.dtype.str)).encode())
            h.update(a.tobytes())
    for name in sorted(tr.pulses or {}):
        table = np.ascontiguousarray(tr.pulses[name])
        h.update(name.encode())
        h.update(table.tobytes())
    h.update(repr((problem.base, problem.global_names, problem.pulse_names, problem.pulses,
                   problem.pulse_cells, problem.cells, problem.only_cell, problem.free,
                   float(problem.t_final), problem.options, sorted(problem.bounds.items()),
                   problem.pulse_handling, gradient)).encode())
    return h.hexdigest()


class _Cache:
    """Residual vectors by parameter vector, kept on disk (atomic rewrite after each batch),
    for one problem (its :func:`problem_fingerprint`): a cache of another problem is not
    used (one warning) and is replaced at the first save."""

    FINGERPRINT = "__problem__"

    def __init__(self, path, fingerprint: str = ""):
        self.path = None if path is None else Path(path)
        self.fingerprint = fingerprint
        self.store: dict[str, np.ndarray] = {}
        if self.path is not None and self.path.exists():
            with np.load(self.path) as z:
                store = {k: z[k] for k in z.files}
            made_for = str(store.pop(self.FINGERPRINT, np.array(""))[()])
            if made_for == fingerprint:
                self.store = store
            else:
                warnings.warn(f"{self.path}: the cached evaluations were made for other data "
                              "or settings; the fit starts over (and replaces them)",
                              SceneWarning, stacklevel=3)

    @staticmethod
    def key(x) -> str:
        return hashlib.sha1(np.asarray(x, dtype=np.float64).tobytes()).hexdigest()

    def get(self, x):
        return self.store.get(self.key(x))

    def put(self, x, r):
        self.store[self.key(x)] = np.asarray(r, dtype=float)

    def save(self):
        if self.path is None:
            return
        with atomic_path(self.path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **self.store, **{self.FINGERPRINT: np.array(self.fingerprint)})


@dataclass
class FitResult:
    """A finished fit.

    Attributes
    ----------
    names : list of str
    x, x0 : ndarray
        Fitted and starting parameter vectors.
    cost : float
        ``E1 + E2`` at ``x`` (``= |r|^2``).
    cost0 : float
        At ``x0``.
    residuals : ndarray of shape (n,)
    jac : ndarray of shape (n, k)
        Finite-difference Jacobian at ``x``.
    n_evaluations : int
        Replays run (cached ones not counted).
    success : bool
    message : str
    problem : FitProblem
    """

    names: list
    x: np.ndarray
    x0: np.ndarray
    cost: float
    cost0: float
    residuals: np.ndarray
    jac: np.ndarray
    n_evaluations: int
    success: bool
    message: str
    problem: FitProblem

    @property
    def n(self) -> int:
        return len(self.residuals)

    @property
    def k(self) -> int:
        return len(self.x)

    def covariance(self) -> np.ndarray:
        """``s^2 (J^T J)^{-1}`` with ``s^2 = |r|^2 / (n - k)``, shape (k, k); NaN when
        ``J^T J`` is singular (a parameter the data do not determine). It assumes independent
        residuals of one variance: tracked areas are correlated in time, so the intervals it
        gives are optimistic (``studies/killifish_fit``)."""
        J = self.jac
        s2 = self.cost / max(1, self.n - self.k)
        jtj = J.T @ J
        try:
            cov = np.linalg.inv(jtj) * s2
        except np.linalg.LinAlgError:
            cov = np.full_like(jtj, np.nan)
        return cov

    def confidence_intervals(self, level: float = 0.95) -> np.ndarray:
        """Jacobian-based intervals, shape (k, 2)."""
        z = ndtri(0.5 + level / 2)              # the normal quantile (scipy.stats.norm.ppf)
        se = np.sqrt(np.clip(np.diag(self.covariance()), 0, None))
        return np.stack([self.x - z * se, self.x + z * se], axis=1)

    def information_criteria(self) -> tuple[float, float]:
        """``(AIC, BIC)`` of the fit (module docstring)."""
        n, k = self.n, self.k
        ll = n * np.log(max(self.cost, 1e-300) / n)
        return float(ll + 2 * k), float(ll + k * np.log(n))

    def table(self) -> list[dict]:
        ci = self.confidence_intervals()
        return [{"name": n, "start": float(a), "fit": float(b), "ci_low": float(c[0]),
                 "ci_high": float(c[1])} for n, a, b, c in zip(self.names, self.x0, self.x, ci)]

    def to_dict(self) -> dict:
        aic, bic = self.information_criteria()
        return {"names": list(self.names), "x": self.x.tolist(), "x0": self.x0.tolist(),
                "cost": self.cost, "cost0": self.cost0, "n": self.n, "k": self.k, "aic": aic,
                "bic": bic, "n_evaluations": self.n_evaluations, "success": self.success,
                "message": self.message, "table": self.table(),
                "activity": self.problem.base.activity,
                "cells": list(self.problem.cells), "only_cell": self.problem.only_cell,
                "free": self.problem.free, "t_final": self.problem.t_final,
                "base": asdict(self.problem.base)}


def fit(problem: FitProblem, x0=None, *, client=None, cache=None, diff_step: float = 1e-3,
        max_nfev: int = 50, ftol: float = 1e-6, xtol: float = 1e-6,
        progress: bool = False, gradient: str = "fd") -> FitResult:
    """Fit ``problem`` by bounded least squares (module docstring).

    Parameters
    ----------
    problem : FitProblem
    x0 : array_like, optional
        Start (default ``problem.x0()``, clipped into the bounds).
    client : distributed.Client, optional
        Runs the Jacobian's columns in parallel.
    cache : path, optional
        ``.npz`` of evaluations; reused on a rerun (resume). Locked while the fit runs
        (:func:`vertexpulse.io.locks.output_lock`: a second fit on the same cache fails at
        once), and the temporary files of a killed fit removed then.
    diff_step : float
        Relative forward-difference step ``h_j = diff_step * max(|x_j|, 1e-2)``.
    max_nfev, ftol, xtol
        Of ``scipy.optimize.least_squares``.
    progress : bool
        tqdm bar over replays.
    gradient : {"fd", "sensitivity"}
        Jacobian by forward differences (``k`` extra replays, in parallel on ``client``) or by
        forward sensitivities through the exact Jacobian (one augmented integration,
        :mod:`vertexpulse.tracking.sensitivity`; globals and pulse amplitudes only).
        ``benchmarks/bench_gradients.py`` measures which is faster.

    Raises
    ------
    FitError
        An unknown ``gradient`` (or ``"sensitivity"`` with the authors' pulse handling),
        ``max_nfev < 1``, ``diff_step``, ``ftol`` or ``xtol`` not
        positive (before any replay).
    OutputError, OutputLockedError
        ``cache`` names a directory or a device, or another fit holds its lock.
    """
    check_choice("gradient", gradient, GRADIENTS, FitError)
    if gradient == "sensitivity" and \
            not pulse_handling_named(problem.pulse_handling).exact_sensitivities:
        raise FitError("gradient='sensitivity' needs pulse_handling='paper' (the emulation of "
                       "the authors' code holds pulse samples the sensitivities do not "
                       "follow); use gradient='fd'")
    check_integer("max_nfev", max_nfev, "positive", FitError)
    for name, value in (("diff_step", diff_step), ("ftol", ftol), ("xtol", xtol)):
        check_number(name, value, "positive", FitError)
    with ExitStack() as stack:
        if cache is not None:
            stack.enter_context(output_lock(check_output(cache, where="cache"), where="cache"))
        return _fit(problem, x0, client, cache, diff_step, max_nfev, ftol, xtol, progress,
                    gradient)


def _fit(problem, x0, client, cache, diff_step, max_nfev, ftol, xtol, progress, gradient):
    lo, hi = problem.bounds_arrays()
    x0 = problem.x0() if x0 is None else np.asarray(x0, dtype=float)
    x0 = np.clip(x0, lo, hi)
    store = _Cache(cache, problem_fingerprint(problem, gradient))
    count = {"runs": 0}
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(desc="replays", unit="run")

    # the problem (with its tracked tissue) goes to the workers once, not with every task
    shipped = client.scatter(problem, broadcast=True) if client is not None else None

    def batch(xs):
        todo = [x for x in xs if store.get(x) is None]
        if todo:
            if client is not None and len(todo) > 1:
                futs = client.map(evaluate_residuals, [shipped] * len(todo), todo, pure=False)
                res = client.gather(futs)
            else:
                res = [problem.residuals(x) for x in todo]
            for x, r in zip(todo, res):
                store.put(x, r)
            count["runs"] += len(todo)
            if bar is not None:
                bar.update(len(todo))
            store.save()
        return [store.get(x) for x in xs]

    def fun(x):
        return batch([np.array(x, dtype=float)])[0]

    def jac(x):
        x = np.array(x, dtype=float)
        if gradient == "sensitivity":
            _, J, _ = sensitivity_jacobian(problem, x)
            count["runs"] += 1
            return J
        f0 = fun(x)
        h = diff_step * np.maximum(np.abs(x), 1e-2)
        xs = []
        for j in range(len(x)):
            xj = x.copy()
            step = h[j] if x[j] + h[j] <= hi[j] else -h[j]      # stay inside the bounds
            xj[j] = x[j] + step
            xs.append(xj)
        cols = batch(xs)
        J = np.empty((len(f0), len(x)))
        for j, (xj, fj) in enumerate(zip(xs, cols)):
            J[:, j] = (fj - f0) / (xj[j] - x[j])
        return J

    # imported here: scipy.optimize costs ~0.3 s at the start-up of every replay command
    from scipy.optimize import least_squares

    try:
        r0 = fun(x0)
        res = least_squares(fun, x0, jac=jac, bounds=(lo, hi), x_scale="jac", method="trf",
                            max_nfev=max_nfev, ftol=ftol, xtol=xtol)
        J = jac(res.x)
    finally:
        if bar is not None:
            bar.close()
    return FitResult(problem.names, np.asarray(res.x), x0, float(2 * res.cost),
                     float(np.dot(r0, r0)), np.asarray(res.fun), J, count["runs"],
                     bool(res.success), str(res.message), problem)


def profile(result: FitResult, index: int, values, *, max_nfev: int = 20,
            return_x: bool = False):
    """Profile of ``E1 + E2`` along parameter ``index``: at each value the other parameters are
    refitted from the optimum (a fit of one parameter gives the plain cost curve).

    Parameters
    ----------
    result : FitResult
        Its ``problem`` and ``x`` (the optimum the refits start from) are used.
    index : int
    values : array_like of shape (m,)
    max_nfev : int
        Of each refit's ``scipy.optimize.least_squares``.
    return_x : bool
        Also return the refitted parameter vectors.

    Returns
    -------
    costs : ndarray of shape (m,)
    xs : ndarray of shape (m, k)
        Only with ``return_x``: the parameter vector at each profile point.
    """
    prob = result.problem
    lo, hi = prob.bounds_arrays()
    keep = [i for i in range(result.k) if i != index]
    out, xs = [], []
    for v in values:
        x = np.array(result.x, dtype=float)
        x[index] = float(v)
        if not keep:
            r = prob.residuals(x)
            out.append(float(r @ r))
            xs.append(x)
            continue
        sub = _SubProblem(prob, x, keep)
        from scipy.optimize import least_squares

        res = least_squares(sub.fun, x[keep], bounds=(lo[keep], hi[keep]), max_nfev=max_nfev,
                            diff_step=1e-3, x_scale="jac")
        out.append(float(2 * res.cost))
        x[keep] = res.x
        xs.append(x)
    return (np.array(out), np.array(xs)) if return_x else np.array(out)


class _SubProblem:
    def __init__(self, prob, x, keep):
        self.prob, self.x, self.keep = prob, np.array(x, float), keep

    def fun(self, z):
        x = self.x.copy()
        x[self.keep] = z
        return self.prob.residuals(x)


# ---------------------------------------------------------------------- medial vs perimeter
def _fit_cell(tracked, base, cell, activity, pulse_names, t_final, options, out_dir):
    """One cell-by-cell fit (picklable task), written to ``out_dir`` as JSON (resume: an
    existing file is read back instead)."""
    path = None if out_dir is None else Path(out_dir) / f"cell{cell:03d}_{activity}.json"
    prob = FitProblem(tracked, replace(base, activity=activity), pulse_names=tuple(pulse_names),
                      only_cell=int(cell), cells=(int(cell),), t_final=t_final, options=options)
    made_for = problem_fingerprint(prob)
    if path is not None and path.exists():
        d = json.loads(path.read_text())
        if d.get("problem") == made_for:
            return d
        # a result of other data or settings (or of a version before the fingerprint): refit
    
    try:
        res = fit(prob)
        d = res.to_dict()
        d["status"] = "success"
    except Exception as exc:  # noqa: BLE001 - a failed cell is recorded, the others go on
        d = {"status": "failed", "message": f"{type(exc).__name__}: {exc}", "cost": np.nan,
             "aic": np.nan, "bic": np.nan, "names": [], "x": []}
    d["cell"] = int(cell)
    d["activity"] = activity
    d["problem"] = made_for
    if path is not None:
        with atomic_path(path) as tmp:
            Path(tmp).write_text(json.dumps(d, indent=1, default=float))
    return d


def fit_cells(tracked: TrackedTissue, base: ReplayParameters, *, cells=None,
              activities=("perimeter", "medial"), pulse_names=("amplitude",),
              t_final: float = 11.0, options: SolverOptions = REPLAY_OPTIONS, client=None,
              out_dir=None, progress: bool = False) -> list[dict]:
    """Fit every pulsing cell alone (``only_cell``: its vertices free, all else following the
    data; the paper's cell-by-cell fits), once per activity, globals fixed at ``base``.

    Each (cell, activity) fit is one task (on ``client`` when given), written to
    ``out_dir/cellCCC_<activity>.json`` and read back instead of refitted on a rerun (resume).

    Returns
    -------
    list of dict
        One per cell: ``cell``, one entry per activity (the fit's dict: ``cost`` = that cell's
        E1 + E2, ``aic``, ``bic``, ``names``, ``x``, ``table``), and with both activities
        ``best`` (lower AIC; equal parameter counts, so also the lower cost; ``"none"`` when
        both fits failed).
    """
    if out_dir is not None:
        os.makedirs(out_dir, exist_ok=True)
    if cells is None:
        cells = sorted({int(r["cell"]) for r in tracked.pulses.get("perimeter", []) if r["on"]})
    jobs = [(c, a) for c in cells for a in activities]
    args = [(tracked, base, c, a, tuple(pulse_names), t_final, options, out_dir) for c, a in jobs]
    if client is not None:
        futs = [client.submit(_fit_cell, *a, pure=False) for a in args]
        if progress:
            from tqdm.auto import tqdm

            from distributed import as_completed
            for _ in tqdm(as_completed(futs), total=len(futs), desc="cell fits"):
                pass
        results = client.gather(futs)
    else:
        it = args
        if progress:
            from tqdm.auto import tqdm
            it = tqdm(args, desc="cell fits")
        results = [_fit_cell(*a) for a in it]
    by = {(r["cell"], r["activity"]): r for r in results}
    out = []
    for c in cells:
        row = {"cell": int(c), **{a: by[(c, a)] for a in activities}}
        if "perimeter" in activities and "medial" in activities:
            aic = {a: np.nan_to_num(float(row[a]["aic"]), nan=np.inf) for a in
                   ("perimeter", "medial")}
            # a failed fit (NaN AIC) never wins; both failed: no verdict
            row["best"] = (min(aic, key=aic.get) if np.isfinite(min(aic.values()))
                           else "none")
        out.append(row)
    return out


def compare_activities(tracked: TrackedTissue, base: ReplayParameters, **kw) -> list[dict]:
    """:func:`fit_cells` with both activities: the medial-against-perimeter test, cell by cell
    (``best`` per cell; sum the ``aic`` over cells for the global verdict)."""
    return fit_cells(tracked, base, activities=("perimeter", "medial"), **kw)


def param_units(name: str, length_units: str = "um", time_units: str = "h") -> str:
    """The units of a fitted parameter (``"nu_A"``, ``"l0"``, ``"amplitude[3]"``, ...) in a
    tracked tissue's units: rates (``K_A_l0sq``, ``K_P``, ``nu_*``, ``m_*``, ``amplitude``)
    per ``time_units``, ``J`` in ``length_units`` per ``time_units``, ``l0`` in
    ``length_units``, pulse times in ``time_units``, ``fraction`` ``"1"``."""
    base = name.split("[")[0]
    if base == "l0":
        return length_units
    if base == "J":
        return f"{length_units}/{time_units}"
    if base in ("t0", "duration"):
        return time_units
    if base == "fraction":
        return "1"
    return f"1/{time_units}"


def fit_dataset(global_fit: FitResult | None = None, cell_fits: list | None = None):
    """The results of a fit as one labelled ``xarray.Dataset`` (written by ``vertexpulse fit``).

    Variables: ``start``, ``fit``, ``ci_low``, ``ci_high`` (param) for the global fit, with
    attributes ``cost`` (E1 + E2 at the fit), ``cost_start``, ``aic``, ``bic``, ``n_residuals``;
    per cell and activity (cell, activity): ``cell_cost``, ``cell_aic``, ``cell_bic``,
    ``cell_amplitude`` (fitted C1; the other pulse parameters as ``cell_<name>`` when fitted)
    and ``best`` (cell) when both activities were fitted.

    Units: the parameters along ``param`` have different units, so ``start``, ``fit`` and the
    interval carry none themselves; the string coordinate ``param_units`` (param) gives each
    one's (:func:`param_units`, in the tracked tissue's units) and their ``units_metadata``
    attribute says so. ``cell_<name>`` carry their own ``units``; the costs, AIC and BIC are
    ``"1"``.
    """
    ds = xr.Dataset(attrs={"title": "vertexpulse fit", "Conventions": "CF-1.8"})
    lu, tu = "um", "h"
    if global_fit is not None:
        g = global_fit
        tracked = getattr(g.problem, "tracked", None)
        lu = getattr(tracked, "length_units", lu)
        tu = getattr(tracked, "time_units", tu)
        ci = g.confidence_intervals()
        ds = ds.assign_coords(param=("param", list(g.names), {"long_name": "fitted parameter"}),
                              param_units=("param", [param_units(n, lu, tu) for n in g.names],
                                           {"long_name": "units of the parameter"}))
        per = {"units_metadata": "per parameter: the coordinate param_units"}
        ds["start"] = ("param", g.x0, {"long_name": "starting value", **per})
        ds["fit"] = ("param", g.x, {"long_name": "fitted value", **per})
        ds["ci_low"] = ("param", ci[:, 0], {"long_name": "95 % interval, low (Jacobian)",
                                            **per})
        ds["ci_high"] = ("param", ci[:, 1], {"long_name": "95 % interval, high (Jacobian)",
                                             **per})
        aic, bic = g.information_criteria()
        ds.attrs.update({"cost": g.cost, "cost_start": g.cost0, "aic": aic, "bic": bic,
                         "n_residuals": g.n, "n_evaluations": g.n_evaluations,
                         "activity": g.problem.base.activity, "free": g.problem.free,
                         "optimizer_message": g.message})
    if cell_fits:
        acts = [a for a in ("perimeter", "medial") if a in cell_fits[0]]
        cells = [r["cell"] for r in cell_fits]
        ds = ds.assign_coords(cell=("cell", np.array(cells, dtype=np.int32),
                                    {"long_name": "tracked cell id"}),
                              activity=("activity", acts, {"long_name": "pulse activity"}))
        for key, name in (("cost", "E1 + E2 of the cell"), ("aic", "AIC"), ("bic", "BIC")):
            ds[f"cell_{key}"] = (("cell", "activity"), np.array(
                [[float(r[a].get(key, np.nan)) for a in acts] for r in cell_fits]),
                {"long_name": name, "units": "1"})
        pnames = sorted({n.split("[")[0] for r in cell_fits for a in acts
                         for n in r[a].get("names", [])})
        for pn in pnames:
            vals = np.full((len(cells), len(acts)), np.nan)
            for i, r in enumerate(cell_fits):
                for j, a in enumerate(acts):
                    for n, v in zip(r[a].get("names", []), r[a].get("x", [])):
                        if n.split("[")[0] == pn:
                            vals[i, j] = v
            ds[f"cell_{pn}"] = (("cell", "activity"), vals, {"long_name": f"fitted {pn}",
                                                              "units": param_units(pn, lu, tu)})
        if "best" in cell_fits[0]:
            ds["best"] = ("cell", [r["best"] for r in cell_fits],
                          {"long_name": "activity with the lower AIC"})
    return ds
