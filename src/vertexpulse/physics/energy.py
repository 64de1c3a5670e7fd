"""The vertex-model energy, its exact gradient and its exact sparse Hessian.

.. math::

    E = \\frac{K_A}{2} \\sum_c (A_c - A_{0c})^2 + \\frac{K_P}{2} \\sum_c (P_c - P_{0c})^2
        + J \\sum_{\\langle ij \\rangle} l_{ij}

(paper Eq. 1). ``J`` counts each edge once (model note): it is carried per corner as a line
tension ``lambda_i = J / n_i``, where ``n_i`` is the number of cells (1 on a border, 2 inside)
sharing the edge that starts at corner ``i``, so ``J sum_edges l = sum_corners lambda_i l_i``.
``K_A`` and ``K_P`` may be given per cell.

The energy never asks which space it lives in: it works on corner positions from
:meth:`Tissue.corner_positions <vertexpulse.tissue.Tissue.corner_positions>`.

The gradient and the Hessian are the right-hand side and the Jacobian of the integration, so they
are written for speed: index arrays built once per topology, planar vectors as complex numbers,
chunks of whole cells that stay in the CPU cache, the Hessian's rank-one and local terms as
batched and BLAS matrix products (see ``benchmarks/bench_core.py`` and its README).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from vertexpulse.space.polygon import (
    ArrayPool,
    PolygonGeometry,
    _geometry_chunk,
    _GeometryOut,
    _Work,
    as_complex,
    as_pairs,
    corner_plan,
)
from vertexpulse.physics.sparse import CSCAssembler
from vertexpulse.tissue.tissue import Tissue

__all__ = ["VertexEnergy", "EnergyState", "cell_moduli"]


def cell_moduli(topology, K_A, K_P, J):
    """Per-cell moduli and per-corner line tension of the energy (paper Eq. 1).

    Parameters
    ----------
    topology : Topology
    K_A, K_P : float or array_like of shape (C,)
    J : float
        Line tension; each edge counts once, so it is carried per corner as ``J / n`` with ``n``
        the number of cells (1 on a border, 2 inside) sharing the corner's edge.

    Returns
    -------
    K_A, K_P : ndarray of shape (C,)
    J : float
    line_tension : ndarray of shape (K,)
    """
    C = topology.n_cells
    K_A = np.broadcast_to(np.asarray(K_A, dtype=float), (C,)).copy()
    K_P = np.broadcast_to(np.asarray(K_P, dtype=float), (C,)).copy()
    J = float(J)
    return K_A, K_P, J, J / topology.edges.corner_multiplicity


@dataclass(frozen=True, eq=False)
class EnergyState:
    """Energy, gradient and geometry at one configuration.

    Attributes
    ----------
    geometry : PolygonGeometry
    energy : float
    corner_gradient : ndarray of shape (K, 2)
        ``dE/dp_i`` per corner.
    gradient : ndarray of shape (V, 2)
        ``dE/dr_v`` per vertex (the force is minus this).
    area_residual, perimeter_residual : ndarray of shape (C,)
        ``A - A0`` and ``P - P0``.
    """

    geometry: PolygonGeometry
    energy: float
    corner_gradient: np.ndarray
    gradient: np.ndarray
    area_residual: np.ndarray
    perimeter_residual: np.ndarray


class VertexEnergy:
    """Vertex-model energy on one tissue topology.

    Parameters
    ----------
    tissue : Tissue
        Supplies the topology and the space (its positions are not used).
    K_A, K_P : float or ndarray of shape (C,)
        Area and perimeter moduli (per cell allowed).
    J : float
        Line tension, each edge counted once.

    Notes
    -----
    Everything that depends only on the topology (index arrays, the Hessian's positions, work
    buffers) is built once here, and the work is done in chunks of whole cells that stay in the
    CPU cache (:class:`~vertexpulse.geometry.CornerPlan`), so the cost per vertex does not grow
    with the tissue. Output arrays are recycled once nothing references them
    (:class:`~vertexpulse.geometry.ArrayPool`), so every returned array is still fresh; the work
    buffers and the pool make one object unsafe to evaluate from two threads at once.
    """

    #: Cells per block of the Hessian evaluation (a block's values stay in the L2 cache).
    HESSIAN_BLOCK = 512

    def __init__(self, tissue: Tissue, K_A=1.0, K_P=1.0, J=0.0):
        topo = tissue.topology
        self.tissue = tissue
        self.topology = topo
        self.K_A, self.K_P, self.J, self.line_tension = cell_moduli(topo, K_A, K_P, J)
        self._lambda_key = None
        plan = self._plan = corner_plan(topo)
        self._cv = np.ascontiguousarray(topo.corner_vertex, dtype=np.intp)
        off = np.ascontiguousarray(tissue.corner_offsets, dtype=float)
        self._offz = as_complex(off).copy() if off.any() else None
        self._dof = np.stack([2 * self._cv, 2 * self._cv + 1], axis=1).ravel()   # (2K,)
        self._n_dof = 2 * topo.n_vertices
        self._work = _Work(plan.max_chunk, plan.max_chunk_cells)
        self._pool = ArrayPool()
        self._groups = self._corner_groups()
        self._hess_rows, self._hess_cols = self._hessian_positions()
        self._assembler: CSCAssembler | None = None

    def __getstate__(self):
        state = self.__dict__.copy()
        del state["_work"], state["_pool"]              # buffers: rebuilt, never shipped
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._work = _Work(self._plan.max_chunk, self._plan.max_chunk_cells)
        self._pool = ArrayPool()

    # ------------------------------------------------------------------ evaluation
    def corner_positions(self, r: np.ndarray) -> np.ndarray:
        pz = np.take(self._positions(r), self._cv)
        if self._offz is not None:
            pz += self._offz
        return as_pairs(pz)

    def _positions(self, r) -> np.ndarray:
        rz = as_complex(r)
        if len(rz) != self.topology.n_vertices:
            raise ValueError(f"{len(rz)} vertex positions for a topology of "
                             f"{self.topology.n_vertices} vertices")
        return rz

    def evaluate(self, r: np.ndarray, A0: np.ndarray, P0: np.ndarray) -> EnergyState:
        """Energy and its gradient.

        Parameters
        ----------
        r : ndarray of shape (V, 2)
            Vertex positions.
        A0, P0 : ndarray of shape (C,)
            Reference areas and perimeters.

        Returns
        -------
        EnergyState
            Fresh arrays (nothing is shared with a later call).

        Notes
        -----
        ``dE/dp_i = K_A (A - A0) dA/dp_i + t_{i-1} u_{i-1} - t_i u_i`` with the edge tension
        ``t_i = K_P (P_c - P0_c) + lambda_i`` (derivative of paper Eq. 1).
        """
        plan = self._plan
        rz = self._positions(r)
        C = plan.n_cells
        A0 = np.broadcast_to(np.asarray(A0, dtype=float), (C,))
        P0 = np.broadcast_to(np.asarray(P0, dtype=float), (C,))
        pool = self._pool
        out = _GeometryOut(plan.n_corners, C, pool)
        da = pool.empty(C)
        dp = pool.empty(C)
        cgz = pool.empty(plan.n_corners, complex)
        w = self._work
        K_A, K_P, lam, offz, cv = self.K_A, self.K_P, self.line_tension, self._offz, self._cv
        has_j, lam_c = self._line_tension_kind()
        per_corner = has_j and lam_c is None
        for ch in plan.chunks:
            k0, k1, c0, c1 = ch.k0, ch.k1, ch.c0, ch.c1
            n, nc = k1 - k0, c1 - c0
            pz = np.take(rz, cv[k0:k1], out=w.pz[:n], mode="clip")
            if offz is not None:
                pz += offz[k0:k1]
            _geometry_chunk(pz, ch, out, w)
            dac = np.subtract(out.area[c0:c1], A0[c0:c1], out=da[c0:c1])
            dpc = np.subtract(out.perimeter[c0:c1], P0[c0:c1], out=dp[c0:c1])
            tc = np.multiply(K_P[c0:c1], dpc, out=w.c1[:nc])
            if lam_c is not None:
                tc += lam_c
            t = np.take(tc, ch.cell, out=w.r1[:n], mode="clip")
            cg = cgz[k0:k1]
            if per_corner:
                t += lam[k0:k1]
                tu = np.multiply(out.uz[k0:k1], t, out=w.tz[:n])
                np.take(tu, ch.prv, out=cg, mode="clip")
                cg -= tu
            else:
                np.multiply(out.gpz[k0:k1], t, out=cg)
            sc = np.multiply(K_A[c0:c1], dac, out=w.c2[:nc])
            sa = np.take(sc, ch.cell, out=w.r2[:n], mode="clip")
            cg += np.multiply(out.gaz[k0:k1], sa, out=w.tz[:n])
        g = out.geometry()
        cgp = as_pairs(cgz)
        grad = np.bincount(self._dof, weights=cgp.reshape(-1),
                           minlength=self._n_dof).reshape(-1, 2)
        e = 0.5 * (np.dot(K_A, da * da) + np.dot(K_P, dp * dp))
        if has_j:
            e += np.dot(lam, g.length)
        return EnergyState(g, float(e), cgp, grad, da, dp)

    def _line_tension_kind(self) -> tuple[bool, float | None]:
        """Whether any edge has a line tension, and the common value when all edges have the
        same one (a closed tissue: then ``t_{i-1} u_{i-1} - t_i u_i = t_c dP/dp_i`` with one
        tension per cell). Cached for the current ``line_tension`` array object (it is derived
        from ``J`` once; assign a new array rather than editing it in place)."""
        key = self._lambda_key
        if key is None or key[0] is not self.line_tension:
            lam = np.asarray(self.line_tension, dtype=float)
            any_j = bool(np.any(lam != 0))
            common = float(lam[0]) if any_j and np.all(lam == lam[0]) else None
            self._lambda_key = key = (self.line_tension, any_j, common)
        return key[1], key[2]

    def energy(self, r, A0, P0) -> float:
        """Energy only (paper Eq. 1)."""
        return self.evaluate(r, A0, P0).energy

    def gradient(self, r, A0, P0) -> np.ndarray:
        """``dE/dr``, shape (V, 2)."""
        return self.evaluate(r, A0, P0).gradient

    # ------------------------------------------------------------------ Hessian
    def _corner_groups(self):
        """Per chunk, its cells grouped by number of corners: a list (one entry per chunk) of
        lists of ``(k, cells (n,), local corners (n, k), span)``, where ``span = (lo, hi)``
        when those corners are the contiguous local range ``lo:hi`` (else None)."""
        topo = self.topology
        sizes = topo.cell_sizes
        offsets = topo.cell_offsets
        out = []
        for ch in self._plan.chunks:
            groups = []
            csz = sizes[ch.c0:ch.c1]
            for k in np.unique(csz):
                cells = ch.c0 + np.flatnonzero(csz == k)
                corners = (offsets[cells] - ch.k0)[:, None] + np.arange(k)[None, :]
                lo, hi = int(corners[0, 0]), int(corners[-1, -1]) + 1
                span = (lo, hi) if hi - lo == corners.size else None
                groups.append((int(k), cells, np.ascontiguousarray(corners, dtype=np.intp),
                               span))
            out.append(groups)
        return out

    def _hessian_positions(self):
        """Row and column (vertex dof ``2 v + alpha``) of every Hessian contribution.

        Layout: chunk by chunk, then by cell size, then cell by cell, a ``(2k, 2k)`` block
        ``B[2 a + alpha, 2 b + beta]`` (corners ``a``, ``b`` of the cell) in row-major order,
        placed at row ``2 v_b + beta`` and column ``2 v_a + alpha``: the block is symmetric, and
        this way consecutive values land in the same CSC column."""
        cv = self._cv
        rows, cols = [], []
        for ch, groups in zip(self._plan.chunks, self._groups):
            for k, _, corners, _ in groups:
                v = cv[ch.k0 + corners]
                d = (2 * v[:, :, None] + np.arange(2)).reshape(len(corners), 2 * k)
                c, r = np.broadcast_arrays(d[:, :, None], d[:, None, :])
                rows.append(r.ravel())
                cols.append(c.ravel())
        return np.concatenate(rows), np.concatenate(cols)

    def hessian_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(rows, cols)`` (vertex dofs, ``2 v + alpha``) of the contributions that
        :meth:`hessian_values` returns, in the same order."""
        return self._hess_rows, self._hess_cols

    def hessian_values(self, state: EnergyState, out: np.ndarray | None = None,
                       scale: float = 1.0) -> np.ndarray:
        """Values of every Hessian contribution, in the order of :meth:`hessian_positions`.

        Parameters
        ----------
        state : EnergyState
            From :meth:`evaluate`.
        out : ndarray of shape (M,), optional
            Written in place and returned (for example a slice of a larger contribution array);
            without it the result is a fresh array.
        scale : float
            Factor applied to every value (``-1`` gives the contributions of ``-H``) at no cost.

        Notes
        -----
        Per cell, with ``g_A = dA/dp`` and ``g_P = dP/dp`` over the cell's corners:

        .. math::

            H_c = K_A g_A g_A^T + K_A (A - A_0) \\nabla^2 A + K_P g_P g_P^T
                  + \\sum_i t_i \\nabla^2 l_i ,

        ``nabla^2 A`` couples consecutive corners only, ``d^2 A / dp_i dp_{i+1} = (1/2) [[0, 1],
        [-1, 0]]``; ``nabla^2 l_i`` is ``M_i = (I - u_i u_i^T) / l_i`` on the diagonal blocks of
        corners ``i``, ``i+1`` and ``-M_i`` off the diagonal.

        Evaluation, for the cells of one size ``k`` in a block of a chunk: the two rank-one
        terms are one batched product ``[g_A, g_P]^T [K_A g_A, K_P g_P]``; the local terms of
        the rows of corner ``a`` are linear in the numbers ``x = (M, h)`` of corners ``a - 1``
        and ``a`` (``M = (M_xx, M_xy, M_yy)`` of the corner's edge, ``h = K_A (A - A_0) / 2``),
        so for all cells they are ``k`` matrix products with constant ``(8, 4k)`` matrices
        (:func:`_local_weights`), added to the blocks in one pass.
        """
        g = state.geometry
        ga, gp, unit, length = g.grad_area, g.grad_perimeter, g.unit, g.length
        scale = float(scale)
        h_all = (0.5 * scale) * (self.K_A * state.area_residual)
        tc = self.K_P * state.perimeter_residual
        lam = self.line_tension if self._line_tension_kind()[0] else None
        kk = np.stack([self.K_A, self.K_P], axis=1)                           # (C, 2)
        if scale != 1.0:
            kk *= scale
        M = len(self._hess_rows)
        if out is None:
            out = self._pool.empty(M)
        elif out.shape != (M,) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a contiguous float64 array of shape ({M},)")
        pos = 0
        step = self.HESSIAN_BLOCK
        for ch, groups in zip(self._plan.chunks, self._groups):
            k0, k1, c0, c1 = ch.k0, ch.k1, ch.c0, ch.c1
            s = np.take(tc[c0:c1], ch.cell)
            if lam is not None:
                s += lam[k0:k1]
            s /= length[k0:k1]
            if scale != 1.0:
                s *= scale
            x = _local_numbers(s, unit[k0:k1], h_all[c0:c1], ch)            # (n, 4)
            gac, gpc = ga[k0:k1], gp[k0:k1]
            for k, cells, corners, span in groups:
                m = 2 * k
                weights = _local_weights(k)
                for b0 in range(0, len(cells), step):
                    b1 = min(b0 + step, len(cells))
                    n = b1 - b0
                    G = np.empty((n, 2, m))
                    if span is None:
                        idx = corners[b0:b1].ravel()
                        G[:, 0] = np.take(gac, idx, axis=0).reshape(n, m)
                        G[:, 1] = np.take(gpc, idx, axis=0).reshape(n, m)
                        xg = np.take(x, idx, axis=0).reshape(n, k, 4)
                    else:
                        lo = span[0] + k * b0
                        hi = lo + k * n
                        G[:, 0] = gac[lo:hi].reshape(n, m)
                        G[:, 1] = gpc[lo:hi].reshape(n, m)
                        xg = x[lo:hi].reshape(n, k, 4)
                    KG = G * np.take(kk, cells[b0:b1], axis=0)[:, :, None]
                    blk = out[pos:pos + n * m * m].reshape(n, m, m)
                    pos += n * m * m
                    np.matmul(G.transpose(0, 2, 1), KG, out=blk)
                    # corner windows (a - 1, a) of the local numbers, cyclic: (n, 4 (k + 1))
                    xw = np.concatenate([xg[:, k - 1:], xg], axis=1).reshape(n, 4 * (k + 1))
                    loc = np.empty((n, k, 2 * m))
                    for a, wa in enumerate(weights):
                        np.matmul(xw[:, 4 * a:4 * a + 8], wa, out=loc[:, a])
                    blk += loc.reshape(n, m, m)
        return out

    def hessian(self, r, A0, P0):
        """The exact Hessian ``d^2E / dr dr`` over all vertices as ``scipy.sparse.csc_matrix``
        of shape (2V, 2V), dof ``2 v + alpha``."""
        if self._assembler is None:
            n = 2 * self.topology.n_vertices
            self._assembler = CSCAssembler(self._hess_rows, self._hess_cols, (n, n))
        return self._assembler.matrix(self.hessian_values(self.evaluate(r, A0, P0)))


