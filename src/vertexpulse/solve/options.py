"""Solver options: the one definition of every method, linear solver, preconditioner and tolerance.

:data:`OPTIONS` lists every option once, with its type, default, allowed values or range and
meaning. Everything else is derived from it: the fields' defaults, validation and documentation of
:class:`SolverOptions`, the ``[solver]`` table of a scene (:data:`vertexpulse.app.SCHEMA`, the
options with ``in_scene``), the ``vertexpulse`` command line's choices and defaults, and the
choice tuples below.
"""

from __future__ import annotations

import inspect
import itertools
import math
import re
from dataclasses import dataclass

from vertexpulse.errors import ParameterError, check_choice, check_integer, check_number

__all__ = ["check_fixed_steps", "SolverOptions", "SolverOption", "OPTIONS", "OPTION", "METHODS", "CONSTRAINED_METHODS",
           "CONSTRAINTS", "LINEAR_SOLVERS", "PRECONDITIONERS", "JTIMES", "T1Options", "T1_OPTIONS",
           "T1_OPTION"]


@dataclass(frozen=True)
class SolverOption:
    """The definition of one solver option.

    Attributes
    ----------
    name : str
        Field of :class:`SolverOptions` and key of a scene's ``[solver]`` table.
    kind : {str, float, int, bool}
        Its type (an integer is accepted for a float).
    default
    doc : str
        Its meaning (the numpydoc description of the field).
    choices : tuple of str
        The allowed values of a string option.
    bound : str
        Range of a number: "positive" (> 0), "nonnegative" (>= 0) or "" (any finite value).
    in_scene : bool
        Whether a scene's ``[solver]`` table has the key.
    scene_choices : tuple of str, optional
        The values a scene may give, when fewer than ``choices`` (a scene's tissue is planar).
    """

    name: str
    kind: type
    default: object
    doc: str
    choices: tuple = ()
    bound: str = ""
    in_scene: bool = True
    scene_choices: tuple | None = None

    def check(self, value, where: str | None = None, error: type[Exception] = ParameterError):
        """Raise ``error`` naming ``where`` (default ``solver.<name>``) unless ``value`` is
        allowed."""
        where = where or f"solver.{self.name}"
        if self.choices:
            check_choice(where, value, self.choices, error)
        elif self.kind is bool:
            if not isinstance(value, bool):
                raise error(f"{where} must be true or false, got {value!r}")
        elif self.kind is int:
            check_integer(where, value, self.bound, error)
        else:
            check_number(where, value, self.bound, error)

    @property
    def numpydoc(self) -> str:
        """The numpydoc entry of the option (``name : type`` and its indented description)."""
        kind = "{" + ", ".join(f'"{c}"' for c in self.choices) + "}" if self.choices \
            else self.kind.__name__
        return f"{self.name} : {kind}, default {self.default!r}\n    {self.doc}"


#: The methods that need a constrained model (a tissue on a sphere): not in a scene.
CONSTRAINED_METHODS = ("ida",)

