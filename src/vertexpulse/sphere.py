"""The sphere space: 3-D vertex positions, cell geometry, the vertex energy with its exact
gradient and exact sparse Hessian, tangent-plane anisotropy, and a synthetic spherical-cap tissue.

Geometry (model note, "Geometry and shape", last item; "Sphere"): for a cell with corners
``p_0 .. p_{k-1}`` (3-D), vertex centroid ``m = (1/k) sum_i p_i`` and unit normal ``n = m / |m|``,

.. math::

    A = \\tfrac12 \\sum_{i=1}^{k-2} n \\cdot \\big((p_i - p_0) \\times (p_{i+1} - p_0)\\big)
      = n \\cdot S, \\qquad
    S = \\tfrac12 \\sum_{i=1}^{k-2} (p_i - p_0) \\times (p_{i+1} - p_0)
      = \\tfrac12 \\sum_{i=0}^{k-1} p_i \\times p_{i+1}

(the fan of triangles from the first vertex projected on the unit vector through the vertex
centroid; ``S`` is the polygon's vector area, the same from any fan apex), and the perimeter is the
sum of chord lengths ``P = sum_i |p_{i+1} - p_i|``. A cell is counter-clockwise seen from outside
(from the side ``n`` points to) when ``A > 0``.

Derivatives, with ``w_i = p_{i+1} - p_{i-1}``, ``rho = |m|``, ``N = (I - n n^T) / rho``
(``dn/dm``, symmetric) and ``dm/dp_i = I / k``:

.. math::

    \\partial S / \\partial p_i = -\\tfrac12 [w_i]_\\times , \\qquad
    \\nabla_{p_i} A = \\tfrac12\\, w_i \\times n + N S / k ,

and for the Hessian, block ``(a, b)`` (3x3, ``[alpha, beta] = d^2 A / dp_{a alpha} dp_{b beta}``):

.. math::

    \\nabla^2_{ab} A = \\frac{1}{k^2} H_n[S]
        + \\frac1k \\big(N D_b + D_a^T N\\big)
        + n \\cdot \\partial^2 S / \\partial p_a \\partial p_b ,

with ``D_i = dS/dp_i = -1/2 [w_i]_x``; ``H_n[S] = d^2 (S . m/|m|) / dm^2 =
-(S n^T + n S^T + (S.n)(I - 3 n n^T)) / rho^2``; and ``n . d^2 S`` nonzero only for consecutive
corners: ``-1/2 [n]_x`` at ``(a, a+1)`` and ``+1/2 [n]_x`` at ``(a+1, a)`` (the planar
``1/2 [[0, 1], [-1, 0]]`` when ``n = z``). All three terms are verified against finite
differences in ``tests/test_sphere.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .energy import EnergyState, cell_moduli
from .errors import TissueError
from .geometry import PolygonGeometry
from .shape import Ellipse, fit_ellipse
from .space import Space
from .sparse import CSCAssembler
from .tissue import Tissue, Topology

__all__ = ["Sphere", "SphereGeometry", "sphere_geometry", "SphereEnergy", "tangent_frames",
           "tangent_plane_corners", "sphere_fit_ellipse", "sphere_anisotropy",
           "spherical_cap_tissue"]


@dataclass(frozen=True)
class Sphere(Space):
    """The sphere ``|r| = radius`` centred on the origin; vertices carry 3-D positions.

    The constraint ``|r| = R`` is not imposed here (that is the integrator's business); the
    geometry and the energy are defined for any 3-D positions.
    """

    radius: float = 1.0
    dim: int = 3
    periodic: bool = False

    def __post_init__(self):
        r = float(self.radius)
        if not (np.isfinite(r) and r > 0):
            raise TissueError(f"sphere radius must be positive and finite, got {self.radius}")
        object.__setattr__(self, "radius", r)

    def corner_offsets(self, corner_shift):
        return np.zeros((len(corner_shift), 3))

    def to_dict(self):
        return {"kind": "sphere", "radius": self.radius}


def _cell_sum(x, topo):
    return np.add.reduceat(x, topo.cell_offsets[:-1], axis=0)


def _cross(a, b):
    """``a x b`` over the last axis (length 3); ``numpy.cross`` costs ~25 us of axis handling
    per call, which dominates on the small arrays of a tissue."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def _skew(v):
    """Cross-product matrices ``[v]_x`` (``[v]_x u = v x u``), shape (..., 3, 3)."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


@dataclass(frozen=True, eq=False)
class SphereGeometry(PolygonGeometry):
    """Areas, perimeters and their first derivatives on the sphere: the fields of
    :class:`~vertexpulse.geometry.PolygonGeometry` with 3-D vectors (``grad_area`` exact,
    including the dependence of the normal on the positions), plus:

    Attributes
    ----------
    normal : ndarray of shape (C, 3)
        ``n = m / |m|`` at the vertex centroid ``m``.
    centroid : ndarray of shape (C, 3)
        Vertex centroid ``m``.
    vector_area : ndarray of shape (C, 3)
        ``S`` (the fan's vector area); ``area = normal . vector_area``.
    corners : ndarray of shape (K, 3)
        The corner positions it was computed from (the Hessian needs them).
    """

    normal: np.ndarray
    centroid: np.ndarray
    vector_area: np.ndarray
    corners: np.ndarray


def sphere_geometry(p: np.ndarray, topo: Topology) -> SphereGeometry:
    """Geometry of every cell from 3-D corner positions ``p`` (K, 3); see the module docstring
    for the definitions (model note "Geometry and shape")."""
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape != (topo.n_corners, 3):
        raise ValueError(f"expected corner positions of shape ({topo.n_corners}, 3), "
                         f"got {p.shape}")
    nxt, prv, cell = topo.corner_next, topo.corner_prev, topo.corner_cell
    k = topo.cell_sizes.astype(float)
    edge = p[nxt] - p
    length = np.sqrt(np.einsum("ka,ka->k", edge, edge))
    unit = edge / length[:, None]
    perimeter = _cell_sum(length, topo)
    q = p - p[topo.corner_first]
    S = 0.5 * _cell_sum(_cross(q, q[nxt]), topo)                 # (C, 3)
    m = _cell_sum(p, topo) / k[:, None]
    rho = np.sqrt(np.einsum("ca,ca->c", m, m))
    n = m / rho[:, None]
    area = np.einsum("ca,ca->c", n, S)
    NS = (S - area[:, None] * n) / (rho * k)[:, None]           # N S / k
    w = p[nxt] - p[prv]
    grad_area = 0.5 * _cross(w, n[cell]) + NS[cell]
    grad_perimeter = unit[prv] - unit
    return SphereGeometry(edge, length, unit, area, perimeter, grad_area, grad_perimeter,
                          n, m, S, p)


def area_hessian_blocks(P: np.ndarray) -> np.ndarray:
    """Exact ``nabla^2 A`` of ``n`` cells of ``k`` corners each.

    Parameters
    ----------
    P : ndarray of shape (n, k, 3)
        Corner positions, in cycle order.

    Returns
    -------
    ndarray of shape (n, k, k, 3, 3)
        ``B[c, a, b, alpha, beta] = d^2 A_c / dp_{a alpha} dp_{b beta}`` (module docstring).
    """
    n_c, k, _ = P.shape
    a = np.arange(k)
    mask = np.ones((n_c, k), dtype=bool)
    nxt = np.broadcast_to((a + 1) % k, (n_c, k))
    prv = np.broadcast_to((a - 1) % k, (n_c, k))
    return _padded_area_hessian(P, mask, nxt, prv)


def _padded_area_hessian(P, mask, nxt, prv):
    """:func:`area_hessian_blocks` for cells padded to ``kmax`` corners.

    Parameters
    ----------
    P : ndarray of shape (C, kmax, 3)
        Corner positions; padded slots hold any finite position.
    mask : ndarray of bool, shape (C, kmax)
    nxt, prv : ndarray of int, shape (C, kmax)
        Next / previous corner within each cell (padded slots: themselves).

    Returns
    -------
    ndarray of shape (C, kmax, kmax, 3, 3)
        Exact for the real corners; padded rows/columns arbitrary.
    """
    C, kmax, _ = P.shape
    ci = np.arange(C)[:, None]
    k = mask.sum(axis=1).astype(float)
    m = (P * mask[:, :, None]).sum(axis=1) / k[:, None]
    rho = np.sqrt(np.einsum("ca,ca->c", m, m))
    nv = m / rho[:, None]
    q = (P - P[:, :1]) * mask[:, :, None]
    S = 0.5 * _cross(q, q[ci, nxt]).sum(axis=1)
    sn = np.einsum("ca,ca->c", S, nv)
    eye = np.eye(3)
    nn = nv[:, :, None] * nv[:, None, :]
    Hn = -(S[:, :, None] * nv[:, None, :] + nv[:, :, None] * S[:, None, :]
           + sn[:, None, None] * (eye - 3 * nn)) / (rho ** 2)[:, None, None]
    N = (eye - nn) / rho[:, None, None]
    w = P[ci, nxt] - P[ci, prv]
    ND = (-0.5 / k)[:, None, None, None] * np.matmul(N[:, None], _skew(w))   # N D_b / k
    B = np.empty((C, kmax, kmax, 3, 3))
    B[...] = (Hn / (k ** 2)[:, None, None])[:, None, None]
    B += ND[:, None, :]
    B += ND.transpose(0, 1, 3, 2)[:, :, None]
    sk = 0.5 * _skew(nv)[:, None]                                    # (C, 1, 3, 3)
    ai = np.arange(kmax)[None, :]
    B[ci, ai, nxt] -= sk
    B[ci, nxt, ai] += sk
    return B


class SphereEnergy:
    """Vertex-model energy on the sphere, with the public API of
    :class:`~vertexpulse.energy.VertexEnergy` (vectors 3-D, dof ``3 v + alpha``).

    .. math::

        E = \\frac{K_A}{2} \\sum_c (A_c - A_{0c})^2 + \\frac{K_P}{2} \\sum_c (P_c - P_{0c})^2
            + J \\sum_{\\langle ij \\rangle} l_{ij}

    with the sphere geometry of :func:`sphere_geometry`; ``J`` counts each edge once (line
    tension ``J / n_i`` per corner, ``n_i`` the cells sharing the edge).

    Parameters
    ----------
    tissue : Tissue
        Supplies the topology (its positions are not used).
    K_A, K_P : float or ndarray of shape (C,)
    J : float
    """

    def __init__(self, tissue: Tissue, K_A=1.0, K_P=1.0, J=0.0):
        topo = tissue.topology
        self.tissue = tissue
        self.topology = topo
        self.K_A, self.K_P, self.J, self.line_tension = cell_moduli(topo, K_A, K_P, J)
        self._cv = np.asarray(topo.corner_vertex, dtype=np.intp)
        self._n_dof = 3 * topo.n_vertices
        self._dof = (3 * self._cv[:, None] + np.arange(3)).ravel()
        # every cell padded to kmax corners (one batch: a tissue on a sphere is small, and one
        # batch of numpy calls costs less than one per cell size); padded slots repeat the
        # cell's first corner, point to themselves as next/previous, and their Hessian
        # contributions sit at row -1 (dropped by the assembler)
        sizes = topo.cell_sizes
        kmax = int(sizes.max())
        a = np.arange(kmax)[None, :]
        k = sizes[:, None]
        self._mask = a < k                                            # (C, kmax)
        self._pad = topo.cell_offsets[:-1, None] + np.where(self._mask, a, 0)
        self._pnext = np.where(self._mask, (a + 1) % k, a)
        self._pprev = np.where(self._mask, (a - 1) % k, a)
        d = 3 * self._cv[self._pad][:, :, None] + np.arange(3)        # (C, kmax, 3)
        d = np.where(self._mask[:, :, None], d, -1).reshape(topo.n_cells, 3 * kmax)
        r, c = np.broadcast_arrays(d[:, :, None], d[:, None, :])
        drop = (r < 0) | (c < 0)
        self._hess_rows = np.where(drop, -1, r).ravel()
        self._hess_cols = np.where(drop, -1, c).ravel()
        self._assembler: CSCAssembler | None = None

    def corner_positions(self, r: np.ndarray) -> np.ndarray:
        r = np.asarray(r, dtype=float)
        if r.shape != (self.topology.n_vertices, 3):
            raise ValueError(f"expected vertex positions of shape ({self.topology.n_vertices}, "
                             f"3), got {r.shape}")
        return r[self._cv]

    def evaluate(self, r: np.ndarray, A0, P0) -> EnergyState:
        """Energy, gradient and geometry (an :class:`~vertexpulse.energy.EnergyState` whose
        ``geometry`` is a :class:`SphereGeometry`).

        ``dE/dp_i = K_A (A - A0) dA/dp_i + t_{i-1} u_{i-1} - t_i u_i`` with
        ``t_i = K_P (P - P0) + lambda_i``.
        """
        topo = self.topology
        C = topo.n_cells
        A0 = np.broadcast_to(np.asarray(A0, dtype=float), (C,))
        P0 = np.broadcast_to(np.asarray(P0, dtype=float), (C,))
        g = sphere_geometry(self.corner_positions(r), topo)
        da = g.area - A0
        dp = g.perimeter - P0
        cell = topo.corner_cell
        t = (self.K_P * dp)[cell] + self.line_tension
        tu = g.unit * t[:, None]
        cg = (self.K_A * da)[cell][:, None] * g.grad_area + tu[topo.corner_prev] - tu
        grad = np.bincount(self._dof, weights=cg.ravel(), minlength=self._n_dof).reshape(-1, 3)
        e = 0.5 * (np.dot(self.K_A, da * da) + np.dot(self.K_P, dp * dp))
        e += np.dot(self.line_tension, g.length)
        return EnergyState(g, float(e), cg, grad, da, dp)

    def energy(self, r, A0, P0) -> float:
        return self.evaluate(r, A0, P0).energy

    def gradient(self, r, A0, P0) -> np.ndarray:
        """``dE/dr``, shape (V, 3)."""
        return self.evaluate(r, A0, P0).gradient

    def hessian_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions ``(rows, cols)`` (dof ``3 v + alpha``) of the values of
        :meth:`hessian_values`, in the same order: cell by cell, the ``(3 kmax, 3 kmax)`` block
        ``B[3 a + alpha, 3 b + beta]`` in row-major order, every cell padded to the largest cell
        size ``kmax``; padding sits at row and column -1 (to be dropped)."""
        return self._hess_rows, self._hess_cols

    def hessian_values(self, state: EnergyState, out: np.ndarray | None = None,
                       scale: float = 1.0) -> np.ndarray:
        """Values of the exact Hessian's contributions (order of :meth:`hessian_positions`).

        Per cell: ``K_A g_A g_A^T + K_P g_P g_P^T + K_A (A - A0) nabla^2 A + sum_i t_i
        nabla^2 l_i`` with the exact ``nabla^2 A`` of :func:`area_hessian_blocks` (couples every
        pair of corners through the normal) and ``nabla^2 l_i = +-(I - u_i u_i^T) / l_i``.
        Values at padded positions are arbitrary.
        """
        topo = self.topology
        g = state.geometry
        M = len(self._hess_rows)
        if out is None:
            out = np.empty(M)
        elif out.shape != (M,) or out.dtype != np.float64 or not out.flags.c_contiguous:
            raise ValueError(f"out must be a contiguous float64 array of shape ({M},)")
        cell = topo.corner_cell
        t = (self.K_P * state.perimeter_residual)[cell] + self.line_tension
        s = t / g.length
        Mi = s[:, None, None] * (np.eye(3) - g.unit[:, :, None] * g.unit[:, None, :])  # (K,3,3)
        pad, mask, nxt, prv = self._pad, self._mask, self._pnext, self._pprev
        C, kmax = pad.shape
        blocks = _padded_area_hessian(g.corners[pad], mask, nxt, prv)
        blocks *= (self.K_A * state.area_residual)[:, None, None, None, None]
        Mc = Mi[pad] * mask[:, :, None, None]                         # (C, kmax, 3, 3)
        ci = np.arange(C)[:, None]
        ai = np.arange(kmax)[None, :]
        blocks[ci, ai, ai] += Mc + Mc[ci, prv]
        blocks[ci, ai, nxt] -= Mc
        blocks[ci, nxt, ai] -= Mc
        H = blocks.transpose(0, 1, 3, 2, 4).reshape(C, 3 * kmax, 3 * kmax)
        m3 = mask[:, :, None]
        G = np.stack([(g.grad_area[pad] * m3).reshape(C, 3 * kmax),
                      (g.grad_perimeter[pad] * m3).reshape(C, 3 * kmax)], axis=1)  # (C,2,3k)
        KG = G * np.stack([self.K_A, self.K_P], axis=1)[:, :, None]
        H += np.matmul(G.transpose(0, 2, 1), KG)
        np.multiply(H.reshape(-1), scale, out=out)
        return out

    def hessian(self, r, A0, P0):
        """The exact Hessian as ``scipy.sparse.csc_matrix`` of shape (3V, 3V)."""
        if self._assembler is None:
            n = self._n_dof
            self._assembler = CSCAssembler(self._hess_rows, self._hess_cols, (n, n))
        return self._assembler.matrix(self.hessian_values(self.evaluate(r, A0, P0)))


# ---------------------------------------------------------------------- tangent-plane shape
def tangent_frames(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A deterministic orthonormal basis ``(e1, e2)`` of the plane normal to each ``n``, with
    ``e1 x e2 = n`` (so counter-clockwise seen from outside stays counter-clockwise).

    ``e1`` is the coordinate axis least aligned with ``n`` (lowest index on ties), made
    orthogonal to ``n``; ``e2 = n x e1``. Shapes (C, 3) each.
    """
    n = np.asarray(normal, dtype=float)
    axis = np.argmin(np.abs(n), axis=1)
    ref = np.eye(3)[axis]
    e1 = ref - np.einsum("ca,ca->c", ref, n)[:, None] * n
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    e2 = np.cross(n, e1)
    return e1, e2


def tangent_plane_corners(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Corners projected on each cell's tangent plane (through the vertex centroid ``m``, normal
    to ``n = m/|m|``), as planar coordinates in the basis of :func:`tangent_frames`, shape
    (K, 2). The projected polygon's shoelace area is the sphere area ``A = n . S``."""
    p = np.asarray(p, dtype=float)
    k = topo.cell_sizes.astype(float)
    m = _cell_sum(p, topo) / k[:, None]
    n = m / np.linalg.norm(m, axis=1)[:, None]
    e1, e2 = tangent_frames(n)
    cell = topo.corner_cell
    d = p - m[cell]
    return np.stack([np.einsum("ka,ka->k", d, e1[cell]),
                     np.einsum("ka,ka->k", d, e2[cell])], axis=1)


def sphere_fit_ellipse(p: np.ndarray, topo: Topology, method: str = "area") -> Ellipse:
    """:func:`~vertexpulse.shape.fit_ellipse` on the tangent-plane projection (model note,
    "Geometry and shape": Q on the sphere)."""
    return fit_ellipse(tangent_plane_corners(p, topo), topo, method)


def sphere_anisotropy(p: np.ndarray, topo: Topology, method: str = "area") -> np.ndarray:
    """``Q = b / a`` of every cell on its tangent plane, shape (C,)."""
    e = sphere_fit_ellipse(p, topo, method)
    return e.b / e.a


# ---------------------------------------------------------------------- synthetic cap tissue
def spherical_cap_tissue(n_cells: int = 40, radius: float = 1.0, cap_angle: float = 0.6,
                         seed=0, lloyd: int = 3) -> Tissue:
    """A synthetic tissue on a spherical cap (for tests; no data needed).

    ``n_cells`` seeded random points on the cap ``theta < cap_angle`` around ``+z``, plus points
    of the same density on a band outside it (and the south pole), relaxed by ``lloyd`` Lloyd
    steps; the spherical Voronoi diagram of all points (``scipy.spatial.SphericalVoronoi``); the
    cells whose generator lies in the cap and whose vertices all lie in it are kept, oriented
    counter-clockwise seen from outside (``A > 0``), with merged vertices. The vertices of the
    cells on the patch border (cells with a border edge) are ``prescribed``.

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
    from scipy.spatial import SphericalVoronoi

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
        P = rep[cyc]
        S = 0.5 * np.cross(P - P[0], np.roll(P, -1, axis=0) - P[0]).sum(axis=0)
        if np.dot(S, P.mean(axis=0)) < 0:
            cyc = cyc[::-1]
        cells.append(cyc)
    if not cells:
        raise TissueError("no cell of the spherical cap survived; raise n_cells or cap_angle")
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
    return tissue
