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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import PolygonGeometry, polygon_geometry
from .sparse import CSCAssembler
from .tissue import Tissue

__all__ = ["VertexEnergy", "EnergyState"]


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
    """

    def __init__(self, tissue: Tissue, K_A=1.0, K_P=1.0, J=0.0):
        topo = tissue.topology
        self.tissue = tissue
        self.topology = topo
        C = topo.n_cells
        self.K_A = np.broadcast_to(np.asarray(K_A, dtype=float), (C,)).copy()
        self.K_P = np.broadcast_to(np.asarray(K_P, dtype=float), (C,)).copy()
        self.J = float(J)
        self.line_tension = self.J / topo.edges.corner_multiplicity      # (K,)
        self._groups = self._corner_groups()
        self._hess_rows, self._hess_cols = self._hessian_positions()
        self._assembler: CSCAssembler | None = None

    # ------------------------------------------------------------------ evaluation
    def corner_positions(self, r: np.ndarray) -> np.ndarray:
        return r[self.topology.corner_vertex] + self.tissue.corner_offsets

    def evaluate(self, r: np.ndarray, A0: np.ndarray, P0: np.ndarray) -> EnergyState:
        """Energy and its gradient.

        Parameters
        ----------
        r : ndarray of shape (V, 2)
            Vertex positions.
        A0, P0 : ndarray of shape (C,)
            Reference areas and perimeters.

        Notes
        -----
        ``dE/dp_i = K_A (A - A0) dA/dp_i + t_{i-1} u_{i-1} - t_i u_i`` with the edge tension
        ``t_i = K_P (P_c - P0_c) + lambda_i`` (derivative of paper Eq. 1).
        """
        topo = self.topology
        g = polygon_geometry(self.corner_positions(r), topo)
        da = g.area - A0
        dp = g.perimeter - P0
        cell = topo.corner_cell
        sa = (self.K_A * da)[cell]
        t = (self.K_P * dp)[cell] + self.line_tension
        tu = t[:, None] * g.unit
        cg = sa[:, None] * g.grad_area + tu[topo.corner_prev] - tu
        cv = topo.corner_vertex
        V = topo.n_vertices
        grad = np.empty((V, 2))
        grad[:, 0] = np.bincount(cv, weights=cg[:, 0], minlength=V)
        grad[:, 1] = np.bincount(cv, weights=cg[:, 1], minlength=V)
        e = 0.5 * (self.K_A @ (da * da) + self.K_P @ (dp * dp)) + self.line_tension @ g.length
        return EnergyState(g, float(e), cg, grad, da, dp)

    def energy(self, r, A0, P0) -> float:
        """Energy only (paper Eq. 1)."""
        return self.evaluate(r, A0, P0).energy

    def gradient(self, r, A0, P0) -> np.ndarray:
        """``dE/dr``, shape (V, 2)."""
        return self.evaluate(r, A0, P0).gradient

    # ------------------------------------------------------------------ Hessian
    def _corner_groups(self):
        """Cells grouped by number of corners: list of (k, corner index array (n, k))."""
        topo = self.topology
        sizes = topo.cell_sizes
        groups = []
        for k in np.unique(sizes):
            cells = np.flatnonzero(sizes == k)
            corners = topo.cell_offsets[cells][:, None] + np.arange(k)[None, :]
            groups.append((int(k), cells, corners))
        return groups

    def _hessian_positions(self):
        """Row and column (vertex dof ``2 v + alpha``) of every Hessian contribution."""
        cv = self.topology.corner_vertex
        rows, cols = [], []
        for k, _, corners in self._groups:
            v = cv[corners]                                  # (n, k)
            # value layout (n, a, b, alpha, beta)
            r = 2 * v[:, :, None, None, None] + np.arange(2)[None, None, None, :, None]
            c = 2 * v[:, None, :, None, None] + np.arange(2)[None, None, None, None, :]
            r, c = np.broadcast_arrays(r, c)
            rows.append(r.ravel())
            cols.append(c.ravel())
        return np.concatenate(rows), np.concatenate(cols)

    def hessian_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(rows, cols)`` (vertex dofs, ``2 v + alpha``) of the contributions that
        :meth:`hessian_values` returns, in the same order."""
        return self._hess_rows, self._hess_cols

    def hessian_values(self, state: EnergyState) -> np.ndarray:
        """Values of every Hessian contribution, in the order of :meth:`hessian_positions`.

        Notes
        -----
        Per cell, with ``g_A = dA/dp`` and ``g_P = dP/dp`` over the cell's corners:

        .. math::

            H_c = K_A g_A g_A^T + K_A (A - A_0) \\nabla^2 A + K_P g_P g_P^T
                  + \\sum_i t_i \\nabla^2 l_i ,

        ``nabla^2 A`` couples consecutive corners only, ``d^2 A / dp_i dp_{i+1} = (1/2) [[0, 1],
        [-1, 0]]``; ``nabla^2 l_i`` is ``M_i = (I - u_i u_i^T) / l_i`` on the diagonal blocks of
        corners ``i``, ``i+1`` and ``-M_i`` off the diagonal.
        """
        topo = self.topology
        g = state.geometry
        out = []
        half_rot = 0.5 * np.array([[0.0, 1.0], [-1.0, 0.0]])
        eye = np.eye(2)
        for k, cells, corners in self._groups:
            ga = g.grad_area[corners]                        # (n, k, 2)
            gp = g.grad_perimeter[corners]
            ka = self.K_A[cells][:, None, None, None, None]
            kp = self.K_P[cells][:, None, None, None, None]
            blk = (ka * ga[:, :, None, :, None] * ga[:, None, :, None, :]
                   + kp * gp[:, :, None, :, None] * gp[:, None, :, None, :])   # (n,k,k,2,2)
            sa = (self.K_A[cells] * state.area_residual[cells])[:, None, None, None]
            t = (self.K_P[cells] * state.perimeter_residual[cells])[:, None] \
                + self.line_tension[corners]                 # (n, k)
            u = g.unit[corners]
            m = (t / g.length[corners])[:, :, None, None] * (
                eye - u[:, :, :, None] * u[:, :, None, :])   # (n, k, 2, 2)
            a = np.arange(k)
            nx = np.roll(a, -1)
            pv = np.roll(a, 1)
            blk[:, a, a] += m + m[:, pv]
            blk[:, a, nx] += sa * half_rot - m
            blk[:, nx, a] += sa * half_rot.T - m
            out.append(blk.ravel())
        return np.concatenate(out)

    def hessian(self, r, A0, P0):
        """The exact Hessian ``d^2E / dr dr`` over all vertices as ``scipy.sparse.csc_matrix``
        of shape (2V, 2V), dof ``2 v + alpha``."""
        if self._assembler is None:
            n = 2 * self.topology.n_vertices
            self._assembler = CSCAssembler(self._hess_rows, self._hess_cols, (n, n))
        return self._assembler.matrix(self.hessian_values(self.evaluate(r, A0, P0)))