#: Every solver option, in the order of a scene's ``[solver]`` table.
OPTIONS: tuple[SolverOption, ...] = (
    SolverOption(
        "method", str, "cvode-adams",
        "Integrator: explicit Euler, CVODE BDF or Adams, SciPy's explicit 8th-order Runge-Kutta "
        "DOP853 (independent of SUNDIALS, to cross-check references), or IDA on the "
        "differential-algebraic form of a constrained model (the sphere only).",
        choices=("euler", "cvode-bdf", "cvode-adams", "scipy-dop853", "ida"),
        scene_choices=("euler", "cvode-bdf", "cvode-adams", "scipy-dop853")),
    SolverOption(
        "linear_solver", str, "gmres",
        "CVODE's and IDA's linear solver: SuperLU_MT with the analytic Jacobian (sparse), "
        "GMRES, or LAPACK dense.", choices=("sparse", "gmres", "dense")),
    SolverOption(
        "preconditioner", str, "none",
        "CVODE with GMRES: incomplete or complete LU of ``I - gamma J`` (refactored when "
        "CVODE asks), the inverses of each free vertex's ``dim x dim`` diagonal block of "
        "``I - gamma J`` (and of the scalar diagonal of the ``A0``/``P0`` rows) "
        "(\"block-jacobi\", planar only), or none. ``J`` is assembled only when CVODE asks "
        "for a Jacobian update.", choices=("ilu", "lu", "none", "block-jacobi")),
    SolverOption(
        "jtimes", str, "dq",
        "CVODE with GMRES: Jacobian-vector products exact and matrix-free from the state's "
        "geometry (:meth:`VertexModel.jtimes`), SUNDIALS' difference quotients (one RHS "
        "each), or \"lagged\": one sparse product with a Jacobian assembled only at the "
        "first product setup of a segment, every 10th after it and at a preconditioner's "
        "Jacobian update (shared), as a modified Newton method (planar only; see "
        ":class:`~vertexpulse.solve.solvers.CVODESolver`).",
        choices=("exact", "dq", "lagged")),
    SolverOption("rtol", float, 1e-6, "Relative tolerance (CVODE, IDA, DOP853); below 1 (a "
                 "relative error of 100 % or more asks for nothing) and at least 1e-15 (finer "
                 "than double precision resolves).", bound="tolerance"),
    SolverOption(
        "atol", float, 1e-6, "Absolute tolerance on positions (``A0``/``P0`` get ``atol`` "
        "scaled by their size); below 1 (an error of a cell's size or more asks for nothing: "
        "cells are of unit size in the model's units) and at least 1e-15.", bound="tolerance"),
    SolverOption("dt", float, 0.01, "Euler step.", bound="positive"),
    SolverOption("max_steps", int, 1_000_000,
                 "Total internal steps allowed before the run stops with \"too much work\".",
                 bound="positive"),
    SolverOption("krylov_dim", int, 20, "GMRES basis size.", bound="positive", in_scene=False),
    SolverOption(
        "euler_guard", bool, True,
        "Euler only: warn before running when ``dt > 2 / lambda_max`` and stop when the energy "
        "rises in a segment where the dynamics is a pure gradient flow (see "
        ":class:`EulerSolver`).", in_scene=False),
    SolverOption(
        "constraint", str, "auto",
        "Constrained models only (the sphere): \"project\" moves the state back onto the "
        "manifold at segment restarts and outputs (Euler: after every step, always); "
        "\"stabilise\" adds the Baumgarte term of rate ``stabilisation`` and never projects "
        "(CVODE, DOP853, IDA); \"auto\": stabilise with IDA, project otherwise.",
        choices=("auto", "project", "stabilise"), in_scene=False),
    SolverOption("stabilisation", float, 100.0,
                 "Baumgarte rate ``gamma`` (1/time) of a constrained model.",
                 bound="nonnegative", in_scene=False),
    SolverOption(
        "euler_order", str, "simultaneous",
        "Euler only: \"simultaneous\" takes the positions' and the references' (``A0``, "
        "``P0``) rates from the same old state (plain explicit Euler); \"references-first\" "
        "advances the references first and moves the positions with the new ones, as the "
        "authors' published killifish code does (the replay's authors'-code emulation; see "
        ":class:`~vertexpulse.solve.solvers.EulerSolver`).",
        choices=("simultaneous", "references-first"), in_scene=False),
)
#: The definitions by name.
OPTION: dict[str, SolverOption] = {o.name: o for o in OPTIONS}

METHODS = OPTION["method"].choices
LINEAR_SOLVERS = OPTION["linear_solver"].choices
PRECONDITIONERS = OPTION["preconditioner"].choices
JTIMES = OPTION["jtimes"].choices
CONSTRAINTS = OPTION["constraint"].choices


def _default(name: str):
    return OPTION[name].default


