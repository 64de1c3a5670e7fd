"""Tests of the T1 swap (vertexpulse.tissue.t1): the rule on the corner cycles, the geometry of
the new edge in the plane, across the periodic seam and on the sphere, the energy through a swap,
the reversal, and the refusals (model note, "T1 transitions")."""

from __future__ import annotations

import numpy as np
import pytest

from vertexpulse.errors import T1Error, TissueError
from vertexpulse.physics import VertexEnergy
from vertexpulse.space import cell_areas, sphere_geometry
from vertexpulse.tissue import (
    T1Swap,
    Tissue,
    check_simple,
    check_tissue,
    flower,
    regular_tissue,
    spherical_cap_tissue,
    swap_refusal,
    swappable_edges,
    t1_swap,
)


# ---------------------------------------------------------------------------- helpers
def corner_positions(tissue, r=None):
    return tissue.corner_positions(tissue.vertices if r is None else r)


def cross2(u, v):
    """z component of the cross product of planar vectors (2,)."""
    return u[0] * v[1] - u[1] * v[0]


def euler_characteristic(tissue):
    topo = tissue.topology
    return topo.n_vertices - topo.edges.n_edges + topo.n_cells


def edge_lengths(tissue, r):
    """Length of every edge of the topology, each once, from the positions and the edge shifts
    (independent of the energy's corner bookkeeping), shape (E,)."""
    e = tissue.topology.edges
    off = tissue.space.corner_offsets(e.shift)
    return np.linalg.norm(r[e.vertices[:, 1]] + off - r[e.vertices[:, 0]], axis=1)


def edge_vector(tissue, r, a, b):
    """Vector from a to b along their edge (seam-aware), shape (dim,)."""
    e = tissue.topology.edges
    lo, hi = min(a, b), max(a, b)
    k = np.flatnonzero((e.vertices[:, 0] == lo) & (e.vertices[:, 1] == hi))
    assert k.size == 1
    k = int(k[0])
    d = r[hi] + tissue.space.corner_offsets(e.shift[k:k + 1])[0] - r[lo]
    return d if a == lo else -d


def cells_of_edge(tissue, a, b):
    e = tissue.topology.edges
    lo, hi = min(a, b), max(a, b)
    k = np.flatnonzero((e.vertices[:, 0] == lo) & (e.vertices[:, 1] == hi))
    return set() if k.size == 0 else set(e.cells[int(k[0])].tolist())


def check_swap_invariants(before, after, r_before, r_after, swap, a, b):
    """What every swap keeps and changes, asserted exactly."""
    tb, ta = before.topology, after.topology
    assert ta.n_vertices == tb.n_vertices and ta.n_cells == tb.n_cells
    assert after.space is before.space
    np.testing.assert_array_equal(after.prescribed, before.prescribed)
    # corner counts: -1 for the losers, +1 for the gainers, 0 elsewhere
    expected = np.zeros(tb.n_cells, dtype=np.int64)
    expected[list(swap.lose)] = -1
    expected[list(swap.gain)] = +1
    np.testing.assert_array_equal(ta.cell_sizes - tb.cell_sizes, expected)
    assert len(set(swap.lose + swap.gain)) == 4
    # the losers shared the old edge, the gainers share the new one
    assert cells_of_edge(before, a, b) == set(swap.lose)
    assert cells_of_edge(after, a, b) == set(swap.gain)
    # lose[i] keeps vertices[i]; gain[i] gains the other one
    cyc_b, cyc_a = tb.cells(), ta.cells()
    for i, (v, w) in enumerate([(a, b), (b, a)]):
        assert swap.vertices[i] == v
        assert v in cyc_a[swap.lose[i]] and w not in cyc_a[swap.lose[i]]
        assert v in cyc_b[swap.gain[i]] and w not in cyc_b[swap.gain[i]]
        assert v in cyc_a[swap.gain[i]] and w in cyc_a[swap.gain[i]]
    # untouched cells keep their cycles and shifts
    sh_b, sh_a = tb.cell_shifts(), ta.cell_shifts()
    for c in set(range(tb.n_cells)) - set(swap.lose + swap.gain):
        np.testing.assert_array_equal(cyc_a[c], cyc_b[c])
        np.testing.assert_array_equal(sh_a[c], sh_b[c])
    # valences unchanged (all three-fold around the edge), Euler characteristic kept
    np.testing.assert_array_equal(ta.vertex_valence, tb.vertex_valence)
    assert ta.vertex_valence[a] == ta.vertex_valence[b] == 3
    assert euler_characteristic(after) == euler_characteristic(before)
    # only rows a and b move; the input is not modified
    moved = np.flatnonzero(np.any(r_after != r_before, axis=1))
    assert set(moved.tolist()) <= {a, b}
    np.testing.assert_array_equal(after.vertices, r_after)


