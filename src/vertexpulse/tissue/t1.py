"""T1 transitions: the neighbour exchange on one short edge, written once for every space.

A T1 (model note, "T1 transitions") removes the junction between the two cells that share an
edge and creates one between the two cells at its ends; the edge's two vertices carry the new
junction, so the number of vertices, the number of cells, the cells' ids and every per-cell
quantity (A0, P0, pulses, plasticity) are unchanged: only the topology and two vertex positions
change. This module holds the combinatorics and the geometry of one swap
(:func:`t1_swap`), which edges may be swapped (:func:`swappable_edges`) and why one may not
(:func:`swap_refusal`). Locating a T1 in time and restarting the integration is the driver's
business.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vertexpulse.errors import T1Error, TissueError
from vertexpulse.mesh.topology import Topology
from vertexpulse.space.polygon import cell_areas
from vertexpulse.space.sphere import Sphere
from vertexpulse.tissue.tissue import Tissue
from vertexpulse.tissue.validation import check_simple

__all__ = ["T1Swap", "swap_refusal", "swappable_edges", "t1_swap", "edge_lengths",
           "swap_short_edges", "BUILD_MIN_EDGE"]


@dataclass(frozen=True)
class T1Swap:
    """One T1 transition, in the tissue's own vertex and cell ids.

    Attributes
    ----------
    vertices : tuple of int, length 2
        The swapped edge's two vertices ``(a, b)``, in the order given to :func:`t1_swap` (the
        same two vertices carry the new edge).
    lose : tuple of int, length 2
        The two cells that shared the old edge; ``lose[i]`` keeps ``vertices[i]`` and loses the
        other one (one corner each).
    gain : tuple of int, length 2
        The two cells at the old edge's ends, which share the new edge; ``gain[i]`` is the cell
        that held ``vertices[i]`` only and gains the other vertex (one corner each).
    """

    vertices: tuple[int, int]
    lose: tuple[int, int]
    gain: tuple[int, int]


@dataclass(frozen=True)
class _Site:
    """The corners around one interior edge (a, b), as in the docstring of :func:`t1_swap`:
    ``left`` runs ``a -> b`` (corners ``ka_left``, ``kb_left``), ``right`` runs ``b -> a``
    (``kb_right``, ``ka_right``); ``gain_a`` is a's third cell (corner ``ka_gain``), ``gain_b``
    b's (``kb_gain``)."""

    a: int
    b: int
    left: int
    right: int
    gain_a: int
    gain_b: int
    ka_left: int
    kb_left: int
    ka_right: int
    kb_right: int
    ka_gain: int
    kb_gain: int


# ---------------------------------------------------------------------------- swappable edges
def swappable_edges(tissue: Tissue) -> np.ndarray:
    """The edges whose swap is allowed (:func:`swap_refusal` returns None), as vertex pairs.

    An edge is swappable when it is interior (two cells), both end vertices are free (not
    prescribed), three-fold and inside the tissue (none of their edges is a border edge), the
    two cells at its ends differ, it is the only edge between its two vertices (a tiny periodic
    box can join two vertices twice), and each of the two cells that share it has at least four
    sides (so it keeps at least three: a three-sided cell would need a T2, not modelled). On a
    tracked tissue the border cells' vertices are prescribed, so no edge touching them is swapped.

    Parameters
    ----------
    tissue : Tissue

    Returns
    -------
    ndarray of int64, shape (E_s, 2)
        Rows of ``tissue.topology.edges.vertices`` (``a <= b``), in the edges' order, so that
        event index ``k`` is edge ``k`` of this array.
    """
    topo = tissue.topology
    edges = topo.edges
    V = topo.n_vertices
    a, b = edges.vertices[:, 0], edges.vertices[:, 1]
    c1, c2 = edges.cells[:, 0], edges.cells[:, 1]
    interior = ~edges.is_border
    free = np.ones(V, dtype=bool)
    free[tissue.prescribed] = False
    on_border = np.zeros(V, dtype=bool)
    on_border[edges.vertices[edges.is_border].ravel()] = True
    threefold = topo.vertex_valence == 3
    good_vertex = free & threefold & ~on_border
    ok = interior & good_vertex[a] & good_vertex[b] & (a != b)
    sizes = topo.cell_sizes
    ok &= (sizes[c1] >= 4) & (sizes[np.maximum(c2, 0)] >= 4)
    # the third cell of a three-fold vertex: (sum of its cells) - c1 - c2
    cell_sum = np.zeros(V, dtype=np.int64)
    np.add.at(cell_sum, topo.corner_vertex, topo.corner_cell)
    ok &= (cell_sum[a] - c1 - c2) != (cell_sum[b] - c1 - c2)
    key = a * V + b
    _, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    ok &= counts[inverse.ravel()] == 1
    return edges.vertices[ok].astype(np.int64)


