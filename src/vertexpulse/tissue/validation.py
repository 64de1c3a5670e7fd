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
5. periodic box only: no border edge (a hole), the cell areas sum to the box area, and no cell
   spans more than half the box along an axis (its corners' extent, unwrapped; the minimum
   image of its edges would be ambiguous);
6. open plane only: no two cells overlap (:func:`check_no_overlap`: crossing edges, overlapping
   corners at a shared vertex, a piece of the patch inside a cell of another);
7. with ``require_threefold``: every vertex belongs to exactly three cells.

The planar checks (2, 3, 5) need two-dimensional corner positions; for a space of another
dimension (the sphere) only the topological checks run.
"""

from __future__ import annotations

import numpy as np

from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vertexpulse.errors import TissueError
from vertexpulse.space.polygon import cell_areas

__all__ = ["check_tissue", "check_simple", "check_no_overlap"]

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
            _check_span(p, topo, np.asarray(tissue.space.box, dtype=float))
    elif planar:
        check_no_overlap(tissue.vertices, topo)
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


def _segments_meet(a, b, c, d, ltol, ends: bool = True) -> np.ndarray:
    """Whether segments ``a b`` and ``c d`` (arrays of shape (..., 2)) intersect or touch.

    The classic orientation test: a proper crossing when each segment's end points lie strictly
    on opposite sides of the other, or contact when an end point is collinear with the other
    segment (orientation within ``ltol * |segment|``) and lies within it (to ``ltol``).
    ``ltol`` has the shape of the leading axes (broadcastable). With ``ends = False`` an end
    point within ``ltol`` of an end point of the other segment is no contact (edges of two cells
    that coincide end to end, drawn with distinct vertex ids); a T-junction, or collinear
    edges that overlap in part, still are.
    """
    tol1 = ltol * np.hypot(*np.moveaxis(b - a, -1, 0))
    tol2 = ltol * np.hypot(*np.moveaxis(d - c, -1, 0))
    o1 = _orient(_cross(b - a, c - a), tol1)
    o2 = _orient(_cross(b - a, d - a), tol1)
    o3 = _orient(_cross(d - c, a - c), tol2)
    o4 = _orient(_cross(d - c, b - c), tol2)
    proper = (o1 * o2 < 0) & (o3 * o4 < 0)

    def on(p, q, x):
        hit = _within(p, q, x, ltol)
        if not ends:
            hit &= (np.hypot(*np.moveaxis(x - p, -1, 0)) > ltol) & \
                (np.hypot(*np.moveaxis(x - q, -1, 0)) > ltol)
        return hit

    touch = (((o1 == 0) & on(a, b, c)) | ((o2 == 0) & on(a, b, d))
             | ((o3 == 0) & on(c, d, a)) | ((o4 == 0) & on(c, d, b)))
    return proper | touch


# -- periodic span -------------------------------------------------------------------------------
def _check_span(p: np.ndarray, topo, box: np.ndarray) -> None:
    """Raise if an edge of a cell (unwrapped corners ``p``, shape (K, 2)) is longer than half
    the periodic box (shape (2,)) along an axis: it is then no longer the minimum image, and a
    box much wider than the tissue stretches the cells across it. (A cell as a whole may span
    more than half the box: a tissue of a few cells is legitimate.)"""
    e = p[topo.corner_next] - p
    ratio = np.abs(e) / box
    k, ax = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    if ratio[k, ax] > 0.5 + 1e-12:
        v = topo.corner_vertex
        raise TissueError(
            f"cell {int(topo.corner_cell[k])}: its edge from vertex {int(v[k])} to vertex "
            f"{int(v[topo.corner_next[k]])} spans {abs(e[k, ax]):.6g} along {'xy'[ax]}, more "
            f"than half the periodic box ({box[ax]:.6g}): the box does not fit the vertices "
            "(or the tissue has too few cells for its box)")


# -- overlap of an open patch --------------------------------------------------------------------
#: Tolerance of the overlap tests: angles (radians) and lengths relative to the edges compared.
OVERLAP_ATOL = 1e-9


def check_no_overlap(r: np.ndarray, topo) -> None:
    """Raise if two cells of an open planar patch overlap.

    Parameters
    ----------
    r : ndarray of shape (V, 2)
        Vertex positions (open plane: every corner is its vertex).
    topo : Topology
        Cells already checked simple and counter-clockwise, edges manifold.

    Raises
    ------
    TissueError
        Naming the two cells (and their edges or shared vertex).

    Notes
    -----
    Two simple counter-clockwise cells overlap only if (i) an edge of one crosses an edge of
    the other that shares no vertex with it, or an end point of one lies inside the other (a
    T-junction; edges that coincide end to end, drawn by two cells with distinct vertex ids at
    the same places, are no overlap), (ii) their corners at a shared vertex
    overlap (the wedges between each corner's outgoing and incoming edges, sorted by angle about
    the vertex, must follow each other without overlap; this includes a fold, where the angles
    around an inner vertex sum to more than 2 pi), or (iii) a connected piece of the patch lies
    inside a cell it does not touch. (i) uses a k-d tree over the edge midpoints: two segments
    of lengths ``l1, l2`` meet only if their midpoints are within ``(l1 + l2) / 2``; edges more
    than four times the median length are tested against all edges. (iii) tests one vertex of
    every connected piece against the cells whose circumscribing disk holds it (a probe on the
    cell's boundary, within ``OVERLAP_ATOL`` times its radius, only touches it). The cost is
    ``O(E log E)``.
    """
    r = np.asarray(r, dtype=float)
    _check_corner_wedges(r, topo)
    _check_edge_crossings(r, topo)
    _check_nested_pieces(r, topo)


def _check_corner_wedges(r: np.ndarray, topo) -> None:
    """(ii) of :func:`check_no_overlap`: the corners around each vertex do not overlap."""
    v = topo.corner_vertex
    d_out = r[v[topo.corner_next]] - r[v]
    d_in = r[v[topo.corner_prev]] - r[v]
    start = np.arctan2(d_out[:, 1], d_out[:, 0])                   # (K,)
    angle = np.mod(np.arctan2(d_in[:, 1], d_in[:, 0]) - start, 2.0 * np.pi)
    order = np.lexsort((start, v))
    vs, ss, end = v[order], start[order], start[order] + angle[order]
    first = np.concatenate([[True], vs[1:] != vs[:-1]])
    group_first = np.maximum.accumulate(np.where(first, np.arange(len(vs)), 0))
    last = np.concatenate([vs[1:] != vs[:-1], [True]])
    nxt = np.where(last, group_first, np.arange(len(vs)) + 1)
    nxt_start = ss[nxt] + np.where(last, 2.0 * np.pi, 0.0)
    bad = np.flatnonzero(end > nxt_start + OVERLAP_ATOL)
    if bad.size:
        i = bad[0]
        a, b = int(topo.corner_cell[order[i]]), int(topo.corner_cell[order[nxt[i]]])
        pair = f"cells {min(a, b)} and {max(a, b)} overlap" if a != b else \
            f"cell {a} overlaps itself"
        raise TissueError(f"{pair} at vertex {int(vs[i])}: their corners there cover the "
                          "same angle (a fold of the patch)")


def _candidate_pairs(mid: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Pairs ``(i, j)``, ``i < j``, of segments (midpoints (E, 2), half lengths (E,)) whose
    midpoints are within ``half_i + half_j``, shape (P, 2); a superset of the meeting pairs."""
    long = half > 4.0 * np.median(half)
    short = np.flatnonzero(~long)
    tree = cKDTree(mid[short])
    pairs = [short[tree.query_pairs(2.0 * half[short].max(), output_type="ndarray")]
             if short.size > 1 else np.empty((0, 2), dtype=np.int64)]
    for i in np.flatnonzero(long):
        j = np.flatnonzero(np.hypot(*(mid - mid[i]).T) <= half + half[i])
        j = j[j != i]
        pairs.append(np.stack([np.minimum(i, j), np.maximum(i, j)], axis=1))
    p = np.concatenate(pairs).reshape(-1, 2)
    return np.unique(p, axis=0) if long.any() else p


def _check_edge_crossings(r: np.ndarray, topo) -> None:
    """(i) of :func:`check_no_overlap`: edges that share no vertex do not meet."""
    ev = topo.edges.vertices
    if len(ev) < 2:
        return
    a, b = r[ev[:, 0]], r[ev[:, 1]]
    half = 0.5 * np.hypot(*(b - a).T)
    pairs = _candidate_pairs(0.5 * (a + b), half)
    i, j = pairs[:, 0], pairs[:, 1]
    keep = ((ev[i, 0] != ev[j, 0]) & (ev[i, 0] != ev[j, 1]) & (ev[i, 1] != ev[j, 0])
            & (ev[i, 1] != ev[j, 1]))
    i, j = i[keep], j[keep]
    for lo in range(0, len(i), 1 << 20):                      # bounded memory
        ii, jj = i[lo:lo + (1 << 20)], j[lo:lo + (1 << 20)]
        o = a[ii]
        ltol = OVERLAP_ATOL * (half[ii] + half[jj])
        hit = np.flatnonzero(_segments_meet(a[ii] - o, b[ii] - o, a[jj] - o, b[jj] - o, ltol,
                                            ends=False))
        if hit.size:
            e, f = int(ii[hit[0]]), int(jj[hit[0]])
            ce = [int(c) for c in topo.edges.cells[e] if c >= 0]
            cf = [int(c) for c in topo.edges.cells[f] if c >= 0]
            raise TissueError(
                f"cells overlap: the edge between vertices {int(ev[e, 0])} and {int(ev[e, 1])} "
                f"(cell {'/'.join(map(str, ce))}) meets the edge between vertices "
                f"{int(ev[f, 0])} and {int(ev[f, 1])} (cell {'/'.join(map(str, cf))})")


def _check_nested_pieces(r: np.ndarray, topo) -> None:
    """(iii) of :func:`check_no_overlap`: no connected piece lies inside a cell."""
    ev = topo.edges.vertices
    n_v = topo.n_vertices
    graph = coo_matrix((np.ones(len(ev)), (ev[:, 0], ev[:, 1])), shape=(n_v, n_v))
    n_pieces, label = connected_components(graph, directed=False)
    probe = np.full(n_pieces, -1)
    probe[label[::-1]] = np.arange(n_v)[::-1]                 # the first vertex of every piece
    cc, v = topo.corner_cell, topo.corner_vertex
    centre = np.zeros((topo.n_cells, 2))
    np.add.at(centre, cc, r[v])
    centre /= topo.cell_sizes[:, None]
    radius = np.zeros(topo.n_cells)
    np.maximum.at(radius, cc, np.hypot(*(r[v] - centre[cc]).T))
    tree = cKDTree(r[probe])
    hits = tree.query_ball_point(centre, radius * (1.0 + 1e-9) + 1e-300)
    cell = np.repeat(np.arange(topo.n_cells), [len(h) for h in hits])
    if not cell.size:
        return
    pt = probe[np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])]
    own = label[v[topo.cell_offsets[cell]]] == label[pt]      # a piece never nests in itself
    cell, pt = cell[~own], pt[~own]
    sizes = topo.cell_sizes[cell]
    for k in np.unique(sizes):
        sel = np.flatnonzero(sizes == k)
        c, q = cell[sel], pt[sel]
        poly = r[v[topo.cell_offsets[c][:, None] + np.arange(k)]] - r[q][:, None, :]  # (n, k, 2)
        x0, y0 = poly[..., 0], poly[..., 1]
        x1, y1 = np.roll(x0, -1, axis=1), np.roll(y0, -1, axis=1)
        side = x0 * y1 - x1 * y0
        winding = (np.sum((y0 <= 0) & (y1 > 0) & (side > 0), axis=1)
                   - np.sum((y0 > 0) & (y1 <= 0) & (side < 0), axis=1))
        # distance from the probe (the origin) to every edge: touching is no overlap
        ex, ey = x1 - x0, y1 - y0
        w = np.clip(-(x0 * ex + y0 * ey) / np.maximum(ex * ex + ey * ey, 1e-300), 0.0, 1.0)
        dist = np.hypot(x0 + w * ex, y0 + w * ey).min(axis=1)
        inside = np.flatnonzero((winding != 0) & (dist > OVERLAP_ATOL * radius[c]))
        if inside.size:
            i = inside[0]
            raise TissueError(f"cells overlap: vertex {int(q[i])} (of a piece of the patch that "
                              f"shares no vertex with cell {int(c[i])}) lies inside cell "
                              f"{int(c[i])}")