def check_new_edge(before, after, r_before, r_after, swap, l_new):
    """Planar geometry: length l_new, perpendicular to the old edge, centred at its midpoint,
    each kept vertex on its losing cell's side."""
    a, b = swap.vertices
    old = edge_vector(before, r_before, a, b)
    new = edge_vector(after, r_after, a, b)
    scale = np.linalg.norm(old)
    np.testing.assert_allclose(np.linalg.norm(new), l_new, rtol=1e-13)
    assert abs(np.dot(old, new)) <= 1e-13 * scale * l_new
    # the midpoints, in the frame of a
    np.testing.assert_allclose(r_after[a] + 0.5 * new, r_before[a] + 0.5 * old,
                               rtol=0, atol=1e-13 * (1 + np.abs(r_before[a]).max()))
    # each kept vertex on its cell's side of the old edge's line
    p = corner_positions(before, r_before)
    topo = before.topology
    mid = r_before[a] + 0.5 * old
    for i, v in enumerate((a, b)):
        c = swap.lose[i]
        corners = topo.cell_offsets[c] + np.flatnonzero(topo.cells()[c] == a)
        frame = p[corners[0]] - r_before[a]             # a's corner offset in cell c
        centroid = p[topo.corner_cell == c].mean(axis=0) - frame
        side = cross2(old, centroid - mid)
        pos = (r_after[a] if v == a else r_after[a] + new) - mid
        assert np.sign(cross2(old, pos)) == np.sign(side) != 0


def _place(tissue, r, a, b, mid, u, length):
    """Positions with edge (a, b) set to ``length`` along ``u`` about ``mid`` (in a's frame),
    b in its own image frame, shape (V, dim)."""
    r0 = np.array(r, dtype=float)
    d = edge_vector(tissue, r0, a, b)
    offset_b = r0[a] + d - r0[b]                        # b's image offset seen from a
    r0[a] = mid - 0.5 * length * u
    r0[b] = mid + 0.5 * length * u - offset_b
    return r0


@pytest.fixture(scope="module")
def patch():
    return flower(noise=0.05, seed=3)


@pytest.fixture(scope="module")
def box():
    return regular_tissue(4, 4, noise=0.1, seed=1)


@pytest.fixture(scope="module")
def cap():
    return spherical_cap_tissue(40, radius=2.0, cap_angle=0.9, seed=2)


# ---------------------------------------------------------------------------- swappable edges
@pytest.mark.parametrize("name", ["patch", "box", "cap"])
def test_swappable_edges_agree_with_refusal(name, request):
    """An edge is in swappable_edges exactly when swap_refusal returns None, in edge order."""
    tissue = request.getfixturevalue(name)
    edges = tissue.topology.edges
    se = swappable_edges(tissue)
    assert se.dtype == np.int64 and se.ndim == 2 and se.shape[1] == 2
    ok = np.array([swap_refusal(tissue, int(a), int(b)) is None for a, b in edges.vertices])
    np.testing.assert_array_equal(se, edges.vertices[ok])
    assert 0 < len(se) <= edges.n_edges
    if name != "box":                                  # the box has no border: all are
        assert len(se) < edges.n_edges
    # border edges, prescribed and non-three-fold vertices are never swappable
    free = np.ones(tissue.n_vertices, dtype=bool)
    free[tissue.prescribed] = False
    assert free[se].all()
    assert (tissue.topology.vertex_valence[se] == 3).all()


