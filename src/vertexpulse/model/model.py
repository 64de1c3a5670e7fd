"""The one vertex model: the right-hand side of its ODE, its exact sparse Jacobian and, with a
constraint, its differential-algebraic form.

.. math::

    \\dot r_v = -\\partial E / \\partial r_v \\quad (\\text{paper Eq. 2}),\\\\
    \\dot A_{0c} = -\\nu_A (A_{0c} - A_c) + f_{A,c}(t) + m_A A_{0c}(0)
        \\quad (\\text{Eqs. 4, 6}),\\\\
    \\dot P_{0c} = -\\nu_P (P_{0c} - P_c) + f_{P,c}(t) + m_P P_{0c}(0) \\quad (\\text{Eqs. 5, 7}).

Plasticity and expansion act from ``t_relax`` on; the step activity sets ``A0``/``P0`` of the target
cells at ``t_relax``. The model is smooth inside a *segment* between breakpoints;
:meth:`VertexModel.segment` returns the segment's :class:`~vertexpulse.model.Switches` (and the
state after the jumps at its start), which every evaluation takes as an argument: the model holds
no state that an evaluation changes (:mod:`vertexpulse.model.contract`).

The space the tissue lives in gives the geometry (``tissue.space.geometry``) and the planes the
shapes are measured in (``tissue.space.planar_corners``); a space that holds the vertices to a
manifold (the sphere) gives the model a constraint (:mod:`vertexpulse.model.constraint`), which
adds the multipliers to the ODE and supplies the DAE residual that IDA solves.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse.linalg as sla

from vertexpulse.model.constraint import SphereConstraint, constraint_for
from vertexpulse.model.contract import Switches
from vertexpulse.model.layout import StateLayout
from vertexpulse.physics.activity import PrescribedMotion, Protocol, pulse_shape
from vertexpulse.physics.energy import VertexEnergy
from vertexpulse.physics.shape import anisotropy
from vertexpulse.physics.sparse import CSCAssembler
from vertexpulse.tissue.t1 import swap_refusal
from vertexpulse.tissue.tissue import Tissue

__all__ = ["VertexModel", "JTimesCoefficients"]


@dataclass(frozen=True, eq=False)
class JTimesCoefficients:
    """Per-corner coefficients of the exact Jacobian-vector product at one state
    (:meth:`VertexModel.jtimes_setup`); planar vectors as complex numbers ``x + iy``."""

    ga: np.ndarray
    gp: np.ndarray
    sa: np.ndarray
    mxx: np.ndarray
    mxy: np.ndarray
    myy: np.ndarray
    active: bool
    #: the energy state, when the product is the compiled kernel's (``energy.kernels ==
    #: "numba"``; then the per-corner fields above are None)
    state: object = None


class _PositionWriter:
    """All vertex positions ``r(t, Y)`` (V, dim) for a state or DAE unknowns ``Y``, the numbers
    of :meth:`VertexModel.positions`, written into one array held here: a view of ``Y`` when
    every vertex is free, else the free rows from ``Y`` and the prescribed rows from the motion
    (by :func:`~vertexpulse.physics.kernels.place_positions` when ``energy`` runs the compiled
    kernels; it is loaded at the first call and not pickled). The array is overwritten by the
    next call (for callers that use the positions at once, or copy them)."""

    _UNRESOLVED = object()

    def __init__(self, layout: StateLayout, tissue: Tissue, motion, all_free: bool,
                 energy: VertexEnergy | None = None):
        self.pos, self.shape = layout.positions, (-1, layout.dim)
        self.all_free, self.motion, self.energy = all_free, motion, energy
        self.free = np.ascontiguousarray(tissue.free, dtype=np.intp)
        self.prescribed = np.ascontiguousarray(tissue.prescribed, dtype=np.intp)
        self.fixed = np.ascontiguousarray(tissue.vertices[self.prescribed], dtype=np.float64)
        self.r = None if all_free else np.array(tissue.vertices, dtype=float)
        self.t = None
        self.kernel = self._UNRESOLVED

    def __getstate__(self):
        state = self.__dict__.copy()
        state["kernel"] = self._UNRESOLVED
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.kernel = self._UNRESOLVED

    def __call__(self, t: float, Y: np.ndarray) -> np.ndarray:
        if self.all_free:
            return Y[self.pos].reshape(self.shape)
        r, motion, kernel = self.r, self.motion, self.kernel
        if kernel is self._UNRESOLVED:
            kernel = self.kernel = None if self.energy is None else \
                self.energy.compiled_kernel("place_positions")
        if kernel is not None and type(Y) is np.ndarray and Y.dtype == np.float64 \
                and Y.flags.c_contiguous:
            rp = self.fixed if motion is None else np.ascontiguousarray(motion(t),
                                                                        dtype=np.float64)
            if rp.shape == self.fixed.shape:    # (else numpy below says what is wrong)
                self.t = t                      # (the prescribed rows are those of t)
                return kernel(Y, self.free, rp, self.prescribed, r)
        if motion is not None and self.t != t:
            r[self.prescribed] = motion(t)
            self.t = t
        r[self.free] = Y[self.pos].reshape(self.shape)
        return r


class VertexModel:
    """Right-hand side ``f(t, y; seg)``, its Jacobian ``df/dy`` and, on a constrained space, the
    DAE residual, on one tissue and protocol. Satisfies :class:`~vertexpulse.model.ODEModel` and,
    with a constraint, :class:`~vertexpulse.model.DAEModel`.

    Parameters
    ----------
    tissue : Tissue
        Topology, space, initial positions and prescribed vertices. ``A0(0)`` and ``P0(0)`` are
        its areas and perimeters (model note), unless given.
    energy : VertexEnergy
    protocol : Protocol
    motion : PrescribedMotion, optional
        Trajectories of ``tissue.prescribed`` (they stay at their initial positions without it).
    A0_init, P0_init : ndarray of shape (C,), optional
        Initial reference values.
    cell_ids, vertex_ids : ndarray of int, optional
        Ids that error messages use for the model's cells and vertices (a model built on part of
        a bigger tissue names them as that tissue does); default: the model's own.
    mean_edge : float, optional
        The mean initial edge length (the scale of the T1 and collapse thresholds); default: that
        of ``tissue`` (:meth:`with_tissue` passes the first topology's on).

    Attributes
    ----------
    layout : StateLayout
    constraint : SphereConstraint or None
        Chosen from ``tissue.space`` (:func:`~vertexpulse.model.constraint.constraint_for`).
    dae_layout : StateLayout or None
        With a constraint: the ODE layout plus one multiplier per free vertex.
    """

    def __init__(self, tissue: Tissue, energy: VertexEnergy, protocol: Protocol,
                 motion: PrescribedMotion | None = None, A0_init=None, P0_init=None, *,
                 cell_ids=None, vertex_ids=None, mean_edge: float | None = None):
        self.tissue = tissue
        self.energy = energy
        self.protocol = protocol
        self.motion = motion
        topo = tissue.topology
        self.topology = topo
        self.constraint: SphereConstraint | None = constraint_for(tissue.space)
        g0 = self.geometry(tissue.vertices)
        self.A0_init = g0.area.copy() if A0_init is None else np.asarray(A0_init, float).copy()
        self.P0_init = g0.perimeter.copy() if P0_init is None else np.asarray(P0_init, float).copy()
        self._mean_edge = float(np.mean(g0.length)) if mean_edge is None else float(mean_edge)
        self.layout = StateLayout(tissue.n_vertices, tissue.free, tissue.n_cells,
                                  protocol.evolve_A0, protocol.evolve_P0, tissue.space.dim)
        self._all_free = len(tissue.free) == tissue.n_vertices
        self._targets = np.asarray(protocol.target_cells, dtype=np.int64)
        # per quantity: cells, start, duration, fraction, amplitude of its pulses, as arrays
        self._pulses = {}
        for q in "AP":
            ps = [p for p in protocol.pulses if p.quantity == q]
            self._pulses[q] = (np.array([p.cell for p in ps], dtype=np.int64),
                               *(np.array([getattr(p, a) for p in ps], dtype=float)
                                 for a in ("t0", "duration", "fraction", "amplitude")))
        self.cell_ids: np.ndarray | None = cell_ids
        self.vertex_ids: np.ndarray | None = vertex_ids
        self._t1_plan = self._build_t1_plan()
        # index arrays of the compiled Jacobian-vector product (built once; never written later)
        self._jv_index = (np.ascontiguousarray(topo.corner_vertex, dtype=np.intp),
                          np.ascontiguousarray(topo.cell_offsets, dtype=np.intp),
                          np.zeros(topo.n_cells))
        # the positions for callers that use them at once (the T1 lengths, positions()) and
        # the compiled Jacobian's summation targets, by dense or not (filled at their first use)
        self._writer = self._position_writer()
        self._dae_target_cache: dict = {}
        self.dae_layout: StateLayout | None = None
        if self.constraint is not None:
            self.dae_layout = self.constraint.dae_layout(self.layout)
            self.residual_assembler, self._lam_src = self.constraint.residual_assembler(
                self.dae_layout, self.layout.size, *self._jacobian_index[:2])

    def with_tissue(self, tissue: Tissue) -> "VertexModel":
        """The same model on another topology of the same cells and vertices (after a T1):
        the per-cell moduli ``K_A``, ``K_P`` and the line tension ``J``, the protocol, the
        prescribed motion, ``A0(0)``/``P0(0)``, the ids, the constraint and the mean initial edge
        length are kept; the energy, the Jacobian's pattern and the T1 edges are rebuilt. The
        state layout keeps its size (``tissue`` has the same vertices, cells and prescribed
        vertices)."""
        if (tissue.n_vertices, tissue.n_cells) != (self.tissue.n_vertices, self.tissue.n_cells) \
                or not np.array_equal(tissue.prescribed, self.tissue.prescribed):
            raise ValueError("with_tissue needs the same vertices, cells and prescribed vertices")
        en = self.energy
        return VertexModel(tissue, VertexEnergy(tissue, en.K_A, en.K_P, en.J,
                                                kernels=en.kernels_requested), self.protocol,
                           self.motion, self.A0_init, self.P0_init, cell_ids=self.cell_ids,
                           vertex_ids=self.vertex_ids, mean_edge=self._mean_edge)

    # ------------------------------------------------------------------ T1 edges
    @property
    def t1_edges(self) -> np.ndarray:
        """The edges watched for T1 transitions, as vertex pairs (rows of
        ``topology.edges.vertices``, ``a <= b``), shape (E_w, 2) int64, in the order of
        ``topology.edges``: every edge between two cells with at least one free vertex.
        Those that :func:`~vertexpulse.tissue.t1.swap_refusal` refuses (a prescribed vertex, a
        vertex that is not 3-fold, a would-be triangle) are watched too, so that the run stops
        with the refusal when one of them reaches ``l_T1`` instead of later, at the collapse
        check. Border edges (one cell) are not watched."""
        return self._t1_plan[0]

    def _build_t1_plan(self):
        """Watched edges (E_w, 2), their end vertices' arrays, the offset of the second end's
        corner from the first's (E_w, dim) and whether any offset is non-zero:
        ``l = |r_b - r_a + offset|`` (image shifts in a periodic box; chords on the sphere)."""
        topo = self.topology
        ed = topo.edges
        free = np.zeros(topo.n_vertices, dtype=bool)
        free[self.tissue.free] = True
        keep = (ed.cells[:, 1] >= 0) & (free[ed.vertices[:, 0]] | free[ed.vertices[:, 1]])
        idx = np.flatnonzero(keep)
        # one corner per edge: the first whose outgoing edge it is
        corner = np.full(ed.n_edges, -1, dtype=np.int64)
        k = np.arange(topo.n_corners)
        corner[ed.corner_edge[::-1]] = k[::-1]
        c0 = corner[idx]
        c1 = topo.corner_next[c0]
        off = self.tissue.corner_offsets
        a, b = topo.corner_vertex[c0], topo.corner_vertex[c1]
        d_off = np.ascontiguousarray(off[c1] - off[c0], dtype=np.float64)
        return (ed.vertices[idx].astype(np.int64), np.ascontiguousarray(a, dtype=np.intp),
                np.ascontiguousarray(b, dtype=np.intp), d_off, bool(d_off.any()))

    def t1_edge_lengths(self, t: float, y: np.ndarray, out: np.ndarray | None = None
                        ) -> np.ndarray:
        """Lengths of the :attr:`t1_edges` at ``(t, y)``, shape (E_w,) (straight lines: chords
        on the sphere, through the image shift in a periodic box)."""
        _, a, b, off, has_off = self._t1_plan
        if out is None:
            out = np.empty(len(a))
        kernel = self.energy.compiled_kernel("edge_lengths")
        if kernel is not None and out.dtype == np.float64 and out.flags.c_contiguous \
                and type(y) is np.ndarray and y.dtype == np.float64 and y.flags.c_contiguous \
                and not self._replaced("positions"):
            # the positions into the model's own array (the solvers' events call this at
            # every step and more)
            return kernel(self._shared_positions(t, y), a, b, off, has_off, out)
        r = self.positions(t, y)
        d = np.take(r, b, axis=0)
        d -= np.take(r, a, axis=0)
        if has_off:
            d += off
        return np.sqrt(np.einsum("ij,ij->i", d, d), out=out)

    def t1_edge_vectors(self, r: np.ndarray, index: np.ndarray | None = None) -> np.ndarray:
        """Vectors ``r_b - r_a + offset`` of the :attr:`t1_edges` (all, or rows ``index``) for
        vertex positions ``r`` (V, dim), shape (E_w, dim) or (len(index), dim): the straight
        lines whose lengths :meth:`t1_edge_lengths` gives (the driver follows them over a step
        to find an edge that passed through ``l_T1`` between two step ends)."""
        _, a, b, off, has_off = self._t1_plan
        if index is not None:
            a, b, off = a[index], b[index], off[index]
        d = r[b] - r[a]
        if has_off:
            d += off
        return d

    def t1_refusal(self, a: int, b: int) -> str | None:
        """Why the watched edge between vertices ``a`` and ``b`` cannot be swapped, or None
        (:func:`~vertexpulse.tissue.t1.swap_refusal`)."""
        return swap_refusal(self.tissue, int(a), int(b))

    @property
    def constrained(self) -> bool:
        """Whether the positions are held to a manifold (see :meth:`project`)."""
        return self.constraint is not None

    def geometry(self, r: np.ndarray):
        """Cell geometry (areas, perimeters, edge lengths, ...) for all vertex positions ``r``
        (V, dim), from the tissue's space."""
        return self.tissue.space.geometry(self.tissue.corner_positions(r), self.topology)

    def shape(self, r: np.ndarray, method: str = "area") -> np.ndarray:
        """Anisotropy ``b/a`` of every cell for vertex positions ``r`` (V, dim), measured in each
        cell's plane (the tangent plane on the sphere, model note), shape (C,)."""
        p = self.tissue.space.planar_corners(self.tissue.corner_positions(r), self.topology)
        return anisotropy(p, self.topology, method)

    def mean_edge_length(self) -> float:
        """Mean edge length of the initial tissue."""
        return self._mean_edge

    def project(self, y: np.ndarray) -> np.ndarray:
        """The state ``y`` moved onto the model's constraint manifold (a copy of ``y`` without a
        constraint)."""
        if self.constraint is None:
            return np.array(y, dtype=float)
        return self.constraint.project(self.layout, y)

    def drift(self, y: np.ndarray) -> float:
        """Largest ``| |r_i| - R | / R`` over the free vertices of ``y`` (0 without a
        constraint); on the compiled kernels by
        :func:`~vertexpulse.physics.kernels.sphere_drift` (the constraint's number, one pass;
        the solvers ask once a step)."""
        if self.constraint is None:
            return 0.0
        kernel = self.energy.compiled_kernel("sphere_drift") \
            if type(self.constraint) is SphereConstraint else None
        if kernel is not None and type(y) is np.ndarray and y.dtype == np.float64 \
                and y.ndim == 1 and y.flags.c_contiguous and len(y) >= self.layout.size:
            return kernel(y, len(self.tissue.free), self.constraint.radius)
        return self.constraint.drift(self.layout, y)

    def atol(self, atol: float) -> np.ndarray:
        """Per-state absolute tolerances: ``atol`` on positions, scaled by the mean initial
        ``A0`` / ``P0`` on those blocks, shape (size,)."""
        return self._atol(self.layout, atol)

    def _atol(self, lay, atol, multipliers=None):
        scale_a = float(np.mean(np.abs(self.A0_init))) if lay.evolve_A0 else 1.0
        scale_p = float(np.mean(np.abs(self.P0_init))) if lay.evolve_P0 else 1.0
        return lay.atol(atol, atol * scale_a, atol * scale_p, multipliers)

    # ------------------------------------------------------------------ segments
    def breakpoints(self, t_start: float, t_final: float) -> np.ndarray:
        """Every discontinuity of the right-hand side or its derivative in
        ``(t_start, t_final)``."""
        pts = [self.protocol.breakpoints(t_start)]
        if self.motion is not None:
            pts.append(self.motion.breakpoints())
        pts = np.unique(np.concatenate(pts))
        # times that differ by round-off (a frame at 18 * 0.2 and a pulse at 3.6) are one
        # breakpoint: a segment of length 1e-16 cannot be integrated
        tol = 1e-9 * max(1.0, abs(t_start), abs(t_final))
        if pts.size:
            pts = pts[np.concatenate([[True], np.diff(pts) > tol])]
        return pts[(pts > t_start + tol) & (pts < t_final - tol)]

    def switches(self, t_start: float, t_end: float, stabilisation: float = 0.0) -> Switches:
        """The switches of the segment ``[t_start, t_end]`` (``t_start == t_end``: those in
        force at that instant).

        Activity acts when the segment's midpoint is at or after ``t_relax``; the dynamics is a
        gradient flow unless plasticity or expansion act, a pulse overlaps the segment or
        vertices are prescribed.
        """
        pr = self.protocol
        active = 0.5 * (t_start + t_end) >= pr.t_relax
        A0, P0 = self.constant_references(np.inf if active else -np.inf)
        evolving = active and bool(pr.nu_A or pr.nu_P or pr.m_A or pr.m_P)
        pulsing = any(p.t0 < t_end and p.t0 + p.duration > t_start for p in pr.pulses)
        return Switches(float(t_start), float(t_end), bool(active),
                        not (evolving or pulsing or self.motion is not None), A0, P0,
                        stabilisation)

    def segment(self, t_start: float, t_end: float, y: np.ndarray,
                stabilisation: float = 0.0) -> tuple[Switches, np.ndarray]:
        """The segment's switches (:meth:`switches`) and the state after the jumps at
        ``t_start`` (a copy): the step activity sets the targets' ``A0``/``P0`` where they are
        states, at ``t_relax``.

        Parameters
        ----------
        t_start, t_end : float
        y : ndarray of shape (size,)
        stabilisation : float
            Baumgarte rate of the constraint (a solver option; ignored without a constraint).

        Returns
        -------
        seg : Switches
        y : ndarray of shape (size,)
        """
        seg = self.switches(t_start, t_end, stabilisation)
        pr = self.protocol
        y = np.array(y, dtype=float)
        tg = self._targets
        lay = self.layout
        if seg.active and pr.has_step and np.isclose(t_start, pr.t_relax, rtol=0, atol=1e-12):
            if lay.evolve_A0 and pr.alpha_A:
                y[lay.A0][tg] = seg.A0[tg]
            if lay.evolve_P0 and pr.alpha_P:
                y[lay.P0][tg] = seg.P0[tg]
        return seg, y

    def _seg(self, t, seg):
        return self.switches(t, t) if seg is None else seg

    def constant_references(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """``A0`` and ``P0`` at time ``t`` when they are not states: the initial values, with the
        step activity applied on the target cells after ``t_relax``."""
        pr = self.protocol
        A0 = self.A0_init.copy()
        P0 = self.P0_init.copy()
        if pr.has_step and t > pr.t_relax:
            tg = self._targets
            A0[tg] = (1.0 - pr.alpha_A) * self.A0_init[tg]
            P0[tg] = (1.0 - pr.alpha_P) * self.P0_init[tg]
        return A0, P0

    def max_hessian_eigenvalue(self, t: float, y: np.ndarray, seg: Switches | None = None,
                               tol: float = 1e-3) -> float:
        """Largest eigenvalue of the Hessian of E over the free positions at ``(t, y)``.

        A few Lanczos iterations (``scipy.sparse.linalg.eigsh``); explicit Euler on the gradient
        flow is stable for ``dt < 2 / lambda_max``. 0 for a model without free vertices.
        """
        n = self.layout.positions.stop
        if n == 0:
            return 0.0                  # no free vertex: nothing moves, any dt is stable
        hess = -self.jacobian_matrix(t, y, seg)[:n, :n]
        if n <= 2:
            return float(np.max(np.linalg.eigvalsh(hess.toarray())))
        v0 = np.random.default_rng(0).standard_normal(n)
        val = sla.eigsh(hess, k=1, which="LA", tol=tol, v0=v0, ncv=min(n, 20),
                        maxiter=max(200, n), return_eigenvectors=False)
        return float(val[0])

    def initial_state(self) -> np.ndarray:
        """``y(0)``: the tissue's free vertices, ``A0(0)`` and ``P0(0)``."""
        return self.layout.pack(self.tissue.vertices[self.tissue.free], self.A0_init, self.P0_init)

    # ------------------------------------------------------------------ unpacking
    def positions(self, t: float, y: np.ndarray) -> np.ndarray:
        """All vertex positions at ``(t, y)``, shape (V, dim) (a view of ``y`` when every vertex
        is free, else a new array)."""
        if self._all_free:
            return self.layout.free_positions(y)
        if self.energy.kernels == "numba" and type(self).positions is VertexModel.positions:
            return self._shared_positions(t, y).copy()       # (the same numbers, one pass)
        r = np.array(self.tissue.vertices, dtype=float)
        r[self.tissue.free] = self.layout.free_positions(y)
        if self.motion is not None:
            r[self.tissue.prescribed] = self.motion(t)
        return r

    def references(self, y: np.ndarray, seg: Switches) -> tuple[np.ndarray, np.ndarray]:
        """``A0`` and ``P0`` in force for state ``y`` in segment ``seg``, shape (C,) each."""
        lay = self.layout
        A0 = y[lay.A0] if lay.evolve_A0 else seg.A0
        P0 = y[lay.P0] if lay.evolve_P0 else seg.P0
        return A0, P0

    def _pulse_rates(self, t, q, x0):
        """``f_q(t) = sum over pulses of C1 X0 s(t)`` per cell (paper Eqs. 6-7), shape (C,)."""
        cells, t0, dur, frac, amp = self._pulses[q]
        tau = t - t0
        on = (tau >= 0) & (tau <= dur)            # pulse_shape is zero outside its window
        if not on.any():
            return np.zeros(self.topology.n_cells)
        w = amp[on] * x0[cells[on]] * pulse_shape(t, t0[on], dur[on], frac[on])
        return np.bincount(cells[on], weights=w, minlength=self.topology.n_cells)

    # ------------------------------------------------------------------ right-hand side
    def _flow(self, t: float, y: np.ndarray, seg: Switches, out: np.ndarray):
        """The unconstrained rates ``(-grad E, X0 rates)`` into ``out`` (size,); returns the
        energy state."""
        A0, P0 = self.references(y, seg)
        st = self.energy.evaluate(self.positions(t, y), A0, P0)
        self._rates(t, st, self._rate_plan(seg), out)
        return st

    def _rate_plan(self, seg: Switches) -> tuple:
        """The reference blocks that evolve in segment ``seg``, each as ``(block, which,
        act nu, act m, X0_init, quantity, has pulses)`` (``which`` 0 for ``A0``, 1 for
        ``P0``; ``act`` 1 where the activity is on, else 0)."""
        lay, pr = self.layout, self.protocol
        act = 1.0 if seg.active else 0.0
        return tuple((blk, k, act * nu, act * m, x0, q, bool(len(self._pulses[q][0])))
                     for k, (evolve, blk, q, nu, m, x0) in enumerate((
                         (lay.evolve_A0, lay.A0, "A", pr.nu_A, pr.m_A, self.A0_init),
                         (lay.evolve_P0, lay.P0, "P", pr.nu_P, pr.m_P, self.P0_init)))
                     if evolve)

    def _rates(self, t: float, st, plan: tuple, out: np.ndarray) -> None:
        """The forces ``-grad E`` of the free vertices and the rates of the evolving references
        (the blocks of ``plan``, :meth:`_rate_plan`) from the energy state ``st``, into
        ``out``."""
        grad = st.gradient if self._all_free else st.gradient[self.tissue.free]
        np.negative(grad.reshape(-1), out=out[self.layout.positions])
        # X0 rates nu (X - X0) + pulses + m X0_init (paper Eqs. 4-7), the terms that vanish
        # left out (sweeps run plasticity without pulses or expansion)
        for blk, k, nu, m, x0, q, pulses in plan:
            residual = st.perimeter_residual if k else st.area_residual
            rate = np.multiply(residual, nu, out=out[blk])
            if pulses:
                rate += self._pulse_rates(t, q, x0)
            if m != 0.0:
                rate += m * x0

    def evaluate(self, t: float, y: np.ndarray, seg: Switches, out: np.ndarray):
        """``dy/dt`` into ``out`` (size,), with the constraint's multipliers added on a
        constrained space (:mod:`vertexpulse.model.constraint`); returns the energy state
        (``EnergyState``) it was computed from."""
        st = self._flow(t, y, seg, out)
        if self.constraint is not None:
            lay = self.layout
            self.constraint.constrain(y[lay.positions].reshape(-1, 3),
                                      out[lay.positions].reshape(-1, 3), seg.stabilisation)
        return st

    def evaluator(self, seg: Switches):
        """:meth:`evaluate` for segment ``seg`` as ``f(t, y, out)``, with what does not change
        in the segment bound once: a solver's right-hand side (the same numbers bit for bit).

        On the compiled kernels (:meth:`~vertexpulse.physics.VertexEnergy.bound`) the energy
        state it returns is the same object at every call, its arrays overwritten by the next
        call (a solver keeps only its last evaluation); on the numpy path, where ``evaluate`` is
        replaced (a subclass, an instance attribute), and for a ``y`` that is not a
        C-contiguous float64 array, it is :meth:`evaluate` itself.
        """
        bound = self.energy.bound()
        if bound is None or "evaluate" in vars(self) or \
                type(self).evaluate is not VertexModel.evaluate:
            return lambda t, y, out: self.evaluate(t, y, seg, out)
        lay, plan, rates = self.layout, self._rate_plan(seg), self._rates
        pos, shape = lay.positions, (-1, lay.dim)
        A0c = None if lay.evolve_A0 else bound.per_cell(seg.A0)
        P0c = None if lay.evolve_P0 else bound.per_cell(seg.P0)
        A0s, P0s = lay.A0, lay.P0
        all_free, positions, constraint = self._all_free, self.positions, self.constraint
        f64 = np.dtype(np.float64)

        def f(t, y, out):
            if not (type(y) is np.ndarray and y.dtype == f64 and y.flags.c_contiguous):
                return self.evaluate(t, y, seg, out)
            r = y[pos].reshape(shape) if all_free else positions(t, y)
            st = bound(r, y[A0s] if A0c is None else A0c, y[P0s] if P0c is None else P0c)
            rates(t, st, plan, out)
            if constraint is not None:
                constraint.constrain(y[pos].reshape(-1, 3), out[pos].reshape(-1, 3),
                                     seg.stabilisation)
            return st
        return f

    def rhs(self, t: float, y: np.ndarray, seg: Switches | None = None,
            out: np.ndarray | None = None) -> np.ndarray:
        """``dy/dt`` at ``(t, y)`` in segment ``seg`` (default: the switches in force at ``t``),
        shape (size,)."""
        if out is None:
            out = np.empty(self.layout.size)
        self.evaluate(t, y, self._seg(t, seg), out)
        return out

    def multipliers(self, t: float, y: np.ndarray, seg: Switches | None = None) -> np.ndarray:
        """``lambda`` (Vf,) consistent with state ``y`` (the ODE layout); constrained only."""
        f = np.empty(self.layout.size)
        seg = self._seg(t, seg)
        self._flow(t, y, seg, f)
        lay = self.layout
        return self.constraint.constrain(y[lay.positions].reshape(-1, 3),
                                         f[lay.positions].reshape(-1, 3), seg.stabilisation)

    # ------------------------------------------------------------------ Jacobian
    @cached_property
    def _jacobian_index(self) -> tuple[np.ndarray, np.ndarray, int]:
        """Rows and columns of every contribution to ``df/dy`` (-1: dropped) and how many of
        them come from the Hessian; built at the first use (half of building a model on 494
        cells, and GMRES with difference-quotient products never needs it)."""
        lay = self.layout
        topo = self.topology
        dof = lay.vertex_dof
        hr, hc = self.energy.hessian_positions()
        # a negative position is a dropped contribution (and must not index dof from the end)
        rows = [np.where(hr >= 0, dof[np.maximum(hr, 0)], -1)]
        cols = [np.where(hc >= 0, dof[np.maximum(hc, 0)], -1)]
        cv = topo.corner_vertex
        dim = lay.dim
        cdof = dof[(dim * cv[:, None] + np.arange(dim)).ravel()]             # (dim K,)
        ccell = np.repeat(topo.corner_cell, dim)
        for evolve, blk in ((lay.evolve_A0, lay.A0), (lay.evolve_P0, lay.P0)):
            if not evolve:
                continue
            # d rdot / d X0  (column X0_c, rows of the cell's corner dofs)
            rows.append(cdof)
            cols.append(blk.start + ccell)
            # d X0dot / d r  (row X0_c)
            rows.append(blk.start + ccell)
            cols.append(cdof)
            # d X0dot / d X0 (diagonal)
            d = blk.start + np.arange(topo.n_cells)
            rows.append(d)
            cols.append(d)
        return np.concatenate(rows), np.concatenate(cols), len(hr)

    @cached_property
    def assembler(self) -> CSCAssembler:
        """The CSC assembler of ``df/dy`` (:attr:`jacobian_pattern`), built at its first use:
        runs with GMRES and difference-quotient products (the default solver, the sweeps) never
        assemble a Jacobian."""
        rows, cols, _ = self._jacobian_index
        return CSCAssembler(rows, cols, (self.layout.size,) * 2)

    @property
    def jacobian_pattern(self):
        """Sparsity pattern of ``df/dy`` (scipy CSC) of the unconstrained flow."""
        return self.assembler.pattern

    def jacobian_values(self, t: float, y: np.ndarray, seg: Switches | None = None
                        ) -> np.ndarray:
        """Values of the Jacobian contributions of the unconstrained flow (before summation
        into CSC slots).

        Notes
        -----
        ``d rdot/dr = -H``; ``d rdot_v/dA0_c = K_A dA_c/dr_v``; ``d rdot_v/dP0_c = K_P dP_c/dr_v``;
        ``d A0dot_c/dr_v = nu_A dA_c/dr_v``; ``d A0dot_c/dA0_c = -nu_A`` (and the same for P0);
        ``-H`` straight from the energy.
        """
        return self._jacobian_values(t, y, self._seg(t, seg))[0]

    def _jacobian_values(self, t: float, y: np.ndarray, seg: Switches):
        """:meth:`jacobian_values` and the energy state it was computed from."""
        lay = self.layout
        pr = self.protocol
        A0, P0 = self.references(y, seg)
        st = self.energy.evaluate(self.positions(t, y), A0, P0)
        rows, _, n_h = self._jacobian_index
        buf = np.empty(len(rows))
        self.energy.hessian_values(st, out=buf[:n_h], scale=-1.0)
        act = 1.0 if seg.active else 0.0
        cell = self.topology.corner_cell
        g = st.geometry
        i = n_h
        dim = lay.dim
        K2, C = dim * self.topology.n_corners, self.topology.n_cells
        for evolve, grad, k, nu in ((lay.evolve_A0, g.grad_area, self.energy.K_A, pr.nu_A),
                                    (lay.evolve_P0, g.grad_perimeter, self.energy.K_P, pr.nu_P)):
            if not evolve:
                continue
            buf[i:i + K2].reshape(-1, dim)[:] = k[cell][:, None] * grad
            buf[i + K2:i + 2 * K2] = (act * nu) * grad.ravel()
            buf[i + 2 * K2:i + 2 * K2 + C] = -act * nu
            i += 2 * K2 + C
        return buf, st

    def jacobian(self, t: float, y: np.ndarray, seg: Switches | None = None,
                 out: np.ndarray | None = None) -> np.ndarray:
        """CSC data of ``df/dy`` in the order of :attr:`jacobian_pattern`, shape (nnz,)."""
        return self.assembler.data(self.jacobian_values(t, y, seg), out)

    def jacobian_matrix(self, t: float, y: np.ndarray, seg: Switches | None = None):
        """``df/dy`` as ``scipy.sparse.csc_matrix``."""
        return self.assembler.matrix(self.jacobian_values(t, y, seg))

    def jtimes_setup(self, t: float, y: np.ndarray, seg: Switches | None = None,
                     state=None) -> JTimesCoefficients:
        """The geometry and per-corner coefficients of the Jacobian at ``(t, y)``, for
        :meth:`jtimes` (``state``: the energy state at ``(t, y)`` when the caller kept it).
        Planar spaces only (the products use complex arithmetic)."""
        if self.constraint is not None or self.layout.dim != 2:
            raise NotImplementedError("exact Jacobian-vector products are planar only; on the "
                                      "sphere use solver.jtimes = 'dq'")
        seg = self._seg(t, seg)
        st = state
        if st is None:
            A0, P0 = self.references(y, seg)
            st = self.energy.evaluate(self.positions(t, y), A0, P0)
        if self.energy.kernels == "numba":
            return JTimesCoefficients(None, None, None, None, None, None, seg.active, st)
        g = st.geometry
        topo = self.topology
        cell = topo.corner_cell
        tension = np.take(self.energy.K_P * st.perimeter_residual, cell) \
            + self.energy.line_tension
        u = g.unit
        c = tension / g.length
        K_A = self.energy.K_A
        return JTimesCoefficients(
            ga=g.grad_area[:, 0] + 1j * g.grad_area[:, 1],
            gp=g.grad_perimeter[:, 0] + 1j * g.grad_perimeter[:, 1],
            sa=-0.5j * np.take(K_A * st.area_residual, cell),       # (K_A (A - A0) / 2) R
            mxx=c * (1 - u[:, 0] ** 2), mxy=-c * u[:, 0] * u[:, 1], myy=c * (1 - u[:, 1] ** 2),
            active=seg.active)

    def jtimes(self, jv: JTimesCoefficients, v: np.ndarray,
               out: np.ndarray | None = None) -> np.ndarray:
        """Exact Jacobian-vector product ``(df/dy) v`` at the state of :meth:`jtimes_setup`,
        without assembling the Jacobian.

        Notes
        -----
        With corner displacements ``d_i`` (``v`` at each corner's vertex), ``dA_c = sum g_A.d``,
        ``dP_c = sum g_P.d``: ``(H v)_i = K_A g_A dA_c + K_P g_P dP_c + (K_A (A - A0) / 2)
        R(d_{i+1} - d_{i-1}) + M_i (d_i - d_{i+1}) + M_{i-1} (d_i - d_{i-1})``, with
        ``M_i = t_i (I - u_i u_i^T) / l_i`` and ``R(x, y) = (y, -x)``; ``rdot`` gets ``-H v``
        plus ``K_A g_A vA0_c + K_P g_P vP0_c``, and ``X0dot`` gets ``nu (dX_c - vX0_c)``
        (see :meth:`jacobian_values`). Vectors are complex numbers ``x + iy``.
        """
        lay, topo, en = self.layout, self.topology, self.energy
        if out is None:
            out = np.empty(lay.size)
        if jv.state is not None:
            return self._jtimes_compiled(jv, v, out)
        cv, nxt, prv, cell = topo.corner_vertex, topo.corner_next, topo.corner_prev, \
            topo.corner_cell
        vp = np.ascontiguousarray(v[lay.positions])
        if self._all_free:
            vz = vp.view(complex)
        else:
            vz = np.zeros(topo.n_vertices, complex)
            vz[self.tissue.free] = vp.view(complex)
        d = np.take(vz, cv)
        dn, dp = np.take(d, nxt), np.take(d, prv)
        ga, gp = jv.ga, jv.gp
        starts = topo.cell_offsets[:-1]
        dA = np.add.reduceat((ga.conj() * d).real, starts)
        dP = np.add.reduceat((gp.conj() * d).real, starts)
        dd = d - dn
        m_dd = (jv.mxx * dd.real + jv.mxy * dd.imag) + 1j * (jv.mxy * dd.real + jv.myy * dd.imag)
        coef_a = en.K_A * dA
        coef_p = en.K_P * dP
        pr = self.protocol
        act = 1.0 if jv.active else 0.0
        if lay.evolve_A0:
            coef_a = coef_a - en.K_A * v[lay.A0]
            out[lay.A0] = act * pr.nu_A * (dA - v[lay.A0])
        if lay.evolve_P0:
            coef_p = coef_p - en.K_P * v[lay.P0]
            out[lay.P0] = act * pr.nu_P * (dP - v[lay.P0])
        hv = (np.take(coef_a, cell) * ga + np.take(coef_p, cell) * gp + jv.sa * (dn - dp)
              + m_dd - np.take(m_dd, prv))
        V = topo.n_vertices
        res = np.empty((V, 2))
        res[:, 0] = np.bincount(cv, weights=-hv.real, minlength=V)
        res[:, 1] = np.bincount(cv, weights=-hv.imag, minlength=V)
        out[lay.positions] = (res if self._all_free else res[self.tissue.free]).ravel()
        return out

    def _jtimes_compiled(self, jv: JTimesCoefficients, v: np.ndarray, out: np.ndarray):
        """:meth:`jtimes` by :func:`vertexpulse.physics.kernels.planar_hessian_vector` (the same
        formula, one compiled pass over the cells)."""
        lay, topo, en, st = self.layout, self.topology, self.energy, jv.state
        g = st.geometry
        V, C = topo.n_vertices, topo.n_cells
        cv, offsets, zeros = self._jv_index
        vp = v[lay.positions].reshape(-1, 2)
        if self._all_free:
            vz = np.ascontiguousarray(vp)
        else:
            vz = np.zeros((V, 2))
            vz[self.tissue.free] = vp
        vA0 = np.ascontiguousarray(v[lay.A0]) if lay.evolve_A0 else zeros
        vP0 = np.ascontiguousarray(v[lay.P0]) if lay.evolve_P0 else zeros
        hv, dA, dP = np.empty((V, 2)), np.empty(C), np.empty(C)
        en.compiled_kernel("planar_hessian_vector")(
            vz, cv, offsets, *en.moduli_arrays(),
            st.area_residual, st.perimeter_residual, g.unit, g.length, g.grad_area,
            g.grad_perimeter, vA0, vP0, hv, dA, dP)
        pr = self.protocol
        act = 1.0 if jv.active else 0.0
        if lay.evolve_A0:
            out[lay.A0] = act * pr.nu_A * (dA - v[lay.A0])
        if lay.evolve_P0:
            out[lay.P0] = act * pr.nu_P * (dP - v[lay.P0])
        out[lay.positions] = -(hv if self._all_free else hv[self.tissue.free]).ravel()
        return out

    # ------------------------------------------------------------------ DAE (constrained)
    def _need_constraint(self, error: type[Exception] = TypeError):
        """The constraint; without one, the DAE methods raise ``TypeError`` and the DAE
        properties ``AttributeError`` (so that a planar model is no
        :class:`~vertexpulse.model.DAEModel`)."""
        if self.constraint is None:
            raise error("the differential-algebraic form needs a constrained model (a "
                        f"tissue on a sphere), got one on {self.tissue.space!r}")
        return self.constraint

    @property
    def dae_size(self) -> int:
        """Number of DAE unknowns (ODE state and multipliers)."""
        self._need_constraint(AttributeError)
        return self.dae_layout.size

    @property
    def algebraic_indices(self) -> np.ndarray:
        """The multipliers' indices in the DAE unknowns."""
        self._need_constraint(AttributeError)
        return np.arange(self.dae_layout.multipliers.start, self.dae_layout.multipliers.stop)

    def dae_atol(self, atol: float, stabilisation: float) -> np.ndarray:
        """Absolute tolerances of the DAE unknowns: :meth:`atol` on the ODE part, the
        constraint's multiplier tolerance on the multipliers."""
        c = self._need_constraint()
        return self._atol(self.dae_layout, atol, c.multiplier_atol(atol, stabilisation))

    def ode_state(self, Y: np.ndarray) -> np.ndarray:
        """The ODE state in the DAE unknowns ``Y`` (a copy)."""
        return np.array(Y[: self.layout.size])

    def consistent_state(self, t: float, y: np.ndarray, seg: Switches | None = None
                         ) -> tuple[np.ndarray, np.ndarray, int]:
        """IDA's ``(Y, Y')`` at ``(t, y)``: the multipliers of Eq. (2) and the velocities of
        Eq. (1) (``lambda' = 0``), so that ``F(t, Y, Y') = 0``; and the number of right-hand
        side evaluations that took (2: velocities, multipliers)."""
        self._need_constraint()
        seg = self._seg(t, seg)
        dl = self.dae_layout
        n = self.layout.size
        y = np.asarray(y, dtype=float)
        if y.shape != (n,):
            raise ValueError(f"state of shape {y.shape} does not match the layout "
                             f"{self.layout.describe()} (size {n})")
        Y = np.zeros(dl.size)
        Y[:n] = y
        Yp = np.zeros(dl.size)
        Yp[:n] = self.rhs(t, y, seg)
        Y[dl.multipliers] = self.multipliers(t, y, seg)
        return Y, Yp, 2

    def evaluate_residual(self, t: float, Y: np.ndarray, Yp: np.ndarray, seg: Switches,
                          out: np.ndarray):
        """``F(t, Y, Y')`` (:meth:`SphereConstraint.residual`) into ``out`` (dae size,); returns
        the energy state it was computed from."""
        c = self._need_constraint()
        n = self.layout.size
        st = self._flow(t, Y[:n], seg, out[:n])          # unconstrained: -grad E, X0 rates
        c.residual(self.dae_layout, n, Y, Yp, seg.stabilisation, out)
        return st

    def residual(self, t: float, Y: np.ndarray, Yp: np.ndarray, seg: Switches | None = None,
                 out: np.ndarray | None = None) -> np.ndarray:
        """``F(t, Y, Y')`` in segment ``seg`` (default: the switches in force at ``t``), shape
        (dae size,)."""
        self._need_constraint()
        if out is None:
            out = np.empty(self.dae_layout.size)
        self.evaluate_residual(t, Y, Yp, self._seg(t, seg), out)
        return out

    @property
    def residual_pattern(self):
        """Sparsity pattern of IDA's iteration matrix (scipy CSC)."""
        self._need_constraint(AttributeError)
        return self.residual_assembler.pattern

    def residual_jacobian_values(self, t: float, Y: np.ndarray, Yp: np.ndarray, cj: float,
                                 seg: Switches | None = None) -> np.ndarray:
        """Contributions to ``dF/dY + c_j dF/dY'`` in the order of the pattern
        (:meth:`SphereConstraint.residual_jacobian_values`)."""
        c = self._need_constraint()
        seg = self._seg(t, seg)
        n = self.layout.size
        jf, st = self._jacobian_values(t, Y[:n], seg)
        f = -(st.gradient if self._all_free else st.gradient[self.tissue.free])   # (Vf, 3)
        return c.residual_jacobian_values(self.dae_layout, n, Y, jf, f, cj, seg.stabilisation,
                                          self._lam_src)

    def residual_jacobian(self, t: float, Y: np.ndarray, Yp: np.ndarray, cj: float,
                          seg: Switches | None = None, out: np.ndarray | None = None
                          ) -> np.ndarray:
        """CSC data of ``dF/dY + c_j dF/dY'`` (order of :attr:`residual_pattern`)."""
        return self.residual_assembler.data(self.residual_jacobian_values(t, Y, Yp, cj, seg),
                                            out)

    def residual_jacobian_matrix(self, t: float, Y: np.ndarray, Yp: np.ndarray, cj: float,
                                 seg: Switches | None = None):
        """``dF/dY + c_j dF/dY'`` as ``scipy.sparse.csc_matrix``."""
        return self.residual_assembler.matrix(self.residual_jacobian_values(t, Y, Yp, cj, seg))

    # ------------------------------------------------------------------ DAE, bound once
    def _replaced(self, *names: str) -> bool:
        """Whether any of the methods ``names`` is replaced, on the instance or by a subclass
        (then the compiled paths that fuse them must not run)."""
        return any(n in vars(self) or getattr(type(self), n) is not getattr(VertexModel, n)
                   for n in names)

    #: the methods whose work :meth:`residual_evaluator` fuses into one compiled pass (a model
    #: that replaces any of them evaluates through :meth:`evaluate_residual`)
    _FUSED_RESIDUAL = ("evaluate_residual", "_flow", "_rates", "_rate_plan", "positions",
                       "references")
    #: and :meth:`residual_jacobian_evaluator`
    _FUSED_JACOBIAN = ("residual_jacobian", "residual_jacobian_values", "_jacobian_values",
                       "jacobian_values", "positions", "references")

    def _compiled_dae(self, kernel: str, fused: tuple):
        """The compiled DAE kernel ``kernel`` and a bound energy when the fused compiled path
        can run (numba kernels, the sphere's constraint, nothing of ``fused`` replaced), else
        None."""
        if type(self.constraint) is not SphereConstraint or self.layout.dim != 3 \
                or self._replaced(*fused):
            return None
        bound = self.energy.bound()
        fn = self.energy.compiled_kernel(kernel) if bound is not None else None
        return None if fn is None else (fn, bound)

    def _shared_positions(self, t: float, y: np.ndarray) -> np.ndarray:
        """:meth:`positions` into the model's own array (:class:`_PositionWriter`), overwritten
        by the next call: for callers that use them at once or copy them."""
        return self._writer(t, y)

    def _position_writer(self) -> "_PositionWriter":
        """``r(t, Y)``: all vertex positions (V, dim) for the unknowns ``Y``, what
        :meth:`positions` gives, written into one array of its own (:class:`_PositionWriter`).
        """
        return _PositionWriter(self.layout, self.tissue, self.motion, self._all_free,
                               self.energy)

    def _dae_blocks(self) -> np.ndarray:
        """Starts of the ``A0``, ``P0`` and multiplier blocks in the DAE unknowns (-1 for a
        reference that is no state), what the compiled DAE kernels take."""
        dl = self.dae_layout
        return np.array([dl.A0.start if dl.evolve_A0 else -1, dl.P0.start if dl.evolve_P0 else -1,
                         dl.multipliers.start], dtype=np.int64)

    def residual_evaluator(self, seg: Switches):
        """:meth:`evaluate_residual` for segment ``seg`` as ``F(t, Y, Yp, out)``, with what does
        not change in the segment bound once: IDA's residual (the same numbers bit for bit).

        On the compiled kernels the forces, the multipliers' terms, the constraint rows and the
        ``A0``/``P0`` rates with their pulses are one pass of
        :func:`~vertexpulse.physics.kernels.sphere_dae_residual` after the energy's
        (:class:`~vertexpulse.physics.energy.BoundEnergy`); the energy state it returns is the
        same object at every call, overwritten by the next (as :meth:`evaluator`'s). A model
        whose pulse rates are its own (``_pulse_rates`` replaced) has them added by the same
        pass. On the numpy path (``VERTEXPULSE_KERNELS=numpy``), where one of the fused methods
        is replaced, and for arrays that are not C-contiguous float64, it is
        :meth:`evaluate_residual` itself.
        """
        c = self._need_constraint()
        compiled = self._compiled_dae("sphere_dae_residual", self._FUSED_RESIDUAL)
        if compiled is None:
            return lambda t, Y, Yp, out: self.evaluate_residual(t, Y, Yp, seg, out)
        kernel, bound = compiled
        lay, pr = self.layout, self.protocol
        act = 1.0 if seg.active else 0.0
        own_pulses = self._replaced("_pulse_rates")
        has = [bool(len(self._pulses[q][0])) for q in "AP"]
        rates = np.array([[act * pr.nu_A, act * pr.m_A, float(has[0])],
                          [act * pr.nu_P, act * pr.m_P, float(has[1])]])
        x0 = np.ascontiguousarray(np.stack([self.A0_init, self.P0_init]), dtype=np.float64)
        pulse_q, pulse_cell, pulse_par = self._pulse_table(empty=own_pulses)
        pulses = np.zeros((2, self.topology.n_cells))
        blocks = self._dae_blocks()
        free = np.ascontiguousarray(self.tissue.free, dtype=np.intp)
        gamma, radius2 = float(seg.stabilisation), c.radius ** 2
        positions = self._position_writer()
        A0c = None if lay.evolve_A0 else bound.per_cell(seg.A0)
        P0c = None if lay.evolve_P0 else bound.per_cell(seg.P0)
        A0s, P0s = lay.A0, lay.P0
        own = [(q, k, x0[k]) for k, q in enumerate("AP") if own_pulses and has[k]
               and getattr(lay, f"evolve_{q}0")]
        pulse_rates = self._pulse_rates
        f64 = np.dtype(np.float64)

        def F(t, Y, Yp, out):
            if not (type(Y) is np.ndarray and Y.dtype == f64 and Y.flags.c_contiguous
                    and type(Yp) is np.ndarray and Yp.dtype == f64 and Yp.flags.c_contiguous
                    and type(out) is np.ndarray and out.dtype == f64
                    and out.flags.c_contiguous):
                return self.evaluate_residual(t, Y, Yp, seg, out)
            st = bound(positions(t, Y), Y[A0s] if A0c is None else A0c,
                       Y[P0s] if P0c is None else P0c)
            for q, k, x in own:
                pulses[k] = pulse_rates(t, q, x)
            kernel(t, Y, Yp, st.gradient, free, blocks, st.area_residual,
                   st.perimeter_residual, rates, x0, pulse_q, pulse_cell, pulse_par, pulses,
                   gamma, radius2, out)
            return st
        return F

    def _pulse_table(self, empty: bool = False):
        """The pulses as the compiled residual takes them: quantity (0: ``A0``, 1: ``P0``) and
        cell of each, shape (n_p,) int64, and ``t0``, ``dT``, ``phi``, ``C1`` of each, shape
        (n_p, 4); ``A`` pulses first, each quantity in the protocol's order (``empty``: none,
        for a model whose pulse rates are its own)."""
        rows = [] if empty else [(k, c, t0, d, f, a) for k, q in enumerate("AP")
                                 for c, t0, d, f, a in zip(*self._pulses[q])]
        q = np.array([r[0] for r in rows], dtype=np.int64)
        cell = np.array([r[1] for r in rows], dtype=np.int64)
        par = np.array([r[2:] for r in rows], dtype=np.float64).reshape(len(rows), 4)
        return q, cell, par

    def _dae_targets(self, dense: bool) -> tuple[np.ndarray | None, np.ndarray]:
        """The dense matrix's flat positions of the CSC entries (None unless ``dense``) and
        where each contribution of :attr:`residual_assembler` is summed (a CSC slot, or with
        ``dense`` a flat position; -1: dropped), shape (M,) intp; built once per model."""
        cache = self._dae_target_cache
        if dense not in cache:
            assembler = self.residual_assembler
            nnz, slot = assembler.nnz, assembler.slot
            flat = assembler.dense_positions() if dense else None
            dest = slot if flat is None else flat[np.minimum(slot, max(nnz - 1, 0))]
            cache[dense] = (flat, np.ascontiguousarray(np.where(slot < nnz, dest, -1),
                                                       dtype=np.intp))
        return cache[dense]

    def residual_jacobian_evaluator(self, seg: Switches, dense: bool = False):
        """:meth:`residual_jacobian` for segment ``seg`` as ``J(t, Y, Yp, cj, out)``, with what
        does not change in the segment bound once: IDA's Jacobian (the same numbers bit for
        bit).

        Parameters
        ----------
        seg : Switches
        dense : bool
            Write the dense matrix ``out`` (dae size, dae size) instead of the CSC data in the
            order of :attr:`residual_pattern` (nnz,). Entries outside the pattern are zeroed
            when ``out`` is not the array of the previous call, else left as they are (zero).

        Notes
        -----
        On the compiled kernels: the energy at ``Y`` (its own
        :class:`~vertexpulse.physics.energy.BoundEnergy`: the residual's last state stays as it
        was), its Hessian (:func:`~vertexpulse.physics.kernels.sphere_hessian_values`), then
        the flow's ``A0``/``P0`` blocks, the constraint's rows and the summation into ``out``
        in one pass (:func:`~vertexpulse.physics.kernels.sphere_dae_jacobian`): no contribution
        array, no ``numpy.add.at``, no scatter into the dense matrix. Otherwise (numpy path,
        a fused method replaced, arrays not C-contiguous float64) :meth:`residual_jacobian`,
        scattered into the dense matrix when ``dense``.
        """
        self._need_constraint()
        assembler = self.residual_assembler
        nnz = assembler.nnz
        flat, target = self._dae_targets(bool(dense))

        def fallback(t, Y, Yp, cj, out):
            data = self.residual_jacobian(t, Y, Yp, cj, seg)
            if not dense:
                out[:] = data
                return out
            out.fill(0.0)
            np.put(out, flat, data)
            return out

        compiled = self._compiled_dae("sphere_dae_jacobian", self._FUSED_JACOBIAN)
        if compiled is None:
            return fallback
        kernel, _ = compiled
        bound = self.energy.bound()
        lay, pr, en = self.layout, self.protocol, self.energy
        act = 1.0 if seg.active else 0.0
        nu = np.array([act * pr.nu_A, act * pr.nu_P])
        rows, _, n_h = self._jacobian_index
        jf = np.empty(len(rows))
        lam_src = np.ascontiguousarray(self._lam_src, dtype=np.intp)
        blocks = self._dae_blocks()
        free = np.ascontiguousarray(self.tissue.free, dtype=np.intp)
        corner_cell = np.ascontiguousarray(self.topology.corner_cell, dtype=np.intp)
        K_A, K_P, _ = en.moduli_arrays()
        gamma, n = float(seg.stabilisation), lay.size
        positions = self._position_writer()
        A0c = None if lay.evolve_A0 else bound.per_cell(seg.A0)
        P0c = None if lay.evolve_P0 else bound.per_cell(seg.P0)
        A0s, P0s = lay.A0, lay.P0
        hessian = jf[:n_h]
        last = [None]
        f64 = np.dtype(np.float64)
        shape = (nnz,) if flat is None else (self.dae_layout.size,) * 2

        def J(t, Y, Yp, cj, out):
            if not (type(Y) is np.ndarray and Y.dtype == f64 and Y.flags.c_contiguous
                    and type(out) is np.ndarray and out.dtype == f64 and out.shape == shape
                    and out.flags.c_contiguous):
                return fallback(t, Y, Yp, cj, out)
            st = bound(positions(t, Y), Y[A0s] if A0c is None else A0c,
                       Y[P0s] if P0c is None else P0c)
            en.hessian_values(st, out=hessian, scale=-1.0)
            g = st.geometry
            flat_out = out.reshape(-1)
            if out is not last[0]:
                flat_out.fill(0.0)
                last[0] = out
            kernel(Y, n_h, corner_cell, K_A, K_P, g.grad_area, g.grad_perimeter, st.gradient,
                   free, blocks, nu, n, float(cj), gamma, lam_src, target, jf, flat_out)
            return out
        return J

    # ------------------------------------------------------------------ health
    def _cid(self, c: int) -> int:
        """The id of model cell ``c`` in the caller's tissue (the tracked id in a replay)."""
        return int(c if self.cell_ids is None else self.cell_ids[c])

    def _vid(self, v: int) -> int:
        """The id of model vertex ``v`` in the caller's tissue."""
        return int(v if self.vertex_ids is None else self.vertex_ids[v])

    def _state_entry(self, i: int) -> str:
        """What state entry ``i`` is: a coordinate of a vertex, ``A0``/``P0`` of a cell or a
        multiplier of a vertex."""
        lay = self.layout
        if i < lay.positions.stop:
            v = int(self.tissue.free[i // lay.dim])
            return f"coordinate {'xyz'[i % lay.dim]} of vertex {self._vid(v)}"
        for name in ("A0", "P0"):
            sl = getattr(lay, name)
            if sl.start <= i < sl.stop:
                return f"{name} of cell {self._cid(i - sl.start)}"
        v = int(self.tissue.free[i - lay.multipliers.start])
        return f"the multiplier of vertex {self._vid(v)}"

    def check_state(self, t: float, y: np.ndarray, min_edge: float) -> str | None:
        """A message naming what broke at ``(t, y)``, or None when the tissue is healthy.

        Checks, in order: non-finite state (naming the vertex or cell of the first such entry);
        a cell whose signed area is not positive (inverted); an edge shorter than ``min_edge``
        (collapsing). With the compiled kernels on the plane, the smallest area and edge come
        from one pass (:meth:`~vertexpulse.physics.VertexEnergy.extremes`, 15 us on 494 cells
        against 118 us for the whole geometry); the geometry is computed, and decides, only where
        either lies within round-off (1e-10 relative) of its threshold or beyond it.
        """
        if not np.all(np.isfinite(y)):
            i = int(np.flatnonzero(~np.isfinite(y))[0])
            return f"{self._state_entry(i)} (state entry {i}) became NaN or infinite at t = {t:.6g}"
        lay = self.layout
        for evolve, blk, name in ((lay.evolve_A0, lay.A0, "A0"), (lay.evolve_P0, lay.P0, "P0")):
            if evolve:
                x = y[blk]
                if x.size and not x.min() > 0:
                    c = int(np.argmin(x))
                    return (f"the reference {name} of cell {self._cid(c)} reached {x[c]:.3g} at "
                            f"t = {t:.6g}: a reference area or perimeter must stay positive "
                            f"(the pulses, plasticity or expansion drive it through zero: a "
                            f"smaller pulse amplitude or rate)")
        r = self.positions(t, y)
        ext = self.energy.extremes(r)
        if ext is not None and ext[0] > 1e-10 * ext[4] and ext[2] > min_edge * (1 + 1e-10):
            return None         # healthy, clear of both thresholds beyond round-off
        g = self.geometry(r)
        if (g.area <= 0).any():
            c = int(np.argmin(g.area))
            return f"cell {self._cid(c)} inverted (area {g.area[c]:.3g}) at t = {t:.6g}"
        k = int(np.argmin(g.length))
        if g.length[k] < min_edge:
            a = self._vid(self.topology.corner_vertex[k])
            b = self._vid(self.topology.corner_vertex[self.topology.corner_next[k]])
            return (f"edge between vertices {a} and {b} of cell "
                    f"{self._cid(self.topology.corner_cell[k])} shrank to {g.length[k]:.3g} at "
                    f"t = {t:.6g}; no T1 transition swaps it (T1 transitions are off, or the edge "
                    f"is on the border or has a prescribed or non-three-fold end)")
        return None

    def locate_failure(self, t: float, y: np.ndarray, seg: Switches | None = None) -> str:
        """Where a run that failed at ``(t, y)`` (a solver error, an energy rise) is worst:
        the vertex that moves fastest and the cell of smallest area relative to its reference
        ``A0``, as one phrase for the failure message.

        Parameters
        ----------
        t : float
        y : ndarray of shape (size,)
            The last state the solver reached.
        seg : Switches, optional
        """
        bad = self.check_state(t, y, 0.0)
        if bad is not None:
            return bad
        r = self.positions(t, y)
        g = self.geometry(r)
        A0, _ = self.references(y, self._seg(t, seg))
        c = int(np.argmin(g.area / A0))
        msg = f"cell {self._cid(c)} is the most compressed (area/A0 = {g.area[c] / A0[c]:.3g})"
        try:
            rate = self.layout.free_positions(self.rhs(t, y, seg))
        except (ArithmeticError, ValueError):
            return msg
        speed = np.sqrt(np.einsum("ij,ij->i", rate, rate))
        if speed.size and np.all(np.isfinite(speed)):
            k = int(np.argmax(speed))
            msg += (f", vertex {self._vid(int(self.tissue.free[k]))} the fastest "
                    f"(|dr/dt| = {speed[k]:.3g})")
        return msg + f" at t = {t:.6g}"
