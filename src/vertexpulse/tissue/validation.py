"""Validation of a tissue: topology, orientation, simplicity, tiling and vertex valence.

Every check is vectorised: cells are grouped by their number of corners and tested as
``(n_cells, k, 2)`` blocks, so a 50 000-cell tissue is checked in well under a second. The first
problem found is raised as one :class:`~vertexpulse.errors.TissueError` whose message names the
cell, edge or vertex.

Order of the checks (the first failing one is reported):

1. every vertex belongs to at least one cell;
2. every cell is simple (no two non-adjacent edges of a cell meet);
3. every cell is counter-clockwise (positive signed area);
4. the edges build: no edge borders more than two cells, or two cells in the same direction;
5. periodic box only: no border edge (a hole), and the cell areas sum to the box area;
6. with ``require_threefold``: every vertex belongs to exactly three cells.

The planar checks (2, 3, 5) need two-dimensional corner positions; for a space of another
dimension (the sphere) only the topological checks run.
"""

from __future__ import annotations

import numpy as np

from vertexpulse.errors import TissueError
from vertexpulse.space.polygon import cell_areas

__all__ = ["check_tissue", "check_simple"]

#: Tolerance of the segment-intersection test, relative to the extent of the cell.
SIMPLE_RTOL = 1e-10


def check_tissue(tissue, *, require_threefold: bool = False, area_rtol: float = 1e-9) -> None:
    """Check that a tissue is well formed; raise on the first problem.

    Parameters
    ----------
    tissue : Tissue
        The tissue to check. NaN/inf coordinates, out-of-range indices and cells with fewer than
        three vertices are already rejected by :class:`~vertexpulse.tissue.Tissue` and
        :class:`~vertexpulse.mesh.Topology`.
    require_threefold : bool
        Require every vertex to belong to exactly three cells.
    area_rtol : float
        Relative tolerance on ``sum(cell areas) == box area`` in a periodic box.

    Raises
    ------
    TissueError
        With one message naming the offending cell, edge or vertex.
    """
    topo = tissue.topology
    _check_vertices_used(topo.vertex_valence)
    planar = tissue.space.dim == 2
    if planar:
        p = tissue.corner_positions()
        check_simple(p, topo)
        areas = cell_areas(p, topo)
        _check_orientation(areas)
    edges = topo.edges                      # raises TissueError on a non-manifold edge
    if tissue.space.periodic:
        _check_no_border(edges)
        if planar:
            _check_tiling(areas, tissue.space.area(), area_rtol)
    if require_threefold:
        _check_threefold(topo.vertex_valence)


def _check_vertices_used(valence: np.ndarray) -> None:
    """Raise if a vertex belongs to no cell; ``valence`` has shape (V,)."""
    unused = np.flatnonzero(valence == 0)
    if unused.size:
        raise TissueError(f"vertex {int(unused[0])} belongs to no cell")


def _check_orientation(areas: np.ndarray) -> None:
    """Raise if a cell's signed area (shape (C,)) is not positive."""
    bad = np.flatnonzero(~(areas > 0))
    if not bad.size:
        return
    c = int(bad[0])
    if areas[c] < 0:
        raise TissueError(f"cell {c} is clockwise (signed area {areas[c]:.6g}); cells must list "
                          "their vertices counter-clockwise")
    raise TissueError(f"cell {c} is degenerate (signed area {areas[c]:.6g}); cells must have a "
                      "positive area")


def _check_no_border(edges) -> None:
    """Raise if an edge of a periodic tissue borders a single cell (a hole)."""
    border = np.flatnonzero(edges.is_border)
    if border.size:
        e = int(border[0])
        a, b = (int(v) for v in edges.vertices[e])
        raise TissueError(
            f"edge between vertices {a} and {b} borders only cell {int(edges.cells[e, 0])}: in a "
            "periodic box every edge borders two cells (the tissue has a hole)")


def _check_tiling(areas: np.ndarray, box_area: float, rtol: float) -> None:
    """Raise if the cell areas (shape (C,)) do not sum to the box area."""
    total = float(np.sum(areas))
    if not abs(total - box_area) <= rtol * box_area:
        raise TissueError(f"cell areas sum to {total!r} but the periodic box has area "
                          f"{box_area!r}: the cells do not tile the box")


def _check_threefold(valence: np.ndarray) -> None:
    """Raise if a vertex does not belong to exactly three cells; ``valence`` has shape (V,)."""
    bad = np.flatnonzero(valence != 3)
    if bad.size:
        v = int(bad[0])
        raise TissueError(f"vertex {v} belongs to {int(valence[v])} cells; three-fold vertices "
                          "are required")