def test_swappable_on_the_flower(patch):
    """The flower: exactly the six edges of the centre cell (the spokes end on the border)."""
    se = swappable_edges(patch)
    centre = [c for c in range(patch.n_cells) if patch.topology.cell_sizes[c] == 6
              and all(patch.topology.vertex_valence[patch.topology.cells()[c]] == 3)]
    assert len(centre) == 1
    cyc = patch.topology.cells()[centre[0]]
    expected = {tuple(sorted((int(cyc[i]), int(cyc[(i + 1) % 6])))) for i in range(6)}
    assert {tuple(x) for x in se.tolist()} == expected


# ---------------------------------------------------------------------------- plane
def test_swap_in_the_plane(patch):
    a, b = (int(v) for v in swappable_edges(patch)[0])
    r = patch.vertices.copy()
    r_in = r.copy()
    after, r2, swap = t1_swap(patch, r, a, b, 0.3)
    np.testing.assert_array_equal(r, r_in)              # positions are copied, not modified
    assert isinstance(swap, T1Swap)
    check_tissue(after)                                  # counter-clockwise and simple
    check_swap_invariants(patch, after, r, r2, swap, a, b)
    check_new_edge(patch, after, r, r2, swap, 0.3)
    assert euler_characteristic(after) == 1


def test_swap_on_a_short_edge_in_the_plane(patch):
    """The swap the driver does: on an edge shortened to l_T1, to l_new = 1.5 l_T1."""
    a, b = (int(v) for v in swappable_edges(patch)[2])
    r = _place(patch, patch.vertices, a, b, *_mid_dir(patch, patch.vertices, a, b), 0.02)
    after, r2, swap = t1_swap(patch, r, a, b, 0.03)
    check_tissue(after)
    check_swap_invariants(patch, after, r, r2, swap, a, b)
    check_new_edge(patch, after, r, r2, swap, 0.03)


def _mid_dir(tissue, r, a, b):
    d = edge_vector(tissue, r, a, b)
    return r[a] + 0.5 * d, d / np.linalg.norm(d)


# ---------------------------------------------------------------------------- periodic box
def test_swap_in_the_periodic_box_tiles_it(box):
    a, b = (int(v) for v in swappable_edges(box)[5])
    after, r2, swap = t1_swap(box, box.vertices, a, b, 0.4)
    check_tissue(after, require_threefold=True, area_rtol=1e-12)
    areas = cell_areas(corner_positions(after), after.topology)
    assert abs(areas.sum() - box.space.area()) <= 1e-12 * box.space.area()
    check_swap_invariants(box, after, box.vertices, r2, swap, a, b)
    check_new_edge(box, after, box.vertices, r2, swap, 0.4)
    assert euler_characteristic(after) == 0             # a torus


def test_swap_across_the_periodic_seam(box):
    """An edge that itself crosses the seam (nonzero edge shift) and whose four cells carry
    nonzero corner shifts: shifts follow the vertices, positions are not wrapped."""
    edges = box.topology.edges
    se = {tuple(x) for x in swappable_edges(box).tolist()}
    seam = [k for k in range(edges.n_edges) if edges.shift[k].any()
            and tuple(edges.vertices[k].tolist()) in se]
    assert seam
    a, b = (int(v) for v in edges.vertices[seam[0]])
    r = _place(box, box.vertices, a, b, *_mid_dir(box, box.vertices, a, b), 0.02)
    after, r2, swap = t1_swap(box, r, a, b, 0.03)
    cells = list(swap.lose + swap.gain)
    topo = box.topology
    assert np.isin(topo.corner_cell[np.any(topo.corner_shift != 0, axis=1)], cells).any()
    check_tissue(after, require_threefold=True, area_rtol=1e-12)
    check_swap_invariants(box, after, r, r2, swap, a, b)
    check_new_edge(box, after, r, r2, swap, 0.03)
    # no vertex jumped by a box vector: a and b moved by about the edge lengths only
    assert np.abs(r2 - r).max() <= 0.03
    # a and b's corners in the gaining cells span exactly the new edge
    p = corner_positions(after, r2)
    for c in swap.gain:
        ks = np.flatnonzero(after.topology.corner_cell == c)
        ka = ks[after.topology.corner_vertex[ks] == a][0]
        kb = ks[after.topology.corner_vertex[ks] == b][0]
        np.testing.assert_allclose(np.linalg.norm(p[kb] - p[ka]), 0.03, rtol=1e-12)


