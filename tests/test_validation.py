"""Tests of vertexpulse.tissue.validation.check_tissue: each check names the offending cell or
vertex."""

from __future__ import annotations


import numpy as np
import pytest

from vertexpulse.tissue import builders
from vertexpulse.errors import TissueError
from vertexpulse.space import cell_areas
from vertexpulse.space import PeriodicBox
from vertexpulse.tissue import Tissue
from vertexpulse.mesh import Topology
from vertexpulse.tissue import check_tissue

HEX_AREA = 1.5 * np.sqrt(3.0)


def unchecked(vertices, cells, cell_shifts=None, box=None):
    """A tissue built without validation, to be checked explicitly."""
    return Tissue.from_cells(vertices, cells, cell_shifts, box=box, validate=False)


def fresh(tissue):
    """The same tissue with a new topology object (no cached edges), for timing."""
    t = tissue.topology
    topo = Topology(t.n_vertices, t.cell_offsets, t.corner_vertex, t.corner_shift)
    return Tissue(topo, tissue.vertices, tissue.space, tissue.prescribed)


def double_cover(tissue):
    """Two copies of a periodic tiling with distinct vertex ids: every edge borders two cells,
    but the cells cover the box twice."""
    topo = tissue.topology
    n = tissue.n_vertices
    cells = [c.tolist() for c in topo.cells()]
    cells += [(c + n).tolist() for c in topo.cells()]
    shifts = topo.cell_shifts() * 2
    vertices = np.concatenate([tissue.vertices, tissue.vertices + 0.01])
    return unchecked(vertices, cells, shifts, box=tissue.box)


TWO_SQUARES = dict(vertices=[[0, 0], [1, 0], [2, 0], [2, 1], [1, 1], [0, 1]],
                   cells=[[0, 1, 4, 5], [1, 2, 3, 4]])


# -- well-formed tissues pass ---------------------------------------------------------------------
def test_regular_periodic_tissue_passes_with_threefold():
    tissue = builders.regular_tissue(6, 8, seed=1)
    check_tissue(tissue, require_threefold=True)
    assert tissue.n_cells == 48
    areas = cell_areas(tissue.corner_positions(), tissue.topology)
    assert areas.sum() == pytest.approx(6 * np.sqrt(3.0) * 12, rel=1e-12)


def test_open_patch_passes():
    """Two unit squares sharing the edge 1-4 (7 edges, 6 on the border) and a hexagon of side
    2 (area 6 sqrt(3), 6 border edges) pass; the squares with vertex 4 pulled below the
    bottom side (a near miss of the same patch) do not."""
    t = unchecked(**TWO_SQUARES)
    assert check_tissue(t) is None
    np.testing.assert_array_equal(cell_areas(t.corner_positions(), t.topology), [1.0, 1.0])
    e = t.topology.edges
    assert e.n_edges == 7 and int(e.is_border.sum()) == 6
    np.testing.assert_array_equal(e.vertices[~e.is_border], [[1, 4]])
    np.testing.assert_array_equal(e.cells[~e.is_border], [[0, 1]])
    h = builders.hexagon(2.0)
    assert check_tissue(h) is None
    assert cell_areas(h.corner_positions(), h.topology)[0] == pytest.approx(6 * np.sqrt(3.0),
                                                                           rel=1e-14)
    assert int(h.topology.edges.is_border.sum()) == h.topology.edges.n_edges == 6
    moved = np.array(TWO_SQUARES["vertices"], dtype=float)
    moved[4] = (1.0, -0.2)
    with pytest.raises(TissueError, match="cell 0 is self-intersecting"):
        check_tissue(unchecked(moved, TWO_SQUARES["cells"]))


def test_collinear_vertices_on_one_side_are_simple():
    # a square with two extra vertices on its bottom side: edges 0 and 2 are collinear, disjoint
    t = unchecked([[0, 0], [1, 0], [2, 0], [3, 0], [3, 3], [0, 3]], [[0, 1, 2, 3, 4, 5]])
    check_tissue(t)
    assert cell_areas(t.corner_positions(), t.topology)[0] == 9.0


