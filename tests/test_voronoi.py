"""Hard-disk centres and the periodic Voronoi (irregular) tissue (model note, "Tissues")."""

from __future__ import annotations

import time
from collections import Counter

import numpy as np
import pytest

from vertexpulse.tissue import (BUILD_MIN_EDGE, edge_lengths, from_polygons, regular_box,
                               regular_tissue, swap_short_edges, t1_swap, voronoi_tissue)
from vertexpulse.space import cell_areas
from vertexpulse.tissue.voronoi import PHI_CLOSE_PACKED
from vertexpulse.tissue import (
    disk_diameter,
    hard_disk_centres,
    min_pair_distance,
    periodic_voronoi_polygons,
)

BOX48 = regular_box(6, 8)        # 6 sqrt(3) x 12
BOX494 = regular_box(19, 26)     # 19 sqrt(3) x 39


def brute_min_distance(p, box):
    """Smallest minimum-image pair distance by brute force, O(n^2)."""
    box = np.asarray(box, dtype=float)
    d = p[:, None, :] - p[None, :, :]
    d -= box * np.round(d / box)
    r2 = np.einsum("ijk,ijk->ij", d, d)
    r2[np.diag_indices(len(p))] = np.inf
    return float(np.sqrt(r2.min()))


def point_in_convex_ccw(poly, x):
    """True when ``x`` lies strictly inside the counter-clockwise convex polygon ``poly``."""
    e = np.roll(poly, -1, axis=0) - poly
    q = x - poly
    return bool(np.all(e[:, 0] * q[:, 1] - e[:, 1] * q[:, 0] > 0))


def shoelace(poly):
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - y * np.roll(x, -1)))


# -- fixtures: each expensive build once ---------------------------------------------------

@pytest.fixture(scope="module")
def tissue494():
    t0 = time.perf_counter()
    tissue = voronoi_tissue(494, seed=1)
    elapsed = time.perf_counter() - t0
    print(f"\nvoronoi_tissue(494, seed=1) built in {elapsed:.2f} s")   # information, not a test
    return tissue


@pytest.fixture(scope="module")
def tissue48():
    return voronoi_tissue(48, seed=1)


@pytest.fixture(scope="module")
def centres494():
    return hard_disk_centres(494, BOX494, rng=np.random.default_rng(1), return_info=True)


# -- disk diameter ---------------------------------------------------------------------------

@pytest.mark.parametrize("n, box", [(48, BOX48), (494, BOX494)])
def test_disk_diameter_of_the_paper_boxes(n, box):
    sigma = disk_diameter(n, box, 0.71)
    assert sigma == pytest.approx(np.sqrt(4 * 0.71 * box[0] * box[1] / (n * np.pi)), abs=1e-14)
    assert sigma == pytest.approx(1.5325, abs=1e-4)
    # area fraction back
    assert n * np.pi * sigma**2 / (4 * box[0] * box[1]) == pytest.approx(0.71, rel=1e-14)


# -- hard disks ------------------------------------------------------------------------------

def test_centres_are_reproducible():
    a = hard_disk_centres(48, BOX48, rng=np.random.default_rng(7), sweeps=100)
    b = hard_disk_centres(48, BOX48, rng=np.random.default_rng(7), sweeps=100)
    c = hard_disk_centres(48, BOX48, rng=np.random.default_rng(8), sweeps=100)
    assert a.shape == (48, 2)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1


@pytest.mark.parametrize("n, box", [(9, (5.0, 6.0)), (40, BOX48), (100, regular_box(10, 10))])
def test_compiled_moves_give_the_numpy_paths_centres(n, box, monkeypatch):
    """The compiled checkerboard moves (tissue/_disk_kernels.py) give the numpy path's centres
    bit for bit, growth and push passes included (a grid of 1 x 2 cells to 8 x 8)."""
    from vertexpulse.tissue import voronoi
    pytest.importorskip("numba")
    got = {}
    for mode in ("numpy", "numba"):
        monkeypatch.setenv("VERTEXPULSE_KERNELS", mode)
        monkeypatch.setattr(voronoi, "_KERNELS", [])
        got[mode] = hard_disk_centres(n, box, rng=5, sweeps=50, return_info=True)
        assert (voronoi._KERNELS[0] is None) == (mode == "numpy")
    np.testing.assert_array_equal(got["numba"][0], got["numpy"][0])
    assert got["numba"][1] == got["numpy"][1]
    assert got["numpy"][1]["growth_sweeps"] > 0


def test_int_seed_is_a_generator_seed():
    a = hard_disk_centres(48, BOX48, rng=3, sweeps=20)
    b = hard_disk_centres(48, BOX48, rng=np.random.default_rng(3), sweeps=20)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("n, box, sweeps", [(48, BOX48, 1000), (494, BOX494, None)])