# ---------------------------------------------------------------------------- sphere
def test_swap_on_the_sphere(cap):
    R = cap.space.radius
    se = swappable_edges(cap)
    a, b = (int(v) for v in se[0])
    after, r2, swap = t1_swap(cap, cap.vertices, a, b, 0.05)
    check_tissue(after)
    check_swap_invariants(cap, after, cap.vertices, r2, swap, a, b)
    np.testing.assert_allclose(np.linalg.norm(r2[[a, b]], axis=1), R, rtol=2e-15)
    np.testing.assert_allclose(np.linalg.norm(r2[a] - r2[b]), 0.05, rtol=1e-13)
    old = cap.vertices[b] - cap.vertices[a]
    assert abs(np.dot(old, r2[b] - r2[a])) <= 1e-14 * np.linalg.norm(old)
    mid_old = cap.vertices[a] + cap.vertices[b]
    mid_new = r2[a] + r2[b]
    np.testing.assert_allclose(mid_new / np.linalg.norm(mid_new),
                               mid_old / np.linalg.norm(mid_old), atol=1e-15)
    # every cell counter-clockwise seen from outside and simple on its tangent plane
    p = corner_positions(after, r2)
    assert (sphere_geometry(p, after.topology).area > 0).all()
    check_simple(after.space.planar_corners(p, after.topology), after.topology)
    assert euler_characteristic(after) == euler_characteristic(cap)


def test_sphere_prescribed_border_is_refused(cap):
    """On the cap, the border cells' vertices are prescribed: an interior edge that touches one
    is refused, naming the prescribed vertex."""
    edges = cap.topology.edges
    pres = set(cap.prescribed.tolist())
    k = next(k for k in range(edges.n_edges) if not edges.is_border[k]
             and len(pres & set(edges.vertices[k].tolist())) == 1)
    a, b = (int(v) for v in edges.vertices[k])
    v = a if a in pres else b
    msg = swap_refusal(cap, a, b)
    assert f"vertices {a} and {b}" in msg and f"vertex {v} is prescribed" in msg
    with pytest.raises(T1Error, match=f"vertex {v} is prescribed"):
        t1_swap(cap, cap.vertices, a, b, 0.05)


# ---------------------------------------------------------------------------- reversal
@pytest.mark.parametrize("name", ["patch", "box", "cap"])
def test_swap_of_the_new_edge_is_the_reversal(name, request):
    """Swapping the new edge back, to the old edge's length, gives back the original topology
    exactly (every cell's cycle and corner shifts, up to the corner the cycle starts at) and the
    positions to 1e-13, with the losing and gaining cells exchanged."""
    tissue = request.getfixturevalue(name)
    edges = tissue.topology.edges
    se = swappable_edges(tissue)
    if name == "box":       # across the seam
        se = se[[edges.shift[np.flatnonzero((edges.vertices == x).all(axis=1))[0]].any()
                 for x in se]]
    a, b = (int(v) for v in se[0])
    l_old = np.linalg.norm(edge_vector(tissue, tissue.vertices, a, b))
    once, r1, first = t1_swap(tissue, tissue.vertices, a, b, 0.05)
    twice, r2, second = t1_swap(once, r1, a, b, l_old)
    assert second.lose == first.gain and second.gain == first.lose
    t0, t2 = tissue.topology, twice.topology
    np.testing.assert_array_equal(t2.cell_offsets, t0.cell_offsets)
    for cyc0, sh0, cyc2, sh2 in zip(t0.cells(), t0.cell_shifts(), t2.cells(), t2.cell_shifts()):
        start = int(np.flatnonzero(cyc2 == cyc0[0])[0])
        np.testing.assert_array_equal(np.roll(cyc2, -start), cyc0)
        np.testing.assert_array_equal(np.roll(sh2, -start, axis=0), sh0)
    np.testing.assert_allclose(r2, tissue.vertices, rtol=0, atol=1e-13)


