"""Tissue builders: a single hexagon, the (noisy) regular tissue, the irregular Voronoi tissue,
and an open planar patch of it.

Every builder that uses randomness takes an explicit ``seed`` (an int or a numpy ``Generator``)
and is reproducible. Every builder validates what it makes
(:func:`~vertexpulse.tissue.validation.check_tissue`
with three-fold vertices required for the periodic tissues).
"""

from __future__ import annotations

from importlib.resources import files

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vertexpulse.errors import TissueError
from vertexpulse.mesh.topology import Topology
from vertexpulse.space.plane import PeriodicBox, Plane
from vertexpulse.tissue.t1 import BUILD_MIN_EDGE, edge_lengths, swap_short_edges
from vertexpulse.tissue.tissue import Tissue
from vertexpulse.tissue.validation import check_tissue
from vertexpulse.tissue.voronoi import hard_disk_centres, periodic_voronoi_polygons

__all__ = ["hexagon", "flower", "regular_tissue", "regular_box", "from_polygons",
           "lattice_shape", "voronoi_box", "voronoi_tissue", "EMBEDDED_CENTRES",
           "embedded_centres_key", "voronoi_patch"]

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
        Cells per row (at least 2) and number of rows (even, at least 2). 6 x 8 gives the
        paper's 48 cells in ``6 sqrt(3) x 12``; 19 x 26 the 494 cells in ``19 sqrt(3) x 39``
        (Sec. IV).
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
        raise TissueError(f"the periodic hexagonal lattice needs at least 2 columns and 2 rows, "
                          f"got {n_cols} x {n_rows}")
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


#: Mean cell area of the default boxes: the regular hexagon of side 1, ``3 sqrt(3) / 2`` (the
#: length unit ``a`` of the model note, "Units").
CELL_AREA = 1.5 * SQRT3

#: Hard-disk centres shipped with the package (``data/hard_disks.npz``), by
#: ``(n_cells, box, phi, seed, sweeps)``: the 494-cell tissue of the default scene and the 48-cell
#: tissue of the tests, generated by :func:`~vertexpulse.tissue.voronoi.hard_disk_centres`
#: with ``rng = numpy.random.default_rng(seed)`` (regenerate with :func:`embedded_centres_key`
#: and that call; ``tests/test_bounds.py`` checks them bit for bit).
EMBEDDED_CENTRES = {
    (494, regular_box(19, 26), 0.71, 1, 1000): "n494_seed1",
    (48, regular_box(6, 8), 0.71, 1, 1000): "n48_seed1",
}