def swap_refusal(tissue: Tissue, a: int, b: int) -> str | None:
    """Why the edge between vertices ``a`` and ``b`` cannot be swapped, or None when it can.

    The reasons, in the order they are tested (the rule of :func:`swappable_edges`): ``a`` and
    ``b`` are not joined by an edge, or by more than one; a border edge; a prescribed vertex; a
    vertex that is not three-fold or lies on the tissue's border; the same cell at both ends; a
    losing cell with three sides (it would keep two: a T2, not modelled).

    Parameters
    ----------
    tissue : Tissue
    a, b : int
        The edge's end vertices (either order).

    Returns
    -------
    str or None
        One line naming the vertices and the cells (the caller adds the time).
    """
    site = _site(tissue, a, b)
    return site if isinstance(site, str) else None


def _site(tissue: Tissue, a, b) -> _Site | str:
    """The corners around edge (a, b), or the refusal message (:func:`swap_refusal`)."""
    topo = tissue.topology
    V = topo.n_vertices
    for v in (a, b):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v < V:
            return f"T1 refused: vertex {v!r} is not a vertex id in 0..{V - 1}"
    a, b = int(a), int(b)
    edges = topo.edges
    lo, hi = min(a, b), max(a, b)
    hits = np.flatnonzero((edges.vertices[:, 0] == lo) & (edges.vertices[:, 1] == hi))
    what = f"T1 on the edge between vertices {a} and {b}"
    if a == b or hits.size == 0:
        return f"T1 refused: vertices {a} and {b} are not joined by an edge"
    if hits.size > 1:
        return (f"{what} refused: the two vertices are joined by {hits.size} edges (images "
                "across the periodic box); a T1 needs a single edge")
    e = int(hits[0])
    cells = edges.cells[e]
    if cells[1] < 0:
        return (f"{what} refused: the edge borders only cell {int(cells[0])}; a border edge is "
                "not swapped")
    ks = np.flatnonzero(edges.corner_edge == e)
    starts_a = topo.corner_vertex[ks] == a
    k_left, k_right = int(ks[starts_a][0]), int(ks[~starts_a][0])
    left, right = int(topo.corner_cell[k_left]), int(topo.corner_cell[k_right])
    what = f"{what} (cells {left} and {right})"
    prescribed = np.isin([a, b], tissue.prescribed)
    if prescribed.any():
        v = (a, b)[int(np.argmax(prescribed))]
        return (f"{what} refused: vertex {v} is prescribed (its motion is given), so the edge "
                "is not swapped")
    on_border = set(edges.vertices[edges.is_border].ravel().tolist())
    corners = {}
    for v in (a, b):
        kv = np.flatnonzero(topo.corner_vertex == v)
        if kv.size != 3:
            return (f"{what} refused: vertex {v} belongs to {kv.size} cells "
                    f"({', '.join(map(str, topo.corner_cell[kv].tolist()))}); a T1 needs two "
                    "three-fold vertices")
        if v in on_border:
            return f"{what} refused: vertex {v} lies on the tissue's border"
        corners[v] = kv
    gain = {}
    for v in (a, b):
        kv = corners[v]
        third = kv[~np.isin(topo.corner_cell[kv], (left, right))]
        gain[v] = int(third[0])
    gain_a, gain_b = int(topo.corner_cell[gain[a]]), int(topo.corner_cell[gain[b]])
    if gain_a == gain_b:
        return (f"{what} refused: cell {gain_a} is at both ends of the edge (at vertices {a} "
                f"and {b}); the swap would give it the new edge twice")
    for c in (left, right):
        k = int(topo.cell_sizes[c])
        if k < 4:
            return (f"{what} refused: cell {c} has {k} sides and would keep {k - 1}; a cell "
                    "needs at least 3 (that would be a T2 transition, not modelled)")
    return _Site(a, b, left, right, gain_a, gain_b,
                 ka_left=k_left, kb_left=int(topo.corner_next[k_left]),
                 ka_right=int(topo.corner_next[k_right]), kb_right=k_right,
                 ka_gain=gain[a], kb_gain=gain[b])


