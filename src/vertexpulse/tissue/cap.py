"""A synthetic tissue on a spherical cap (for tests and twin experiments; no data needed)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import SphericalVoronoi

from vertexpulse.errors import TissueError
from vertexpulse.mesh.topology import Topology
from vertexpulse.space.sphere import Sphere, sphere_geometry
from vertexpulse.tissue.t1 import BUILD_MIN_EDGE, edge_lengths, swap_short_edges
from vertexpulse.tissue.tissue import Tissue

__all__ = ["spherical_cap_tissue"]


def spherical_cap_tissue(n_cells: int = 40, radius: float = 1.0, cap_angle: float = 0.6,
                         seed=0, lloyd: int = 3) -> Tissue:
    """A synthetic tissue on a spherical cap (for tests; no data needed).

    ``n_cells`` seeded random points on the cap ``theta < cap_angle`` around ``+z``, plus points
    of the same density on a band outside it (and the south pole), relaxed by ``lloyd`` Lloyd
    steps; the spherical Voronoi diagram of all points (``scipy.spatial.SphericalVoronoi``); the
    cells whose generator lies in the cap and whose vertices all lie in it are kept, oriented
    counter-clockwise seen from outside (``A > 0``), with merged vertices. The vertices of the
    cells on the patch border (cells with a border edge) are ``prescribed``. Swappable edges
    shorter than :data:`~vertexpulse.tissue.t1.BUILD_MIN_EDGE` (0.02) times the mean edge are
    T1-swapped (:func:`~vertexpulse.tissue.t1.swap_short_edges`), so a run starts with no edge
    at its ``l_T1``; short edges at the prescribed border stay.

    Returns
    -------
    Tissue
        Space :class:`Sphere` ``(radius)``. Fewer than ``n_cells`` cells (the cap's border ring
        is dropped).

    Raises
    ------
    TissueError
        If fewer than one cell survives, or a cell has fewer than 3 vertices or a non-positive
        area.
    """
    n_cells = int(n_cells)
    if n_cells < 4:
        raise TissueError("spherical_cap_tissue needs at least 4 cells")
    if not 0 < cap_angle < np.pi:
        raise TissueError(f"cap_angle must lie in (0, pi), got {cap_angle}")
    rng = np.random.default_rng(seed)
    cap_area = 2 * np.pi * (1 - np.cos(cap_angle))
    spacing = np.sqrt(cap_area / n_cells)
    outer = min(np.pi - 0.5 * spacing, cap_angle + 4 * spacing)

    def sample(n, t0, t1):
        u = rng.uniform(np.cos(t1), np.cos(t0), n)
        phi = rng.uniform(0, 2 * np.pi, n)
        s = np.sqrt(1 - u * u)
        return np.stack([s * np.cos(phi), s * np.sin(phi), u], axis=1)

    band_area = 2 * np.pi * (np.cos(cap_angle) - np.cos(outer))
    n_band = max(8, int(round(n_cells * band_area / cap_area)))
    pts = np.concatenate([sample(n_cells, 0.0, cap_angle), sample(n_band, cap_angle, outer),
                          [[0.0, 0.0, -1.0]]])
    for _ in range(int(lloyd)):
        sv = SphericalVoronoi(pts, 1.0)
        new = np.array([sv.vertices[reg].mean(axis=0) for reg in sv.regions])
        new /= np.linalg.norm(new, axis=1)[:, None]
        new[-1] = pts[-1]
        pts = new
    sv = SphericalVoronoi(pts * radius, radius)
    sv.sort_vertices_of_regions()
    cos_cap = np.cos(cap_angle)
    verts = sv.vertices
    inside_v = verts[:, 2] / radius >= cos_cap
    # merge coincident Voronoi vertices
    key = np.round(verts / (radius * 1e-9)).astype(np.int64)
    _, merge = np.unique(key, axis=0, return_inverse=True)
    merge = merge.ravel()
    rep = np.zeros((merge.max() + 1, 3))                 # position of each merged vertex
    rep[merge] = verts
    cells = []
    for i, reg in enumerate(sv.regions):
        if pts[i, 2] < cos_cap or not inside_v[reg].all():
            continue
        cyc = merge[np.asarray(reg)]
        keep = np.ones(len(cyc), dtype=bool)
        keep[1:] = cyc[1:] != cyc[:-1]
        if len(cyc) > 1 and cyc[-1] == cyc[0]:
            keep[-1] = False
        cyc = cyc[keep]
        if len(cyc) < 3:
            continue
        cells.append(cyc)
    if not cells:
        raise TissueError("no cell of the spherical cap survived; raise n_cells or cap_angle")
    # counter-clockwise seen from outside: a positive sphere area n . S
    topo = Topology.from_cells(len(rep), cells)
    area = sphere_geometry(rep[topo.corner_vertex], topo).area
    cells = [cyc[::-1] if a < 0 else cyc for cyc, a in zip(cells, area)]
    used = np.unique(np.concatenate(cells))
    remap = -np.ones(len(rep), dtype=np.int64)
    remap[used] = np.arange(len(used))
    cells = [remap[c] for c in cells]
    topo = Topology.from_cells(len(used), cells)
    vertices = rep[used]
    edges = topo.edges
    border_cells = np.unique(edges.cells[edges.is_border, 0])
    in_border = np.isin(topo.corner_cell, border_cells)
    prescribed = np.unique(topo.corner_vertex[in_border])
    tissue = Tissue(topo, vertices, Sphere(radius), prescribed)
    g = sphere_geometry(tissue.corner_positions(), topo)
    if (topo.cell_sizes < 3).any() or not (g.area > 0).all():
        raise TissueError("spherical cap tissue has a degenerate or clockwise cell")
    mean = float(np.mean(edge_lengths(tissue)))
    tissue, _ = swap_short_edges(tissue, BUILD_MIN_EDGE * mean, 1.5 * BUILD_MIN_EDGE * mean)
    return tissue