# -- simplicity ----------------------------------------------------------------------------------
def check_simple(p: np.ndarray, topo) -> None:
    """Raise if two non-adjacent edges of the same cell intersect or touch.

    Parameters
    ----------
    p : ndarray of shape (K, 2)
        Corner positions.
    topo : Topology

    Raises
    ------
    TissueError
        Naming the first such cell and the vertex ids of both edges.

    Notes
    -----
    Cells are grouped by their number of corners ``k``; each group is tested as one
    ``(n, m)`` block over its ``m = k (k - 3) / 2`` pairs of non-adjacent edges. Coordinates are
    taken relative to each cell's first corner. A corner within ``SIMPLE_RTOL * extent`` of the line
    of another edge counts as collinear with it (``extent`` is the cell's size), so a vertex lying
    on another edge of its own cell is an intersection too.
    """
    found = []                                   # (cell, corner i, corner j)
    sizes = topo.cell_sizes
    for k in np.unique(sizes):
        if k < 4:
            continue                             # a triangle has no non-adjacent edges
        cells = np.flatnonzero(sizes == k)
        hit = _first_crossing(p, topo.cell_offsets[cells], int(k))
        if hit is not None:
            row, i, j = hit
            found.append((int(cells[row]), i, j))
    if not found:
        return
    c, i, j = min(found)
    start = topo.cell_offsets[c]
    k = int(topo.cell_sizes[c])
    v = topo.corner_vertex[start:start + k]
    raise TissueError(
        f"cell {c} is self-intersecting: its edge from vertex {int(v[i])} to "
        f"{int(v[(i + 1) % k])} meets its edge from vertex {int(v[j])} to {int(v[(j + 1) % k])}")


def _nonadjacent_pairs(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Edge index pairs ``(i, j)``, ``i < j``, of a k-gon that share no corner, shapes (m,)."""
    i, j = np.triu_indices(k, 2)
    keep = ~((i == 0) & (j == k - 1))
    return i[keep], j[keep]


def _first_crossing(p: np.ndarray, starts: np.ndarray, k: int):
    """First ``(row, i, j)`` of a k-gon block whose edges ``i`` and ``j`` meet, or None.

    Parameters
    ----------
    p : ndarray of shape (K, 2)
        Corner positions.
    starts : ndarray of int, shape (n,)
        First corner of every cell of the block.
    k : int
        Number of corners of every cell of the block.
    """
    q = p[starts[:, None] + np.arange(k)]                 # (n, k, 2)
    q = q - q[:, :1]
    extent = np.max(np.abs(q), axis=(1, 2))               # (n,)
    ltol = (SIMPLE_RTOL * extent)[:, None]                # (n, 1), a length
    i, j = _nonadjacent_pairs(k)
    a, b = q[:, i], q[:, (i + 1) % k]                     # (n, m, 2)
    c, d = q[:, j], q[:, (j + 1) % k]
    hit = _segments_meet(a, b, c, d, ltol)                # (n, m)
    rows, pairs = np.nonzero(hit)
    if not rows.size:
        return None
    return int(rows[0]), int(i[pairs[0]]), int(j[pairs[0]])


def _orient(o: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Sign of an orientation with a dead band ``|o| <= tol``, as -1, 0 or 1."""
    return np.where(o > tol, 1, np.where(o < -tol, -1, 0))


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _within(a: np.ndarray, b: np.ndarray, x: np.ndarray, ltol: np.ndarray) -> np.ndarray:
    """Whether ``x`` (collinear with segment ``a b``) lies in its bounding box grown by ``ltol``."""
    lo = np.minimum(a, b) - ltol[..., None]
    hi = np.maximum(a, b) + ltol[..., None]
    return np.all((x >= lo) & (x <= hi), axis=-1)


def _segments_meet(a, b, c, d, ltol) -> np.ndarray:
    """Whether segments ``a b`` and ``c d`` (arrays of shape (..., 2)) intersect or touch.

    The classic orientation test: a proper crossing when each segment's end points lie strictly
    on opposite sides of the other, or contact when an end point is collinear with the other
    segment (orientation within ``ltol * |segment|``) and lies within it (to ``ltol``).
    ``ltol`` has the shape of the leading axes (broadcastable).
    """
    tol1 = ltol * np.hypot(*np.moveaxis(b - a, -1, 0))
    tol2 = ltol * np.hypot(*np.moveaxis(d - c, -1, 0))
    o1 = _orient(_cross(b - a, c - a), tol1)
    o2 = _orient(_cross(b - a, d - a), tol1)
    o3 = _orient(_cross(d - c, a - c), tol2)
    o4 = _orient(_cross(d - c, b - c), tol2)
    proper = (o1 * o2 < 0) & (o3 * o4 < 0)
    touch = (((o1 == 0) & _within(a, b, c, ltol)) | ((o2 == 0) & _within(a, b, d, ltol))
             | ((o3 == 0) & _within(c, d, a, ltol)) | ((o4 == 0) & _within(c, d, b, ltol)))
    return proper | touch
