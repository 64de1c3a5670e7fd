"""The interface of a space: what the energy needs from the plane, the periodic box or the sphere.

A space knows how to turn vertex positions into the positions of cell *corners*: a corner is one
appearance of a vertex in a cell's cycle, and in a periodic box it carries an integer image shift,
so that ``corner = vertex + shift * box``. Positions are never wrapped into the box during
integration (an adaptive solver cannot follow the jump); the shifts make every cell a contiguous
polygon instead.

From corner positions a space computes each cell's geometry, with exact first and second
derivatives. :class:`~vertexpulse.physics.VertexEnergy` is written once over this interface (in
the spirit of JAX-MD's ``space`` -> ``energy``): its terms (``K_A/2 (A - A0)^2``,
``K_P/2 (P - P0)^2``, ``J`` per edge), the gradient's scatter to the vertex dofs
``dim v + alpha`` and the Hessian's assembly never ask which space they are in. What a space
provides:

1. **Geometry with first derivatives**, per corner ``i`` (edge ``e_i = p_{i+1} - p_i``, length
   ``l_i``, unit ``u_i``, ``dA_c/dp_i``, ``dP_c/dp_i``) and per cell (``A``, ``P``):
   :meth:`Space.geometry` for all corners at once, and for the energy's hot path the kernel
   :meth:`Space.geometry_chunk` that fills :meth:`Space.geometry_buffers` one
   :class:`~vertexpulse.space.polygon.Chunk` of whole cells at a time, with vectors in the
   space's own representation (:meth:`Space.to_vectors`: planar vectors as complex numbers,
   3-D vectors as float triples).
2. **The area's second derivatives**, split into the part every space has and the part only a
   curved one adds. Writing ``A = n . S`` with the vector area ``S = 1/2 sum_i p_i x p_{i+1}``
   (quadratic in the corners; its Hessian couples consecutive corners only) and the unit normal
   ``n`` (constant in the plane, ``m / |m|`` on the sphere):

   - :meth:`Space.area_coupling`: the block ``B_c = d^2 A_c / dp_a dp_{a+1}`` (the same for
     every pair of consecutive corners of cell ``c``, antisymmetric, ``(dim, dim)``; the block of
     ``(a + 1, a)`` is ``B_c^T``), given by its strictly upper entries. Plane: ``B = 1/2 [[0, 1],
     [-1, 0]]``; sphere: ``B_c = -1/2 [n_c]_x``.
   - :meth:`Space.add_area_curvature`: everything else of ``nabla^2 A_c`` (every pair of
     corners), times a coefficient per cell, added to the energy's Hessian blocks
     ``[dim a + alpha, dim b + beta]`` of cells of one size; nothing in flat spaces. Sphere: the
     normal's terms (:mod:`vertexpulse.space.sphere`).

   The edge lengths' second derivatives ``nabla^2 l_i = (I - u_i u_i^T) / l_i`` hold in any
   dimension and are the energy's.
3. **Tangent planes** for the cell shape: :meth:`Space.planar_corners`.
"""

from __future__ import annotations

import numpy as np


__all__ = ["Space"]


class Space:
    """Interface of a space (module docstring).

    Attributes
    ----------
    dim : int
        Number of coordinates per vertex.
    periodic : bool
        Whether corners carry image shifts.
    curved : bool
        Whether ``nabla^2 A`` has terms beyond :meth:`area_coupling`
        (:meth:`add_area_curvature` is only called then).
    """

    dim: int = 2
    periodic: bool = False
    curved = False

    def corner_offsets(self, corner_shift: np.ndarray) -> np.ndarray:
        """Constant offsets added to vertex positions to give corner positions.

        Parameters
        ----------
        corner_shift : ndarray of int, shape (K, 2)
            Image shift of every corner.

        Returns
        -------
        ndarray of shape (K, dim)
        """
        raise NotImplementedError

    def geometry(self, p: np.ndarray, topo):
        """Areas, perimeters, edge lengths and their first derivatives of every cell.

        Parameters
        ----------
        p : ndarray of shape (K, dim)
            Corner positions (:meth:`corner_offsets` already added).
        topo : Topology

        Returns
        -------
        PolygonGeometry
            (a subclass of it in spaces that carry more, such as the sphere's normals).
        """
        raise NotImplementedError

    # ------------------------------------------------------------------ hot-path kernel
    def to_vectors(self, a: np.ndarray) -> np.ndarray:
        """Float vectors (N, dim) in the hot paths' representation, shape ``(N,) + vshape``
        (a view where possible). Per-corner scalars multiply them as ``s`` (``vshape == ()``)
        or ``s[:, None]``."""
        raise NotImplementedError

    def from_vectors(self, z: np.ndarray) -> np.ndarray:
        """The inverse of :meth:`to_vectors`: float vectors of shape (N, dim) (a view)."""
        raise NotImplementedError

    def geometry_buffers(self, n_corners: int, n_cells: int, pool=None):
        """Outputs of one geometry evaluation: an object with vector arrays ``edge``, ``unit``,
        ``grad_area``, ``grad_perimeter`` (K,) + vshape, ``length`` (K,), ``area``, ``perimeter``
        (C,) and a ``geometry()`` method returning what :meth:`geometry` returns. ``pool``: an
        :class:`~vertexpulse.space.polygon.ArrayPool` to draw the arrays from."""
        raise NotImplementedError

    def geometry_work(self, n: int, n_cells: int):
        """Chunk-sized work buffers (:class:`~vertexpulse.space.polygon._Work`) for
        :meth:`geometry_chunk`; the energy reuses them after the kernel has run."""
        raise NotImplementedError

    def geometry_chunk(self, pv: np.ndarray, ch, out, work) -> None:
        """Fill rows ``ch.k0:ch.k1`` (corners) and ``ch.c0:ch.c1`` (cells) of ``out`` from the
        chunk's corner positions ``pv`` ((k1 - k0,) + vshape, :meth:`to_vectors`)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ second derivatives
    def area_coupling(self, geometry) -> np.ndarray:
        """Strictly upper entries (row-major) of the antisymmetric block
        ``B_c = d^2 A_c / dp_a dp_{a+1}`` of consecutive corners: shape
        (C, dim (dim - 1) / 2), or (dim (dim - 1) / 2,) when it is the same for every cell."""
        raise NotImplementedError

    def add_area_curvature(self, geometry, cells: np.ndarray, corners: np.ndarray,
                           coef: np.ndarray, out: np.ndarray) -> None:
        """Add ``coef_c`` times the rest of ``nabla^2 A_c`` (beyond :meth:`area_coupling`) of
        cells of one size to their Hessian blocks (called only when :attr:`curved`; nothing by
        default).

        Parameters
        ----------
        geometry : PolygonGeometry
            From :meth:`geometry` (or the buffers of :meth:`geometry_chunk`).
        cells : ndarray of int, shape (n,)
        corners : ndarray of int, shape (n, k)
            Their corners in cycle order.
        coef : ndarray of shape (n,)
        out : ndarray of shape (n, dim k, dim k)
            The blocks, ``out[c, dim a + alpha, dim b + beta]``; added to in place.
        """

    def planar_corners(self, p: np.ndarray, topo) -> np.ndarray:
        """Corner positions in each cell's own plane, shape (K, 2), on which the cell's shape
        (the fitted ellipse, Q) is measured: the positions themselves in a flat space."""
        raise NotImplementedError

    def area(self) -> float | None:
        """Area the tissue must tile (periodic box) or None (open patch)."""
        return None

    def to_dict(self) -> dict:
        raise NotImplementedError
