"""The right-hand side of the vertex-model ODE and its exact sparse Jacobian.

.. math::

    \\dot r_v = -\\partial E / \\partial r_v \\quad (\\text{paper Eq. 2}),\\\\
    \\dot A_{0c} = -\\nu_A (A_{0c} - A_c) + f_{A,c}(t) + m_A A_{0c}(0)
        \\quad (\\text{Eqs. 4, 6}),\\\\
    \\dot P_{0c} = -\\nu_P (P_{0c} - P_c) + f_{P,c}(t) + m_P P_{0c}(0) \\quad (\\text{Eqs. 5, 7}).

Plasticity and expansion act from ``t_relax`` on; the step activity sets ``A0``/``P0`` of the target
cells at ``t_relax``. The model is smooth inside a *segment* between breakpoints; the driver calls
:meth:`VertexModel.begin_segment` at the start of each one (see :mod:`vertexpulse.driver`).
"""

from __future__ import annotations

import numpy as np

from vertexpulse.physics.activity import PrescribedMotion, Protocol, pulse_shape
from vertexpulse.physics.energy import VertexEnergy
from vertexpulse.model.layout import StateLayout
from vertexpulse.physics.sparse import CSCAssembler
from vertexpulse.tissue.tissue import Tissue

__all__ = ["VertexModel"]


