"""Segmented movies to tracked tissues (vertexpulse.tracking.segmentation): numbers drawn by hand.

Coordinates: pixel (r, c) covers x in [c, c+1), y in [r, r+1); ``skimage.draw.polygon`` takes
pixel-centre coordinates, so a point (x, y) of ours is (row, col) = (y - 0.5, x - 0.5) there.
"""

from __future__ import annotations

import numpy as np
import pytest
from skimage.draw import polygon as draw_polygon
from skimage.segmentation import expand_labels

from vertexpulse.errors import TissueError
from vertexpulse.tracking.segmentation import (SegmentedMovie, labels_from_skeleton,
                                               match_labels, segment_movie)
from vertexpulse.tracking.tissue import polygon_areas_perimeters

H = 0.25 / np.sqrt(2.0)          # a split four-fold vertex's x and y offset from the corner


def vertex_of(movie, *cells):
    """The vertex id of the triple of cell ids (-1 = background)."""
    triple = sorted(cells)
    hits = np.flatnonzero((movie.vertex_cells == triple).all(axis=1))
    assert len(hits) == 1, f"triple {triple}: {len(hits)} vertices"
    return int(hits[0])


def draw(shape, polygons):
    """Label image (H, W) from {label: [(x, y), ...]} polygons in our coordinates."""
    lab = np.zeros(shape, dtype=np.int32)
    for value, pts in polygons.items():
        pts = np.asarray(pts, dtype=float)
        rr, cc = draw_polygon(pts[:, 1] - 0.5, pts[:, 0] - 0.5, shape)
        lab[rr, cc] = value
    return lab


def squares(n, side=10, margin=0):
    """n x n block of side x side square cells (labels 1.. row by row) with a margin of 0."""
    size = n * side + 2 * margin
    lab = np.zeros((size, size), dtype=np.int32)
    for i in range(n):
        for j in range(n):
            lab[margin + i * side:margin + (i + 1) * side,
                margin + j * side:margin + (j + 1) * side] = i * n + j + 1
    return lab


S = 15.0                         # hexagon side (px)


def hexagon_patch(rings=2, size=170, shift=(0.31, 0.17)):
    """19 pointy-top hexagons (axial rings 0..2) drawn with skimage.draw.polygon.

    Returns the label image (size, size), the ring of each label (1..N) and the drawn vertices
    {(x, y): [labels]}.
    """
    centre = np.array([size / 2 + shift[0], size / 2 + shift[1]])
    lab = np.zeros((size, size), dtype=np.int32)
    ring, corners = {}, {}
    k = 0
    for q in range(-rings, rings + 1):
        for r in range(-rings, rings + 1):
            if abs(q + r) > rings:
                continue
            k += 1
            c = centre + [S * np.sqrt(3) * (q + r / 2), 1.5 * S * r]
            ang = np.deg2rad(30 + 60 * np.arange(6))
            pts = c + S * np.column_stack([np.cos(ang), np.sin(ang)])
            rr, cc = draw_polygon(pts[:, 1] - 0.5, pts[:, 0] - 0.5, lab.shape)
            lab[rr, cc] = k
            ring[k] = max(abs(q), abs(r), abs(q + r))
            for p in pts:
                corners.setdefault((round(p[0], 6), round(p[1], 6)), []).append(k)
    return lab, ring, corners


HEX, HEX_RING, HEX_CORNERS = hexagon_patch()


def skeleton(lab):
    """One-pixel boundaries of a label image: a pixel is on the boundary when one of its
    4-neighbours has a larger label (so the outside's pixels carry the tissue's outline)."""
    p = np.pad(lab, 1, mode="edge")
    centre = p[1:-1, 1:-1]
    out = np.zeros(lab.shape, dtype=bool)
    for nb in (p[:-2, 1:-1], p[2:, 1:-1], p[1:-1, :-2], p[1:-1, 2:]):
        out |= nb > centre
    return out


@pytest.fixture(scope="module")
def hex_movie():
    return segment_movie(HEX[None])


# ---------------------------------------------------------------------------------------------