def test_no_overlap_and_exact_diameter(n, box, sweeps, centres494):
    if n == 494:
        p, info = centres494
    else:
        p, info = hard_disk_centres(n, box, rng=np.random.default_rng(1), sweeps=sweeps,
                                    return_info=True)
    sigma = np.sqrt(4 * 0.71 * box[0] * box[1] / (n * np.pi))
    assert abs(info["sigma"] - sigma) <= 1e-12
    dmin = brute_min_distance(p, box)
    assert dmin >= sigma * (1 - 1e-12)
    # at phi = 0.71 the closest pair of an equilibrated fluid is practically at contact
    assert dmin <= sigma * 1.01
    assert info["min_distance"] == pytest.approx(dmin, rel=1e-12)
    assert min_pair_distance(p, box) == pytest.approx(dmin, rel=1e-12)
    # wrapped into the box
    assert np.all(p >= 0) and np.all(p < np.asarray(box))
    # adaptive step aims at 40-50 % acceptance
    assert 0.35 <= info["acceptance"] <= 0.55
    assert info["growth_sweeps"] > 0


def test_equilibration_moves_the_disks():
    """The fixed-phi sweeps move the disks away from where the growth left them."""
    p = hard_disk_centres(48, BOX48, rng=np.random.default_rng(1), sweeps=1000)
    q = hard_disk_centres(48, BOX48, rng=np.random.default_rng(1), sweeps=0)
    d = p - q
    d -= np.asarray(BOX48) * np.round(d / np.asarray(BOX48))
    assert np.sqrt(np.mean(np.sum(d**2, axis=1))) > 0.5      # r.m.s. displacement > sigma / 3


def test_growth_failure_raises():
    with pytest.raises(ValueError, match="growth"):
        hard_disk_centres(48, BOX48, phi=0.85, rng=np.random.default_rng(0), sweeps=0,
                          max_growth_sweeps=5)


@pytest.mark.parametrize("kwargs", [
    {"n": 0}, {"n": 2.5}, {"phi": 0.0}, {"phi": PHI_CLOSE_PACKED}, {"phi": 0.95},
    {"sweeps": -1}, {"box": (0.0, 12.0)}, {"box": (np.nan, 12.0)}, {"max_step": 0.0},
    {"n": 4},                               # box shorter than two diameters
])
def test_bad_arguments_raise(kwargs):
    args = {"n": 48, "box": BOX48, "phi": 0.71, "rng": np.random.default_rng(0), "sweeps": 0}
    args.update(kwargs)
    with pytest.raises(ValueError):
        hard_disk_centres(**args)


# -- periodic Voronoi ------------------------------------------------------------------------

def lattice_centres(n_cols, n_rows):
    jj, ii = np.meshgrid(np.arange(n_rows), np.arange(n_cols), indexing="ij")
    cx = np.sqrt(3.0) * (ii + 0.5 * (jj % 2) + 0.5)
    cy = 1.5 * jj + 1.0
    return np.stack([cx.ravel(), cy.ravel()], axis=1)


def test_voronoi_of_the_triangular_lattice_is_hexagons_of_side_one():
    pts = lattice_centres(6, 8)
    polys = periodic_voronoi_polygons(pts, BOX48)
    assert len(polys) == 48
    for poly, x in zip(polys, pts):
        assert poly.shape == (6, 2)
        assert shoelace(poly) == pytest.approx(1.5 * np.sqrt(3.0), rel=1e-12)
        np.testing.assert_allclose(np.hypot(*(poly - x).T), 1.0, rtol=1e-12)
        assert point_in_convex_ccw(poly, x)


def test_voronoi_regions_are_ccw_contain_their_point_and_tile(centres494):
    p, _ = centres494
    polys = periodic_voronoi_polygons(p, BOX494)
    assert len(polys) == 494
    areas = np.array([shoelace(q) for q in polys])
    assert np.all(areas > 0)
    assert areas.sum() == pytest.approx(BOX494[0] * BOX494[1], rel=1e-12)
    assert all(point_in_convex_ccw(q, x) for q, x in zip(polys, p))


def test_voronoi_keeps_the_image_of_the_point_given():
    pts = hard_disk_centres(48, BOX48, rng=np.random.default_rng(2), sweeps=10)
    box = np.asarray(BOX48)
    shift = np.zeros_like(pts)
    shift[::3] = [1, -2]
    a = periodic_voronoi_polygons(pts, BOX48)
    b = periodic_voronoi_polygons(pts + shift * box, BOX48)
    for qa, qb, s in zip(a, b, shift):
        np.testing.assert_allclose(qb, qa + s * box, atol=1e-12)


def test_voronoi_bad_points_raise():
    with pytest.raises(ValueError):
        periodic_voronoi_polygons(np.zeros((5, 3)), BOX48)
    with pytest.raises(ValueError):
        periodic_voronoi_polygons(np.array([[0.0, np.nan], [1.0, 1.0]]), BOX48)


# -- the irregular tissue ---------------------------------------------------------------------