@dataclass(frozen=True, kw_only=True)
class SolverOptions:
    """Solver settings (the ``[solver]`` table of a scene).

    The defaults (CVODE Adams, unpreconditioned GMRES with difference-quotient Jacobian
    products, rtol = atol = 1e-6) are the cheapest CVODE setting that is at least as accurate
    as the paper's Euler dt = 0.01 on the 494-cell protocol (``studies/work_precision``,
    ``benchmarks``); for stiff tissues (p >> 1) BDF takes about half the steps
    (``studies/stability``). Every field is checked against :data:`OPTIONS`
    (:class:`~vertexpulse.errors.ParameterError` naming the option and what it allows).

    Parameters
    ----------
    """

    method: str = _default("method")
    linear_solver: str = _default("linear_solver")
    preconditioner: str = _default("preconditioner")
    jtimes: str = _default("jtimes")
    rtol: float = _default("rtol")
    atol: float = _default("atol")
    dt: float = _default("dt")
    max_steps: int = _default("max_steps")
    krylov_dim: int = _default("krylov_dim")
    euler_guard: bool = _default("euler_guard")
    constraint: str = _default("constraint")
    stabilisation: float = _default("stabilisation")
    euler_order: str = _default("euler_order")

    def __post_init__(self):
        for opt in OPTIONS:
            opt.check(getattr(self, opt.name))

    @property
    def drift_control(self) -> str:
        """How a constrained model is held on its manifold: "project-every-step" (Euler),
        "project" or "stabilise" (see ``constraint``)."""
        if self.method == "euler":
            return "project-every-step"
        if self.constraint == "auto":
            return "stabilise" if self.method == "ida" else "project"
        return self.constraint

    @property
    def label_fields(self) -> tuple[str, ...]:
        """The options :attr:`label` names: the method, and those it uses of the linear
        solver (CVODE, IDA), the preconditioner and the Jacobian-vector products (CVODE with
        GMRES) and the step, with ``euler_order`` when not the default (Euler)."""
        if self.method == "euler":
            if self.euler_order != _default("euler_order"):
                return ("method", "dt", "euler_order")
            return ("method", "dt")
        if self.method == "scipy-dop853":
            return ("method",)
        if self.linear_solver == "gmres" and self.method != "ida":
            return ("method", "linear_solver", "preconditioner", "jtimes")
        return ("method", "linear_solver")

    @property
    def label(self) -> str:
        """A short name of the numerical method: ``"euler(dt=0.01)"`` (with the references
        advanced first: ``"euler(dt=0.01,references-first)"``), ``"scipy-dop853"``,
        ``"cvode-bdf/sparse"``, ``"ida/dense"``, ``"ida/gmres"`` (IDA's GMRES is
        unpreconditioned with difference quotients), ``"cvode-adams/gmres+ilu"`` (exact
        Jacobian-vector products), ``"cvode-adams/gmres+none/dq"`` (difference quotients) or
        ``"cvode-adams/gmres+block-jacobi/lagged"`` (lagged sparse products).
        :meth:`from_label` is its inverse."""
        if self.method == "euler":
            dt = f"{self.dt:g}"
            order = "" if "euler_order" not in self.label_fields else f",{self.euler_order}"
            return f"euler(dt={dt if float(dt) == self.dt else repr(self.dt)}{order})"
        if self.method == "scipy-dop853":
            return self.method
        if "preconditioner" not in self.label_fields:
            return f"{self.method}/{self.linear_solver}"
        products = {"dq": "/dq", "lagged": "/lagged"}.get(self.jtimes, "")
        return f"{self.method}/gmres+{self.preconditioner}{products}"

    @classmethod
    def from_label(cls, label: str, rtol: float | None = None, atol: float | None = None,
                   **options) -> "SolverOptions":
        """The options of a :attr:`label`, at tolerance ``rtol``.

        A label names the method and the options the method uses (:attr:`label_fields`); for
        CVODE with GMRES a label without ``/dq`` means exact Jacobian-vector products. Every
        option a label does not name takes its default in :data:`OPTIONS` unless given in
        ``options``; ``rtol`` defaults to its default and ``atol`` to ``rtol`` (lengths are of
        order one). So ``from_label(o.label, o.rtol, o.atol) == o`` for options ``o`` whose
        fields other than :attr:`label_fields` and the tolerances are the defaults.

        Raises
        ------
        ParameterError
            An unknown label (the message lists the known ones) or a bad option.
        """
        rtol = _default("rtol") if rtol is None else rtol
        kw = {"rtol": rtol, "atol": rtol if atol is None else atol, **options}
        m = re.fullmatch(r"euler\(dt=([^(),]+)(?:,([^(),]+))?\)", label)
        if m:
            try:
                dt = float(m[1])
            except ValueError:
                raise ParameterError(f"solver label {label!r}: dt = {m[1]!r} is not a "
                                     "number") from None
            if m[2] is not None:
                OPTION["euler_order"].check(m[2], f"solver label {label!r}: euler_order")
                kw["euler_order"] = m[2]
            return cls(method="euler", dt=dt, **kw)
        named = _LABELS.get(label)
        if named is None:
            raise ParameterError(f"unknown solver label {label!r}; known: 'euler(dt=<step>)', "
                                 f"{', '.join(map(repr, _LABELS))}")
        return cls(**named, **kw)


def _labels() -> dict[str, dict]:
    """Every label but Euler's, with the options it names."""
    out = {}
    for m, ls, pc, jt in itertools.product(METHODS, LINEAR_SOLVERS, PRECONDITIONERS, JTIMES):
        if m == "euler":
            continue
        o = SolverOptions(method=m, linear_solver=ls, preconditioner=pc, jtimes=jt)
        out.setdefault(o.label, {k: getattr(o, k) for k in o.label_fields})
    return out


_LABELS = _labels()