def test_two_by_two_squares_fourfold_split():
    lab = squares(2, margin=5)                       # squares [5, 15) x [5, 15), ...
    m = segment_movie(lab[None])
    assert isinstance(m, SegmentedMovie)
    assert m.cell_labels.tolist() == [1, 2, 3, 4] and m.fourfold == 1 and m.dropped == {}
    # default split: top-left (0) and bottom-right (3) become neighbours
    v1, v2 = vertex_of(m, 0, 1, 3), vertex_of(m, 0, 2, 3)
    np.testing.assert_allclose(m.positions[0, v1], [15 + H, 15 - H], atol=1e-12)
    np.testing.assert_allclose(m.positions[0, v2], [15 - H, 15 + H], atol=1e-12)
    assert np.hypot(*(m.positions[0, v1] - m.positions[0, v2])) == pytest.approx(0.5)
    # where two cells meet the background: the middle of each side of the block
    for cells, xy in [((-1, 0, 1), (15, 5)), ((-1, 0, 2), (5, 15)), ((-1, 1, 3), (25, 15)),
                      ((-1, 2, 3), (15, 25))]:
        np.testing.assert_allclose(m.positions[0, vertex_of(m, *cells)], xy, atol=0.5)
    assert len(m.vertex_cells) == 6
    assert m.border.all()
    np.testing.assert_array_equal(m.pixel_area, 100.0)
    areas, perims = polygon_areas_perimeters(m.positions[0], m.frame_cells[0])
    # drawn: the triangles (15,5)-(15,15)-(5,15) etc. of area 50, +-10 H from the split
    np.testing.assert_allclose(areas, [50 + 10 * H, 50 - 10 * H, 50 - 10 * H, 50 + 10 * H],
                               atol=1e-9)
    assert [len(c) for c in m.frame_cells[0]] == [4, 3, 3, 4]
    np.testing.assert_array_equal(m.labels, lab[None])


def test_three_by_three_squares_fill_the_image():
    lab = squares(3)                                 # 30 x 30, every outer cell on the edge
    m = segment_movie(lab[None])
    assert m.fourfold == 4
    assert m.border.tolist() == [True] * 4 + [False] + [True] * 4
    centre = m.frame_cells[0][4]
    assert len(centre) == 6                          # 2 + 1 + 1 + 2 split vertices
    areas, perims = polygon_areas_perimeters(m.positions[0], m.frame_cells[0])
    assert areas[4] == pytest.approx(100.0, rel=0.01)
    assert perims[4] == pytest.approx(40.0, rel=0.01)
    assert np.all(areas > 0)
    np.testing.assert_array_equal(m.pixel_area, 100.0)
    assert m.pixel_perimeter[0, 4] == pytest.approx(40.0, rel=0.1)   # Crofton: 36.8
    # the corners of the centre cell, each within 0.25 px of a vertex of its cycle
    pts = m.positions[0, centre]
    for xy in [(10, 10), (20, 10), (10, 20), (20, 20)]:
        assert np.hypot(*(pts - xy).T).min() <= 0.25 + 1e-12


def test_hexagon_patch_vertices(hex_movie):
    m = hex_movie
    assert len(m.cell_labels) == 19 and m.dropped == {}
    errors = []
    for xy, labs in HEX_CORNERS.items():
        if len(labs) == 3:                           # interior three-fold vertex
            v = vertex_of(m, *np.searchsorted(m.cell_labels, labs))
            errors.append(np.hypot(*(m.positions[0, v] - xy)))
    errors = np.array(errors)
    assert len(errors) == 24
    # measured: all 24 within 0.75 px (largest 0.47 px, mean 0.40 px)
    assert np.mean(errors < 0.75) == 1.0
    assert errors.max() < 0.5
    inner = [k for k in range(19) if HEX_RING[int(m.cell_labels[k])] < 2]
    assert len(inner) == 7
    for k in inner:
        assert len(m.frame_cells[0][k]) == 6
        assert not m.border[k]
    assert m.border.sum() == 12
    hexagon_area = 1.5 * np.sqrt(3) * S ** 2
    np.testing.assert_allclose(m.pixel_area[0], hexagon_area, rtol=0.01)
    areas, _ = polygon_areas_perimeters(m.positions[0], m.frame_cells[0])
    np.testing.assert_allclose(areas[inner], hexagon_area, rtol=0.02)