def check_irregular(tissue, n, box, hex_range):
    topo = tissue.topology
    assert tissue.n_cells == n
    area = cell_areas(tissue.corner_positions(), topo)
    assert np.all(area > 0)
    assert abs(area.sum() - box[0] * box[1]) <= 1e-9 * box[0] * box[1]
    assert np.all(topo.vertex_valence == 3)            # every vertex three-fold
    assert tissue.n_vertices == 2 * tissue.n_cells       # V = 2 C (Euler on the torus, z = 3)
    sizes = topo.cell_sizes
    assert int(sizes.sum()) == 6 * n                     # mean number of sides exactly 6
    assert len(topo.edges.vertices) == 3 * n             # E = 3 C
    frac6 = np.mean(sizes == 6)
    assert hex_range[0] <= frac6 <= hex_range[1]
    return Counter(sizes.tolist())


def test_irregular_tissue_48(tissue48):
    counts = check_irregular(tissue48, 48, BOX48, (0.45, 0.95))
    assert max(counts, key=counts.get) == 6              # hexagons are the most common


def test_irregular_tissue_494(tissue494):
    counts = check_irregular(tissue494, 494, BOX494, (0.6, 0.9))
    assert counts[5] > 0 and counts[7] > 0
    assert 4 <= min(counts) and max(counts) <= 9
    print(f"\npolygon sizes of voronoi_tissue(494, seed=1): {dict(sorted(counts.items()))}")


def test_irregular_tissue_is_the_voronoi_of_the_seeded_centres(tissue494, centres494):
    """voronoi_tissue(seed=1) uses default_rng(1) for the centres; from_polygons is faithful.
    (The tissue is built from the shipped centres; fresh ones agree with them to the last bits
    of the CPU's SIMD paths, ``test_bounds.CENTRES_ATOL``: the same topology, vertices within
    1e-7.)"""
    p, _ = centres494
    voronoi = from_polygons(periodic_voronoi_polygons(p, BOX494), box=BOX494)
    # the builder's rule: the one edge shorter than 0.02 of the mean (7.6e-4 of it, four cells
    # nearly meeting at a point) is T1-swapped to 0.03 of the mean; nothing else moves
    mean = edge_lengths(voronoi).mean()
    short = np.flatnonzero(edge_lengths(voronoi) < BUILD_MIN_EDGE * mean)
    assert len(short) == 1 and edge_lengths(voronoi)[short[0]] < 1e-3 * mean
    a, b = voronoi.topology.edges.vertices[short[0]]
    rebuilt, r, _ = t1_swap(voronoi, voronoi.vertices, int(a), int(b), 1.5 * BUILD_MIN_EDGE * mean)
    np.testing.assert_allclose(rebuilt.vertices, tissue494.vertices, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(rebuilt.topology.corner_vertex,
                                  tissue494.topology.corner_vertex)
    # nothing but the swapped edge's two vertices moves, bit for bit (both tissues made here: the
    # shipped one's vertices come from another CPU's Voronoi, equal to this one's to 1e-7 only)
    moved = np.flatnonzero(np.any(rebuilt.vertices != voronoi.vertices, axis=1))
    assert set(moved) == {int(a), int(b)}
    lengths = edge_lengths(tissue494)
    assert lengths.min() > BUILD_MIN_EDGE * mean
    np.testing.assert_allclose(np.sort(lengths)[:3] / mean, [0.0226, 0.0280, 0.03], atol=1e-3)


def test_short_edges_are_swapped_shortest_first():
    """swap_short_edges on a regular tissue with two edges squeezed to 0.1 % and 0.5 % of their
    length: both swapped, the shorter one first, each to the new length; longer edges left."""
    t = regular_tissue(4, 4, noise=0.0)
    r = t.vertices.copy()
    ev = t.topology.edges.vertices
    for k, f in ((3, 0.005), (20, 0.001)):
        a, b = ev[k]
        mid = 0.5 * (r[a] + r[b])            # the edge is 1 long: shrink it to f about its middle
        r[a] = mid + (r[a] - mid) * f
        r[b] = mid + (r[b] - mid) * f
    t = t.with_vertices(r)
    mean = edge_lengths(t).mean()
    out, swaps = swap_short_edges(t, 0.02 * mean, 0.03 * mean)
    assert [s.vertices for s in swaps] == [tuple(map(int, ev[20])), tuple(map(int, ev[3]))]
    assert edge_lengths(out).min() == pytest.approx(0.03 * mean, rel=1e-9)
    assert np.sort(edge_lengths(t))[2] > 0.9


def test_irregular_tissue_is_reproducible(tissue48):
    again = voronoi_tissue(48, seed=1)
    np.testing.assert_array_equal(again.vertices, tissue48.vertices)
    other = voronoi_tissue(48, seed=2)
    assert other.vertices.shape != tissue48.vertices.shape or \
        np.abs(other.vertices - tissue48.vertices).max() > 0.1