def test_far_from_origin_is_fine():
    """A unit square at (1e7, 1e7) passes with area exactly 1 (no cancellation in the
    shoelace sum), and the same four vertices as a bow-tie are still refused there."""
    v = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float) + 1e7
    t = unchecked(v, [[0, 1, 2, 3]])
    assert check_tissue(t) is None
    assert cell_areas(t.corner_positions(), t.topology)[0] == 1.0
    with pytest.raises(TissueError, match="cell 0 is self-intersecting"):
        check_tissue(unchecked(v[[0, 2, 1, 3]], [[0, 1, 2, 3]]))


# -- orientation ----------------------------------------------------------------------------------
def test_clockwise_cell_is_named_with_its_signed_area():
    hexa = builders.hexagon()
    verts = hexa.vertices
    t = unchecked(verts, [[5, 4, 3, 2, 1, 0]])
    with pytest.raises(TissueError, match=r"cell 0 is clockwise \(signed area -2\.59808\); "
                                          r"cells must list their vertices counter-clockwise"):
        check_tissue(t)


def test_second_cell_clockwise_in_a_patch():
    # cell 1 reversed: also shares edge 1-4 in the same direction as cell 0
    t = unchecked(TWO_SQUARES["vertices"], [[0, 1, 4, 5], [4, 3, 2, 1]])
    with pytest.raises(TissueError, match=r"cell 1 is clockwise \(signed area -1\)"):
        check_tissue(t)


def test_degenerate_cell():
    t = unchecked([[0, 0], [1, 0], [2, 0]], [[0, 1, 2]])
    with pytest.raises(TissueError, match=r"cell 0 is degenerate \(signed area 0\)"):
        check_tissue(t)


# -- simplicity -----------------------------------------------------------------------------------
def test_bow_tie_is_self_intersecting():
    t = unchecked([[0, 0], [1, 1], [1, 0], [0, 1]], [[0, 1, 2, 3]])
    with pytest.raises(TissueError, match=r"cell 0 is self-intersecting: its edge from vertex 0 "
                                          r"to 1 meets its edge from vertex 2 to 3"):
        check_tissue(t)


def test_bow_tie_with_positive_area_is_caught():
    # a bow-tie whose lobes differ: positive signed area, so only the simplicity test sees it
    v = [[0, 0], [3, 0], [3, 3], [1, -1]]        # edge 2 -> 3 crosses edge 0 -> 1 at (1.5, 0)
    t = unchecked(v, [[0, 1, 2, 3]])
    assert cell_areas(t.corner_positions(), t.topology)[0] > 0
    with pytest.raises(TissueError, match=r"cell 0 is self-intersecting: its edge from vertex 0 "
                                          r"to 1 meets its edge from vertex 2 to 3"):
        check_tissue(t)


def test_vertex_touching_another_edge_is_self_intersecting():
    t = unchecked([[0, 0], [2, 0], [2, 2], [1, 0], [0, 2]], [[0, 1, 2, 3, 4]])
    with pytest.raises(TissueError, match=r"cell 0 is self-intersecting: its edge from vertex 0 "
                                          r"to 1 meets its edge from vertex 2 to 3"):
        check_tissue(t)


def test_self_intersection_names_the_right_cell_among_many():
    tissue = builders.regular_tissue(6, 8, seed=1)
    topo = tissue.topology
    cells = [c.tolist() for c in topo.cells()]
    c = 17
    cells[c][1], cells[c][2] = cells[c][2], cells[c][1]   # swap two corners: a bow-tie
    shifts = topo.cell_shifts()
    shifts[c] = shifts[c][[0, 2, 1, 3, 4, 5]]
    t = unchecked(tissue.vertices, cells, shifts, box=tissue.box)
    with pytest.raises(TissueError, match=rf"cell {c} is self-intersecting"):
        check_tissue(t)


# -- topology -------------------------------------------------------------------------------------
def test_overlapping_cells_same_direction():
    t = unchecked([[0, 0], [1, 0], [1, 1], [0, 1]], [[0, 1, 2, 3], [0, 1, 2, 3]])
    with pytest.raises(TissueError, match=r"cells 0 and 1 both run along the edge from vertex 0 "
                                          r"to 1 in the same direction"):
        check_tissue(t)