# ---------------------------------------------------------------------------- the swap
def t1_swap(tissue: Tissue, positions: np.ndarray, a: int, b: int, l_new: float, *,
            across: bool = True) -> tuple[Tissue, np.ndarray, T1Swap]:
    """The standard T1 on the edge between vertices ``a`` and ``b`` (model note, "T1
    transitions").

    **The rule**, on the counter-clockwise corner cycles. Draw the edge with ``a`` on the left
    and ``b`` on the right; ``L`` is the cell that runs ``... p, a, b, q ...`` (above the edge),
    ``R`` the one that runs ``... r, b, a, s ...`` (below), ``G_a`` the third cell of ``a``
    (``... s, a, p ...``, on the left) and ``G_b`` the third cell of ``b``
    (``... q, b, r ...``, on the right). After the swap ``L`` and ``R`` no longer meet, and
    ``G_a`` and ``G_b`` share the new edge ``(a, b)``, which is vertical. Either ``a`` goes up:

    - ``L``: ``p, a, q`` (loses b);  ``R``: ``r, b, s`` (loses a);
    - ``G_a``: ``s, b, a, p`` (gains b before a);  ``G_b``: ``q, a, b, r`` (gains a before b),

    which turns the edge clockwise, or ``a`` goes down (``L``: ``p, b, q``; ``R``: ``r, a, s``;
    ``G_a``: ``s, a, b, p``; ``G_b``: ``q, b, a, r``), counter-clockwise. The sense alternates
    so that a swap of the new edge gives back the original topology exactly (the same cycles and
    shifts, up to the corner a cycle starts at: a reversal is the inverse of the T1 it
    reverses): clockwise when the lowest id of the four cells is a losing cell,
    counter-clockwise otherwise. Corner counts change by -1 for ``L`` and ``R``, +1 for
    ``G_a`` and ``G_b``; every other cell, the number of vertices and the vertex valences (3)
    are unchanged.

    **Periodic box.** Each corner keeps its image shift; with ``d`` the shift of ``b`` relative
    to ``a`` along the old edge, ``b``'s new corner in ``G_a`` has ``a``'s shift there plus
    ``d``, and ``a``'s new corner in ``G_b`` has ``b``'s shift there minus ``d`` (the four cells
    may straddle the seam). Positions are never wrapped.

    **Geometry.** With ``p_a, p_b`` the corner positions of ``a`` and ``b`` in ``L`` (so the
    seam is not crossed), midpoint ``m = (p_a + p_b) / 2`` and edge ``e = p_b - p_a``, the
    new edge has length ``l_new``, is perpendicular to ``e`` and centred at ``m``; the vertex
    that ``L`` keeps goes to ``m + l_new/2 n`` and the other one to ``m - l_new/2 n``, with
    ``n`` the unit normal on ``L``'s side (``z x e / |e|`` in the plane). On a sphere of radius
    ``R`` the new edge is built in the tangent plane at ``u = m / |m|``, with
    ``n = u x e_t / |e_t|`` (``e_t`` the tangent part of ``e``), and put back on ``|r| = R``
    radially: ``R (cos t u +- sin t n)`` with ``sin t = l_new / (2 R)``, so the chord is
    ``l_new`` and both vertices lie on the sphere to round-off (IDA then needs a consistent
    initial condition; CVODE a plain restart). Where the perpendicular leaves one of the four
    cells self-intersecting or clockwise (cells folded around a short edge, as in a fluid
    tissue, where the old edge's direction no longer says where the losing cells lie), the new
    edge is tried once more along the direction from ``R``'s side to ``L``'s estimated from the
    edges that leave ``a`` and ``b`` (:func:`_across`); the same topology either way. A swap
    that neither placement allows is refused, saying whether a shorter ``l_new`` would fit.

    Parameters
    ----------
    tissue : Tissue
        The tissue before the swap (its topology, space and prescribed vertices).
    positions : ndarray of shape (V, dim)
        Current vertex positions (the integrated state, not necessarily ``tissue.vertices``).
    a, b : int
        The edge's vertices; ``T1Swap.vertices`` keeps this order.
    l_new : float
        Length of the new edge, > 0 (and < 2 R on a sphere).
    across : bool
        Whether a placement perpendicular to the old edge that the cells do not allow is tried
        again across the losing cells (Geometry, above); default True.

    Returns
    -------
    tissue : Tissue
        The same space and prescribed vertices, the same number of vertices and cells (ids
        kept), the swapped topology, and the new positions as its vertices.
    positions : ndarray of shape (V, dim)
        A copy of ``positions`` in which only rows ``a`` and ``b`` changed.
    swap : T1Swap

    Raises
    ------
    T1Error
        (a :class:`~vertexpulse.errors.TissueError`) with the :func:`swap_refusal` message when
        the edge may not be swapped, when ``l_new`` is not a positive finite number, when the
        edge has length zero (no direction to turn), or when the new edge would leave one of
        the four cells clockwise or self-intersecting (``l_new`` too long for the cells around
        it).
    """
    site = _site(tissue, a, b)
    if isinstance(site, str):
        raise T1Error(site)
    l_new = float(l_new)
    what = (f"T1 on the edge between vertices {site.a} and {site.b} (cells {site.left} and "
            f"{site.right})")
    if not (np.isfinite(l_new) and l_new > 0):
        raise T1Error(f"{what} refused: l_new must be a positive number, got {l_new!r}")
    space = tissue.space
    r = np.array(positions, dtype=float)
    if r.shape != tissue.vertices.shape:
        raise T1Error(f"{what} refused: positions must have shape {tissue.vertices.shape}, got "
                      f"{r.shape}")
    topo = tissue.topology
    # lose[0] keeps a and lose[1] keeps b; clockwise: L keeps a (the rule above)
    clockwise = min(site.left, site.right) < min(site.gain_a, site.gain_b)
    keep_a, keep_b = (site.left, site.right) if clockwise else (site.right, site.left)
    swap = T1Swap((site.a, site.b), (keep_a, keep_b), (site.gain_a, site.gain_b))
    new_topo = _swapped_topology(topo, site, clockwise)
    # geometry in L's frame: the corners of a and b in L
    off = space.corner_offsets(topo.corner_shift[[site.ka_left, site.kb_left]])
    pa, pb = r[site.a] + off[0], r[site.b] + off[1]
    r0 = r.copy()
    # the new edge perpendicular to the old one (the rule), else across the losing cells
    second = _across(tissue, r0, site) if across else None
    directions = [None] if second is None else [None, second]

    def placed(direction, length):
        """The swapped tissue with the new edge along ``direction`` (None: perpendicular to
        the old edge), or the T1Error that refuses it."""
        up, down = _new_edge(space, pa, pb, length, what, direction)
        new_a, new_b = (up, down) if clockwise else (down, up)
        rr = r0.copy()
        rr[site.a] = new_a - off[0]
        rr[site.b] = new_b - off[1]
        new_tissue = Tissue(new_topo, rr, space, tissue.prescribed)
        try:
            _check_cells(new_tissue, (swap.lose + swap.gain), what)
        except T1Error as err:
            return err
        return new_tissue, rr

    refusal = None
    for direction in directions:
        got = placed(direction, l_new)
        if not isinstance(got, T1Error):
            return got[0], got[1], swap
        refusal = refusal or got
    # the advice: a shorter new edge, if one would fit; else the cells are folded there
    if any(not isinstance(placed(d, 0.25 * l_new), T1Error) for d in directions):
        raise T1Error(f"{refusal}; l_new = {l_new:.3g} is too long for the cells around the "
                      f"edge (one of {0.25 * l_new:.3g} fits: a smaller t1.new_length)")
    raise T1Error(f"{refusal}, with the new edge perpendicular to the old one and across the "
                  f"losing cells, down to a quarter of l_new = {l_new:.3g}: the cells around "
                  "the edge are folded there (a tissue this crumpled is beyond what T1 "
                  "transitions mend; a smaller step activity, pulse amplitude or expansion rate "
                  "keeps it from folding)")