def test_swap_twice_the_same_sense_is_not_assumed(patch):
    """The rule's sense alternates: whichever of the four cells has the lowest id, the swap and
    its reversal turn the edge in opposite senses (the cross products of old and new edge
    vectors have opposite signs)."""
    a, b = (int(v) for v in swappable_edges(patch)[1])
    e0 = edge_vector(patch, patch.vertices, a, b)
    once, r1, _ = t1_swap(patch, patch.vertices, a, b, 0.2)
    e1 = edge_vector(once, r1, a, b)
    twice, r2, _ = t1_swap(once, r1, a, b, 0.2)
    e2 = edge_vector(twice, r2, a, b)
    assert np.sign(cross2(e0, e1)) == -np.sign(cross2(e1, e2)) != 0


# ---------------------------------------------------------------------------- energy
def test_energy_through_a_short_edge_swap(patch):
    """The energy is continuous through a swap except for the edge terms' change.

    With A0, P0 the areas and perimeters just before the swap, E = J L there (L the total edge
    length), and after it E = J L' + K_A/2 sum(dA^2) + K_P/2 sum(dP^2), with dA, dP of first
    order in the edge length: the jump is J (L' - L) up to a residual of second order. L' - L is
    not l_new - l_old alone: the four edges at the ends change at the same first order (by
    the projections of the two moves on them). Asserted: the swapped edge goes from l_old to
    l_new (to 1e-15, the round-off of positions of order 1); the residual is nonnegative,
    below 5 % of J |L' - L| at l_T1 = 1e-4 (3 % here), and falls by a factor 100 +- 1 % when
    l_T1 falls tenfold (second order), while J (L' - L) falls by 10 +- 2 % (first order)."""
    K_A, K_P, J = 1.0, 1.0, 0.2
    a, b = (int(v) for v in swappable_edges(patch)[0])
    mid, u = _mid_dir(patch, patch.vertices, a, b)
    out = []
    for l_t1 in (1e-4, 1e-5):
        r = _place(patch, patch.vertices, a, b, mid, u, l_t1)
        g = patch.space.geometry(corner_positions(patch, r), patch.topology)
        A0, P0 = g.area.copy(), g.perimeter.copy()
        e_before = VertexEnergy(patch, K_A, K_P, J).energy(r, A0, P0)
        np.testing.assert_allclose(e_before, J * edge_lengths(patch, r).sum(), rtol=1e-13)
        after, r2, swap = t1_swap(patch, r, a, b, 1.5 * l_t1)
        np.testing.assert_allclose(np.linalg.norm(edge_vector(patch, r, a, b)), l_t1,
                                   rtol=0, atol=1e-15)
        np.testing.assert_allclose(np.linalg.norm(edge_vector(after, r2, a, b)), 1.5 * l_t1,
                                   rtol=0, atol=1e-15)
        e_after = VertexEnergy(after, K_A, K_P, J).energy(r2, A0, P0)
        d_edges = J * (edge_lengths(after, r2).sum() - edge_lengths(patch, r).sum())
        residual = (e_after - e_before) - d_edges
        assert residual >= 0
        out.append((abs(d_edges), residual))
    (d1, res1), (d2, res2) = out
    assert res1 <= 0.05 * d1
    assert 0.99 * 100 <= res1 / res2 <= 1.01 * 100
    assert 0.98 * 10 <= d1 / d2 <= 1.02 * 10