def test_edge_shared_by_three_cells():
    v = [[0, 0], [1, 0], [0.5, 1], [0.5, -1], [0.5, 2]]
    t = unchecked(v, [[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    with pytest.raises(TissueError, match=r"edge between vertices 0 and 1 borders 3 cells"):
        check_tissue(t)


def test_vertex_in_no_cell():
    v = TWO_SQUARES["vertices"] + [[5.0, 5.0]]
    with pytest.raises(TissueError, match=r"^vertex 6 belongs to no cell$"):
        check_tissue(unchecked(v, TWO_SQUARES["cells"]))


def test_threefold_required():
    t = unchecked(**TWO_SQUARES)
    check_tissue(t)
    with pytest.raises(TissueError, match=r"vertex 0 belongs to 1 cells; three-fold"):
        check_tissue(t, require_threefold=True)


# -- periodic box ---------------------------------------------------------------------------------
def test_hole_in_periodic_tissue_names_the_edge():
    tissue = builders.regular_tissue(6, 8, seed=1)
    topo = tissue.topology
    removed = set(topo.cells()[0].tolist())
    t = unchecked(tissue.vertices, topo.cells()[1:], topo.cell_shifts()[1:], box=tissue.box)
    with pytest.raises(TissueError, match=r"edge between vertices (\d+) and (\d+) borders only "
                                          r"cell \d+: .*hole") as info:
        check_tissue(t)
    a, b = (int(x) for x in info.value.args[0].split("vertices ")[1].split(" borders")[0]
            .split(" and "))
    assert {a, b} <= removed


def test_double_cover_does_not_tile():
    tissue = builders.regular_tissue(6, 8, seed=1)
    t = double_cover(tissue)
    box_area = tissue.box[0] * tissue.box[1]
    with pytest.raises(TissueError, match=r"cell areas sum to (\S+) but the periodic box has "
                                          r"area (\S+): the cells do not tile the box") as info:
        check_tissue(t)
    msg = info.value.args[0]
    total = float(msg.split("sum to ")[1].split(" ")[0])
    assert total == pytest.approx(2 * box_area, rel=1e-12)
    assert float(msg.split("has area ")[1].split(":")[0]) == pytest.approx(box_area, rel=1e-15)


def test_area_rtol_is_relative():
    tissue = builders.regular_tissue(6, 8, seed=1)
    # the tiling sum is exact up to rounding: a tolerance of 1e-13 still passes
    check_tissue(tissue, area_rtol=1e-13)
    # a box whose area is off by 1e-6 relative fails at the default 1e-9 (a real box change would
    # move the shifted corners too, so only the reported area is scaled here)
    big = Tissue(tissue.topology, tissue.vertices, _AreaBox(tissue.box, factor=1 + 1e-6))
    with pytest.raises(TissueError, match="do not tile"):
        check_tissue(big)
    check_tissue(big, area_rtol=1e-5)


class _AreaBox(PeriodicBox):
    """A periodic box that reports a scaled area (to test the tolerance in isolation)."""

    def __init__(self, lengths, factor):
        super().__init__(tuple(lengths))
        object.__setattr__(self, "_factor", factor)

    def area(self):
        return super().area() * self._factor


def test_box_much_wider_than_the_vertices_is_refused():
    """The 48-cell tiling in a box three times as wide: the cells across the seam stretch over
    the box (their areas still sum to the box area, so only the span check sees it)."""
    t = builders.regular_tissue(6, 8, seed=1)
    lx, ly = t.box
    wide = Tissue(t.topology, t.vertices, PeriodicBox((3 * lx, ly)))
    areas = cell_areas(wide.corner_positions(), wide.topology)
    assert areas.sum() == pytest.approx(3 * lx * ly, rel=1e-12)
    with pytest.raises(TissueError, match=r"cell \d+: its edge from vertex \d+ to vertex \d+ "
                       r"spans 2\d\.\d+ along x, more than half the periodic box \(31\.1769\)"):
        check_tissue(wide)


def test_small_periodic_tissues_are_valid():
    """A cell may span more than half the box (only its edges must not): the 2 x 2 lattice and
    Voronoi tissues of a few cells (4 and 7 cells span 0.63 and 0.53 of their boxes; 6 and 9
    cells once failed in the hard-disk moves on an empty sub-lattice) pass."""
    check_tissue(builders.regular_tissue(2, 2, noise=0.1, seed=2))
    for n in (4, 6, 7, 9):
        check_tissue(builders.voronoi_tissue(n, seed=1))
    with pytest.raises(TissueError, match="at least 2 columns and 2 rows"):
        builders.regular_tissue(1, 4)


# -- overlap of an open patch ----------------------------------------------------------------------
ANG = np.pi / 2 + np.arange(6) * np.pi / 3
HEXA = np.stack([np.cos(ANG), np.sin(ANG)], axis=1)


def test_crossing_cells_are_named():
    t = unchecked(np.concatenate([HEXA, HEXA + (0.5, 0.0)]), [list(range(6)), list(range(6, 12))])
    with pytest.raises(TissueError, match=r"cells overlap: the edge between vertices \d+ and \d+ "
                       r"\(cell 0\) meets the edge between vertices \d+ and \d+ \(cell 1\)"):
        check_tissue(t)


def test_a_cell_inside_another_is_found():
    t = unchecked(np.concatenate([HEXA, 0.3 * HEXA + (0.1, 0.05)]),
                  [list(range(6)), list(range(6, 12))])
    with pytest.raises(TissueError, match="vertex 6 .* lies inside cell 0"):
        check_tissue(t)


def test_corners_overlapping_at_a_shared_vertex_are_found():
    """A small quadrilateral inside a square, sharing only its corner vertex 0: no edges cross,
    but the two corners at vertex 0 cover the same angle."""
    verts = [[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.1], [0.6, 0.6], [0.1, 0.5]]
    t = unchecked(verts, [[0, 1, 2, 3], [0, 4, 5, 6]])
    with pytest.raises(TissueError, match="cells 0 and 1 overlap at vertex 0"):
        check_tissue(t)


def test_patch_folded_over_itself_is_found():
    """Five right-angled triangles around vertex 0 cover 450 degrees: the first and the last
    overlap (every cell is simple and counter-clockwise, every edge is manifold)."""
    ang = np.pi / 2 * np.arange(6)
    rad = 1.0 + 0.1 * np.arange(6)
    verts = np.concatenate([[[0.0, 0.0]], rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)])
    t = unchecked(verts, [[0, k + 1, k + 2] for k in range(5)])
    with pytest.raises(TissueError, match=r"cells 0 and 4 overlap at vertex 0: their corners there "
                       r"cover the same angle \(a fold of the patch\)"):
        check_tissue(t)
    check_tissue(unchecked(verts[:5], [[0, k + 1, k + 2] for k in range(3)]))   # 270: fine


def test_coincident_vertices_with_distinct_ids_touch_but_do_not_overlap():
    """Two squares side by side drawn with their own corners: the shared side twice. They
    pass (areas 1 and 1, 8 edges, all on the border: no edge is shared), and slid into each
    other by 1e-6 they overlap."""
    verts = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [1, 0], [2, 0], [2, 1], [1, 1]],
                     dtype=float)
    t = unchecked(verts, [[0, 1, 2, 3], [4, 5, 6, 7]])
    assert check_tissue(t) is None
    np.testing.assert_array_equal(cell_areas(t.corner_positions(), t.topology), [1.0, 1.0])
    assert t.topology.edges.n_edges == 8 and t.topology.edges.is_border.all()
    verts[4:] -= (1e-6, 0.0)
    with pytest.raises(TissueError, match=r"cells overlap: .*\(cell 0\) meets .*\(cell 1\)"):
        check_tissue(unchecked(verts, [[0, 1, 2, 3], [4, 5, 6, 7]]))


