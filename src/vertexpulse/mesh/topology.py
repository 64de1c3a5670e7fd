"""Tissue topology: cells as counter-clockwise corner cycles, image shifts, derived edges.

A cell is a counter-clockwise cycle of vertex indices. The cycles are stored flat, as *corners*
(one entry per appearance of a vertex in a cell) in compressed-row form: the corners of cell ``c``
are ``cell_offsets[c]:cell_offsets[c + 1]``. In a periodic box every corner carries an integer image
shift, ``corner = vertex + shift * box``. Edges are derived once per topology: each undirected edge
appears once, with the one (border) or two cells it borders.

Everything here is computed once per topology; nothing here is evaluated inside the time loop.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from vertexpulse.errors import TissueError

__all__ = ["Topology", "Edges"]


@dataclass(frozen=True, eq=False)
class Edges:
    """Undirected edges of a topology, each once.

    Attributes
    ----------
    vertices : ndarray of int, shape (E, 2)
        End vertices ``(a, b)`` of each edge, ``a <= b``.
    shift : ndarray of int, shape (E, 2)
        Image shift of ``b`` relative to ``a`` (zero outside a periodic box).
    cells : ndarray of int, shape (E, 2)
        The cells on either side; ``-1`` in the second column for a border edge.
    corner_edge : ndarray of int, shape (K,)
        The edge that runs from each corner to the next corner of its cell.
    """

    vertices: np.ndarray
    shift: np.ndarray
    cells: np.ndarray
    corner_edge: np.ndarray

    @property
    def n_edges(self) -> int:
        return len(self.vertices)

    @cached_property
    def is_border(self) -> np.ndarray:
        """Boolean mask (E,) of edges that border a single cell."""
        return self.cells[:, 1] < 0

    @cached_property
    def corner_multiplicity(self) -> np.ndarray:
        """Number of cells (1 or 2) that share the edge starting at each corner, shape (K,)."""
        return np.where(self.is_border, 1, 2)[self.corner_edge]


@dataclass(frozen=True, eq=False)
class Topology:
    """Cells as vertex cycles, with optional periodic image shifts.

    Parameters
    ----------
    n_vertices : int
        Number of vertices V.
    cell_offsets : ndarray of int, shape (C + 1,)
        Start of each cell's corners in the flat corner arrays.
    corner_vertex : ndarray of int, shape (K,)
        Vertex of every corner, counter-clockwise within each cell.
    corner_shift : ndarray of int, shape (K, 2)
        Periodic image shift of every corner (zeros on the open plane).
    """

    n_vertices: int
    cell_offsets: np.ndarray
    corner_vertex: np.ndarray
    corner_shift: np.ndarray

    @classmethod
    def from_cells(cls, n_vertices, cells, cell_shifts=None) -> "Topology":
        """Build a topology from a list of vertex cycles.

        Parameters
        ----------
        n_vertices : int
        cells : sequence of sequence of int
            Counter-clockwise, 0-based vertex cycles.
        cell_shifts : sequence of array_like of shape (k_c, 2), optional
            Per-corner integer image shifts.

        Raises
        ------
        TissueError
            A cell with fewer than 3 vertices, an index out of range, a repeated vertex in a cell,
            or shifts that do not match the cell or are not integers.
        """
        n_vertices = int(n_vertices)
        sizes = []
        flat = []
        for c, cyc in enumerate(cells):
            cyc = np.asarray(cyc)
            if cyc.ndim != 1 or (cyc.size and not np.issubdtype(cyc.dtype, np.integer)):
                raise TissueError(f"cell {c}: vertex list must be a flat list of integers")
            if cyc.size < 3:
                raise TissueError(f"cell {c} has {cyc.size} vertices; a cell needs at least 3")
            bad = (cyc < 0) | (cyc >= n_vertices)
            if bad.any():
                v = int(cyc[bad][0])
                raise TissueError(
                    f"cell {c} refers to vertex {v}, out of range 0..{n_vertices - 1}")
            sizes.append(cyc.size)
            flat.append(cyc)
        if not flat:
            raise TissueError("tissue has no cells")
        offsets = np.zeros(len(sizes) + 1, dtype=np.int64)
        np.cumsum(sizes, out=offsets[1:])
        corner_vertex = np.concatenate(flat).astype(np.int64)
        if cell_shifts is None:
            shifts = np.zeros((len(corner_vertex), 2), dtype=np.int64)
        else:
            if len(cell_shifts) != len(sizes):
                raise TissueError(
                    f"cell_shifts has {len(cell_shifts)} entries but there are {len(sizes)} cells")
            parts = []
            for c, (s, k) in enumerate(zip(cell_shifts, sizes)):
                s = np.asarray(s, dtype=float)
                if s.shape != (k, 2):
                    raise TissueError(
                        f"cell {c}: cell_shifts must have shape ({k}, 2), got {s.shape}")
                if not np.all(np.isfinite(s)) or np.any(s != np.round(s)):
                    raise TissueError(f"cell {c}: cell_shifts must be integers")
                parts.append(s.astype(np.int64))
            shifts = np.concatenate(parts)
        topo = cls(n_vertices, offsets, corner_vertex, shifts)
        topo._check_repeats()
        return topo

    def _check_repeats(self):
        cc = self.corner_cell
        key = cc * (self.n_vertices + 1) + self.corner_vertex
        uniq, counts = np.unique(key, return_counts=True)
        if (counts > 1).any():
            k = uniq[counts > 1][0]
            raise TissueError(
                f"cell {k // (self.n_vertices + 1)} visits vertex {k % (self.n_vertices + 1)} "
                "more than once")

    # -- sizes ---------------------------------------------------------------------------------
    @property
    def n_cells(self) -> int:
        return len(self.cell_offsets) - 1

    @property
    def n_corners(self) -> int:
        return len(self.corner_vertex)

    @cached_property
    def cell_sizes(self) -> np.ndarray:
        """Number of vertices of each cell, shape (C,)."""
        return np.diff(self.cell_offsets)

    # -- corner navigation ---------------------------------------------------------------------
    @cached_property
    def corner_cell(self) -> np.ndarray:
        """Cell of every corner, shape (K,)."""
        return np.repeat(np.arange(self.n_cells), self.cell_sizes)

    @cached_property
    def corner_next(self) -> np.ndarray:
        """Index of the next (counter-clockwise) corner in the same cell, shape (K,)."""
        nxt = np.arange(1, self.n_corners + 1)
        nxt[self.cell_offsets[1:] - 1] = self.cell_offsets[:-1]
        return nxt

    @cached_property
    def corner_prev(self) -> np.ndarray:
        """Index of the previous corner in the same cell, shape (K,)."""
        prv = np.arange(-1, self.n_corners - 1)
        prv[self.cell_offsets[:-1]] = self.cell_offsets[1:] - 1
        return prv

    @cached_property
    def corner_first(self) -> np.ndarray:
        """Index of the first corner of each corner's cell, shape (K,)."""
        return self.cell_offsets[:-1][self.corner_cell]

    def cells(self) -> list[np.ndarray]:
        """The vertex cycles as a list of arrays."""
        return np.split(self.corner_vertex, self.cell_offsets[1:-1])

    def cell_shifts(self) -> list[np.ndarray]:
        """The per-corner image shifts as a list of (k_c, 2) arrays."""
        return np.split(self.corner_shift, self.cell_offsets[1:-1])

    # -- edges ---------------------------------------------------------------------------------
    @cached_property
    def edges(self) -> Edges:
        """Undirected edges, each once, with the cells they border.

        Raises
        ------
        TissueError
            If an edge is used by more than two cells, or twice in the same direction (two cells
            that overlap instead of meeting back to back).
        """
        a = self.corner_vertex
        b = self.corner_vertex[self.corner_next]
        ds = self.corner_shift[self.corner_next] - self.corner_shift
        flip = (b < a) | ((b == a) & ((ds[:, 0] < 0) | ((ds[:, 0] == 0) & (ds[:, 1] < 0))))
        lo = np.where(flip, b, a)
        hi = np.where(flip, a, b)
        sh = np.where(flip[:, None], -ds, ds)
        key = np.stack([lo, hi, sh[:, 0], sh[:, 1]], axis=1)
        uniq, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
        inverse = inverse.ravel()
        if (counts > 2).any():
            e = np.flatnonzero(counts > 2)[0]
            raise TissueError(
                f"edge between vertices {uniq[e, 0]} and {uniq[e, 1]} borders {counts[e]} cells; "
                "an edge borders at most two")
        n_e = len(uniq)
        cells = -np.ones((n_e, 2), dtype=np.int64)
        direction = -np.ones((n_e, 2), dtype=np.int64)
        order = np.argsort(inverse, kind="stable")
        inv_sorted = inverse[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = inv_sorted[1:] != inv_sorted[:-1]
        col = np.where(first, 0, 1)
        cells[inv_sorted, col] = self.corner_cell[order]
        direction[inv_sorted, col] = flip[order]
        both = cells[:, 1] >= 0
        same = both & (direction[:, 0] == direction[:, 1])
        if same.any():
            e = np.flatnonzero(same)[0]
            raise TissueError(
                f"cells {cells[e, 0]} and {cells[e, 1]} both run along the edge from vertex "
                f"{uniq[e, 0]} to {uniq[e, 1]} in the same direction: one of them is clockwise "
                "or they overlap")
        return Edges(uniq[:, :2].copy(), uniq[:, 2:].copy(), cells, inverse.astype(np.int64))

    @cached_property
    def vertex_valence(self) -> np.ndarray:
        """Number of cells at each vertex, shape (V,)."""
        return np.bincount(self.corner_vertex, minlength=self.n_vertices)

    def to_dict(self) -> dict:
        return {"cells": [c.tolist() for c in self.cells()],
                "cell_shifts": [s.tolist() for s in self.cell_shifts()]}