def t1_frames():
    """Four cells filling a 40 x 40 image: a left, b right, c top, d bottom. Frame 0: a and b
    share the vertical edge (20, 14)-(20, 26); frame 1 (and 2): c and d share (14, 20)-(26, 20).
    """
    a, b, c, d = 1, 2, 3, 4
    f0 = {c: [(0, 0), (40, 0), (40, 10), (20, 14), (0, 10)],
          a: [(0, 10), (20, 14), (20, 26), (0, 30)],
          b: [(40, 10), (40, 30), (20, 26), (20, 14)],
          d: [(0, 30), (20, 26), (40, 30), (40, 40), (0, 40)]}
    f1 = {c: [(0, 0), (40, 0), (40, 10), (26, 20), (14, 20), (0, 10)],
          a: [(0, 10), (14, 20), (0, 30)],
          b: [(40, 10), (40, 30), (26, 20)],
          d: [(0, 30), (14, 20), (26, 20), (40, 30), (40, 40), (0, 40)]}
    frames = [expand_labels(draw((40, 40), f), 1) for f in (f0, f1, f1)]
    assert all((f > 0).all() for f in frames)
    return np.stack(frames)


def test_t1_between_two_frames():
    m = segment_movie(t1_frames())
    a, b, c, d = 0, 1, 2, 3
    assert m.cell_labels.tolist() == [1, 2, 3, 4] and m.fourfold == 0
    assert len(m.t1) == 1
    row = m.t1[0]
    assert row["frame"] == 1
    assert row["lost"].tolist() == [a, b] and row["gained"].tolist() == [c, d]
    assert row["vertices_lost"].tolist() == [vertex_of(m, a, b, c), vertex_of(m, a, b, d)]
    assert row["vertices_gained"].tolist() == [vertex_of(m, a, c, d), vertex_of(m, b, c, d)]
    # the T1 vertices, within 1 px of the drawing (the wedge of a pixelises to (13, 20))
    for f, cells, xy in [(0, (a, b, c), (20, 14)), (0, (a, b, d), (20, 26)),
                         (1, (a, c, d), (14, 20)), (1, (b, c, d), (26, 20))]:
        assert np.hypot(*(m.positions[f, vertex_of(m, *cells)] - xy)) <= 1.0
    assert np.isnan(m.positions[1, vertex_of(m, a, b, c)]).all()
    assert np.isnan(m.positions[0, vertex_of(m, a, c, d)]).all()
    # the untouched vertices keep their ids and positions (exactly: the same pixels)
    for cells, xy in [((-1, a, c), (0, 10)), ((-1, a, d), (0, 30)), ((-1, b, c), (40, 10)),
                      ((-1, b, d), (40, 30))]:
        v = vertex_of(m, *cells)
        np.testing.assert_allclose(m.positions[:, v], [xy] * 3, atol=1e-12)
    # ids by first appearance: frame 0's in sorted triple order, then frame 1's new ones
    assert m.vertex_cells.tolist() == [[-1, a, c], [-1, a, d], [-1, b, c], [-1, b, d],
                                       [a, b, c], [a, b, d], [a, c, d], [b, c, d]]
    assert [len(cyc) for cyc in m.frame_cells[0]] == [4, 4, 3, 3]
    assert [len(cyc) for cyc in m.frame_cells[1]] == [3, 3, 4, 4]
    assert m.border.all()
    for f in range(3):
        areas, _ = polygon_areas_perimeters(m.positions[f], m.frame_cells[f])
        assert np.all(areas > 0)
        # the polygons tile the rectangle of the four background vertices, 40 x 20
        assert areas.sum() == pytest.approx(800.0, abs=1e-9)


def test_fourfold_reuses_the_previous_split():
    f0 = squares(2, margin=5)
    f0[14, 14] = 2                                   # top-right (1) and bottom-left (2) touch
    f1 = squares(2, margin=5)                        # a clean four-fold at (15, 15)
    m = segment_movie(np.stack([f0, f1]))
    assert m.fourfold == 1 and len(m.t1) == 0
    v1, v2 = vertex_of(m, 0, 1, 2), vertex_of(m, 1, 2, 3)
    np.testing.assert_allclose(m.positions[0, [v1, v2]], [[14, 15], [15, 15]], atol=1e-12)
    np.testing.assert_allclose(m.positions[1, v1], [15 - H, 15 - H], atol=1e-12)
    np.testing.assert_allclose(m.positions[1, v2], [15 + H, 15 + H], atol=1e-12)
    assert len(m.vertex_cells) == 6                  # no (0, 1, 3) / (0, 2, 3) split vertices


