"""The tissue: a topology, vertex positions and the space they live in.

Everything here is computed once per tissue; nothing here is evaluated inside the time loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from vertexpulse.errors import TissueError
from vertexpulse.mesh.topology import Topology
from vertexpulse.space.base import Space
from vertexpulse.space.plane import PeriodicBox, Plane
from vertexpulse.space.polygon import cell_centroids
from vertexpulse.tissue.validation import check_tissue

__all__ = ["Tissue"]


@dataclass(frozen=True, eq=False)
class Tissue:
    """A tissue: topology, vertex positions and the space they live in.

    Parameters
    ----------
    topology : Topology
    vertices : ndarray of shape (V, dim)
        Vertex positions (never wrapped into a periodic box).
    space : Space
        :class:`~vertexpulse.space.Plane`, :class:`~vertexpulse.space.PeriodicBox`, ...
    prescribed : ndarray of int, shape (Vp,), optional
        Vertices whose positions are given rather than integrated (open patches).
    """

    topology: Topology
    vertices: np.ndarray
    space: Space = field(default_factory=Plane)
    prescribed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self):
        v = np.array(self.vertices, dtype=float)
        if v.ndim != 2 or v.shape[1] != self.space.dim:
            raise TissueError(
                f"vertices must have shape (V, {self.space.dim}), got {np.shape(self.vertices)}")
        if v.shape[0] != self.topology.n_vertices:
            raise TissueError(
                f"{v.shape[0]} vertex positions for a topology of {self.topology.n_vertices}")
        bad = ~np.isfinite(v).all(axis=1)
        if bad.any():
            raise TissueError(f"vertex {int(np.flatnonzero(bad)[0])} has a NaN or infinite "
                              "coordinate")
        v.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        p = np.unique(np.asarray(self.prescribed, dtype=np.int64))
        bad = p[(p < 0) | (p >= v.shape[0])]
        if bad.size:
            raise TissueError(f"prescribed vertex {int(bad[0])} out of range 0..{v.shape[0] - 1}")
        object.__setattr__(self, "prescribed", p)

    @classmethod
    def from_cells(cls, vertices, cells, cell_shifts=None, box=None, prescribed=None,
                   validate=True) -> "Tissue":
        """Build and (by default) validate a tissue from plain lists.

        Parameters
        ----------
        vertices : array_like of shape (V, 2)
        cells : sequence of sequence of int
            Counter-clockwise 0-based vertex cycles.
        cell_shifts : sequence of array_like of shape (k_c, 2), optional
            Per-corner integer image shifts (periodic box only).
        box : (float, float) or None
            Periodic box size, or None for the open plane.
        prescribed : array_like of int, optional
            Vertices whose trajectories are prescribed.
        validate : bool
            Run :func:`vertexpulse.tissue.validation.check_tissue`.
        """
        vertices = np.asarray(vertices, dtype=float)
        topo = Topology.from_cells(len(vertices), cells, cell_shifts)
        if box is None:
            if topo.corner_shift.any():
                raise TissueError("cell_shifts are given but there is no periodic box")
            space = Plane()
        else:
            space = PeriodicBox(tuple(box))
        tissue = cls(topo, vertices, space,
                     np.zeros(0, np.int64) if prescribed is None else prescribed)
        if validate:
            check_tissue(tissue)
        return tissue

    @property
    def n_vertices(self) -> int:
        return self.topology.n_vertices

    @property
    def n_cells(self) -> int:
        return self.topology.n_cells

    @property
    def box(self) -> np.ndarray | None:
        return getattr(self.space, "box", None)

    @cached_property
    def corner_offsets(self) -> np.ndarray:
        """Offsets from vertex to corner positions, shape (K, dim)."""
        return self.space.corner_offsets(self.topology.corner_shift)

    def corner_positions(self, vertices: np.ndarray | None = None) -> np.ndarray:
        """Positions of every corner, shape (K, dim), for the given (or own) vertex positions."""
        r = self.vertices if vertices is None else vertices
        return r[self.topology.corner_vertex] + self.corner_offsets

    def with_vertices(self, vertices: np.ndarray) -> "Tissue":
        """The same tissue with new vertex positions (topology and caches shared)."""
        return Tissue(self.topology, vertices, self.space, self.prescribed)

    @cached_property
    def free(self) -> np.ndarray:
        """Vertices that are integrated (not prescribed), shape (Vf,)."""
        mask = np.ones(self.n_vertices, dtype=bool)
        mask[self.prescribed] = False
        return np.flatnonzero(mask)

    def central_cell(self) -> int:
        """The cell whose area centroid lies nearest the box centre (periodic tissues, centroids
        wrapped into the box) or the patch's mean centroid (open plane)."""
        c = cell_centroids(self.corner_positions(), self.topology)
        box = self.box
        if box is None:
            mid = c.mean(axis=0)
        else:
            c = np.mod(c, box)
            mid = 0.5 * np.asarray(box)
        return int(np.argmin(np.linalg.norm(c - mid, axis=1)))