def test_half_square_on_a_square_is_an_overlap():
    """The lower half of the square drawn again with distinct ids: no edges cross properly,
    but its corner (1, 0.5) lies inside the square's right side."""
    verts = [[0, 0], [1, 0], [1, 1], [0, 1], [0, 0], [1, 0], [1, 0.5], [0, 0.5]]
    with pytest.raises(TissueError, match=r"cells overlap: the edge between vertices \d+ and \d+ "
                       r"\(cell \d\) meets"):
        check_tissue(unchecked(verts, [[0, 1, 2, 3], [4, 5, 6, 7]]))


def test_disjoint_pieces_and_a_touching_patch_pass():
    """Two hexagons of circumradius 1 (width sqrt(3)) 5 and 1.8 apart pass (areas
    3 sqrt(3)/2, 12 border edges), 1.7 apart they overlap; the seven-cell flower passes with
    30 edges, 18 of them on its border, and its areas summing to 7 hexagons' up to noise."""
    cells = [list(range(6)), list(range(6, 12))]
    for dx in (5.0, 1.8):
        two = unchecked(np.concatenate([HEXA, HEXA + (dx, 0.0)]), cells)
        assert check_tissue(two) is None
        np.testing.assert_allclose(cell_areas(two.corner_positions(), two.topology),
                                   HEX_AREA, rtol=1e-14)
        assert two.topology.edges.n_edges == 12 and two.topology.edges.is_border.all()
    with pytest.raises(TissueError, match=r"cells overlap: .*\(cell 0\) meets .*\(cell 1\)"):
        check_tissue(unchecked(np.concatenate([HEXA, HEXA + (1.7, 0.0)]), cells))
    f = builders.flower(noise=0.05, seed=3)
    assert check_tissue(f) is None
    e = f.topology.edges
    assert (f.n_cells, f.n_vertices, e.n_edges, int(e.is_border.sum())) == (7, 24, 30, 18)
    assert cell_areas(f.corner_positions(), f.topology).sum() == pytest.approx(7 * HEX_AREA,
                                                                               rel=0.05)