def _swapped_topology(topo: Topology, s: _Site, clockwise: bool) -> Topology:
    """The corner cycles after the swap (rule of :func:`t1_swap`), ids and shifts kept."""
    cv, cs = topo.corner_vertex, topo.corner_shift
    d = cs[s.kb_left] - cs[s.ka_left]                  # shift of b relative to a on the edge
    # corners removed: b from the cell that keeps a, a from the one that keeps b
    remove = (s.kb_left, s.ka_right) if clockwise else (s.ka_left, s.kb_right)
    # G_a gains b before a (clockwise) or after; G_b gains a before b (clockwise) or after
    side = 0 if clockwise else 1
    insert = {s.gain_a: (s.ka_gain + side, s.b, cs[s.ka_gain] + d),
              s.gain_b: (s.kb_gain + side, s.a, cs[s.kb_gain] - d)}
    keep = np.ones(topo.n_corners, dtype=bool)
    keep[list(remove)] = False
    vert_parts, shift_parts, start = [], [], 0
    for c in sorted(insert):
        k, v, sh = insert[c]
        vert_parts += [cv[start:k][keep[start:k]], [v]]
        shift_parts += [cs[start:k][keep[start:k]], [sh]]
        start = k
    vert_parts.append(cv[start:][keep[start:]])
    shift_parts.append(cs[start:][keep[start:]])
    sizes = topo.cell_sizes.copy()
    sizes[[s.left, s.right]] -= 1
    sizes[[s.gain_a, s.gain_b]] += 1
    offsets = np.zeros(topo.n_cells + 1, dtype=np.int64)
    np.cumsum(sizes, out=offsets[1:])
    return Topology(topo.n_vertices, offsets,
                    np.concatenate(vert_parts).astype(np.int64),
                    np.concatenate(shift_parts).astype(np.int64).reshape(-1, 2))