def lattice_shape(n_cells: int) -> tuple[int, int] | None:
    """Columns and rows of the periodic hexagonal lattice of ``n_cells`` cells whose box is
    nearest a square.

    Parameters
    ----------
    n_cells : int

    Returns
    -------
    (int, int) or None
        ``(cols, rows)`` with ``cols rows = n_cells``, ``cols >= 3``, ``rows >= 4`` even (what
        :func:`regular_tissue` accepts), minimising ``|log(Lx / Ly)|`` of
        :func:`regular_box`, when that aspect lies in ``[3/4, 4/3]``; else None. 48 cells give
        ``(6, 8)`` and 494 cells ``(19, 26)``, the paper's lattices (Sec. IV).
    """
    n = int(n_cells)
    best = None
    for rows in range(4, n // 3 + 1, 2):
        if n % rows:
            continue
        lx, ly = regular_box(n // rows, rows)
        err = abs(float(np.log(lx / ly)))
        if best is None or err < best[0]:
            best = (err, (n // rows, rows))
    return best[1] if best is not None and best[0] <= np.log(4.0 / 3.0) else None


def voronoi_box(n_cells: int) -> tuple[float, float]:
    """Default periodic box of a Voronoi tissue of ``n_cells`` cells: mean cell area
    ``3 sqrt(3) / 2`` (the side-1 hexagon).

    Parameters
    ----------
    n_cells : int

    Returns
    -------
    (float, float)
        The box of the hexagonal lattice of :func:`lattice_shape` when there is one
        (48 cells: ``6 sqrt(3) x 12``; 494 cells: ``19 sqrt(3) x 39``, the paper's boxes,
        Sec. IV); otherwise the square of area ``n_cells 3 sqrt(3) / 2``.

    Notes
    -----
    With the box area ``N 3 sqrt(3) / 2`` the hard-disk diameter at area fraction ``phi`` is
    ``sigma = sqrt(4 phi Lx Ly / (N pi)) = sqrt(6 sqrt(3) phi / pi)`` (1.5325 at ``phi = 0.71``,
    :func:`~vertexpulse.tissue.voronoi.disk_diameter`), whatever ``N``.
    """
    n = int(n_cells)
    if n < 1:
        raise TissueError(f"a tissue needs at least one cell, got {n_cells!r}")
    shape = lattice_shape(n)
    if shape is not None:
        lx, ly = regular_box(*shape)
        return (float(lx), float(ly))
    side = float(np.sqrt(n * CELL_AREA))
    return (side, side)


def embedded_centres_key(n_cells, box, phi, seed, sweeps):
    """The key of :data:`EMBEDDED_CENTRES` for these arguments, or None (a ``Generator`` seed
    is never embedded: its state would not advance)."""
    if isinstance(seed, (bool, np.random.Generator)) or not isinstance(seed, (int, np.integer)):
        return None
    key = (int(n_cells), tuple(float(x) for x in box), float(phi), int(seed), int(sweeps))
    return key if key in EMBEDDED_CENTRES else None


def _embedded_centres(key) -> np.ndarray:
    with files("vertexpulse.tissue").joinpath("data", "hard_disks.npz").open("rb") as f:
        with np.load(f) as data:
            return np.array(data[EMBEDDED_CENTRES[key]])


def voronoi_tissue(n_cells: int = 48, box=None, phi: float = 0.71, seed=0,
                   sweeps: int = 1000) -> Tissue:
    """Irregular tissue: periodic Voronoi of an equilibrated hard-disk fluid (model note).

    Parameters
    ----------
    n_cells : int
        Number of cells (disks).
    box : (float, float), optional
        Box size; by default :func:`voronoi_box` (mean cell area ``3 sqrt(3) / 2``; the regular
        tissue's box for 48 or 494 cells).
    phi : float
        Disk area fraction (0.71, below freezing).
    seed : int or numpy.random.Generator
    sweeps : int
        Monte Carlo sweeps at fixed ``phi`` after the growth phase (at least 1000 by default).

    Raises
    ------
    TissueError
        A box too small for the disks or too few cells for a periodic Voronoi tessellation.

    Notes
    -----
    The centres of :data:`EMBEDDED_CENTRES` (the default scene's 494 cells, seed 1) are read from
    the package instead of recomputed (about 4 s): the same numbers, bit for bit.

    Edges shorter than :data:`~vertexpulse.tissue.t1.BUILD_MIN_EDGE` (0.02) times the mean edge,
    where four cells nearly meet at a point, are T1-swapped to 1.5 times that
    (:func:`~vertexpulse.tissue.t1.swap_short_edges`): a run then starts with no edge at its
    ``l_T1`` (0.01 of the mean edge by default, up to 0.02), and explicit Euler's stability
    limit is set by the cells, not by one near-degenerate junction (the default 494-cell tissue
    had an edge of 7.8e-4 of a mean 1.02, swapped here).
    """
    box = voronoi_box(n_cells) if box is None else tuple(float(x) for x in box)
    key = embedded_centres_key(n_cells, box, phi, seed, sweeps)
    try:
        if key is not None:
            centres = _embedded_centres(key)
        else:
            rng = np.random.default_rng(seed)
            centres = hard_disk_centres(n_cells, box, phi=phi, rng=rng, sweeps=sweeps)
        polygons = periodic_voronoi_polygons(centres, box)
    except ValueError as exc:
        raise TissueError(f"Voronoi tissue of {n_cells} cells in the box {box}: {exc}") from None
    tissue = from_polygons(polygons, box=box)
    check_tissue(tissue, require_threefold=True)
    mean = float(np.mean(edge_lengths(tissue)))
    tissue, _ = swap_short_edges(tissue, BUILD_MIN_EDGE * mean, 1.5 * BUILD_MIN_EDGE * mean)
    return tissue


def voronoi_patch(n_cells: int = 100, *, seed=0, sweeps: int = 1000) -> Tissue:
    """An open planar patch of the irregular Voronoi tissue: the ``n_cells`` cells nearest the
    centre of a periodic Voronoi tissue (:func:`voronoi_tissue`'s hard-disk centres), on the
    plane, with the vertices of the cells on the patch's border prescribed.

    Parameters
    ----------
    n_cells : int
        Cells of the patch (at least 7).
    seed : int or numpy.random.Generator
    sweeps : int
        Of the hard-disk fluid.

    Returns
    -------
    Tissue
        On :class:`~vertexpulse.space.Plane` (mean cell area ``3 sqrt(3) / 2``, hexagons of side
        1), ``prescribed`` = the vertices of every cell with an edge on the patch's border.
    """
    n_cells = int(n_cells)
    if n_cells < 7:
        raise TissueError(f"a Voronoi patch needs at least 7 cells, got {n_cells}")
    n_box = int(np.ceil(1.5 * n_cells)) + 8
    box = np.asarray(voronoi_box(n_box), dtype=float)
    rng = np.random.default_rng(seed)
    centres = hard_disk_centres(n_box, tuple(box), phi=0.71, rng=rng, sweeps=sweeps)
    polygons = periodic_voronoi_polygons(centres, tuple(box))
    middle = 0.5 * box
    dist = [np.linalg.norm(np.mean(poly, axis=0) - middle) for poly in polygons]
    keep = np.argsort(dist)[:n_cells]
    tissue = from_polygons([polygons[i] for i in sorted(keep)])
    check_tissue(tissue)
    mean = float(np.mean(edge_lengths(tissue)))
    tissue, _ = swap_short_edges(tissue, BUILD_MIN_EDGE * mean, 1.5 * BUILD_MIN_EDGE * mean)
    topo = tissue.topology
    count: dict = {}
    for cyc in topo.cells():
        for a, b in zip(cyc, np.roll(cyc, -1)):
            key = (min(a, b), max(a, b))
            count[key] = count.get(key, 0) + 1
    on_border = {v for e, k in count.items() if k == 1 for v in e}
    cells = topo.cells()
    border = [c for c, cyc in enumerate(cells) if on_border.intersection(cyc.tolist())]
    prescribed = np.unique(np.concatenate([cells[c] for c in border]))
    return Tissue(topo, tissue.vertices, tissue.space, prescribed)