def test_energy_jump_vanishes_with_the_edge(box):
    """Continuity with any A0, P0 (here not at rest): the jump of the full energy through a
    swap from l_T1 to 1.5 l_T1 is of first order in l_T1 (it falls tenfold, +- 5 %, when l_T1
    does), in the periodic box."""
    K_A, K_P, J = 1.0, 0.5, 0.1
    A0 = np.full(box.n_cells, 2.0)
    P0 = np.full(box.n_cells, 5.0)
    a, b = (int(v) for v in swappable_edges(box)[3])
    mid, u = _mid_dir(box, box.vertices, a, b)
    jumps = []
    for l_t1 in (1e-3, 1e-4):
        r = _place(box, box.vertices, a, b, mid, u, l_t1)
        after, r2, _ = t1_swap(box, r, a, b, 1.5 * l_t1)
        jumps.append(VertexEnergy(after, K_A, K_P, J).energy(r2, A0, P0)
                     - VertexEnergy(box, K_A, K_P, J).energy(r, A0, P0))
    assert abs(jumps[0]) > 0
    assert 0.95 * 10 <= jumps[0] / jumps[1] <= 1.05 * 10


# ---------------------------------------------------------------------------- refusals
def test_triangle_refused_four_sided_allowed(patch):
    """Three swaps on alternate edges of the flower's centre hexagon take it to 5, 4 and 3
    sides (a four-sided losing cell may be swapped: it keeps 3); a swap of an edge of the
    triangle would leave it 2 sides (a T2) and is refused, naming vertices and cells."""
    tissue, r = patch, patch.vertices
    centre = _centre_cell(patch)
    cyc = [int(v) for v in patch.topology.cells()[centre]]
    for i in (0, 2, 4):
        a, b = cyc[i], cyc[i + 1]
        tissue, r, swap = t1_swap(tissue, r, a, b, 0.3)
        assert centre in swap.lose
        check_tissue(tissue)
    assert tissue.topology.cell_sizes[centre] == 3
    tri = [int(v) for v in tissue.topology.cells()[centre]]
    a, b = tri[0], tri[1]
    other = (cells_of_edge(tissue, a, b) - {centre}).pop()
    msg = swap_refusal(tissue, a, b)
    assert msg is not None
    assert f"vertices {a} and {b}" in msg
    assert f"cells {centre} and {other}" in msg or f"cells {other} and {centre}" in msg
    assert f"cell {centre} has 3 sides and would keep 2" in msg
    with pytest.raises(T1Error, match=f"cell {centre} has 3 sides") as info:
        t1_swap(tissue, r, a, b, 0.05)
    assert str(info.value) == msg
    assert isinstance(info.value, TissueError)
    assert not any({a, b} == set(x) for x in swappable_edges(tissue).tolist())


def _triangle_flower(patch, last: bool):
    """The flower with its centre cell taken to a triangle by three swaps; with ``last`` the
    cells are relabelled so that the triangle has the highest id (it is then the second cell
    of each of its edges instead of the first). Returns the tissue, positions and its id."""
    tissue, r = patch, patch.vertices
    centre = _centre_cell(patch)
    cyc = [int(v) for v in patch.topology.cells()[centre]]
    for i in (0, 2, 4):
        tissue, r, _ = t1_swap(tissue, r, cyc[i], cyc[i + 1], 0.3)
    if not last:
        return tissue, r, centre
    cells = [c.tolist() for c in tissue.topology.cells()]
    order = [c for c in range(len(cells)) if c != centre] + [centre]
    relabelled = Tissue.from_cells(r, [cells[c] for c in order])
    return relabelled, r, len(cells) - 1


