"""Time integration: solver options, Euler, CVODE, IDA and DOP853 behind one contract, the one
driver, and the result type."""

from vertexpulse.solve.driver import integrate, StepInfo, OutputInfo
from vertexpulse.solve.result import Segment, T1Event, Trajectory, t1_variables
from vertexpulse.solve.solvers import (
    Solver,
    EulerSolver,
    CVODESolver,
    IDASolver,
    ScipySolver,
    make_solver,
    stabilisation_rate,
)
from vertexpulse.solve.options import (
    SolverOptions, SolverOption, OPTIONS, OPTION, METHODS, CONSTRAINED_METHODS, CONSTRAINTS,
    LINEAR_SOLVERS, PRECONDITIONERS, JTIMES, T1Options, T1_OPTIONS, T1_OPTION,
)

__all__ = [
    "integrate",
    "StepInfo",
    "OutputInfo",
    "Segment",
    "T1Event",
    "T1Options",
    "T1_OPTIONS",
    "T1_OPTION",
    "Trajectory",
    "t1_variables",
    "Solver",
    "EulerSolver",
    "CVODESolver",
    "IDASolver",
    "ScipySolver",
    "SolverOptions",
    "make_solver",
    "stabilisation_rate",
    "METHODS",
    "CONSTRAINTS",
    "LINEAR_SOLVERS",
    "PRECONDITIONERS",
    "SolverOption",
    "OPTIONS",
    "OPTION",
    "CONSTRAINED_METHODS",
    "JTIMES",
]