def test_cluster_rule_merges_nearby_points():
    lab = np.zeros((12, 12), dtype=np.int32)
    lab[:4] = 1
    lab[4:, :5] = 2
    lab[4:, 5:] = 3
    lab[3, 4] = 3            # a stray pixel of 3, touching its cell diagonally (rasterisation)
    m = segment_movie(lab[None])
    # without the stray pixel the (1, 2, 3) junction is the corner (5, 4); with it, the lattice
    # points (4, 4) and (5, 4) both join 1, 2, 3: one vertex at their mean
    np.testing.assert_allclose(m.positions[0, vertex_of(m, 0, 1, 2)], [4.5, 4.0], atol=1e-12)
    for cells, xy in [((-1, 0, 1), (0, 4)), ((-1, 0, 2), (12, 4)), ((-1, 1, 2), (5, 12))]:
        np.testing.assert_allclose(m.positions[0, vertex_of(m, *cells)], xy, atol=1e-12)
    assert len(m.vertex_cells) == 4


def test_repeated_triple_keeps_the_vertex_nearest_the_last_one():
    f0 = squares(2, margin=5)            # cells 1 and 3 (ids 1, 3) share y = 15, x in [15, 25)
    f0[14:16, 23:25] = 0                 # a notch of the outside: (-1, 1, 3) at (23, 15) only
    f1 = squares(2, margin=5)
    f1[14:16, 16:20] = 0                 # a hole: (-1, 1, 3) at (16, 15), (20, 15) and (25, 15)
    m = segment_movie(np.stack([f0, f1]))
    v = vertex_of(m, -1, 1, 3)
    np.testing.assert_allclose(m.positions[:, v], [[23, 15], [25, 15]], atol=1e-12)
    assert len(m.t1) == 0
    for f in range(2):
        assert all(len(set(c.tolist())) == len(c) for c in m.frame_cells[f])
    alone = segment_movie(f1[None])      # no earlier frame: the first in raster order
    np.testing.assert_allclose(alone.positions[0, vertex_of(alone, -1, 1, 3)], [16, 15])


def test_t1_rows_leave_out_the_background():
    from vertexpulse.tracking.segmentation import _keys, _t1_rows
    for x, rows in [(3, 1), (-1, 0)]:
        t0 = np.sort([[x, 0, 1], [0, 1, 2]], axis=1)
        t1 = np.sort([[x, 0, 2], [x, 1, 2]], axis=1)
        keys = [np.sort(_keys(t0, 5)), np.sort(_keys(t1, 5))]
        ids = {int(k): i for i, k in enumerate(np.concatenate(keys))}
        assert len(_t1_rows(keys, 5, ids)) == rows


def test_match_auto_recovers_shuffled_labels():
    shifted = np.roll(HEX, (1, 2), axis=(0, 1))
    rng = np.random.default_rng(7)
    perm = np.concatenate([[0], rng.permutation(np.arange(1, 20)) + 100])
    movie = np.stack([HEX, shifted, perm[shifted]])
    tracked = segment_movie(movie[:2])
    assert tracked.matching == "labels"
    m = segment_movie(movie)
    assert m.matching == "overlap"
    assert m.cell_labels.tolist() == list(range(1, 20)) and m.dropped == {}
    np.testing.assert_array_equal(m.labels[2], m.labels[1])
    np.testing.assert_array_equal(m.labels[1], shifted)
    np.testing.assert_allclose(m.positions[2], m.positions[1])
    np.testing.assert_allclose(m.positions[1], m.positions[0] + [2, 1])
    assert len(m.t1) == 0
    with pytest.raises(TissueError, match="rule"):
        match_labels(movie, rule="nearest")


def test_match_labels_overlap_rule_and_new_ids():
    f0 = squares(2, margin=10)                       # cell 4 covers [20, 30) x [20, 30)
    inside = f0.copy()
    inside[f0 == 4] = 0
    inside[22:28, 22:28] = 9                         # overlap 36 > 0.5 * min(100, 36): cell 4
    inside[f0 == 1] = 7                              # cell 1 renamed: back to 1
    out, rule = match_labels(np.stack([f0, inside]), rule="overlap")
    assert rule == "overlap"
    assert np.all(out[1][22:28, 22:28] == 4) and np.all(out[1][f0 == 1] == 1)
    shifted = f0.copy()
    shifted[f0 == 4] = 0
    shifted[25:35, 25:35] = 9                        # overlap 25 <= 0.5 * min(100, 100)
    later = shifted.copy()
    later[0:5, 0:5] = 8                              # a cell out of nothing: one more new id
    out, rule = match_labels(np.stack([f0, shifted, later]), rule="auto")
    assert rule == "overlap"
    assert np.all(out[1][25:35, 25:35] == 5)         # a new id, never used before
    assert np.all(out[2][25:35, 25:35] == 5)
    assert np.all(out[2][0:5, 0:5] == 6)
    assert np.all(out[2][f0 == 3] == 3)
    out, rule = match_labels(np.stack([f0, f0]), rule="auto")
    assert rule == "labels"