class VertexModel:
    """Right-hand side ``f(t, y)`` and Jacobian ``df/dy`` on one tissue and protocol.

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
    """

    def __init__(self, tissue: Tissue, energy: VertexEnergy, protocol: Protocol,
                 motion: PrescribedMotion | None = None, A0_init=None, P0_init=None):
        self.tissue = tissue
        self.energy = energy
        self.protocol = protocol
        self.motion = motion
        topo = tissue.topology
        self.topology = topo
        g0 = self.geometry(tissue.vertices)
        self.A0_init = g0.area.copy() if A0_init is None else np.asarray(A0_init, float).copy()
        self.P0_init = g0.perimeter.copy() if P0_init is None else np.asarray(P0_init, float).copy()
        self.layout = StateLayout(tissue.n_vertices, tissue.free, tissue.n_cells,
                                  protocol.evolve_A0, protocol.evolve_P0, tissue.space.dim)
        self._r = np.array(tissue.vertices, dtype=float)
        self._all_free = len(tissue.free) == tissue.n_vertices
        self._targets = np.asarray(protocol.target_cells, dtype=np.int64)
        # per quantity: cells, start, duration, fraction, amplitude of its pulses, as arrays
        self._pulses = {}
        for q in "AP":
            ps = [p for p in protocol.pulses if p.quantity == q]
            self._pulses[q] = (np.array([p.cell for p in ps], dtype=np.int64),
                               *(np.array([getattr(p, a) for p in ps], dtype=float)
                                 for a in ("t0", "duration", "fraction", "amplitude")))
        self._active = False
        self.gradient_flow = True
        #: ids that error messages use for the model's cells and vertices (a model built on
        #: part of a bigger tissue names them as that tissue does); None: the model's own
        self.cell_ids: np.ndarray | None = None
        self.vertex_ids: np.ndarray | None = None
        #: keep the last RHS state for :meth:`jtimes_setup` (the solver switches it on)
        self.keep_last_state = False
        self.last_energy = np.nan
        self.last_min_area = np.inf
        self.last_min_edge = np.inf
        self._A0_const = self.A0_init.copy()
        self._P0_const = self.P0_init.copy()
        self._build_jacobian_pattern()
        self.n_rhs = 0
        self.n_jac = 0

    #: whether the positions are held to a manifold (see :meth:`project`)
    constrained = False

    def geometry(self, r: np.ndarray):
        """Cell geometry (areas, perimeters, edge lengths, ...) for all vertex positions ``r``
        (V, dim)."""
        from vertexpulse.space.polygon import polygon_geometry

        return polygon_geometry(self.tissue.corner_positions(r), self.topology)

    def project(self, y: np.ndarray) -> np.ndarray:
        """The state ``y`` moved onto the model's constraint manifold (a copy); the plane has
        none, so this is a copy of ``y``."""
        return np.array(y, dtype=float)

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

    def begin_segment(self, t_start: float, t_end: float, y: np.ndarray) -> np.ndarray:
        """Set the segment's switches and apply the jumps that happen at ``t_start``.

        Returns
        -------
        ndarray
            The state after the jump (a copy).
        """
        pr = self.protocol
        self._active = 0.5 * (t_start + t_end) >= pr.t_relax
        y = np.array(y, dtype=float)
        tg = self._targets
        step_now = self._active and pr.has_step
        A0, P0 = self.constant_references(np.inf if self._active else -np.inf)
        self._A0_const, self._P0_const = A0, P0
        evolving = self._active and bool(pr.nu_A or pr.nu_P or pr.m_A or pr.m_P)
        pulsing = any(p.t0 < t_end and p.t0 + p.duration > t_start for p in pr.pulses)
        self.gradient_flow = not (evolving or pulsing or self.motion is not None)
        lay = self.layout
        if step_now and np.isclose(t_start, pr.t_relax, rtol=0, atol=1e-12):
            if lay.evolve_A0 and pr.alpha_A:
                y[lay.A0][tg] = A0[tg]
            if lay.evolve_P0 and pr.alpha_P:
                y[lay.P0][tg] = P0[tg]
        return y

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

    def shape(self, r: np.ndarray, method: str = "area") -> np.ndarray:
        """Anisotropy ``b/a`` of every cell for vertex positions ``r`` (V, dim), shape (C,)."""
        from vertexpulse.physics.shape import anisotropy

        return anisotropy(self.tissue.corner_positions(r), self.topology, method)

    def max_hessian_eigenvalue(self, t: float, y: np.ndarray, tol: float = 1e-3) -> float:
        """Largest eigenvalue of the Hessian of E over the free positions at ``(t, y)``.

        A few Lanczos iterations (``scipy.sparse.linalg.eigsh``); explicit Euler on the gradient
        flow is stable for ``dt < 2 / lambda_max``.
        """
        import scipy.sparse.linalg as sla

        n = self.layout.positions.stop
        hess = -self.jacobian_matrix(t, y)[:n, :n]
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
        is free, else a buffer reused by the next call: copy it to keep it)."""
        if self._all_free:
            return self.layout.free_positions(y)
        r = self._r
        r[self.tissue.free] = self.layout.free_positions(y)
        if self.motion is not None:
            r[self.tissue.prescribed] = self.motion(t)
        return r

    def references(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``A0`` and ``P0`` in force for state ``y`` in the current segment, shape (C,) each."""
        lay = self.layout
        A0 = y[lay.A0] if lay.evolve_A0 else self._A0_const
        P0 = y[lay.P0] if lay.evolve_P0 else self._P0_const
        return A0, P0

    def _pulse_rates(self, t, q, x0):
        """``f_q(t) = sum over pulses of C1 X0 s(t)`` per cell (paper Eqs. 6-7), shape (C,)."""
        cells, t0, dur, frac, amp = self._pulses[q]
        if not len(cells):
            return np.zeros(self.topology.n_cells)
        w = amp * x0[cells] * pulse_shape(t, t0, dur, frac)
        return np.bincount(cells, weights=w, minlength=self.topology.n_cells)

    # ------------------------------------------------------------------ right-hand side
    def rhs(self, t: float, y: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``dy/dt``, shape (size,)."""
        self.n_rhs += 1
        lay = self.layout
        A0, P0 = self.references(y)
        st = self.energy.evaluate(self.positions(t, y), A0, P0)
        if out is None:
            out = np.empty(lay.size)
        grad = st.gradient if self._all_free else st.gradient[self.tissue.free]
        np.negative(grad.reshape(-1), out=out[lay.positions])
        pr = self.protocol
        act = 1.0 if self._active else 0.0
        if lay.evolve_A0:
            out[lay.A0] = (act * pr.nu_A * st.area_residual
                           + self._pulse_rates(t, "A", self.A0_init)
                           + act * pr.m_A * self.A0_init)
        if lay.evolve_P0:
            out[lay.P0] = (act * pr.nu_P * st.perimeter_residual
                           + self._pulse_rates(t, "P", self.P0_init)
                           + act * pr.m_P * self.P0_init)
        self.last_energy = st.energy
        if self.keep_last_state:
            self._last = (t, y.copy(), st)
        self.last_min_area = float(st.geometry.area.min())
        self.last_min_edge = float(st.geometry.length.min())
        return out

    # ------------------------------------------------------------------ Jacobian
    def _build_jacobian_pattern(self):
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
        self._n_hess = len(hr)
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
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        self._jac_rows, self._jac_cols = rows, cols
        self.assembler = CSCAssembler(rows, cols, (lay.size, lay.size))
        self._jac_buffer = np.empty(len(rows))

    @property
    def jacobian_pattern(self):
        """Sparsity pattern of ``df/dy`` (scipy CSC)."""
        return self.assembler.pattern

    def jacobian_values(self, t: float, y: np.ndarray) -> np.ndarray:
        """Values of the Jacobian contributions (before summation into CSC slots).

        Notes
        -----
        ``d rdot/dr = -H``; ``d rdot_v/dA0_c = K_A dA_c/dr_v``; ``d rdot_v/dP0_c = K_P dP_c/dr_v``;
        ``d A0dot_c/dr_v = nu_A dA_c/dr_v``; ``d A0dot_c/dA0_c = -nu_A`` (and the same for P0).
        The contributions are written into one buffer kept between calls (the assembler copies
        them into the CSC data), ``-H`` straight from the energy.
        """
        return self._jacobian_values(t, y)[0]

    def _jacobian_values(self, t: float, y: np.ndarray):
        """:meth:`jacobian_values` and the energy state it was computed from."""
        self.n_jac += 1
        lay = self.layout
        pr = self.protocol
        A0, P0 = self.references(y)
        st = self.energy.evaluate(self.positions(t, y), A0, P0)
        buf = self._jac_buffer
        n_h = self._n_hess
        self.energy.hessian_values(st, out=buf[:n_h], scale=-1.0)
        act = 1.0 if self._active else 0.0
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

    def jacobian(self, t: float, y: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """CSC data of ``df/dy`` in the order of :attr:`jacobian_pattern`, shape (nnz,)."""
        return self.assembler.data(self.jacobian_values(t, y), out)

    def jacobian_matrix(self, t: float, y: np.ndarray):
        """``df/dy`` as ``scipy.sparse.csc_matrix``."""
        return self.assembler.matrix(self.jacobian_values(t, y))

    def jtimes_setup(self, t: float, y: np.ndarray) -> None:
        """Prepare :meth:`jtimes` at ``(t, y)``: the geometry and per-corner coefficients of the
        Jacobian there (reused from the last right-hand side when it was at the same state)."""
        last = getattr(self, "_last", None)
        if last is not None and last[0] == t and np.array_equal(last[1], y):
            st = last[2]
        else:
            A0, P0 = self.references(y)
            st = self.energy.evaluate(self.positions(t, y), A0, P0)
        g = st.geometry
        topo = self.topology
        cell = topo.corner_cell
        tension = np.take(self.energy.K_P * st.perimeter_residual, cell) \
            + self.energy.line_tension
        u = g.unit
        c = tension / g.length
        K_A = self.energy.K_A
        # per-corner coefficients; planar vectors as complex numbers x + iy
        self._jv = dict(
            ga=g.grad_area[:, 0] + 1j * g.grad_area[:, 1],
            gp=g.grad_perimeter[:, 0] + 1j * g.grad_perimeter[:, 1],
            sa=-0.5j * np.take(K_A * st.area_residual, cell),       # (K_A (A - A0) / 2) R
            mxx=c * (1 - u[:, 0] ** 2), mxy=-c * u[:, 0] * u[:, 1], myy=c * (1 - u[:, 1] ** 2))

    def jtimes(self, v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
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
        jv = self._jv
        lay, topo, en = self.layout, self.topology, self.energy
        if out is None:
            out = np.empty(lay.size)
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
        ga, gp = jv["ga"], jv["gp"]
        starts = topo.cell_offsets[:-1]
        dA = np.add.reduceat((ga.conj() * d).real, starts)
        dP = np.add.reduceat((gp.conj() * d).real, starts)
        dd = d - dn
        m_dd = (jv["mxx"] * dd.real + jv["mxy"] * dd.imag) \
            + 1j * (jv["mxy"] * dd.real + jv["myy"] * dd.imag)
        coef_a = en.K_A * dA
        coef_p = en.K_P * dP
        pr = self.protocol
        act = 1.0 if self._active else 0.0
        if lay.evolve_A0:
            coef_a = coef_a - en.K_A * v[lay.A0]
            out[lay.A0] = act * pr.nu_A * (dA - v[lay.A0])
        if lay.evolve_P0:
            coef_p = coef_p - en.K_P * v[lay.P0]
            out[lay.P0] = act * pr.nu_P * (dP - v[lay.P0])
        hv = (np.take(coef_a, cell) * ga + np.take(coef_p, cell) * gp + jv["sa"] * (dn - dp)
              + m_dd - np.take(m_dd, prv))
        V = topo.n_vertices
        res = np.empty((V, 2))
        res[:, 0] = np.bincount(cv, weights=-hv.real, minlength=V)
        res[:, 1] = np.bincount(cv, weights=-hv.imag, minlength=V)
        out[lay.positions] = (res if self._all_free else res[self.tissue.free]).ravel()
        return out

    # ------------------------------------------------------------------ health
    def quick_check(self, t: float, y: np.ndarray, min_edge: float) -> str | None:
        """Cheap health check after an accepted step: non-finite state, or the last right-hand
        side evaluation (at a state within one step of ``y``) saw an inverted cell or a
        collapsing edge; then :meth:`check_state` names the cell or edge at ``(t, y)``."""
        if not np.all(np.isfinite(y)) or self.last_min_area <= 0 or \
                self.last_min_edge < min_edge:
            return self.check_state(t, y, min_edge) or (
                f"the tissue broke between two steps near t = {t:.6g} (an inverted cell or a "
                "collapsing edge at a trial state)")
        return None

    def check_state(self, t: float, y: np.ndarray, min_edge: float) -> str | None:
        """A message naming what broke at ``(t, y)``, or None when the tissue is healthy.

        Checks, in order: non-finite state; a cell whose signed area is not positive (inverted);
        an edge shorter than ``min_edge`` (collapsing).
        """
        if not np.all(np.isfinite(y)):
            i = int(np.flatnonzero(~np.isfinite(y))[0])
            return f"state entry {i} became NaN or infinite at t = {t:.6g}"
        g = self.geometry(self.positions(t, y))

        def cid(c):
            return int(c if self.cell_ids is None else self.cell_ids[c])

        def vid(v):
            return int(v if self.vertex_ids is None else self.vertex_ids[v])

        if (g.area <= 0).any():
            c = int(np.argmin(g.area))
            return f"cell {cid(c)} inverted (area {g.area[c]:.3g}) at t = {t:.6g}"
        k = int(np.argmin(g.length))
        if g.length[k] < min_edge:
            a = vid(self.topology.corner_vertex[k])
            b = vid(self.topology.corner_vertex[self.topology.corner_next[k]])
            return (f"edge between vertices {a} and {b} of cell "
                    f"{cid(self.topology.corner_cell[k])} shrank to {g.length[k]:.3g} at "
                    f"t = {t:.6g}; the vertex model has no T1 transitions")
        return None