# -- performance ----------------------------------------------------------------------------------
#: (columns, rows) of the lattices: 5 000 cells in the default run, the paper-scale 50 000 (about
#: 25 s here) with --run-slow
SIZES = [(100, 50), pytest.param((250, 200), marks=pytest.mark.slow)]


@pytest.mark.parametrize("size", SIZES)
def test_large_open_patch_validates(size):
    """The overlap check stays vectorised: the cells of the lattice that do not cross its seam
    (49 551 of 50 000), as an open patch, pass; one cell moved onto its neighbour is found."""
    big = builders.regular_tissue(*size, seed=3)
    topo = big.topology
    inside = np.flatnonzero([not s.any() for s in np.split(topo.corner_shift,
                                                           topo.cell_offsets[1:-1])])
    all_cells = topo.cells()
    cells = [all_cells[c] for c in inside]
    used, remap = np.unique(np.concatenate(cells), return_inverse=True)
    offsets = np.cumsum([0] + [len(c) for c in cells])
    patch = unchecked(big.vertices[used], [remap[offsets[i]:offsets[i + 1]].tolist()
                                           for i in range(len(cells))])
    assert patch.n_cells > 0.95 * big.n_cells
    check_tissue(patch)
    c0 = patch.topology.cells()[1000]
    n = patch.n_vertices
    extra = unchecked(np.concatenate([patch.vertices, patch.vertices[c0] + (0.3, 0.0)]),
                      [c.tolist() for c in patch.topology.cells()] + [list(range(n, n + 6))])
    with pytest.raises(TissueError, match=rf"cells overlap: .*\(cell {patch.n_cells}\)"):
        check_tissue(extra)                    # a copy of cell 1000 slid over it


@pytest.mark.parametrize("size", SIZES)
def test_large_tissues_validate(size):
    """The vectorised checks run on a 5 000- and a 50 000-cell tissue (speed: benchmarks, not a
    test)."""
    big = builders.regular_tissue(*size, seed=3)
    assert big.n_cells == size[0] * size[1]
    check_tissue(fresh(big), require_threefold=True)
    broken = big.vertices.copy()
    broken[7] += (0.0, 3.0)                   # folds the cells around vertex 7
    with pytest.raises(TissueError):
        check_tissue(big.with_vertices(broken))