def _across(tissue: Tissue, r: np.ndarray, s: _Site) -> np.ndarray | None:
    """The second direction :func:`t1_swap` tries for the new edge, when the one perpendicular
    to the old edge leaves a cell self-intersecting (cells folded around a short edge, as in a
    fluid tissue, where the old edge no longer says which way the losing cells lie): from the
    losing cell ``R``'s side to ``L``'s, estimated from the edges that leave the old edge's ends,
    ``d = (e_p + e_q) - (e_r + e_s)`` with ``e_p = p - a`` and ``e_q = q - b`` the edges of ``L``
    at ``a`` and ``b`` and ``e_s = s - a``, ``e_r = r - b`` those of ``R`` (corner positions in
    each cell's own frame, so a periodic seam does not matter); shape (dim,), or None when it
    vanishes."""
    topo = tissue.topology
    P = r[topo.corner_vertex] + tissue.corner_offsets
    nxt, prv = topo.corner_next, topo.corner_prev
    d = (P[prv[s.ka_left]] - P[s.ka_left]) + (P[nxt[s.kb_left]] - P[s.kb_left]) \
        - (P[prv[s.kb_right]] - P[s.kb_right]) - (P[nxt[s.ka_right]] - P[s.ka_right])
    return d if np.linalg.norm(d) > 0 else None


