"""The vertex-model energy on the sphere, with its exact gradient and exact sparse Hessian
(geometry: :mod:`vertexpulse.space.sphere`)."""

from __future__ import annotations

import numpy as np

from vertexpulse.physics.energy import EnergyState, cell_moduli
from vertexpulse.physics.sparse import CSCAssembler
from vertexpulse.space.sphere import _padded_area_hessian, sphere_geometry
from vertexpulse.tissue.tissue import Tissue

__all__ = ["SphereEnergy"]


class SphereEnergy:
    """Vertex-model energy on the sphere, with the public API of
    :class:`~vertexpulse.energy.VertexEnergy` (vectors 3-D, dof ``3 v + alpha``).

    .. math::

        E = \\frac{K_A}{2} \\sum_c (A_c - A_{0c})^2 + \\frac{K_P}{2} \\sum_c (P_c - P_{0c})^2
            + J \\sum_{\\langle ij \\rangle} l_{ij}

    with the sphere geometry of :func:`sphere_geometry`; ``J`` counts each edge once (line
    tension ``J / n_i`` per corner, ``n_i`` the cells sharing the edge).

    Parameters
    ----------
    tissue : Tissue
        Supplies the topology (its positions are not used).
    K_A, K_P : float or ndarray of shape (C,)
    J : float
    """

    def __init__(self, tissue: Tissue, K_A=1.0, K_P=1.0, J=0.0):
        topo = tissue.topology
        self.tissue = tissue
        self.topology = topo
        self.K_A, self.K_P, self.J, self.line_tension = cell_moduli(topo, K_A, K_P, J)
        self._cv = np.asarray(topo.corner_vertex, dtype=np.intp)
        self._n_dof = 3 * topo.n_vertices
        self._dof = (3 * self._cv[:, None] + np.arange(3)).ravel()
        # every cell padded to kmax corners (one batch: a tissue on a sphere is small, and one
        # batch of numpy calls costs less than one per cell size); padded slots repeat the
        # cell's first corner, point to themselves as next/previous, and their Hessian
        # contributions sit at row -1 (dropped by the assembler)
        sizes = topo.cell_sizes
        kmax = int(sizes.max())
        a = np.arange(kmax)[None, :]
        k = sizes[:, None]
        self._mask = a < k                                            # (C, kmax)
        self._pad = topo.cell_offsets[:-1, None] + np.where(self._mask, a, 0)
        self._pnext = np.where(self._mask, (a + 1) % k, a)
        self._pprev = np.where(self._mask, (a - 1) % k, a)
        d = 3 * self._cv[self._pad][:, :, None] + np.arange(3)        # (C, kmax, 3)
        d = np.where(self._mask[:, :, None], d, -1).reshape(topo.n_cells, 3 * kmax)
        r, c = np.broadcast_arrays(d[:, :, None], d[:, None, :])
        drop = (r < 0) | (c < 0)
        self._hess_rows = np.where(drop, -1, r).ravel()
        self._hess_cols = np.where(drop, -1, c).ravel()
        self._assembler: CSCAssembler | None = None

    def corner_positions(self, r: np.ndarray) -> np.ndarray:
        r = np.asarray(r, dtype=float)
        if r.shape != (self.topology.n_vertices, 3):
            raise ValueError(f"expected vertex positions of shape ({self.topology.n_vertices}, "
                             f"3), got {r.shape}")
        return r[self._cv]

    def evaluate(self, r: np.ndarray, A0, P0) -> EnergyState:
        """Energy, gradient and geometry (an :class:`~vertexpulse.energy.EnergyState` whose
        ``geometry`` is a :class:`SphereGeometry`).

        ``dE/dp_i = K_A (A - A0) dA/dp_i + t_{i-1} u_{i-1} - t_i u_i`` with
        ``t_i = K_P (P - P0) + lambda_i``.
        """
        topo = self.topology
        C = topo.n_cells
        A0 = np.broadcast_to(np.asarray(A0, dtype=float), (C,))
        P0 = np.broadcast_to(np.asarray(P0, dtype=float), (C,))
        g = sphere_geometry(self.corner_positions(r), topo)
        da = g.area - A0
        dp = g.perimeter - P0
        cell = topo.corner_cell
        t = (self.K_P * dp)[cell] + self.line_tension
        tu = g.unit * t[:, None]
        cg = (self.K_A * da)[cell][:, None] * g.grad_area + tu[topo.corner_prev] - tu
        grad = np.bincount(self._dof, weights=cg.ravel(), minlength=self._n_dof).reshape(-1, 3)
        e = 0.5 * (np.dot(self.K_A, da * da) + np.dot(self.K_P, dp * dp))
        e += np.dot(self.line_tension, g.length)
        return EnergyState(g, float(e), cg, grad, da, dp)

    def energy(self, r, A0, P0) -> float:
        return self.evaluate(r, A0, P0).energy

    def gradient(self, r, A0, P0) -> np.ndarray:
        """``dE/dr``, shape (V, 3)."""
        return self.evaluate(r, A0, P0).gradient

    def hessian_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(rows, cols)`` (dof ``3 v + alpha``) of the values of
        :meth:`hessian_values`, in the same order: cell by cell, the ``(3 kmax, 3 kmax)`` block
        ``B[3 a + alpha, 3 b + beta]`` in row-major order, every cell padded to the largest cell
        size ``kmax``; padding sits at row and column -1 (to be dropped)."""
        return self._hess_rows, self._hess_cols

    def hessian_values(self, state: EnergyState, out: np.ndarray | None = None,
                       scale: float = 1.0) -> np.ndarray:
        """Values of the exact Hessian's contributions (order of :meth:`hessian_positions`).

        Per cell: ``K_A g_A g_A^T + K_P g_P g_P^T + K_A (A - A0) nabla^2 A + sum_i t_i
        nabla^2 l_i`` with the exact ``nabla^2 A`` of :func:`area_hessian_blocks` (couples every
        pair of corners through the normal) and ``nabla^2 l_i = +-(I - u_i u_i^T) / l_i``.
        Values at padded positions are arbitrary.
        """
        topo = self.topology
        g = state.geometry
        M = len(self._hess_rows)
        if out is None:
            out = np.empty(M)
        elif out.shape != (M,) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a contiguous float64 array of shape ({M},)")
        cell = topo.corner_cell
        t = (self.K_P * state.perimeter_residual)[cell] + self.line_tension
        s = t / g.length
        Mi = s[:, None, None] * (np.eye(3) - g.unit[:, :, None] * g.unit[:, None, :])  # (K,3,3)
        pad, mask, nxt, prv = self._pad, self._mask, self._pnext, self._pprev
        C, kmax = pad.shape
        blocks = _padded_area_hessian(g.corners[pad], mask, nxt, prv)
        blocks *= (self.K_A * state.area_residual)[:, None, None, None, None]
        Mc = Mi[pad] * mask[:, :, None, None]                         # (C, kmax, 3, 3)
        ci = np.arange(C)[:, None]
        ai = np.arange(kmax)[None, :]
        blocks[ci, ai, ai] += Mc + Mc[ci, prv]
        blocks[ci, ai, nxt] -= Mc
        blocks[ci, nxt, ai] -= Mc
        H = blocks.transpose(0, 1, 3, 2, 4).reshape(C, 3 * kmax, 3 * kmax)
        m3 = mask[:, :, None]
        G = np.stack([(g.grad_area[pad] * m3).reshape(C, 3 * kmax),
                      (g.grad_perimeter[pad] * m3).reshape(C, 3 * kmax)], axis=1)  # (C,2,3k)
        KG = G * np.stack([self.K_A, self.K_P], axis=1)[:, :, None]
        H += np.matmul(G.transpose(0, 2, 1), KG)
        np.multiply(H.reshape(-1), scale, out=out)
        return out

    def hessian(self, r, A0, P0):
        """The exact Hessian as ``scipy.sparse.csc_matrix`` of shape (3V, 3V)."""
        if self._assembler is None:
            n = self._n_dof
            self._assembler = CSCAssembler(self._hess_rows, self._hess_cols, (n, n))
        return self._assembler.matrix(self.hessian_values(self.evaluate(r, A0, P0)))
