"""Tissue builders: a single hexagon, the (noisy) regular tissue, the irregular Voronoi tissue.

Every builder that uses randomness takes an explicit ``seed`` (an int or a numpy ``Generator``)
and is reproducible. Every builder validates what it makes
(:func:`~vertexpulse.tissue.validation.check_tissue`
with three-fold vertices required for the periodic tissues).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vertexpulse.errors import TissueError
from vertexpulse.mesh.topology import Topology
from vertexpulse.space.plane import PeriodicBox, Plane
from vertexpulse.tissue.tissue import Tissue
from vertexpulse.tissue.validation import check_tissue
from vertexpulse.tissue.voronoi import hard_disk_centres, periodic_voronoi_polygons

__all__ = ["hexagon", "flower", "regular_tissue", "regular_box", "from_polygons",
           "voronoi_tissue"]

SQRT3 = np.sqrt(3.0)


def hexagon(side: float = 1.0) -> Tissue:
    """A single regular pointy-top hexagon of side ``side`` centred at the origin (open plane).

    Area ``3 sqrt(3) a^2 / 2`` and perimeter ``6 a`` (paper Sec. III).
    """
    ang = np.pi / 2 + np.arange(6) * np.pi / 3          # counter-clockwise from the top vertex
    verts = side * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return Tissue.from_cells(verts, [list(range(6))])


def flower(noise: float = 0.0, seed=0) -> Tissue:
    """Seven pointy-top hexagons of side 1 on the open plane: a centre cell and its ring.

    Parameters
    ----------
    noise : float
        Standard deviation of Gaussian noise on both coordinates of every vertex.
    seed : int or numpy.random.Generator
    """
    ang = np.pi / 2 + np.arange(6) * np.pi / 3
    hexa = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    centres = [np.zeros(2)] + [SQRT3 * np.array([np.cos(a), np.sin(a)])
                               for a in np.arange(6) * np.pi / 3]
    t = from_polygons([c + hexa for c in centres])
    verts = t.vertices + noise * np.random.default_rng(seed).standard_normal(t.vertices.shape)
    tissue = t.with_vertices(verts)
    check_tissue(tissue)
    return tissue


def from_polygons(polygons, box=None, tol: float = 1e-7) -> Tissue:
    """Build a tissue from explicit polygon corners, merging coincident vertices.

    Parameters
    ----------
    polygons : sequence of ndarray of shape (k_c, 2)
        Counter-clockwise corners of each cell, unwrapped (a cell is one contiguous polygon).
    box : (float, float) or None
        Periodic box: corners that coincide modulo the box become one vertex, and the image shift
        of each corner is recorded.
    tol : float
        Distance under which two corners are the same vertex.

    Returns
    -------
    Tissue
        Not yet validated; vertex positions lie in ``[0, L)`` for a periodic box.
    """
    sizes = [len(poly) for poly in polygons]
    pts = np.concatenate([np.asarray(poly, dtype=float) for poly in polygons])
    if box is not None:
        box = np.asarray(box, dtype=float)
        wrapped = np.mod(pts, box)
        wrapped[np.isclose(wrapped, box, atol=tol, rtol=0)] = 0.0
        tree = cKDTree(wrapped, boxsize=box)
    else:
        wrapped = pts
        tree = cKDTree(wrapped)
    pairs = tree.query_pairs(tol, output_type="ndarray")
    n = len(pts)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    n_v, label = connected_components(graph, directed=False)
    # representative position of each vertex: its first corner (wrapped)
    first = np.full(n_v, -1)
    first[label[::-1]] = np.arange(n)[::-1]
    verts = wrapped[first]
    if box is not None:
        shift_f = (pts - verts[label]) / box
        shifts = np.round(shift_f).astype(np.int64)
        if np.abs(shift_f - shifts).max() > 1e-6:
            raise TissueError("corners merged into one vertex do not differ by box vectors")
    else:
        shifts = np.zeros((n, 2), dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    topo = Topology.from_cells(n_v, np.split(label, offsets[1:-1]),
                               np.split(shifts, offsets[1:-1]))
    space = Plane() if box is None else PeriodicBox(tuple(box))
    return Tissue(topo, verts, space)


def regular_box(n_cols: int, n_rows: int) -> tuple[float, float]:
    """Box ``(n_cols sqrt(3), 1.5 n_rows)`` of the pointy-top lattice of side 1."""
    return (n_cols * SQRT3, 1.5 * n_rows)


def regular_tissue(n_cols: int = 6, n_rows: int = 8, noise: float = 0.1, seed=0) -> Tissue:
    """The regular pointy-top hexagonal tissue of side 1 in a periodic box, with vertex noise.

    Parameters
    ----------
    n_cols, n_rows : int
        Cells per row and number of rows (``n_rows`` even). 6 x 8 gives the paper's 48 cells in
        ``6 sqrt(3) x 12``; 19 x 26 the 494 cells in ``19 sqrt(3) x 39`` (Sec. IV).
    noise : float
        Standard deviation of the independent Gaussian noise on both coordinates of every vertex
        (model note: ``a / 10``).
    seed : int or numpy.random.Generator

    Notes
    -----
    Column pitch sqrt(3), row pitch 1.5, odd rows shifted by sqrt(3)/2 (model note "Tissues").
    """
    if n_rows % 2:
        raise TissueError(f"the periodic hexagonal lattice needs an even number of rows, got "
                          f"{n_rows}")
    if n_cols < 2 or n_rows < 2:
        raise TissueError("the periodic hexagonal lattice needs at least 2 columns and 2 rows")
    rng = np.random.default_rng(seed)
    box = regular_box(n_cols, n_rows)
    jj, ii = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    cx = SQRT3 * (ii + 0.5 * (jj % 2) + 0.5)
    cy = 1.5 * jj + 1.0
    centres = np.stack([cx.ravel(), cy.ravel()], axis=1)
    ang = np.pi / 2 + np.arange(6) * np.pi / 3
    hexa = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    polys = centres[:, None, :] + hexa[None, :, :]
    tissue = from_polygons(list(polys), box=box)
    verts = tissue.vertices + noise * rng.standard_normal(tissue.vertices.shape)
    tissue = tissue.with_vertices(verts)
    check_tissue(tissue, require_threefold=True)
    return tissue


def voronoi_tissue(n_cells: int = 48, box=None, phi: float = 0.71, seed=0,
                   sweeps: int = 1000) -> Tissue:
    """Irregular tissue: periodic Voronoi of an equilibrated hard-disk fluid (model note).

    Parameters
    ----------
    n_cells : int
        Number of cells (disks).
    box : (float, float), optional
        Box size; by default the regular tissue's box for 48 or 494 cells.
    phi : float
        Disk area fraction (0.71, below freezing).
    seed : int or numpy.random.Generator
    sweeps : int
        Monte Carlo sweeps at fixed ``phi`` after the growth phase (at least 1000 by default).
    """
    if box is None:
        default = {48: (6, 8), 494: (19, 26)}
        if n_cells not in default:
            raise TissueError(f"no default box for {n_cells} cells: give box=(Lx, Ly)")
        box = regular_box(*default[n_cells])
    rng = np.random.default_rng(seed)
    centres = hard_disk_centres(n_cells, box, phi=phi, rng=rng, sweeps=sweeps)
    tissue = from_polygons(periodic_voronoi_polygons(centres, box), box=box)
    check_tissue(tissue, require_threefold=True)
    return tissue
