"""The spaces a tissue lives in: the open plane and the periodic box.

A space knows how to turn vertex positions into the positions of cell *corners*: a corner is one
appearance of a vertex in a cell's cycle, and in a periodic box it carries an integer image shift,
so that ``corner = vertex + shift * box``. Positions are never wrapped into the box during
integration (an adaptive solver cannot follow the jump); the shifts make every cell a contiguous
polygon instead. Energies and geometry work on corner positions only and never ask which space
they are in. The sphere (3-D positions) adds a space of its own in :mod:`vertexpulse.sphere`.
"""

from __future__ import annotations

import numpy as np


__all__ = ["Space"]


class Space:
    """Interface of a space.

    Attributes
    ----------
    dim : int
        Number of coordinates per vertex.
    periodic : bool
        Whether corners carry image shifts.
    """

    dim: int = 2
    periodic: bool = False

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

    def planar_corners(self, p: np.ndarray, topo) -> np.ndarray:
        """Corner positions in each cell's own plane, shape (K, 2), on which the cell's shape
        (the fitted ellipse, Q) is measured: the positions themselves in a flat space."""
        raise NotImplementedError

    def area(self) -> float | None:
        """Area the tissue must tile (periodic box) or None (open patch)."""
        return None

    def to_dict(self) -> dict:
        raise NotImplementedError