def test_dropped_cells():
    movie = np.stack([HEX, HEX])
    movie[1][HEX == 1] = 0                           # an outer cell absent from frame 1
    m = segment_movie(movie)
    assert m.dropped == {1: "absent from frames [1]"}
    assert 1 not in m.cell_labels and not np.any(m.labels == 1)
    lab = squares(2)
    lab[:3, :3] = 5                                  # a corner cell touching the edge and cell 1
    m = segment_movie(lab[None])
    assert m.dropped == {5: "fewer than 3 vertices in frame 0"}
    assert m.cell_labels.tolist() == [1, 2, 3, 4]
    assert [len(c) for c in m.frame_cells[0]] == [4, 3, 3, 4]
    # a bridge between two blocks: background, 2, background, 5 around it: 2 vertices only
    lab = np.zeros((30, 55), dtype=np.int32)
    lab[:, :30] = squares(2, margin=5)
    lab[5:25, 30:50] = squares(2) + 4
    lab[8:12, 25:30] = 9
    m = segment_movie(lab[None])
    assert m.dropped == {9: "fewer than 3 vertices in frame 0"}
    assert len(m.cell_labels) == 8 and not np.any(m.labels == 9)
    movie = np.stack([HEX] * 5)
    movie[1:][movie[1:] == 1] = 0                    # absent from 4 frames: a run
    movie[3:][movie[3:] == 2] = 0
    assert segment_movie(movie).dropped == {1: "absent from frames [1-4]",
                                            2: "absent from frames [3, 4]"}


@pytest.mark.parametrize("invert, boundary", [(False, "auto"), (True, "auto"),
                                              (False, "white"), (True, "black")])
def test_skeleton_gives_the_label_result(hex_movie, invert, boundary):
    sk = skeleton(HEX)
    img = (~sk if invert else sk).astype(np.uint8) * 255
    lab = labels_from_skeleton(img[None], boundary=boundary)
    assert lab.dtype == np.int32 and lab.shape == (1,) + HEX.shape
    m = segment_movie(lab)
    ref = hex_movie
    assert len(m.cell_labels) == 19 and len(m.vertex_cells) == len(ref.vertex_cells)
    # the same cells: each skeleton cell overlaps one drawn cell
    to_ref = {}
    for k, value in enumerate(m.cell_labels):
        drawn, counts = np.unique(HEX[lab[0] == value], return_counts=True)
        to_ref[k] = int(np.searchsorted(ref.cell_labels, drawn[np.argmax(counts)]))
    to_ref[-1] = -1
    assert sorted(to_ref.values()) == list(range(-1, 19))
    np.testing.assert_allclose(m.pixel_area[0], ref.pixel_area[0, [to_ref[k] for k in
                                                                   range(19)]], rtol=0.02)
    errors = []
    for v, cells in enumerate(m.vertex_cells):
        w = vertex_of(ref, *[to_ref[int(c)] for c in cells])
        errors.append(np.hypot(*(m.positions[0, v] - ref.positions[0, w])))
    # measured: interior vertices exact, border ones within 1 px
    assert max(errors) <= 1.0


def test_skeleton_outside_rule():
    img = np.zeros((1, 30, 30), dtype=np.uint8)
    img[0, 5:25, 5] = img[0, 5:25, 24] = img[0, 5, 5:25] = img[0, 24, 5:25] = 1
    img[0, 5:25, 15] = 1
    img[0, 0, 0] = 1                                 # a speck at the corner: noise
    img[0, 10:13, 8:11] = 1
    img[0, 11, 9] = 0                                # a one-pixel region: noise, to cell 1
    lab = labels_from_skeleton(img)
    assert set(np.unique(lab).tolist()) == {0, 1, 2}
    assert lab[0, 0, 0] == 0 and lab[0, 2, 28] == 0  # the outside stays background
    # the cells: 18 x 9 and 18 x 8 pixels, plus the 18 pixels of the line between them; the
    # outer line goes to the outside (ties go to the outside)
    left, right = np.count_nonzero(lab[0] == 1), np.count_nonzero(lab[0] == 2)
    assert left + right == 18 * 9 + 18 * 8 + 18 and left >= 18 * 9 and right >= 18 * 8
    assert np.all(lab[0, 5, :] == 0) and np.all(lab[0, :, 5] == 0)
    with pytest.raises(TissueError, match="boundary"):
        labels_from_skeleton(img, boundary="grey")
    # a tissue on the bottom edge: the outside touches 3 sides (background), the cells 1 or 2
    img = np.zeros((1, 30, 30), dtype=np.uint8)
    img[0, 10, :] = img[0, 10:, 15] = 255
    lab = labels_from_skeleton(img)
    assert lab.max() == 2 and np.all(lab[0, :11] == 0) and lab[0, 29, 0] > 0
    assert np.count_nonzero(lab[0] == 1) + np.count_nonzero(lab[0] == 2) == 19 * 30


