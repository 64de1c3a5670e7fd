"""Solver options: one definition of every method, linear solver, preconditioner and tolerance.

:class:`SolverOptions` is the ``[solver]`` table of a scene; the choices below are the only list of
the allowed values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["SolverOptions", "METHODS", "CONSTRAINTS", "LINEAR_SOLVERS", "PRECONDITIONERS"]

METHODS = ("euler", "cvode-bdf", "cvode-adams", "scipy-dop853", "ida")
CONSTRAINTS = ("auto", "project", "stabilise")
LINEAR_SOLVERS = ("sparse", "gmres", "dense")
PRECONDITIONERS = ("ilu", "lu", "none")


@dataclass(frozen=True)
class SolverOptions:
    """Solver settings (the ``[solver]`` table of a scene).

    The defaults (CVODE Adams, unpreconditioned GMRES with difference-quotient Jacobian
    products, rtol = atol = 1e-6) are the cheapest CVODE setting that is at least as accurate
    as the paper's Euler dt = 0.01 on the 494-cell protocol (``studies/work_precision``,
    ``benchmarks``); for stiff tissues (p >> 1) BDF takes about half the steps
    (``studies/stability``).

    Parameters
    ----------
    method : {"euler", "cvode-bdf", "cvode-adams", "scipy-dop853"}
        ``scipy-dop853`` is SciPy's explicit 8th-order Runge-Kutta, an integrator independent of
        SUNDIALS used to cross-check references.
    linear_solver : {"sparse", "gmres", "dense"}
        CVODE's linear solver; "sparse" is SuperLU_MT with the analytic Jacobian.
    preconditioner : {"ilu", "lu", "none"}
        For GMRES: incomplete or complete LU of ``I - gamma J`` (refactored when CVODE asks), or
        none (difference-quotient Jacobian-vector products, unpreconditioned).
    rtol, atol : float
        CVODE tolerances (atol on positions; ``A0``/``P0`` get ``atol`` scaled by their size).
    dt : float
        Euler step.
    max_steps : int
        Total internal steps allowed before the run stops with "too much work".
    krylov_dim : int
        GMRES basis size.
    jtimes : {"exact", "dq"}
        GMRES Jacobian-vector products: exact and matrix-free from the state's geometry
        (:meth:`VertexModel.jtimes`), or SUNDIALS' difference quotients (one RHS each).
    euler_guard : bool
        Euler only: warn before running when ``dt > 2 / lambda_max`` and stop when the energy
        rises in a segment where the dynamics is a pure gradient flow (see :class:`EulerSolver`).
    constraint : {"auto", "project", "stabilise"}
        Constrained models only (the sphere): "project" moves the state back onto the manifold
        at segment restarts and outputs (Euler: after every step, always); "stabilise" adds the
        Baumgarte term of rate ``stabilisation`` and never projects (CVODE, DOP853, IDA).
        "auto": stabilise with IDA, project otherwise.
    stabilisation : float
        Baumgarte rate ``gamma`` (1/time) of :mod:`vertexpulse.sphere_model`.
    """

    method: str = "cvode-adams"
    linear_solver: str = "gmres"
    preconditioner: str = "none"
    rtol: float = 1e-6
    atol: float = 1e-6
    dt: float = 0.01
    max_steps: int = 1_000_000
    krylov_dim: int = 20
    jtimes: str = "dq"
    euler_guard: bool = True
    constraint: str = "auto"
    stabilisation: float = 100.0

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"solver.method must be one of {METHODS}, got {self.method!r}")
        if self.linear_solver not in LINEAR_SOLVERS:
            raise ValueError(f"solver.linear_solver must be one of {LINEAR_SOLVERS}, got "
                             f"{self.linear_solver!r}")
        if self.preconditioner not in PRECONDITIONERS:
            raise ValueError(f"solver.preconditioner must be one of {PRECONDITIONERS}, got "
                             f"{self.preconditioner!r}")
        if self.constraint not in CONSTRAINTS:
            raise ValueError(f"solver.constraint must be one of {CONSTRAINTS}, got "
                             f"{self.constraint!r}")
        if not (math.isfinite(self.stabilisation) and self.stabilisation >= 0):
            raise ValueError(f"solver.stabilisation must be >= 0, got {self.stabilisation}")
        if self.jtimes not in ("exact", "dq"):
            raise ValueError(f"solver.jtimes must be 'exact' or 'dq', got {self.jtimes!r}")
        for name in ("rtol", "atol", "dt"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"solver.{name} must be positive, got {v}")

    @classmethod
    def from_label(cls, label: str, rtol: float, atol: float | None = None) -> "SolverOptions":
        """Options from a label ``"method/linear_solver[+preconditioner][/dq]"`` (the inverse of
        :attr:`label` for CVODE, e.g. ``"cvode-bdf/gmres+ilu"``) at tolerance ``rtol``
        (``atol`` defaults to ``rtol``: lengths are of order one)."""
        method, _, ls = label.partition("/")
        ls, _, jt = ls.partition("/")
        ls, _, pc = ls.partition("+")
        return cls(method=method, linear_solver=ls or "sparse", preconditioner=pc or "none",
                   jtimes=jt or "exact", rtol=rtol, atol=rtol if atol is None else atol)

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
    def label(self) -> str:
        if self.method == "euler":
            return f"euler(dt={self.dt:g})"
        if self.method.startswith("scipy"):
            return self.method
        ls = self.linear_solver
        if ls == "gmres":
            ls += f"+{self.preconditioner}" + ("/dq" if self.jtimes == "dq" else "")
        return f"{self.method}/{ls}"