def _new_edge(space, pa: np.ndarray, pb: np.ndarray, l_new: float, what: str,
              direction: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """End points of the new edge (dim,) each: on the side of the cell left of ``pa -> pb``
    (``up``) and on the other side (``down``); the geometry of :func:`t1_swap`. With
    ``direction`` (dim,), the new edge points along it (its part in the tangent plane on a
    sphere) instead of perpendicular to ``pb - pa``, ``up`` at its head."""
    m = 0.5 * (pa + pb)
    e = pb - pa
    if not np.linalg.norm(e) > 0:
        raise T1Error(f"{what} refused: the edge has length zero, so the direction of the new "
                      "edge is undefined")
    if isinstance(space, Sphere):
        R = space.radius
        if l_new >= 2 * R:
            raise T1Error(f"{what} refused: l_new = {l_new!r} is not shorter than the sphere's "
                          f"diameter {2 * R!r}")
        u = m / np.linalg.norm(m)
        n = np.cross(u, e - np.dot(e, u) * u) if direction is None else \
            direction - np.dot(direction, u) * u
        n /= np.linalg.norm(n)
        sin_t = 0.5 * l_new / R
        cos_t = np.sqrt(1.0 - sin_t * sin_t)
        return R * (cos_t * u + sin_t * n), R * (cos_t * u - sin_t * n)
    if space.dim != 2:
        raise T1Error(f"{what} refused: no T1 geometry for the space {space!r}")
    n = np.array([-e[1], e[0]]) if direction is None else np.asarray(direction, dtype=float)
    n = n / np.hypot(n[0], n[1])
    return m + 0.5 * l_new * n, m - 0.5 * l_new * n


def _check_cells(tissue: Tissue, cells, what: str) -> None:
    """Raise T1Error unless the edges build (computed here once; the model rebuilt on the new
    topology reuses them) and each of the given cells is simple with a positive area (on its
    tangent plane on a sphere)."""
    topo = tissue.topology
    space = tissue.space
    try:
        _ = topo.edges                   # raises TissueError on a non-manifold edge
    except TissueError as err:
        raise T1Error(f"{what} refused: after the swap {err}") from err
    for c in cells:
        k0, k1 = topo.cell_offsets[c], topo.cell_offsets[c + 1]
        one = Topology.from_cells(topo.n_vertices, [topo.corner_vertex[k0:k1]],
                                  [topo.corner_shift[k0:k1]])
        p = space.planar_corners(
            tissue.vertices[one.corner_vertex] + space.corner_offsets(one.corner_shift), one)
        try:
            check_simple(p, one)
        except TissueError as err:
            raise T1Error(f"{what} refused: after the swap cell {c} would not be simple (two of "
                          "its edges meet)") from err
        area = float(cell_areas(p, one)[0])
        if not area > 0:
            raise T1Error(f"{what} refused: after the swap cell {c} would be clockwise or "
                          f"degenerate (area {area:.3g})")


#: Shortest edge a tissue built by the package keeps, relative to its mean edge: the top of the
#: model note's range for ``l_T1`` (0.01-0.02 of the mean edge), so that a run at the default
#: threshold (0.01) or up to 0.02 starts with no edge at or below it. Builders swap the
#: shorter ones (:func:`swap_short_edges`) to ``1.5`` times this (``l_new = 1.5 l_T1``).
BUILD_MIN_EDGE = 0.02


def edge_lengths(tissue: Tissue, positions: np.ndarray | None = None) -> np.ndarray:
    """Length of every edge of ``tissue.topology.edges`` (straight lines: chords on the sphere,
    through the corners' image shifts in a periodic box), shape (E,).

    Parameters
    ----------
    tissue : Tissue
    positions : ndarray of shape (V, dim), optional
        Vertex positions (default ``tissue.vertices``).
    """
    topo = tissue.topology
    cp = tissue.corner_positions(positions)
    per_corner = np.linalg.norm(cp[topo.corner_next] - cp, axis=1)
    out = np.empty(topo.edges.n_edges)
    out[topo.edges.corner_edge] = per_corner
    return out


def swap_short_edges(tissue: Tissue, min_length: float, new_length: float
                     ) -> tuple[Tissue, list[T1Swap]]:
    """T1-swap, shortest first, every swappable edge (:func:`swappable_edges`) shorter than
    ``min_length``, each to a new edge of ``new_length`` (:func:`t1_swap`), until none is left.

    A builder's rule (a Voronoi tessellation of a hard-disk fluid has edges of any length down
    to zero, where four cells nearly meet at a point): an edge far shorter than the others is a
    T1 about to happen, sets the Hessian's largest eigenvalue (and so explicit Euler's stability
    limit) and would be swapped by the driver at ``t = 0`` anyway (model note, "T1
    transitions"). Edges that may not be swapped (a border or prescribed vertex) are left as
    they are.

    Parameters
    ----------
    tissue : Tissue
    min_length, new_length : float
        In the tissue's length unit; ``new_length > min_length > 0``.

    Returns
    -------
    tissue : Tissue
        The swapped tissue (the same object when nothing was short).
    swaps : list of T1Swap
    """
    if not new_length > min_length > 0:
        raise ValueError("swap_short_edges needs new_length > min_length > 0")
    swaps: list[T1Swap] = []
    for _ in range(tissue.topology.edges.n_edges):
        ok = swappable_edges(tissue)
        if not len(ok):
            break
        lengths = edge_lengths(tissue)
        ev = tissue.topology.edges.vertices
        index = {(int(a), int(b)): i for i, (a, b) in enumerate(ev)}
        ln = np.array([lengths[index[(int(a), int(b))]] for a, b in ok])
        k = int(np.argmin(ln))
        if not ln[k] < min_length:
            break
        tissue, _, swap = t1_swap(tissue, tissue.vertices, int(ok[k, 0]), int(ok[k, 1]),
                                  new_length)
        swaps.append(swap)
    return tissue, swaps
