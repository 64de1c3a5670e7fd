"""The sphere space: 3-D vertex positions, cell geometry with exact first and second derivatives,
and the tangent planes on which a cell's shape is measured.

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

For :class:`~vertexpulse.physics.VertexEnergy` (interface in :mod:`vertexpulse.space.base`) the
last term is the area coupling of consecutive corners (:meth:`Sphere.area_coupling`), folded
into the energy's local Hessian terms as the plane's is, and the first two, which couple every
pair of corners through the normal, are added by :meth:`Sphere.add_area_curvature`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vertexpulse.errors import TissueError
from vertexpulse.space.polygon import ArrayPool, PolygonGeometry, _Work, geometry_by_chunks
from vertexpulse.space.base import Space
from vertexpulse.mesh.topology import Topology

__all__ = ["Sphere", "SphereGeometry", "sphere_geometry", "area_hessian_blocks",
           "fan_vector_areas", "tangent_frames", "tangent_plane_corners"]


@dataclass(frozen=True)
class Sphere(Space):
    """The sphere ``|r| = radius`` centred on the origin; vertices carry 3-D positions.

    The constraint ``|r| = R`` is not imposed here (that is the integrator's business); the
    geometry and the energy are defined for any 3-D positions. Vectors are float triples in the
    hot path; the area's coupling block is ``-1/2 [n]_x`` and the normal's terms are
    :meth:`area_curvature` (module docstring).
    """

    radius: float = 1.0
    dim: int = 3
    periodic: bool = False
    curved = True

    def __post_init__(self):
        r = float(self.radius)
        if not (np.isfinite(r) and r > 0):
            raise TissueError(f"sphere radius must be positive and finite, got {self.radius}")
        object.__setattr__(self, "radius", r)

    def corner_offsets(self, corner_shift):
        return np.zeros((len(corner_shift), 3))

    def geometry(self, p, topo):
        """:func:`sphere_geometry` (areas include the normal's dependence on the positions)."""
        return sphere_geometry(p, topo)

    def to_vectors(self, a):
        return np.ascontiguousarray(a, dtype=np.float64)

    def from_vectors(self, z):
        return z

    def geometry_buffers(self, n_corners, n_cells, pool=None):
        return _SphereGeometryOut(n_corners, n_cells, pool)

    def geometry_work(self, n, n_cells):
        return _Work(n, n_cells, np.float64, (3,))

    def geometry_chunk(self, pv, ch, out, work):
        _sphere_geometry_chunk(pv, ch, out, work)

    def area_coupling(self, geometry):
        """Strictly upper entries ``(xy, xz, yz)`` of ``-1/2 [n_c]_x``, shape (C, 3)."""
        n = geometry.normal
        return 0.5 * np.stack([n[:, 2], -n[:, 1], n[:, 0]], axis=1)

    def add_area_curvature(self, geometry, cells, corners, coef, out):
        """Add ``coef_c`` times the normal's terms of ``nabla^2 A_c`` (module docstring:
        ``H_n[S] / k^2 + (N D_b + D_a^T N) / k``) to ``out`` (n, 3k, 3k)."""
        g = geometry
        n_c, k = corners.shape
        e = g.edge[corners]                                 # (n, k, 3)
        w = e + e[:, np.r_[k - 1, 0:k - 1]]                 # p_{b+1} - p_{b-1}
        Hk, ND = _normal_terms(w, g.centroid[cells], g.normal[cells], g.vector_area[cells],
                               g.area[cells], coef)
        o = out.reshape(n_c, k, 3, k, 3)
        o += Hk[:, None, :, None, :]
        o += ND.transpose(0, 2, 1, 3)[:, None]             # [c, a, alpha, b, beta] = ND_b
        o += ND.transpose(0, 1, 3, 2)[:, :, :, None]       # ND_a^T

    def planar_corners(self, p, topo):
        """:func:`tangent_plane_corners`: each cell on its tangent plane (model note)."""
        return tangent_plane_corners(p, topo)

    def to_dict(self):
        return {"kind": "sphere", "radius": self.radius}


def _cell_sum(x, topo):
    return np.add.reduceat(x, topo.cell_offsets[:-1], axis=0)


def _cross(a, b):
    """``a x b`` over the last axis (length 3); ``numpy.cross`` costs ~25 us of axis handling
    per call, which dominates on the small arrays of a tissue."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    # (numpy.broadcast_shapes alone costs several us; the hot callers pass equal shapes)
    out = np.empty(a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape))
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
    :class:`~vertexpulse.space.PolygonGeometry` with 3-D vectors (``grad_area`` exact,
    including the dependence of the normal on the positions), plus:

    Attributes
    ----------
    normal : ndarray of shape (C, 3)
        ``n = m / |m|`` at the vertex centroid ``m``.
    centroid : ndarray of shape (C, 3)
        Vertex centroid ``m``.
    vector_area : ndarray of shape (C, 3)
        ``S`` (the fan's vector area); ``area = normal . vector_area``.
    """

    normal: np.ndarray
    centroid: np.ndarray
    vector_area: np.ndarray


class _SphereGeometryOut:
    """Full-size outputs of one sphere geometry evaluation (the names of
    :class:`~vertexpulse.space.polygon._GeometryOut`, 3-D float vectors, plus the per-cell
    normal, centroid and vector area)."""

    def __init__(self, K: int, C: int, pool: ArrayPool | None = None):
        # one block, carved into the fields (one pool call; a field is a view, and a view keeps
        # the block from being handed out again)
        size = 13 * K + 11 * C
        block = np.empty(size) if pool is None else pool.empty(size)
        self.edge, self.unit, self.grad_area, self.grad_perimeter = block[:12 * K].reshape(4, K, 3)
        self.length = block[12 * K:13 * K]
        vc = block[13 * K:13 * K + 9 * C].reshape(3, C, 3)
        self.normal, self.centroid, self.vector_area = vc
        self.area = block[13 * K + 9 * C:13 * K + 10 * C]
        self.perimeter = block[13 * K + 10 * C:]

    def geometry(self) -> SphereGeometry:
        return SphereGeometry(self.edge, self.length, self.unit, self.area, self.perimeter,
                              self.grad_area, self.grad_perimeter, self.normal, self.centroid,
                              self.vector_area)


def _fan_cross(p, nxt, first):
    """``q_i x q_{i+1}`` with ``q_i = p_i - p_first``: twice the vector area of the fan triangle
    ``(p_first, p_i, p_{i+1})`` (zero at the first and the last corner), shape (K, 3)."""
    q = p - p[first]
    return _cross(q, q[nxt])


def _sphere_geometry_chunk(p, ch, out, work=None):
    """Sphere geometry of the cells of chunk ``ch`` from their corners ``p`` (k1 - k0, 3),
    written into ``out`` (:class:`_SphereGeometryOut`); definitions in the module docstring."""
    k0, k1, c0, c1 = ch.k0, ch.k1, ch.c0, ch.c1
    nxt, prv, cell, starts = ch.nxt, ch.prv, ch.cell, ch.starts
    k = ch.sizes
    edge = out.edge[k0:k1]
    np.subtract(p[nxt], p, out=edge)
    length = out.length[k0:k1]
    np.sqrt(np.einsum("ka,ka->k", edge, edge), out=length)
    unit = np.divide(edge, length[:, None], out=out.unit[k0:k1])
    np.add.reduceat(length, starts, out=out.perimeter[c0:c1])
    S = out.vector_area[c0:c1]
    np.multiply(0.5, np.add.reduceat(_fan_cross(p, nxt, ch.first), starts, axis=0), out=S)
    m = out.centroid[c0:c1]
    np.divide(np.add.reduceat(p, starts, axis=0), k[:, None], out=m)
    rho = np.sqrt(np.einsum("ca,ca->c", m, m))
    n = np.divide(m, rho[:, None], out=out.normal[c0:c1])
    area = out.area[c0:c1]
    np.einsum("ca,ca->c", n, S, out=area)
    NS = (S - area[:, None] * n) / (rho * k)[:, None]           # N S / k
    w = p[nxt] - p[prv]
    np.add(0.5 * _cross(w, n[cell]), NS[cell], out=out.grad_area[k0:k1])
    np.subtract(unit[prv], unit, out=out.grad_perimeter[k0:k1])


def sphere_geometry(p: np.ndarray, topo: Topology) -> SphereGeometry:
    """Geometry of every cell from 3-D corner positions ``p`` (K, 3); see the module docstring
    for the definitions (model note "Geometry and shape")."""
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape != (topo.n_corners, 3):
        raise ValueError(f"expected corner positions of shape ({topo.n_corners}, 3), "
                         f"got {p.shape}")
    return geometry_by_chunks(np.ascontiguousarray(p), topo, _SphereGeometryOut,
                              _no_work, _sphere_geometry_chunk)


def _no_work(n, n_cells):
    return None


def fan_vector_areas(p: np.ndarray, topo: Topology) -> np.ndarray:
    """Vector areas ``1/2 (p_i - p_0) x (p_{i+1} - p_0)`` of the fan triangles from each cell's
    first corner ``p_0``, one per corner (zero at the first and the last corner), shape (K, 3);
    their sum over a cell is its vector area ``S`` (module docstring)."""
    p = np.asarray(p, dtype=float)
    return 0.5 * _fan_cross(p, topo.corner_next, topo.corner_first)


_EYE3 = np.eye(3)


def _normal_terms(w, m, nv, S, sn, coef=None):
    """The normal's terms of ``nabla^2 A`` for ``n`` cells of ``k`` corners each.

    Parameters
    ----------
    w : ndarray of shape (n, k, 3)
        ``w_b = p_{b+1} - p_{b-1}`` of the corners in cycle order.
    m, nv, S : ndarray of shape (n, 3)
        Vertex centroid, unit normal ``m / |m|`` and vector area.
    sn : ndarray of shape (n,)
        ``S . n`` (the area).
    coef : ndarray of shape (n,), optional
        Factor per cell applied to both results.

    Returns
    -------
    Hk : ndarray of shape (n, 3, 3)
        ``H_n[S] / k^2``, the same for every pair of corners.
    ND : ndarray of shape (n, k, 3, 3)
        ``N D_b / k`` of every corner ``b``; block ``(a, b)`` is ``Hk + ND_b + ND_a^T``
        (module docstring).
    """
    k = w.shape[1]
    rho2 = np.einsum("ca,ca->c", m, m)
    nn = nv[:, :, None] * nv[:, None, :]
    f = 1.0 / (k * k * rho2)
    N = (_EYE3 - nn) * (1.0 / np.sqrt(rho2))[:, None, None]
    if coef is not None:
        f = f * coef
        N *= coef[:, None, None]
    Hk = -(S[:, :, None] * nv[:, None, :] + nv[:, :, None] * S[:, None, :]
           + sn[:, None, None] * (_EYE3 - 3 * nn)) * f[:, None, None]
    ND = (-0.5 / k) * np.matmul(N[:, None], _skew(w))                    # N D_b / k
    return Hk, ND


def area_hessian_blocks(P: np.ndarray) -> np.ndarray:
    """Exact ``nabla^2 A`` of ``n`` cells of ``k`` corners each.

    Parameters
    ----------
    P : ndarray of shape (n, k, 3)
        Corner positions, in cycle order.

    Returns
    -------
    ndarray of shape (n, k, k, 3, 3)
        ``B[c, a, b, alpha, beta] = d^2 A_c / dp_{a alpha} dp_{b beta}`` (module docstring): the
        normal's terms plus the coupling ``-1/2 [n]_x`` of consecutive corners ``(a, a + 1)``
        (``+1/2 [n]_x`` at ``(a + 1, a)``).
    """
    P = np.asarray(P, dtype=float)
    n_c, k, _ = P.shape
    m = P.mean(axis=1)
    nv = m / np.linalg.norm(m, axis=1)[:, None]
    q = P - P[:, :1]
    S = 0.5 * _cross(q, np.roll(q, -1, axis=1)).sum(axis=1)
    w = np.roll(P, -1, axis=1) - np.roll(P, 1, axis=1)
    Hk, ND = _normal_terms(w, m, nv, S, np.einsum("ca,ca->c", S, nv))
    B = Hk[:, None, None] + ND[:, None, :] + ND.transpose(0, 1, 3, 2)[:, :, None]
    sk = 0.5 * _skew(nv)[:, None]                                    # (n, 1, 3, 3)
    a = np.arange(k)
    B[:, a, (a + 1) % k] -= sk
    B[:, (a + 1) % k, a] += sk
    return B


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
