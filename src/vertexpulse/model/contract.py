"""The contract between a model and the solvers: what a solver and the driver use, and nothing else.

A model is smooth inside a *segment* between two breakpoints. What its right-hand side depends on
besides ``(t, y)`` in a segment (activity on or off, the constant references ``A0``/``P0``, the
Baumgarte rate of a constraint) is one immutable value, :class:`Switches`, returned by
:meth:`SegmentedModel.segment` together with the state after the jumps at the segment's start and
passed back into every evaluation. No solver writes into a model and no evaluation changes one:
``rhs(t, y, seg)`` is a function of its arguments.

:class:`SegmentedModel` is what :func:`~vertexpulse.solve.integrate` uses from every model;
:class:`ODEModel` adds what Euler, DOP853 and CVODE use, :class:`DAEModel` what IDA uses (a
residual ``F(t, Y, Y')``, its iteration matrix and a consistent start), :class:`T1Model` what
the driver needs for T1 transitions (watched edges, their lengths, the model on a swapped
tissue). :class:`~vertexpulse.model.VertexModel` satisfies all four (the DAE part with a
constraint); the forward-sensitivity system of :mod:`vertexpulse.tracking.sensitivity` is a
:class:`DAEModel`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Switches", "SegmentedModel", "ODEModel", "DAEModel", "T1Model"]


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class Switches:
    """What the right-hand side depends on besides ``(t, y)`` inside one smooth segment.

    Attributes
    ----------
    t_start, t_end : float
        The segment.
    active : bool
        Plasticity, expansion and the step activity act (the segment lies after ``t_relax``).
    gradient_flow : bool
        The dynamics is a pure gradient flow of the energy (no activity, plasticity, pulse or
        prescribed motion): the energy cannot rise (Euler's guard checks it).
    A0, P0 : ndarray of shape (C,)
        Reference areas and perimeters in force where they are not states (read-only).
    stabilisation : float
        Baumgarte rate ``gamma`` of a constraint (:mod:`vertexpulse.model.constraint`); 0 for a
        plain velocity-level constraint or no constraint.
    """

    t_start: float
    t_end: float
    active: bool
    gradient_flow: bool
    A0: np.ndarray = field(repr=False)
    P0: np.ndarray = field(repr=False)
    stabilisation: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "A0", _frozen(self.A0))
        object.__setattr__(self, "P0", _frozen(self.P0))
        object.__setattr__(self, "stabilisation", float(self.stabilisation))


@runtime_checkable
class SegmentedModel(Protocol):
    """What the driver uses from every model.

    Attributes
    ----------
    layout
        Has ``size``, the length of the driver's state vector ``y``.
    constrained : bool
        Whether the state is held to a manifold (:meth:`project`, :meth:`drift`).
    """

    layout: Any
    constrained: bool

    def initial_state(self) -> np.ndarray:
        """``y(t_start)`` when none is given, shape (size,)."""

    def breakpoints(self, t_start: float, t_final: float) -> np.ndarray:
        """Every discontinuity of the dynamics or its derivative in ``(t_start, t_final)``."""

    def segment(self, t_start: float, t_end: float, y: np.ndarray,
                stabilisation: float = 0.0) -> tuple[Any, np.ndarray]:
        """The segment's switches (immutable, passed back into every evaluation; Euler reads
        its ``gradient_flow``) and the state after the jumps at ``t_start`` (a copy)."""

    def check_state(self, t: float, y: np.ndarray, min_edge: float) -> str | None:
        """A message naming what broke at ``(t, y)``, or None."""

    def mean_edge_length(self) -> float:
        """Mean edge length of the initial tissue (the scale of the collapse threshold)."""

    def project(self, y: np.ndarray) -> np.ndarray:
        """``y`` moved onto the manifold (a copy)."""

    def drift(self, y: np.ndarray) -> float:
        """Distance of ``y`` from the manifold (0 when unconstrained)."""


@runtime_checkable
class ODEModel(SegmentedModel, Protocol):
    """What Euler, DOP853 and CVODE use: ``dy/dt = f(t, y; seg)``, its Jacobian and products.

    A model may also offer ``evaluator(seg)``, ``evaluate`` for one segment as ``f(t, y,
    out)`` with what is fixed in the segment bound once (:meth:`VertexModel.evaluator
    <vertexpulse.model.VertexModel.evaluator>`); the solvers use it where the model has its own
    (not through a wrapper that delegates attributes), else ``evaluate``."""

    def evaluate(self, t: float, y: np.ndarray, seg, out: np.ndarray):
        """Write ``f(t, y; seg)`` into ``out`` (size,); return the energy state evaluated
        (``energy``, ``geometry.area``, ``geometry.length``: what the health check reads)."""

    def atol(self, atol: float) -> np.ndarray:
        """Per-state absolute tolerances from the positions' ``atol``, shape (size,)."""

    @property
    def jacobian_pattern(self):
        """Sparsity pattern of ``df/dy`` (scipy CSC)."""

    def jacobian(self, t: float, y: np.ndarray, seg, out: np.ndarray | None = None
                 ) -> np.ndarray:
        """CSC data of ``df/dy`` in the order of :attr:`jacobian_pattern`."""

    def jacobian_matrix(self, t: float, y: np.ndarray, seg):
        """``df/dy`` as a scipy sparse matrix."""

    def jtimes_setup(self, t: float, y: np.ndarray, seg, state=None):
        """Immutable coefficients of ``(df/dy) v`` at ``(t, y)`` (``state``: the energy state
        there, when the caller kept it)."""

    def jtimes(self, coefficients, v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``(df/dy) v`` from :meth:`jtimes_setup`'s coefficients."""

    def max_hessian_eigenvalue(self, t: float, y: np.ndarray, seg=None) -> float:
        """Largest eigenvalue of the energy's Hessian over the positions (Euler's limit)."""


@runtime_checkable
class DAEModel(SegmentedModel, Protocol):
    """What IDA uses: ``F(t, Y, Y'; seg) = 0`` over the unknowns ``Y``, of which the driver's
    state ``y`` is a part (:meth:`ode_state`)."""

    @property
    def dae_size(self) -> int:
        """Number of unknowns ``Y``."""

    @property
    def algebraic_indices(self) -> np.ndarray:
        """Indices of the algebraic unknowns in ``Y``."""

    @property
    def residual_pattern(self):
        """Sparsity pattern of ``dF/dY + c_j dF/dY'`` (scipy CSC)."""

    def dae_atol(self, atol: float, stabilisation: float) -> np.ndarray:
        """Absolute tolerances of ``Y``, shape (dae_size,)."""

    def consistent_state(self, t: float, y: np.ndarray, seg) -> tuple[np.ndarray, np.ndarray,
                                                                       int]:
        """``(Y, Y', n)``: unknowns and derivatives with ``F = 0`` at ``(t, y)``, and the number
        ``n`` of right-hand side evaluations that took."""

    def evaluate_residual(self, t: float, Y: np.ndarray, Yp: np.ndarray, seg, out: np.ndarray):
        """Write ``F(t, Y, Y')`` into ``out``; return the energy state evaluated."""

    def residual_jacobian(self, t: float, Y: np.ndarray, Yp: np.ndarray, cj: float, seg,
                          out: np.ndarray | None = None) -> np.ndarray:
        """CSC data of ``dF/dY + c_j dF/dY'`` in the order of :attr:`residual_pattern`."""

    def residual_jacobian_matrix(self, t: float, Y: np.ndarray, Yp: np.ndarray, cj: float,
                                 seg):
        """``dF/dY + c_j dF/dY'`` as a scipy sparse matrix."""

    def ode_state(self, Y: np.ndarray) -> np.ndarray:
        """The driver's state ``y`` in the unknowns ``Y`` (a copy), shape (size,)."""


@runtime_checkable
class T1Model(SegmentedModel, Protocol):
    """What the driver uses for T1 transitions (:mod:`vertexpulse.solve.driver`); a model
    without it has no T1 events.

    Attributes
    ----------
    tissue : Tissue
    t1_edges : ndarray of int, shape (E_w, 2)
        The watched edges (event ``k`` is edge ``k``).
    vertex_ids, cell_ids : ndarray of int or None
        Ids for messages (a model on part of a bigger tissue).
    """

    tissue: Any
    t1_edges: np.ndarray
    vertex_ids: Any
    cell_ids: Any

    def t1_edge_lengths(self, t: float, y: np.ndarray, out: np.ndarray | None = None
                        ) -> np.ndarray:
        """Lengths of the watched edges at ``(t, y)``, shape (E_w,)."""

    def t1_edge_vectors(self, r: np.ndarray, index: np.ndarray | None = None) -> np.ndarray:
        """Vectors of the watched edges (all, or rows ``index``) for positions ``r``, shape
        (E_w, dim)."""

    def positions(self, t: float, y: np.ndarray) -> np.ndarray:
        """All vertex positions at ``(t, y)``, shape (V, dim)."""

    def with_tissue(self, tissue) -> "T1Model":
        """The same model on a swapped tissue (same vertices, cells and state layout)."""