SolverOptions.__doc__ = (inspect.cleandoc(SolverOptions.__doc__) + "\n"
                         + "\n".join(o.numpydoc for o in OPTIONS) + "\n")


#: Every T1 option, in the order of a scene's ``[t1]`` table (lengths relative to the mean
#: initial edge length of the model, :meth:`~vertexpulse.model.VertexModel.mean_edge_length`).
T1_OPTIONS: tuple[SolverOption, ...] = (
    SolverOption(
        "enabled", bool, True,
        "Swap an edge (T1 transition) when it shrinks below ``threshold``; without T1s an edge "
        "that shrinks below ``1e-6`` times the mean initial edge stops the run. On by default: "
        "the events cost nothing until an edge gets short."),
    SolverOption(
        "threshold", float, 0.01,
        "``l_T1``, relative to the mean initial edge length: the event ``l_e - l_T1`` of every "
        "swappable edge is located while it decreases (CVODE, IDA, DOP853) or detected at the "
        "end of a step (Euler).", bound="positive"),
    SolverOption(
        "new_length", float, 0.015,
        "``l_new > l_T1``, relative to the mean initial edge length: the length of the new edge "
        "(hysteresis: it does not re-trigger at once). Default 1.5 ``l_T1`` (Chaste's ratio).",
        bound="positive"),
    SolverOption(
        "max_flip_flops", int, 5,
        "The run stops when one set of four cells flip-flops (a new edge that shrinks below "
        "``l_T1`` again before it has grown past ``l_new``) more than this many times: the "
        "chattering a too short ``new_length`` gives; fluid tissues (shape index above the "
        "rigidity transition, ~3.81) rearrange the same cells back and forth for real and "
        "need a larger limit.",
        bound="nonnegative"),
)
#: The T1 definitions by name.
T1_OPTION: dict[str, SolverOption] = {o.name: o for o in T1_OPTIONS}


@dataclass(frozen=True, kw_only=True)
class T1Options:
    """T1 transitions (the ``[t1]`` table of a scene), an argument of
    :func:`~vertexpulse.solve.integrate`; checked against :data:`T1_OPTIONS`
    (:class:`~vertexpulse.errors.ParameterError` naming ``t1.<option>``), and ``new_length``
    must exceed ``threshold``.

    Parameters
    ----------
    """

    enabled: bool = T1_OPTION["enabled"].default
    threshold: float = T1_OPTION["threshold"].default
    new_length: float = T1_OPTION["new_length"].default
    max_flip_flops: int = T1_OPTION["max_flip_flops"].default

    def __post_init__(self):
        for opt in T1_OPTIONS:
            opt.check(getattr(self, opt.name), f"t1.{opt.name}")
        if not self.new_length > self.threshold:
            raise ParameterError(f"t1.new_length ({self.new_length:g}) must exceed t1.threshold "
                                 f"({self.threshold:g}): the new edge would trigger at once")


T1Options.__doc__ = (inspect.cleandoc(T1Options.__doc__) + "\n"
                     + "\n".join(o.numpydoc for o in T1_OPTIONS) + "\n")


def check_fixed_steps(method: str, dt: float, max_steps: int, t_start: float, t_final: float,
                      where: str = "solver",
                      more: str = "or a larger max_steps to run it anyway") -> None:
    """Refuse, before any work, a fixed-step run that would exceed ``max_steps``: explicit Euler
    takes ``n = ceil((t_final - t_start) / dt)`` steps (its step is fixed), so a run with
    ``n > max_steps`` would compute for ``max_steps`` steps and then stop with "too much
    work". Only runs beyond the default budget (1e6 steps) too are refused: a smaller
    ``max_steps`` is a budget the caller chose, and the run stops at it. Adaptive methods are
    not estimated here (their steps are not known in advance; the driver stops them at
    ``max_steps``).

    Raises
    ------
    ParameterError
        ``"{where}.dt = ...: Euler would take N steps ..."``, naming the estimate and the ways
        out (``more``: how to raise the limit where the caller has a way).
    """
    if method != "euler" or not t_final > t_start:
        return
    n = math.ceil((t_final - t_start) / dt - 1e-9)
    # a step budget below the default is the caller's own (the run stops at it, keeping what it
    # computed): refused is a run beyond both the budget and the default one
    if n > max_steps and n > OPTION["max_steps"].default:
        raise ParameterError(
            f"{where}.dt = {dt:g}: Euler would take {n:.3g} steps from t = {t_start:g} to "
            f"{t_final:g}, more than {where}.max_steps = {max_steps} (at ~20-100 us a step "
            f"here, {n * 5e-5 / 60:.3g} min or more); give a larger dt, {more}")