def test_bad_input_names_the_frame():
    good = squares(2)
    with pytest.raises(TissueError, match=r"frame 1: no cell"):
        segment_movie(np.stack([good, np.zeros_like(good)]))
    with pytest.raises(TissueError, match=r"frame 0: only one cell \(label 3\)"):
        segment_movie(np.full((1, 5, 5), 3))
    with pytest.raises(TissueError, match=r"frame 0: labels must be integers, got float32"):
        segment_movie(good[None].astype(np.float32))
    with pytest.raises(TissueError, match=r"frame 0: labels must be integers, got float64"):
        segment_movie([good.astype(float)])          # integral values are refused too
    with pytest.raises(TissueError, match=r"frame 2: shape \(21, 20\) differs"):
        segment_movie([good, good, np.zeros((21, 20), int)])
    bad = np.stack([good, good])
    bad[1, 0, 0] = -1
    with pytest.raises(TissueError, match=r"frame 1: negative label -1"):
        segment_movie(bad)
    with pytest.raises(TissueError, match="3-D"):
        segment_movie(good)


def test_polygon_areas_perimeters():
    pos = np.array([[0, 0], [2, 0], [2, 1], [0, 1], [3, 0]], dtype=float)
    areas, perims = polygon_areas_perimeters(pos, [np.array([0, 1, 2, 3]),
                                                   np.array([1, 4, 2])])
    np.testing.assert_allclose(areas, [2.0, 0.5])
    np.testing.assert_allclose(perims, [6.0, 2 + np.sqrt(2)])


def test_a_knock_on_drop_names_the_cells_dropped_before():
    """A cell left with fewer than 3 vertices because a neighbour was dropped says so (it read
    "fewer than 3 vertices in frame 0", although frame 0 was fine before the drop)."""
    f = np.zeros((24, 30), int)
    lab = 0
    for r in range(4):
        off = 3 * (r % 2)
        cols = [0] + list(range(6 - off if off else 6, 30, 6)) + [30]
        for a, b in zip(cols[:-1], cols[1:]):
            lab += 1
            f[6 * r:6 * r + 6, a:b] = lab
    g = f.copy()
    g[g == 7] = 0
    dropped = segment_movie(np.stack([f, g]), match="labels").dropped
    assert dropped[7] == "absent from frames [1]"
    knock = [v for k, v in dropped.items() if k != 7]
    assert knock and all(v.endswith("(with labels 7 dropped before)") for v in knock)


def test_large_label_ids_give_the_same_movie_as_small_ones():
    """Label ids below LOOKUP_LABELS are counted and looked up by table, larger ones by sorting
    (b057fac): a movie whose ids are spread far above the table gives the same vertices,
    cycles, measures and T1s, only its cell labels scaled."""
    from vertexpulse.tracking import segmentation as seg

    frames = t1_frames()
    small = segment_movie(frames)
    big = segment_movie(np.where(frames > 0, frames * 100_000_007 + 7, 0))
    assert int(big.cell_labels.min()) > seg.LOOKUP_LABELS
    np.testing.assert_array_equal(big.cell_labels, small.cell_labels * 100_000_007 + 7)
    np.testing.assert_array_equal(big.positions, small.positions)
    np.testing.assert_array_equal(big.vertex_cells, small.vertex_cells)
    np.testing.assert_array_equal(big.pixel_area, small.pixel_area)
    np.testing.assert_array_equal(big.t1, small.t1)
    for fa, fb in zip(small.frame_cells, big.frame_cells):
        for a, b in zip(fa, fb):
            np.testing.assert_array_equal(a, b)