def _local_numbers(s: np.ndarray, unit: np.ndarray, h_cell: np.ndarray, ch) -> np.ndarray:
    """The numbers per corner that the local Hessian terms are linear in, shape (n, 4):
    ``(M_xx, M_xy, M_yy)`` of the corner's edge, with ``M_i = s_i (I - u_i u_i^T)`` and
    ``s_i = t_i / l_i``, and ``h = K_A (A - A0) / 2`` of its cell. ``s`` is overwritten."""
    x = np.empty((len(s), 4))
    xz = x.view(np.complex128)                        # (n, 2): M_xx + i M_xy, M_yy + i h
    uz = unit.view(np.complex128).reshape(len(s))
    sx = np.multiply(s, unit[:, 0])
    np.multiply(s, unit[:, 1], out=s)
    # M_xx + i M_xy = s (uy^2 - i ux uy) = -i s uy (ux + i uy)
    z = np.multiply(uz, s, out=xz[:, 0])
    np.multiply(z, -1j, out=z)
    np.multiply(sx, unit[:, 0], out=x[:, 2])          # M_yy = s ux^2
    x[:, 3] = np.take(h_cell, ch.cell)
    return x


@functools.lru_cache(maxsize=None)
def _local_weights(k: int) -> tuple[np.ndarray, ...]:
    """For a cell of ``k`` corners, the ``k`` constant matrices ``W_a`` of shape (8, 4k) that map
    the local numbers (:func:`_local_numbers`) of corners ``a - 1`` and ``a`` (in that order,
    cyclic) to the local Hessian terms of the two rows ``2 a + alpha`` (all ``2k`` columns
    each, ``alpha`` major).

    Row ``alpha`` of corner ``a`` gets ``U_{a-1}^T`` in the columns of corner ``a - 1``,
    ``M_a + M_{a-1}`` in those of ``a`` and ``U_a`` in those of ``a + 1``, with
    ``U_i = h [[0, 1], [-1, 0]] - M_i`` (the area Hessian, then the edge's).
    """
    pxx, pxy, pyy, _, xx, xy, yy, h = range(8)
    # (alpha, beta) -> {variable: coefficient}, for the blocks of corners a - 1, a, a + 1
    prev = {(0, 0): {pxx: -1}, (0, 1): {h: -1, pxy: -1},
            (1, 0): {h: 1, pxy: -1}, (1, 1): {pyy: -1}}
    diag = {(0, 0): {xx: 1, pxx: 1}, (0, 1): {xy: 1, pxy: 1},
            (1, 0): {xy: 1, pxy: 1}, (1, 1): {yy: 1, pyy: 1}}
    nxt = {(0, 0): {xx: -1}, (0, 1): {h: 1, xy: -1},
           (1, 0): {h: -1, xy: -1}, (1, 1): {yy: -1}}
    out = []
    for a in range(k):
        w = np.zeros((8, 2, 2 * k))
        for b, block in (((a - 1) % k, prev), (a, diag), ((a + 1) % k, nxt)):
            for (al, be), coef in block.items():
                for var, c in coef.items():
                    w[var, al, 2 * b + be] += c
        w = w.reshape(8, 4 * k)
        w.setflags(write=False)
        out.append(w)
    return tuple(out)