@pytest.mark.parametrize("last", [False, True], ids=["triangle-first", "triangle-last"])
def test_no_edge_of_a_triangle_is_swapped_from_either_side(patch, last):
    """Every edge of a three-sided cell is refused whichever cell is 'left' of it (both
    vertex orders) and whatever its id, by swap_refusal, t1_swap and swappable_edges alike;
    every other edge of that tissue is swappable exactly when swap_refusal says so."""
    tissue, r, tri_id = _triangle_flower(patch, last)
    check_tissue(tissue)
    topo = tissue.topology
    assert topo.cell_sizes[tri_id] == 3
    tri = [int(v) for v in topo.cells()[tri_id]]
    tri_edges = {frozenset((tri[i], tri[(i + 1) % 3])) for i in range(3)}
    for edge in tri_edges:
        a, b = sorted(edge)
        for u, v in ((a, b), (b, a)):
            msg = swap_refusal(tissue, u, v)
            assert msg is not None and f"cell {tri_id} has 3 sides and would keep 2" in msg
            with pytest.raises(T1Error, match=f"cell {tri_id} has 3 sides"):
                t1_swap(tissue, r, u, v, 0.05)
    swappable = {frozenset(e) for e in swappable_edges(tissue).tolist()}
    assert not swappable & tri_edges
    edges = topo.edges.vertices
    allowed = {frozenset((int(a), int(b))) for a, b in edges
               if swap_refusal(tissue, int(a), int(b)) is None}
    assert swappable == allowed and len(allowed) > 0


def _centre_cell(tissue):
    topo = tissue.topology
    interior = [c for c in range(tissue.n_cells)
                if (topo.vertex_valence[topo.cells()[c]] == 3).all()]
    assert len(interior) == 1
    return interior[0]


def test_prescribed_vertex_refused(patch):
    a, b = (int(v) for v in swappable_edges(patch)[0])
    tissue = Tissue(patch.topology, patch.vertices, patch.space, np.array([b]))
    c1, c2 = sorted(cells_of_edge(patch, a, b))
    msg = swap_refusal(tissue, a, b)
    assert f"vertices {a} and {b}" in msg and f"vertex {b} is prescribed" in msg
    assert f"cells {c1} and {c2}" in msg or f"cells {c2} and {c1}" in msg
    with pytest.raises(T1Error) as info:
        t1_swap(tissue, tissue.vertices, a, b, 0.1)
    assert str(info.value) == msg
    assert not any(b in x for x in swappable_edges(tissue).tolist())


def test_other_refusals(patch):
    topo = patch.topology
    edges = topo.edges
    k = int(np.flatnonzero(edges.is_border)[0])
    a, b = (int(v) for v in edges.vertices[k])
    assert f"borders only cell {int(edges.cells[k, 0])}" in swap_refusal(patch, a, b)
    # a spoke of the flower: interior edge, outer vertex on the border (two-fold)
    centre = _centre_cell(patch)
    inner = set(topo.cells()[centre].tolist())
    k = next(k for k in range(edges.n_edges) if not edges.is_border[k]
             and len(inner & set(edges.vertices[k].tolist())) == 1)
    a, b = (int(v) for v in edges.vertices[k])
    outer = b if a in inner else a
    msg = swap_refusal(patch, a, b)
    assert f"vertex {outer} belongs to 2 cells" in msg
    # not an edge
    c = topo.cells()[centre]
    assert "not joined by an edge" in swap_refusal(patch, int(c[0]), int(c[3]))
    assert "not a vertex id" in swap_refusal(patch, 0, patch.n_vertices)
    # l_new not positive, or too long for the cells around the edge
    a, b = int(c[0]), int(c[1])
    with pytest.raises(T1Error, match="l_new must be a positive number"):
        t1_swap(patch, patch.vertices, a, b, 0.0)
    with pytest.raises(T1Error, match=r"after the swap cell \d+ would"):
        t1_swap(patch, patch.vertices, a, b, 5.0)
    r = patch.vertices.copy()
    r[b] = r[a]
    with pytest.raises(T1Error, match=f"between vertices {a} and {b} .* length zero"):
        t1_swap(patch, r, a, b, 0.1)
